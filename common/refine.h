/*
 * refine.h - adaptive patches: cells split where the light they receive
 * varies across them, kept large where it is smooth ("model no more than a
 * scene needs").
 *
 * The patches start on a grid 2^levels times the patch size (patch.h).
 * Level by level, every patch whose polygon reflects (and is not buried in
 * a solid leaf) is tested, and split into its quarters (patch_quarters)
 * when either test says so:
 *   light    the direct light (direct.h: the lights, suns and emitting
 *            surfaces, with shadow rays), grey, at the centroid, at the
 *            quarters' centroids and at up to 8 of its corners. The solver
 *            lights a patch as its centre sees it (rad.c), so what puts a
 *            face's mean off is a cell whose light bends across it: the
 *            patch is split when the samples' mean is further than
 *            REFINE_BEND of (that mean + REFINE_FLOOR x the scene's mean)
 *            from the centroid's value. A shadow edge or the pool under a
 *            near light bends; a smooth gradient does not.
 *   contact  short rays from each quarter's centroid, in fixed directions
 *            over its hemisphere, REFINE_CONTACT cells long; the patch is
 *            split when one meets another surface. Light bounced by a
 *            surface at distance d varies across a receiver on the scale
 *            of d: a box's foot, a room's corners, the ceiling round a
 *            light fitting.
 * Tried and dropped (docs/accuracy.md, "Adaptive patches"): the samples'
 * spread (max - min) instead of the bend, which splits linear gradients
 * for nothing; an unoccluded first-bounce estimate added to the direct
 * light, no better than the contact rays at far more cost.
 * Emitting polygons are never split (their light is uniform and the
 * solver's form factor is exact over the emitter polygon). Splits stop at
 * the patch size itself.
 *
 * Determinism: every test is a pure function of the scene and the patch
 * (the direct light's samples keyed by the patch and the quarter, rng.h;
 * the contact rays fixed), and the set after each level is patch_split's
 * function of the splits alone. So any thread count, and every worker
 * that prepares the same job, makes the same patches.
 *
 * Workload: per level, up to 13 direct estimates and 4 x
 * REFINE_CONTACT_RAYS short rays per candidate patch; a few percent of a
 * solve.
 */
#ifndef RB_REFINE_H
#define RB_REFINE_H

#include "bsp.h"
#include "patch.h"
#include "pvs.h"
#include "rb.h"
#include "scene.h"
#include "trace.h"

#define REFINE_MAX_LEVELS 4   /* base cells at most 16x the patch size */
#define REFINE_BEND 0.05      /* split where the samples' mean is this far from the centroid's, of the mean ... */
#define REFINE_FLOOR 0.25     /* ... plus this fraction of the scene's mean (dark cells stay large) */
#define REFINE_CONTACT 0.5    /* split where another surface is within this many cells */
#define REFINE_CONTACT_RAYS 9 /* per quarter: 8 around at 20 degrees over the plane, 1 along the normal */

typedef struct refine_stats {
    int before, after;     /* patches */
    int split_light;       /* splits the direct light asked for */
    int split_contact;     /* splits a near surface asked for (and the light did not) */
    uint64_t rays;         /* shadow and contact rays traced */
} refine_stats_t;

/* Split ps's patches, levels (1..REFINE_MAX_LEVELS) times at most, as
 * above; ps must be patch_build's at 2^levels times the patch size. pvs may
 * be NULL (every leaf sees every leaf); threads 0: all cores; st may be
 * NULL. Returns 0, or RB_EINVAL with err set on bad arguments. */
int refine_patches(patch_set_t *ps, const scene_t *s, const bsp_t *b, const pvs_t *pvs, const tracer_t *t,
                   int levels, int threads, refine_stats_t *st, rb_err_t *err);

#endif
