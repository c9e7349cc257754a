/*
 * atlas.c - the lightmap's atlas layout (atlas.h): one chart per polygon
 * in its plane grid, sized and checked, then shelf-packed into one atlas.
 *
 * Packing: charts sorted by decreasing height (then width, then index),
 * laid on shelves; 13 widths from the square root of the charts' area up
 * by 4% steps are tried and the one giving the smallest side (then the
 * smallest area) kept. Rounded up to powers of two when asked.
 *
 * Cost: O(P log P) for P polygons, plus 13 linear shelf passes.
 *
 * Limits: charts may be at most max_size texels a side, the atlas
 * max_size x max_size; plane-grid coordinates must stay below 1e15
 * texels (they are held in longs).
 */
#include "atlas.h"

#include <math.h>
#include <stdlib.h>

#define ATLAS__COORD_LIMIT 1e15

void atlas_poly_setup(const scene_t *s, int i, double luxel, atlas_poly_t *p)
{
    const scene_poly_t *sp = &s->polys[i];
    p->n = sp->plane.n;
    p->d = sp->plane.d;
    patch_basis(p->n, &p->u, &p->v);
    p->smin = p->tmin = INFINITY;
    p->smax = p->tmax = -INFINITY;
    p->mins = v3(INFINITY, INFINITY, INFINITY);
    p->maxs = v3(-INFINITY, -INFINITY, -INFINITY);
    for (int k = 0; k < sp->n; k++) {
        vec3_t q = s->verts[sp->first + k];
        double a = v3_dot(p->u, q) / luxel, b = v3_dot(p->v, q) / luxel;
        p->smin = fmin(p->smin, a);
        p->smax = fmax(p->smax, a);
        p->tmin = fmin(p->tmin, b);
        p->tmax = fmax(p->tmax, b);
        p->mins = v3_min(p->mins, q);
        p->maxs = v3_max(p->maxs, q);
    }
    winding_t *w = scene_poly_winding(s, i);
    p->c = winding_centroid(w);
    winding_free(w);
}

void atlas_chart_dims(const atlas_poly_t *p, int border, double *w, double *h)
{
    *w = ceil(p->smax) - floor(p->smin) + 2.0 * border;
    *h = ceil(p->tmax) - floor(p->tmin) + 2.0 * border;
    if (*w < 1 + 2.0 * border)
        *w = 1 + 2.0 * border;
    if (*h < 1 + 2.0 * border)
        *h = 1 + 2.0 * border;
}


typedef struct atlas__order {
    int idx, w, h;
} atlas__order_t;

static int atlas__pack_cmp(const void *x, const void *y)
{
    const atlas__order_t *a = x, *b = y;
    if (a->h != b->h)
        return b->h - a->h;
    if (a->w != b->w)
        return b->w - a->w;
    return a->idx - b->idx;
}

static long atlas__pow2(long v)
{
    long p = 1;
    while (p < v)
        p *= 2;
    return p;
}

/* Shelf-pack the sorted charts into width W; returns the height used and,
 * if ch is not NULL, stores the positions. */
static long atlas__shelf(const atlas__order_t *o, int n, long W, lightmap_chart_t *ch)
{
    long x = 0, y = 0, shelf = 0;
    for (int k = 0; k < n; k++) {
        if (x + o[k].w > W) {
            y += shelf;
            x = 0;
            shelf = 0;
        }
        if (ch) {
            ch[o[k].idx].x = (int)x;
            ch[o[k].idx].y = (int)y;
        }
        x += o[k].w;
        shelf = RB_MAX(shelf, (long)o[k].h);
    }
    return y + shelf;
}

/* Choose the atlas width: near square, small; place the charts and set
 * *w x *h. Returns 0 or RB_ELIMIT. */
