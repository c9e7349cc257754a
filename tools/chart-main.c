/*
 * chart-main.c - radbake-chart: the speed/accuracy sweep of `make chart`.
 *
 *     radbake-chart [--quick] [--out DIR] [--threads N] [--scene NAME]
 *
 * Per bench scene (the Cornell box, a generated 4 x 3 room level, a
 * closed furnace room at rho 0.95), a reference independent of the
 * method measured:
 *
 *   furnace  the closed form e / (1 - rho) on every patch;
 *   others   a converged fine solution (patches half the default size,
 *            16 visibility rays, threshold 1e-6; --quick: the default
 *            size, 8 rays, 1e-5), computed once and cached under
 *            DIR/ref/ keyed by its settings;
 *   cornell  also the path tracer's face means (pt_estimate), written
 *            beside the converged radiosity's with the tracer's standard
 *            error (DIR/cornell-pathtrace.csv).
 *
 * Then the sweep: every combination of form factor (area, point),
 * overshooting (off, on), visibility rays (area: 1, 4, 16) and patch size
 * (2, 1.4, 1, 0.7 x the default, the furnace's twice that; --quick 2, 1),
 * and at the defaults
 * otherwise one setting changed at a time: PVS off, each other trace
 * backend (brute force on the Cornell box only, not --quick), one
 * thread, shooters per leaf 4, 1, 16 (--quick: 4). A run is solved to the
 * smallest threshold (1e-4; --quick 1e-3) and a row is written each time
 * the residual first falls below 1e-1, 1e-2, 1e-3, 1e-4: rad_solve stops
 * at exactly that state when given that threshold, so each row is the run
 * with that threshold. Its time is the setup (BSP, portals, PVS, patches,
 * tracer) plus the solve up to that iteration, less the time the chart
 * spent measuring errors. Rays, iterations, errors (tools/chart.h) and the
 * peak resident memory of the run are recorded.
 *
 * The runs at default size and rays of each method also record residual
 * and true error after every iteration (DIR/convergence.csv). The Pareto
 * front of (time, RMS error) per scene goes to DIR/front.csv and a summary
 * (default, fastest, most accurate) to stdout.
 *
 * Runs are capped (--quick 20 s, else 120 s of solve each): a capped run
 * has rows only for the thresholds it reached.
 */
#include "chart.h"
#include "genlevel.h"
#include "lmcheck.h"
#include "luxel.h"
#include "obj.h"
#include "pathtrace.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#define NTHRESH 4
static const double THRESH[NTHRESH] = {1e-1, 1e-2, 1e-3, 1e-4};

typedef struct cfg {
    rad_ff_t ff;
    int overshoot;
    int vis_rays;
    double size;        /* x the default patch size */
    int pvs;
    trace_backend_t be;
    int threads;
    int spl;            /* shooters per leaf */
    int adapt;          /* 0 uniform patches, else bake_opts_t.adapt's levels */
    const char *vary;   /* what this run changes from its method's grid ("" for grid runs) */
} cfg_t;

typedef struct scene_def {
    const char *name;
    scene_t *(*make)(const char *src, rb_err_t *err); /* NULL with err set on failure */
    int closed_form;    /* reference: rho/e of the furnace */
    double base;        /* patch sizes are this x the sweep's factors x the default */
} scene_def_t;

static scene_t *make_cornell(const char *src, rb_err_t *err)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/scenes/cornell/CornellBox-Original.obj", src);
    scene_t *s = scene_new();
    if (obj_load(s, path, err) < 0) {
        scene_free(s);
        return NULL;
    }
    return s;
}

static scene_t *make_level(const char *src, rb_err_t *err)
{
    scene_t *s = scene_new();
    genlevel_opts_t go = {.rooms_x = 4, .rooms_y = 3, .seed = 1};
    if (genlevel_build(s, &go, err) < 0) {
        scene_free(s);
        return NULL;
    }
    return s;
}

#define FURNACE_RHO 0.95
#define FURNACE_E 1.0

static scene_t *make_furnace(const char *src, rb_err_t *err)
{
    return chart_scene_furnace(FURNACE_RHO, FURNACE_E);
}

static const scene_def_t SCENES[] = {
    {"cornell", make_cornell, 0, 1},
    {"level", make_level, 0, 1},
    /* twice the default patch size: the answer is uniform, and at rho 0.95
     * a default-size solve to 1e-4 alone takes minutes */
    {"furnace", make_furnace, 1, 2},
};
#define NSCENES ((int)(sizeof SCENES / sizeof SCENES[0]))

/* ---- the output ------------------------------------------------------------ */

