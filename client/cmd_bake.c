/*
 * cmd_bake.c - `radbake bake SCENE -o OUTDIR`: the whole service on this
 * machine. An embedded coordinator (its database OUTDIR/radbake.db)
 * listens on an ephemeral loopback port and requires a token made for the
 * run (any local user can reach a loopback port), --workers local workers
 * connect to it with that token, and the bake is submitted, watched and fetched through the same
 * protocol and code paths as a LAN deployment; only the processes are
 * threads of this one.
 *
 * Ctrl-C during the solve asks the coordinator to stop after the current
 * iteration and write the outputs of the state reached: the designer
 * "breaks when it looks good enough". A second Ctrl-C exits at once,
 * leaving OUTDIR's outputs as they were (the job stays in the database).
 */
#include "bakeopts.h"
#include "cli.h"
#include "coord.h"
#include "remote.h"
#include "threads.h"
#include "worker.h"

#include <errno.h>
#include <fcntl.h>
#include <pthread.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

static volatile sig_atomic_t cmd_bake__interrupted;
static volatile int cmd_bake__stop;

/* The run's token and its directory, for the second Ctrl-C's exit (unlink
 * and rmdir are async-signal-safe). */
static char cmd_bake__tok[4300], cmd_bake__tdir[4200];

static void cmd_bake__on_sigint(int sig)
{
    (void)sig;
    if (cmd_bake__interrupted) {
        unlink(cmd_bake__tok);
        rmdir(cmd_bake__tdir);
        _exit(130);
    }
    cmd_bake__interrupted = 1;
    cmd_bake__stop = 1;
}

/* Before the solve and after it, Ctrl-C (or a TERM) exits at once, the
 * run's token removed. */
static void cmd_bake__on_exit_signal(int sig)
{
    unlink(cmd_bake__tok);
    rmdir(cmd_bake__tdir);
    _exit(128 + sig);
}

/* OUTDIR exists (created if missing, one level) and is writable. */
static int cmd_bake__check_outdir(const char *dir)
{
    struct stat st;
    if (stat(dir, &st) != 0) {
        if (errno != ENOENT || mkdir(dir, 0777) != 0) {
            fprintf(stderr, "radbake: cannot create output directory %s: %s\n", dir, strerror(errno));
            return -1;
        }
    } else if (!S_ISDIR(st.st_mode)) {
        fprintf(stderr, "radbake: output %s exists and is not a directory\n", dir);
        return -1;
    }
    if (access(dir, W_OK | X_OK) != 0) {
        fprintf(stderr, "radbake: output directory %s is not writable: %s\n", dir, strerror(errno));
        return -1;
    }
    return 0;
}

static void *cmd_bake__coord_main(void *ud)
{
    coord_run(ud);
    return NULL;
}

static void *cmd_bake__worker_main(void *ud)
{
    worker_run(ud);
    return NULL;
}

/* Jobs an earlier, interrupted bake left unfinished in OUTDIR's database
 * would run before ours: cancel them (their checkpoints stay). */
static int cmd_bake__cancel_leftovers(wire_conn_t *c, int quiet)
{
    wire_msg_t req = {.type = WIRE_LIST}, rep;
    int rc = remote_request(c, &req, &rep);
    if (rc)
        return rc;
    for (int i = 0; rc == 0 && i < rep.job_list.n; i++) {
        const wire_job_info_t *ji = &rep.job_list.jobs[i];
        if (ji->state > WIRE_JOB_STOPPING)
            continue;
        wire_msg_t cr = {.type = WIRE_CANCEL, .job_id = ji->job_id}, crep;
        rc = remote_request(c, &cr, &crep);
        if (rc == 0) {
            if (!quiet)
                fprintf(stderr, "bake: cancelled job %llu an earlier bake left unfinished in this directory\n",
                        (unsigned long long)ji->job_id);
            wire_msg_clear(&crep);
        }
    }
    wire_msg_clear(&rep);
    return rc;
}

/* A token for this run only, in a private directory (0700, the file 0600):
 * the embedded coordinator listens on loopback, where any local user could
 * reach an open port, so it requires this token of its own workers and
 * client and of nobody else. path gets the file; dir is removed after. */
