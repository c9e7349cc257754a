/*
 * direct.c - direct light at a surface point (direct.h has the contract).
 *
 * The model is rad.c's, term by term, so that a face's luxels and its
 * patches agree on average:
 *   - a point or spot light is considered where rad__shoot_light would
 *     deliver to a patch there: the light's leaf sees the point's leaf
 *     (rad__ranges: a solid light leaf sees nothing when there is a PVS,
 *     a leaf always sees itself, no PVS or no_pvs sees everything), the
 *     light is in front of the polygon's plane by more than eps, and its
 *     intensity is not zero (rad_select never shoots such a light);
 *   - a sun reaches every non-sky polygon facing it through a sky polygon
 *     (rad__shoot_sun);
 *   - an emitter patch (Ke > 0) is rad__shoot_patch's shooter: the point
 *     must be in front of it by more than eps, its leaf must see the
 *     point's, and two points of one leaf see each other whole (V = 1, no
 *     ray: rad__receive's rule), else V is rad__weighted_fraction's.
 *
 * Lift: shadow rays start DIRECT_LIFT x eps off the face along the
 * polygon's plane normal: beyond the tracer's end-point cut-off (eps) and
 * the tree's plane epsilon, so the point is unambiguously in the cell in
 * front of its face, and far below any feature a level models.
 *
 * Emitter samples: k = clamp(ceil(DIRECT__DENSITY omega), DIRECT_MIN_SAMPLES,
 * DIRECT_MAX_SAMPLES), omega the emitter patch's solid angle from x: a
 * fixed density of samples on the sphere of directions (16 x
 * DIRECT_MAX_SAMPLES per hemisphere, ~163 per sr), so a shadow is as
 * smooth whichever way the emitter was cut into patches and the rays per
 * point follow the emitters' total solid angle, not their patch count
 * (above the minimum). A patch of 1/16 of the hemisphere or more gets the
 * maximum; far ones the minimum.
 *
 * PVS: the point's leaf's row is decompressed once into the scratch (kept
 * while consecutive points share a leaf) and the source's bit looked up
 * in it. The PVS is symmetric (pvs.h) and solid rows are empty, so that is
 * rad's row(source)[point]; a solid source leaf is refused explicitly.
 *
 * Workload per point: one shadow ray per light that passes the PVS and is
 * not in the point's leaf; one first-hit ray per sun facing the point; k
 * rays per emitter patch in another visible leaf that the point faces.
 * The emitters a point's leaf sees are listed once per leaf in the
 * scratch (points come leaf after leaf), in the emitters' order, so the
 * sum is the same; each is then a few dozen operations before the form
 * factor. On Quake 2's base1, where scanning all of them and asking the
 * PVS about each was most of the 7% of the bake's profile that this loop
 * took, the list takes its luxel phase from 20.2 to 19.5 s.
 */
#include "direct.h"

#include "dirt.h"
#include "ffkernel.h"
#include "formfactor.h"
#include "rng.h"

#include <assert.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define DIRECT__PURPOSE_EMIT 0x656d6974u  /* emitter samples of one point */
#define DIRECT__PURPOSE_PATCH 0x70617463u /* direct_patch: its points, and their key */
#define DIRECT__PURPOSE_SOURCE 0x73726365u /* direct_patches_at: one point's samples */
#define DIRECT__DENSITY (16 * DIRECT_MAX_SAMPLES / (2 * M_PI)) /* emitter samples per sr */

struct direct {
    const scene_t *s;
    const bsp_t *b;
    const pvs_t *pvs;
    const patch_set_t *ps;
    const tracer_t *t;
    direct_opts_t o;
    double eps, lift, far;
    const scene_light_t *lights; /* the scene's, or direct_opts_t.lights */
    int *light;      /* indices into lights considered, ascending */
    int *light_leaf; /* their leaves (bsp_point_leaf of the position), -1 for a sun */
    int nlights;
    int *emit;       /* emitting patch indices, ascending (so grouped by leaf) */
    int nemit;
};