typedef struct row {
    int scene;
    char method[32];
    cfg_t c;
    double threshold, time, setup, rays, residual;
    int patches, iterations;
    chart_err_t e;
    double balance, escaped;
    double peak_mb;
    int is_default;
    /* The lightmap as a viewer reads it (the luxel phase at the bake's
     * default luxel) against the path tracer at points of the Cornell
     * box's floor and back wall: RMS relative error and the fraction
     * within 5%; NAN where not measured (luxel_t). */
    double luxel_rms, luxel_within5;
} row_t;

/* The luxel measure's points and their path-traced radiance (Cornell). */
typedef struct luxref {
    lmc_point_t *p;
    pt_result_t *ref;
    int n;
} luxref_t;

typedef struct chart {
    int quick;
    const char *out, *src;
    int threads;
    row_t *rows;
    int nrows, cap;
    FILE *conv;
    const char *only;
    int adaptive_only;     /* --adaptive: only uniform against adaptive patches */
    luxref_t lux;          /* n 0: no luxel measure for the scene being swept */
} chart_t;

static const char *method_name(const cfg_t *c, char *buf, size_t n)
{
    snprintf(buf, n, "%s%s", c->ff == RAD_FF_AREA ? "area" : "point", c->overshoot ? "+overshoot" : "");
    return buf;
}

/* Put what in front of err's message (a failure code of a callee that
 * filled err), so that main can print "radbake-chart: <what>: <why>".
 * Returns code. */
static int fail(rb_err_t *err, int code, const char *what)
{
    char why[sizeof err->msg];
    snprintf(why, sizeof why, "%s", err->msg);
    return rb_err_set(err, code, "%s: %s", what, why);
}

/* The same for a failed call that set errno (fopen): RB_EIO. */
static int fail_errno(rb_err_t *err, const char *what)
{
    return rb_err_set(err, RB_EIO, "%s: %s", what, strerror(errno));
}

/* ---- one run ------------------------------------------------------------------ */

typedef struct run {
    chart_t *ch;
    int scene;
    const cfg_t *c;
    bake_t *k;
    const rad_state_t *st;
    const vec3_t *ref;     /* per patch of k->patches */
    double measure_s;      /* time spent measuring, subtracted */
    double cap_s;
    int next;              /* next threshold to record */
    int record;            /* write the convergence curve */
    int is_default;
    char method[32];
} run_t;

/* The luxel measure of the solution st of bake k (chart_t.lux's points):
 * the luxel phase as a bake lights it, read through the UVs a viewer
 * uses (lmcheck.h), against the path tracer. */
static void luxel_measure(const chart_t *ch, const bake_t *k, const rad_state_t *st, double *rms, double *within5)
{
    *rms = *within5 = NAN;
    const scene_t *s = k->scene;
    double luxel = bake_luxel_size(k);
    luxel_opts_t lo = {.threads = ch->threads, .seed = rad_opts_default().seed, .gather = LUXEL_GATHER,
                       .no_pvs = k->pvs == NULL};
    rb_err_t err;
    lightmap_t *lm = luxel_lightmap(s, k->bsp, k->pvs, k->patches, k->tracer, st->radiance, luxel, &lo, NULL, &err);
    if (!lm) {
        fprintf(stderr, "  luxels: %s\n", err.msg);
        return;
    }
    lmc_bake_t *bk = lmc_bake_from_lightmap(s, lm, luxel); /* the files' reading, without the files */
    vec3_t *got = rb_malloc((size_t)ch->lux.n * sizeof *got);
    for (int i = 0; i < ch->lux.n; i++)
        lmc_lookup(bk, ch->lux.p[i].poly, ch->lux.p[i].x, &got[i]);
    lmc_summary_t sum, all;
    lmc_summarize(ch->lux.p, ch->lux.n, got, ch->lux.ref, 1, &sum, &all);
    *rms = all.rms;
    *within5 = all.within5;
    free(got);
    lmc_bake_free(bk);
    lightmap_free(lm);
}

static void run_row(run_t *r, double threshold, double elapsed)
{
    chart_t *ch = r->ch;
    rb_grow(&ch->rows, &ch->cap, ch->nrows + 1, sizeof *ch->rows);
    row_t *w = &ch->rows[ch->nrows++];
    memset(w, 0, sizeof *w);
    w->scene = r->scene;
    snprintf(w->method, sizeof w->method, "%s", r->method);
    w->c = *r->c;
    w->threshold = threshold;
    w->time = r->k->t.prepare + elapsed;
    w->setup = r->k->t.prepare;
    w->rays = (double)r->st->rays;
    w->residual = rad_residual(r->st);
    w->patches = r->k->patches->n;
    w->iterations = r->st->iteration;
    chart_errors(r->k->scene, r->k->patches, r->st->radiance, r->ref, &w->e);
    w->balance = chart_balance_error(r->st);
    vec3_t x = r->st->escaped, e = r->st->emitted;
    w->escaped = (x.x + x.y + x.z) / (e.x + e.y + e.z);
    w->peak_mb = (double)chart_peak_rss() / (1 << 20);
    w->is_default = r->is_default && threshold == rad_opts_default().threshold;
    w->luxel_rms = w->luxel_within5 = NAN;
    /* The luxels at the default threshold (quick: at the default patch size only). */
    if (ch->lux.n > 0 && threshold == rad_opts_default().threshold && (!ch->quick || r->c->size == 1))
        luxel_measure(ch, r->k, r->st, &w->luxel_rms, &w->luxel_within5);
}

