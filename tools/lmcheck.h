/*
 * lmcheck.h - the lightmap as a viewer reads it, measured against the
 * path tracer (pathtrace.h) point by point.
 *
 * Usage (radbake-lmcheck, tools/lmcheck-main.c):
 *
 *     radbake bake scenes/cornell/CornellBox-Original.obj -o /tmp/cb
 *     radbake-lmcheck /tmp/cb scenes/cornell/CornellBox-Original.obj \
 *         --material floor --material backWall
 *
 * and in code:
 *
 *     lmc_bake_t *bk;  lmc_bake_read(dir, &bk, &err);   // scene.obj + lightmap.hdr
 *     lmc_bake_match(bk, s, &err);                       // its faces are s's polygons
 *     lmc_point_t *p; int n;
 *     lmc_grid(s, tracer, face_group, &go, &p, &n, &st); // points on the chosen faces
 *     lmc_lookup(bk, p[i].poly, p[i].x, &rgb);           // what a viewer shows there
 *
 * The viewer's reading. scene.obj (common/export.c) holds one OBJ face
 * per scene polygon, in order, each vertex with its "vt" in the atlas (v
 * up from the bottom of the image). At a point x of polygon i: the fan
 * triangle (v0, vk, vk+1) of OBJ face i that contains x, x's barycentric
 * coordinates there, the same combination of the corners' vt (u, v), then
 * what GL_LINEAR with GL_CLAMP_TO_EDGE reads from lightmap.hdr: texel
 * coordinates (u W - 1/2, (1 - v) H - 1/2), bilinear between the four
 * nearest texel centres, clamped at the image's edges. Nothing of
 * common/lightmap.c is used: only the files.
 *
 * The points. Per chosen input face (the pieces of a split face are one
 * face): its bounding rectangle in an orthonormal basis of its plane,
 * shrunk by a margin on every side, and an N x N grid of cell centres on
 * it; a grid point is kept if it and 16 points around it at distance
 * margin lie on the face's polygons (so it is at least about margin from
 * the face's outline), and if the ray along the normal from it does not
 * first meet the back of a polygon (a point under a box standing on the
 * floor is buried, not seen by any viewer). With a contact distance, only
 * the points that close to another surface in front of their face are
 * kept: the band along a box's foot and a room's corners, where a contact
 * shadow falls off faster than anywhere else.
 *
 * The measure. Per point, the relative error of luminance
 * Y = 0.2126 r + 0.7152 g + 0.0722 b: (Y_lightmap - Y_ref) / Y_ref (points
 * whose reference is black are counted and left out). Per face group and
 * over all: the RMS and mean relative error, the fraction within 5%, the
 * worst points, and the reference's own noise: the mean of se_Y / Y_ref,
 * se_Y taken as sum_c w_c se_c, an upper bound (the channels come from the
 * same paths).
 *
 * Limits: LMC_MAX_GRID points a side per face; scene.obj up to
 * LMC_MAX_OBJ_BYTES. The bake's point lights are not in its files: give
 * the reference scene the same --light options.
 */
#ifndef RB_LMCHECK_H
#define RB_LMCHECK_H

#include "image.h"
#include "pathtrace.h"
#include "rb.h"
#include "scene.h"
#include "trace.h"
#include "vec.h"

#define LMC_MAX_GRID 4096
#define LMC_MAX_OBJ_BYTES (1 << 30)
#define LMC_MATCH_TOL 1e-6 /* vertex mismatch allowed, x the scene's diagonal (scene.obj prints 10 digits) */

/* ---- the bake's files ------------------------------------------------------------ */

typedef struct lmc_bake {
    int nfaces;
    int *first, *n;   /* per OBJ face: its corners corner[first .. first + n) */
    vec3_t *pos;      /* per corner: position */
    double (*uv)[2];  /* per corner: vt (OBJ: v up) */
    image_t *atlas;   /* lightmap.hdr */
    double luxel;     /* from scene.obj's header comment, 0 if absent */
} lmc_bake_t;

/* Read dir/scene.obj (v, vt, f v/vt[/vn] only; other lines ignored) and
 * dir/lightmap.hdr. Returns 0 with *out (free with lmc_bake_free), or
 * RB_EIO / RB_EPARSE / RB_ELIMIT with err naming file:line. */
int lmc_bake_read(const char *dir, lmc_bake_t **out, rb_err_t *err);
void lmc_bake_free(lmc_bake_t *bk);

