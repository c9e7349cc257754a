/*
 * bake.c - the pipeline (bake.h): one function per stage group, one line
 * per phase. This is the only place the phase sequence is spelled out;
 * the coordinator, the workers, the CLI, the benchmark, the chart tool and
 * the tests all come through here.
 *
 * Workload: the phases' own (bsp.h, portal.h, pvs.h, patch.h, trace.h,
 * rad.h); this file adds timing and error naming only.
 */
#include "bake.h"

#include "bspfile.h"
#include "qlight.h"

#include "lightmap.h"
#include "luxel.h"
#include "patch.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- the phases ------------------------------------------------------------------- */

/* The code of a constructor's failure: what it set in err (rb_err_t keeps
 * it), or RB_EINVAL when the caller passed no err. */
static int bake__failed(const rb_err_t *err)
{
    return err && err->code < 0 ? err->code : RB_EINVAL;
}

/* Copy the job's files that the scene's materials name as textures
 * (scene.glb embeds them), each once. */
static void bake__textures(bake_t *b)
{
    const job_input_t *in = b->job;
    for (int i = 0; i < in->nextra; i++) {
        int used = 0;
        for (int m = 0; m < b->scene->nmats && !used; m++)
            used = !strcmp(b->scene->mats[m].texture, in->extra[i].name);
        if (!used)
            continue;
        rb_grow(&b->textures, &b->cap_textures, b->ntextures + 1, sizeof *b->textures);
        void *d = rb_malloc(in->extra[i].len ? in->extra[i].len : 1);
        if (in->extra[i].len)
            memcpy(d, in->extra[i].data, in->extra[i].len);
        b->textures[b->ntextures++] = (gltf_file_t){rb_strdup(in->extra[i].name), d, in->extra[i].len};
    }
}

static int bake__scene(bake_t *b, rb_err_t *err)
{
    if (b->job && b->job->format == JOB_FORMAT_BSP) {
        /* a compiled level: solid space is the file's word (bake__portals) */
        int rc = job_load_level(b->job, &b->level_file, &b->level, &b->scene, err);
        b->job = NULL;
        return rc < 0 ? bake__failed(err) : 0;
    }
    if (b->job) {
        b->format = b->job->format;
        b->scene = job_load_scene(b->job, err);
        if (b->scene)
            bake__textures(b);
        b->job = NULL; /* borrowed until here */
        return b->scene ? 0 : bake__failed(err);
    }
    return scene_finish(b->scene, err);
}

size_t bake_memory(const bake_t *b)
{
    size_t m = sizeof *b;
    m += b->scene ? scene_memory(b->scene) : 0;
    m += b->bsp ? bsp_memory(b->bsp) : 0;
    m += b->portals ? portal_memory(b->portals) : 0;
    m += b->pvs ? pvs_memory(b->pvs) : 0;
    m += b->patches ? patch_memory(b->patches) + (size_t)b->patches->n * rad_bytes_per_patch() : 0;
    m += b->tracer ? trace_memory(b->tracer) : 0;
    m += b->rs ? rad_scene_memory(b->rs) : 0;
    return m;
}

/* What of the memory budget is left for the next phase (0: no budget;
 * 1 when it is spent, so that the phase's own check fails). */
static size_t bake__budget_left(const bake_t *b)
{
    if (!b->o.max_bytes)
        return 0;
    size_t used = bake_memory(b);
    return used < b->o.max_bytes ? b->o.max_bytes - used : 1;
}

static int bake__bsp(bake_t *b, rb_err_t *err)
{
    if (b->level) { /* a compiled level: the compiler's tree, its leaves the visdata's */
        b->bsp = qlight_level_tree(b->level, b->scene, err);
        return b->bsp ? 0 : bake__failed(err);
    }
    bsp_opts_t bo = {.max_bytes = bake__budget_left(b), .cancel = b->o.cancel};
    b->bsp = bsp_build(b->scene, &bo, err);
    return b->bsp ? 0 : bake__failed(err);
}

static int bake__portals(bake_t *b, rb_err_t *err)
{
    if (b->level)
        return 0; /* solid and empty come with the compiled tree; no portals are needed */
    b->portals = portal_build(b->bsp, err);
    return b->portals ? 0 : bake__failed(err);
}

