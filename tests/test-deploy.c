/*
 * test-deploy.c - deploy/k8s/ and deploy/slurm/ checked offline: kubectl
 * decodes every manifest into its typed objects (no cluster: `set env
 * --local`), tests/deploy-check.py checks what no schema knows (flags
 * against the binaries' --help, Secret, ports, volume, token path, uid),
 * and the Slurm script runs under a fake srun that starts a fake worker
 * per "node". Each check is also shown a broken copy it must refuse. A
 * missing kubectl, python3-yaml or shellcheck skips that part, saying so
 * (make deps installs them). In SERVICE_TEST_SRC: it runs
 * build/radbake-server and build/radbake-worker.
 */
#include "test.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#define DT_MAX_FILES 8

/* snprintf into an array, failing the test rather than truncating */
#define DT_FMT(buf, ...) ASSERT(snprintf(buf, sizeof buf, __VA_ARGS__) < (int)sizeof buf)

/* test_path and test_bin share static buffers and may be relative: an
 * absolute copy, for commands that change directory or name several. */
static void dt_abs(char out[4096], const char *path)
{
    char *r = realpath(path, NULL);
    ASSERT(r && strlen(r) < 4096);
    strcpy(out, r);
    free(r);
}

typedef struct {
    int n;
    char name[DT_MAX_FILES][256];
    char *data[DT_MAX_FILES];
} dt_files_t;

static void dt_collect(const char *name, const char *data, size_t len, void *ud)
{
    dt_files_t *f = ud;
    size_t n = strlen(name);
    if (n < 5 || strcmp(name + n - 5, ".yaml") != 0)
        return;
    ASSERT(f->n < DT_MAX_FILES);
    snprintf(f->name[f->n], sizeof f->name[f->n], "%s", name);
    f->data[f->n] = malloc(len + 1);
    ASSERT(f->data[f->n]);
    memcpy(f->data[f->n], data, len + 1);
    f->n++;
}

/* deploy/k8s's .yaml files, names and bytes; at least the two the README names. */
static void dt_manifests(dt_files_t *f)
{
    memset(f, 0, sizeof *f);
    test_corpus_each("deploy/k8s", dt_collect, f);
    int main_seen = 0, secret_seen = 0;
    for (int i = 0; i < f->n; i++) {
        main_seen |= !strcmp(f->name[i], "radbake.yaml");
        secret_seen |= !strcmp(f->name[i], "token-secret.yaml");
    }
    ASSERT(main_seen && secret_seen);
}

static void dt_free(dt_files_t *f)
{
    for (int i = 0; i < f->n; i++)
        free(f->data[i]);
}

static int dt_have(const char *cmd)
{
    return test_run(cmd, NULL) == 0;
}

static void dt_write(const char *path, const char *data, int mode)
{
    FILE *fp = fopen(path, "w");
    ASSERT(fp && fputs(data, fp) >= 0 && fclose(fp) == 0);
    ASSERT(chmod(path, (mode_t)mode) == 0);
}

/* s with the first `from` replaced by `to` (malloc'd); from must occur. */
static char *dt_replace(const char *s, const char *from, const char *to)
{
    const char *p = strstr(s, from);
    ASSERT(p);
    size_t a = (size_t)(p - s), nf = strlen(from), nt = strlen(to), ns = strlen(s);
    char *r = malloc(ns - nf + nt + 1);
    ASSERT(r);
    memcpy(r, s, a);
    memcpy(r + a, to, nt);
    memcpy(r + a + nt, p + nf, ns - a - nf + 1);
    return r;
}

/* Top-level objects in a manifest: lines starting "kind: ". */
static int dt_kinds(const char *yaml)
{
    int n = 0;
    for (const char *p = yaml; p; p = strchr(p, '\n')) {
        if (*p == '\n')
            p++;
        if (!strncmp(p, "kind: ", 6))
            n++;
    }
    return n;
}