struct lightmap;
/* What lmc_bake_read would read from the files bake_write makes of lm (the
 * lightmap of s): one face per polygon, its corners' UVs as scene.obj's vt,
 * the atlas (copied). For measuring a lightmap without writing it (make
 * chart); free with lmc_bake_free. */
lmc_bake_t *lmc_bake_from_lightmap(const scene_t *s, const struct lightmap *lm, double luxel);

/* 0 if bk's faces are s's polygons in order (same corner count, same
 * positions within LMC_MATCH_TOL of the diagonal); RB_EINVAL naming the
 * first face that differs otherwise. */
int lmc_bake_match(const lmc_bake_t *bk, const scene_t *s, rb_err_t *err);

/* The viewer's radiance at x on OBJ face `face` (see above). x off the
 * face is read from its nearest fan triangle's extension. Returns 0, or
 * RB_EINVAL for a bad face. */
int lmc_lookup(const lmc_bake_t *bk, int face, vec3_t x, vec3_t *rgb);

/* ---- the points -------------------------------------------------------------------- */

typedef struct lmc_point {
    vec3_t x;
    int poly;  /* scene polygon (= OBJ face) it lies on */
    int face;  /* input face (s->poly_face) */
    int group; /* the face group it was chosen for */
} lmc_point_t;

typedef struct lmc_grid_opts {
    int grid;      /* points a side per face, 1..LMC_MAX_GRID */
    double margin; /* world units kept off the face's outline, >= 0 */
    /* > 0: only the points within this many world units of another
     * surface standing in front of their face (a box's foot, a wall's
     * corner): where contact shadows are. 0: every point. */
    double contact;
} lmc_grid_opts_t;

typedef struct lmc_grid_stats {
    int faces;   /* faces chosen */
    int tried;   /* grid points */
    int outside; /* off the face or within the margin of its outline */
    int buried;  /* their normal ray meets a back face first */
    int far;     /* with contact: further than it from any other surface */
} lmc_grid_stats_t;

/* Points for the input faces f with face_group[f] >= 0 (face_group has one
 * entry per input face: 1 + the largest s->poly_face), in face order,
 * each tagged with its group. t traces s (the buried test). Returns 0
 * with *out (caller frees; NULL when *n is 0), or RB_EINVAL for bad
 * options. */
int lmc_grid(const scene_t *s, const tracer_t *t, const int *face_group, int nfaces, const lmc_grid_opts_t *o,
             lmc_point_t **out, int *n, lmc_grid_stats_t *st, rb_err_t *err);

/* The distance from x, on polygon poly, to the nearest polygon of s that
 * is not on poly's plane and reaches in front of it (INFINITY if none):
 * what --contact compares. Brute force, points x polygons: E1M1
 * (3,805 polygons) takes about 1.5 s per 16,000 points. */
double lmc_contact_distance(const scene_t *s, int poly, vec3_t x);

/* Input faces of s: 1 + the largest s->poly_face (s->npolys without it). */
int lmc_face_count(const scene_t *s);

/* ---- the measure --------------------------------------------------------------------- */

#define LMC_WORST 5 /* worst points kept per group */

typedef struct lmc_summary {
    int points;      /* compared */
    int black;       /* left out: reference luminance 0 */
    double rms;      /* RMS relative error */
    double mean;     /* mean relative error (signed: the bias) */
    double within5;  /* fraction with |rel| <= 5% */
    double ref_rse;  /* mean relative standard error of the reference (bound, see above) */
    double lm_mean, ref_mean; /* mean luminance of the lightmap and of the reference */
    int worst[LMC_WORST]; /* point indices, worst first; -1 past the count */
} lmc_summary_t;

/* Luminance, Rec. 709 weights. */
double lmc_luminance(vec3_t c);

/* Relative error of point i (lm[i] against ref[i]); NAN if the reference
 * is black. */
double lmc_rel_error(vec3_t lm, vec3_t ref);

/* Summaries of the points of each group g in [0, ngroups) (sum[g]) and of
 * all (*all). lm[i] is the lightmap's reading, ref[i] the reference. */
void lmc_summarize(const lmc_point_t *p, int n, const vec3_t *lm, const pt_result_t *ref, int ngroups,
                   lmc_summary_t *sum, lmc_summary_t *all);

#endif