static int bake__pvs(bake_t *b, rb_err_t *err)
{
    if (b->o.no_pvs)
        return 0;
    if (b->level) { /* vis's PVS, decompressed */
        b->pvs = qlight_level_pvs(b->level, b->bsp, err);
        return b->pvs ? 0 : bake__failed(err);
    }
    if (b->o.pvs_blob) {
        b->pvs = job_unpack_pvs(b->o.pvs_blob, b->o.pvs_len, b->bsp->nleaves, err);
        b->pvs_from_cache = b->pvs != NULL;
        b->o.pvs_blob = NULL; /* borrowed until here */
    } else {
        pvs_opts_t po = {.threads = b->o.threads, .progress = b->o.pvs_progress, .cancel = b->o.cancel};
        size_t left = bake__budget_left(b);
        if (left && left < PVS_MAX_BYTES)
            po.max_bytes = left;
        b->pvs = pvs_build(b->bsp, b->portals, &po, err);
        if (!b->pvs && err && err->code == RB_EEMPTY) {
            /* too many cells for a PVS to pay: every leaf sees every leaf */
            scene_warn(b->scene, "%s", err->msg);
            b->pvs_none = 1;
            return 0;
        }
        if (b->pvs && b->pvs->capped_portals > 0)
            scene_warn(b->scene,
                       "pvs: %d of %d directed portals passed the flow's bound and keep a conservative set "
                       "(the PVS is coarser, the bake right but slower; the scene is cut into very many cells)",
                       b->pvs->capped_portals, b->pvs->flow_portals);
    }
    return b->pvs ? 0 : bake__failed(err);
}

static int bake__patches(bake_t *b, rb_err_t *err)
{
    double scale = b->o.patch_scale > 0 ? b->o.patch_scale : 1;
    b->patch_size = b->o.patch_size > 0 ? b->o.patch_size : patch_default_size(b->scene) * scale;
    b->luxel_size = b->o.luxel_size > 0 ? b->o.luxel_size : lightmap_default_luxel(b->scene, b->patch_size);
    /* A luxel size the job chose is checked here, not after the solve: an
     * atlas past what the default ever gives (a quarter of the largest
     * atlas) is refused with the smallest size that fits. A compiled
     * level's luxels are the engine's grid (or its decoupled one). */
    if (b->o.luxel_size > 0 && !b->level) {
        double fit = lightmap_fit_luxel(b->scene, b->o.luxel_size);
        if (fit > b->o.luxel_size)
            return rb_err_set(err, RB_ELIMIT,
                              "luxel size %g: the lightmap's charts would take more than %.3g million texels, "
                              "past a quarter of the largest atlas (%dx%d); the smallest luxel size that fits is "
                              "about %.3g",
                              b->o.luxel_size, 0.25e-6 * LIGHTMAP_MAX_SIZE * LIGHTMAP_MAX_SIZE, LIGHTMAP_MAX_SIZE,
                              LIGHTMAP_MAX_SIZE, fit);
    }
    /* with a budget: as many patches as what is left holds, each with the
     * solver's state (the tracer and the solver's ranges come after) */
    size_t left = bake__budget_left(b);
    double room = left ? (double)left / (double)(sizeof(patch_t) + rad_bytes_per_patch()) : 0;
    if (b->o.adapt <= 0) {
        b->patches = patch_build(b->bsp, b->patch_size, left ? RB_MAX(room, 1e-9) : 0, err);
        return b->patches ? 0 : bake__failed(err);
    }
    /* Adaptive: the base grid at 2^adapt patch sizes, split by what the
     * direct light and the near surfaces ask for (refine.h), which traces
     * rays: the tracer is built here, before its own phase. The splits
     * make at most the uniform grid's count, which the budget bounds. */
    if (b->o.adapt > REFINE_MAX_LEVELS)
        return rb_err_set(err, RB_EINVAL, "adaptive patches: %d levels, want 0..%d", b->o.adapt, REFINE_MAX_LEVELS);
    double base = ldexp(b->patch_size, b->o.adapt);
    if (patch_check_count(b->bsp, b->patch_size, left ? RB_MAX(room, 1e-9) : 0, err) < 0)
        return bake__failed(err);
    b->patches = patch_build(b->bsp, base, 0, err);
    if (!b->patches)
        return bake__failed(err);
    b->tracer = trace_new(b->scene, b->bsp, b->o.trace, err);
    if (!b->tracer)
        return bake__failed(err);
    if (refine_patches(b->patches, b->scene, b->bsp, b->pvs, b->tracer, b->o.adapt, b->o.threads, &b->refine,
                       err) < 0)
        return bake__failed(err);
    return 0;
}

