/*
 * winding.c - convex polygon clipping and measures.
 *
 * Windings are small (tens of points), so everything here is linear scans;
 * the clip uses a fixed stack buffer of distances up to WINDING_STACK points
 * and the heap beyond.
 */
#include "winding.h"
#include "rb.h"

#include <assert.h>
#include <stdlib.h>
#include <string.h>

#define WINDING_STACK 64

winding_t *winding_new(int cap)
{
    assert(cap >= 0);
    winding_t *w = rb_malloc(sizeof *w + (size_t)cap * sizeof(vec3_t));
    w->n = 0;
    w->cap = cap;
    return w;
}

winding_t *winding_copy(const winding_t *w)
{
    winding_t *c = winding_new(w->n);
    c->n = w->n;
    memcpy(c->p, w->p, (size_t)w->n * sizeof(vec3_t));
    return c;
}

winding_t *winding_from_points(const vec3_t *p, int n)
{
    winding_t *w = winding_new(n);
    w->n = n;
    memcpy(w->p, p, (size_t)n * sizeof(vec3_t));
    return w;
}

void winding_free(winding_t *w)
{
    free(w);
}

winding_t *winding_for_plane(plane_t pl, double extent)
{
    /* Pick the world axis least aligned with the normal as "up". */
    vec3_t n = pl.n;
    double ax = fabs(n.x), ay = fabs(n.y), az = fabs(n.z);
    vec3_t up = (az <= ax && az <= ay) ? v3(0, 0, 1) : (ay <= ax ? v3(0, 1, 0) : v3(1, 0, 0));
    vec3_t u = v3_norm(v3_cross(up, n)); /* u, v, n right-handed */
    vec3_t v = v3_cross(n, u);
    vec3_t o = v3_scale(n, pl.d);
    u = v3_scale(u, extent);
    v = v3_scale(v, extent);
    winding_t *w = winding_new(4);
    w->n = 4;
    w->p[0] = v3_sub(v3_sub(o, u), v);
    w->p[1] = v3_sub(v3_add(o, u), v);
    w->p[2] = v3_add(v3_add(o, u), v);
    w->p[3] = v3_add(v3_sub(o, u), v);
    return w;
}

winding_t *winding_reverse(const winding_t *w)
{
    winding_t *r = winding_new(w->n);
    r->n = w->n;
    for (int i = 0; i < w->n; i++)
        r->p[i] = w->p[w->n - 1 - i];
    return r;
}

static vec3_t winding__newell(const winding_t *w)
{
    vec3_t s = {0, 0, 0};
    /* Relative to the first point, for precision far from the origin. */
    vec3_t o = w->n ? w->p[0] : s;
    for (int i = 0; i < w->n; i++) {
        vec3_t a = v3_sub(w->p[i], o), b = v3_sub(w->p[(i + 1) % w->n], o);
        s.x += (a.y - b.y) * (a.z + b.z);
        s.y += (a.z - b.z) * (a.x + b.x);
        s.z += (a.x - b.x) * (a.y + b.y);
    }
    return s;
}

double winding_area(const winding_t *w)
{
    return 0.5 * v3_len(winding__newell(w));
}

vec3_t winding_normal(const winding_t *w)
{
    return v3_norm(winding__newell(w));
}

plane_t winding_plane(const winding_t *w)
{
    plane_t pl;
    pl.n = winding_normal(w);
    /* Mean of the points' offsets: the least-squares offset for this n. */
    double d = 0;
    for (int i = 0; i < w->n; i++)
        d += v3_dot(pl.n, w->p[i]);
    pl.d = w->n ? d / w->n : 0;
    return pl;
}

vec3_t winding_centroid(const winding_t *w)
{
    /* Area-weighted centroid of the fan triangles. */
    vec3_t c = {0, 0, 0};
    double total = 0;
    if (w->n == 0)
        return c;
    vec3_t n = winding__newell(w);
    for (int i = 1; i + 1 < w->n; i++) {
        vec3_t a = w->p[0], b = w->p[i], d = w->p[i + 1];
        double ar = v3_dot(v3_cross(v3_sub(b, a), v3_sub(d, a)), n);
        vec3_t m = v3_scale(v3_add(v3_add(a, b), d), 1.0 / 3.0);
        c = v3_add(c, v3_scale(m, ar));
        total += ar;
    }
    if (total == 0) {
        for (int i = 0; i < w->n; i++)
            c = v3_add(c, w->p[i]);
        return v3_scale(c, 1.0 / w->n);
    }
    return v3_scale(c, 1.0 / total);
}

void winding_bounds(const winding_t *w, vec3_t *mins, vec3_t *maxs)
{
    vec3_t lo = v3(INFINITY, INFINITY, INFINITY), hi = v3(-INFINITY, -INFINITY, -INFINITY);
    for (int i = 0; i < w->n; i++) {
        lo = v3_min(lo, w->p[i]);
        hi = v3_max(hi, w->p[i]);
    }
    *mins = lo;
    *maxs = hi;
}

