/*
 * scenedup.c - duplicate and coincident faces of a loaded scene
 * (scenedup.h), the last step of scene_finish.
 *
 * Polygons are grouped by plane through a hash on the quantised plane (a
 * face and its reverse in one group), and the polygons of one plane are
 * swept by their 2D bounds, so only polygons on one plane whose bounds
 * overlap are ever compared. A polygon with the same points as an earlier
 * one (starting anywhere, in either direction) is dropped; coplanar
 * polygons that overlap by more than a sliver are kept and reported once
 * per pair of input faces (the pieces of a split face count as that face).
 * Vertex normals (scene_t.vnormals) play no part: the same points with
 * other normals are a duplicate, dropped, the first face's normals kept.
 *
 * Cost: O(P log P) for the duplicates, whatever the input: polygons with
 * the same points have their smallest u within eps, so a window in u
 * finds them, and once one copy of a pile is kept every later copy is
 * dropped in the first one's window (a file of a million copies of one
 * face costs a million comparisons, not half a million squared). Then the
 * coincident check costs the number of overlapping-bounds pairs of the
 * polygons left, small for real levels; a pile of distinct overlapping
 * polygons would make it quadratic, so it stops after
 * SCENEDUP__MAX_COMPARES comparisons with a warning (the reports are
 * advice; nothing is dropped by them).
 */
#include "scenedup.h"

#include <assert.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "polydecomp.h"

/* Coincident faces must overlap by more than this fraction of the smaller
 * one's area: faces that merely share an edge, or overlap by the rounding
 * of their vertices, are not reported. */
#define SCENEDUP__OVERLAP_REL 1e-4

/* The coincident check's budget, over the whole scene: far above any real
 * level's, and about a second of work at most. */
#define SCENEDUP__MAX_COMPARES (1L << 22)

/* Findings named one by one, per kind; the rest summed up in one line, so
 * that a pile of copies does not bury every other warning. */
#define SCENEDUP__MAX_NAMED 16

/* A plane representative: polygons within tolerance of it form a group. */
typedef struct scenedup__rep {
    vec3_t n;
    double d;
    int next; /* next representative in the same hash bucket */
} scenedup__rep_t;

typedef struct scenedup__planes {
    scenedup__rep_t *reps;
    int nreps, cap_reps;
    int *heads;
    uint64_t mask;
    double qn, qd;   /* cell sizes for normal components and offset */
    double tn, td;   /* matching tolerances */
} scenedup__planes_t;

static uint64_t scenedup__hash_cell(const long long c[4])
{
    uint64_t h = 1469598103934665603ull;
    for (int k = 0; k < 4; k++) {
        h ^= (uint64_t)c[k];
        h *= 1099511628211ull;
        h ^= h >> 29;
    }
    return h;
}

static void scenedup__cell(const scenedup__planes_t *pl, vec3_t n, double d, double c[4])
{
    c[0] = n.x / pl->qn;
    c[1] = n.y / pl->qn;
    c[2] = n.z / pl->qn;
    c[3] = d / pl->qd;
}

/* The representative within tolerance of plane (n, d), or -1. Cells are
 * much larger than the tolerance, so a neighbouring cell is probed only in
 * the dimensions where the plane lies within tolerance of a cell border. */
static int scenedup__find_plane(const scenedup__planes_t *pl, vec3_t n, double d)
{
    double c[4], tol[4] = {pl->tn / pl->qn, pl->tn / pl->qn, pl->tn / pl->qn, pl->td / pl->qd};
    long long lo[4], hi[4], cur[4];
    scenedup__cell(pl, n, d, c);
    for (int k = 0; k < 4; k++) {
        double b = floor(c[k]);
        lo[k] = hi[k] = (long long)b;
        if (c[k] - b < tol[k])
            lo[k]--;
        if (b + 1 - c[k] < tol[k])
            hi[k]++;
    }
    for (cur[0] = lo[0]; cur[0] <= hi[0]; cur[0]++)
        for (cur[1] = lo[1]; cur[1] <= hi[1]; cur[1]++)
            for (cur[2] = lo[2]; cur[2] <= hi[2]; cur[2]++)
                for (cur[3] = lo[3]; cur[3] <= hi[3]; cur[3]++) {
                    int r = pl->heads[scenedup__hash_cell(cur) & pl->mask];
                    for (; r >= 0; r = pl->reps[r].next) {
                        const scenedup__rep_t *rp = &pl->reps[r];
                        if (fabs(rp->n.x - n.x) <= pl->tn && fabs(rp->n.y - n.y) <= pl->tn &&
                            fabs(rp->n.z - n.z) <= pl->tn && fabs(rp->d - d) <= pl->td)
                            return r;
                    }
                }
    return -1;
}

