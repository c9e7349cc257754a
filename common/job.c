/*
 * job.c - a bake job as bytes (job.h): the byte forms of the input and of
 * the PVS that travel to workers and into the cache, and the scene loaded
 * from the input's bytes (the pipeline itself is bake.c's).
 *
 * Both byte forms are little-endian, start with a 4-byte magic and a
 * version, and are parsed defensively: every length is checked against
 * what is left before it is used, every count against a limit, every
 * number for range, so a corrupt cache entry or a hostile peer gets an
 * error naming the field, never a crash.
 */
#include "job.h"

#include "bspfile.h"
#include "qlight.h"
#include "refine.h"

#include "mapscene.h"
#include "maptex.h"
#include "materials.h"
#include "obj.h"
#include "sha256.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define JOB_INPUT_MAGIC "RBJI"
#define JOB_INPUT_VERSION 1   /* no level options */
#define JOB_INPUT_VERSION_LEVEL 2 /* with job_level_opts_t after the tracer */
/* the refusal below names the range: keep it REFINE_MAX_LEVELS's */
_Static_assert(REFINE_MAX_LEVELS == 4, "job input: patch_adapt's message says 1..4");
#define JOB_INPUT_VERSION_ADAPT 3 /* with patch_adapt and a level flag after the tracer, the level options
                                   * after them when the flag is 1 */
#define JOB_PVS_MAGIC "RBPV"
#define JOB_PVS_VERSION 1
#define JOB_MAX_EXTRA 64
#define JOB_MAX_LIGHTS (1 << 20)
#define JOB_MAX_NAME 255

/* ---- little-endian byte buffers ---------------------------------------------- */

typedef struct job__buf {
    uint8_t *p;
    size_t len, cap;
} job__buf_t;

static void job__put(job__buf_t *b, const void *data, size_t n)
{
    if (b->len + n > b->cap) {
        size_t cap = b->cap ? b->cap : 256;
        while (cap < b->len + n)
            cap *= 2;
        b->p = rb_realloc(b->p, cap);
        b->cap = cap;
    }
    if (n)
        memcpy(b->p + b->len, data, n);
    b->len += n;
}

static void job__u32(job__buf_t *b, uint32_t v)
{
    uint8_t x[4] = {(uint8_t)v, (uint8_t)(v >> 8), (uint8_t)(v >> 16), (uint8_t)(v >> 24)};
    job__put(b, x, 4);
}

static void job__u64(job__buf_t *b, uint64_t v)
{
    job__u32(b, (uint32_t)v);
    job__u32(b, (uint32_t)(v >> 32));
}

static void job__f64(job__buf_t *b, double v)
{
    uint64_t u;
    memcpy(&u, &v, 8);
    job__u64(b, u);
}

static void job__bytes(job__buf_t *b, const void *data, size_t n)
{
    job__u64(b, n);
    job__put(b, data, n);
}

static void job__str(job__buf_t *b, const char *s)
{
    job__bytes(b, s ? s : "", s ? strlen(s) : 0);
}

typedef struct job__rd {
    const uint8_t *p;
    size_t left;
    const char *what; /* "job input", "PVS" */
    rb_err_t *err;
    int failed;
} job__rd_t;

static int job__fail(job__rd_t *r, const char *field, const char *why)
{
    if (!r->failed)
        rb_err_set(r->err, RB_EPARSE, "%s: %s %s", r->what, field, why);
    r->failed = 1;
    return RB_EPARSE;
}

static const uint8_t *job__take(job__rd_t *r, size_t n, const char *field)
{
    if (r->failed)
        return NULL;
    if (n > r->left) {
        job__fail(r, field, "truncated");
        return NULL;
    }
    const uint8_t *p = r->p;
    r->p += n;
    r->left -= n;
    return p;
}

static uint32_t job__get_u32(job__rd_t *r, const char *field)
{
    const uint8_t *x = job__take(r, 4, field);
    return x ? (uint32_t)x[0] | (uint32_t)x[1] << 8 | (uint32_t)x[2] << 16 | (uint32_t)x[3] << 24 : 0;
}