static int run_progress(void *ud, int iteration, double residual, uint64_t rays, double elapsed)
{
    run_t *r = ud;
    double t0 = rb_now();
    double solve = elapsed - r->measure_s;
    while (r->next < NTHRESH && residual < THRESH[r->next] && THRESH[r->next] >= (r->ch->quick ? 1e-3 : 1e-4))
        run_row(r, THRESH[r->next++], solve);
    if (r->record) {
        chart_err_t e;
        chart_errors(r->k->scene, r->k->patches, r->st->radiance, r->ref, &e);
        fprintf(r->ch->conv, "%s,%s,%d,%.6g,%.6g,%.6g,%.6g\n", SCENES[r->scene].name, r->method, iteration,
                r->k->t.prepare + solve, residual, e.rms, (double)rays);
    }
    r->measure_s += rb_now() - t0;
    return solve > r->cap_s;
}

/* The reference per patch of k->patches. */
typedef struct reference {
    patch_set_t *ps;   /* the fine patching (NULL: closed form) */
    vec3_t *L;
    bake_t *k;         /* what ps belongs to */
} reference_t;

/* One run of c on scene si: its rows (and convergence curve when record).
 * Returns 0, or the failure code with err set. */
static int run_one(chart_t *ch, int si, const cfg_t *c, const reference_t *ref, int record, int is_default,
                   rb_err_t *err)
{
    chart_peak_reset();
    scene_t *s = SCENES[si].make(ch->src, err);
    if (!s)
        return fail(err, err->code, SCENES[si].name);
    bake_t *k = chart_bake_open(s, c->size * SCENES[si].base, c->adapt, c->pvs, c->be, err);
    if (!k)
        return fail(err, err->code, SCENES[si].name);
    vec3_t *rv = rb_malloc((size_t)RB_MAX(k->patches->n, 1) * sizeof *rv);
    if (ref->ps)
        chart_resample(k->patches, ref->ps, ref->L, rv);
    else
        for (int i = 0; i < k->patches->n; i++)
            rv[i] = v3_scale(v3(1, 1, 1), FURNACE_E / (1 - FURNACE_RHO));
    rad_opts_t o = rad_opts_default();
    o.ff = c->ff;
    o.overshoot = c->overshoot;
    o.vis_rays = c->vis_rays;
    o.no_pvs = !c->pvs;
    o.threads = c->threads;
    o.shooters_per_leaf = c->spl;
    o.threshold = ch->quick ? 1e-3 : 1e-4;
    rad_state_t *st = rad_state_new(k->rs);
    run_t r = {ch, si, c, k, st, rv, 0, ch->quick ? 20 : 120, 0, record, is_default, {0}};
    method_name(c, r.method, sizeof r.method);
    double t0 = rb_now();
    int why = rad_solve(k->rs, st, &o, run_progress, &r);
    double wall = rb_now() - t0;
    fprintf(stderr, "  %-8s %-16s rays %2d size x%-4g pvs %d %-6s thr %d spl %2d %-10s %6d patches %6d it  %7.2f s%s\n",
            SCENES[si].name, r.method, c->vis_rays, c->size * SCENES[si].base, c->pvs, trace_backend_name(c->be), c->threads, c->spl,
            c->vary, k->patches->n, st->iteration, wall, why == RAD_STOPPED ? "  (capped)" : "");
    rad_state_free(st);
    free(rv);
    bake_free(k);
    return 0;
}

/* ---- references ------------------------------------------------------------------ */

static void ref_free(reference_t *ref);

/* The reference of scene si into ref (from the cache under ch->out when it
 * holds one, else solved and cached). Returns 0, or the failure code with
 * err set and ref freed. A cache that cannot be read is not a failure: it
 * is recomputed. */