static int cmd_bake__token(char *dir, size_t dcap, char *path, size_t pcap)
{
    const char *tmp = getenv("TMPDIR");
    snprintf(dir, dcap, "%s/radbake-XXXXXX", tmp && *tmp ? tmp : "/tmp");
    if (!mkdtemp(dir)) {
        fprintf(stderr, "radbake: cannot make a private directory for the run's token in %s: %s\n",
                tmp && *tmp ? tmp : "/tmp", strerror(errno));
        return CLI_EXIT_FAIL;
    }
    snprintf(path, pcap, "%s/token", dir);
    uint8_t key[WIRE_NONCE_BYTES];
    char hex[2 * WIRE_NONCE_BYTES + 2];
    if (wire_nonce(key) != 0) {
        fprintf(stderr, "radbake: no random bytes for the run's token\n");
        rmdir(dir);
        return CLI_EXIT_FAIL;
    }
    for (int i = 0; i < WIRE_NONCE_BYTES; i++)
        snprintf(hex + 2 * i, 3, "%02x", key[i]);
    hex[2 * WIRE_NONCE_BYTES] = '\n';
    int fd = open(path, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0600);
    int ok = fd >= 0 && write(fd, hex, 2 * WIRE_NONCE_BYTES + 1) == 2 * WIRE_NONCE_BYTES + 1;
    if (fd >= 0)
        close(fd);
    memset(key, 0, sizeof key);
    memset(hex, 0, sizeof hex);
    if (!ok) {
        fprintf(stderr, "radbake: cannot write the run's token %s\n", path);
        unlink(path);
        rmdir(dir);
        return CLI_EXIT_FAIL;
    }
    return 0;
}

