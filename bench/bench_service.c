/*
 * bench_service.c - the bake through the service: an embedded coordinator
 * and worker threads on loopback, the same code paths as a LAN cluster
 * (only the processes are threads). Measured against the single-process
 * solve of the same job:
 *
 *   - solve time with one 1-thread worker, two 1-thread workers and one
 *     2-thread worker on the largest bench scene: two workers should give
 *     >= 1.8x one, and >= 90% of one worker with both threads (the
 *     distribution costs at most 10%);
 *   - bytes exchanged per receiving patch (target <= 16);
 *   - iterations per second on a small scene (the exchange's overhead);
 *   - checkpoint time;
 *   - the same with sealed sessions (a token on every side: every frame
 *     encrypted and authenticated): the bytes and the 2-worker ratios
 *     should stay within 5% of unsealed; and the handshake's time, sealed
 *     and not.
 *
 * The figures come from the job's report.json (its "time.solve" and
 * "service" objects), fetched through the protocol like any client would.
 */
#include "bench.h"

#include "coord.h"
#include "bake.h"
#include "fs.h"
#include "genlevel.h"
#include "worker.h"
#include "wire_conn.h"

#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <unistd.h>

#define SVC_MAX_WORKERS 16
#define BSVC_SEALED 1 /* bsvc_run flags: every side holds a token */
#define BSVC_TREE 2   /* the coordinator runs --reduce tree */

typedef struct bsvc_file {
    char *data;
    size_t len;
} bsvc_file_t;

static int bsvc_slurp(const char *path, bsvc_file_t *f)
{
    return fs_read_file(path, (size_t)1 << 30, &f->data, &f->len, NULL) == 0 ? 0 : -1;
}

/* One scene: an OBJ and the MTL it names (one mtllib beside it). */
typedef struct bsvc_scene {
    const char *label;
    char name[64], mtl_name[64];
    bsvc_file_t obj, mtl;      /* mtl empty: none (a .map) */
    double patch_size, threshold;
    int map;                   /* 1: obj holds a .map */
    int max_iterations;        /* 0: to the threshold */
    int shooters_per_leaf;     /* 0: the solve's default */
    int solve_only;            /* 1: --lighting none (the scaling runs: the exchange, not the outputs) */
    double vis_adapt;          /* rad_opts_t.vis_adapt: 0 every pair all its rays (rad_opts_default) */
} bsvc_scene_t;

static int bsvc_scene_load(bsvc_scene_t *s, const char *dir, const char *obj, const char *mtl)
{
    char p[4096];
    snprintf(s->name, sizeof s->name, "%s", obj);
    snprintf(s->mtl_name, sizeof s->mtl_name, "%s", mtl);
    snprintf(p, sizeof p, "%s/%s", dir, obj);
    if (bsvc_slurp(p, &s->obj) != 0)
        return -1;
    snprintf(p, sizeof p, "%s/%s", dir, mtl);
    return bsvc_slurp(p, &s->mtl);
}

static void *bsvc_coord_main(void *ud)
{
    coord_run(ud);
    return NULL;
}

/* A worker thread, pinned to one core when pin >= 0 (the threads it
 * starts inherit the mask): on a small shared machine two one-thread
 * workers then do not trade cores with each other, which is what made the
 * 2-worker ratio swing between runs. */
typedef struct bsvc_worker_arg {
    worker_t *w;
    int pin;
} bsvc_worker_arg_t;

static void *bsvc_worker_main(void *ud)
{
    bsvc_worker_arg_t *a = ud;
    if (a->pin >= 0 && a->pin < 64) {
        /* the system call itself: this thread only, without _GNU_SOURCE */
        unsigned long mask = 1UL << a->pin;
        syscall(SYS_sched_setaffinity, 0, sizeof mask, &mask); /* best effort: unpinned if refused */
    }
    worker_run(a->w);
    return NULL;
}

typedef struct bsvc_result {
    double solve_s, bytes_per_patch, checkpoint_s, wall_s;
    double bytes, max_process_bytes; /* the coordinator's sent + received; the most of one process per iteration */
    double serial_s;                 /* the coordinator's serial part per iteration */
    double handout_s;                /* its part handing the shares out */
    double serial_cpu_s;             /* serial_s in the coordinator loop's CPU time */
    double light_s;                  /* the luxel phase on the workers (report.json luxel_parts_s) */
    int light_parts;
    int iterations, checkpoints, ok;
} bsvc_result_t;

static double bsvc_json_num(const char *js, const char *key)
{
    char k[64];
    snprintf(k, sizeof k, "\"%s\": ", key);
    const char *p = strstr(js, k);
    return p ? strtod(p + strlen(k), NULL) : NAN;
}

/* A token file in dir (for sealed runs): path into out. */
static int bsvc_token(const char *dir, char *out, size_t cap)
{
    snprintf(out, cap, "%s/token", dir);
    FILE *f = fopen(out, "w");
    if (!f)
        return -1;
    int ok = fputs("the bench's token, random enough for loopback\n", f) >= 0;
    ok = fclose(f) == 0 && ok;
    return ok && chmod(out, 0600) == 0 ? 0 : -1;
}

