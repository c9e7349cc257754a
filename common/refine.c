/*
 * refine.c - adaptive patches (refine.h).
 *
 * Each level runs in two passes over the candidate patches: a parallel
 * one that writes each patch's samples and contact answer into its own
 * slot, then a serial one that decides (level 0 first takes the scene's
 * mean light from the centroid samples). Rays are counted per thread and
 * summed in thread order.
 */
#include "refine.h"

#include <stdlib.h>
#include <string.h>

#include "direct.h"
#include "rng.h"
#include "threads.h"
#include "winding.h"

#define REFINE__SEED 0x72656669ull     /* "refi": the tests' own stream, not a job seed */
#define REFINE__ELEVATION 0.3490658504 /* 20 degrees: the contact rays' angle over the plane */
/* Samples per patch: the centroid, the quarters' centroids and up to 8 of
 * its corners (pulled in by REFINE__INSET of the way to the centroid, so
 * they lie on the patch). A straight shadow edge that crosses a convex
 * patch separates its corners; the centroids catch what pokes in. */
#define REFINE__CORNERS 8
#define REFINE__SAMPLES (5 + REFINE__CORNERS)
#define REFINE__INSET 1e-3

typedef struct refine__ctx {
    const scene_t *s;
    const bsp_t *b;
    patch_set_t *ps;
    const direct_t *d;
    direct_scratch_t **sc;
    const tracer_t *t;
    uint64_t *rays;      /* per thread */
    const int *cand;     /* candidate patch indices */
    double (*q)[REFINE__SAMPLES]; /* per candidate: grey direct light at its samples, [0] the centroid */
    int *nq;             /* per candidate: its quarters (0: nothing to split) */
    uint8_t *contact;    /* per candidate: 1 if a near surface was met */
    int level;
} refine__ctx_t;

static int refine__reflects(const scene_t *s, int poly)
{
    const scene_material_t *m = &s->mats[s->polys[poly].material];
    return v3_grey(m->kd) > 0 && !v3_any_positive(m->ke);
}

static double refine__direct(const refine__ctx_t *c, int thread, const patch_t *p, vec3_t x, uint64_t key)
{
    direct_point_t pt = {.x = x, .n = p->n, .poly = p->poly, .leaf = -1};
    return v3_grey(direct_at(c->d, c->sc[thread], &pt, 1, key, &c->rays[thread]));
}

/* Does a short ray from x (on patch p) in one of the fixed directions meet
 * another surface within len? */
static int refine__near(const refine__ctx_t *c, int thread, const patch_t *p, vec3_t x, double len)
{
    vec3_t u, v;
    patch_basis(p->n, &u, &v);
    vec3_t o = v3_add(x, v3_scale(p->n, DIRECT_LIFT * c->b->eps));
    double ce = cos(REFINE__ELEVATION), se = sin(REFINE__ELEVATION);
    for (int k = 0; k < REFINE_CONTACT_RAYS; k++) {
        vec3_t dir = p->n;
        if (k < REFINE_CONTACT_RAYS - 1) {
            double phi = 2 * M_PI * k / (REFINE_CONTACT_RAYS - 1);
            dir = v3_add(v3_scale(v3_add(v3_scale(u, cos(phi)), v3_scale(v, sin(phi))), ce), v3_scale(p->n, se));
        }
        c->rays[thread]++;
        if (trace_occluded(c->t, o, v3_add(o, v3_scale(dir, len))))
            return 1;
    }
    return 0;
}

static void refine__test(void *ud, int k, int thread)
{
    refine__ctx_t *c = ud;
    int i = c->cand[k];
    const patch_t *p = &c->ps->p[i];
    winding_t *w[4];
    int n = patch_quarters(c->ps, i, c->b->eps, w);
    c->nq[k] = n;
    uint64_t key = rng_hash(REFINE__SEED, (uint64_t)c->level, (uint64_t)i, 0, 0);
    double *q = c->q[k];
    q[0] = refine__direct(c, thread, p, p->c, rng_at(key, 0));
    double len = REFINE_CONTACT * patch_cell(c->ps, i);
    int near = 0;
    for (int j = 0; j < 4; j++) {
        if (j >= n) {
            q[j + 1] = q[0];
            continue;
        }
        vec3_t x = winding_centroid(w[j]);
        winding_free(w[j]);
        q[j + 1] = refine__direct(c, thread, p, x, rng_at(key, (uint64_t)j + 1));
        if (!near)
            near = refine__near(c, thread, p, x, len);
    }
    c->contact[k] = (uint8_t)near;
    int step = (p->npts + REFINE__CORNERS - 1) / REFINE__CORNERS, m = 0;
    for (int j = 0; j < p->npts && m < REFINE__CORNERS; j += step, m++) {
        vec3_t x = v3_lerp(c->ps->pts[p->first + j], p->c, REFINE__INSET);
        q[5 + m] = refine__direct(c, thread, p, x, rng_at(key, 5 + (uint64_t)m));
    }
    for (; m < REFINE__CORNERS; m++)
        q[5 + m] = q[0];
}

