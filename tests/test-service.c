/*
 * test-service.c - the bake service end to end, as users run it: a
 * radbake-server process, radbake-worker processes, and the radbake CLI,
 * on loopback. The outputs must be bit-identical to the single-process
 * solve (bake_open_job + bake_solve + bake_write_dir in this process)
 * whatever the number of workers, when a worker is killed with SIGKILL
 * mid-bake, when one joins mid-bake, and when the coordinator itself is
 * killed and restarted on its database.
 */
#include "test.h"

#include <sqlite3.h>

#include "bake.h"
#include "relay.h"
#include "store.h"
#include "wire_conn.h"
#include "wire_peer.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <pthread.h>
#include <signal.h>
#include <sqlite3.h>
#include <stdatomic.h>
#include <string.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#define SVC_SCENE "scenes/cornell/CornellBox-Original.obj"
#define SVC_PATCH "0.2"

static void svc_sleep_ms(int ms)
{
    struct timespec ts = {ms / 1000, (long)(ms % 1000) * 1000000L};
    nanosleep(&ts, NULL);
}

static int svc_free_port(void)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
    ASSERT(bind(fd, (struct sockaddr *)&a, sizeof a) == 0);
    socklen_t len = sizeof a;
    ASSERT(getsockname(fd, (struct sockaddr *)&a, &len) == 0);
    close(fd);
    return ntohs(a.sin_port);
}

static int svc_port_open(int port)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons((uint16_t)port),
                            .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
    int ok = connect(fd, (struct sockaddr *)&a, sizeof a) == 0;
    close(fd);
    return ok;
}

/* Start argv[0] (a built binary's name) with its output in log. */
static pid_t svc_spawn(const char *log, char *const argv[])
{
    pid_t pid = fork();
    ASSERT(pid >= 0);
    if (pid == 0) {
        /* a failed assertion ends the test's process before svc_done:
         * its server and workers go with it */
        prctl(PR_SET_PDEATHSIG, SIGTERM);
        int fd = open(log, O_WRONLY | O_CREAT | O_APPEND, 0644);
        if (fd >= 0) {
            dup2(fd, 1);
            dup2(fd, 2);
            close(fd);
        }
        execv(test_bin(argv[0]), argv);
        _exit(127);
    }
    return pid;
}

typedef struct svc {
    char dir[4096], db[4200], addr[64], log[4200];
    char token[4200]; /* "": no token (loopback); else the token file of a sealed service */
    int port;
    pid_t server;
    pid_t workers[8];
    int nworkers;
    int tree;         /* the server runs --reduce tree */
    const char *verify; /* the server's --verify fraction, or NULL */
} svc_t;

static void svc_start_server(svc_t *s)
{
    char *argv[] = {"radbake-server", "--listen", s->addr, "--db", s->db, "--heartbeat-ms", "200",
                    "--worker-timeout-ms", "2000", "--checkpoint-interval", "0",
                    "--reduce", s->tree ? "tree" : "star",
                    "--verify", s->verify ? (char *)s->verify : "0",
                    s->token[0] ? "--token-file" : NULL, s->token, NULL};
    s->server = svc_spawn(s->log, argv);
    for (int i = 0; i < 200 && !svc_port_open(s->port); i++)
        svc_sleep_ms(25);
    ASSERT(svc_port_open(s->port));
}

/* sealed: the server holds a token (every session sealed) and its peers
 * are given the same token file; else loopback without a token. */
static void svc_init_with(svc_t *s, int sealed, int tree)
{
    memset(s, 0, sizeof *s);
    s->tree = tree;
    snprintf(s->dir, sizeof s->dir, "%s", test_tmpdir());
    if (sealed) {
        snprintf(s->token, sizeof s->token, "%s/token", s->dir);
        FILE *f = fopen(s->token, "w");
        ASSERT(f && fputs("a LAN bake farm's shared secret, 41 bytes\n", f) >= 0 && fclose(f) == 0);
        chmod(s->token, 0600);
    }
    snprintf(s->db, sizeof s->db, "%s/radbake.db", s->dir);
    snprintf(s->log, sizeof s->log, "%s/service.log", s->dir);
    s->port = svc_free_port();
    snprintf(s->addr, sizeof s->addr, "127.0.0.1:%d", s->port);
    svc_start_server(s);
}

static void svc_init2(svc_t *s, int sealed)
{
    svc_init_with(s, sealed, 0);
}

static void svc_init(svc_t *s)
{
    svc_init2(s, 0);
}

/* A service whose server runs --reduce tree. */
static void svc_init_tree(svc_t *s)
{
    svc_init_with(s, 0, 1);
}

/* A worker connecting to addr (the server's, or a relay's). */
static pid_t svc_add_worker_at(svc_t *s, const char *addr)
{
    char name[32];
    snprintf(name, sizeof name, "w%d", s->nworkers + 1);
    char *argv[] = {"radbake-worker", "--server", (char *)addr, "--threads", "1", "--name", name, "--quiet",
                    s->token[0] ? "--token-file" : NULL, s->token, NULL};
    pid_t p = svc_spawn(s->log, argv);
    s->workers[s->nworkers++] = p;
    return p;
}

static pid_t svc_add_worker(svc_t *s)
{
    return svc_add_worker_at(s, s->addr);
}

