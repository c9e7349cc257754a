/*
 * map.c - the .map parser (map.h).
 *
 * One pass over a NUL-terminated copy of the file with a small tokenizer:
 * punctuation ( ) [ ] { }, "quoted strings" (no escapes: Quake has none;
 * a string may not span lines), // comments and bare words. A face line
 * ends at its newline, which is how the optional Quake 2 fields are told
 * from the next face. Memory: the copy plus ~200 bytes per face (every
 * face costs at least ~30 bytes of input, so under 8x the file).
 */
#include "map.h"

#include "fs.h"
#include "maptex.h"

#include <errno.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

enum { TOK_EOF, TOK_PUNCT, TOK_STRING, TOK_WORD };

typedef struct map__lexer {
    const char *name;
    char *p, *end;
    int line;
    /* the current token */
    int type;
    char punct;
    char *text;      /* TOK_STRING / TOK_WORD: NUL-terminated in place */
    int tline;       /* its line */
    char saved;      /* the byte the NUL replaced */
    char *saved_at;
    rb_err_t *err;
} map__lexer_t;

static int map__fail(map__lexer_t *L, int line, int code, const char *fmt, ...)
    __attribute__((format(printf, 4, 5)));
static int map__fail(map__lexer_t *L, int line, int code, const char *fmt, ...)
{
    char what[200];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(what, sizeof what, fmt, ap);
    va_end(ap);
    return rb_err_set(L->err, code, "%s:%d: %s", L->name, line, what);
}

/* A printable, bounded copy of a token for messages. */
static const char *map__show(char *buf, size_t cap, const char *t)
{
    size_t i = 0;
    for (; t[i] && i + 4 < cap; i++)
        buf[i] = (t[i] >= 0x20 && t[i] < 0x7f) ? t[i] : '?';
    if (t[i]) {
        buf[i++] = '.';
        buf[i++] = '.';
        buf[i++] = '.';
    }
    buf[i] = 0;
    return buf;
}

static int map__is_punct(char c)
{
    return c == '(' || c == ')' || c == '[' || c == ']' || c == '{' || c == '}';
}

static int map__is_space(char c)
{
    return c == ' ' || c == '\t' || c == '\r' || c == '\n' || c == '\v' || c == '\f';
}

/* Advance to the next token. Returns 0 or a parse error. */
static int map__next(map__lexer_t *L)
{
    if (L->saved_at) {
        *L->saved_at = L->saved;
        L->saved_at = NULL;
    }
    for (;;) {
        while (L->p < L->end && map__is_space(*L->p)) {
            if (*L->p == '\n')
                L->line++;
            L->p++;
        }
        if (L->p + 1 < L->end && L->p[0] == '/' && L->p[1] == '/') {
            while (L->p < L->end && *L->p != '\n')
                L->p++;
            continue;
        }
        break;
    }
    L->tline = L->line;
    L->text = NULL;
    if (L->p >= L->end) {
        L->type = TOK_EOF;
        return 0;
    }
    char c = *L->p;
    if (c == 0)
        return map__fail(L, L->line, RB_EPARSE, "NUL byte (not a text file?)");
    if (map__is_punct(c)) {
        L->type = TOK_PUNCT;
        L->punct = c;
        L->p++;
        return 0;
    }
    if (c == '"') {
        char *s = ++L->p;
        while (L->p < L->end && *L->p != '"' && *L->p != '\n' && *L->p != 0)
            L->p++;
        if (L->p >= L->end || *L->p != '"')
            return map__fail(L, L->tline, RB_EPARSE, "unterminated quoted string");
        L->saved_at = L->p;
        L->saved = '"';
        *L->p++ = 0;
        L->type = TOK_STRING;
        L->text = s;
        return 0;
    }
    char *s = L->p;
    while (L->p < L->end && !map__is_space(*L->p) && !map__is_punct(*L->p) && *L->p != '"' && *L->p != 0)
        L->p++;
    L->saved_at = L->p;
    L->saved = *L->p; /* the buffer has a NUL at end, so this is in bounds */
    *L->p = 0;
    L->type = TOK_WORD;
    L->text = s;
    return 0;
}

