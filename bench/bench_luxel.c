/*
 * bench_luxel.c - radbake-bench's luxel phase (luxel.h): the lightmap lit
 * per luxel after a solve -- its counts, wall and CPU seconds and memory --
 * and the phase's shadow-ray throughput against the tracer's raw
 * throughput on exactly the same segments.
 *
 * The same segments: radbake-bench is linked with --wrap=trace_occluded,
 * --wrap=trace_occluded_many, --wrap=trace_first_hit and
 * --wrap=trace_first_hit_many (Makefile), so the
 * calls that common/ (direct.c, luxel.c, rad.c, ...) and the rest of the
 * bench make go through the wrappers below. They pass straight through (one
 * relaxed atomic load) unless a recording is on; a recording copies each
 * call -- its kind, end points and answers -- under a mutex, so the run
 * that records is slower and is never the timed one. A recording keeps
 * windows of BLUX_WINDOW consecutive calls, one window in `stride`, so
 * that at most about BLUX_MAX_RAYS rays are kept and the kept rays keep the
 * phase's order (neighbouring luxels, coherent rays) within a window.
 *
 * The replay traces the recorded calls, each with the function the phase
 * called, cut into one contiguous slice per thread, and checks that the
 * answers are the recorded ones (the tracer is deterministic); then it
 * traces the same rays again one by one (a batch of a few rays runs faster
 * alone than in a mostly empty packet; a packet's answers on a grazing ray
 * may differ from a single ray's, which is counted, not a failure). The
 * ratio is then (phase rays / phase seconds) / (recorded rays / the faster
 * replay's seconds) on the same thread count: what the phase delivers of
 * what the tracer could on its own rays, however they are traced. The
 * phase's rays are luxel_stats_t.rays, the
 * lightmap kernel's visibility rays (lightmap_t.stats.traces, luxel to
 * patch centre) among them; the recording checks that they are every call
 * it saw. With the final gather off every
 * ray is an occlusion test -- a shadow ray (point and spot lights, emitter
 * samples; a sun's is a first hit) or a kernel ray -- which is what
 * luxel_rays_vs_raw reports; with the gather on the rays also hold the
 * gather's probes and first-hit rays (luxel_all_rays_vs_raw, no target).
 */
#include "bench.h"

#include <math.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "luxel.h"
#include "rb.h"
#include "threads.h"
#include "trace.h"

#define BLUX_TARGET_VS_RAW 0.80  /* the issue's: phase shadow rays/s >= 80% of raw */
#define BLUX_MAX_RAYS 2000000    /* rays kept by a recording, about (~75 bytes each) */
#define BLUX_WINDOW 4096         /* consecutive calls kept together */
#define BLUX_MAX_BATCH 256       /* a trace_first_hit_many call's answers noted at once (luxel.c's batch) */

/* ---- the recording ------------------------------------------------------------ */

enum { BLUX_OCCLUDED = 0, BLUX_MANY = 1, BLUX_FIRST_HIT = 2, BLUX_FIRST_MANY = 3 };

typedef struct blux_call {
    uint8_t kind;
    int n;          /* targets (1 but for BLUX_MANY) */
    size_t first;   /* into pts: the origin, then the n targets */
    size_t ans;     /* into ans: the n answers */
} blux_call_t;

typedef struct blux_rec {
    blux_call_t *calls;
    size_t ncalls, cap_calls;
    vec3_t *pts;
    size_t npts, cap_pts;
    uint8_t *ans;   /* per target: blocked (occluded) or hit (first hit) */
    size_t nans, cap_ans;
    uint64_t seen_calls, seen_rays, rays; /* all calls and rays during the recording; rays kept */
    uint64_t stride;
} blux_rec_t;

static atomic_int blux_on;
static pthread_mutex_t blux_mu = PTHREAD_MUTEX_INITIALIZER;
static blux_rec_t *blux_rec;