/* An embedded coordinator in a thread, in a fresh temporary directory
 * (sealed: with a token file there, which its peers use too). */
typedef struct bsvc_coord {
    char dir[256], db[300], addr[64], token[300];
    coord_t *c;
    pthread_t th;
} bsvc_coord_t;

static int bsvc_coord_start(bsvc_coord_t *k, int flags)
{
    int sealed = flags & BSVC_SEALED;
    memset(k, 0, sizeof *k);
    snprintf(k->dir, sizeof k->dir, "/tmp/radbake-bench-svc.XXXXXX");
    if (!mkdtemp(k->dir))
        return -1;
    snprintf(k->db, sizeof k->db, "%s/radbake.db", k->dir);
    rb_err_t err = {{0}};
    coord_opts_t co = coord_opts_default();
    co.listen = "127.0.0.1:0";
    co.db = k->db;
    co.quiet = 1;
    co.token_file = "";
    co.reduce = flags & BSVC_TREE ? COORD_REDUCE_TREE : COORD_REDUCE_STAR;
    if (sealed) {
        if (bsvc_token(k->dir, k->token, sizeof k->token) != 0)
            return -1;
        co.token_file = k->token;
    }
    k->c = coord_new(&co, &err);
    if (!k->c) {
        fprintf(stderr, "bench: coordinator: %s\n", err.msg);
        return -1;
    }
    pthread_create(&k->th, NULL, bsvc_coord_main, k->c);
    snprintf(k->addr, sizeof k->addr, "127.0.0.1:%d", coord_port(k->c));
    return 0;
}

/* Stop and free it (if it started) and remove its directory. */
static void bsvc_coord_stop(bsvc_coord_t *k)
{
    if (k->c) {
        coord_stop(k->c);
        pthread_join(k->th, NULL);
        coord_free(k->c);
        k->c = NULL;
    }
    char cmd[400];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", k->dir);
    if (k->dir[0] && system(cmd) != 0)
        fprintf(stderr, "bench: could not remove %s\n", k->dir);
}

/* Submit s to a fresh coordinator with nw workers of nt threads (flags:
 * BSVC_SEALED, every side holds a token; BSVC_TREE, --reduce tree), wait
 * for the end, fetch report.json. */
