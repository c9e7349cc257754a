/*
 * polydecomp.c - polygon decomposition (polydecomp.h): one input face,
 * cleaned, validated and cut into convex planar pieces.
 *
 * Degenerate faces are dropped (with the reason), planar convex ones are
 * emitted as they are, the rest are triangulated by ear clipping in the
 * face's own plane and, when planar, merged back into convex pieces
 * (Hertel-Mehlhorn). Self-crossing faces (a bow-tie, a pentagram) have no
 * well-defined inside and are dropped.
 *
 * Cost: splitting a face of n points is O(n^2) (the caller bounds n:
 * SCENE_MAX_POLY_VERTS); the scratch is O(n), allocated per call.
 * Results depend only on the face's points as a cycle: a cyclically
 * shifted copy of a face splits into the same pieces.
 */
#include "polydecomp.h"

#include <assert.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "rb.h"

/* Face validation tolerances, all relative to the face's own size (its
 * bounding-box diagonal), so that a millimetre prop and a kilometre of
 * terrain are judged alike.
 *
 * Points closer than SAME_REL of the size are one point: far above the
 * rounding of printed coordinates' last digit relative to a face, far
 * below any modelled feature. */
#define POLYDECOMP__SAME_REL 1e-9
/* A face whose Newell area is below AREA_REL * size^2 has no area: that is
 * a sliver a billionth of a face wide (at most 1e-9 relative), while
 * collinear points give an area of order 1e-16 * size^2 from rounding. */
#define POLYDECOMP__AREA_REL 1e-12
/* Planarity: points may deviate from the Newell plane by PLANAR_REL of the
 * face's size. Exporters print 6-7 significant digits, which moves a point
 * by up to ~5e-7 of its coordinates' magnitude, so a truly planar face must
 * pass with margin; 1e-5 of a 2 m wall is 20 micrometres, far below anything
 * a lightmap texel can show, while the Cornell box's red wall (3 mm over
 * 2 m, 1.5e-3) is caught. A face that fails is only triangulated, which is
 * harmless, so erring towards "non-planar" costs a few extra triangles. */
#define POLYDECOMP__PLANAR_REL 1e-5
/* A planar face's corners must turn the normal's way in 3D at least down
 * to this sine (scene invariants allow 1e-6; tighter here leaves margin). */
#define POLYDECOMP__TURN3D_EPS 1e-7
/* A turn whose sine is below this counts as straight (collinear points). */
#define POLYDECOMP__SIN_EPS 1e-9

/* ---- one face: measures and its 2D projection --------------------------- */

/* A face being validated: its cleaned points, projected onto its plane. */
typedef struct polydecomp__face {
    const vec3_t *p; /* cleaned points */
    const int *src;  /* per cleaned point: its index in the input face */
    int n;
    int start;       /* index of the lexicographically smallest point */
    double *x, *y;   /* projection, counter-clockwise (positive area) */
    double same;     /* 2D distance below which points coincide */
    double area_eps; /* twice-areas below this are zero */
} polydecomp__face_t;

/* Bounding-box diagonal: within a factor sqrt(3) of the true diameter and
 * linear to compute. */
static double polydecomp__size(const vec3_t *p, int n)
{
    vec3_t lo = p[0], hi = p[0];
    for (int i = 1; i < n; i++) {
        lo = v3_min(lo, p[i]);
        hi = v3_max(hi, p[i]);
    }
    return v3_len(v3_sub(hi, lo));
}

/* Copy p to q without consecutive repeated points (the last/first pair
 * included), qi[k] the input index of q[k] (the first point of a run of
 * repeated ones); returns the count left. */
static int polydecomp__dedupe(vec3_t *q, int *qi, const vec3_t *p, int n, double tol)
{
    int m = 0;
    for (int i = 0; i < n; i++)
        if (m == 0 || v3_dist(p[i], q[m - 1]) > tol) {
            qi[m] = i;
            q[m++] = p[i];
        }
    while (m > 1 && v3_dist(q[m - 1], q[0]) <= tol)
        m--;
    return m;
}

static int polydecomp__lexmin(const vec3_t *p, int n)
{
    int b = 0;
    for (int i = 1; i < n; i++) {
        vec3_t a = p[i], c = p[b];
        if (a.x < c.x || (a.x == c.x && (a.y < c.y || (a.y == c.y && a.z < c.z))))
            b = i;
    }
    return b;
}

/* Newell's normal (twice the area vector), summed from `start` relative to
 * that point: the same bits whatever vertex the input began with, so that a
 * face and its cyclically shifted copy split identically. */
