/*
 * gridscene.h - test scenes for the portal and PVS tests, and the
 * brute-force truths they are checked against.
 *
 * A grid scene is a block of cells with per-axis coordinates (so a cell can
 * be a thin slit); each cell is air or rock, everything outside the grid is
 * rock. The scene is the boundary between air and rock: one quad per cell
 * face that has air on one side and rock on the other, facing into the air
 * (the inside of a closed level). Whether a point is in air or rock is
 * therefore known without the program under test, and so is whether a
 * segment is clear: seg_clear() tests it against every polygon.
 *
 * Included by tests/test-portal.c, test-pvs.c and test-pvs-level.c (static
 * helpers; the random generator is fixtures.h's SplitMix64).
 */
#ifndef RB_TEST_GRIDSCENE_H
#define RB_TEST_GRIDSCENE_H

#include <stdint.h>
#include <string.h>

#include "bsp.h"
#include "fixtures.h"
#include "scene.h"
#include "test.h"

#define GS_UNUSED __attribute__((unused))
#define GRID_MAX 64

typedef struct grid {
    int nx, ny, nz;
    double c[3][GRID_MAX + 1]; /* cell boundaries per axis */
    unsigned char air[GRID_MAX * GRID_MAX * GRID_MAX];
    int rotated;   /* world = R x grid (so no plane is axial) */
    double R[3][3];
} grid_t;

GS_UNUSED static double gs_range(fx_rng_t *r, double a, double b)
{
    return a + (b - a) * fx_splitmix_unit(r);
}

GS_UNUSED static vec3_t grid_to_world(const grid_t *g, vec3_t p)
{
    if (!g->rotated)
        return p;
    const double(*R)[3] = g->R;
    return v3(R[0][0] * p.x + R[0][1] * p.y + R[0][2] * p.z, R[1][0] * p.x + R[1][1] * p.y + R[1][2] * p.z,
              R[2][0] * p.x + R[2][1] * p.y + R[2][2] * p.z);
}

GS_UNUSED static vec3_t grid_from_world(const grid_t *g, vec3_t p)
{
    if (!g->rotated)
        return p;
    const double(*R)[3] = g->R;
    return v3(R[0][0] * p.x + R[1][0] * p.y + R[2][0] * p.z, R[0][1] * p.x + R[1][1] * p.y + R[2][1] * p.z,
              R[0][2] * p.x + R[1][2] * p.y + R[2][2] * p.z);
}

/* Turn the grid by a random rotation (orthonormalised random frame). */
GS_UNUSED static void grid_rotate(grid_t *g, fx_rng_t *r)
{
    vec3_t a = v3_norm(v3(gs_range(r, -1, 1), gs_range(r, -1, 1), gs_range(r, -1, 1)));
    vec3_t b = v3(gs_range(r, -1, 1), gs_range(r, -1, 1), gs_range(r, -1, 1));
    b = v3_norm(v3_sub(b, v3_scale(a, v3_dot(a, b))));
    vec3_t c = v3_cross(a, b);
    vec3_t col[3] = {a, b, c};
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            g->R[i][j] = v3_comp(col[j], i);
    g->rotated = 1;
}

GS_UNUSED static int grid_idx(const grid_t *g, int x, int y, int z)
{
    return (z * g->ny + y) * g->nx + x;
}

GS_UNUSED static int grid_is_air(const grid_t *g, int x, int y, int z)
{
    if (x < 0 || y < 0 || z < 0 || x >= g->nx || y >= g->ny || z >= g->nz)
        return 0;
    return g->air[grid_idx(g, x, y, z)];
}

/* A one-layer grid from a plan: rows[y][x] is '.' for air, anything else
 * rock. xs/ys may be NULL for unit cells; the layer spans z0..z1. */