struct direct_scratch {
    uint8_t *row;    /* the PVS row of row_leaf */
    int row_leaf;    /* -1: none held */
    vec3_t samples[DIRECT_MAX_SAMPLES];
    uint8_t out[DIRECT_MAX_SAMPLES];
    direct_point_t *pts; /* direct_patch's points */
    vec3_t *pos;
    int cap;
    /* One point's lights that need a shadow ray, traced together (one
     * origin, many ends: trace_occluded_many's packets); d->nlights each. */
    vec3_t *lpos, *lq;
    uint8_t *lout;
    int *lray;       /* per entry of lq: its ray in lpos/lout, or -1 (none needed) */
    /* The lights a point in leaf lit_leaf may get light from (suns, and
     * the lights whose leaf reaches it: direct__sees), ascending: most
     * levels' lights are mostly out of any one leaf's sight, and luxels
     * come leaf after leaf. lit_leaf -2: none held. */
    int *lit;
    int nlit, lit_leaf;
    /* The same for the emitting patches (d->emit, in its order): those
     * whose leaf reaches emit_leaf (-2: none held). A level with many
     * (Quake 2's surface lights) spent most of a luxel's emitter time
     * scanning them all. */
    int *elist;
    int nelist, emit_leaf;
};

/* ---- lifecycle ------------------------------------------------------------------ */

static int direct__nonzero(vec3_t v)
{
    return v.x != 0 || v.y != 0 || v.z != 0;
}

direct_t *direct_new(const scene_t *s, const bsp_t *b, const pvs_t *pvs, const patch_set_t *ps,
                     const tracer_t *t, const direct_opts_t *o, rb_err_t *err)
{
    if (!s || !b || !ps || !t || !o) {
        rb_err_set(err, RB_EINVAL, "direct: scene, tree, patches, tracer and options are required");
        return NULL;
    }
    if (ps->nleaves != b->nleaves || (pvs && pvs->nleaves != b->nleaves)) {
        rb_err_set(err, RB_EINVAL, "direct: patches (%d leaves) or pvs (%d leaves) do not match the tree (%d)",
                   ps->nleaves, pvs ? pvs->nleaves : -1, b->nleaves);
        return NULL;
    }
    direct_t *d = rb_calloc(1, sizeof *d);
    d->s = s;
    d->b = b;
    d->pvs = pvs;
    d->ps = ps;
    d->t = t;
    d->o = *o;
    d->eps = b->eps;
    d->lift = DIRECT_LIFT * b->eps;
    d->far = 4 * v3_dist(s->mins, s->maxs) + 1; /* rad__shoot_sun's */
    d->lights = o->lights ? o->lights : s->lights;
    int nl = o->lights ? o->nlights : s->nlights;
    d->light = rb_malloc((size_t)RB_MAX(nl, 1) * sizeof *d->light);
    d->light_leaf = rb_malloc((size_t)RB_MAX(nl, 1) * sizeof *d->light_leaf);
    for (int l = 0; l < nl; l++) {
        const scene_light_t *L = &d->lights[l];
        /* rad_select shoots no light of zero intensity (for a sun, its
         * bookkeeping flux), so neither does the direct part. */
        if (!direct__nonzero(L->intensity))
            continue;
        if (L->falloff == SCENE_LIGHT_SUN && !direct__nonzero(L->sun_e))
            continue;
        d->light[d->nlights] = l;
        d->light_leaf[d->nlights] = L->falloff == SCENE_LIGHT_SUN ? -1 : bsp_point_leaf(b, L->pos);
        d->nlights++;
    }
    d->emit = rb_malloc((size_t)RB_MAX(ps->n, 1) * sizeof *d->emit);
    if (!o->no_emitters)
        for (int i = 0; i < ps->n; i++)
            if (v3_any_positive(s->mats[s->polys[ps->p[i].poly].material].ke))
                d->emit[d->nemit++] = i;
    return d;
}

void direct_free(direct_t *d)
{
    if (!d)
        return;
    free(d->light);
    free(d->light_leaf);
    free(d->emit);
    free(d);
}

