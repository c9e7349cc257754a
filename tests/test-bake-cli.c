/*
 * test-bake-cli.c - `radbake bake` end to end: the files a designer gets,
 * their formats, physics read back from patches.csv against a closed form,
 * and what bad options and failing outputs do to OUTDIR.
 */
#include "fixtures.h"
#include "image.h"
#include "luxel.h"
#include "rb.h"
#include "test.h"
#include "wire_conn.h"

#include <dirent.h>
#include <fcntl.h>
#include <signal.h>
#include <stdlib.h>
#include <math.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

static int bake(char **out, const char *scene, const char *outdir, const char *extra)
{
    char cmd[8192];
    snprintf(cmd, sizeof cmd, "%s bake '%s' -o '%s' --quiet %s", test_bin("radbake"), scene, outdir, extra);
    return test_run(cmd, out);
}

static double json_num(const char *json, const char *key)
{
    char pat[128];
    snprintf(pat, sizeof pat, "\"%s\": ", key);
    const char *p = strstr(json, pat);
    ASSERT(p);
    return strtod(p + strlen(pat), NULL);
}

static int exists(const char *dir, const char *name)
{
    char p[4096];
    snprintf(p, sizeof p, "%s/%s", dir, name);
    struct stat st;
    return stat(p, &st) == 0 && st.st_size > 0;
}

/* bake scene into dir with opts, which must succeed; its output `name`
 * (malloc'd). */
static char *bake_output(const char *scene, const char *dir, const char *opts, const char *name)
{
    char *out = NULL;
    int rc = bake(&out, scene, dir, opts);
    if (rc != 0)
        fprintf(stderr, "%s\n", out);
    ASSERT_EQ(rc, 0);
    free(out);
    char p[4200];
    snprintf(p, sizeof p, "%s/%s", dir, name);
    char *text = fx_slurp(p, NULL);
    ASSERT(text);
    return text;
}

static char *bake_report(const char *scene, const char *dir, const char *opts)
{
    return bake_output(scene, dir, opts, "report.json");
}