static int cmd_bake__run(const bakeopts_t *o, const bakeopts_file_t *f)
{
    rb_err_t err = {{0}};
    char db[4200], addr[64], *tdir = cmd_bake__tdir, *tok = cmd_bake__tok;
    snprintf(db, sizeof db, "%s/radbake.db", o->outdir);
    struct sigaction ex, old_int, old_term;
    memset(&ex, 0, sizeof ex);
    ex.sa_handler = cmd_bake__on_exit_signal;
    sigaction(SIGINT, &ex, &old_int);
    sigaction(SIGTERM, &ex, &old_term);
    if (cmd_bake__token(tdir, sizeof cmd_bake__tdir, tok, sizeof cmd_bake__tok) != 0) {
        sigaction(SIGINT, &old_int, NULL);
        sigaction(SIGTERM, &old_term, NULL);
        return CLI_EXIT_FAIL;
    }
    coord_opts_t co = coord_opts_default();
    co.listen = "127.0.0.1:0";
    co.db = db;
    co.quiet = 1;
    co.token_file = tok;
    /* this machine's own coordinator: the budgets asked for are its limits */
    co.prepare_timeout_s = o->prepare_timeout;
    co.prepare_memory = o->prepare_memory;
    co.reduce = o->reduce_tree ? COORD_REDUCE_TREE : COORD_REDUCE_STAR;
    coord_t *coord = coord_new(&co, &err);
    if (!coord) {
        fprintf(stderr, "radbake: %s\n", err.msg);
        unlink(tok);
        rmdir(tdir);
        sigaction(SIGINT, &old_int, NULL);
        sigaction(SIGTERM, &old_term, NULL);
        return CLI_EXIT_FAIL;
    }
    pthread_t ct;
    if (pthread_create(&ct, NULL, cmd_bake__coord_main, coord) != 0) {
        coord_free(coord);
        fprintf(stderr, "radbake: cannot start the coordinator thread\n");
        unlink(tok);
        rmdir(tdir);
        sigaction(SIGINT, &old_int, NULL);
        sigaction(SIGTERM, &old_term, NULL);
        return CLI_EXIT_FAIL;
    }
    snprintf(addr, sizeof addr, "127.0.0.1:%d", coord_port(coord));

    int nw = o->workers > 0 ? o->workers : threads_count(0);
    int per = o->rad.threads > 0 ? o->rad.threads : RB_MAX(1, threads_count(0) / nw);
    worker_t **w = calloc((size_t)nw, sizeof *w);
    pthread_t *wt = calloc((size_t)nw, sizeof *wt);
    int started = 0;
    for (int i = 0; i < nw; i++) {
        worker_opts_t wo = worker_opts_default();
        char name[64];
        snprintf(name, sizeof name, "local-%d", i + 1);
        wo.server = addr;
        wo.name = name;
        wo.threads = per;
        wo.reconnect = 0;
        wo.quiet = 1;
        wo.token_file = tok;
        wo.peer_listen = "127.0.0.1:0";
        wo.no_peer = !o->reduce_tree;
        w[i] = worker_new(&wo);
        if (!w[i] || pthread_create(&wt[i], NULL, cmd_bake__worker_main, w[i]) != 0) {
            worker_free(w[i]);
            w[i] = NULL;
            break;
        }
        started++;
    }

    int rc = started == nw ? 0 : CLI_EXIT_FAIL;
    if (rc)
        fprintf(stderr, "radbake: cannot start %d local workers\n", nw);
    wire_conn_t *c = rc == 0 ? remote_connect(addr, tok) : NULL;
    if (rc == 0 && !c)
        rc = CLI_EXIT_FAIL;
    if (rc == 0)
        rc = cmd_bake__cancel_leftovers(c, o->quiet);
    if (rc == 0) {
        scene_light_t *lights = calloc((size_t)o->nlights + 1, sizeof *lights);
        wire_msg_t m, rep;
        bakeopts_submit_msg(o, f, lights, &m);
        rc = remote_request(c, &m, &rep);
        free(lights);
        if (rc == 0) {
            uint64_t id = rep.job_info.job_id;
            wire_msg_clear(&rep);
            if (!o->quiet)
                fprintf(stderr, "bake: %s on %d local workers x %d threads (job %llu in %s)\n", f->name, nw, per,
                        (unsigned long long)id, db);
            struct sigaction sa, old;
            memset(&sa, 0, sizeof sa);
            sa.sa_handler = cmd_bake__on_sigint;
            sigaction(SIGINT, &sa, &old);
            wire_job_info_t last;
            rc = remote_watch(c, id, o->quiet, &cmd_bake__stop, &last);
            sigaction(SIGINT, &old, NULL);
            if (rc == 0)
                rc = remote_fetch(c, id, NULL, o->outdir, 0, 1);
            if (rc == 0 && !o->quiet && f->format == JOB_FORMAT_BSP)
                fprintf(stderr, "bake: wrote %s/{%s, %sreport.json}\n", o->outdir, f->name,
                        o->no_lit ? "" : "its .lit, ");
            else if (rc == 0 && !o->quiet)
                fprintf(stderr, "bake: wrote %s/{patches.csv,%sreport.json}\n", o->outdir,
                        o->lighting == BAKE_LIGHTING_NONE
                            ? ""
                            : "lightmap.hdr,lightmap.png,scene.obj,scene.mtl,scene.glb,preview.png,");
        }
    }
    wire_conn_close(c);
    for (int i = 0; i < started; i++)
        worker_stop(w[i]);
    for (int i = 0; i < started; i++) {
        pthread_join(wt[i], NULL);
        worker_free(w[i]);
    }
    coord_stop(coord);
    pthread_join(ct, NULL);
    coord_free(coord);
    unlink(tok);
    rmdir(tdir);
    sigaction(SIGINT, &old_int, NULL);
    sigaction(SIGTERM, &old_term, NULL);
    free(w);
    free(wt);
    return rc;
}

int cmd_bake(int argc, char **argv)
{
    bakeopts_t o;
    bakeopts_file_t f;
    int rc = bakeopts_begin(BAKEOPTS_CMD_BAKE, argc, argv, &o);
    if (rc >= 0)
        return rc;
    if (cmd_bake__check_outdir(o.outdir) != 0) {
        bakeopts_end(&o, NULL);
        return CLI_EXIT_FAIL;
    }
    if ((rc = bakeopts_load(&o, &f)) >= 0)
        return rc;
    rc = cmd_bake__run(&o, &f);
    bakeopts_end(&o, &f);
    return rc;
}
