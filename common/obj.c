/*
 * obj.c - Wavefront OBJ + MTL loader (obj.h).
 *
 * The whole file is read into one NUL-terminated buffer and parsed in
 * place: each line is cut at its newline and at a '#', then split into
 * whitespace-separated tokens. Memory is the file itself plus the vertex
 * positions (at most ~4 times the file, a vertex line being >= 7 bytes)
 * and one face's worth of scratch; lines may be of any length.
 *
 * Only what the bake and its outputs need is kept: positions, faces,
 * vertex normals (vn, the shading normals of smooth surfaces:
 * scene_t.vnormals), texture coordinates (vt, carried to scene.glb:
 * scene_t.texcoords) and the Kd/Ke/map_Kd of materials. Normal indices
 * are checked like position indices (a face naming a normal that does
 * not exist is refused); a texture index out of range is only warned
 * about (once) and reads as none, since nothing in the bake depends on
 * it and files that were accepted before still are. A face vertex
 * without a normal ("v", "v/vt") gets its face's; a vn of zero length is
 * warned about and counts as none.
 *
 * Limits: files up to OBJ_MAX_FILE_BYTES, faces up to SCENE_MAX_POLY_VERTS
 * vertices, names up to SCENE_MAX_NAME - 1 bytes. Not supported: line
 * continuations with a trailing '\', names containing '#', mtllib file
 * names containing spaces, usemtl before the mtllib that defines it, and
 * mtllib names that are not plain file names (obj.h): a subdirectory or a
 * path elsewhere is refused, never followed.
 */
#include "obj.h"

#include "fs.h"

#include <errno.h>
#include <limits.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct obj__parser {
    scene_t *s;
    rb_err_t *err;
    const char *name; /* file being parsed, for messages */
    int line;
    const obj_files_t *files; /* where mtllib files come from, or NULL */
    vec3_t *v;        /* vertex positions so far */
    int nv, cap_v;
    vec3_t *vn;       /* vertex normals so far, unnormalised; zero: unusable */
    int nvn, cap_vn;
    double (*vt)[2];  /* texture coordinates so far */
    int nvt, cap_vt;
    double (*face_t)[2]; /* one face's texture coordinates */
    int cap_face_t;
    int warned_vt;
    vec3_t *face;     /* scratch for one face: positions */
    vec3_t *face_n;   /* and normals (zero: none) */
    int cap_face, cap_face_n;
    int material;     /* current material, -1 until the default is needed */
    char **missing;   /* usemtl names already warned about */
    int nmissing, cap_missing;
    int warned_unknown, warned_nofiles;
} obj__parser_t;

/* ---- reading ------------------------------------------------------------ */

/* ---- lines and tokens ---------------------------------------------------- */

static int obj__space(char c)
{
    return c == ' ' || c == '\t' || c == '\r' || c == '\v' || c == '\f';
}

static char *obj__skip(char *p)
{
    while (obj__space(*p))
        p++;
    return p;
}

/* The next token of the line at *pp (NUL-terminated in place, *pp moved
 * past it), or NULL at the end of the line. */
static char *obj__token(char **pp)
{
    char *p = obj__skip(*pp);
    if (!*p) {
        *pp = p;
        return NULL;
    }
    char *t = p;
    while (*p && !obj__space(*p))
        p++;
    if (*p)
        *p++ = 0;
    *pp = p;
    return t;
}

/* The rest of the line without surrounding blanks (a name), or "". */
static char *obj__rest(char *p)
{
    p = obj__skip(p);
    size_t n = strlen(p);
    while (n > 0 && obj__space(p[n - 1]))
        p[--n] = 0;
    return p;
}

/* A printable, bounded copy of a token for messages: the input may be
 * arbitrary bytes. */
static const char *obj__show(char *buf, size_t cap, const char *t)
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