/* kubectl decodes the file into typed objects, offline. `set env --local`
 * lists the pod-template objects it changed and names every other object
 * by its Go type ("not a pod ...: *v1.Service"): both mean decoded. Any
 * other line is a refusal. Returns the objects decoded, -1 if refused;
 * *out gets kubectl's text. */
static int dt_kubectl(const char *kubeconfig, const char *file, char **out)
{
    char cmd[2048];
    DT_FMT(cmd, "KUBECONFIG='%s' kubectl set env --local -o name -f '%s' RADBAKE_CHECK=1", kubeconfig,
             file);
    char *o = NULL;
    test_run(cmd, &o);
    ASSERT(o);
    char *lines = strdup(o);
    ASSERT(lines);
    int objects = 0, refused = 0;
    for (char *line = strtok(lines, "\n"); line; line = strtok(NULL, "\n")) {
        if (strstr(line, "the object is not a pod or does not have a pod template: *v1."))
            objects++;
        else if (strchr(line, '/') && !strchr(line, ' '))
            objects++;
        else
            refused = 1;
    }
    free(lines);
    *out = o;
    return refused ? -1 : objects;
}

TEST(deploy_k8s_kubectl_decodes)
{
    if (!dt_have("command -v kubectl")) {
        fprintf(stderr, "skipped: no kubectl (Debian: kubernetes-client; make deps installs it)\n");
        return;
    }
    char kubeconfig[4096];
    DT_FMT(kubeconfig, "%s/kubeconfig", test_tmpdir());
    dt_write(kubeconfig, "", 0600); /* no cluster: nothing to contact */
    char *ver = NULL;
    test_run("kubectl version --client 2>&1 | head -n 1", &ver);
    fprintf(stderr, "kubectl: %s", ver ? ver : "?\n");
    free(ver);

    dt_files_t f;
    dt_manifests(&f);
    for (int i = 0; i < f.n; i++) {
        char rel[512], *out = NULL;
        DT_FMT(rel, "deploy/k8s/%s", f.name[i]);
        int n = dt_kubectl(kubeconfig, test_path(rel), &out);
        if (n != dt_kinds(f.data[i]))
            fprintf(stderr, "%s: %d objects decoded of %d:\n%s", rel, n, dt_kinds(f.data[i]), out ? out : "");
        ASSERT_EQ(n, dt_kinds(f.data[i]));
        if (!strcmp(f.name[i], "radbake.yaml"))
            ASSERT(strstr(out, "statefulset.apps/radbake-server") && strstr(out, "deployment.apps/radbake-worker"));
        free(out);
    }

    /* The same decoding refuses a wrong type and an unknown kind. */
    for (int i = 0; i < f.n; i++) {
        if (strcmp(f.name[i], "radbake.yaml") != 0)
            continue;
        const char *bad[][2] = {{"\n  replicas: 1\n", "\n  replicas: one\n"},
                                {"kind: StatefulSet", "kind: StatefullSet"},
                                {"cpu: \"4\"", "cpu: \"4 cores\""}};
        for (size_t k = 0; k < sizeof bad / sizeof bad[0]; k++) {
            char path[4096], *out = NULL;
            DT_FMT(path, "%s/bad.yaml", test_tmpdir());
            char *b = dt_replace(f.data[i], bad[k][0], bad[k][1]);
            dt_write(path, b, 0644);
            free(b);
            ASSERT_EQ(dt_kubectl(kubeconfig, path, &out), -1);
            free(out);
        }
    }
    dt_free(&f);
}

/* Runs deploy-check.py on the manifests, with `replace` (from, to) applied
 * to radbake.yaml if given. Returns its exit status; *out its text. */
