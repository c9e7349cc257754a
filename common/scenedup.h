/*
 * scenedup.h - duplicate and coincident faces of a scene, found once all
 * its faces are in (scene_finish calls it; nothing else needs to).
 */
#ifndef RB_SCENEDUP_H
#define RB_SCENEDUP_H

#include "scene.h"

/* Drop polygons that repeat an earlier one's points (within
 * scene_epsilon, in either direction), counted in s->stats.duplicates, and
 * report coplanar overlapping ones (kept, counted in s->stats.coincident),
 * each with a warning. Polygons and points left keep their order; s's
 * bounds must be current (the tolerance is scaled to them) and are not
 * updated. Pieces of one input face (s->poly_face) never count against
 * each other. */
void scenedup_find(scene_t *s);

#endif