/* Does the light over candidate k bend enough to put its centre's value
 * off its mean? (refine.h: the samples' mean against the centroid's.) */
static int refine__bends(const double *q, double scene_mean)
{
    double m = 0;
    for (int j = 0; j < REFINE__SAMPLES; j++)
        m += q[j] / REFINE__SAMPLES;
    return fabs(m - q[0]) > REFINE_BEND * (m + REFINE_FLOOR * scene_mean);
}

int refine_patches(patch_set_t *ps, const scene_t *s, const bsp_t *b, const pvs_t *pvs, const tracer_t *t,
                   int levels, int threads, refine_stats_t *st, rb_err_t *err)
{
    if (!ps || !s || !b || !t)
        return rb_err_set(err, RB_EINVAL, "refine: missing scene, tree, patches or tracer");
    if (levels < 1 || levels > REFINE_MAX_LEVELS)
        return rb_err_set(err, RB_EINVAL, "refine: %d levels, want 1..%d", levels, REFINE_MAX_LEVELS);
    refine_stats_t z = {.before = ps->n};
    int nth = threads_count(threads);
    double mean = -1; /* the scene's mean direct light, from level 0 */
    for (int level = 0; level < levels; level++) {
        /* Not a patch in a solid leaf (a floor under a box): nothing lights
         * it or sees it, and its short rays meet the box from inside. */
        int *cand = rb_malloc((size_t)RB_MAX(ps->n, 1) * sizeof *cand);
        int nc = 0;
        for (int i = 0; i < ps->n; i++)
            if ((ps->level ? ps->level[i] : 0) == level && refine__reflects(s, ps->p[i].poly) &&
                !b->leaves[ps->p[i].leaf].solid)
                cand[nc++] = i;
        if (nc == 0) {
            free(cand);
            break;
        }
        direct_opts_t dopt = {.seed = REFINE__SEED, .no_pvs = pvs == NULL};
        direct_t *d = direct_new(s, b, pvs, ps, t, &dopt, err);
        if (!d) {
            free(cand);
            return err ? err->code : RB_EINVAL;
        }
        refine__ctx_t c = {.s = s, .b = b, .ps = ps, .d = d, .t = t, .cand = cand, .level = level};
        c.sc = rb_calloc((size_t)nth, sizeof *c.sc);
        for (int k = 0; k < nth; k++)
            c.sc[k] = direct_scratch_new(d);
        c.rays = rb_calloc((size_t)nth, sizeof *c.rays);
        c.q = rb_malloc((size_t)nc * sizeof *c.q);
        c.nq = rb_malloc((size_t)nc * sizeof *c.nq);
        c.contact = rb_malloc((size_t)nc);
        threads_run(nc, nth, refine__test, &c);
        for (int k = 0; k < nth; k++) {
            z.rays += c.rays[k];
            direct_scratch_free(c.sc[k]);
        }
        if (mean < 0) {
            double sum = 0, area = 0;
            for (int k = 0; k < nc; k++) {
                sum += c.q[k][0] * ps->p[cand[k]].area;
                area += ps->p[cand[k]].area;
            }
            mean = area > 0 ? sum / area : 0;
        }
        uint8_t *split = rb_calloc((size_t)RB_MAX(ps->n, 1), 1);
        int any = 0;
        for (int k = 0; k < nc; k++) {
            /* A piece within one quarter (a fragment smaller than its cell)
             * is "split" into itself one level finer, so that the next
             * level tests it against its own cell's size. */
            if (c.nq[k] < 1)
                continue;
            int light = refine__bends(c.q[k], mean);
            if (light || c.contact[k]) {
                split[cand[k]] = 1;
                any = 1;
                if (light)
                    z.split_light++;
                else
                    z.split_contact++;
            }
        }
        free(c.sc);
        free(c.rays);
        free(c.q);
        free(c.nq);
        free(c.contact);
        free(cand);
        direct_free(d);
        if (any)
            patch_split(ps, split, b->eps);
        free(split);
        if (!any)
            break;
    }
    z.after = ps->n;
    if (st)
        *st = z;
    return 0;
}
