/*
 * lightmap.c - gathering: the atlas's texels interpolated from the patch
 * radiance without seams or leaks (lightmap.h has the contract and the
 * definitions; atlas.c lays the charts out).
 *
 * Phases (lightmap_build_opts):
 *   charts         each polygon's extent in its plane grid, rounded out,
 *                  shelf-packed into the atlas (atlas_layout);
 *   surfaces       coplanar same-facing polygons joined through shared
 *                  edges (union-find over a sweep of overlapping boxes);
 *   patch grid     patch centres in a sorted 3-D cell list (cell = R);
 *   texels         per chart, on threads: kernel averages, visibility
 *                  checked by leaf or ray, then dilation inside the chart.
 *
 * Workload: texels x patches within R (about 7 per texel); a visibility
 * ray is cast only when the texel and the patch are in different BSP
 * leaves (a leaf is a convex cell no polygon passes through, so two points
 * in one leaf always see each other). The surface sweep is sorted on the
 * scene's longest axis and is near-linear for level-like scenes; it
 * degrades towards quadratic when many polygons span that whole axis.
 *
 * Determinism: a chart is written by one thread only, and every sum runs
 * in a fixed order (cells sorted, patches by index), so the atlas does not
 * depend on the thread count.
 *
 * Limits: the atlas's (atlas.c); patch-cell coordinates must stay below
 * 1e15 cells (they are held in longs). Texel centres within the lift distance
 * (about 1/1000 of a luxel) of a wall crossing their polygon may see both
 * sides of it.
 */
#include "lightmap.h"

#include <assert.h>
#include <limits.h>
#include <stdlib.h>
#include <string.h>

#include "atlas.h"
#include "lmpart.h"
#include "threads.h"

#define LM_SQRT2 1.4142135623730951
#define LM_COORD_LIMIT 1e15 /* patch cells are held in longs */
#define LM_WIDENINGS 2  /* retries at 2R and 4R */
#define LM_BATCH 64     /* the kernel's visibility rays traced together */

/* A patch by its surface, then its grid cell: the kernel averages one
 * surface's patches, so a lookup walks only those (in a level most
 * patches within reach lie on other surfaces). */
typedef struct lm_cell {
    int surf;
    long ix, iy, iz;
    int patch;
} lm_cell_t;

typedef struct lm_count {
    long inside, edge, fill, widened, dilated, traces, buried;
} lm_count_t;

typedef struct lm_ctx {
    const scene_t *s;
    const bsp_t *b;
    const patch_set_t *ps;
    const vec3_t *rad;
    const tracer_t *tr;
    lightmap_t *lm;
    atlas_poly_t *polys;
    vec3_t *edge_n;     /* per scene vertex: inward unit normal of the edge from it */
    int *surface;       /* per polygon */
    int *near_first;    /* CSR, npolys + 1: same-surface polygons near each polygon */
    int *near;
    vec3_t *lift;       /* per patch: centre lifted off its plane */
    int *pleaf;         /* per patch: BSP leaf of the lifted centre (NULL without a tree) */
    lm_cell_t *cells;   /* one per patch, sorted */
    int ncells;
    double cell;        /* cell size (= radius) */
    double radius;      /* kernel radius R */
    double delta;       /* lift off the plane and inset from edges */
    double eps;
    lm_count_t *counts; /* per polygon */
    lightmap_shade_fn shade; /* NULL: texels hold the interpolated values */
    void *shade_ud;
    int extra;
    const lightmap_grid_t *grid; /* NULL: the atlas charts' own texels */
    struct lmpart *part;         /* lightmap_opts_t's */
    int part_pass;
} lm_ctx_t;

/* ---- geometry helpers --------------------------------------------------- */

/* The point of polygon P closest to x (x on P's plane); *inside tells
 * whether x itself is on P (within eps). */
static vec3_t lm__closest(const lm_ctx_t *c, int P, vec3_t x, int *inside)
{
    const scene_poly_t *sp = &c->s->polys[P];
    const vec3_t *pv = c->s->verts + sp->first;
    const vec3_t *en = c->edge_n + sp->first;
    int in = 1;
    for (int i = 0; i < sp->n && in; i++)
        if (v3_dot(en[i], v3_sub(x, pv[i])) < -c->eps)
            in = 0;
    *inside = in;
    if (in)
        return x;
    double best = INFINITY;
    vec3_t bq = x;
    for (int i = 0; i < sp->n; i++) {
        vec3_t a = pv[i], b = pv[(i + 1) % sp->n], e = v3_sub(b, a);
        double ee = v3_dot(e, e);
        double t = ee > 0 ? v3_dot(v3_sub(x, a), e) / ee : 0;
        t = t < 0 ? 0 : t > 1 ? 1 : t;
        vec3_t q = v3_add(a, v3_scale(e, t));
        double d2 = v3_dot(v3_sub(x, q), v3_sub(x, q));
        if (d2 < best) {
            best = d2;
            bq = q;
        }
    }
    return bq;
}

/* q (on P) pulled delta towards P's centroid if it is within delta of an
 * edge, so that a wall standing on that edge is seen from one side. */
static vec3_t lm__nudge(const lm_ctx_t *c, int P, vec3_t q)
{
    const scene_poly_t *sp = &c->s->polys[P];
    const vec3_t *pv = c->s->verts + sp->first;
    const vec3_t *en = c->edge_n + sp->first;
    double dmin = INFINITY;
    for (int i = 0; i < sp->n; i++)
        dmin = fmin(dmin, v3_dot(en[i], v3_sub(q, pv[i])));
    if (dmin >= c->delta)
        return q;
    const atlas_poly_t *p = &c->polys[P];
    vec3_t w = v3_sub(p->c, q);
    double l = v3_len(w);
    if (l > 0)
        q = v3_add(q, v3_scale(w, fmin(0.5, c->delta / l)));
    return v3_sub(q, v3_scale(p->n, plane_dist(c->s->polys[P].plane, q)));
}

static int lm__leaf(const lm_ctx_t *c, vec3_t p)
{
    return c->b ? bsp_point_leaf(c->b, p) : -1;
}