TEST(bake_cli_cornell_outputs)
{
    char dir[1024];
    snprintf(dir, sizeof dir, "%s/out", test_tmpdir());
    char *out = NULL;
    int rc = bake(&out, test_path("scenes/cornell/CornellBox-Original.obj"), dir, "--threshold 1e-2 --patch-size 0.3 --size 160x120");
    if (rc != 0)
        fprintf(stderr, "%s\n", out);
    ASSERT_EQ(rc, 0);
    free(out);
    const char *files[] = {"patches.csv", "lightmap.hdr", "lightmap.png", "scene.obj",
                           "scene.mtl", "scene.glb", "preview.png", "report.json"};
    for (size_t i = 0; i < RB_COUNTOF(files); i++)
        ASSERT(exists(dir, files[i]));
    char p[4096];
    /* Nothing of the staging area is left behind. */
    snprintf(p, sizeof p, "ls -a '%s' | grep -c stage", dir);
    char *ls = NULL;
    test_run(p, &ls);
    ASSERT(atoi(ls) == 0);
    free(ls);

    snprintf(p, sizeof p, "%s/patches.csv", dir);
    char *csv = fx_slurp(p, NULL);
    ASSERT(!strncmp(csv, "patch,face,material,cx,cy,cz,nx,ny,nz,area,r,g,b\n", 49));
    /* Rows: the patch count of the report; areas sum to the scene area
     * (25.4678 m^2 for this file, by the loader test's hand computation);
     * radiance is finite and non-negative, and the light reads its Ke. */
    snprintf(p, sizeof p, "%s/report.json", dir);
    char *rep = fx_slurp(p, NULL);
    int rows = 0;
    double area = 0, light_r = 0;
    for (char *line = strchr(csv, '\n') + 1; *line; line = strchr(line, '\n') + 1) {
        int id, face;
        char mat[64];
        double v[10];
        ASSERT(sscanf(line, "%d,%d,%63[^,],%lf,%lf,%lf,%lf,%lf,%lf,%lf,%lf,%lf,%lf", &id, &face, mat, &v[0],
                      &v[1], &v[2], &v[3], &v[4], &v[5], &v[6], &v[7], &v[8], &v[9]) == 13);
        ASSERT_EQ(id, rows);
        rows++;
        area += v[6];
        for (int k = 7; k < 10; k++)
            ASSERT(isfinite(v[k]) && v[k] >= 0);
        if (!strcmp(mat, "light"))
            light_r = v[7];
    }
    ASSERT_EQ(rows, (int)json_num(rep, "patches"));
    ASSERT_NEAR(area, json_num(rep, "area"), 1e-6 * area);
    ASSERT_NEAR(area, 25.4678, 1e-3);
    /* The Cornell light has Ke 17 12 4 and Kd 0.78: it reads at least Ke. */
    ASSERT(light_r >= 17.0 - 1e-9);
    ASSERT(json_num(rep, "balance_error") < 1e-6);
    ASSERT(json_num(rep, "residual") < 1e-2);
    free(csv);
    free(rep);

    snprintf(p, sizeof p, "%s/lightmap.hdr", dir);
    char *hdr = fx_slurp(p, NULL);
    ASSERT(!strncmp(hdr, "#?RADIANCE", 10));
    free(hdr);
    snprintf(p, sizeof p, "%s/preview.png", dir);
    size_t n;
    char *png = fx_slurp(p, &n);
    ASSERT(n > 24 && !memcmp(png, "\x89PNG\r\n\x1a\n", 8));
    /* IHDR: width and height big-endian at bytes 16 and 20. */
    const unsigned char *u = (const unsigned char *)png;
    ASSERT_EQ((u[16] << 24) | (u[17] << 16) | (u[18] << 8) | u[19], 160);
    ASSERT_EQ((u[20] << 24) | (u[21] << 16) | (u[22] << 8) | u[23], 120);
    free(png);
    snprintf(p, sizeof p, "%s/scene.obj", dir);
    char *obj = fx_slurp(p, NULL);
    ASSERT(strstr(obj, "mtllib scene.mtl"));
    ASSERT(strstr(obj, "\nvt "));
    free(obj);
}

/* A point light of intensity I at height h over a large grey floor: the
 * floor's radiance at horizontal distance r is rho I h / (pi d^3),
 * d^2 = h^2 + r^2 (nothing else in the scene, so no bounce). */
TEST(bake_cli_point_light_inverse_square)
{
    char obj[1024], dir[1024];
    snprintf(obj, sizeof obj, "%s/floor.obj", test_tmpdir());
    snprintf(dir, sizeof dir, "%s/out", test_tmpdir());
    FILE *f = fopen(obj, "w");
    ASSERT(f);
    fprintf(f, "mtllib floor.mtl\nv -10 0 -10\nv -10 0 10\nv 10 0 10\nv 10 0 -10\nusemtl grey\nf 1 2 3 4\n");
    fclose(f);
    char mtl[1024];
    snprintf(mtl, sizeof mtl, "%s/floor.mtl", test_tmpdir());
    f = fopen(mtl, "w");
    ASSERT(f);
    fprintf(f, "newmtl grey\nKd 0.5 0.5 0.5\n");
    fclose(f);
    const double h = 2, I = 10, rho = 0.5;
    char *csv = bake_output(obj, dir, "--light 0,2,0,10,10,10 --patch-size 0.25 --size 64x48 --max-iterations 1",
                            "patches.csv");
    int checked = 0;
    double worst = 0;
    for (char *line = strchr(csv, '\n') + 1; *line; line = strchr(line, '\n') + 1) {
        int id, face;
        char mat[64];
        double v[10];
        ASSERT(sscanf(line, "%d,%d,%63[^,],%lf,%lf,%lf,%lf,%lf,%lf,%lf,%lf,%lf,%lf", &id, &face, mat, &v[0],
                      &v[1], &v[2], &v[3], &v[4], &v[5], &v[6], &v[7], &v[8], &v[9]) == 13);
        double r2 = v[0] * v[0] + v[2] * v[2];
        if (r2 > 36)
            continue; /* within 6 units: patches small against the distance */
        double d = sqrt(h * h + r2);
        double expect = rho * I * h / (M_PI * d * d * d);
        double err = fabs(v[7] - expect) / expect;
        worst = fmax(worst, err);
        checked++;
    }
    fprintf(stderr, "  %d patches, worst relative error %.4f%%\n", checked, worst * 100);
    ASSERT(checked > 1000);
    ASSERT(worst < 0.01); /* the patch mean vs its centre value: O((size/d)^2) */
    free(csv);
}