/* A worker whose reduction-tree listener is at 127.0.0.1:port. */
static pid_t svc_add_worker_peer(svc_t *s, int port)
{
    char name[32], listen[32];
    snprintf(name, sizeof name, "w%d", s->nworkers + 1);
    snprintf(listen, sizeof listen, "127.0.0.1:%d", port);
    char *argv[] = {"radbake-worker", "--server", s->addr, "--threads", "1", "--name", name, "--quiet",
                    "--peer-listen", listen, NULL};
    pid_t p = svc_spawn(s->log, argv);
    s->workers[s->nworkers++] = p;
    return p;
}

static void svc_kill(pid_t p, int sig)
{
    if (p > 0) {
        kill(p, sig);
        waitpid(p, NULL, 0);
    }
}

static void svc_done(svc_t *s)
{
    for (int i = 0; i < s->nworkers; i++)
        svc_kill(s->workers[i], SIGTERM);
    svc_kill(s->server, SIGTERM);
}

/* radbake ARGS against s; returns the exit status, output in *out. */
static int svc_cli(const svc_t *s, char **out, const char *args)
{
    char cmd[16384];
    snprintf(cmd, sizeof cmd, "RADBAKE_SERVER=%s RADBAKE_TOKEN_FILE='%s' %s %s", s->addr, s->token, test_bin("radbake"),
             args);
    return test_run(cmd, out);
}

static long svc_submit(const svc_t *s, const char *extra)
{
    char args[4096], *out = NULL;
    snprintf(args, sizeof args, "submit %s --patch-size %s --quiet %s", test_path(SVC_SCENE), SVC_PATCH, extra);
    int rc = svc_cli(s, &out, args);
    if (rc != 0)
        fprintf(stderr, "submit: %s\n", out);
    ASSERT_EQ(rc, 0);
    long id = strtol(out, NULL, 10);
    free(out);
    ASSERT(id > 0);
    return id;
}

/* The job's iteration and state from `status --json`. */
static int svc_iteration(const svc_t *s, long id, char *state, size_t cap)
{
    char args[64], *out = NULL;
    snprintf(args, sizeof args, "status %ld --json", id);
    if (svc_cli(s, &out, args) != 0) {
        free(out);
        return -1;
    }
    const char *it = strstr(out, "\"iteration\": ");
    int n = it ? atoi(it + 13) : -1;
    const char *st = strstr(out, "\"state\": \"");
    if (st && state) {
        st += 10;
        size_t k = 0;
        while (st[k] && st[k] != '"' && k + 1 < cap) {
            state[k] = st[k];
            k++;
        }
        state[k] = 0;
    }
    free(out);
    return n;
}

static void svc_wait_iteration(const svc_t *s, long id, int at_least)
{
    for (int i = 0; i < 2400; i++) {
        if (svc_iteration(s, id, NULL, 0) >= at_least)
            return;
        svc_sleep_ms(25);
    }
    ASSERT(!"the job did not reach the iteration");
}

static int svc_watch(const svc_t *s, long id)
{
    char args[64], *out = NULL;
    snprintf(args, sizeof args, "watch %ld --quiet", id);
    int rc = svc_cli(s, &out, args);
    if (rc != 0)
        fprintf(stderr, "watch: %s\n", out);
    free(out);
    return rc;
}

static void svc_fetch(const svc_t *s, long id, const char *dir)
{
    char args[4400], *out = NULL;
    snprintf(args, sizeof args, "fetch %ld -o %s --quiet", id, dir);
    int rc = svc_cli(s, &out, args);
    if (rc != 0)
        fprintf(stderr, "fetch: %s\n", out);
    free(out);
    ASSERT_EQ(rc, 0);
}


/* The single-process result of the same job into dir (max_it: 0, to the
 * threshold). */
static void svc_reference_ro(const char *dir, double threshold, int max_it, int overshoot)
{
    size_t ol, ml;
    char *obj = test_read_file(test_path(SVC_SCENE), &ol);
    char *mtl = test_read_file(test_path("scenes/cornell/CornellBox-Original.mtl"), &ml);
    ASSERT(obj && mtl);
    job_file_t ex = {"CornellBox-Original.mtl", mtl, ml};
    job_input_t in = {.scene = obj, .scene_len = ol, .scene_name = "CornellBox-Original.obj",
                      .format = JOB_FORMAT_OBJ, .extra = &ex, .nextra = 1, .patch_size = atof(SVC_PATCH),
                      .trace = trace_default_backend(), .threads = 2};
    rb_err_t err;
    bake_t *j = bake_open_job(&in, NULL, 0, &err);
    ASSERT(j);
    rad_state_t *st = rad_state_new(j->rs);
    rad_opts_t ro = rad_opts_default();
    ro.threads = 2;
    ro.threshold = threshold;
    ro.max_iterations = max_it;
    ro.overshoot = overshoot;
    int why = rad_solve(j->rs, st, &ro, NULL, NULL);
    ASSERT(why == (max_it ? RAD_MAX_ITERATIONS : RAD_CONVERGED));
    bake_out_opts_t oo = {.rad = &ro};
    mkdir(dir, 0777);
    ASSERT_EQ(bake_write_dir(j, st, why, &oo, dir, &err), 0);
    rad_state_free(st);
    bake_free(j);
    free(obj);
    free(mtl);
}

static void svc_reference_it(const char *dir, double threshold, int max_it)
{
    svc_reference_ro(dir, threshold, max_it, 0);
}

static void svc_reference(const char *dir, double threshold)
{
    svc_reference_it(dir, threshold, 0);
}