/* Can lifted point o (in leaf oleaf) see lifted point t (in leaf tleaf)? */
static int lm__visible(const lm_ctx_t *c, vec3_t o, int oleaf, vec3_t t, int tleaf, lm_count_t *cnt)
{
    if (oleaf >= 0 && oleaf == tleaf)
        return 1;
    if (!c->tr)
        return 1;
    cnt->traces++;
    return !trace_occluded(c->tr, o, t);
}

/* ---- the kernel average -------------------------------------------------- */

static int lm__cell_cmp3(const lm_cell_t *a, int surf, long ix, long iy, long iz)
{
    if (a->surf != surf)
        return a->surf < surf ? -1 : 1;
    if (a->ix != ix)
        return a->ix < ix ? -1 : 1;
    if (a->iy != iy)
        return a->iy < iy ? -1 : 1;
    if (a->iz != iz)
        return a->iz < iz ? -1 : 1;
    return 0;
}

/* First cell entry >= (surf, ix, iy, iz). */
static int lm__lower(const lm_ctx_t *c, int surf, long ix, long iy, long iz)
{
    int lo = 0, hi = c->ncells;
    while (lo < hi) {
        int mid = lo + (hi - lo) / 2;
        if (lm__cell_cmp3(&c->cells[mid], surf, ix, iy, iz) < 0)
            lo = mid + 1;
        else
            hi = mid;
    }
    return lo;
}

/* The kernel's sums over one batch of candidate patches (in reach, in
 * lookup order): their visibility from o traced together, then added in
 * that order, so the sums are the bits of testing them one by one. */
typedef struct lm_kernel {
    int patch[LM_BATCH];
    double d2[LM_BATCH];
    int n;
    double wsum;
    vec3_t acc, r0;
    int have;
} lm_kernel_t;

static void lm__kernel_flush(const lm_ctx_t *c, vec3_t o, int oleaf, double r2, lm_kernel_t *k, lm_count_t *cnt)
{
    vec3_t tgt[LM_BATCH];
    uint8_t blocked[LM_BATCH] = {0};
    int idx[LM_BATCH], m = 0;
    for (int i = 0; i < k->n; i++) {
        int p = k->patch[i];
        int same = oleaf >= 0 && c->pleaf && oleaf == c->pleaf[p];
        if (!same && c->tr) {
            idx[m] = i;
            tgt[m++] = c->lift[p];
        }
    }
    if (m) {
        uint8_t got[LM_BATCH];
        trace_occluded_many(c->tr, o, tgt, m, got);
        for (int i = 0; i < m; i++)
            blocked[idx[i]] = got[i];
        cnt->traces += m;
    }
    for (int i = 0; i < k->n; i++) {
        if (blocked[i])
            continue;
        const patch_t *pt = &c->ps->p[k->patch[i]];
        double f = 1 - k->d2[i] / r2;
        double w = pt->area * f * f;
        vec3_t rk = c->rad[k->patch[i]];
        if (!k->have) {
            /* Offsetting by the first value makes a constant field
             * come out exactly, not just to rounding. */
            k->r0 = rk;
            k->have = 1;
        }
        k->acc = v3_add(k->acc, v3_scale(v3_sub(rk, k->r0), w));
        k->wsum += w;
    }
    k->n = 0;
}

/* Kernel average at q over surface surf's patches within r that the
 * lifted point o sees. Returns 1 and sets *out, or 0 if none counts. */
static int lm__gather(const lm_ctx_t *c, int surf, vec3_t q, vec3_t o, int oleaf, double r,
                      vec3_t *out, lm_count_t *cnt)
{
    /* out NULL: only whether one counts (at the first that does, so one
     * by one). */
    long x0 = (long)floor((q.x - r) / c->cell), x1 = (long)floor((q.x + r) / c->cell);
    long y0 = (long)floor((q.y - r) / c->cell), y1 = (long)floor((q.y + r) / c->cell);
    long z0 = (long)floor((q.z - r) / c->cell), z1 = (long)floor((q.z + r) / c->cell);
    double r2 = r * r;
    lm_kernel_t k = {.n = 0, .wsum = 0, .acc = v3(0, 0, 0), .r0 = v3(0, 0, 0), .have = 0};
    for (long ix = x0; ix <= x1; ix++)
        for (long iy = y0; iy <= y1; iy++)
            for (int e = lm__lower(c, surf, ix, iy, z0); e < c->ncells; e++) {
                const lm_cell_t *ce = &c->cells[e];
                if (ce->surf != surf || ce->ix != ix || ce->iy != iy || ce->iz > z1)
                    break;
                const patch_t *pt = &c->ps->p[ce->patch];
                vec3_t dv = v3_sub(pt->c, q);
                double d2 = v3_dot(dv, dv);
                if (d2 >= r2)
                    continue;
                if (!out) {
                    if (lm__visible(c, o, oleaf, c->lift[ce->patch], c->pleaf ? c->pleaf[ce->patch] : -1, cnt))
                        return 1;
                    continue;
                }
                k.patch[k.n] = ce->patch;
                k.d2[k.n++] = d2;
                if (k.n == LM_BATCH)
                    lm__kernel_flush(c, o, oleaf, r2, &k, cnt);
            }
    if (!out)
        return 0;
    lm__kernel_flush(c, o, oleaf, r2, &k, cnt);
    if (!(k.wsum > 0))
        return 0;
    *out = v3_add(k.r0, v3_scale(k.acc, 1.0 / k.wsum));
    return 1;
}

/* Radiance at point x of polygon P (out NULL: none, only whether there is
 * one). Returns 0 if no patch is visible even at the widest radius. */
static int lm__value(const lm_ctx_t *c, int P, vec3_t x, vec3_t *out, lm_count_t *cnt)
{
    vec3_t q = lm__nudge(c, P, x);
    vec3_t o = v3_add(q, v3_scale(c->polys[P].n, c->delta));
    int oleaf = lm__leaf(c, o);
    double r = c->radius;
    for (int i = 0; i <= LM_WIDENINGS; i++, r *= 2) {
        if (lm__gather(c, c->surface[P], q, o, oleaf, r, out, cnt)) {
            if (i > 0 && out)
                cnt->widened++;
            return 1;
        }
    }
    return 0;
}