GS_UNUSED static void grid_from_plan(grid_t *g, const char *const *rows, int ny, const double *xs,
                                     const double *ys, double z0, double z1)
{
    memset(g, 0, sizeof *g);
    g->ny = ny;
    g->nx = (int)strlen(rows[0]);
    g->nz = 1;
    ASSERT(g->nx <= GRID_MAX && g->ny <= GRID_MAX);
    for (int i = 0; i <= g->nx; i++)
        g->c[0][i] = xs ? xs[i] : i;
    for (int i = 0; i <= g->ny; i++)
        g->c[1][i] = ys ? ys[i] : i;
    g->c[2][0] = z0;
    g->c[2][1] = z1;
    for (int y = 0; y < ny; y++) {
        ASSERT((int)strlen(rows[y]) == g->nx);
        for (int x = 0; x < g->nx; x++)
            g->air[grid_idx(g, x, y, 0)] = rows[y][x] == '.';
    }
}

GS_UNUSED static vec3_t gs_vec(int axis, double a, double b, double c)
{
    /* Components along (axis, axis+1, axis+2). */
    double v[3];
    v[axis] = a;
    v[(axis + 1) % 3] = b;
    v[(axis + 2) % 3] = c;
    return v3(v[0], v[1], v[2]);
}

/* Quad on the plane coordinate[axis] = at, spanning [u0,u1] x [v0,v1] in
 * the next two axes (cyclic), facing +axis if dir > 0 else -axis. */
GS_UNUSED static void gs_quad_g(scene_t *s, const grid_t *g, int mat, int axis, double at, double u0,
                                double u1, double v0, double v1, int dir)
{
    vec3_t p[4] = {gs_vec(axis, at, u0, v0), gs_vec(axis, at, u1, v0), gs_vec(axis, at, u1, v1),
                   gs_vec(axis, at, u0, v1)};
    if (g)
        for (int i = 0; i < 4; i++)
            p[i] = grid_to_world(g, p[i]);
    if (dir < 0) {
        vec3_t t = p[1];
        p[1] = p[3];
        p[3] = t;
    }
    ASSERT(scene_add_face(s, p, 4, mat, 0) == 1);
}

GS_UNUSED static void gs_quad(scene_t *s, int mat, int axis, double at, double u0, double u1,
                              double v0, double v1, int dir)
{
    gs_quad_g(s, NULL, mat, axis, at, u0, u1, v0, v1, dir);
}

/* The six faces of a box, facing inward (a room) or outward (a solid). */
GS_UNUSED static void gs_box(scene_t *s, int mat, vec3_t lo, vec3_t hi, int inward)
{
    for (int a = 0; a < 3; a++) {
        int b = (a + 1) % 3, c = (a + 2) % 3;
        double u0 = v3_comp(lo, b), u1 = v3_comp(hi, b), w0 = v3_comp(lo, c), w1 = v3_comp(hi, c);
        gs_quad(s, mat, a, v3_comp(lo, a), u0, u1, w0, w1, inward ? 1 : -1);
        gs_quad(s, mat, a, v3_comp(hi, a), u0, u1, w0, w1, inward ? -1 : 1);
    }
}

/* The air/rock boundary of g as a finished scene. */
GS_UNUSED static scene_t *grid_scene(const grid_t *g)
{
    scene_t *s = scene_new();
    int mat = scene_default_material(s);
    for (int z = 0; z < g->nz; z++)
        for (int y = 0; y < g->ny; y++)
            for (int x = 0; x < g->nx; x++) {
                if (!grid_is_air(g, x, y, z))
                    continue;
                int cell[3] = {x, y, z};
                for (int a = 0; a < 3; a++)
                    for (int dir = -1; dir <= 1; dir += 2) {
                        int nb[3] = {x, y, z};
                        nb[a] += dir;
                        if (grid_is_air(g, nb[0], nb[1], nb[2]))
                            continue;
                        int b = (a + 1) % 3, c = (a + 2) % 3;
                        double at = g->c[a][cell[a] + (dir > 0)];
                        gs_quad_g(s, g, mat, a, at, g->c[b][cell[b]], g->c[b][cell[b] + 1],
                                g->c[c][cell[c]], g->c[c][cell[c] + 1], -dir);
                    }
            }
    ASSERT(scene_finish(s, NULL) == 0);
    return s;
}