static int bsvc_run(const bsvc_scene_t *s, int nw, int nt, int flags, bsvc_result_t *r)
{
    int sealed = flags & BSVC_SEALED;
    memset(r, 0, sizeof *r);
    bsvc_coord_t k;
    if (bsvc_coord_start(&k, flags) != 0) {
        bsvc_coord_stop(&k);
        return -1;
    }
    rb_err_t err = {{0}};
    const char *addr = k.addr, *token = k.token;
    pthread_t wt[SVC_MAX_WORKERS];
    worker_t *w[SVC_MAX_WORKERS];
    bsvc_worker_arg_t wa[SVC_MAX_WORKERS];
    long ncpu = sysconf(_SC_NPROCESSORS_ONLN);
    for (int i = 0; i < nw; i++) {
        worker_opts_t wo = worker_opts_default();
        wo.server = addr;
        wo.threads = nt;
        wo.quiet = 1;
        wo.reconnect = 0;
        wo.token_file = sealed ? token : "";
        wo.peer_listen = "127.0.0.1:0";
        wo.no_peer = !(flags & BSVC_TREE);
        w[i] = worker_new(&wo);
        /* one-thread workers, as many as cores: one core each */
        wa[i] = (bsvc_worker_arg_t){w[i], nt == 1 && nw <= ncpu ? i : -1};
        pthread_create(&wt[i], NULL, bsvc_worker_main, &wa[i]);
    }
    wire_conn_opts_t o = wire_conn_opts_default(WIRE_ROLE_CLIENT);
    o.server = addr;
    o.token_file = sealed ? token : "";
    wire_conn_t *cn = wire_conn_open(&o, &err);
    int rc = cn ? 0 : -1;
    uint64_t id = 0;
    double t0 = rb_now();
    if (rc == 0) {
        wire_msg_t m = {.type = WIRE_SUBMIT}, rep;
        wire_submit_t *sb = &m.submit;
        snprintf(sb->scene_name, sizeof sb->scene_name, "%s", s->name);
        sb->format = s->map ? WIRE_FORMAT_MAP : WIRE_FORMAT_OBJ;
        sb->scene = (uint8_t *)s->obj.data;
        sb->scene_len = s->obj.len;
        wire_file_t ex;
        memset(&ex, 0, sizeof ex);
        snprintf(ex.name, sizeof ex.name, "%s", s->mtl_name);
        ex.data = (uint8_t *)s->mtl.data;
        ex.len = s->mtl.len;
        sb->extra = &ex;
        sb->nextra = s->mtl.len ? 1 : 0;
        sb->params.max_iterations = s->max_iterations;
        rad_opts_t ro = rad_opts_default();
        sb->params.ff = ro.ff;
        sb->params.vis_rays = ro.vis_rays;
        sb->params.shooters_per_leaf = s->shooters_per_leaf ? s->shooters_per_leaf : ro.shooters_per_leaf;
        sb->params.vis_adapt = s->vis_adapt;
        sb->params.threshold = s->threshold;
        sb->params.clamp = ro.clamp;
        sb->params.seed = ro.seed;
        sb->params.patch_size = s->patch_size;
        sb->params.width = 64;
        sb->params.height = 48;
        if (s->solve_only)
            sb->params.lighting = BAKE_LIGHTING_NONE;
        rc = wire_conn_send(cn, &m, NULL, &err) == 0 && wire_conn_recv(cn, NULL, 30000, &rep, &err) == 0 &&
                     rep.type == WIRE_JOB_INFO
                 ? 0
                 : -1;
        if (rc == 0)
            id = rep.job_info.job_id;
        wire_msg_clear(&rep);
    }
    /* Poll until it ends. */
    while (rc == 0) {
        wire_msg_t m = {.type = WIRE_STATUS, .job_id = id}, rep;
        if (wire_conn_send(cn, &m, NULL, &err) != 0 || wire_conn_recv(cn, NULL, 30000, &rep, &err) != 0 ||
            rep.type != WIRE_JOB_INFO) {
            wire_msg_clear(&rep);
            rc = -1;
            break;
        }
        wire_job_state_t stt = rep.job_info.state;
        wire_msg_clear(&rep);
        if (stt == WIRE_JOB_DONE)
            break;
        if (stt > WIRE_JOB_DONE) {
            rc = -1;
            break;
        }
        usleep(20000);
    }
    r->wall_s = rb_now() - t0;
    /* report.json */
    char *report = NULL;
    size_t rlen = 0;
    if (rc == 0) {
        wire_msg_t m = {.type = WIRE_FETCH};
        m.fetch.job_id = id;
        snprintf(m.fetch.file, sizeof m.fetch.file, "report.json");
        rc = wire_conn_send(cn, &m, NULL, &err);
        while (rc == 0) {
            wire_msg_t ch;
            if (wire_conn_recv(cn, NULL, 60000, &ch, &err) != 0 || ch.type != WIRE_FETCH_CHUNK) {
                wire_msg_clear(&ch);
                rc = -1;
                break;
            }
            report = realloc(report, rlen + ch.fetch_chunk.len + 1);
            memcpy(report + rlen, ch.fetch_chunk.data, ch.fetch_chunk.len);
            rlen += ch.fetch_chunk.len;
            report[rlen] = 0;
            int done = ch.fetch_chunk.done || ch.fetch_chunk.eof;
            wire_msg_clear(&ch);
            if (done)
                break;
        }
    }
    if (rc == 0 && report) {
        r->solve_s = bsvc_json_num(report, "solve");
        r->bytes_per_patch = bsvc_json_num(report, "bytes_per_receiving_patch");
        r->checkpoint_s = bsvc_json_num(report, "checkpoint_s");
        r->checkpoints = (int)bsvc_json_num(report, "checkpoints");
        r->iterations = (int)bsvc_json_num(report, "iterations");
        r->bytes = bsvc_json_num(report, "bytes_sent") + bsvc_json_num(report, "bytes_received");
        r->max_process_bytes = bsvc_json_num(report, "max_process_bytes_per_iteration");
        r->serial_s = bsvc_json_num(report, "coordinator_s_per_iteration");
        r->handout_s = bsvc_json_num(report, "coordinator_handout_s_per_iteration");
        r->serial_cpu_s = bsvc_json_num(report, "coordinator_cpu_s_per_iteration");
        r->light_s = bsvc_json_num(report, "luxel_parts_s");
        r->light_parts = (int)bsvc_json_num(report, "luxel_parts");
        r->ok = isfinite(r->solve_s);
    }
    free(report);
    wire_conn_close(cn);
    for (int i = 0; i < nw; i++)
        worker_stop(w[i]);
    for (int i = 0; i < nw; i++) {
        pthread_join(wt[i], NULL);
        worker_free(w[i]);
    }
    bsvc_coord_stop(&k);
    if (rc != 0)
        fprintf(stderr, "bench: service run failed: %s\n", err.msg);
    return rc;
}

/* Connect and handshake n times (then close) to an idle embedded
 * coordinator: the median milliseconds per connection. */
static double bsvc_handshake_ms(int sealed, int n)
{
    double med = NAN, t[256];
    bsvc_coord_t k;
    rb_err_t err = {{0}};
    if (bsvc_coord_start(&k, sealed) == 0) {
        int i = 0;
        for (; i < n && i < 256; i++) {
            wire_conn_opts_t o = wire_conn_opts_default(WIRE_ROLE_CLIENT);
            o.server = k.addr;
            o.token_file = sealed ? k.token : "";
            double t0 = rb_now();
            wire_conn_t *cn = wire_conn_open(&o, &err);
            t[i] = 1e3 * (rb_now() - t0);
            if (!cn)
                break;
            wire_conn_close(cn);
        }
        if (i == n)
            med = bench_median(t, i);
        else
            fprintf(stderr, "bench: handshake: %s\n", err.msg);
    }
    bsvc_coord_stop(&k);
    return med;
}