/* ---- texels of one chart ------------------------------------------------- */

/* Is the point x of polygon P in solid space (its front, lifted a hair,
 * in a solid leaf: the floor under a box)? *leaf_out gets that leaf (with
 * a tree). */
static int lm__buried_leaf(const lm_ctx_t *c, int P, vec3_t x, int *leaf_out)
{
    if (!c->b)
        return 0;
    int leaf = lm__leaf(c, v3_add(lm__nudge(c, P, x), v3_scale(c->polys[P].n, c->delta)));
    *leaf_out = leaf; /* the leaf lm__shade's one point at x would look up */
    return leaf >= 0 && c->b->leaves[leaf].solid;
}

/* The texel centred at x (on chart P's plane), evaluated on polygon E at
 * q, through the shade callback into *out (0: to be dilated): its extra x
 * extra footprint points, each moved onto E and nudged in from E's edges.
 * leaf0: the leaf of q's one point if already looked up
 * (lm__buried_leaf at q on E), else -2.
 * val: the interpolated value if known, NULL to leave it to the callback
 * (lightmap_luxel_interpolated, at q on E). */
static int lm__shade(const lm_ctx_t *c, int P, int E, vec3_t x, vec3_t q, int leaf0, long texel, int thread,
                     const vec3_t *val, lm_count_t *cnt, vec3_t *incident, vec3_t *out)
{
    vec3_t pts[LIGHTMAP_MAX_EXTRA * LIGHTMAP_MAX_EXTRA];
    const atlas_poly_t *p = &c->polys[P], *e = &c->polys[E];
    int k = c->extra, n = 0;
    if (k <= 1) {
        pts[n++] = lm__nudge(c, E, q);
    } else {
        /* The footprint: the texel's cell of the grid it lies on. */
        vec3_t su = v3_scale(p->u, c->lm->luxel), sv = v3_scale(p->v, c->lm->luxel);
        if (c->grid)
            su = c->grid[P].du, sv = c->grid[P].dv;
        for (int b = 0; b < k; b++)
            for (int a = 0; a < k; a++) {
                double du = (a + 0.5) / k - 0.5, dv = (b + 0.5) / k - 0.5;
                vec3_t y = v3_add(x, v3_add(v3_scale(su, du), v3_scale(sv, dv)));
                y = v3_sub(y, v3_scale(e->n, plane_dist(c->s->polys[E].plane, y)));
                int in;
                pts[n++] = lm__nudge(c, E, lm__closest(c, E, y, &in));
            }
    }
    lightmap_luxel_t lx = {
        .poly = E,
        .texel = texel,
        .n = n,
        .pts = pts,
        .normal = e->n,
        .leaf = k <= 1 && leaf0 >= -1 ? leaf0 : lm__leaf(c, v3_add(pts[0], v3_scale(e->n, c->delta))),
        .thread = thread,
        .incident = incident,
        .chart = P,
        .interp_ = {.ctx = c, .ready = val != NULL, .ok = val != NULL, .value = val ? *val : v3(0, 0, 0), .at = q,
                    .count = cnt},
    };
    return c->shade(c->shade_ud, &lx, out);
}

int lightmap_luxel_interpolated(const lightmap_luxel_t *x, vec3_t *out)
{
    if (x->interp_.ready) {
        *out = x->interp_.value;
        return x->interp_.ok;
    }
    return lm__value(x->interp_.ctx, x->poly, x->interp_.at, out, x->interp_.count);
}

int lightmap_luxel_sees_patch(const lightmap_luxel_t *x)
{
    if (x->interp_.ready)
        return x->interp_.ok;
    return lm__value(x->interp_.ctx, x->poly, x->interp_.at, NULL, x->interp_.count);
}

static void lm__put_image(image_t *im, int ax, int ay, vec3_t v)
{
    float *px = image_at(im, ax, ay);
    px[0] = (float)v.x;
    px[1] = (float)v.y;
    px[2] = (float)v.z;
}

static void lm__put(lightmap_t *lm, int ax, int ay, vec3_t v)
{
    lm__put_image(lm->atlas, ax, ay, v);
}

/* A texel of the incident atlas (if there is one): the dilation below and
 * every fill treat it exactly as the atlas's. */
static void lm__put_incident(lightmap_t *lm, int ax, int ay, vec3_t v)
{
    if (lm->incident)
        lm__put_image(lm->incident, ax, ay, v);
}

/* Dilate into texels not yet set (stage[] == 0), pass by pass: a texel set
 * in pass p averages its 8 neighbours set before pass p. Returns the
 * number of texels still unset (the whole chart, if nothing was set). */
static int lm__dilate(lightmap_t *lm, const lightmap_chart_t *ch, int *stage)
{
    int w = ch->w, h = ch->h, left = 0;
    for (int i = 0; i < w * h; i++)
        left += stage[i] == 0;
    for (int pass = 2; left > 0; pass++) {
        int set = 0;
        for (int j = 0; j < h; j++)
            for (int i = 0; i < w; i++) {
                if (stage[j * w + i])
                    continue;
                double acc[3] = {0, 0, 0}, inc[3] = {0, 0, 0};
                int n = 0;
                for (int dj = -1; dj <= 1; dj++)
                    for (int di = -1; di <= 1; di++) {
                        int ii = i + di, jj = j + dj;
                        if (ii < 0 || jj < 0 || ii >= w || jj >= h)
                            continue;
                        int st = stage[jj * w + ii];
                        if (st == 0 || st >= pass)
                            continue;
                        const float *px = image_at(lm->atlas, ch->x + ii, ch->y + jj);
                        acc[0] += px[0], acc[1] += px[1], acc[2] += px[2];
                        if (lm->incident) {
                            const float *ip = image_at(lm->incident, ch->x + ii, ch->y + jj);
                            inc[0] += ip[0], inc[1] += ip[1], inc[2] += ip[2];
                        }
                        n++;
                    }
                if (!n)
                    continue;
                lm__put(lm, ch->x + i, ch->y + j, v3(acc[0] / n, acc[1] / n, acc[2] / n));
                lm__put_incident(lm, ch->x + i, ch->y + j, v3(inc[0] / n, inc[1] / n, inc[2] / n));
                stage[j * w + i] = pass;
                set++;
            }
        if (!set)
            break;
        left -= set;
    }
    return left;
}

