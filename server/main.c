/*
 * main.c - radbake-server: argv into coord_opts_t, SIGTERM/SIGINT into
 * coord_stop, coord_run. Exit 0 after a graceful stop, 1 on failure, 2 on
 * a usage error.
 */
#include <errno.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "coord.h"
#include "wire.h"

static coord_t *volatile the_coord;
static volatile sig_atomic_t stop_early; /* a signal before the coordinator existed */

static void on_signal(int sig)
{
    (void)sig;
    coord_t *c = the_coord;
    if (c)
        coord_stop(c); /* uv_async_send: async-signal safe */
    else
        stop_early = 1;
}

static void usage(FILE *f)
{
    fprintf(f,
            "usage: radbake-server [--listen HOST:PORT] [--db FILE] [--token-file F] [--max-frame N]\n"
            "                      [--heartbeat-ms N] [--worker-timeout-ms N] [--iteration-timeout S]\n"
            "                      [--checkpoint-interval S] [--store-budget BYTES] [--max-job-bytes BYTES]\n"
            "                      [--retention-days D] [--prepare-timeout S] [--prepare-memory BYTES]\n"
            "                      [--verify F] [--reduce star|tree] [--quiet] [--help]\n"
            "\n"
            "  --listen HOST:PORT        address to listen on (default 127.0.0.1:7733; port 0: any)\n"
            "  --db FILE                 the job store (default radbake.db)\n"
            "  --token-file F            shared token (default $RADBAKE_TOKEN_FILE; none: loopback peers only)\n"
            "  --max-frame N             largest frame accepted, bytes (default 64 MiB)\n"
            "  --heartbeat-ms N          heartbeat period (default 1000)\n"
            "  --worker-timeout-ms N     drop a worker silent this long (default 5000)\n"
            "  --iteration-timeout S     drop a worker whose result is this late (default 600)\n"
            "  --checkpoint-interval S   at most one checkpoint every S seconds (default 0: adaptive,\n"
            "                            checkpoints kept under 10%% of the solve time)\n"
            "  --store-budget BYTES      the most the job store may hold (suffix K, M, G; default: no bound\n"
            "                            but the disk's): submits and outputs past it are refused\n"
            "  --max-job-bytes BYTES     the most one job's outputs may take together (default 4G)\n"
            "  --retention-days D        delete finished jobs D days after they finished (default: keep)\n"
            "  --prepare-timeout S       fail a job whose preparation (scene, BSP, PVS) takes longer\n"
            "                            (default 3600); a job may ask for less (submit --prepare-timeout)\n"
            "  --prepare-memory BYTES    the most a job's preparation may hold: scene, tree, PVS, patches\n"
            "                            (default: half the machine's memory); a job may ask for less\n"
            "  --verify F                compute a fraction F (0..1) of the shares again here and compare\n"
            "                            them bit for bit: a worker that differs is named and dropped;\n"
            "                            and the same fraction of the luxel parts (a part that differs is\n"
            "                            lit here)\n"
            "  --reduce star|tree        star (default): every worker sends its result here; tree: the\n"
            "                            workers add their results up in a binary tree over direct links\n"
            "                            (radbake-worker --peer-listen) and one sum comes here, so no\n"
            "                            process moves more than three results an iteration\n"
            "  --quiet                   no log lines\n");
}

/* BYTES with an optional K, M or G suffix (powers of 1024), 1 KiB..2^50. */
static int bytes_opt(const char *opt, const char *v, int64_t *out)
{
    rb_err_t err;
    if (rb_parse_size(opt, v, 1024, 0x1p50, out, &err) != 0) {
        fprintf(stderr, "radbake-server: %s\n", err.msg);
        return -1;
    }
    return 0;
}

static int num(const char *opt, const char *v, double lo, double hi, double *out)
{
    rb_err_t err;
    if (rb_parse_double(opt, v, lo, hi, out, &err) != 0) {
        fprintf(stderr, "radbake-server: %s\n", err.msg);
        return -1;
    }
    return 0;
}

