/*
 * remote.c - the commands that talk to a radbake-server: submit, status,
 * list, workers, watch, fetch, preview, stop, cancel, resume.
 *
 * Every command takes --server HOST:PORT (else $RADBAKE_SERVER, else
 * 127.0.0.1:7733), --token-file F (else $RADBAKE_TOKEN_FILE), --json
 * where it reports, --help. Exit status: 0 ok, 1 failure (the server
 * refused, the job failed, the server is unreachable), 2 usage.
 */
#include "remote.h"

#include "bake.h"
#include "bakeopts.h"
#include "cli.h"
#include "json.h"
#include "outfile.h"

#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#define REMOTE_REPLY_MS 30000   /* a reply to a request */
#define REMOTE_FETCH_MS 300000  /* a chunk: the server may be rendering a preview */
#define REMOTE_FETCH_MAX_FILES 16 /* a job has 9 outputs at most (a compiled level: its .bsp and .lit) */
#define REMOTE_POLL_MS 250

static const char *const remote__states[] = {"?", "queued", "preparing", "running", "stopping",
                                             "done", "stopped", "cancelled", "failed"};

const char *remote_state_name(wire_job_state_t s)
{
    return (int)s >= 1 && (int)s <= WIRE_JOB_FAILED ? remote__states[s] : "?";
}

wire_conn_t *remote_connect(const char *server, const char *token_file)
{
    wire_conn_opts_t o = wire_conn_opts_default(WIRE_ROLE_CLIENT);
    o.server = wire_server_addr(server);
    o.token_file = token_file;
    rb_err_t err = {{0}}, warn = {{0}};
    o.warn = &warn;
    wire_conn_t *c = wire_conn_open(&o, &err);
    if (warn.msg[0]) /* as the server warns: a token others can read is anyone's */
        fprintf(stderr, "radbake: warning: %s\n", warn.msg);
    if (!c)
        fprintf(stderr, "radbake: %s\n", err.msg);
    return c;
}

int remote_request(wire_conn_t *c, const wire_msg_t *req, wire_msg_t *reply)
{
    rb_err_t err = {{0}};
    memset(reply, 0, sizeof *reply);
    if (wire_conn_send(c, req, NULL, &err) != 0 || wire_conn_recv(c, NULL, REMOTE_REPLY_MS, reply, &err) != 0) {
        fprintf(stderr, "radbake: %s\n", err.msg);
        return CLI_EXIT_FAIL;
    }
    if (reply->type == WIRE_ERROR) {
        fprintf(stderr, "radbake: server: %s\n", reply->error.text[0] ? reply->error.text : "request refused");
        wire_msg_clear(reply);
        return CLI_EXIT_FAIL;
    }
    return 0;
}

/* ---- printing -------------------------------------------------------------- */

static void remote__job_json(json_t *j, const wire_job_info_t *ji)
{
    json_int(j, "id", (long long)ji->job_id);
    json_str(j, "state", remote_state_name(ji->state));
    json_str(j, "scene", ji->scene_name);
    json_int(j, "iteration", ji->iteration);
    json_num(j, "residual", ji->residual);
    json_num(j, "threshold", ji->threshold);
    json_int(j, "patches", ji->patches);
    json_int(j, "workers", ji->workers);
    json_int(j, "rays", (long long)ji->rays);
    json_int(j, "submitted_unix", (long long)ji->submitted_unix);
    json_str(j, "text", ji->text);
}

static void remote__print_job(const wire_job_info_t *ji, int as_json)
{
    if (as_json) {
        json_t j;
        json_begin(&j, stdout);
        remote__job_json(&j, ji);
        json_end(&j);
        return;
    }
    printf("job %llu: %s, %s, iteration %d, residual %.3e, %d patches, %d workers, %.3g Mrays%s%s\n",
           (unsigned long long)ji->job_id, remote_state_name(ji->state), ji->scene_name, ji->iteration, ji->residual,
           ji->patches, ji->workers, (double)ji->rays * 1e-6, ji->text[0] ? ": " : "", ji->text);
}

/* ---- watching ----------------------------------------------------------------- */

static int remote__ended(wire_job_state_t s)
{
    return s == WIRE_JOB_DONE || s == WIRE_JOB_STOPPED || s == WIRE_JOB_CANCELLED || s == WIRE_JOB_FAILED;
}