static void lm__chart_lit(lm_ctx_t *c, int P, int thread);

/* The counters of a chart as lmpart.h carries them, in lm_count_t's order. */
static void lm__counts_out(const lm_count_t *n, int64_t *o)
{
    const long v[7] = {n->inside, n->edge, n->fill, n->widened, n->dilated, n->traces, n->buried};
    for (int k = 0; k < LMPART_LUXEL_AT; k++)
        o[k] = k < 7 ? v[k] : 0;
}

/* Chart P copied from c->part into the atlas: 1, or 0 if it holds none. */
static int lm__chart_copy(lm_ctx_t *c, int P)
{
    lightmap_t *lm = c->lm;
    const lightmap_chart_t *ch = &lm->charts[P];
    const uint8_t *kind;
    const float *atlas, *inc;
    const int64_t *n;
    if (!lmpart_chart(c->part, c->part_pass, P, ch->w, ch->h, lm->incident != NULL, &kind, &atlas, &inc, &n))
        return 0;
    for (int j = 0; j < ch->h; j++) {
        size_t at = (size_t)(ch->y + j) * (size_t)lm->w + (size_t)ch->x, from = (size_t)j * (size_t)ch->w;
        for (int i = 0; i < ch->w; i++) {
            lm->owner[at + i] = P;
            lm->kind[at + i] = kind[from + i];
        }
        memcpy(lm->atlas->px + at * 3, atlas + from * 3, (size_t)ch->w * 3 * sizeof(float));
        if (lm->incident)
            memcpy(lm->incident->px + at * 3, inc + from * 3, (size_t)ch->w * 3 * sizeof(float));
    }
    lm_count_t *cnt = &c->counts[P];
    cnt->inside = (long)n[0], cnt->edge = (long)n[1], cnt->fill = (long)n[2], cnt->widened = (long)n[3];
    cnt->dilated = (long)n[4], cnt->traces = (long)n[5], cnt->buried = (long)n[6];
    return 1;
}

/* Chart P lit and kept, as lmpart.h records it. */
static void lm__chart_keep(lm_ctx_t *c, int P)
{
    lightmap_t *lm = c->lm;
    const lightmap_chart_t *ch = &lm->charts[P];
    size_t n = (size_t)ch->w * (size_t)ch->h;
    if (n == 0)
        return;
    uint8_t *kind = rb_malloc(n);
    float *atlas = rb_malloc(n * 3 * sizeof *atlas), *inc = lm->incident ? rb_malloc(n * 3 * sizeof *inc) : NULL;
    for (int j = 0; j < ch->h; j++) {
        size_t at = (size_t)(ch->y + j) * (size_t)lm->w + (size_t)ch->x, to = (size_t)j * (size_t)ch->w;
        memcpy(kind + to, lm->kind + at, (size_t)ch->w);
        memcpy(atlas + to * 3, lm->atlas->px + at * 3, (size_t)ch->w * 3 * sizeof(float));
        if (inc)
            memcpy(inc + to * 3, lm->incident->px + at * 3, (size_t)ch->w * 3 * sizeof(float));
    }
    int64_t cn[LMPART_LUXEL_AT];
    lm__counts_out(&c->counts[P], cn);
    lmpart_keep(c->part, c->part_pass, P, ch->w, ch->h, kind, atlas, inc, cn);
    free(kind);
    free(atlas);
    free(inc);
}

static void lm__chart(void *ud, int P, int thread)
{
    lm_ctx_t *c = ud;
    if (c->part && c->shade) {
        if (lmpart_recording(c->part) && !lmpart_lights(c->part, c->part_pass, P))
            return; /* another process's: left EMPTY */
        if (lm__chart_copy(c, P))
            return;
        lm__chart_lit(c, P, thread);
        lm__chart_keep(c, P);
        return;
    }
    lm__chart_lit(c, P, thread);
}

