/*
 * test-formfactor.c - the form-factor kernels against independent truths:
 * Howell's closed forms for parallel and perpendicular rectangles, the
 * exact on-axis value of a regular N-gon and of a disk, the closed cube
 * (the faces seen from a point sum to 1), reciprocity, direct numerical
 * integration of cos_i cos_j / (pi d^2) over the horizon-clipped polygon
 * (clipped by winding.c, not by the code under test), and ray counting
 * over the hemisphere for the limits at contact. The point-to-point
 * kernel's error is measured on the same configurations and its failure
 * at contact asserted.
 *
 * Randomness comes from rng.h with fixed keys, so every run is the same.
 */
#include "formfactor.h"
#include "rb.h"
#include "rng.h"
#include "test.h"
#include "winding.h"

#include <stdint.h>
#include <string.h>

/* ---- helpers ------------------------------------------------------------ */

/* A random-number cursor for the tests (a key and a counter). */
typedef struct cursor {
    uint64_t key, i;
} cursor_t;

static double urand(cursor_t *c)
{
    return rng_unit_at(c->key, c->i++);
}

static double urange(cursor_t *c, double lo, double hi)
{
    return lo + (hi - lo) * urand(c);
}

static vec3_t rand_dir(cursor_t *c)
{
    for (;;) {
        vec3_t d = v3(urange(c, -1, 1), urange(c, -1, 1), urange(c, -1, 1));
        double l = v3_len(d);
        if (l > 0.1 && l <= 1)
            return v3_scale(d, 1 / l);
    }
}

/* A parallelogram o + s u + t v, s, t in [0, 1]; its front normal is u x v. */
typedef struct para {
    vec3_t o, u, v;
} para_t;

static vec3_t quad_at(para_t q, double s, double t)
{
    return v3_add(q.o, v3_add(v3_scale(q.u, s), v3_scale(q.v, t)));
}

static vec3_t quad_normal(para_t q)
{
    return v3_norm(v3_cross(q.u, q.v));
}

static double quad_area(para_t q)
{
    return v3_len(v3_cross(q.u, q.v));
}

/* Counter-clockwise seen from the front. */
static void quad_pts(para_t q, vec3_t p[4])
{
    p[0] = q.o;
    p[1] = v3_add(q.o, q.u);
    p[2] = v3_add(q.o, v3_add(q.u, q.v));
    p[3] = v3_add(q.o, q.v);
}

static para_t quad_xform(para_t q, const double m[3][3], double scale, vec3_t shift)
{
    para_t r;
    vec3_t *src[3] = {&q.o, &q.u, &q.v}, *dst[3] = {&r.o, &r.u, &r.v};
    for (int i = 0; i < 3; i++) {
        vec3_t a = *src[i];
        vec3_t b = v3(m[0][0] * a.x + m[0][1] * a.y + m[0][2] * a.z,
                      m[1][0] * a.x + m[1][1] * a.y + m[1][2] * a.z,
                      m[2][0] * a.x + m[2][1] * a.y + m[2][2] * a.z);
        *dst[i] = v3_scale(b, scale);
    }
    r.o = v3_add(r.o, shift);
    return r;
}

/* A rotation from three angles. */
static void rotation(double a, double b, double c, double m[3][3])
{
    double ca = cos(a), sa = sin(a), cb = cos(b), sb = sin(b), cc = cos(c), sc = sin(c);
    double rz[3][3] = {{ca, -sa, 0}, {sa, ca, 0}, {0, 0, 1}};
    double ry[3][3] = {{cb, 0, sb}, {0, 1, 0}, {-sb, 0, cb}};
    double rx[3][3] = {{1, 0, 0}, {0, cc, -sc}, {0, sc, cc}};
    double t[3][3];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            t[i][j] = 0;
            for (int k = 0; k < 3; k++)
                t[i][j] += ry[i][k] * rx[k][j];
        }
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            m[i][j] = 0;
            for (int k = 0; k < 3; k++)
                m[i][j] += rz[i][k] * t[k][j];
        }
}

static vec3_t poly_normal(const vec3_t *p, int n)
{
    vec3_t a = {0, 0, 0};
    for (int k = 2; k < n; k++)
        a = v3_add(a, v3_cross(v3_sub(p[k - 1], p[0]), v3_sub(p[k], p[0])));
    return v3_norm(a);
}

static double poly_area(const vec3_t *p, int n)
{
    vec3_t a = {0, 0, 0};
    for (int k = 2; k < n; k++)
        a = v3_add(a, v3_cross(v3_sub(p[k - 1], p[0]), v3_sub(p[k], p[0])));
    return 0.5 * v3_len(a);
}

/* A random convex polygon: npts points on an ellipse with radii (rx, ry)
 * in the plane through c with front normal nrm, counter-clockwise. */
static int random_convex(cursor_t *cu, vec3_t c, vec3_t nrm, double rx, double ry, vec3_t *out)
{
    int n = 3 + (int)(urand(cu) * 6); /* 3..8 */
    vec3_t up = fabs(nrm.z) < 0.9 ? v3(0, 0, 1) : v3(1, 0, 0);
    vec3_t e1 = v3_norm(v3_cross(up, nrm)), e2 = v3_cross(nrm, e1);
    double ang[16];
    for (int i = 0; i < n; i++)
        ang[i] = urand(cu) * 2 * M_PI;
    for (int i = 1; i < n; i++) /* insertion sort */
        for (int j = i; j > 0 && ang[j] < ang[j - 1]; j--) {
            double t = ang[j];
            ang[j] = ang[j - 1];
            ang[j - 1] = t;
        }
    for (int i = 0; i < n; i++)
        out[i] = v3_add(c, v3_add(v3_scale(e1, rx * cos(ang[i])), v3_scale(e2, ry * sin(ang[i]))));
    return n;
}

/* Gauss-Legendre nodes and weights on [0, 1], by Newton on P_q. */
#define GL_MAX 32
static void gauss01(int q, double *x, double *w)
{
    ASSERT(q >= 1 && q <= GL_MAX);
    for (int i = 0; i < q; i++) {
        double z = cos(M_PI * (i + 0.75) / (q + 0.5)), dp = 1;
        for (int it = 0; it < 100; it++) {
            double p0 = 1, p1 = z; /* P_0, P_1, then up to P_q-1, P_q */
            for (int j = 2; j <= q; j++) {
                double p2 = ((2 * j - 1) * z * p1 - (j - 1) * p0) / j;
                p0 = p1;
                p1 = p2;
            }
            dp = q * (z * p1 - p0) / (z * z - 1);
            double dz = p1 / dp;
            z -= dz;
            if (fabs(dz) < 1e-16)
                break;
        }
        x[i] = 0.5 * (1 - z);
        w[i] = 1.0 / ((1 - z * z) * dp * dp);
    }
}

typedef double (*pointfn)(vec3_t p, void *ctx);

/* Cell boundary i of c on [0, 1], graded as a power towards 0, or with
 * `both` towards both ends. */