static vec3_t polydecomp__newell(const vec3_t *p, int n, int start)
{
    vec3_t s = {0, 0, 0}, o = p[start];
    for (int k = 0; k < n; k++) {
        vec3_t a = v3_sub(p[(start + k) % n], o), b = v3_sub(p[(start + k + 1) % n], o);
        s.x += (a.y - b.y) * (a.z + b.z);
        s.y += (a.z - b.z) * (a.x + b.x);
        s.z += (a.x - b.x) * (a.y + b.y);
    }
    return s;
}

/* An orthonormal basis (u, v) of the plane with unit normal n such that
 * u x v = n: counter-clockwise seen from the front stays counter-clockwise
 * in (u, v). */
void polydecomp_basis(vec3_t n, vec3_t *u, vec3_t *v)
{
    vec3_t a = fabs(n.x) < 0.6 ? v3(1, 0, 0) : fabs(n.y) < 0.6 ? v3(0, 1, 0) : v3(0, 0, 1);
    *u = v3_norm(v3_cross(a, n));
    *v = v3_cross(n, *u);
}

/* Twice the signed area of triangle (a, b, c) in the projection. */
static double polydecomp__orient(const polydecomp__face_t *f, int a, int b, int c)
{
    const double *x = f->x, *y = f->y;
    return (x[b] - x[a]) * (y[c] - y[a]) - (y[b] - y[a]) * (x[c] - x[a]);
}

enum { POLYDECOMP__LEFT = 1, POLYDECOMP__STRAIGHT = 0, POLYDECOMP__RIGHT = -1, POLYDECOMP__SPIKE = -2 };

/* The turn at b going a -> b -> c: left (convex), straight on (collinear),
 * right (reflex), or a spike (straight back, or a zero-length edge). */
static int polydecomp__turn(const polydecomp__face_t *f, int a, int b, int c, double *angle)
{
    double ex = f->x[b] - f->x[a], ey = f->y[b] - f->y[a];
    double fx = f->x[c] - f->x[b], fy = f->y[c] - f->y[b];
    double cr = ex * fy - ey * fx, dt = ex * fx + ey * fy;
    double lim = POLYDECOMP__SIN_EPS * sqrt((ex * ex + ey * ey) * (fx * fx + fy * fy));
    if (angle)
        *angle = atan2(cr, dt);
    if (cr > lim)
        return POLYDECOMP__LEFT;
    if (cr < -lim)
        return POLYDECOMP__RIGHT;
    return dt > 0 ? POLYDECOMP__STRAIGHT : POLYDECOMP__SPIKE;
}

/* Convex: no right turn and no spike anywhere, and the boundary turns once
 * around (a pentagram turns left everywhere but twice around). */
static int polydecomp__convex(const polydecomp__face_t *f)
{
    double total = 0, a;
    for (int i = 0; i < f->n; i++) {
        if (polydecomp__turn(f, (i + f->n - 1) % f->n, i, (i + 1) % f->n, &a) < 0)
            return 0;
        total += a;
    }
    return fabs(total - 2 * M_PI) < 1.0;
}

/* Does every corner of q[0..m) turn the normal's way in 3D (the scene's
 * invariant for a convex face, with margin)? */
static int polydecomp__turns_in_3d(const vec3_t *q, int m, vec3_t nrm)
{
    for (int i = 0; i < m; i++) {
        vec3_t e = v3_sub(q[(i + 1) % m], q[i]), g = v3_sub(q[(i + 2) % m], q[(i + 1) % m]);
        if (v3_dot(v3_cross(e, g), nrm) < -POLYDECOMP__TURN3D_EPS * v3_len(e) * v3_len(g))
            return 0;
    }
    return 1;
}

/* ---- self-intersection -------------------------------------------------- */

typedef struct polydecomp__span {
    double lo, hi;
    int e;
} polydecomp__span_t;

static int polydecomp__cmp_span(const void *a, const void *b)
{
    const polydecomp__span_t *x = a, *y = b;
    if (x->lo != y->lo)
        return x->lo < y->lo ? -1 : 1;
    return x->e - y->e;
}

/* Do edges (a, b) and (c, d) cross at a point interior to both? Touching
 * at a vertex or running along each other does not count. */
