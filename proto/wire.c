/*
 * wire.c - frames and the protobuf edge (wire.h): the streaming reader,
 * encoding a wire_msg_t into a length-prefixed Envelope, and decoding one
 * into a wire_msg_t. This file alone includes the protoc-c output; nothing
 * of it leaves: every message is converted field by field, index lists are
 * delta-decoded, and the result goes through wire_check (wire_msg.c).
 *
 * Hostile input. The reader refuses an oversized frame on its 4-byte
 * header, before buffering any of it, and grows its buffer with what
 * arrives. Decoding first walks the Envelope's top-level fields by hand
 * (protobuf merges a repeated singular field and keeps the last member of a
 * oneof, so "two bodies" would otherwise pass unseen), unpacks with an
 * allocator that stops at 16 x the frame + 64 KiB (a frame of empty
 * sub-messages would otherwise cost ~50 bytes each), rejects unknown fields
 * at any depth, checks every count and length before copying, and casts
 * nothing it has not range-checked.
 *
 * Limits: protobuf-c ends a string at an embedded NUL; what is left is what
 * is validated and used.
 */
#include "wire.h"

#include "radbake.pb-c.h"

#include <assert.h>
#include <inttypes.h>
#include <limits.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- the decoding budget ----------------------------------------------------------- */

typedef struct wire__budget {
    size_t used, limit;
    int over;
} wire__budget_t;

/* Each block carries its size in a header that keeps max_align_t alignment. */
#define WIRE__HDR (sizeof(max_align_t) > sizeof(size_t) ? sizeof(max_align_t) : sizeof(size_t))

static void *wire__alloc(void *ud, size_t n)
{
    wire__budget_t *b = ud;
    if (n > b->limit - b->used) {
        b->over = 1;
        return NULL;
    }
    unsigned char *p = malloc(n + WIRE__HDR);
    if (!p)
        return NULL;
    memcpy(p, &n, sizeof n);
    b->used += n;
    return p + WIRE__HDR;
}

static void wire__free(void *ud, void *ptr)
{
    wire__budget_t *b = ud;
    if (!ptr)
        return;
    unsigned char *p = (unsigned char *)ptr - WIRE__HDR;
    size_t n;
    memcpy(&n, p, sizeof n);
    assert(n <= b->used);
    b->used -= n;
    free(p);
}

/* ---- the Envelope's top level by hand -------------------------------------------------- */

static int wire__varint(const uint8_t *p, size_t len, size_t *i, uint64_t *v)
{
    uint64_t x = 0;
    for (int s = 0; s < 64 && *i < len; s += 7) {
        uint8_t c = p[(*i)++];
        x |= (uint64_t)(c & 0x7f) << s;
        if (!(c & 0x80)) {
            *v = x;
            return 0;
        }
    }
    return -1;
}

static const char *wire__env_field(uint32_t id)
{
    const ProtobufCFieldDescriptor *f = protobuf_c_message_descriptor_get_field(&radbake__envelope__descriptor, id);
    return f ? f->name : "?";
}

/* Each top-level field at most once, at most one body. */
static int wire__scan(const uint8_t *p, size_t len, rb_err_t *err)
{
    uint64_t seen = 0;
    uint32_t body = 0;
    size_t i = 0;
    while (i < len) {
        size_t at = i;
        uint64_t key, n;
        if (wire__varint(p, len, &i, &key) != 0)
            return rb_err_set(err, RB_EPARSE, "Envelope: malformed field key at byte %zu", at);
        uint64_t id = key >> 3;
        switch (key & 7) {
        case 0:
            if (wire__varint(p, len, &i, &n) != 0)
                return rb_err_set(err, RB_EPARSE, "Envelope: malformed varint at byte %zu", at);
            break;
        case 1:
            if (len - i < 8)
                return rb_err_set(err, RB_EPARSE, "Envelope: truncated field at byte %zu", at);
            i += 8;
            break;
        case 2:
            if (wire__varint(p, len, &i, &n) != 0 || n > len - i)
                return rb_err_set(err, RB_EPARSE, "Envelope: field %" PRIu64 " at byte %zu runs past the frame", id,
                                  at);
            i += (size_t)n;
            break;
        case 5:
            if (len - i < 4)
                return rb_err_set(err, RB_EPARSE, "Envelope: truncated field at byte %zu", at);
            i += 4;
            break;
        default:
            return rb_err_set(err, RB_EPARSE, "Envelope: wire type %d at byte %zu", (int)(key & 7), at);
        }
        if (id == 0 || id > 63)
            return rb_err_set(err, RB_EPARSE, "Envelope: unknown field %" PRIu64, id);
        if (seen & (UINT64_C(1) << id))
            return rb_err_set(err, RB_EPARSE, "Envelope: field %s (%" PRIu64 ") appears twice",
                              wire__env_field((uint32_t)id), id);
        seen |= UINT64_C(1) << id;
        if (id != 1) {
            if (body)
                return rb_err_set(err, RB_EPARSE, "Envelope: two bodies (%s and %s)", wire__env_field(body),
                                  wire__env_field((uint32_t)id));
            body = (uint32_t)id;
        }
    }
    return 0;
}

/* The first unknown field in m or below: 0 if none, else its number, with
 * the message's name in *where. */
static uint32_t wire__unknown(const ProtobufCMessage *m, const char **where)
{
    const ProtobufCMessageDescriptor *d = m->descriptor;
    if (m->n_unknown_fields) {
        *where = d->short_name;
        return m->unknown_fields[0].tag;
    }
    for (unsigned i = 0; i < d->n_fields; i++) {
        const ProtobufCFieldDescriptor *f = &d->fields[i];
        if (f->type != PROTOBUF_C_TYPE_MESSAGE)
            continue;
        const char *base = (const char *)m;
        if (f->label == PROTOBUF_C_LABEL_REPEATED) {
            size_t n;
            const ProtobufCMessage *const *arr;
            memcpy(&n, base + f->quantifier_offset, sizeof n);
            memcpy(&arr, base + f->offset, sizeof arr);
            for (size_t k = 0; k < n; k++) {
                uint32_t t = wire__unknown(arr[k], where);
                if (t)
                    return t;
            }
            continue;
        }
        if (f->flags & PROTOBUF_C_FIELD_FLAG_ONEOF) {
            uint32_t which;
            memcpy(&which, base + f->quantifier_offset, sizeof which);
            if (which != f->id)
                continue;
        }
        const ProtobufCMessage *sub;
        memcpy(&sub, base + f->offset, sizeof sub);
        if (sub) {
            uint32_t t = wire__unknown(sub, where);
            if (t)
                return t;
        }
    }
    return 0;
}

/* ---- decoding: protobuf -> C -------------------------------------------------------------- */

static int wire__str_in(char *dst, size_t cap, const char *src, const char *msg, const char *field, rb_err_t *err)
{
    size_t n = src ? strlen(src) : 0;
    if (n >= cap)
        return rb_err_set(err, RB_ELIMIT, "%s.%s: %zu bytes, at most %zu", msg, field, n, cap - 1);
    memcpy(dst, src ? src : "", n + 1);
    return 0;
}

static int wire__int_in(uint64_t v, int *out, const char *msg, const char *field, rb_err_t *err)
{
    if (v > INT_MAX)
        return rb_err_set(err, RB_EINVAL, "%s.%s=%" PRIu64 " out of range", msg, field, v);
    *out = (int)v;
    return 0;
}

static int wire__bytes_in(ProtobufCBinaryData b, uint8_t **data, size_t *len)
{
    *len = b.len;
    *data = NULL;
    if (b.len) {
        *data = rb_malloc(b.len);
        memcpy(*data, b.data, b.len);
    }
    return 0;
}

/* A delta-coded list into absolute indices (*out malloc'd). Indices past
 * INT_MAX are refused here; the range against the job is wire_check's. */
static int wire__undelta(const uint32_t *g, size_t n, int **out, int *nout, const char *msg, const char *field,
                         rb_err_t *err)
{
    *out = NULL;
    *nout = 0;
    if (n > INT_MAX)
        return rb_err_set(err, RB_ELIMIT, "%s.%s: %zu entries", msg, field, n);
    int *a = rb_malloc((n ? n : 1) * sizeof *a);
    uint64_t v = 0;
    for (size_t i = 0; i < n; i++) {
        v += g[i];
        if (v > INT_MAX) {
            free(a);
            return rb_err_set(err, RB_EINVAL, "%s.%s[%zu]=%" PRIu64 " out of range (at most %d)", msg, field, i, v,
                              INT_MAX);
        }
        a[i] = (int)v;
    }
    *out = a;
    *nout = (int)n;
    return 0;
}