static double graded(int i, int c, double grade, int both)
{
    if (!both)
        return pow((double)i / c, grade);
    if (2 * i <= c)
        return 0.5 * pow(2.0 * i / c, grade);
    return 1 - 0.5 * pow(2.0 * (c - i) / c, grade);
}

/* Integral of f over a parallelogram: c x c cells of q x q Gauss points.
 * With grade > 1 the cells shrink towards the edge s = 0 and towards the
 * corners t = 0 and t = 1 on it: where a receiver touches a shooter along
 * s = 0, F(p) is smooth along the edge but not at its ends (it depends on
 * the direction from which a corner is approached), and a uniform grid
 * converges only like h^2 there. */
static double integrate_quad(para_t r, pointfn f, void *ctx, int c, int q, double grade)
{
    double x[GL_MAX], w[GL_MAX], sum = 0;
    gauss01(q, x, w);
    for (int i = 0; i < c; i++) {
        double s0 = graded(i, c, grade, 0), s1 = graded(i + 1, c, grade, 0);
        for (int j = 0; j < c; j++) {
            double t0 = graded(j, c, grade, 1), t1 = graded(j + 1, c, grade, 1);
            for (int a = 0; a < q; a++)
                for (int b = 0; b < q; b++) {
                    vec3_t p = quad_at(r, s0 + (s1 - s0) * x[a], t0 + (t1 - t0) * x[b]);
                    sum += w[a] * w[b] * (s1 - s0) * (t1 - t0) * f(p, ctx);
                }
        }
    }
    return sum * quad_area(r);
}

/* Integral of f over a convex polygon: each fan triangle (A, B, C) by the
 * collapsed map A + s (B - A) + s t (C - B), Jacobian 2 area s, with c x c
 * cells of q x q Gauss points. */
static double integrate_poly(const vec3_t *pts, int n, pointfn f, void *ctx, int c, int q)
{
    double x[GL_MAX], w[GL_MAX], sum = 0;
    gauss01(q, x, w);
    for (int k = 1; k + 1 < n; k++) {
        vec3_t A = pts[0], e1 = v3_sub(pts[k], A), e2 = v3_sub(pts[k + 1], pts[k]);
        double jac = v3_len(v3_cross(e1, e2)), part = 0;
        for (int i = 0; i < c; i++)
            for (int j = 0; j < c; j++)
                for (int a = 0; a < q; a++)
                    for (int b = 0; b < q; b++) {
                        double s = (i + x[a]) / c, t = (j + x[b]) / c;
                        vec3_t p = v3_add(A, v3_add(v3_scale(e1, s), v3_scale(e2, s * t)));
                        part += w[a] * w[b] * s * f(p, ctx);
                    }
        sum += part * jac / ((double)c * c);
    }
    return sum;
}

/* ff_point_polygon as a function of the receiver point. */
typedef struct ffctx {
    vec3_t n;          /* receiver normal */
    const vec3_t *pts; /* shooter */
    int npts;
} ffctx_t;

static double ff_at(vec3_t p, void *ctx)
{
    ffctx_t *c = ctx;
    return ff_point_polygon(p, c->n, c->pts, c->npts);
}

/* The area method: F(receiver -> shooter) as the mean over the receiver of
 * the exact point-to-polygon kernel. */
static double area_method(para_t r, para_t s, int c, int q, double grade)
{
    vec3_t sp[4];
    quad_pts(s, sp);
    ffctx_t ctx = {quad_normal(r), sp, 4};
    return integrate_quad(r, ff_at, &ctx, c, q, grade) / quad_area(r);
}

/* The point method: both quads cut into n x n sub-patches, point-to-point
 * between their centres, averaged over the receiver's sub-patches. */
static double point_method(para_t r, para_t s, int n)
{
    vec3_t nr = quad_normal(r), ns = quad_normal(s);
    double as = quad_area(s) / ((double)n * n), sum = 0;
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            vec3_t ci = quad_at(r, (i + 0.5) / n, (j + 0.5) / n);
            for (int k = 0; k < n; k++)
                for (int l = 0; l < n; l++)
                    sum += ff_point_point(ci, nr, quad_at(s, (k + 0.5) / n, (l + 0.5) / n), ns, as);
        }
    return sum / ((double)n * n);
}

/* The kernel max(0, cos_i) cos_j / (pi d^2) for a point x of a polygon
 * (unit normal nq) seen from p (unit normal n). */
typedef struct kctx {
    vec3_t p, n, nq;
} kctx_t;

static double kernel_at(vec3_t x, void *ctx)
{
    kctx_t *k = ctx;
    vec3_t d = v3_sub(x, k->p);
    double d2 = v3_dot(d, d);
    double ci = v3_dot(k->n, d), cj = -v3_dot(k->nq, d);
    if (ci <= 0 || cj <= 0)
        return 0;
    return ci * cj / (M_PI * d2 * d2);
}

/* Direct integration of the kernel over the part of the polygon above p's
 * horizon, the clip done by winding.c: an independent route to the same
 * value, valid when p is not on the polygon. */
static double kernel_integral(vec3_t p, vec3_t n, const vec3_t *pts, int npts, int c, int q)
{
    vec3_t nq = poly_normal(pts, npts);
    if (v3_dot(nq, v3_sub(p, pts[0])) <= 0)
        return 0;
    winding_t *w = winding_from_points(pts, npts);
    plane_t horizon = {n, v3_dot(n, p)};
    w = winding_clip(w, horizon, 0, 0);
    if (!w)
        return 0;
    kctx_t k = {p, n, nq};
    double v = integrate_poly(w->p, w->n, kernel_at, &k, c, q);
    winding_free(w);
    return v;
}

/* Ray counting: F = (1/pi) * integral of cos over the directions that hit
 * the polygon's front, by the Nusselt analogue -- the fraction of the unit
 * disk (a g x g midpoint grid) whose lifted direction hits, times 1/pi. */
static double hemisphere_ff(vec3_t p, vec3_t n, const vec3_t *pts, int npts, int g)
{
    vec3_t nq = poly_normal(pts, npts);
    vec3_t up = fabs(n.z) < 0.9 ? v3(0, 0, 1) : v3(1, 0, 0);
    vec3_t e1 = v3_norm(v3_cross(up, n)), e2 = v3_cross(n, e1);
    double h = 2.0 / g, off = v3_dot(nq, v3_sub(pts[0], p));
    long hits = 0;
    for (int i = 0; i < g; i++) {
        double x = -1 + (i + 0.5) * h;
        for (int j = 0; j < g; j++) {
            double y = -1 + (j + 0.5) * h, zz = 1 - x * x - y * y;
            if (zz <= 0)
                continue;
            vec3_t d = v3_add(v3_add(v3_scale(e1, x), v3_scale(e2, y)), v3_scale(n, sqrt(zz)));
            double den = v3_dot(d, nq);
            if (den >= 0)
                continue; /* parallel, or reaching the back */
            double t = off / den;
            if (t <= 0)
                continue;
            vec3_t hp = v3_add(p, v3_scale(d, t));
            int in = 1;
            for (int k = 0; k < npts && in; k++) {
                vec3_t a = pts[k], b = pts[(k + 1) % npts];
                in = v3_dot(v3_cross(v3_sub(b, a), v3_sub(hp, a)), nq) >= 0;
            }
            hits += in;
        }
    }
    return hits * h * h / M_PI;
}

