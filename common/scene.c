/*
 * scene.c - the scene model (scene.h): materials, validated convex polygons,
 * point lights, bounds and the scene-scaled epsilon.
 *
 * Every input face goes through scene_add_face: degenerate faces are
 * dropped, planar convex ones are stored as they are, the rest are
 * triangulated by ear clipping in the face's own plane and, when planar,
 * merged back into convex pieces (Hertel-Mehlhorn). scene_finish then finds
 * duplicate and coincident faces: polygons are grouped by plane through a
 * hash on the quantised plane, and the polygons of one plane are swept by
 * their 2D bounds, so only polygons on one plane whose bounds overlap are
 * ever compared.
 *
 * Cost: splitting a face of n points is O(n^2) (n <= SCENE_MAX_POLY_VERTS);
 * the duplicate pass is O(P log P) plus the number of overlapping-bounds
 * pairs on a plane, which is small for real levels but quadratic for a
 * pile of polygons stacked onto one spot.
 */
#include "scene.h"

#include <assert.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* Face validation tolerances, all relative to the face's own size (its
 * bounding-box diagonal), so that a millimetre prop and a kilometre of
 * terrain are judged alike.
 *
 * Points closer than SAME_REL of the size are one point: far above the
 * rounding of printed coordinates' last digit relative to a face, far
 * below any modelled feature. */
#define SCENE__SAME_REL 1e-9
/* A face whose Newell area is below AREA_REL * size^2 has no area: that is
 * a sliver a billionth of a face wide (at most 1e-9 relative), while
 * collinear points give an area of order 1e-16 * size^2 from rounding. */
#define SCENE__AREA_REL 1e-12
/* Planarity: points may deviate from the Newell plane by PLANAR_REL of the
 * face's size. Exporters print 6-7 significant digits, which moves a point
 * by up to ~5e-7 of its coordinates' magnitude, so a truly planar face must
 * pass with margin; 1e-5 of a 2 m wall is 20 micrometres, far below anything
 * a lightmap texel can show, while the Cornell box's red wall (3 mm over
 * 2 m, 1.5e-3) is caught. A face that fails is only triangulated, which is
 * harmless, so erring towards "non-planar" costs a few extra triangles. */
#define SCENE__PLANAR_REL 1e-5
/* A turn whose sine is below this counts as straight (collinear points). */
#define SCENE__SIN_EPS 1e-9
/* Coincident faces must overlap by more than this fraction of the smaller
 * one's area: faces that merely share an edge, or overlap by the rounding
 * of their vertices, are not reported. */
#define SCENE__OVERLAP_REL 1e-4

scene_t *scene_new(void)
{
    return rb_calloc(1, sizeof(scene_t));
}

void scene_free(scene_t *s)
{
    if (!s)
        return;
    free(s->verts);
    free(s->polys);
    free(s->poly_face);
    free(s->mats);
    free(s->lights);
    free(s->name);
    for (int i = 0; i < s->nwarnings; i++)
        free(s->warnings[i]);
    free(s);
}

void scene_set_name(scene_t *s, const char *name)
{
    free(s->name);
    s->name = name ? rb_strdup(name) : NULL;
}

static void scene__vwarn(scene_t *s, const char *fmt, va_list ap)
{
    s->warnings_total++;
    if (s->nwarnings >= SCENE_MAX_WARNINGS)
        return;
    char buf[512];
    vsnprintf(buf, sizeof buf, fmt, ap);
    s->warnings[s->nwarnings++] = rb_strdup(buf);
}

void scene_warn(scene_t *s, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    scene__vwarn(s, fmt, ap);
    va_end(ap);
}

