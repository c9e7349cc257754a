/*
 * glbread.h - a reader of binary glTF for the tests, written from the
 * specification and independent of common/gltf.c: the GLB container
 * (header, JSON and BIN chunks, their alignment), a small JSON parser, and
 * accessors and images read back from the BIN chunk as plain numbers and
 * bytes, so that tests compare the file with what the bake holds.
 *
 *     glb_t g;
 *     ASSERT(glb_open(&g, bytes, len, why, sizeof why) == 0);
 *     const jv_t *prims = jv_path(g.json, "meshes", 0, "primitives", -1);
 *     double *pos = glb_accessor(&g, jv_int(jv_get(jv_get(p, "attributes"), "POSITION")), &n, &nc, &ct);
 *     glb_close(&g);
 */
#ifndef RB_GLBREAD_H
#define RB_GLBREAD_H

#include <stddef.h>
#include <stdint.h>

enum { JV_NULL, JV_BOOL, JV_NUM, JV_STR, JV_ARR, JV_OBJ };

typedef struct jv {
    int type;
    double num;        /* JV_NUM, JV_BOOL (0 or 1) */
    char *str;         /* JV_STR */
    struct jv *items;  /* JV_ARR, JV_OBJ: n values */
    char **keys;       /* JV_OBJ: n keys */
    int n;
} jv_t;

/* Parse NUL-terminated JSON text; NULL (and a reason in why) if it is not
 * one valid JSON value. Free with jv_free. */
jv_t *jv_parse(const char *text, char *why, size_t cap);
void jv_free(jv_t *v);

/* Member key of object o, item i of array a; NULL if absent (or o/a is
 * NULL or of another type). */
const jv_t *jv_get(const jv_t *o, const char *key);
const jv_t *jv_at(const jv_t *a, int i);
/* The number (JV_NUM or JV_BOOL) as int, or -1 if v is not a number. */
int jv_int(const jv_t *v);
double jv_num(const jv_t *v);

typedef struct glb {
    jv_t *json;
    const uint8_t *bin;   /* the BIN chunk (inside the caller's bytes) */
    size_t bin_len;
    uint32_t json_len;    /* the JSON chunk's length, padding included */
} glb_t;

/* Check the container (magic "glTF", version 2, length = len, a JSON
 * chunk then a BIN chunk, lengths multiples of 4, nothing after) and
 * parse the JSON. data must outlive g. 0, or -1 with why. */
int glb_open(glb_t *g, const void *data, size_t len, char *why, size_t cap);
void glb_close(glb_t *g);

/* Accessor i's elements as doubles (count x ncomp, malloc'd), read from
 * its buffer view by componentType (float, unsigned byte/short/int,
 * little-endian); NULL if it points outside the BIN chunk. */
double *glb_accessor(const glb_t *g, int i, int *count, int *ncomp, int *ctype);

/* Image i's bytes (inside the BIN chunk) and its mimeType; NULL if out of
 * range. */
const uint8_t *glb_image(const glb_t *g, int i, size_t *len, const char **mime);

#endif