int winding_classify(const winding_t *w, plane_t pl, double eps)
{
    int front = 0, back = 0;
    for (int i = 0; i < w->n; i++) {
        double d = plane_dist(pl, w->p[i]);
        if (d > eps)
            front++;
        else if (d < -eps)
            back++;
    }
    if (front && back)
        return WSIDE_CROSS;
    if (front)
        return WSIDE_FRONT;
    if (back)
        return WSIDE_BACK;
    return WSIDE_ON;
}

void winding_split(const winding_t *w, plane_t pl, double eps,
                   winding_t **front, winding_t **back)
{
    double dstack[WINDING_STACK + 1];
    int sstack[WINDING_STACK + 1];
    double *dist = w->n < WINDING_STACK ? dstack : rb_malloc((size_t)(w->n + 1) * sizeof *dist);
    int *side = w->n < WINDING_STACK ? sstack : rb_malloc((size_t)(w->n + 1) * sizeof *side);
    int counts[3] = {0, 0, 0};

    for (int i = 0; i < w->n; i++) {
        double d = plane_dist(pl, w->p[i]);
        dist[i] = d;
        side[i] = d > eps ? WSIDE_FRONT : d < -eps ? WSIDE_BACK : WSIDE_ON;
        counts[side[i]]++;
    }
    dist[w->n] = dist[0];
    side[w->n] = side[0];
    *front = *back = NULL;

    if (!counts[WSIDE_FRONT] && !counts[WSIDE_BACK]) {
        /* on the plane: the caller decides by orientation */
    } else if (!counts[WSIDE_BACK]) {
        *front = winding_copy(w);
    } else if (!counts[WSIDE_FRONT]) {
        *back = winding_copy(w);
    } else {
        winding_t *f = winding_new(w->n + 4), *b = winding_new(w->n + 4);
        for (int i = 0; i < w->n; i++) {
            vec3_t p = w->p[i];
            if (side[i] == WSIDE_ON) {
                /* Snap: the point is on the plane for both halves. */
                vec3_t q = v3_sub(p, v3_scale(pl.n, dist[i]));
                f->p[f->n++] = q;
                b->p[b->n++] = q;
                continue;
            }
            if (side[i] == WSIDE_FRONT)
                f->p[f->n++] = p;
            else
                b->p[b->n++] = p;
            if (side[i + 1] == WSIDE_ON || side[i + 1] == side[i])
                continue;
            /* The edge crosses: interpolate from the point farther away
             * for stability, then snap exactly onto the plane. */
            vec3_t q = w->p[(i + 1) % w->n];
            double t = dist[i] / (dist[i] - dist[i + 1]);
            vec3_t m = v3_lerp(p, q, t);
            m = v3_sub(m, v3_scale(pl.n, plane_dist(pl, m)));
            f->p[f->n++] = m;
            b->p[b->n++] = m;
        }
        assert(f->n <= f->cap && b->n <= b->cap);
        if (f->n >= 3)
            *front = f;
        else
            winding_free(f);
        if (b->n >= 3)
            *back = b;
        else
            winding_free(b);
    }
    if (dist != dstack)
        free(dist);
    if (side != sstack)
        free(side);
}

winding_t *winding_clip(winding_t *w, plane_t pl, double eps, int keep_on)
{
    int c = winding_classify(w, pl, eps);
    if (c == WSIDE_FRONT)
        return w;
    if (c == WSIDE_ON) {
        if (keep_on)
            return w;
        winding_free(w);
        return NULL;
    }
    if (c == WSIDE_BACK) {
        winding_free(w);
        return NULL;
    }
    winding_t *f, *b;
    winding_split(w, pl, eps, &f, &b);
    winding_free(w);
    winding_free(b);
    return f;
}

void winding_clean(winding_t *w, double eps)
{
    int changed = 1;
    while (changed && w->n >= 3) {
        changed = 0;
        for (int i = 0; i < w->n && w->n >= 3; i++) {
            vec3_t a = w->p[(i + w->n - 1) % w->n], b = w->p[i], c = w->p[(i + 1) % w->n];
            vec3_t ab = v3_sub(b, a), bc = v3_sub(c, b);
            int dup = v3_len(ab) <= eps;
            /* b is collinear if it sits within eps of the line a-c. */
            vec3_t ac = v3_sub(c, a);
            double lac = v3_len(ac);
            int col = !dup && lac > 0 && v3_len(v3_cross(ab, ac)) / lac <= eps && v3_dot(ab, bc) >= 0;
            if (dup || col) {
                memmove(&w->p[i], &w->p[i + 1], (size_t)(w->n - i - 1) * sizeof(vec3_t));
                w->n--;
                changed = 1;
                i--;
            }
        }
    }
}

int winding_contains(const winding_t *w, vec3_t n, vec3_t p, double eps)
{
    for (int i = 0; i < w->n; i++) {
        vec3_t a = w->p[i], b = w->p[(i + 1) % w->n];
        vec3_t e = v3_sub(b, a);
        vec3_t in = v3_cross(n, e); /* points inward for a CCW winding */
        double l = v3_len(in);
        if (l == 0)
            continue;
        if (v3_dot(in, v3_sub(p, a)) / l < -eps)
            return 0;
    }
    return 1;
}