TEST(bake_cli_bad_options_exit_2)
{
    char dir[1024];
    snprintf(dir, sizeof dir, "%s/out", test_tmpdir());
    const char *scene = test_path("scenes/cornell/CornellBox-Original.obj");
    const char *bad[] = {"--form-factor bogus", "--threshold abc", "--vis-rays 0", "--patch-size -1",
                         "--camera 1,2,3", "--size 10", "--trace nope", "--frobnicate", "--lighting flat",
                         "--extra 9", "--extra 0", "--gather 0", "--gather 65", "--gather on",
                         "--size 32767x32767", "--prepare-timeout 0", "--prepare-memory 1000K",
                         "--prepare-memory 2X", "--prepare-timeout 1e8", "--vis-adapt 2",
                         "--vis-adapt on", "--vis-adapt 0", "--adaptive 5", "--adaptive -1", "--adaptive two"};
    for (size_t i = 0; i < RB_COUNTOF(bad); i++) {
        char *out = NULL;
        ASSERT_EQ(bake(&out, scene, dir, bad[i]), 2);
        ASSERT(strlen(out) > 0);
        char opt[64];
        sscanf(bad[i], "%63s", opt);
        if (i >= 8) /* the lighting options' messages name the option */
            ASSERT(strstr(out, opt));
        free(out);
        ASSERT(!exists(dir, "report.json"));
    }
    char cmd[4096], *out = NULL;
    snprintf(cmd, sizeof cmd, "%s bake '%s'", test_bin("radbake"), scene);
    ASSERT_EQ(test_run(cmd, &out), 2); /* no -o */
    ASSERT(strstr(out, "-o"));
    free(out);
}

/* An OBJ whose mtllib names a FIFO: the bake refuses it at once, naming
 * the file and why (it used to block in open() for ever, before any
 * coordinator saw the job); nothing is written into OUTDIR. */
TEST(bake_cli_mtllib_fifo_refused)
{
    char obj[1024], fifo[1024], dir[1024];
    snprintf(fifo, sizeof fifo, "%s/pipe.mtl", test_tmpdir());
    ASSERT(mkfifo(fifo, 0600) == 0);
    snprintf(obj, sizeof obj, "%s/quad.obj", test_tmpdir());
    FILE *f = fopen(obj, "w");
    ASSERT(f);
    fputs("mtllib pipe.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n", f);
    fclose(f);
    snprintf(dir, sizeof dir, "%s/out", test_tmpdir());
    char *out = NULL;
    ASSERT_EQ(bake(&out, obj, dir, "--light 0.5,0.5,1,1,1,1"), 1);
    ASSERT(strstr(out, "mtllib pipe.mtl") && strstr(out, "not a regular file"));
    free(out);
    ASSERT(!exists(dir, "report.json") && !exists(dir, "lightmap.hdr"));
}

/* The loopback port process pid listens on (from /proc: its socket
 * inodes against /proc/net/tcp's LISTEN rows), or 0. */
