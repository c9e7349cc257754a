/*
 * scene.h - the scene model: planar convex polygons with materials, point
 * lights and bounds. Loaders (obj.c, later map.c) fill it; everything after
 * loading reads it and never changes it.
 *
 * Units: a material's ke is emitted radiance. Every radiance radbake prints
 * or writes is in the same units, so an emitter with Ke 1 1 1 facing the
 * void reads 1.0. A point light's intensity is radiant intensity (W/sr) in
 * those units. See docs/formats.md.
 *
 * scene_add_polygon validates and normalises what a loader hands it: it
 * drops degenerate input (counted in stats), splits non-planar or
 * non-convex n-gons, and stores convex planar polygons only.
 */
#ifndef RB_SCENE_H
#define RB_SCENE_H

#include "rb.h"
#include "vec.h"
#include "winding.h"

/* Limits that keep a hostile file from making the loader allocate without
 * bound (beyond what the file's own size implies). */
#define SCENE_MAX_POLY_VERTS 4096
#define SCENE_MAX_MATERIALS 65536
#define SCENE_MAX_LIGHTS 65536
#define SCENE_MAX_NAME 64
#define SCENE_MAX_WARNINGS 64 /* kept verbatim; the rest are counted */
/* Added: faces with a coordinate beyond +-SCENE_MAX_COORD are dropped as
 * degenerate, so that squared distances and areas stay finite. */
#define SCENE_MAX_COORD 1e30

typedef struct scene_material {
    char name[SCENE_MAX_NAME];
    vec3_t kd; /* diffuse reflectance, each channel in [0, 0.99] */
    vec3_t ke; /* emitted radiance */
    int sky;   /* added for sun lights: 1 if a SCENE_LIGHT_SUN enters through it */
    /* Added for glTF output: the diffuse texture the input names for it
     * (an MTL's map_Kd, a plain file name), "" if none; and its size in
     * texels where the input knows it (0 otherwise). Only writers read
     * them. */
    char texture[SCENE_MAX_NAME];
    int tex_w, tex_h;
} scene_material_t;

typedef struct scene_poly {
    int first;    /* index of the first vertex in scene->verts */
    int n;        /* vertex count, >= 3; convex, counter-clockwise from the front */
    int material; /* index into scene->mats */
    int src_line; /* line of the input that defined it (0 if none) */
    plane_t plane;
    double area;
} scene_poly_t;

/* How a light's irradiance falls with distance d. Inverse-square is the
 * physical model (and the zero value); the others are Quake's (map lights,
 * docs/map.md), written as a factor on the inverse-square law:
 * E = I cos / d^2 x scene_light_scale(). */
typedef enum scene_falloff {
    SCENE_FALLOFF_INVERSE_SQUARE = 0, /* E = I cos / d^2 */
    SCENE_FALLOFF_LINEAR = 1,         /* E = I cos / ref^2 x max(0, 1 - d / range) */
    SCENE_FALLOFF_INVERSE = 2,        /* E = I cos / (ref d) */
    SCENE_FALLOFF_NONE = 3,           /* E = I cos / ref^2 */
    SCENE_LIGHT_SUN = 4               /* directional, see sun_e */
} scene_falloff_t;

typedef struct scene_light {
    vec3_t pos;
    vec3_t intensity; /* radiant intensity, W/sr in radiance units */
    /* Added for map lights; all zero is an isotropic, physical point light
     * (what --light and every earlier scene make). */
    int falloff;      /* scene_falloff_t */
    double ref;       /* reference distance of the non-physical falloffs (> 0 for them) */
    double range;     /* SCENE_FALLOFF_LINEAR: the distance where it reaches 0 */
    vec3_t spot_dir;  /* unit axis of a spotlight; zero: omni */
    double spot_cos;  /* spotlight: cos of the cone's half angle */
    double spot_soft_cos; /* spotlight: cos of the inner (full strength) half angle, >= spot_cos */
    /* SCENE_LIGHT_SUN: parallel light travelling along spot_dir that
     * arrives only through polygons of sky materials: a surface facing it
     * through the sky gets irradiance sun_e (E = sun_e cos). intensity is
     * then only its energy bookkeeping: the flux the sky openings let in,
     * sun_e x their area across the beam, over 4 pi (so that 4 pi I is
     * what it emits); pos is any point in the level. */
    vec3_t sun_e;
    /* Added for Quake's light model: the receiver's cosine enters as
     * angle_floor + (1 - angle_floor) cos (Quake's anglescale a is
     * 1 - angle_floor; 0.5 in its tools). 0: Lambert, the physical law. */
    double angle_floor;
    /* Added for Quake's dirtmapping (its _dirt, _dirtscale, _dirtgain keys,
     * read by map_add_lights; only radbake light uses them): dirt -1 never
     * dimmed, 1 always, 0 as the level says; dirt_scale and dirt_gain 0:
     * the level's. */
    double dirt, dirt_scale, dirt_gain;
} scene_light_t;