static int bake__tracer(bake_t *b, rb_err_t *err)
{
    if (b->tracer)
        return 0; /* built by the adaptive patches */
    b->tracer = trace_new(b->scene, b->bsp, b->o.trace, err);
    return b->tracer ? 0 : bake__failed(err);
}

static int bake__solver(bake_t *b, rb_err_t *err)
{
    b->rs = rad_prepare(b->scene, b->bsp, b->pvs, b->patches, b->tracer, err);
    return b->rs ? 0 : bake__failed(err);
}

/* Run phase p if it is due: after b->done, at most until. Its seconds go
 * to *secs. A failure's message is prefixed with the scene's name unless
 * it already starts with it (a loader's "box.obj:12: ..."). */
static int bake__step(bake_t *b, bake_phase_t until, bake_phase_t p, int (*fn)(bake_t *, rb_err_t *),
                      double *secs, rb_err_t *err)
{
    if (b->done >= p || p > until)
        return 0;
    if (b->o.cancel && *b->o.cancel)
        return rb_err_set(err, RB_ECANCEL, "%s: preparation stopped", b->name);
    double t = rb_now();
    int rc = fn(b, err);
    *secs = rb_now() - t;
    b->t.prepare += *secs;
    if (rc < 0) {
        /* The loaders name their file and line themselves. */
        if (err && p != BAKE_SCENE && b->name[0] && strncmp(err->msg, b->name, strlen(b->name)) != 0) {
            char msg[sizeof err->msg];
            snprintf(msg, sizeof msg, "%s", err->msg);
            rb_err_set(err, rc, "%s: %s", b->name, msg);
        }
        return rc;
    }
    b->done = p;
    if (b->o.max_bytes && bake_memory(b) > b->o.max_bytes) {
        static const char *const names[] = {[BAKE_SCENE] = "scene", [BAKE_BSP] = "BSP", [BAKE_PORTALS] = "portals",
                                            [BAKE_PVS] = "PVS", [BAKE_PATCHES] = "patches", [BAKE_TRACER] = "tracer",
                                            [BAKE_READY] = "solver"};
        return rb_err_set(err, RB_ELIMIT, "%s%spreparation holds %.3g MiB after its %s phase, past its memory budget "
                          "of %.3g MiB", b->name, b->name[0] ? ": " : "", (double)bake_memory(b) / 1048576.0,
                          names[p], (double)b->o.max_bytes / 1048576.0);
    }
    return 0;
}

/* ---- prepare ------------------------------------------------------------------------ */

int bake_prepare(bake_t *b, bake_phase_t until, rb_err_t *err)
{
    bake_times_t *t = &b->t;
    int rc = 0;
    /* load a job's bytes (or finish the given scene): bounds, duplicates */
    rc = rc ? rc : bake__step(b, until, BAKE_SCENE, bake__scene, &t->load, err);
    /* GENERATE-BSP-TREE and PUSH-POLYGON: faces on splitting planes, into leaves */
    rc = rc ? rc : bake__step(b, until, BAKE_BSP, bake__bsp, &t->bsp, err);
    /* leaf boundaries, open or closed; solid and empty leaves by flooding */
    rc = rc ? rc : bake__step(b, until, BAKE_PORTALS, bake__portals, &t->portals, err);
    /* TRACE-VISIBILITY: each leaf's PVS by portal flow (or the cached one) */
    rc = rc ? rc : bake__step(b, until, BAKE_PVS, bake__pvs, &t->pvs, err);
    /* CREATE-PATCHES: fragments cut on each plane's grid, sorted by leaf */
    rc = rc ? rc : bake__step(b, until, BAKE_PATCHES, bake__patches, &t->patches, err);
    /* visibility rays: the BSP walk or Embree, the same for every peer */
    rc = rc ? rc : bake__step(b, until, BAKE_TRACER, bake__tracer, &t->tracer, err);
    /* the solver's view: per leaf, the patch ranges of the leaves it sees */
    rc = rc ? rc : bake__step(b, until, BAKE_READY, bake__solver, &t->solver, err);
    return rc;
}