static int obj__fail(obj__parser_t *P, int code, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
static int obj__fail(obj__parser_t *P, int code, const char *fmt, ...)
{
    char what[200];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(what, sizeof what, fmt, ap);
    va_end(ap);
    return rb_err_set(P->err, code, "%s:%d: %s", P->name, P->line, what);
}

static void obj__warn(obj__parser_t *P, const char *what, const char *arg)
{
    char b[48];
    scene_warn(P->s, "%s:%d: %s '%s'", P->name, P->line, what, obj__show(b, sizeof b, arg));
}

/* Call fn on every line of buf (len bytes, NUL at buf[len]), cut at its
 * newline and comment, with P->line set; stops at the first error. */
static int obj__lines(obj__parser_t *P, char *buf, size_t len,
                      int (*fn)(obj__parser_t *P, char *line, void *ud), void *ud)
{
    char *p = buf, *end = buf + len;
    P->line = 0;
    while (p < end) {
        P->line++;
        char *nl = memchr(p, '\n', (size_t)(end - p));
        char *e = nl ? nl : end;
        if (memchr(p, 0, (size_t)(e - p)))
            return obj__fail(P, RB_EPARSE, "NUL byte in line (not a text file?)");
        *e = 0;
        char *hash = strchr(p, '#');
        if (hash)
            *hash = 0;
        int rc = fn(P, p, ud);
        if (rc < 0)
            return rc;
        p = e + 1;
    }
    return 0;
}

/* Parse the next token as a finite number into *out. Returns 1 if a number
 * was read, 0 at the end of the line, or a negative error. */
static int obj__number(obj__parser_t *P, char **pp, double *out, const char *what)
{
    char *t = obj__token(pp), b[48];
    if (!t)
        return 0;
    char *end;
    errno = 0;
    double d = strtod(t, &end);
    if (end == t || *end)
        return obj__fail(P, RB_EPARSE, "%s: '%s' is not a number", what, obj__show(b, sizeof b, t));
    if (!isfinite(d) || (errno == ERANGE && fabs(d) > 1))
        return obj__fail(P, RB_EPARSE, "%s: '%s' is not a finite number", what,
                         obj__show(b, sizeof b, t));
    *out = d;
    return 1;
}

/* Exactly three numbers (the rest of the line) into *out. */
static int obj__three(obj__parser_t *P, char *p, vec3_t *out, const char *key)
{
    double v[3], extra;
    char what[16];
    snprintf(what, sizeof what, "%s", key);
    for (int i = 0; i < 3; i++) {
        int rc = obj__number(P, &p, &v[i], what);
        if (rc < 0)
            return rc;
        if (rc == 0)
            return obj__fail(P, RB_EPARSE, "%s needs 3 numbers", key);
    }
    int rc = obj__number(P, &p, &extra, what);
    if (rc < 0)
        return rc;
    if (rc > 0)
        return obj__fail(P, RB_EPARSE, "%s needs 3 numbers", key);
    *out = v3(v[0], v[1], v[2]);
    return 0;
}

/* ---- MTL ----------------------------------------------------------------- */

static int obj__plain_name(const char *t);

typedef struct obj__mtl {
    int open;
    char name[SCENE_MAX_NAME];
    vec3_t kd, ke;
    char map_kd[SCENE_MAX_NAME]; /* "" if none */
} obj__mtl_t;

static int obj__mtl_flush(obj__parser_t *P, obj__mtl_t *m)
{
    if (!m->open)
        return 0;
    m->open = 0;
    if (scene_find_material(P->s, m->name) >= 0) {
        obj__warn(P, "material defined again, first definition kept:", m->name);
        return 0;
    }
    int i = scene_add_material(P->s, m->name, m->kd, m->ke);
    if (i < 0)
        return obj__fail(P, RB_ELIMIT, "more than %d materials", SCENE_MAX_MATERIALS);
    memcpy(P->s->mats[i].texture, m->map_kd, sizeof m->map_kd);
    return 0;
}

/* A material or group name: non-empty, shorter than SCENE_MAX_NAME. */
static int obj__name(obj__parser_t *P, char *p, const char *key, char **out)
{
    char *n = obj__rest(p);
    if (!*n)
        return obj__fail(P, RB_EPARSE, "%s needs a material name", key);
    if (strlen(n) >= SCENE_MAX_NAME)
        return obj__fail(P, RB_ELIMIT, "material name longer than %d bytes (limit)",
                         SCENE_MAX_NAME - 1);
    *out = n;
    return 0;
}

static int obj__mtl_line(obj__parser_t *P, char *p, void *ud)
{
    obj__mtl_t *m = ud;
    char *key = obj__token(&p);
    if (!key)
        return 0;
    if (!strcmp(key, "newmtl")) {
        char *n;
        int rc = obj__mtl_flush(P, m);
        if (rc < 0 || (rc = obj__name(P, p, "newmtl", &n)) < 0)
            return rc;
        m->open = 1;
        snprintf(m->name, sizeof m->name, "%s", n);
        /* Unspecified Kd: the same grey as the default material. */
        m->kd = v3(0.5, 0.5, 0.5);
        m->ke = v3(0, 0, 0);
        m->map_kd[0] = 0;
        return 0;
    }
    if (!strcmp(key, "map_Kd")) {
        /* "map_Kd [-options ...] file": the file is the last token. Only a
         * plain name is kept (a job carries plain names only); others are
         * left out of the outputs with a warning, never followed. */
        char *t, *last = NULL;
        while ((t = obj__token(&p)))
            last = t;
        if (!m->open)
            return obj__fail(P, RB_EPARSE, "map_Kd before any newmtl");
        if (!last)
            return obj__fail(P, RB_EPARSE, "map_Kd needs a file name");
        if (!obj__plain_name(last) || strlen(last) >= SCENE_MAX_NAME)
            obj__warn(P, "map_Kd not a plain file name (shorter than 64 bytes), left out of the outputs:", last);
        else
            snprintf(m->map_kd, sizeof m->map_kd, "%s", last);
        return 0;
    }
    if (!strcmp(key, "Kd") || !strcmp(key, "Ke")) {
        if (!m->open)
            return obj__fail(P, RB_EPARSE, "%s before any newmtl", key);
        return obj__three(P, p, key[1] == 'd' ? &m->kd : &m->ke, key);
    }
    return 0; /* Ka, Ks, Ns, illum, maps, ...: not needed for radiosity */
}

/* The name MTL messages use: the library's name beside the OBJ's, so the
 * CLI's say "dir/box.mtl:3:" as the OBJ's say "dir/box.obj:7:". */
static void obj__mtl_display(const obj__parser_t *P, const char *file, char *out, size_t cap)
{
    const char *slash = strrchr(P->name, '/');
    snprintf(out, cap, "%.*s%s", slash ? (int)(slash - P->name + 1) : 0, P->name, file);
}

/* file is a plain name (obj__mtllib checked it) and P->files is set. */
static int obj__load_mtl(obj__parser_t *P, const char *file)
{
    const void *data;
    size_t len;
    rb_err_t rerr;
    rerr.msg[0] = 0;
    int rc = P->files->open(P->files->ud, file, &data, &len, &rerr);
    if (rc == RB_EIO) {
        /* A missing library is survivable: its materials fall back to the
         * default, each with its own warning at usemtl. */
        scene_warn(P->s, "%s:%d: material library skipped: %s", P->name, P->line, rerr.msg);
        return 0;
    }
    if (rc < 0)
        return rb_err_set(P->err, rc, "%s:%d: %s", P->name, P->line, rerr.msg);
    char show[48];
    if (len > OBJ_MAX_FILE_BYTES)
        return obj__fail(P, RB_ELIMIT, "mtllib '%s': %zu bytes exceeds the limit of %zu bytes (1 GiB)",
                         obj__show(show, sizeof show, file), len, OBJ_MAX_FILE_BYTES);
    /* A copy: lines are cut in place, and the lookup's bytes are not ours. */
    char *buf = rb_malloc(len + 1), path[4096];
    if (len)
        memcpy(buf, data, len);
    buf[len] = 0;
    obj__mtl_display(P, file, path, sizeof path);
    obj__parser_t M = *P;
    obj__mtl_t m;
    memset(&m, 0, sizeof m);
    M.name = path;
    rc = obj__lines(&M, buf, len, obj__mtl_line, &m);
    if (rc == 0)
        rc = obj__mtl_flush(&M, &m);
    free(buf);
    return rc;
}

/* ---- OBJ ----------------------------------------------------------------- */

static int obj__vertex(obj__parser_t *P, char *p)
{
    double c[3], extra;
    for (int i = 0; i < 3; i++) {
        int rc = obj__number(P, &p, &c[i], "vertex coordinate");
        if (rc < 0)
            return rc;
        if (rc == 0)
            return obj__fail(P, RB_EPARSE, "v needs 3 numbers (x y z)");
    }
    /* w, or the vertex colours some exporters append: read, not used. */
    int rc;
    while ((rc = obj__number(P, &p, &extra, "vertex value")) > 0)
        ;
    if (rc < 0)
        return rc;
    if (P->nv == INT_MAX)
        return obj__fail(P, RB_ELIMIT, "too many vertices");
    rb_grow(&P->v, &P->cap_v, P->nv + 1, sizeof *P->v);
    P->v[P->nv++] = v3(c[0], c[1], c[2]);
    return 0;
}

/* A vertex normal "vn x y z": any length but zero (normalised where the
 * scene stores it); a zero one is kept as a placeholder, so that later
 * indices count right, and warned about. */
static int obj__normal(obj__parser_t *P, char *p)
{
    vec3_t n;
    int rc = obj__three(P, p, &n, "vn");
    if (rc < 0)
        return rc;
    if (n.x == 0 && n.y == 0 && n.z == 0)
        scene_warn(P->s, "%s:%d: zero-length vertex normal: faces using it get their own normal there", P->name,
                   P->line);
    if (P->nvn == INT_MAX)
        return obj__fail(P, RB_ELIMIT, "too many vertex normals");
    rb_grow(&P->vn, &P->cap_vn, P->nvn + 1, sizeof *P->vn);
    P->vn[P->nvn++] = n;
    return 0;
}

/* A texture coordinate "vt u [v [w]]": v defaults to 0 and w is not
 * used (the OBJ specification's defaults). */
static int obj__texcoord(obj__parser_t *P, char *p)
{
    double c[3] = {0, 0, 0};
    int k = 0, rc;
    while (k < 3 && (rc = obj__number(P, &p, &c[k], "texture coordinate")) > 0)
        k++;
    if (k < 3 && rc < 0)
        return rc;
    if (k == 0)
        return obj__fail(P, RB_EPARSE, "vt needs 1 to 3 numbers (u [v [w]])");
    if (obj__token(&p))
        return obj__fail(P, RB_EPARSE, "vt needs 1 to 3 numbers (u [v [w]])");
    if (P->nvt == INT_MAX)
        return obj__fail(P, RB_ELIMIT, "too many texture coordinates");
    rb_grow(&P->vt, &P->cap_vt, P->nvt + 1, sizeof *P->vt);
    P->vt[P->nvt][0] = c[0];
    P->vt[P->nvt][1] = 1 - c[1]; /* OBJ's v is up from the bottom; the scene's down from the top */
    P->nvt++;
    return 0;
}

/* An optionally signed decimal integer at *pp; moves *pp past it. Values
 * beyond +-1e15 are clamped (they are out of range anyway). Returns 0 if
 * there are no digits. */
static int obj__int(const char **pp, long long *out)
{
    const char *p = *pp;
    int neg = 0;
    if (*p == '-' || *p == '+')
        neg = *p++ == '-';
    if (*p < '0' || *p > '9')
        return 0;
    long long v = 0;
    for (; *p >= '0' && *p <= '9'; p++)
        if (v < 1000000000000000LL)
            v = v * 10 + (*p - '0');
    *out = neg ? -v : v;
    *pp = p;
    return 1;
}

/* One face vertex "v", "v/vt", "v//vn" or "v/vt/vn": the position index,
 * the texture coordinate's and the normal's (-1 if none), resolved
 * (negative indices count back from the last vertex, vt or vn). */
static int obj__face_vertex(obj__parser_t *P, const char *t, int *idx, int *tidx, int *nidx)
{
    const char *p = t;
    long long v, aux, vn = 0;
    int has_vn = 0, has_vt = 0;
    char b[48];
    if (!obj__int(&p, &v))
        goto bad;
    if (*p == '/') {
        p++;
        if (*p != '/') {
            if (!obj__int(&p, &aux))
                goto bad; /* "1/" */
            has_vt = 1;
        }
        if (*p == '/') {
            p++;
            if (!obj__int(&p, &vn))
                goto bad; /* "1//", "1/2/" */
            has_vn = 1;
        }
    }
    if (*p)
        goto bad;
    if (v == 0)
        return obj__fail(P, RB_EPARSE, "face index 0 is invalid (indices start at 1)");
    long long i = v > 0 ? v - 1 : P->nv + v;
    if (i < 0 || i >= P->nv)
        return obj__fail(P, RB_EPARSE, "face index %s out of range (%d vertices so far)",
                         obj__show(b, sizeof b, t), P->nv);
    *idx = (int)i;
    *nidx = -1;
    *tidx = -1;
    if (has_vt) {
        long long k = aux > 0 ? aux - 1 : P->nvt + aux;
        if (aux != 0 && k >= 0 && k < P->nvt)
            *tidx = (int)k;
        else if (!P->warned_vt++)
            scene_warn(P->s, "%s:%d: texture index in '%s' out of range (%d vt so far): read as none (further ones not reported)",
                       P->name, P->line, obj__show(b, sizeof b, t), P->nvt);
    }
    if (has_vn) {
        if (vn == 0)
            return obj__fail(P, RB_EPARSE, "normal index 0 in '%s' is invalid (indices start at 1)",
                             obj__show(b, sizeof b, t));
        long long k = vn > 0 ? vn - 1 : P->nvn + vn;
        if (k < 0 || k >= P->nvn)
            return obj__fail(P, RB_EPARSE, "normal index in '%s' out of range (%d vertex normals so far)",
                             obj__show(b, sizeof b, t), P->nvn);
        *nidx = (int)k;
    }
    return 0;
bad:
    return obj__fail(P, RB_EPARSE, "bad face vertex '%s' (want v, v/vt, v//vn or v/vt/vn)",
                     obj__show(b, sizeof b, t));
}

static int obj__material(obj__parser_t *P)
{
    if (P->material < 0)
        P->material = scene_default_material(P->s);
    return P->material;
}

static int obj__face(obj__parser_t *P, char *p)
{
    int n = 0, any_vn = 0, any_vt = 0;
    char *t;
    while ((t = obj__token(&p))) {
        int idx = 0, nidx = -1, tidx = -1;
        if (n >= SCENE_MAX_POLY_VERTS)
            return obj__fail(P, RB_ELIMIT, "face has more than %d vertices (limit)",
                             SCENE_MAX_POLY_VERTS);
        int rc = obj__face_vertex(P, t, &idx, &tidx, &nidx);
        if (rc < 0)
            return rc;
        rb_grow(&P->face, &P->cap_face, n + 1, sizeof *P->face);
        rb_grow(&P->face_n, &P->cap_face_n, n + 1, sizeof *P->face_n);
        rb_grow(&P->face_t, &P->cap_face_t, n + 1, sizeof *P->face_t);
        P->face_t[n][0] = tidx >= 0 ? P->vt[tidx][0] : 0;
        P->face_t[n][1] = tidx >= 0 ? P->vt[tidx][1] : 0;
        any_vt |= tidx >= 0;
        P->face_n[n] = nidx >= 0 ? P->vn[nidx] : v3(0, 0, 0);
        any_vn |= nidx >= 0;
        P->face[n++] = P->v[idx];
    }
    if (n == 0)
        return obj__fail(P, RB_EPARSE, "face with no vertices");
    int m = obj__material(P);
    if (m < 0)
        return obj__fail(P, RB_ELIMIT, "more than %d materials", SCENE_MAX_MATERIALS);
    int rc = scene_add_face_attr(P->s, P->face, any_vn ? P->face_n : NULL,
                                 any_vt ? (const double(*)[2])P->face_t : NULL, n, m, P->line);
    return rc < 0 ? obj__fail(P, rc, "face rejected") : 0;
}

static int obj__usemtl(obj__parser_t *P, char *p)
{
    char *name;
    int rc = obj__name(P, p, "usemtl", &name);
    if (rc < 0)
        return rc;
    int m = scene_find_material(P->s, name);
    if (m >= 0) {
        P->material = m;
        return 0;
    }
    P->material = -1;
    for (int i = 0; i < P->nmissing; i++)
        if (!strcmp(P->missing[i], name))
            return 0;
    rb_grow(&P->missing, &P->cap_missing, P->nmissing + 1, sizeof *P->missing);
    P->missing[P->nmissing++] = rb_strdup(name);
    P->s->stats.missing_mtl++;
    obj__warn(P, "undefined material, using the default:", name);
    return 0;
}

/* A plain file name: what a job's extra files are called. Refusing '/'
 * keeps out absolute paths and subdirectories, and a backslash (the other
 * separator) with it; a leading '.' keeps out "..", "." and hidden files
 * (a job's files never start with '.'). */
static int obj__plain_name(const char *t)
{
    return t[0] && t[0] != '.' && !strchr(t, '/') && !strchr(t, '\\');
}

static int obj__mtllib(obj__parser_t *P, char *p)
{
    char *t, b[48];
    int any = 0;
    while ((t = obj__token(&p))) {
        any = 1;
        if (!obj__plain_name(t))
            return obj__fail(P, RB_EPARSE, "mtllib '%s': not a plain file name %s", obj__show(b, sizeof b, t),
                             P->files && P->files->where ? P->files->where : "(a scene names its files plainly)");
        if (!P->files) {
            if (!P->warned_nofiles++)
                obj__warn(P, "mtllib ignored (no files to look in):", t);
            continue;
        }
        int rc = obj__load_mtl(P, t);
        if (rc < 0)
            return rc;
    }
    return any ? 0 : obj__fail(P, RB_EPARSE, "mtllib needs a file name");
}

static int obj__line(obj__parser_t *P, char *p, void *ud)
{
    char *key = obj__token(&p);
    if (!key)
        return 0;
    if (!strcmp(key, "v"))
        return obj__vertex(P, p);
    if (!strcmp(key, "f"))
        return obj__face(P, p);
    if (!strcmp(key, "vn"))
        return obj__normal(P, p);
    if (!strcmp(key, "vt"))
        return obj__texcoord(P, p);
    if (!strcmp(key, "usemtl"))
        return obj__usemtl(P, p);
    if (!strcmp(key, "mtllib"))
        return obj__mtllib(P, p);
    static const char *const known[] = {"vp", "o", "g", "s", "l", "p", "mg",
                                        "cstype", "deg", "curv", "curv2", "surf", "end"};
    for (size_t i = 0; i < RB_COUNTOF(known); i++)
        if (!strcmp(key, known[i]))
            return 0;
    if (!P->warned_unknown++)
        obj__warn(P, "unknown keyword ignored (further ones not reported):", key);
    return 0;
}

/* Parse buf (len bytes, mutable, NUL at buf[len]) into s. */
static int obj__parse(scene_t *s, char *buf, size_t len, const char *name, const obj_files_t *files,
                      rb_err_t *err)
{
    obj__parser_t P;
    memset(&P, 0, sizeof P);
    P.s = s;
    P.err = err;
    P.name = name ? name : "<obj>";
    P.files = files;
    P.material = -1;
    scene_set_name(s, P.name);
    int rc = obj__lines(&P, buf, len, obj__line, NULL);
    free(P.v);
    free(P.vn);
    free(P.vt);
    free(P.face_t);
    free(P.face);
    free(P.face_n);
    for (int i = 0; i < P.nmissing; i++)
        free(P.missing[i]);
    free(P.missing);
    return rc;
}

int obj_load_mem(scene_t *s, const char *buf, size_t len, const char *name, const obj_files_t *files,
                 rb_err_t *err)
{
    if (len > OBJ_MAX_FILE_BYTES)
        return rb_err_set(err, RB_ELIMIT, "%s: %zu bytes exceeds the limit of %zu bytes (1 GiB)",
                          name ? name : "<obj>", len, OBJ_MAX_FILE_BYTES);
    /* One copy, so that lines can be cut in place. */
    char *copy = rb_malloc(len + 1);
    if (len)
        memcpy(copy, buf, len);
    copy[len] = 0;
    int rc = obj__parse(s, copy, len, name, files, err);
    free(copy);
    return rc;
}

/* obj_load's lookup: plain names in the OBJ's directory. The buffers it
 * reads are kept until the load returns (obj_files_t's contract). */
typedef struct obj__dir {
    char dir[4096];
    char **bufs;
    int n, cap;
} obj__dir_t;

static int obj__dir_open(void *ud, const char *name, const void **data, size_t *len, rb_err_t *err)
{
    obj__dir_t *d = ud;
    char path[8192], *buf;
    if ((size_t)snprintf(path, sizeof path, "%s/%s", d->dir, name) >= sizeof path)
        return rb_err_set(err, RB_ELIMIT, "mtllib path longer than %zu bytes (limit)", sizeof path - 1);
    int rc = fs_read_file(path, OBJ_MAX_FILE_BYTES, &buf, len, err);
    if (rc < 0)
        return rc;
    rb_grow(&d->bufs, &d->cap, d->n + 1, sizeof *d->bufs);
    d->bufs[d->n++] = buf;
    *data = buf;
    return 0;
}

int obj_load(scene_t *s, const char *path, rb_err_t *err)
{
    char *buf;
    size_t len;
    int rc = fs_read_file(path, OBJ_MAX_FILE_BYTES, &buf, &len, err);
    if (rc < 0)
        return rc;
    /* mtllib names are plain names beside the OBJ: the same the service
     * accepts, where the client packs exactly those files into the job. */
    obj__dir_t d;
    memset(&d, 0, sizeof d);
    const char *slash = strrchr(path, '/');
    if (!slash)
        snprintf(d.dir, sizeof d.dir, ".");
    else if (slash == path)
        snprintf(d.dir, sizeof d.dir, "/");
    else
        snprintf(d.dir, sizeof d.dir, "%.*s", (int)(slash - path), path);
    obj_files_t files = {.open = obj__dir_open, .ud = &d,
                         .where = "(an MTL must sit beside the OBJ: subdirectories and other paths are not followed)"};
    rc = obj__parse(s, buf, len, path, &files, err);
    for (int i = 0; i < d.n; i++)
        free(d.bufs[i]);
    free(d.bufs);
    free(buf);
    return rc;
}