/* Cell coordinate of v along axis, or -1 outside; sets *margin to the
 * distance to the nearest cell boundary on that axis. */
GS_UNUSED static int grid_coord(const grid_t *g, int axis, double v, double *margin)
{
    int n = axis == 0 ? g->nx : axis == 1 ? g->ny : g->nz;
    for (int i = 0; i < n; i++)
        if (v >= g->c[axis][i] && v < g->c[axis][i + 1]) {
            *margin = fmin(v - g->c[axis][i], g->c[axis][i + 1] - v);
            return i;
        }
    *margin = v < g->c[axis][0] ? g->c[axis][0] - v : v - g->c[axis][n];
    return -1;
}

/* 1 if p is in air, 0 in rock, -1 if within `tol` of a cell boundary
 * where the answer could be either. */
GS_UNUSED static int grid_point_air(const grid_t *g, vec3_t p, double tol)
{
    p = grid_from_world(g, p);
    int c[3];
    double m[3];
    for (int a = 0; a < 3; a++) {
        c[a] = grid_coord(g, a, v3_comp(p, a), &m[a]);
        if (c[a] < 0)
            return m[a] < tol ? -1 : 0;
    }
    int air = grid_is_air(g, c[0], c[1], c[2]);
    /* Near a boundary the neighbour might differ. */
    for (int a = 0; a < 3; a++)
        if (m[a] < tol)
            return -1;
    return air;
}

/* A random point in air, at least `inset` (relative to the cell size) from
 * the cell's faces. Cells are chosen by volume, so points are uniform. */
GS_UNUSED static vec3_t grid_sample_air(const grid_t *g, fx_rng_t *r)
{
    double total = 0;
    for (int z = 0; z < g->nz; z++)
        for (int y = 0; y < g->ny; y++)
            for (int x = 0; x < g->nx; x++)
                if (grid_is_air(g, x, y, z))
                    total += (g->c[0][x + 1] - g->c[0][x]) * (g->c[1][y + 1] - g->c[1][y]) *
                             (g->c[2][z + 1] - g->c[2][z]);
    double pick = fx_splitmix_unit(r) * total;
    for (int z = 0; z < g->nz; z++)
        for (int y = 0; y < g->ny; y++)
            for (int x = 0; x < g->nx; x++) {
                if (!grid_is_air(g, x, y, z))
                    continue;
                double v = (g->c[0][x + 1] - g->c[0][x]) * (g->c[1][y + 1] - g->c[1][y]) *
                           (g->c[2][z + 1] - g->c[2][z]);
                if (pick > v) {
                    pick -= v;
                    continue;
                }
                int c[3] = {x, y, z};
                double q[3];
                for (int a = 0; a < 3; a++) {
                    double lo = g->c[a][c[a]], hi = g->c[a][c[a] + 1], in = (hi - lo) * 1e-3;
                    q[a] = gs_range(r, lo + in, hi - in);
                }
                return grid_to_world(g, v3(q[0], q[1], q[2]));
            }
    return grid_sample_air(g, r); /* rounding at the end of the range */
}

/* Does segment a-b touch polygon i (or pass within `margin` of it)? */
GS_UNUSED static int seg_hits_poly(const scene_t *s, int i, vec3_t a, vec3_t b, double margin)
{
    plane_t pl = s->polys[i].plane;
    double da = plane_dist(pl, a), db = plane_dist(pl, b);
    if ((da > margin && db > margin) || (da < -margin && db < -margin))
        return 0;
    vec3_t x;
    if (fabs(da - db) < 1e-300)
        x = a;
    else
        x = v3_lerp(a, b, fmin(fmax(da / (da - db), 0), 1));
    const vec3_t *v = &s->verts[s->polys[i].first];
    int n = s->polys[i].n;
    for (int k = 0; k < n; k++) {
        vec3_t e = v3_sub(v[(k + 1) % n], v[k]);
        vec3_t in = v3_norm(v3_cross(pl.n, e));
        if (v3_dot(in, v3_sub(x, v[k])) < -margin)
            return 0;
    }
    return 1;
}