static int ref_build(chart_t *ch, int si, reference_t *ref, rb_err_t *err)
{
    memset(ref, 0, sizeof *ref);
    if (SCENES[si].closed_form)
        return 0;
    double size = ch->quick ? 1.0 : 0.5, thr = ch->quick ? 1e-5 : 1e-6;
    int rays = ch->quick ? 8 : 16;
    scene_t *s = SCENES[si].make(ch->src, err);
    if (!s)
        return fail(err, err->code, SCENES[si].name);
    ref->k = chart_bake_open(s, size * SCENES[si].base, 0, 1, trace_default_backend(), err);
    if (!ref->k)
        return fail(err, err->code, SCENES[si].name);
    ref->ps = ref->k->patches;
    ref->L = rb_malloc((size_t)RB_MAX(ref->ps->n, 1) * sizeof *ref->L);
    char path[4096];
    snprintf(path, sizeof path, "%s/ref/%s-s%g-r%d-t%g.bin", ch->out, SCENES[si].name, size, rays, thr);
    rb_err_t lerr = {{0}};
    if (chart_ref_load(path, ref->ps, ref->L, &lerr) == 0) {
        fprintf(stderr, "  %s: reference from %s (%d patches)\n", SCENES[si].name, path, ref->ps->n);
        return 0;
    }
    double t0 = rb_now();
    rad_opts_t o = rad_opts_default();
    o.vis_rays = rays;
    o.threshold = thr;
    o.threads = ch->threads;
    rad_state_t *st = rad_state_new(ref->k->rs);
    int why = rad_solve(ref->k->rs, st, &o, NULL, NULL);
    memcpy(ref->L, st->radiance, (size_t)ref->ps->n * sizeof *ref->L);
    fprintf(stderr, "  %s: reference %d patches, %d iterations, residual %.2e, %.1f s%s -> %s\n", SCENES[si].name,
            ref->ps->n, st->iteration, rad_residual(st), rb_now() - t0, why == RAD_CONVERGED ? "" : " (NOT converged)",
            path);
    rad_state_free(st);
    int rc = chart_ref_save(path, ref->ps, ref->L, err);
    if (rc < 0) {
        ref_free(ref);
        return fail(err, rc, "reference");
    }
    return 0;
}

static void ref_free(reference_t *ref)
{
    free(ref->L);
    if (ref->ps)
        bake_free(ref->k);
    memset(ref, 0, sizeof *ref);
}

/* The Cornell box: the converged reference's face means against the path
 * tracer's, with its standard error. Returns 0, or the failure code with
 * err set. */
static int cornell_pathtrace(chart_t *ch, const reference_t *ref, rb_err_t *err)
{
    const scene_t *s = ref->k->scene;
    int rc = 0;
    int *group = rb_malloc((size_t)s->npolys * sizeof *group);
    int ng = pt_groups_by_face(s, group);
    vec3_t *sum = rb_calloc((size_t)ng, sizeof *sum);
    double *area = rb_calloc((size_t)ng, sizeof *area);
    for (int i = 0; i < ref->ps->n; i++) {
        int g = group[ref->ps->p[i].poly];
        sum[g] = v3_add(sum[g], v3_scale(ref->L[i], ref->ps->p[i].area));
        area[g] += ref->ps->p[i].area;
    }
    pt_opts_t o = pt_opts_default();
    o.samples = ch->quick ? 1 << 14 : 1 << 18;
    o.threads = ch->threads;
    o.seed = 11;
    pt_result_t *res = rb_calloc((size_t)ng, sizeof *res);
    double t0 = rb_now();
    if ((rc = pt_estimate(s, ref->k->tracer, group, ng, &o, res, err)) < 0) {
        fail(err, rc, "pathtrace");
        goto out;
    }
    char path[4096];
    snprintf(path, sizeof path, "%s/cornell-pathtrace.csv", ch->out);
    FILE *f = fopen(path, "w");
    if (!f) {
        rc = fail_errno(err, path);
        goto out;
    }
    fprintf(f, "face,material,radiosity,pathtrace,se,diff_in_se,rel_diff\n");
    int within = 0, faces = 0;
    double worst = 0;
    for (int g = 0; g < ng; g++) {
        if (!res[g].samples)
            continue;
        int poly = 0;
        while (group[poly] != g)
            poly++;
        double r = chart_grey(sum[g]) / area[g], p = chart_grey(res[g].mean), se = chart_grey(res[g].se);
        double z = se > 0 ? (r - p) / se : 0;
        faces++;
        within += fabs(z) <= 3;
        worst = fmax(worst, fabs(z));
        fprintf(f, "%d,%s,%.6g,%.6g,%.3g,%.2f,%.4f\n", g, s->mats[s->polys[poly].material].name, r, p, se, z,
                p != 0 ? r / p - 1 : 0);
    }
    fclose(f);
    fprintf(stderr, "  cornell: path tracer %d samples per face, %.1f s: %d of %d faces within 3 se of the reference "
                    "(worst %.1f se) -> %s\n",
            o.samples, rb_now() - t0, within, faces, worst, path);
out:
    free(res);
    free(sum);
    free(area);
    free(group);
    return rc;
}

/* ---- the luxel measure's reference ------------------------------------------------- */

#define LUXREF_MAGIC 0x4c555831u /* "LUX1" */