/* Howell's catalogue, configuration C-11: parallel, directly opposed
 * rectangles a x b at distance c. */
static double howell_parallel(double a, double b, double c)
{
    double X = a / c, Y = b / c, X2 = X * X, Y2 = Y * Y;
    double sx = sqrt(1 + X2), sy = sqrt(1 + Y2);
    return 2 / (M_PI * X * Y) *
           (0.5 * log((1 + X2) * (1 + Y2) / (1 + X2 + Y2)) + X * sy * atan(X / sy) +
            Y * sx * atan(Y / sx) - X * atan(X) - Y * atan(Y));
}

/* Configuration C-14: rectangles sharing an edge of length l at 90 degrees;
 * from the one of width w to the one of height h. */
static double howell_perp(double l, double w, double h)
{
    double W = w / l, H = h / l, W2 = W * W, H2 = H * H, s = sqrt(H2 + W2);
    double lg = log((1 + W2) * (1 + H2) / (1 + W2 + H2)) +
                W2 * log(W2 * (1 + W2 + H2) / ((1 + W2) * (W2 + H2))) +
                H2 * log(H2 * (1 + H2 + W2) / ((1 + H2) * (H2 + W2)));
    return 1 / (M_PI * W) * (W * atan(1 / W) + H * atan(1 / H) - s * atan(1 / s) + 0.25 * lg);
}

/* From a point on the axis of a regular N-gon (circumradius R, parallel,
 * at height h): F = (1/2 pi) * integral over the azimuth of
 * rho^2 / (h^2 + rho^2), with rho = a / cos(phi) (a the apothem) over each
 * of the N sectors, which integrates to the expression below. */
static double ngon_axis(double R, double h, int N)
{
    double a = R * cos(M_PI / N), s = sqrt(h * h + a * a);
    return N / M_PI * (a / s) * atan(a * tan(M_PI / N) / s);
}

/* Regular N-gon at height h facing down (clockwise seen from above). */
static void ngon(double R, double h, int N, double phase, vec3_t *out)
{
    for (int k = 0; k < N; k++) {
        double phi = phase - 2 * M_PI * k / N;
        out[k] = v3(R * cos(phi), R * sin(phi), h);
    }
}

static double rel_err(double got, double want)
{
    return fabs(got - want) / fabs(want);
}

/* The direction along which ff_point_polygon takes its limits, rederived:
 * along p's tangent plane towards the polygon's front. */
static vec3_t approach_dir(vec3_t n, vec3_t nq)
{
    vec3_t t = v3_sub(nq, v3_scale(n, v3_dot(nq, n)));
    return v3_len(t) > 1e-9 ? v3_norm(t) : nq;
}

/* Unit squares: the floor [0,1]^2 (up), the opposed ceiling at z = 1
 * (down) and the wall x = 0 (facing +x), sharing the floor's edge s = 0. */
static const para_t FLOOR = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}};
static const para_t CEIL = {{0, 0, 1}, {0, 1, 0}, {1, 0, 0}};
static const para_t WALL = {{0, 0, 0}, {0, 1, 0}, {0, 0, 1}};

/* ---- closed forms --------------------------------------------------------- */

TEST(formfactor_howell_closed_forms)
{
    /* The closed forms reproduce the catalogue's tabulated values... */
    ASSERT_NEAR(howell_parallel(1, 1, 1), 0.199825, 5e-7);
    ASSERT_NEAR(howell_perp(1, 1, 1), 0.200044, 5e-7);
    /* ...and their limits: far apart, the point-to-point kernel a b /
     * (pi c^2); close together, 1; a narrow wall seen from a wide floor
     * gets little, and the perpendicular pair obeys reciprocity. */
    ASSERT(rel_err(howell_parallel(1, 1, 100), 1 / (M_PI * 1e4)) < 1e-3);
    ASSERT_NEAR(howell_parallel(1000, 1000, 1), 1.0, 3e-3);
    ASSERT(howell_perp(1, 10, 0.1) < howell_perp(1, 0.1, 10));
    ASSERT(rel_err(2 * howell_perp(1, 2, 0.5), 0.5 * howell_perp(1, 0.5, 2)) < 1e-12);
}

TEST(formfactor_parallel_squares)
{
    double want = howell_parallel(1, 1, 1);
    double got = area_method(FLOOR, CEIL, 4, 8, 1);
    fprintf(stderr, "  parallel unit squares: area method %.9f, Howell %.9f, rel err %.2e\n",
            got, want, rel_err(got, want));
    ASSERT(rel_err(got, want) < 1e-3);
    ASSERT(rel_err(got, want) < 1e-6); /* what a smooth integrand allows */
    /* Other aspect ratios and distances, same formula. */
    double dims[][3] = {{2, 1, 0.5}, {1, 3, 2}, {0.2, 0.3, 1}, {5, 5, 0.25}};
    for (int i = 0; i < 4; i++) {
        double a = dims[i][0], b = dims[i][1], c = dims[i][2];
        para_t r = {{0, 0, 0}, {a, 0, 0}, {0, b, 0}}, s = {{0, 0, c}, {0, b, 0}, {a, 0, 0}};
        double g = area_method(r, s, 8, 8, 1), w = howell_parallel(a, b, c);
        fprintf(stderr, "  parallel %gx%g at %g: %.9f vs %.9f (rel %.1e)\n", a, b, c, g, w, rel_err(g, w));
        ASSERT(rel_err(g, w) < 1e-5);
    }
}

TEST(formfactor_perpendicular_squares)
{
    double want = howell_perp(1, 1, 1);
    /* F(p) is smooth along the shared edge (1/2 on it) but singular at
     * its ends, where it depends on the direction of approach: grade the
     * cells towards both corners. */
    double got = area_method(FLOOR, WALL, 16, 8, 4);
    fprintf(stderr, "  perpendicular unit squares: area method %.9f, Howell %.9f, rel err %.2e\n",
            got, want, rel_err(got, want));
    ASSERT(rel_err(got, want) < 1e-3);
    ASSERT(rel_err(got, want) < 1e-5);
    /* Unequal sides: which rectangle is "from" matters. */
    double dims[][3] = {{1, 2, 0.5}, {1, 0.5, 2}, {2, 1, 3}};
    for (int i = 0; i < 3; i++) {
        double l = dims[i][0], w = dims[i][1], h = dims[i][2];
        para_t r = {{0, 0, 0}, {w, 0, 0}, {0, l, 0}}, s = {{0, 0, 0}, {0, l, 0}, {0, 0, h}};
        double g = area_method(r, s, 16, 8, 4), x = howell_perp(l, w, h);
        fprintf(stderr, "  perpendicular l=%g w=%g h=%g: %.9f vs %.9f (rel %.1e)\n", l, w, h, g, x,
                rel_err(g, x));
        ASSERT(rel_err(g, x) < 1e-5);
    }
}