static int polydecomp__cross(const polydecomp__face_t *f, int a, int b, int c, int d)
{
    double t = f->area_eps;
    double o1 = polydecomp__orient(f, a, b, c), o2 = polydecomp__orient(f, a, b, d);
    double o3 = polydecomp__orient(f, c, d, a), o4 = polydecomp__orient(f, c, d, b);
    return ((o1 > t && o2 < -t) || (o1 < -t && o2 > t)) &&
           ((o3 > t && o4 < -t) || (o3 < -t && o4 > t));
}

/* Does the boundary cross itself (a bow-tie, a pentagram)? Such a face has
 * no well-defined inside, so it is dropped rather than guessed at. A face
 * that only touches itself at a repeated vertex is not crossing. Edges are
 * swept by their x extent, so only edges overlapping in x are compared. */
static int polydecomp__self_crossing(const polydecomp__face_t *f)
{
    int n = f->n, hit = 0;
    polydecomp__span_t *sp = rb_malloc((size_t)n * sizeof *sp);
    for (int i = 0; i < n; i++) {
        int j = (i + 1) % n;
        sp[i].lo = fmin(f->x[i], f->x[j]);
        sp[i].hi = fmax(f->x[i], f->x[j]);
        sp[i].e = i;
    }
    qsort(sp, (size_t)n, sizeof *sp, polydecomp__cmp_span);
    for (int k = 0; k < n && !hit; k++)
        for (int l = k + 1; l < n && sp[l].lo <= sp[k].hi && !hit; l++) {
            int a = sp[k].e, c = sp[l].e;
            if ((a + 1) % n == c || (c + 1) % n == a)
                continue;
            hit = polydecomp__cross(f, a, (a + 1) % n, c, (c + 1) % n);
        }
    free(sp);
    return hit;
}

/* ---- ear clipping ------------------------------------------------------- */

typedef struct polydecomp__ears {
    int *prev, *next;
    unsigned char *ear;
    double *score; /* triangle quality of a convex vertex, -1 if not convex */
} polydecomp__ears_t;

static int polydecomp__same_point(const polydecomp__face_t *f, int a, int b)
{
    return fabs(f->x[a] - f->x[b]) <= f->same && fabs(f->y[a] - f->y[b]) <= f->same;
}

/* Does any remaining vertex lie in (or on) triangle a, b, c? Vertices at
 * the triangle's corners do not count, so that a polygon touching itself at
 * a repeated vertex can still be clipped there. */
static int polydecomp__blocked(const polydecomp__face_t *f, const polydecomp__ears_t *e, int a, int b, int c)
{
    double t = -f->area_eps;
    for (int j = e->next[c]; j != a; j = e->next[j]) {
        if (polydecomp__same_point(f, j, a) || polydecomp__same_point(f, j, b) || polydecomp__same_point(f, j, c))
            continue;
        if (polydecomp__orient(f, a, b, j) >= t && polydecomp__orient(f, b, c, j) >= t &&
            polydecomp__orient(f, c, a, j) >= t)
            return 1;
    }
    return 0;
}

/* Recompute vertex i's convexity, quality and ear status. */
static void polydecomp__ear_update(const polydecomp__face_t *f, polydecomp__ears_t *e, int i)
{
    int a = e->prev[i], c = e->next[i];
    e->ear[i] = 0;
    e->score[i] = -1;
    if (polydecomp__turn(f, a, i, c, NULL) != POLYDECOMP__LEFT)
        return;
    /* 4 sqrt(3) area / sum of squared sides: 1 for an equilateral triangle,
     * towards 0 for slivers. */
    double l2 = 0;
    int v[3] = {a, i, c};
    for (int k = 0; k < 3; k++) {
        double dx = f->x[v[(k + 1) % 3]] - f->x[v[k]], dy = f->y[v[(k + 1) % 3]] - f->y[v[k]];
        l2 += dx * dx + dy * dy;
    }
    e->score[i] = l2 > 0 ? 2 * sqrt(3.0) * polydecomp__orient(f, a, i, c) / l2 : 0;
    e->ear[i] = !polydecomp__blocked(f, e, a, i, c);
}

/* Pick the vertex to cut next: the best-shaped ear; failing that (the
 * input is not a simple polygon) a straight or spike vertex, which is cut
 * without a triangle; failing that the best convex vertex, forced. Returns
 * -1 when nothing convex is left. *emit says whether to output a triangle. */