/* The same into uint32 values (LightWork.parts), each at most UINT32_MAX;
 * the bounds against the plan are wire_check's. */
static int wire__undelta_u32(const uint32_t *g, size_t n, uint32_t **out, int *nout, const char *msg,
                             const char *field, rb_err_t *err)
{
    *out = NULL;
    *nout = 0;
    if (n > INT_MAX)
        return rb_err_set(err, RB_ELIMIT, "%s.%s: %zu entries", msg, field, n);
    uint32_t *a = rb_malloc((n ? n : 1) * sizeof *a);
    uint64_t v = 0;
    for (size_t i = 0; i < n; i++) {
        v += g[i];
        if (v > UINT32_MAX) {
            free(a);
            return rb_err_set(err, RB_EINVAL, "%s.%s[%zu]=%" PRIu64 " out of range", msg, field, i, v);
        }
        a[i] = (uint32_t)v;
    }
    *out = a;
    *nout = (int)n;
    return 0;
}

static int64_t wire__u2i(uint64_t u)
{
    return u <= (uint64_t)INT64_MAX ? (int64_t)u : -(int64_t)(~u) - 1;
}

/* IterationResult.coding 1's prediction of channel c (1 g, 2 b) of
 * receiver i of acc (3 values a receiver) from its r and the previous
 * receiver's: r x c / r truncated, mod 2^64, or r where there is no ratio
 * to go by (the first receiver, or an r of 0 before). The encoder and the
 * decoder call it on the same values (the decoder's own, decoded). Any
 * int64 inputs are defined: the product fits 127 bits, and the quotient
 * is reduced mod 2^64 as unsigned, so a peer's garbage decodes to
 * garbage, never to undefined behaviour (the values' bounds are checked
 * after). */
static uint64_t wire__predict(const int64_t *acc, size_t i, int c)
{
    int64_t r = acc[3 * i];
    if (i == 0 || acc[3 * (i - 1)] == 0)
        return (uint64_t)r;
    __int128 q = (__int128)r * (__int128)acc[3 * (i - 1) + (size_t)c] / (__int128)acc[3 * (i - 1)];
    return (uint64_t)(unsigned __int128)q;
}

static int wire__params_in(const Radbake__BakeParams *p, wire_params_t *o, const char *msg, rb_err_t *err)
{
    if (!p)
        return rb_err_set(err, RB_EINVAL, "%s.params missing", msg);
    int rc;
    o->ff = (rad_ff_t)p->form_factor;
    o->clamp = (rad_clamp_t)p->clamp;
    if ((rc = wire__int_in(p->vis_rays, &o->vis_rays, msg, "params.vis_rays", err)) ||
        (rc = wire__int_in(p->shooters_per_leaf, &o->shooters_per_leaf, msg, "params.shooters_per_leaf", err)) ||
        (rc = wire__int_in(p->max_iterations, &o->max_iterations, msg, "params.max_iterations", err)))
        return rc;
    o->shooters_per_leaf = wire_shooters_to_rad(o->shooters_per_leaf);
    if ((rc = wire__str_in(o->materials, sizeof o->materials, p->materials, msg, "params.materials", err)))
        return rc;
    o->entities = p->entities ? 1 : 0;
    o->allow_leak = p->allow_leak ? 1 : 0;
    if ((rc = wire__int_in(p->patch_adapt, &o->patch_adapt, msg, "params.patch_adapt", err)))
        return rc;
    o->trace = (int)p->trace;
    o->exposure = p->exposure;
    o->lighting = (int)p->lighting;
    o->lightmap = (int)p->lightmap;
    if ((rc = wire__int_in(p->extra, &o->extra, msg, "params.extra", err)) ||
        (rc = wire__int_in(p->gather, &o->gather, msg, "params.gather", err)))
        return rc;
    o->no_gather = p->no_gather ? 1 : 0;
    if (p->n_camera != 0 && p->n_camera != 7)
        return rb_err_set(err, RB_EINVAL, "%s.params.camera: %zu numbers, want 0 or 7", msg, p->n_camera);
    o->has_camera = p->n_camera == 7;
    for (size_t i = 0; i < p->n_camera; i++)
        o->camera[i] = p->camera[i];
    if ((rc = wire__int_in(p->width, &o->width, msg, "params.width", err)) ||
        (rc = wire__int_in(p->height, &o->height, msg, "params.height", err)))
        return rc;
    o->threshold = p->threshold;
    o->no_pvs = p->no_pvs ? 1 : 0;
    o->seed = p->seed;
    o->patch_size = p->patch_size;
    o->luxel_size = p->luxel_size;
    o->level = (job_level_opts_t){.physical = p->physical ? 1 : 0, .bounce_scale = p->bounce_scale,
                                  .dirt = p->dirt ? 1 : 0, .dirt_depth = p->dirt_depth,
                                  .dirt_scale = p->dirt_scale, .dirt_gain = p->dirt_gain,
                                  .dirt_angle = p->dirt_angle};
    o->minlight = p->minlight;
    o->bspx = p->bspx ? 1 : 0;
    o->no_lit = p->no_lit ? 1 : 0;
    o->prepare_timeout = p->prepare_timeout;
    o->prepare_memory = p->prepare_memory;
    o->vis_adapt = p->vis_adapt;
    o->overshoot = p->overshoot ? 1 : 0;
    return 0;
}

static int wire__job_info_in(const Radbake__JobInfo *j, wire_job_info_t *o, const char *msg, rb_err_t *err)
{
    int rc;
    o->job_id = j->job_id;
    o->state = (wire_job_state_t)j->state;
    if ((rc = wire__str_in(o->scene_name, sizeof o->scene_name, j->scene_name, msg, "scene_name", err)) ||
        (rc = wire__int_in(j->iteration, &o->iteration, msg, "iteration", err)) ||
        (rc = wire__int_in(j->patches, &o->patches, msg, "patches", err)) ||
        (rc = wire__int_in(j->workers, &o->workers, msg, "workers", err)) ||
        (rc = wire__str_in(o->text, sizeof o->text, j->text, msg, "text", err)))
        return rc;
    o->residual = j->residual;
    o->rays = j->rays;
    o->submitted_unix = j->submitted_unix;
    o->threshold = j->threshold;
    return 0;
}

/* An Iterate's share and tree fields. The key travels exactly when the
 * share is a tree node (like Challenge.kx with a token): a key beside
 * tree = false would be one the receiver ignores, so it is refused. */
static int wire__tree_in(const Radbake__Iterate *it, wire_iterate_t *o, rb_err_t *err)
{
    int rc;
    o->tree = it->tree ? 1 : 0;
    if ((rc = wire__int_in(it->share, &o->share, "Iterate", "share", err)) ||
        (rc = wire__str_in(o->parent, sizeof o->parent, it->parent, "Iterate", "parent", err)) ||
        (rc = wire__int_in(it->parent_share, &o->parent_share, "Iterate", "parent_share", err)) ||
        (rc = wire__int_in(it->wait_ms, &o->wait_ms, "Iterate", "wait_ms", err)) ||
        (rc = wire__int_in(it->parent_wait_ms, &o->parent_wait_ms, "Iterate", "parent_wait_ms", err)))
        return rc;
    /* A node has at most WIRE_MAX_CHILDREN: say so before copying more. */
    if (it->n_children > WIRE_MAX_CHILDREN)
        return rb_err_set(err, RB_ELIMIT, "Iterate.children: %zu, at most %d", it->n_children, WIRE_MAX_CHILDREN);
    if ((rc = wire__undelta(it->children, it->n_children, &o->children, &o->nchildren, "Iterate", "children", err)))
        return rc;
    size_t want = o->tree ? WIRE_TREE_KEY_BYTES : 0;
    if (it->tree_key.len != want)
        return rb_err_set(err, RB_EINVAL, "Iterate.tree_key: %zu bytes, want %zu with tree=%d", it->tree_key.len, want,
                          o->tree);
    if (o->tree)
        memcpy(o->tree_key, it->tree_key.data, WIRE_TREE_KEY_BYTES);
    return 0;
}

/* The body of env into m (m zeroed, m->type set first so that a failure
 * half-way can be cleared). */