TEST(formfactor_disk_on_axis)
{
    double ratios[] = {0.1, 0.5, 1, 2, 10};
    vec3_t p = v3(0, 0, 0), n = v3(0, 0, 1);
    vec3_t pts[FF_MAX_POINTS];
    for (int r = 0; r < 5; r++) {
        double R = ratios[r], h = 1;
        /* Regular N-gons against their own exact on-axis value. */
        int sizes[] = {3, 4, 5, 7, 16, 33, FF_MAX_POINTS};
        for (int s = 0; s < 7; s++) {
            int N = sizes[s];
            ngon(R, h, N, 0.3 * s, pts);
            double got = ff_point_polygon(p, n, pts, N), want = ngon_axis(R, h, N);
            ASSERT(rel_err(got, want) < 1e-12);
        }
        /* The disk as a fan of 4096 thin triangles: additivity, and the
         * N-gon's deficit (relative (pi/N)^2 ~ 6e-7) below the tolerance. */
        enum { NT = 4096 };
        double sum = 0;
        for (int k = 0; k < NT; k++) {
            double a0 = -2 * M_PI * k / NT, a1 = -2 * M_PI * (k + 1) / NT;
            vec3_t tri[3] = {v3(0, 0, h), v3(R * cos(a0), R * sin(a0), h), v3(R * cos(a1), R * sin(a1), h)};
            sum += ff_point_polygon(p, n, tri, 3);
        }
        double disk = R * R / (R * R + h * h);
        fprintf(stderr, "  disk R/h=%g: fan %.10f, N-gon exact %.10f, disk %.10f\n", R, sum,
                ngon_axis(R, h, NT), disk);
        ASSERT(rel_err(sum, ngon_axis(R, h, NT)) < 1e-11);
        ASSERT(rel_err(sum, disk) < 2e-6);
        ASSERT(rel_err(ngon_axis(R, h, 1 << 20), disk) < 1e-11); /* the closed form's limit */
    }
}

/* ---- the closed cube ------------------------------------------------------ */

/* The unit cube's faces, facing inwards. */
static void cube_faces(para_t f[6])
{
    para_t c[6] = {
        {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}}, /* z = 0, +z */
        {{0, 0, 1}, {0, 1, 0}, {1, 0, 0}}, /* z = 1, -z */
        {{0, 0, 0}, {0, 1, 0}, {0, 0, 1}}, /* x = 0, +x */
        {{1, 0, 0}, {0, 0, 1}, {0, 1, 0}}, /* x = 1, -x */
        {{0, 0, 0}, {0, 0, 1}, {1, 0, 0}}, /* y = 0, +y */
        {{0, 1, 0}, {1, 0, 0}, {0, 0, 1}}, /* y = 1, -y */
    };
    memcpy(f, c, sizeof c);
}

/* Sum over the other five faces, and the face's view of itself. */
static double cube_sum(const para_t f[6], int face, double s, double t, double *self)
{
    vec3_t p = quad_at(f[face], s, t), n = quad_normal(f[face]), pts[4];
    double sum = 0;
    for (int g = 0; g < 6; g++) {
        quad_pts(f[g], pts);
        double v = ff_point_polygon(p, n, pts, 4);
        ASSERT(isfinite(v) && v >= 0 && v <= 1);
        if (g == face)
            *self = v;
        else
            sum += v;
    }
    return sum;
}

TEST(formfactor_closed_cube)
{
    para_t f[6];
    cube_faces(f);
    for (int i = 0; i < 6; i++) /* the faces do face inwards */
        ASSERT(v3_dot(quad_normal(f[i]), v3_sub(v3(0.5, 0.5, 0.5), quad_at(f[i], 0.5, 0.5))) > 0);
    cursor_t cu = {rng_hash(11, 0, 0, 0, 0), 0};
    /* Parameters near and on the edges: exact, 1e-13, 1e-9, 1e-6 away. */
    const double edge[] = {0, 1e-13, 1e-9, 1e-6, 1 - 1e-6, 1 - 1e-9, 1};
    double worst = 0;
    int count = 0;
    for (int face = 0; face < 6; face++) {
        for (int i = 0; i < 300; i++) {
            double s = urand(&cu), t = urand(&cu);
            int kind = i % 4;
            if (kind == 1)
                s = edge[(int)(urand(&cu) * 7)]; /* near or on an edge */
            if (kind == 2 && i % 8 == 2) {       /* near a corner, not on it */
                s = edge[1 + (int)(urand(&cu) * 5)];
                t = edge[1 + (int)(urand(&cu) * 5)];
            }
            if (kind == 3 && i % 8 == 3) { /* on an edge, near a corner */
                s = edge[(int)(urand(&cu) * 2) * 6];
                t = edge[1 + (int)(urand(&cu) * 5)];
            }
            double self = -1, sum = cube_sum(f, face, s, t, &self);
            ASSERT(self == 0); /* a plane face cannot see itself */
            worst = fmax(worst, fabs(sum - 1));
            count++;
        }
    }
    fprintf(stderr, "  %d points: worst |sum - 1| = %.2e\n", count, worst);
    ASSERT(worst < 1e-9);

    /* Exactly at a corner the limit depends on the direction of approach,
     * which each wall takes along its own normal: finite, bounded, but the
     * sum is not 1 there (a measure-zero set; see formfactor.h). */
    double self, sum = cube_sum(f, 0, 0, 0, &self);
    fprintf(stderr, "  exactly at a corner: sum = %.6f\n", sum);
    ASSERT(sum > 0.5 && sum <= 1 + 1e-12);

    /* The same cube rotated, scaled by 1e3 and moved: points at least 1e-6
     * from its edges (closer, the rounding of the rotated input, not the
     * kernel, limits what can be resolved: the problem is ill-conditioned
     * like 1e-16 / distance). */
    double m[3][3];
    rotation(0.3, -1.1, 2.2, m);
    para_t g[6];
    for (int i = 0; i < 6; i++)
        g[i] = quad_xform(f[i], m, 1e3, v3(-250, 1e3, 77));
    worst = 0;
    for (int face = 0; face < 6; face++)
        for (int i = 0; i < 200; i++) {
            double s = urange(&cu, 1e-6, 1 - 1e-6), t = urange(&cu, 1e-6, 1 - 1e-6);
            sum = cube_sum(g, face, s, t, &self);
            ASSERT(self < 1e-12);
            worst = fmax(worst, fabs(sum - 1));
        }
    fprintf(stderr, "  rotated, scaled cube: worst |sum - 1| = %.2e\n", worst);
    ASSERT(worst < 1e-9);
}

