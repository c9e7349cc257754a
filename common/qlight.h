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

#include "bsp.h"
#include "bspfile.h"
#include "materials.h"
#include "pvs.h"
#include "rad.h"
#include "scene.h"
#include "rb.h"
#include "trace.h"

#define QLIGHT_FIRST_SWITCHABLE 32 /* the first style given to a targetname */
#define QLIGHT_ANGLESCALE 0.5      /* Quake's tools' default */
#define QLIGHT_MAX_DECOUPLED 1024  /* decoupled luxels a side, at most */
#define QLIGHT_DECOUPLED_RECORD 40 /* DECOUPLED_LM bytes per face */
#define QLIGHT_RANGESCALE 0.5      /* their default brightness scale of a light's value (light -range) */

typedef struct qlight_opts {
    int physical;          /* 1: inverse-square + Lambert for every light */
    struct lmpart *part;   /* optional: the luxel passes in parts (lmpart.h) */
    double patch_size;     /* 0: the scene's default */
    int extra;             /* supersamples a side per luxel (0: 1) */
    int gather;            /* final gather strata a side (0: luxel.h's default; < 0: off) */
    int threads;           /* 0: all cores */
    double threshold;      /* radiosity stop: unshot below this fraction (0: 1e-3) */
    int max_iterations;    /* 0: no limit */
    int vis_rays;          /* visibility rays per patch pair in the solve (0: rad.h's default, 4) */
    int overshoot;         /* rad_opts_t.overshoot: 0 the default (on: fewer iterations, as close to the
                            * answer, docs/light.md), 1 on, < 0 off (the plain solve) */
    double vis_adapt;      /* rad_opts_t.vis_adapt (0: RAD_VIS_ADAPT_LEVEL; < 0: off, every pair all rays) */
    int no_bounce;         /* 1: direct light only (no radiosity solve) */
    double bounce_scale;   /* scales every reflectance for the bounce (0: 1) */
    double minlight;       /* > 0: this floor (Quake brightness); 0: worldspawn's _minlight or light */
    double range_scale;    /* Quake model: lights' and worldspawn minlight's values scaled by this
                            * (0: QLIGHT_RANGESCALE); not for suns, not with physical */
    const materials_t *materials; /* NULL: texture colours, else 0.5 grey */
    trace_backend_t trace;
    int bspx_hdr;          /* also make the E5BGR9 luxels */
    double luxel_size;     /* world units per luxel; 0 or 16: the engines' grid only; else also a decoupled
                            * grid at that size (BSPX DECOUPLED_LM) after the standard maps */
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
    uint8_t *decoupled;    /* the DECOUPLED_LM lump (with luxel_size): per face u16 width, u16 height,
                            * i32 offset into the lump (-1 none), float world_to_lm[2][4]; little-endian */
    size_t decoupled_len;
    qlight_stats_t st;
    char **warnings;       /* owned */
    int nwarnings;
} qlight_result_t;

/* Light f here, every phase in one call: the level's scene, the bake
 * (bake.h), the solve, the lighting. Returns 0 with *r filled
 * (qlight_result_free), or a negative RB_E* code with err set ("NAME:
 * ..."). progress (may be NULL) gets one line per phase. */
int qlight_bake(const bspfile_t *f, const qlight_opts_t *o, qlight_result_t *r, void (*progress)(void *, const char *),
                void *ud, rb_err_t *err);
void qlight_result_free(qlight_result_t *r);

/* ---- the same in phases, for the bake pipeline (bake.h, the service) ---- */

struct bake;
typedef struct qlight_level qlight_level_t;

/* The level of f (borrowed: it must outlive the level): *scene gets its
 * faces and its style-0 lights, not finished (the bake's scene phase
 * finishes it); the level keeps the rest (styles, the face map). o's
 * materials are read here only. NULL with err set on failure. */
qlight_level_t *qlight_level_new(const bspfile_t *f, const qlight_opts_t *o, scene_t **scene, rb_err_t *err);
/* (Each polygon of *scene has its BSP face's index + 1 as src_line.) */
void qlight_level_free(qlight_level_t *L);
const bspfile_t *qlight_level_file(const qlight_level_t *L);

/* The bake's tree and PVS taken from the file (the BSP and PVS phases of
 * a level's bake, bake.c): model 0's nodes with the file's leaves, solid
 * where the file says, each scene polygon on the node its face lies on
 * (bsp_adopt); the PVS from the visdata, decompressed per leaf (Quake 2:
 * per cluster) and made symmetric (pvs_from_rows). NULL with err naming
 * the file and lump. */
bsp_t *qlight_level_tree(const qlight_level_t *L, const scene_t *s, rb_err_t *err);
pvs_t *qlight_level_pvs(const qlight_level_t *L, const bsp_t *b, rb_err_t *err);

/* What the lighting may set after the scene was made (the output side of
 * qlight_opts_t). */
typedef struct qlight_light_opts {
    int extra, gather, threads, no_bounce, bspx_hdr;
    double minlight;
    double luxel_size; /* qlight_opts_t.luxel_size */
    struct lmpart *part; /* qlight_opts_t.part */
} qlight_light_opts_t;

/* Light the level's luxels from the bake b of its scene (prepared) and
 * the solution st; lo NULL keeps qlight_level_new's options. */
int qlight_level_light(qlight_level_t *L, const struct bake *b, const rad_state_t *st, const qlight_light_opts_t *lo,
                       qlight_result_t *r, void (*progress)(void *, const char *), void *ud, rb_err_t *err);

/* The lit level as bytes (f with r's lighting; bspx: RGBLIGHTING and,
 * with r->e5, LIGHTING_E5BGR9) and, if lit is not NULL and f is a Quake
 * level, its .lit; malloc'd. 0 or RB_E* with err set. */
int qlight_result_bytes(const bspfile_t *f, const qlight_result_t *r, int bspx, uint8_t **bsp, size_t *bsp_len,
                        uint8_t **lit, size_t *lit_len, rb_err_t *err);

/* NAME.bsp's .lit beside it, NAME.lit (any other name gets .lit added),
 * into out (n bytes, truncated to fit). */
void qlight_lit_name(const char *bsp, char *out, size_t n);

/* Pack linear RGB as E5BGR9, 1.0 the identity (FTE's BSPX notes: the
 * texture at its own colour, Quake brightness 128, where the byte lumps
 * put 255 at twice that). */
uint32_t qlight_e5bgr9(double r, double g, double b);

#endif