static void svc_same_as(const char *ref, const char *got)
{
    test_same_file(ref, got, "patches.csv");
    test_same_file(ref, got, "lightmap.hdr");
}

TEST(service_identical_for_1_2_3_workers)
{
    svc_t s;
    svc_init(&s);
    char ref[4200];
    snprintf(ref, sizeof ref, "%s/ref", s.dir);
    svc_reference(ref, 1e-3);
    for (int n = 1; n <= 3; n++) {
        while (s.nworkers < n)
            svc_add_worker(&s);
        long id = svc_submit(&s, "");
        ASSERT_EQ(svc_watch(&s, id), 0);
        char out[4200];
        snprintf(out, sizeof out, "%s/out%d", s.dir, n);
        svc_fetch(&s, id, out);
        svc_same_as(ref, out);
        /* report.json says how many took part */
        char rp[4300];
        snprintf(rp, sizeof rp, "%s/report.json", out);
        size_t len;
        char *rep = test_read_file(rp, &len);
        ASSERT(rep && strstr(rep, "\"service\""));
        free(rep);
    }
    /* ... and the luxel phase was the workers': every part, the last job over 3 */
    size_t ll;
    char *log = test_read_file(s.log, &ll);
    ASSERT(log);
    const char *at = strstr(log, "over 3 workers");
    ASSERT(at);
    const char *lit = strstr(at, "parts lit by the workers");
    ASSERT(lit && !strstr(lit, "lit here"));
    free(log);
    char *out = NULL;
    ASSERT_EQ(svc_cli(&s, &out, "workers"), 0);
    ASSERT(strstr(out, "w1") && strstr(out, "w3"));
    free(out);
    ASSERT_EQ(svc_cli(&s, &out, "list"), 0);
    ASSERT(strstr(out, "done"));
    free(out);
    svc_done(&s);
}

/* A number from report.json: the value after "key": */
static double svc_report_num(const char *dir, const char *key)
{
    char rp[4300], k[128];
    snprintf(rp, sizeof rp, "%s/report.json", dir);
    snprintf(k, sizeof k, "\"%s\": ", key);
    size_t len;
    char *rep = test_read_file(rp, &len);
    ASSERT(rep);
    const char *at = strstr(rep, k);
    if (!at)
        fprintf(stderr, "report.json has no %s:\n%s\n", key, rep);
    ASSERT(at);
    double v = atof(at + strlen(k));
    free(rep);
    return v;
}

/* One bake of the Cornell box by n workers on a fresh service (star or
 * tree) into dir, checked against the single-process reference ref. */
static void svc_bake_n(int tree, int n, const char *ref, const char *dir)
{
    svc_t s;
    if (tree)
        svc_init_tree(&s);
    else
        svc_init(&s);
    while (s.nworkers < n)
        svc_add_worker(&s);
    long id = svc_submit(&s, "");
    ASSERT_EQ(svc_watch(&s, id), 0);
    svc_fetch(&s, id, dir);
    svc_same_as(ref, dir);
    svc_done(&s);
    /* the next service in this test starts on a store of its own */
    char p[4300];
    const char *ext[] = {"", "-wal", "-shm"};
    for (int i = 0; i < 3; i++) {
        snprintf(p, sizeof p, "%s%s", s.db, ext[i]);
        unlink(p);
    }
}

/* The reduction tree gives the star's bits, and the bytes that reach
 * the busiest process no longer grow with the workers: at 7 workers the
 * star's coordinator takes 7 deltas an iteration, the tree's root 2 and
 * the coordinator 1 (docs/protocol.md "The reduction tree"). */
TEST(service_tree_identical_and_bounded)
{
    char ref[4200], star[4200], tree[4200];
    snprintf(ref, sizeof ref, "%s/ref", test_tmpdir());
    snprintf(star, sizeof star, "%s/star7", test_tmpdir());
    snprintf(tree, sizeof tree, "%s/tree7", test_tmpdir());
    svc_reference(ref, 1e-3);
    svc_bake_n(0, 7, ref, star);
    svc_bake_n(1, 7, ref, tree);
    double it = svc_report_num(tree, "iterations");
    double sums = svc_report_num(tree, "tree_sums");
    double redone = svc_report_num(tree, "tree_redone_shares");
    double star_in = svc_report_num(star, "bytes_received"), tree_in = svc_report_num(tree, "bytes_received");
    double star_most = svc_report_num(star, "max_process_bytes_per_iteration");
    double tree_most = svc_report_num(tree, "max_process_bytes_per_iteration");
    fprintf(stderr, "  7 workers: %g iterations, %g tree sums, %g redone; coordinator received %.0f (star) / %.0f "
            "(tree) bytes; busiest process %.0f / %.0f bytes per iteration\n",
            it, sums, redone, star_in, tree_in, star_most, tree_most);
    ASSERT(sums >= 0.9 * it);              /* a sum per iteration, all but the odd fallback */
    ASSERT(tree_in < 0.4 * star_in);       /* one sum (and the odd fallback) against 7 deltas */
    ASSERT(tree_most < 0.7 * star_most);   /* the root's 3 against the coordinator's 7 */
    ASSERT(svc_report_num(star, "tree_sums") == 0);
}

/* A tree node killed mid-bake: its subtree is redone without the tree,
 * its parent sends on without it, and the bake is still the star's bits. */