static int map__is(const map__lexer_t *L, char punct)
{
    return L->type == TOK_PUNCT && L->punct == punct;
}

static const char *map__describe(const map__lexer_t *L, char *buf, size_t cap)
{
    if (L->type == TOK_EOF)
        return "end of file";
    if (L->type == TOK_PUNCT) {
        snprintf(buf, cap, "'%c'", L->punct);
        return buf;
    }
    char t[40];
    snprintf(buf, cap, "'%s'", map__show(t, sizeof t, L->text));
    return buf;
}

static int map__expect(map__lexer_t *L, char punct, const char *where)
{
    char b[64];
    if (!map__is(L, punct))
        return map__fail(L, L->tline, RB_EPARSE, "expected '%c' %s, found %s", punct, where,
                         map__describe(L, b, sizeof b));
    return map__next(L);
}

/* The current token as a finite number (a word), then advance. */
static int map__number(map__lexer_t *L, double *out, const char *what)
{
    char b[64];
    if (L->type != TOK_WORD)
        return map__fail(L, L->tline, RB_EPARSE, "%s: expected a number, found %s", what,
                         map__describe(L, b, sizeof b));
    char *end;
    errno = 0;
    double d = strtod(L->text, &end);
    if (end == L->text || *end || !isfinite(d))
        return map__fail(L, L->tline, RB_EPARSE, "%s: '%s' is not a finite number", what,
                         map__show(b, sizeof b, L->text));
    *out = d;
    return map__next(L);
}

/* ---- the model ------------------------------------------------------------ */

typedef struct map__parser {
    map__lexer_t L;
    map_t *m;
} map__parser_t;

static int map__point(map__parser_t *P, vec3_t *out)
{
    map__lexer_t *L = &P->L;
    double c[3];
    int rc = map__expect(L, '(', "to open a plane point");
    for (int i = 0; rc == 0 && i < 3; i++)
        rc = map__number(L, &c[i], "plane point");
    if (rc == 0)
        rc = map__expect(L, ')', "after the three coordinates of a plane point");
    if (rc)
        return rc;
    for (int i = 0; i < 3; i++)
        if (fabs(c[i]) > MAP_MAX_COORD)
            return map__fail(L, L->tline, RB_ELIMIT, "coordinate %g beyond the limit of %g", c[i], MAP_MAX_COORD);
    *out = v3(c[0], c[1], c[2]);
    return 0;
}

/* The plane through the side's points, normal (p0 - p1) x (p2 - p1) out of
 * the brush. Collinear points leave n = 0 (the brush stage rejects it). */
static plane_t map__plane(const vec3_t p[3])
{
    vec3_t n = v3_cross(v3_sub(p[0], p[1]), v3_sub(p[2], p[1]));
    double len = v3_len(n), scale = fmax(v3_len(v3_sub(p[0], p[1])), v3_len(v3_sub(p[2], p[1])));
    plane_t pl = {v3(0, 0, 0), 0};
    /* Points that span almost no area define no direction. */
    if (!(len > 1e-12 * scale * scale))
        return pl;
    pl.n = v3_scale(n, 1.0 / len);
    /* Snap normals that are axial up to rounding: keeps faces exactly
     * axis-aligned, which the BSP prefers. */
    double *a = &pl.n.x;
    for (int i = 0; i < 3; i++)
        if (fabs(fabs(a[i]) - 1) < 1e-12) {
            a[0] = a[1] = a[2] = 0;
            a[i] = n.x * (i == 0) + n.y * (i == 1) + n.z * (i == 2) > 0 ? 1 : -1;
            break;
        }
    pl.d = v3_dot(pl.n, p[1]);
    return pl;
}