static int listening_port(pid_t pid)
{
    char path[64], link[128];
    long inodes[256];
    int ni = 0;
    snprintf(path, sizeof path, "/proc/%d/fd", (int)pid);
    DIR *d = opendir(path);
    if (!d)
        return 0;
    for (struct dirent *e; (e = readdir(d)) && ni < 256;) {
        char fp[400];
        snprintf(fp, sizeof fp, "%s/%s", path, e->d_name);
        ssize_t n = readlink(fp, link, sizeof link - 1);
        if (n > 0) {
            link[n] = 0;
            long ino;
            if (sscanf(link, "socket:[%ld]", &ino) == 1)
                inodes[ni++] = ino;
        }
    }
    closedir(d);
    FILE *f = fopen("/proc/net/tcp", "r");
    if (!f)
        return 0;
    char line[512];
    int port = 0;
    while (!port && fgets(line, sizeof line, f)) {
        unsigned addr, lport, st;
        long ino;
        if (sscanf(line, " %*d: %x:%x %*x:%*x %x %*s %*s %*s %*d %*d %ld", &addr, &lport, &st, &ino) != 4 ||
            st != 0x0A)
            continue;
        for (int k = 0; k < ni; k++)
            if (inodes[k] == ino)
                port = (int)lport;
    }
    fclose(f);
    return port;
}

/* radbake bake's embedded coordinator requires a token made for the run:
 * another local user's client (no token) is refused while the bake runs,
 * and the token's private directory is gone when the bake ends, even by a
 * second Ctrl-C. */
TEST(bake_cli_embedded_port_needs_the_runs_token)
{
    char dir[1024], tmp[1024];
    snprintf(dir, sizeof dir, "%s/out", test_tmpdir());
    snprintf(tmp, sizeof tmp, "%s/tmp", test_tmpdir());
    ASSERT(mkdir(tmp, 0700) == 0);
    pid_t pid = fork();
    ASSERT(pid >= 0);
    if (pid == 0) {
        setenv("TMPDIR", tmp, 1);
        unsetenv("RADBAKE_TOKEN_FILE");
        int null = open("/dev/null", O_WRONLY);
        dup2(null, 2);
        execl(test_bin("radbake"), "radbake", "bake", test_path("scenes/cornell/CornellBox-Original.obj"), "-o", dir,
              "--quiet", "--patch-size", "0.05", "--threshold", "1e-6", (char *)NULL);
        _exit(127);
    }
    int port = 0;
    double end = rb_now() + 20;
    while (!(port = listening_port(pid)) && rb_now() < end)
        usleep(20000);
    ASSERT(port > 0);
    /* the run's token is there, private */
    DIR *d = opendir(tmp);
    ASSERT(d);
    int found = 0;
    for (struct dirent *e; (e = readdir(d));)
        if (!strncmp(e->d_name, "radbake-", 8)) {
            char tf[2048];
            snprintf(tf, sizeof tf, "%s/%s/token", tmp, e->d_name);
            struct stat st;
            ASSERT(stat(tf, &st) == 0 && (st.st_mode & 0777) == 0600);
            found++;
        }
    closedir(d);
    ASSERT_EQ(found, 1);
    /* a client without it is refused */
    char addr[64];
    snprintf(addr, sizeof addr, "127.0.0.1:%d", port);
    unsetenv("RADBAKE_TOKEN_FILE");
    wire_conn_opts_t o = wire_conn_opts_default(WIRE_ROLE_CLIENT);
    o.server = addr;
    rb_err_t err = {{0}};
    wire_conn_t *c = wire_conn_open(&o, &err);
    ASSERT(c == NULL);
    ASSERT(strstr(err.msg, "requires a token"));
    /* two Ctrl-C: out at once, the token removed */
    kill(pid, SIGINT);
    usleep(100000);
    kill(pid, SIGINT);
    int st;
    ASSERT(waitpid(pid, &st, 0) == pid);
    d = opendir(tmp);
    ASSERT(d);
    found = 0;
    for (struct dirent *e; (e = readdir(d));)
        found += !strncmp(e->d_name, "radbake-", 8);
    closedir(d);
    ASSERT_EQ(found, 0);
}

