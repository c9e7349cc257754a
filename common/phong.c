/*
 * phong.c - smoothed vertex normals and their interpolation (phong.h).
 */
#include "phong.h"

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define PHONG__MAX_DIM 128 /* grid cells a side, at most */

struct phong {
    const scene_t *s;
    int *off;        /* per polygon + 1: its vertex normals in vn */
    vec3_t *vn;
    uint8_t *smooth; /* per polygon: phong_smoothed */
};

/* A uniform grid of the grouped polygons' bounds: cell c holds
 * item[first[c] .. first[c + 1]). */
typedef struct phong__grid {
    vec3_t lo;
    double cell;
    int dim[3];
    int *first, *item;
} phong__grid_t;

static vec3_t phong__vert(const scene_t *s, int p, int k)
{
    return s->verts[s->polys[p].first + k];
}

static void phong__bounds(const scene_t *s, int p, double eps, vec3_t *lo, vec3_t *hi)
{
    *lo = *hi = phong__vert(s, p, 0);
    for (int k = 1; k < s->polys[p].n; k++) {
        *lo = v3_min(*lo, phong__vert(s, p, k));
        *hi = v3_max(*hi, phong__vert(s, p, k));
    }
    *lo = v3_sub(*lo, v3(eps, eps, eps));
    *hi = v3_add(*hi, v3(eps, eps, eps));
}

static void phong__cell(const phong__grid_t *g, vec3_t p, int c[3])
{
    double x[3] = {p.x - g->lo.x, p.y - g->lo.y, p.z - g->lo.z};
    for (int a = 0; a < 3; a++) {
        double f = floor(x[a] / g->cell);
        c[a] = f < 0 ? 0 : f >= g->dim[a] ? g->dim[a] - 1 : (int)f;
    }
}

static long phong__index(const phong__grid_t *g, int i, int j, int k)
{
    return ((long)k * g->dim[1] + j) * g->dim[0] + i;
}

static void phong__grid(const scene_t *s, const int *group, double eps, phong__grid_t *g)
{
    int n = 0;
    vec3_t lo = v3(0, 0, 0), hi = v3(0, 0, 0);
    for (int p = 0; p < s->npolys; p++) {
        if (group[p] < 0)
            continue;
        vec3_t a, b;
        phong__bounds(s, p, eps, &a, &b);
        lo = n ? v3_min(lo, a) : a;
        hi = n ? v3_max(hi, b) : b;
        n++;
    }
    vec3_t ext = v3_sub(hi, lo);
    double mx = fmax(ext.x, fmax(ext.y, ext.z));
    /* about four cells per polygon, never finer than 1/PHONG__MAX_DIM of the extent */
    double vol = fmax(ext.x, mx / PHONG__MAX_DIM) * fmax(ext.y, mx / PHONG__MAX_DIM) * fmax(ext.z, mx / PHONG__MAX_DIM);
    g->cell = fmax(cbrt(vol / (4.0 * RB_MAX(n, 1))), fmax(mx / PHONG__MAX_DIM, eps));
    g->lo = lo;
    double e[3] = {ext.x, ext.y, ext.z};
    for (int a = 0; a < 3; a++)
        g->dim[a] = RB_MAX(1, RB_MIN(PHONG__MAX_DIM, (int)ceil(e[a] / g->cell)));
    long cells = (long)g->dim[0] * g->dim[1] * g->dim[2];
    g->first = rb_calloc((size_t)cells + 1, sizeof *g->first);
    for (int pass = 0; pass < 2; pass++) {
        for (int p = 0; p < s->npolys; p++) {
            if (group[p] < 0)
                continue;
            vec3_t a, b;
            int ca[3], cb[3];
            phong__bounds(s, p, eps, &a, &b);
            phong__cell(g, a, ca);
            phong__cell(g, b, cb);
            for (int k = ca[2]; k <= cb[2]; k++)
                for (int j = ca[1]; j <= cb[1]; j++)
                    for (int i = ca[0]; i <= cb[0]; i++) {
                        long c = phong__index(g, i, j, k);
                        if (pass == 0)
                            g->first[c + 1]++;
                        else
                            g->item[g->first[c]++] = p;
                    }
        }
        if (pass == 0) {
            for (long c = 0; c < cells; c++)
                g->first[c + 1] += g->first[c];
            g->item = rb_malloc((size_t)RB_MAX(g->first[cells], 1) * sizeof *g->item);
        } else { /* the fill advanced each start to the next cell's: shift back */
            memmove(g->first + 1, g->first, (size_t)cells * sizeof *g->first);
            g->first[0] = 0;
        }
    }
}

/* The angle polygon q's boundary makes at x: its corner angle at a vertex
 * within eps of x, pi within eps of an edge's interior, 0 if x is not on
 * its boundary. */
