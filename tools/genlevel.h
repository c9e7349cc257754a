/*
 * genlevel.h - a generated multi-room level: the test and benchmark scene
 * that grows from a thousand to a few hundred thousand polygons.
 *
 * Usage:
 *     genlevel_opts_t o = {.target_polys = 20000, .seed = 7};
 *     scene_t *s = scene_new();
 *     if (genlevel_build(s, &o, &err) < 0) ...
 *     genlevel_write_obj(s, "level.obj", &err);   (also writes level.mtl)
 *
 * Layout (y is up, as in OBJ files). Storey k's rooms stand on a grid of
 * rooms_x by rooms_y cells, room_size S apart in x and z: cell (i, j) is
 * [i S, (i+1) S] x [j S, (j+1) S], and its floor is at y = k (S/2 + S/16).
 * Walls are S/16 thick, centred on the cell boundaries; ceilings are S/2
 * above the floor. A cell holds either a room or a piece of a corridor (a
 * straight run of 3-5 cells, 3S/8 wide, along the middle of its cells; the
 * rest of those cells is solid). Every cell, room or corridor, has one
 * emissive panel centred over the middle of the cell, S/64 below the
 * ceiling and facing down, and no pillar stands under a panel.
 *
 * Spaces are joined by doorways through the walls between adjacent cells,
 * chosen as a random spanning tree of each storey (so every space of a
 * storey is reachable) plus a few extra loops. Doorways sit off-centre,
 * alternately towards one end of their wall and the other, so that sight
 * through a chain of them is short: rooms three cells apart in a row
 * rarely see each other. Storeys are sealed from one another.
 *
 * Guarantees: the surface is closed and consistently oriented; every
 * polygon is an axis-aligned rectangle facing into the air (counter-
 * clockwise from its front, the air side); outside the level is solid; no
 * two polygons overlap; no polygon is thinner than S/64 (S/(64 t) with
 * tessellate t). The layout is a pure function of (seed, grid, storeys);
 * untessellated, coordinates are multiples of S/128, so with a
 * power-of-two room size they are exact in binary.
 *
 * Limits: at most GENLEVEL_MAX_CELLS cells over all storeys (about 25 M
 * polygons), room_size in (0, 1e6].
 */
#ifndef RB_GENLEVEL_H
#define RB_GENLEVEL_H

#include "rb.h"
#include "scene.h"

#define GENLEVEL_MAX_CELLS (1 << 20)
#define GENLEVEL_DEFAULT_POLYS 2000
#define GENLEVEL_MAX_TESSELLATE 64

typedef struct genlevel_opts {
    int target_polys;   /* approximate polygon count wanted (0: default 2000); the level grows rooms to reach it */
    int rooms_x, rooms_y; /* grid of rooms; 0 = derived from target_polys */
    int floors;         /* storeys (0: 1) */
    unsigned seed;      /* layout choices (doorways, corridors, pillars) are a pure function of the seed */
    double room_size;   /* world units (0: 8) */
    /* Each rectangle cut into tessellate x tessellate coplanar pieces (0, 1:
     * whole): tessellate^2 times the polygons on the same planes, so the
     * same BSP cells (a level of many polygons whose cells a PVS can take,
     * as a mesh exported from a modelling tool is). target_polys then counts
     * the pieces. At most GENLEVEL_MAX_TESSELLATE. */
    int tessellate;
} genlevel_opts_t;

/* Build the level into s (which should be empty): materials "wall",
 * "floor", "ceiling", "pillar" and the emissive "light", then the polygons;
 * calls scene_finish. When only target_polys is given the grid is chosen so
 * that the count lands close to it (typically within 5%); when one of
 * rooms_x/rooms_y is given the other is derived. Returns 0, or RB_EINVAL
 * (negative or non-finite option) / RB_ELIMIT (too many cells) with err
 * set; s is then left as it was. */
int genlevel_build(scene_t *s, const genlevel_opts_t *o, rb_err_t *err);

/* Write s as OBJ + MTL: the MTL goes next to the OBJ with the same base name
 * (".obj" replaced, or ".mtl" appended) and is referenced by mtllib.
 * Vertices are shared between faces (deduplicated on exact coordinates);
 * numbers are written so that they read back bit for bit. Returns 0 or
 * RB_EIO with err naming the path. */
int genlevel_write_obj(const scene_t *s, const char *obj_path, rb_err_t *err);

#endif