static uint64_t job__get_u64(job__rd_t *r, const char *field)
{
    uint64_t lo = job__get_u32(r, field);
    return lo | (uint64_t)job__get_u32(r, field) << 32;
}

static double job__get_f64(job__rd_t *r, const char *field)
{
    uint64_t u = job__get_u64(r, field);
    double v;
    memcpy(&v, &u, 8);
    if (!r->failed && !isfinite(v))
        job__fail(r, field, "is not a finite number");
    return v;
}

static const uint8_t *job__get_bytes(job__rd_t *r, size_t *n, const char *field)
{
    uint64_t len = job__get_u64(r, field);
    if (!r->failed && len > r->left) {
        job__fail(r, field, "truncated");
        return NULL;
    }
    *n = (size_t)len;
    return job__take(r, (size_t)len, field);
}

/* A NUL-terminated copy would need an allocation; names are validated and
 * copied into fixed buffers by the caller instead. */
static int job__get_name(job__rd_t *r, char *out, size_t cap, int empty_ok, const char *field)
{
    size_t n;
    const uint8_t *p = job__get_bytes(r, &n, field);
    if (r->failed)
        return RB_EPARSE;
    if ((n == 0 && !empty_ok) || n >= cap)
        return job__fail(r, field, "has a bad length");
    for (size_t i = 0; i < n; i++)
        if (p[i] < 0x20 || p[i] >= 0x7f || p[i] == '/')
            return job__fail(r, field, "is not a plain file name");
    if (n && (p[0] == '.'))
        return job__fail(r, field, "starts with '.'");
    memcpy(out, p, n);
    out[n] = 0;
    return 0;
}

/* ---- a level's options ------------------------------------------------------------ */

int job_level_opts_any(const job_level_opts_t *o)
{
    return o->physical != 0 || o->bounce_scale != 0 || o->dirt != 0 || o->dirt_depth != 0 || o->dirt_scale != 0 ||
           o->dirt_gain != 0 || o->dirt_angle != 0;
}

/* 0, or lo..hi and finite: else the message naming field. */
static int job__opt_range(double v, double lo, double hi, const char *field, rb_err_t *err)
{
    if (v == 0 || (isfinite(v) && v >= lo && v <= hi))
        return 0;
    return rb_err_set(err, RB_EINVAL, "level.%s=%g: want 0 or %g..%g", field, v, lo, hi);
}

int job_level_opts_check(const job_level_opts_t *o, rb_err_t *err)
{
    if (o->physical != 0 && o->physical != 1)
        return rb_err_set(err, RB_EINVAL, "level.physical=%d: want 0 or 1", o->physical);
    if (o->dirt != 0 && o->dirt != 1)
        return rb_err_set(err, RB_EINVAL, "level.dirt=%d: want 0 or 1", o->dirt);
    /* the bounds of radbake light's flags (cmd_light.c); bounce_scale 0 is
     * the default (1) here, not light's --bounce-scale 0 (no bounce) */
    int rc;
    if ((rc = job__opt_range(o->bounce_scale, 1e-6, 100, "bounce_scale", err)) ||
        (rc = job__opt_range(o->dirt_depth, 1e-3, 1e6, "dirt_depth", err)) ||
        (rc = job__opt_range(o->dirt_scale, 1e-3, 100, "dirt_scale", err)) ||
        (rc = job__opt_range(o->dirt_gain, 1e-3, 100, "dirt_gain", err)) ||
        (rc = job__opt_range(o->dirt_angle, 1, 90, "dirt_angle", err)))
        return rc;
    return 0;
}

/* ---- the input as bytes --------------------------------------------------------- */