TEST(service_tree_survives_worker_kill)
{
    svc_t s;
    svc_init_tree(&s);
    char ref[4200];
    snprintf(ref, sizeof ref, "%s/ref", s.dir);
    svc_reference(ref, 1e-4);
    for (int i = 0; i < 4; i++)
        svc_add_worker(&s);
    long id = svc_submit(&s, "--threshold 1e-4");
    svc_wait_iteration(&s, id, 3);
    char state[32] = "";
    svc_iteration(&s, id, state, sizeof state);
    ASSERT(!strcmp(state, "running")); /* the kill lands mid-bake */
    kill(s.workers[1], SIGKILL);
    waitpid(s.workers[1], NULL, 0);
    s.workers[1] = -1;
    ASSERT_EQ(svc_watch(&s, id), 0);
    char out[4200];
    snprintf(out, sizeof out, "%s/out", s.dir);
    svc_fetch(&s, id, out);
    svc_same_as(ref, out);
    ASSERT(svc_report_num(out, "tree_sums") > 0);
    svc_done(&s);
}

/* Connections to the workers' peer listeners, round robin, until stop:
 * junk, a Partial sealed with nothing, and empty ones. */
typedef struct svc_forger {
    const int *ports;
    atomic_int stop;
    atomic_ulong sent;
} svc_forger_t;

static void *svc_forger_main(void *arg)
{
    svc_forger_t *fg = arg;
    uint8_t junk[300];
    for (unsigned k = 0; !atomic_load(&fg->stop); k++) {
        char addr[32];
        snprintf(addr, sizeof addr, "127.0.0.1:%d", fg->ports[k % 3]);
        rb_err_t err;
        int fd = wire_peer_connect(addr, 200, &err);
        if (fd < 0) {
            svc_sleep_ms(5);
            continue;
        }
        /* the kind goes round independently of the port: every listener
         * gets every kind */
        unsigned kind = k / 3 % 3;
        if (kind == 0) {
            for (size_t i = 0; i < sizeof junk; i++)
                junk[i] = (uint8_t)(k * 131 + i * 7);
            ssize_t w = write(fd, junk, sizeof junk);
            (void)w;
        } else if (kind == 1) {
            /* a Partial for job 1, any recent iteration, to any parent */
            uint8_t sealed[96];
            for (size_t i = 0; i < sizeof sealed; i++)
                sealed[i] = (uint8_t)(k + i);
            wire_msg_t m = {.type = WIRE_PARTIAL};
            m.partial.job_id = 1;
            m.partial.iteration = (int)(k / 9 % 300);
            m.partial.share = 1 + (int)(k % 5);
            m.partial.parent_share = 0;
            m.partial.sealed = sealed;
            m.partial.nsealed = sizeof sealed;
            wire_peer_send(fd, &m, NULL, 0, 200, &err);
        }
        close(fd);
        atomic_fetch_add(&fg->sent, 1);
    }
    return NULL;
}

/* Anyone on the network can reach a worker's peer listener: junk, empty
 * connections and Partials that look right but were not sealed with the
 * iteration's key, sent to every worker all through the bake, change
 * nothing (docs/protocol.md "The reduction tree", Trust). */
TEST(service_tree_ignores_forged_partials)
{
    svc_t s;
    svc_init_tree(&s);
    char ref[4200];
    snprintf(ref, sizeof ref, "%s/ref", s.dir);
    svc_reference(ref, 1e-3);
    int ports[3];
    for (int i = 0; i < 3; i++) {
        ports[i] = svc_free_port();
        svc_add_worker_peer(&s, ports[i]);
    }
    /* A thread, not a fork: a child forked from this process (whose
     * solver threads may hold locks) could hang in its first connect. */
    svc_forger_t fg = {.ports = ports};
    pthread_t ft;
    ASSERT(pthread_create(&ft, NULL, svc_forger_main, &fg) == 0);
    long id = svc_submit(&s, "");
    ASSERT_EQ(svc_watch(&s, id), 0);
    atomic_store(&fg.stop, 1);
    ASSERT(pthread_join(ft, NULL) == 0);
    fprintf(stderr, "  forger: %lu connections\n", (unsigned long)atomic_load(&fg.sent));
    char out[4200];
    snprintf(out, sizeof out, "%s/out", s.dir);
    svc_fetch(&s, id, out);
    svc_same_as(ref, out);
    ASSERT(svc_report_num(out, "tree_sums") > 0);
    /* the forgeries did reach nodes taking their children's sums */
    size_t len;
    char *log = test_read_file(s.log, &len);
    if (!log || !strstr(log, "a partial sum refused"))
        fprintf(stderr, "service log:\n%s\n", log ? log : "(none)");
    ASSERT(log && strstr(log, "a partial sum refused"));
    free(log);
    svc_done(&s);
}

/* Workers whose peer listeners cannot be reached at the address the
 * coordinator sees (bound elsewhere, as behind a NAT or a firewall): the
 * coordinator's probe keeps them out of the tree, so no iteration waits
 * for children that cannot come, and the bake is the same bits. */
