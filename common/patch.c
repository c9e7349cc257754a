/*
 * patch.c - CREATE-PATCHES: grid subdivision of leaf fragments (patch.h).
 *
 * Workload: linear in the number of patches produced; each fragment is cut
 * into strips along u, each strip into cells along v, by exact winding
 * clips (no resampling, so no area is lost).
 */
#include "patch.h"

#include <assert.h>
#include <limits.h>
#include <stdlib.h>
#include <string.h>

#define PATCH_DIAGONAL_FRACTION 0.04

double patch_default_size(const scene_t *s)
{
    double d = v3_len(v3_sub(s->maxs, s->mins));
    return d > 0 ? d * PATCH_DIAGONAL_FRACTION : 1.0;
}

void patch_basis(vec3_t n, vec3_t *u, vec3_t *v)
{
    /* The world axis least aligned with n, projected onto the plane. */
    double ax = fabs(n.x), ay = fabs(n.y), az = fabs(n.z);
    vec3_t a = (ax <= ay && ax <= az) ? v3(1, 0, 0) : (ay <= az ? v3(0, 1, 0) : v3(0, 0, 1));
    *u = v3_norm(v3_sub(a, v3_scale(n, v3_dot(n, a))));
    *v = v3_cross(n, *u);
}

static void patch__add(patch_set_t *ps, const winding_t *w, int poly, int leaf, vec3_t n)
{
    if (ps->n == INT_MAX || ps->npts > INT_MAX - w->n)
        abort(); /* guarded by the caller's size check */
    rb_grow(&ps->p, &ps->cap, ps->n + 1, sizeof *ps->p);
    rb_grow(&ps->pts, &ps->cap_pts, ps->npts + w->n, sizeof *ps->pts);
    patch_t *p = &ps->p[ps->n++];
    p->c = winding_centroid(w);
    p->n = n;
    p->area = winding_area(w);
    p->poly = poly;
    p->leaf = leaf;
    p->first = ps->npts;
    p->npts = w->n;
    memcpy(&ps->pts[ps->npts], w->p, (size_t)w->n * sizeof *w->p);
    ps->npts += w->n;
}

/* Add w (consumed), halving it first while it has more points than a
 * patch may (only polygons with very many vertices get there). */
static void patch__add_split(patch_set_t *ps, winding_t *w, int poly, int leaf, vec3_t n, vec3_t u,
                             double eps)
{
    if (w->n < 3) {
        winding_free(w);
        return;
    }
    if (w->n <= PATCH_MAX_POINTS) {
        patch__add(ps, w, poly, leaf, n);
        winding_free(w);
        return;
    }
    plane_t half = {u, v3_dot(u, winding_centroid(w))};
    winding_t *f, *k;
    winding_split(w, half, eps, &f, &k);
    winding_free(w);
    vec3_t v = v3_cross(n, u); /* alternate the cut direction */
    if (f)
        patch__add_split(ps, f, poly, leaf, n, v, eps);
    if (k)
        patch__add_split(ps, k, poly, leaf, n, v, eps);
}

/* Range of grid indices k with k * size inside [lo, hi] along axis d. */
static void patch__range(const winding_t *w, vec3_t d, double size, long *k0, long *k1)
{
    double lo = INFINITY, hi = -INFINITY;
    for (int i = 0; i < w->n; i++) {
        double t = v3_dot(d, w->p[i]);
        lo = fmin(lo, t);
        hi = fmax(hi, t);
    }
    *k0 = (long)floor(lo / size);
    *k1 = (long)floor(hi / size);
}

/* Cut w (consumed) into cells; keep pieces above a negligible area. */
static void patch__cut(patch_set_t *ps, winding_t *w, int poly, int leaf, vec3_t n, double size, double eps)
{
    vec3_t u, v;
    patch_basis(n, &u, &v);
    long u0, u1;
    patch__range(w, u, size, &u0, &u1);
    winding_t *rest = w;
    for (long i = u0; i <= u1 && rest; i++) {
        /* strip = rest below the line u = (i+1) size; rest = above it */
        winding_t *strip = NULL, *above = NULL;
        if (i == u1) {
            strip = rest;
        } else {
            plane_t cut = {u, (double)(i + 1) * size};
            winding_split(rest, cut, eps, &above, &strip);
            winding_free(rest);
        }
        rest = above;
        if (!strip)
            continue;
        long v0, v1;
        patch__range(strip, v, size, &v0, &v1);
        winding_t *srest = strip;
        for (long j = v0; j <= v1 && srest; j++) {
            winding_t *cell = NULL, *sabove = NULL;
            if (j == v1) {
                cell = srest;
            } else {
                plane_t cut = {v, (double)(j + 1) * size};
                winding_split(srest, cut, eps, &sabove, &cell);
                winding_free(srest);
            }
            srest = sabove;
            if (!cell)
                continue;
            winding_clean(cell, eps * 1e-3);
            patch__add_split(ps, cell, poly, leaf, n, u, eps);
        }
        winding_free(srest);
    }
    winding_free(rest);
}