void *job_input_pack(const job_input_t *in, size_t *len)
{
    job__buf_t b = {0};
    /* Version 1 unless a level option is set: every job of before keeps
     * its bytes, so its job_hash and its PVS cache entry. */
    const job_level_opts_t *lv = &in->level;
    int v2 = job_level_opts_any(lv);
    int v3 = in->patch_adapt != 0; /* likewise: version 3 only for adaptive patches */
    job__put(&b, JOB_INPUT_MAGIC, 4);
    job__u32(&b, v3 ? JOB_INPUT_VERSION_ADAPT : v2 ? JOB_INPUT_VERSION_LEVEL : JOB_INPUT_VERSION);
    job__u32(&b, (uint32_t)in->format);
    job__f64(&b, in->patch_size);
    job__f64(&b, in->luxel_size);
    job__u32(&b, (uint32_t)in->no_pvs);
    job__u32(&b, (uint32_t)in->entities);
    job__u32(&b, (uint32_t)in->allow_leak);
    job__u32(&b, (uint32_t)in->trace);
    if (v3) {
        job__u32(&b, (uint32_t)in->patch_adapt);
        job__u32(&b, (uint32_t)v2);
    }
    if (v2) {
        job__u32(&b, (uint32_t)lv->physical);
        job__f64(&b, lv->bounce_scale);
        job__u32(&b, (uint32_t)lv->dirt);
        job__f64(&b, lv->dirt_depth);
        job__f64(&b, lv->dirt_scale);
        job__f64(&b, lv->dirt_gain);
        job__f64(&b, lv->dirt_angle);
    }
    job__str(&b, in->scene_name);
    job__bytes(&b, in->scene, in->scene_len);
    job__str(&b, in->materials);
    job__u32(&b, (uint32_t)in->nextra);
    for (int i = 0; i < in->nextra; i++) {
        job__str(&b, in->extra[i].name);
        job__bytes(&b, in->extra[i].data, in->extra[i].len);
    }
    job__u32(&b, (uint32_t)in->nlights);
    for (int i = 0; i < in->nlights; i++) {
        const scene_light_t *l = &in->lights[i];
        job__f64(&b, l->pos.x);
        job__f64(&b, l->pos.y);
        job__f64(&b, l->pos.z);
        job__f64(&b, l->intensity.x);
        job__f64(&b, l->intensity.y);
        job__f64(&b, l->intensity.z);
    }
    job__u32(&b, rb_crc32(0, b.p, b.len));
    *len = b.len;
    return b.p;
}

/* The names of an unpacked input live in one allocation hung on
 * owned_extra: [JOB_MAX_EXTRA + 2] fixed slots would waste memory, so each
 * job_file_t's name points into a names block placed after the array. */
