/*
 * luxel.c - the luxel phase (luxel.h): the bounce field per patch, then
 * every texel lit through the lightmap's shade hook.
 *
 * Workload: per patch LUXEL_PATCH_SAMPLES direct estimates, per luxel
 * extra^2 of them (each a shadow ray per light in the PVS plus the emitter
 * samples). Memory: one vec3 per patch and one direct scratch per thread.
 */
#include "luxel.h"

#include "direct.h"
#include "rng.h"
#include "threads.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define LUXEL__PURPOSE_PATCH 0x6c757870u /* "luxp": a patch's direct estimate */
#define LUXEL__PURPOSE_TEXEL 0x6c757874u /* "luxt": a texel's */

typedef struct luxel__ctx {
    const scene_t *s;
    const patch_set_t *ps;
    const vec3_t *radiance;
    const direct_t *d;
    direct_scratch_t **sc; /* per thread */
    uint64_t *rays;        /* per thread */
    long *samples;         /* per thread */
    vec3_t *bounce;        /* per patch: q_bounce */
    uint64_t seed;
} luxel__ctx_t;

static const scene_material_t *luxel__mat(const scene_t *s, int poly)
{
    return &s->mats[s->polys[poly].material];
}

/* (L - Ke) / rho - q_direct per channel, 0 where rho is 0. */
static double luxel__bounce(double L, double ke, double rho, double qd)
{
    return rho > 0 ? (L - ke) / rho - qd : 0;
}

static void luxel__patch(void *ud, int i, int thread)
{
    luxel__ctx_t *c = ud;
    const patch_t *P = &c->ps->p[i];
    const scene_material_t *m = luxel__mat(c->s, P->poly);
    vec3_t L = c->radiance[i];
    if (m->kd.x <= 0 && m->kd.y <= 0 && m->kd.z <= 0) {
        c->bounce[i] = v3(0, 0, 0);
        return;
    }
    uint64_t key = rng_hash(c->seed, LUXEL__PURPOSE_PATCH, (uint64_t)i, 0, 0);
    vec3_t qd = direct_patch(c->d, c->sc[thread], i, LUXEL_PATCH_SAMPLES, key, &c->rays[thread]);
    c->bounce[i] = v3(luxel__bounce(L.x, m->ke.x, m->kd.x, qd.x), luxel__bounce(L.y, m->ke.y, m->kd.y, qd.y),
                      luxel__bounce(L.z, m->ke.z, m->kd.z, qd.z));
}

static vec3_t luxel__shade(void *ud, const lightmap_luxel_t *x, vec3_t bounce)
{
    luxel__ctx_t *c = ud;
    const scene_material_t *m = luxel__mat(c->s, x->poly);
    if (m->kd.x <= 0 && m->kd.y <= 0 && m->kd.z <= 0)
        return m->ke;
    direct_point_t pts[LIGHTMAP_MAX_EXTRA * LIGHTMAP_MAX_EXTRA];
    for (int k = 0; k < x->n; k++)
        pts[k] = (direct_point_t){.x = x->pts[k], .n = x->normal, .poly = x->poly, .leaf = k ? -1 : x->leaf};
    uint64_t key = rng_hash(c->seed, LUXEL__PURPOSE_TEXEL, (uint64_t)x->poly, (uint64_t)x->texel, 0);
    vec3_t qd = direct_at(c->d, c->sc[x->thread], pts, x->n, key, &c->rays[x->thread]);
    c->samples[x->thread] += x->n;
    /* The interpolated bounce may dip below zero where the patch's direct
     * estimate exceeded what the solver delivered; light does not. */
    vec3_t q = v3_max(v3_add(qd, bounce), v3(0, 0, 0));
    return v3_add(m->ke, v3_mul(m->kd, q));
}

static double luxel__grey(vec3_t v)
{
    return (v.x + v.y + v.z) / 3;
}