TEST(service_tree_unreachable_listeners_left_out)
{
    svc_t s;
    svc_init_tree(&s);
    char ref[4200];
    snprintf(ref, sizeof ref, "%s/ref", s.dir);
    svc_reference_it(ref, 1e-3, 4);
    for (int i = 0; i < 3; i++) {
        char name[32], listen[32];
        snprintf(name, sizeof name, "w%d", s.nworkers + 1);
        snprintf(listen, sizeof listen, "127.0.0.2:%d", svc_free_port());
        char *argv[] = {"radbake-worker", "--server", s.addr, "--threads", "1", "--name", name,
                        "--peer-listen", listen, NULL};
        s.workers[s.nworkers++] = svc_spawn(s.log, argv);
    }
    long id = svc_submit(&s, "--max-iterations 4");
    ASSERT_EQ(svc_watch(&s, id), 0);
    char out[4200];
    snprintf(out, sizeof out, "%s/out", s.dir);
    svc_fetch(&s, id, out);
    svc_same_as(ref, out);
    size_t len;
    char *log = test_read_file(s.log, &len);
    ASSERT(log && strstr(log, "cannot be reached from here"));
    ASSERT(svc_report_num(out, "tree_sums") == 0);
    free(log);
    svc_done(&s);
}

TEST(service_survives_worker_kill_and_join)
{
    svc_t s;
    svc_init(&s);
    char ref[4200];
    snprintf(ref, sizeof ref, "%s/ref", s.dir);
    svc_reference(ref, 1e-4);
    pid_t w1 = svc_add_worker(&s);
    svc_add_worker(&s);
    long id = svc_submit(&s, "--threshold 1e-4");
    svc_wait_iteration(&s, id, 3);
    /* SIGKILL one worker mid-bake, then add a fresh one. */
    kill(w1, SIGKILL);
    waitpid(w1, NULL, 0);
    s.workers[0] = -1;
    int it = svc_iteration(&s, id, NULL, 0);
    svc_add_worker(&s);
    svc_wait_iteration(&s, id, it + 2);
    ASSERT_EQ(svc_watch(&s, id), 0);
    char out[4200];
    snprintf(out, sizeof out, "%s/out", s.dir);
    svc_fetch(&s, id, out);
    svc_same_as(ref, out);
    svc_done(&s);
}

/* Kill the coordinator (SIGKILL), start it again on its database, let
 * job id finish (the workers reconnect by themselves), fetch its outputs
 * into out (s->dir/out) and check them against the reference in ref. */
static void svc_restart_finish(svc_t *s, long id, const char *ref, char *out, size_t cap)
{
    kill(s->server, SIGKILL);
    waitpid(s->server, NULL, 0);
    svc_start_server(s);
    ASSERT_EQ(svc_watch(s, id), 0);
    snprintf(out, cap, "%s/out", s->dir);
    svc_fetch(s, id, out);
    svc_same_as(ref, out);
}

/* The server's log says a job resumed from a checkpoint past iteration 0
 * (not from the start). */
static void svc_assert_resumed(const svc_t *s)
{
    size_t len;
    char *log = test_read_file(s->log, &len);
    const char *key = "resumes from its checkpoint at iteration ";
    const char *at = log ? strstr(log, key) : NULL;
    if (!at)
        fprintf(stderr, "server log:\n%s\n", log ? log : "(none)");
    ASSERT(at && atoi(at + strlen(key)) >= 1);
    free(log);
}

TEST(service_resumes_after_coordinator_kill)
{
    svc_t s;
    svc_init(&s);
    char ref[4200];
    snprintf(ref, sizeof ref, "%s/ref", s.dir);
    svc_reference(ref, 1e-4);
    svc_add_worker(&s);
    svc_add_worker(&s);
    long id = svc_submit(&s, "--threshold 1e-4");
    svc_wait_iteration(&s, id, 4);
    kill(s.server, SIGKILL);
    waitpid(s.server, NULL, 0);
    /* The database is consistent as the crash left it. */
    rb_err_t err;
    store_t *st = store_open(s.db, &err);
    ASSERT(st);
    ASSERT_EQ(store_integrity_check(st, &err), 0);
    store_close(st);
    svc_start_server(&s); /* the workers reconnect by themselves */
    ASSERT_EQ(svc_watch(&s, id), 0);
    char out[4200];
    snprintf(out, sizeof out, "%s/out", s.dir);
    svc_fetch(&s, id, out);
    svc_same_as(ref, out);
    /* ... from its checkpoint, not from the start */
    svc_assert_resumed(&s);
    svc_done(&s);
}

/* Overshooting through the service: the coordinator sends each
 * iteration's ambient, the workers shoot with it, negative light travels,
 * and the checkpoint of a state that overshot (version 2: the flag and
 * |unshot|) resumes it. Killed mid-bake with such a checkpoint stored, the
 * restarted coordinator finishes with the single-process overshooting
 * solve's bits, in fewer iterations than the plain solve takes. */
TEST(service_overshoot_resumes_after_coordinator_kill)
{
    svc_t s;
    svc_init(&s);
    char ref[4200], plain[4200];
    snprintf(ref, sizeof ref, "%s/ref", s.dir);
    snprintf(plain, sizeof plain, "%s/plain", s.dir);
    svc_reference_ro(ref, 1e-4, 0, 1);
    svc_reference(plain, 1e-4);
    double it_over = svc_report_num(ref, "iterations"), it_plain = svc_report_num(plain, "iterations");
    ASSERT(it_over > 0 && it_over < 0.9 * it_plain);
    svc_add_worker(&s);
    svc_add_worker(&s);
    long id = svc_submit(&s, "--threshold 1e-4 --overshoot");
    /* until a checkpoint of a state that overshot is stored */
    int v2 = 0;
    for (int tries = 0; tries < 600 && !v2; tries++) {
        sqlite3 *db = NULL;
        if (sqlite3_open_v2(s.db, &db, SQLITE_OPEN_READONLY, NULL) == SQLITE_OK) {
            sqlite3_busy_timeout(db, 2000);
            sqlite3_stmt *q = NULL;
            if (sqlite3_prepare_v2(db, "SELECT substr(data, 5, 1) FROM checkpoints WHERE job = ?", -1, &q, NULL) ==
                SQLITE_OK) {
                sqlite3_bind_int64(q, 1, id);
                if (sqlite3_step(q) == SQLITE_ROW && sqlite3_column_bytes(q, 0) == 1)
                    v2 = ((const uint8_t *)sqlite3_column_blob(q, 0))[0] == STORE_PACK_VERSION_OVERSHOT;
            }
            sqlite3_finalize(q);
        }
        sqlite3_close(db);
        if (!v2)
            svc_sleep_ms(50);
    }
    ASSERT(v2);
    char out[4200];
    svc_restart_finish(&s, id, ref, out, sizeof out);
    ASSERT_EQ(svc_report_num(out, "iterations"), it_over);
    svc_assert_resumed(&s);
    svc_done(&s);
}