static int polydecomp__pick(const polydecomp__face_t *f, const polydecomp__ears_t *e, int head, int *emit)
{
    int best = -1, i = head;
    do {
        if (e->ear[i] && (best < 0 || e->score[i] > e->score[best]))
            best = i;
        i = e->next[i];
    } while (i != head);
    *emit = 1;
    if (best >= 0)
        return best;
    i = head;
    do {
        int t = polydecomp__turn(f, e->prev[i], i, e->next[i], NULL);
        if (t == POLYDECOMP__STRAIGHT || t == POLYDECOMP__SPIKE) {
            *emit = 0;
            return i;
        }
        i = e->next[i];
    } while (i != head);
    do {
        if (e->score[i] >= 0 && (best < 0 || e->score[i] > e->score[best]))
            best = i;
        i = e->next[i];
    } while (i != head);
    return best;
}

/* Triangulate face f into tri (3 indices per triangle, counter-clockwise,
 * room for n - 2). Returns the number of triangles; zero-area ones are
 * left out. For a simple polygon the triangles tile it exactly. */
static int polydecomp__earclip(const polydecomp__face_t *f, int *tri)
{
    int n = f->n, nt = 0;
    polydecomp__ears_t e;
    e.prev = rb_malloc((size_t)n * sizeof(int));
    e.next = rb_malloc((size_t)n * sizeof(int));
    e.ear = rb_malloc((size_t)n);
    e.score = rb_malloc((size_t)n * sizeof(double));
    for (int i = 0; i < n; i++) {
        e.prev[i] = (i + n - 1) % n;
        e.next[i] = (i + 1) % n;
    }
    for (int i = 0; i < n; i++)
        polydecomp__ear_update(f, &e, i);
    /* Scanning from the lexicographically smallest point makes the result
     * independent of where the input's vertex list began. */
    int head = f->start, m = n;
    /* Twice the area still to cover. Cutting vertex i changes it by its
     * triangle, ear or not; once it is zero what is left of a polygon that
     * touches itself is two-sided slivers, and triangulating those would
     * cover area outside the face. */
    double rem = 0;
    for (int i = 0; i < n; i++)
        rem += polydecomp__orient(f, f->start, i, (i + 1) % n);
    while (m > 3 && rem > f->area_eps) {
        int emit, i = polydecomp__pick(f, &e, head, &emit);
        if (i < 0)
            break;
        int a = e.prev[i], c = e.next[i];
        double ar = polydecomp__orient(f, a, i, c);
        rem -= ar;
        if (emit && ar > f->area_eps) {
            assert(nt < n - 2);
            tri[3 * nt] = a;
            tri[3 * nt + 1] = i;
            tri[3 * nt + 2] = c;
            nt++;
        }
        e.next[a] = c;
        e.prev[c] = a;
        if (head == i)
            head = c;
        m--;
        polydecomp__ear_update(f, &e, a);
        polydecomp__ear_update(f, &e, c);
    }
    if (m == 3 && rem > f->area_eps) {
        int a = head, b = e.next[a], c = e.next[b];
        if (polydecomp__orient(f, a, b, c) > f->area_eps) {
            tri[3 * nt] = a;
            tri[3 * nt + 1] = b;
            tri[3 * nt + 2] = c;
            nt++;
        }
    }
    free(e.prev);
    free(e.next);
    free(e.ear);
    free(e.score);
    return nt;
}

/* ---- merging triangles into convex pieces ------------------------------- */

typedef struct polydecomp__edge_key {
    long long key;
    int h;
} polydecomp__edge_key_t;

static int polydecomp__cmp_edge(const void *a, const void *b)
{
    const polydecomp__edge_key_t *x = a, *y = b;
    if (x->key != y->key)
        return x->key < y->key ? -1 : 1;
    return x->h - y->h;
}

