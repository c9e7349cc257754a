/*
 * brush.c - brushes to faces and their CSG union (brush.h).
 *
 * Brushes of a level are small (4 to ~30 planes), so building one is
 * O(planes^2) clips of short windings. The union tests each face against
 * the brushes whose bounds overlap its own (a linear scan of the set's
 * boxes per face: ~3 M box tests on a level of 1,600 brushes, a few ms).
 */
#include "brush.h"

#include <assert.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

void brush_set_init(brush_set_t *set, double eps)
{
    memset(set, 0, sizeof *set);
    set->eps = eps;
}

void brush_set_free(brush_set_t *set)
{
    if (!set)
        return;
    for (int i = 0; i < set->nf; i++)
        winding_free(set->f[i].w);
    free(set->f);
    free(set->b);
    memset(set, 0, sizeof *set);
}

static int brush__same_plane(plane_t a, plane_t b, double eps)
{
    return v3_dot(a.n, b.n) > 1 - 1e-12 && fabs(a.d - b.d) <= eps;
}

int brush_add(brush_set_t *set, const plane_t *pl, const int *tags, const int *emit, int n, int id, int hides,
              char *why, size_t whylen)
{
    double eps = set->eps;
    for (int i = 0; i < n; i++)
        if (!(fabs(v3_len(pl[i].n) - 1) < 1e-9) || !isfinite(pl[i].d)) {
            snprintf(why, whylen, "side %d has a degenerate plane (its three points are collinear)", i);
            return RB_EINVAL;
        }
    int first = set->nf, kept = 0;
    vec3_t lo = v3(INFINITY, INFINITY, INFINITY), hi = v3(-INFINITY, -INFINITY, -INFINITY);
    for (int i = 0; i < n; i++) {
        int dup = 0;
        for (int j = 0; j < i && !dup; j++)
            dup = brush__same_plane(pl[i], pl[j], eps);
        if (dup)
            continue; /* a repeated plane: the first one makes the face */
        winding_t *w = winding_for_plane(pl[i], BRUSH_START_EXTENT);
        for (int j = 0; j < n && w; j++) {
            if (j == i || brush__same_plane(pl[i], pl[j], eps))
                continue;
            if (v3_dot(pl[i].n, pl[j].n) < -1 + 1e-12 && fabs(pl[i].d + pl[j].d) <= eps) {
                /* the opposite plane at the same place: zero thickness */
                winding_free(w);
                w = NULL;
                break;
            }
            w = winding_clip(w, plane_flip(pl[j]), eps, 0);
        }
        if (w)
            winding_clean(w, eps);
        if (!w || w->n < 3 || !(winding_area(w) > eps * eps)) {
            winding_free(w);
            continue; /* redundant: the other planes already bound the brush here */
        }
        vec3_t a, b;
        winding_bounds(w, &a, &b);
        lo = v3_min(lo, a);
        hi = v3_max(hi, b);
        rb_grow(&set->f, &set->capf, set->nf + 1, sizeof *set->f);
        brush_face_t *f = &set->f[set->nf++];
        f->w = w;
        f->plane = pl[i];
        f->tag = tags ? tags[i] : i;
        f->emit = emit ? emit[i] : 1;
        kept++;
    }
    const char *bad = NULL;
    if (kept < 4)
        bad = kept == 0 ? "is empty (its half-spaces do not intersect)" : "is open or flat (fewer than 4 faces bound it)";
    else if (fmax(fmax(fabs(lo.x), fabs(hi.x)), fmax(fmax(fabs(lo.y), fabs(hi.y)), fmax(fabs(lo.z), fabs(hi.z)))) >
             BRUSH_MAX_EXTENT)
        bad = "is open (unbounded: its planes do not close it)";
    if (bad) {
        snprintf(why, whylen, "%s", bad);
        for (int i = first; i < set->nf; i++)
            winding_free(set->f[i].w);
        set->nf = first;
        return RB_EINVAL;
    }
    rb_grow(&set->b, &set->cap, set->n + 1, sizeof *set->b);
    brush_t *B = &set->b[set->n];
    B->id = id;
    B->first_face = first;
    B->nfaces = kept;
    B->mins = lo;
    B->maxs = hi;
    B->hides = hides;
    return set->n++;
}

static int brush__boxes_touch(vec3_t amin, vec3_t amax, vec3_t bmin, vec3_t bmax, double eps)
{
    return amin.x <= bmax.x + eps && bmin.x <= amax.x + eps && amin.y <= bmax.y + eps && bmin.y <= amax.y + eps &&
           amin.z <= bmax.z + eps && bmin.z <= amax.z + eps;
}

/* Cut w (taken) by brush B (index bi) seen from a face of brush ai on
 * plane fp: the pieces outside B are appended to out; the rest is inside
 * B (or hidden on its boundary) and freed. */
