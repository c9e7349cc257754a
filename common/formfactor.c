/*
 * formfactor.c - exact point-to-polygon and approximate point-to-point form
 * factors, and stratified sampling of polygons.
 *
 * ff_point_polygon is Lambert's contour integral (Baum, Rushmeier & Winget
 * 1989, "Improving radiosity solutions through the use of analytically
 * determined form-factors"): seen from p, each edge k of the polygon spans
 * an angle beta_k on the unit sphere and lies in the plane through p with
 * unit normal g_k = (r_k x r_k+1) / |r_k x r_k+1|, r_k = v_k - p; then
 *
 *     F = -1/(2 pi) * sum_k beta_k * (n . g_k)
 *
 * The minus sign: a polygon wound counter-clockwise seen from its front
 * winds clockwise seen from a p in front of it, so every n . g_k of a
 * polygon facing p is negative. The formula integrates cos(theta_i) over
 * the polygon's solid angle with the sign of cos, so the polygon is first
 * clipped to p's front half-space (the horizon); what is left is above the
 * horizon and the sum is the form factor.
 *
 * Workload: called once per (receiver sample, shooter) pair in the
 * shooting loop; a quad costs four atan2 and a handful of square roots.
 * Limits: at most FF_MAX_POINTS points, no allocation.
 */
#include "formfactor.h"
#include "rb.h"
#include "rng.h"

#include <assert.h>

/* The tolerance: distances below FF__EPS times the largest coordinate of
 * the configuration count as zero (p on a vertex, on an edge's line, a
 * vertex on p's horizon). That is a few dozen units of the rounding in
 * v - p, so a point put on an edge or a plane by arithmetic is recognised
 * as on it, and it scales with the geometry, so a configuration scaled by
 * any factor is classified the same way. It is kept this small because a
 * point taken as on an edge gets the edge's limit: near a polygon's corner
 * F varies on the scale of the distance to that corner, and treating an
 * offset d as zero there costs d / distance.
 *
 * Below about 1e-8 of the configuration's size from an edge (but not on
 * it), F is ill-conditioned in double precision: the direction of p from
 * the edge, which F depends on, is known only to 1e-16 / distance. */
#define FF__EPS 1e-14

static double ff__absmax(vec3_t a)
{
    return fmax(fabs(a.x), fmax(fabs(a.y), fabs(a.z)));
}