static int dt_facts(const dt_files_t *f, const char *from, const char *to, char **out)
{
    const char *tmp = test_tmpdir();
    char cmd[8192];
    char sh[4096], wh[4096];
    DT_FMT(sh, "%s/server-help.txt", tmp);
    DT_FMT(wh, "%s/worker-help.txt", tmp);
    char server[4096], worker[4096];
    dt_abs(server, test_bin("radbake-server"));
    dt_abs(worker, test_bin("radbake-worker"));
    /* once per test: the broken copies reuse them */
    DT_FMT(cmd, "test -s '%s' || { '%s' --help > '%s' 2>&1; '%s' --help > '%s' 2>&1; }", wh, server, sh, worker, wh);
    test_run(cmd, NULL);
    size_t hl = 0;
    char *h = test_read_file(sh, &hl);
    ASSERT(h && strstr(h, "--listen") && strstr(h, "--db")); /* the binary answered */
    free(h);

    char check[4096], containerfile[4096];
    dt_abs(check, test_path("tests/deploy-check.py"));
    dt_abs(containerfile, test_path("deploy/Containerfile"));
    size_t at = (size_t)snprintf(cmd, sizeof cmd, "python3 '%s' '%s' '%s' '%s'", check, sh, wh, containerfile);
    for (int i = 0; i < f->n; i++) {
        char path[4096];
        DT_FMT(path, "%s/%s", tmp, f->name[i]);
        char *d = from && !strcmp(f->name[i], "radbake.yaml") ? dt_replace(f->data[i], from, to) : strdup(f->data[i]);
        dt_write(path, d, 0644);
        free(d);
        ASSERT(at < sizeof cmd);
        at += (size_t)snprintf(cmd + at, sizeof cmd - at, " '%s'", path);
    }
    ASSERT(at < sizeof cmd);
    return test_run(cmd, out);
}

TEST(deploy_k8s_facts)
{
    if (!dt_have("python3 -c 'import yaml'")) {
        fprintf(stderr, "skipped: no python3 with PyYAML (Debian: python3-yaml; make deps installs it)\n");
        return;
    }
    dt_files_t f;
    dt_manifests(&f);
    char *out = NULL;
    int rc = dt_facts(&f, NULL, NULL, &out);
    if (rc != 0)
        fprintf(stderr, "%s", out ? out : "");
    ASSERT_EQ(rc, 0);
    ASSERT(out && strstr(out, "ok"));
    free(out);

    /* Each kind of fact, broken once, is refused with its reason. */
    const char *bad[][3] = {
        {"            - --token-file\n            - /run/radbake/token\n            - --threads",
         "            - --token\n            - /run/radbake/token\n            - --threads", "no flag --token"},
        {"\n  replicas: 1\n", "\n  replicas: 2\n", "replicas 2"},
        {"- /var/lib/radbake/radbake.db", "- /var/lib/radbake.db", "not on the claimed volume"},
        {"secretName: radbake-token", "secretName: radbake-tokens", "not defined"},
        {"- radbake:7733", "- radbake:7734", "want radbake:7733"},
        {"      targetPort: 7733", "      targetPort: 7734", "the coordinator listens on 7733"},
        {"\"/etc/radbake/secret/token\", \"/run/radbake/token\"", "\"/etc/radbake/secret/token\", \"/run/radbake/tok\"",
         "no init container copies"},
        {"runAsUser: 7733", "runAsUser: 999", "runAsUser 999"},
    };
    for (size_t k = 0; k < sizeof bad / sizeof bad[0]; k++) {
        out = NULL;
        rc = dt_facts(&f, bad[k][0], bad[k][1], &out);
        if (rc != 1 || !strstr(out, bad[k][2]))
            fprintf(stderr, "broken copy %zu (%s) not refused as expected:\n%s", k, bad[k][1], out ? out : "");
        ASSERT_EQ(rc, 1);
        ASSERT(strstr(out, bad[k][2]));
        free(out);
    }
    dt_free(&f);
}

/* Why the pods copy the token (deploy/k8s/radbake.yaml's init containers):
 * a Secret file made group-readable by fsGroup (0440) loads with a
 * warning; the init container's `install -m 400` copy loads quietly. */