int __real_trace_occluded(const tracer_t *t, vec3_t a, vec3_t b);
int __real_trace_first_hit(const tracer_t *t, vec3_t a, vec3_t b, trace_hit_t *hit);
void __real_trace_occluded_many(const tracer_t *t, vec3_t a, const vec3_t *b, int n, uint8_t *out);
void __real_trace_first_hit_many(const tracer_t *t, vec3_t a, const vec3_t *b, int n, trace_hit_t *hit);
void __wrap_trace_first_hit_many(const tracer_t *t, vec3_t a, const vec3_t *b, int n, trace_hit_t *hit);
int __wrap_trace_occluded(const tracer_t *t, vec3_t a, vec3_t b);
int __wrap_trace_first_hit(const tracer_t *t, vec3_t a, vec3_t b, trace_hit_t *hit);
void __wrap_trace_occluded_many(const tracer_t *t, vec3_t a, const vec3_t *b, int n, uint8_t *out);

static void *blux_grow(void *p, size_t *cap, size_t need, size_t elem)
{
    if (need <= *cap)
        return p;
    size_t c = *cap ? *cap : 1024;
    while (c < need)
        c *= 2;
    *cap = c;
    return rb_realloc(p, c * elem);
}

/* Note one call (under the mutex): kept if its window is. */
static void blux_note(int kind, vec3_t a, const vec3_t *b, int n, const uint8_t *ans)
{
    pthread_mutex_lock(&blux_mu);
    blux_rec_t *r = blux_rec;
    uint64_t call = r->seen_calls++;
    r->seen_rays += (uint64_t)n;
    if ((call / BLUX_WINDOW) % r->stride == 0) {
        r->calls = blux_grow(r->calls, &r->cap_calls, r->ncalls + 1, sizeof *r->calls);
        r->pts = blux_grow(r->pts, &r->cap_pts, r->npts + (size_t)n + 1, sizeof *r->pts);
        r->ans = blux_grow(r->ans, &r->cap_ans, r->nans + (size_t)n, 1);
        r->calls[r->ncalls++] = (blux_call_t){.kind = (uint8_t)kind, .n = n, .first = r->npts, .ans = r->nans};
        r->pts[r->npts++] = a;
        memcpy(&r->pts[r->npts], b, (size_t)n * sizeof *b);
        r->npts += (size_t)n;
        memcpy(&r->ans[r->nans], ans, (size_t)n);
        r->nans += (size_t)n;
        r->rays += (uint64_t)n;
    }
    pthread_mutex_unlock(&blux_mu);
}

int __wrap_trace_occluded(const tracer_t *t, vec3_t a, vec3_t b)
{
    int h = __real_trace_occluded(t, a, b);
    if (atomic_load_explicit(&blux_on, memory_order_relaxed)) {
        uint8_t o = (uint8_t)(h != 0);
        blux_note(BLUX_OCCLUDED, a, &b, 1, &o);
    }
    return h;
}

int __wrap_trace_first_hit(const tracer_t *t, vec3_t a, vec3_t b, trace_hit_t *hit)
{
    int h = __real_trace_first_hit(t, a, b, hit);
    if (atomic_load_explicit(&blux_on, memory_order_relaxed)) {
        uint8_t o = (uint8_t)(h != 0);
        blux_note(BLUX_FIRST_HIT, a, &b, 1, &o);
    }
    return h;
}

void __wrap_trace_occluded_many(const tracer_t *t, vec3_t a, const vec3_t *b, int n, uint8_t *out)
{
    __real_trace_occluded_many(t, a, b, n, out);
    if (n > 0 && atomic_load_explicit(&blux_on, memory_order_relaxed))
        blux_note(BLUX_MANY, a, b, n, out);
}

void __wrap_trace_first_hit_many(const tracer_t *t, vec3_t a, const vec3_t *b, int n, trace_hit_t *hit)
{
    __real_trace_first_hit_many(t, a, b, n, hit);
    if (n > 0 && atomic_load_explicit(&blux_on, memory_order_relaxed)) {
        uint8_t ans[BLUX_MAX_BATCH];
        for (int a0 = 0; a0 < n; a0 += BLUX_MAX_BATCH) { /* noted in calls of at most BLUX_MAX_BATCH */
            int m = RB_MIN(BLUX_MAX_BATCH, n - a0);
            for (int i = 0; i < m; i++)
                ans[i] = (uint8_t)(hit[a0 + i].poly >= 0);
            blux_note(BLUX_FIRST_MANY, a, b + a0, m, ans);
        }
    }
}

