/*
 * lightmap.h - the baked result as a level designer gets it: one atlas of
 * per-polygon lightmaps, each texel holding the radiance of its polygon at
 * that point, interpolated from the solver's per-patch radiance.
 *
 * Charts. Every scene polygon gets a rectangle of texels ("chart") in its
 * plane's grid basis patch_basis(n) (patch.h), luxel_size world units per
 * texel, with texel centres at (k + 1/2) luxel from the plane's origin
 * along u and v, so coplanar polygons sample the same world points. A
 * chart covers the polygon's extent rounded out to whole texels plus a
 * border (default 1 texel, the footprint of bilinear filtering), and
 * charts are shelf-packed into one atlas of at most LIGHTMAP_MAX_SIZE
 * texels a side.
 *
 * Texel kinds (lm->kind):
 *   INSIDE  the texel centre lies on the polygon;
 *   EDGE    it lies off the polygon but within a texel of it, so bilinear
 *           lookups on the polygon read it;
 *   FILL    the rest of the chart rectangle, dilated from the texels above
 *           so that filtering and mip-mapping never see empty atlas;
 *   EMPTY   atlas space no chart uses (black, owner -1).
 *
 * Interpolation. The radiance at a point q of polygon P is a normalised
 * kernel average of the patches of P's *surface*: the coplanar, same-facing
 * polygons connected to P through shared edges. Patch k within R = 1.5
 * patch sizes of q weighs area_k (1 - (d/R)^2)^2. This approximates the
 * piecewise-constant patch field convolved with a smooth kernel, so it is
 * continuous, reproduces a constant field exactly and a linear one closely
 * away from the surface's outline. Where no patch is within R the radius
 * doubles (twice); texels still without a value are dilated from their
 * chart's neighbours.
 *
 * No leaks. A patch is only used if it is on P's surface (same plane, same
 * side: never a patch from the back of a wall) and if the segment from q to
 * the patch centre, both lifted a hair off the plane, is not blocked by any
 * polygon (same BSP leaf, or the tracer says so). A wall standing on a
 * floor therefore separates the floor's light on its two sides, even when
 * one polygon runs under it. Points within the lift distance of a polygon
 * edge are pulled that far towards the centroid first, so that a wall
 * standing exactly on an edge is seen from one side only.
 *
 * No seams. An EDGE texel whose centre lies on a neighbouring polygon Q of
 * the same surface (and is reachable from P unblocked) takes the value Q's
 * own chart computes there; so on a shared edge both charts hold the same
 * values at the same world points and bilinear lookups from either side
 * agree. Between non-coplanar neighbours (floor meeting wall) radiance
 * really is discontinuous: there "no seam" means each side's values run
 * up to the edge from its own patches (extrapolated, never blended with
 * the other face, never read from empty atlas), so the crease shows the
 * physical difference and no dark or bright fringe.
 *
 * Memory: the atlas (12 + 4 + 1 bytes per texel) plus per-polygon and
 * per-patch arrays; proportional to the charts' area.
 */
#ifndef RB_LIGHTMAP_H
#define RB_LIGHTMAP_H

#include <stdint.h>

#include "bsp.h"
#include "image.h"
#include "patch.h"
#include "rb.h"
#include "scene.h"
#include "trace.h"
#include "vec.h"

#define LIGHTMAP_MAX_SIZE 8192      /* default atlas side limit */
#define LIGHTMAP_RADIUS 1.5         /* kernel radius, in patch sizes */

enum {
    LIGHTMAP_EMPTY = 0,
    LIGHTMAP_INSIDE = 1,
    LIGHTMAP_EDGE = 2,
    LIGHTMAP_FILL = 3
};

#define LIGHTMAP_MAX_EXTRA 8     /* supersamples a side per texel, at most */

/* One lit texel as a shade callback sees it (lightmap_opts_t.shade): the
 * points where the texel samples its surface, n = extra x extra of them on
 * a regular grid over the texel's footprint, each moved onto the polygon
 * the texel is evaluated on (the texel's own, or for an EDGE texel the
 * neighbour of its surface that holds the point) and nudged in from its
 * edges, so that no sample lies off the face, in solid space, or behind a
 * wall standing on an edge. */