direct_scratch_t *direct_scratch_new(const direct_t *d)
{
    direct_scratch_t *sc = rb_calloc(1, sizeof *sc);
    sc->row = d->pvs ? rb_calloc((size_t)RB_MAX(d->pvs->row_bytes, 1), 1) : NULL;
    sc->row_leaf = -1;
    size_t nl = (size_t)RB_MAX(d->nlights, 1);
    sc->lpos = rb_malloc(nl * sizeof *sc->lpos);
    sc->lq = rb_malloc(nl * sizeof *sc->lq);
    sc->lout = rb_malloc(nl);
    sc->lray = rb_malloc(nl * sizeof *sc->lray);
    sc->lit = rb_malloc(nl * sizeof *sc->lit);
    sc->lit_leaf = -2;
    sc->elist = rb_malloc((size_t)RB_MAX(d->nemit, 1) * sizeof *sc->elist);
    sc->emit_leaf = -2;
    return sc;
}

void direct_scratch_free(direct_scratch_t *sc)
{
    if (!sc)
        return;
    free(sc->row);
    free(sc->pts);
    free(sc->pos);
    free(sc->lpos);
    free(sc->lq);
    free(sc->lout);
    free(sc->lray);
    free(sc->lit);
    free(sc->elist);
    free(sc);
}

int direct_lights(const direct_t *d)
{
    return d->nlights;
}

int direct_emitters(const direct_t *d)
{
    return d->nemit;
}

/* ---- visibility ----------------------------------------------------------------- */

/* Does a source in leaf src reach a point in leaf leaf? rad__ranges' rule
 * (see the file comment), with the point's row held in sc. */
static int direct__sees(const direct_t *d, direct_scratch_t *sc, int src, int leaf)
{
    if (src < 0 || src >= d->b->nleaves)
        return 0;
    if (!d->pvs)
        return 1;
    if (d->b->leaves[src].solid)
        return 0; /* sees nothing, even under no_pvs (rad__ranges) */
    if (d->o.no_pvs || src == leaf)
        return 1;
    if (leaf < 0 || leaf >= d->b->nleaves)
        return 0;
    if (sc->row_leaf != leaf) {
        pvs_row(d->pvs, leaf, sc->row);
        sc->row_leaf = leaf;
    }
    return (sc->row[src >> 3] >> (src & 7)) & 1;
}

/* Emitter samples for a point seeing solid angle omega of it. */
static int direct__samples(double omega)
{
    double k = ceil(DIRECT__DENSITY * omega);
    if (!(k >= DIRECT_MIN_SAMPLES)) /* also NaN */
        return DIRECT_MIN_SAMPLES;
    return k > DIRECT_MAX_SAMPLES ? DIRECT_MAX_SAMPLES : (int)k;
}

/* ---- one point ------------------------------------------------------------------ */

/* Light q of light j (of d->light) at p, with its dirt if it uses any:
 * untouched (the same bits) otherwise. */
static vec3_t direct__dirt(const direct_t *d, int j, const direct_point_t *p, vec3_t q)
{
    if (!d->o.dirt || !(p->occlusion > 0))
        return q;
    const direct_dirt_t *D = &d->o.dirt[d->light[j]];
    if (!(D->scale > 0))
        return q;
    return v3_scale(q, dirt_factor(p->occlusion, D->scale, D->gain));
}