TEST(bake_cli_failures_leave_outdir_alone)
{
    const char *scene = test_path("scenes/cornell/CornellBox-Original.obj");
    char file[1024], dir[2048], p[4096];
    /* OUTDIR under a regular file cannot be created: exit 1, message names it. */
    snprintf(file, sizeof file, "%s/plain", test_tmpdir());
    FILE *f = fopen(file, "w");
    fclose(f);
    snprintf(dir, sizeof dir, "%s/sub", file);
    char *out = NULL;
    ASSERT_EQ(bake(&out, scene, dir, ""), 1);
    ASSERT(strstr(out, dir));
    free(out);
    /* A failure after the solve (an atlas too large for the luxel size)
     * leaves a previous bake's files as they were. */
    snprintf(dir, sizeof dir, "%s/out", test_tmpdir());
    ASSERT_EQ(bake(&out, scene, dir, "--max-iterations 2 --size 32x24"), 0);
    free(out);
    snprintf(p, sizeof p, "%s/report.json", dir);
    char *before = fx_slurp(p, NULL);
    ASSERT(strstr(before, "\"max_iterations\""));
    ASSERT_EQ((int)json_num(before, "iterations"), 2);
    ASSERT_EQ(bake(&out, scene, dir, "--max-iterations 3 --luxel-size 0.0001"), 1);
    ASSERT(strstr(out, "luxel"));
    free(out);
    char *after = fx_slurp(p, NULL);
    ASSERT(!strcmp(before, after));
    snprintf(p, sizeof p, "ls -a '%s' | grep -v '^\\.\\.\\?$' | grep -c -v '^radbake\\.db'", dir);
    char *ls = NULL;
    test_run(p, &ls);
    ASSERT_EQ(atoi(ls), 8); /* the eight outputs beside the embedded coordinator's database, no staging left */
    free(ls);
    free(before);
    free(after);
}


/* The lighting options reach report.json through the service: the
 * method, the footprint samples and the gather as given. */
TEST(bake_cli_lighting_options)
{
    const char *scene = test_path("scenes/cornell/CornellBox-Original.obj");
    const char *runs[][2] = {{"--lighting patch", "\"method\": \"patch\""},
                             {"--extra 2 --gather off", "\"gather\": 0"},
                             {"--extra 2 --gather 4", "\"gather\": 4"}};
    for (size_t i = 0; i < RB_COUNTOF(runs); i++) {
        char dir[1024], opts[256];
        snprintf(dir, sizeof dir, "%s/out%zu", test_tmpdir(), i);
        snprintf(opts, sizeof opts, "--patch-size 0.4 --threshold 1e-2 --size 32x24 %s", runs[i][0]);
        char *json = bake_report(scene, dir, opts);
        ASSERT(strstr(json, runs[i][1]));
        if (i > 0)
            ASSERT(strstr(json, "\"extra\": 2"));
        free(json);
    }
}

/* --lighting none: the solution alone. The outputs are patches.csv and
 * report.json, nothing else; the solve does not depend on how a lightmap
 * would be lit, so patches.csv is the luxel bake's byte for byte; a
 * compiled level, whose output is its lightmaps, is refused (exit 2). */
TEST(bake_cli_lighting_none_solution_only)
{
    const char *scene = test_path("scenes/cornell/CornellBox-Original.obj");
    const char *opts = "--patch-size 0.4 --threshold 1e-2 --size 32x24 --workers 2 --threads 1";
    char none[1024], lit[1024], o2[512];
    snprintf(none, sizeof none, "%s/none", test_tmpdir());
    snprintf(lit, sizeof lit, "%s/lit", test_tmpdir());
    snprintf(o2, sizeof o2, "%s --lighting none", opts);
    char *json = bake_report(scene, none, o2);
    ASSERT(strstr(json, "\"method\": \"none\""));
    ASSERT(json_num(json, "lightmap_width") == 0);
    ASSERT(json_num(json, "iterations") > 0);
    free(json);
    DIR *d = opendir(none);
    ASSERT(d);
    int files = 0;
    for (struct dirent *e; (e = readdir(d));) {
        if (e->d_name[0] == '.' || !strcmp(e->d_name, "radbake.db") || !strncmp(e->d_name, "radbake.db-", 11))
            continue;
        if (strcmp(e->d_name, "patches.csv") && strcmp(e->d_name, "report.json"))
            fprintf(stderr, "unexpected output %s\n", e->d_name);
        ASSERT(!strcmp(e->d_name, "patches.csv") || !strcmp(e->d_name, "report.json"));
        files++;
    }
    closedir(d);
    ASSERT_EQ(files, 2);
    char *csv_lit = bake_output(scene, lit, opts, "patches.csv");
    ASSERT(exists(lit, "lightmap.hdr"));
    char p[1200];
    snprintf(p, sizeof p, "%s/patches.csv", none);
    size_t n;
    char *csv_none = fx_slurp(p, &n);
    ASSERT(csv_none && n == strlen(csv_lit) && !memcmp(csv_none, csv_lit, n));
    free(csv_none);
    free(csv_lit);
    char *out = NULL, dir[1024];
    snprintf(dir, sizeof dir, "%s/bspnone", test_tmpdir());
    ASSERT_EQ(bake(&out, test_path("tests/data/bsp/deprecated_nobounce.unlit.bsp"), dir, "--lighting none"), 2);
    ASSERT(strstr(out, "--lighting none"));
    ASSERT(!exists(dir, "report.json"));
    free(out);
}

