/*
 * maptex.h - a Quake .map side's texture projection as texel axes, and
 * the texture coordinates it gives points (scene_t.texcoords, which only
 * scene.glb reads). Quake's tools project a side's texture along fixed
 * axes: the standard format picks them from the face's plane (the floor,
 * the ceiling or one of four walls, whichever is nearest its normal),
 * rotates them by the side's angle and divides by its scales; Valve 220
 * writes the axes out. Either way
 *     s = dot(p, vecs[0].xyz) + vecs[0][3],  t = dot(p, vecs[1].xyz) + vecs[1][3]
 * in texels, t running down the image.
 */
#ifndef RB_MAPTEX_H
#define RB_MAPTEX_H

#include "scene.h"
#include "vec.h"

/* The texel axes vecs of a side with plane normal n: Valve 220's axes (two
 * of 4 numbers, as written) with proj = rot sx sy, or (axes NULL) the
 * standard format's proj = xoff yoff rot sx sy. A scale of 0 counts as 1. */
void maptex_axes(vec3_t n, const double (*axes)[4], const double *proj, double vecs[2][4]);

/* The n points p as scene texture coordinates of vecs: texels, over the
 * material's texture size where it is known (tex_w, tex_h > 0). malloc'd,
 * n pairs (the caller frees). */
double (*maptex_coords(const double (*vecs)[4], const scene_material_t *m, const vec3_t *p, int n))[2];

#endif