/* What the lights deliver to point p (lifted to o, in leaf leaf). */
static vec3_t direct__lights(const direct_t *d, direct_scratch_t *sc, const direct_point_t *p, vec3_t o, int leaf,
                             int points, uint64_t *rays)
{
    const scene_t *s = d->s;
    plane_t pl = s->polys[p->poly].plane;
    int sky = s->mats[s->polys[p->poly].material].sky;
    vec3_t q = v3(0, 0, 0);
    int m = 0, nr = 0; /* lights that deliver, and those of them waiting for a shadow ray */
    if (sc->lit_leaf != leaf) {
        sc->nlit = 0;
        for (int j = 0; j < d->nlights; j++)
            if (d->lights[d->light[j]].falloff == SCENE_LIGHT_SUN || direct__sees(d, sc, d->light_leaf[j], leaf))
                sc->lit[sc->nlit++] = j;
        sc->lit_leaf = leaf;
    }
    for (int jj = 0; jj < sc->nlit; jj++) {
        int j = sc->lit[jj];
        const scene_light_t *L = &d->lights[d->light[j]];
        if (L->falloff == SCENE_LIGHT_SUN) {
            /* Sky polygons are where the sun comes in, not receivers; the
             * face must turn to the sun (rad__shoot_sun's cut-off) and the
             * shading normal gives the cosine. */
            vec3_t back = v3_neg(L->spot_dir);
            double c = v3_dot(p->n, back);
            if (sky || v3_dot(pl.n, back) <= 1e-9 || c <= 0)
                continue;
            trace_hit_t hit;
            int h = trace_first_hit(d->t, o, v3_add(o, v3_scale(back, d->far)), &hit);
            (*rays)++;
            if (h && s->mats[s->polys[hit.poly].material].sky) {
                sc->lq[m] = direct__dirt(d, j, p, v3_scale(L->sun_e, c * scene_light_angle(L, c) / M_PI));
                sc->lray[m++] = -1;
            }
            continue;
        }
        if (!points)
            continue;
        int ll = d->light_leaf[j];
        /* Light behind (or on) the face's plane: none through the face. */
        if (plane_dist(pl, L->pos) <= d->eps) /* (and the leaf sees it: sc->lit) */
            continue;
        vec3_t v = v3_sub(L->pos, p->x);
        double d2 = v3_dot(v, v), cr = v3_dot(p->n, v);
        if (!(cr > 0) || !(d2 > 0))
            continue;
        double ls = scene_light_scale(L, p->x) * scene_light_angle(L, cr / sqrt(d2));
        if (!(ls > 0))
            continue;
        vec3_t add = v3_scale(L->intensity, cr / (d2 * sqrt(d2)) * ls / M_PI);
        /* Another cell: one ray, traced below with the others. In the
         * point's own (convex, empty) cell nothing lies between. */
        sc->lq[m] = direct__dirt(d, j, p, add);
        sc->lray[m++] = ll != leaf ? nr : -1;
        if (ll != leaf)
            sc->lpos[nr++] = L->pos;
    }
    if (nr) {
        trace_occluded_many(d->t, o, sc->lpos, nr, sc->lout);
        *rays += (uint64_t)nr;
    }
    /* Summed in light order whatever was traced together: the same bits
     * as tracing one by one. */
    for (int k = 0; k < m; k++)
        if (sc->lray[k] < 0 || !sc->lout[sc->lray[k]])
            q = v3_add(q, sc->lq[k]);
    return q;
}

/* What the patches list[0..n) deliver to point p (lifted to o, in leaf
 * leaf) as emitters of radiance L[e] (L NULL: their material's Ke);
 * sample positions keyed by key. */