TEST(deploy_k8s_token_copy_is_private)
{
    const char *tmp = test_tmpdir();
    char secret[4096], copy[4096], cmd[8192], *out = NULL;
    DT_FMT(secret, "%s/secret-token", tmp);
    DT_FMT(copy, "%s/token", tmp);
    dt_write(secret, "0123456789abcdef0123456789abcdef\n", 0440);
    /* port 1 of loopback: nothing listens, --once gives up at once */
    DT_FMT(cmd, "'%s' --once --quiet --server 127.0.0.1:1 --token-file '%s'", test_bin("radbake-worker"),
             secret);
    test_run(cmd, &out);
    ASSERT(out && strstr(out, "accessible to its group"));
    free(out);

    DT_FMT(cmd, "install -m 400 '%s' '%s'", secret, copy);
    ASSERT_EQ(test_run(cmd, NULL), 0);
    DT_FMT(cmd, "'%s' --once --quiet --server 127.0.0.1:1 --token-file '%s'", test_bin("radbake-worker"),
             copy);
    test_run(cmd, &out);
    ASSERT(out && strstr(out, "cannot connect") && !strstr(out, "accessible to"));
    free(out);
}

#define DT_SBATCH "deploy/slurm/radbake-workers.sbatch"

TEST(deploy_slurm_script_lints)
{
    char cmd[4096];
    DT_FMT(cmd, "bash -n '%s'", test_path(DT_SBATCH));
    ASSERT_EQ(test_run(cmd, NULL), 0);
    size_t n = 0;
    char *s = test_read_file(test_path(DT_SBATCH), &n);
    ASSERT(s);
    /* one worker per node; SIGTERM before the time limit */
    ASSERT(strstr(s, "\n#SBATCH --ntasks-per-node=1\n") && strstr(s, "\n#SBATCH --signal=TERM@"));
    free(s);
    if (!dt_have("command -v shellcheck")) {
        fprintf(stderr, "skipped: shellcheck (Debian: shellcheck; make deps installs it)\n");
        return;
    }
    char *out = NULL;
    DT_FMT(cmd, "shellcheck '%s'", test_path(DT_SBATCH));
    int rc = test_run(cmd, &out);
    if (rc != 0)
        fprintf(stderr, "%s", out ? out : "");
    ASSERT_EQ(rc, 0);
    free(out);
}

/* A fake srun that logs its arguments, then starts the command once per
 * node (SLURM_JOB_NUM_NODES of them, SLURMD_NODENAME set); a fake worker
 * that logs its node and arguments. */
static const char dt_fake_srun[] =
    "#!/bin/sh\n"
    "for a in \"$@\"; do echo \"$a\"; done > \"$FAKE_LOG/srun.args\"\n"
    "while [ $# -gt 0 ]; do case $1 in -*) shift ;; *) break ;; esac; done\n"
    "i=1\n"
    "while [ $i -le \"$SLURM_JOB_NUM_NODES\" ]; do SLURMD_NODENAME=node$i \"$@\" & i=$((i + 1)); done\n"
    "wait\n";
static const char dt_fake_worker[] =
    "#!/bin/sh\n"
    "echo \"$SLURMD_NODENAME $*\" > \"$FAKE_LOG/worker.$SLURMD_NODENAME\"\n";

/* Runs the sbatch script as Slurm would on a job of `nodes` nodes with
 * `cpus` cores per task (0: --cpus-per-task not given); returns its exit
 * status, *out its text. */