int job_input_unpack(const void *blob, size_t len, job_input_t *in, job_file_t **owned_extra,
                     scene_light_t **owned_lights, rb_err_t *err)
{
    job__rd_t r = {blob, len, "job input", err, 0};
    *owned_extra = NULL;
    *owned_lights = NULL;
    if (len < 8 || memcmp(blob, JOB_INPUT_MAGIC, 4) != 0)
        return rb_err_set(err, RB_EPARSE, "job input: bad magic");
    if (len < 12 || rb_crc32(0, blob, len - 4) !=
                        ((uint32_t)((const uint8_t *)blob)[len - 4] | (uint32_t)((const uint8_t *)blob)[len - 3] << 8 |
                         (uint32_t)((const uint8_t *)blob)[len - 2] << 16 |
                         (uint32_t)((const uint8_t *)blob)[len - 1] << 24))
        return rb_err_set(err, RB_EPARSE, "job input: checksum mismatch");
    r.left = len - 4;
    job__take(&r, 4, "magic");
    uint32_t version = job__get_u32(&r, "version");
    if (version != JOB_INPUT_VERSION && version != JOB_INPUT_VERSION_LEVEL && version != JOB_INPUT_VERSION_ADAPT)
        return job__fail(&r, "version", "is not 1, 2 or 3");
    job_input_t o;
    memset(&o, 0, sizeof o);
    o.format = (job_format_t)job__get_u32(&r, "format");
    o.patch_size = job__get_f64(&r, "patch_size");
    o.luxel_size = job__get_f64(&r, "luxel_size");
    uint32_t no_pvs = job__get_u32(&r, "no_pvs"), ent = job__get_u32(&r, "entities");
    uint32_t leak = job__get_u32(&r, "allow_leak"), trace = job__get_u32(&r, "trace");
    if (r.failed)
        return RB_EPARSE;
    if (o.format != JOB_FORMAT_OBJ && o.format != JOB_FORMAT_MAP && o.format != JOB_FORMAT_BSP)
        return job__fail(&r, "format", "is unknown");
    if (o.patch_size < 0 || o.luxel_size < 0)
        return job__fail(&r, "patch_size/luxel_size", "is negative");
    if (no_pvs > 1 || ent > 1 || leak > 1)
        return job__fail(&r, "flags", "are not 0 or 1");
    if (trace > TRACE_BRUTE)
        return job__fail(&r, "trace", "is unknown");
    o.no_pvs = (int)no_pvs;
    o.entities = (int)ent;
    o.allow_leak = (int)leak;
    o.trace = (trace_backend_t)trace;
    int has_level = version == JOB_INPUT_VERSION_LEVEL;
    if (version == JOB_INPUT_VERSION_ADAPT) {
        uint32_t adapt = job__get_u32(&r, "patch_adapt"), lf = job__get_u32(&r, "level flag");
        if (r.failed)
            return RB_EPARSE;
        if (adapt < 1 || adapt > REFINE_MAX_LEVELS)
            return job__fail(&r, "patch_adapt", "is not 1..4 in a version 3 input");
        if (lf > 1)
            return job__fail(&r, "level flag", "is not 0 or 1");
        o.patch_adapt = (int)adapt;
        has_level = lf == 1;
    }
    if (has_level) {
        job_level_opts_t *lv = &o.level;
        uint32_t phys = job__get_u32(&r, "level.physical");
        lv->bounce_scale = job__get_f64(&r, "level.bounce_scale");
        uint32_t dirt = job__get_u32(&r, "level.dirt");
        lv->dirt_depth = job__get_f64(&r, "level.dirt_depth");
        lv->dirt_scale = job__get_f64(&r, "level.dirt_scale");
        lv->dirt_gain = job__get_f64(&r, "level.dirt_gain");
        lv->dirt_angle = job__get_f64(&r, "level.dirt_angle");
        if (r.failed)
            return RB_EPARSE;
        if (phys > 1 || dirt > 1)
            return job__fail(&r, "level.physical/dirt", "are not 0 or 1");
        lv->physical = (int)phys;
        lv->dirt = (int)dirt;
        rb_err_t e;
        if (job_level_opts_check(lv, &e) != 0)
            return rb_err_set(err, RB_EPARSE, "job input: %s", e.msg);
        /* pack writes version 1 for these: a second form would be a second hash */
        if (!job_level_opts_any(lv))
            return job__fail(&r, "level options", "are all 0 in a version 2 input");
        if (o.format != JOB_FORMAT_BSP)
            return job__fail(&r, "level options", "are set on a job that is not a compiled level");
    }

    /* One block: the file array, then the names (scene, materials, extras). */
    size_t names_at = sizeof(job_file_t) * JOB_MAX_EXTRA;
    char *block = rb_calloc(1, names_at + (size_t)(JOB_MAX_EXTRA + 2) * (JOB_MAX_NAME + 1));
    job_file_t *files = (job_file_t *)(void *)block;
    char *names = block + names_at;
    int rc = job__get_name(&r, names, JOB_MAX_NAME + 1, 0, "scene_name");
    o.scene_name = names;
    if (rc == 0)
        o.scene = job__get_bytes(&r, &o.scene_len, "scene");
    if (rc == 0 && !r.failed && o.scene_len == 0)
        rc = job__fail(&r, "scene", "is empty");
    char *mat = names + (JOB_MAX_NAME + 1);
    if (rc == 0)
        rc = job__get_name(&r, mat, JOB_MAX_NAME + 1, 1, "materials");
    o.materials = mat[0] ? mat : NULL;
    uint32_t nextra = rc == 0 ? job__get_u32(&r, "extra count") : 0;
    if (rc == 0 && !r.failed && nextra > JOB_MAX_EXTRA)
        rc = job__fail(&r, "extra count", "exceeds 64");
    for (uint32_t i = 0; rc == 0 && !r.failed && i < nextra; i++) {
        char *nm = names + (size_t)(i + 2) * (JOB_MAX_NAME + 1);
        rc = job__get_name(&r, nm, JOB_MAX_NAME + 1, 0, "extra file name");
        files[i].name = nm;
        files[i].data = job__get_bytes(&r, &files[i].len, "extra file");
        for (uint32_t k = 0; rc == 0 && k < i; k++)
            if (!strcmp(files[k].name, nm))
                rc = job__fail(&r, "extra file name", "repeats");
    }
    o.extra = files;
    o.nextra = (int)nextra;
    uint32_t nl = rc == 0 ? job__get_u32(&r, "light count") : 0;
    if (rc == 0 && !r.failed && (nl > JOB_MAX_LIGHTS || (size_t)nl * 48 > r.left))
        rc = job__fail(&r, "light count", "exceeds what follows");
    scene_light_t *lights = NULL;
    if (rc == 0 && !r.failed) {
        lights = rb_calloc(nl ? nl : 1, sizeof *lights);
        for (uint32_t i = 0; i < nl && !r.failed; i++) {
            lights[i].pos.x = job__get_f64(&r, "light");
            lights[i].pos.y = job__get_f64(&r, "light");
            lights[i].pos.z = job__get_f64(&r, "light");
            lights[i].intensity.x = job__get_f64(&r, "light");
            lights[i].intensity.y = job__get_f64(&r, "light");
            lights[i].intensity.z = job__get_f64(&r, "light");
            if (!r.failed && (lights[i].intensity.x < 0 || lights[i].intensity.y < 0 || lights[i].intensity.z < 0))
                job__fail(&r, "light", "has a negative intensity");
        }
    }
    if (rc == 0 && !r.failed && r.left != 0)
        job__fail(&r, "end", "has trailing bytes");
    if (rc != 0 || r.failed) {
        free(block);
        free(lights);
        return RB_EPARSE;
    }
    o.lights = lights;
    o.nlights = (int)nl;
    *in = o;
    *owned_extra = files;
    *owned_lights = lights;
    return 0;
}

