/*
 * wire_msg.c - the plain C side of the wire layer (wire.h): message names,
 * freeing, the field checks every decoded and every encoded message goes
 * through, the message order of a connection, and the conversion between a
 * rad_delta_t and the sparse IterationResult, and the luxel phase's
 * radiance bytes (LightWork.radiance). No protobuf here: wire.c
 * alone sees the generated structs.
 *
 * The checks follow the bounds written in radbake.proto; a failure names
 * the proto message and field ("Assign.leaves[3]=40 out of range (leaves
 * 12)") so that the log line of a closed connection says what was wrong.
 */
#include "wire.h"
#include "wire_conn.h" /* wire_parse_hostport: Iterate.parent */
#include "refine.h"

#include "lightmap.h"
#include "luxel.h"
#include "preview.h"

#include <assert.h>
#include <inttypes.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- names and freeing --------------------------------------------------------- */

static const char *const wire__names[WIRE_NTYPES] = {
    [WIRE_NONE] = "(none)",          [WIRE_HELLO] = "Hello",          [WIRE_CHALLENGE] = "Challenge",
    [WIRE_AUTH] = "Auth",            [WIRE_WELCOME] = "Welcome",      [WIRE_ERROR] = "Error",
    [WIRE_HEARTBEAT] = "Heartbeat",  [WIRE_SUBMIT] = "Submit",        [WIRE_STATUS] = "Status",
    [WIRE_LIST] = "List",            [WIRE_WORKERS] = "Workers",      [WIRE_STOP] = "Stop",
    [WIRE_CANCEL] = "Cancel",        [WIRE_RESUME] = "Resume",        [WIRE_FETCH] = "Fetch",
    [WIRE_DELETE] = "Delete",
    [WIRE_JOB_INFO] = "JobInfo",     [WIRE_JOB_LIST] = "JobList",     [WIRE_WORKER_LIST] = "WorkerList",
    [WIRE_FETCH_CHUNK] = "FetchChunk", [WIRE_ASSIGN] = "Assign",      [WIRE_READY] = "Ready",
    [WIRE_ITERATE] = "Iterate",      [WIRE_RESULT] = "IterationResult", [WIRE_RELEASE] = "Release",
    [WIRE_LIGHT_WORK] = "LightWork", [WIRE_LIGHT_RESULT] = "LightResult",
    [WIRE_PARTIAL] = "Partial",      [WIRE_PARTIAL_TAKEN] = "PartialTaken",
};

const char *wire_type_name(wire_type_t t)
{
    if ((int)t < 0 || t >= WIRE_NTYPES)
        return "(unknown)";
    return wire__names[t];
}

void wire_msg_clear(wire_msg_t *m)
{
    if (!m)
        return;
    switch (m->type) {
    case WIRE_SUBMIT:
        free(m->submit.scene);
        for (int i = 0; i < m->submit.nextra; i++)
            free(m->submit.extra[i].data);
        free(m->submit.extra);
        free(m->submit.lights);
        break;
    case WIRE_JOB_LIST:
        free(m->job_list.jobs);
        break;
    case WIRE_WORKER_LIST:
        free(m->worker_list.workers);
        break;
    case WIRE_FETCH_CHUNK:
        free(m->fetch_chunk.data);
        break;
    case WIRE_ASSIGN:
        free(m->assign.leaves);
        free(m->assign.lights);
        free(m->assign.geometry);
        free(m->assign.pvs);
        break;
    case WIRE_ITERATE:
        free(m->iterate.shooters);
        free(m->iterate.light_shooters);
        free(m->iterate.changed);
        free(m->iterate.unshot);
        free(m->iterate.children);
        break;
    case WIRE_RESULT:
        free(m->result.shooters);
        free(m->result.light_shooters);
        free(m->result.receivers);
        free(m->result.acc);
        free(m->result.shares);
        break;
    case WIRE_PARTIAL:
        free(m->partial.sealed);
        break;
    case WIRE_LIGHT_WORK:
        free(m->light_work.parts);
        free(m->light_work.radiance);
        break;
    case WIRE_LIGHT_RESULT:
        free(m->light_result.charts);
        break;
    default:
        break;
    }
    memset(m, 0, sizeof *m);
}

/* ---- field checks ----------------------------------------------------------------- */

/* A name: 1..64 bytes of printable ASCII, no space at either end
 * (empty_ok: may be empty). */
static int wire__name(const char *s, int empty_ok, const char *msg, const char *field, rb_err_t *err)
{
    size_t n = strnlen(s, WIRE_MAX_NAME + 1);
    if (n == 0)
        return empty_ok ? 0 : rb_err_set(err, RB_EINVAL, "%s.%s is empty", msg, field);
    if (n > WIRE_MAX_NAME)
        return rb_err_set(err, RB_ELIMIT, "%s.%s longer than %d bytes", msg, field, WIRE_MAX_NAME);
    for (size_t i = 0; i < n; i++)
        if ((unsigned char)s[i] < 0x20 || (unsigned char)s[i] > 0x7e)
            return rb_err_set(err, RB_EINVAL, "%s.%s: byte %zu (0x%02x) is not printable ASCII", msg, field, i,
                              (unsigned char)s[i]);
    if (s[0] == ' ' || s[n - 1] == ' ')
        return rb_err_set(err, RB_EINVAL, "%s.%s has a leading or trailing space", msg, field);
    return 0;
}

/* A file name: 1..64 bytes of [A-Za-z0-9._+-], not starting with '.'
 * (so never "..", never a path). */