int remote_watch(wire_conn_t *c, uint64_t job, int quiet, volatile int *stop_flag, wire_job_info_t *last)
{
    int tty = isatty(STDERR_FILENO), stop_sent = 0, shown = 0;
    double t_prev = rb_now(), t_print = 0, rate = 0;
    uint64_t rays_prev = 0;
    /* ETA: the residual falls roughly geometrically; its logarithm is
     * extrapolated from the first running sample to now. */
    double r0 = 0, t0 = 0;
    for (;;) {
        wire_msg_t req = {.type = WIRE_STATUS, .job_id = job}, rep;
        if (stop_flag && *stop_flag && !stop_sent) {
            req.type = WIRE_STOP;
            stop_sent = 1;
        }
        int rc = remote_request(c, &req, &rep);
        if (rc)
            return rc;
        if (rep.type != WIRE_JOB_INFO) {
            fprintf(stderr, "radbake: unexpected %s reply\n", wire_type_name(rep.type));
            wire_msg_clear(&rep);
            return CLI_EXIT_FAIL;
        }
        wire_job_info_t ji = rep.job_info;
        wire_msg_clear(&rep);
        if (last)
            *last = ji;
        double now = rb_now();
        if (ji.rays >= rays_prev && now > t_prev) {
            double r = (double)(ji.rays - rays_prev) / (now - t_prev);
            rate = rays_prev ? 0.5 * rate + 0.5 * r : r;
        }
        rays_prev = ji.rays;
        t_prev = now;
        if (ji.state == WIRE_JOB_RUNNING && ji.residual > 0 && r0 == 0) {
            r0 = ji.residual;
            t0 = now;
        }
        if (remote__ended(ji.state)) {
            if (shown && tty)
                fprintf(stderr, "\r\033[K");
            if (!quiet || ji.state == WIRE_JOB_FAILED || ji.state == WIRE_JOB_CANCELLED)
                fprintf(stderr, "job %llu %s: %d iterations, residual %.3e, %.3g Mrays%s%s\n",
                        (unsigned long long)job, remote_state_name(ji.state), ji.iteration, ji.residual,
                        (double)ji.rays * 1e-6, ji.text[0] ? ": " : "", ji.text);
            return ji.state == WIRE_JOB_DONE || ji.state == WIRE_JOB_STOPPED ? 0 : CLI_EXIT_FAIL;
        }
        if (!quiet && (tty || now - t_print >= 5)) {
            char eta[32] = "?";
            if (r0 > 0 && ji.residual > 0 && ji.residual < r0 && ji.threshold > 0 && now > t0) {
                double left = log(ji.residual / ji.threshold) / (log(r0 / ji.residual) / (now - t0));
                snprintf(eta, sizeof eta, "%.0f s", left > 0 ? left : 0);
            }
            /* The bar: how far the residual has come, in log scale, from
             * its first value to the threshold. */
            char bar[21];
            double frac = 0;
            if (r0 > 0 && ji.threshold > 0 && ji.residual > 0 && r0 > ji.threshold)
                frac = fmin(1, fmax(0, log(r0 / ji.residual) / log(r0 / ji.threshold)));
            int fill = (int)(frac * 20 + 0.5);
            for (int i = 0; i < 20; i++)
                bar[i] = i < fill ? '#' : '.';
            bar[20] = 0;
            fprintf(stderr, "%sjob %llu %-9s [%s] iteration %d  residual %.3e  %.2f Mrays/s  ETA %s  %d workers%s%s%s",
                    tty ? "\r" : "", (unsigned long long)job, remote_state_name(ji.state), bar, ji.iteration,
                    ji.residual, rate * 1e-6, eta, ji.workers, ji.text[0] ? "  " : "", ji.text,
                    tty ? "\033[K" : "\n");
            fflush(stderr);
            shown = 1;
            t_print = now;
        }
        struct timespec ts = {0, REMOTE_POLL_MS * 1000000L};
        nanosleep(&ts, NULL);
    }
}

/* ---- fetching -------------------------------------------------------------------- */