int main(int argc, char **argv)
{
    coord_opts_t o = coord_opts_default();
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        double x;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) {
            usage(stdout);
            return 0;
        } else if (!strcmp(a, "--quiet")) {
            o.quiet = 1;
            continue;
        }
        if (!v) {
            fprintf(stderr, "radbake-server: %s: missing value (or unknown option)\n", a);
            usage(stderr);
            return 2;
        }
        i++;
        if (!strcmp(a, "--listen"))
            o.listen = v;
        else if (!strcmp(a, "--db"))
            o.db = v;
        else if (!strcmp(a, "--token-file"))
            o.token_file = v;
        else if (!strcmp(a, "--max-frame")) {
            if (num(a, v, WIRE_MIN_FRAME, WIRE_MAX_FRAME_LIMIT, &x) < 0)
                return 2;
            o.max_frame = (uint32_t)x;
        } else if (!strcmp(a, "--heartbeat-ms")) {
            if (num(a, v, 100, 3600000, &x) < 0)
                return 2;
            o.heartbeat_ms = (int)x;
        } else if (!strcmp(a, "--worker-timeout-ms")) {
            if (num(a, v, 100, 86400000, &x) < 0)
                return 2;
            o.worker_timeout_ms = (int)x;
        } else if (!strcmp(a, "--iteration-timeout")) {
            if (num(a, v, 0.001, 1e7, &x) < 0)
                return 2;
            o.iteration_timeout_s = x;
        } else if (!strcmp(a, "--store-budget")) {
            if (bytes_opt(a, v, &o.store_budget) < 0)
                return 2;
        } else if (!strcmp(a, "--max-job-bytes")) {
            if (bytes_opt(a, v, &o.job_bytes_max) < 0)
                return 2;
        } else if (!strcmp(a, "--reduce")) {
            if (!strcmp(v, "star") || !strcmp(v, "tree")) {
                o.reduce = !strcmp(v, "tree") ? COORD_REDUCE_TREE : COORD_REDUCE_STAR;
            } else {
                fprintf(stderr, "radbake-server: --reduce %s: want star or tree\n", v);
                return 2;
            }
        } else if (!strcmp(a, "--verify")) {
            if (num(a, v, 0, 1, &x) < 0)
                return 2;
            o.verify = x;
        } else if (!strcmp(a, "--prepare-timeout")) {
            if (num(a, v, 0.001, 1e7, &x) < 0)
                return 2;
            o.prepare_timeout_s = x;
        } else if (!strcmp(a, "--prepare-memory")) {
            if (bytes_opt(a, v, &o.prepare_memory) < 0)
                return 2;
            if (o.prepare_memory < (1 << 20)) {
                fprintf(stderr, "radbake-server: --prepare-memory %s: want at least 1M\n", v);
                return 2;
            }
        } else if (!strcmp(a, "--retention-days")) {
            if (num(a, v, 0.0001, 1e6, &x) < 0)
                return 2;
            o.retention_days = x;
        } else if (!strcmp(a, "--checkpoint-interval")) {
            if (num(a, v, 0, 1e7, &x) < 0)
                return 2;
            o.checkpoint_interval_s = x;
        } else {
            fprintf(stderr, "radbake-server: unknown option %s\n", a);
            usage(stderr);
            return 2;
        }
    }
    /* Handlers first: a SIGTERM while the store opens is not lost. */
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);
    rb_err_t err;
    coord_t *c = coord_new(&o, &err);
    if (!c) {
        fprintf(stderr, "radbake-server: %s\n", err.msg);
        return 1;
    }
    the_coord = c;
    if (stop_early)
        coord_stop(c);
    int rc = coord_run(c);
    the_coord = NULL;
    coord_free(c);
    return rc == 0 ? 0 : 1;
}
