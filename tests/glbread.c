/*
 * glbread.c - the tests' binary glTF reader (glbread.h).
 */
#include "glbread.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct jp {
    const char *p;
    char *why;
    size_t cap;
    int depth;
} jp_t;

static int jp_fail(jp_t *J, const char *what)
{
    snprintf(J->why, J->cap, "JSON: %s at '%.20s'", what, J->p);
    return -1;
}

static void jp_ws(jp_t *J)
{
    while (*J->p == ' ' || *J->p == '\t' || *J->p == '\n' || *J->p == '\r')
        J->p++;
}

static int jp_value(jp_t *J, jv_t *v);

static int jp_string(jp_t *J, char **out)
{
    if (*J->p != '"')
        return jp_fail(J, "expected a string");
    J->p++;
    size_t cap = 16, n = 0;
    char *s = malloc(cap);
    for (;;) {
        char c = *J->p++;
        if (c == 0 || (unsigned char)c < 0x20) {
            free(s);
            return jp_fail(J, "bad string");
        }
        if (c == '"')
            break;
        if (c == '\\') {
            char e = *J->p++;
            const char *map = "\"\"\\\\//b\bf\fn\nr\rt\t";
            const char *m = strchr(map, e);
            if (e == 'u') {
                for (int k = 0; k < 4; k++)
                    if (!strchr("0123456789abcdefABCDEF", J->p[k]) || !J->p[k]) {
                        free(s);
                        return jp_fail(J, "bad \\u escape");
                    }
                J->p += 4;
                c = '?'; /* the tests compare ASCII names only */
            } else if (e && m && (m - map) % 2 == 0) {
                c = m[1];
            } else {
                free(s);
                return jp_fail(J, "bad escape");
            }
        }
        if (n + 2 > cap)
            s = realloc(s, cap *= 2);
        s[n++] = c;
    }
    s[n] = 0;
    *out = s;
    return 0;
}

static int jp_list(jp_t *J, jv_t *v, int obj)
{
    char close = obj ? '}' : ']';
    J->p++;
    v->type = obj ? JV_OBJ : JV_ARR;
    int cap = 0;
    jp_ws(J);
    if (*J->p == close) {
        J->p++;
        return 0;
    }
    for (;;) {
        if (v->n == cap) {
            cap = cap ? 2 * cap : 4;
            v->items = realloc(v->items, (size_t)cap * sizeof *v->items);
            if (obj)
                v->keys = realloc(v->keys, (size_t)cap * sizeof *v->keys);
        }
        jp_ws(J);
        if (obj) {
            if (jp_string(J, &v->keys[v->n]) < 0)
                return -1;
            jp_ws(J);
            if (*J->p++ != ':') {
                free(v->keys[v->n]);
                return jp_fail(J, "expected ':'");
            }
        }
        memset(&v->items[v->n], 0, sizeof v->items[v->n]);
        v->n++;
        if (jp_value(J, &v->items[v->n - 1]) < 0)
            return -1;
        jp_ws(J);
        if (*J->p == ',') {
            J->p++;
            continue;
        }
        if (*J->p == close) {
            J->p++;
            return 0;
        }
        return jp_fail(J, "expected ',' or the end of a list");
    }
}

static int jp_value(jp_t *J, jv_t *v)
{
    if (++J->depth > 64)
        return jp_fail(J, "nested too deep");
    jp_ws(J);
    int rc = 0;
    char c = *J->p;
    if (c == '{' || c == '[') {
        rc = jp_list(J, v, c == '{');
    } else if (c == '"') {
        v->type = JV_STR;
        rc = jp_string(J, &v->str);
    } else if (!strncmp(J->p, "true", 4) || !strncmp(J->p, "false", 5)) {
        v->type = JV_BOOL;
        v->num = c == 't';
        J->p += c == 't' ? 4 : 5;
    } else if (!strncmp(J->p, "null", 4)) {
        v->type = JV_NULL;
        J->p += 4;
    } else {
        char *end;
        v->num = strtod(J->p, &end);
        if (end == J->p)
            return jp_fail(J, "expected a value");
        v->type = JV_NUM;
        J->p = end;
    }
    J->depth--;
    return rc;
}

void jv_free(jv_t *v);
static void jv_clear(jv_t *v)
{
    for (int i = 0; i < v->n; i++) {
        jv_clear(&v->items[i]);
        if (v->keys)
            free(v->keys[i]);
    }
    free(v->items);
    free(v->keys);
    free(v->str);
}

void jv_free(jv_t *v)
{
    if (!v)
        return;
    jv_clear(v);
    free(v);
}

jv_t *jv_parse(const char *text, char *why, size_t cap)
{
    jp_t J = {text, why, cap, 0};
    jv_t *v = calloc(1, sizeof *v);
    if (jp_value(&J, v) < 0) {
        jv_free(v);
        return NULL;
    }
    jp_ws(&J);
    if (*J.p) {
        jp_fail(&J, "text after the value");
        jv_free(v);
        return NULL;
    }
    return v;
}

const jv_t *jv_get(const jv_t *o, const char *key)
{
    if (!o || o->type != JV_OBJ)
        return NULL;
    for (int i = 0; i < o->n; i++)
        if (!strcmp(o->keys[i], key))
            return &o->items[i];
    return NULL;
}