int remote_fetch(wire_conn_t *c, uint64_t job, const char *file, const char *dir, int to_file, int quiet)
{
    rb_err_t err = {{0}};
    wire_msg_t req = {.type = WIRE_FETCH};
    req.fetch.job_id = job;
    snprintf(req.fetch.file, sizeof req.fetch.file, "%s", file ? file : "");
    if (wire_conn_send(c, &req, NULL, &err) != 0) {
        fprintf(stderr, "radbake: %s\n", err.msg);
        return CLI_EXIT_FAIL;
    }
    outfile_t of = {0};
    char cur[WIRE_MAX_NAME + 1] = "";
    uint64_t have = 0, total = 0;
    int nfiles = 0, rc = 0;
    for (;;) {
        wire_msg_t m;
        if (wire_conn_recv(c, NULL, REMOTE_FETCH_MS, &m, &err) != 0) {
            fprintf(stderr, "radbake: %s\n", err.msg);
            rc = CLI_EXIT_FAIL;
            break;
        }
        if (m.type == WIRE_ERROR) {
            fprintf(stderr, "radbake: server: %s\n", m.error.text);
            wire_msg_clear(&m);
            rc = CLI_EXIT_FAIL;
            break;
        }
        if (m.type != WIRE_FETCH_CHUNK || m.fetch_chunk.job_id != job) {
            fprintf(stderr, "radbake: unexpected %s during a fetch\n", wire_type_name(m.type));
            wire_msg_clear(&m);
            rc = CLI_EXIT_FAIL;
            break;
        }
        const wire_fetch_chunk_t *ch = &m.fetch_chunk;
        if (!of.f) {
            /* A new file: it starts at 0, is the one asked for (if one was). */
            if (ch->offset != 0 || (file && file[0] && strcmp(file, ch->file) != 0)) {
                fprintf(stderr, "radbake: bad fetch stream (file %s at offset %llu)\n", ch->file,
                        (unsigned long long)ch->offset);
                wire_msg_clear(&m);
                rc = CLI_EXIT_FAIL;
                break;
            }
            /* The server names the file and its size: only a job's
             * outputs, within a bound, are written (the server may be
             * anyone's). */
            if (!bake_output_name_ok(ch->file)) {
                fprintf(stderr, "radbake: the server sent a file named '%s', which is not a job's output: refused\n",
                        ch->file);
                wire_msg_clear(&m);
                rc = CLI_EXIT_FAIL;
                break;
            }
            if (nfiles >= REMOTE_FETCH_MAX_FILES) {
                fprintf(stderr, "radbake: the server sent more than %d files: refused\n", REMOTE_FETCH_MAX_FILES);
                wire_msg_clear(&m);
                rc = CLI_EXIT_FAIL;
                break;
            }
            if (ch->total_size > BAKE_OUTPUT_MAX_BYTES) {
                fprintf(stderr, "radbake: the server announced %s as %llu bytes, over the %llu-byte bound: refused\n",
                        ch->file, (unsigned long long)ch->total_size, (unsigned long long)BAKE_OUTPUT_MAX_BYTES);
                wire_msg_clear(&m);
                rc = CLI_EXIT_FAIL;
                break;
            }
            char path[4096 + 128];
            if (to_file)
                snprintf(path, sizeof path, "%s", dir);
            else
                snprintf(path, sizeof path, "%s/%s", dir, ch->file);
            if (outfile_open(&of, path, &err) != 0) {
                fprintf(stderr, "radbake: %s\n", err.msg);
                wire_msg_clear(&m);
                rc = CLI_EXIT_FAIL;
                break;
            }
            snprintf(cur, sizeof cur, "%s", ch->file);
            have = 0;
            total = ch->total_size;
        }
        if (strcmp(cur, ch->file) != 0 || ch->offset != have || ch->total_size != total || ch->len > total - have) {
            fprintf(stderr, "radbake: bad fetch stream (%s at %llu, expected %s at %llu)\n", ch->file,
                    (unsigned long long)ch->offset, cur, (unsigned long long)have);
            wire_msg_clear(&m);
            rc = CLI_EXIT_FAIL;
            break;
        }
        if (ch->len && fwrite(ch->data, 1, ch->len, of.f) != ch->len) {
            fprintf(stderr, "radbake: %s: write failed\n", of.path);
            wire_msg_clear(&m);
            rc = CLI_EXIT_FAIL;
            break;
        }
        have += ch->len;
        int eof = ch->eof || ch->done, done = ch->done;
        wire_msg_clear(&m);
        if (eof) {
            if (have != total) {
                fprintf(stderr, "radbake: %s: %llu of %llu bytes\n", cur, (unsigned long long)have,
                        (unsigned long long)total);
                rc = CLI_EXIT_FAIL;
                break;
            }
            if (outfile_commit(&of, &err) != 0) {
                fprintf(stderr, "radbake: %s\n", err.msg);
                rc = CLI_EXIT_FAIL;
                memset(&of, 0, sizeof of);
                break;
            }
            memset(&of, 0, sizeof of);
            nfiles++;
            if (!quiet)
                fprintf(stderr, "fetched %s (%llu bytes)\n", cur, (unsigned long long)total);
        }
        if (done)
            break;
    }
    if (of.f)
        outfile_abort(&of);
    if (rc == 0 && nfiles == 0) {
        fprintf(stderr, "radbake: job %llu has no files to fetch\n", (unsigned long long)job);
        rc = CLI_EXIT_FAIL;
    }
    return rc;
}

