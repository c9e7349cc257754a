/*
 * atlas.h - the lightmap's atlas layout: every scene polygon's chart (a
 * rectangle of texels in its plane's grid basis, border included) and the
 * charts' positions in one atlas (lightmap.h defines charts and texels).
 * Used by lightmap.c only; gathering radiance into the texels is
 * lightmap.c's.
 */
#ifndef RB_ATLAS_H
#define RB_ATLAS_H

#include "lightmap.h"
#include "rb.h"
#include "scene.h"
#include "vec.h"

/* A polygon in its plane grid, as the layout measures it (gathering reads
 * it too). */
typedef struct atlas_poly {
    vec3_t n;       /* plane normal */
    double d;
    vec3_t u, v;    /* patch_basis(n) */
    vec3_t c;       /* centroid */
    vec3_t mins, maxs;
    double smin, smax, tmin, tmax; /* extent in luxels along u, v */
} atlas_poly_t;

/* Measure polygon i of s at luxel world units per texel. */
void atlas_poly_setup(const scene_t *s, int i, double luxel, atlas_poly_t *p);

/* Texel counts of p's chart along u and v (border included), in doubles so
 * that absurd sizes are caught before any conversion. */
void atlas_chart_dims(const atlas_poly_t *p, int border, double *w, double *h);

/* Lay out the atlas of s at luxel_size: fill polys[i] and charts[i] for
 * every polygon (size, grid origin s0/t0, basis, atlas position; surface
 * is left alone) and the atlas size *w x *h. opts must be complete
 * (border 1..4, max_size > 0). Returns 0, or RB_ELIMIT with err set when a
 * chart or the atlas would exceed opts->max_size (the message suggests a
 * luxel size that fits); polys and charts are then partly filled. */
int atlas_layout(const scene_t *s, double luxel_size, const lightmap_opts_t *opts, atlas_poly_t *polys,
                 lightmap_chart_t *charts, int *w, int *h, rb_err_t *err);

#endif