static int wire__body_in(const Radbake__Envelope *env, wire_msg_t *m, rb_err_t *err)
{
    int rc;
    switch (env->body_case) {
    case RADBAKE__ENVELOPE__BODY_HELLO: {
        const Radbake__Hello *h = env->hello;
        m->type = WIRE_HELLO;
        m->hello.role = (wire_role_t)h->role;
        if ((rc = wire__str_in(m->hello.name, sizeof m->hello.name, h->name, "Hello", "name", err)) ||
            (rc = wire__str_in(m->hello.software, sizeof m->hello.software, h->software, "Hello", "software", err)) ||
            (rc = wire__int_in(h->threads, &m->hello.threads, "Hello", "threads", err)) ||
            (rc = wire__int_in(h->peer_port, &m->hello.peer_port, "Hello", "peer_port", err)))
            return rc;
        if (h->kx.len != WIRE_KX_BYTES)
            return rb_err_set(err, RB_EINVAL, "Hello.kx: %zu bytes, want %d", h->kx.len, WIRE_KX_BYTES);
        memcpy(m->hello.kx, h->kx.data, WIRE_KX_BYTES);
        return 0;
    }
    case RADBAKE__ENVELOPE__BODY_CHALLENGE:
        m->type = WIRE_CHALLENGE;
        if (env->challenge->nonce.len != WIRE_NONCE_BYTES)
            return rb_err_set(err, RB_EINVAL, "Challenge.nonce: %zu bytes, want %d", env->challenge->nonce.len,
                              WIRE_NONCE_BYTES);
        memcpy(m->challenge.nonce, env->challenge->nonce.data, WIRE_NONCE_BYTES);
        m->challenge.token_required = env->challenge->token_required ? 1 : 0;
        /* The server's key exchange value comes exactly when a token is. */
        if (env->challenge->kx.len != (m->challenge.token_required ? WIRE_KX_BYTES : 0))
            return rb_err_set(err, RB_EINVAL, "Challenge.kx: %zu bytes, want %d with token_required=%d",
                              env->challenge->kx.len, m->challenge.token_required ? WIRE_KX_BYTES : 0,
                              m->challenge.token_required);
        if (m->challenge.token_required)
            memcpy(m->challenge.kx, env->challenge->kx.data, WIRE_KX_BYTES);
        return 0;
    case RADBAKE__ENVELOPE__BODY_AUTH:
        m->type = WIRE_AUTH;
        if (env->auth->mac.len != 0 && env->auth->mac.len != WIRE_MAC_BYTES)
            return rb_err_set(err, RB_EINVAL, "Auth.mac: %zu bytes, want %d or none", env->auth->mac.len,
                              WIRE_MAC_BYTES);
        m->auth.has_mac = env->auth->mac.len != 0;
        if (m->auth.has_mac)
            memcpy(m->auth.mac, env->auth->mac.data, WIRE_MAC_BYTES);
        return 0;
    case RADBAKE__ENVELOPE__BODY_WELCOME:
        m->type = WIRE_WELCOME;
        m->welcome.session = env->welcome->session;
        m->welcome.heartbeat_ms = env->welcome->heartbeat_ms;
        m->welcome.max_frame = env->welcome->max_frame;
        return wire__str_in(m->welcome.software, sizeof m->welcome.software, env->welcome->software, "Welcome",
                            "software", err);
    case RADBAKE__ENVELOPE__BODY_ERROR:
        m->type = WIRE_ERROR;
        m->error.code = (wire_code_t)env->error->code;
        m->error.job_id = env->error->job_id;
        return wire__str_in(m->error.text, sizeof m->error.text, env->error->text, "Error", "text", err);
    case RADBAKE__ENVELOPE__BODY_HEARTBEAT:
        m->type = WIRE_HEARTBEAT;
        m->heartbeat.seq = env->heartbeat->seq;
        return 0;
    case RADBAKE__ENVELOPE__BODY_SUBMIT: {
        const Radbake__Submit *s = env->submit;
        wire_submit_t *o = &m->submit;
        m->type = WIRE_SUBMIT;
        o->format = (wire_format_t)s->format;
        if ((rc = wire__str_in(o->scene_name, sizeof o->scene_name, s->scene_name, "Submit", "scene_name", err)))
            return rc;
        if (s->n_extra_files > WIRE_MAX_EXTRA_FILES)
            return rb_err_set(err, RB_ELIMIT, "Submit.extra_files: %zu, at most %d", s->n_extra_files,
                              WIRE_MAX_EXTRA_FILES);
        if (s->n_lights > WIRE_MAX_LIGHTS)
            return rb_err_set(err, RB_ELIMIT, "Submit.lights: %zu, at most %d", s->n_lights, WIRE_MAX_LIGHTS);
        if ((rc = wire__params_in(s->params, &o->params, "Submit", err)))
            return rc;
        wire__bytes_in(s->scene, &o->scene, &o->scene_len);
        o->extra = rb_calloc(s->n_extra_files ? s->n_extra_files : 1, sizeof *o->extra);
        for (size_t i = 0; i < s->n_extra_files; i++) {
            char field[64];
            snprintf(field, sizeof field, "extra_files[%zu].name", i);
            if ((rc = wire__str_in(o->extra[i].name, sizeof o->extra[i].name, s->extra_files[i]->name, "Submit",
                                   field, err)))
                return rc;
            wire__bytes_in(s->extra_files[i]->data, &o->extra[i].data, &o->extra[i].len);
            o->nextra = (int)i + 1;
        }
        o->lights = rb_calloc(s->n_lights ? s->n_lights : 1, sizeof *o->lights);
        for (size_t i = 0; i < s->n_lights; i++) {
            const Radbake__Light *l = s->lights[i];
            o->lights[i].pos = v3(l->x, l->y, l->z);
            o->lights[i].intensity = v3(l->r, l->g, l->b);
        }
        o->nlights = (int)s->n_lights;
        return 0;
    }
    case RADBAKE__ENVELOPE__BODY_STATUS:
        m->type = WIRE_STATUS;
        m->job_id = env->status->job_id;
        return 0;
    case RADBAKE__ENVELOPE__BODY_STOP:
        m->type = WIRE_STOP;
        m->job_id = env->stop->job_id;
        return 0;
    case RADBAKE__ENVELOPE__BODY_CANCEL:
        m->type = WIRE_CANCEL;
        m->job_id = env->cancel->job_id;
        return 0;
    case RADBAKE__ENVELOPE__BODY_DELETE:
        m->type = WIRE_DELETE;
        m->job_id = env->delete_->job_id;
        return 0;
    case RADBAKE__ENVELOPE__BODY_RESUME:
        m->type = WIRE_RESUME;
        m->job_id = env->resume->job_id;
        m->ref_threshold = env->resume->threshold;
        return wire__int_in(env->resume->max_iterations, &m->ref_max_iterations, "Resume", "max_iterations", err);
    case RADBAKE__ENVELOPE__BODY_READY:
        m->type = WIRE_READY;
        m->job_id = env->ready->job_id;
        return 0;
    case RADBAKE__ENVELOPE__BODY_RELEASE:
        m->type = WIRE_RELEASE;
        m->job_id = env->release->job_id;
        return 0;
    case RADBAKE__ENVELOPE__BODY_LIST:
        m->type = WIRE_LIST;
        return 0;
    case RADBAKE__ENVELOPE__BODY_WORKERS:
        m->type = WIRE_WORKERS;
        return 0;
    case RADBAKE__ENVELOPE__BODY_FETCH:
        m->type = WIRE_FETCH;
        m->fetch.job_id = env->fetch->job_id;
        return wire__str_in(m->fetch.file, sizeof m->fetch.file, env->fetch->file, "Fetch", "file", err);
    case RADBAKE__ENVELOPE__BODY_JOB_INFO:
        m->type = WIRE_JOB_INFO;
        return wire__job_info_in(env->job_info, &m->job_info, "JobInfo", err);
    case RADBAKE__ENVELOPE__BODY_JOB_LIST: {
        const Radbake__JobList *l = env->job_list;
        m->type = WIRE_JOB_LIST;
        if (l->n_jobs > WIRE_MAX_LIST)
            return rb_err_set(err, RB_ELIMIT, "JobList.jobs: %zu, at most %d", l->n_jobs, WIRE_MAX_LIST);
        m->job_list.jobs = rb_calloc(l->n_jobs ? l->n_jobs : 1, sizeof *m->job_list.jobs);
        m->job_list.n = (int)l->n_jobs;
        for (size_t i = 0; i < l->n_jobs; i++) {
            char msg[48];
            snprintf(msg, sizeof msg, "JobList.jobs[%zu]", i);
            if ((rc = wire__job_info_in(l->jobs[i], &m->job_list.jobs[i], msg, err)))
                return rc;
        }
        return 0;
    }
    case RADBAKE__ENVELOPE__BODY_WORKER_LIST: {
        const Radbake__WorkerList *l = env->worker_list;
        m->type = WIRE_WORKER_LIST;
        if (l->n_workers > WIRE_MAX_LIST)
            return rb_err_set(err, RB_ELIMIT, "WorkerList.workers: %zu, at most %d", l->n_workers, WIRE_MAX_LIST);
        m->worker_list.workers = rb_calloc(l->n_workers ? l->n_workers : 1, sizeof *m->worker_list.workers);
        m->worker_list.n = (int)l->n_workers;
        for (size_t i = 0; i < l->n_workers; i++) {
            const Radbake__WorkerInfo *w = l->workers[i];
            wire_worker_info_t *o = &m->worker_list.workers[i];
            char msg[64];
            snprintf(msg, sizeof msg, "WorkerList.workers[%zu]", i);
            o->state = (wire_worker_state_t)w->state;
            o->job_id = w->job_id;
            o->session = w->session;
            if ((rc = wire__str_in(o->name, sizeof o->name, w->name, msg, "name", err)) ||
                (rc = wire__int_in(w->threads, &o->threads, msg, "threads", err)))
                return rc;
        }
        return 0;
    }
    case RADBAKE__ENVELOPE__BODY_FETCH_CHUNK: {
        const Radbake__FetchChunk *f = env->fetch_chunk;
        wire_fetch_chunk_t *o = &m->fetch_chunk;
        m->type = WIRE_FETCH_CHUNK;
        o->job_id = f->job_id;
        o->offset = f->offset;
        o->total_size = f->total_size;
        o->eof = f->eof ? 1 : 0;
        o->done = f->done ? 1 : 0;
        if ((rc = wire__str_in(o->file, sizeof o->file, f->file, "FetchChunk", "file", err)))
            return rc;
        wire__bytes_in(f->data, &o->data, &o->len);
        return 0;
    }
    case RADBAKE__ENVELOPE__BODY_ASSIGN: {
        const Radbake__Assign *a = env->assign;
        wire_assign_t *o = &m->assign;
        m->type = WIRE_ASSIGN;
        o->job_id = a->job_id;
        if ((rc = wire__int_in(a->npatches, &o->dims.npatches, "Assign", "npatches", err)) ||
            (rc = wire__int_in(a->nleaves, &o->dims.nleaves, "Assign", "nleaves", err)) ||
            (rc = wire__int_in(a->nlights, &o->dims.nlights, "Assign", "nlights", err)) ||
            (rc = wire__params_in(a->params, &o->params, "Assign", err)) ||
            (rc = wire__undelta(a->leaves, a->n_leaves, &o->leaves, &o->nleaves, "Assign", "leaves", err)) ||
            (rc = wire__undelta(a->lights, a->n_lights, &o->lights, &o->nlights, "Assign", "lights", err)))
            return rc;
        wire__bytes_in(a->geometry, &o->geometry, &o->geometry_len);
        wire__bytes_in(a->pvs, &o->pvs, &o->pvs_len);
        return 0;
    }
    case RADBAKE__ENVELOPE__BODY_ITERATE: {
        const Radbake__Iterate *it = env->iterate;
        wire_iterate_t *o = &m->iterate;
        m->type = WIRE_ITERATE;
        o->job_id = it->job_id;
        o->exp = it->exp;
        if ((rc = wire__int_in(it->iteration, &o->iteration, "Iterate", "iteration", err)))
            return rc;
        if (it->n_unshot != 3 * it->n_changed)
            return rb_err_set(err, RB_EINVAL, "Iterate.unshot: %zu values for %zu changed patches (want 3 each)",
                              it->n_unshot, it->n_changed);
        if ((rc = wire__undelta(it->shooters, it->n_shooters, &o->shooters, &o->nshooters, "Iterate", "shooters",
                                err)) ||
            (rc = wire__undelta(it->light_shooters, it->n_light_shooters, &o->light_shooters, &o->nlight_shooters,
                                "Iterate", "light_shooters", err)) ||
            (rc = wire__undelta(it->changed, it->n_changed, &o->changed, &o->nchanged, "Iterate", "changed", err)))
            return rc;
        o->unshot = rb_malloc((it->n_changed ? it->n_changed : 1) * sizeof *o->unshot);
        for (size_t i = 0; i < it->n_changed; i++)
            o->unshot[i] = v3(it->unshot[3 * i], it->unshot[3 * i + 1], it->unshot[3 * i + 2]);
        if (it->n_ambient != 0 && it->n_ambient != 3)
            return rb_err_set(err, RB_EINVAL, "Iterate.ambient: %zu values (want 3, or none)", it->n_ambient);
        o->has_ambient = it->n_ambient == 3;
        o->ambient = o->has_ambient ? v3(it->ambient[0], it->ambient[1], it->ambient[2]) : v3(0, 0, 0);
        return wire__tree_in(it, o, err);
    }
    case RADBAKE__ENVELOPE__BODY_RESULT: {
        const Radbake__IterationResult *r = env->result;
        wire_result_t *o = &m->result;
        m->type = WIRE_RESULT;
        o->job_id = r->job_id;
        o->exp = r->exp;
        o->rays = r->rays;
        if ((rc = wire__int_in(r->iteration, &o->iteration, "IterationResult", "iteration", err)))
            return rc;
        if (r->n_r != r->n_receivers || r->n_g != r->n_receivers || r->n_b != r->n_receivers)
            return rb_err_set(err, RB_EINVAL, "IterationResult: %zu receivers but %zu r, %zu g, %zu b values",
                              r->n_receivers, r->n_r, r->n_g, r->n_b);
        if ((rc = wire__undelta(r->shooters, r->n_shooters, &o->shooters, &o->nshooters, "IterationResult",
                                "shooters", err)) ||
            (rc = wire__undelta(r->light_shooters, r->n_light_shooters, &o->light_shooters, &o->nlight_shooters,
                                "IterationResult", "light_shooters", err)) ||
            (rc = wire__undelta(r->receivers, r->n_receivers, &o->receivers, &o->nreceivers, "IterationResult",
                                "receivers", err)) ||
            (rc = wire__undelta(r->shares, r->n_shares, &o->shares, &o->nshares, "IterationResult", "shares", err)))
            return rc;
        o->peer_bytes = r->peer_bytes;
        if (r->coding > WIRE_CODING_RATIO)
            return rb_err_set(err, RB_EINVAL, "IterationResult.coding=%u: want 0 or 1", r->coding);
        o->acc = rb_malloc((r->n_receivers ? r->n_receivers : 1) * 3 * sizeof *o->acc);
        uint64_t prev[3] = {0, 0, 0};
        const int64_t *ch[3] = {r->r, r->g, r->b};
        for (size_t i = 0; i < r->n_receivers; i++)
            for (int c = 0; c < 3; c++) {
                uint64_t u;
                if (c == 0 || r->coding == WIRE_CODING_NEIGHBOUR)
                    u = prev[c] += (uint64_t)ch[c][i]; /* mod 2^64, the encoder's inverse */
                else /* from this receiver's r, decoded just before, and the receiver before */
                    u = wire__predict(o->acc, i, c) + (uint64_t)ch[c][i];
                o->acc[3 * i + (size_t)c] = wire__u2i(u);
            }
        return 0;
    }
    case RADBAKE__ENVELOPE__BODY_PARTIAL: {
        const Radbake__Partial *p = env->partial;
        wire_partial_t *o = &m->partial;
        m->type = WIRE_PARTIAL;
        o->job_id = p->job_id;
        if ((rc = wire__int_in(p->iteration, &o->iteration, "Partial", "iteration", err)) ||
            (rc = wire__int_in(p->share, &o->share, "Partial", "share", err)) ||
            (rc = wire__int_in(p->parent_share, &o->parent_share, "Partial", "parent_share", err)))
            return rc;
        return wire__bytes_in(p->sealed, &o->sealed, &o->nsealed);
    }
    case RADBAKE__ENVELOPE__BODY_PARTIAL_TAKEN: {
        const Radbake__PartialTaken *p = env->partial_taken;
        m->type = WIRE_PARTIAL_TAKEN;
        m->partial_taken.job_id = p->job_id;
        if ((rc = wire__int_in(p->iteration, &m->partial_taken.iteration, "PartialTaken", "iteration", err)))
            return rc;
        return wire__int_in(p->share, &m->partial_taken.share, "PartialTaken", "share", err);
    }
    case RADBAKE__ENVELOPE__BODY_LIGHT_WORK: {
        const Radbake__LightWork *l = env->light_work;
        wire_light_work_t *o = &m->light_work;
        m->type = WIRE_LIGHT_WORK;
        o->job_id = l->job_id;
        o->nparts = l->nparts;
        /* a LightWork names at most every part of a plan: say so before copying more */
        if (l->n_parts > BAKE_LIGHT_MAX_PARTS)
            return rb_err_set(err, RB_ELIMIT, "LightWork.parts: %zu entries, at most %d", l->n_parts,
                              BAKE_LIGHT_MAX_PARTS);
        if ((rc = wire__undelta_u32(l->parts, l->n_parts, &o->parts, &o->nsent, "LightWork", "parts", err)))
            return rc;
        return wire__bytes_in(l->radiance, &o->radiance, &o->radiance_len);
    }
    case RADBAKE__ENVELOPE__BODY_LIGHT_RESULT: {
        const Radbake__LightResult *l = env->light_result;
        wire_light_result_t *o = &m->light_result;
        m->type = WIRE_LIGHT_RESULT;
        o->job_id = l->job_id;
        o->part = l->part;
        o->seconds = l->seconds;
        return wire__bytes_in(l->charts, &o->charts, &o->charts_len);
    }
    case RADBAKE__ENVELOPE__BODY__NOT_SET:
    default:
        return rb_err_set(err, RB_EPARSE, "Envelope: no body");
    }
}

