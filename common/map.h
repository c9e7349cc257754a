/*
 * map.h - Quake-family .map files parsed into entities, key/value pairs
 * and brushes (planes with texture names). No geometry is built here:
 * brush.h turns brushes into faces, mapscene.h turns a map into a scene.
 *
 * Read: the standard Quake format, Valve 220 ("mapversion" "220", texture
 * axes in brackets), Quake 2 extras (contents, flags and value after the
 * texture fields), // comments, quoted keys and values, any number of
 * entities and brushes. Quake 3 brushDef / brushDef3 / patchDef2 /
 * patchDef3 blocks are skipped and counted (map_t.skipped). A side's
 * texture projection is kept as its texel axes (map_side_t.vecs, only
 * scene.glb's texture coordinates read them): radbake makes its own
 * lightmap UVs.
 *
 * A face's plane is the Quake one: through its three points p0 p1 p2 with
 * normal (p0 - p1) x (p2 - p1), pointing out of the brush; the brush is the
 * intersection of the planes' back half-spaces.
 *
 * Malformed input fails with "file:line: what is wrong". Limits below keep
 * a hostile file from allocating more than a small multiple of its size.
 */
#ifndef RB_MAP_H
#define RB_MAP_H

#include <stddef.h>

#include "rb.h"
#include "vec.h"

#define MAP_MAX_FILE_BYTES ((size_t)1 << 30)
#define MAP_MAX_BRUSH_SIDES 256    /* planes of one brush: building one costs O(sides^3) */
#define MAP_MAX_KEY 1024           /* bytes of a key or value, NUL included */
#define MAP_MAX_TEXTURE 64         /* bytes of a texture name, NUL included */
#define MAP_MAX_COORD 1e6          /* |coordinate| of a plane point */

typedef struct map_side {
    vec3_t p[3];               /* the three points as written */
    plane_t plane;             /* normal out of the brush; n = 0 if the points are collinear */
    char texture[MAP_MAX_TEXTURE];
    int contents, flags, value; /* Quake 2 extras (CONTENTS_*, SURF_*, light value), 0 if absent */
    int line;
    /* The texture projection in texels, as Quake's tools make it (the
     * standard format's axis from the face's plane, rotated and scaled;
     * Valve 220's axes scaled): s = dot(p, vecs[0]) + vecs[0][3], t
     * likewise with vecs[1], t running down the image. */
    double vecs[2][4];
} map_side_t;

typedef struct map_brush {
    int entity;                /* index into map->ents */
    int index;                 /* brush number within its entity (0-based, as editors show) */
    int first_side, nsides;    /* map->sides[first_side ..] */
    int line;
} map_brush_t;

typedef struct map_epair {
    char *key, *value;         /* owned */
} map_epair_t;

typedef struct map_entity {
    int first_epair, nepairs;  /* map->epairs[first_epair ..] */
    int first_brush, nbrushes; /* map->brushes[first_brush ..] */
    int line;
} map_entity_t;

typedef struct map {
    char *name;                /* file name for messages; owned */
    map_entity_t *ents;
    int nents, cap_ents;
    map_epair_t *epairs;
    int nepairs, cap_epairs;
    map_brush_t *brushes;
    int nbrushes, cap_brushes;
    map_side_t *sides;
    int nsides, cap_sides;
    int valve220;              /* worldspawn said "mapversion" "220" */
    int skipped;               /* Quake 3 brushDef / patchDef blocks skipped */
    int skipped_line;          /* line of the first one */
} map_t;

/* Parse len bytes of buf (need not be NUL-terminated). name is used in
 * messages. Returns 0 and *out (free with map_free), or a negative RB_E*
 * code with err set ("name:line: what") and *out NULL. */
int map_parse_mem(const char *buf, size_t len, const char *name, map_t **out, rb_err_t *err);

/* Read and parse the file at path. */
int map_parse_file(const char *path, map_t **out, rb_err_t *err);

void map_free(map_t *m);

/* The value of key in entity e, or NULL. Keys compare exactly (Quake's
 * tools are case-sensitive on keys). */
const char *map_value(const map_t *m, int e, const char *key);

/* The entity's classname, or "" if it has none. */
const char *map_classname(const map_t *m, int e);

/* Parse the value of key as up to n numbers separated by blanks into v.
 * Returns how many were read (0 if the key is absent or not numeric). */
int map_numbers(const map_t *m, int e, const char *key, double *v, int n);


#endif