static void bsvc_handshakes(bench_t *B)
{
    const int n = 41;
    double clear = bsvc_handshake_ms(0, n), sealed = bsvc_handshake_ms(1, n);
    bench_row(B, "handshake_ms_clear", clear, "ms", n, "connect + Hello..Welcome on loopback, no token");
    bench_row(B, "handshake_ms_sealed", sealed, "ms", n, "the same with a token: X25519, proofs, sealed Welcome");
}

/* The single-process solve of the same job, seconds. */
static double bsvc_single(const bsvc_scene_t *s, int threads, int *iterations)
{
    job_file_t ex = {s->mtl_name, s->mtl.data, s->mtl.len};
    job_input_t in = {.scene = s->obj.data, .scene_len = s->obj.len, .scene_name = s->name,
                      .format = s->map ? JOB_FORMAT_MAP : JOB_FORMAT_OBJ, .extra = &ex, .nextra = s->mtl.len ? 1 : 0,
                      .patch_size = s->patch_size,
                      .trace = trace_default_backend(), .threads = threads};
    rb_err_t err;
    bake_t *j = bake_open_job(&in, NULL, 0, &err);
    if (!j)
        return NAN;
    rad_state_t *st = rad_state_new(j->rs);
    rad_opts_t ro = rad_opts_default();
    ro.threads = threads;
    ro.threshold = s->threshold;
    ro.max_iterations = s->max_iterations;
    if (s->shooters_per_leaf)
        ro.shooters_per_leaf = s->shooters_per_leaf;
    ro.vis_adapt = s->vis_adapt;
    double t = rb_now();
    rad_solve(j->rs, st, &ro, NULL, NULL);
    t = rb_now() - t;
    *iterations = st->iteration;
    rad_state_free(st);
    bake_free(j);
    return t;
}

static double bsvc_median_run(bench_t *B, const bsvc_scene_t *s, int nw, int nt, int sealed, bsvc_result_t *last,
                              int *runs)
{
    double t[BENCH_MAX_RUNS];
    int n = 0;
    *runs = 0;
    while (n == 0 || bench_more_budget(B, t, n, B->o.bake_budget)) {
        if (bsvc_run(s, nw, nt, sealed, last) != 0 || !last->ok)
            return NAN;
        t[n++] = last->solve_s;
    }
    *runs = n;
    return bench_median(t, n);
}

/* ---- the scaling model's inputs (docs/scaling.md) ----------------------------- */

/* The scaling block's largest scene: radbake-genlevel --polys 200000
 * --tessellate 16 (200,704 polygons on the planes of 10 x 16 rooms, so a
 * PVS of 1,117 leaves), written as OBJ + MTL into a fresh directory (its
 * path into dir, to remove) and read back into s. */
static int bsvc_gen200k(bsvc_scene_t *s, char *dir, size_t cap, int *polys)
{
    snprintf(dir, cap, "/tmp/radbake-bench-gen.XXXXXX");
    if (!mkdtemp(dir)) {
        dir[0] = 0;
        return -1;
    }
    genlevel_opts_t go = {.target_polys = 200000, .seed = 1, .tessellate = 16};
    scene_t *sc = scene_new();
    rb_err_t err = {{0}};
    char obj[128];
    snprintf(obj, sizeof obj, "%s/gen200k.obj", dir);
    int rc = genlevel_build(sc, &go, &err) == 0 && genlevel_write_obj(sc, obj, &err) == 0 ? 0 : -1;
    *polys = sc->npolys;
    scene_free(sc);
    if (rc != 0) {
        fprintf(stderr, "bench: %s\n", err.msg);
        return -1;
    }
    return bsvc_scene_load(s, dir, "gen200k.obj", "gen200k.mtl");
}

/* Least squares y = a + b x over n points. */
static void bsvc_fit(const double *x, const double *y, int n, double *a, double *b)
{
    double sx = 0, sy = 0, sxx = 0, sxy = 0;
    for (int i = 0; i < n; i++)
        sx += x[i], sy += y[i], sxx += x[i] * x[i], sxy += x[i] * y[i];
    *b = (n * sxy - sx * sy) / (n * sxx - sx * sx);
    *a = (sy - *b * sx) / n;
}

/* One scene's exchange at 1..16 one-thread workers (a fixed number of
 * iterations: the figures are per iteration), then the model of one
 * iteration on N workers (docs/scaling.md):
 *
 *   T(N) = C / N + S(N) + B(N) / bandwidth + RTT,   efficiency C / (N T(N))
 *
 * C the iteration's compute (single process, one thread), S(N) the
 * coordinator's serial part in its loop thread's CPU time (report.json
 * coordinator_cpu_s_per_iteration: what a coordinator with a core of its
 * own spends; the wall time, coordinator_s_per_iteration, also holds the
 * waits for a core of a machine with fewer cores than processes, as this
 * one has), B(N) the busiest process's bytes
 * (max_process_bytes_per_iteration: exact even on 2 cores), S and B fitted
 * as a + b N to predict 64, RTT a LAN round trip (0.2 ms).
 *
 * Beside star and tree, the model of an exchange not built yet, the
 * partition (docs/scaling.md "The partition"): each worker owns the
 * receivers of a share of the leaves and holds their state, sends each
 * owner the part of its delta that owner holds and takes the parts for its
 * own receivers, and the coordinator receives only each leaf's shooter
 * candidates. Its busiest process moves one worker's delta each way,
 * delta(N) = B_star(N) / N, if the owners' shares of the receivers are
 * even. */