int wire_decode(const uint8_t *payload, size_t len, uint64_t frame_no, const wire_dims_t *dims, wire_msg_t *out,
                rb_err_t *err)
{
    memset(out, 0, sizeof *out);
    rb_err_t e;
    int rc = wire__scan(payload, len, &e);
    if (rc != 0)
        return rb_err_set(err, rc, "frame %" PRIu64 ": %s", frame_no, e.msg);
    wire__budget_t budget = {0, 16 * (size_t)len + (64u << 10), 0};
    ProtobufCAllocator alloc = {wire__alloc, wire__free, &budget};
    Radbake__Envelope *env = radbake__envelope__unpack(&alloc, len, payload);
    if (!env) {
        if (budget.over)
            return rb_err_set(err, RB_ELIMIT, "frame %" PRIu64 ": decoding needs more than %zu bytes (16 x the frame)",
                              frame_no, budget.limit);
        return rb_err_set(err, RB_EPARSE, "frame %" PRIu64 ": malformed protobuf (%zu bytes)", frame_no, len);
    }
    const char *where = "?";
    uint32_t unknown;
    if (env->version != WIRE_VERSION)
        rc = rb_err_set(&e, RB_EINVAL, "protocol version %u, this peer speaks version %d (run the same radbake release on both sides)",
                        env->version, WIRE_VERSION);
    else if ((unknown = wire__unknown(&env->base, &where)) != 0)
        rc = rb_err_set(&e, RB_EPARSE, "%s: unknown field %u", where, unknown);
    else if (env->body_case == RADBAKE__ENVELOPE__BODY__NOT_SET)
        rc = rb_err_set(&e, RB_EPARSE, "Envelope: no body");
    else if ((rc = wire__body_in(env, out, &e)) == 0)
        rc = wire_check(out, dims, &e);
    radbake__envelope__free_unpacked(env, &alloc);
    assert(budget.used == 0);
    if (rc != 0) {
        wire_msg_clear(out);
        return rb_err_set(err, rc, "frame %" PRIu64 ": %s", frame_no, e.msg);
    }
    return 0;
}