static int patch__cmp_leaf(const void *a, const void *b)
{
    const patch_t *x = a, *y = b;
    if (x->leaf != y->leaf)
        return x->leaf < y->leaf ? -1 : 1;
    return x->first < y->first ? -1 : x->first > y->first;
}

int patch_check_count(const bsp_t *b, double size, double max_count, rb_err_t *err)
{
    if (!(size > 0) || !isfinite(size))
        return rb_err_set(err, RB_EINVAL, "patch size must be a positive number (got %g)", size);
    /* Bound the count before cutting: each fragment yields at most
     * (extent/size + 2)^2 cells. */
    double estimate = 0;
    for (int i = 0; i < b->nfrags; i++) {
        vec3_t lo, hi;
        winding_bounds(b->frags[i].w, &lo, &hi);
        double e = v3_len(v3_sub(hi, lo)) / size + 2;
        estimate += fmin(e * e, winding_area(b->frags[i].w) / (size * size) * 4 + 4 * e);
    }
    if (estimate > PATCH_MAX_COUNT) {
        /* The estimate scales as 1 / size^2 where it matters. */
        rb_err_set(err, RB_ELIMIT,
                   "patch size %g gives too many patches for this scene (up to ~%.3g, the limit is %d); use a "
                   "larger patch size (about %.3g)",
                   size, estimate, PATCH_MAX_COUNT, size * sqrt(estimate / PATCH_MAX_COUNT) * 1.25);
        return RB_ELIMIT;
    }
    if (max_count > 0 && estimate > max_count) {
        rb_err_set(err, RB_ELIMIT,
                   "patch size %g gives up to ~%.3g patches, past the ~%.3g the preparation's memory budget has "
                   "room for; use a larger patch size (about %.3g) or a larger budget",
                   size, estimate, max_count, size * sqrt(estimate / max_count) * 1.25);
        return RB_ELIMIT;
    }
    return 0;
}

patch_set_t *patch_build(const bsp_t *b, double size, double max_count, rb_err_t *err)
{
    if (patch_check_count(b, size, max_count, err) < 0)
        return NULL;
    const scene_t *s = b->scene;
    patch_set_t *ps = rb_calloc(1, sizeof *ps);
    ps->size = size;
    ps->fine = size;
    ps->nleaves = b->nleaves;
    for (int i = 0; i < b->nfrags; i++) {
        const bsp_frag_t *f = &b->frags[i];
        patch__cut(ps, winding_copy(f->w), f->poly, f->leaf, s->polys[f->poly].plane.n, size, b->eps);
    }
    /* Fragments are already grouped by leaf; the sort keeps that order
     * explicit and deterministic. Fix up the point ranges afterwards. */
    qsort(ps->p, (size_t)ps->n, sizeof *ps->p, patch__cmp_leaf);
    /* Give back the doubling slack: patches are the bulk of a bake's
     * memory and their count is final here. */
    if (ps->n > 0 && ps->cap > ps->n) {
        ps->p = rb_realloc(ps->p, (size_t)ps->n * sizeof *ps->p);
        ps->cap = ps->n;
    }
    if (ps->npts > 0 && ps->cap_pts > ps->npts) {
        ps->pts = rb_realloc(ps->pts, (size_t)ps->npts * sizeof *ps->pts);
        ps->cap_pts = ps->npts;
    }
    ps->leaf_first = rb_calloc((size_t)b->nleaves + 1, sizeof *ps->leaf_first);
    for (int i = 0; i < ps->n; i++)
        ps->leaf_first[ps->p[i].leaf + 1]++;
    for (int l = 0; l < b->nleaves; l++)
        ps->leaf_first[l + 1] += ps->leaf_first[l];
    return ps;
}

void patch_free(patch_set_t *ps)
{
    if (!ps)
        return;
    free(ps->p);
    free(ps->pts);
    free(ps->leaf_first);
    free(ps->level);
    free(ps);
}

double patch_finest(const patch_set_t *ps)
{
    return ps->fine > 0 ? ps->fine : ps->size;
}