/* The points of the Cornell box's floor and back wall (lmcheck.h's grid,
 * 24 a side, a default luxel off the outlines) and the path tracer's
 * radiance at each, from the cache under ch->out when it holds the same
 * points, else traced and cached. Returns 0, or the failure code with err
 * set (ch->lux empty). */
static int luxref_build(chart_t *ch, const reference_t *ref, rb_err_t *err)
{
    const bake_t *k = ref->k;
    const scene_t *s = k->scene;
    int nfaces = lmc_face_count(s), fl = scene_find_material(s, "floor"), bw = scene_find_material(s, "backWall");
    int *face_group = rb_malloc((size_t)RB_MAX(nfaces, 1) * sizeof *face_group);
    for (int f = 0; f < nfaces; f++)
        face_group[f] = -1;
    for (int i = 0; i < s->npolys; i++)
        if (s->polys[i].material == fl || s->polys[i].material == bw)
            face_group[s->poly_face ? s->poly_face[i] : i] = 0;
    /* the margin: one luxel of the default bake's (the patch size here is the reference's) */
    double luxel = lightmap_fit_luxel(s, patch_default_size(s) * SCENES[0].base / LUXEL_DEFAULT_DIV);
    lmc_grid_opts_t go = {.grid = 24, .margin = luxel};
    lmc_grid_stats_t gs;
    luxref_t *L = &ch->lux;
    int rc = lmc_grid(s, k->tracer, face_group, nfaces, &go, &L->p, &L->n, &gs, err);
    free(face_group);
    if (rc < 0 || L->n == 0) {
        free(L->p);
        memset(L, 0, sizeof *L);
        return rc < 0 ? fail(err, rc, "luxel points") : rb_err_set(err, RB_EEMPTY, "luxel points: none");
    }
    for (int i = 0; i < L->n; i++)
        L->p[i].group = 0;
    L->ref = rb_calloc((size_t)L->n, sizeof *L->ref);
    pt_opts_t o = pt_opts_default();
    o.samples = ch->quick ? 1 << 12 : 1 << 14;
    o.threads = ch->threads;
    o.seed = 13;
    char path[4096];
    snprintf(path, sizeof path, "%s/ref/cornell-points-g%d-s%d.bin", ch->out, go.grid, o.samples);
    FILE *f = fopen(path, "rb");
    if (f) {
        uint32_t magic = 0, n = 0;
        int ok = fread(&magic, 4, 1, f) == 1 && fread(&n, 4, 1, f) == 1 && magic == LUXREF_MAGIC &&
                 n == (uint32_t)L->n;
        for (int i = 0; ok && i < L->n; i++) {
            vec3_t x;
            ok = fread(&x, sizeof x, 1, f) == 1 && fread(&L->ref[i].mean, sizeof(vec3_t), 1, f) == 1 &&
                 fread(&L->ref[i].se, sizeof(vec3_t), 1, f) == 1 && v3_dist(x, L->p[i].x) == 0;
            L->ref[i].samples = o.samples;
        }
        fclose(f);
        if (ok) {
            fprintf(stderr, "  cornell: luxel reference from %s (%d points)\n", path, L->n);
            return 0;
        }
    }
    double t0 = rb_now();
    pt_point_t *pp = rb_malloc((size_t)L->n * sizeof *pp);
    for (int i = 0; i < L->n; i++)
        pp[i] = (pt_point_t){L->p[i].x, L->p[i].poly};
    rc = pt_points(s, k->tracer, pp, L->n, &o, L->ref, err);
    free(pp);
    if (rc < 0) {
        free(L->p);
        free(L->ref);
        memset(L, 0, sizeof *L);
        return fail(err, rc, "luxel reference");
    }
    double rse = 0;
    for (int i = 0; i < L->n; i++) {
        double y = lmc_luminance(L->ref[i].mean);
        rse += y > 0 ? lmc_luminance(L->ref[i].se) / y : 0;
    }
    fprintf(stderr, "  cornell: luxel reference, %d points x %d paths, %.1f s, noise %.2f%% -> %s\n", L->n, o.samples,
            rb_now() - t0, 100 * rse / L->n, path);
    f = fopen(path, "wb");
    if (f) {
        uint32_t magic = LUXREF_MAGIC, n = (uint32_t)L->n;
        int ok = fwrite(&magic, 4, 1, f) == 1 && fwrite(&n, 4, 1, f) == 1;
        for (int i = 0; ok && i < L->n; i++)
            ok = fwrite(&L->p[i].x, sizeof(vec3_t), 1, f) == 1 && fwrite(&L->ref[i].mean, sizeof(vec3_t), 1, f) == 1 &&
                 fwrite(&L->ref[i].se, sizeof(vec3_t), 1, f) == 1;
        if (fclose(f) != 0 || !ok)
            remove(path); /* a cache that did not land is traced again next time */
    }
    return 0;
}