/* ---- the commands ------------------------------------------------------------------ */

typedef struct remote_args {
    const char *server, *token_file, *out, *file;
    int json, quiet, wait, has_job, max_iterations;
    double threshold;
    uint64_t job;
} remote_args_t;

enum { RA_JOB = 1, RA_JSON = 2, RA_OUT = 4, RA_RESUME = 8, RA_WAIT = 16, RA_FILE = 32, RA_JOB_OPTIONAL = 64 };

static void remote__usage(const char *cmd, int flags, FILE *f)
{
    fprintf(f, "usage: radbake %s%s%s [--server HOST:PORT] [--token-file F]%s%s%s%s\n", cmd,
            flags & RA_JOB_OPTIONAL ? " [JOB]" : flags & RA_JOB ? " JOB" : "", flags & RA_OUT ? " -o OUT" : "",
            flags & RA_JSON ? " [--json]" : "", flags & RA_FILE ? " [--file NAME]" : "",
            flags & RA_RESUME ? " [--threshold T] [--max-iterations N]" : "", flags & RA_WAIT ? " [--wait]" : "");
    fprintf(f, "  --server defaults to $RADBAKE_SERVER, else %s; --token-file to $RADBAKE_TOKEN_FILE\n",
            WIRE_DEFAULT_SERVER);
}

static int remote__parse_job(const char *s, uint64_t *out)
{
    rb_err_t err;
    long long v;
    if (rb_parse_int("job id", s, 1, INT64_MAX, &v, &err) != 0) {
        fprintf(stderr, "radbake: '%s' is not a job id (a positive integer)\n", s);
        return -1;
    }
    *out = (uint64_t)v;
    return 0;
}

/* Returns 0, CLI_HELP_SHOWN after --help (printed to stdout), or -1 after
 * printing a usage error. */