void job_hash(const job_input_t *in, char hex[65])
{
    job_input_t h = *in;
    h.threads = 0;
    size_t len;
    uint8_t *p = job_input_pack(&h, &len);
    uint8_t d[32];
    sha256(p, len, d);
    free(p);
    for (int i = 0; i < 32; i++)
        snprintf(hex + 2 * i, 3, "%02x", d[i]);
}

/* ---- the PVS as bytes ------------------------------------------------------------- */

void *job_pack_pvs(const pvs_t *v, size_t *len)
{
    if (!v)
        return NULL;
    job__buf_t b = {0};
    job__put(&b, JOB_PVS_MAGIC, 4);
    job__u32(&b, JOB_PVS_VERSION);
    job__u32(&b, (uint32_t)v->nleaves);
    for (int l = 0; l < v->nleaves; l++)
        job__bytes(&b, v->data + v->row_offset[l], v->row_offset[l + 1] - v->row_offset[l]);
    job__u32(&b, rb_crc32(0, b.p, b.len));
    *len = b.len;
    return b.p;
}

pvs_t *job_unpack_pvs(const void *blob, size_t len, int nleaves, rb_err_t *err)
{
    const uint8_t *u = blob;
    if (len < 16 || memcmp(blob, JOB_PVS_MAGIC, 4) != 0)
        return rb_err_set(err, RB_EPARSE, "PVS: bad magic"), NULL;
    uint32_t crc = (uint32_t)u[len - 4] | (uint32_t)u[len - 3] << 8 | (uint32_t)u[len - 2] << 16 |
                   (uint32_t)u[len - 1] << 24;
    if (rb_crc32(0, u, len - 4) != crc)
        return rb_err_set(err, RB_EPARSE, "PVS: checksum mismatch"), NULL;
    job__rd_t r = {u + 4, len - 8, "PVS", err, 0};
    if (job__get_u32(&r, "version") != JOB_PVS_VERSION)
        return job__fail(&r, "version", "is not 1"), NULL;
    uint32_t n = job__get_u32(&r, "leaf count");
    if (r.failed)
        return NULL;
    if ((int64_t)n != nleaves)
        return rb_err_set(err, RB_EPARSE, "PVS: %u leaves, the tree has %d", n, nleaves), NULL;
    pvs_t *v = rb_calloc(1, sizeof *v);
    v->nleaves = nleaves;
    v->row_bytes = (nleaves + 7) / 8;
    v->row_offset = rb_malloc(((size_t)nleaves + 1) * sizeof *v->row_offset);
    v->data = rb_malloc(r.left ? r.left : 1);
    uint8_t *row = rb_malloc((size_t)v->row_bytes + 1);
    size_t at = 0;
    for (int l = 0; l < nleaves; l++) {
        size_t rl;
        const uint8_t *p = job__get_bytes(&r, &rl, "row");
        if (r.failed || pvs_decompress_row(p, rl, row, v->row_bytes) != 0) {
            job__fail(&r, "row", "is malformed");
            free(row);
            pvs_free(v);
            return NULL;
        }
        for (int k = 0; k < v->row_bytes; k++)
            v->visible_pairs += __builtin_popcount(row[k]);
        v->row_offset[l] = at;
        memcpy(v->data + at, p, rl);
        at += rl;
    }
    v->row_offset[nleaves] = at;
    free(row);
    if (r.left != 0) {
        job__fail(&r, "end", "has trailing bytes");
        pvs_free(v);
        return NULL;
    }
    return v;
}

