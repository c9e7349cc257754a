/*
 * luxel.h - the luxel phase: lightmap texels lit one by one, after the
 * radiosity solve. Game bakers light each luxel directly and take only the
 * bounce from patches; this does the same with radbake's solution:
 *
 *     L(luxel) = Ke + rho (q_direct(luxel) + q_bounce(luxel))
 *
 *   q_direct  direct.h at the luxel's footprint points (extra x extra of
 *             them): point, spot and sun lights with a shadow ray each,
 *             emitting surfaces by stratified samples with visibility;
 *             so light pools and shadow edges resolve at the luxel size.
 *   q_bounce  per patch, what the solver says it received minus the
 *             direct part estimated the way the solver shoots it
 *             ((L - Ke) / rho - q_direct(patch)), interpolated to the luxel
 *             by the lightmap's kernel (lightmap.h): away from other
 *             surfaces the bounced light is smooth and the patch size
 *             resolves it, and a face's luxels integrate to its patches'
 *             mean. Near other surfaces (a box on a floor, a corner) it
 *             is not: where any of LUXEL_PROBES^2 short rays (LUXEL_NEAR
 *             patch sizes) is blocked, the luxel gathers instead --
 *             gather^2 stratified cosine rays, each bringing back the
 *             reflected radiance (L - Ke) of the patch it first hits,
 *             the backs of polygons nothing -- blended in over the first
 *             quarter of closure so no seam marks the change.
 *             The bounce varies slowly even there, so the probes and the
 *             gather are taken at nodes LUXEL_GATHER_STEP luxels apart on
 *             each polygon's plane grid (patch_basis), each moved onto its
 *             polygon, and interpolated bilinearly to the luxels; a node
 *             in solid space, or hidden from the luxel (a wall standing on
 *             the polygon between them), or nodes whose gathers differ by
 *             more than a quarter, and the luxel gathers itself instead.
 *             On E1M1's style 0 (161,937 luxels, everything within 3
 *             patches of a wall) that is 81,441 nodes and 38,806 luxels
 *             gathering themselves: 26% fewer gathers; on the Cornell box
 *             the lightmap is within 0.1% RMS of every luxel gathering
 *             itself, and as close to the path tracer.
 *             Hot patches: a patch reflecting more than LUXEL_HOT times
 *             the area-weighted mean (the brightest LUXEL_MAX_HOT of
 *             them; a spot light's pool on a ceiling,
 *             a light against a wall) is hit by a few of the gather's
 *             rays or by none, and the bounce it gives comes out as
 *             speckles. The gather leaves such patches to direct
 *             sampling instead (direct_patches_at: the exact form factor
 *             times the visible fraction of samples on the patch, as an
 *             emitter's), and its rays skip the points inside their
 *             outlines, so each part of the hemisphere is counted once.
 *             Two seeds' lightmaps of such a level went from 34% of the
 *             mean apart to 3.7%; a level with no patch that bright
 *             (E1M1 at its defaults) keeps its bits.
 *
 * Where a channel has rho = 0 there is nothing to reflect: L = Ke.
 *
 * The result is a lightmap_t like lightmap_build's (same charts, UVs and
 * texel kinds), so every writer and the preview take it unchanged; it is
 * the same bits for any thread count (samples are keyed by texel).
 */
#ifndef RB_LUXEL_H
#define RB_LUXEL_H

#include <stdatomic.h>
#include <stdint.h>

#include "bsp.h"
#include "direct.h"
#include "dirt.h"
#include "lightmap.h"
#include "patch.h"
#include "pvs.h"
#include "rb.h"
#include "scene.h"
#include "trace.h"

#define LUXEL_PATCH_SAMPLES 16 /* points per patch for its direct estimate */
#define LUXEL_PROBES 4         /* probe rays a side deciding whether a luxel gathers */
#define LUXEL_NEAR 3.0         /* their length, in patch sizes */
#define LUXEL_GATHER 16        /* the bake's gather: 16 x 16 rays */
/* A Quake level's (a .map's, a .bsp's: bake_default_gather, radbake
 * light): 14 x 14, 23% fewer rays. Its lightmaps end in an engine's 8
 * bits, and there the gather's noise stays under one level: E1M1's light
 * step lands 0.86 bytes RMS from a converged 32 x 32 gather, against 0.77
 * at 16 and 0.99 at 12 (docs/light.md). */