static void lm__chart_lit(lm_ctx_t *c, int P, int thread)
{
    lightmap_t *lm = c->lm;
    const lightmap_chart_t *ch = &lm->charts[P];
    const atlas_poly_t *p = &c->polys[P];
    lm_count_t *cnt = &c->counts[P];
    int *stage = rb_calloc((size_t)ch->w * (size_t)ch->h, sizeof *stage);
    const lightmap_grid_t *g = c->grid ? &c->grid[P] : NULL;
    double step = g ? fmax(v3_len(g->du), v3_len(g->dv)) : lm->luxel;
    double reach = LM_SQRT2 * step * (1 + 1e-9) + c->eps;
    for (int j = 0; j < ch->h; j++)
        for (int i = 0; i < ch->w; i++) {
            size_t at = (size_t)(ch->y + j) * (size_t)lm->w + (size_t)(ch->x + i);
            lm->owner[at] = P;
            vec3_t x;
            if (g) /* the caller's grid, put exactly on the plane */
                x = v3_add(g->o, v3_add(v3_scale(g->du, i), v3_scale(g->dv, j)));
            else
                x = v3_add(v3_add(v3_scale(p->u, ((double)(ch->s0 + i) + 0.5) * lm->luxel),
                                  v3_scale(p->v, ((double)(ch->t0 + j) + 0.5) * lm->luxel)),
                           v3_scale(p->n, p->d));
            if (g)
                x = v3_sub(x, v3_scale(p->n, v3_dot(p->n, x) - p->d));
            int inside;
            vec3_t q = lm__closest(c, P, x, &inside), val = v3(0, 0, 0);
            int ok, E = P; /* the polygon the value is evaluated on, at q */
            int known = 1; /* val is the interpolated value (else the shade asks for it) */
            int leaf0 = -2; /* x's point's leaf, looked up by the buried test */
            if (inside && c->shade && lm__buried_leaf(c, P, x, &leaf0)) {
                /* Under a box standing on the floor: no light reaches it
                 * and no darkness should leak out of it into bilinear
                 * lookups beside the box, so the texel is filled from its
                 * lit neighbours (dilation) like the chart's border. */
                lm->kind[at] = LIGHTMAP_FILL;
                cnt->buried++;
                continue;
            } else if (inside) {
                lm->kind[at] = LIGHTMAP_INSIDE;
                cnt->inside++;
                q = x;
                if (c->shade)
                    ok = 1, known = 0;
                else
                    ok = lm__value(c, P, x, &val, cnt);
            } else if (v3_dist(q, x) <= reach) {
                lm->kind[at] = LIGHTMAP_EDGE;
                cnt->edge++;
                /* Evaluate at the point of the whole surface nearest the
                 * texel centre (the centre itself if a neighbour holds
                 * it), choosing among P and its near neighbours by
                 * distance, then lowest index: the very choice every
                 * other chart of the surface makes for this point, so
                 * charts agree on shared edges. A neighbour's point is
                 * only used if P's side reaches it unblocked. */
                int best = P;
                vec3_t bestq = q;
                double bestd = v3_dist(q, x);
                for (int k = c->near_first[P]; k < c->near_first[P + 1]; k++) {
                    int Q = c->near[k], qin;
                    vec3_t xq = v3_sub(x, v3_scale(c->polys[Q].n, plane_dist(c->s->polys[Q].plane, x)));
                    vec3_t qq = lm__closest(c, Q, xq, &qin);
                    double dq = v3_dist(qq, x);
                    if (dq < bestd - c->eps || (dq <= bestd + c->eps && Q < best)) {
                        best = Q;
                        bestq = qq;
                        bestd = dq;
                    }
                }
                ok = 0;
                if (best != P) {
                    vec3_t a = v3_add(lm__nudge(c, P, q), v3_scale(p->n, c->delta));
                    vec3_t bq = v3_add(lm__nudge(c, best, bestq), v3_scale(c->polys[best].n, c->delta));
                    if (lm__visible(c, a, lm__leaf(c, a), bq, lm__leaf(c, bq), cnt))
                        ok = lm__value(c, best, bestq, &val, cnt);
                    if (ok) {
                        E = best;
                        q = bestq;
                    }
                }
                if (!ok)
                    ok = lm__value(c, P, q, &val, cnt);
            } else {
                lm->kind[at] = LIGHTMAP_FILL;
                cnt->fill++;
                continue;
            }
            vec3_t inc = v3(0, 0, 0);
            if (ok && c->shade)
                ok = lm__shade(c, P, E, x, q, lm->kind[at] == LIGHTMAP_INSIDE ? leaf0 : -2, (long)at, thread,
                               known ? &val : NULL, cnt, lm->incident ? &inc : NULL, &val);
            if (ok) {
                lm__put(lm, ch->x + i, ch->y + j, val);
                lm__put_incident(lm, ch->x + i, ch->y + j, inc);
                stage[j * ch->w + i] = 1;
            } else {
                cnt->dilated++;
            }
        }
    if (lm__dilate(lm, ch, stage) > 0) {
        /* Not one texel saw a patch (a polygon inside solid space, or one
         * without patches): the area-weighted mean of its own patches. */
        double acc[3] = {0, 0, 0}, wsum = 0;
        for (int k = 0; k < c->ps->n; k++)
            if (c->ps->p[k].poly == P) {
                double a = c->ps->p[k].area;
                acc[0] += a * c->rad[k].x, acc[1] += a * c->rad[k].y, acc[2] += a * c->rad[k].z;
                wsum += a;
            }
        vec3_t m = wsum > 0 ? v3(acc[0] / wsum, acc[1] / wsum, acc[2] / wsum) : v3(0, 0, 0), inc = v3(0, 0, 0);
        if (c->shade) { /* once, at the polygon's centroid */
            vec3_t sm = m;
            if (lm__shade(c, P, P, p->c, p->c, -2, (long)ch->y * lm->w + ch->x, thread, &sm, cnt,
                          lm->incident ? &inc : NULL, &m) == 0)
                m = sm; /* the callback declined: the patches' mean as it is */
        }
        for (int j = 0; j < ch->h; j++)
            for (int i = 0; i < ch->w; i++)
                if (!stage[j * ch->w + i]) {
                    lm__put(lm, ch->x + i, ch->y + j, m);
                    lm__put_incident(lm, ch->x + i, ch->y + j, inc);
                }
    }
    free(stage);
}

/* ---- surfaces: coplanar polygons joined through shared edges --------------- */