TEST(formfactor_behind_is_zero)
{
    cursor_t cu = {rng_hash(12, 0, 0, 0, 0), 0};
    vec3_t pts[16];
    for (int i = 0; i < 2000; i++) {
        vec3_t nq = rand_dir(&cu);
        int np = random_convex(&cu, v3(0, 0, 0), nq, urange(&cu, 0.1, 2), urange(&cu, 0.1, 2), pts);
        /* Anywhere strictly behind the plane, any normal. */
        vec3_t p = v3_add(v3(urange(&cu, -3, 3), urange(&cu, -3, 3), urange(&cu, -3, 3)),
                          v3_scale(nq, -urange(&cu, 1e-6, 3)));
        double d = v3_dot(v3_sub(p, pts[0]), nq);
        if (d >= -1e-6)
            p = v3_sub(p, v3_scale(nq, d + 1e-3));
        ASSERT(ff_point_polygon(p, rand_dir(&cu), pts, np) == 0);
        /* In front but facing away: the polygon is below the horizon. */
        vec3_t q = v3_add(pts[0], v3_scale(nq, urange(&cu, 0.5, 2)));
        vec3_t away = v3_norm(v3_sub(q, pts[0]));
        int below = 1;
        for (int k = 0; k < np; k++)
            below &= v3_dot(v3_sub(pts[k], q), away) < 0;
        if (below)
            ASSERT(ff_point_polygon(q, away, pts, np) == 0);
    }
    /* The point method too: either cosine <= 0 gives 0. */
    ASSERT(ff_point_point(v3(0, 0, 0), v3(0, 0, 1), v3(0, 0, 1), v3(0, 0, 1), 1) == 0);
    ASSERT(ff_point_point(v3(0, 0, 0), v3(0, 0, -1), v3(0, 0, 1), v3(0, 0, -1), 1) == 0);
    ASSERT(ff_point_point(v3(0, 0, 0), v3(0, 0, 1), v3(0, 0, 0), v3(0, 0, -1), 1) == 0);
    ASSERT(rel_err(ff_point_point(v3(0, 0, 0), v3(0, 0, 1), v3(0, 0, 2), v3(0, 0, -1), 3), 3 / (4 * M_PI)) < 1e-15);
}

/* ---- the point method's error --------------------------------------------- */

TEST(formfactor_point_method_errors)
{
    double par = howell_parallel(1, 1, 1), perp = howell_perp(1, 1, 1);
    double area_par = area_method(FLOOR, CEIL, 4, 8, 1);
    double area_perp = area_method(FLOOR, WALL, 16, 8, 4);
    double e_area_par = rel_err(area_par, par), e_area_perp = rel_err(area_perp, perp);
    int subdiv[] = {1, 4, 16, 32};
    double e_par[4], e_perp[4], v_perp[4];
    fprintf(stderr, "  relative error vs Howell (area method: parallel %.1e, perpendicular %.1e)\n",
            e_area_par, e_area_perp);
    fprintf(stderr, "  %8s %14s %14s\n", "n x n", "parallel", "perpendicular");
    for (int i = 0; i < 4; i++) {
        int n = subdiv[i];
        double a = point_method(FLOOR, CEIL, n), b = point_method(FLOOR, WALL, n);
        e_par[i] = rel_err(a, par);
        e_perp[i] = rel_err(b, perp);
        v_perp[i] = b;
        fprintf(stderr, "  %5dx%-3d %+13.2e%% %+13.2e%%\n", n, n, 100 * (a - par) / par,
                100 * (b - perp) / perp);
    }
    /* Parallel squares: the point method converges (second order). */
    ASSERT(e_par[0] > e_par[1] && e_par[1] > e_par[2] && e_par[2] > e_par[3]);
    ASSERT(e_par[2] < 1e-2);
    /* At contact it overestimates at every subdivision, converges only
     * slowly, and at the finest still errs far more than the area method. */
    for (int i = 0; i < 4; i++)
        ASSERT(v_perp[i] > perp);
    ASSERT(e_perp[3] > 10 * e_area_perp);
    ASSERT(e_perp[3] > 10 * e_par[3]);

    /* The cause, pair by pair: two sub-patches that meet at the edge. The
     * configuration is self-similar, so at any subdivision the point
     * kernel between their centres gives 1/pi (the unit-square value),
     * against the exact 0.200044: +59%. */
    for (int i = 0; i < 4; i++) {
        int n = subdiv[i];
        para_t r = {{0, 0.5 - 0.5 / n, 0}, {1.0 / n, 0, 0}, {0, 1.0 / n, 0}};
        para_t s = {{0, 0.5 - 0.5 / n, 0}, {0, 1.0 / n, 0}, {0, 0, 1.0 / n}};
        double pt = ff_point_point(quad_at(r, 0.5, 0.5), quad_normal(r), quad_at(s, 0.5, 0.5),
                                   quad_normal(s), quad_area(s));
        double ex = area_method(r, s, 16, 8, 4);
        ASSERT(rel_err(pt, 1 / M_PI) < 1e-12);
        ASSERT(rel_err(ex, perp) < 1e-5);
        ASSERT(pt > 1.5 * ex);
    }
    /* And the kernel is unbounded: a sub-patch centre close to another's
     * makes the point-to-point "form factor" exceed 1. */
    ASSERT(ff_point_point(v3(0.01, 0.5, 0), v3(0, 0, 1), v3(0, 0.5, 0.01), v3(1, 0, 0), 0.01) > 1);
}

/* ---- reciprocity and scale ------------------------------------------------- */

TEST(formfactor_reciprocity)
{
    cursor_t cu = {rng_hash(13, 0, 0, 0, 0), 0};
    vec3_t p1[16], p2[16];
    double worst = 0;
    for (int trial = 0; trial < 6; trial++) {
        vec3_t n1 = v3(0, 0, 1);
        int k1 = random_convex(&cu, v3(0, 0, 0), n1, urange(&cu, 0.4, 1), urange(&cu, 0.4, 1), p1);
        /* Above, tilted up to ~56 degrees, so that parts of each may lie
         * behind the other's plane or below its horizon. */
        double tilt = trial < 3 ? 0.6 : 1.5;
        vec3_t n2 = v3_norm(v3(urange(&cu, -tilt, tilt), urange(&cu, -tilt, tilt), -1));
        vec3_t c2 = v3(urange(&cu, -0.5, 0.5), urange(&cu, -0.5, 0.5), urange(&cu, 1, 1.5));
        int k2 = random_convex(&cu, c2, n2, urange(&cu, 0.3, 0.8), urange(&cu, 0.3, 0.8), p2);
        for (int k = 0; k < k2; k++)
            ASSERT(p2[k].z > 0.1); /* not intersecting */
        ffctx_t c12 = {n1, p2, k2}, c21 = {n2, p1, k1};
        double a1f12 = integrate_poly(p1, k1, ff_at, &c12, 10, 6);
        double a2f21 = integrate_poly(p2, k2, ff_at, &c21, 10, 6);
        double e = rel_err(a1f12, a2f21);
        fprintf(stderr, "  %d-gon -> %d-gon: A1 F12 = %.8f, A2 F21 = %.8f (rel %.1e), F12 = %.5f\n",
                k1, k2, a1f12, a2f21, e, a1f12 / poly_area(p1, k1));
        ASSERT(a1f12 > 0);
        worst = fmax(worst, e);
    }
    ASSERT(worst < 1e-3);
}

