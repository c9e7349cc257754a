/*
 * genlevel.c - the generated multi-room level (genlevel.h).
 *
 * Two steps per storey. The layout step decides, on the cell grid, which
 * cells are corridors, which doorways join which spaces (a random spanning
 * tree over the spaces plus a few loops), and where pillars stand; it holds
 * only boxes and intervals. The emit step turns each space into the
 * rectangles that bound its air: floor (cut around pillars), ceiling,
 * panel, four walls (cut around doorways), pillar sides and tops, and the
 * four faces lining each doorway through the wall. Emission can run in
 * "count" mode (no scene), which is how the grid is sized to a polygon
 * target: counting a layout is cheap, so a handful of candidate grids are
 * counted and the closest is built.
 *
 * Every face is an axis-aligned rectangle between coordinates that are
 * multiples of S/128; the decomposition never produces two faces on the
 * same plane that overlap (wall pieces and lintels tile a wall face minus
 * its openings, floor strips tile a floor minus its pillars).
 *
 * Workload: linear in cells; 200k polygons build in ~0.1 s, most of it in
 * scene_add_face.
 */
#include "genlevel.h"

#include <assert.h>
#include <errno.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define GL_MAX_PILLARS 3

/* Material slots, in the order they are added to the scene. */
enum { GL_WALL, GL_FLOOR, GL_CEILING, GL_PILLAR, GL_LIGHT, GL_NMATS };

/* ---- dimensions ---------------------------------------------------------- */

/* Every length is a fixed fraction of the room size S so that levels of any
 * scale have the same shape. */
typedef struct gl_dims {
    double S;        /* grid pitch */
    double t;        /* wall thickness (S/16) */
    double h;        /* floor to ceiling (S/2) */
    double pitch;    /* storey pitch: h plus a slab as thick as a wall */
    double door_w;   /* doorway width (S/5 rounded to S/64) */
    double door_h;   /* doorway height (0.6 h) */
    double corr_w;   /* corridor width (3S/8) */
    double margin;   /* doorway to wall corner, at least (S/16) */
    double q;        /* quantum of random positions (S/64) */
    double panel;    /* side of a room's ceiling panel (S/4) */
    double panel_gap; /* panel below ceiling (S/64) */
    double pillar_wall; /* pillar to wall, at least (S/8) */
    int tess;        /* genlevel_opts_t.tessellate */
} gl_dims_t;

static void gl__dims(gl_dims_t *d, double S)
{
    d->S = S;
    d->t = S / 16;
    d->h = S / 2;
    d->pitch = d->h + d->t;
    d->door_w = S * 13 / 64;
    d->door_h = S * 19 / 64; /* ~0.6 h, on the quantum */
    d->corr_w = S * 3 / 8;
    d->margin = S / 16;
    d->q = S / 64;
    d->panel = S / 4;
    d->panel_gap = S / 64;
    d->pillar_wall = S / 8;
    /* A corridor's end wall must hold a doorway with its margins. */
    assert(d->door_w + 2 * d->margin <= d->corr_w);
}

/* ---- random numbers -------------------------------------------------------- */

/* splitmix64: tiny, fast, and the same sequence on every platform. */
typedef struct gl_rng {
    uint64_t s;
} gl_rng_t;