static void brush__cut(const brush_set_t *set, int ai, plane_t fp, int bi, winding_t *w, winding_t ***out, int *n,
                       int *cap)
{
    const brush_t *B = &set->b[bi];
    double eps = set->eps;
    /* On a plane of B facing the same way, the face cannot be inside B:
     * the brush added first keeps the face whole (no cut at all), the
     * later one loses the part under B's face. A solid always wins over
     * a liquid's face. */
    int first = ai < bi && !(!set->b[ai].hides && B->hides);
    for (int k = 0; k < B->nfaces && first; k++) {
        plane_t p = set->f[B->first_face + k].plane;
        if (v3_dot(fp.n, p.n) > 1 - 1e-9 && fabs(fp.d - p.d) <= eps) {
            rb_grow(out, cap, *n + 1, sizeof **out);
            (*out)[(*n)++] = w;
            return;
        }
    }
    for (int k = 0; k < B->nfaces && w; k++) {
        plane_t p = set->f[B->first_face + k].plane;
        double dot = v3_dot(fp.n, p.n);
        if (dot > 1 - 1e-9 && fabs(fp.d - p.d) <= eps)
            continue; /* (not first) hidden under B's face */
        if (dot < -1 + 1e-9 && fabs(fp.d + p.d) <= eps)
            continue; /* the brushes touch here: the face is between them */
        winding_t *front = NULL, *back = NULL;
        winding_split(w, p, eps, &front, &back);
        winding_free(w);
        if (front) {
            rb_grow(out, cap, *n + 1, sizeof **out);
            (*out)[(*n)++] = front;
        }
        w = back;
    }
    winding_free(w); /* inside B */
}

/* The union; bounds: also the faces that only bound a solid brush. */
static int brush__csg(const brush_set_t *set, int bounds, brush_piece_t **out)
{
    brush_piece_t *pieces = NULL;
    int np = 0, capp = 0;
    winding_t **cur = NULL, **next = NULL;
    int capc = 0, capn = 0;
    double eps = set->eps;
    for (int ai = 0; ai < set->n; ai++) {
        const brush_t *A = &set->b[ai];
        for (int k = 0; k < A->nfaces; k++) {
            int fi = A->first_face + k;
            const brush_face_t *F = &set->f[fi];
            if (!F->emit && !(bounds && A->hides))
                continue;
            vec3_t fmin, fmax;
            winding_bounds(F->w, &fmin, &fmax);
            int nc = 1;
            rb_grow(&cur, &capc, 1, sizeof *cur);
            cur[0] = winding_copy(F->w);
            for (int bi = 0; bi < set->n && nc > 0; bi++) {
                const brush_t *B = &set->b[bi];
                /* Solids hide everything; a liquid hides other liquids'
                 * faces (two water brushes side by side are one pool). */
                if (bi == ai || (!B->hides && A->hides) || !brush__boxes_touch(fmin, fmax, B->mins, B->maxs, eps))
                    continue;
                int nn = 0;
                for (int c = 0; c < nc; c++)
                    brush__cut(set, ai, F->plane, bi, cur[c], &next, &nn, &capn);
                winding_t **t = cur;
                cur = next;
                next = t;
                int tc = capc;
                capc = capn;
                capn = tc;
                nc = nn;
            }
            for (int c = 0; c < nc; c++) {
                winding_clean(cur[c], eps);
                if (cur[c]->n < 3 || !(winding_area(cur[c]) > eps * eps)) {
                    winding_free(cur[c]);
                    continue;
                }
                rb_grow(&pieces, &capp, np + 1, sizeof *pieces);
                pieces[np].w = cur[c];
                pieces[np].brush = ai;
                pieces[np].face = fi;
                np++;
            }
        }
    }
    free(cur);
    free(next);
    *out = pieces;
    return np;
}

int brush_csg(const brush_set_t *set, brush_piece_t **out)
{
    return brush__csg(set, 0, out);
}

int brush_csg_sealed(const brush_set_t *set, brush_piece_t **out)
{
    return brush__csg(set, 1, out);
}

void brush_pieces_free(brush_piece_t *p, int n)
{
    for (int i = 0; i < n; i++)
        winding_free(p[i].w);
    free(p);
}

int brush_contains(const brush_set_t *set, int i, vec3_t p)
{
    const brush_t *B = &set->b[i];
    for (int k = 0; k < B->nfaces; k++)
        if (plane_dist(set->f[B->first_face + k].plane, p) > -set->eps)
            return 0;
    return 1;
}