/* ---- preparing ---------------------------------------------------------------------- */

/* The loader's lookup for a job: an OBJ's mtllib names are found among the
 * job's extra files, in memory, and nowhere else (obj_files_t). */
static int job__open_extra(void *ud, const char *name, const void **data, size_t *len, rb_err_t *err)
{
    const job_input_t *in = ud;
    for (int i = 0; i < in->nextra; i++)
        if (!strcmp(in->extra[i].name, name)) {
            *data = in->extra[i].data;
            *len = in->extra[i].len;
            return 0;
        }
    return rb_err_set(err, RB_EIO, "'%s' is not among the job's files", name);
}

/* The scene from its bytes. The loaders get the job's extra files from
 * memory (an OBJ's mtllib, a map's materials table): nothing is written
 * to disk and no name in a scene reaches the host's filesystem. */
/* The materials table of a .map or .bsp job: the extra file it names. */
static int job__materials(const job_input_t *in, materials_t **mats, rb_err_t *err)
{
    *mats = NULL;
    if (!in->materials)
        return 0;
    for (int i = 0; i < in->nextra; i++)
        if (!strcmp(in->extra[i].name, in->materials))
            return materials_parse_mem(in->extra[i].data, in->extra[i].len, in->extra[i].name, mats, err);
    return rb_err_set(err, RB_EINVAL, "materials file '%s' is not among the job's files", in->materials);
}

/* scene_finish, an empty scene's message prefixed with the job's scene. */
static int job__finish(const job_input_t *in, scene_t *s, rb_err_t *err)
{
    int rc = scene_finish(s, err);
    if (rc == RB_EEMPTY) {
        char msg[sizeof err->msg];
        snprintf(msg, sizeof msg, "%s", err->msg);
        rb_err_set(err, rc, "%s: %s", in->scene_name, msg);
    }
    return rc;
}

/* A level's texture coordinates (scene_t.texcoords, for scene.glb): each
 * polygon's face (qlight_level_new numbers a polygon's src_line face + 1)
 * projected by its texinfo, in texels, over the miptex's size where the
 * file has it (Quake; a Quake 2 level names .wal files it does not hold). */
static void job__level_texcoords(const bspfile_t *f, scene_t *s)
{
    s->texcoords = rb_calloc((size_t)RB_MAX(s->nverts, 1), sizeof *s->texcoords);
    s->cap_texcoords = RB_MAX(s->nverts, 1);
    for (int i = 0; i < s->npolys; i++) {
        const scene_poly_t *P = &s->polys[i];
        int k = P->src_line - 1;
        if (k < 0 || k >= f->nfaces || f->faces[k].texinfo < 0 || f->faces[k].texinfo >= f->ntexinfo)
            continue;
        const bspfile_texinfo_t *T = &f->texinfo[f->faces[k].texinfo];
        scene_material_t *M = &s->mats[P->material];
        if (f->format != BSPFILE_IBSP38 && T->miptex >= 0 && T->miptex < f->ntextures &&
            f->textures[T->miptex].width > 0 && f->textures[T->miptex].height > 0) {
            M->tex_w = f->textures[T->miptex].width;
            M->tex_h = f->textures[T->miptex].height;
        }
        /* the same projection as a .map side's, its axes in the file */
        double(*uv)[2] = maptex_coords((const double(*)[4])T->vecs, M, &s->verts[P->first], P->n);
        memcpy(&s->texcoords[P->first], uv, (size_t)P->n * sizeof *uv);
        free(uv);
    }
}