static int scenedup__add_plane(scenedup__planes_t *pl, vec3_t n, double d)
{
    double c[4];
    long long cell[4];
    scenedup__cell(pl, n, d, c);
    for (int k = 0; k < 4; k++)
        cell[k] = (long long)floor(c[k]);
    rb_grow(&pl->reps, &pl->cap_reps, pl->nreps + 1, sizeof *pl->reps);
    uint64_t b = scenedup__hash_cell(cell) & pl->mask;
    pl->reps[pl->nreps].n = n;
    pl->reps[pl->nreps].d = d;
    pl->reps[pl->nreps].next = pl->heads[b];
    pl->heads[b] = pl->nreps;
    return pl->nreps++;
}

/* Group polygons by plane, a face and its reverse in the same group.
 * group[i] is the group of polygon i; returns the number of groups. */
static int scenedup__group_planes(const scene_t *s, double eps, int *group)
{
    scenedup__planes_t pl;
    memset(&pl, 0, sizeof pl);
    uint64_t size = 16;
    while (size < 2 * (uint64_t)s->npolys)
        size *= 2;
    pl.mask = size - 1;
    pl.heads = rb_malloc((size_t)size * sizeof(int));
    for (uint64_t i = 0; i < size; i++)
        pl.heads[i] = -1;
    /* Grouping is deliberately looser than the pairwise test that follows:
     * it only has to keep coplanar faces together. A normal tilted by tn
     * moves the offset by tn times the distance from the origin. */
    double r = fmax(v3_len(s->mins), v3_len(s->maxs));
    pl.tn = 1e-4;
    pl.td = 2 * eps + pl.tn * r;
    pl.qn = 1e-2;
    pl.qd = 64 * pl.td;
    for (int i = 0; i < s->npolys; i++) {
        plane_t p = s->polys[i].plane;
        int g = scenedup__find_plane(&pl, p.n, p.d);
        if (g < 0)
            g = scenedup__find_plane(&pl, v3_neg(p.n), -p.d);
        if (g < 0)
            g = scenedup__add_plane(&pl, p.n, p.d);
        group[i] = g;
    }
    int ng = pl.nreps;
    free(pl.reps);
    free(pl.heads);
    return ng;
}

/* A polygon of a plane group in the group's 2D frame, counter-clockwise. */
typedef struct scenedup__flat {
    int poly;
    int off, n; /* its points in the group's x[]/y[] */
    double umin, umax, vmin, vmax;
} scenedup__flat_t;

static int scenedup__cmp_flat(const void *a, const void *b)
{
    const scenedup__flat_t *x = a, *y = b;
    if (x->umin != y->umin)
        return x->umin < y->umin ? -1 : 1;
    return x->poly - y->poly;
}

/* Coincident polygons: poly[0] the later, poly[1] the earlier; face[] the
 * input faces they came from. */
typedef struct scenedup__pair {
    int face[2];
    int poly[2];
} scenedup__pair_t;

typedef struct scenedup__dupctx {
    const scene_t *s;
    double eps;
    unsigned char *dropped;
    int *dup_of;
    scenedup__pair_t *pairs; /* coincident polygon pairs found */
    int npairs, cap_pairs;
    double *x, *y;   /* the current group's 2D points */
    double *clip;    /* scratch for scenedup__overlap */
    long compares;   /* coincident checks so far (SCENEDUP__MAX_COMPARES) */
    int stopped_line; /* a line of the group where the budget ran out, 0 if it did not */
} scenedup__dupctx_t;

/* Same points within eps, starting anywhere, in either direction. */
static int scenedup__same_poly(const scene_t *s, int i, int j, double eps)
{
    const scene_poly_t *a = &s->polys[i], *b = &s->polys[j];
    if (a->n != b->n)
        return 0;
    const vec3_t *p = &s->verts[a->first], *q = &s->verts[b->first];
    int n = a->n;
    for (int k = 0; k < n; k++) {
        if (v3_dist(p[0], q[k]) > eps)
            continue;
        int fwd = 1, rev = 1;
        for (int m = 1; m < n && (fwd || rev); m++) {
            fwd = fwd && v3_dist(p[m], q[(k + m) % n]) <= eps;
            rev = rev && v3_dist(p[m], q[(k - m + n) % n]) <= eps;
        }
        if (fwd || rev)
            return 1;
    }
    return 0;
}

