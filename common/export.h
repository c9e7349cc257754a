/*
 * export.h - the bake as files a level designer opens: the scene as
 * Wavefront OBJ + MTL with lightmap texture coordinates, and the atlas as
 * Radiance HDR (linear) and sRGB PNG (tone mapped, image.h).
 *
 * scene.obj holds one "v" and one "vt" per polygon vertex (polygons own
 * their vertices, as in scene_t), one "vn" per polygon, "usemtl" whenever
 * the material changes and "f v/vt/vn ..." per polygon, counter-clockwise
 * from the front as in the input. vt is the vertex's position in the
 * atlas, OBJ-style: u to the right, v up from the bottom of the image
 * (v = 1 - lightmap_t's top-down coordinate).
 *
 * scene.mtl keeps each material's Kd and Ke and points map_Kd at the atlas
 * (lightmap.png), so Blender or any OBJ viewer shows the bake. The atlas
 * is outgoing radiance, which already includes Kd: display it unlit
 * (emission / shadeless), not multiplied by Kd again.
 *
 * Every file goes through outfile.h: written to a temporary beside it and
 * renamed when complete; errors are RB_EIO naming the path.
 */
#ifndef RB_EXPORT_H
#define RB_EXPORT_H

#include <stdio.h>

#include "lightmap.h"
#include "rb.h"
#include "scene.h"

/* Write obj_path and, beside it, the MTL (obj_path with its .obj suffix
 * replaced by .mtl, or .mtl appended), whose map_Kd names map_name
 * (relative to the MTL, e.g. "lightmap.png"). The MTL is written first;
 * if the OBJ then fails, the MTL stays (a valid file on its own). */
int export_obj(const scene_t *s, const lightmap_t *lm, const char *obj_path,
               const char *map_name, rb_err_t *err);

/* The same files into open streams: the OBJ naming its MTL mtl_name, the
 * MTL naming its map map_name (the caller checks the streams for errors;
 * lm must belong to s). irradiance: the map holds the light arriving
 * (`--lightmap irradiance`), which the MTL's comment then says. */
void export_obj_stream(const scene_t *s, const lightmap_t *lm, FILE *f, const char *mtl_name);
void export_mtl_stream(const scene_t *s, FILE *f, const char *map_name, int irradiance);

/* Write dir/lightmap.hdr, dir/lightmap.png (tone mapped at exposure_stops),
 * dir/scene.mtl and dir/scene.obj. Stops at the first failure. */
int export_bake(const scene_t *s, const lightmap_t *lm, const char *dir,
                double exposure_stops, rb_err_t *err);

#endif