#define BSVC_RTT_S 2e-4
static double bsvc_max(const double *v, int n);
/* The star's fit of B(N) = a + b N (star_fit[0..1]): the tree's model
 * takes one worker's delta at N workers from it. */
static void bsvc_scaling(bench_t *B, bsvc_scene_t *s, double single_s_per_iter, int tree, double star_fit[2])
{
    const char *pre = tree ? "tree_" : "";
    static const int ns[] = {1, 2, 4, 8, 16};
    double n_[5], most[5], ser[5], wall[5];
    int k = 0;
    for (size_t i = 0; i < RB_COUNTOF(ns); i++) {
        bsvc_result_t r;
        if (bsvc_run(s, ns[i], 1, tree ? BSVC_TREE : 0, &r) != 0 || !r.ok || r.iterations <= 0)
            break;
        n_[k] = ns[i];
        most[k] = r.max_process_bytes;
        ser[k] = r.serial_cpu_s;
        wall[k] = r.serial_s;
        char name[64], note[160];
        snprintf(name, sizeof name, "scale_%smax_process_bytes_%dw", pre, ns[i]);
        snprintf(note, sizeof note, "%d one-thread workers%s, %d iterations; coordinator %.0f B/it (Assigns "
                 "included), serial %.2f ms/it CPU, %.2f wall (hand-out %.2f)", ns[i],
                 tree ? " in a reduction tree" : "", r.iterations, r.bytes / r.iterations, 1e3 * r.serial_cpu_s,
                 1e3 * r.serial_s, 1e3 * r.handout_s);
        bench_row(B, name, most[k], "B/it", 1, note);
        k++;
    }
    if (k < 3) {
        fprintf(stderr, "bench: scaling runs of %s failed\n", s->label);
        B->failures++;
        return;
    }
    double ba, bb, sa, sb, wa, wb;
    bsvc_fit(n_, most, k, &ba, &bb);
    bsvc_fit(n_, ser, k, &sa, &sb);
    bsvc_fit(n_, wall, k, &wa, &wb);
    if (!tree)
        star_fit[0] = ba, star_fit[1] = bb;
    double C = single_s_per_iter;
    char name[64];
    if (!tree)
        bench_row(B, "model_compute_s_per_iter", C, "s", 1, "C: one thread, single process");
    snprintf(name, sizeof name, "model_%sserial_s_fixed", pre);
    bench_row(B, name, sa, "s", 1, "S(N) = a + b N: the coordinator's serial part, its CPU time, fitted");
    snprintf(name, sizeof name, "model_%sserial_s_per_worker", pre);
    bench_row(B, name, sb, "s", 1, NULL);
    snprintf(name, sizeof name, "model_%sserial_wall_s_fixed", pre);
    bench_row(B, name, wa, "s", 1, "the same in wall time, waits for a core included (not in the model)");
    snprintf(name, sizeof name, "model_%sserial_wall_s_per_worker", pre);
    bench_row(B, name, wb, "s", 1, NULL);
    if (!tree) {
        bench_row(B, "model_bytes_fixed", ba, "B/it", 1, "B(N) = a + b N: the busiest process, fitted");
        bench_row(B, "model_bytes_per_worker", bb, "B/it", 1, NULL);
    } else {
        bench_row(B, "model_tree_sum_bytes", bsvc_max(most, k) / 3, "B", 1,
                  "d: one sum, a third of the busiest node's most (its Iterate, two sums in, one out)");
    }
    static const int pn[] = {4, 16, 64};
    static const double bw[] = {1e9 / 8, 1e10 / 8};
    for (size_t i = 0; i < RB_COUNTOF(pn); i++)
        for (size_t j = 0; j < RB_COUNTOF(bw); j++) {
            int N = pn[i];
            double T;
            if (!tree) {
                /* every delta into the coordinator's one link */
                T = C / N + fmax(0, sa + sb * N) + fmax(0, ba + bb * N) / bw[j] + BSVC_RTT_S;
            } else {
                /* The busiest node moves its Iterate and three sums, whatever
                 * N: d, the largest sum, is a third of the most measured.
                 * A sum over m workers is at most m single deltas (one
                 * worker's at N workers, delta = B_star(N) / N) and at most
                 * d. On the critical path each level's parent takes its two
                 * children's sums in turn over its link, the root sends
                 * one, and no transfer overlaps any compute (the workers
                 * finish together: the worst case), with a round trip a
                 * level. */
                double d = bsvc_max(most, k) / 3;
                double delta = fmax(0, star_fit[0] + star_fit[1] * N) / N;
                int depth = (int)floor(log2(N));
                double path = fmin(d, N * delta);
                for (int h = 1; h <= depth; h++)
                    path += 2 * fmin(d, (pow(2, h) - 1) * delta);
                T = C / N + fmax(0, sa + sb * N) + path / bw[j] + (depth + 1) * BSVC_RTT_S;
            }
            snprintf(name, sizeof name, "model_%sefficiency_%dw_%dg", pre, N, j ? 10 : 1);
            bench_row(B, name, C / (N * T), "ratio", 1, j ? "10 Gb/s" : "1 Gb/s");
            if (!tree) {
                /* the partition: one delta each way over a full-duplex
                 * link, the candidates to the coordinator and the
                 * shooters back (two round trips), S as the star's (an
                 * upper bound: its merge and apply move to the owners) */
                double delta = fmax(0, ba + bb * N) / N;
                double Tp = C / N + fmax(0, sa + sb * N) + delta / bw[j] + 2 * BSVC_RTT_S;
                snprintf(name, sizeof name, "model_partition_efficiency_%dw_%dg", N, j ? 10 : 1);
                bench_row(B, name, C / (N * Tp), "ratio", 1,
                          j ? "10 Gb/s; not built: docs/scaling.md \"The partition\"" : "1 Gb/s; not built");
            }
        }
}