static int remote__parse(const char *cmd, int flags, int argc, char **argv, remote_args_t *a)
{
    enum { O_SERVER = 256, O_TOKEN, O_JSON, O_THR, O_MAXIT, O_WAIT, O_FILE, O_QUIET, O_HELP };
    static const struct option opts[] = {
        {"server", required_argument, NULL, O_SERVER}, {"token-file", required_argument, NULL, O_TOKEN},
        {"json", no_argument, NULL, O_JSON},           {"threshold", required_argument, NULL, O_THR},
        {"max-iterations", required_argument, NULL, O_MAXIT}, {"wait", no_argument, NULL, O_WAIT},
        {"file", required_argument, NULL, O_FILE},     {"quiet", no_argument, NULL, O_QUIET},
        {"help", no_argument, NULL, O_HELP},           {NULL, 0, NULL, 0},
    };
    memset(a, 0, sizeof *a);
    optind = 1;
    opterr = 0;
    int c;
    while ((c = getopt_long(argc, argv, "o:h", opts, NULL)) != -1) {
        int ok = 1;
        switch (c) {
        case O_SERVER: a->server = optarg; break;
        case O_TOKEN: a->token_file = optarg; break;
        case O_QUIET: a->quiet = 1; break;
        case O_JSON: ok = flags & RA_JSON; a->json = 1; break;
        case 'o': ok = flags & RA_OUT; a->out = optarg; break;
        case O_FILE: ok = flags & RA_FILE; a->file = optarg; break;
        case O_WAIT: ok = flags & RA_WAIT; a->wait = 1; break;
        case O_THR:
            ok = flags & RA_RESUME;
            if (ok && cli_parse_double("--threshold", optarg, 1e-12, 1, &a->threshold) != 0)
                return -1;
            break;
        case O_MAXIT:
            ok = flags & RA_RESUME;
            if (ok && cli_parse_int("--max-iterations", optarg, 1, WIRE_MAX_ITERATION, &a->max_iterations) != 0)
                return -1;
            break;
        case O_HELP:
        case 'h':
            remote__usage(cmd, flags, stdout);
            return CLI_HELP_SHOWN;
        default:
            ok = 0;
        }
        if (!ok) {
            fprintf(stderr, "radbake %s: unknown or incomplete option '%s'\n", cmd, argv[optind - 1]);
            return -1;
        }
    }
    int want = flags & (RA_JOB | RA_JOB_OPTIONAL) ? 1 : 0;
    if (argc - optind > want || (flags & RA_JOB && argc - optind != 1)) {
        fprintf(stderr, "radbake %s: want %s\n", cmd, flags & RA_JOB ? "one JOB id" : "no arguments");
        return -1;
    }
    if (argc - optind == 1) {
        if (remote__parse_job(argv[optind], &a->job) != 0)
            return -1;
        a->has_job = 1;
    }
    if (flags & RA_OUT && !a->out) {
        fprintf(stderr, "radbake %s: -o is required\n", cmd);
        return -1;
    }
    return 0;
}

/* Parse, connect, send one JobRef-style request, print the JobInfo. */
static int remote__job_cmd(const char *cmd, wire_type_t type, int flags, int argc, char **argv)
{
    remote_args_t a;
    int prc = remote__parse(cmd, flags, argc, argv, &a);
    if (prc == CLI_HELP_SHOWN)
        return 0;
    if (prc != 0) {
        remote__usage(cmd, flags, stderr);
        return CLI_EXIT_USAGE;
    }
    wire_conn_t *c = remote_connect(a.server, a.token_file);
    if (!c)
        return CLI_EXIT_FAIL;
    wire_msg_t req = {.type = type, .job_id = a.job}, rep;
    if (type == WIRE_RESUME) {
        req.ref_threshold = a.threshold;
        req.ref_max_iterations = a.max_iterations;
    }
    int rc = remote_request(c, &req, &rep);
    if (rc == 0) {
        if (rep.type == WIRE_JOB_INFO) {
            remote__print_job(&rep.job_info, a.json);
        } else {
            fprintf(stderr, "radbake: unexpected %s reply\n", wire_type_name(rep.type));
            rc = CLI_EXIT_FAIL;
        }
        wire_msg_clear(&rep);
    }
    if (rc == 0 && a.wait)
        rc = remote_watch(c, a.job, a.quiet, NULL, NULL);
    wire_conn_close(c);
    return rc;
}

static int remote__list(int argc, char **argv, const char *cmd)
{
    remote_args_t a;
    int prc = remote__parse(cmd, RA_JSON, argc, argv, &a);
    if (prc == CLI_HELP_SHOWN)
        return 0;
    if (prc != 0) {
        remote__usage(cmd, RA_JSON, stderr);
        return CLI_EXIT_USAGE;
    }
    wire_conn_t *c = remote_connect(a.server, a.token_file);
    if (!c)
        return CLI_EXIT_FAIL;
    wire_msg_t req = {.type = WIRE_LIST}, rep;
    int rc = remote_request(c, &req, &rep);
    wire_conn_close(c);
    if (rc)
        return rc;
    if (rep.type != WIRE_JOB_LIST) {
        wire_msg_clear(&rep);
        fprintf(stderr, "radbake: unexpected reply\n");
        return CLI_EXIT_FAIL;
    }
    const wire_job_list_t *l = &rep.job_list;
    if (a.json) {
        printf("[");
        for (int i = 0; i < l->n; i++) {
            json_t j;
            if (i)
                printf(",");
            json_begin(&j, stdout);
            remote__job_json(&j, &l->jobs[i]);
            fputs("\n}", stdout);
        }
        printf("]\n");
    } else {
        printf("%-6s %-10s %9s %11s %9s %7s  %-19s %s\n", "JOB", "STATE", "ITERATION", "RESIDUAL", "PATCHES",
               "WORKERS", "SUBMITTED", "SCENE");
        for (int i = 0; i < l->n; i++) {
            const wire_job_info_t *ji = &l->jobs[i];
            char when[32];
            time_t t = (time_t)ji->submitted_unix;
            struct tm tm;
            strftime(when, sizeof when, "%Y-%m-%d %H:%M:%S", localtime_r(&t, &tm));
            printf("%-6llu %-10s %9d %11.3e %9d %7d  %-19s %s\n", (unsigned long long)ji->job_id,
                   remote_state_name(ji->state), ji->iteration, ji->residual, ji->patches, ji->workers, when,
                   ji->scene_name);
        }
    }
    wire_msg_clear(&rep);
    return 0;
}