/* The job's status text (`status --json`), or "" (malloc'd). */
static char *svc_text(const svc_t *s, long id)
{
    char args[64], *out = NULL;
    snprintf(args, sizeof args, "status %ld --json", id);
    if (svc_cli(s, &out, args) != 0) {
        free(out);
        return rb_strdup("");
    }
    return out;
}

/* Killed in the luxel phase once the workers have lit some of its parts,
 * the coordinator restarted on its database hands out only the parts the
 * store does not hold, and the outputs are the single-process ones. */
TEST(service_luxel_phase_resumes_from_stored_parts)
{
    svc_t s;
    svc_init(&s);
    char ref[4200];
    snprintf(ref, sizeof ref, "%s/ref", s.dir);
    svc_reference(ref, 1e-3);
    svc_add_worker(&s);
    svc_add_worker(&s);
    long id = svc_submit(&s, "");
    int seen = 0;
    for (int i = 0; i < 24000 && !seen; i++) {
        char *t = svc_text(&s, id);
        const char *at = strstr(t, "lighting luxels: ");
        seen = at && atoi(at + strlen("lighting luxels: ")) >= 1 && strstr(at, "parts lit by the workers");
        int over = strstr(t, "\"done\"") != NULL;
        free(t);
        ASSERT(!over); /* the phase must be seen under way */
        if (!seen)
            svc_sleep_ms(5);
    }
    ASSERT(seen);
    char out[4200];
    svc_restart_finish(&s, id, ref, out, sizeof out);
    /* report.json: every part the workers', some of them from the store */
    double nparts = svc_report_num(out, "luxel_parts");
    ASSERT(nparts >= 2);
    ASSERT_EQ(svc_report_num(out, "luxel_parts_by_workers"), nparts);
    ASSERT(svc_report_num(out, "luxel_parts_from_store") >= 1);
    size_t ll;
    char *log = test_read_file(s.log, &ll);
    ASSERT(log);
    const char *key = "parts from the store)";
    const char *at = strstr(log, key);
    ASSERT(at);
    while (strstr(at + 1, key)) /* the restarted coordinator's line is the last */
        at = strstr(at + 1, key);
    const char *open = at;
    while (open > log && *open != '(')
        open--;
    ASSERT(atoi(open + 1) >= 1);
    free(log);
    /* nothing of the phase is left in the store once the outputs are */
    rb_err_t err;
    store_t *st = store_open(s.db, &err);
    ASSERT(st);
    store_light_part_t *parts;
    int n = -1;
    ASSERT_EQ(store_light_parts_get(st, id, NULL, &parts, &n, &err), 0);
    store_light_parts_free(parts, n);
    ASSERT_EQ(n, 0);
    store_close(st);
    svc_done(&s);
}

/* radbake-server --verify 1: the coordinator lights every part the
 * workers sent again and compares them bit for bit before copying them
 * (an honest pair: all verified, none refused); the lightmap is the
 * single-process one. The refusal of a part that differs is
 * lmpart_same_finds_a_plausible_lie's (tests/test-lmpart.c). */
TEST(service_luxel_parts_verified)
{
    svc_t s;
    svc_init(&s);
    svc_kill(s.server, SIGTERM); /* again, verifying */
    s.verify = "1";
    svc_start_server(&s);
    char ref[4200];
    snprintf(ref, sizeof ref, "%s/ref", s.dir);
    svc_reference(ref, 1e-3);
    svc_add_worker(&s);
    svc_add_worker(&s);
    long id = svc_submit(&s, "");
    ASSERT_EQ(svc_watch(&s, id), 0);
    char out[4200];
    snprintf(out, sizeof out, "%s/out", s.dir);
    svc_fetch(&s, id, out);
    svc_same_as(ref, out);
    double n = svc_report_num(out, "luxel_parts");
    ASSERT(n >= 2);
    ASSERT_EQ(svc_report_num(out, "luxel_parts_verified"), svc_report_num(out, "luxel_parts_by_workers"));
    ASSERT_EQ(svc_report_num(out, "luxel_parts_refused"), 0);
    svc_done(&s);
}

