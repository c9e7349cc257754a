/*
 * ffkernel.c - the radiosity solver's area kernel (ffkernel.h): the
 * point-to-polygon form factor of formfactor.c's ff_point_polygon,
 * evaluated directly where that is easy, scalar and four receivers at a
 * time.
 *
 * Workload: one call per (shooter, receiver) pair the solver keeps after
 * its facing tests, ~15% of rad_shoot's time on the Cornell box (13% of
 * the receivers fall back to ff_point_polygon's horizon clip).
 *
 * Limits: polygons of at most FF_MAX_POINTS points (asserted by
 * ff_point_polygon on the fallback). The vector path uses GCC/Clang
 * vector extensions and target_clones (AVX2 or the default); with
 * -std=c11 neither contracts into FMA, so every lane gets the scalar
 * code's bits.
 */
#include "ffkernel.h"

#include <math.h>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "formfactor.h"

/* atan2(y, x) for y >= 0, to about 1e-12 absolute: reduced to [0, 1] by
 * symmetry, then to |t| <= tan(pi/12) by atan(t) = pi/6 + atan((t sqrt3 - 1)
 * / (t + sqrt3)) (with t = num / den, as one division), then the Taylor
 * series to t^17. The contour formula's
 * shared edges cancel exactly whatever the accuracy (the same edge seen
 * from both polygons gives the same angle), so a closed room still sums to
 * 1 to rounding. */
static inline double ffkernel__atan2(double y, double x)
{
    double ax = fabs(x), base = 0;
    int swap = y > ax;
    double num = swap ? ax : y, den = swap ? y : ax, t; /* t = num / den in [0, 1] */
    if (num > 0.26794919243112270 * den) { /* t > tan(pi/12): one division either way */
        t = (num * 1.7320508075688772 - den) / (num + den * 1.7320508075688772);
        base = M_PI / 6;
    } else {
        t = num / den;
    }
    double t2 = t * t;
    double a = base + t * (1 + t2 * (-1.0 / 3 + t2 * (1.0 / 5 + t2 * (-1.0 / 7 + t2 * (1.0 / 9 + t2 * (-1.0 / 11 +
               t2 * (1.0 / 13 + t2 * (-1.0 / 15 + t2 * (1.0 / 17)))))))));
    if (swap)
        a = M_PI / 2 - a;
    return x < 0 ? M_PI - a : a;
}

/* A vertex this far below p's horizon (h^2 > FFKERNEL__HORIZON x |r|^2, h < 0)
 * sends ffkernel_area to the clipping kernel; closer, it counts as on the
 * horizon, where the contour formula is continuous (the part below is of
 * second order in h). Patches that meet at a room's corner put vertices
 * on each other's planes, a rounding error to either side. */
#define FFKERNEL__HORIZON 1e-24

/* ff_point_polygon(p, n, pts, np), faster where it is easy: when the whole
 * polygon is on or above p's horizon and p is well off every edge's line,
 * the contour formula needs no clipping and no contact limits, and is
 * evaluated here directly; otherwise ff_point_polygon decides. Agrees with
 * it to about 1e-12 (tested). ffkernel_area_many does the same operations
 * in the same order four receivers at a time: change both together. */
double ffkernel_area(vec3_t p, vec3_t n, const vec3_t *pts, int np)
{
    vec3_t r[FF_MAX_POINTS];
    double rr[FF_MAX_POINTS];
    int below = 0, above = 0;
    for (int k = 0; k < np; k++) {
        r[k] = v3_sub(pts[k], p);
        rr[k] = v3_dot(r[k], r[k]);
        double h = v3_dot(n, r[k]);
        below |= h < 0 && h * h > FFKERNEL__HORIZON * rr[k];
        above |= h > 0;
    }
    if (!above) /* on or below the horizon: nothing reaches p's front */
        return 0;
    if (below)
        return ff_point_polygon(p, n, pts, np);
    double sum = 0;
    for (int k = 0; k < np; k++) {
        int k1 = k + 1 < np ? k + 1 : 0;
        vec3_t a = r[k], b = r[k1];
        vec3_t c = v3_cross(a, b);
        double c2 = v3_dot(c, c);
        /* sin^2 of the angle the edge subtends below 1e-20: p is on (or
         * next to) the edge's line, where the contact limits apply. */
        if (!(c2 > 1e-20 * rr[k] * rr[k1]))
            return ff_point_polygon(p, n, pts, np);
        double lc = sqrt(c2);
        sum += ffkernel__atan2(lc, v3_dot(a, b)) * (v3_dot(n, c) / lc);
    }
    double f = -sum * (0.5 / M_PI);
    return f < 0 ? 0 : f > 1 ? 1 : f;
}

/* Four lanes of doubles and their masks (GCC/Clang vector extensions:
 * element-wise IEEE operations, so each lane gets the bits the scalar code
 * would; compiled for AVX2 where the CPU has it, else as SSE2 pairs, with
 * the same results, since neither contracts into FMA under -std=c11). */
typedef double ffkernel__v4 __attribute__((vector_size(32)));
typedef long long ffkernel__m4 __attribute__((vector_size(32)));

/* Lane-wise m ? a : b (C has no ?: on vectors). Helpers take pointers:
 * 32-byte vectors passed by value would draw GCC's ABI note. */
#define FFKERNEL__SEL(m, a, b) ((ffkernel__v4)(((ffkernel__m4)(a) & (m)) | ((ffkernel__m4)(b) & ~(m))))