typedef struct lightmap_luxel {
    int poly;            /* the polygon the points lie on */
    long texel;          /* atlas texel index (y * w + x): a key for the caller's samples */
    int n;               /* points, 1..LIGHTMAP_MAX_EXTRA^2 */
    const vec3_t *pts;   /* on poly */
    vec3_t normal;       /* poly's plane normal */
    int leaf;            /* BSP leaf of pts[0] lifted off the face (-1 without a tree) */
    int thread;          /* the calling thread, 0..threads-1 (threads_count) */
    /* Added for the irradiance atlas (lightmap_opts_t.incident): where the
     * callback puts the light arriving at the luxel, before its material
     * (NULL: not wanted); it is (0, 0, 0) on entry. */
    vec3_t *incident;
    /* Added for the luxel phase in parts (lmpart.h): the chart being lit
     * (poly's, or a neighbour's whose edge texel is evaluated on poly);
     * one thread lights a chart, so per-chart counts need no lock. */
    int chart;
    /* Private to lightmap.c: what lightmap_luxel_interpolated reads. */
    struct {
        const void *ctx;
        int ready, ok; /* ready: the value below is known (ok: one exists) */
        vec3_t value;
        vec3_t at;     /* else: where to evaluate it, on poly */
        void *count;
    } interp_;
} lightmap_luxel_t;

/* The value interpolated from the patches at the luxel (the kernel
 * average below of the per-patch values passed to lightmap_build) into
 * *out; returns 0 if no patch is visible from the luxel. Asked for only
 * by a shade callback that needs it, because it traces a visibility ray
 * per patch in reach (EDGE texels have it computed already, to choose the
 * polygon they are evaluated on). */
int lightmap_luxel_interpolated(const lightmap_luxel_t *x, vec3_t *out);

/* Whether lightmap_luxel_interpolated would find a value, at the cost of
 * the rays up to the first patch seen: for a callback that replaces the
 * value but keeps the rule that a texel no patch sees is dilated. */
int lightmap_luxel_sees_patch(const lightmap_luxel_t *x);

/* What a texel holds: its final value into *out, returning 1; or 0 to
 * leave it to be dilated from its neighbours, as a texel no patch sees is
 * (the callback returns 0 when lightmap_luxel_interpolated, which it
 * needed, did). Called from several threads at once; must be a pure
 * function of its arguments for the atlas to be the same for any thread
 * count. */
typedef int (*lightmap_shade_fn)(void *ud, const lightmap_luxel_t *x, vec3_t *out);

/* A caller's texel grid for one polygon (lightmap_opts_t.grid), for
 * lightmaps whose layout a file format fixes (Quake's per-face grid on the
 * texture axes): texel (i, j) of the w x h chart is centred at
 * o + i du + j dv, on the polygon's plane; du and dv need not be
 * orthogonal nor of the luxel's length (the luxel size is then only the
 * nominal scale of the lifts and insets). Texels are classified and lit
 * as on an atlas chart: INSIDE on the polygon, EDGE within one texel
 * step of it (evaluated at the nearest point of its surface), FILL
 * beyond (dilated). w or h 0: the polygon gets no texels. */
typedef struct lightmap_grid {
    vec3_t o, du, dv;
    int w, h;
} lightmap_grid_t;

typedef struct lightmap_opts {
    int border;   /* texels around each chart, 1..4 (0: default 1) */
    int max_size; /* atlas side limit (0: LIGHTMAP_MAX_SIZE) */
    int pow2;     /* round the atlas sides up to powers of two */
    int threads;  /* 0: all cores; the result does not depend on it */
    /* Optional: the INSIDE and EDGE texels' values pass through shade
     * (FILL texels are then dilated from the shaded ones), sampled at
     * extra x extra points (0: 1). */
    lightmap_shade_fn shade;
    void *shade_ud;
    int extra;
    /* Optional, one per scene polygon: its chart's texels are this grid
     * (no border), packed into the atlas as charts are. lightmap_sample,
     * lightmap_texel_coords and the UVs do not apply to such charts. */
    const lightmap_grid_t *grid;
    /* Optional, with shade: 1 makes lm->incident a second atlas of what
     * shade writes into x->incident, filled and dilated exactly as the
     * atlas is (EMPTY texels black). */
    int incident;
    /* Optional, with shade: the luxel phase in parts (lmpart.h), this
     * build being its pass part_pass: charts it holds are copied, charts
     * it does not want are left EMPTY, the rest are lit (and kept). */
    struct lmpart *part;
    int part_pass;
} lightmap_opts_t;