/* Face means of the INSIDE luxels against the patches' (luxel.h). */
static void luxel__faces(const scene_t *s, const patch_set_t *ps, const vec3_t *radiance, const lightmap_t *lm,
                         luxel_stats_t *st)
{
    int n = s->npolys;
    double *lsum = rb_calloc((size_t)n, sizeof *lsum), *psum = rb_calloc((size_t)n, sizeof *psum);
    double *parea = rb_calloc((size_t)n, sizeof *parea);
    long *lcount = rb_calloc((size_t)n, sizeof *lcount);
    for (long t = 0; t < (long)lm->w * lm->h; t++) {
        if (lm->kind[t] != LIGHTMAP_INSIDE)
            continue;
        const float *px = lm->atlas->px + (size_t)t * 3;
        lsum[lm->owner[t]] += (px[0] + px[1] + px[2]) / 3.0;
        lcount[lm->owner[t]]++;
    }
    for (int i = 0; i < ps->n; i++) {
        psum[ps->p[i].poly] += ps->p[i].area * luxel__grey(radiance[i]);
        parea[ps->p[i].poly] += ps->p[i].area;
    }
    double wsum = 0, esum = 0;
    st->faces = 0;
    st->face_max = 0;
    st->face_worst = -1;
    for (int f = 0; f < n; f++) {
        if (!lcount[f] || !(parea[f] > 0))
            continue;
        double pm = psum[f] / parea[f], lmn = lsum[f] / (double)lcount[f];
        if (!(pm > 0))
            continue;
        double e = fabs(lmn - pm) / pm;
        st->faces++;
        wsum += parea[f];
        esum += parea[f] * e * e;
        if (e > st->face_max) {
            st->face_max = e;
            st->face_worst = f;
        }
    }
    st->face_rms = wsum > 0 ? sqrt(esum / wsum) : 0;
    free(lsum);
    free(psum);
    free(parea);
    free(lcount);
}

lightmap_t *luxel_lightmap(const scene_t *s, const bsp_t *b, const pvs_t *pvs, const patch_set_t *ps,
                           const tracer_t *t, const vec3_t *radiance, double luxel_size, const luxel_opts_t *o,
                           luxel_stats_t *stats, rb_err_t *err)
{
    luxel_opts_t lo = {0};
    if (o)
        lo = *o;
    direct_opts_t dopt = {.seed = lo.seed, .no_pvs = lo.no_pvs};
    direct_t *d = direct_new(s, b, pvs, ps, t, &dopt, err);
    if (!d)
        return NULL;
    int nt = threads_count(lo.threads);
    luxel__ctx_t c = {.s = s, .ps = ps, .radiance = radiance, .d = d, .seed = lo.seed};
    c.sc = rb_calloc((size_t)nt, sizeof *c.sc);
    c.rays = rb_calloc((size_t)nt, sizeof *c.rays);
    c.samples = rb_calloc((size_t)nt, sizeof *c.samples);
    for (int k = 0; k < nt; k++)
        c.sc[k] = direct_scratch_new(d);
    c.bounce = rb_malloc((size_t)RB_MAX(ps->n, 1) * sizeof *c.bounce);

    /* the bounce field: each patch's solution less its direct part */
    double t0 = rb_now();
    threads_run(ps->n, lo.threads, luxel__patch, &c);
    double t1 = rb_now();
    /* every texel lit at its own footprint, the bounce interpolated */
    lightmap_opts_t lmo = {.threads = lo.threads, .shade = luxel__shade, .shade_ud = &c, .extra = lo.extra};
    lightmap_t *lm = lightmap_build_opts(s, b, ps, c.bounce, t, luxel_size, &lmo, err);
    double t2 = rb_now();

    if (lm && stats) {
        memset(stats, 0, sizeof *stats);
        stats->luxels = lm->stats.inside + lm->stats.edge;
        for (int k = 0; k < nt; k++) {
            stats->rays += c.rays[k];
            stats->samples += c.samples[k];
        }
        stats->bounce_s = t1 - t0;
        stats->luxel_s = t2 - t1;
        luxel__faces(s, ps, radiance, lm, stats);
    }
    for (int k = 0; k < nt; k++)
        direct_scratch_free(c.sc[k]);
    free(c.sc);
    free(c.rays);
    free(c.samples);
    free(c.bounce);
    direct_free(d);
    return lm;
}