/* ---- encoding: C -> protobuf ----------------------------------------------------------------- */

/* Temporary arrays of one encode, freed together. */
typedef struct wire__scratch {
    void *p[24];
    int n;
} wire__scratch_t;

static void *wire__tmp(wire__scratch_t *s, size_t bytes)
{
    assert(s->n < (int)RB_COUNTOF(s->p));
    return s->p[s->n++] = rb_malloc(bytes ? bytes : 1);
}

static void wire__scratch_free(wire__scratch_t *s)
{
    for (int i = 0; i < s->n; i++)
        free(s->p[i]);
    s->n = 0;
}

/* Strictly increasing a[0..n) (wire_check has seen it) as gaps. */
static uint32_t *wire__gaps(wire__scratch_t *s, const int *a, int n)
{
    uint32_t *g = wire__tmp(s, (size_t)n * sizeof *g);
    for (int i = 0; i < n; i++)
        g[i] = (uint32_t)(a[i] - (i ? a[i - 1] : 0));
    return g;
}

static ProtobufCBinaryData wire__bin(const uint8_t *data, size_t len)
{
    ProtobufCBinaryData b = {len, (uint8_t *)data};
    return b;
}

static void wire__params_out(const wire_params_t *p, Radbake__BakeParams *o)
{
    radbake__bake_params__init(o);
    o->form_factor = (Radbake__BakeParams__FormFactor)p->ff;
    o->vis_rays = (uint32_t)p->vis_rays;
    o->shooters_per_leaf = wire_shooters_to_wire(p->shooters_per_leaf);
    o->max_iterations = (uint32_t)p->max_iterations;
    o->threshold = p->threshold;
    o->clamp = (Radbake__BakeParams__Clamp)p->clamp;
    o->no_pvs = p->no_pvs ? 1 : 0;
    o->seed = p->seed;
    o->patch_size = p->patch_size;
    o->luxel_size = p->luxel_size;
    o->materials = (char *)p->materials;
    o->entities = p->entities ? 1 : 0;
    o->allow_leak = p->allow_leak ? 1 : 0;
    o->patch_adapt = (uint32_t)p->patch_adapt;
    o->trace = (Radbake__BakeParams__Trace)p->trace;
    o->exposure = p->exposure;
    o->lighting = (Radbake__BakeParams__Lighting)p->lighting;
    o->lightmap = (Radbake__BakeParams__Lightmap)p->lightmap;
    o->extra = (uint32_t)p->extra;
    o->gather = (uint32_t)p->gather;
    o->no_gather = p->no_gather != 0;
    o->n_camera = p->has_camera ? 7 : 0;
    o->camera = (double *)p->camera;
    o->width = (uint32_t)p->width;
    o->height = (uint32_t)p->height;
    o->physical = p->level.physical != 0;
    o->bounce_scale = p->level.bounce_scale;
    o->dirt = p->level.dirt != 0;
    o->dirt_depth = p->level.dirt_depth;
    o->dirt_scale = p->level.dirt_scale;
    o->dirt_gain = p->level.dirt_gain;
    o->dirt_angle = p->level.dirt_angle;
    o->minlight = p->minlight;
    o->bspx = p->bspx != 0;
    o->no_lit = p->no_lit != 0;
    o->prepare_timeout = p->prepare_timeout;
    o->vis_adapt = p->vis_adapt;
    o->overshoot = p->overshoot != 0;
    o->prepare_memory = p->prepare_memory;
}

static void wire__job_info_out(const wire_job_info_t *j, Radbake__JobInfo *o)
{
    radbake__job_info__init(o);
    o->job_id = j->job_id;
    o->state = (Radbake__JobInfo__State)j->state;
    o->scene_name = (char *)j->scene_name;
    o->iteration = (uint32_t)j->iteration;
    o->residual = j->residual;
    o->patches = (uint32_t)j->patches;
    o->workers = (uint32_t)j->workers;
    o->rays = j->rays;
    o->submitted_unix = j->submitted_unix;
    o->threshold = j->threshold;
    o->text = (char *)j->text;
}

/* Every sub-message an Envelope can point to, for one encode. */
typedef union wire__body {
    Radbake__Hello hello;
    Radbake__Challenge challenge;
    Radbake__Auth auth;
    Radbake__Welcome welcome;
    Radbake__Error error;
    Radbake__Heartbeat heartbeat;
    Radbake__JobRef ref;
    Radbake__ListJobs list;
    Radbake__ListWorkers workers;
    Radbake__Fetch fetch;
    Radbake__JobInfo job_info;
    Radbake__JobList job_list;
    Radbake__WorkerList worker_list;
    Radbake__FetchChunk fetch_chunk;
    struct {
        Radbake__Submit s;
        Radbake__BakeParams params;
    } submit;
    struct {
        Radbake__Assign a;
        Radbake__BakeParams params;
    } assign;
    Radbake__Iterate iterate;
    Radbake__IterationResult result;
    Radbake__Partial partial;
    Radbake__PartialTaken partial_taken;
    Radbake__LightWork light_work;
    Radbake__LightResult light_result;
} wire__body_t;