static vec3_t direct__sources(const direct_t *d, direct_scratch_t *sc, const direct_point_t *p, vec3_t o, int leaf,
                              const int *list, int n, const vec3_t *L, uint64_t key, uint64_t *rays)
{
    const scene_t *s = d->s;
    const patch_set_t *ps = d->ps;
    plane_t pl = s->polys[p->poly].plane;
    vec3_t q = v3(0, 0, 0);
    for (int j = 0; j < n; j++) {
        int e = list[j];
        const patch_t *P = &ps->p[e];
        const vec3_t *pts = &ps->pts[P->first];
        if (P->poly == p->poly || !direct__sees(d, sc, P->leaf, leaf))
            continue;
        /* The point in front of the emitter (rad__shoot_patch's test on a
         * receiver centre), and the emitter not wholly behind the point's
         * face (no light through it, whatever the shading normal says). */
        if (v3_dot(P->n, v3_sub(p->x, P->c)) <= d->eps)
            continue;
        int front = 0;
        for (int k = 0; k < P->npts && !front; k++)
            front = plane_dist(pl, pts[k]) > d->eps;
        if (!front)
            continue;
        double f = ffkernel_area(p->x, p->n, pts, P->npts);
        if (!(f > 0))
            continue;
        double vis = 1;
        if (P->leaf != leaf) {
            int K = direct__samples(ff_solid_angle(p->x, pts, P->npts));
            ff_sample_polygon(pts, P->npts, K, rng_hash(key, (uint64_t)e, 0, 0, DIRECT__PURPOSE_EMIT),
                              sc->samples);
            trace_occluded_many(d->t, o, sc->samples, K, sc->out);
            *rays += (uint64_t)K;
            /* rad__weighted_fraction: each clear sample weighed by the
             * kernel cos_r cos_e / d^2, the unweighted fraction if every
             * weight is 0. */
            double all = 0, seen = 0;
            int cnt = 0;
            for (int k = 0; k < K; k++) {
                vec3_t v = v3_sub(sc->samples[k], p->x);
                double d2 = v3_dot(v, v), cr = v3_dot(p->n, v), ce = -v3_dot(P->n, v);
                double w = cr > 0 && ce > 0 && d2 > 0 ? cr * ce / (d2 * d2) : 0;
                all += w;
                if (!sc->out[k]) {
                    seen += w;
                    cnt++;
                }
            }
            if (!cnt)
                continue;
            if (cnt < K)
                vis = all > 0 ? seen / all : (double)cnt / K;
        }
        q = v3_add(q, v3_scale(L ? L[e] : s->mats[s->polys[P->poly].material].ke, f * vis));
    }
    return q;
}

/* sc->elist: the emitters a point in leaf leaf may get light from
 * (direct__sees), in d->emit's order; kept while points share a leaf. */
static void direct__emitters_of(const direct_t *d, direct_scratch_t *sc, int leaf)
{
    if (sc->emit_leaf == leaf)
        return;
    sc->nelist = 0;
    for (int j = 0; j < d->nemit; j++)
        if (direct__sees(d, sc, d->ps->p[d->emit[j]].leaf, leaf))
            sc->elist[sc->nelist++] = d->emit[j];
    sc->emit_leaf = leaf;
}

/* Point p lifted off its face into *o, as every shadow ray from it
 * starts; returns its leaf (p->leaf, else the lifted point's). */
static int direct__lift(const direct_t *d, const direct_point_t *p, vec3_t *o)
{
    assert(p->poly >= 0 && p->poly < d->s->npolys);
    *o = v3_add(p->x, v3_scale(d->s->polys[p->poly].plane.n, d->lift));
    return p->leaf >= 0 ? p->leaf : bsp_point_leaf(d->b, *o);
}

/* direct_at, the point lights left out unless points. */
static vec3_t direct__at(const direct_t *d, direct_scratch_t *sc, const direct_point_t *pts, int n, uint64_t key,
                         int points, uint64_t *rays)
{
    uint64_t nr = 0;
    vec3_t sum = v3(0, 0, 0);
    if (n < 1)
        return sum;
    for (int i = 0; i < n; i++) {
        const direct_point_t *p = &pts[i];
        vec3_t o;
        int leaf = direct__lift(d, p, &o);
        /* Sample i's own stream: supersamples of one luxel are independent. */
        uint64_t k = rng_hash(d->o.seed, key, (uint64_t)i, 0, 0);
        vec3_t q = direct__lights(d, sc, p, o, leaf, points, &nr);
        if (d->nemit) {
            direct__emitters_of(d, sc, leaf);
            q = v3_add(q, direct__sources(d, sc, p, o, leaf, sc->elist, sc->nelist, NULL, k, &nr));
        }
        sum = v3_add(sum, q);
    }
    if (rays)
        *rays += nr;
    return v3_scale(sum, 1.0 / n);
}

vec3_t direct_at(const direct_t *d, direct_scratch_t *sc, const direct_point_t *pts, int n, uint64_t key,
                 uint64_t *rays)
{
    return direct__at(d, sc, pts, n, key, 1, rays);
}

