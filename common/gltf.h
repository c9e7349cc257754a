/*
 * gltf.h - the bake as one binary glTF 2.0 file (scene.glb) that Blender,
 * Godot and three.js open as baked: the scene's polygons with their own
 * texture coordinates and the lightmap's, one material per scene
 * material, the lightmap embedded.
 *
 *     gltf_opts_t go = {.radiance_png = png, .radiance_len = n, ...};
 *     gltf_write_stream(scene, lm, &go, f, &err);
 *
 * What is in it (docs/formats.md, "scene.glb"):
 *   - one mesh, one primitive per material that some polygon uses, each
 *     polygon a triangle fan (polygons are convex); every polygon vertex
 *     is its own glTF vertex (polygons own their vertices, as in scene_t),
 *     and the vertices of a primitive are the scene's in order, so vertex
 *     k of material m's primitive is the k-th vertex of m's polygons.
 *   - POSITION (the scene's, as float), NORMAL (scene_t.vnormals, else the
 *     polygon's plane normal), TEXCOORD_0 (scene_t.texcoords, glTF's
 *     orientation: v down from the image's top; the lightmap UVs again
 *     when the scene has none, since glTF wants TEXCOORD_0 before
 *     TEXCOORD_1), TEXCOORD_1 (lightmap_t.uv, the atlas position).
 *   - per scene material: baseColorFactor Kd (alpha 1), metallic 0,
 *     roughness 1; baseColorTexture (texCoord 0) when the material names a
 *     texture among o->files that is a PNG or JPEG; emissiveTexture =
 *     image 0, the radiance lightmap, through texCoord 1, emissiveFactor
 *     1 (so a plain viewer shows the bake); extras.radbake.irradiance =
 *     the irradiance atlas (image 1, texCoord 1), for engines that
 *     multiply their textures by the light arriving.
 *   - z_up: the root node turns the scene's +Z up to glTF's +Y (a -90
 *     degree rotation about X); the mesh data stay the bake's own.
 * Layout by the specification: the 12-byte header, a JSON chunk padded
 * with spaces and a BIN chunk padded with zeros, both to 4 bytes; every
 * buffer view starts at a multiple of 4; each accessor has min and max;
 * indices are the smallest unsigned type that holds the primitive's
 * largest index below the type's all-ones value (glTF reserves it for
 * primitive restart).
 *
 * Limits: a primitive's vertex count fits uint32, the file 4 GiB
 * (RB_ELIMIT beyond).
 */
#ifndef RB_GLTF_H
#define RB_GLTF_H

#include <stddef.h>
#include <stdio.h>

#include "lightmap.h"
#include "rb.h"
#include "scene.h"

/* A file a material may name as its texture (a job's extra file). */
typedef struct gltf_file {
    const char *name;
    const void *data;
    size_t len;
} gltf_file_t;

typedef struct gltf_opts {
    const void *radiance_png;   /* the emissive lightmap (PNG bytes), required */
    size_t radiance_len;
    const void *irradiance_png; /* the irradiance atlas (PNG bytes), or NULL */
    size_t irradiance_len;
    const gltf_file_t *files;   /* where material textures are looked up; may be NULL */
    int nfiles;
    int z_up;                   /* 1: the scene's up is +Z (Quake): the root node turns it */
} gltf_opts_t;

/* Write the GLB of s and its lightmap lm (lm->scene == s) into f. Returns
 * 0, RB_EINVAL (lm not of s, no radiance PNG), RB_ELIMIT (too large) or
 * RB_EIO (the stream failed), with err set. */
int gltf_write_stream(const scene_t *s, const lightmap_t *lm, const gltf_opts_t *o, FILE *f, rb_err_t *err);

/* The texture of material m: its texture's entry among files if it is a
 * PNG or JPEG (by its first bytes), else NULL; *mime gets its type. */
const gltf_file_t *gltf_material_texture(const scene_material_t *m, const gltf_file_t *files, int nfiles,
                                         const char **mime);

#endif
