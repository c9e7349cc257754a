/*
 * materials.c - the --materials file (materials.h).
 *
 * Rules are kept in file order and matched linearly: levels have a few
 * hundred textures and files a few dozen rules, and the lookup runs once
 * per texture (mapscene.c caches it in the scene's materials).
 */
#include "materials.h"
#include "fs.h"
#include "map.h"

#include <ctype.h>
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int materials_match(const char *pat, const char *s)
{
    /* Greedy-with-backtrack glob: remember the last '*' and where it
     * started matching; on a mismatch let it swallow one more byte. */
    const char *star = NULL, *mark = NULL;
    while (*s) {
        if (*pat == '*') {
            star = pat++;
            mark = s;
        } else if (*pat && tolower((unsigned char)*pat) == tolower((unsigned char)*s)) {
            pat++;
            s++;
        } else if (star) {
            pat = star + 1;
            s = ++mark;
        } else {
            return 0;
        }
    }
    while (*pat == '*')
        pat++;
    return *pat == 0;
}

static char *materials__token(char **pp)
{
    char *p = *pp;
    while (*p == ' ' || *p == '\t' || *p == '\r')
        p++;
    if (!*p) {
        *pp = p;
        return NULL;
    }
    char *t = p;
    while (*p && *p != ' ' && *p != '\t' && *p != '\r')
        p++;
    if (*p)
        *p++ = 0;
    *pp = p;
    return t;
}

static int materials__three(char **pp, vec3_t *out, const char *key, const char *name, int line, rb_err_t *err)
{
    double v[3];
    for (int i = 0; i < 3; i++) {
        char *t = materials__token(pp), *end;
        if (!t)
            return rb_err_set(err, RB_EPARSE, "%s:%d: %s needs 3 numbers (R G B)", name, line, key);
        errno = 0;
        v[i] = strtod(t, &end);
        if (end == t || *end || !isfinite(v[i]) || v[i] < 0)
            return rb_err_set(err, RB_EPARSE, "%s:%d: %s: '%.32s' is not a number >= 0", name, line, key, t);
    }
    *out = v3(v[0], v[1], v[2]);
    return 0;
}

static int materials__line(materials_t *m, char *p, const char *name, int line, rb_err_t *err)
{
    char *hash = strchr(p, '#');
    if (hash)
        *hash = 0;
    char *pat = materials__token(&p);
    if (!pat)
        return 0;
    if (strlen(pat) >= MATERIALS_MAX_PATTERN)
        return rb_err_set(err, RB_ELIMIT, "%s:%d: pattern longer than %d bytes (limit)", name, line,
                          MATERIALS_MAX_PATTERN - 1);
    if (m->n >= MATERIALS_MAX_RULES)
        return rb_err_set(err, RB_ELIMIT, "%s:%d: more than %d rules (limit)", name, line, MATERIALS_MAX_RULES);
    materials_rule_t r;
    memset(&r, 0, sizeof r);
    snprintf(r.pattern, sizeof r.pattern, "%s", pat);
    r.line = line;
    char *key = materials__token(&p);
    if (!key || strcmp(key, "Kd"))
        return rb_err_set(err, RB_EPARSE, "%s:%d: want 'PATTERN Kd R G B [Ke R G B]'", name, line);
    int rc = materials__three(&p, &r.kd, "Kd", name, line, err);
    if (rc)
        return rc;
    if (r.kd.x > 1 || r.kd.y > 1 || r.kd.z > 1)
        return rb_err_set(err, RB_EPARSE, "%s:%d: Kd is a reflectance: each of R G B in [0, 1]", name, line);
    if ((key = materials__token(&p))) {
        if (strcmp(key, "Ke"))
            return rb_err_set(err, RB_EPARSE, "%s:%d: unexpected '%.32s' (want Ke R G B or the end of the line)",
                              name, line, key);
        if ((rc = materials__three(&p, &r.ke, "Ke", name, line, err)))
            return rc;
        if ((key = materials__token(&p)))
            return rb_err_set(err, RB_EPARSE, "%s:%d: unexpected '%.32s' after Ke", name, line, key);
    }
    rb_grow(&m->r, &m->cap, m->n + 1, sizeof *m->r);
    m->r[m->n++] = r;
    return 0;
}

int materials_parse_mem(const char *buf, size_t len, const char *name, materials_t **out, rb_err_t *err)
{
    *out = NULL;
    name = name ? name : "<materials>";
    if (len > MATERIALS_MAX_FILE_BYTES)
        return rb_err_set(err, RB_ELIMIT, "%s: %zu bytes exceeds the limit of %zu bytes", name, len,
                          MATERIALS_MAX_FILE_BYTES);
    char *copy = rb_malloc(len + 1);
    if (len)
        memcpy(copy, buf, len);
    copy[len] = 0;
    materials_t *m = rb_calloc(1, sizeof *m);
    int rc = 0, line = 0;
    char *p = copy, *end = copy + len;
    while (rc == 0 && p < end) {
        line++;
        char *nl = memchr(p, '\n', (size_t)(end - p));
        char *e = nl ? nl : end;
        if (memchr(p, 0, (size_t)(e - p))) {
            rc = rb_err_set(err, RB_EPARSE, "%s:%d: NUL byte in line (not a text file?)", name, line);
            break;
        }
        *e = 0;
        rc = materials__line(m, p, name, line, err);
        p = e + 1;
    }
    free(copy);
    if (rc) {
        materials_free(m);
        return rc;
    }
    *out = m;
    return 0;
}

int materials_load(const char *path, materials_t **out, rb_err_t *err)
{
    char *buf;
    size_t len;
    *out = NULL;
    int rc = fs_read_file(path, MATERIALS_MAX_FILE_BYTES, &buf, &len, err);
    if (rc)
        return rc;
    rc = materials_parse_mem(buf, len, path, out, err);
    free(buf);
    return rc;
}

void materials_free(materials_t *m)
{
    if (!m)
        return;
    free(m->r);
    free(m);
}

int materials_lookup(const materials_t *m, const char *texture, vec3_t *kd, vec3_t *ke)
{
    for (int i = 0; m && i < m->n; i++)
        if (materials_match(m->r[i].pattern, texture)) {
            *kd = m->r[i].kd;
            *ke = m->r[i].ke;
            return i;
        }
    *kd = v3(0.5, 0.5, 0.5);
    *ke = v3(0, 0, 0);
    return -1;
}