/* One brush side: three points, a texture, its projection (standard or
 * Valve 220) and the optional Quake 2 fields, all on one line. */
static int map__side(map__parser_t *P, map_brush_t *b)
{
    map__lexer_t *L = &P->L;
    map_t *m = P->m;
    char buf[64];
    if (b->nsides >= MAP_MAX_BRUSH_SIDES)
        return map__fail(L, L->tline, RB_ELIMIT, "brush has more than %d sides (limit)", MAP_MAX_BRUSH_SIDES);
    map_side_t sd;
    memset(&sd, 0, sizeof sd);
    sd.line = L->tline;
    for (int i = 0; i < 3; i++) {
        int rc = map__point(P, &sd.p[i]);
        if (rc)
            return rc;
    }
    if (L->type != TOK_WORD && L->type != TOK_STRING)
        return map__fail(L, L->tline, RB_EPARSE, "expected a texture name after the plane points, found %s",
                         map__describe(L, buf, sizeof buf));
    if (strlen(L->text) >= MAP_MAX_TEXTURE)
        return map__fail(L, L->tline, RB_ELIMIT, "texture name longer than %d bytes (limit)", MAP_MAX_TEXTURE - 1);
    snprintf(sd.texture, sizeof sd.texture, "%s", L->text);
    int line = L->tline, rc = map__next(L);
    if (rc)
        return rc;
    /* The projection: Valve 220 "[ ux uy uz uoff ] [ vx vy vz voff ] rot sx sy"
     * or standard "xoff yoff rot sx sy". */
    double axes[2][4] = {{0}}, proj[5];
    int nums = 5;
    if (map__is(L, '[') && L->tline == line) {
        for (int a = 0; a < 2; a++) {
            if ((rc = map__expect(L, '[', "to open a Valve 220 texture axis")))
                return rc;
            for (int i = 0; i < 4; i++)
                if ((rc = map__number(L, &axes[a][i], "texture axis")))
                    return rc;
            if ((rc = map__expect(L, ']', "after a texture axis's 4 numbers")))
                return rc;
        }
        nums = 3;
    }
    for (int i = 0; i < nums; i++) {
        if (L->tline != line)
            return map__fail(L, line, RB_EPARSE, "texture projection needs %d numbers after the %s", nums,
                             nums == 5 ? "texture name" : "texture axes");
        if ((rc = map__number(L, &proj[i], "texture projection")))
            return rc;
    }
    /* Quake 2: contents, flags, value; all three or none. */
    if (L->type == TOK_WORD && L->tline == line) {
        double q[3];
        for (int i = 0; i < 3; i++) {
            if (L->tline != line || L->type != TOK_WORD)
                return map__fail(L, line, RB_EPARSE, "Quake 2 surface fields: want contents, flags and value");
            if ((rc = map__number(L, &q[i], "surface field")))
                return rc;
        }
        if (fabs(q[0]) > 2147483647.0 || fabs(q[1]) > 2147483647.0 || fabs(q[2]) > 2147483647.0)
            return map__fail(L, line, RB_EPARSE, "surface field out of range");
        sd.contents = (int)q[0];
        sd.flags = (int)q[1];
        sd.value = (int)q[2];
    }
    if (L->tline == line && L->type != TOK_EOF && !map__is(L, '}') && !map__is(L, '('))
        return map__fail(L, line, RB_EPARSE, "unexpected %s at the end of a brush side",
                         map__describe(L, buf, sizeof buf));
    sd.plane = map__plane(sd.p);
    maptex_axes(sd.plane.n, nums == 3 ? (const double(*)[4])axes : NULL, proj, sd.vecs);
    if (m->nsides == 0x7fffffff)
        return map__fail(L, line, RB_ELIMIT, "too many brush sides");
    rb_grow(&m->sides, &m->cap_sides, m->nsides + 1, sizeof *m->sides);
    m->sides[m->nsides++] = sd;
    b->nsides++;
    return 0;
}