static void luxref_free(luxref_t *L)
{
    free(L->p);
    free(L->ref);
    memset(L, 0, sizeof *L);
}

/* ---- the sweep ------------------------------------------------------------------------ */

static cfg_t cfg_default(void)
{
    rad_opts_t o = rad_opts_default();
    cfg_t c = {o.ff, o.overshoot, o.vis_rays, 1.0, !o.no_pvs, trace_default_backend(), o.threads,
               o.shooters_per_leaf, 0, ""};
    return c;
}

/* The reference and every run of scene si. Returns 0, or the failure code
 * of the first step that failed (the runs after it are not made) with err
 * set. */
static int sweep_scene(chart_t *ch, int si, rb_err_t *err)
{
    reference_t ref;
    int rc = ref_build(ch, si, &ref, err);
    if (rc < 0)
        return rc;
    if (!strcmp(SCENES[si].name, "cornell") && (rc = cornell_pathtrace(ch, &ref, err)) < 0)
        goto out;
    if (!strcmp(SCENES[si].name, "cornell") && (rc = luxref_build(ch, &ref, err)) < 0)
        goto out;
    static const double sizes_full[] = {2, 1.4, 1, 0.7}, sizes_quick[] = {2, 1};
    static const int rays_full[] = {1, 4, 16}, rays_quick[] = {1, 4};
    const double *sizes = ch->quick ? sizes_quick : sizes_full;
    const int *rays = ch->quick ? rays_quick : rays_full;
    int nsizes = ch->quick ? 2 : 4, nrays = ch->quick ? 2 : 3;
    cfg_t d = cfg_default();
    d.threads = ch->threads;
    if (ch->adaptive_only)
        goto adaptive;
    for (int ff = 0; ff < 2; ff++)
        for (int os = 0; os < 2; os++)
            for (int ri = 0; ri < (ff == RAD_FF_AREA ? nrays : 1); ri++)
                for (int zi = 0; zi < nsizes; zi++) {
                    cfg_t c = d;
                    c.ff = ff ? RAD_FF_POINT : RAD_FF_AREA;
                    c.overshoot = os;
                    /* the point method traces one ray per pair whatever vis_rays is
                     * (vis_rays still counts for point lights: left at the default) */
                    c.vis_rays = c.ff == RAD_FF_AREA ? rays[ri] : d.vis_rays;
                    c.size = sizes[zi];
                    int at_default = c.size == 1 && c.vis_rays == d.vis_rays;
                    if ((rc = run_one(ch, si, &c, &ref, at_default, at_default && c.ff == d.ff && !os, err)) < 0)
                        goto out;
                }
    /* One setting at a time, at the defaults. */
    cfg_t c = d;
    c.pvs = 0, c.vary = "no-pvs";
    if ((rc = run_one(ch, si, &c, &ref, 0, 0, err)) < 0)
        goto out;
    for (int be = 0; be < 3; be++) {
        if ((trace_backend_t)be == d.be || !trace_available((trace_backend_t)be))
            continue;
        /* brute force is linear in the polygons per ray: the Cornell box only */
        if ((trace_backend_t)be == TRACE_BRUTE && (ch->quick || strcmp(SCENES[si].name, "cornell")))
            continue;
        c = d, c.be = (trace_backend_t)be, c.vary = trace_backend_name(c.be);
        if ((rc = run_one(ch, si, &c, &ref, 0, 0, err)) < 0)
            goto out;
    }
    if (d.threads != 1) {
        c = d, c.threads = 1, c.vary = "threads-1";
        if ((rc = run_one(ch, si, &c, &ref, 0, 0, err)) < 0)
            goto out;
    }
    static const int spl[] = {4, 1, 16};
    for (int k = 0; k < (ch->quick ? 1 : 3); k++) {
        c = d, c.spl = spl[k];
        static char names[3][16];
        snprintf(names[k], sizeof names[k], "spl-%d", spl[k]);
        c.vary = names[k];
        if ((rc = run_one(ch, si, &c, &ref, 0, 0, err)) < 0)
            goto out;
    }
adaptive:
    /* Uniform against adaptive patches (refine.h), at the default method:
     * adaptive runs start 2^levels times the patch size and split down to
     * it; the uniform sizes are the grid's (and, with --adaptive alone,
     * run here). Not the furnace: its light is uniform by construction. */
    if (SCENES[si].closed_form)
        goto out;
    static const double asizes_full[] = {1, 0.7, 0.5}, asizes_quick[] = {1};
    static const int alevels_full[] = {1, 2, 3}, alevels_quick[] = {2};
    static char anames[4][16];
    int naz = ch->quick ? 1 : 3, nal = ch->quick ? 1 : 3;
    if (ch->adaptive_only)
        for (int zi = 0; zi < nsizes; zi++) {
            c = d, c.size = sizes[zi];
            if ((rc = run_one(ch, si, &c, &ref, 0, c.size == 1, err)) < 0)
                goto out;
        }
    for (int li = 0; li < nal; li++)
        for (int zi = 0; zi < naz; zi++) {
            c = d;
            c.adapt = ch->quick ? alevels_quick[li] : alevels_full[li];
            c.size = ch->quick ? asizes_quick[zi] : asizes_full[zi];
            snprintf(anames[c.adapt], sizeof anames[c.adapt], "adapt-%d", c.adapt);
            c.vary = anames[c.adapt];
            if ((rc = run_one(ch, si, &c, &ref, 0, 0, err)) < 0)
                goto out;
        }
out:
    luxref_free(&ch->lux);
    ref_free(&ref);
    return rc;
}