int job_load_level(const job_input_t *in, bspfile_t **file, qlight_level_t **level, scene_t **scene, rb_err_t *err)
{
    *file = NULL;
    *level = NULL;
    *scene = NULL;
    if (in->format != JOB_FORMAT_BSP)
        return rb_err_set(err, RB_EINVAL, "%s: not a compiled level", in->scene_name);
    materials_t *mats = NULL;
    int rc = job__materials(in, &mats, err);
    bspfile_t *f = NULL;
    if (rc == 0)
        rc = bspfile_parse(in->scene, in->scene_len, in->scene_name, &f, err);
    scene_t *s = NULL;
    qlight_level_t *L = NULL;
    if (rc == 0) {
        const job_level_opts_t *lv = &in->level;
        qlight_opts_t qo = {.materials = mats, .physical = lv->physical, .bounce_scale = lv->bounce_scale,
                            .dirt = lv->dirt, .dirt_depth = lv->dirt_depth, .dirt_scale = lv->dirt_scale,
                            .dirt_gain = lv->dirt_gain, .dirt_angle = lv->dirt_angle};
        L = qlight_level_new(f, &qo, &s, err);
        rc = L ? 0 : RB_EPARSE;
    }
    materials_free(mats);
    if (rc == 0)
        rc = job__finish(in, s, err);
    if (rc == 0)
        job__level_texcoords(f, s);
    if (rc != 0) {
        scene_free(s);
        qlight_level_free(L);
        bspfile_free(f);
        return rc;
    }
    *file = f;
    *level = L;
    *scene = s;
    return 0;
}

scene_t *job_load_scene(const job_input_t *in, rb_err_t *err)
{
    if (in->format == JOB_FORMAT_BSP) {
        /* the scene alone: the file and the level are let go */
        bspfile_t *f;
        qlight_level_t *L;
        scene_t *s;
        if (job_load_level(in, &f, &L, &s, err) != 0)
            return NULL;
        qlight_level_free(L);
        bspfile_free(f);
        return s;
    }
    scene_t *s = scene_new();
    int rc = 0;
    for (int i = 0; rc == 0 && i < in->nextra; i++)
        if (strchr(in->extra[i].name, '/') || in->extra[i].name[0] == '.' || !in->extra[i].name[0])
            rc = rb_err_set(err, RB_EINVAL, "extra file '%s': not a plain file name", in->extra[i].name);
    if (rc == 0) {
        if (in->format == JOB_FORMAT_OBJ) {
            obj_files_t files = {.open = job__open_extra, .ud = (void *)in, .where = "among the job's files"};
            rc = obj_load_mem(s, in->scene, in->scene_len, in->scene_name, &files, err);
        } else {
            /* A map's materials table is one of the extra files. A leak
             * trail has nowhere useful to go here: the client writes the
             * pointfile beside the user's map before it submits. */
            materials_t *mats = NULL;
            rc = job__materials(in, &mats, err);
            map_opts_t mo = {.entities = in->entities, .allow_leak = in->allow_leak, .materials = mats};
            if (rc == 0)
                rc = map_load_mem(s, in->scene, in->scene_len, in->scene_name, &mo, err);
            materials_free(mats);
        }
    }
    for (int i = 0; rc == 0 && i < in->nlights; i++)
        if (scene_add_light(s, in->lights[i].pos, in->lights[i].intensity) != 0)
            rc = rb_err_set(err, RB_ELIMIT, "%s: too many lights", in->scene_name);
    if (rc == 0)
        rc = job__finish(in, s, err);
    if (rc != 0) {
        scene_free(s);
        return NULL;
    }
    return s;
}