const jv_t *jv_at(const jv_t *a, int i)
{
    if (!a || a->type != JV_ARR || i < 0 || i >= a->n)
        return NULL;
    return &a->items[i];
}

int jv_int(const jv_t *v)
{
    return v && (v->type == JV_NUM || v->type == JV_BOOL) ? (int)v->num : -1;
}

double jv_num(const jv_t *v)
{
    return v && (v->type == JV_NUM || v->type == JV_BOOL) ? v->num : 0;
}

static uint32_t rd32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

int glb_open(glb_t *g, const void *data, size_t len, char *why, size_t cap)
{
    const uint8_t *d = data;
    memset(g, 0, sizeof *g);
    if (len < 28 || memcmp(d, "glTF", 4) || rd32(d + 4) != 2 || rd32(d + 8) != len) {
        snprintf(why, cap, "not a glTF 2 container of %zu bytes", len);
        return -1;
    }
    uint32_t jl = rd32(d + 12);
    if (memcmp(d + 16, "JSON", 4) || jl % 4 || 20 + (size_t)jl + 8 > len) {
        snprintf(why, cap, "bad JSON chunk");
        return -1;
    }
    const uint8_t *b = d + 20 + jl;
    uint32_t bl = rd32(b);
    if (memcmp(b + 4, "BIN\0", 4) || bl % 4 || 20 + (size_t)jl + 8 + bl != len) {
        snprintf(why, cap, "bad BIN chunk");
        return -1;
    }
    char *text = malloc((size_t)jl + 1);
    memcpy(text, d + 20, jl);
    text[jl] = 0;
    g->json = jv_parse(text, why, cap);
    free(text);
    if (!g->json)
        return -1;
    g->bin = b + 8;
    g->bin_len = bl;
    g->json_len = jl;
    return 0;
}

void glb_close(glb_t *g)
{
    jv_free(g->json);
    g->json = NULL;
}

/* Buffer view v's bytes: *off into the BIN chunk and *len; -1 if outside. */
static int glb_view(const glb_t *g, int v, size_t *off, size_t *len, int *stride)
{
    const jv_t *bv = jv_at(jv_get(g->json, "bufferViews"), v);
    if (!bv || jv_int(jv_get(bv, "buffer")) != 0)
        return -1;
    *off = (size_t)jv_num(jv_get(bv, "byteOffset"));
    *len = (size_t)jv_num(jv_get(bv, "byteLength"));
    *stride = jv_int(jv_get(bv, "byteStride"));
    return *off + *len <= g->bin_len ? 0 : -1;
}

double *glb_accessor(const glb_t *g, int i, int *count, int *ncomp, int *ctype)
{
    const jv_t *a = jv_at(jv_get(g->json, "accessors"), i);
    if (!a)
        return NULL;
    const char *type = jv_get(a, "type") ? jv_get(a, "type")->str : "";
    int nc = !strcmp(type, "SCALAR") ? 1 : !strcmp(type, "VEC2") ? 2 : !strcmp(type, "VEC3") ? 3
           : !strcmp(type, "VEC4") ? 4 : 0;
    int ct = jv_int(jv_get(a, "componentType")), n = jv_int(jv_get(a, "count"));
    size_t cs = ct == 5126 || ct == 5125 ? 4 : ct == 5123 ? 2 : ct == 5121 ? 1 : 0;
    size_t off, len;
    int stride;
    if (!nc || !cs || n < 0 || glb_view(g, jv_int(jv_get(a, "bufferView")), &off, &len, &stride) < 0)
        return NULL;
    size_t es = (size_t)nc * cs, st = stride > 0 ? (size_t)stride : es;
    off += (size_t)jv_num(jv_get(a, "byteOffset"));
    if (n > 0 && (n - 1) * st + es > len)
        return NULL;
    double *out = malloc((size_t)(n > 0 ? n : 1) * (size_t)nc * sizeof *out);
    for (int e = 0; e < n; e++)
        for (int c = 0; c < nc; c++) {
            const uint8_t *p = g->bin + off + (size_t)e * st + (size_t)c * cs;
            double x;
            if (ct == 5126) {
                uint32_t u = rd32(p);
                float f;
                memcpy(&f, &u, 4);
                x = f;
            } else if (ct == 5125) {
                x = rd32(p);
            } else if (ct == 5123) {
                x = p[0] | p[1] << 8;
            } else {
                x = p[0];
            }
            out[(size_t)e * (size_t)nc + (size_t)c] = x;
        }
    *count = n;
    *ncomp = nc;
    *ctype = ct;
    return out;
}

const uint8_t *glb_image(const glb_t *g, int i, size_t *len, const char **mime)
{
    const jv_t *im = jv_at(jv_get(g->json, "images"), i);
    size_t off;
    int stride;
    if (!im || glb_view(g, jv_int(jv_get(im, "bufferView")), &off, len, &stride) < 0)
        return NULL;
    const jv_t *m = jv_get(im, "mimeType");
    *mime = m && m->type == JV_STR ? m->str : "";
    return g->bin + off;
}