/* A warning about input line `line`, prefixed "name:line: ". */
static void scene__warn_at(scene_t *s, int line, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
static void scene__warn_at(scene_t *s, int line, const char *fmt, ...)
{
    char what[400];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(what, sizeof what, fmt, ap);
    va_end(ap);
    scene_warn(s, "%s:%d: %s", s->name ? s->name : "scene", line, what);
}

int scene_find_material(const scene_t *s, const char *name)
{
    for (int i = 0; i < s->nmats; i++)
        if (!strcmp(s->mats[i].name, name))
            return i;
    return -1;
}

int scene_add_material(scene_t *s, const char *name, vec3_t kd, vec3_t ke)
{
    int i = scene_find_material(s, name);
    if (i >= 0)
        return i;
    if (s->nmats >= SCENE_MAX_MATERIALS)
        return RB_ELIMIT;
    rb_grow(&s->mats, &s->cap_mats, s->nmats + 1, sizeof *s->mats);
    scene_material_t *m = &s->mats[s->nmats];
    memset(m, 0, sizeof *m);
    snprintf(m->name, sizeof m->name, "%s", name);
    if (kd.x > 0.99 || kd.y > 0.99 || kd.z > 0.99) {
        s->stats.clamped_kd++;
        scene_warn(s, "material '%s': Kd above 0.99 clamped to 0.99", m->name);
    }
    m->kd = v3(fmin(fmax(kd.x, 0), 0.99), fmin(fmax(kd.y, 0), 0.99), fmin(fmax(kd.z, 0), 0.99));
    m->ke = v3(fmax(ke.x, 0), fmax(ke.y, 0), fmax(ke.z, 0));
    return s->nmats++;
}

int scene_default_material(scene_t *s)
{
    return scene_add_material(s, "default", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
}

/* ---- storing ------------------------------------------------------------ */

/* Store one convex planar polygon (already validated). */
static void scene__store(scene_t *s, const vec3_t *p, int n, int material, int src_line)
{
    winding_t *w = winding_from_points(p, n);
    rb_grow(&s->verts, &s->cap_verts, s->nverts + n, sizeof *s->verts);
    rb_grow(&s->polys, &s->cap_polys, s->npolys + 1, sizeof *s->polys);
    rb_grow(&s->poly_face, &s->cap_poly_face, s->npolys + 1, sizeof *s->poly_face);
    s->poly_face[s->npolys] = s->stats.input_faces - 1;
    scene_poly_t *sp = &s->polys[s->npolys++];
    sp->first = s->nverts;
    sp->n = n;
    sp->material = material;
    sp->src_line = src_line;
    sp->plane = winding_plane(w);
    sp->area = winding_area(w);
    memcpy(&s->verts[s->nverts], p, (size_t)n * sizeof *p);
    s->nverts += n;
    winding_free(w);
}

/* ---- one face: measures and its 2D projection --------------------------- */

/* A face being validated: its cleaned points, projected onto its plane. */
typedef struct scene__face {
    const vec3_t *p; /* cleaned points */
    int n;
    int start;       /* index of the lexicographically smallest point */
    double *x, *y;   /* projection, counter-clockwise (positive area) */
    double same;     /* 2D distance below which points coincide */
    double area_eps; /* twice-areas below this are zero */
} scene__face_t;

/* Bounding-box diagonal: within a factor sqrt(3) of the true diameter and
 * linear to compute. */
static double scene__size(const vec3_t *p, int n)
{
    vec3_t lo = p[0], hi = p[0];
    for (int i = 1; i < n; i++) {
        lo = v3_min(lo, p[i]);
        hi = v3_max(hi, p[i]);
    }
    return v3_len(v3_sub(hi, lo));
}

/* Copy p to q without consecutive repeated points (the last/first pair
 * included); returns the count left. */
static int scene__dedupe(vec3_t *q, const vec3_t *p, int n, double tol)
{
    int m = 0;
    for (int i = 0; i < n; i++)
        if (m == 0 || v3_dist(p[i], q[m - 1]) > tol)
            q[m++] = p[i];
    while (m > 1 && v3_dist(q[m - 1], q[0]) <= tol)
        m--;
    return m;
}

static int scene__lexmin(const vec3_t *p, int n)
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
static vec3_t scene__newell(const vec3_t *p, int n, int start)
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
static void scene__basis(vec3_t n, vec3_t *u, vec3_t *v)
{
    vec3_t a = fabs(n.x) < 0.6 ? v3(1, 0, 0) : fabs(n.y) < 0.6 ? v3(0, 1, 0) : v3(0, 0, 1);
    *u = v3_norm(v3_cross(a, n));
    *v = v3_cross(n, *u);
}

/* Twice the signed area of triangle (a, b, c) in the projection. */
static double scene__orient(const scene__face_t *f, int a, int b, int c)
{
    const double *x = f->x, *y = f->y;
    return (x[b] - x[a]) * (y[c] - y[a]) - (y[b] - y[a]) * (x[c] - x[a]);
}

enum { SCENE__LEFT = 1, SCENE__STRAIGHT = 0, SCENE__RIGHT = -1, SCENE__SPIKE = -2 };

/* The turn at b going a -> b -> c: left (convex), straight on (collinear),
 * right (reflex), or a spike (straight back, or a zero-length edge). */
static int scene__turn(const scene__face_t *f, int a, int b, int c, double *angle)
{
    double ex = f->x[b] - f->x[a], ey = f->y[b] - f->y[a];
    double fx = f->x[c] - f->x[b], fy = f->y[c] - f->y[b];
    double cr = ex * fy - ey * fx, dt = ex * fx + ey * fy;
    double lim = SCENE__SIN_EPS * sqrt((ex * ex + ey * ey) * (fx * fx + fy * fy));
    if (angle)
        *angle = atan2(cr, dt);
    if (cr > lim)
        return SCENE__LEFT;
    if (cr < -lim)
        return SCENE__RIGHT;
    return dt > 0 ? SCENE__STRAIGHT : SCENE__SPIKE;
}

/* Convex: no right turn and no spike anywhere, and the boundary turns once
 * around (a pentagram turns left everywhere but twice around). */
static int scene__convex(const scene__face_t *f)
{
    double total = 0, a;
    for (int i = 0; i < f->n; i++) {
        if (scene__turn(f, (i + f->n - 1) % f->n, i, (i + 1) % f->n, &a) < 0)
            return 0;
        total += a;
    }
    return fabs(total - 2 * M_PI) < 1.0;
}

/* ---- self-intersection -------------------------------------------------- */

typedef struct scene__span {
    double lo, hi;
    int e;
} scene__span_t;

static int scene__cmp_span(const void *a, const void *b)
{
    const scene__span_t *x = a, *y = b;
    if (x->lo != y->lo)
        return x->lo < y->lo ? -1 : 1;
    return x->e - y->e;
}

/* Do edges (a, b) and (c, d) cross at a point interior to both? Touching
 * at a vertex or running along each other does not count. */
static int scene__cross(const scene__face_t *f, int a, int b, int c, int d)
{
    double t = f->area_eps;
    double o1 = scene__orient(f, a, b, c), o2 = scene__orient(f, a, b, d);
    double o3 = scene__orient(f, c, d, a), o4 = scene__orient(f, c, d, b);
    return ((o1 > t && o2 < -t) || (o1 < -t && o2 > t)) &&
           ((o3 > t && o4 < -t) || (o3 < -t && o4 > t));
}

/* Does the boundary cross itself (a bow-tie, a pentagram)? Such a face has
 * no well-defined inside, so it is dropped rather than guessed at. A face
 * that only touches itself at a repeated vertex is not crossing. Edges are
 * swept by their x extent, so only edges overlapping in x are compared. */
static int scene__self_crossing(const scene__face_t *f)
{
    int n = f->n, hit = 0;
    scene__span_t *sp = rb_malloc((size_t)n * sizeof *sp);
    for (int i = 0; i < n; i++) {
        int j = (i + 1) % n;
        sp[i].lo = fmin(f->x[i], f->x[j]);
        sp[i].hi = fmax(f->x[i], f->x[j]);
        sp[i].e = i;
    }
    qsort(sp, (size_t)n, sizeof *sp, scene__cmp_span);
    for (int k = 0; k < n && !hit; k++)
        for (int l = k + 1; l < n && sp[l].lo <= sp[k].hi && !hit; l++) {
            int a = sp[k].e, c = sp[l].e;
            if ((a + 1) % n == c || (c + 1) % n == a)
                continue;
            hit = scene__cross(f, a, (a + 1) % n, c, (c + 1) % n);
        }
    free(sp);
    return hit;
}

/* ---- ear clipping ------------------------------------------------------- */

typedef struct scene__ears {
    int *prev, *next;
    unsigned char *ear;
    double *score; /* triangle quality of a convex vertex, -1 if not convex */
} scene__ears_t;

static int scene__same_point(const scene__face_t *f, int a, int b)
{
    return fabs(f->x[a] - f->x[b]) <= f->same && fabs(f->y[a] - f->y[b]) <= f->same;
}

/* Does any remaining vertex lie in (or on) triangle a, b, c? Vertices at
 * the triangle's corners do not count, so that a polygon touching itself at
 * a repeated vertex can still be clipped there. */
static int scene__blocked(const scene__face_t *f, const scene__ears_t *e, int a, int b, int c)
{
    double t = -f->area_eps;
    for (int j = e->next[c]; j != a; j = e->next[j]) {
        if (scene__same_point(f, j, a) || scene__same_point(f, j, b) || scene__same_point(f, j, c))
            continue;
        if (scene__orient(f, a, b, j) >= t && scene__orient(f, b, c, j) >= t &&
            scene__orient(f, c, a, j) >= t)
            return 1;
    }
    return 0;
}

/* Recompute vertex i's convexity, quality and ear status. */
static void scene__ear_update(const scene__face_t *f, scene__ears_t *e, int i)
{
    int a = e->prev[i], c = e->next[i];
    e->ear[i] = 0;
    e->score[i] = -1;
    if (scene__turn(f, a, i, c, NULL) != SCENE__LEFT)
        return;
    /* 4 sqrt(3) area / sum of squared sides: 1 for an equilateral triangle,
     * towards 0 for slivers. */
    double l2 = 0;
    int v[3] = {a, i, c};
    for (int k = 0; k < 3; k++) {
        double dx = f->x[v[(k + 1) % 3]] - f->x[v[k]], dy = f->y[v[(k + 1) % 3]] - f->y[v[k]];
        l2 += dx * dx + dy * dy;
    }
    e->score[i] = l2 > 0 ? 2 * sqrt(3.0) * scene__orient(f, a, i, c) / l2 : 0;
    e->ear[i] = !scene__blocked(f, e, a, i, c);
}

/* Pick the vertex to cut next: the best-shaped ear; failing that (the
 * input is not a simple polygon) a straight or spike vertex, which is cut
 * without a triangle; failing that the best convex vertex, forced. Returns
 * -1 when nothing convex is left. *emit says whether to output a triangle. */
static int scene__pick(const scene__face_t *f, const scene__ears_t *e, int head, int *emit)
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
        int t = scene__turn(f, e->prev[i], i, e->next[i], NULL);
        if (t == SCENE__STRAIGHT || t == SCENE__SPIKE) {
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
static int scene__earclip(const scene__face_t *f, int *tri)
{
    int n = f->n, nt = 0;
    scene__ears_t e;
    e.prev = rb_malloc((size_t)n * sizeof(int));
    e.next = rb_malloc((size_t)n * sizeof(int));
    e.ear = rb_malloc((size_t)n);
    e.score = rb_malloc((size_t)n * sizeof(double));
    for (int i = 0; i < n; i++) {
        e.prev[i] = (i + n - 1) % n;
        e.next[i] = (i + 1) % n;
    }
    for (int i = 0; i < n; i++)
        scene__ear_update(f, &e, i);
    /* Scanning from the lexicographically smallest point makes the result
     * independent of where the input's vertex list began. */
    int head = f->start, m = n;
    /* Twice the area still to cover. Cutting vertex i changes it by its
     * triangle, ear or not; once it is zero what is left of a polygon that
     * touches itself is two-sided slivers, and triangulating those would
     * cover area outside the face. */
    double rem = 0;
    for (int i = 0; i < n; i++)
        rem += scene__orient(f, f->start, i, (i + 1) % n);
    while (m > 3 && rem > f->area_eps) {
        int emit, i = scene__pick(f, &e, head, &emit);
        if (i < 0)
            break;
        int a = e.prev[i], c = e.next[i];
        double ar = scene__orient(f, a, i, c);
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
        scene__ear_update(f, &e, a);
        scene__ear_update(f, &e, c);
    }
    if (m == 3 && rem > f->area_eps) {
        int a = head, b = e.next[a], c = e.next[b];
        if (scene__orient(f, a, b, c) > f->area_eps) {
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

typedef struct scene__edge_key {
    long long key;
    int h;
} scene__edge_key_t;

static int scene__cmp_edge(const void *a, const void *b)
{
    const scene__edge_key_t *x = a, *y = b;
    if (x->key != y->key)
        return x->key < y->key ? -1 : 1;
    return x->h - y->h;
}

static int scene__uf_find(int *parent, int i)
{
    while (parent[i] != i) {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    return i;
}

/* Is the half-edge cycle through e planar within the tolerance relative to
 * its own size? pts is scratch for f->n points. */
static int scene__cycle_planar(const scene__face_t *f, const int *org, const int *nxt, int e,
                               vec3_t *pts)
{
    int m = 0, h = e;
    do {
        if (m == f->n)
            return 0; /* not a simple cycle: never merge into it */
        pts[m++] = f->p[org[h]];
        h = nxt[h];
    } while (h != e);
    vec3_t nrm = v3_norm(scene__newell(pts, m, 0));
    double lo = INFINITY, hi = -INFINITY;
    for (int i = 0; i < m; i++) {
        double d = v3_dot(nrm, v3_sub(pts[i], pts[0]));
        lo = fmin(lo, d);
        hi = fmax(hi, d);
    }
    /* The spread about the best offset is half of hi - lo. */
    return 0.5 * (hi - lo) <= SCENE__PLANAR_REL * scene__size(pts, m);
}

/* Store the triangles of a planar face merged greedily into convex pieces
 * (Hertel-Mehlhorn: drop every diagonal whose removal leaves both of its
 * ends convex). The triangles are kept as a half-edge structure whose
 * cycles are the pieces; removing a diagonal splices two cycles. Every
 * diagonal left is needed by a reflex vertex, so at most 2r + 1 pieces
 * remain for r reflex vertices. Returns the number of pieces stored. */
static int scene__merge_store(scene_t *s, const scene__face_t *f, const int *tri, int nt,
                              int material, int src_line)
{
    int ne = 3 * nt;
    int *org = rb_malloc((size_t)ne * sizeof(int));
    int *nxt = rb_malloc((size_t)ne * sizeof(int));
    int *prv = rb_malloc((size_t)ne * sizeof(int));
    int *twin = rb_malloc((size_t)ne * sizeof(int));
    int *parent = rb_malloc((size_t)nt * sizeof(int));
    unsigned char *dead = rb_calloc((size_t)ne, 1);
    scene__edge_key_t *keys = rb_malloc((size_t)ne * sizeof *keys);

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
    qsort(keys, (size_t)ne, sizeof *keys, scene__cmp_edge);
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
        int th = scene__uf_find(parent, h / 3), tg = scene__uf_find(parent, g / 3);
        if (th == tg)
            continue; /* only possible for non-simple input */
        int a = org[h], b = org[g];
        /* After the splice a is entered along prv[h] and left along nxt[g];
         * b is entered along prv[g] and left along nxt[h]. */
        int ta = scene__turn(f, org[prv[h]], a, org[nxt[nxt[g]]], NULL);
        int tb = scene__turn(f, org[prv[g]], b, org[nxt[nxt[h]]], NULL);
        if (ta < 0 || tb < 0)
            continue;
        int hp = prv[h], gp = prv[g], hn = nxt[h], gn = nxt[g];
        nxt[hp] = gn;
        prv[gn] = hp;
        nxt[gp] = hn;
        prv[hn] = gp;
        if (!scene__cycle_planar(f, org, nxt, gn, pts)) {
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
            pts[m++] = f->p[org[e]];
            dead[e] = 1;
            e = nxt[e];
        } while (e != h);
        scene__store(s, pts, m, material, src_line);
        pieces++;
    }
    free(pts);
    free(org);
    free(nxt);
    free(prv);
    free(twin);
    free(parent);
    free(dead);
    free(keys);
    return pieces;
}

/* Split a non-planar or non-convex face; returns the pieces stored. */
static int scene__split(scene_t *s, const scene__face_t *f, int planar, int material, int src_line)
{
    int *tri = rb_malloc((size_t)3 * (size_t)(f->n - 2) * sizeof(int));
    int nt = scene__earclip(f, tri), pieces = 0;
    if (planar && nt > 1) {
        pieces = scene__merge_store(s, f, tri, nt, material, src_line);
    } else {
        /* Non-planar: keep the triangles, each of which is planar. */
        for (int t = 0; t < nt; t++) {
            vec3_t p[3] = {f->p[tri[3 * t]], f->p[tri[3 * t + 1]], f->p[tri[3 * t + 2]]};
            scene__store(s, p, 3, material, src_line);
        }
        pieces = nt;
    }
    free(tri);
    return pieces;
}

static int scene__drop(scene_t *s, int src_line, const char *why)
{
    s->stats.dropped++;
    scene__warn_at(s, src_line, "degenerate face dropped (%s)", why);
    return 0;
}

/* Validate, clean and store (or split) face p of n points; see scene.h. */
static int scene__add_valid(scene_t *s, const vec3_t *p, int n, int material, int src_line,
                            vec3_t *q, double *xy)
{
    double size = scene__size(p, n);
    int m = scene__dedupe(q, p, n, size * SCENE__SAME_REL);
    if (m < 3)
        return scene__drop(s, src_line, "fewer than 3 distinct vertices");
    int start = scene__lexmin(q, m);
    vec3_t nn = scene__newell(q, m, start);
    if (!(0.5 * v3_len(nn) > SCENE__AREA_REL * size * size))
        return scene__drop(s, src_line, "zero area");
    vec3_t nrm = v3_norm(nn), u, v, o = q[start];
    /* Deviation from the Newell plane through the points' mean offset. */
    double mean = 0, dev = 0;
    for (int i = 0; i < m; i++)
        mean += v3_dot(nrm, v3_sub(q[i], o));
    mean /= m;
    for (int i = 0; i < m; i++)
        dev = fmax(dev, fabs(v3_dot(nrm, v3_sub(q[i], o)) - mean));
    int planar = dev <= SCENE__PLANAR_REL * size;

    scene__basis(nrm, &u, &v);
    scene__face_t f = {q, m, start, xy, xy + m, size * SCENE__SAME_REL,
                       SCENE__AREA_REL * size * size};
    for (int i = 0; i < m; i++) {
        vec3_t d = v3_sub(q[i], o);
        f.x[i] = v3_dot(d, u);
        f.y[i] = v3_dot(d, v);
    }
    if (planar && scene__convex(&f)) {
        scene__store(s, q, m, material, src_line);
        return 1;
    }
    if (scene__self_crossing(&f))
        return scene__drop(s, src_line, planar ? "self-intersecting"
                                               : "self-intersecting seen along its normal");
    int pieces = scene__split(s, &f, planar, material, src_line);
    if (pieces == 0)
        return scene__drop(s, src_line, "nothing left after splitting");
    s->stats.split_faces++;
    scene__warn_at(s, src_line, "%s face split into %d %s", planar ? "non-convex" : "non-planar",
                   pieces, planar ? "convex pieces" : "triangles");
    return pieces;
}

int scene_add_face(scene_t *s, const vec3_t *p, int n, int material, int src_line)
{
    if (n > SCENE_MAX_POLY_VERTS)
        return RB_ELIMIT;
    s->stats.input_faces++;
    for (int i = 0; i < n; i++) {
        if (!v3_finite(p[i]))
            return scene__drop(s, src_line, "non-finite coordinate");
        if (fabs(p[i].x) > SCENE_MAX_COORD || fabs(p[i].y) > SCENE_MAX_COORD ||
            fabs(p[i].z) > SCENE_MAX_COORD)
            return scene__drop(s, src_line, "coordinate beyond the 1e30 limit");
    }
    if (n < 3)
        return scene__drop(s, src_line, "fewer than 3 vertices");
    /* Scratch: cleaned points and their 2D projection. */
    vec3_t *q = rb_malloc((size_t)n * sizeof *q);
    double *xy = rb_malloc((size_t)n * 2 * sizeof *xy);
    int r = scene__add_valid(s, p, n, material, src_line, q, xy);
    free(q);
    free(xy);
    return r;
}

int scene_add_quad(scene_t *s, vec3_t p0, vec3_t p1, vec3_t p2, vec3_t p3, int m)
{
    vec3_t p[4] = {p0, p1, p2, p3};
    return scene_add_face(s, p, 4, m, 0);
}

int scene_add_box(scene_t *s, vec3_t lo, vec3_t hi, int m, int inward, int skip_mask)
{
    vec3_t c = v3_scale(v3_add(lo, hi), 0.5), h = v3_scale(v3_sub(hi, lo), 0.5);
    int added = 0;
    for (int a = 0; a < 3; a++)
        for (int side = 0; side < 2; side++) {
            if (skip_mask >> (2 * a + side) & 1)
                continue;
            int ua = (a + 1) % 3, va = (a + 2) % 3; /* e_ua x e_va = e_a */
            double sg = side ? 1 : -1;
            vec3_t n = v3(a == 0 ? sg : 0, a == 1 ? sg : 0, a == 2 ? sg : 0);
            vec3_t f = v3_add(c, v3_mul(n, h));
            vec3_t u = v3(ua == 0 ? h.x : 0, ua == 1 ? h.y : 0, ua == 2 ? h.z : 0);
            vec3_t v = v3(va == 0 ? h.x : 0, va == 1 ? h.y : 0, va == 2 ? h.z : 0);
            /* (u, v) is counter-clockwise around +e_a: flip for -e_a, and
             * again for a face looking into the box. */
            if ((sg < 0) != (inward != 0)) {
                vec3_t t = u;
                u = v;
                v = t;
            }
            int r = scene_add_quad(s, v3_sub(v3_sub(f, u), v), v3_sub(v3_add(f, u), v), v3_add(v3_add(f, u), v),
                                   v3_add(v3_sub(f, u), v), m);
            if (r < 0)
                return r;
            added += r;
        }
    return added;
}

int scene_add_light(scene_t *s, vec3_t pos, vec3_t intensity)
{
    if (!v3_finite(pos) || !v3_finite(intensity))
        return RB_EINVAL;
    if (s->nlights >= SCENE_MAX_LIGHTS)
        return RB_ELIMIT;
    rb_grow(&s->lights, &s->cap_lights, s->nlights + 1, sizeof *s->lights);
    memset(&s->lights[s->nlights], 0, sizeof s->lights[s->nlights]);
    s->lights[s->nlights].pos = pos;
    s->lights[s->nlights].intensity = intensity;
    s->nlights++;
    return 0;
}

int scene_add_light_full(scene_t *s, const scene_light_t *l)
{
    if (!v3_finite(l->pos) || !v3_finite(l->intensity) || !v3_finite(l->spot_dir) || !isfinite(l->ref) ||
        !isfinite(l->range) || !isfinite(l->spot_cos) || !isfinite(l->spot_soft_cos))
        return RB_EINVAL;
    if (l->falloff == SCENE_LIGHT_SUN) {
        if (!v3_finite(l->sun_e) || l->sun_e.x < 0 || l->sun_e.y < 0 || l->sun_e.z < 0 ||
            fabs(v3_len(l->spot_dir) - 1) > 1e-9)
            return RB_EINVAL;
        int rc = scene_add_light(s, l->pos, l->intensity);
        if (rc == 0)
            s->lights[s->nlights - 1] = *l;
        return rc;
    }
    if (l->falloff < SCENE_FALLOFF_INVERSE_SQUARE || l->falloff > SCENE_FALLOFF_NONE ||
        (l->falloff != SCENE_FALLOFF_INVERSE_SQUARE && !(l->ref > 0)) ||
        (l->falloff == SCENE_FALLOFF_LINEAR && !(l->range > 0)))
        return RB_EINVAL;
    double dl = v3_len(l->spot_dir);
    if (dl != 0 && (fabs(dl - 1) > 1e-9 || l->spot_cos < -1 || l->spot_cos > 1 || l->spot_soft_cos < l->spot_cos ||
                    l->spot_soft_cos > 1))
        return RB_EINVAL;
    int rc = scene_add_light(s, l->pos, l->intensity);
    if (rc == 0)
        s->lights[s->nlights - 1] = *l;
    return rc;
}

double scene_light_scale(const scene_light_t *l, vec3_t p)
{
    vec3_t d = v3_sub(p, l->pos);
    double dist = v3_len(d), m = 1;
    if (l->falloff == SCENE_LIGHT_SUN)
        return 1; /* not a point light: rad.c shoots it on its own */
    switch (l->falloff) {
    case SCENE_FALLOFF_LINEAR:
        m = fmax(0, 1 - dist / l->range) * dist * dist / (l->ref * l->ref);
        break;
    case SCENE_FALLOFF_INVERSE:
        m = dist / l->ref;
        break;
    case SCENE_FALLOFF_NONE:
        m = dist * dist / (l->ref * l->ref);
        break;
    default:
        break;
    }
    if (l->spot_dir.x != 0 || l->spot_dir.y != 0 || l->spot_dir.z != 0) {
        double c = dist > 0 ? v3_dot(d, l->spot_dir) / dist : 1;
        if (c < l->spot_cos)
            return 0;
        if (c < l->spot_soft_cos) /* a linear ramp in cos across the soft edge */
            m *= (c - l->spot_cos) / (l->spot_soft_cos - l->spot_cos);
    }
    return m;
}

int scene_parse_light(const char *spec, scene_light_t *out, rb_err_t *err)
{
    double v[6];
    const char *p = spec;
    for (int i = 0; i < 6; i++) {
        char *end;
        v[i] = strtod(p, &end);
        if (end == p || !isfinite(v[i]))
            return rb_err_set(err, RB_EINVAL,
                              "--light '%s': value %d is not a number (want X,Y,Z,R,G,B)", spec, i + 1);
        p = end;
        if (i < 5) {
            if (*p != ',')
                return rb_err_set(err, RB_EINVAL, "--light '%s': want 6 comma-separated numbers X,Y,Z,R,G,B", spec);
            p++;
        }
    }
    if (*p)
        return rb_err_set(err, RB_EINVAL, "--light '%s': trailing characters after B", spec);
    if (v[3] < 0 || v[4] < 0 || v[5] < 0)
        return rb_err_set(err, RB_EINVAL, "--light '%s': intensity must not be negative", spec);
    memset(out, 0, sizeof *out);
    out->pos = v3(v[0], v[1], v[2]);
    out->intensity = v3(v[3], v[4], v[5]);
    return 0;
}

/* ---- duplicate and coincident faces ------------------------------------- */

/* A plane representative: polygons within tolerance of it form a group. */
typedef struct scene__rep {
    vec3_t n;
    double d;
    int next; /* next representative in the same hash bucket */
} scene__rep_t;

typedef struct scene__planes {
    scene__rep_t *reps;
    int nreps, cap_reps;
    int *heads;
    uint64_t mask;
    double qn, qd;   /* cell sizes for normal components and offset */
    double tn, td;   /* matching tolerances */
} scene__planes_t;

static uint64_t scene__hash_cell(const long long c[4])
{
    uint64_t h = 1469598103934665603ull;
    for (int k = 0; k < 4; k++) {
        h ^= (uint64_t)c[k];
        h *= 1099511628211ull;
        h ^= h >> 29;
    }
    return h;
}

static void scene__cell(const scene__planes_t *pl, vec3_t n, double d, double c[4])
{
    c[0] = n.x / pl->qn;
    c[1] = n.y / pl->qn;
    c[2] = n.z / pl->qn;
    c[3] = d / pl->qd;
}

/* The representative within tolerance of plane (n, d), or -1. Cells are
 * much larger than the tolerance, so a neighbouring cell is probed only in
 * the dimensions where the plane lies within tolerance of a cell border. */
static int scene__find_plane(const scene__planes_t *pl, vec3_t n, double d)
{
    double c[4], tol[4] = {pl->tn / pl->qn, pl->tn / pl->qn, pl->tn / pl->qn, pl->td / pl->qd};
    long long lo[4], hi[4], cur[4];
    scene__cell(pl, n, d, c);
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
                    int r = pl->heads[scene__hash_cell(cur) & pl->mask];
                    for (; r >= 0; r = pl->reps[r].next) {
                        const scene__rep_t *rp = &pl->reps[r];
                        if (fabs(rp->n.x - n.x) <= pl->tn && fabs(rp->n.y - n.y) <= pl->tn &&
                            fabs(rp->n.z - n.z) <= pl->tn && fabs(rp->d - d) <= pl->td)
                            return r;
                    }
                }
    return -1;
}

static int scene__add_plane(scene__planes_t *pl, vec3_t n, double d)
{
    double c[4];
    long long cell[4];
    scene__cell(pl, n, d, c);
    for (int k = 0; k < 4; k++)
        cell[k] = (long long)floor(c[k]);
    rb_grow(&pl->reps, &pl->cap_reps, pl->nreps + 1, sizeof *pl->reps);
    uint64_t b = scene__hash_cell(cell) & pl->mask;
    pl->reps[pl->nreps].n = n;
    pl->reps[pl->nreps].d = d;
    pl->reps[pl->nreps].next = pl->heads[b];
    pl->heads[b] = pl->nreps;
    return pl->nreps++;
}

/* Group polygons by plane, a face and its reverse in the same group.
 * group[i] is the group of polygon i; returns the number of groups. */
static int scene__group_planes(const scene_t *s, double eps, int *group)
{
    scene__planes_t pl;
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
        int g = scene__find_plane(&pl, p.n, p.d);
        if (g < 0)
            g = scene__find_plane(&pl, v3_neg(p.n), -p.d);
        if (g < 0)
            g = scene__add_plane(&pl, p.n, p.d);
        group[i] = g;
    }
    int ng = pl.nreps;
    free(pl.reps);
    free(pl.heads);
    return ng;
}

/* A polygon of a plane group in the group's 2D frame, counter-clockwise. */
typedef struct scene__flat {
    int poly;
    int off, n; /* its points in the group's x[]/y[] */
    double umin, umax, vmin, vmax;
} scene__flat_t;

static int scene__cmp_flat(const void *a, const void *b)
{
    const scene__flat_t *x = a, *y = b;
    if (x->umin != y->umin)
        return x->umin < y->umin ? -1 : 1;
    return x->poly - y->poly;
}

/* Coincident polygons: poly[0] the later, poly[1] the earlier; face[] the
 * input faces they came from. */
typedef struct scene__pair {
    int face[2];
    int poly[2];
} scene__pair_t;

typedef struct scene__dupctx {
    const scene_t *s;
    double eps;
    unsigned char *dropped;
    int *dup_of;
    scene__pair_t *pairs; /* coincident polygon pairs found */
    int npairs, cap_pairs;
    double *x, *y;   /* the current group's 2D points */
    double *clip;    /* scratch for scene__overlap */
} scene__dupctx_t;

/* Same points within eps, starting anywhere, in either direction. */
static int scene__same_poly(const scene_t *s, int i, int j, double eps)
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
static double scene__plane_dev(const scene_t *s, int i, int j)
{
    double dev = 0;
    for (int k = 0; k < s->polys[j].n; k++)
        dev = fmax(dev, fabs(plane_dist(s->polys[i].plane, s->verts[s->polys[j].first + k])));
    return dev;
}

/* Area of the intersection of two convex counter-clockwise 2D polygons:
 * b clipped by each edge of a (Sutherland-Hodgman). buf has room for
 * 2 * (a->n + b->n) points. */
static double scene__overlap(const scene__dupctx_t *c, const scene__flat_t *a,
                             const scene__flat_t *b)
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

/* Compare two polygons of one plane group whose bounds overlap. */
static void scene__compare(scene__dupctx_t *c, const scene__flat_t *fa, const scene__flat_t *fb)
{
    const scene_t *s = c->s;
    int i = RB_MIN(fa->poly, fb->poly), j = RB_MAX(fa->poly, fb->poly);
    if (c->dropped[i] || c->dropped[j] || s->poly_face[i] == s->poly_face[j])
        return;
    if (scene__same_poly(s, i, j, c->eps)) {
        c->dropped[j] = 1;
        c->dup_of[j] = i;
        return;
    }
    /* Coplanar within eps, allowing for each polygon's own deviation
     * from its plane (up to the planarity tolerance). */
    double tol = c->eps + scene__plane_dev(s, i, i) + scene__plane_dev(s, j, j);
    if (scene__plane_dev(s, i, j) > tol || scene__plane_dev(s, j, i) > tol)
        return;
    double small = fmin(s->polys[i].area, s->polys[j].area);
    if (scene__overlap(c, fa, fb) <= SCENE__OVERLAP_REL * small)
        return;
    rb_grow(&c->pairs, &c->cap_pairs, c->npairs + 1, sizeof *c->pairs);
    scene__pair_t pr = {{s->poly_face[j], s->poly_face[i]}, {j, i}};
    c->pairs[c->npairs++] = pr;
}

/* Project the polygons of one group (members[0..m)) onto its plane and
 * compare those whose 2D bounds overlap by more than eps, sweeping in u. */
static void scene__sweep_group(scene__dupctx_t *c, const int *members, int m)
{
    const scene_t *s = c->s;
    plane_t rp = s->polys[members[0]].plane;
    vec3_t u, v, o = v3_scale(rp.n, rp.d);
    scene__basis(rp.n, &u, &v);
    int total = 0, maxn = 0;
    for (int k = 0; k < m; k++) {
        total += s->polys[members[k]].n;
        maxn = RB_MAX(maxn, s->polys[members[k]].n);
    }
    scene__flat_t *fl = rb_malloc((size_t)m * sizeof *fl);
    c->x = rb_malloc((size_t)total * sizeof(double));
    c->y = rb_malloc((size_t)total * sizeof(double));
    c->clip = rb_malloc((size_t)8 * (size_t)maxn * sizeof(double));
    int off = 0;
    for (int k = 0; k < m; k++) {
        const scene_poly_t *p = &s->polys[members[k]];
        /* Reversed faces are projected backwards to come out CCW too. */
        int rev = v3_dot(p->plane.n, rp.n) < 0;
        scene__flat_t *f = &fl[k];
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
    qsort(fl, (size_t)m, sizeof *fl, scene__cmp_flat);
    double e = c->eps;
    for (int a = 0; a < m; a++)
        for (int b = a + 1; b < m && fl[b].umin < fl[a].umax - e; b++)
            if (fl[b].umax > fl[a].umin + e && fl[b].vmin < fl[a].vmax - e &&
                fl[a].vmin < fl[b].vmax - e)
                scene__compare(c, &fl[a], &fl[b]);
    free(fl);
    free(c->x);
    free(c->y);
    free(c->clip);
}

static int scene__cmp_pair(const void *a, const void *b)
{
    const scene__pair_t *x = a, *y = b;
    if (x->face[0] != y->face[0])
        return x->face[0] < y->face[0] ? -1 : 1;
    if (x->face[1] != y->face[1])
        return x->face[1] < y->face[1] ? -1 : 1;
    return 0;
}

/* Report the findings (once per input face, or per pair of input faces:
 * the pieces of a split face count as that face). */
static void scene__report(scene_t *s, scene__dupctx_t *c)
{
    int last = -1;
    for (int i = 0; i < s->npolys; i++) {
        if (!c->dropped[i] || s->poly_face[i] == last)
            continue;
        last = s->poly_face[i];
        s->stats.duplicates++;
        scene__warn_at(s, s->polys[i].src_line, "face duplicates line %d",
                       s->polys[c->dup_of[i]].src_line);
    }
    int np = 0;
    for (int k = 0; k < c->npairs; k++) {
        scene__pair_t pr = c->pairs[k];
        if (c->dropped[pr.poly[0]] || c->dropped[pr.poly[1]])
            continue; /* a dropped duplicate is not also reported here */
        c->pairs[np++] = pr;
    }
    if (np > 1) /* c->pairs is NULL when nothing was found */
        qsort(c->pairs, (size_t)np, sizeof *c->pairs, scene__cmp_pair);
    for (int k = 0; k < np; k++) {
        scene__pair_t *pr = &c->pairs[k];
        if (k > 0 && !scene__cmp_pair(pr, &c->pairs[k - 1]))
            continue;
        s->stats.coincident++;
        scene__warn_at(s, s->polys[pr->poly[0]].src_line,
                       "face overlaps coplanar face at line %d", s->polys[pr->poly[1]].src_line);
    }
}

/* Remove the dropped polygons, moving points and polygons down in order. */
static void scene__compact(scene_t *s, const unsigned char *dropped)
{
    int np = 0, nv = 0;
    for (int i = 0; i < s->npolys; i++) {
        if (dropped[i])
            continue;
        scene_poly_t p = s->polys[i];
        assert(nv <= p.first);
        memmove(&s->verts[nv], &s->verts[p.first], (size_t)p.n * sizeof *s->verts);
        p.first = nv;
        nv += p.n;
        s->poly_face[np] = s->poly_face[i];
        s->polys[np++] = p;
    }
    s->npolys = np;
    s->nverts = nv;
}

/* Find duplicate polygons (dropped) and coincident ones (reported). */
static void scene__find_duplicates(scene_t *s)
{
    scene__dupctx_t c;
    memset(&c, 0, sizeof c);
    c.s = s;
    c.eps = scene_epsilon(s);
    c.dropped = rb_calloc((size_t)s->npolys, 1);
    c.dup_of = rb_malloc((size_t)s->npolys * sizeof(int));
    int *group = rb_malloc((size_t)s->npolys * sizeof(int));
    int ng = scene__group_planes(s, c.eps, group);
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
            scene__sweep_group(&c, &members[start[g]], start[g + 1] - start[g]);
    scene__report(s, &c);
    scene__compact(s, c.dropped);
    free(fill);
    free(members);
    free(start);
    free(group);
    free(c.dropped);
    free(c.dup_of);
    free(c.pairs);
}

static void scene__bounds(scene_t *s)
{
    vec3_t lo = v3(INFINITY, INFINITY, INFINITY), hi = v3(-INFINITY, -INFINITY, -INFINITY);
    for (int i = 0; i < s->nverts; i++) {
        lo = v3_min(lo, s->verts[i]);
        hi = v3_max(hi, s->verts[i]);
    }
    for (int i = 0; i < s->nlights; i++) {
        lo = v3_min(lo, s->lights[i].pos);
        hi = v3_max(hi, s->lights[i].pos);
    }
    s->mins = lo;
    s->maxs = hi;
}

int scene_finish(scene_t *s, rb_err_t *err)
{
    /* Bounds first: the duplicate test's epsilon is scaled to them. */
    scene__bounds(s);
    if (s->npolys == 0)
        return rb_err_set(err, RB_EEMPTY, "scene has no usable polygons");
    if (s->npolys >= 2) {
        scene__find_duplicates(s);
        scene__bounds(s);
    }
    return 0;
}

double scene_epsilon(const scene_t *s)
{
    /* A millionth of the scene's size: far above double rounding at any
     * coordinate scale, far below any feature a level would model. */
    double ext = v3_len(v3_sub(s->maxs, s->mins));
    if (!(ext > 0))
        ext = 1;
    return ext * 1e-6;
}

winding_t *scene_poly_winding(const scene_t *s, int i)
{
    assert(i >= 0 && i < s->npolys);
    return winding_from_points(&s->verts[s->polys[i].first], s->polys[i].n);
}

double scene_area(const scene_t *s)
{
    double a = 0;
    for (int i = 0; i < s->npolys; i++)
        a += s->polys[i].area;
    return a;
}