vec3_t direct_patches_at(const direct_t *d, direct_scratch_t *sc, const direct_point_t *p, const int *list, int n,
                         const vec3_t *L, uint64_t key, uint64_t *rays)
{
    vec3_t o;
    int leaf = direct__lift(d, p, &o);
    uint64_t nr = 0;
    vec3_t q = direct__sources(d, sc, p, o, leaf, list, n, L, rng_hash(d->o.seed, key, 0, 0, DIRECT__PURPOSE_SOURCE),
                               &nr);
    if (rays)
        *rays += nr;
    return q;
}

/* What the point lights deliver to patch i as the solver delivers it
 * (rad__shoot_light): the exact solid angle of the patch from the light,
 * the falloff and cone at its centre, times the fraction of the sample
 * points pts[0..k) that see the light, each weighed by cos / d^2. */
static vec3_t direct__patch_lights(const direct_t *d, direct_scratch_t *sc, const patch_t *P, const vec3_t *pts, int k,
                                   uint64_t *rays)
{
    vec3_t q = v3(0, 0, 0);
    for (int j = 0; j < d->nlights; j++) {
        const scene_light_t *L = &d->lights[d->light[j]];
        int ll = d->light_leaf[j];
        if (L->falloff == SCENE_LIGHT_SUN || v3_dot(P->n, v3_sub(L->pos, P->c)) <= d->eps ||
            !direct__sees(d, sc, ll, P->leaf))
            continue;
        double om = ff_solid_angle(L->pos, &d->ps->pts[P->first], P->npts);
        vec3_t lc = v3_sub(L->pos, P->c);
        double ls = scene_light_scale(L, P->c) * scene_light_angle(L, v3_dot(P->n, lc) / v3_len(lc));
        if (!(om > 0) || !(ls > 0))
            continue;
        double vis = 1;
        if (ll != P->leaf) {
            double all = 0, seen = 0;
            for (int m = 0; m < k; m++) {
                vec3_t o = v3_add(pts[m], v3_scale(P->n, d->lift));
                vec3_t v = v3_sub(L->pos, pts[m]);
                double d2 = v3_dot(v, v), cr = v3_dot(P->n, v);
                double w = cr > 0 && d2 > 0 ? cr / (d2 * sqrt(d2)) : 0;
                all += w;
                (*rays)++;
                if (!trace_occluded(d->t, o, L->pos))
                    seen += w;
            }
            vis = all > 0 ? seen / all : 0;
        }
        q = v3_add(q, v3_scale(L->intensity, om * ls * vis / (M_PI * P->area)));
    }
    return q;
}

vec3_t direct_patch(const direct_t *d, direct_scratch_t *sc, int i, int k, uint64_t key, uint64_t *rays)
{
    if (i < 0 || i >= d->ps->n || k < 1)
        return v3(0, 0, 0);
    const patch_t *P = &d->ps->p[i];
    if (k > sc->cap) {
        sc->pts = rb_realloc(sc->pts, (size_t)k * sizeof *sc->pts);
        sc->pos = rb_realloc(sc->pos, (size_t)k * sizeof *sc->pos);
        sc->cap = k;
    }
    int rc = ff_sample_polygon(&d->ps->pts[P->first], P->npts, k,
                               rng_hash(d->o.seed, key, (uint64_t)i, 0, DIRECT__PURPOSE_PATCH), sc->pos);
    assert(rc == k);
    (void)rc;
    for (int j = 0; j < k; j++) {
        sc->pts[j].x = sc->pos[j];
        sc->pts[j].n = P->n;
        sc->pts[j].poly = P->poly;
        sc->pts[j].leaf = P->leaf;
        sc->pts[j].occlusion = 0; /* the solver's view: no dirt */
    }
    uint64_t nr = 0;
    vec3_t q = direct__patch_lights(d, sc, P, sc->pos, k, &nr);
    q = v3_add(q, direct__at(d, sc, sc->pts, k, rng_hash(d->o.seed, key, (uint64_t)i, 1, DIRECT__PURPOSE_PATCH), 0,
                             &nr));
    if (rays)
        *rays += nr;
    return q;
}