int cmd_list(int argc, char **argv)
{
    return remote__list(argc, argv, "list");
}

int cmd_status(int argc, char **argv)
{
    for (int i = 1; i < argc; i++)
        if (argv[i][0] != '-' && (i == 1 || strcmp(argv[i - 1], "--server") != 0) &&
            (i == 1 || strcmp(argv[i - 1], "--token-file") != 0))
            return remote__job_cmd("status", WIRE_STATUS, RA_JOB | RA_JSON, argc, argv);
    return remote__list(argc, argv, "status");
}

int cmd_stop(int argc, char **argv)
{
    return remote__job_cmd("stop", WIRE_STOP, RA_JOB | RA_JSON | RA_WAIT, argc, argv);
}

int cmd_cancel(int argc, char **argv)
{
    return remote__job_cmd("cancel", WIRE_CANCEL, RA_JOB | RA_JSON, argc, argv);
}

int cmd_delete(int argc, char **argv)
{
    return remote__job_cmd("delete", WIRE_DELETE, RA_JOB | RA_JSON, argc, argv);
}

int cmd_resume(int argc, char **argv)
{
    return remote__job_cmd("resume", WIRE_RESUME, RA_JOB | RA_JSON | RA_RESUME | RA_WAIT, argc, argv);
}

int cmd_workers(int argc, char **argv)
{
    remote_args_t a;
    int prc = remote__parse("workers", RA_JSON, argc, argv, &a);
    if (prc == CLI_HELP_SHOWN)
        return 0;
    if (prc != 0) {
        remote__usage("workers", RA_JSON, stderr);
        return CLI_EXIT_USAGE;
    }
    wire_conn_t *c = remote_connect(a.server, a.token_file);
    if (!c)
        return CLI_EXIT_FAIL;
    wire_msg_t req = {.type = WIRE_WORKERS}, rep;
    int rc = remote_request(c, &req, &rep);
    wire_conn_close(c);
    if (rc)
        return rc;
    if (rep.type != WIRE_WORKER_LIST) {
        wire_msg_clear(&rep);
        fprintf(stderr, "radbake: unexpected reply\n");
        return CLI_EXIT_FAIL;
    }
    static const char *const st[] = {"?", "idle", "loading", "running"};
    const wire_worker_list_t *l = &rep.worker_list;
    if (a.json) {
        printf("[");
        for (int i = 0; i < l->n; i++) {
            json_t j;
            const wire_worker_info_t *w = &l->workers[i];
            if (i)
                printf(",");
            json_begin(&j, stdout);
            json_str(&j, "name", w->name);
            json_str(&j, "state", (int)w->state >= 1 && (int)w->state <= 3 ? st[w->state] : "?");
            json_int(&j, "job", (long long)w->job_id);
            json_int(&j, "threads", w->threads);
            json_int(&j, "session", (long long)w->session);
            fputs("\n}", stdout);
        }
        printf("]\n");
    } else {
        printf("%-24s %-8s %6s %7s %8s\n", "WORKER", "STATE", "JOB", "THREADS", "SESSION");
        for (int i = 0; i < l->n; i++) {
            const wire_worker_info_t *w = &l->workers[i];
            printf("%-24s %-8s %6llu %7d %8llu\n", w->name, (int)w->state >= 1 && (int)w->state <= 3 ? st[w->state] : "?",
                   (unsigned long long)w->job_id, w->threads, (unsigned long long)w->session);
        }
    }
    wire_msg_clear(&rep);
    return 0;
}

