/*
 * patch.h - patches (CREATE-PATCHES): the leaf fragments of the BSP cut into
 * pieces no larger than the patch size, the unit radiosity is solved on.
 *
 * Each fragment is cut by a square grid laid on its polygon's plane: the
 * grid's axes are the world axis most parallel to the plane (projected onto
 * it) and its cross product with the normal, and its lines sit at multiples
 * of the patch size from the origin, so all fragments of one polygon (and
 * of coplanar polygons) share one grid. Pieces are clipped exactly, so the
 * patch areas sum to the scene's area.
 *
 * Storage is a flat array sorted by leaf (a leaf's patches are contiguous:
 * what the solver's per-leaf shooter choice and the service's partition
 * want), with each patch's polygon in a shared point pool, so that a patch
 * can later be split in place of its parent (adaptive subdivision).
 */
#ifndef RB_PATCH_H
#define RB_PATCH_H

#include "bsp.h"
#include "rb.h"
#include "scene.h"
#include "winding.h"

#include <stdint.h>

#define PATCH_MAX_POINTS 64 /* = FF_MAX_POINTS; larger cells are halved */
/* At most this many patches, by an estimate that bounds the count from
 * above (patch_build): about 1 GB of patches, solver state and lightmap
 * bookkeeping, and far more solve time than any level needs. A submitted
 * patch size is a client's choice, so it is bounded before cutting. */
#define PATCH_MAX_COUNT (1 << 22)

typedef struct patch {
    vec3_t c;       /* centroid */
    vec3_t n;       /* unit normal (its polygon's) */
    double area;
    int poly;       /* scene polygon it belongs to */
    int leaf;       /* BSP leaf on its front side */
    int first;      /* its polygon: ps->pts[first .. first + npts) */
    int npts;
} patch_t;

typedef struct patch_set {
    patch_t *p;
    int n, cap;
    vec3_t *pts;
    int npts, cap_pts;
    double size;        /* the grid spacing used: level 0's cells */
    double fine;        /* the smallest cell any patch may have: size, or size / 2^levels once split */
    uint8_t *level;     /* per patch, its cell's level (cells of size / 2^level): NULL while all are 0 */
    int nleaves;
    int *leaf_first;    /* nleaves + 1 entries: leaf l's patches are [leaf_first[l], leaf_first[l+1]) */
} patch_set_t;

/* The default patch size for s: a fixed fraction of its bounding-box
 * diagonal, so the patch count follows the scene's shape, not its units. */
double patch_default_size(const scene_t *s);

/* Cut every fragment of b into patches of at most size x size. Returns NULL
 * with err set if size is not positive, or RB_ELIMIT if the count
 * estimated before cutting passes PATCH_MAX_COUNT or max_count (> 0: a
 * memory budget's room; 0: none but PATCH_MAX_COUNT). */
patch_set_t *patch_build(const bsp_t *b, double size, double max_count, rb_err_t *err);

/* patch_build's checks alone: 0 if size is positive and the count
 * estimated for it fits PATCH_MAX_COUNT and max_count, else RB_EINVAL or
 * RB_ELIMIT with err set as patch_build sets it. */
int patch_check_count(const bsp_t *b, double size, double max_count, rb_err_t *err);
void patch_free(patch_set_t *ps);

/* The grid basis patch_build uses for a plane with unit normal n. */
void patch_basis(vec3_t n, vec3_t *u, vec3_t *v);

/* The smallest cell a patch of ps may have: ps->fine, or ps->size for a
 * set that does not say (fine 0). */
double patch_finest(const patch_set_t *ps);

/* The side of patch i's grid cell: ps->size / 2^level. */
double patch_cell(const patch_set_t *ps, int i);

/* The pieces patch i would be split into: its polygon cut by the two
 * lines through the middle of its grid cell (the next level's cells),
 * at most 4, each with more than a negligible area, into out[] (the
 * caller frees each with winding_free). Returns how many. */
int patch_quarters(const patch_set_t *ps, int i, double eps, winding_t *out[4]);

/* Replace every patch i with split[i] != 0 by patch_quarters' pieces, one
 * level finer, in its place (so the set stays sorted by leaf and the order
 * is a function of the splits alone), and set ps->fine to at most the
 * finest cell made. Areas are kept exactly. */
void patch_split(patch_set_t *ps, const uint8_t *split, double eps);

/* Sum of patch areas. */
double patch_total_area(const patch_set_t *ps);

size_t patch_memory(const patch_set_t *ps);

#endif