/* ---- writing ---------------------------------------------------------------------------- */

/* DIR/sweep.csv, DIR/front.csv and the summary on stdout. Returns 0, or
 * RB_EIO with err set when a file cannot be opened. */
static int write_sweep(chart_t *ch, rb_err_t *err)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/sweep.csv", ch->out);
    FILE *f = fopen(path, "w");
    if (!f)
        return fail_errno(err, path);
    fprintf(f, "scene,method,ff,overshoot,vis_rays,patch_factor,pvs,trace,threads,shooters_per_leaf,vary,threshold,"
               "time_s,setup_s,rays,patches,iterations,residual,rms,max,face_rms,face_max,balance,escaped,peak_mb,"
               "is_default,on_front,luxel_rms,luxel_within5,adapt\n");
    int *front = rb_calloc((size_t)RB_MAX(ch->nrows, 1), sizeof *front);
    double *t = rb_malloc((size_t)RB_MAX(ch->nrows, 1) * sizeof *t);
    double *e = rb_malloc((size_t)RB_MAX(ch->nrows, 1) * sizeof *e);
    for (int si = 0; si < NSCENES; si++) {
        int n = 0;
        int *idx = rb_malloc((size_t)RB_MAX(ch->nrows, 1) * sizeof *idx);
        for (int i = 0; i < ch->nrows; i++)
            if (ch->rows[i].scene == si) {
                idx[n] = i;
                t[n] = ch->rows[i].time;
                e[n] = ch->rows[i].e.rms;
                n++;
            }
        int *fr = rb_calloc((size_t)RB_MAX(n, 1), sizeof *fr);
        chart_pareto(n, t, e, fr);
        for (int j = 0; j < n; j++)
            front[idx[j]] = fr[j];
        free(fr);
        free(idx);
    }
    char sp[32];
    for (int i = 0; i < ch->nrows; i++) {
        const row_t *w = &ch->rows[i];
        if (w->c.spl == RAD_SHOOTERS_AUTO)
            snprintf(sp, sizeof sp, "auto");
        else
            snprintf(sp, sizeof sp, "%d", w->c.spl);
        fprintf(f, "%s,%s,%s,%d,%d,%g,%d,%s,%d,%s,%s,%g,%.6g,%.6g,%.0f,%d,%d,%.4g,%.6g,%.6g,%.6g,%.6g,%.3g,%.4g,%.1f,%d,%d,"
                   "%.4g,%.4g,%d\n",
                SCENES[w->scene].name, w->method, w->c.ff == RAD_FF_AREA ? "area" : "point", w->c.overshoot,
                w->c.vis_rays, w->c.size * SCENES[w->scene].base, w->c.pvs, trace_backend_name(w->c.be), w->c.threads, sp,
                w->c.vary[0] ? w->c.vary : "-", w->threshold, w->time, w->setup, w->rays, w->patches, w->iterations,
                w->residual, w->e.rms, w->e.max, w->e.face_rms, w->e.face_max, w->balance, w->escaped, w->peak_mb,
                w->is_default, front[i], w->luxel_rms, w->luxel_within5, w->c.adapt);
    }
    fclose(f);
    /* The front, per scene by time, and the summary. */
    snprintf(path, sizeof path, "%s/front.csv", ch->out);
    f = fopen(path, "w");
    if (!f) {
        int rc = fail_errno(err, path);
        free(front);
        free(t);
        free(e);
        return rc;
    }
    fprintf(f, "scene,time_s,rms,method,vis_rays,patch_factor,threshold,vary\n");
    printf("%-8s %-10s %9s %9s  %s\n", "scene", "point", "time s", "RMS err", "settings");
    for (int si = 0; si < NSCENES; si++) {
        int *ord = rb_malloc((size_t)RB_MAX(ch->nrows, 1) * sizeof *ord), n = 0;
        for (int i = 0; i < ch->nrows; i++)
            if (ch->rows[i].scene == si && front[i])
                ord[n++] = i;
        for (int a = 1; a < n; a++) /* insertion sort by time */
            for (int b = a; b > 0 && ch->rows[ord[b]].time < ch->rows[ord[b - 1]].time; b--) {
                int x = ord[b];
                ord[b] = ord[b - 1];
                ord[b - 1] = x;
            }
        for (int j = 0; j < n; j++) {
            const row_t *w = &ch->rows[ord[j]];
            fprintf(f, "%s,%.6g,%.6g,%s,%d,%g,%g,%s\n", SCENES[si].name, w->time, w->e.rms, w->method, w->c.vis_rays,
                    w->c.size * SCENES[si].base, w->threshold, w->c.vary[0] ? w->c.vary : "-");
        }
        int def = -1;
        for (int i = 0; i < ch->nrows; i++)
            if (ch->rows[i].scene == si && ch->rows[i].is_default)
                def = i;
        const char *label[3] = {"default", "fastest", "accurate"};
        int pick[3] = {def, n ? ord[0] : -1, n ? ord[n - 1] : -1};
        for (int k = 0; k < 3; k++) {
            if (pick[k] < 0)
                continue;
            const row_t *w = &ch->rows[pick[k]];
            /* how far the default is from the front: the front's best
             * error at no more time, and its time at no more error */
            char extra[128] = "";
            if (k == 0) {
                double be = INFINITY, bt = INFINITY;
                for (int j = 0; j < n; j++) {
                    const row_t *v = &ch->rows[ord[j]];
                    if (v->time <= w->time)
                        be = fmin(be, v->e.rms);
                    if (v->e.rms <= w->e.rms)
                        bt = fmin(bt, v->time);
                }
                snprintf(extra, sizeof extra, "  [front: %.3g err at its time, %.3g s at its error]", be, bt);
            }
            printf("%-8s %-10s %9.3f %9.3g  %s rays %d size x%g thr %g %s%s%s\n", SCENES[si].name, label[k], w->time,
                   w->e.rms, w->method, w->c.vis_rays, w->c.size * SCENES[si].base, w->threshold, w->c.vary[0] ? w->c.vary : "",
                   front[pick[k]] ? " (on the front)" : "", extra);
        }
        free(ord);
    }
    fclose(f);
    free(front);
    free(t);
    free(e);
    return 0;
}