TEST(formfactor_scale_invariance)
{
    cursor_t cu = {rng_hash(14, 0, 0, 0, 0), 0};
    enum { NCFG = 64 };
    vec3_t base[16], sc[16];
    double worst_shift = 0;
    for (int cfg = 0; cfg < NCFG; cfg++) {
        vec3_t p, n;
        int np;
        switch (cfg % 4) {
        case 0: /* random, in front */
            np = random_convex(&cu, v3(0, 0, 0), rand_dir(&cu), urange(&cu, 0.2, 2), urange(&cu, 0.2, 2), base);
            p = v3_add(v3_scale(poly_normal(base, np), urange(&cu, 0.1, 2)), v3(urange(&cu, -1, 1), urange(&cu, -1, 1), 0));
            n = rand_dir(&cu);
            break;
        case 1: /* on an edge of a perpendicular polygon */
            quad_pts(WALL, base), np = 4;
            p = v3(0, urand(&cu), 0), n = v3(0, 0, 1);
            break;
        case 2: /* in the polygon's plane, outside it */
            quad_pts(WALL, base), np = 4;
            p = v3(0, urange(&cu, 1.5, 3), urange(&cu, -1, 2)), n = v3_norm(v3(urange(&cu, 0, 1), 0, 1));
            break;
        default: /* crossing the horizon */
            quad_pts(WALL, base), np = 4;
            p = v3(urange(&cu, 0.1, 1), urange(&cu, 0, 1), urange(&cu, 0.2, 0.8)), n = v3(0, 0, 1);
            break;
        }
        double f1 = ff_point_polygon(p, n, base, np);
        double scales[] = {1e-3, 1e5};
        for (int s = 0; s < 2; s++) {
            for (int k = 0; k < np; k++)
                sc[k] = v3_scale(base[k], scales[s]);
            double fs = ff_point_polygon(v3_scale(p, scales[s]), n, sc, np);
            ASSERT(fabs(fs - f1) <= 1e-9 * f1 + 1e-15);
        }
        /* Moved 1e3 from the origin, the coordinates carry 1e-13 of
         * rounding: the points on an edge or a plane are still recognised
         * as on it, and F agrees to what that rounding allows. */
        vec3_t shift = v3(1e3, -2e3, 5e2);
        for (int k = 0; k < np; k++)
            sc[k] = v3_add(base[k], shift);
        double ft = ff_point_polygon(v3_add(p, shift), n, sc, np);
        worst_shift = fmax(worst_shift, fabs(ft - f1));
        ASSERT(fabs(ft - f1) <= 1e-9);
    }
    fprintf(stderr, "  moved 1e3 away: worst |dF| = %.1e\n", worst_shift);
}

/* ---- robustness -------------------------------------------------------------- */

TEST(formfactor_contact_limits)
{
    vec3_t wall[4], n = v3(0, 0, 1);
    quad_pts(WALL, wall);
    /* A floor point on the wall's bottom edge, away from its ends: seen
     * from just inside the floor, every direction towards the wall
     * (x < 0) hits it close by, so the limit is exactly 1/2. Also against
     * rays counted from just inside, and continuity. */
    for (int i = 0; i < 3; i++) {
        vec3_t p = v3(0, 0.2 + 0.3 * i, 0);
        double f = ff_point_polygon(p, n, wall, 4);
        double near = ff_point_polygon(v3(1e-9, p.y, 0), n, wall, 4);
        double rays = hemisphere_ff(v3(1e-7, p.y, 0), n, wall, 4, 1200);
        fprintf(stderr, "  on the edge at y=%.1f: %.6f, 1e-9 inside %.6f, rays %.6f\n", p.y, f, near, rays);
        ASSERT_NEAR(f, 0.5, 1e-12);
        ASSERT_NEAR(f, near, 1e-6);
        ASSERT_NEAR(f, rays, 2e-3);
    }
    /* At the end of the edge (the wall's corner), a quarter: half of the
     * directions towards the wall pass beside it. */
    ASSERT_NEAR(ff_point_polygon(v3(0, 0, 0), n, wall, 4), 0.25, 1e-12);
    ASSERT_NEAR(hemisphere_ff(v3(1e-7, 0, 0), n, wall, 4, 1200), 0.25, 2e-3);

    /* Walls leaning over the floor (acute contact) and away from it
     * (obtuse): the limit is the one from inside the floor, not from along
     * the wall's normal (which for the acute wall comes from below). */
    double lean[] = {1, -1, 0.3, -3};
    for (int i = 0; i < 4; i++) {
        vec3_t d = v3_norm(v3(lean[i], 0, 1)); /* up the wall */
        vec3_t w[4] = {{0, 0, 0}, {0, 1, 0}, v3_add(v3(0, 1, 0), d), d};
        vec3_t nq = poly_normal(w, 4);
        ASSERT(nq.x > 0); /* faces the floor's side */
        vec3_t p = v3(0, 0.4, 0);
        double f = ff_point_polygon(p, n, w, 4);
        double near = ff_point_polygon(v3(1e-9, 0.4, 0), n, w, 4);
        double rays = hemisphere_ff(v3(1e-7, 0.4, 0), n, w, 4, 1200);
        /* Exactly: in the cross-section the directions from the floor's
         * +x (angle 0) round to the wall (angle alpha, the opening of the
         * wedge) miss, those from alpha to pi hit: (1 + cos alpha) / 2. */
        double alpha = atan2(d.z, d.x);
        fprintf(stderr, "  leaning wall at %5.1f deg: %.9f, (1 + cos)/2 %.9f, 1e-9 inside %.9f, rays %.6f\n",
                alpha * 180 / M_PI, f, (1 + cos(alpha)) / 2, near, rays);
        ASSERT_NEAR(f, (1 + cos(alpha)) / 2, 1e-12);
        ASSERT_NEAR(f, near, 1e-6);
        ASSERT_NEAR(f, rays, 2e-3);
    }

    /* Coincident surfaces face to face: the covered fraction of the
     * hemisphere -- 1 inside, 1/2 on an edge, angle/2pi at a vertex, 0
     * outside; facing the same way, 0. */
    vec3_t sq[4];
    quad_pts(FLOOR, sq);
    vec3_t down = v3(0, 0, -1), up = v3(0, 0, 1);
    ASSERT_NEAR(ff_point_polygon(v3(0.3, 0.6, 0), down, sq, 4), 1.0, 1e-12);
    ASSERT_NEAR(ff_point_polygon(v3(0.3, 0, 0), down, sq, 4), 0.5, 1e-12);
    ASSERT_NEAR(ff_point_polygon(v3(1, 0.7, 0), down, sq, 4), 0.5, 1e-12);
    ASSERT_NEAR(ff_point_polygon(v3(1, 1, 0), down, sq, 4), 0.25, 1e-12);
    ASSERT_NEAR(ff_point_polygon(v3(2, 0.5, 0), down, sq, 4), 0.0, 1e-12);
    ASSERT(ff_point_polygon(v3(0.3, 0.6, 0), up, sq, 4) == 0);
    ASSERT(ff_point_polygon(v3(0, 0, 0), up, sq, 4) == 0);
    vec3_t tri[3] = {{0, 0, 0}, {1, 0, 0}, {0.2, 0.5, 0}};
    double alpha = atan2(0.5, 0.2); /* the angle at the first vertex */
    ASSERT_NEAR(ff_point_polygon(v3(0, 0, 0), down, tri, 3), alpha / (2 * M_PI), 1e-12);

    /* A point in the polygon's plane, outside it: seen edge-on, 0 -- also
     * when it lies on the line of one of its edges. */
    ASSERT_NEAR(ff_point_polygon(v3(0, 2, 0), n, wall, 4), 0, 1e-15);
    ASSERT_NEAR(ff_point_polygon(v3(0, 2, 0.5), v3_norm(v3(1, 0, 1)), wall, 4), 0, 1e-15);
}