static int dt_sbatch(int nodes, int cpus, int with_server, char **out)
{
    const char *tmp = test_tmpdir();
    char dir[4096], path[8192], cmd[16384];
    DT_FMT(dir, "%s/fakebin", tmp);
    DT_FMT(cmd, "rm -rf '%s' '%s/log' && mkdir -p '%s' '%s/log'", dir, tmp, dir, tmp);
    ASSERT_EQ(test_run(cmd, NULL), 0);
    DT_FMT(path, "%s/srun", dir);
    dt_write(path, dt_fake_srun, 0755);
    DT_FMT(path, "%s/radbake-worker", dir);
    dt_write(path, dt_fake_worker, 0755);
    DT_FMT(path, "%s/token", tmp);
    dt_write(path, "0123456789abcdef0123456789abcdef\n", 0600);
    char cpu_env[64] = "";
    if (cpus > 0)
        DT_FMT(cpu_env, "SLURM_CPUS_PER_TASK=%d", cpus);
    char script[4096];
    dt_abs(script, test_path(DT_SBATCH));
    DT_FMT(cmd,
             "cd '%s' && env -u RADBAKE_WORKER -u SLURM_CPUS_PER_TASK -u RADBAKE_SERVER PATH='%s':\"$PATH\" "
             "FAKE_LOG='%s/log' SLURM_JOB_ID=42 SLURM_JOB_NUM_NODES=%d %s %s RADBAKE_TOKEN_FILE='%s/token' bash '%s'",
             tmp, dir, tmp, nodes, cpu_env, with_server ? "RADBAKE_SERVER=coord.invalid:7733" : "", tmp,
             script);
    return test_run(cmd, out);
}

TEST(deploy_slurm_one_worker_per_node)
{
    const char *tmp = test_tmpdir();
    char *out = NULL, path[4096];
    int rc = dt_sbatch(3, 6, 1, &out);
    if (rc != 0)
        fprintf(stderr, "%s", out ? out : "");
    ASSERT_EQ(rc, 0);
    free(out);

    size_t n = 0;
    DT_FMT(path, "%s/log/srun.args", tmp);
    char *args = test_read_file(path, &n);
    ASSERT(args);
    ASSERT(strstr(args, "--nodes=3\n") && strstr(args, "--ntasks=3\n") && strstr(args, "--ntasks-per-node=1\n"));
    ASSERT(strstr(args, "--cpus-per-task=6\n"));
    free(args);

    char *help = NULL, want[4096];
    char hcmd[4096];
    DT_FMT(hcmd, "'%s' --help", test_bin("radbake-worker"));
    test_run(hcmd, &help);
    ASSERT(help && strstr(help, "--server"));
    DT_FMT(want, "--server coord.invalid:7733 --token-file %s/token --threads 6", tmp);
    for (int i = 1; i <= 3; i++) {
        DT_FMT(path, "%s/log/worker.node%d", tmp, i);
        char *w = test_read_file(path, &n);
        if (!w)
            fprintf(stderr, "no worker started on node%d\n", i);
        ASSERT(w);
        if (!strstr(w, want))
            fprintf(stderr, "node%d ran: %s", i, w);
        ASSERT(strstr(w, want));
        /* every flag it passes is one radbake-worker --help names */
        for (char *t = strtok(w, " \n"); t; t = strtok(NULL, " \n")) {
            if (strncmp(t, "--", 2) != 0)
                continue;
            char flag[128];
            DT_FMT(flag, "%s ", t);
            if (!strstr(help, flag))
                fprintf(stderr, "radbake-worker --help has no %s\n", t);
            ASSERT(strstr(help, flag));
        }
        free(w);
    }
    DT_FMT(path, "%s/log/worker.node4", tmp);
    ASSERT(!test_read_file(path, &n));
    free(help);

    /* without --cpus-per-task: all cores, and srun is not given 0 */
    ASSERT_EQ(dt_sbatch(1, 0, 1, NULL), 0);
    DT_FMT(path, "%s/log/srun.args", tmp);
    args = test_read_file(path, &n);
    ASSERT(args && !strstr(args, "--cpus-per-task"));
    free(args);
    DT_FMT(path, "%s/log/worker.node1", tmp);
    char *w = test_read_file(path, &n);
    ASSERT(w && strstr(w, "--threads 0\n"));
    free(w);

    /* without RADBAKE_SERVER: refused before srun, saying what to set */
    out = NULL;
    ASSERT_EQ(dt_sbatch(2, 4, 0, &out), 2);
    ASSERT(out && strstr(out, "RADBAKE_SERVER"));
    free(out);
    DT_FMT(path, "%s/log/srun.args", tmp);
    ASSERT(!test_read_file(path, &n));
}