/* Point env at m's content (borrowed: m and s must outlive the pack). */
static void wire__env_out(const wire_msg_t *m, Radbake__Envelope *env, wire__body_t *b, wire__scratch_t *s)
{
    radbake__envelope__init(env);
    env->version = WIRE_VERSION;
    switch (m->type) {
    case WIRE_HELLO:
        radbake__hello__init(&b->hello);
        b->hello.role = (Radbake__Hello__Role)m->hello.role;
        b->hello.name = (char *)m->hello.name;
        b->hello.software = (char *)m->hello.software;
        b->hello.threads = (uint32_t)m->hello.threads;
        b->hello.kx = wire__bin(m->hello.kx, WIRE_KX_BYTES);
        b->hello.peer_port = (uint32_t)m->hello.peer_port;
        env->body_case = RADBAKE__ENVELOPE__BODY_HELLO;
        env->hello = &b->hello;
        break;
    case WIRE_CHALLENGE:
        radbake__challenge__init(&b->challenge);
        b->challenge.nonce = wire__bin(m->challenge.nonce, WIRE_NONCE_BYTES);
        b->challenge.token_required = m->challenge.token_required;
        if (m->challenge.token_required)
            b->challenge.kx = wire__bin(m->challenge.kx, WIRE_KX_BYTES);
        env->body_case = RADBAKE__ENVELOPE__BODY_CHALLENGE;
        env->challenge = &b->challenge;
        break;
    case WIRE_AUTH:
        radbake__auth__init(&b->auth);
        if (m->auth.has_mac)
            b->auth.mac = wire__bin(m->auth.mac, WIRE_MAC_BYTES);
        env->body_case = RADBAKE__ENVELOPE__BODY_AUTH;
        env->auth = &b->auth;
        break;
    case WIRE_WELCOME:
        radbake__welcome__init(&b->welcome);
        b->welcome.session = m->welcome.session;
        b->welcome.software = (char *)m->welcome.software;
        b->welcome.heartbeat_ms = m->welcome.heartbeat_ms;
        b->welcome.max_frame = m->welcome.max_frame;
        env->body_case = RADBAKE__ENVELOPE__BODY_WELCOME;
        env->welcome = &b->welcome;
        break;
    case WIRE_ERROR:
        radbake__error__init(&b->error);
        b->error.code = (Radbake__Error__Code)m->error.code;
        b->error.text = (char *)m->error.text;
        b->error.job_id = m->error.job_id;
        env->body_case = RADBAKE__ENVELOPE__BODY_ERROR;
        env->error = &b->error;
        break;
    case WIRE_HEARTBEAT:
        radbake__heartbeat__init(&b->heartbeat);
        b->heartbeat.seq = m->heartbeat.seq;
        env->body_case = RADBAKE__ENVELOPE__BODY_HEARTBEAT;
        env->heartbeat = &b->heartbeat;
        break;
    case WIRE_SUBMIT: {
        const wire_submit_t *sm = &m->submit;
        Radbake__Submit *o = &b->submit.s;
        radbake__submit__init(o);
        o->scene_name = (char *)sm->scene_name;
        o->format = (Radbake__Submit__Format)sm->format;
        o->scene = wire__bin(sm->scene, sm->scene_len);
        wire__params_out(&sm->params, &b->submit.params);
        o->params = &b->submit.params;
        Radbake__SceneFile *files = wire__tmp(s, (size_t)sm->nextra * sizeof *files);
        o->extra_files = wire__tmp(s, (size_t)sm->nextra * sizeof *o->extra_files);
        for (int i = 0; i < sm->nextra; i++) {
            radbake__scene_file__init(&files[i]);
            files[i].name = (char *)sm->extra[i].name;
            files[i].data = wire__bin(sm->extra[i].data, sm->extra[i].len);
            o->extra_files[i] = &files[i];
        }
        o->n_extra_files = (size_t)sm->nextra;
        Radbake__Light *lights = wire__tmp(s, (size_t)sm->nlights * sizeof *lights);
        o->lights = wire__tmp(s, (size_t)sm->nlights * sizeof *o->lights);
        for (int i = 0; i < sm->nlights; i++) {
            const scene_light_t *l = &sm->lights[i];
            radbake__light__init(&lights[i]);
            lights[i].x = l->pos.x;
            lights[i].y = l->pos.y;
            lights[i].z = l->pos.z;
            lights[i].r = l->intensity.x;
            lights[i].g = l->intensity.y;
            lights[i].b = l->intensity.z;
            o->lights[i] = &lights[i];
        }
        o->n_lights = (size_t)sm->nlights;
        env->body_case = RADBAKE__ENVELOPE__BODY_SUBMIT;
        env->submit = o;
        break;
    }
    case WIRE_STATUS:
    case WIRE_STOP:
    case WIRE_CANCEL:
    case WIRE_DELETE:
    case WIRE_RESUME:
    case WIRE_READY:
    case WIRE_RELEASE:
        radbake__job_ref__init(&b->ref);
        b->ref.job_id = m->job_id;
        if (m->type == WIRE_RESUME) {
            b->ref.threshold = m->ref_threshold;
            b->ref.max_iterations = (uint32_t)m->ref_max_iterations;
        }
        env->body_case = m->type == WIRE_STATUS   ? RADBAKE__ENVELOPE__BODY_STATUS
                         : m->type == WIRE_STOP   ? RADBAKE__ENVELOPE__BODY_STOP
                         : m->type == WIRE_CANCEL ? RADBAKE__ENVELOPE__BODY_CANCEL
                         : m->type == WIRE_DELETE ? RADBAKE__ENVELOPE__BODY_DELETE
                         : m->type == WIRE_RESUME ? RADBAKE__ENVELOPE__BODY_RESUME
                         : m->type == WIRE_READY  ? RADBAKE__ENVELOPE__BODY_READY
                                                  : RADBAKE__ENVELOPE__BODY_RELEASE;
        env->status = &b->ref; /* one union: every JobRef member aliases it */
        break;
    case WIRE_LIST:
        radbake__list_jobs__init(&b->list);
        env->body_case = RADBAKE__ENVELOPE__BODY_LIST;
        env->list = &b->list;
        break;
    case WIRE_WORKERS:
        radbake__list_workers__init(&b->workers);
        env->body_case = RADBAKE__ENVELOPE__BODY_WORKERS;
        env->workers = &b->workers;
        break;
    case WIRE_FETCH:
        radbake__fetch__init(&b->fetch);
        b->fetch.job_id = m->fetch.job_id;
        b->fetch.file = (char *)m->fetch.file;
        env->body_case = RADBAKE__ENVELOPE__BODY_FETCH;
        env->fetch = &b->fetch;
        break;
    case WIRE_JOB_INFO:
        wire__job_info_out(&m->job_info, &b->job_info);
        env->body_case = RADBAKE__ENVELOPE__BODY_JOB_INFO;
        env->job_info = &b->job_info;
        break;
    case WIRE_JOB_LIST: {
        int n = m->job_list.n;
        Radbake__JobInfo *jobs = wire__tmp(s, (size_t)n * sizeof *jobs);
        radbake__job_list__init(&b->job_list);
        b->job_list.jobs = wire__tmp(s, (size_t)n * sizeof *b->job_list.jobs);
        for (int i = 0; i < n; i++) {
            wire__job_info_out(&m->job_list.jobs[i], &jobs[i]);
            b->job_list.jobs[i] = &jobs[i];
        }
        b->job_list.n_jobs = (size_t)n;
        env->body_case = RADBAKE__ENVELOPE__BODY_JOB_LIST;
        env->job_list = &b->job_list;
        break;
    }
    case WIRE_WORKER_LIST: {
        int n = m->worker_list.n;
        Radbake__WorkerInfo *ws = wire__tmp(s, (size_t)n * sizeof *ws);
        radbake__worker_list__init(&b->worker_list);
        b->worker_list.workers = wire__tmp(s, (size_t)n * sizeof *b->worker_list.workers);
        for (int i = 0; i < n; i++) {
            const wire_worker_info_t *w = &m->worker_list.workers[i];
            radbake__worker_info__init(&ws[i]);
            ws[i].name = (char *)w->name;
            ws[i].state = (Radbake__WorkerInfo__State)w->state;
            ws[i].job_id = w->job_id;
            ws[i].threads = (uint32_t)w->threads;
            ws[i].session = w->session;
            b->worker_list.workers[i] = &ws[i];
        }
        b->worker_list.n_workers = (size_t)n;
        env->body_case = RADBAKE__ENVELOPE__BODY_WORKER_LIST;
        env->worker_list = &b->worker_list;
        break;
    }
    case WIRE_FETCH_CHUNK: {
        const wire_fetch_chunk_t *f = &m->fetch_chunk;
        radbake__fetch_chunk__init(&b->fetch_chunk);
        b->fetch_chunk.job_id = f->job_id;
        b->fetch_chunk.file = (char *)f->file;
        b->fetch_chunk.offset = f->offset;
        b->fetch_chunk.total_size = f->total_size;
        b->fetch_chunk.data = wire__bin(f->data, f->len);
        b->fetch_chunk.eof = f->eof;
        b->fetch_chunk.done = f->done;
        env->body_case = RADBAKE__ENVELOPE__BODY_FETCH_CHUNK;
        env->fetch_chunk = &b->fetch_chunk;
        break;
    }
    case WIRE_ASSIGN: {
        const wire_assign_t *a = &m->assign;
        Radbake__Assign *o = &b->assign.a;
        radbake__assign__init(o);
        o->job_id = a->job_id;
        o->npatches = (uint32_t)a->dims.npatches;
        o->nleaves = (uint32_t)a->dims.nleaves;
        o->nlights = (uint32_t)a->dims.nlights;
        o->leaves = wire__gaps(s, a->leaves, a->nleaves);
        o->n_leaves = (size_t)a->nleaves;
        o->lights = wire__gaps(s, a->lights, a->nlights);
        o->n_lights = (size_t)a->nlights;
        wire__params_out(&a->params, &b->assign.params);
        o->params = &b->assign.params;
        o->geometry = wire__bin(a->geometry, a->geometry_len);
        o->pvs = wire__bin(a->pvs, a->pvs_len);
        env->body_case = RADBAKE__ENVELOPE__BODY_ASSIGN;
        env->assign = o;
        break;
    }
    case WIRE_ITERATE: {
        const wire_iterate_t *it = &m->iterate;
        Radbake__Iterate *o = &b->iterate;
        radbake__iterate__init(o);
        o->job_id = it->job_id;
        o->iteration = (uint32_t)it->iteration;
        o->exp = it->exp;
        o->shooters = wire__gaps(s, it->shooters, it->nshooters);
        o->n_shooters = (size_t)it->nshooters;
        o->light_shooters = wire__gaps(s, it->light_shooters, it->nlight_shooters);
        o->n_light_shooters = (size_t)it->nlight_shooters;
        o->changed = wire__gaps(s, it->changed, it->nchanged);
        o->n_changed = (size_t)it->nchanged;
        o->unshot = wire__tmp(s, 3 * (size_t)it->nchanged * sizeof *o->unshot);
        for (int i = 0; i < it->nchanged; i++) {
            o->unshot[3 * i] = it->unshot[i].x;
            o->unshot[3 * i + 1] = it->unshot[i].y;
            o->unshot[3 * i + 2] = it->unshot[i].z;
        }
        o->n_unshot = 3 * (size_t)it->nchanged;
        if (it->has_ambient) {
            o->ambient = wire__tmp(s, 3 * sizeof *o->ambient);
            o->ambient[0] = it->ambient.x, o->ambient[1] = it->ambient.y, o->ambient[2] = it->ambient.z;
            o->n_ambient = 3;
        }
        o->share = (uint32_t)it->share;
        o->tree = it->tree != 0;
        o->parent = (char *)it->parent;
        o->parent_share = (uint32_t)it->parent_share;
        o->children = wire__gaps(s, it->children, it->nchildren);
        o->n_children = (size_t)it->nchildren;
        if (it->tree) /* without a tree the key is all zero (wire_check) and travels as none */
            o->tree_key = wire__bin(it->tree_key, WIRE_TREE_KEY_BYTES);
        o->wait_ms = (uint32_t)it->wait_ms;
        o->parent_wait_ms = (uint32_t)it->parent_wait_ms;
        env->body_case = RADBAKE__ENVELOPE__BODY_ITERATE;
        env->iterate = o;
        break;
    }
    case WIRE_RESULT: {
        const wire_result_t *r = &m->result;
        Radbake__IterationResult *o = &b->result;
        radbake__iteration_result__init(o);
        o->job_id = r->job_id;
        o->iteration = (uint32_t)r->iteration;
        o->exp = r->exp;
        o->shooters = wire__gaps(s, r->shooters, r->nshooters);
        o->n_shooters = (size_t)r->nshooters;
        o->light_shooters = wire__gaps(s, r->light_shooters, r->nlight_shooters);
        o->n_light_shooters = (size_t)r->nlight_shooters;
        o->rays = r->rays;
        o->receivers = wire__gaps(s, r->receivers, r->nreceivers);
        o->n_receivers = (size_t)r->nreceivers;
        int64_t *ch[3];
        for (int c = 0; c < 3; c++)
            ch[c] = wire__tmp(s, (size_t)r->nreceivers * sizeof *ch[c]);
        /* r: each value minus the previous receiver's, mod 2^64; g and b:
         * minus their prediction from r (coding 1, the proto's). */
        uint64_t prev = 0;
        for (int i = 0; i < r->nreceivers; i++) {
            const int64_t *a = r->acc + 3 * (size_t)i;
            ch[0][i] = wire__u2i((uint64_t)a[0] - prev);
            prev = (uint64_t)a[0];
            for (int c = 1; c < 3; c++)
                ch[c][i] = wire__u2i((uint64_t)a[c] - wire__predict(r->acc, (size_t)i, c));
        }
        o->coding = r->nreceivers ? WIRE_CODING_RATIO : 0; /* nothing to say without receivers */
        o->r = ch[0];
        o->g = ch[1];
        o->b = ch[2];
        o->n_r = o->n_g = o->n_b = (size_t)r->nreceivers;
        o->shares = wire__gaps(s, r->shares, r->nshares);
        o->n_shares = (size_t)r->nshares;
        o->peer_bytes = r->peer_bytes;
        env->body_case = RADBAKE__ENVELOPE__BODY_RESULT;
        env->result = o;
        break;
    }
    case WIRE_PARTIAL: {
        const wire_partial_t *p = &m->partial;
        radbake__partial__init(&b->partial);
        b->partial.job_id = p->job_id;
        b->partial.iteration = (uint32_t)p->iteration;
        b->partial.share = (uint32_t)p->share;
        b->partial.parent_share = (uint32_t)p->parent_share;
        b->partial.sealed = wire__bin(p->sealed, p->nsealed);
        env->body_case = RADBAKE__ENVELOPE__BODY_PARTIAL;
        env->partial = &b->partial;
        break;
    }
    case WIRE_PARTIAL_TAKEN:
        radbake__partial_taken__init(&b->partial_taken);
        b->partial_taken.job_id = m->partial_taken.job_id;
        b->partial_taken.iteration = (uint32_t)m->partial_taken.iteration;
        b->partial_taken.share = (uint32_t)m->partial_taken.share;
        env->body_case = RADBAKE__ENVELOPE__BODY_PARTIAL_TAKEN;
        env->partial_taken = &b->partial_taken;
        break;
    case WIRE_LIGHT_WORK: {
        const wire_light_work_t *l = &m->light_work;
        Radbake__LightWork *o = &b->light_work;
        radbake__light_work__init(o);
        o->job_id = l->job_id;
        o->nparts = l->nparts;
        uint32_t *g = wire__tmp(s, (size_t)l->nsent * sizeof *g);
        for (int i = 0; i < l->nsent; i++) /* strictly increasing (wire_check) */
            g[i] = l->parts[i] - (i ? l->parts[i - 1] : 0);
        o->parts = g;
        o->n_parts = (size_t)l->nsent;
        o->radiance = wire__bin(l->radiance, l->radiance_len);
        env->body_case = RADBAKE__ENVELOPE__BODY_LIGHT_WORK;
        env->light_work = o;
        break;
    }
    case WIRE_LIGHT_RESULT: {
        const wire_light_result_t *l = &m->light_result;
        Radbake__LightResult *o = &b->light_result;
        radbake__light_result__init(o);
        o->job_id = l->job_id;
        o->part = l->part;
        o->charts = wire__bin(l->charts, l->charts_len);
        o->seconds = l->seconds;
        env->body_case = RADBAKE__ENVELOPE__BODY_LIGHT_RESULT;
        env->light_result = o;
        break;
    }
    default:
        assert(0 && "wire_check passed an unknown type");
        break;
    }
}