/* patches.csv's radiance sums (r + g + b) and areas, n rows into *n. */
static double *csv_radiance(const char *csv, double **area, int *n)
{
    int cap = 1024, k = 0;
    double *rad = malloc(cap * sizeof *rad), *ar = malloc(cap * sizeof *ar);
    for (const char *line = strchr(csv, '\n') + 1; *line; line = strchr(line, '\n') + 1) {
        int id, face;
        char mat[64];
        double v[10];
        ASSERT(sscanf(line, "%d,%d,%63[^,],%lf,%lf,%lf,%lf,%lf,%lf,%lf,%lf,%lf,%lf", &id, &face, mat, &v[0],
                      &v[1], &v[2], &v[3], &v[4], &v[5], &v[6], &v[7], &v[8], &v[9]) == 13);
        if (k == cap) {
            cap *= 2;
            rad = realloc(rad, cap * sizeof *rad);
            ar = realloc(ar, cap * sizeof *ar);
        }
        rad[k] = v[7] + v[8] + v[9];
        ar[k++] = v[6];
    }
    *area = ar;
    *n = k;
    return rad;
}

/* The area-weighted RMS of a's radiance against ref's, relative to ref's. */
static double csv_rms(const char *a, const char *ref)
{
    double *wa, *wr;
    int na, nr;
    double *x = csv_radiance(a, &wa, &na), *y = csv_radiance(ref, &wr, &nr);
    ASSERT(na == nr && na > 0);
    double s = 0, t = 0;
    for (int i = 0; i < na; i++) {
        s += wr[i] * (x[i] - y[i]) * (x[i] - y[i]);
        t += wr[i] * y[i] * y[i];
    }
    free(x), free(y), free(wa), free(wr);
    return sqrt(s / t);
}

/* A .map overshoots by default, to 5e-4 (bake_default_threshold): its
 * patches land nearer the converged answer (the plain solve to 1e-5)
 * than the plain solve to 1e-3 does. --no-overshoot gives the plain solve
 * to 1e-3, and --threshold keeps what it is given. */
TEST(bake_cli_map_overshoots_by_default)
{
    const char *map = test_path("scenes/quake/deprecated_bouncecolorscaletest.map");
    const char *runs[] = {"--no-overshoot --threshold 1e-5", "", "--no-overshoot", "--threshold 2e-3"};
    const double thr[] = {1e-5, 5e-4, 1e-3, 2e-3};
    const int over[] = {0, 1, 0, 1};
    char *csv[4];
    for (int i = 0; i < 4; i++) {
        char dir[1024], opts[256];
        snprintf(dir, sizeof dir, "%s/map%d", test_tmpdir(), i);
        snprintf(opts, sizeof opts, "--lighting none %s", runs[i]);
        char *json = bake_report(map, dir, opts);
        ASSERT(json_num(json, "overshoot") == over[i]);
        ASSERT(fabs(json_num(json, "threshold") - thr[i]) < 1e-12);
        ASSERT(json_num(json, "vis_adapt") == 0.01); /* a Quake level's rays by form factor */
        free(json);
        char p[1200];
        snprintf(p, sizeof p, "%s/patches.csv", dir);
        csv[i] = fx_slurp(p, NULL);
        ASSERT(csv[i]);
    }
    double def = csv_rms(csv[1], csv[0]), plain = csv_rms(csv[2], csv[0]);
    fprintf(stderr, "  from the converged answer: the default %.3f%%, the plain solve to 1e-3 %.3f%%\n", 100 * def,
            100 * plain);
    ASSERT(def < plain);
    ASSERT(def < 0.005);
    for (int i = 0; i < 4; i++)
        free(csv[i]);
}