/* Largest distance of polygon j's points from polygon i's plane. */
static double scenedup__plane_dev(const scene_t *s, int i, int j)
{
    double dev = 0;
    for (int k = 0; k < s->polys[j].n; k++)
        dev = fmax(dev, fabs(plane_dist(s->polys[i].plane, s->verts[s->polys[j].first + k])));
    return dev;
}

/* Area of the intersection of two convex counter-clockwise 2D polygons:
 * b clipped by each edge of a (Sutherland-Hodgman). buf has room for
 * 2 * (a->n + b->n) points. */
static double scenedup__overlap(const scenedup__dupctx_t *c, const scenedup__flat_t *a,
                             const scenedup__flat_t *b)
{
    int cap = a->n + b->n;
    double *px = c->clip, *py = px + cap, *qx = py + cap, *qy = qx + cap;
    int m = b->n;
    for (int k = 0; k < m; k++) {
        px[k] = c->x[b->off + k];
        py[k] = c->y[b->off + k];
    }
    for (int e = 0; e < a->n && m >= 3; e++) {
        double ax = c->x[a->off + e], ay = c->y[a->off + e];
        double ex = c->x[a->off + (e + 1) % a->n] - ax, ey = c->y[a->off + (e + 1) % a->n] - ay;
        int k2 = 0;
        for (int k = 0; k < m; k++) {
            int l = (k + 1) % m;
            double dk = ex * (py[k] - ay) - ey * (px[k] - ax);
            double dl = ex * (py[l] - ay) - ey * (px[l] - ax);
            if (dk >= 0 && k2 < cap) {
                qx[k2] = px[k];
                qy[k2++] = py[k];
            }
            if ((dk >= 0) != (dl >= 0) && k2 < cap) {
                double t = dk / (dk - dl);
                qx[k2] = px[k] + (px[l] - px[k]) * t;
                qy[k2++] = py[k] + (py[l] - py[k]) * t;
            }
        }
        memcpy(px, qx, (size_t)k2 * sizeof *px);
        memcpy(py, qy, (size_t)k2 * sizeof *py);
        m = k2;
    }
    double area = 0;
    for (int k = 0; m >= 3 && k < m; k++) {
        int l = (k + 1) % m;
        area += px[k] * py[l] - px[l] * py[k];
    }
    return 0.5 * area;
}

/* Do two polygons of one plane group have overlapping bounds (by more
 * than eps)? Only those are compared. */
static int scenedup__bounds_meet(const scenedup__flat_t *a, const scenedup__flat_t *b, double e)
{
    return b->umin < a->umax - e && b->umax > a->umin + e && b->vmin < a->vmax - e && a->vmin < b->vmax - e;
}

/* Two polygons of one plane group whose bounds overlap: the later one
 * dropped if it has the earlier one's points. Returns 1 if one was. */
static int scenedup__dedup(scenedup__dupctx_t *c, const scenedup__flat_t *fa, const scenedup__flat_t *fb)
{
    const scene_t *s = c->s;
    int i = RB_MIN(fa->poly, fb->poly), j = RB_MAX(fa->poly, fb->poly);
    if (c->dropped[i] || c->dropped[j] || s->poly_face[i] == s->poly_face[j] || !scenedup__same_poly(s, i, j, c->eps))
        return 0;
    c->dropped[j] = 1;
    c->dup_of[j] = i;
    return 1;
}

/* Two polygons of one plane group, neither a duplicate, whose bounds
 * overlap: a coincident pair if they are coplanar and overlap. */
static void scenedup__compare(scenedup__dupctx_t *c, const scenedup__flat_t *fa, const scenedup__flat_t *fb)
{
    const scene_t *s = c->s;
    int i = RB_MIN(fa->poly, fb->poly), j = RB_MAX(fa->poly, fb->poly);
    if (s->poly_face[i] == s->poly_face[j])
        return;
    /* Coplanar within eps, allowing for each polygon's own deviation
     * from its plane (up to the planarity tolerance). */
    double tol = c->eps + scenedup__plane_dev(s, i, i) + scenedup__plane_dev(s, j, j);
    if (scenedup__plane_dev(s, i, j) > tol || scenedup__plane_dev(s, j, i) > tol)
        return;
    double small = fmin(s->polys[i].area, s->polys[j].area);
    if (scenedup__overlap(c, fa, fb) <= SCENEDUP__OVERLAP_REL * small)
        return;
    rb_grow(&c->pairs, &c->cap_pairs, c->npairs + 1, sizeof *c->pairs);
    scenedup__pair_t pr = {{s->poly_face[j], s->poly_face[i]}, {j, i}};
    c->pairs[c->npairs++] = pr;
}