/* Check and size m's frame; on success env points into b and s, which the
 * caller packs and then frees (wire__scratch_free). */
static int wire__prepare(const wire_msg_t *m, const wire_dims_t *dims, uint32_t max_frame, Radbake__Envelope *env,
                         wire__body_t *b, wire__scratch_t *s, size_t *payload, rb_err_t *err)
{
    int rc = wire_check(m, dims, err);
    if (rc != 0)
        return rc;
    if (max_frame == 0)
        max_frame = WIRE_DEFAULT_MAX_FRAME;
    wire__env_out(m, env, b, s);
    *payload = radbake__envelope__get_packed_size(env);
    if (*payload > max_frame) {
        rc = rb_err_set(err, RB_ELIMIT, "%s: %zu bytes, over the %u-byte frame limit", wire_type_name(m->type),
                        *payload, max_frame);
        wire__scratch_free(s);
    }
    return rc;
}

static void wire__put_be32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v >> 24);
    p[1] = (uint8_t)(v >> 16);
    p[2] = (uint8_t)(v >> 8);
    p[3] = (uint8_t)v;
}

static int wire__encode(const wire_msg_t *m, const wire_dims_t *dims, uint32_t max_frame, uint32_t version,
                        wire_buf_t *out, rb_err_t *err)
{
    Radbake__Envelope env;
    wire__body_t b;
    wire__scratch_t s = {{0}, 0};
    size_t n;
    int rc = wire__prepare(m, dims, max_frame, &env, &b, &s, &n, err);
    if (rc != 0)
        return rc;
    env.version = version; /* the same size: a varint of 1 byte either way */
    size_t need = out->len + WIRE_HEADER_BYTES + n;
    if (need > out->cap) {
        size_t cap = out->cap ? out->cap : 256;
        while (cap < need)
            cap *= 2;
        out->data = rb_realloc(out->data, cap);
        out->cap = cap;
    }
    wire__put_be32(out->data + out->len, (uint32_t)n);
    size_t packed = radbake__envelope__pack(&env, out->data + out->len + WIRE_HEADER_BYTES);
    assert(packed == n);
    (void)packed;
    out->len = need;
    wire__scratch_free(&s);
    return 0;
}