static int wire__file_name(const char *s, int empty_ok, const char *msg, const char *field, rb_err_t *err)
{
    size_t n = strnlen(s, WIRE_MAX_NAME + 1);
    if (n == 0)
        return empty_ok ? 0 : rb_err_set(err, RB_EINVAL, "%s.%s is empty", msg, field);
    if (n > WIRE_MAX_NAME)
        return rb_err_set(err, RB_ELIMIT, "%s.%s longer than %d bytes", msg, field, WIRE_MAX_NAME);
    if (s[0] == '.')
        return rb_err_set(err, RB_EINVAL, "%s.%s '%s' starts with '.'", msg, field, s);
    for (size_t i = 0; i < n; i++) {
        unsigned char c = (unsigned char)s[i];
        if (!((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '.' || c == '_' ||
              c == '+' || c == '-'))
            return rb_err_set(err, RB_EINVAL, "%s.%s: byte %zu (0x%02x) not allowed in a file name", msg, field, i,
                              c);
    }
    return 0;
}

/* A text: at most WIRE_MAX_TEXT bytes of UTF-8 (shortest forms, no
 * surrogates) without control characters other than newline and tab. */
static int wire__text(const char *s, const char *msg, const char *field, rb_err_t *err)
{
    size_t n = strnlen(s, WIRE_MAX_TEXT + 1);
    if (n > WIRE_MAX_TEXT)
        return rb_err_set(err, RB_ELIMIT, "%s.%s longer than %d bytes", msg, field, WIRE_MAX_TEXT);
    const unsigned char *p = (const unsigned char *)s;
    for (size_t i = 0; i < n;) {
        unsigned c = p[i];
        if (c < 0x80) {
            if ((c < 0x20 && c != '\n' && c != '\t') || c == 0x7f)
                return rb_err_set(err, RB_EINVAL, "%s.%s: control character 0x%02x at byte %zu", msg, field, c, i);
            i++;
            continue;
        }
        int k = c >= 0xf0 ? 3 : c >= 0xe0 ? 2 : c >= 0xc0 ? 1 : 0;
        uint32_t cp = c & (0x3f >> k);
        if (k == 0 || c > 0xf4 || i + (size_t)k >= n)
            return rb_err_set(err, RB_EINVAL, "%s.%s: invalid UTF-8 at byte %zu", msg, field, i);
        for (int j = 1; j <= k; j++) {
            if ((p[i + (size_t)j] & 0xc0) != 0x80)
                return rb_err_set(err, RB_EINVAL, "%s.%s: invalid UTF-8 at byte %zu", msg, field, i);
            cp = cp << 6 | (p[i + (size_t)j] & 0x3f);
        }
        static const uint32_t least[4] = {0, 0x80, 0x800, 0x10000};
        if (cp < least[k] || cp > 0x10ffff || (cp >= 0xd800 && cp <= 0xdfff))
            return rb_err_set(err, RB_EINVAL, "%s.%s: invalid UTF-8 at byte %zu", msg, field, i);
        i += (size_t)k + 1;
    }
    return 0;
}

static int wire__id(uint64_t id, const char *msg, const char *field, rb_err_t *err)
{
    return id ? 0 : rb_err_set(err, RB_EINVAL, "%s.%s is 0 (want an id)", msg, field);
}

static int wire__range(long long v, long long lo, long long hi, const char *msg, const char *field, rb_err_t *err)
{
    if (v < lo || v > hi)
        return rb_err_set(err, RB_EINVAL, "%s.%s=%lld out of range (%lld..%lld)", msg, field, v, lo, hi);
    return 0;
}

/* The limit an index list is checked against: the job's count if known,
 * else the protocol's. */
static int wire__dim(int known, int limit)
{
    return known > 0 ? known : limit;
}

/* a[0..n): each in 0..limit-1 (limit named `what` for the message: known
 * says whether it is the job's count or the protocol's bound), strictly
 * increasing. */
static int wire__list(const int *a, int n, int limit, int known, const char *what, const char *msg,
                      const char *field, rb_err_t *err)
{
    if (n < 0 || (n > 0 && !a))
        return rb_err_set(err, RB_EINVAL, "%s.%s: bad count %d", msg, field, n);
    if (n > limit)
        return rb_err_set(err, RB_ELIMIT, "%s.%s: %d entries, more than the %s %d", msg, field, n, what, limit);
    for (int i = 0; i < n; i++) {
        if (a[i] < 0 || a[i] >= limit)
            return rb_err_set(err, RB_EINVAL, "%s.%s[%d]=%d out of range (%s %s%d)", msg, field, i, a[i], what,
                              known ? "" : "at most ", known ? limit : limit - 1);
        if (i > 0 && a[i] <= a[i - 1])
            return rb_err_set(err, RB_EINVAL, "%s.%s[%d]=%d not above %s[%d]=%d", msg, field, i, a[i], field, i - 1,
                              a[i - 1]);
    }
    return 0;
}

static int wire__size(double v, const char *msg, const char *field, rb_err_t *err)
{
    if (!isfinite(v) || (v != 0 && (v < 1e-9 || v > 1e12)))
        return rb_err_set(err, RB_EINVAL, "%s.%s=%g: want 0 or 1e-9..1e12", msg, field, v);
    return 0;
}

static int wire__params(const wire_params_t *p, const char *msg, rb_err_t *err)
{
    int rc;
    if ((rc = wire__range(p->max_iterations, 0, WIRE_MAX_ITERATION, msg, "params.max_iterations", err)))
        return rc;
    if (!isfinite(p->threshold) || p->threshold < 0 || p->threshold > 1)
        return rb_err_set(err, RB_EINVAL, "%s.params.threshold=%g: want 0..1", msg, p->threshold);
    if ((rc = wire__size(p->patch_size, msg, "params.patch_size", err)) ||
        (rc = wire__size(p->luxel_size, msg, "params.luxel_size", err)))
        return rc;
    /* The solver's own rules for the rest (form factor, rays, shooters,
     * clamp), so the service accepts exactly what radbake bake does. */
    rad_opts_t o;
    wire_params_to_rad_opts(p, &o);
    rb_err_t e;
    if (rad_opts_check(&o, &e) != 0)
        return rb_err_set(err, RB_EINVAL, "%s.params: %s", msg, e.msg);
    if (p->no_pvs != 0 && p->no_pvs != 1)
        return rb_err_set(err, RB_EINVAL, "%s.params.no_pvs=%d: want 0 or 1", msg, p->no_pvs);
    if ((p->entities != 0 && p->entities != 1) || (p->allow_leak != 0 && p->allow_leak != 1))
        return rb_err_set(err, RB_EINVAL, "%s.params: entities and allow_leak want 0 or 1", msg);
    if (p->patch_adapt < 0 || p->patch_adapt > REFINE_MAX_LEVELS)
        return rb_err_set(err, RB_EINVAL, "%s.params.patch_adapt=%d: want 0..%d", msg, p->patch_adapt,
                          REFINE_MAX_LEVELS);
    if ((rc = wire__file_name(p->materials, 1, msg, "params.materials", err)))
        return rc;
    if ((rc = wire__range(p->trace, 0, 2, msg, "params.trace", err)))
        return rc;
    if (!isfinite(p->exposure) || p->exposure < -64 || p->exposure > 64)
        return rb_err_set(err, RB_EINVAL, "%s.params.exposure=%g: want -64..64", msg, p->exposure);
    if ((rc = wire__range(p->lighting, 0, 2, msg, "params.lighting", err)) ||
        (rc = wire__range(p->lightmap, 0, 1, msg, "params.lightmap", err)) ||
        (rc = wire__range(p->extra, 0, LIGHTMAP_MAX_EXTRA, msg, "params.extra", err)) ||
        (rc = wire__range(p->gather, 0, LUXEL_MAX_GATHER, msg, "params.gather", err)) ||
        (rc = wire__range(p->no_gather, 0, 1, msg, "params.no_gather", err)))
        return rc;
    if ((rc = wire__range(p->has_camera, 0, 1, msg, "params.has_camera", err)))
        return rc;
    if (p->has_camera) {
        for (int i = 0; i < 7; i++)
            if (!isfinite(p->camera[i]))
                return rb_err_set(err, RB_EINVAL, "%s.params.camera[%d] not finite", msg, i);
        if (!(p->camera[6] > 0 && p->camera[6] < 180))
            return rb_err_set(err, RB_EINVAL, "%s.params.camera FOV %g: want (0, 180)", msg, p->camera[6]);
        if (p->camera[0] == p->camera[3] && p->camera[1] == p->camera[4] && p->camera[2] == p->camera[5])
            return rb_err_set(err, RB_EINVAL, "%s.params.camera: position equals target", msg);
    }
    if ((p->width == 0) != (p->height == 0) || p->width < 0 || p->height < 0 || p->width > 32767 ||
        p->height > 32767)
        return rb_err_set(err, RB_EINVAL, "%s.params: preview size %dx%d: want both 0 or both 1..32767", msg,
                          p->width, p->height);
    if ((long)p->width * p->height > PREVIEW_MAX_PIXELS)
        return rb_err_set(err, RB_ELIMIT, "%s.params: preview size %dx%d is %ld pixels, over the limit of %ld", msg,
                          p->width, p->height, (long)p->width * p->height, PREVIEW_MAX_PIXELS);
    /* a compiled level's options: the job's own bounds (job.h), so what
     * the wire accepts is what the packed job accepts */
    rb_err_t le;
    if (job_level_opts_check(&p->level, &le) != 0)
        return rb_err_set(err, RB_EINVAL, "%s.params.%s", msg, strncmp(le.msg, "level.", 6) ? le.msg : le.msg + 6);
    if (!isfinite(p->minlight) || p->minlight < 0 || p->minlight > 255)
        return rb_err_set(err, RB_EINVAL, "%s.params.minlight=%g: want 0..255", msg, p->minlight);
    if ((rc = wire__range(p->bspx, 0, 1, msg, "params.bspx", err)) ||
        (rc = wire__range(p->no_lit, 0, 1, msg, "params.no_lit", err)))
        return rc;
    if (p->prepare_timeout != 0 && !(p->prepare_timeout >= WIRE_MIN_PREPARE_TIMEOUT &&
                                     p->prepare_timeout <= WIRE_MAX_PREPARE_TIMEOUT))
        return rb_err_set(err, RB_EINVAL, "%s.params.prepare_timeout=%g: want 0 or %g..%g s", msg,
                          p->prepare_timeout, WIRE_MIN_PREPARE_TIMEOUT, WIRE_MAX_PREPARE_TIMEOUT);
    if (p->prepare_memory != 0 &&
        (p->prepare_memory < WIRE_MIN_PREPARE_MEMORY || p->prepare_memory > WIRE_MAX_PREPARE_MEMORY))
        return rb_err_set(err, RB_EINVAL, "%s.params.prepare_memory=%llu: want 0 or 1 MiB..2^50 bytes", msg,
                          (unsigned long long)p->prepare_memory);
    if (p->vis_adapt != 0 && !(p->vis_adapt >= WIRE_MIN_VIS_ADAPT && p->vis_adapt <= 1))
        return rb_err_set(err, RB_EINVAL, "%s.params.vis_adapt=%g: want 0 (off) or %g..1", msg, p->vis_adapt,
                          WIRE_MIN_VIS_ADAPT);
    if (p->overshoot != 0 && p->overshoot != 1)
        return rb_err_set(err, RB_EINVAL, "%s.params.overshoot=%d: want 0 or 1", msg, p->overshoot);
    return 0;
}

static int wire__finite_nonneg(double v, const char *msg, const char *field, int i, const char *comp,
                               rb_err_t *err)
{
    if (!isfinite(v) || v < 0)
        return rb_err_set(err, RB_EINVAL, "%s.%s[%d].%s=%g: want a finite number >= 0", msg, field, i, comp, v);
    return 0;
}

static int wire__job_info(const wire_job_info_t *j, const char *msg, rb_err_t *err)
{
    int rc;
    if ((rc = wire__id(j->job_id, msg, "job_id", err)) ||
        (rc = wire__range(j->state, WIRE_JOB_QUEUED, WIRE_JOB_FAILED, msg, "state", err)) ||
        (rc = wire__file_name(j->scene_name, 0, msg, "scene_name", err)) ||
        (rc = wire__range(j->iteration, 0, WIRE_MAX_ITERATION, msg, "iteration", err)) ||
        (rc = wire__range(j->patches, 0, WIRE_MAX_PATCHES, msg, "patches", err)) ||
        (rc = wire__range(j->workers, 0, 65536, msg, "workers", err)) ||
        (rc = wire__range(j->submitted_unix, 0, INT64_MAX, msg, "submitted_unix", err)) ||
        (rc = wire__text(j->text, msg, "text", err)))
        return rc;
    if (!isfinite(j->residual) || j->residual < 0)
        return rb_err_set(err, RB_EINVAL, "%s.residual=%g: want a finite number >= 0", msg, j->residual);
    if (!isfinite(j->threshold) || j->threshold < 0 || j->threshold > 1)
        return rb_err_set(err, RB_EINVAL, "%s.threshold=%g: want 0..1", msg, j->threshold);
    return 0;
}

static int wire__submit(const wire_submit_t *s, rb_err_t *err)
{
    const char *msg = "Submit";
    int rc;
    if ((rc = wire__file_name(s->scene_name, 0, msg, "scene_name", err)) ||
        (rc = wire__range(s->format, WIRE_FORMAT_OBJ, WIRE_FORMAT_BSP, msg, "format", err)))
        return rc;
    if (s->scene_len == 0 || !s->scene)
        return rb_err_set(err, RB_EINVAL, "Submit.scene is empty");
    if (s->nextra < 0 || s->nextra > WIRE_MAX_EXTRA_FILES)
        return rb_err_set(err, RB_ELIMIT, "Submit.extra_files: %d, at most %d", s->nextra, WIRE_MAX_EXTRA_FILES);
    for (int i = 0; i < s->nextra; i++) {
        char field[64];
        snprintf(field, sizeof field, "extra_files[%d].name", i);
        if ((rc = wire__file_name(s->extra[i].name, 0, msg, field, err)))
            return rc;
        if (s->extra[i].len && !s->extra[i].data)
            return rb_err_set(err, RB_EINVAL, "Submit.extra_files[%d].data missing", i);
        if (!strcmp(s->extra[i].name, s->scene_name))
            return rb_err_set(err, RB_EINVAL, "Submit.extra_files[%d].name '%s' is the scene's", i, s->scene_name);
        for (int j = 0; j < i; j++)
            if (!strcmp(s->extra[i].name, s->extra[j].name))
                return rb_err_set(err, RB_EINVAL, "Submit.extra_files[%d].name '%s' repeats extra_files[%d]", i,
                                  s->extra[i].name, j);
    }
    if ((rc = wire__params(&s->params, msg, err)))
        return rc;
    if (s->params.materials[0]) {
        int found = 0;
        for (int i = 0; i < s->nextra; i++)
            found |= !strcmp(s->extra[i].name, s->params.materials);
        if (!found)
            return rb_err_set(err, RB_EINVAL, "Submit.params.materials '%s' is not among extra_files",
                              s->params.materials);
    }
    if (s->nlights < 0 || s->nlights > WIRE_MAX_LIGHTS)
        return rb_err_set(err, RB_ELIMIT, "Submit.lights: %d, at most %d", s->nlights, WIRE_MAX_LIGHTS);
    for (int i = 0; i < s->nlights; i++) {
        const scene_light_t *l = &s->lights[i];
        if (!v3_finite(l->pos))
            return rb_err_set(err, RB_EINVAL, "Submit.lights[%d]: position not finite", i);
        if ((rc = wire__finite_nonneg(l->intensity.x, msg, "lights", i, "r", err)) ||
            (rc = wire__finite_nonneg(l->intensity.y, msg, "lights", i, "g", err)) ||
            (rc = wire__finite_nonneg(l->intensity.z, msg, "lights", i, "b", err)))
            return rc;
    }
    return 0;
}

static int wire__assign(const wire_assign_t *a, rb_err_t *err)
{
    const char *msg = "Assign";
    int rc;
    if ((rc = wire__id(a->job_id, msg, "job_id", err)) ||
        (rc = wire__range(a->dims.npatches, 1, WIRE_MAX_PATCHES, msg, "npatches", err)) ||
        (rc = wire__range(a->dims.nleaves, 1, WIRE_MAX_LEAVES, msg, "nleaves", err)) ||
        (rc = wire__range(a->dims.nlights, 0, WIRE_MAX_LIGHTS, msg, "nlights", err)) ||
        (rc = wire__list(a->leaves, a->nleaves, a->dims.nleaves, 1, "leaves", msg, "leaves", err)) ||
        (rc = wire__list(a->lights, a->nlights, a->dims.nlights, 1, "lights", msg, "lights", err)) ||
        (rc = wire__params(&a->params, msg, err)))
        return rc;
    if (a->nleaves + a->nlights == 0)
        return rb_err_set(err, RB_EINVAL, "Assign: no leaves and no lights to shoot from");
    if (a->geometry_len == 0 || !a->geometry)
        return rb_err_set(err, RB_EINVAL, "Assign.geometry is empty");
    if (a->pvs_len && !a->pvs)
        return rb_err_set(err, RB_EINVAL, "Assign.pvs missing");
    if (a->params.no_pvs && a->pvs_len)
        return rb_err_set(err, RB_EINVAL, "Assign.pvs: %zu bytes with params.no_pvs", a->pvs_len);
    return 0;
}

/* Iterate and IterationResult share their head. */
static int wire__iter_head(const char *msg, uint64_t job_id, int iteration, int exp, const int *shooters,
                           int nshooters, const int *lights, int nlights, const wire_dims_t *dims, rb_err_t *err)
{
    int np = dims ? dims->npatches : 0, nl = dims ? dims->nlights : 0;
    int rc;
    if ((rc = wire__id(job_id, msg, "job_id", err)) ||
        (rc = wire__range(iteration, 0, WIRE_MAX_ITERATION, msg, "iteration", err)) ||
        (rc = wire__range(exp, WIRE_EXP_MIN, WIRE_EXP_MAX, msg, "exp", err)) ||
        (rc = wire__list(shooters, nshooters, wire__dim(np, WIRE_MAX_PATCHES), np > 0, "patches", msg, "shooters",
                         err)) ||
        (rc = wire__list(lights, nlights, wire__dim(nl, WIRE_MAX_LIGHTS), nl > 0, "lights", msg, "light_shooters",
                         err)))
        return rc;
    return 0;
}

static int wire__all_zero(const uint8_t *p, size_t n)
{
    uint8_t acc = 0;
    for (size_t i = 0; i < n; i++)
        acc |= p[i];
    return acc == 0;
}

/* Outside a tree: the first tree field that is set, or NULL. Each must be
 * 0 there, so that a message has one meaning (and one encoding) and a
 * coordinator that names a parent for a share outside any tree is caught
 * where the mistake is made. */
static const char *wire__tree_field_set(const wire_iterate_t *it)
{
    return it->parent[0] ? "parent"
           : it->parent_share ? "parent_share"
           : it->nchildren ? "children"
           : it->wait_ms ? "wait_ms"
           : it->parent_wait_ms ? "parent_wait_ms"
           : !wire__all_zero(it->tree_key, WIRE_TREE_KEY_BYTES) ? "tree_key"
                                                                : NULL;
}

/* A tree node's parent: "" at the root (parent_share and parent_wait_ms
 * then 0), else an address wire_peer_connect can take and another share. */
static int wire__tree_parent(const wire_iterate_t *it, rb_err_t *err)
{
    const char *msg = "Iterate";
    int rc;
    if (!it->parent[0]) {
        if (it->parent_share || it->parent_wait_ms)
            return rb_err_set(err, RB_EINVAL, "Iterate: parent_share=%d parent_wait_ms=%d at the root (no parent: want 0)",
                              it->parent_share, it->parent_wait_ms);
        return 0;
    }
    char host[WIRE_MAX_PEER_ADDR + 1];
    int port;
    rb_err_t e;
    if (wire_parse_hostport(it->parent, host, sizeof host, &port, &e) != 0)
        return rb_err_set(err, RB_EINVAL, "Iterate.parent: %s", e.msg);
    if ((rc = wire__range(it->parent_share, 0, WIRE_MAX_SHARES - 1, msg, "parent_share", err)) ||
        (rc = wire__range(it->parent_wait_ms, 0, WIRE_MAX_WAIT_MS, msg, "parent_wait_ms", err)))
        return rc;
    if (it->parent_share == it->share)
        return rb_err_set(err, RB_EINVAL, "Iterate.parent_share=%d is the share itself", it->share);
    return 0;
}

/* The share and its place in the reduction tree (Iterate 8..15). */
static int wire__tree(const wire_iterate_t *it, rb_err_t *err)
{
    const char *msg = "Iterate";
    int rc;
    if ((rc = wire__range(it->share, 0, WIRE_MAX_SHARES - 1, msg, "share", err)) ||
        (rc = wire__range(it->tree, 0, 1, msg, "tree", err)))
        return rc;
    if (strnlen(it->parent, sizeof it->parent) > WIRE_MAX_PEER_ADDR)
        return rb_err_set(err, RB_ELIMIT, "Iterate.parent longer than %d bytes", WIRE_MAX_PEER_ADDR);
    if (!it->tree) {
        const char *set = wire__tree_field_set(it);
        return set ? rb_err_set(err, RB_EINVAL, "Iterate.%s set with tree=0 (a share outside a tree has none)", set)
                   : 0;
    }
    /* A key of zeros is one that was never drawn: Partials sealed with it
     * would be open to anyone. */
    if (wire__all_zero(it->tree_key, WIRE_TREE_KEY_BYTES))
        return rb_err_set(err, RB_EINVAL, "Iterate.tree_key is all zero (a key never drawn)");
    if ((rc = wire__range(it->wait_ms, 0, WIRE_MAX_WAIT_MS, msg, "wait_ms", err)) ||
        (rc = wire__tree_parent(it, err)))
        return rc;
    if (it->nchildren > WIRE_MAX_CHILDREN)
        return rb_err_set(err, RB_ELIMIT, "Iterate.children: %d, at most %d", it->nchildren, WIRE_MAX_CHILDREN);
    if ((rc = wire__list(it->children, it->nchildren, WIRE_MAX_SHARES, 0, "shares", msg, "children", err)))
        return rc;
    for (int i = 0; i < it->nchildren; i++) {
        if (it->children[i] == it->share)
            return rb_err_set(err, RB_EINVAL, "Iterate.children[%d]=%d is the share itself", i, it->share);
        if (it->parent[0] && it->children[i] == it->parent_share)
            return rb_err_set(err, RB_EINVAL, "Iterate.children[%d]=%d is the parent's share", i, it->parent_share);
    }
    return 0;
}

static int wire__iterate(const wire_iterate_t *it, const wire_dims_t *dims, rb_err_t *err)
{
    const char *msg = "Iterate";
    int np = dims ? dims->npatches : 0;
    int rc;
    if ((rc = wire__iter_head(msg, it->job_id, it->iteration, it->exp, it->shooters, it->nshooters,
                              it->light_shooters, it->nlight_shooters, dims, err)) ||
        (rc = wire__list(it->changed, it->nchanged, wire__dim(np, WIRE_MAX_PATCHES), np > 0, "patches", msg,
                         "changed", err)))
        return rc;
    if (it->nchanged && !it->unshot)
        return rb_err_set(err, RB_EINVAL, "Iterate.unshot missing");
    if (it->has_ambient != 0 && it->has_ambient != 1)
        return rb_err_set(err, RB_EINVAL, "Iterate.has_ambient=%d: want 0 or 1", it->has_ambient);
    if (it->has_ambient) {
        if ((rc = wire__finite_nonneg(it->ambient.x, msg, "ambient", 0, "r", err)) ||
            (rc = wire__finite_nonneg(it->ambient.y, msg, "ambient", 0, "g", err)) ||
            (rc = wire__finite_nonneg(it->ambient.z, msg, "ambient", 0, "b", err)))
            return rc;
    } else if (it->ambient.x != 0 || it->ambient.y != 0 || it->ambient.z != 0) {
        return rb_err_set(err, RB_EINVAL, "Iterate.ambient set without has_ambient");
    }
    for (int i = 0; i < it->nchanged; i++) {
        /* An overshooting job's shooters keep what they sent beyond their
         * unshot as negative unshot (rad.h): only its Iterates, the ones
         * with an ambient, carry negative values. */
        const vec3_t u = it->unshot[i];
        if (it->has_ambient) {
            if (!v3_finite(u))
                return rb_err_set(err, RB_EINVAL, "Iterate.unshot[%d]=(%g, %g, %g): want finite numbers", i, u.x, u.y,
                                  u.z);
            continue;
        }
        if ((rc = wire__finite_nonneg(u.x, msg, "unshot", i, "r", err)) ||
            (rc = wire__finite_nonneg(u.y, msg, "unshot", i, "g", err)) ||
            (rc = wire__finite_nonneg(u.z, msg, "unshot", i, "b", err)))
            return rc;
    }
    return wire__tree(it, err);
}

static int wire__result(const wire_result_t *r, const wire_dims_t *dims, rb_err_t *err)
{
    const char *msg = "IterationResult";
    int np = dims ? dims->npatches : 0;
    int rc;
    if ((rc = wire__iter_head(msg, r->job_id, r->iteration, r->exp, r->shooters, r->nshooters, r->light_shooters,
                              r->nlight_shooters, dims, err)) ||
        (rc = wire__list(r->receivers, r->nreceivers, wire__dim(np, WIRE_MAX_PATCHES), np > 0, "patches", msg,
                         "receivers", err)))
        return rc;
    if (r->nreceivers && !r->acc)
        return rb_err_set(err, RB_EINVAL, "IterationResult: values missing");
    static const char ch[3] = {'r', 'g', 'b'};
    for (int i = 0; i < r->nreceivers; i++) {
        const int64_t *a = r->acc + 3 * (size_t)i;
        for (int c = 0; c < 3; c++)
            if (a[c] <= -WIRE_ACC_LIMIT || a[c] >= WIRE_ACC_LIMIT)
                return rb_err_set(err, RB_EINVAL,
                                  "IterationResult.%c[%d]=%" PRId64 " (receiver %d) out of range (-(2^62-1)..2^62-1)",
                                  ch[c], i, a[c], r->receivers[i]);
        if (!a[0] && !a[1] && !a[2])
            return rb_err_set(err, RB_EINVAL, "IterationResult.receivers[%d]=%d received nothing (zero in r, g, b)", i,
                              r->receivers[i]);
    }
    return wire__list(r->shares, r->nshares, WIRE_MAX_SHARES, 0, "shares", msg, "shares", err);
}

static int wire__partial(const wire_partial_t *p, rb_err_t *err)
{
    const char *msg = "Partial";
    int rc;
    if ((rc = wire__id(p->job_id, msg, "job_id", err)) ||
        (rc = wire__range(p->iteration, 0, WIRE_MAX_ITERATION, msg, "iteration", err)) ||
        (rc = wire__range(p->share, 0, WIRE_MAX_SHARES - 1, msg, "share", err)) ||
        (rc = wire__range(p->parent_share, 0, WIRE_MAX_SHARES - 1, msg, "parent_share", err)))
        return rc;
    if (p->share == p->parent_share)
        return rb_err_set(err, RB_EINVAL, "Partial.parent_share=%d is the sender's own share", p->share);
    if (p->nsealed < WIRE_PARTIAL_MIN_SEALED)
        return rb_err_set(err, RB_EINVAL, "Partial.sealed: %zu bytes, want at least %d (a frame and its 16-byte tag)",
                          p->nsealed, WIRE_PARTIAL_MIN_SEALED);
    if (p->nsealed > WIRE_MAX_FRAME_LIMIT)
        return rb_err_set(err, RB_ELIMIT, "Partial.sealed: %zu bytes, over the %u-byte frame limit", p->nsealed,
                          WIRE_MAX_FRAME_LIMIT);
    if (!p->sealed)
        return rb_err_set(err, RB_EINVAL, "Partial.sealed missing");
    return 0;
}

static int wire__partial_taken(const wire_partial_taken_t *p, rb_err_t *err)
{
    const char *msg = "PartialTaken";
    int rc;
    if ((rc = wire__id(p->job_id, msg, "job_id", err)) ||
        (rc = wire__range(p->iteration, 0, WIRE_MAX_ITERATION, msg, "iteration", err)))
        return rc;
    return wire__range(p->share, 0, WIRE_MAX_SHARES - 1, msg, "share", err);
}

/* A little-endian IEEE double at p (the byte order radbake.proto fixes
 * for LightWork.radiance, whatever the host's). */
static double wire__le_double(const uint8_t *p)
{
    uint64_t u = 0;
    for (int i = 7; i >= 0; i--)
        u = u << 8 | p[i];
    double d;
    memcpy(&d, &u, sizeof d);
    return d;
}

static void wire__put_le_double(uint8_t *p, double d)
{
    uint64_t u;
    memcpy(&u, &d, sizeof u);
    for (int i = 0; i < 8; i++, u >>= 8)
        p[i] = (uint8_t)u;
}

/* LightWork.radiance: empty, or 24 bytes a patch (exactly the job's
 * patches when dims knows them), every double finite. */
static int wire__radiance(const uint8_t *r, size_t len, const wire_dims_t *dims, rb_err_t *err)
{
    int np = dims ? dims->npatches : 0;
    if (len == 0)
        return 0;
    if (!r)
        return rb_err_set(err, RB_EINVAL, "LightWork.radiance missing");
    if (len % WIRE_RADIANCE_BYTES)
        return rb_err_set(err, RB_EINVAL, "LightWork.radiance: %zu bytes, not a multiple of %d (R, G, B doubles a patch)",
                          len, WIRE_RADIANCE_BYTES);
    if (len / WIRE_RADIANCE_BYTES > (size_t)WIRE_MAX_PATCHES)
        return rb_err_set(err, RB_ELIMIT, "LightWork.radiance: %zu patches, more than %d",
                          len / WIRE_RADIANCE_BYTES, WIRE_MAX_PATCHES);
    if (np > 0 && len != (size_t)WIRE_RADIANCE_BYTES * (size_t)np)
        return rb_err_set(err, RB_EINVAL, "LightWork.radiance: %zu bytes, want %zu (24 x %d patches) or none", len,
                          (size_t)WIRE_RADIANCE_BYTES * (size_t)np, np);
    static const char ch[3] = {'r', 'g', 'b'};
    for (size_t i = 0; i < len / 8; i++) {
        double v = wire__le_double(r + 8 * i);
        if (!isfinite(v))
            return rb_err_set(err, RB_EINVAL, "LightWork.radiance[%zu].%c=%g not finite", i / 3, ch[i % 3], v);
    }
    return 0;
}

static int wire__light_work(const wire_light_work_t *l, const wire_dims_t *dims, rb_err_t *err)
{
    const char *msg = "LightWork";
    int rc;
    if ((rc = wire__id(l->job_id, msg, "job_id", err)) ||
        (rc = wire__range(l->nparts, 1, BAKE_LIGHT_MAX_PARTS, msg, "nparts", err)))
        return rc;
    if (l->nsent < 1 || (uint32_t)l->nsent > l->nparts)
        return rb_err_set(err, l->nsent > 0 ? RB_ELIMIT : RB_EINVAL, "LightWork.parts: %d entries, want 1..nparts (%u)",
                          l->nsent, l->nparts);
    if (!l->parts)
        return rb_err_set(err, RB_EINVAL, "LightWork.parts missing");
    for (int i = 0; i < l->nsent; i++) {
        if (l->parts[i] >= l->nparts)
            return rb_err_set(err, RB_EINVAL, "LightWork.parts[%d]=%u out of range (nparts %u)", i, l->parts[i],
                              l->nparts);
        if (i > 0 && l->parts[i] <= l->parts[i - 1])
            return rb_err_set(err, RB_EINVAL, "LightWork.parts[%d]=%u not above parts[%d]=%u", i, l->parts[i], i - 1,
                              l->parts[i - 1]);
    }
    return wire__radiance(l->radiance, l->radiance_len, dims, err);
}

static int wire__light_result(const wire_light_result_t *l, rb_err_t *err)
{
    const char *msg = "LightResult";
    int rc;
    if ((rc = wire__id(l->job_id, msg, "job_id", err)) ||
        (rc = wire__range(l->part, 0, BAKE_LIGHT_MAX_PARTS - 1, msg, "part", err)))
        return rc;
    if (l->charts_len == 0)
        return rb_err_set(err, RB_EINVAL, "LightResult.charts is empty");
    if (l->charts_len > LMPART_MAX_BYTES)
        return rb_err_set(err, RB_ELIMIT, "LightResult.charts: %zu bytes, over the %u-byte limit", l->charts_len,
                          LMPART_MAX_BYTES);
    if (!l->charts)
        return rb_err_set(err, RB_EINVAL, "LightResult.charts missing");
    if (!isfinite(l->seconds) || l->seconds < 0)
        return rb_err_set(err, RB_EINVAL, "LightResult.seconds=%g: want a finite number >= 0", l->seconds);
    return 0;
}

int wire_check(const wire_msg_t *m, const wire_dims_t *dims, rb_err_t *err)
{
    int rc;
    switch (m->type) {
    case WIRE_HELLO:
        if (m->hello.role != WIRE_ROLE_CLIENT && m->hello.role != WIRE_ROLE_WORKER)
            return rb_err_set(err, RB_EINVAL, "Hello.role=%d: want client (1) or worker (2)", (int)m->hello.role);
        if ((rc = wire__name(m->hello.name, 0, "Hello", "name", err)) ||
            (rc = wire__name(m->hello.software, 1, "Hello", "software", err)))
            return rc;
        if (m->hello.role == WIRE_ROLE_WORKER) {
            if ((rc = wire__range(m->hello.threads, 1, WIRE_MAX_THREADS, "Hello", "threads", err)))
                return rc;
            return wire__range(m->hello.peer_port, 0, 65535, "Hello", "peer_port", err);
        }
        if ((rc = wire__range(m->hello.threads, 0, 0, "Hello", "threads (a client's)", err)))
            return rc;
        return wire__range(m->hello.peer_port, 0, 0, "Hello", "peer_port (a client's)", err);
    case WIRE_CHALLENGE:
        return wire__range(m->challenge.token_required, 0, 1, "Challenge", "token_required", err);
    case WIRE_AUTH:
        return wire__range(m->auth.has_mac, 0, 1, "Auth", "has_mac", err);
    case WIRE_WELCOME:
        if ((rc = wire__id(m->welcome.session, "Welcome", "session", err)) ||
            (rc = wire__name(m->welcome.software, 1, "Welcome", "software", err)) ||
            (rc = wire__range(m->welcome.heartbeat_ms, 100, 3600000, "Welcome", "heartbeat_ms", err)))
            return rc;
        return wire__range(m->welcome.max_frame, WIRE_MIN_FRAME, WIRE_MAX_FRAME_LIMIT, "Welcome", "max_frame", err);
    case WIRE_ERROR:
        if ((rc = wire__range(m->error.code, WIRE_CODE_PROTOCOL, WIRE_CODE_CANCELLED, "Error", "code", err)))
            return rc;
        return wire__text(m->error.text, "Error", "text", err);
    case WIRE_HEARTBEAT:
    case WIRE_LIST:
    case WIRE_WORKERS:
        return 0;
    case WIRE_SUBMIT:
        return wire__submit(&m->submit, err);
    case WIRE_RESUME:
        if (m->ref_threshold != 0 && !(m->ref_threshold >= 1e-12 && m->ref_threshold <= 1))
            return rb_err_set(err, RB_EINVAL, "Resume.threshold=%g: want 0 or 1e-12..1", m->ref_threshold);
        if ((rc = wire__range(m->ref_max_iterations, 0, WIRE_MAX_ITERATION, "Resume", "max_iterations", err)))
            return rc;
        /* fall through */
    case WIRE_STATUS:
    case WIRE_STOP:
    case WIRE_CANCEL:
    case WIRE_DELETE:
    case WIRE_READY:
    case WIRE_RELEASE:
        return wire__id(m->job_id, wire_type_name(m->type), "job_id", err);
    case WIRE_FETCH:
        if ((rc = wire__id(m->fetch.job_id, "Fetch", "job_id", err)))
            return rc;
        return wire__file_name(m->fetch.file, 1, "Fetch", "file", err);
    case WIRE_JOB_INFO:
        return wire__job_info(&m->job_info, "JobInfo", err);
    case WIRE_JOB_LIST:
        if (m->job_list.n < 0 || m->job_list.n > WIRE_MAX_LIST)
            return rb_err_set(err, RB_ELIMIT, "JobList.jobs: %d, at most %d", m->job_list.n, WIRE_MAX_LIST);
        for (int i = 0; i < m->job_list.n; i++) {
            char msg[48];
            snprintf(msg, sizeof msg, "JobList.jobs[%d]", i);
            if ((rc = wire__job_info(&m->job_list.jobs[i], msg, err)))
                return rc;
        }
        return 0;
    case WIRE_WORKER_LIST:
        if (m->worker_list.n < 0 || m->worker_list.n > WIRE_MAX_LIST)
            return rb_err_set(err, RB_ELIMIT, "WorkerList.workers: %d, at most %d", m->worker_list.n, WIRE_MAX_LIST);
        for (int i = 0; i < m->worker_list.n; i++) {
            const wire_worker_info_t *w = &m->worker_list.workers[i];
            char msg[64];
            snprintf(msg, sizeof msg, "WorkerList.workers[%d]", i);
            if ((rc = wire__name(w->name, 0, msg, "name", err)) ||
                (rc = wire__range(w->state, WIRE_WORKER_IDLE, WIRE_WORKER_RUNNING, msg, "state", err)) ||
                (rc = wire__range(w->threads, 1, WIRE_MAX_THREADS, msg, "threads", err)) ||
                (rc = wire__id(w->session, msg, "session", err)))
                return rc;
            if ((w->state == WIRE_WORKER_IDLE) != (w->job_id == 0))
                return rb_err_set(err, RB_EINVAL, "%s.job_id=%" PRIu64 " does not fit its state %d", msg, w->job_id,
                                  (int)w->state);
        }
        return 0;
    case WIRE_FETCH_CHUNK: {
        const wire_fetch_chunk_t *f = &m->fetch_chunk;
        if ((rc = wire__id(f->job_id, "FetchChunk", "job_id", err)) ||
            (rc = wire__file_name(f->file, 0, "FetchChunk", "file", err)))
            return rc;
        if (f->len && !f->data)
            return rb_err_set(err, RB_EINVAL, "FetchChunk.data missing");
        if (f->total_size > WIRE_MAX_FILE_SIZE)
            return rb_err_set(err, RB_ELIMIT, "FetchChunk.total_size=%" PRIu64 " over 2^40", f->total_size);
        if (f->offset > f->total_size || f->len > f->total_size - f->offset)
            return rb_err_set(err, RB_EINVAL, "FetchChunk: offset %" PRIu64 " + %zu bytes past total_size %" PRIu64,
                              f->offset, f->len, f->total_size);
        if ((f->eof != 0 && f->eof != 1) || (f->done != 0 && f->done != 1))
            return rb_err_set(err, RB_EINVAL, "FetchChunk.eof/done not 0 or 1");
        if (f->eof && f->offset + f->len != f->total_size)
            return rb_err_set(err, RB_EINVAL, "FetchChunk.eof at %" PRIu64 " of %" PRIu64 " bytes",
                              f->offset + f->len, f->total_size);
        if (f->done && !f->eof)
            return rb_err_set(err, RB_EINVAL, "FetchChunk.done without eof");
        return 0;
    }
    case WIRE_ASSIGN:
        return wire__assign(&m->assign, err);
    case WIRE_ITERATE:
        return wire__iterate(&m->iterate, dims, err);
    case WIRE_RESULT:
        return wire__result(&m->result, dims, err);
    case WIRE_PARTIAL:
        return wire__partial(&m->partial, err);
    case WIRE_PARTIAL_TAKEN:
        return wire__partial_taken(&m->partial_taken, err);
    case WIRE_LIGHT_WORK:
        return wire__light_work(&m->light_work, dims, err);
    case WIRE_LIGHT_RESULT:
        return wire__light_result(&m->light_result, err);
    default:
        return rb_err_set(err, RB_EINVAL, "message type %d unknown", (int)m->type);
    }
}

/* ---- the message order ------------------------------------------------------------- */

enum { WIRE__HELLO, WIRE__AUTH, WIRE__OPEN, WIRE__CHALLENGE, WIRE__WELCOME };

void wire_order_init(wire_order_t *o, wire_side_t side, wire_role_t role)
{
    o->side = side;
    o->role = side == WIRE_SIDE_PEER ? role : 0;
    o->phase = side == WIRE_SIDE_SERVER ? WIRE__HELLO : WIRE__CHALLENGE;
}

int wire_order_open(const wire_order_t *o)
{
    return o->phase == WIRE__OPEN;
}

/* What each role may send once open: 1 for the client's and the worker's
 * messages to the server, 2 for the server's to a client, 3 to a worker. */
static int wire__open_kind(wire_type_t t)
{
    switch (t) {
    case WIRE_SUBMIT: case WIRE_STATUS: case WIRE_LIST: case WIRE_WORKERS:
    case WIRE_STOP: case WIRE_CANCEL: case WIRE_RESUME: case WIRE_FETCH: case WIRE_DELETE:
        return 10 + WIRE_ROLE_CLIENT;  /* from a client */
    case WIRE_READY: case WIRE_RESULT: case WIRE_LIGHT_RESULT:
        return 10 + WIRE_ROLE_WORKER;  /* from a worker */
    case WIRE_JOB_INFO: case WIRE_JOB_LIST: case WIRE_WORKER_LIST: case WIRE_FETCH_CHUNK:
        return 20 + WIRE_ROLE_CLIENT;  /* to a client */
    case WIRE_ASSIGN: case WIRE_ITERATE: case WIRE_RELEASE: case WIRE_LIGHT_WORK:
        return 20 + WIRE_ROLE_WORKER;  /* to a worker */
    default:
        return 0;
    }
}

int wire_order_recv(wire_order_t *o, const wire_msg_t *m, rb_err_t *err)
{
    const char *name = wire_type_name(m->type);
    if (m->type == WIRE_ERROR)
        return 0;
    /* Partial sums travel on peer links between workers, which have no
     * handshake and no order: here they are out of place in any phase,
     * from either side. */
    if (m->type == WIRE_PARTIAL || m->type == WIRE_PARTIAL_TAKEN)
        return rb_err_set(err, RB_EINVAL, "%s on a coordinator connection: partial sums go between workers", name);
    switch (o->phase) {
    case WIRE__HELLO:
        if (m->type != WIRE_HELLO)
            return rb_err_set(err, RB_EINVAL, "%s before Hello", name);
        o->role = m->hello.role;
        o->phase = WIRE__AUTH;
        return 0;
    case WIRE__AUTH:
        if (m->type != WIRE_AUTH)
            return rb_err_set(err, RB_EINVAL, "%s where Auth was due", name);
        o->phase = WIRE__OPEN;
        return 0;
    case WIRE__CHALLENGE:
        if (m->type != WIRE_CHALLENGE)
            return rb_err_set(err, RB_EINVAL, "%s before Challenge", name);
        o->phase = WIRE__WELCOME;
        return 0;
    case WIRE__WELCOME:
        if (m->type != WIRE_WELCOME)
            return rb_err_set(err, RB_EINVAL, "%s where Welcome was due", name);
        o->phase = WIRE__OPEN;
        return 0;
    default:
        break;
    }
    assert(o->phase == WIRE__OPEN);
    if (m->type == WIRE_HEARTBEAT)
        return 0;
    int want = (o->side == WIRE_SIDE_SERVER ? 10 : 20) + (int)o->role;
    if (wire__open_kind(m->type) != want)
        return rb_err_set(err, RB_EINVAL, "%s not expected from %s %s", name,
                          o->side == WIRE_SIDE_SERVER ? "a" : "the server to a",
                          o->role == WIRE_ROLE_WORKER ? "worker" : "client");
    return 0;
}

/* ---- the per-iteration delta --------------------------------------------------------- */

static int wire__cmp_int(const void *a, const void *b)
{
    int x = *(const int *)a, y = *(const int *)b;
    return (x > y) - (x < y);
}

int wire_result_from_delta(const rad_delta_t *d, uint64_t job_id, wire_msg_t *out, rb_err_t *err)
{
    memset(out, 0, sizeof *out);
    int n = d->nshooters;
    int *ids = rb_malloc((size_t)RB_MAX(n, 1) * sizeof *ids);
    if (n > 0)
        memcpy(ids, d->shooters, (size_t)n * sizeof *ids);
    qsort(ids, (size_t)n, sizeof *ids, wire__cmp_int);
    for (int i = 1; i < n; i++)
        if (ids[i] == ids[i - 1]) {
            int id = ids[i];
            free(ids);
            return rb_err_set(err, RB_EINVAL, "delta: shooter %d named twice", id);
        }
    /* Sorted ascending, lights (negative ids) come first, in decreasing
     * light index. */
    int nl = 0;
    while (nl < n && ids[nl] < 0)
        nl++;
    wire_result_t *r = &out->result;
    r->light_shooters = rb_malloc((size_t)RB_MAX(nl, 1) * sizeof *r->light_shooters);
    for (int i = 0; i < nl; i++)
        r->light_shooters[i] = RAD_ID_LIGHT(ids[nl - 1 - i]);
    r->nlight_shooters = nl;
    r->shooters = rb_malloc((size_t)RB_MAX(n - nl, 1) * sizeof *r->shooters);
    memcpy(r->shooters, ids + nl, (size_t)(n - nl) * sizeof *ids);
    r->nshooters = n - nl;
    free(ids);

    int nr = 0;
    for (int i = 0; i < d->npatches; i++) {
        const int64_t *a = d->acc + 3 * (size_t)i;
        for (int c = 0; c < 3; c++)
            if (a[c] <= -WIRE_ACC_LIMIT || a[c] >= WIRE_ACC_LIMIT) {
                out->type = WIRE_RESULT;
                wire_msg_clear(out);
                return rb_err_set(err, RB_EINVAL,
                                  "delta: patch %d channel %d holds %" PRId64 ", out of -(2^62-1)..2^62-1", i, c,
                                  a[c]);
            }
        nr += (a[0] | a[1] | a[2]) != 0;
    }
    r->receivers = rb_malloc((size_t)RB_MAX(nr, 1) * sizeof *r->receivers);
    r->acc = rb_malloc((size_t)RB_MAX(nr, 1) * 3 * sizeof *r->acc);
    int k = 0;
    for (int i = 0; i < d->npatches; i++) {
        const int64_t *a = d->acc + 3 * (size_t)i;
        if ((a[0] | a[1] | a[2]) == 0)
            continue;
        r->receivers[k] = i;
        memcpy(r->acc + 3 * (size_t)k, a, 3 * sizeof *a);
        k++;
    }
    assert(k == nr);
    r->nreceivers = nr;
    r->job_id = job_id;
    r->iteration = d->iteration;
    r->exp = d->exp;
    r->rays = d->rays;
    out->type = WIRE_RESULT;
    return 0;
}

int wire_result_merge(const wire_result_t *r, rad_delta_t *d, int signed_ok, rb_err_t *err)
{
    if (r->iteration != d->iteration || r->exp != d->exp)
        return rb_err_set(err, RB_EINVAL, "IterationResult for iteration %d exp %d merged into iteration %d exp %d",
                          r->iteration, r->exp, d->iteration, d->exp);
    /* Check everything first, so that d is unchanged on failure. */
    for (int i = 0; i < r->nreceivers; i++) {
        int p = r->receivers[i];
        if (p < 0 || p >= d->npatches)
            return rb_err_set(err, RB_EINVAL, "IterationResult.receivers[%d]=%d out of range (patches %d)", i, p,
                              d->npatches);
        for (int c = 0; c < 3; c++) {
            int64_t a = d->acc[3 * (size_t)p + (size_t)c], b = r->acc[3 * (size_t)i + (size_t)c];
            /* both within +-(2^62-1) (else refused here), so a + b cannot
             * overflow; negative only for an overshooting job */
            if (a <= -WIRE_ACC_LIMIT || a >= WIRE_ACC_LIMIT || b <= -WIRE_ACC_LIMIT || b >= WIRE_ACC_LIMIT ||
                (!signed_ok && (a < 0 || b < 0)))
                return rb_err_set(err, RB_EINVAL, "IterationResult: patch %d channel %d holds %" PRId64 "%s", p, c, b,
                                  signed_ok ? ", out of -(2^62-1)..2^62-1" : ": below 0 for a job that does not overshoot");
            if (a + b <= -WIRE_ACC_LIMIT || a + b >= WIRE_ACC_LIMIT)
                return rb_err_set(err, RB_EINVAL, "IterationResult: patch %d channel %d sum reaches 2^62", p, c);
        }
    }
    for (int i = 0; i < r->nshooters; i++)
        if (r->shooters[i] < 0 || r->shooters[i] >= d->npatches)
            return rb_err_set(err, RB_EINVAL, "IterationResult.shooters[%d]=%d out of range (patches %d)", i,
                              r->shooters[i], d->npatches);
    for (int i = 0; i < r->nreceivers; i++) {
        int64_t *a = d->acc + 3 * (size_t)r->receivers[i];
        for (int c = 0; c < 3; c++)
            a[c] += r->acc[3 * (size_t)i + (size_t)c];
    }
    int n = r->nlight_shooters + r->nshooters;
    rb_grow(&d->shooters, &d->cap_shooters, d->nshooters + n, sizeof *d->shooters);
    for (int i = 0; i < r->nlight_shooters; i++)
        d->shooters[d->nshooters++] = RAD_LIGHT_ID(r->light_shooters[i]);
    for (int i = 0; i < r->nshooters; i++)
        d->shooters[d->nshooters++] = r->shooters[i];
    d->rays += r->rays;
    return 0;
}

/* ---- the luxel phase's radiance ------------------------------------------------------ */

uint8_t *wire_radiance_pack(const vec3_t *radiance, int npatches, size_t *len)
{
    assert(npatches >= 0);
    *len = (size_t)WIRE_RADIANCE_BYTES * (size_t)npatches;
    uint8_t *b = rb_malloc(*len ? *len : 1);
    for (int i = 0; i < npatches; i++) {
        uint8_t *p = b + (size_t)WIRE_RADIANCE_BYTES * (size_t)i;
        wire__put_le_double(p, radiance[i].x);
        wire__put_le_double(p + 8, radiance[i].y);
        wire__put_le_double(p + 16, radiance[i].z);
    }
    return b;
}

int wire_radiance_unpack(const uint8_t *bytes, size_t len, int npatches, vec3_t *out, rb_err_t *err)
{
    wire_dims_t dims = {npatches, 0, 0};
    int rc;
    if (npatches < 1)
        return rb_err_set(err, RB_EINVAL, "LightWork.radiance for a job of %d patches", npatches);
    if (len == 0)
        return rb_err_set(err, RB_EINVAL, "LightWork.radiance is empty");
    if ((rc = wire__radiance(bytes, len, &dims, err)))
        return rc;
    for (int i = 0; i < npatches; i++) {
        const uint8_t *p = bytes + (size_t)WIRE_RADIANCE_BYTES * (size_t)i;
        out[i] = v3(wire__le_double(p), wire__le_double(p + 8), wire__le_double(p + 16));
    }
    return 0;
}
