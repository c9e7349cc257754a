/*
 * main.c - radbake-worker: argv, signals and the exit status around the
 * worker library (worker.h). Exit 0 after SIGTERM/SIGINT (a clean stop) or,
 * with --once, when the server closes the connection cleanly; 1 on a failure
 * (cannot connect, refused, connection lost);
 * 2 on a usage error.
 */
#include "worker.h"

#include <errno.h>
#include <limits.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rb.h"
#include "wire.h"
#include "wire_conn.h"

/* The one global: the worker the signal handler stops. */
static worker_t *volatile g_worker;

static void on_signal(int sig)
{
    (void)sig;
    worker_t *w = g_worker;
    if (w)
        worker_stop(w);
}

static void usage(FILE *f)
{
    fprintf(f,
            "usage: radbake-worker [--server HOST:PORT] [--threads N] [--name NAME] [--token-file F]\n"
            "                      [--peer-listen HOST:PORT] [--no-peer] [--once] [--quiet] [--help]\n"
            "\n"
            "  --server HOST:PORT  the coordinator (default $RADBAKE_SERVER, else %s)\n"
            "  --threads N         threads for shooting and vis (default: all cores)\n"
            "  --name NAME         the name the coordinator shows (default: hostname-pid)\n"
            "  --token-file F      the shared token (default $RADBAKE_TOKEN_FILE; none: loopback only)\n"
            "  --peer-listen HOST:PORT  where to take the partial sums of reduction-tree children\n"
            "                      (radbake-server --reduce tree; default: every address, any free port)\n"
            "  --no-peer           no such listener: this worker's results go to the coordinator only\n"
            "  --once              exit when the connection ends instead of reconnecting\n"
            "  --quiet             log errors only\n"
            "\n"
            "Stops cleanly on SIGTERM or SIGINT.\n",
            WIRE_DEFAULT_SERVER);
}

int main(int argc, char **argv)
{
    worker_opts_t o = worker_opts_default();
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) {
            usage(stdout);
            return 0;
        } else if (!strcmp(a, "--once")) {
            o.reconnect = 0;
        } else if (!strcmp(a, "--quiet")) {
            o.quiet = 1;
        } else if (!strcmp(a, "--no-peer")) {
            o.no_peer = 1;
        } else if (!strcmp(a, "--server") || !strcmp(a, "--threads") || !strcmp(a, "--name") ||
                   !strcmp(a, "--token-file") || !strcmp(a, "--peer-listen")) {
            if (!v) {
                fprintf(stderr, "radbake-worker: %s needs a value\n", a);
                return 2;
            }
            i++;
            if (!strcmp(a, "--server")) {
                char host[256];
                int port;
                rb_err_t err;
                if (wire_parse_hostport(v, host, sizeof host, &port, &err) != 0) {
                    fprintf(stderr, "radbake-worker: --server: %s\n", err.msg);
                    return 2;
                }
                o.server = v;
            } else if (!strcmp(a, "--threads")) {
                rb_err_t err;
                long long n;
                if (rb_parse_int(a, v, 0, WIRE_MAX_THREADS, &n, &err) != 0) {
                    fprintf(stderr, "radbake-worker: %s (0: all cores)\n", err.msg);
                    return 2;
                }
                o.threads = (int)n;
            } else if (!strcmp(a, "--name")) {
                o.name = v;
            } else if (!strcmp(a, "--peer-listen")) {
                /* the address itself is checked when it is bound (worker_new) */
                if (!strchr(v, ':')) {
                    fprintf(stderr, "radbake-worker: --peer-listen %s: want HOST:PORT\n", v);
                    return 2;
                }
                o.peer_listen = v;
            } else {
                o.token_file = v;
            }
        } else {
            fprintf(stderr, "radbake-worker: unknown option '%s'\n", a);
            usage(stderr);
            return 2;
        }
    }
    /* Check the name the Hello will carry before going anywhere. */
    if (o.name) {
        wire_msg_t h = {.type = WIRE_HELLO, .hello = {.role = WIRE_ROLE_WORKER, .threads = 1}};
        rb_err_t err;
        snprintf(h.hello.name, sizeof h.hello.name, "%s", o.name);
        if (strlen(o.name) > WIRE_MAX_NAME || wire_check(&h, NULL, &err) != 0) {
            fprintf(stderr, "radbake-worker: --name '%s': want 1..%d printable ASCII bytes\n", o.name, WIRE_MAX_NAME);
            return 2;
        }
    }
    worker_t *w = worker_new(&o);
    if (!w)
        return 2;
    g_worker = w;
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    sa.sa_handler = SIG_IGN;
    sigaction(SIGPIPE, &sa, NULL);
    int rc = worker_run(w);
    g_worker = NULL;
    worker_free(w);
    return rc == 0 ? 0 : 1;
}