typedef struct scene_stats {
    int input_faces;    /* faces read from the file */
    int dropped;        /* degenerate faces dropped (zero area, repeated vertices, NaN/Inf) */
    int split_faces;    /* non-planar or non-convex faces that were split */
    int duplicates;     /* exact duplicate faces (same vertices), dropped */
    int coincident;     /* coplanar overlapping faces (kept, reported) */
    int clamped_kd;     /* materials whose Kd was clamped to 0.99 */
    int missing_mtl;    /* usemtl names with no definition */
} scene_stats_t;

typedef struct scene {
    vec3_t *verts;
    int nverts, cap_verts;
    scene_poly_t *polys;
    int npolys, cap_polys;
    scene_material_t *mats;
    int nmats, cap_mats;
    scene_light_t *lights;
    int nlights, cap_lights;
    vec3_t mins, maxs; /* bounds of polygons and lights, valid after scene_finish */
    int finished;      /* 1 once scene_finish succeeded */
    scene_stats_t stats;
    char *warnings[SCENE_MAX_WARNINGS];
    int nwarnings;      /* kept in warnings[] */
    int warnings_total; /* including the ones not kept */
    /* Set by a loader around one scene_add_face* call: the face is convex
     * but for its points' rounding, so a planar split of it (into exact
     * convex pieces) is counted in stats.split_faces but not warned. */
    int quiet_rounding;
    /* Added for duplicate detection (scenedup.c) and messages. */
    char *name;     /* input file name used in warnings, or NULL; owned */
    int src_faces;  /* 1: src_line is an input face's index + 1 (a .bsp has no lines) */
    int *poly_face; /* per polygon: index of the input face it came from
                     * (the pieces of one split face share it); parallel
                     * to polys, capacity cap_poly_face */
    int cap_poly_face;
    /* Where a player would first look from, when the input says (a map's
     * info_player_start): the preview's default camera. */
    int has_view;
    vec3_t view_pos, view_dir;
    /* Added for OBJ's vn (smooth shading): per vertex, parallel to verts
     * (capacity cap_vnormals), the unit shading normal the input gave that
     * polygon vertex, on its polygon's front side (dot with the plane's
     * normal > 0); the plane's normal where the input gave none. NULL when
     * no face gave a usable normal (every scene without vn). Only direct
     * light's cosine reads them (scene_shading_normal); geometry, the
     * duplicate test and the solver never do. */
    vec3_t *vnormals;
    int cap_vnormals;
    /* Added for glTF output: per vertex, parallel to verts (capacity
     * cap_texcoords), the texture coordinates the input gave that polygon
     * vertex, in the image's orientation (u to the right, v down from the
     * top, as lightmap_t.uv and glTF have it: an OBJ vt (u, v) is stored
     * as (u, 1 - v)); a .map's texture projection in texels, or over the
     * texture's size where the material knows it (tex_w, tex_h); (0, 0)
     * where the input gave none. NULL when no face gave any. Nothing but
     * writers reads them. */
    double (*texcoords)[2];
    int cap_texcoords;
} scene_t;

/* Lifecycle. scene_free accepts NULL. */
scene_t *scene_new(void);
void scene_free(scene_t *s);

/* Bytes s holds (its arrays at their capacity): what a preparation's
 * memory budget counts for the scene. */
size_t scene_memory(const scene_t *s);

/* Set the file name used in warnings (copied; NULL clears it). */
void scene_set_name(scene_t *s, const char *name);

/* Record a warning for the user ("file:line: what"); kept up to
 * SCENE_MAX_WARNINGS, counted beyond. */
void scene_warn(scene_t *s, const char *fmt, ...) __attribute__((format(printf, 2, 3)));

/* The same about input line `line`, prefixed "name:line: " (the name set
 * by scene_set_name, else "scene"); with src_faces, "name: face N: ". */
void scene_warn_at(scene_t *s, int line, const char *fmt, ...) __attribute__((format(printf, 3, 4)));

/* What src_line names, for a message: "line 12", or with src_faces
 * "face 11"; into buf, which it returns. */
const char *scene_src_ref(const scene_t *s, int src_line, char buf[32]);

/* Add a material; returns its index, or an existing one with the same name.
 * Kd above 0.99 is clamped (counted, and warned once per material). Returns
 * RB_ELIMIT past SCENE_MAX_MATERIALS. */
int scene_add_material(scene_t *s, const char *name, vec3_t kd, vec3_t ke);

/* Index of the material called name, or -1. */
int scene_find_material(const scene_t *s, const char *name);

/* The default material (0.5 grey, no emission), created on first use. */
int scene_default_material(scene_t *s);

/* Add an input face of n points. Degenerate faces are dropped and counted;
 * non-planar or non-convex ones are split into convex planar pieces.
 * Returns the number of polygons added (0 if dropped), or RB_ELIMIT if
 * n > SCENE_MAX_POLY_VERTS. */