TEST(service_stop_cancel_resume)
{
    svc_t s;
    svc_init(&s);
    char ref[4200];
    snprintf(ref, sizeof ref, "%s/ref", s.dir);
    svc_reference(ref, 1e-4);
    svc_add_worker(&s);
    svc_add_worker(&s);
    char *out = NULL;
    /* stop: a complete result of the state reached */
    long id = svc_submit(&s, "--threshold 1e-4");
    svc_wait_iteration(&s, id, 3);
    char args[128];
    snprintf(args, sizeof args, "stop %ld", id);
    ASSERT_EQ(svc_cli(&s, &out, args), 0);
    free(out);
    ASSERT_EQ(svc_watch(&s, id), 0);
    char state[32];
    svc_iteration(&s, id, state, sizeof state);
    ASSERT(!strcmp(state, "stopped"));
    char stopped[4200];
    snprintf(stopped, sizeof stopped, "%s/stopped", s.dir);
    svc_fetch(&s, id, stopped);
    char p[4300];
    snprintf(p, sizeof p, "%s/report.json", stopped);
    size_t len;
    char *rep = test_read_file(p, &len);
    ASSERT(rep && strstr(rep, "\"stopped_by\": \"caller\""));
    free(rep);
    /* resume: continues from the checkpoint to the same result as a
     * bake that never stopped */
    snprintf(args, sizeof args, "resume %ld --wait --quiet", id);
    ASSERT_EQ(svc_cli(&s, &out, args), 0);
    free(out);
    char resumed[4200];
    snprintf(resumed, sizeof resumed, "%s/resumed", s.dir);
    svc_fetch(&s, id, resumed);
    svc_same_as(ref, resumed);
    /* cancel: no outputs */
    long id2 = svc_submit(&s, "--threshold 1e-6");
    snprintf(args, sizeof args, "cancel %ld", id2);
    ASSERT_EQ(svc_cli(&s, &out, args), 0);
    free(out);
    ASSERT(svc_watch(&s, id2) != 0);
    svc_iteration(&s, id2, state, sizeof state);
    ASSERT(!strcmp(state, "cancelled"));
    /* delete: the cancelled job goes, with all it holds */
    snprintf(args, sizeof args, "delete %ld", id2);
    ASSERT_EQ(svc_cli(&s, &out, args), 0);
    ASSERT(strstr(out, "deleted"));
    free(out);
    snprintf(args, sizeof args, "status %ld", id2);
    ASSERT_EQ(svc_cli(&s, &out, args), 1);
    free(out);
    /* unknown job, bad usage, unreachable server */
    ASSERT_EQ(svc_cli(&s, &out, "status 999999"), 1);
    ASSERT(strstr(out, "999999"));
    free(out);
    ASSERT_EQ(svc_cli(&s, &out, "status banana"), 2);
    free(out);
    char cmd[4400];
    snprintf(cmd, sizeof cmd, "%s status 1 --server 127.0.0.1:1", test_bin("radbake"));
    ASSERT_EQ(test_run(cmd, &out), 1);
    ASSERT(strstr(out, "127.0.0.1:1"));
    free(out);
    svc_done(&s);
}

TEST(service_preview_of_a_running_bake)
{
    svc_t s;
    svc_init(&s);
    svc_add_worker(&s);
    long id = svc_submit(&s, "--threshold 1e-6 --size 64x48");
    svc_wait_iteration(&s, id, 2);
    char png[4200], args[4400], *out = NULL;
    snprintf(png, sizeof png, "%s/now.png", s.dir);
    snprintf(args, sizeof args, "preview %ld -o %s", id, png);
    ASSERT_EQ(svc_cli(&s, &out, args), 0);
    free(out);
    size_t len;
    char *data = test_read_file(png, &len);
    ASSERT(data && len > 8 && !memcmp(data, "\x89PNG\r\n\x1a\n", 8));
    free(data);
    snprintf(args, sizeof args, "cancel %ld", id);
    ASSERT_EQ(svc_cli(&s, &out, args), 0);
    free(out);
    svc_done(&s);
}

/* A compiled Quake level through the service, as `radbake submit
 * LEVEL.bsp` sends it: two workers, the coordinator killed mid-bake and
 * restarted; the lit level and its .lit fetched are the bytes `radbake
 * light` writes on this machine alone. */
TEST(service_bsp_level_resumes_bit_identical)
{
    svc_t s;
    svc_init(&s);
    const char *level = "tests/data/bsp/q1_light_bounce_noshadow.unlit.bsp";
    char ref[4200], src[4200], args[6000], *out = NULL;
    snprintf(ref, sizeof ref, "%s/ref", s.dir);
    mkdir(ref, 0777);
    snprintf(src, sizeof src, "%s/q1.bsp", s.dir);
    size_t n;
    char *bytes = test_read_file(test_path(level), &n);
    ASSERT(bytes);
    FILE *f = fopen(src, "wb");
    ASSERT(f && fwrite(bytes, 1, n, f) == n && fclose(f) == 0);
    snprintf(args, sizeof args, "%s/q1.bsp", ref);
    f = fopen(args, "wb");
    ASSERT(f && fwrite(bytes, 1, n, f) == n && fclose(f) == 0);
    free(bytes);
    snprintf(args, sizeof args, "light %s/q1.bsp --threshold 1e-5 --threads 2 -q", ref);
    ASSERT_EQ(svc_cli(&s, &out, args), 0);
    free(out);
    svc_add_worker(&s);
    svc_add_worker(&s);
    snprintf(args, sizeof args, "submit %s --threshold 1e-5 --quiet", src);
    ASSERT_EQ(svc_cli(&s, &out, args), 0);
    long id = strtol(out, NULL, 10);
    free(out);
    ASSERT(id > 0);
    svc_wait_iteration(&s, id, 4);
    kill(s.server, SIGKILL);
    waitpid(s.server, NULL, 0);
    svc_start_server(&s);
    ASSERT_EQ(svc_watch(&s, id), 0);
    char got[4200];
    snprintf(got, sizeof got, "%s/out", s.dir);
    svc_fetch(&s, id, got);
    test_same_file(ref, got, "q1.bsp");
    test_same_file(ref, got, "q1.lit");
    svc_assert_resumed(&s);
    svc_done(&s);
}