static void blux_rec_free(blux_rec_t *r)
{
    free(r->calls);
    free(r->pts);
    free(r->ans);
    memset(r, 0, sizeof *r);
}

/* ---- one run of the phase ----------------------------------------------------------- */

double bench_cpu(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* luxel_lightmap once; fills r. The lightmap is dropped. */
static int blux_once(const bench_luxel_in_t *in, const luxel_opts_t *lo, bench_luxel_run_t *r, rb_err_t *err)
{
    memset(r, 0, sizeof *r);
    double t0 = rb_now(), c0 = bench_cpu();
    lightmap_t *lm = luxel_lightmap(in->s, in->b, in->pvs, in->ps, in->t, in->radiance, in->luxel_size, lo,
                                    &r->st, err);
    r->wall_s = rb_now() - t0;
    r->cpu_s = bench_cpu() - c0;
    r->ok = lm != NULL;
    r->kernel_rays = lm ? (uint64_t)lm->stats.traces : 0;
    lightmap_free(lm);
    return r->ok ? 0 : -1;
}

/* The run of median phase time (bounce_s + luxel_s) of as many as the
 * budget allows (B->o.runs), into r; *runs how many. */
static int blux_median_run(bench_t *B, const bench_luxel_in_t *in, const luxel_opts_t *lo, bench_luxel_run_t *r,
                           int *runs, rb_err_t *err)
{
    bench_luxel_run_t all[BENCH_MAX_RUNS];
    double tm[BENCH_MAX_RUNS];
    int n = 0;
    while (bench_more_budget(B, tm, n, B->o.budget)) {
        if (blux_once(in, lo, &all[n], err) < 0)
            return -1;
        tm[n] = all[n].st.bounce_s + all[n].st.luxel_s;
        n++;
    }
    double med = bench_median(tm, n);
    int pick = 0;
    for (int k = 0; k < n; k++)
        if (fabs(tm[k] - med) < fabs(tm[pick] - med))
            pick = k;
    *r = all[pick];
    *runs = n;
    return 0;
}

/* bench_luxel, the phase run once, or (repeat) as blux_median_run. */
static int blux_luxel(bench_t *B, const bench_luxel_in_t *in, const luxel_opts_t *lo, const char *prefix,
                      bench_luxel_run_t *r, int repeat)
{
    rb_err_t err = {{0}};
    char m[64], note[320];
    int runs = 1;
    if ((repeat ? blux_median_run(B, in, lo, r, &runs, &err) : blux_once(in, lo, r, &err)) < 0) {
        snprintf(m, sizeof m, "%s_s", prefix);
        snprintf(note, sizeof note, "luxel_lightmap failed: %s", err.msg);
        bench_row(B, m, NAN, "s", 0, note);
        B->failures++;
        return -1;
    }
    const luxel_stats_t *st = &r->st;
    snprintf(m, sizeof m, "%s_luxels", prefix);
    snprintf(note, sizeof note, "luxel size %g, extra %d, gather %d%s", in->luxel_size, lo->extra ? lo->extra : 1,
             lo->gather, lo->gather ? "" : " (off: only shadow and kernel rays)");
    bench_row(B, m, (double)st->luxels, "", 1, note);
    snprintf(m, sizeof m, "%s_samples", prefix);
    bench_row(B, m, (double)st->samples, "", 1, "footprint points lit");
    snprintf(m, sizeof m, "%s_gathered", prefix);
    bench_row(B, m, (double)st->gathered, "", 1, "luxels whose bounce came from a final gather");
    snprintf(m, sizeof m, "%s_gather_nodes", prefix);
    bench_row(B, m, (double)st->gather_nodes, "", 1, "nodes the gather was taken at (luxel.h)");
    snprintf(m, sizeof m, "%s_gathered_self", prefix);
    bench_row(B, m, (double)st->gathered_self, "", 1, "of _gathered, luxels whose nodes were unusable (own gather)");
    snprintf(m, sizeof m, "%s_rays", prefix);
    bench_row(B, m, (double)st->rays, "rays", 1,
              lo->gather ? "every ray: shadow rays, gather probes and first hits, the kernel's (below)"
                         : "every ray: shadow rays of the luxels and the patches, the kernel's (below)");
    snprintf(m, sizeof m, "%s_kernel_rays", prefix);
    bench_row(B, m, (double)r->kernel_rays, "rays", 1,
              "of _rays, the lightmap kernel's visibility rays (luxel to patch, lightmap.h)");
    snprintf(m, sizeof m, "%s_bounce_s", prefix);
    bench_row(B, m, st->bounce_s, "s", runs, "the patches' direct estimates and bounce field");
    snprintf(m, sizeof m, "%s_s", prefix);
    bench_row(B, m, st->luxel_s, "s", runs, runs > 1 ? "lighting the texels (the run of median bounce_s + luxel_s)"
                                                     : "lighting the texels");
    snprintf(m, sizeof m, "%s_wall_s", prefix);
    bench_row(B, m, r->wall_s, "s", 1, "the whole luxel_lightmap call (atlas, bounce field, texels, face check)");
    snprintf(m, sizeof m, "%s_cpu_s", prefix);
    snprintf(note, sizeof note, "CPU seconds of the call, all threads; / %d threads = %.2f s", B->nthreads,
             r->cpu_s / B->nthreads);
    bench_row(B, m, r->cpu_s, "s", 1, note);
    double t = st->bounce_s + st->luxel_s;
    snprintf(m, sizeof m, "%s_rays_per_s", prefix);
    snprintf(note, sizeof note, "rays / (bounce_s + luxel_s), %d threads", B->nthreads);
    bench_row(B, m, t > 0 ? (double)st->rays / t : NAN, "rays/s", 1, note);
    snprintf(m, sizeof m, "%s_peak_rss", prefix);
    bench_row(B, m, (double)rb_peak_rss() / (1 << 20), "MiB", 1, "process peak so far");
    return 0;
}

int bench_luxel(bench_t *B, const bench_luxel_in_t *in, const luxel_opts_t *lo, const char *prefix,
                bench_luxel_run_t *r)
{
    return blux_luxel(B, in, lo, prefix, r, 0);
}

/* ---- the replay -------------------------------------------------------------------- */

typedef struct blux_job {
    const tracer_t *t;
    const blux_rec_t *r;
    int slices;
    int single;         /* 1: every ray alone (trace_occluded, trace_first_hit), batches too */
    uint64_t *differ;   /* per slice: answers unlike the recorded ones */
    uint8_t (*out)[64]; /* per slice: trace_occluded_many's answers, in chunks */
} blux_job_t;

static void blux_slice(void *ud, int index, int thread)
{
    blux_job_t *j = ud;
    const blux_rec_t *r = j->r;
    size_t lo = r->ncalls * (size_t)index / (size_t)j->slices, hi = r->ncalls * (size_t)(index + 1) / (size_t)j->slices;
    uint64_t differ = 0;
    uint8_t *out = j->out[index];
    for (size_t c = lo; c < hi; c++) {
        const blux_call_t *k = &r->calls[c];
        const vec3_t *p = &r->pts[k->first];
        const uint8_t *ans = &r->ans[k->ans];
        if (k->kind == BLUX_OCCLUDED) {
            differ += (uint8_t)(__real_trace_occluded(j->t, p[0], p[1]) != 0) != ans[0];
        } else if (k->kind == BLUX_FIRST_HIT) {
            trace_hit_t h;
            differ += (uint8_t)(__real_trace_first_hit(j->t, p[0], p[1], &h) != 0) != ans[0];
        } else if (j->single) {
            for (int i = 0; i < k->n; i++) {
                trace_hit_t h;
                int got = k->kind == BLUX_FIRST_MANY ? __real_trace_first_hit(j->t, p[0], p[1 + i], &h) != 0
                                                     : __real_trace_occluded(j->t, p[0], p[1 + i]) != 0;
                differ += (uint8_t)got != (ans[i] != 0);
            }
        } else if (k->kind == BLUX_FIRST_MANY) {
            trace_hit_t h[BLUX_MAX_BATCH];
            __real_trace_first_hit_many(j->t, p[0], &p[1], k->n, h);
            for (int i = 0; i < k->n; i++)
                differ += (uint8_t)(h[i].poly >= 0) != ans[i];
        } else {
            /* In chunks of 64 (direct.c asks for at most DIRECT_MAX_SAMPLES = 64 at once). */
            for (int a = 0; a < k->n; a += 64) {
                int m = RB_MIN(64, k->n - a);
                __real_trace_occluded_many(j->t, p[0], &p[1 + a], m, out);
                for (int i = 0; i < m; i++)
                    differ += (out[i] != 0) != (ans[a + i] != 0);
            }
        }
    }
    j->differ[index] = differ;
}

/* The median seconds of replaying the recording as j says, on B->nthreads
 * threads; *runs filled, answers unlike the recorded ones added to
 * *differ (each run counts them again: any is a failure). */
static double blux_replay(bench_t *B, blux_job_t *j, int *runs, uint64_t *differ)
{
    int nt = B->nthreads;
    double tm[BENCH_MAX_RUNS];
    int n = 0;
    while (bench_more_budget(B, tm, n, B->o.budget)) {
        double t0 = rb_now();
        threads_run(nt, nt, blux_slice, j);
        tm[n++] = rb_now() - t0;
    }
    for (int k = 0; k < nt; k++)
        *differ += j->differ[k];
    *runs = n;
    return bench_median(tm, n);
}

/* Record one run of the phase with lo (at most about BLUX_MAX_RAYS rays of
 * the expected `rays`), then replay it twice: the calls as the phase made
 * them, and every ray alone. The tracer's raw rate on those rays is the
 * faster of the two medians (rays/s on B->nthreads threads: a batch of a
 * few rays runs faster alone, a full one as packets); *per_call and
 * *per_ray get both, *runs filled, answers unlike the recorded ones added
 * to *differ (as called, over every run) and *single_differ (one by one,
 * per run). NAN on failure. */
static double blux_raw(bench_t *B, const bench_luxel_in_t *in, const luxel_opts_t *lo, uint64_t rays, int *runs,
                       uint64_t *differ, uint64_t *single_differ, blux_rec_t *rec, double *per_call,
                       double *per_ray)
{
    *per_call = *per_ray = NAN;
    memset(rec, 0, sizeof *rec);
    /* Calls carry one ray each but for emitter samples (up to 64): the
     * stride over calls is a bound, not an exact share. */
    rec->stride = RB_MAX(1, (rays + BLUX_MAX_RAYS - 1) / BLUX_MAX_RAYS);
    bench_luxel_run_t run;
    rb_err_t err = {{0}};
    blux_rec = rec;
    atomic_store(&blux_on, 1);
    int rc = blux_once(in, lo, &run, &err);
    atomic_store(&blux_on, 0);
    blux_rec = NULL;
    *runs = 0;
    *differ = *single_differ = 0;
    if (rc < 0 || rec->ncalls == 0)
        return NAN;
    int nt = B->nthreads, runs1;
    blux_job_t j = {.t = in->t, .r = rec, .slices = nt, .differ = rb_calloc((size_t)nt, sizeof *j.differ),
                    .out = rb_malloc((size_t)nt * sizeof *j.out)};
    double t = blux_replay(B, &j, runs, differ);
    j.single = 1;
    double t1 = blux_replay(B, &j, &runs1, single_differ);
    free(j.differ);
    free(j.out);
    *per_call = t > 0 ? (double)rec->rays / t : NAN;
    *per_ray = t1 > 0 ? (double)rec->rays / t1 : NAN;
    *runs = RB_MIN(*runs, runs1);
    *single_differ /= (uint64_t)RB_MAX(runs1, 1); /* the same rays each run: per run */
    return fmax(*per_call, *per_ray);
}

/* The rows of one comparison: the phase's rate (phase) against the replay. */
static void blux_compare(bench_t *B, const bench_luxel_in_t *in, const luxel_opts_t *lo,
                         const bench_luxel_run_t *phase, const char *prefix, const char *ratio_name, int judged)
{
    char m[64], note[320], target[32];
    int runs;
    uint64_t differ, single_differ;
    blux_rec_t rec;
    double per_call, per_ray;
    double raw = blux_raw(B, in, lo, phase->st.rays, &runs, &differ, &single_differ, &rec, &per_call, &per_ray);
    double t = phase->st.bounce_s + phase->st.luxel_s;
    uint64_t all = phase->st.rays;
    double rate = t > 0 ? (double)all / t : NAN;
    uint64_t single = 0, many = 0, first = 0, first_many = 0;
    for (size_t c = 0; c < rec.ncalls; c++) {
        const blux_call_t *k = &rec.calls[c];
        *(k->kind == BLUX_OCCLUDED  ? &single
          : k->kind == BLUX_MANY    ? &many
          : k->kind == BLUX_FIRST_HIT ? &first
                                    : &first_many) += (uint64_t)k->n;
    }
    snprintf(m, sizeof m, "%s_raw_rays", prefix);
    snprintf(note, sizeof note, "recorded of %llu traced in that run (%s rays); %llu trace_occluded, "
             "%llu in trace_occluded_many, %llu trace_first_hit, %llu in trace_first_hit_many",
             (unsigned long long)rec.seen_rays, rec.seen_rays == all ? "=" : "UNLIKE", (unsigned long long)single,
             (unsigned long long)many, (unsigned long long)first, (unsigned long long)first_many);
    bench_row(B, m, (double)rec.rays, "rays", 1, note);
    snprintf(m, sizeof m, "%s_raw_calls_per_core", prefix);
    bench_row(B, m, per_call / B->nthreads, "rays/s", runs, "the recorded calls replayed alone as the phase made them");
    snprintf(m, sizeof m, "%s_raw_rays_per_core", prefix);
    snprintf(note, sizeof note, "the same rays replayed one by one (%llu answered unlike their packet's, per run)",
             (unsigned long long)single_differ);
    bench_row(B, m, per_ray / B->nthreads, "rays/s", runs, note);
    snprintf(m, sizeof m, "%s_raw_per_s", prefix);
    snprintf(note, sizeof note, "the faster of the two replays, %d threads (a contiguous slice each)", B->nthreads);
    bench_row(B, m, raw, "rays/s", runs, note);
    snprintf(m, sizeof m, "%s_raw_per_core", prefix);
    bench_row(B, m, raw / B->nthreads, "rays/s", runs, "");
    snprintf(m, sizeof m, "%s_phase_per_core", prefix);
    bench_row(B, m, rate / B->nthreads, "rays/s", 1, "rays / (bounce_s + luxel_s) / threads");
    snprintf(target, sizeof target, ">= %.2f", BLUX_TARGET_VS_RAW);
    snprintf(note, sizeof note, "%s, %d threads; every ray the phase traced, over its bounce_s + luxel_s",
             lo->gather ? "shadow, kernel, gather probe and gather first-hit rays vs the same replayed"
                        : "gather off: shadow and kernel occlusion rays only vs the same replayed",
             B->nthreads);
    if (judged)
        bench_row_target(B, ratio_name, rate / raw, "ratio", runs, target, BLUX_TARGET_VS_RAW, 1, !isnan(raw), note);
    else
        bench_row(B, ratio_name, rate / raw, "ratio", runs, note);
    if (differ) {
        snprintf(m, sizeof m, "%s_replay_mismatch", prefix);
        bench_row(B, m, (double)differ, "rays", 1, "replayed answers unlike the phase's");
        B->failures++;
    }
    blux_rec_free(&rec);
}

void bench_luxel_rays(bench_t *B, const bench_luxel_in_t *in, const luxel_opts_t *lo,
                      const bench_luxel_run_t *with_gather)
{
    luxel_opts_t so = *lo;
    so.gather = 0;
    bench_luxel_run_t shadow;
    if (blux_luxel(B, in, &so, "luxel_shadow", &shadow, 1) == 0)
        blux_compare(B, in, &so, &shadow, "luxel_shadow", "luxel_rays_vs_raw", 1);
    if (with_gather && with_gather->ok && lo->gather > 0)
        blux_compare(B, in, lo, with_gather, "luxel_all", "luxel_all_rays_vs_raw", 0);
}