static uint64_t gl__next(gl_rng_t *r)
{
    uint64_t z = (r->s += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

/* Uniform in [0, n); the modulo bias is irrelevant for layout choices. */
static int gl__below(gl_rng_t *r, int n)
{
    assert(n > 0);
    return (int)(gl__next(r) % (uint64_t)n);
}

static double gl__unit(gl_rng_t *r)
{
    return (double)(gl__next(r) >> 11) * 0x1p-53;
}

/* ---- layout -------------------------------------------------------------- */

typedef struct gl_pillar {
    double lo[3], hi[3]; /* box; lo[1] is the floor */
} gl_pillar_t;

/* A space: one box of air (a room, or a whole corridor). */
typedef struct gl_space {
    int corridor;
    int axis;            /* corridor direction, 0 (x) or 2 (z) */
    int i0, j0, i1, j1;  /* cells covered, inclusive */
    double lo[3], hi[3];
    int first_pillar, npillars;
} gl_space_t;

/* A doorway between space a (its face at a.hi[axis]) and space b (its face
 * at b.lo[axis]); the opening spans u in [u0, u1] on the other horizontal
 * axis, from the floor to door_h. */
typedef struct gl_door {
    int a, b;
    int axis;
    double u0, u1;
} gl_door_t;

/* A candidate doorway: cell c and its neighbour along +axis. */
typedef struct gl_cand {
    int cell, axis;
    int taken;
} gl_cand_t;

typedef struct gl_layout {
    const gl_dims_t *d;
    int nx, ny;
    double y0;           /* floor height of this storey */
    int *cell_space;     /* nx * ny, index i + j * nx */
    gl_space_t *spaces;
    int nspaces, cap_spaces;
    gl_door_t *doors;
    int ndoors, cap_doors;
    gl_pillar_t *pillars;
    int npillars, cap_pillars;
} gl_layout_t;

static void gl__layout_free(gl_layout_t *L)
{
    free(L->cell_space);
    free(L->spaces);
    free(L->doors);
    free(L->pillars);
    memset(L, 0, sizeof *L);
}

static int gl__new_space(gl_layout_t *L, int corridor, int axis, int i0, int j0, int i1, int j1)
{
    const gl_dims_t *d = L->d;
    rb_grow(&L->spaces, &L->cap_spaces, L->nspaces + 1, sizeof *L->spaces);
    gl_space_t *sp = &L->spaces[L->nspaces];
    memset(sp, 0, sizeof *sp);
    sp->corridor = corridor;
    sp->axis = axis;
    sp->i0 = i0, sp->j0 = j0, sp->i1 = i1, sp->j1 = j1;
    sp->lo[0] = i0 * d->S + d->t / 2;
    sp->hi[0] = (i1 + 1) * d->S - d->t / 2;
    sp->lo[2] = j0 * d->S + d->t / 2;
    sp->hi[2] = (j1 + 1) * d->S - d->t / 2;
    sp->lo[1] = L->y0;
    sp->hi[1] = L->y0 + d->h;
    if (corridor) {
        /* Narrow the cross axis to the corridor's width, centred. */
        int c = axis == 0 ? 2 : 0;
        double mid = ((axis == 0 ? j0 : i0) + 0.5) * d->S;
        sp->lo[c] = mid - d->corr_w / 2;
        sp->hi[c] = mid + d->corr_w / 2;
    }
    for (int j = j0; j <= j1; j++)
        for (int i = i0; i <= i1; i++)
            L->cell_space[i + j * L->nx] = L->nspaces;
    return L->nspaces++;
}

/* Straight corridors of 3-5 cells on free cells; about one cell in eight
 * ends up in a corridor. */
static void gl__place_corridors(gl_layout_t *L, gl_rng_t *r)
{
    int cells = L->nx * L->ny;
    int attempts = cells / 24 + (cells >= 9);
    for (int a = 0; a < attempts; a++) {
        int axis = gl__below(r, 2) ? 2 : 0;
        int len = 3 + gl__below(r, 3);
        int along = axis == 0 ? L->nx : L->ny, across = axis == 0 ? L->ny : L->nx;
        if (along < len)
            continue;
        int s = gl__below(r, along - len + 1), c = gl__below(r, across);
        int ok = 1;
        for (int k = 0; k < len && ok; k++) {
            int i = axis == 0 ? s + k : c, j = axis == 0 ? c : s + k;
            ok = L->cell_space[i + j * L->nx] < 0;
        }
        if (!ok)
            continue;
        if (axis == 0)
            gl__new_space(L, 1, 0, s, c, s + len - 1, c);
        else
            gl__new_space(L, 1, 2, c, s, c, s + len - 1);
    }
}

static int gl__find(int *uf, int x)
{
    while (uf[x] != x) {
        uf[x] = uf[uf[x]];
        x = uf[x];
    }
    return x;
}

/* Place the doorway of candidate c (whose spaces differ). */
static void gl__add_door(gl_layout_t *L, const gl_cand_t *c, gl_rng_t *r)
{
    const gl_dims_t *d = L->d;
    int i = c->cell % L->nx, j = c->cell / L->nx;
    int other = c->axis == 0 ? c->cell + 1 : c->cell + L->nx;
    const gl_space_t *A = &L->spaces[L->cell_space[c->cell]];
    const gl_space_t *B = &L->spaces[L->cell_space[other]];
    int u = c->axis == 0 ? 2 : 0;
    int k = c->axis == 0 ? j : i; /* the cell row the opening is in */
    /* The opening must lie on both faces and within this cell's stretch of
     * them (a corridor's side face spans several cells). */
    double lo = fmax(fmax(A->lo[u], B->lo[u]), k * d->S + d->t / 2) + d->margin;
    double hi = fmin(fmin(A->hi[u], B->hi[u]), (k + 1) * d->S - d->t / 2) - d->margin;
    int steps = (int)floor((hi - lo - d->door_w) / d->q + 1e-9);
    assert(steps >= 0);
    /* Alternate ends along a row so that sight through consecutive doorways
     * runs out after two rooms; now and then break the pattern. */
    int band = ((i + j) & 1);
    if (gl__below(r, 8) == 0)
        band ^= 1;
    int third = steps / 3;
    int pick = band ? steps - gl__below(r, third + 1) : gl__below(r, third + 1);
    rb_grow(&L->doors, &L->cap_doors, L->ndoors + 1, sizeof *L->doors);
    gl_door_t *dr = &L->doors[L->ndoors++];
    dr->a = L->cell_space[c->cell];
    dr->b = L->cell_space[other];
    dr->axis = c->axis;
    dr->u0 = lo + pick * d->q;
    dr->u1 = dr->u0 + d->door_w;
}

/* Doorways: Kruskal over the candidates in random order gives a random
 * spanning tree of the spaces; a few of the rest become loops. */
static void gl__place_doors(gl_layout_t *L, gl_rng_t *r)
{
    int cells = L->nx * L->ny;
    gl_cand_t *cand = rb_malloc((size_t)cells * 2 * sizeof *cand);
    int n = 0;
    for (int j = 0; j < L->ny; j++)
        for (int i = 0; i < L->nx; i++) {
            int c = i + j * L->nx;
            if (i + 1 < L->nx && L->cell_space[c] != L->cell_space[c + 1])
                cand[n++] = (gl_cand_t){c, 0, 0};
            if (j + 1 < L->ny && L->cell_space[c] != L->cell_space[c + L->nx])
                cand[n++] = (gl_cand_t){c, 2, 0};
        }
    for (int k = n - 1; k > 0; k--) {
        int m = gl__below(r, k + 1);
        gl_cand_t tmp = cand[k];
        cand[k] = cand[m];
        cand[m] = tmp;
    }
    int *uf = rb_malloc((size_t)L->nspaces * sizeof *uf);
    for (int k = 0; k < L->nspaces; k++)
        uf[k] = k;
    for (int k = 0; k < n; k++) {
        int other = cand[k].axis == 0 ? cand[k].cell + 1 : cand[k].cell + L->nx;
        int a = gl__find(uf, L->cell_space[cand[k].cell]), b = gl__find(uf, L->cell_space[other]);
        if (a != b) {
            uf[a] = b;
            cand[k].taken = 1;
        } else if (gl__below(r, 5) == 0) {
            cand[k].taken = 1;
        }
    }
    for (int k = 0; k < n; k++)
        if (cand[k].taken)
            gl__add_door(L, &cand[k], r);
    free(uf);
    free(cand);
}

static int gl__boxes_overlap2(const double *alo, const double *ahi, const double *blo, const double *bhi,
                              double gap)
{
    return alo[0] < bhi[0] + gap && blo[0] < ahi[0] + gap && alo[2] < bhi[2] + gap && blo[2] < ahi[2] + gap;
}

/* 0-2 pillars per room, clear of the walls, of each other and of the column
 * under the ceiling panel. */
static void gl__place_pillars(gl_layout_t *L, int sp_index, gl_rng_t *r)
{
    const gl_dims_t *d = L->d;
    gl_space_t *sp = &L->spaces[sp_index];
    sp->first_pillar = L->npillars;
    sp->npillars = 0;
    int want = gl__below(r, 10);
    want = want < 3 ? 0 : want < 7 ? 1 : 2;
    double cx = (sp->lo[0] + sp->hi[0]) / 2, cz = (sp->lo[2] + sp->hi[2]) / 2;
    double keep_lo[3] = {cx - d->panel / 2, 0, cz - d->panel / 2};
    double keep_hi[3] = {cx + d->panel / 2, 0, cz + d->panel / 2};
    for (int tries = 0; tries < 12 && sp->npillars < want; tries++) {
        double w[3];
        w[0] = d->q * (6 + gl__below(r, 7));
        w[2] = d->q * (6 + gl__below(r, 7));
        gl_pillar_t p;
        for (int a = 0; a < 3; a += 2) {
            double lo = sp->lo[a] + d->pillar_wall, hi = sp->hi[a] - d->pillar_wall - w[a];
            int steps = (int)floor((hi - lo) / d->q);
            p.lo[a] = lo + gl__below(r, steps + 1) * d->q;
            p.hi[a] = p.lo[a] + w[a];
        }
        p.lo[1] = sp->lo[1];
        /* Between 3/8 and 3/4 of the room's height: always under the panel. */
        p.hi[1] = sp->lo[1] + d->h * (0.375 + 0.375 * gl__unit(r));
        p.hi[1] = sp->lo[1] + d->q * floor((p.hi[1] - sp->lo[1]) / d->q);
        if (gl__boxes_overlap2(p.lo, p.hi, keep_lo, keep_hi, d->q * 4))
            continue;
        int clash = 0;
        for (int k = 0; k < sp->npillars && !clash; k++) {
            const gl_pillar_t *o = &L->pillars[sp->first_pillar + k];
            clash = gl__boxes_overlap2(p.lo, p.hi, o->lo, o->hi, d->q * 4);
        }
        if (clash)
            continue;
        rb_grow(&L->pillars, &L->cap_pillars, L->npillars + 1, sizeof *L->pillars);
        L->pillars[L->npillars++] = p;
        sp->npillars++;
    }
    assert(sp->npillars <= GL_MAX_PILLARS);
}

/* The whole layout of storey `storey`; the random stream depends only on
 * (seed, storey), and the grid. */
static void gl__layout(gl_layout_t *L, const gl_dims_t *d, int nx, int ny, int storey, unsigned seed)
{
    memset(L, 0, sizeof *L);
    L->d = d;
    L->nx = nx;
    L->ny = ny;
    L->y0 = storey * d->pitch;
    L->cell_space = rb_malloc((size_t)nx * ny * sizeof *L->cell_space);
    for (int c = 0; c < nx * ny; c++)
        L->cell_space[c] = -1;
    gl_rng_t r = {((uint64_t)seed << 20) ^ (uint64_t)storey * 0x51ED27ull ^ 0x7A3Bull};
    gl__place_corridors(L, &r);
    for (int j = 0; j < ny; j++)
        for (int i = 0; i < nx; i++)
            if (L->cell_space[i + j * nx] < 0)
                gl__new_space(L, 0, 0, i, j, i, j);
    gl__place_doors(L, &r);
    for (int k = 0; k < L->nspaces; k++) {
        if (!L->spaces[k].corridor)
            gl__place_pillars(L, k, &r);
        else
            L->spaces[k].first_pillar = L->npillars, L->spaces[k].npillars = 0;
    }
}

/* ---- emission ------------------------------------------------------------ */

typedef struct gl_emit {
    scene_t *s;          /* NULL: only count */
    int mat[GL_NMATS];
    int tess;            /* genlevel_opts_t.tessellate: each rectangle as tess x tess (0, 1: whole) */
    long long count;
    int err;             /* first scene_add_face error */
} gl_emit_t;

/* The rectangle on the plane x[axis] = c spanning lo..hi on the other two
 * axes, facing +axis (sign > 0) or -axis. Corners go counter-clockwise
 * seen from the side it faces. */
static void gl__rect1(gl_emit_t *e, int axis, double c, int sign, const double *lo, const double *hi, int mat)
{
    e->count++;
    if (!e->s)
        return;
    int b = (axis + 1) % 3, cc = (axis + 2) % 3;
    /* (b, cc, axis) is right-handed, so going b-first around is CCW about +axis. */
    double uv[4][2] = {{lo[b], lo[cc]}, {hi[b], lo[cc]}, {hi[b], hi[cc]}, {lo[b], hi[cc]}};
    vec3_t p[4];
    for (int k = 0; k < 4; k++) {
        int src = sign > 0 ? k : 3 - k;
        double x[3];
        x[axis] = c;
        x[b] = uv[src][0];
        x[cc] = uv[src][1];
        p[k] = v3(x[0], x[1], x[2]);
    }
    int rc = scene_add_face(e->s, p, 4, e->mat[mat], 0);
    if (rc < 0 && !e->err)
        e->err = rc;
    assert(rc != 0); /* the layout never makes a degenerate rectangle */
}

/* gl__rect1, or its tess x tess pieces (coplanar: the same planes, so the
 * same BSP leaves, with tess^2 times the polygons). */
static void gl__rect(gl_emit_t *e, int axis, double c, int sign, const double *lo, const double *hi, int mat)
{
    int n = e->tess > 1 ? e->tess : 1;
    if (n == 1) {
        gl__rect1(e, axis, c, sign, lo, hi, mat);
        return;
    }
    int b = (axis + 1) % 3, cc = (axis + 2) % 3;
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            double l[3] = {lo[0], lo[1], lo[2]}, h[3] = {hi[0], hi[1], hi[2]};
            l[b] = lo[b] + (hi[b] - lo[b]) * i / n;
            h[b] = i + 1 == n ? hi[b] : lo[b] + (hi[b] - lo[b]) * (i + 1) / n;
            l[cc] = lo[cc] + (hi[cc] - lo[cc]) * j / n;
            h[cc] = j + 1 == n ? hi[cc] : lo[cc] + (hi[cc] - lo[cc]) * (j + 1) / n;
            gl__rect1(e, axis, c, sign, l, h, mat);
        }
}

/* Helper: a rect given as two 2-D ranges on the axes other than `axis`. */
static void gl__rect2(gl_emit_t *e, int axis, double c, int sign, int ua, double u0, double u1, int va,
                      double v0, double v1, int mat)
{
    double lo[3] = {0, 0, 0}, hi[3] = {0, 0, 0};
    lo[ua] = u0, hi[ua] = u1;
    lo[va] = v0, hi[va] = v1;
    gl__rect(e, axis, c, sign, lo, hi, mat);
}

typedef struct gl_opening {
    double u0, u1;
} gl_opening_t;

/* One wall face of space sp: the plane x[axis] = (side ? hi : lo), facing
 * into the space, minus the doorway openings listed (sorted by u0). Cut into
 * full-height pieces between openings and a lintel above each. */
static void gl__wall(gl_emit_t *e, const gl_layout_t *L, const gl_space_t *sp, int axis, int side,
                     const gl_opening_t *op, int nop)
{
    int u = axis == 0 ? 2 : 0;
    double c = side ? sp->hi[axis] : sp->lo[axis];
    int sign = side ? -1 : 1;
    double y0 = sp->lo[1], y1 = sp->hi[1], yd = y0 + L->d->door_h;
    double at = sp->lo[u];
    for (int k = 0; k < nop; k++) {
        assert(op[k].u0 > at && op[k].u1 < sp->hi[u]);
        gl__rect2(e, axis, c, sign, u, at, op[k].u0, 1, y0, y1, GL_WALL);
        gl__rect2(e, axis, c, sign, u, op[k].u0, op[k].u1, 1, yd, y1, GL_WALL);
        at = op[k].u1;
    }
    gl__rect2(e, axis, c, sign, u, at, sp->hi[u], 1, y0, y1, GL_WALL);
}

static int gl__cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* The floor of sp minus its pillars' footprints: cut into strips along x at
 * the pillars' x edges, and each strip along z around the pillars covering
 * it. */
static void gl__floor(gl_emit_t *e, const gl_layout_t *L, const gl_space_t *sp)
{
    const gl_pillar_t *pl = &L->pillars[sp->first_pillar];
    int np = sp->npillars;
    double xs[2 + 2 * GL_MAX_PILLARS];
    int nxs = 0;
    xs[nxs++] = sp->lo[0];
    xs[nxs++] = sp->hi[0];
    for (int k = 0; k < np; k++) {
        xs[nxs++] = pl[k].lo[0];
        xs[nxs++] = pl[k].hi[0];
    }
    qsort(xs, (size_t)nxs, sizeof *xs, gl__cmp_double);
    double y = sp->lo[1];
    for (int s = 0; s + 1 < nxs; s++) {
        double xa = xs[s], xb = xs[s + 1];
        if (!(xb > xa))
            continue;
        /* z intervals of the pillars covering this strip, sorted. */
        gl_opening_t cut[GL_MAX_PILLARS];
        int nc = 0;
        for (int k = 0; k < np; k++)
            if (pl[k].lo[0] <= xa && pl[k].hi[0] >= xb)
                cut[nc++] = (gl_opening_t){pl[k].lo[2], pl[k].hi[2]};
        for (int a = 1; a < nc; a++)
            for (int b = a; b > 0 && cut[b].u0 < cut[b - 1].u0; b--) {
                gl_opening_t t = cut[b];
                cut[b] = cut[b - 1];
                cut[b - 1] = t;
            }
        double at = sp->lo[2];
        for (int k = 0; k < nc; k++) {
            if (cut[k].u0 > at)
                gl__rect2(e, 1, y, 1, 2, at, cut[k].u0, 0, xa, xb, GL_FLOOR);
            at = cut[k].u1;
        }
        if (sp->hi[2] > at)
            gl__rect2(e, 1, y, 1, 2, at, sp->hi[2], 0, xa, xb, GL_FLOOR);
    }
}

static void gl__pillar(gl_emit_t *e, const gl_pillar_t *p)
{
    /* Outward faces: the air is outside the box. */
    gl__rect2(e, 0, p->lo[0], -1, 1, p->lo[1], p->hi[1], 2, p->lo[2], p->hi[2], GL_PILLAR);
    gl__rect2(e, 0, p->hi[0], 1, 1, p->lo[1], p->hi[1], 2, p->lo[2], p->hi[2], GL_PILLAR);
    gl__rect2(e, 2, p->lo[2], -1, 0, p->lo[0], p->hi[0], 1, p->lo[1], p->hi[1], GL_PILLAR);
    gl__rect2(e, 2, p->hi[2], 1, 0, p->lo[0], p->hi[0], 1, p->lo[1], p->hi[1], GL_PILLAR);
    gl__rect2(e, 1, p->hi[1], 1, 0, p->lo[0], p->hi[0], 2, p->lo[2], p->hi[2], GL_PILLAR);
}

/* Ceiling panels: one per cell of the space, centred over the cell. */
static void gl__panels(gl_emit_t *e, const gl_layout_t *L, const gl_space_t *sp)
{
    const gl_dims_t *d = L->d;
    double y = sp->hi[1] - d->panel_gap;
    for (int j = sp->j0; j <= sp->j1; j++)
        for (int i = sp->i0; i <= sp->i1; i++) {
            double cx = (i + 0.5) * d->S, cz = (j + 0.5) * d->S;
            double hx = d->panel / 2, hz = d->panel / 2;
            /* Keep a corridor's panel inside its width. */
            if (sp->corridor && sp->axis == 0)
                hz = fmin(hz, d->corr_w / 4);
            if (sp->corridor && sp->axis == 2)
                hx = fmin(hx, d->corr_w / 4);
            gl__rect2(e, 1, y, -1, 2, cz - hz, cz + hz, 0, cx - hx, cx + hx, GL_LIGHT);
        }
}

/* The four faces lining a doorway's tunnel through the wall. */
static void gl__door(gl_emit_t *e, const gl_layout_t *L, const gl_door_t *dr)
{
    const gl_space_t *A = &L->spaces[dr->a], *B = &L->spaces[dr->b];
    int a = dr->axis, u = a == 0 ? 2 : 0;
    double ca = A->hi[a], cb = B->lo[a];
    double y0 = A->lo[1], yd = y0 + L->d->door_h;
    assert(cb > ca);
    gl__rect2(e, 1, y0, 1, a, ca, cb, u, dr->u0, dr->u1, GL_FLOOR);
    gl__rect2(e, 1, yd, -1, a, ca, cb, u, dr->u0, dr->u1, GL_WALL);
    gl__rect2(e, u, dr->u0, 1, a, ca, cb, 1, y0, yd, GL_WALL);
    gl__rect2(e, u, dr->u1, -1, a, ca, cb, 1, y0, yd, GL_WALL);
}

static void gl__emit_layout(gl_emit_t *e, const gl_layout_t *L)
{
    /* Per space face (0 x-lo, 1 x-hi, 2 z-lo, 3 z-hi) the openings of its
     * doorways, bucketed: ops[first[f] .. first[f + 1]). */
    int nf = L->nspaces * 4;
    int *first = rb_calloc((size_t)nf + 1, sizeof *first);
    for (int k = 0; k < L->ndoors; k++) {
        const gl_door_t *dr = &L->doors[k];
        int f = dr->axis == 0 ? 0 : 2;
        first[dr->a * 4 + f + 1 + 1]++; /* a's hi face */
        first[dr->b * 4 + f + 1]++;     /* b's lo face */
    }
    for (int k = 0; k < nf; k++)
        first[k + 1] += first[k];
    gl_opening_t *ops = rb_malloc((size_t)(2 * L->ndoors + 1) * sizeof *ops);
    int *fill = rb_malloc((size_t)(nf + 1) * sizeof *fill);
    memcpy(fill, first, (size_t)(nf + 1) * sizeof *fill);
    for (int k = 0; k < L->ndoors; k++) {
        const gl_door_t *dr = &L->doors[k];
        int f = dr->axis == 0 ? 0 : 2;
        ops[fill[dr->a * 4 + f + 1]++] = (gl_opening_t){dr->u0, dr->u1};
        ops[fill[dr->b * 4 + f]++] = (gl_opening_t){dr->u0, dr->u1};
    }
    free(fill);
    for (int k = 0; k < L->nspaces; k++) {
        const gl_space_t *sp = &L->spaces[k];
        gl__floor(e, L, sp);
        gl__rect2(e, 1, sp->hi[1], -1, 2, sp->lo[2], sp->hi[2], 0, sp->lo[0], sp->hi[0], GL_CEILING);
        gl__panels(e, L, sp);
        for (int f = 0; f < 4; f++) {
            int n = first[k * 4 + f + 1] - first[k * 4 + f];
            gl_opening_t *o = &ops[first[k * 4 + f]];
            /* A corridor's side face can hold several openings. */
            for (int a = 1; a < n; a++)
                for (int b = a; b > 0 && o[b].u0 < o[b - 1].u0; b--) {
                    gl_opening_t t = o[b];
                    o[b] = o[b - 1];
                    o[b - 1] = t;
                }
            gl__wall(e, L, sp, f < 2 ? 0 : 2, f & 1, o, n);
        }
        for (int p = 0; p < sp->npillars; p++)
            gl__pillar(e, &L->pillars[sp->first_pillar + p]);
    }
    for (int k = 0; k < L->ndoors; k++)
        gl__door(e, L, &L->doors[k]);
    free(ops);
    free(first);
}

/* Lay out and emit every storey of an nx x ny grid. */
static void gl__emit_level(gl_emit_t *e, const gl_dims_t *d, int nx, int ny, int floors, unsigned seed)
{
    for (int k = 0; k < floors; k++) {
        gl_layout_t L;
        gl__layout(&L, d, nx, ny, k, seed);
        gl__emit_layout(e, &L);
        gl__layout_free(&L);
    }
}

static long long gl__count(const gl_dims_t *d, int nx, int ny, int floors, unsigned seed)
{
    gl_emit_t e = {.tess = d->tess};
    gl__emit_level(&e, d, nx, ny, floors, seed);
    return e.count;
}

/* ---- sizing -------------------------------------------------------------- */

/* Choose the grid for a polygon target. Polygons per cell depend on the
 * random layout (doorways, pillars) but settle quickly with size, so: count
 * a first guess, rescale by the measured density, then count the grids
 * around the estimate and keep the closest. fix_x/fix_y are given sizes
 * (0: free). */
static void gl__choose_grid(const gl_dims_t *d, long long target, int floors, unsigned seed, int fix_x,
                            int fix_y, int *nx_out, int *ny_out)
{
    double per_cell = 24; /* a first guess; measured below */
    int bx = 1, by = 1;
    long long best = -1;
    for (int iter = 0; iter < 3; iter++) {
        double cells = fmax(1, (double)target / per_cell / floors);
        if (cells * floors > GENLEVEL_MAX_CELLS)
            cells = GENLEVEL_MAX_CELLS / floors;
        int cx = fix_x ? fix_x : fix_y ? (int)fmax(1, floor(cells / fix_y + 0.5)) : (int)fmax(1, floor(sqrt(cells) + 0.5));
        /* The first round only measures the density at the guess. */
        int r = iter == 0 ? 0 : 1;
        for (int dx = -r; dx <= r; dx++) {
            int nx = fix_x ? fix_x : cx + dx;
            if (nx < 1 || (fix_x && dx != 0))
                continue;
            int cy = fix_y ? fix_y : (int)fmax(1, floor(cells / nx + 0.5));
            for (int dy = -r; dy <= r; dy++) {
                int ny = fix_y ? fix_y : cy + dy;
                if (ny < 1 || (fix_y && dy != 0))
                    continue;
                if ((long long)nx * ny * floors > GENLEVEL_MAX_CELLS)
                    continue;
                /* Keep rooms roughly square in plan unless a side is fixed. */
                if (!fix_x && !fix_y && (nx > 2 * ny + 1 || ny > 2 * nx + 1))
                    continue;
                long long c = gl__count(d, nx, ny, floors, seed);
                if (best < 0 || llabs(c - target) < llabs(best - target)) {
                    best = c;
                    bx = nx;
                    by = ny;
                }
            }
        }
        if (best <= 0)
            continue;
        per_cell = (double)best / ((double)bx * by * floors);
        if (iter > 0 && llabs(best - target) <= target / 50)
            break;
    }
    *nx_out = bx;
    *ny_out = by;
}

/* ---- public -------------------------------------------------------------- */

int genlevel_build(scene_t *s, const genlevel_opts_t *o, rb_err_t *err)
{
    genlevel_opts_t def = {0};
    if (!o)
        o = &def;
    if (o->target_polys < 0)
        return rb_err_set(err, RB_EINVAL, "genlevel: target_polys %d is negative", o->target_polys);
    if (o->rooms_x < 0 || o->rooms_y < 0)
        return rb_err_set(err, RB_EINVAL, "genlevel: room grid %dx%d has a negative side", o->rooms_x,
                          o->rooms_y);
    if (o->floors < 0)
        return rb_err_set(err, RB_EINVAL, "genlevel: floors %d is negative", o->floors);
    if (o->tessellate < 0 || o->tessellate > GENLEVEL_MAX_TESSELLATE)
        return rb_err_set(err, RB_EINVAL, "genlevel: tessellate %d is not in 0..%d", o->tessellate,
                          GENLEVEL_MAX_TESSELLATE);
    if (!(o->room_size >= 0) || o->room_size > 1e6)
        return rb_err_set(err, RB_EINVAL, "genlevel: room_size %g is not in (0, 1e6]", o->room_size);
    int floors = o->floors ? o->floors : 1;
    gl_dims_t d;
    gl__dims(&d, o->room_size > 0 ? o->room_size : 8);
    d.tess = o->tessellate;
    long long target = o->target_polys ? o->target_polys : GENLEVEL_DEFAULT_POLYS;
    int nx = o->rooms_x, ny = o->rooms_y;
    if (floors > GENLEVEL_MAX_CELLS || (nx && ny && (long long)nx * ny * floors > GENLEVEL_MAX_CELLS) ||
        (long long)(nx ? nx : 1) * (ny ? ny : 1) * floors > GENLEVEL_MAX_CELLS)
        return rb_err_set(err, RB_ELIMIT, "genlevel: %dx%d rooms x %d floors exceeds %d cells", nx, ny,
                          floors, GENLEVEL_MAX_CELLS);
    if (!nx || !ny)
        gl__choose_grid(&d, target, floors, o->seed, nx, ny, &nx, &ny);

    gl_emit_t e = {.s = s, .tess = o->tessellate};
    static const struct {
        const char *name;
        double kd[3], ke[3];
    } mats[GL_NMATS] = {
        [GL_WALL] = {"wall", {0.62, 0.58, 0.52}, {0, 0, 0}},
        [GL_FLOOR] = {"floor", {0.45, 0.38, 0.30}, {0, 0, 0}},
        [GL_CEILING] = {"ceiling", {0.78, 0.78, 0.76}, {0, 0, 0}},
        [GL_PILLAR] = {"pillar", {0.55, 0.32, 0.25}, {0, 0, 0}},
        [GL_LIGHT] = {"light", {0.80, 0.80, 0.80}, {12, 11, 9.5}},
    };
    for (int k = 0; k < GL_NMATS; k++) {
        e.mat[k] = scene_add_material(s, mats[k].name, v3(mats[k].kd[0], mats[k].kd[1], mats[k].kd[2]),
                                      v3(mats[k].ke[0], mats[k].ke[1], mats[k].ke[2]));
        if (e.mat[k] < 0)
            return rb_err_set(err, e.mat[k], "genlevel: cannot add material '%s'", mats[k].name);
    }
    gl__emit_level(&e, &d, nx, ny, floors, o->seed);
    if (e.err)
        return rb_err_set(err, e.err, "genlevel: adding a polygon failed (%d)", e.err);
    return scene_finish(s, err);
}

/* ---- OBJ output ---------------------------------------------------------- */

/* Shortest of %.15g / %.17g that reads back to the same double. */
static void gl__fmt(char *buf, size_t n, double x)
{
    if (x == 0)
        x = 0; /* no "-0" */
    snprintf(buf, n, "%.15g", x);
    if (strtod(buf, NULL) != x)
        snprintf(buf, n, "%.17g", x);
}

/* Vertex identity for sharing: equal coordinates (so 0 and -0 are one). */
static int gl__same(vec3_t a, vec3_t b)
{
    return a.x == b.x && a.y == b.y && a.z == b.z;
}

static uint64_t gl__hash_vec(vec3_t v)
{
    uint64_t h = 0xcbf29ce484222325ull, bits[3];
    double c[3] = {v.x == 0 ? 0 : v.x, v.y == 0 ? 0 : v.y, v.z == 0 ? 0 : v.z};
    memcpy(bits, c, sizeof bits);
    for (int k = 0; k < 3; k++) {
        h ^= bits[k];
        h *= 0x100000001b3ull;
        h ^= h >> 29;
    }
    return h;
}

int genlevel_write_obj(const scene_t *s, const char *obj_path, rb_err_t *err)
{
    /* The MTL path: the OBJ's with ".obj" replaced, else ".mtl" appended. */
    size_t len = strlen(obj_path);
    char *mtl_path = rb_malloc(len + 5);
    memcpy(mtl_path, obj_path, len + 1);
    if (len >= 4 && !strcmp(obj_path + len - 4, ".obj"))
        mtl_path[len - 4] = 0;
    strcat(mtl_path, ".mtl");
    const char *mtl_base = strrchr(mtl_path, '/');
    mtl_base = mtl_base ? mtl_base + 1 : mtl_path;

    int rc = 0;
    FILE *f = fopen(mtl_path, "w");
    if (!f) {
        rc = rb_err_set(err, RB_EIO, "%s: %s", mtl_path, strerror(errno));
        goto out;
    }
    fprintf(f, "# radbake-genlevel materials\n");
    for (int m = 0; m < s->nmats; m++) {
        const scene_material_t *mt = &s->mats[m];
        fprintf(f, "\nnewmtl %s\nKd %.6g %.6g %.6g\nKe %.6g %.6g %.6g\n", mt->name, mt->kd.x, mt->kd.y,
                mt->kd.z, mt->ke.x, mt->ke.y, mt->ke.z);
    }
    if (ferror(f) | fclose(f)) {
        rc = rb_err_set(err, RB_EIO, "%s: write failed: %s", mtl_path, strerror(errno));
        goto out;
    }

    f = fopen(obj_path, "w");
    if (!f) {
        rc = rb_err_set(err, RB_EIO, "%s: %s", obj_path, strerror(errno));
        goto out;
    }
    fprintf(f, "# radbake-genlevel: %d polygons\nmtllib %s\n", s->npolys, mtl_base);
    /* Vertices first, shared by exact position: idx maps a scene vertex to
     * its 1-based OBJ index, pos holds the OBJ vertices for the hash. */
    int *idx = rb_malloc((size_t)(s->nverts ? s->nverts : 1) * sizeof *idx);
    vec3_t *pos = rb_malloc((size_t)(s->nverts ? s->nverts : 1) * sizeof *pos);
    size_t cap = 16;
    while (cap < (size_t)s->nverts * 2)
        cap *= 2;
    int *slot = rb_calloc(cap, sizeof *slot);
    int nout = 0;
    char bx[40], by[40], bz[40];
    for (int v = 0; v < s->nverts; v++) {
        vec3_t p = s->verts[v];
        size_t k = (size_t)gl__hash_vec(p) & (cap - 1);
        while (slot[k] && !gl__same(pos[slot[k] - 1], p))
            k = (k + 1) & (cap - 1);
        if (!slot[k]) {
            pos[nout] = p;
            slot[k] = ++nout;
            gl__fmt(bx, sizeof bx, p.x);
            gl__fmt(by, sizeof by, p.y);
            gl__fmt(bz, sizeof bz, p.z);
            fprintf(f, "v %s %s %s\n", bx, by, bz);
        }
        idx[v] = slot[k];
    }
    int cur = -1;
    for (int i = 0; i < s->npolys; i++) {
        const scene_poly_t *sp = &s->polys[i];
        if (sp->material != cur) {
            cur = sp->material;
            fprintf(f, "usemtl %s\n", s->mats[cur].name);
        }
        fputc('f', f);
        for (int k = 0; k < sp->n; k++)
            fprintf(f, " %d", idx[sp->first + k]);
        fputc('\n', f);
    }
    free(slot);
    free(pos);
    free(idx);
    if (ferror(f) | fclose(f))
        rc = rb_err_set(err, RB_EIO, "%s: write failed: %s", obj_path, strerror(errno));
out:
    free(mtl_path);
    return rc;
}