/* Project the polygons of one group (members[0..m)) onto its plane and
 * compare those whose 2D bounds overlap by more than eps, sweeping in u. */
static void scenedup__sweep_group(scenedup__dupctx_t *c, const int *members, int m)
{
    const scene_t *s = c->s;
    plane_t rp = s->polys[members[0]].plane;
    vec3_t u, v, o = v3_scale(rp.n, rp.d);
    polydecomp_basis(rp.n, &u, &v);
    int total = 0, maxn = 0;
    for (int k = 0; k < m; k++) {
        total += s->polys[members[k]].n;
        maxn = RB_MAX(maxn, s->polys[members[k]].n);
    }
    scenedup__flat_t *fl = rb_malloc((size_t)m * sizeof *fl);
    c->x = rb_malloc((size_t)total * sizeof(double));
    c->y = rb_malloc((size_t)total * sizeof(double));
    c->clip = rb_malloc((size_t)8 * (size_t)maxn * sizeof(double));
    int off = 0;
    for (int k = 0; k < m; k++) {
        const scene_poly_t *p = &s->polys[members[k]];
        /* Reversed faces are projected backwards to come out CCW too. */
        int rev = v3_dot(p->plane.n, rp.n) < 0;
        scenedup__flat_t *f = &fl[k];
        f->poly = members[k];
        f->off = off;
        f->n = p->n;
        f->umin = f->vmin = INFINITY;
        f->umax = f->vmax = -INFINITY;
        for (int q = 0; q < p->n; q++) {
            vec3_t d = v3_sub(s->verts[p->first + (rev ? p->n - 1 - q : q)], o);
            double x = v3_dot(d, u), y = v3_dot(d, v);
            c->x[off + q] = x;
            c->y[off + q] = y;
            f->umin = fmin(f->umin, x);
            f->umax = fmax(f->umax, x);
            f->vmin = fmin(f->vmin, y);
            f->vmax = fmax(f->vmax, y);
        }
        off += p->n;
    }
    qsort(fl, (size_t)m, sizeof *fl, scenedup__cmp_flat);
    double e = c->eps;
    /* Duplicates: the same points put umin within e of each other. Pairs
     * are met in the order a full sweep would meet them, so the same
     * copies are dropped. */
    for (int a = 0; a < m; a++) {
        if (c->dropped[fl[a].poly])
            continue;
        for (int b = a + 1; b < m && fl[b].umin <= fl[a].umin + e && !c->dropped[fl[a].poly]; b++)
            if (scenedup__bounds_meet(&fl[a], &fl[b], e))
                scenedup__dedup(c, &fl[a], &fl[b]);
    }
    /* Coincident pairs among the polygons left, within the budget. */
    int left = 0;
    for (int a = 0; a < m; a++)
        if (!c->dropped[fl[a].poly])
            fl[left++] = fl[a];
    for (int a = 0; a < left && !c->stopped_line; a++)
        for (int b = a + 1; b < left && fl[b].umin < fl[a].umax - e; b++) {
            if (!scenedup__bounds_meet(&fl[a], &fl[b], e))
                continue;
            if (++c->compares > SCENEDUP__MAX_COMPARES) {
                c->stopped_line = s->polys[fl[a].poly].src_line;
                break;
            }
            scenedup__compare(c, &fl[a], &fl[b]);
        }
    free(fl);
    free(c->x);
    free(c->y);
    free(c->clip);
}

static int scenedup__cmp_pair(const void *a, const void *b)
{
    const scenedup__pair_t *x = a, *y = b;
    if (x->face[0] != y->face[0])
        return x->face[0] < y->face[0] ? -1 : 1;
    if (x->face[1] != y->face[1])
        return x->face[1] < y->face[1] ? -1 : 1;
    return 0;
}

/* Report the findings (once per input face, or per pair of input faces:
 * the pieces of a split face count as that face). */