TEST(formfactor_against_integration)
{
    /* Random configurations, p off the polygon, against the kernel
     * integrated over the horizon-clipped polygon; half of them with the
     * polygon crossing p's horizon. */
    cursor_t cu = {rng_hash(15, 0, 0, 0, 0), 0};
    vec3_t pts[16];
    double worst = 0;
    int crossing = 0, ncase = 0;
    while (ncase < 40) {
        vec3_t nq = rand_dir(&cu);
        int np = random_convex(&cu, v3(0, 0, 0), nq, urange(&cu, 0.3, 1.5), urange(&cu, 0.3, 1.5), pts);
        vec3_t p = v3_add(v3(urange(&cu, -1, 1), urange(&cu, -1, 1), urange(&cu, -1, 1)),
                          v3_scale(nq, urange(&cu, 0.4, 1.5)));
        if (v3_dot(v3_sub(p, pts[0]), nq) < 0.3)
            continue;
        vec3_t n = rand_dir(&cu);
        int pos = 0, neg = 0;
        for (int k = 0; k < np; k++) {
            double d = v3_dot(v3_sub(pts[k], p), n);
            pos += d > 0, neg += d < 0;
        }
        if (ncase % 2 == 0 && !(pos && neg))
            continue; /* even cases must cross the horizon */
        crossing += pos && neg;
        double f = ff_point_polygon(p, n, pts, np);
        double ref = kernel_integral(p, n, pts, np, 8, 10);
        worst = fmax(worst, fabs(f - ref));
        ASSERT_NEAR(f, ref, 1e-8);
        ncase++;
    }
    fprintf(stderr, "  %d cases (%d crossing the horizon): worst |F - integral| = %.2e\n", ncase, crossing, worst);
    /* A hand-made horizon crossing: a tilted wall in front of an upward
     * point, half below its horizon. */
    para_t wq = {{1, -1, -1}, {0.1, 0, 2.1}, {0.3, 2, 0.2}};
    vec3_t w[4];
    quad_pts(wq, w);
    vec3_t p = v3(0, 0.1, 0), n = v3(0, 0, 1);
    ASSERT(poly_normal(w, 4).x < 0);
    double f = ff_point_polygon(p, n, w, 4);
    ASSERT_NEAR(f, kernel_integral(p, n, w, 4, 12, 10), 1e-9);
    ASSERT_NEAR(f, hemisphere_ff(p, n, w, 4, 1000), 1e-3);
}

TEST(formfactor_degenerate_positions)
{
    /* p on vertices, on edges, in the plane, with any normal: finite, in
     * [0, 1], and equal to the limit along the documented direction. */
    cursor_t cu = {rng_hash(16, 0, 0, 0, 0), 0};
    vec3_t pts[16];
    int checked = 0;
    for (int i = 0; i < 3000; i++) {
        vec3_t nq = rand_dir(&cu);
        int np = random_convex(&cu, v3(urange(&cu, -1, 1), 0, 0), nq, urange(&cu, 0.2, 2), urange(&cu, 0.2, 2), pts);
        int k = (int)(urand(&cu) * np);
        vec3_t p;
        switch (i % 3) {
        case 0:
            p = pts[k];
            break;
        case 1:
            p = v3_lerp(pts[k], pts[(k + 1) % np], urand(&cu));
            break;
        default: /* in the plane, anywhere */
            p = v3_add(pts[k], v3_scale(v3_sub(pts[(k + 1) % np], pts[(k + 2) % np]), urange(&cu, -2, 2)));
            break;
        }
        vec3_t n = rand_dir(&cu);
        if (i % 7 == 0)
            n = v3_neg(nq); /* coincident, facing */
        double f = ff_point_polygon(p, n, pts, np);
        ASSERT(isfinite(f) && f >= 0 && f <= 1);
        vec3_t t = approach_dir(n, nq);
        double g = ff_point_polygon(v3_add(p, v3_scale(t, 1e-9)), n, pts, np);
        /* Near a vertex or an edge F varies on the scale of the distance
         * to it, so 1e-9 away along t moves it by about 1e-9 / that
         * distance: keep p 1e-3 from every edge but its own (for a vertex,
         * the two that meet there). At its own vertex or edge the picture
         * is self-similar and the limit is approached linearly. */
        double dv = INFINITY;
        for (int j = 0; j < np; j++) {
            vec3_t a = pts[j], e = v3_sub(pts[(j + 1) % np], a);
            double u = fmin(1, fmax(0, v3_dot(v3_sub(p, a), e) / v3_dot(e, e)));
            int own = (i % 3 == 1 && j == k) || (i % 3 == 0 && (j == k || (j + 1) % np == k));
            if (!own)
                dv = fmin(dv, v3_dist(p, v3_add(a, v3_scale(e, u))));
        }
        if (dv < 1e-3)
            continue;
        ASSERT_NEAR(f, g, 2e-6);
        checked++;
    }
    fprintf(stderr, "  %d degenerate positions checked\n", checked);
    ASSERT(checked > 2500);
}

/* ---- sampling --------------------------------------------------------------- */