static double phong__corner(const scene_t *s, int q, vec3_t x, double eps)
{
    const scene_poly_t *Q = &s->polys[q];
    if (fabs(plane_dist(Q->plane, x)) > eps)
        return 0;
    int n = Q->n;
    for (int k = 0; k < n; k++) {
        vec3_t c = phong__vert(s, q, k);
        if (v3_dist(c, x) <= eps) {
            vec3_t a = v3_sub(phong__vert(s, q, (k + n - 1) % n), c), b = v3_sub(phong__vert(s, q, (k + 1) % n), c);
            double la = v3_len(a), lb = v3_len(b);
            if (!(la > 0) || !(lb > 0))
                return 0;
            return acos(fmax(-1, fmin(1, v3_dot(a, b) / (la * lb))));
        }
    }
    for (int k = 0; k < n; k++) {
        vec3_t a = phong__vert(s, q, k), e = v3_sub(phong__vert(s, q, (k + 1) % n), a);
        double l2 = v3_dot(e, e);
        if (!(l2 > 0))
            continue;
        double t = v3_dot(v3_sub(x, a), e) / l2;
        if (t > 0 && t < 1 && v3_dist(v3_add(a, v3_scale(e, t)), x) <= eps)
            return M_PI;
    }
    return 0;
}

phong_t *phong_new(const scene_t *s, const int *group, const double *angle, rb_err_t *err)
{
    if (!s || !group || !angle) {
        rb_err_set(err, RB_EINVAL, "phong: scene, groups and angles are required");
        return NULL;
    }
    phong_t *ph = rb_calloc(1, sizeof *ph);
    ph->s = s;
    ph->off = rb_calloc((size_t)s->npolys + 1, sizeof *ph->off);
    for (int p = 0; p < s->npolys; p++)
        ph->off[p + 1] = ph->off[p] + s->polys[p].n;
    ph->vn = rb_malloc((size_t)RB_MAX(ph->off[s->npolys], 1) * sizeof *ph->vn);
    ph->smooth = rb_calloc((size_t)RB_MAX(s->npolys, 1), 1);
    double eps = 16 * scene_epsilon(s);
    phong__grid_t g;
    memset(&g, 0, sizeof g);
    phong__grid(s, group, eps, &g);
    for (int p = 0; p < s->npolys; p++) {
        vec3_t np = s->polys[p].plane.n;
        for (int k = 0; k < s->polys[p].n; k++)
            ph->vn[ph->off[p] + k] = np;
        if (group[p] < 0)
            continue;
        double a = angle[p] > 0 ? angle[p] : PHONG_DEFAULT_ANGLE;
        double cosa = cos(fmin(a, 180) * M_PI / 180);
        for (int k = 0; k < s->polys[p].n; k++) {
            vec3_t x = phong__vert(s, p, k), sum = v3(0, 0, 0);
            int c[3];
            phong__cell(&g, x, c);
            long ci = phong__index(&g, c[0], c[1], c[2]);
            /* the cell's polygons in index order: the sum's order is fixed */
            for (int m = g.first[ci]; m < g.first[ci + 1]; m++) {
                int q = g.item[m];
                vec3_t nq = s->polys[q].plane.n;
                if (group[q] != group[p] || v3_dot(np, nq) < cosa - 1e-12)
                    continue;
                double w = phong__corner(s, q, x, eps);
                if (w > 0)
                    sum = v3_add(sum, v3_scale(nq, w));
            }
            double l = v3_len(sum);
            if (l > 1e-12) {
                vec3_t v = v3_scale(sum, 1 / l);
                /* the plane's normal itself where only coplanar polygons meet */
                if (v3_dot(v, np) < 1 - 1e-15) {
                    ph->vn[ph->off[p] + k] = v;
                    ph->smooth[p] = 1;
                }
            }
        }
    }
    free(g.first);
    free(g.item);
    return ph;
}

void phong_free(phong_t *ph)
{
    if (!ph)
        return;
    free(ph->off);
    free(ph->vn);
    free(ph->smooth);
    free(ph);
}

int phong_smoothed(const phong_t *ph, int poly)
{
    return ph->smooth[poly];
}

vec3_t phong_vertex_normal(const phong_t *ph, int poly, int k)
{
    return ph->vn[ph->off[poly] + k];
}

vec3_t phong_normal(const phong_t *ph, int poly, vec3_t p)
{
    if (!ph->smooth[poly])
        return ph->s->polys[poly].plane.n;
    /* mean value interpolation of the polygon's vertex normals (scene.h) */
    return scene_interp_normal(ph->s, poly, &ph->vn[ph->off[poly]], p);
}

vec3_t phong_normal_at(void *ud, int poly, vec3_t p)
{
    return phong_normal(ud, poly, p);
}