/* Skip a balanced { ... } block (Quake 3 brushDef/patchDef), the current
 * token being its '{'. */
static int map__skip_block(map__parser_t *P)
{
    map__lexer_t *L = &P->L;
    int depth = 0, line = L->tline;
    do {
        if (L->type == TOK_EOF)
            return map__fail(L, line, RB_EPARSE, "unterminated block");
        if (map__is(L, '{'))
            depth++;
        else if (map__is(L, '}'))
            depth--;
        int rc = map__next(L);
        if (rc)
            return rc;
    } while (depth > 0);
    return 0;
}

/* A brush, the current token being its '{'. */
static int map__brush(map__parser_t *P, int ent, map_entity_t *e)
{
    map__lexer_t *L = &P->L;
    map_t *m = P->m;
    char buf[64];
    int line = L->tline, rc = map__next(L);
    if (rc)
        return rc;
    if (L->type == TOK_WORD && (!strcmp(L->text, "brushDef") || !strcmp(L->text, "brushDef3") ||
                                !strcmp(L->text, "patchDef2") || !strcmp(L->text, "patchDef3"))) {
        if (!m->skipped++)
            m->skipped_line = L->tline;
        if ((rc = map__next(L)))
            return rc;
        if (!map__is(L, '{'))
            return map__fail(L, L->tline, RB_EPARSE, "expected '{' after a Quake 3 block name");
        if ((rc = map__skip_block(P)))
            return rc;
        return map__expect(L, '}', "to close a brush");
    }
    map_brush_t b = {ent, e->nbrushes, m->nsides, 0, line};
    while (!map__is(L, '}')) {
        if (!map__is(L, '('))
            return map__fail(L, L->tline, RB_EPARSE, "expected a brush side '(' or '}', found %s",
                             map__describe(L, buf, sizeof buf));
        if ((rc = map__side(P, &b)))
            return rc;
    }
    if ((rc = map__next(L)))
        return rc;
    if (m->nbrushes == 0x7fffffff)
        return map__fail(L, line, RB_ELIMIT, "too many brushes");
    rb_grow(&m->brushes, &m->cap_brushes, m->nbrushes + 1, sizeof *m->brushes);
    m->brushes[m->nbrushes++] = b;
    e->nbrushes++;
    return 0;
}

static int map__entity(map__parser_t *P)
{
    map__lexer_t *L = &P->L;
    map_t *m = P->m;
    char buf[64];
    map_entity_t e = {m->nepairs, 0, m->nbrushes, 0, L->tline};
    int ent = m->nents, rc = map__expect(L, '{', "to open an entity");
    if (rc)
        return rc;
    while (!map__is(L, '}')) {
        if (L->type == TOK_EOF)
            return map__fail(L, e.line, RB_EPARSE, "entity not closed (missing '}')");
        if (map__is(L, '{')) {
            if ((rc = map__brush(P, ent, &e)))
                return rc;
            continue;
        }
        if (L->type != TOK_STRING)
            return map__fail(L, L->tline, RB_EPARSE, "expected a \"key\" \"value\" pair or a brush, found %s",
                             map__describe(L, buf, sizeof buf));
        if (strlen(L->text) >= MAP_MAX_KEY)
            return map__fail(L, L->tline, RB_ELIMIT, "key longer than %d bytes (limit)", MAP_MAX_KEY - 1);
        char *key = rb_strdup(L->text);
        int kline = L->tline;
        if ((rc = map__next(L))) {
            free(key);
            return rc;
        }
        if (L->type != TOK_STRING || L->tline != kline) {
            free(key);
            return map__fail(L, kline, RB_EPARSE, "key without a quoted value on its line");
        }
        if (strlen(L->text) >= MAP_MAX_KEY) {
            free(key);
            return map__fail(L, L->tline, RB_ELIMIT, "value longer than %d bytes (limit)", MAP_MAX_KEY - 1);
        }
        if (m->nepairs == 0x7fffffff) {
            free(key);
            return map__fail(L, kline, RB_ELIMIT, "too many keys");
        }
        rb_grow(&m->epairs, &m->cap_epairs, m->nepairs + 1, sizeof *m->epairs);
        m->epairs[m->nepairs].key = key;
        m->epairs[m->nepairs].value = rb_strdup(L->text);
        m->nepairs++;
        e.nepairs++;
        if ((rc = map__next(L)))
            return rc;
    }
    if ((rc = map__next(L)))
        return rc;
    if (m->nents == 0x7fffffff)
        return map__fail(L, e.line, RB_ELIMIT, "too many entities");
    rb_grow(&m->ents, &m->cap_ents, m->nents + 1, sizeof *m->ents);
    m->ents[m->nents++] = e;
    return 0;
}