static void usage(void)
{
    fprintf(stderr, "usage: radbake-chart [--quick] [--out DIR] [--src DIR] [--threads N] [--scene NAME] [--adaptive]\n"
                    "  --adaptive  only the uniform against adaptive patches runs (the uniform sizes, then each level)\n");
}

int main(int argc, char **argv)
{
    chart_t ch = {0};
    ch.out = "build/chart";
    ch.src = ".";
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--quick"))
            ch.quick = 1;
        else if (!strcmp(argv[i], "--out") && i + 1 < argc)
            ch.out = argv[++i];
        else if (!strcmp(argv[i], "--src") && i + 1 < argc)
            ch.src = argv[++i];
        else if (!strcmp(argv[i], "--threads") && i + 1 < argc) {
            rb_err_t err;
            long long n;
            if (rb_parse_int(argv[i], argv[i + 1], 0, 1024, &n, &err) != 0) {
                fprintf(stderr, "radbake-chart: %s\n", err.msg);
                usage();
                return 2; /* n is unset */
            }
            ch.threads = (int)n;
            i++;
        }
        else if (!strcmp(argv[i], "--adaptive"))
            ch.adaptive_only = 1;
        else if (!strcmp(argv[i], "--scene") && i + 1 < argc)
            ch.only = argv[++i];
        else {
            usage();
            return 2;
        }
    }
    char path[4096];
    snprintf(path, sizeof path, "%s/ref", ch.out);
    mkdir(ch.out, 0777);
    mkdir(path, 0777);
    snprintf(path, sizeof path, "%s/convergence.csv", ch.out);
    rb_err_t err = {{0}};
    ch.conv = fopen(path, "w");
    if (!ch.conv) {
        fail_errno(&err, path);
        goto failed;
    }
    fprintf(ch.conv, "scene,method,iteration,time_s,residual,rms,rays\n");
    double t0 = rb_now();
    for (int si = 0; si < NSCENES; si++) {
        if (ch.only && strcmp(ch.only, SCENES[si].name))
            continue;
        if (sweep_scene(&ch, si, &err) < 0)
            goto failed;
    }
    fclose(ch.conv);
    ch.conv = NULL;
    if (write_sweep(&ch, &err) < 0)
        goto failed;
    fprintf(stderr, "radbake-chart: %d rows in %.0f s -> %s/sweep.csv\n", ch.nrows, rb_now() - t0, ch.out);
    free(ch.rows);
    return 0;
failed:
    /* err's message already reads "<what>: <why>" (see fail) */
    fprintf(stderr, "radbake-chart: %s\n", err.msg);
    if (ch.conv)
        fclose(ch.conv);
    free(ch.rows);
    return 1;
}