int scene_add_face(scene_t *s, const vec3_t *p, int n, int material, int src_line);

/* scene_add_face with a shading normal per point: vn NULL (none, exactly
 * scene_add_face), or n normals, each of any length (normalised here) or
 * zero, non-finite or too small to normalise for "none given" (the piece's
 * plane normal). The pieces' vertices keep their input points' normals
 * (pieces reuse the input's points, polydecomp.h). Per stored polygon, a
 * given normal facing away from its plane (dot with the plane's normal
 * <= 0) is fixed, with a warning: if every given normal of the polygon
 * points behind it (dot < 0: a face wound against its normals, which is
 * what an exporter's mirrored or flipped face looks like) all are negated;
 * otherwise each such normal is replaced by the plane's normal (a shading
 * normal must face where the face does, and the light behind a face
 * never reaches it: direct.h). The first face with a usable normal
 * creates s->vnormals (every earlier polygon's vertices get their plane's
 * normal). Returns as scene_add_face. */
int scene_add_face_vn(scene_t *s, const vec3_t *p, const vec3_t *vn, int n, int material, int src_line);

/* scene_add_face_vn with texture coordinates per point too: uv NULL
 * (none), or n pairs (non-finite ones read as 0). The pieces' vertices
 * keep their input points' pairs. The first face with uv creates
 * s->texcoords (every earlier vertex gets (0, 0)). Returns as
 * scene_add_face. */
int scene_add_face_attr(scene_t *s, const vec3_t *p, const vec3_t *vn, const double (*uv)[2], int n, int material,
                        int src_line);

/* Add the quad p0..p3 (counter-clockwise seen from its front) of material
 * m: scene_add_face of four points, with its return value. */
int scene_add_quad(scene_t *s, vec3_t p0, vec3_t p1, vec3_t p2, vec3_t p3, int m);

/* Add the six faces of the axis-aligned box lo..hi of material m, facing
 * into it (inward) or out of it, less the faces in skip_mask (bit
 * 2 * axis + side, side 1 the high one). Faces go in axis order, low side
 * first. Returns the number of polygons added (one per face kept of a box
 * with positive extents), or the first negative scene_add_face code. */
int scene_add_box(scene_t *s, vec3_t lo, vec3_t hi, int m, int inward, int skip_mask);

/* Add a point light. Returns 0 or RB_EINVAL for non-finite values. */
int scene_add_light(scene_t *s, vec3_t pos, vec3_t intensity);

/* Add a light with every field (falloff, spot). Returns 0, RB_EINVAL for
 * non-finite or inconsistent values, RB_ELIMIT past SCENE_MAX_LIGHTS. */
int scene_add_light_full(scene_t *s, const scene_light_t *l);

/* The factor on the inverse-square law of light l at point p: 1 for a
 * physical omni light; the falloff and the spot cone otherwise (>= 0). */
double scene_light_scale(const scene_light_t *l, vec3_t p);

/* The factor on Lambert's cos of a receiver at cosine c > 0 to light l:
 * (angle_floor + (1 - angle_floor) c) / c; 1 for a physical light. */
double scene_light_angle(const scene_light_t *l, double c);

/* Parse "X,Y,Z,R,G,B" (the --light option). */
int scene_parse_light(const char *spec, scene_light_t *out, rb_err_t *err);

/* Finish loading: compute bounds, detect duplicate (dropped) and coincident
 * (reported) faces. Returns RB_EEMPTY if no polygon is left. Once it
 * succeeded, later calls return 0 and change nothing. */
int scene_finish(scene_t *s, rb_err_t *err);

/* Plane epsilon scaled to the scene: distances below it count as zero. */
double scene_epsilon(const scene_t *s);

/* A new winding holding polygon i's points. */
winding_t *scene_poly_winding(const scene_t *s, int i);

/* Total polygon area. */
double scene_area(const scene_t *s);

/* ---- shading normals ---------------------------------------------------- */

/* The unit normal at p, a point of polygon poly (off its plane: projected
 * onto it), interpolated from vn[0..n), one unit normal per vertex of the
 * polygon (front-facing), by mean value coordinates (Floater), normalised:
 * smooth inside, vn[k] at vertex k, on an edge the normalised linear blend
 * of its two ends, and linear precision (vertex values that are an affine
 * function of position are reproduced exactly before normalising). The
 * plane's normal where the blend does not face the front. phong.c's
 * interpolation and scene_shading_normal's. */
vec3_t scene_interp_normal(const scene_t *s, int poly, const vec3_t *vn, vec3_t p);

/* The shading normal at p on polygon poly: scene_interp_normal of the
 * polygon's vnormals, or its plane's normal (bit for bit) when the scene
 * has none. */
vec3_t scene_shading_normal(const scene_t *s, int poly, vec3_t p);

/* scene_shading_normal as luxel_opts_t.normal_at wants it (ud: the
 * const scene_t). */
vec3_t scene_shading_normal_at(void *ud, int poly, vec3_t p);

#endif