static int atlas__pack(lightmap_chart_t *charts, int n, double luxel, const lightmap_opts_t *o, int *w, int *h,
                       rb_err_t *err)
{
    atlas__order_t *ord = rb_malloc((size_t)n * sizeof *ord);
    double area = 0;
    long wmax = 1;
    for (int i = 0; i < n; i++) {
        ord[i].idx = i;
        ord[i].w = charts[i].w;
        ord[i].h = charts[i].h;
        area += (double)ord[i].w * ord[i].h;
        wmax = RB_MAX(wmax, (long)ord[i].w);
    }
    qsort(ord, (size_t)n, sizeof *ord, atlas__pack_cmp);
    long base = RB_MAX(wmax, (long)ceil(sqrt(area)));
    long bestW = 0, bestH = 0;
    for (int k = 0; k <= 12; k++) {
        long W = RB_MAX(wmax, (long)ceil(base * (1 + 0.04 * k)));
        if (o->pow2)
            W = atlas__pow2(W);
        long H = atlas__shelf(ord, n, W, NULL);
        if (o->pow2)
            H = atlas__pow2(H);
        long side = RB_MAX(W, H), bside = RB_MAX(bestW, bestH);
        if (!bestW || side < bside || (side == bside && W * H < bestW * bestH)) {
            bestW = W;
            bestH = H;
        }
    }
    if (bestW > o->max_size || bestH > o->max_size) {
        double want = luxel * sqrt((double)bestW * bestH / ((double)o->max_size * o->max_size)) * 1.25;
        free(ord);
        return rb_err_set(err, RB_ELIMIT,
                          "lightmap atlas would be %ldx%ld texels at luxel size %g, over the %dx%d "
                          "limit; use a larger luxel size (about %.3g)",
                          bestW, bestH, luxel, o->max_size, o->max_size, want);
    }
    atlas__shelf(ord, n, bestW, charts);
    *w = (int)RB_MAX(bestW, 1); /* a grid of empty charts still makes an image */
    *h = (int)RB_MAX(bestH, 1);
    free(ord);
    return 0;
}

int atlas_layout(const scene_t *s, double luxel_size, const lightmap_opts_t *opts, atlas_poly_t *polys,
                 lightmap_chart_t *charts, int *w_out, int *h_out, rb_err_t *err)
{
    const lightmap_opts_t o = *opts;
    int n = s->npolys;
    /* Chart sizes, checked in doubles before anything is placed. */
    double area = 0;
    for (int i = 0; i < n; i++) {
        atlas_poly_t *p = &polys[i];
        atlas_poly_setup(s, i, luxel_size, p);
        double w, h;
        atlas_chart_dims(p, o.border, &w, &h);
        if (o.grid) {
            w = RB_MAX(o.grid[i].w, 0);
            h = RB_MAX(o.grid[i].h, 0);
        }
        double far = fmax(fmax(fabs(p->smin), fabs(p->smax)), fmax(fabs(p->tmin), fabs(p->tmax)));
        if (!(far < ATLAS__COORD_LIMIT) || w > o.max_size || h > o.max_size) {
            double want = luxel_size * fmax(w, h) / o.max_size * 1.25;
            return rb_err_set(err, RB_ELIMIT,
                              "polygon %d would need a %.0fx%.0f texel lightmap at luxel size %g (limit "
                              "%d); use a larger luxel size (about %.3g)",
                              i, w, h, luxel_size, o.max_size, want);
        }
        area += w * h;
    }
    if (area > (double)o.max_size * o.max_size) {
        double want = luxel_size * sqrt(area / ((double)o.max_size * o.max_size)) * 1.25;
        return rb_err_set(err, RB_ELIMIT,
                          "lightmap charts need %.3g texels at luxel size %g, more than a %dx%d atlas "
                          "holds; use a larger luxel size (about %.3g)",
                          area, luxel_size, o.max_size, o.max_size, want);
    }
    for (int i = 0; i < n; i++) {
        const atlas_poly_t *p = &polys[i];
        lightmap_chart_t *ch = &charts[i];
        double w, h;
        atlas_chart_dims(p, o.border, &w, &h);
        ch->w = o.grid ? RB_MAX(o.grid[i].w, 0) : (int)w;
        ch->h = o.grid ? RB_MAX(o.grid[i].h, 0) : (int)h;
        ch->s0 = (long)floor(p->smin) - o.border;
        ch->t0 = (long)floor(p->tmin) - o.border;
        ch->u = p->u;
        ch->v = p->v;
    }
    return atlas__pack(charts, n, luxel_size, &o, w_out, h_out, err);
}