#define LUXEL_GATHER_QUAKE 14
#define LUXEL_MAX_GATHER 64    /* at most 64 x 64 */
#define LUXEL_GATHER_STEP 2    /* the gather's nodes: every 2 luxels */
#define LUXEL_HOT 8.0          /* a patch reflecting 8 x the mean is sampled directly by the gather */
#define LUXEL_MAX_HOT 256      /* the brightest 256 of them at the most */
#define LUXEL_DEFAULT_DIV 8    /* the bake's default luxel: an eighth of the patch size */

typedef struct luxel_opts {
    int extra;        /* footprint samples a side per luxel, 1..LIGHTMAP_MAX_EXTRA (0: 1) */
    int threads;      /* 0: all cores */
    uint64_t seed;    /* the job's seed */
    int no_pvs;       /* 1: lights are not gated by the PVS */
    int gather;       /* final gather: gather^2 rays per luxel (0: the bounce interpolated) */
    /* Where the gather is taken: > 0, at nodes this many luxels apart on
     * each polygon's plane grid, interpolated to the luxels (0:
     * LUXEL_GATHER_STEP); < 0, at every luxel itself. */
    int gather_step;
    atomic_long *progress; /* optional: increased by one per luxel lit, from any thread */
    /* Added for Quake's lightmaps, which hold the light arriving and leave
     * the texture to the engine: 1 makes each luxel q_direct + q_bounce
     * (radiance-equivalent irradiance E / pi) instead of Ke + rho q. */
    int incident;
    /* Added for glTF output: 1 also makes lm->incident (lightmap.h) the
     * incident atlas, q_direct + q_bounce per luxel, whatever the material
     * (so well defined where Kd is 0), in the same pass. */
    int incident_atlas;
    const lightmap_grid_t *grid;        /* optional: the caller's texel grid per polygon (lightmap.h) */
    const scene_light_t *lights;        /* optional: direct light from these instead of the scene's */
    int nlights;
    int no_emitters;                    /* 1: no direct light from emitting surfaces */
    int no_bounce;                      /* 1: direct light only (the solution is not read; no gather) */
    /* Added for Quake's phong shading: optional, the unit shading normal at
     * point p of polygon poly (phong.h's phong_normal_at); NULL: the
     * polygon's. Direct light takes its cosine from it (the shadow rays
     * still leave from the face, direct.h); dirt's cone turns with it. */
    vec3_t (*normal_at)(void *ud, int poly, vec3_t p);
    void *normal_ud;
    /* Added for Quake's dirtmapping: optional; with it each luxel's
     * occlusion (dirt.h, its rays spread over the luxel's footprint points
     * and keyed by its texel) dims the lights that light_dirt says use
     * dirt (direct_opts_t.dirt: one per light of lights, else the
     * scene's). dirt_off (optional, per polygon): 1 where the luxels take
     * no dirt (a brush model's _dirt -1). The bounce is never dimmed. */
    const dirt_opts_t *dirt;
    const direct_dirt_t *light_dirt;
    const uint8_t *dirt_off;
    /* Optional: the luxel phase in parts (lmpart.h); each call is one
     * pass. The result, the counts included, is the same bits as without. */
    struct lmpart *part;
} luxel_opts_t;

typedef struct luxel_stats {
    long luxels;          /* texels lit (INSIDE and EDGE) */
    long samples;         /* footprint points lit */
    long gathered;        /* luxels whose bounce came from a final gather */
    long gather_nodes;    /* the gather's nodes (luxel.h) */
    long gathered_self;   /* luxels that gathered themselves, their nodes unusable */
    int hot_patches;      /* patches the gather sampled directly (LUXEL_HOT, at most LUXEL_MAX_HOT) */
    uint64_t rays;        /* every ray of the phase: shadow, probe and gather rays, the
                           * patches' direct estimates and the bounce kernel's visibility */
    double bounce_s;      /* the patches' direct estimates and bounce field */
    double luxel_s;       /* lighting the texels */
    /* Per face: the mean of its INSIDE luxels against the area-weighted
     * mean of its patches' radiance, relative (grey; to at least 1% of the
     * scene's mean), over faces with both; RMS weighted by area, and the
     * worst. */
    int faces;
    double face_rms, face_max;
    int face_worst;       /* the polygon of face_max, -1 if none */
} luxel_stats_t;

/* Light the luxels of an atlas at luxel_size for the solution radiance[]
 * (per patch of ps). Everything is borrowed; pvs may be NULL. stats may be
 * NULL. Returns NULL with err set as lightmap_build does. */
lightmap_t *luxel_lightmap(const scene_t *s, const bsp_t *b, const pvs_t *pvs, const patch_set_t *ps,
                           const tracer_t *t, const vec3_t *radiance, double luxel_size, const luxel_opts_t *o,
                           luxel_stats_t *stats, rb_err_t *err);

#endif