/* The three layouts (1x1, 2x1, 1x2) run in rounds, one of each per
 * round, so that each round's ratios compare runs made side by side: the
 * ratios' medians and their spread (max - min over the rounds) are
 * reported, not ratios of medians taken minutes apart. */
typedef struct bsvc_rounds {
    double t11, t21, t12;      /* median solve seconds */
    double speedup, vs12;      /* median per round of t11 / t21 and t12 / t21 */
    double speedup_lo, speedup_hi, vs12_lo, vs12_hi;
    int n;
    bsvc_result_t r11, r21, r12; /* the last round's */
} bsvc_rounds_t;

static double bsvc_min(const double *v, int n)
{
    double m = v[0];
    for (int i = 1; i < n; i++)
        m = fmin(m, v[i]);
    return m;
}

static double bsvc_max(const double *v, int n)
{
    double m = v[0];
    for (int i = 1; i < n; i++)
        m = fmax(m, v[i]);
    return m;
}

static int bsvc_rounds(bench_t *B, const bsvc_scene_t *s, int sealed, bsvc_rounds_t *q)
{
    double a[BENCH_MAX_RUNS], b[BENCH_MAX_RUNS], c[BENCH_MAX_RUNS], sp[BENCH_MAX_RUNS], vs[BENCH_MAX_RUNS],
        spent[BENCH_MAX_RUNS];
    int n = 0;
    memset(q, 0, sizeof *q);
    while (n == 0 || bench_more_budget(B, spent, n, B->o.bake_budget)) {
        if (bsvc_run(s, 1, 1, sealed, &q->r11) != 0 || !q->r11.ok || bsvc_run(s, 2, 1, sealed, &q->r21) != 0 ||
            !q->r21.ok || bsvc_run(s, 1, 2, sealed, &q->r12) != 0 || !q->r12.ok)
            return -1;
        a[n] = q->r11.solve_s, b[n] = q->r21.solve_s, c[n] = q->r12.solve_s;
        sp[n] = a[n] / b[n], vs[n] = c[n] / b[n];
        spent[n] = a[n] + b[n] + c[n];
        n++;
    }
    q->n = n;
    q->speedup_lo = bsvc_min(sp, n), q->speedup_hi = bsvc_max(sp, n);
    q->vs12_lo = bsvc_min(vs, n), q->vs12_hi = bsvc_max(vs, n);
    q->t11 = bench_median(a, n), q->t21 = bench_median(b, n), q->t12 = bench_median(c, n);
    q->speedup = bench_median(sp, n), q->vs12 = bench_median(vs, n);
    return 0;
}