/* Overshooting through the service (--overshoot): every worker shoots with
 * the coordinator's ambient, so 1 and 3 workers give the same bits; it
 * reaches the threshold in fewer iterations than the plain solve, the
 * energy still balances, and what the walls absorb is the plain solve's
 * within 0.5% (both converge on the same answer). */
TEST(bake_cli_overshoot_any_worker_count)
{
    const char *scene = test_path("scenes/cornell/CornellBox-Original.obj");
    const char *runs[] = {"--overshoot --workers 1 --threads 1", "--overshoot --workers 3 --threads 1",
                          "--workers 1"};
    double it[3], absorbed[3];
    for (size_t i = 0; i < RB_COUNTOF(runs); i++) {
        char dir[1024], opts[256];
        snprintf(dir, sizeof dir, "%s/over%zu", test_tmpdir(), i);
        snprintf(opts, sizeof opts, "--patch-size 0.15 --size 32x24 %s", runs[i]);
        char *json = bake_report(scene, dir, opts);
        ASSERT(json_num(json, "overshoot") == (i < 2));
        ASSERT(json_num(json, "vis_adapt") == 0); /* an OBJ traces every pair */
        ASSERT(json_num(json, "gather") == LUXEL_GATHER);
        it[i] = json_num(json, "iterations");
        const char *a = strstr(json, "\"absorbed\": [");
        ASSERT(a);
        absorbed[i] = strtod(a + strlen("\"absorbed\": ["), NULL);
        ASSERT(json_num(json, "balance_error") < 1e-9);
        ASSERT(json_num(json, "residual") < 1e-3);
        free(json);
    }
    fprintf(stderr, "overshoot: %.0f iterations (plain %.0f), absorbed %.6g (plain %.6g)\n", it[0], it[2], absorbed[0],
            absorbed[2]);
    ASSERT(it[0] == it[1] && it[0] < 0.8 * it[2]);
    ASSERT(fabs(absorbed[0] - absorbed[2]) < 5e-3 * absorbed[2]);
    const char *same[] = {"lightmap.hdr", "patches.csv"};
    for (size_t k = 0; k < RB_COUNTOF(same); k++) {
        char a[1200], b[1200], c[1200];
        snprintf(a, sizeof a, "%s/over0/%s", test_tmpdir(), same[k]);
        snprintf(b, sizeof b, "%s/over1/%s", test_tmpdir(), same[k]);
        snprintf(c, sizeof c, "%s/over2/%s", test_tmpdir(), same[k]);
        size_t na, nb, nc;
        char *x = fx_slurp(a, &na), *y = fx_slurp(b, &nb), *z = fx_slurp(c, &nc);
        ASSERT(na == nb && !memcmp(x, y, na));
        ASSERT(na != nc || memcmp(x, z, na)); /* and not the plain solve's */
        free(x);
        free(y);
        free(z);
    }
}

/* --adaptive: the coordinator and every worker prepare the job (its packed
 * input carries the level count), so the patches, and with them every
 * output byte, are the same for one worker and for two; the report says
 * what the splits did, and there are fewer patches than the uniform grid
 * of the same patch size. */