double brush_volume(const brush_set_t *set, int i)
{
    /* Sum of pyramids from a point inside (the mean of the face centroids)
     * to each face: V = sum area * distance / 3. */
    const brush_t *B = &set->b[i];
    vec3_t c = v3(0, 0, 0);
    for (int k = 0; k < B->nfaces; k++)
        c = v3_add(c, winding_centroid(set->f[B->first_face + k].w));
    c = v3_scale(c, 1.0 / B->nfaces);
    double v = 0;
    for (int k = 0; k < B->nfaces; k++) {
        const brush_face_t *F = &set->f[B->first_face + k];
        v += winding_area(F->w) * -plane_dist(F->plane, c) / 3;
    }
    return v;
}

/* ---- merging ------------------------------------------------------------------ */

typedef struct brush__key {
    int group;
    long long q[4]; /* the plane, quantised */
    int idx;
} brush__key_t;

static int brush__cmp_key(const void *a, const void *b)
{
    const brush__key_t *x = a, *y = b;
    if (x->group != y->group)
        return x->group < y->group ? -1 : 1;
    for (int k = 0; k < 4; k++)
        if (x->q[k] != y->q[k])
            return x->q[k] < y->q[k] ? -1 : 1;
    return (x->idx > y->idx) - (x->idx < y->idx);
}

static int brush__near(vec3_t a, vec3_t b, double eps)
{
    return fabs(a.x - b.x) <= eps && fabs(a.y - b.y) <= eps && fabs(a.z - b.z) <= eps;
}

/* The union of a and b if they share an edge (in opposite directions) and
 * it is convex, else NULL. */
static winding_t *brush__try_merge(const winding_t *a, const winding_t *b, vec3_t n, double eps)
{
    for (int i = 0; i < a->n; i++) {
        vec3_t p1 = a->p[i], p2 = a->p[(i + 1) % a->n];
        for (int j = 0; j < b->n; j++) {
            if (!brush__near(b->p[j], p2, eps) || !brush__near(b->p[(j + 1) % b->n], p1, eps))
                continue;
            /* a from p2 round to p1, then b after p1 up to before p2 */
            winding_t *w = winding_new(a->n + b->n - 2);
            for (int k = 0; k < a->n; k++)
                w->p[w->n++] = a->p[(i + 1 + k) % a->n];
            for (int k = 2; k < b->n; k++)
                w->p[w->n++] = b->p[(j + k) % b->n];
            winding_clean(w, eps);
            int convex = w->n >= 3;
            for (int k = 0; k < w->n && convex; k++) {
                vec3_t e = v3_sub(w->p[(k + 1) % w->n], w->p[k]), f = v3_sub(w->p[(k + 2) % w->n], w->p[(k + 1) % w->n]);
                /* a left turn about n, or straight within eps of the edge */
                convex = v3_dot(v3_cross(e, f), n) > -eps * v3_len(f);
            }
            if (convex)
                return w;
            winding_free(w);
            return NULL;
        }
    }
    return NULL;
}

int brush_merge(const brush_set_t *set, brush_piece_t *p, int *group, int n)
{
    double eps = set->eps;
    brush__key_t *k = rb_malloc((size_t)RB_MAX(n, 1) * sizeof *k);
    for (int i = 0; i < n; i++) {
        plane_t pl = set->f[p[i].face].plane;
        k[i].group = group[i];
        k[i].q[0] = llround(pl.n.x * 1e6);
        k[i].q[1] = llround(pl.n.y * 1e6);
        k[i].q[2] = llround(pl.n.z * 1e6);
        k[i].q[3] = llround(pl.d / (16 * eps));
        k[i].idx = i;
    }
    qsort(k, (size_t)n, sizeof *k, brush__cmp_key);
    for (int a = 0; a < n;) {
        int b = a + 1;
        while (b < n && !brush__cmp_key(&(brush__key_t){k[a].group, {k[a].q[0], k[a].q[1], k[a].q[2], k[a].q[3]}, k[b].idx},
                                        &k[b]))
            b++;
        /* k[a..b) share a plane and group: merge pairs until none merges */
        vec3_t nrm = set->f[p[k[a].idx].face].plane.n;
        for (int changed = 1; changed && b - a > 1;) {
            changed = 0;
            for (int x = a; x < b; x++) {
                brush_piece_t *P = &p[k[x].idx];
                if (!P->w)
                    continue;
                for (int y = x + 1; y < b; y++) {
                    brush_piece_t *Q = &p[k[y].idx];
                    if (!Q->w)
                        continue;
                    winding_t *m = brush__try_merge(P->w, Q->w, nrm, eps);
                    if (!m)
                        continue;
                    winding_free(P->w);
                    winding_free(Q->w);
                    P->w = m;
                    Q->w = NULL;
                    changed = 1;
                }
            }
        }
        a = b;
    }
    free(k);
    int m = 0;
    for (int i = 0; i < n; i++)
        if (p[i].w) {
            group[m] = group[i];
            p[m++] = p[i];
        }
    return m;
}