int cmd_watch(int argc, char **argv)
{
    remote_args_t a;
    int prc = remote__parse("watch", RA_JOB, argc, argv, &a);
    if (prc == CLI_HELP_SHOWN)
        return 0;
    if (prc != 0) {
        remote__usage("watch", RA_JOB, stderr);
        return CLI_EXIT_USAGE;
    }
    wire_conn_t *c = remote_connect(a.server, a.token_file);
    if (!c)
        return CLI_EXIT_FAIL;
    int rc = remote_watch(c, a.job, a.quiet, NULL, NULL);
    wire_conn_close(c);
    return rc;
}

static int remote__mkdir(const char *dir)
{
    struct stat st;
    if (stat(dir, &st) == 0) {
        if (S_ISDIR(st.st_mode))
            return 0;
        fprintf(stderr, "radbake: %s exists and is not a directory\n", dir);
        return -1;
    }
    if (mkdir(dir, 0777) != 0) {
        fprintf(stderr, "radbake: cannot create %s: %s\n", dir, strerror(errno));
        return -1;
    }
    return 0;
}

int cmd_fetch(int argc, char **argv)
{
    remote_args_t a;
    int prc = remote__parse("fetch", RA_JOB | RA_OUT | RA_FILE, argc, argv, &a);
    if (prc == CLI_HELP_SHOWN)
        return 0;
    if (prc != 0) {
        remote__usage("fetch", RA_JOB | RA_OUT | RA_FILE, stderr);
        return CLI_EXIT_USAGE;
    }
    if (remote__mkdir(a.out) != 0)
        return CLI_EXIT_FAIL;
    wire_conn_t *c = remote_connect(a.server, a.token_file);
    if (!c)
        return CLI_EXIT_FAIL;
    int rc = remote_fetch(c, a.job, a.file, a.out, 0, a.quiet);
    wire_conn_close(c);
    return rc;
}

int cmd_preview(int argc, char **argv)
{
    remote_args_t a;
    int prc = remote__parse("preview", RA_JOB | RA_OUT, argc, argv, &a);
    if (prc == CLI_HELP_SHOWN)
        return 0;
    if (prc != 0) {
        remote__usage("preview", RA_JOB | RA_OUT, stderr);
        return CLI_EXIT_USAGE;
    }
    wire_conn_t *c = remote_connect(a.server, a.token_file);
    if (!c)
        return CLI_EXIT_FAIL;
    int rc = remote_fetch(c, a.job, "preview.png", a.out, 1, 1);
    wire_conn_close(c);
    if (rc == 0 && !a.quiet)
        fprintf(stderr, "wrote %s\n", a.out);
    return rc;
}

int cmd_submit(int argc, char **argv)
{
    bakeopts_t o;
    bakeopts_file_t f;
    int rc = bakeopts_begin(BAKEOPTS_CMD_SUBMIT, argc, argv, &o);
    if (rc >= 0)
        return rc;
    if ((rc = bakeopts_load(&o, &f)) >= 0)
        return rc;
    rc = CLI_EXIT_FAIL;
    scene_light_t *lights = calloc((size_t)o.nlights + 1, sizeof *lights);
    wire_conn_t *c = remote_connect(o.server, o.token_file);
    if (c) {
        wire_msg_t m, rep;
        bakeopts_submit_msg(&o, &f, lights, &m);
        rc = remote_request(c, &m, &rep);
        if (rc == 0 && rep.type != WIRE_JOB_INFO) {
            fprintf(stderr, "radbake: unexpected %s reply\n", wire_type_name(rep.type));
            rc = CLI_EXIT_FAIL;
        }
        if (rc == 0) {
            uint64_t id = rep.job_info.job_id;
            if (o.json)
                remote__print_job(&rep.job_info, 1);
            else
                printf("%llu\n", (unsigned long long)id);
            fflush(stdout);
            if (o.wait)
                rc = remote_watch(c, id, o.quiet, NULL, NULL);
        }
        if (rc == 0 || rep.type != WIRE_NONE)
            wire_msg_clear(&rep);
        wire_conn_close(c);
    }
    free(lights);
    bakeopts_end(&o, &f);
    return rc;
}