int map_parse_mem(const char *buf, size_t len, const char *name, map_t **out, rb_err_t *err)
{
    *out = NULL;
    name = name ? name : "<map>";
    if (len > MAP_MAX_FILE_BYTES)
        return rb_err_set(err, RB_ELIMIT, "%s: %zu bytes exceeds the limit of %zu bytes (1 GiB)", name, len,
                          MAP_MAX_FILE_BYTES);
    char *copy = rb_malloc(len + 1);
    if (len)
        memcpy(copy, buf, len);
    copy[len] = 0;
    map__parser_t P;
    memset(&P, 0, sizeof P);
    P.m = rb_calloc(1, sizeof *P.m);
    P.m->name = rb_strdup(name);
    P.L.name = P.m->name;
    P.L.p = copy;
    P.L.end = copy + len;
    P.L.line = 1;
    P.L.err = err;
    int rc = map__next(&P.L);
    while (rc == 0 && P.L.type != TOK_EOF)
        rc = map__entity(&P);
    free(copy);
    if (rc == 0 && P.m->nents == 0)
        rc = rb_err_set(err, RB_EEMPTY, "%s:%d: no entities (not a .map file?)", name, P.L.line);
    if (rc) {
        map_free(P.m);
        return rc;
    }
    const char *mv = map_value(P.m, 0, "mapversion");
    P.m->valve220 = mv && atoi(mv) == 220;
    *out = P.m;
    return 0;
}

int map_parse_file(const char *path, map_t **out, rb_err_t *err)
{
    char *buf;
    size_t len;
    *out = NULL;
    int rc = fs_read_file(path, MAP_MAX_FILE_BYTES, &buf, &len, err);
    if (rc)
        return rc;
    rc = map_parse_mem(buf, len, path, out, err);
    free(buf);
    return rc;
}

void map_free(map_t *m)
{
    if (!m)
        return;
    for (int i = 0; i < m->nepairs; i++) {
        free(m->epairs[i].key);
        free(m->epairs[i].value);
    }
    free(m->epairs);
    free(m->ents);
    free(m->brushes);
    free(m->sides);
    free(m->name);
    free(m);
}

const char *map_value(const map_t *m, int e, const char *key)
{
    if (e < 0 || e >= m->nents)
        return NULL;
    const map_entity_t *E = &m->ents[e];
    /* The last definition wins, as in Quake's entity parser. */
    for (int i = E->nepairs - 1; i >= 0; i--)
        if (!strcmp(m->epairs[E->first_epair + i].key, key))
            return m->epairs[E->first_epair + i].value;
    return NULL;
}

const char *map_classname(const map_t *m, int e)
{
    const char *c = map_value(m, e, "classname");
    return c ? c : "";
}

int map_numbers(const map_t *m, int e, const char *key, double *v, int n)
{
    const char *s = map_value(m, e, key);
    if (!s)
        return 0;
    int k = 0;
    while (k < n) {
        char *end;
        double d = strtod(s, &end);
        if (end == s || !isfinite(d))
            break;
        v[k++] = d;
        s = end;
    }
    return k;
}
