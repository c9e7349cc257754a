/*
 * mapscene.h - a Quake .map level as a radbake scene: brushes to visible
 * faces (the CSG union, brush.h), the outside of the level removed by a
 * flood from the entities (qbsp's FillOutside) with leak detection and a
 * pointfile, light entities to lights, textures to materials.
 *
 * What goes in: worldspawn, func_group and func_detail* brushes; other
 * brush entities (doors, platforms, ...) only with opts->entities, and
 * never trigger_* ones. Brushes made only of clip, trigger, skip, origin,
 * hint or nodraw sides (or with an origin side) cast and receive nothing;
 * skip/hint/nodraw sides of other brushes are not surfaces. Liquids ('*'
 * textures, Quake 2 liquid contents) and sky are surfaces: liquids hide
 * nothing and are two-sided. See docs/map.md for the lights; light
 * entities with "_surface" make the faces of that texture emit instead.
 *
 * Leaks: if the outside of the level (beyond the world box) can be reached
 * from a point entity, the trail (entity, then the portals crossed) is
 * written to opts->pointfile, and loading fails unless opts->allow_leak
 * (then the outside is kept, with a warning).
 */
#ifndef RB_MAPSCENE_H
#define RB_MAPSCENE_H

#include <stddef.h>

#include "map.h"
#include "materials.h"
#include "rb.h"
#include "scene.h"

#define MAP_MAX_LEFT_OUT 4096 /* brush entities listed in map_info_t */

typedef struct map_left_out {
    int entity;              /* entity number in the file */
    char classname[64];
    int brushes;
    int line;
} map_left_out_t;

/* What the loader did, for `inspect` and the benchmark. */
typedef struct map_info {
    int entities, brushes;        /* in the file */
    int brushes_used;             /* brushes turned into faces */
    int brushes_invalid;          /* rejected (open, degenerate), each warned */
    int brushes_nonsolid;         /* clip, trigger, skip, origin, hint: dropped */
    int faces_brush;              /* faces of the brushes used */
    int faces_csg;                /* visible pieces after the union */
    int faces_merged;             /* after merging coplanar neighbours */
    int faces_outside;            /* pieces removed as facing the outside */
    int lights;
    int leaked;                   /* 1 if the outside was reachable */
    map_left_out_t *left;         /* brush entities left out (owned; map_info_free) */
    int nleft, left_total;
    double t_parse, t_csg, t_flood; /* seconds */
} map_info_t;

typedef struct map_opts {
    int entities;                 /* include brush entities other than func_group / func_detail */
    int allow_leak;               /* a leak warns instead of failing */
    const materials_t *materials; /* NULL: every texture 0.5 grey */
    const char *pointfile;        /* where a leak trail is written, or NULL */
    map_info_t *info;             /* filled if not NULL; free with map_info_free */
} map_opts_t;

/* Load the .map at path (or len bytes of buf, named name in messages)
 * into s, which may already hold lights. opts may be NULL (defaults).
 * On failure err says "file:line: what" (or names the leak) and s must be
 * freed by the caller. scene_finish is left to the caller. */
int map_load(scene_t *s, const char *path, const map_opts_t *opts, rb_err_t *err);
int map_load_mem(scene_t *s, const char *buf, size_t len, const char *name, const map_opts_t *opts, rb_err_t *err);

/* Turn an already parsed map into s (the two above end here). */
int map_to_scene(scene_t *s, const map_t *m, const map_opts_t *opts, rb_err_t *err);

void map_info_free(map_info_t *info);

/* A compiled level's entities (a .bsp's entities lump, parsed by
 * map_parse_mem: entities without brushes) as the lights of s, whose
 * polygons are already loaded (from npolys0 on; materials named by their
 * textures, sky materials marked): light entities as for a .map, the sun
 * and sky dome through the sky polygons, surface lights as the Ke of the
 * materials of their texture, the player start as the view. */
typedef struct map_light_opts {
    double angle_floor; /* point lights without their own _anglescale (scene_light_t) */
} map_light_opts_t;

/* o may be NULL. *light_ent (if light_ent is not NULL; free it) gets, per
 * scene light, the entity it came from, -1 for suns and lights that were
 * already in s. Returns 0 or a negative RB_E* code with err set. */
int map_add_lights(scene_t *s, const map_t *m, int npolys0, const map_light_opts_t *o, int **light_ent,
                   rb_err_t *err);

/* The radiant intensity (W/sr) of a Quake light value L: the factor
 * MAP_LIGHT_SCALE, so that with inverse-square falloff a surface at
 * distance d facing the light gets irradiance pi L 128 / d^2, i.e. Quake's
 * brightness L (128/d)^2 read as B -> E = pi B / 128 (docs/map.md). */
#define MAP_LIGHT_REF 128.0
#define MAP_LIGHT_SCALE (M_PI * MAP_LIGHT_REF)

#endif