double patch_cell(const patch_set_t *ps, int i)
{
    return ps->level ? ldexp(ps->size, -ps->level[i]) : ps->size;
}

int patch_quarters(const patch_set_t *ps, int i, double eps, winding_t *out[4])
{
    const patch_t *p = &ps->p[i];
    vec3_t u, v;
    patch_basis(p->n, &u, &v);
    /* The centroid lies inside the (convex) piece of the cell it was cut
     * from, so it names the cell. */
    double cell = patch_cell(ps, i);
    double mu = (floor(v3_dot(p->c, u) / cell) + 0.5) * cell;
    double mv = (floor(v3_dot(p->c, v) / cell) + 0.5) * cell;
    winding_t *w = winding_from_points(&ps->pts[p->first], p->npts);
    winding_t *half[2] = {NULL, NULL};
    winding_split(w, (plane_t){u, mu}, eps, &half[0], &half[1]);
    winding_free(w);
    int n = 0;
    double least = 1e-9 * p->area;
    for (int h = 0; h < 2; h++) {
        if (!half[h])
            continue;
        winding_t *q[2] = {NULL, NULL};
        winding_split(half[h], (plane_t){v, mv}, eps, &q[0], &q[1]);
        winding_free(half[h]);
        for (int k = 0; k < 2; k++) {
            if (q[k] && q[k]->n >= 3 && winding_area(q[k]) > least) {
                winding_clean(q[k], eps * 1e-3);
                out[n++] = q[k];
            } else {
                winding_free(q[k]);
            }
        }
    }
    return n;
}

void patch_split(patch_set_t *ps, const uint8_t *split, double eps)
{
    patch_set_t out = {.size = ps->size, .fine = ps->fine, .nleaves = ps->nleaves};
    uint8_t *level = NULL;
    int cap_level = 0;
    for (int i = 0; i < ps->n; i++) {
        const patch_t *p = &ps->p[i];
        int lv = ps->level ? ps->level[i] : 0;
        winding_t *q[4];
        int nq = 0;
        if (split[i] && lv < 30)
            nq = patch_quarters(ps, i, eps, q);
        if (nq == 0) { /* kept (or nothing to cut: kept whole) */
            winding_t *w = winding_from_points(&ps->pts[p->first], p->npts);
            q[nq++] = w;
        } else {
            lv++;
            out.fine = fmin(out.fine, ldexp(ps->size, -lv));
        }
        vec3_t u, v;
        patch_basis(p->n, &u, &v);
        for (int k = 0; k < nq; k++) {
            int before = out.n;
            patch__add_split(&out, q[k], p->poly, p->leaf, p->n, u, eps);
            rb_grow(&level, &cap_level, out.n > 0 ? out.n : 1, 1);
            memset(level + before, lv, (size_t)(out.n - before));
        }
    }
    free(ps->p);
    free(ps->pts);
    free(ps->level);
    ps->p = out.p;
    ps->n = out.n;
    ps->cap = out.cap;
    ps->pts = out.pts;
    ps->npts = out.npts;
    ps->cap_pts = out.cap_pts;
    ps->fine = out.fine;
    ps->level = level;
    if (ps->n > 0 && ps->cap > ps->n) { /* as patch_build: the count is final here */
        ps->p = rb_realloc(ps->p, (size_t)ps->n * sizeof *ps->p);
        ps->cap = ps->n;
        ps->level = rb_realloc(ps->level, (size_t)ps->n);
    }
    if (ps->npts > 0 && ps->cap_pts > ps->npts) {
        ps->pts = rb_realloc(ps->pts, (size_t)ps->npts * sizeof *ps->pts);
        ps->cap_pts = ps->npts;
    }
    /* Splits stay within their patch, so the leaf order holds. */
    memset(ps->leaf_first, 0, ((size_t)ps->nleaves + 1) * sizeof *ps->leaf_first);
    for (int i = 0; i < ps->n; i++)
        ps->leaf_first[ps->p[i].leaf + 1]++;
    for (int l = 0; l < ps->nleaves; l++)
        ps->leaf_first[l + 1] += ps->leaf_first[l];
}

double patch_total_area(const patch_set_t *ps)
{
    double a = 0;
    for (int i = 0; i < ps->n; i++)
        a += ps->p[i].area;
    return a;
}

size_t patch_memory(const patch_set_t *ps)
{
    return sizeof *ps + (size_t)ps->cap * sizeof *ps->p + (size_t)ps->cap_pts * sizeof *ps->pts +
           ((size_t)ps->nleaves + 1) * sizeof *ps->leaf_first + (ps->level ? (size_t)ps->cap : 0);
}