int wire_frame_encode(const wire_msg_t *m, const wire_dims_t *dims, uint32_t max_frame, wire_buf_t *out,
                      rb_err_t *err)
{
    return wire__encode(m, dims, max_frame, WIRE_VERSION, out, err);
}

int wire_frame_encode_error(uint32_t version, const wire_msg_t *m, wire_buf_t *out, rb_err_t *err)
{
    if (m->type != WIRE_ERROR || version < 1 || version > 127)
        return rb_err_set(err, RB_EINVAL, "an Error frame of version 1..127 only");
    return wire__encode(m, NULL, 0, version, out, err);
}

uint32_t wire_frame_version(const uint8_t *payload, size_t len)
{
    if (wire__scan(payload, len, NULL) != 0)
        return 0;
    wire__budget_t budget = {0, 16 * (size_t)len + (64u << 10), 0};
    ProtobufCAllocator alloc = {wire__alloc, wire__free, &budget};
    Radbake__Envelope *env = radbake__envelope__unpack(&alloc, len, payload);
    if (!env)
        return 0;
    uint32_t v = env->version;
    radbake__envelope__free_unpacked(env, &alloc);
    return v;
}

int wire_frame_encode_to(const wire_msg_t *m, const wire_dims_t *dims, uint32_t max_frame, uint8_t *buf, size_t cap,
                         size_t *len, rb_err_t *err)
{
    Radbake__Envelope env;
    wire__body_t b;
    wire__scratch_t s = {{0}, 0};
    size_t n;
    int rc = wire__prepare(m, dims, max_frame, &env, &b, &s, &n, err);
    if (rc != 0)
        return rc;
    *len = WIRE_HEADER_BYTES + n;
    if (*len > cap) {
        wire__scratch_free(&s);
        return rb_err_set(err, RB_ELIMIT, "%s: frame of %zu bytes does not fit a %zu-byte buffer",
                          wire_type_name(m->type), *len, cap);
    }
    wire__put_be32(buf, (uint32_t)n);
    size_t packed = radbake__envelope__pack(&env, buf + WIRE_HEADER_BYTES);
    assert(packed == n);
    (void)packed;
    wire__scratch_free(&s);
    return 0;
}

int wire_frame_size(const wire_msg_t *m, const wire_dims_t *dims, uint32_t max_frame, size_t *len, rb_err_t *err)
{
    Radbake__Envelope env;
    wire__body_t b;
    wire__scratch_t s = {{0}, 0};
    size_t n;
    int rc = wire__prepare(m, dims, max_frame, &env, &b, &s, &n, err);
    if (rc != 0)
        return rc;
    *len = WIRE_HEADER_BYTES + n;
    wire__scratch_free(&s);
    return 0;
}

void wire_buf_free(wire_buf_t *b)
{
    if (!b)
        return;
    free(b->data);
    memset(b, 0, sizeof *b);
}

/* ---- the streaming reader ---------------------------------------------------------------- */

/* A buffer larger than this is released between frames, so that one big
 * frame does not pin its size on an idle connection. */
#define WIRE__KEEP (1u << 20)

void wire_reader_init(wire_reader_t *r, uint32_t max_frame)
{
    memset(r, 0, sizeof *r);
    if (max_frame == 0)
        max_frame = WIRE_DEFAULT_MAX_FRAME;
    r->max_frame = RB_MIN(RB_MAX(max_frame, WIRE_MIN_FRAME), WIRE_MAX_FRAME_LIMIT);
}

void wire_reader_free(wire_reader_t *r)
{
    if (!r)
        return;
    free(r->buf);
    r->buf = NULL;
    r->cap = r->len = 0;
}

int wire_reader_feed(wire_reader_t *r, const void *data, size_t n, size_t *used, rb_err_t *err)
{
    const uint8_t *p = data;
    size_t i = 0;
    *used = 0;
    if (r->failed)
        return rb_err_set(err, RB_EPARSE, "frame %" PRIu64 ": the stream already failed", r->frames + 1);
    if (r->ready) {
        /* The caller is done with the last frame. */
        r->ready = 0;
        r->nhead = 0;
        r->len = 0;
        if (r->cap > WIRE__KEEP) {
            free(r->buf);
            r->buf = NULL;
            r->cap = 0;
        }
    }
    while (r->nhead < WIRE_HEADER_BYTES) {
        if (i == n) {
            r->offset += i;
            *used = i;
            return 0;
        }
        r->head[r->nhead++] = p[i++];
        if (r->nhead == WIRE_HEADER_BYTES) {
            uint32_t need = (uint32_t)r->head[0] << 24 | (uint32_t)r->head[1] << 16 | (uint32_t)r->head[2] << 8 |
                            r->head[3];
            if (need > r->max_frame) {
                r->failed = 1;
                r->offset += i;
                *used = i;
                return rb_err_set(err, RB_ELIMIT, "frame %" PRIu64 ": announces %u bytes, over the %u-byte limit",
                                  r->frames + 1, need, r->max_frame);
            }
            r->need = need;
            r->len = 0;
        }
    }
    size_t take = RB_MIN(n - i, (size_t)r->need - r->len);
    if (take) {
        if (r->len + take > r->cap) {
            /* Double, but never past the announced length. */
            size_t cap = RB_MAX(RB_MAX(r->cap * 2, r->len + take), (size_t)4096);
            cap = RB_MIN(cap, (size_t)r->need);
            r->buf = rb_realloc(r->buf, cap);
            r->cap = cap;
        }
        memcpy(r->buf + r->len, p + i, take);
        r->len += take;
        i += take;
    }
    r->offset += i;
    *used = i;
    if (r->len == r->need) {
        r->ready = 1;
        r->frames++;
        return 1;
    }
    return 0;
}

const uint8_t *wire_reader_frame(const wire_reader_t *r, size_t *len)
{
    static const uint8_t empty[1];
    if (!r->ready) {
        *len = 0;
        return NULL;
    }
    *len = r->len;
    return r->buf ? r->buf : empty;
}

int wire_reader_eof(const wire_reader_t *r, rb_err_t *err)
{
    if (r->failed)
        return rb_err_set(err, RB_EPARSE, "frame %" PRIu64 ": the stream had failed", r->frames + 1);
    if (r->ready || r->nhead == 0)
        return 0;
    if (r->nhead < WIRE_HEADER_BYTES)
        return rb_err_set(err, RB_EPARSE, "truncated frame %" PRIu64 ": %d of %d header bytes", r->frames + 1,
                          r->nhead, WIRE_HEADER_BYTES);
    return rb_err_set(err, RB_EPARSE, "truncated frame %" PRIu64 ": %zu of %u payload bytes", r->frames + 1, r->len,
                      r->need);
}

size_t wire_reader_buffered(const wire_reader_t *r)
{
    return r->cap;
}
