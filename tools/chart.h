/*
 * chart.h - the pieces of radbake-chart (issue 5, speed against accuracy)
 * that the tests also use: the bench scenes, one bake's pipeline, the
 * resampling of a reference solution onto another patching, the error
 * metrics, the Pareto front and the reference cache.
 *
 * Usage:
 *
 *     bake_t *k = chart_bake_open(chart_scene_furnace(0.95, 1), 1.0, 1, TRACE_EMBREE, &err);
 *     ... bake_solve(k, st, &o, ...) ...
 *     vec3_t *ref = malloc(k->patches->n * sizeof *ref);
 *     chart_resample(k->patches, ref_ps, ref_L, ref);  // or a closed form per patch
 *     chart_err_t e;
 *     chart_errors(k->scene, k->patches, st->radiance, ref, &e);
 *     bake_free(k);
 *
 * Radiance is compared on its grey value (the mean of the three channels):
 * the metrics are about the solver, not about colour.
 */
#ifndef RB_CHART_H
#define RB_CHART_H

#include "bake.h"
#include "bsp.h"
#include "patch.h"
#include "portal.h"
#include "pvs.h"
#include "rad.h"
#include "rb.h"
#include "scene.h"
#include "trace.h"
#include "vec.h"

/* ---- scenes and the pipeline ---------------------------------------------- */

/* A closed 4 x 3 x 5 room with a floating 1.5 x 1 x 2 box, every surface
 * emitting e and reflecting rho (grey): every patch reads e / (1 - rho)
 * in equilibrium. Returns the scene (not finished). */
scene_t *chart_scene_furnace(double rho, double e);

/* Forwards to scene_add_quad and scene_add_box (scene.h), kept for the
 * chart's own callers. A quad p0..p3 (counter-clockwise from its front) of
 * material m. */
void chart_quad(scene_t *s, vec3_t p0, vec3_t p1, vec3_t p2, vec3_t p3, int m);

/* The six faces of the box lo..hi, facing into it (inward) or out of it,
 * less the faces in skip_mask (bit 2 * axis + side, side 1 the high one). */
void chart_box(scene_t *s, vec3_t lo, vec3_t hi, int m, int inward, int skip_mask);

/* A bake of s (taken: freed by bake_free, or here on failure) ready to
 * solve: patches of size_factor x patch_default_size (adaptive from
 * 2^adapt times that when adapt > 0: bake_opts_t.adapt), the PVS when
 * with_pvs, the tracer be. NULL with err set on failure. */
bake_t *chart_bake_open(scene_t *s, double size_factor, int adapt, int with_pvs, trace_backend_t be, rb_err_t *err);

/* ---- references and metrics ----------------------------------------------- */

/* The grey value of a radiance. */
double chart_grey(vec3_t v);

/* The reference ref_L (one value per patch of ref) seen on the patching
 * ps: out[i] is the area-weighted mean of the reference patches of the same
 * scene polygon whose centres lie in patch i's polygon (exact when the
 * reference patching nests in ps's); a patch that holds no reference
 * centre takes the reference patch nearest its centre on its polygon (or
 * in the scene, if its polygon has none). Both sets must come from the
 * same scene (poly indices agree). */
void chart_resample(const patch_set_t *ps, const patch_set_t *ref, const vec3_t *ref_L, vec3_t *out);

typedef struct chart_err {
    double rms;      /* area-weighted RMS of (L - R) / R over patches */
    double max;      /* the largest |L - R| / R over patches */
    double face_rms; /* the same RMS over input faces' area means */
    double face_max;
} chart_err_t;

/* Errors of L against ref (both per patch of ps, grey values). A relative
 * error's denominator is R, but at least CHART_DARK times the scene's
 * area-weighted mean reference: a patch the reference says is black
 * counts its absolute error against the scene's brightness, not as
 * infinity. Faces: s->poly_face groups polygons; a face's mean is the
 * area-weighted mean of its patches. */
#define CHART_DARK 1e-2
void chart_errors(const scene_t *s, const patch_set_t *ps, const vec3_t *L, const vec3_t *ref, chart_err_t *e);

/* The bookkeeping's error: |emitted - absorbed - unshot - escaped| over
 * emitted, summed over channels (0 when nothing is emitted). */
double chart_balance_error(const rad_state_t *st);

/* Mark the runs on the Pareto front of (time, err), both to be small:
 * front[i] = 1 when no other run is at least as fast and as accurate and
 * strictly better in one. Runs with a non-finite value are never on it. */
void chart_pareto(int n, const double *time, const double *err, int *front);

/* The reference cache: a solution (radiance per patch) of a patching
 * recorded with its patch count and a checksum of the patch centres, so
 * that a file written for another patching is refused. Returns 0, or
 * RB_EIO (cannot write/read) or RB_EPARSE (not a cache of this patching)
 * with err set. */
int chart_ref_save(const char *path, const patch_set_t *ps, const vec3_t *L, rb_err_t *err);
int chart_ref_load(const char *path, const patch_set_t *ps, vec3_t *L, rb_err_t *err);

/* Peak resident memory since the last chart_peak_reset, in bytes (the
 * process's peak if the kernel's high-water mark cannot be reset). */
void chart_peak_reset(void);
size_t chart_peak_rss(void);

#endif