/* 1 if the service's log holds text. */
static int svc_log_has(const svc_t *s, const char *text)
{
    size_t len;
    char *log = test_read_file(s->log, &len);
    int yes = log && strstr(log, text) != NULL;
    free(log);
    return yes;
}

/* A sealed service (the server holds a token), its one worker behind a
 * relay that flips one bit inside a sealed frame: on the worker's first
 * connection in a frame from it, on its second in a frame to it. Each
 * time the receiver refuses the frame and drops the connection, the
 * worker reconnects and its share is redone: the job ends bit-identical
 * to the same job baked without a fault. */
TEST(service_sealed_bit_flips_redone_identical)
{
    svc_t s;
    svc_init2(&s, 1);
    pid_t w = svc_add_worker(&s);
    long id = svc_submit(&s, "--threshold 1e-4");
    ASSERT_EQ(svc_watch(&s, id), 0);
    char clean[4200], faulted[4200];
    snprintf(clean, sizeof clean, "%s/clean", s.dir);
    svc_fetch(&s, id, clean);
    svc_kill(w, SIGTERM);
    s.workers[0] = -1;

    relay_t r;
    memset(&r, 0, sizeof r);
    /* frames up: Hello, Auth, then sealed ones (Ready, results,
     * heartbeats); down: Challenge, then sealed (Welcome, Assign, Iterates) */
    r.fault[0] = (relay_fault_t){.conn = 1, .dir = RELAY_UP, .frame = 6, .flip = 1};
    r.fault[1] = (relay_fault_t){.conn = 2, .dir = RELAY_DOWN, .frame = 6, .flip = 1};
    ASSERT_EQ(relay_start(&r, s.port), 0);
    char raddr[64];
    snprintf(raddr, sizeof raddr, "127.0.0.1:%d", r.port);
    svc_add_worker_at(&s, raddr);
    long id2 = svc_submit(&s, "--threshold 1e-4");
    ASSERT_EQ(svc_watch(&s, id2), 0);
    ASSERT(r.fault[0].done && r.fault[1].done);
    ASSERT(r.conns >= 3);
    snprintf(faulted, sizeof faulted, "%s/faulted", s.dir);
    svc_fetch(&s, id2, faulted);
    svc_same_as(clean, faulted);
    /* the server said why it dropped the worker's first connection */
    ASSERT(svc_log_has(&s, "does not open"));
    svc_done(&s);
    relay_stop(&r);
}

/* A relay between a client and a sealed server forwards the real
 * handshake (it cannot read or change the session: it has no share of the
 * key exchange), then adds a frame of its own: a replay of the client's
 * sealed request, or a request in clear. The server answers the client's
 * own request, refuses the added frame and closes the connection, with
 * the reason in its log; the server goes on serving others. */
TEST(service_sealed_relay_cannot_inject)
{
    svc_t s;
    svc_init2(&s, 1);
    wire_msg_t list = {.type = WIRE_LIST};
    wire_buf_t clear = {0};
    rb_err_t err;
    ASSERT_EQ(wire_frame_encode(&list, NULL, 0, &clear, &err), 0);
    relay_t r;
    memset(&r, 0, sizeof r);
    /* up: Hello, Auth, then the client's List: the third frame */
    r.fault[0] = (relay_fault_t){.conn = 1, .dir = RELAY_UP, .frame = 3, .replay = 1};
    r.fault[1] = (relay_fault_t){.conn = 2, .dir = RELAY_UP, .frame = 3, .inject = clear.data, .inject_len = clear.len};
    ASSERT_EQ(relay_start(&r, s.port), 0);
    char raddr[64];
    snprintf(raddr, sizeof raddr, "127.0.0.1:%d", r.port);
    for (int k = 0; k < 3; k++) {
        wire_conn_opts_t o = wire_conn_opts_default(WIRE_ROLE_CLIENT);
        o.server = k < 2 ? raddr : s.addr;
        o.token_file = s.token;
        wire_conn_t *c = wire_conn_open(&o, &err);
        if (!c)
            fprintf(stderr, "open: %s\n", err.msg);
        ASSERT(c);
        wire_msg_t m;
        ASSERT_EQ(wire_conn_send(c, &list, NULL, &err), 0);
        ASSERT_EQ(wire_conn_recv(c, NULL, 10000, &m, &err), 0);
        ASSERT(m.type == WIRE_JOB_LIST);
        wire_msg_clear(&m);
        if (k < 2) {
            /* then the server's Error and the close: nothing else */
            int rc, saw_error = 0;
            while ((rc = wire_conn_recv(c, NULL, 10000, &m, &err)) == 0) {
                ASSERT(m.type == WIRE_ERROR && m.error.code == WIRE_CODE_PROTOCOL);
                saw_error = 1;
                wire_msg_clear(&m);
            }
            ASSERT(rc == RB_ECONN && saw_error);
            ASSERT(r.fault[k].done);
        }
        wire_conn_close(c);
    }
    ASSERT(svc_log_has(&s, "frame 4: does not open"));
    wire_buf_free(&clear);
    svc_done(&s);
    relay_stop(&r);
}