double ff_point_polygon(vec3_t p, vec3_t n, const vec3_t *pts, int npts)
{
    assert(npts >= 3 && npts <= FF_MAX_POINTS);
    vec3_t r[FF_MAX_POINTS];
    double s[FF_MAX_POINTS];
    /* A convex polygon clipped by one plane gains at most one point; twice
     * the bound leaves room for slightly non-convex input. */
    vec3_t q[2 * FF_MAX_POINTS];

    /* Work relative to p: every later quantity is a function of the r_k,
     * so the result is that of the polygon as rounded once here. */
    double cmax = ff__absmax(p);
    vec3_t area = {0, 0, 0};
    for (int k = 0; k < npts; k++) {
        r[k] = v3_sub(pts[k], p);
        cmax = fmax(cmax, ff__absmax(pts[k]));
        if (k >= 2)
            area = v3_add(area, v3_cross(v3_sub(pts[k - 1], pts[0]), v3_sub(pts[k], pts[0])));
    }
    double alen = v3_len(area);
    if (!(alen > 0))
        return 0; /* degenerate polygon (or NaN input) */
    vec3_t nq = v3_scale(area, 1.0 / alen);
    double tol = FF__EPS * cmax;

    /* Height of p above the polygon's plane (mean over the points, the
     * least-squares plane for this normal). The points' spread about that
     * plane is the uncertainty of "on the plane": the rounding of a
     * sliver's normal tilts it by up to 1e-16 / (its smallest angle), and a
     * vertex far from p then sits visibly off it. Capped, so that a warped
     * input polygon is not taken as flat. */
    double h = 0, spread = 0;
    for (int k = 0; k < npts; k++) {
        s[k] = v3_dot(r[k], nq);
        h -= s[k];
    }
    h /= npts;
    for (int k = 0; k < npts; k++)
        spread = fmax(spread, fabs(s[k] + h));
    double tolh = tol + fmin(spread, 1e4 * tol);
    if (h < -tolh)
        return 0;
    int on_plane = h <= tolh;

    /* Horizon clip: keep the part with r . n >= 0; points within tol of
     * the tangent plane are on it and kept (they bound the clipped part).
     * hz[] marks the points of the result that lie on the horizon. */
    int npos = 0, nneg = 0;
    for (int k = 0; k < npts; k++) {
        double d = v3_dot(r[k], n);
        if (fabs(d) <= tol)
            d = 0;
        s[k] = d;
        npos += d > 0;
        nneg += d < 0;
    }
    int m = 0;
    unsigned char hz[RB_COUNTOF(q)];
    if (!npos) {
        /* Nothing strictly above the horizon. Only a polygon lying in the
         * tangent plane and facing p (two coincident surfaces face to face)
         * survives: the limit from its front is the covered fraction. */
        if (nneg || v3_dot(n, nq) >= 0)
            return 0;
    }
    if (!nneg) {
        for (int k = 0; k < npts; k++) {
            hz[m] = s[k] == 0;
            q[m++] = r[k];
        }
    } else {
        for (int i = 0; i < npts; i++) {
            int j = i + 1 == npts ? 0 : i + 1;
            if (s[i] >= 0) {
                hz[m] = s[i] == 0;
                q[m++] = r[i];
            }
            if ((s[i] > 0 && s[j] < 0) || (s[i] < 0 && s[j] > 0)) {
                /* An edge through p crosses the horizon at p itself. Say
                 * so exactly: when the edge nearly lies in the tangent
                 * plane the interpolated crossing is ill-conditioned and
                 * would land beside p, where the limits below go wrong. */
                vec3_t e = v3_sub(r[j], r[i]);
                hz[m] = 1;
                if (v3_len(v3_cross(r[i], e)) <= tol * v3_len(e))
                    q[m++] = v3(0, 0, 0);
                else
                    q[m++] = v3_lerp(r[i], r[j], s[i] / (s[i] - s[j]));
            }
            assert(m <= (int)RB_COUNTOF(q));
        }
    }
    if (m < 3)
        return 0;

    /* The direction of approach for the limits: along p's tangent plane
     * towards the polygon's front. (Along the polygon's normal instead
     * would, for a receiver meeting the polygon at an acute angle, come
     * from below the receiver's own surface and give another limit.) */
    vec3_t t = v3_sub(nq, v3_scale(n, v3_dot(nq, n)));
    double tl = v3_len(t);
    t = tl > 1e-9 ? v3_scale(t, 1.0 / tl) : nq;
    /* With p on the polygon's plane and the two planes distinct, an edge
     * lying on the horizon lies on the planes' intersection, a line
     * through p -- whatever the rounding of its interpolated end points
     * says. */
    int cut_through_p = on_plane && tl > 1e-9;

    double sum = 0;
    for (int k = 0; k < m; k++) {
        int k1 = k + 1 == m ? 0 : k + 1;
        vec3_t a = q[k], b = q[k1];
        double la = v3_len(a), lb = v3_len(b);
        int da = la <= tol, db = lb <= tol;
        vec3_t c;
        double cl, beta;
        if (da && db)
            continue; /* a zero-length edge at p */
        if (da || db) {
            /* p is at a vertex. Approached from p + e t, the vertex is
             * seen in direction -t. */
            vec3_t ua = da ? v3_neg(t) : v3_scale(a, 1.0 / la);
            vec3_t ub = db ? v3_neg(t) : v3_scale(b, 1.0 / lb);
            c = v3_cross(ua, ub);
            cl = v3_len(c);
            if (!(cl > 0))
                continue;
            beta = atan2(cl, v3_dot(ua, ub));
        } else {
            vec3_t e = v3_sub(b, a);
            double el = v3_len(e);
            if (el <= tol)
                continue; /* subtends nothing */
            /* a x (b - a) = a x b, without the cancellation of two nearly
             * (anti)parallel long vectors: |c| = |e| * dist(p, edge line). */
            c = v3_cross(a, e);
            cl = v3_len(c);
            if (cl <= tol * el || (cut_through_p && hz[k] && hz[k1])) {
                /* p is on the edge's line. Outside the segment the edge
                 * subtends no angle; inside it subtends pi and its plane
                 * is, in the limit from p + e t, the one spanned by e and t:
                 * (a - e t) x (b - e t) = e (b - a) x t. */
                if (v3_dot(a, b) >= 0)
                    continue;
                c = v3_cross(e, t);
                cl = v3_len(c);
                if (!(cl > 0))
                    continue;
                beta = M_PI;
            } else {
                beta = atan2(cl, v3_dot(a, b));
            }
        }
        sum += beta * v3_dot(n, c) / cl;
    }
    double f = -sum / (2 * M_PI);
    /* In exact arithmetic f is in [0, 1]; rounding may step outside. */
    return fmin(1.0, fmax(0.0, f));
}