/* Brute force: is the segment clear of every polygon by more than margin? */
GS_UNUSED static int seg_clear(const scene_t *s, vec3_t a, vec3_t b, double margin)
{
    for (int i = 0; i < s->npolys; i++)
        if (seg_hits_poly(s, i, a, b, margin))
            return 0;
    return 1;
}

/* A random dungeon of w x h cells (w, h <= GRID_MAX): rooms joined in a
 * chain by L-shaped corridors, a few pillars, cell sizes varying from 0.5
 * to 1.5. Deterministic for a seed. */
GS_UNUSED static void grid_dungeon(grid_t *g, int w, int h, int nz, int rooms, uint64_t seed)
{
    fx_rng_t r = {seed};
    memset(g, 0, sizeof *g);
    g->nx = w;
    g->ny = h;
    g->nz = nz;
    g->c[0][0] = g->c[1][0] = 0;
    for (int i = 1; i <= w; i++)
        g->c[0][i] = g->c[0][i - 1] + gs_range(&r, 0.5, 1.5);
    for (int i = 1; i <= h; i++)
        g->c[1][i] = g->c[1][i - 1] + gs_range(&r, 0.5, 1.5);
    for (int i = 0; i <= nz; i++)
        g->c[2][i] = 2.5 * i + (i > 0 ? gs_range(&r, -0.5, 0.5) : 0);
    for (int z = 0; z < nz; z++) {
    int px = -1, py = -1;
    for (int k = 0; k < rooms; k++) {
        int rw = 2 + (int)(fx_splitmix_unit(&r) * 5), rh = 2 + (int)(fx_splitmix_unit(&r) * 5);
        int x0 = 1 + (int)(fx_splitmix_unit(&r) * (w - rw - 2)), y0 = 1 + (int)(fx_splitmix_unit(&r) * (h - rh - 2));
        for (int y = y0; y < y0 + rh; y++)
            for (int x = x0; x < x0 + rw; x++)
                g->air[grid_idx(g, x, y, z)] = 1;
        for (int k2 = 0; rw >= 4 && rh >= 4 && k2 < rw * rh / 8; k2++) {
            int x = x0 + 1 + (int)(fx_splitmix_unit(&r) * (rw - 2));
            int y = y0 + 1 + (int)(fx_splitmix_unit(&r) * (rh - 2));
            g->air[grid_idx(g, x, y, z)] = 0;
        }
        int cx = x0 + rw / 2, cy = y0 + rh / 2;
        if (px >= 0) {
            int x = px, y = py;
            int xfirst = fx_splitmix_unit(&r) < 0.5;
            for (int pass = 0; pass < 2; pass++) {
                if ((pass == 0) == xfirst)
                    while (x != cx) {
                        g->air[grid_idx(g, x, y, z)] = 1;
                        x += cx > x ? 1 : -1;
                    }
                else
                    while (y != cy) {
                        g->air[grid_idx(g, x, y, z)] = 1;
                        y += cy > y ? 1 : -1;
                    }
            }
            g->air[grid_idx(g, x, y, z)] = 1;
        }
        px = cx;
        py = cy;
    }
    }
    /* Stairwells: holes between floors where both are air. */
    for (int z = 0; z + 1 < nz; z++)
        for (int k = 0; k < rooms / 2; k++) {
            int x = (int)(fx_splitmix_unit(&r) * w), y = (int)(fx_splitmix_unit(&r) * h);
            if (g->air[grid_idx(g, x, y, z)] && g->air[grid_idx(g, x, y, z + 1)])
                continue; /* already open */
            if (g->air[grid_idx(g, x, y, z)] || g->air[grid_idx(g, x, y, z + 1)])
                g->air[grid_idx(g, x, y, z)] = g->air[grid_idx(g, x, y, z + 1)] = 1;
        }
}

#endif
