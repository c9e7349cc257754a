/*
 * fixtures.h - what several test files share: small scene builders, the
 * tests' random generators, file and directory helpers and the rad_state_t
 * comparison. Everything here uses common/ only, so it is linked into both
 * test binaries (build/tests-common and build/tests; see the Makefile).
 *
 * Usage:
 *
 *     scene_t *s = fx_furnace_scene(v3(1, 1, 1), v3(0.5, 0.5, 0.5));
 *     fx_quad(s, a, b, c, d, m);             // asserts one polygon added
 *     bake_t *k = fx_bake(s, 0, 1, BAKE_READY); // ready to solve
 *     fx_rng_t r = {42};
 *     double u = fx_xorshift_unit(&r);        // [0, 1)
 *     char *text = fx_slurp(fx_tmp_path("out.json"), NULL);
 *
 * A helper that fails ASSERTs (aborting the test's process) instead of
 * returning an error, so a test reads as its steps. The scene builders
 * proper live in common/scene.c (scene_add_quad, scene_add_box): the chart
 * tool builds its scenes with them too.
 */
#ifndef RB_TEST_FIXTURES_H
#define RB_TEST_FIXTURES_H

#include <stddef.h>
#include <stdint.h>

#include "bake.h"
#include "lightmap.h"
#include "rad.h"
#include "scene.h"
#include "vec.h"

/* ---- scenes ------------------------------------------------------------- */

/* The Cornell box bundled with the sources (relative to the tree). */
#define FX_CORNELL "scenes/cornell/CornellBox-Original.obj"

/* The tests' way into the pipeline: a bake of s (taken: bake_free frees
 * it) prepared through bake_prepare up to `until`, never phase by phase;
 * the test fails with the error otherwise. size > 0: the patch size;
 * size <= 0: -size times the default (0: the default). The PVS (2
 * threads) when with_pvs; the default tracer. */
bake_t *fx_bake(scene_t *s, double size, int with_pvs, bake_phase_t until);

/* A lightmap test's bake: s baked up to its tracer at patch size `patch`
 * (no PVS), a zeroed radiance per patch for the test to fill, and room
 * for the lightmap it builds. s, b, ps and tr are shorthands into bk. */
typedef struct fx_lmbake {
    bake_t *bk;
    scene_t *s;
    bsp_t *b;
    patch_set_t *ps;
    tracer_t *tr;
    vec3_t *rad;
    lightmap_t *lm;
} fx_lmbake_t;

void fx_lmbake_open(fx_lmbake_t *k, scene_t *s, double patch);
void fx_lmbake_free(fx_lmbake_t *k); /* lm (if any), rad and the bake */

/* A finished scene with a BSP-walk tracer over it (double precision; not
 * the Embree default the solver uses): what the path tracer's tests
 * trace against. fx_traced_close frees all three. */
typedef struct fx_traced {
    scene_t *s;
    bsp_t *b;
    tracer_t *t;
} fx_traced_t;

fx_traced_t fx_traced_open(scene_t *s);
void fx_traced_close(fx_traced_t *k);

/* scene_add_quad, asserting that it adds exactly one polygon. */
void fx_quad(scene_t *s, vec3_t a, vec3_t b, vec3_t c, vec3_t d, int m);

/* scene_add_box, asserting that every face not skipped is added. */
void fx_box(scene_t *s, vec3_t lo, vec3_t hi, int m, int inward, int skip_mask);

/* The furnace: a closed 4 x 3 x 5 room (normals inward) holding a floating
 * 1.5 x 1 x 2 box (normals outward), every face emitting e and reflecting
 * rho per channel. Every ray from a front face meets a front face, so in
 * equilibrium every patch reads e / (1 - rho): whatever it sees, it sees
 * surfaces of that radiance over its whole hemisphere. The same geometry
 * as chart_scene_furnace. Returns the scene, not finished (caller frees). */
scene_t *fx_furnace_scene(vec3_t e, vec3_t rho);

/* A new scene loaded from the OBJ file rel (relative to the source tree),
 * not finished; prints the loader's message and fails if it does not load. */
scene_t *fx_load_obj(const char *rel);

/* A lit reference level of tests/data/bsp by its name: the file itself,
 * or -- for one kept small in the repository -- its unlit compile with the
 * other tool's face records (styles, light offsets) and lighting lump
 * length from NAME.faces ("RBLO", u32 faces, u32 lighting bytes, then per
 * face i32 lightofs and 4 style bytes), the lighting zeroed: the layout
 * of that tool's file, not its light. */
struct bspfile;
struct bspfile *fx_load_lit_ref(const char *rel);

/* OBJ text loaded as "t.obj" (no MTL lookup), asserting the loader returns
 * want_rc; err (may be NULL) gets its message. Not finished. */
scene_t *fx_load_obj_text(const char *text, int want_rc, rb_err_t *err);

/* 1 if one of s's warnings contains text. */
int fx_has_warning(const scene_t *s, const char *text);

/* ---- random numbers ----------------------------------------------------- */

/* A test's own generator state (the solver's draws are counter-based,
 * rng.h; these only make test inputs). Seed it with any value but 0 for
 * the xorshift generator. */
typedef struct fx_rng {
    uint64_t s;
} fx_rng_t;

/* Marsaglia's xorshift64 (13, 7, 17): a double in [0, 1). */
double fx_xorshift_unit(fx_rng_t *r);

/* SplitMix64: the next 64-bit word, and a double in [0, 1) from it. */
uint64_t fx_splitmix(fx_rng_t *r);
double fx_splitmix_unit(fx_rng_t *r);

/* ---- files -------------------------------------------------------------- */

/* The file at path, NUL-terminated (test_read_file), asserting that it
 * opens; *len (if len is not NULL) its size. Caller frees. */
char *fx_slurp(const char *path, size_t *len);

/* test_tmpdir()/name, in one of eight static buffers used in turn (so up to
 * eight can be alive in one expression). */
const char *fx_tmp_path(const char *name);

/* The number of entries of directory dir, less "." and ".."; asserts that
 * it opens. */
int fx_count_entries(const char *dir);

/* ---- closed forms and comparisons --------------------------------------- */

/* The solid angle of the rectangle [x0, x1] x [y0, y1] of a plane seen
 * from a point at distance h > 0 from it, the coordinates taken from the
 * point's foot on the plane: the signed sum over the corners of
 * atan(x y / (h sqrt(x^2 + y^2 + h^2))). Omega is the integral of h / d^3
 * over the rectangle, so a point light of intensity I there gives the
 * rectangle a mean irradiance of I Omega / A. Independent of rad.c's
 * triangle fan, so a truth for it. */
double fx_rect_solid_angle(double h, double x0, double x1, double y0, double y1);

/* The unshot power of channel c that st's bookkeeping must equal: pi A B
 * summed over ps's patches (B their unshot radiance) plus 4 pi I for each
 * of s's lights not yet shot. */
double fx_unshot_sum(const scene_t *s, const patch_set_t *ps, const rad_state_t *st, int c);

/* 1 if a and b hold the same solver state bit for bit: counters, power
 * totals, per-patch radiance and unshot radiance, lights shot. */
int fx_same_state(const rad_state_t *a, const rad_state_t *b);

/* qsort comparator of ints, ascending. */
int fx_cmp_int(const void *a, const void *b);

#endif