static int lm__find(int *parent, int i)
{
    while (parent[i] != i) {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    return i;
}

static int lm__coplanar(const lm_ctx_t *c, int i, int j)
{
    const scene_t *s = c->s;
    if (v3_dot(c->polys[i].n, c->polys[j].n) < 1 - 1e-6)
        return 0;
    double tol = 16 * c->eps;
    const scene_poly_t *pj = &s->polys[j];
    for (int k = 0; k < pj->n; k++)
        if (fabs(plane_dist(s->polys[i].plane, s->verts[pj->first + k])) > tol)
            return 0;
    return 1;
}

/* Do i and j have collinear, overlapping edges (more than a point)? */
static int lm__share_edge(const lm_ctx_t *c, int i, int j)
{
    const scene_t *s = c->s;
    const scene_poly_t *pi = &s->polys[i], *pj = &s->polys[j];
    double tol = 16 * c->eps;
    for (int a = 0; a < pi->n; a++) {
        vec3_t p0 = s->verts[pi->first + a], p1 = s->verts[pi->first + (a + 1) % pi->n];
        double len = v3_dist(p0, p1);
        if (len <= tol)
            continue;
        vec3_t e = v3_scale(v3_sub(p1, p0), 1 / len);
        for (int b = 0; b < pj->n; b++) {
            vec3_t q0 = s->verts[pj->first + b], q1 = s->verts[pj->first + (b + 1) % pj->n];
            vec3_t d0 = v3_sub(q0, p0), d1 = v3_sub(q1, p0);
            double t0 = v3_dot(d0, e), t1 = v3_dot(d1, e);
            if (v3_len(v3_sub(d0, v3_scale(e, t0))) > tol || v3_len(v3_sub(d1, v3_scale(e, t1))) > tol)
                continue;
            double lo = fmax(0, fmin(t0, t1)), hi = fmin(len, fmax(t0, t1));
            if (hi - lo > tol)
                return 1;
        }
    }
    return 0;
}

typedef struct lm_pair {
    int a, b;
} lm_pair_t;

typedef struct lm_sweep {
    int idx;
    double lo;
} lm_sweep_t;

static int lm__sweep_cmp(const void *x, const void *y)
{
    const lm_sweep_t *a = x, *b = y;
    if (a->lo != b->lo)
        return a->lo < b->lo ? -1 : 1;
    return a->idx - b->idx;
}

static int lm__int_cmp(const void *x, const void *y)
{
    int a = *(const int *)x, b = *(const int *)y;
    return (a > b) - (a < b);
}

/* Fill c->surface (ids numbered by lowest polygon) and the near lists:
 * same-surface polygons whose boxes come within `margin`. */
static int lm__surfaces(lm_ctx_t *c, double margin)
{
    const scene_t *s = c->s;
    int n = s->npolys;
    vec3_t ext = v3_sub(s->maxs, s->mins);
    int axis = ext.x >= ext.y && ext.x >= ext.z ? 0 : ext.y >= ext.z ? 1 : 2;
    lm_sweep_t *order = rb_malloc((size_t)n * sizeof *order);
    for (int i = 0; i < n; i++) {
        order[i].idx = i;
        order[i].lo = v3_comp(c->polys[i].mins, axis);
    }
    qsort(order, (size_t)n, sizeof *order, lm__sweep_cmp);
    int *parent = rb_malloc((size_t)n * sizeof *parent);
    for (int i = 0; i < n; i++)
        parent[i] = i;
    lm_pair_t *pairs = NULL;
    int npairs = 0, cap = 0;
    for (int ii = 0; ii < n; ii++) {
        int i = order[ii].idx;
        const atlas_poly_t *a = &c->polys[i];
        double hi = v3_comp(a->maxs, axis) + margin;
        for (int jj = ii + 1; jj < n && order[jj].lo <= hi; jj++) {
            int j = order[jj].idx;
            const atlas_poly_t *b = &c->polys[j];
            int apart = 0;
            for (int k = 0; k < 3; k++)
                if (v3_comp(b->mins, k) > v3_comp(a->maxs, k) + margin ||
                    v3_comp(a->mins, k) > v3_comp(b->maxs, k) + margin)
                    apart = 1;
            if (apart || !lm__coplanar(c, i, j))
                continue;
            rb_grow(&pairs, &cap, npairs + 1, sizeof *pairs);
            pairs[npairs].a = i;
            pairs[npairs].b = j;
            npairs++;
            if (lm__share_edge(c, i, j)) {
                int ra = lm__find(parent, i), rb = lm__find(parent, j);
                if (ra != rb)
                    parent[RB_MAX(ra, rb)] = RB_MIN(ra, rb);
            }
        }
    }
    /* Ids in order of each surface's lowest polygon. */
    int *id = rb_malloc((size_t)n * sizeof *id);
    int nsurf = 0;
    for (int i = 0; i < n; i++) {
        int r = lm__find(parent, i);
        id[i] = r == i ? nsurf++ : id[r]; /* roots are their surface's lowest index */
        c->surface[i] = id[i];
    }
    /* Near lists (CSR), sorted by polygon index. */
    c->near_first = rb_calloc((size_t)n + 1, sizeof *c->near_first);
    int keep = 0;
    for (int k = 0; k < npairs; k++)
        if (c->surface[pairs[k].a] == c->surface[pairs[k].b]) {
            c->near_first[pairs[k].a + 1]++;
            c->near_first[pairs[k].b + 1]++;
            keep++;
        }
    for (int i = 0; i < n; i++)
        c->near_first[i + 1] += c->near_first[i];
    c->near = rb_malloc((size_t)(2 * keep + 1) * sizeof *c->near);
    int *fill = rb_malloc((size_t)n * sizeof *fill);
    for (int i = 0; i < n; i++)
        fill[i] = c->near_first[i];
    for (int k = 0; k < npairs; k++)
        if (c->surface[pairs[k].a] == c->surface[pairs[k].b]) {
            c->near[fill[pairs[k].a]++] = pairs[k].b;
            c->near[fill[pairs[k].b]++] = pairs[k].a;
        }
    for (int i = 0; i < n; i++)
        qsort(c->near + c->near_first[i], (size_t)(c->near_first[i + 1] - c->near_first[i]),
              sizeof *c->near, lm__int_cmp);
    free(fill);
    free(id);
    free(pairs);
    free(parent);
    free(order);
    return nsurf;
}

/* ---- patch cells ------------------------------------------------------------ */

static int lm__cell_cmp(const void *x, const void *y)
{
    const lm_cell_t *a = x, *b = y;
    int r = lm__cell_cmp3(a, b->surf, b->ix, b->iy, b->iz);
    return r ? r : (a->patch > b->patch) - (a->patch < b->patch);
}

/* ---- build ------------------------------------------------------------------- */

static void lm__ctx_free(lm_ctx_t *c)
{
    free(c->polys);
    free(c->edge_n);
    free(c->surface);
    free(c->near_first);
    free(c->near);
    free(c->lift);
    free(c->pleaf);
    free(c->cells);
    free(c->counts);
}

lightmap_t *lightmap_build_opts(const scene_t *s, const bsp_t *b, const patch_set_t *ps,
                                const vec3_t *radiance, const tracer_t *tr, double luxel_size,
                                const lightmap_opts_t *opts, rb_err_t *err)
{
    double t_start = rb_now();
    if (!s || !ps || !radiance || (!b && !tr)) {
        rb_err_set(err, RB_EINVAL, "lightmap: scene, patches, radiance and a BSP or tracer are required");
        return NULL;
    }
    if (!(luxel_size > 0) || !isfinite(luxel_size)) {
        rb_err_set(err, RB_EINVAL, "luxel size must be a positive number (got %g)", luxel_size);
        return NULL;
    }
    if (s->npolys < 1) {
        rb_err_set(err, RB_EEMPTY, "lightmap: the scene has no polygons");
        return NULL;
    }
    lightmap_opts_t o = {0};
    if (opts)
        o = *opts;
    if (o.border <= 0)
        o.border = 1;
    if (o.border > 4) {
        rb_err_set(err, RB_EINVAL, "lightmap border must be 1..4 texels (got %d)", o.border);
        return NULL;
    }
    if (o.max_size <= 0)
        o.max_size = LIGHTMAP_MAX_SIZE;
    if (o.max_size > IMAGE_MAX_DIM) {
        rb_err_set(err, RB_EINVAL, "lightmap size limit %d is above %d", o.max_size, IMAGE_MAX_DIM);
        return NULL;
    }
    int n = s->npolys;
    lm_ctx_t c = {0};
    c.s = s;
    c.b = b;
    c.ps = ps;
    c.rad = radiance;
    c.eps = b ? b->eps : scene_epsilon(s);
    c.polys = rb_malloc((size_t)n * sizeof *c.polys);

    /* Charts, sized and packed. */
    lightmap_chart_t *charts = rb_calloc((size_t)n, sizeof *charts);
    int aw, ah;
    if (atlas_layout(s, luxel_size, &o, c.polys, charts, &aw, &ah, err) < 0) {
        free(charts);
        lm__ctx_free(&c);
        return NULL;
    }
    lightmap_t *lm = rb_calloc(1, sizeof *lm);
    lm->scene = s;
    lm->luxel = luxel_size;
    lm->border = o.border;
    lm->charts = charts;
    lm->w = aw;
    lm->h = ah;
    lm->atlas = image_new(lm->w, lm->h);
    assert(lm->atlas);
    if (o.incident && o.shade) {
        lm->incident = image_new(lm->w, lm->h);
        assert(lm->incident);
    }
    size_t texels = (size_t)lm->w * (size_t)lm->h;
    lm->owner = rb_malloc(texels * sizeof *lm->owner);
    for (size_t i = 0; i < texels; i++)
        lm->owner[i] = -1;
    lm->kind = rb_calloc(texels, 1);

    /* Edge normals, surfaces. */
    c.edge_n = rb_malloc((size_t)(s->nverts > 0 ? s->nverts : 1) * sizeof *c.edge_n);
    for (int i = 0; i < n; i++) {
        const scene_poly_t *sp = &s->polys[i];
        for (int k = 0; k < sp->n; k++) {
            vec3_t a = s->verts[sp->first + k], bb = s->verts[sp->first + (k + 1) % sp->n];
            c.edge_n[sp->first + k] = v3_norm(v3_cross(sp->plane.n, v3_sub(bb, a)));
        }
    }
    c.surface = rb_malloc((size_t)n * sizeof *c.surface);
    lm->stats.surfaces = lm__surfaces(&c, (o.border + 2) * luxel_size + 16 * c.eps);
    for (int i = 0; i < n; i++)
        lm->charts[i].surface = c.surface[i];

    /* Patch cells and lifted centres. */
    /* The kernel follows the finest patches (adaptive ones: refine.h): a
     * texel among large patches finds none at that radius and widens. */
    double size = patch_finest(ps) > 0 ? patch_finest(ps) : luxel_size;
    c.radius = LIGHTMAP_RADIUS * size;
    c.cell = c.radius;
    c.delta = fmax(fmin(1e-3 * size, 1e-3 * luxel_size), 16 * c.eps);
    double span = v3_len(v3_sub(s->maxs, s->mins)) + fabs(s->mins.x) + fabs(s->mins.y) + fabs(s->mins.z);
    if (!(span / c.cell < LM_COORD_LIMIT)) {
        rb_err_set(err, RB_ELIMIT, "lightmap: patch size %g is too small for a scene of extent %g",
                   size, span);
        lightmap_free(lm);
        lm__ctx_free(&c);
        return NULL;
    }
    c.lift = rb_malloc((size_t)(ps->n > 0 ? ps->n : 1) * sizeof *c.lift);
    c.cells = rb_malloc((size_t)(ps->n > 0 ? ps->n : 1) * sizeof *c.cells);
    if (b)
        c.pleaf = rb_malloc((size_t)(ps->n > 0 ? ps->n : 1) * sizeof *c.pleaf);
    for (int k = 0; k < ps->n; k++) {
        const patch_t *pt = &ps->p[k];
        c.lift[k] = v3_add(pt->c, v3_scale(pt->n, c.delta));
        if (b)
            c.pleaf[k] = bsp_point_leaf(b, c.lift[k]);
        c.cells[k].surf = c.surface[pt->poly];
        c.cells[k].ix = (long)floor(pt->c.x / c.cell);
        c.cells[k].iy = (long)floor(pt->c.y / c.cell);
        c.cells[k].iz = (long)floor(pt->c.z / c.cell);
        c.cells[k].patch = k;
    }
    c.ncells = ps->n;
    qsort(c.cells, (size_t)c.ncells, sizeof *c.cells, lm__cell_cmp);

    tracer_t *own = NULL;
    if (!tr) {
        own = trace_new(s, b, TRACE_BSP, err);
        if (!own) {
            lightmap_free(lm);
            lm__ctx_free(&c);
            return NULL;
        }
        tr = own;
    }
    c.tr = tr;
    c.lm = lm;
    c.counts = rb_calloc((size_t)n, sizeof *c.counts);
    if (o.extra < 0 || o.extra > LIGHTMAP_MAX_EXTRA) {
        rb_err_set(err, RB_EINVAL, "lightmap: extra samples must be 1..%d a side (got %d)", LIGHTMAP_MAX_EXTRA,
                   o.extra);
        trace_free(own);
        lightmap_free(lm);
        lm__ctx_free(&c);
        return NULL;
    }
    c.shade = o.shade;
    c.shade_ud = o.shade_ud;
    c.extra = o.extra > 0 ? o.extra : 1;
    c.grid = o.grid;
    c.part = o.part;
    c.part_pass = o.part_pass;
    threads_run(n, o.threads, lm__chart, &c);

    /* UVs of the vertices. */
    lm->uv = rb_malloc((size_t)(s->nverts > 0 ? s->nverts : 1) * sizeof *lm->uv);
    for (int i = 0; i < n; i++) {
        const scene_poly_t *sp = &s->polys[i];
        for (int k = 0; k < sp->n; k++) {
            double x, y;
            lightmap_texel_coords(lm, i, s->verts[sp->first + k], &x, &y);
            lm->uv[sp->first + k][0] = (float)(x / lm->w);
            lm->uv[sp->first + k][1] = (float)(y / lm->h);
        }
    }
    for (int i = 0; i < n; i++) {
        lm->stats.inside += c.counts[i].inside;
        lm->stats.edge += c.counts[i].edge;
        lm->stats.fill += c.counts[i].fill;
        lm->stats.widened += c.counts[i].widened;
        lm->stats.dilated += c.counts[i].dilated;
        lm->stats.traces += c.counts[i].traces;
        lm->stats.buried += c.counts[i].buried;
    }
    lm->stats.texels = lm->stats.inside + lm->stats.edge + lm->stats.fill;
    lm->stats.fill_ratio = (double)lm->stats.texels / (double)texels;
    lm->stats.build_s = rb_now() - t_start;
    trace_free(own);
    lm__ctx_free(&c);
    return lm;
}

lightmap_t *lightmap_build(const scene_t *s, const bsp_t *b, const patch_set_t *ps,
                           const vec3_t *radiance, const tracer_t *tr, double luxel_size,
                           rb_err_t *err)
{
    return lightmap_build_opts(s, b, ps, radiance, tr, luxel_size, NULL, err);
}

void lightmap_free(lightmap_t *lm)
{
    if (!lm)
        return;
    image_free(lm->atlas);
    image_free(lm->incident);
    free(lm->owner);
    free(lm->kind);
    free(lm->charts);
    free(lm->uv);
    free(lm);
}

/* ---- lookups ------------------------------------------------------------------ */

void lightmap_texel_coords(const lightmap_t *lm, int poly, vec3_t point, double *x, double *y)
{
    const lightmap_chart_t *ch = &lm->charts[poly];
    *x = ch->x + (v3_dot(ch->u, point) / lm->luxel - (double)ch->s0);
    *y = ch->y + (v3_dot(ch->v, point) / lm->luxel - (double)ch->t0);
}

int lightmap_sample(const lightmap_t *lm, int poly, vec3_t point, vec3_t *rgb)
{
    if (!lm || poly < 0 || poly >= lm->scene->npolys)
        return RB_EINVAL;
    const lightmap_chart_t *ch = &lm->charts[poly];
    /* Chart-local, relative to texel centres. */
    double fx = v3_dot(ch->u, point) / lm->luxel - (double)ch->s0 - 0.5;
    double fy = v3_dot(ch->v, point) / lm->luxel - (double)ch->t0 - 0.5;
    fx = fx < 0 ? 0 : fx > ch->w - 1 ? ch->w - 1 : fx;
    fy = fy < 0 ? 0 : fy > ch->h - 1 ? ch->h - 1 : fy;
    if (!isfinite(fx) || !isfinite(fy))
        fx = fy = 0;
    int i0 = (int)fx, j0 = (int)fy;
    if (i0 > ch->w - 2)
        i0 = ch->w - 2;
    if (j0 > ch->h - 2)
        j0 = ch->h - 2;
    double tx = fx - i0, ty = fy - j0;
    const float *a = image_at(lm->atlas, ch->x + i0, ch->y + j0);
    const float *bb = image_at(lm->atlas, ch->x + i0 + 1, ch->y + j0);
    const float *cc = image_at(lm->atlas, ch->x + i0, ch->y + j0 + 1);
    const float *d = image_at(lm->atlas, ch->x + i0 + 1, ch->y + j0 + 1);
    double r[3];
    for (int k = 0; k < 3; k++) {
        double top = a[k] + (bb[k] - a[k]) * tx, bot = cc[k] + (d[k] - cc[k]) * tx;
        r[k] = top + (bot - top) * ty;
    }
    *rgb = v3(r[0], r[1], r[2]);
    return 0;
}

double lightmap_default_luxel(const scene_t *s, double patch_size)
{
    if (!(patch_size > 0) || !isfinite(patch_size))
        patch_size = patch_default_size(s);
    return lightmap_fit_luxel(s, patch_size / 4);
}

double lightmap_fit_luxel(const scene_t *s, double l)
{
    double budget = 0.25 * (double)LIGHTMAP_MAX_SIZE * LIGHTMAP_MAX_SIZE;
    for (int iter = 0; iter < 200; iter++) {
        double area = 0;
        for (int i = 0; i < s->npolys && area <= budget; i++) {
            atlas_poly_t p;
            atlas_poly_setup(s, i, l, &p);
            double w, h;
            atlas_chart_dims(&p, 1, &w, &h);
            area += (w + 1) * (h + 1);
        }
        if (area <= budget)
            break;
        l *= 1.25;
    }
    return l;
}

size_t lightmap_memory(const lightmap_t *lm)
{
    if (!lm)
        return 0;
    size_t t = (size_t)lm->w * (size_t)lm->h;
    return sizeof *lm + t * (12 + sizeof *lm->owner + 1 + (lm->incident ? 12 : 0)) +
           (size_t)lm->scene->npolys * sizeof *lm->charts + (size_t)lm->scene->nverts * sizeof *lm->uv;
}