TEST(formfactor_sample_inside_and_deterministic)
{
    cursor_t cu = {rng_hash(17, 0, 0, 0, 0), 0};
    vec3_t pts[16];
    static vec3_t a[200], b[200];
    for (int i = 0; i < 100; i++) {
        vec3_t nq = rand_dir(&cu);
        double scale = i % 3 == 0 ? 1e-3 : i % 3 == 1 ? 1 : 1e5;
        int np = random_convex(&cu, v3(scale, -scale, 0.5 * scale), nq, scale * urange(&cu, 0.1, 2),
                               scale * urange(&cu, 0.1, 2), pts);
        int k = 1 + (int)(urand(&cu) * 199);
        uint64_t key = rng_hash(1, (uint64_t)i, 2, 3, 4);
        ASSERT_EQ(ff_sample_polygon(pts, np, k, key, a), k);
        winding_t *w = winding_from_points(pts, np);
        plane_t pl = winding_plane(w);
        for (int j = 0; j < k; j++) {
            ASSERT(v3_finite(a[j]));
            ASSERT(fabs(plane_dist(pl, a[j])) <= 1e-12 * scale);
            ASSERT(winding_contains(w, pl.n, a[j], 1e-12 * scale));
        }
        winding_free(w);
        /* The same key, the same points; another key, other points. */
        ASSERT_EQ(ff_sample_polygon(pts, np, k, key, b), k);
        ASSERT(memcmp(a, b, (size_t)k * sizeof a[0]) == 0);
        ASSERT_EQ(ff_sample_polygon(pts, np, k, rng_hash(1, (uint64_t)i, 2, 3, 5), b), k);
        for (int j = 0; j < k; j++)
            ASSERT(v3_dist(a[j], b[j]) > 0);
    }
    ASSERT_EQ(ff_sample_polygon(pts, 3, 0, 1, a), 0);
    ASSERT_EQ(ff_sample_polygon(pts, 2, 4, 1, a), RB_EINVAL);
    ASSERT_EQ(ff_sample_polygon(pts, FF_MAX_POINTS + 1, 4, 1, a), RB_EINVAL);
    ASSERT_EQ(ff_sample_polygon(pts, 3, -1, 1, a), RB_EINVAL);
}

/* Area of the part of polygon pts inside the axis box [x0,x1] x [y0,y1]
 * (the polygon in the plane z = 0), by winding.c's clip. */
static double area_in_box(const vec3_t *pts, int np, double x0, double x1, double y0, double y1)
{
    winding_t *w = winding_from_points(pts, np);
    plane_t cuts[4] = {{{1, 0, 0}, x0}, {{-1, 0, 0}, -x1}, {{0, 1, 0}, y0}, {{0, -1, 0}, -y1}};
    for (int i = 0; i < 4 && w; i++)
        w = winding_clip(w, cuts[i], 0, 0);
    double a = w ? winding_area(w) : 0;
    winding_free(w);
    return a;
}

TEST(formfactor_sample_uniform)
{
    /* A pentagon with very unequal fan triangles; 8 x 8 cells over its
     * bounding box; counts against N * (cell area in polygon) / A, pooled
     * over many keys and several k (squares and not). */
    vec3_t pts[5] = {{0, 0, 0}, {4, 0, 0}, {4.5, 0.3, 0}, {3, 2, 0}, {0.2, 1.5, 0}};
    double A = poly_area(pts, 5);
    enum { G = 8 };
    double expect[G][G];
    int count[G][G];
    memset(count, 0, sizeof count);
    for (int i = 0; i < G; i++)
        for (int j = 0; j < G; j++)
            expect[i][j] = area_in_box(pts, 5, 4.5 * i / G, 4.5 * (i + 1) / G, 2.0 * j / G, 2.0 * (j + 1) / G) / A;
    static vec3_t out[64];
    int ks[] = {1, 2, 3, 7, 16, 50, 64};
    long total = 0;
    for (int key = 0; key < 3000; key++) {
        int k = ks[key % 7];
        ASSERT_EQ(ff_sample_polygon(pts, 5, k, rng_hash(9, (uint64_t)key, 0, 0, 0), out), k);
        for (int j = 0; j < k; j++) {
            int cx = (int)(out[j].x / 4.5 * G), cy = (int)(out[j].y / 2.0 * G);
            ASSERT(cx >= 0 && cx < G && cy >= 0 && cy < G);
            ASSERT(expect[cx][cy] > 0);
            count[cx][cy]++;
        }
        total += k;
    }
    double chi2 = 0;
    int dof = -1;
    for (int i = 0; i < G; i++)
        for (int j = 0; j < G; j++) {
            double e = expect[i][j] * total;
            if (e < 5)
                continue;
            chi2 += (count[i][j] - e) * (count[i][j] - e) / e;
            dof++;
        }
    fprintf(stderr, "  %ld points: chi2 = %.1f over %d dof\n", total, chi2, dof);
    ASSERT(chi2 < dof + 6 * sqrt(2.0 * dof));

    /* k = 1 is a single uniform point: its mean over keys is the centroid
     * (sd of a coordinate / sqrt(N), bound 5 sd). */
    winding_t *w = winding_from_points(pts, 5);
    vec3_t c = winding_centroid(w), m = {0, 0, 0};
    winding_free(w);
    enum { N = 40000 };
    double sxx = 0;
    for (int key = 0; key < N; key++) {
        ff_sample_polygon(pts, 5, 1, rng_hash(10, (uint64_t)key, 0, 0, 0), out);
        m = v3_add(m, out[0]);
        sxx += (out[0].x - c.x) * (out[0].x - c.x);
    }
    m = v3_scale(m, 1.0 / N);
    double sd = sqrt(sxx / N);
    ASSERT_NEAR(m.x, c.x, 5 * sd / sqrt((double)N));
    ASSERT_NEAR(m.y, c.y, 5 * sd / sqrt((double)N));

    /* Stratification pays: the estimate of the centroid from k = 64 points
     * errs far less than from 64 independent points (sd / 8). */
    double se = 0;
    for (int key = 0; key < 400; key++) {
        ff_sample_polygon(pts, 5, 64, rng_hash(11, (uint64_t)key, 0, 0, 0), out);
        double mx = 0;
        for (int j = 0; j < 64; j++)
            mx += out[j].x / 64;
        se += (mx - c.x) * (mx - c.x);
    }
    double rms = sqrt(se / 400), iid = sd / 8;
    fprintf(stderr, "  centroid from 64 points: rms error %.2e stratified, %.2e independent\n", rms, iid);
    ASSERT(rms < 0.5 * iid);
}

/* The solid angle of a square of side a seen from height h over its
 * centre: 4 asin(a^2 / (a^2 + 4 h^2)); the whole plane tends to 2 pi. */
TEST(ff_solid_angle_square)
{
    for (double h = 0.1; h < 10; h *= 3) {
        double a = 1.3;
        vec3_t q[4] = {v3(-a / 2, -a / 2, 0), v3(a / 2, -a / 2, 0), v3(a / 2, a / 2, 0), v3(-a / 2, a / 2, 0)};
        double want = 4 * asin(a * a / (a * a + 4 * h * h));
        ASSERT_NEAR(ff_solid_angle(v3(0, 0, h), q, 4), want, 1e-12 * want);
        ASSERT_NEAR(ff_solid_angle(v3(0, 0, -h), q, 4), want, 1e-12 * want); /* unsigned */
    }
    double b = 1e6;
    vec3_t big[4] = {v3(-b, -b, 0), v3(b, -b, 0), v3(b, b, 0), v3(-b, b, 0)};
    ASSERT_NEAR(ff_solid_angle(v3(0, 0, 1), big, 4), 2 * M_PI, 1e-5);
}