static void scenedup__report(scene_t *s, scenedup__dupctx_t *c)
{
    int last = -1;
    for (int i = 0; i < s->npolys; i++) {
        if (!c->dropped[i] || s->poly_face[i] == last)
            continue;
        last = s->poly_face[i];
        if (++s->stats.duplicates <= SCENEDUP__MAX_NAMED) {
            char ref[32];
            scene_warn_at(s, s->polys[i].src_line, "face duplicates %s",
                          scene_src_ref(s, s->polys[c->dup_of[i]].src_line, ref));
        }
    }
    if (s->stats.duplicates > SCENEDUP__MAX_NAMED)
        scene_warn(s, "%s: %d more faces duplicate earlier ones (dropped)", s->name ? s->name : "scene",
                   s->stats.duplicates - SCENEDUP__MAX_NAMED);
    int np = 0;
    for (int k = 0; k < c->npairs; k++) {
        scenedup__pair_t pr = c->pairs[k];
        if (c->dropped[pr.poly[0]] || c->dropped[pr.poly[1]])
            continue; /* a dropped duplicate is not also reported here */
        c->pairs[np++] = pr;
    }
    if (np > 1) /* c->pairs is NULL when nothing was found */
        qsort(c->pairs, (size_t)np, sizeof *c->pairs, scenedup__cmp_pair);
    for (int k = 0; k < np; k++) {
        scenedup__pair_t *pr = &c->pairs[k];
        if (k > 0 && !scenedup__cmp_pair(pr, &c->pairs[k - 1]))
            continue;
        if (++s->stats.coincident <= SCENEDUP__MAX_NAMED) {
            char ref[32];
            scene_warn_at(s, s->polys[pr->poly[0]].src_line, "face overlaps coplanar %s%s",
                          s->src_faces ? "" : "face at ", scene_src_ref(s, s->polys[pr->poly[1]].src_line, ref));
        }
    }
    if (s->stats.coincident > SCENEDUP__MAX_NAMED)
        scene_warn(s, "%s: %d more pairs of coplanar faces overlap", s->name ? s->name : "scene",
                   s->stats.coincident - SCENEDUP__MAX_NAMED);
}

/* Remove the dropped polygons, moving points (and their vertex normals)
 * and polygons down in order. */
static void scenedup__compact(scene_t *s, const unsigned char *dropped)
{
    int np = 0, nv = 0;
    for (int i = 0; i < s->npolys; i++) {
        if (dropped[i])
            continue;
        scene_poly_t p = s->polys[i];
        assert(nv <= p.first);
        memmove(&s->verts[nv], &s->verts[p.first], (size_t)p.n * sizeof *s->verts);
        if (s->vnormals) /* they follow their points; no test here reads them */
            memmove(&s->vnormals[nv], &s->vnormals[p.first], (size_t)p.n * sizeof *s->vnormals);
        if (s->texcoords)
            memmove(&s->texcoords[nv], &s->texcoords[p.first], (size_t)p.n * sizeof *s->texcoords);
        p.first = nv;
        nv += p.n;
        s->poly_face[np] = s->poly_face[i];
        s->polys[np++] = p;
    }
    s->npolys = np;
    s->nverts = nv;
}

void scenedup_find(scene_t *s)
{
    scenedup__dupctx_t c;
    memset(&c, 0, sizeof c);
    c.s = s;
    c.eps = scene_epsilon(s);
    c.dropped = rb_calloc((size_t)s->npolys, 1);
    c.dup_of = rb_malloc((size_t)s->npolys * sizeof(int));
    int *group = rb_malloc((size_t)s->npolys * sizeof(int));
    int ng = scenedup__group_planes(s, c.eps, group);
    /* Counting sort of the polygons by group, keeping index order. */
    int *start = rb_calloc((size_t)ng + 1, sizeof(int));
    int *members = rb_malloc((size_t)s->npolys * sizeof(int));
    for (int i = 0; i < s->npolys; i++)
        start[group[i] + 1]++;
    for (int g = 0; g < ng; g++)
        start[g + 1] += start[g];
    int *fill = rb_malloc((size_t)ng * sizeof(int));
    memcpy(fill, start, (size_t)ng * sizeof(int));
    for (int i = 0; i < s->npolys; i++)
        members[fill[group[i]]++] = i;
    for (int g = 0; g < ng; g++)
        if (start[g + 1] - start[g] >= 2)
            scenedup__sweep_group(&c, &members[start[g]], start[g + 1] - start[g]);
    scenedup__report(s, &c);
    if (c.stopped_line)
        scene_warn_at(s, c.stopped_line,
                      "coincident faces not checked further: more than %ld pairs of overlapping faces on one plane",
                      SCENEDUP__MAX_COMPARES);
    scenedup__compact(s, c.dropped);
    free(fill);
    free(members);
    free(start);
    free(group);
    free(c.dropped);
    free(c.dup_of);
    free(c.pairs);
}