void bench_service(bench_t *B)
{
    char dir_rooms[4096], dir_cornell[4096];
    snprintf(dir_rooms, sizeof dir_rooms, "%s/scenes/rooms", B->o.scenes_dir);
    snprintf(dir_cornell, sizeof dir_cornell, "%s/scenes/cornell", B->o.scenes_dir);
    /* rooms at 3 units (the default is 4.5: 6737 patches): long enough
     * iterations that the ratios are not the noise of a shared machine */
    bsvc_scene_t big = {.label = "svc-rooms", .patch_size = 3.0, .threshold = 1e-2};
    bsvc_scene_t small = {.label = "svc-cornell", .patch_size = 0, .threshold = 1e-3};
    if (bsvc_scene_load(&big, dir_rooms, "rooms.obj", "rooms.mtl") != 0 ||
        bsvc_scene_load(&small, dir_cornell, "CornellBox-Original.obj", "CornellBox-Original.mtl") != 0) {
        fprintf(stderr, "bench: service: cannot read the bench scenes under %s\n", B->o.scenes_dir);
        B->failures++;
        return;
    }
    printf("\nthe service: embedded coordinator + worker threads on loopback, solve time from report.json\n");
    bench_print_header();

    B->scene = big.label;
    B->polys = 2047;
    int it1 = 0, it2 = 0, ns1 = 0, ns2 = 0;
    double v1[BENCH_MAX_RUNS], v2[BENCH_MAX_RUNS];
    while (ns1 == 0 || bench_more_budget(B, v1, ns1, B->o.bake_budget))
        v1[ns1++] = bsvc_single(&big, 1, &it1);
    while (ns2 == 0 || bench_more_budget(B, v2, ns2, B->o.bake_budget))
        v2[ns2++] = bsvc_single(&big, 2, &it2);
    double s1 = bench_median(v1, ns1), s2 = bench_median(v2, ns2);
    char note[128];
    snprintf(note, sizeof note, "single process, %d iterations to %g", it1, big.threshold);
    bench_row(B, "single_solve_s_1_thread", s1, "s", ns1, note);
    bench_row(B, "single_solve_s_2_threads", s2, "s", ns2, NULL);
    bsvc_rounds_t cr = {0}, sr = {0};
    if (bsvc_rounds(B, &big, 0, &cr) != 0) {
        fprintf(stderr, "bench: service rounds failed\n");
        B->failures++;
    }
    bsvc_result_t r21 = cr.r21;
    char spread[128];
    bench_row(B, "service_solve_s_1x1", cr.t11, "s", cr.n, "one worker, 1 thread (pinned)");
    bench_row(B, "service_solve_s_2x1", cr.t21, "s", cr.n, "two workers, 1 thread each, one core each");
    bench_row(B, "service_solve_s_1x2", cr.t12, "s", cr.n, "one worker, 2 threads");
    snprintf(spread, sizeof spread, "median of %d rounds; spread %.3f..%.3f", cr.n, cr.speedup_lo, cr.speedup_hi);
    bench_row_target(B, "service_speedup_2x1_vs_1x1", cr.speedup, "ratio", cr.n, ">= 1.8", 1.8, 1, 1, spread);
    bench_row(B, "service_speedup_spread", cr.speedup_hi - cr.speedup_lo, "ratio", cr.n, "max - min over the rounds");
    snprintf(spread, sizeof spread, "the distribution's cost: 1 - this; spread %.3f..%.3f", cr.vs12_lo,
             cr.vs12_hi);
    bench_row_target(B, "service_2x1_vs_1x2", cr.vs12, "ratio", cr.n, ">= 0.9", 0.9, 1, 1, spread);
    bench_row(B, "service_1x1_vs_single_1t", s1 / cr.t11, "ratio", 1, "the service's overhead on one worker");
    bench_row_target(B, "service_bytes_per_receiving_patch", r21.bytes_per_patch, "B", 1, "<= 16", 16, 0, 1,
                     "coordinator <-> workers, both directions, 2 workers");
    bench_row(B, "service_checkpoint_ms", r21.checkpoints ? 1e3 * r21.checkpoint_s / r21.checkpoints : NAN, "ms",
              r21.checkpoints, "mean per checkpoint");
    /* The luxel phase on the workers (docs/protocol.md "The luxel phase"),
     * the last round's jobs: its parts lit by 1 and 2 one-thread workers
     * and by one two-thread worker. */
    snprintf(note, sizeof note, "the luxel phase on one 1-thread worker, %d parts", cr.r11.light_parts);
    bench_row(B, "service_luxel_s_1x1", cr.r11.light_s, "s", 1, note);
    bench_row(B, "service_luxel_s_2x1", cr.r21.light_s, "s", 1, "two 1-thread workers");
    bench_row(B, "service_luxel_s_1x2", cr.r12.light_s, "s", 1, "one 2-thread worker");
    bench_row(B, "service_luxel_speedup_2x1_vs_1x1", cr.r11.light_s / cr.r21.light_s, "ratio", 1,
              "its batches' set-up is paid per batch");

    /* Sealed: the same runs with a token on every side. */
    if (bsvc_rounds(B, &big, 1, &sr) != 0) {
        fprintf(stderr, "bench: sealed service rounds failed\n");
        B->failures++;
    }
    bsvc_result_t q21 = sr.r21;
    bench_row(B, "sealed_solve_s_1x1", sr.t11, "s", sr.n, "sealed sessions (a token on every side)");
    bench_row(B, "sealed_solve_s_2x1", sr.t21, "s", sr.n, NULL);
    bench_row(B, "sealed_solve_s_1x2", sr.t12, "s", sr.n, NULL);
    snprintf(spread, sizeof spread, "spread %.3f..%.3f", sr.speedup_lo, sr.speedup_hi);
    bench_row(B, "sealed_speedup_2x1_vs_1x1", sr.speedup, "ratio", sr.n, spread);
    bench_row(B, "sealed_2x1_vs_1x2", sr.vs12, "ratio", sr.n, NULL);
    bench_row_target(B, "sealed_vs_clear_speedup_2x1_vs_1x1", sr.speedup / cr.speedup, "ratio", 1, ">= 0.95",
                     0.95, 1, 1, "sealed ratio / clear ratio");
    bench_row_target(B, "sealed_vs_clear_2x1_vs_1x2", sr.vs12 / cr.vs12, "ratio", 1, ">= 0.95", 0.95, 1, 1,
                     "sealed ratio / clear ratio");
    bench_row(B, "sealed_bytes_per_receiving_patch", q21.bytes_per_patch, "B", 1, "2 workers, tags included");
    bench_row_target(B, "sealed_vs_clear_bytes_per_patch", q21.bytes_per_patch / r21.bytes_per_patch,
                     "ratio", 1, "<= 1.05", 1.05, 0, 1, NULL);
    bsvc_handshakes(B);

    B->scene = small.label;
    B->polys = 32;
    bsvc_result_t rs;
    int ns;
    double ts = bsvc_median_run(B, &small, 2, 1, 0, &rs, &ns);
    bench_row(B, "service_iterations_per_s", ts > 0 ? rs.iterations / ts : NAN, "it/s", ns,
              "Cornell box, two 1-thread workers: the exchange's overhead");
    int its = 0;
    double single = bsvc_single(&small, 2, &its);
    bench_row(B, "single_iterations_per_s", single > 0 ? its / single : NAN, "it/s", 1, "single process, 2 threads");
    bench_row(B, "service_checkpoint_ms", rs.checkpoints ? 1e3 * rs.checkpoint_s / rs.checkpoints : NAN, "ms",
              rs.checkpoints, "mean per checkpoint");

    /* The scaling model's inputs: rooms and E1M1 (.map), a fixed 8
     * iterations each, and a generated level of 200k polygons (4: each of
     * its iterations is most of a second of compute), at 1..16 one-thread
     * workers. Solve-only jobs, the plain solve (rad_opts_default, as the
     * figures in docs/scaling.md): the outputs are not what is measured. */
    printf("\nscaling: the busiest process's bytes per iteration at 1..16 workers, and the model (docs/scaling.md)\n");
    bench_print_header();
    bsvc_scene_t e1 = {.label = "svc-e1m1", .map = 1, .max_iterations = 8};
    char e1path[4200];
    snprintf(e1path, sizeof e1path, "%s/scenes/quake/E1M1-edited-ents.map", B->o.scenes_dir);
    snprintf(e1.name, sizeof e1.name, "E1M1-edited-ents.map");
    big.max_iterations = 8;
    big.solve_only = 1;
    e1.solve_only = 1;
    /* E1M1 again with 4 shooters per leaf: iterations 4 or more times
     * longer for sums of about the same size (docs/scaling.md) */
    bsvc_scene_t e1s4 = e1;
    e1s4.label = "svc-e1m1-spl4";
    e1s4.shooters_per_leaf = 4;
    /* E1M1 once more with a .map's default rays by form factor
     * (bake_default_vis_adapt): less compute per iteration for the same
     * sums (its first 8 iterations: 127 ms against 188, one thread) */
    bsvc_scene_t e1va = e1;
    e1va.label = "svc-e1m1-adapt";
    e1va.vis_adapt = bake_default_vis_adapt(JOB_FORMAT_MAP);
    bsvc_scene_t g200 = {.label = "svc-gen200k", .threshold = 1e-3, .max_iterations = 4, .solve_only = 1};
    char gdir[64] = "";
    int g200_polys = 0;
    if (!B->o.quick && bsvc_gen200k(&g200, gdir, sizeof gdir, &g200_polys) != 0) {
        fprintf(stderr, "bench: cannot generate the 200k-polygon level\n");
        B->failures++;
    }
    struct { bsvc_scene_t *s; int polys; } sc[] = {{&big, 2047}, {&e1, 0}, {&e1va, 0}, {&e1s4, 0}, {&g200, g200_polys}};
    for (size_t i = 0; i < RB_COUNTOF(sc); i++) {
        if (sc[i].s == &g200 && !g200.obj.data)
            continue;
        if (sc[i].s == &e1 && bsvc_slurp(e1path, &e1.obj) != 0) {
            fprintf(stderr, "bench: cannot read %s\n", e1path);
            B->failures++;
            continue;
        }
        if (sc[i].s == &e1s4 || sc[i].s == &e1va) {
            if (!e1.obj.data)
                continue;
            sc[i].s->obj = e1.obj; /* e1's bytes, freed once below */
        }
        B->scene = sc[i].s->label;
        B->polys = sc[i].polys;
        int its1 = 0;
        double one = bsvc_single(sc[i].s, 1, &its1);
        double star_fit[2] = {0, 0};
        bsvc_scaling(B, sc[i].s, its1 > 0 ? one / its1 : NAN, 0, star_fit);
        bsvc_scaling(B, sc[i].s, its1 > 0 ? one / its1 : NAN, 1, star_fit);
    }
    free(e1.obj.data);
    free(g200.obj.data);
    free(g200.mtl.data);
    if (gdir[0]) {
        char cmd[128];
        snprintf(cmd, sizeof cmd, "rm -rf '%s'", gdir);
        if (system(cmd) != 0)
            fprintf(stderr, "bench: could not remove %s\n", gdir);
    }
    free(big.obj.data);
    free(big.mtl.data);
    free(small.obj.data);
    free(small.mtl.data);
}