/* Lane-wise sqrt (correctly rounded, as sqrt is). On x86-64 as two SSE2
 * vector square roots, valid in both clones below: lane by lane, the
 * store-to-load round trip cost more than all of the kernel's divisions. */
static inline void ffkernel__sqrt4(ffkernel__v4 *x)
{
#if defined(__SSE2__)
    __m128d lo = {(*x)[0], (*x)[1]}, hi = {(*x)[2], (*x)[3]};
    lo = _mm_sqrt_pd(lo);
    hi = _mm_sqrt_pd(hi);
    ffkernel__v4 r = {lo[0], lo[1], hi[0], hi[1]};
    *x = r;
#else
    for (int l = 0; l < 4; l++)
        (*x)[l] = sqrt((*x)[l]);
#endif
}

/* *a = ffkernel__atan2(y, x) on four lanes (y >= 0), both branches computed
 * and selected. */
static inline void ffkernel__atan2_4(ffkernel__v4 *out, const ffkernel__v4 *py, const ffkernel__v4 *px)
{
    const ffkernel__v4 zero = {0, 0, 0, 0};
    ffkernel__v4 y = *py, x = *px;
    ffkernel__m4 neg = x < zero;
    ffkernel__v4 ax = FFKERNEL__SEL(neg, -x, x);
    ffkernel__m4 swap = y > ax;
    ffkernel__v4 num = FFKERNEL__SEL(swap, ax, y), den = FFKERNEL__SEL(swap, y, ax);
    ffkernel__m4 big = num > 0.26794919243112270 * den;
    ffkernel__v4 t = FFKERNEL__SEL(big, num * 1.7320508075688772 - den, num) / FFKERNEL__SEL(big, num + den * 1.7320508075688772, den);
    ffkernel__v4 base = FFKERNEL__SEL(big, zero + M_PI / 6, zero);
    ffkernel__v4 t2 = t * t;
    ffkernel__v4 a = base + t * (1 + t2 * (-1.0 / 3 + t2 * (1.0 / 5 + t2 * (-1.0 / 7 + t2 * (1.0 / 9 + t2 * (-1.0 / 11 +
                t2 * (1.0 / 13 + t2 * (-1.0 / 15 + t2 * (1.0 / 17)))))))));
    a = FFKERNEL__SEL(swap, M_PI / 2 - a, a);
    *out = FFKERNEL__SEL(neg, M_PI - a, a);
}

/* out[j] = ffkernel_area(p[j], n[j], pts, np) for j < m, bit for bit.
 * Clang 14 does not define the symbol of a target_clones function for
 * callers in other files (it emits only the ifunc "name.ifunc"), so the
 * clones are GCC's; a clang build (the fuzz targets) has the default one. */
#if defined(__GNUC__) && !defined(__clang__)
__attribute__((target_clones("avx2", "default")))
#endif
void ffkernel_area_many(const vec3_t *p, const vec3_t *n, int m, const vec3_t *pts, int np, double *out)
{
    const ffkernel__v4 zero = {0, 0, 0, 0};
    for (int j0 = 0; j0 < m; j0 += 4) {
        ffkernel__v4 px, py, pz, nx, ny, nz;
        for (int l = 0; l < 4; l++) {
            int j = j0 + l < m ? j0 + l : m - 1; /* pad with the last */
            px[l] = p[j].x, py[l] = p[j].y, pz[l] = p[j].z;
            nx[l] = n[j].x, ny[l] = n[j].y, nz[l] = n[j].z;
        }
        ffkernel__m4 bad = {0, 0, 0, 0}, above = {0, 0, 0, 0};
        ffkernel__v4 x0 = pts[0].x - px, y0 = pts[0].y - py, z0 = pts[0].z - pz;
        ffkernel__v4 rr0 = x0 * x0 + y0 * y0 + z0 * z0;
        ffkernel__v4 ax = x0, ay = y0, az = z0, aa = rr0, sum = zero;
        for (int k = 0; k < np; k++) {
            ffkernel__v4 h = nx * ax + ny * ay + nz * az;
            bad |= (h < zero) & (h * h > FFKERNEL__HORIZON * aa);
            above |= h > zero;
            ffkernel__v4 bx, by, bz, bb;
            if (k + 1 < np) {
                bx = pts[k + 1].x - px, by = pts[k + 1].y - py, bz = pts[k + 1].z - pz;
                bb = bx * bx + by * by + bz * bz;
            } else {
                bx = x0, by = y0, bz = z0, bb = rr0;
            }
            ffkernel__v4 cx = ay * bz - az * by, cy = az * bx - ax * bz, cz = ax * by - ay * bx;
            ffkernel__v4 c2 = cx * cx + cy * cy + cz * cz;
            bad |= ~(c2 > 1e-20 * aa * bb);
            ffkernel__v4 lc = c2, d = ax * bx + ay * by + az * bz, at;
            ffkernel__sqrt4(&lc);
            ffkernel__atan2_4(&at, &lc, &d);
            sum += at * ((nx * cx + ny * cy + nz * cz) / lc);
            ax = bx, ay = by, az = bz, aa = bb;
        }
        ffkernel__v4 f = -sum * (0.5 / M_PI);
        f = FFKERNEL__SEL(f < zero, zero, f);
        f = FFKERNEL__SEL(f > 1, zero + 1, f);
        for (int l = 0; l < 4 && j0 + l < m; l++)
            out[j0 + l] = !above[l] ? 0 : bad[l] ? ff_point_polygon(p[j0 + l], n[j0 + l], pts, np) : f[l];
    }
}