static bake_t *bake__alloc(const bake_opts_t *o)
{
    bake_t *b = rb_calloc(1, sizeof *b);
    if (o)
        b->o = *o;
    return b;
}

bake_t *bake_new(scene_t *s, const bake_opts_t *o)
{
    bake_t *b = bake__alloc(o);
    b->scene = s; /* unnamed: the caller names its errors */
    return b;
}

bake_t *bake_new_level(struct qlight_level *L, scene_t *s, const bake_opts_t *o)
{
    bake_t *b = bake__alloc(o);
    b->scene = s;
    b->level = L;
    return b;
}

bake_t *bake_new_job(const job_input_t *in, const void *pvs_blob, size_t pvs_len)
{
    bake_opts_t o = {
        .patch_size = in->patch_size,
        .luxel_size = in->luxel_size,
        .adapt = in->patch_adapt,
        .no_pvs = in->no_pvs,
        .trace = in->trace,
        .threads = in->threads,
        .pvs_blob = pvs_blob,
        .pvs_len = pvs_len,
        .cancel = in->cancel,
        .max_bytes = in->max_bytes,
    };
    bake_t *b = bake__alloc(&o);
    b->job = in;
    snprintf(b->name, sizeof b->name, "%s", in->scene_name ? in->scene_name : "");
    return b;
}

bake_t *bake_open_job(const job_input_t *in, const void *pvs_blob, size_t pvs_len, rb_err_t *err)
{
    if (!in->scene || in->scene_len == 0 || !in->scene_name || !in->scene_name[0])
        return rb_err_set(err, RB_EINVAL, "job: no scene"), NULL;
    if (!trace_available(in->trace))
        return rb_err_set(err, RB_EINVAL, "job: trace backend %s is not compiled into this build",
                          trace_backend_name(in->trace)), NULL;
    bake_t *b = bake_new_job(in, pvs_blob, pvs_len);
    if (bake_prepare(b, BAKE_READY, err) < 0) {
        bake_free(b);
        return NULL;
    }
    return b;
}

void bake_free(bake_t *b)
{
    if (!b)
        return;
    rad_scene_free(b->rs);
    trace_free(b->tracer);
    patch_free(b->patches);
    pvs_free(b->pvs);
    portal_free(b->portals);
    bsp_free(b->bsp);
    scene_free(b->scene);
    qlight_level_free(b->level);
    bspfile_free(b->level_file);
    for (int i = 0; i < b->ntextures; i++) {
        free((void *)b->textures[i].name);
        free((void *)b->textures[i].data);
    }
    free(b->textures);
    free(b);
}

/* ---- solve ---------------------------------------------------------------------------- */

/* A Quake level (compiled or not): the formats whose defaults differ. */
static int bake__quake(job_format_t f)
{
    return f == JOB_FORMAT_BSP || f == JOB_FORMAT_MAP;
}

int bake_default_overshoot(job_format_t f)
{
    return bake__quake(f);
}

double bake_default_threshold(job_format_t f, int overshoot)
{
    return overshoot && f == JOB_FORMAT_MAP ? BAKE_OVERSHOOT_THRESHOLD : rad_opts_default().threshold;
}

double bake_default_vis_adapt(job_format_t f)
{
    return bake__quake(f) ? RAD_VIS_ADAPT_LEVEL : 0;
}

int bake_default_gather(job_format_t f)
{
    return bake__quake(f) ? LUXEL_GATHER_QUAKE : LUXEL_GATHER;
}

int bake_solve(bake_t *b, rad_state_t *st, const rad_opts_t *o, rad_progress_fn cb, void *ud)
{
    if (b->done < BAKE_READY)
        return RB_EINVAL;
    return rad_solve(b->rs, st, o, cb, ud);
}