TEST(bake_cli_adaptive_patches_any_worker_count)
{
    const char *scene = test_path("scenes/cornell/CornellBox-Original.obj");
    const char *runs[] = {"--adaptive 2 --workers 1 --threads 1", "--adaptive 2 --workers 2 --threads 1",
                          "--workers 1"};
    double patches[3], before = 0;
    for (size_t i = 0; i < RB_COUNTOF(runs); i++) {
        char dir[1024], opts[256];
        snprintf(dir, sizeof dir, "%s/out%zu", test_tmpdir(), i);
        snprintf(opts, sizeof opts, "--patch-size 0.2 --threshold 1e-2 --size 32x24 %s", runs[i]);
        char *json = bake_report(scene, dir, opts);
        patches[i] = json_num(json, "patches");
        if (i < 2) {
            ASSERT(json_num(json, "adaptive") == 2);
            before = json_num(json, "patches_before_splits");
            ASSERT(before > 0 && before < patches[i]);
            ASSERT(json_num(json, "patch_splits_light") + json_num(json, "patch_splits_contact") > 0);
        } else {
            ASSERT(json_num(json, "adaptive") == 0);
            ASSERT(!strstr(json, "patches_before_splits"));
        }
        free(json);
    }
    fprintf(stderr, "adaptive: %.0f patches from %.0f (uniform at the patch size: %.0f)\n", patches[0], before,
            patches[2]);
    ASSERT(patches[0] == patches[1] && patches[0] < patches[2]);
    const char *same[] = {"lightmap.hdr", "patches.csv"};
    for (size_t k = 0; k < RB_COUNTOF(same); k++) {
        char a[1200], b[1200];
        snprintf(a, sizeof a, "%s/out0/%s", test_tmpdir(), same[k]);
        snprintf(b, sizeof b, "%s/out1/%s", test_tmpdir(), same[k]);
        size_t na, nb;
        char *x = fx_slurp(a, &na), *y = fx_slurp(b, &nb);
        ASSERT(na == nb && !memcmp(x, y, na));
        free(x);
        free(y);
    }
}

/* A spot light aimed at the ceiling (deprecated_bouncecolorscaletest)
 * lights a few patches 300 times brighter than the level's mean, and the
 * whole room's bounce comes from them. Cosine rays alone hit them a few
 * times a gather or not at all: the walls came out speckled, and two
 * seeds' lightmaps differed by 34% of their mean. Sampled on their own
 * area (luxel.h, LUXEL_HOT), two seeds must agree within 6%. */
TEST(bake_cli_map_hot_bounce_not_speckled)
{
    const char *map = test_path("scenes/quake/deprecated_bouncecolorscaletest.map");
    image_t *im[2];
    for (int i = 0; i < 2; i++) {
        char dir[1024], opts[64], p[1200];
        snprintf(dir, sizeof dir, "%s/hot%d", test_tmpdir(), i);
        snprintf(opts, sizeof opts, "--seed %d --size 32x24", 3 + 4 * i);
        char *json = bake_report(map, dir, opts);
        ASSERT(json_num(json, "gather") == LUXEL_GATHER_QUAKE); /* a Quake level's (bake_default_gather) */
        free(json);
        snprintf(p, sizeof p, "%s/lightmap.hdr", dir);
        rb_err_t err = {{0}};
        im[i] = image_read_hdr(p, &err);
        ASSERT(im[i]);
    }
    ASSERT(im[0]->w == im[1]->w && im[0]->h == im[1]->h);
    double se = 0, sum = 0;
    long n = 0;
    for (long t = 0; t < 3L * im[0]->w * im[0]->h; t++) {
        double a = im[0]->px[t], b = im[1]->px[t];
        if (a <= 0 && b <= 0)
            continue;
        se += (a - b) * (a - b);
        sum += b;
        n++;
    }
    double rel = sqrt(se / n) / (sum / n);
    fprintf(stderr, "hot bounce: two seeds %.2f%% RMS of the mean apart over %ld texel channels\n", 100 * rel, n);
    ASSERT(n > 10000);
    ASSERT(rel < 0.06);
    image_free(im[0]);
    image_free(im[1]);
}
