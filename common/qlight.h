/*
 * qlight.h - the light step of a compiled Quake level: what qbsp and vis
 * made (bspfile.h) lit the way radbake lights any scene, into the lightmaps
 * the engine reads.
 *
 *     faces -> scene polygons (brush entities' too; triggers and liquids
 *              left out), textures -> materials
 *     entities -> lights (map_add_lights), switchable ones onto styles
 *     bake: BSP, PVS, patches, progressive radiosity (bake.h)
 *     luxels: each face's grid as the engines compute it
 *             (bspfile_face_extents), lit by the luxel phase (luxel.h):
 *             the light arriving, direct per luxel plus the bounce
 *     quantise: Quake brightness B = 128 q (q = E / pi, docs/map.md), the
 *             grey lump, the .lit's RGB, HDR E5BGR9
 *
 * Light styles. Style 0 carries every light that is always on and the
 * whole bounce. A light with a targetname and no style of its own is
 * switchable: each targetname gets the next style from 32 (as Quake's
 * light tools number them), a "style" key in the light's entity so the
 * game can switch it, and a lightmap of its own on the faces it reaches:
 * its direct light only. A light with "style" 1..63 lights that style's
 * map the same way. A face holds at most 4 styles: the brightest are
 * kept, and the rest are a warning naming the face.
 *
 * Conventions: by default the light model of Quake's light tools (the
 * falloffs of docs/map.md, linear by default; anglescale 0.5; a light's
 * value, and worldspawn's minlight, taken at half, their -range 0.5:
 * a light of 300 gives 150 beside it, as theirs do); physical
 * (opts.physical) makes every light inverse-square and Lambertian, the
 * model the accuracy suite measures.
 */
#ifndef RB_QLIGHT_H
#define RB_QLIGHT_H

#include <stddef.h>
#include <stdint.h>

#include "bspfile.h"
#include "materials.h"
#include "rb.h"
#include "trace.h"

#define QLIGHT_FIRST_SWITCHABLE 32 /* the first style given to a targetname */
#define QLIGHT_ANGLESCALE 0.5      /* Quake's tools' default */
#define QLIGHT_RANGESCALE 0.5      /* their default brightness scale of a light's value (light -range) */

typedef struct qlight_opts {
    int physical;          /* 1: inverse-square + Lambert for every light */
    double patch_size;     /* 0: the scene's default */
    int extra;             /* supersamples a side per luxel (0: 1) */
    int gather;            /* final gather strata a side (0: luxel.h's default; < 0: off) */
    int threads;           /* 0: all cores */
    double threshold;      /* radiosity stop: unshot below this fraction (0: 1e-3) */
    int max_iterations;    /* 0: no limit */
    int no_bounce;         /* 1: direct light only (no radiosity solve) */
    double bounce_scale;   /* scales every reflectance for the bounce (0: 1) */
    double minlight;       /* > 0: this floor (Quake brightness); 0: worldspawn's _minlight or light */
    double range_scale;    /* Quake model: lights' and worldspawn minlight's values scaled by this
                            * (0: QLIGHT_RANGESCALE); not for suns, not with physical */
    const materials_t *materials; /* NULL: texture colours, else 0.5 grey */
    trace_backend_t trace;
    int bspx_hdr;          /* also make the E5BGR9 luxels */
    uint64_t seed;         /* 0: 1 */
    /* Added for dirtmapping (ambient occlusion, docs/light.md): 1 turns it
     * on for every light (as worldspawn's _dirt 1 does; a light's _dirt -1
     * still opts out). The others > 0 win over worldspawn's _dirtdepth,
     * _dirtscale, _dirtgain, _dirtangle (0: theirs, else 128, 1, 1, 88). */
    int dirt;
    double dirt_depth, dirt_scale, dirt_gain, dirt_angle;
} qlight_opts_t;

typedef struct qlight_stats {
    int faces, faces_lit, polys;
    long luxels;           /* luxels written (all styles) */
    int lights, styles;    /* lights; styles besides 0 in use */
    int too_many_styles;   /* faces that were touched by more than 4 */
    int patches, iterations;
    double residual;
    double median_brightness; /* of style 0's luxels, Quake brightness */
    double t_scene, t_prepare, t_solve, t_luxels, t_total;
} qlight_stats_t;

typedef struct qlight_result {
    uint8_t (*styles)[BSPFILE_MAX_STYLES]; /* per face */
    int32_t *lightofs;     /* per face: into grey (x3 into rgb, x4 into e5) */
    uint8_t *grey;         /* the LIGHTING lump (Quake 2: RGB, as rgb) */
    size_t greylen;
    uint8_t *rgb;          /* greylen x 3: the .lit's body, RGBLIGHTING */
    uint32_t *e5;          /* greylen, with bspx_hdr: LIGHTING_E5BGR9 */
    char *entities;        /* the entities text with styles written in, or NULL if unchanged */
    qlight_stats_t st;
    char **warnings;       /* owned */
    int nwarnings;
} qlight_result_t;

/* Light f. Returns 0 with *r filled (qlight_result_free), or a negative
 * RB_E* code with err set ("NAME: ..."). progress (may be NULL) gets one
 * line per phase. */
int qlight_bake(const bspfile_t *f, const qlight_opts_t *o, qlight_result_t *r, void (*progress)(void *, const char *),
                void *ud, rb_err_t *err);
void qlight_result_free(qlight_result_t *r);

/* Pack linear RGB (Quake brightness / 255 as 1.0) as E5BGR9. */
uint32_t qlight_e5bgr9(double r, double g, double b);

#endif