static int polydecomp__uf_find(int *parent, int i)
{
    while (parent[i] != i) {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    return i;
}

/* Is the half-edge cycle through e planar within the tolerance relative to
 * its own size, every corner turning its normal's way? pts is scratch for
 * f->n points. */
static int polydecomp__cycle_planar(const polydecomp__face_t *f, const int *org, const int *nxt, int e,
                               vec3_t *pts)
{
    int m = 0, h = e;
    do {
        if (m == f->n)
            return 0; /* not a simple cycle: never merge into it */
        pts[m++] = f->p[org[h]];
        h = nxt[h];
    } while (h != e);
    vec3_t nrm = v3_norm(polydecomp__newell(pts, m, 0));
    double lo = INFINITY, hi = -INFINITY;
    for (int i = 0; i < m; i++) {
        double d = v3_dot(nrm, v3_sub(pts[i], pts[0]));
        lo = fmin(lo, d);
        hi = fmax(hi, d);
    }
    /* The spread about the best offset is half of hi - lo; and a merged
     * piece must turn the normal's way in 3D like a whole face must. */
    return 0.5 * (hi - lo) <= POLYDECOMP__PLANAR_REL * polydecomp__size(pts, m) && polydecomp__turns_in_3d(pts, m, nrm);
}

/* Emit the triangles of a planar face merged greedily into convex pieces
 * (Hertel-Mehlhorn: drop every diagonal whose removal leaves both of its
 * ends convex). The triangles are kept as a half-edge structure whose
 * cycles are the pieces; removing a diagonal splices two cycles. Every
 * diagonal left is needed by a reflex vertex, so at most 2r + 1 pieces
 * remain for r reflex vertices. Returns the number of pieces emitted. */
static int polydecomp__merge(const polydecomp__face_t *f, const int *tri, int nt, polydecomp_emit_fn emit,
                             void *ud)
{
    int ne = 3 * nt;
    int *org = rb_malloc((size_t)ne * sizeof(int));
    int *nxt = rb_malloc((size_t)ne * sizeof(int));
    int *prv = rb_malloc((size_t)ne * sizeof(int));
    int *twin = rb_malloc((size_t)ne * sizeof(int));
    int *parent = rb_malloc((size_t)nt * sizeof(int));
    unsigned char *dead = rb_calloc((size_t)ne, 1);
    polydecomp__edge_key_t *keys = rb_malloc((size_t)ne * sizeof *keys);

    for (int t = 0; t < nt; t++) {
        parent[t] = t;
        for (int k = 0; k < 3; k++) {
            int h = 3 * t + k;
            org[h] = tri[h];
            nxt[h] = 3 * t + (k + 1) % 3;
            prv[h] = 3 * t + (k + 2) % 3;
            twin[h] = -1;
        }
    }
    for (int h = 0; h < ne; h++) {
        int a = org[h], b = org[nxt[h]];
        keys[h].key = (long long)RB_MIN(a, b) * f->n + RB_MAX(a, b);
        keys[h].h = h;
    }
    vec3_t *pts = rb_malloc((size_t)f->n * sizeof *pts);
    int *src = rb_malloc((size_t)f->n * sizeof *src);
    qsort(keys, (size_t)ne, sizeof *keys, polydecomp__cmp_edge);
    for (int k = 0; k + 1 < ne; k++) {
        int h = keys[k].h, g = keys[k + 1].h;
        if (keys[k].key == keys[k + 1].key && twin[h] < 0 && twin[g] < 0 &&
            org[h] == org[nxt[g]]) {
            twin[h] = g;
            twin[g] = h;
        }
    }
    for (int h = 0; h < ne; h++) {
        int g = twin[h];
        if (g < h || dead[h])
            continue;
        int th = polydecomp__uf_find(parent, h / 3), tg = polydecomp__uf_find(parent, g / 3);
        if (th == tg)
            continue; /* only possible for non-simple input */
        int a = org[h], b = org[g];
        /* After the splice a is entered along prv[h] and left along nxt[g];
         * b is entered along prv[g] and left along nxt[h]. */
        int ta = polydecomp__turn(f, org[prv[h]], a, org[nxt[nxt[g]]], NULL);
        int tb = polydecomp__turn(f, org[prv[g]], b, org[nxt[nxt[h]]], NULL);
        if (ta < 0 || tb < 0)
            continue;
        int hp = prv[h], gp = prv[g], hn = nxt[h], gn = nxt[g];
        nxt[hp] = gn;
        prv[gn] = hp;
        nxt[gp] = hn;
        prv[hn] = gp;
        if (!polydecomp__cycle_planar(f, org, nxt, gn, pts)) {
            /* The face was planar relative to its own size; a small piece
             * of it need not be relative to the piece's. Undo. */
            nxt[hp] = h;
            prv[gn] = g;
            nxt[gp] = g;
            prv[hn] = h;
            continue;
        }
        dead[h] = dead[g] = 1;
        parent[th] = tg;
    }
    int pieces = 0;
    for (int h = 0; h < ne; h++) {
        if (dead[h])
            continue;
        int m = 0, e = h;
        do {
            assert(m < f->n);
            src[m] = f->src[org[e]];
            pts[m++] = f->p[org[e]];
            dead[e] = 1;
            e = nxt[e];
        } while (e != h);
        emit(ud, pts, src, m);
        pieces++;
    }
    free(pts);
    free(src);
    free(org);
    free(nxt);
    free(prv);
    free(twin);
    free(parent);
    free(dead);
    free(keys);
    return pieces;
}

/* Split a non-planar or non-convex face; returns the pieces emitted. */
static int polydecomp__split(const polydecomp__face_t *f, int planar, polydecomp_emit_fn emit, void *ud)
{
    int *tri = rb_malloc((size_t)3 * (size_t)(f->n - 2) * sizeof(int));
    int nt = polydecomp__earclip(f, tri), pieces = 0;
    if (planar && nt > 1) {
        pieces = polydecomp__merge(f, tri, nt, emit, ud);
    } else {
        /* Non-planar: keep the triangles, each of which is planar. */
        for (int t = 0; t < nt; t++) {
            vec3_t p[3] = {f->p[tri[3 * t]], f->p[tri[3 * t + 1]], f->p[tri[3 * t + 2]]};
            int src[3] = {f->src[tri[3 * t]], f->src[tri[3 * t + 1]], f->src[tri[3 * t + 2]]};
            emit(ud, p, src, 3);
        }
        pieces = nt;
    }
    free(tri);
    return pieces;
}

/* Drop the face: no piece, and why (a static string). */
static void polydecomp__drop(polydecomp_result_t *r, const char *why)
{
    r->pieces = 0;
    r->why = why;
}

/* Validate, clean and emit (or split) face p of n points, with scratch q
 * (n points), qi (n ints) and xy (2n doubles); see polydecomp.h. */
static void polydecomp__valid(const vec3_t *p, int n, polydecomp_emit_fn emit, void *ud, vec3_t *q, int *qi,
                              double *xy, polydecomp_result_t *r)
{
    double size = polydecomp__size(p, n);
    int m = polydecomp__dedupe(q, qi, p, n, size * POLYDECOMP__SAME_REL);
    if (m < 3)
        return polydecomp__drop(r, "fewer than 3 distinct vertices");
    int start = polydecomp__lexmin(q, m);
    vec3_t nn = polydecomp__newell(q, m, start);
    if (!(0.5 * v3_len(nn) > POLYDECOMP__AREA_REL * size * size))
        return polydecomp__drop(r, "zero area");
    vec3_t nrm = v3_norm(nn), u, v, o = q[start];
    /* Deviation from the Newell plane through the points' mean offset. */
    double mean = 0, dev = 0;
    for (int i = 0; i < m; i++)
        mean += v3_dot(nrm, v3_sub(q[i], o));
    mean /= m;
    for (int i = 0; i < m; i++)
        dev = fmax(dev, fabs(v3_dot(nrm, v3_sub(q[i], o)) - mean));
    int planar = dev <= POLYDECOMP__PLANAR_REL * size;
    r->planar = planar;

    polydecomp_basis(nrm, &u, &v);
    polydecomp__face_t f = {q, qi, m, start, xy, xy + m, size * POLYDECOMP__SAME_REL,
                            POLYDECOMP__AREA_REL * size * size};
    for (int i = 0; i < m; i++) {
        vec3_t d = v3_sub(q[i], o);
        f.x[i] = v3_dot(d, u);
        f.y[i] = v3_dot(d, v);
    }
    if (planar && polydecomp__convex(&f)) {
        if (polydecomp__turns_in_3d(q, m, nrm)) {
            emit(ud, q, qi, m);
            r->pieces = 1;
            return;
        }
        /* Convex in its plane, planar relative to its size, yet a corner
         * beside a short edge turns against the normal in 3D: a point a
         * few units off the plane of a face 300,000 long (found by
         * fuzzing). Its triangles are each planar and convex. */
        planar = r->planar = 0;
    }
    if (polydecomp__self_crossing(&f))
        return polydecomp__drop(r, planar ? "self-intersecting" : "self-intersecting seen along its normal");
    int pieces = polydecomp__split(&f, planar, emit, ud);
    if (pieces == 0)
        return polydecomp__drop(r, "nothing left after splitting");
    r->pieces = pieces;
    r->split = 1;
}

void polydecomp_face(const vec3_t *p, int n, polydecomp_emit_fn emit, void *ud, polydecomp_result_t *r)
{
    memset(r, 0, sizeof *r);
    assert(n >= 3);
    vec3_t *q = rb_malloc((size_t)n * sizeof *q);
    int *qi = rb_malloc((size_t)n * sizeof *qi);
    double *xy = rb_malloc((size_t)n * 2 * sizeof *xy);
    polydecomp__valid(p, n, emit, ud, q, qi, xy, r);
    free(q);
    free(qi);
    free(xy);
}