double ff_point_point(vec3_t pi, vec3_t ni, vec3_t pj, vec3_t nj, double aj)
{
    vec3_t d = v3_sub(pj, pi);
    double d2 = v3_dot(d, d);
    if (!(d2 > 0))
        return 0;
    double ci = v3_dot(ni, d), cj = -v3_dot(nj, d); /* both times |d| */
    if (ci <= 0 || cj <= 0)
        return 0;
    return ci * cj * aj / (M_PI * d2 * d2);
}

int ff_sample_polygon(const vec3_t *pts, int npts, int k, uint64_t key, vec3_t *out)
{
    if (npts < 3 || npts > FF_MAX_POINTS || k < 0)
        return RB_EINVAL;
    if (k == 0)
        return 0;
    int ntri = npts - 2;
    double cum[FF_MAX_POINTS]; /* cumulative fan-triangle areas (x2) */
    double total = 0;
    for (int i = 0; i < ntri; i++) {
        total += v3_len(v3_cross(v3_sub(pts[i + 1], pts[0]), v3_sub(pts[i + 2], pts[0])));
        cum[i] = total;
    }
    if (!(total > 0)) {
        /* Degenerate: weigh the (zero-area) triangles equally so that the
         * points still lie on the input. */
        for (int i = 0; i < ntri; i++)
            cum[i] = i + 1;
        total = ntri;
    }

    /* k equal-area cells: nrows rows along v, row i holding the cells
     * c0..c1-1, each 1/(c1-c0) wide and (c1-c0)/k high. */
    int nrows = (int)sqrt((double)k);
    if (nrows < 1)
        nrows = 1;
    for (int row = 0; row < nrows; row++) {
        int c0 = (int)((int64_t)k * row / nrows), c1 = (int)((int64_t)k * (row + 1) / nrows);
        int mi = c1 - c0;
        for (int col = 0; col < mi; col++) {
            int j = c0 + col;
            double u = (col + rng_unit_at(key, 2 * (uint64_t)j)) / mi;
            double v = (c0 + rng_unit_at(key, 2 * (uint64_t)j + 1) * mi) / k;
            /* u sweeps around the fan's apex: it picks the triangle by
             * cumulative area and the position across it; v is the area
             * fraction from the apex. Consecutive triangles meet along
             * their shared edge, so the map is continuous and every
             * stratum is one connected piece of the polygon. */
            double U = u * total;
            int t = 0;
            while (t < ntri - 1 && U >= cum[t])
                t++;
            double lo = t ? cum[t - 1] : 0, w = cum[t] - lo;
            double ut = w > 0 ? (U - lo) / w : 0;
            ut = fmin(1.0, fmax(0.0, ut));
            double sq = sqrt(v);
            vec3_t a = pts[0], b = pts[t + 1], c = pts[t + 2];
            out[j] = v3_add(a, v3_add(v3_scale(v3_sub(b, a), sq * (1 - ut)),
                                      v3_scale(v3_sub(c, a), sq * ut)));
        }
    }
    return k;
}

double ff_solid_angle(vec3_t x, const vec3_t *p, int n)
{
    vec3_t a = v3_sub(p[0], x);
    double la = v3_len(a), sum = 0;
    for (int i = 1; i + 1 < n; i++) {
        vec3_t b = v3_sub(p[i], x), c = v3_sub(p[i + 1], x);
        double lb = v3_len(b), lc = v3_len(c);
        double num = v3_dot(a, v3_cross(b, c));
        double den = la * lb * lc + v3_dot(a, b) * lc + v3_dot(a, c) * lb + v3_dot(b, c) * la;
        sum += 2 * atan2(num, den);
    }
    return fabs(sum);
}
