/*
 * preview.h - a quick look at the bake: the scene rendered from a camera,
 * each pixel showing the baked lightmap radiance where its ray first hits
 * (lightmap_sample, bilinear), tone mapped with the PNG curve (image.h).
 * No lighting is computed here; what you see is what the atlas holds.
 *
 * Camera: position, target and vertical field of view in degrees; up is
 * +Y, or +Z when looking straight along Y. One ray per pixel through its
 * centre, or 2x2 per pixel (supersample = 2) averaged in linear radiance.
 * Rays that miss show `background`; polygons seen from behind (the baked
 * side is the front) show `backface`; both default to black.
 *
 * Default camera (preview_default_camera): looks at the centre of the
 * scene bounds from outside, along one of the six axis directions, far
 * enough that the bounds' enclosing sphere is entirely in view. The
 * direction is the one whose coarse test render (32 x 24 rays) sees the
 * most front faces, ties going to +Z, -Z, +X, -X, +Y, -Y in that order;
 * so a room with one open side (the Cornell box, open towards +Z) is
 * looked into through that side, and an object is seen from +Z. One more
 * candidate stands inside: half-way up above the middle of the largest
 * floor (polygon facing +Y; else the largest polygon), looking along the
 * longest free horizontal sight line of eight; it is taken when the best
 * outside view sees front faces on fewer than 1/8 of its test rays and the
 * inside one sees more: a closed level (from outside only back faces
 * show), while a room open on one side is still looked into from outside.
 *
 * Rows are rendered on threads; every pixel is computed on its own, so
 * the image does not depend on the thread count.
 */
#ifndef RB_PREVIEW_H
#define RB_PREVIEW_H

#include "image.h"
#include "lightmap.h"
#include "rb.h"
#include "scene.h"
#include "trace.h"
#include "vec.h"

#define PREVIEW_DEFAULT_W 800
#define PREVIEW_DEFAULT_H 600
#define PREVIEW_DEFAULT_FOV 50.0
/* At most 4096 x 4096 pixels (or as many in another shape): the render
 * holds a float RGB image, ~200 MB at this size. A client chooses the size
 * and a server renders it, so it is bounded before anything is allocated
 * (32767 x 32767 would take 12.9 GB). */
#define PREVIEW_MAX_PIXELS (4096L * 4096L)

typedef struct preview_camera {
    vec3_t pos, target;
    double fov; /* vertical, degrees, in (0, 180) */
} preview_camera_t;

typedef struct preview_opts {
    int width, height;   /* 0: 800 x 600; each at most IMAGE_MAX_DIM, together PREVIEW_MAX_PIXELS */
    int supersample;     /* 1 or 2 (0: 1) */
    int threads;         /* 0: all cores */
    double exposure;     /* stops, for the PNG */
    vec3_t background;   /* radiance shown where rays miss */
    vec3_t backface;     /* radiance shown on polygons seen from behind */
} preview_opts_t;

/* Parse "X,Y,Z,TX,TY,TZ,FOV". Returns 0, or RB_EINVAL with err saying
 * what is wrong (field count, a field that is not a number, FOV outside
 * (0, 180), position equal to target). */
int preview_parse_camera(const char *spec, preview_camera_t *cam, rb_err_t *err);

/* The default camera for s (see above) at the given field of view and
 * width / height aspect. tr may be NULL: then the view is from +Z. */
void preview_default_camera(const scene_t *s, const tracer_t *tr, double fov, double aspect,
                            preview_camera_t *cam);

/* The ray of normalised image position (x, y) in [0, 1]^2, (0, 0) the
 * top-left corner: returns the unit direction. */
vec3_t preview_ray(const preview_camera_t *cam, double aspect, double x, double y);

/* Render lm's scene through tr (which must trace that scene). opts may be
 * NULL. Returns a linear radiance image (caller frees), or NULL with err
 * set for bad options. */
image_t *preview_render(const lightmap_t *lm, const tracer_t *tr, const preview_camera_t *cam,
                        const preview_opts_t *opts, rb_err_t *err);

/* Render and write a PNG (tone mapped at opts->exposure). */
int preview_write_png(const lightmap_t *lm, const tracer_t *tr, const preview_camera_t *cam,
                      const preview_opts_t *opts, const char *path, rb_err_t *err);

#endif