typedef struct lightmap_chart {
    int x, y;       /* atlas texel of the chart's corner (border included) */
    int w, h;       /* size in texels, border included */
    long s0, t0;    /* chart texel (i, j) has its centre at
                     * (s0 + i + 1/2) luxel along u, (t0 + j + 1/2) luxel along v */
    vec3_t u, v;    /* patch_basis of the polygon's normal */
    int surface;    /* coplanar edge-connected group of polygons */
} lightmap_chart_t;

typedef struct lightmap_stats {
    long texels;        /* chart texels (all kinds) */
    long inside, edge, fill;
    long widened;       /* texels that needed a wider kernel radius */
    long dilated;       /* INSIDE/EDGE texels that saw no patch at all */
    long traces;        /* visibility rays cast */
    long buried;        /* texels on their polygon but in solid space, made FILL (with a shade
                         * callback only; not counted in inside) */
    int surfaces;
    double fill_ratio;  /* chart texels / atlas texels */
    double build_s;
} lightmap_stats_t;

typedef struct lightmap {
    const scene_t *scene; /* borrowed */
    double luxel;
    int border;
    int w, h;             /* atlas size */
    image_t *atlas;       /* w x h linear radiance */
    image_t *incident;    /* NULL, or (lightmap_opts_t.incident) w x h: the light arriving */
    int *owner;           /* per texel: polygon, or -1 */
    uint8_t *kind;        /* per texel: LIGHTMAP_* */
    lightmap_chart_t *charts; /* per scene polygon */
    /* Per scene vertex (parallel to scene->verts; each polygon owns
     * verts[first .. first + n)): its atlas position in [0, 1]^2, (0, 0)
     * the top-left corner of the image, u to the right, v down. */
    float (*uv)[2];
    lightmap_stats_t stats;
} lightmap_t;

/* Bake the atlas. radiance[k] is patch k's radiance; ps must be built on b.
 * tr may be NULL: a BSP tracer on b is made for the visibility tests. opts
 * may be NULL. Returns NULL with err set: RB_EINVAL for a bad luxel size or
 * missing input, RB_ELIMIT if the atlas would exceed the size limit (the
 * message suggests a luxel size that fits). The scene must outlive the
 * result; b, ps, radiance and tr are only read during the call. */
lightmap_t *lightmap_build_opts(const scene_t *s, const bsp_t *b, const patch_set_t *ps,
                                const vec3_t *radiance, const tracer_t *tr, double luxel_size,
                                const lightmap_opts_t *opts, rb_err_t *err);
lightmap_t *lightmap_build(const scene_t *s, const bsp_t *b, const patch_set_t *ps,
                           const vec3_t *radiance, const tracer_t *tr, double luxel_size,
                           rb_err_t *err);
void lightmap_free(lightmap_t *lm);

/* Atlas texel coordinates (continuous, texel centres at k + 1/2) of a point
 * on polygon poly's plane. */
void lightmap_texel_coords(const lightmap_t *lm, int poly, vec3_t point, double *x, double *y);

/* Bilinear lookup of the baked radiance at a point on polygon poly (points
 * off the polygon are clamped to its chart; only its own chart is read).
 * Returns 0, or RB_EINVAL for a bad polygon index. */
int lightmap_sample(const lightmap_t *lm, int poly, vec3_t point, vec3_t *rgb);

/* A luxel size for s: a quarter of the patch size, enlarged until the
 * atlas comfortably fits LIGHTMAP_MAX_SIZE. */
double lightmap_default_luxel(const scene_t *s, double patch_size);

/* Luxel size l, enlarged by 1.25 at a time until the charts fit the same
 * quarter of the largest atlas. */
double lightmap_fit_luxel(const scene_t *s, double l);

size_t lightmap_memory(const lightmap_t *lm);

#endif
