/*
 * test-wire.c - the wire layer (proto/wire.h): every message type round
 * trips with random content; the reader gives the same frames for any
 * split of the stream and refuses an oversized frame before buffering it;
 * truncation, garbage, a wrong version, no body, two bodies, unknown
 * fields, out-of-range and repeated indices and huge counts are refused
 * with messages naming the field; the HMAC handshake; the token file; and
 * the sparse delta: exact round trip, order-independent sums, and its size
 * on a real bake of the Cornell box.
 *
 * Independent truths: frames built byte by byte here from the protobuf
 * encoding rules (pb_* below), not by the encoder under test; HMAC from
 * libsodium's one-shot function over the concatenation the protocol
 * specifies; deltas merged by rad_delta_merge.
 */
#include "refine.h"
#include "test.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <pthread.h>
#include <sodium.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include "fixtures.h"
#include "obj.h"
#include "params.h"
#include "portal.h"
#include "rad.h"
#include "wire.h"
#include "wire_conn.h"
#include "wire_peer.h"
#include "wire_seal.h"

/* ---- helpers ------------------------------------------------------------------- */

static fx_rng_t rng_state = {0x9e3779b97f4a7c15ull};

static uint64_t rnd(void)
{
    return fx_splitmix(&rng_state);
}

static int rndi(int lo, int hi) /* [lo, hi] */
{
    return lo + (int)(rnd() % (uint64_t)(hi - lo + 1));
}

static double rndd(double lo, double hi)
{
    return lo + (hi - lo) * ((double)(rnd() >> 11) * 0x1.0p-53);
}

static void rnd_name(char *s, int file)
{
    static const char fchars[] = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._+-";
    int n = rndi(1, WIRE_MAX_NAME);
    for (int i = 0; i < n; i++)
        s[i] = file ? fchars[rnd() % (sizeof fchars - 1)] : (char)rndi(0x21, 0x7e);
    if (file && s[0] == '.')
        s[0] = 'x';
    s[n] = 0;
}

static void rnd_text(char *s)
{
    /* ASCII, tabs, newlines and a few multi-byte characters. */
    static const char *const parts[] = {"a", "Z", " ", "\t", "\n", "\xc3\xa9", "\xe2\x82\xac", "\xf0\x9f\x92\xa1", "7"};
    size_t n = 0, want = (size_t)rndi(0, 200);
    while (n < want) {
        const char *p = parts[rnd() % RB_COUNTOF(parts)];
        memcpy(s + n, p, strlen(p));
        n += strlen(p);
    }
    s[n] = 0;
}

static uint8_t *rnd_bytes(size_t n)
{
    uint8_t *b = malloc(n ? n : 1);
    for (size_t i = 0; i < n; i++)
        b[i] = (uint8_t)rnd();
    return b;
}

/* A strictly increasing random subset of [0, limit), malloc'd. */
static int *rnd_list(int limit, int *n)
{
    int *a = malloc((size_t)(limit ? limit : 1) * sizeof *a), k = 0;
    int density = rndi(1, 100);
    for (int i = 0; i < limit; i++)
        if (rndi(1, 100) <= density)
            a[k++] = i;
    *n = k;
    return a;
}

static wire_params_t rnd_params(void)
{
    wire_params_t p;
    memset(&p, 0, sizeof p);
    p.ff = rndi(0, 1) ? RAD_FF_POINT : RAD_FF_AREA;
    p.vis_rays = rndi(1, RAD_MAX_VIS_RAYS);
    p.shooters_per_leaf = rndi(1, RAD_MAX_SHOOTERS_PER_LEAF);
    p.max_iterations = rndi(0, WIRE_MAX_ITERATION);
    p.threshold = rndd(0, 1);
    p.clamp = (rad_clamp_t)rndi(0, 2);
    p.no_pvs = rndi(0, 1);
    p.seed = rnd();
    p.patch_size = rndi(0, 1) ? 0 : rndd(1e-3, 1e3);
    p.luxel_size = rndi(0, 1) ? 0 : rndd(1e-3, 1e3);
    /* a compiled level's options, each at its default half the time */
    p.level.physical = rndi(0, 1);
    p.level.bounce_scale = rndi(0, 1) ? 0 : rndd(1e-3, 100);
    p.level.dirt = rndi(0, 1);
    p.level.dirt_depth = rndi(0, 1) ? 0 : rndd(1e-3, 1e6);
    p.level.dirt_scale = rndi(0, 1) ? 0 : rndd(1e-3, 100);
    p.level.dirt_gain = rndi(0, 1) ? 0 : rndd(1e-3, 100);
    p.level.dirt_angle = rndi(0, 1) ? 0 : rndd(1, 90);
    p.minlight = rndi(0, 1) ? 0 : rndd(0, 255);
    p.bspx = rndi(0, 1);
    p.no_lit = rndi(0, 1);
    return p;
}

static const wire_dims_t test_dims = {1200, 40, 7};

/* A strictly increasing random list of up to max share indices, none in
 * avoid[0..navoid), malloc'd. */
static int *rnd_shares(int max, const int *avoid, int navoid, int *n)
{
    int *a = malloc((size_t)(max + 1) * sizeof *a), k = 0, want = rndi(0, max), v = rndi(-1, 40);
    while (k < want) {
        v += rndi(1, rndi(0, 1) ? 3 : 5000);
        if (v >= WIRE_MAX_SHARES)
            break;
        int skip = 0;
        for (int i = 0; i < navoid; i++)
            skip |= v == avoid[i];
        if (!skip)
            a[k++] = v;
    }
    *n = k;
    return a;
}

/* A random valid parent address: IPv4, IPv6 or a host name. */
static void rnd_peer_addr(char *s, size_t cap)
{
    switch (rndi(0, 2)) {
    case 0:
        snprintf(s, cap, "10.%d.%d.%d:%d", rndi(0, 255), rndi(0, 255), rndi(1, 254), rndi(1, 65535));
        break;
    case 1:
        snprintf(s, cap, "[fd00::%x:%x]:%d", rndi(0, 0xffff), rndi(1, 0xffff), rndi(1, 65535));
        break;
    default:
        snprintf(s, cap, "worker-%d.farm.example:%d", rndi(0, 999), rndi(1, 65535));
        break;
    }
}

/* An Iterate's share and tree fields: outside a tree a third of the time,
 * else a root or a node below a parent, with 0..8 children. */
static void rnd_tree(wire_iterate_t *it)
{
    it->share = rndi(0, WIRE_MAX_SHARES - 1);
    if (rndi(0, 2) == 0)
        return;
    it->tree = 1;
    for (int i = 0; i < WIRE_TREE_KEY_BYTES; i++)
        it->tree_key[i] = (uint8_t)rnd();
    it->tree_key[rndi(0, WIRE_TREE_KEY_BYTES - 1)] |= 1; /* never all zero */
    it->wait_ms = rndi(0, 1) ? rndi(0, 5000) : WIRE_MAX_WAIT_MS;
    int avoid[2] = {it->share, -1};
    if (rndi(0, 3)) {
        rnd_peer_addr(it->parent, sizeof it->parent);
        do
            it->parent_share = rndi(0, WIRE_MAX_SHARES - 1);
        while (it->parent_share == it->share);
        avoid[1] = it->parent_share;
        it->parent_wait_ms = rndi(0, WIRE_MAX_WAIT_MS);
    }
    it->children = rnd_shares(WIRE_MAX_CHILDREN, avoid, 2, &it->nchildren);
}

/* A random valid message of type t (arrays malloc'd, wire_msg_clear frees). */
static void rnd_msg(wire_type_t t, wire_msg_t *m)
{
    memset(m, 0, sizeof *m);
    m->type = t;
    switch (t) {
    case WIRE_HELLO:
        m->hello.role = rndi(0, 1) ? WIRE_ROLE_WORKER : WIRE_ROLE_CLIENT;
        rnd_name(m->hello.name, 0);
        rnd_name(m->hello.software, 0);
        m->hello.threads = m->hello.role == WIRE_ROLE_WORKER ? rndi(1, WIRE_MAX_THREADS) : 0;
        for (int i = 0; i < WIRE_KX_BYTES; i++)
            m->hello.kx[i] = (uint8_t)rnd();
        m->hello.peer_port = m->hello.role == WIRE_ROLE_WORKER && rndi(0, 1) ? rndi(0, 65535) : 0;
        break;
    case WIRE_CHALLENGE:
        for (int i = 0; i < WIRE_NONCE_BYTES; i++)
            m->challenge.nonce[i] = (uint8_t)rnd();
        m->challenge.token_required = rndi(0, 1);
        for (int i = 0; m->challenge.token_required && i < WIRE_KX_BYTES; i++)
            m->challenge.kx[i] = (uint8_t)rnd();
        break;
    case WIRE_AUTH:
        m->auth.has_mac = rndi(0, 1);
        if (m->auth.has_mac)
            for (int i = 0; i < WIRE_MAC_BYTES; i++)
                m->auth.mac[i] = (uint8_t)rnd();
        break;
    case WIRE_WELCOME:
        m->welcome.session = rnd() | 1;
        rnd_name(m->welcome.software, 0);
        m->welcome.heartbeat_ms = (uint32_t)rndi(100, 3600000);
        m->welcome.max_frame = (uint32_t)rndi(WIRE_MIN_FRAME, WIRE_MAX_FRAME_LIMIT);
        break;
    case WIRE_ERROR:
        m->error.code = (wire_code_t)rndi(WIRE_CODE_PROTOCOL, WIRE_CODE_CANCELLED);
        m->error.job_id = rndi(0, 1) ? rnd() : 0;
        rnd_text(m->error.text);
        break;
    case WIRE_HEARTBEAT:
        m->heartbeat.seq = rnd();
        break;
    case WIRE_SUBMIT: {
        wire_submit_t *s = &m->submit;
        rnd_name(s->scene_name, 1);
        s->format = WIRE_FORMAT_OBJ;
        s->scene_len = (size_t)rndi(1, 5000);
        s->scene = rnd_bytes(s->scene_len);
        s->nextra = rndi(0, 3);
        s->extra = calloc((size_t)s->nextra + 1, sizeof *s->extra);
        for (int i = 0; i < s->nextra; i++) {
            snprintf(s->extra[i].name, sizeof s->extra[i].name, "lib%d.mtl", i);
            s->extra[i].len = (size_t)rndi(0, 300);
            s->extra[i].data = rnd_bytes(s->extra[i].len);
        }
        s->params = rnd_params();
        s->nlights = rndi(0, 20);
        s->lights = calloc((size_t)s->nlights + 1, sizeof *s->lights);
        for (int i = 0; i < s->nlights; i++) {
            s->lights[i].pos = v3(rndd(-1e3, 1e3), rndd(-1e3, 1e3), rndd(-1e3, 1e3));
            s->lights[i].intensity = v3(rndd(0, 100), rndd(0, 100), rndi(0, 1) ? 0 : rndd(0, 100));
        }
        break;
    }
    case WIRE_STATUS: case WIRE_STOP: case WIRE_CANCEL: case WIRE_DELETE: case WIRE_RESUME: case WIRE_READY: case WIRE_RELEASE:
        m->job_id = rnd() | 1;
        break;
    case WIRE_LIST: case WIRE_WORKERS:
        break;
    case WIRE_FETCH:
        m->fetch.job_id = rnd() | 1;
        if (rndi(0, 1))
            rnd_name(m->fetch.file, 1);
        break;
    case WIRE_JOB_INFO:
    case WIRE_JOB_LIST: {
        int n = t == WIRE_JOB_INFO ? 1 : rndi(0, 30);
        wire_job_info_t *jobs = calloc((size_t)n + 1, sizeof *jobs);
        for (int i = 0; i < n; i++) {
            jobs[i].job_id = rnd() | 1;
            jobs[i].state = (wire_job_state_t)rndi(WIRE_JOB_QUEUED, WIRE_JOB_FAILED);
            rnd_name(jobs[i].scene_name, 1);
            jobs[i].iteration = rndi(0, WIRE_MAX_ITERATION);
            jobs[i].residual = rndd(0, 10);
            jobs[i].patches = rndi(0, WIRE_MAX_PATCHES);
            jobs[i].workers = rndi(0, 65536);
            jobs[i].rays = rnd();
            jobs[i].submitted_unix = (int64_t)(rnd() >> 1);
            rnd_text(jobs[i].text);
        }
        if (t == WIRE_JOB_INFO) {
            m->job_info = jobs[0];
            free(jobs);
        } else {
            m->job_list.jobs = jobs;
            m->job_list.n = n;
        }
        break;
    }
    case WIRE_WORKER_LIST: {
        int n = rndi(0, 30);
        wire_worker_info_t *w = calloc((size_t)n + 1, sizeof *w);
        for (int i = 0; i < n; i++) {
            rnd_name(w[i].name, 0);
            w[i].state = (wire_worker_state_t)rndi(WIRE_WORKER_IDLE, WIRE_WORKER_RUNNING);
            w[i].job_id = w[i].state == WIRE_WORKER_IDLE ? 0 : rnd() | 1;
            w[i].threads = rndi(1, WIRE_MAX_THREADS);
            w[i].session = rnd() | 1;
        }
        m->worker_list.workers = w;
        m->worker_list.n = n;
        break;
    }
    case WIRE_FETCH_CHUNK: {
        wire_fetch_chunk_t *f = &m->fetch_chunk;
        f->job_id = rnd() | 1;
        rnd_name(f->file, 1);
        f->len = (size_t)rndi(0, 4000);
        f->data = rnd_bytes(f->len);
        f->eof = rndi(0, 1);
        f->done = f->eof && rndi(0, 1);
        f->offset = (uint64_t)rndi(0, 1 << 20);
        f->total_size = f->offset + f->len + (f->eof ? 0 : (uint64_t)rndi(0, 1 << 20));
        break;
    }
    case WIRE_ASSIGN: {
        wire_assign_t *a = &m->assign;
        a->job_id = rnd() | 1;
        a->dims = test_dims;
        a->leaves = rnd_list(a->dims.nleaves, &a->nleaves);
        a->lights = rnd_list(a->dims.nlights, &a->nlights);
        if (a->nleaves == 0)
            a->leaves[a->nleaves++] = 3;
        a->params = rnd_params();
        a->geometry_len = (size_t)rndi(1, 3000);
        a->geometry = rnd_bytes(a->geometry_len);
        a->pvs_len = a->params.no_pvs ? 0 : (size_t)rndi(0, 3000);
        a->pvs = rnd_bytes(a->pvs_len);
        break;
    }
    case WIRE_ITERATE: {
        wire_iterate_t *it = &m->iterate;
        it->job_id = rnd() | 1;
        it->iteration = rndi(0, WIRE_MAX_ITERATION);
        it->exp = rndi(WIRE_EXP_MIN, WIRE_EXP_MAX);
        it->shooters = rnd_list(test_dims.npatches, &it->nshooters);
        it->light_shooters = rnd_list(test_dims.nlights, &it->nlight_shooters);
        it->changed = rnd_list(test_dims.npatches, &it->nchanged);
        it->unshot = malloc(((size_t)it->nchanged + 1) * sizeof *it->unshot);
        it->has_ambient = rndi(0, 3) == 0; /* an overshooting job's: negative unshot allowed */
        if (it->has_ambient)
            it->ambient = v3(rndd(0, 2), 0, rndd(0, 1e300));
        for (int i = 0; i < it->nchanged; i++)
            it->unshot[i] = v3((it->has_ambient && rndi(0, 1) ? -1 : 1) * rndd(0, 50), rndi(0, 3) ? rndd(0, 1e-300) : 0,
                               rndd(0, 1e300));
        rnd_tree(it);
        break;
    }
    case WIRE_RESULT: {
        wire_result_t *r = &m->result;
        r->job_id = rnd() | 1;
        r->iteration = rndi(0, WIRE_MAX_ITERATION);
        r->exp = rndi(WIRE_EXP_MIN, WIRE_EXP_MAX);
        r->shooters = rnd_list(test_dims.npatches, &r->nshooters);
        r->light_shooters = rnd_list(test_dims.nlights, &r->nlight_shooters);
        r->rays = rnd();
        r->receivers = rnd_list(test_dims.npatches, &r->nreceivers);
        r->acc = malloc(((size_t)r->nreceivers + 1) * 3 * sizeof *r->acc);
        for (int i = 0; i < r->nreceivers; i++) {
            int64_t *a = r->acc + 3 * i;
            for (int c = 0; c < 3; c++) {
                int kind = rndi(0, 3);
                a[c] = kind == 0 ? 0 : kind == 1 ? (int64_t)(rnd() % 1000) : (int64_t)(rnd() >> 2);
                if (rndi(0, 7) == 0)
                    a[c] = -a[c]; /* an overshooting job's negative light */
            }
            if (!a[0] && !a[1] && !a[2])
                a[1] = WIRE_ACC_LIMIT - 1;
        }
        r->shares = rnd_shares(rndi(0, 1) ? 3 : 300, NULL, 0, &r->nshares);
        r->peer_bytes = rndi(0, 1) ? rnd() : 0;
        break;
    }
    case WIRE_PARTIAL: {
        wire_partial_t *p = &m->partial;
        p->job_id = rnd() | 1;
        p->iteration = rndi(0, WIRE_MAX_ITERATION);
        p->share = rndi(0, WIRE_MAX_SHARES - 1);
        p->parent_share = (p->share + rndi(1, WIRE_MAX_SHARES - 1)) % WIRE_MAX_SHARES;
        p->nsealed = (size_t)rndi(WIRE_PARTIAL_MIN_SEALED, 5000);
        p->sealed = rnd_bytes(p->nsealed);
        break;
    }
    case WIRE_PARTIAL_TAKEN:
        m->partial_taken.job_id = rnd() | 1;
        m->partial_taken.iteration = rndi(0, WIRE_MAX_ITERATION);
        m->partial_taken.share = rndi(0, WIRE_MAX_SHARES - 1);
        break;
    case WIRE_LIGHT_WORK: {
        wire_light_work_t *l = &m->light_work;
        l->job_id = rnd() | 1;
        l->nparts = (uint32_t)(rndi(0, 1) ? rndi(1, 20) : rndi(1, BAKE_LIGHT_MAX_PARTS));
        int *ids = rnd_list((int)l->nparts, &l->nsent);
        if (l->nsent == 0)
            ids[l->nsent++] = rndi(0, (int)l->nparts - 1);
        l->parts = malloc((size_t)l->nsent * sizeof *l->parts);
        for (int i = 0; i < l->nsent; i++)
            l->parts[i] = (uint32_t)ids[i];
        free(ids);
        if (rndi(0, 1)) { /* the solution: test_dims' patches */
            vec3_t *rad = malloc((size_t)test_dims.npatches * sizeof *rad);
            for (int i = 0; i < test_dims.npatches; i++)
                rad[i] = v3(rndd(0, 50), rndi(0, 3) ? rndd(-1e-300, 1e-300) : 0, rndd(-1e300, 1e300));
            l->radiance = wire_radiance_pack(rad, test_dims.npatches, &l->radiance_len);
            free(rad);
        }
        break;
    }
    case WIRE_LIGHT_RESULT: {
        wire_light_result_t *l = &m->light_result;
        l->job_id = rnd() | 1;
        l->part = (uint32_t)rndi(0, BAKE_LIGHT_MAX_PARTS - 1);
        l->charts_len = (size_t)rndi(1, 5000);
        l->charts = rnd_bytes(l->charts_len);
        l->seconds = rndi(0, 3) ? rndd(0, 1e4) : 0;
        break;
    }
    default:
        ASSERT(0);
    }
}

static int same_params(const wire_params_t *a, const wire_params_t *b)
{
    return a->ff == b->ff && a->vis_rays == b->vis_rays && a->shooters_per_leaf == b->shooters_per_leaf &&
           a->max_iterations == b->max_iterations && !memcmp(&a->threshold, &b->threshold, sizeof(double)) &&
           a->clamp == b->clamp && a->no_pvs == b->no_pvs && a->seed == b->seed &&
           !memcmp(&a->patch_size, &b->patch_size, sizeof(double)) &&
           !memcmp(&a->luxel_size, &b->luxel_size, sizeof(double)) && a->level.physical == b->level.physical &&
           !memcmp(&a->level.bounce_scale, &b->level.bounce_scale, sizeof(double)) && a->level.dirt == b->level.dirt &&
           !memcmp(&a->level.dirt_depth, &b->level.dirt_depth, sizeof(double)) &&
           !memcmp(&a->level.dirt_scale, &b->level.dirt_scale, sizeof(double)) &&
           !memcmp(&a->level.dirt_gain, &b->level.dirt_gain, sizeof(double)) &&
           !memcmp(&a->level.dirt_angle, &b->level.dirt_angle, sizeof(double)) &&
           !memcmp(&a->minlight, &b->minlight, sizeof(double)) && a->bspx == b->bspx && a->no_lit == b->no_lit;
}

static int same_ints(const int *a, int na, const int *b, int nb)
{
    return na == nb && (na == 0 || !memcmp(a, b, (size_t)na * sizeof *a));
}

static int same_bytes(const uint8_t *a, size_t na, const uint8_t *b, size_t nb)
{
    return na == nb && (na == 0 || !memcmp(a, b, na));
}

static int same_job(const wire_job_info_t *a, const wire_job_info_t *b)
{
    return a->job_id == b->job_id && a->state == b->state && !strcmp(a->scene_name, b->scene_name) &&
           a->iteration == b->iteration && !memcmp(&a->residual, &b->residual, sizeof(double)) &&
           a->patches == b->patches && a->workers == b->workers && a->rays == b->rays &&
           a->submitted_unix == b->submitted_unix && !strcmp(a->text, b->text);
}

/* Field by field, doubles bit for bit. */
static int same_msg(const wire_msg_t *a, const wire_msg_t *b)
{
    if (a->type != b->type)
        return 0;
    switch (a->type) {
    case WIRE_HELLO:
        return a->hello.role == b->hello.role && !strcmp(a->hello.name, b->hello.name) &&
               !strcmp(a->hello.software, b->hello.software) && a->hello.threads == b->hello.threads &&
               !memcmp(a->hello.kx, b->hello.kx, WIRE_KX_BYTES) && a->hello.peer_port == b->hello.peer_port;
    case WIRE_CHALLENGE:
        return !memcmp(a->challenge.nonce, b->challenge.nonce, WIRE_NONCE_BYTES) &&
               a->challenge.token_required == b->challenge.token_required &&
               !memcmp(a->challenge.kx, b->challenge.kx, WIRE_KX_BYTES);
    case WIRE_AUTH:
        return a->auth.has_mac == b->auth.has_mac &&
               (!a->auth.has_mac || !memcmp(a->auth.mac, b->auth.mac, WIRE_MAC_BYTES));
    case WIRE_WELCOME:
        return a->welcome.session == b->welcome.session && !strcmp(a->welcome.software, b->welcome.software) &&
               a->welcome.heartbeat_ms == b->welcome.heartbeat_ms && a->welcome.max_frame == b->welcome.max_frame;
    case WIRE_ERROR:
        return a->error.code == b->error.code && a->error.job_id == b->error.job_id &&
               !strcmp(a->error.text, b->error.text);
    case WIRE_HEARTBEAT:
        return a->heartbeat.seq == b->heartbeat.seq;
    case WIRE_SUBMIT: {
        const wire_submit_t *x = &a->submit, *y = &b->submit;
        if (strcmp(x->scene_name, y->scene_name) || x->format != y->format ||
            !same_bytes(x->scene, x->scene_len, y->scene, y->scene_len) || x->nextra != y->nextra ||
            !same_params(&x->params, &y->params) || x->nlights != y->nlights)
            return 0;
        for (int i = 0; i < x->nextra; i++)
            if (strcmp(x->extra[i].name, y->extra[i].name) ||
                !same_bytes(x->extra[i].data, x->extra[i].len, y->extra[i].data, y->extra[i].len))
                return 0;
        return x->nlights == 0 || !memcmp(x->lights, y->lights, (size_t)x->nlights * sizeof *x->lights);
    }
    case WIRE_STATUS: case WIRE_STOP: case WIRE_CANCEL: case WIRE_DELETE: case WIRE_RESUME: case WIRE_READY: case WIRE_RELEASE:
        return a->job_id == b->job_id;
    case WIRE_LIST: case WIRE_WORKERS:
        return 1;
    case WIRE_FETCH:
        return a->fetch.job_id == b->fetch.job_id && !strcmp(a->fetch.file, b->fetch.file);
    case WIRE_JOB_INFO:
        return same_job(&a->job_info, &b->job_info);
    case WIRE_JOB_LIST:
        if (a->job_list.n != b->job_list.n)
            return 0;
        for (int i = 0; i < a->job_list.n; i++)
            if (!same_job(&a->job_list.jobs[i], &b->job_list.jobs[i]))
                return 0;
        return 1;
    case WIRE_WORKER_LIST:
        if (a->worker_list.n != b->worker_list.n)
            return 0;
        for (int i = 0; i < a->worker_list.n; i++) {
            const wire_worker_info_t *x = &a->worker_list.workers[i], *y = &b->worker_list.workers[i];
            if (strcmp(x->name, y->name) || x->state != y->state || x->job_id != y->job_id ||
                x->threads != y->threads || x->session != y->session)
                return 0;
        }
        return 1;
    case WIRE_FETCH_CHUNK: {
        const wire_fetch_chunk_t *x = &a->fetch_chunk, *y = &b->fetch_chunk;
        return x->job_id == y->job_id && !strcmp(x->file, y->file) && x->offset == y->offset &&
               x->total_size == y->total_size && same_bytes(x->data, x->len, y->data, y->len) && x->eof == y->eof &&
               x->done == y->done;
    }
    case WIRE_ASSIGN: {
        const wire_assign_t *x = &a->assign, *y = &b->assign;
        return x->job_id == y->job_id && !memcmp(&x->dims, &y->dims, sizeof x->dims) &&
               same_ints(x->leaves, x->nleaves, y->leaves, y->nleaves) &&
               same_ints(x->lights, x->nlights, y->lights, y->nlights) && same_params(&x->params, &y->params) &&
               same_bytes(x->geometry, x->geometry_len, y->geometry, y->geometry_len) &&
               same_bytes(x->pvs, x->pvs_len, y->pvs, y->pvs_len);
    }
    case WIRE_ITERATE: {
        const wire_iterate_t *x = &a->iterate, *y = &b->iterate;
        return x->job_id == y->job_id && x->iteration == y->iteration && x->exp == y->exp &&
               same_ints(x->shooters, x->nshooters, y->shooters, y->nshooters) &&
               same_ints(x->light_shooters, x->nlight_shooters, y->light_shooters, y->nlight_shooters) &&
               same_ints(x->changed, x->nchanged, y->changed, y->nchanged) &&
               (x->nchanged == 0 || !memcmp(x->unshot, y->unshot, (size_t)x->nchanged * sizeof *x->unshot)) &&
               x->share == y->share && x->tree == y->tree && !strcmp(x->parent, y->parent) &&
               x->parent_share == y->parent_share && same_ints(x->children, x->nchildren, y->children, y->nchildren) &&
               !memcmp(x->tree_key, y->tree_key, WIRE_TREE_KEY_BYTES) && x->wait_ms == y->wait_ms &&
               x->parent_wait_ms == y->parent_wait_ms && x->has_ambient == y->has_ambient &&
               !memcmp(&x->ambient, &y->ambient, sizeof x->ambient);
    }
    case WIRE_RESULT: {
        const wire_result_t *x = &a->result, *y = &b->result;
        return x->job_id == y->job_id && x->iteration == y->iteration && x->exp == y->exp && x->rays == y->rays &&
               same_ints(x->shooters, x->nshooters, y->shooters, y->nshooters) &&
               same_ints(x->light_shooters, x->nlight_shooters, y->light_shooters, y->nlight_shooters) &&
               same_ints(x->receivers, x->nreceivers, y->receivers, y->nreceivers) &&
               (x->nreceivers == 0 || !memcmp(x->acc, y->acc, (size_t)x->nreceivers * 3 * sizeof *x->acc)) &&
               same_ints(x->shares, x->nshares, y->shares, y->nshares) && x->peer_bytes == y->peer_bytes;
    }
    case WIRE_PARTIAL: {
        const wire_partial_t *x = &a->partial, *y = &b->partial;
        return x->job_id == y->job_id && x->iteration == y->iteration && x->share == y->share &&
               x->parent_share == y->parent_share && same_bytes(x->sealed, x->nsealed, y->sealed, y->nsealed);
    }
    case WIRE_PARTIAL_TAKEN:
        return a->partial_taken.job_id == b->partial_taken.job_id &&
               a->partial_taken.iteration == b->partial_taken.iteration &&
               a->partial_taken.share == b->partial_taken.share;
    case WIRE_LIGHT_WORK: {
        const wire_light_work_t *x = &a->light_work, *y = &b->light_work;
        return x->job_id == y->job_id && x->nparts == y->nparts && x->nsent == y->nsent &&
               !memcmp(x->parts, y->parts, (size_t)x->nsent * sizeof *x->parts) &&
               same_bytes(x->radiance, x->radiance_len, y->radiance, y->radiance_len);
    }
    case WIRE_LIGHT_RESULT: {
        const wire_light_result_t *x = &a->light_result, *y = &b->light_result;
        return x->job_id == y->job_id && x->part == y->part &&
               same_bytes(x->charts, x->charts_len, y->charts, y->charts_len) &&
               !memcmp(&x->seconds, &y->seconds, sizeof x->seconds);
    }
    default:
        return 0;
    }
}

/* Decode the single frame in b (length + payload). */
static int decode_frame(const wire_buf_t *b, const wire_dims_t *dims, wire_msg_t *m, rb_err_t *err)
{
    ASSERT(b->len >= 4);
    uint32_t n = (uint32_t)b->data[0] << 24 | (uint32_t)b->data[1] << 16 | (uint32_t)b->data[2] << 8 | b->data[3];
    ASSERT_EQ(n, b->len - 4);
    return wire_decode(b->data + 4, n, 1, dims, m, err);
}

/* Expect payload p[0..n) refused with a message containing want. */
static void expect_reject(const uint8_t *p, size_t n, const wire_dims_t *dims, const char *want)
{
    wire_msg_t m;
    rb_err_t err = {{0}};
    int rc = wire_decode(p, n, 3, dims, &m, &err);
    if (rc >= 0 || !strstr(err.msg, want) || strncmp(err.msg, "frame 3: ", 9) != 0) {
        fprintf(stderr, "want a rejection containing \"%s\", got rc %d \"%s\"\n", want, rc, err.msg);
        ASSERT(0);
    }
    ASSERT_EQ(m.type, WIRE_NONE);
}

/* ---- a protobuf writer, from the encoding rules ---------------------------------------- */

typedef struct pb {
    uint8_t *b;
    size_t n, cap;
} pb_t;

static void pb_raw(pb_t *p, const void *d, size_t n)
{
    if (p->n + n > p->cap) {
        p->cap = (p->n + n) * 2 + 64;
        p->b = realloc(p->b, p->cap);
    }
    memcpy(p->b + p->n, d, n);
    p->n += n;
}

static void pb_varint(pb_t *p, uint64_t v)
{
    do {
        uint8_t c = (uint8_t)(v & 0x7f);
        v >>= 7;
        if (v)
            c |= 0x80;
        pb_raw(p, &c, 1);
    } while (v);
}

static void pb_uint(pb_t *p, int field, uint64_t v)
{
    pb_varint(p, (uint64_t)field << 3 | 0);
    pb_varint(p, v);
}

static uint64_t zigzag(int64_t v)
{
    return ((uint64_t)v << 1) ^ (uint64_t)(v >> 63);
}

static void pb_lenfield(pb_t *p, int field, const void *d, size_t n)
{
    pb_varint(p, (uint64_t)field << 3 | 2);
    pb_varint(p, n);
    pb_raw(p, d, n);
}

static void pb_sub(pb_t *p, int field, pb_t *sub)
{
    pb_lenfield(p, field, sub->b, sub->n);
    free(sub->b);
    memset(sub, 0, sizeof *sub);
}

/* A double (wire type 1, little-endian bits). */
static void pb_f64(pb_t *p, int field, double v)
{
    uint64_t u;
    memcpy(&u, &v, 8);
    uint8_t x[8];
    for (int i = 0; i < 8; i++)
        x[i] = (uint8_t)(u >> (8 * i));
    pb_varint(p, (uint64_t)field << 3 | 1);
    pb_raw(p, x, 8);
}

/* Packed varints (zz: zigzag them). */
static void pb_packed(pb_t *p, int field, const int64_t *v, size_t n, int zz)
{
    pb_t s = {0};
    for (size_t i = 0; i < n; i++)
        pb_varint(&s, zz ? zigzag(v[i]) : (uint64_t)v[i]);
    pb_sub(p, field, &s);
}

/* Envelope {version, body field = sub}. */
static pb_t pb_envelope(uint64_t version, int body, pb_t *sub)
{
    pb_t e = {0};
    pb_uint(&e, 1, version);
    pb_sub(&e, body, sub);
    return e;
}

/* ---- round trips ----------------------------------------------------------------- */

/* ---- parameters <-> the library's options ---------------------------------------- */

static int rad_opts_same(const rad_opts_t *a, const rad_opts_t *b)
{
    return a->ff == b->ff && a->vis_rays == b->vis_rays && a->shooters_per_leaf == b->shooters_per_leaf &&
           a->threads == b->threads && a->max_iterations == b->max_iterations &&
           !memcmp(&a->threshold, &b->threshold, sizeof a->threshold) && a->clamp == b->clamp &&
           a->no_pvs == b->no_pvs && a->seed == b->seed && a->overshoot == b->overshoot;
}

/* rad_opts -> wire_params -> the wire -> wire_params -> rad_opts is the
 * identity for every field the service carries (threads and overshoot do
 * not travel: they come back as rad_opts_default's), auto shooters
 * included, and the prepare side and the trace code likewise through a
 * job_input_t, for every backend the wire can name. */
TEST(wire_params_roundtrip_is_identity)
{
    static const int spl[] = {RAD_SHOOTERS_AUTO, 1, 2, 17, RAD_MAX_SHOOTERS_PER_LEAF};
    static const trace_backend_t backends[] = {TRACE_BSP, TRACE_EMBREE};
    rng_state.s = 7;
    for (int round = 0; round < 200; round++) {
        rad_opts_t o = rad_opts_default();
        o.ff = (rad_ff_t)rndi(0, 1);
        o.vis_rays = rndi(1, RAD_MAX_VIS_RAYS);
        o.shooters_per_leaf = spl[round % RB_COUNTOF(spl)];
        o.max_iterations = rndi(0, WIRE_MAX_ITERATION);
        o.threshold = round == 0 ? 0.0 : rndd(0, 1);
        o.clamp = (rad_clamp_t)rndi(0, 2);
        o.no_pvs = rndi(0, 1);
        o.seed = rnd();
        ASSERT_EQ(rad_opts_check(&o, NULL), 0);
        job_input_t in = {0};
        in.patch_size = rndi(0, 1) ? rndd(1e-3, 10) : 0;
        in.luxel_size = rndi(0, 1) ? rndd(1e-3, 10) : 0;
        in.no_pvs = o.no_pvs;
        in.materials = rndi(0, 1) ? "mat.txt" : NULL;
        in.entities = rndi(0, 1);
        in.allow_leak = rndi(0, 1);
        in.patch_adapt = rndi(0, REFINE_MAX_LEVELS);
        in.trace = backends[round % RB_COUNTOF(backends)];
        in.level = rnd_params().level;

        wire_msg_t m = {.type = WIRE_SUBMIT};
        static uint8_t scene[] = "v 0 0 0\n";
        static wire_file_t mat = {.name = "mat.txt", .data = scene, .len = 1};
        m.submit = (wire_submit_t){.scene_name = "a.obj", .format = WIRE_FORMAT_OBJ, .scene = scene,
                                   .scene_len = sizeof scene, .extra = &mat, .nextra = 1};
        wire_params_from_rad_opts(&m.submit.params, &o);
        ASSERT_EQ(wire_params_from_job_input(&m.submit.params, &in, NULL), 0);
        ASSERT(m.submit.params.trace == wire_trace_code(in.trace) && m.submit.params.trace != 0);
        wire_buf_t b = {0};
        rb_err_t err = {{0}};
        ASSERT_EQ(wire_frame_encode(&m, NULL, 0, &b, &err), 0);
        wire_msg_t got;
        ASSERT_EQ(wire_decode(b.data + WIRE_HEADER_BYTES, b.len - WIRE_HEADER_BYTES, 1, NULL, &got, &err), 0);
        wire_buf_free(&b);
        rad_opts_t back;
        wire_params_to_rad_opts(&got.submit.params, &back);
        ASSERT(rad_opts_same(&o, &back));
        job_input_t in2 = {0};
        wire_params_to_job_input(&got.submit.params, &in2);
        ASSERT_EQ(wire_params_match_job_input(&got.submit.params, &in, &err), 0);
        ASSERT(!memcmp(&in.patch_size, &in2.patch_size, sizeof in.patch_size) &&
               !memcmp(&in.luxel_size, &in2.luxel_size, sizeof in.luxel_size) && in2.no_pvs == in.no_pvs &&
               in2.entities == in.entities && in2.allow_leak == in.allow_leak && in2.trace == in.trace &&
               in2.patch_adapt == in.patch_adapt);
        ASSERT(!memcmp(&in2.level, &in.level, sizeof in.level));
        ASSERT(in.materials ? in2.materials && !strcmp(in.materials, in2.materials) : !in2.materials);
        wire_msg_clear(&got);
    }
    /* The pinned mappings themselves. */
    ASSERT_EQ(wire_shooters_to_rad(0), RAD_SHOOTERS_AUTO);
    ASSERT_EQ(wire_shooters_to_rad(RAD_SHOOTERS_AUTO), RAD_SHOOTERS_AUTO);
    ASSERT_EQ(wire_shooters_to_rad(5), 5);
    ASSERT_EQ(wire_shooters_to_wire(RAD_SHOOTERS_AUTO), 0);
    ASSERT_EQ(wire_shooters_to_wire(5), 5);
    ASSERT_EQ(wire_trace_backend(0), trace_default_backend());
    for (size_t i = 0; i < RB_COUNTOF(backends); i++)
        ASSERT_EQ(wire_trace_backend(wire_trace_code(backends[i])), backends[i]);
    /* A wire_params_t holding 0 shooters (a zeroed struct) means auto too,
     * the same in every peer. */
    wire_params_t z = {.vis_rays = 4, .threshold = 1e-3};
    rad_opts_t zo;
    wire_params_to_rad_opts(&z, &zo);
    ASSERT_EQ(zo.shooters_per_leaf, RAD_SHOOTERS_AUTO);
    /* A mismatch names the field. */
    wire_params_t p = {0};
    job_input_t in = {.patch_size = 0.5, .trace = TRACE_BSP};
    ASSERT_EQ(wire_params_from_job_input(&p, &in, NULL), 0);
    in.luxel_size = 0.25;
    rb_err_t err = {{0}};
    ASSERT_EQ(wire_params_match_job_input(&p, &in, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "luxel_size"));
    ASSERT_EQ(err.code, RB_EINVAL);
    in.luxel_size = 0;
    in.level.physical = 1;
    ASSERT_EQ(wire_params_match_job_input(&p, &in, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "params.physical=0 but the job says 1"));
    in.level.physical = 0;
    in.level.dirt_gain = 2;
    ASSERT_EQ(wire_params_match_job_input(&p, &in, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "dirt_depth/scale/gain/angle"));
}

/* --lightmap on the wire (BakeParams.lightmap, an output option): 0 and 1
 * travel, anything else is refused naming the field. */
TEST(wire_params_lightmap)
{
    wire_msg_t a;
    rb_err_t err = {{0}};
    rnd_msg(WIRE_SUBMIT, &a);
    a.submit.params.lightmap = 2;
    ASSERT(wire_check(&a, NULL, &err) < 0 && strstr(err.msg, "Submit.params.lightmap=2 out of range"));
    a.submit.params.lightmap = 1;
    ASSERT_EQ(wire_check(&a, NULL, &err), 0);
    wire_buf_t b = {0};
    ASSERT_EQ(wire_frame_encode(&a, NULL, 0, &b, &err), 0);
    wire_msg_t got;
    ASSERT_EQ(wire_decode(b.data + WIRE_HEADER_BYTES, b.len - WIRE_HEADER_BYTES, 1, NULL, &got, &err), 0);
    ASSERT_EQ(got.submit.params.lightmap, 1);
    wire_buf_free(&b);
    wire_msg_clear(&got);
    wire_msg_clear(&a);
}

/* A Submit envelope of a one-vertex OBJ with the BakeParams bp. */
static pb_t submit_envelope(pb_t *bp)
{
    pb_t sub = {0};
    pb_lenfield(&sub, 1, "a.obj", 5);
    pb_uint(&sub, 2, 1);
    pb_lenfield(&sub, 3, "v 0 0 0\n", 8);
    pb_sub(&sub, 5, bp);
    return pb_envelope(WIRE_VERSION, 20, &sub);
}

/* The job's preparation budget on the wire (BakeParams 34 and 35, by
 * the proto's field numbers): the bounds travel, values past them are
 * refused naming the field, and a params text round trip keeps them. */
TEST(wire_params_prepare_budget)
{
    static const struct { double t; uint64_t m; const char *want; } bad[] = {
        {0.0005, 0, "Submit.params.prepare_timeout=0.0005: want 0 or 0.001..1e+07 s"},
        {2e7, 0, "prepare_timeout=2e+07"},
        {-1, 0, "prepare_timeout=-1"},
        {0, (1 << 20) - 1, "Submit.params.prepare_memory=1048575: want 0 or 1 MiB..2^50 bytes"},
        {0, (1ULL << 50) + 1, "prepare_memory=1125899906842625"},
    };
    wire_msg_t a;
    rb_err_t err = {{0}};
    for (size_t i = 0; i < RB_COUNTOF(bad); i++) {
        rnd_msg(WIRE_SUBMIT, &a);
        a.submit.params.prepare_timeout = bad[i].t;
        a.submit.params.prepare_memory = bad[i].m;
        int rc = wire_check(&a, NULL, &err);
        if (rc == 0 || !strstr(err.msg, bad[i].want))
            fprintf(stderr, "case %zu: got \"%s\"\n", i, rc ? err.msg : "(accepted)");
        ASSERT(rc < 0 && strstr(err.msg, bad[i].want));
        wire_msg_clear(&a);
    }
    pb_t bp = {0};
    pb_uint(&bp, 2, 4);
    pb_f64(&bp, 5, 1e-3);
    pb_f64(&bp, 34, 0.25);
    pb_uint(&bp, 35, 3u << 20);
    pb_t e = submit_envelope(&bp);
    ASSERT_EQ(wire_decode(e.b, e.n, 1, NULL, &a, &err), 0);
    ASSERT(a.submit.params.prepare_timeout == 0.25 && a.submit.params.prepare_memory == 3u << 20);
    char text[PARAMS_TEXT_MAX];
    ASSERT(params_format(&a.submit.params, text, sizeof text) > 0);
    ASSERT(strstr(text, "prepare_timeout=0x1p-2\n") && strstr(text, "prepare_memory=3145728\n"));
    wire_params_t q;
    ASSERT_EQ(params_parse(text, &q, &err), 0);
    ASSERT(q.prepare_timeout == 0.25 && q.prepare_memory == 3u << 20);
    wire_msg_clear(&a);
    free(e.b);
    /* out of range on the wire: refused at decoding */
    bp = (pb_t){0};
    pb_uint(&bp, 2, 4);
    pb_uint(&bp, 35, 12345);
    e = submit_envelope(&bp);
    expect_reject(e.b, e.n, NULL, "Submit.params.prepare_memory=12345");
    free(e.b);
}

/* vis_adapt on the wire (BakeParams 36, by the proto's field number):
 * 0 and 1e-9..1 accepted, anything else refused naming the field; a
 * params text round trip keeps its bits; to and from rad_opts_t. */
TEST(wire_params_vis_adapt)
{
    static const double bad[] = {-1, 1e-10, 1.0000001, NAN, INFINITY};
    wire_msg_t a;
    rb_err_t err = {{0}};
    for (size_t i = 0; i < RB_COUNTOF(bad); i++) {
        rnd_msg(WIRE_SUBMIT, &a);
        a.submit.params.vis_adapt = bad[i];
        int rc = wire_check(&a, NULL, &err);
        if (rc == 0 || !strstr(err.msg, "Submit.params") || !strstr(err.msg, "vis_adapt"))
            fprintf(stderr, "case %zu: got \"%s\"\n", i, rc ? err.msg : "(accepted)");
        ASSERT(rc < 0 && strstr(err.msg, "Submit.params") && strstr(err.msg, "vis_adapt"));
        wire_msg_clear(&a);
    }
    pb_t bp = {0};
    pb_uint(&bp, 2, 4);
    pb_f64(&bp, 5, 1e-3);
    pb_f64(&bp, 36, 0.01);
    pb_t e = submit_envelope(&bp);
    ASSERT_EQ(wire_decode(e.b, e.n, 1, NULL, &a, &err), 0);
    ASSERT(a.submit.params.vis_adapt == 0.01);
    char text[PARAMS_TEXT_MAX];
    ASSERT(params_format(&a.submit.params, text, sizeof text) > 0);
    ASSERT(strstr(text, "vis_adapt=0x1.47ae147ae147bp-7\n"));
    wire_params_t q;
    ASSERT_EQ(params_parse(text, &q, &err), 0);
    ASSERT(q.vis_adapt == 0.01);
    rad_opts_t ro;
    wire_params_to_rad_opts(&q, &ro);
    ASSERT(ro.vis_adapt == 0.01);
    ro.vis_adapt = 0.25;
    wire_params_from_rad_opts(&q, &ro);
    ASSERT(q.vis_adapt == 0.25);
    wire_msg_clear(&a);
    free(e.b);
}

/* Overshooting on the wire: BakeParams.overshoot (38) 0/1 through the
 * params text and rad_opts_t; an Iterate's ambient (16) exactly 3 finite
 * values >= 0 or none, and negative unshot only beside one; negative
 * received light decoded within +-(2^62-1) and merged only where the job
 * overshoots (signed_ok), its sums bounded either way. */
TEST(wire_overshoot_fields)
{
    wire_msg_t a;
    rb_err_t err = {{0}};
    rnd_msg(WIRE_SUBMIT, &a);
    a.submit.params.overshoot = 2;
    ASSERT(wire_check(&a, NULL, &err) < 0 && strstr(err.msg, "Submit.params.overshoot"));
    wire_msg_clear(&a);
    pb_t bp = {0};
    pb_uint(&bp, 2, 4);
    pb_f64(&bp, 5, 1e-3);
    pb_uint(&bp, 38, 1);
    pb_t e = submit_envelope(&bp);
    ASSERT_EQ(wire_decode(e.b, e.n, 1, NULL, &a, &err), 0);
    ASSERT_EQ(a.submit.params.overshoot, 1);
    char text[PARAMS_TEXT_MAX];
    ASSERT(params_format(&a.submit.params, text, sizeof text) > 0);
    ASSERT(strstr(text, "\novershoot=1\n"));
    wire_params_t q;
    ASSERT_EQ(params_parse(text, &q, &err), 0);
    ASSERT_EQ(q.overshoot, 1);
    rad_opts_t ro;
    wire_params_to_rad_opts(&q, &ro);
    ASSERT_EQ(ro.overshoot, 1);
    ro.overshoot = 0;
    wire_params_from_rad_opts(&q, &ro);
    ASSERT_EQ(q.overshoot, 0);
    wire_msg_clear(&a);
    free(e.b);

    /* Iterate: the ambient round trips; negative unshot only with it */
    wire_msg_t it, back;
    rnd_msg(WIRE_ITERATE, &it);
    it.iterate.has_ambient = 1;
    it.iterate.ambient = v3(0.5, 0, 1e-300);
    if (it.iterate.nchanged == 0) {
        wire_msg_clear(&it);
        rnd_msg(WIRE_ITERATE, &it);
        it.iterate.has_ambient = 1;
        it.iterate.ambient = v3(0.5, 0, 1e-300);
    }
    ASSERT(it.iterate.nchanged > 0);
    it.iterate.unshot[0] = v3(-0.125, 2, -1e-9);
    ASSERT_EQ(wire_check(&it, &test_dims, &err), 0);
    wire_buf_t wb = {0};
    ASSERT_EQ(wire_frame_encode(&it, &test_dims, 0, &wb, &err), 0);
    ASSERT_EQ(wire_decode(wb.data + WIRE_HEADER_BYTES, wb.len - WIRE_HEADER_BYTES, 1, &test_dims, &back, &err), 0);
    ASSERT(back.iterate.has_ambient == 1 && back.iterate.ambient.x == 0.5 && back.iterate.ambient.z == 1e-300);
    ASSERT(back.iterate.unshot[0].x == -0.125 && back.iterate.unshot[0].z == -1e-9);
    wire_msg_clear(&back);
    wire_buf_free(&wb);
    it.iterate.has_ambient = 0;
    it.iterate.ambient = v3(0, 0, 0);
    ASSERT(wire_check(&it, &test_dims, &err) < 0 && strstr(err.msg, "unshot"));
    it.iterate.unshot[0] = v3(1, 2, 3);
    ASSERT_EQ(wire_check(&it, &test_dims, &err), 0);
    it.iterate.has_ambient = 1;
    it.iterate.ambient = v3(-1, 0, 0);
    ASSERT(wire_check(&it, &test_dims, &err) < 0 && strstr(err.msg, "ambient"));
    it.iterate.ambient = v3(NAN, 0, 0);
    ASSERT(wire_check(&it, &test_dims, &err) < 0 && strstr(err.msg, "ambient"));
    it.iterate.has_ambient = 0;
    it.iterate.ambient = v3(1, 0, 0);
    ASSERT(wire_check(&it, &test_dims, &err) < 0 && strstr(err.msg, "ambient"));
    wire_msg_clear(&it);

    /* IterationResult: negative values within +-(2^62-1); merged only
     * with signed_ok, and never to a sum of 2^62 in magnitude */
    rad_delta_t *d = rad_delta_alloc(test_dims.npatches, 7, 40);
    int recv[2] = {1, 3};
    int64_t acc[6] = {-5, 0, 9, -(WIRE_ACC_LIMIT - 1), 1, 0};
    wire_msg_t r = {.type = WIRE_RESULT};
    r.result = (wire_result_t){.job_id = 1, .iteration = 7, .exp = 40, .receivers = recv, .nreceivers = 2, .acc = acc};
    ASSERT_EQ(wire_check(&r, &test_dims, &err), 0);
    ASSERT(wire_result_merge(&r.result, d, 0, &err) < 0 && strstr(err.msg, "below 0"));
    ASSERT(d->acc[3] == 0 && d->acc[9] == 0); /* unchanged */
    ASSERT_EQ(wire_result_merge(&r.result, d, 1, &err), 0);
    ASSERT(d->acc[3] == -5 && d->acc[5] == 9 && d->acc[9] == -(WIRE_ACC_LIMIT - 1));
    ASSERT(wire_result_merge(&r.result, d, 1, &err) < 0 && strstr(err.msg, "2^62")); /* -2 x (2^62 - 1) */
    acc[3] = -WIRE_ACC_LIMIT;
    ASSERT(wire_check(&r, &test_dims, &err) < 0 && strstr(err.msg, "out of range"));
    rad_delta_free(d);
}

/* patch_adapt on the wire (BakeParams 37): 0..REFINE_MAX_LEVELS accepted,
 * past it refused naming the field, decoded from the proto's field number,
 * and carried to and from the job input (which is what workers prepare). */
TEST(wire_params_patch_adapt)
{
    wire_msg_t a;
    rb_err_t err = {{0}};
    static const int bad[] = {-1, REFINE_MAX_LEVELS + 1, 1 << 20};
    for (size_t i = 0; i < RB_COUNTOF(bad); i++) {
        rnd_msg(WIRE_SUBMIT, &a);
        a.submit.params.patch_adapt = bad[i];
        int rc = wire_check(&a, NULL, &err);
        ASSERT(rc < 0 && strstr(err.msg, "Submit.params.patch_adapt"));
        wire_msg_clear(&a);
    }
    pb_t bp = {0};
    pb_uint(&bp, 2, 4);
    pb_f64(&bp, 5, 1e-3);
    pb_uint(&bp, 37, 3);
    pb_t e = submit_envelope(&bp);
    ASSERT_EQ(wire_decode(e.b, e.n, 1, NULL, &a, &err), 0);
    ASSERT_EQ(a.submit.params.patch_adapt, 3);
    job_input_t in = {0};
    wire_params_to_job_input(&a.submit.params, &in);
    ASSERT_EQ(in.patch_adapt, 3);
    ASSERT_EQ(wire_params_match_job_input(&a.submit.params, &in, &err), 0);
    in.patch_adapt = 2;
    ASSERT(wire_params_match_job_input(&a.submit.params, &in, &err) < 0 && strstr(err.msg, "patch_adapt"));
    wire_params_t q = a.submit.params;
    ASSERT_EQ(wire_params_from_job_input(&q, &in, &err), 0);
    ASSERT_EQ(q.patch_adapt, 2);
    wire_msg_clear(&a);
    free(e.b);
    bp = (pb_t){0};
    pb_uint(&bp, 2, 4);
    pb_uint(&bp, 37, REFINE_MAX_LEVELS + 1);
    e = submit_envelope(&bp);
    expect_reject(e.b, e.n, NULL, "Submit.params.patch_adapt");
    free(e.b);
}

/* A compiled level's options on the wire: each bound refused with a
 * message naming the field, the bounds themselves accepted, and a
 * BakeParams from the proto's field numbers (23..32) decoded into them. */
TEST(wire_params_level_options_checked)
{
    wire_msg_t a;
    rb_err_t err = {{0}};
    static const struct {
        int field;        /* which to set */
        double v;
        const char *want;
    } bad[] = {
        {0, -1, "Submit.params.minlight=-1: want 0..255"},
        {0, 255.5, "Submit.params.minlight=255.5"},
        {0, NAN, "Submit.params.minlight=nan"},
        {1, 2, "Submit.params.bspx=2 out of range"},
        {2, -1, "Submit.params.no_lit=-1 out of range"},
        {3, 2, "Submit.params.physical=2: want 0 or 1"},
        {4, 100.5, "Submit.params.bounce_scale=100.5: want 0 or 1e-06..100"},
        {4, -0.5, "Submit.params.bounce_scale=-0.5"},
        {4, INFINITY, "Submit.params.bounce_scale=inf"},
        {5, 3, "Submit.params.dirt=3: want 0 or 1"},
        {6, 0.0001, "Submit.params.dirt_depth=0.0001"},
        {7, 101, "Submit.params.dirt_scale=101"},
        {8, NAN, "Submit.params.dirt_gain=nan"},
        {9, 90.5, "Submit.params.dirt_angle=90.5: want 0 or 1..90"},
    };
    for (size_t i = 0; i < RB_COUNTOF(bad); i++) {
        rnd_msg(WIRE_SUBMIT, &a);
        wire_params_t *p = &a.submit.params;
        switch (bad[i].field) {
        case 0: p->minlight = bad[i].v; break;
        case 1: p->bspx = (int)bad[i].v; break;
        case 2: p->no_lit = (int)bad[i].v; break;
        case 3: p->level.physical = (int)bad[i].v; break;
        case 4: p->level.bounce_scale = bad[i].v; break;
        case 5: p->level.dirt = (int)bad[i].v; break;
        case 6: p->level.dirt_depth = bad[i].v; break;
        case 7: p->level.dirt_scale = bad[i].v; break;
        case 8: p->level.dirt_gain = bad[i].v; break;
        case 9: p->level.dirt_angle = bad[i].v; break;
        }
        int rc = wire_check(&a, NULL, &err);
        if (rc == 0 || !strstr(err.msg, bad[i].want))
            fprintf(stderr, "case %zu: got \"%s\", want \"%s\"\n", i, rc ? err.msg : "(accepted)", bad[i].want);
        ASSERT(rc < 0 && strstr(err.msg, bad[i].want));
        /* the encoder refuses to send it too */
        wire_buf_t b = {0};
        ASSERT(wire_frame_encode(&a, NULL, 0, &b, &err) < 0);
        wire_msg_clear(&a);
    }
    /* the bounds themselves pass, on Submit and on Assign */
    rnd_msg(WIRE_SUBMIT, &a);
    a.submit.params.minlight = 255;
    a.submit.params.bspx = a.submit.params.no_lit = 1;
    a.submit.params.level = (job_level_opts_t){.physical = 1, .bounce_scale = 100, .dirt = 1, .dirt_depth = 1e6,
                                               .dirt_scale = 1e-3, .dirt_gain = 100, .dirt_angle = 1};
    ASSERT_EQ(wire_check(&a, NULL, &err), 0);
    wire_msg_clear(&a);
    /* a preview size a client chooses is bounded in pixels, not only per
     * side: 32767 x 32767 passes each side's check and would take the
     * server 12.9 GB to render */
    rnd_msg(WIRE_SUBMIT, &a);
    a.submit.params.width = a.submit.params.height = 32767;
    ASSERT(wire_check(&a, NULL, &err) == RB_ELIMIT && strstr(err.msg, "Submit.params: preview size 32767x32767"));
    a.submit.params.width = 4096, a.submit.params.height = 4097;
    ASSERT(wire_check(&a, NULL, &err) == RB_ELIMIT && strstr(err.msg, "over the limit of 16777216"));
    a.submit.params.width = 8192, a.submit.params.height = 2048; /* the same pixels in another shape */
    ASSERT_EQ(wire_check(&a, NULL, &err), 0);
    wire_msg_clear(&a);
    rnd_msg(WIRE_ASSIGN, &a);
    a.assign.params.level.dirt_angle = 91;
    ASSERT(wire_check(&a, &test_dims, &err) < 0 && strstr(err.msg, "Assign.params.dirt_angle=91"));
    wire_msg_clear(&a);

    /* From the proto's field numbers: BakeParams {vis_rays 4, physical 23,
     * bounce_scale 24, dirt 25, dirt_angle 29, minlight 30, bspx 31,
     * no_lit 32} inside Submit {scene_name, format BSP, scene, params}. */
    pb_t bp = {0};
    pb_uint(&bp, 2, 4);
    pb_f64(&bp, 5, 1e-3);
    pb_uint(&bp, 23, 1);
    pb_f64(&bp, 24, 1.5);
    pb_uint(&bp, 25, 1);
    pb_f64(&bp, 29, 45);
    pb_f64(&bp, 30, 16);
    pb_uint(&bp, 31, 1);
    pb_uint(&bp, 32, 1);
    pb_t sub = {0};
    pb_lenfield(&sub, 1, "q1.bsp", 6);
    pb_uint(&sub, 2, 3);
    pb_lenfield(&sub, 3, "IBSP", 4);
    pb_sub(&sub, 5, &bp);
    pb_t e = pb_envelope(WIRE_VERSION, 20, &sub);
    ASSERT_EQ(wire_decode(e.b, e.n, 1, NULL, &a, &err), 0);
    const wire_params_t *q = &a.submit.params;
    ASSERT(a.submit.format == WIRE_FORMAT_BSP && q->level.physical == 1 && q->level.bounce_scale == 1.5 &&
           q->level.dirt == 1 && q->level.dirt_depth == 0 && q->level.dirt_angle == 45 && q->minlight == 16 &&
           q->bspx == 1 && q->no_lit == 1);
    /* and our encoder writes those bytes back, field for field */
    wire_buf_t b = {0};
    ASSERT_EQ(wire_frame_encode(&a, NULL, 0, &b, &err), 0);
    ASSERT(same_bytes(b.data + WIRE_HEADER_BYTES, b.len - WIRE_HEADER_BYTES, e.b, e.n));
    wire_buf_free(&b);
    wire_msg_clear(&a);
    /* out of range on the wire: refused at decoding */
    bp = (pb_t){0};
    pb_uint(&bp, 2, 4);
    pb_f64(&bp, 30, 300);
    sub = (pb_t){0};
    pb_lenfield(&sub, 1, "q1.bsp", 6);
    pb_uint(&sub, 2, 3);
    pb_lenfield(&sub, 3, "IBSP", 4);
    pb_sub(&sub, 5, &bp);
    free(e.b);
    e = pb_envelope(WIRE_VERSION, 20, &sub);
    expect_reject(e.b, e.n, NULL, "Submit.params.minlight=300: want 0..255");
    free(e.b);
}

/* rb_err_set keeps the code beside the message, so a constructor that
 * returns NULL still tells which failure it was. */
TEST(wire_rb_err_keeps_the_code)
{
    rb_err_t err = {{0}};
    ASSERT_EQ(err.code, RB_OK);
    ASSERT_EQ(rb_err_set(&err, RB_ELIMIT, "x %d", 1), RB_ELIMIT);
    ASSERT(err.code == RB_ELIMIT && !strcmp(err.msg, "x 1"));
    ASSERT_EQ(rb_err_set(NULL, RB_EIO, "nothing"), RB_EIO);
    wire_conn_opts_t o = wire_conn_opts_default(WIRE_ROLE_CLIENT);
    o.server = "127.0.0.1:"; /* an empty port */
    ASSERT(wire_conn_open(&o, &err) == NULL);
    ASSERT_EQ(err.code, RB_EINVAL);
}

TEST(wire_roundtrip_every_type)
{
    for (int t = WIRE_HELLO; t < WIRE_NTYPES; t++) {
        size_t total = 0;
        for (int round = 0; round < 40; round++) {
            wire_msg_t m, d;
            rb_err_t err = {{0}};
            rnd_msg((wire_type_t)t, &m);
            if (wire_check(&m, &test_dims, &err) != 0) {
                fprintf(stderr, "%s: %s\n", wire_type_name((wire_type_t)t), err.msg);
                ASSERT(0);
            }
            wire_buf_t b = {0};
            ASSERT_EQ(wire_frame_encode(&m, &test_dims, 0, &b, &err), 0);
            size_t sized = 0; /* what the frame will take, without packing it */
            ASSERT_EQ(wire_frame_size(&m, &test_dims, 0, &sized, &err), 0);
            ASSERT_EQ(sized, b.len);
            int rc = decode_frame(&b, &test_dims, &d, &err);
            if (rc != 0)
                fprintf(stderr, "%s: %s\n", wire_type_name((wire_type_t)t), err.msg);
            ASSERT_EQ(rc, 0);
            ASSERT(same_msg(&m, &d));
            /* The same bytes again from the decoded copy. */
            wire_buf_t b2 = {0};
            ASSERT_EQ(wire_frame_encode(&d, &test_dims, 0, &b2, &err), 0);
            ASSERT(same_bytes(b.data, b.len, b2.data, b2.len));
            total += b.len;
            wire_buf_free(&b);
            wire_buf_free(&b2);
            wire_msg_clear(&m);
            wire_msg_clear(&d);
        }
        ASSERT(total > 0);
    }
    ASSERT(!strcmp(wire_type_name(WIRE_RESULT), "IterationResult"));
}

/* Our encoder writes what the proto says, byte for byte: compare with the
 * frames written here from the encoding rules (protobuf-c writes fields in
 * number order, as below). */
TEST(wire_encoding_matches_the_proto)
{
    /* IterationResult: receivers 3, 5, 10 as gaps 3, 2, 5; r values 7, 4, 4
     * as differences 7, -3, 0; g 0, 2^62-1, 1 and b 1, 1, 1 (L = 2^62):
     * coding 1, each minus its prediction r[i] x c[i-1] / r[i-1] (r[0]
     * for the first), truncated: g's predictions 7, 4 x 0 / 7 = 0,
     * 4 x (L-1) / 4 = L-1, so -7, L-1, 2-L; b's 7, 4 x 1 / 7 = 0,
     * 4 x 1 / 4 = 1, so -6, 1, 0. */
    wire_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = WIRE_RESULT;
    int shooters[] = {4, 5}, lights[] = {1}, recv[] = {3, 5, 10};
    int64_t acc[] = {7, 0, 1, 4, WIRE_ACC_LIMIT - 1, 1, 4, 1, 1};
    m.result = (wire_result_t){.job_id = 77, .iteration = 9, .exp = -3, .shooters = shooters, .nshooters = 2,
                               .light_shooters = lights, .nlight_shooters = 1, .rays = 1000, .receivers = recv,
                               .nreceivers = 3, .acc = acc};
    pb_t r = {0};
    pb_uint(&r, 1, 77);
    pb_uint(&r, 2, 9);
    pb_uint(&r, 3, zigzag(-3));
    pb_packed(&r, 4, (int64_t[]){4, 1}, 2, 0);
    pb_packed(&r, 5, (int64_t[]){1}, 1, 0);
    pb_uint(&r, 6, 1000);
    pb_packed(&r, 7, (int64_t[]){3, 2, 5}, 3, 0);
    pb_t r0 = r; /* the fields before the values, for coding 0 below */
    r0.b = malloc(r.n);
    memcpy(r0.b, r.b, r.n);
    r0.cap = r.n;
    pb_packed(&r, 8, (int64_t[]){7, -3, 0}, 3, 1);
    pb_packed(&r, 9, (int64_t[]){-7, WIRE_ACC_LIMIT - 1, 2 - WIRE_ACC_LIMIT}, 3, 1);
    pb_packed(&r, 10, (int64_t[]){-6, 1, 0}, 3, 1);
    pb_uint(&r, 13, 1);
    pb_t e = pb_envelope(WIRE_VERSION, 43, &r);
    wire_buf_t b = {0};
    rb_err_t err;
    ASSERT_EQ(wire_frame_encode(&m, NULL, 0, &b, &err), 0);
    ASSERT_EQ(b.len, e.n + 4);
    ASSERT(b.data[0] == 0 && b.data[1] == 0 && b.data[2] == (e.n >> 8) && b.data[3] == (e.n & 0xff));
    ASSERT(!memcmp(b.data + 4, e.b, e.n));
    wire_msg_t d;
    ASSERT_EQ(wire_decode(e.b, e.n, 1, &test_dims, &d, &err), 0);
    ASSERT(same_msg(&m, &d));
    wire_msg_clear(&d);
    free(e.b);
    /* Coding 0 (field 13 left out): g and b as r, each minus the previous
     * receiver's; the same values decode. */
    pb_packed(&r0, 8, (int64_t[]){7, -3, 0}, 3, 1);
    pb_packed(&r0, 9, (int64_t[]){0, WIRE_ACC_LIMIT - 1, 1 - (WIRE_ACC_LIMIT - 1)}, 3, 1);
    pb_packed(&r0, 10, (int64_t[]){1, 0, 0}, 3, 1);
    e = pb_envelope(WIRE_VERSION, 43, &r0);
    ASSERT_EQ(wire_decode(e.b, e.n, 1, &test_dims, &d, &err), 0);
    ASSERT(same_msg(&m, &d));
    wire_msg_clear(&d);
    free(e.b);
    /* Coding 2 is nobody's: refused, naming the field (pb_envelope took
     * r0's bytes, so this body is the coding alone). */
    pb_uint(&r0, 13, 2);
    e = pb_envelope(WIRE_VERSION, 43, &r0);
    ASSERT(wire_decode(e.b, e.n, 1, &test_dims, &d, &err) != 0);
    ASSERT(strstr(err.msg, "IterationResult.coding=2"));
    free(e.b);
    free(r0.b);
    wire_buf_free(&b);

    /* Hello {role worker, name "w1", software "", threads 8}: proto3 leaves
     * out empty strings. */
    memset(&m, 0, sizeof m);
    m.type = WIRE_HELLO;
    m.hello.role = WIRE_ROLE_WORKER;
    strcpy(m.hello.name, "w1");
    m.hello.threads = 8;
    memset(m.hello.kx, 0xa5, WIRE_KX_BYTES);
    pb_t h = {0};
    pb_uint(&h, 1, 2);
    pb_lenfield(&h, 2, "w1", 2);
    pb_uint(&h, 4, 8);
    pb_lenfield(&h, 5, (const char *)m.hello.kx, WIRE_KX_BYTES);
    e = pb_envelope(WIRE_VERSION, 10, &h);
    ASSERT_EQ(wire_frame_encode(&m, NULL, 0, &b, &err), 0);
    ASSERT(same_bytes(b.data + 4, b.len - 4, e.b, e.n));
    free(e.b);
    wire_buf_free(&b);
}

/* The reduction tree's fields and messages, byte for byte as the proto
 * numbers them (fields in number order, proto3 defaults left out). */
/* m encodes to exactly the Envelope with body field `field` holding the
 * hand-built body (which is then reset), and that Envelope decodes back to
 * m; dims as both sides check it. */
static void same_as_proto(const wire_msg_t *m, const wire_dims_t *dims, int field, pb_t *body)
{
    rb_err_t err;
    wire_buf_t b = {0};
    wire_msg_t d;
    pb_t e = pb_envelope(WIRE_VERSION, field, body);
    ASSERT_EQ(wire_frame_encode(m, dims, 0, &b, &err), 0);
    ASSERT(same_bytes(b.data + 4, b.len - 4, e.b, e.n));
    ASSERT_EQ(wire_decode(e.b, e.n, 1, dims, &d, &err), 0);
    ASSERT(same_msg(m, &d));
    wire_msg_clear(&d);
    free(e.b);
    wire_buf_free(&b);
}

TEST(wire_tree_fields_match_the_proto)
{
    wire_msg_t m;

    /* Iterate {job 5, iteration 3, exp -7, share 4, tree, parent, parent_share 1,
     * children 6, 9, 200 (gaps 6, 3, 191), key 1..32, wait 250, parent_wait 900} */
    int children[] = {6, 9, 200};
    memset(&m, 0, sizeof m);
    m.type = WIRE_ITERATE;
    m.iterate = (wire_iterate_t){.job_id = 5, .iteration = 3, .exp = -7, .share = 4, .tree = 1, .parent_share = 1,
                                 .children = children, .nchildren = 3, .wait_ms = 250, .parent_wait_ms = 900};
    strcpy(m.iterate.parent, "10.0.0.2:7744");
    for (int i = 0; i < WIRE_TREE_KEY_BYTES; i++)
        m.iterate.tree_key[i] = (uint8_t)(i + 1);
    pb_t it = {0};
    pb_uint(&it, 1, 5);
    pb_uint(&it, 2, 3);
    pb_uint(&it, 3, zigzag(-7));
    pb_uint(&it, 8, 4);
    pb_uint(&it, 9, 1);
    pb_lenfield(&it, 10, "10.0.0.2:7744", 13);
    pb_uint(&it, 11, 1);
    pb_packed(&it, 12, (int64_t[]){6, 3, 191}, 3, 0);
    pb_lenfield(&it, 13, m.iterate.tree_key, WIRE_TREE_KEY_BYTES);
    pb_uint(&it, 14, 250);
    pb_uint(&it, 15, 900);
    same_as_proto(&m, &test_dims, 42, &it);

    /* Outside a tree only the share travels: no key, no tree fields. */
    memset(&m, 0, sizeof m);
    m.type = WIRE_ITERATE;
    m.iterate = (wire_iterate_t){.job_id = 5, .iteration = 3, .share = 12};
    pb_uint(&it, 1, 5);
    pb_uint(&it, 2, 3);
    pb_uint(&it, 8, 12);
    same_as_proto(&m, &test_dims, 42, &it);

    /* IterationResult {job 5, iteration 3, shares 2, 3, 65535 (gaps 2, 1, 65532),
     * peer_bytes 123456789012} */
    int shares[] = {2, 3, WIRE_MAX_SHARES - 1};
    memset(&m, 0, sizeof m);
    m.type = WIRE_RESULT;
    m.result = (wire_result_t){.job_id = 5, .iteration = 3, .shares = shares, .nshares = 3,
                               .peer_bytes = 123456789012ull};
    pb_t r = {0};
    pb_uint(&r, 1, 5);
    pb_uint(&r, 2, 3);
    pb_packed(&r, 11, (int64_t[]){2, 1, 65532}, 3, 0);
    pb_uint(&r, 12, 123456789012ull);
    same_as_proto(&m, &test_dims, 43, &r);

    /* Hello {worker "w1", threads 8, kx, peer_port 7744} */
    memset(&m, 0, sizeof m);
    m.type = WIRE_HELLO;
    m.hello.role = WIRE_ROLE_WORKER;
    strcpy(m.hello.name, "w1");
    m.hello.threads = 8;
    memset(m.hello.kx, 0xa5, WIRE_KX_BYTES);
    m.hello.peer_port = 7744;
    pb_t h = {0};
    pb_uint(&h, 1, 2);
    pb_lenfield(&h, 2, "w1", 2);
    pb_uint(&h, 4, 8);
    pb_lenfield(&h, 5, (const char *)m.hello.kx, WIRE_KX_BYTES);
    pb_uint(&h, 6, 7744);
    same_as_proto(&m, NULL, 10, &h);

    /* Partial {job 5, iteration 3, share 2, parent_share 0 (left out), sealed 17 x 0xab}: body 45 */
    uint8_t sealed[WIRE_PARTIAL_MIN_SEALED];
    memset(sealed, 0xab, sizeof sealed);
    memset(&m, 0, sizeof m);
    m.type = WIRE_PARTIAL;
    m.partial = (wire_partial_t){.job_id = 5, .iteration = 3, .share = 2, .sealed = sealed, .nsealed = sizeof sealed};
    pb_t p = {0};
    pb_uint(&p, 1, 5);
    pb_uint(&p, 2, 3);
    pb_uint(&p, 3, 2);
    pb_lenfield(&p, 5, sealed, sizeof sealed);
    same_as_proto(&m, NULL, 45, &p);

    /* PartialTaken {job 5, iteration 3, share 65535}: body 46 */
    memset(&m, 0, sizeof m);
    m.type = WIRE_PARTIAL_TAKEN;
    m.partial_taken = (wire_partial_taken_t){.job_id = 5, .iteration = 3, .share = WIRE_MAX_SHARES - 1};
    pb_uint(&p, 1, 5);
    pb_uint(&p, 2, 3);
    pb_uint(&p, 3, WIRE_MAX_SHARES - 1);
    same_as_proto(&m, NULL, 46, &p);
    ASSERT(!strcmp(wire_type_name(WIRE_PARTIAL), "Partial") && !strcmp(wire_type_name(WIRE_PARTIAL_TAKEN), "PartialTaken"));
}

TEST(wire_encode_limits)
{
    wire_msg_t m;
    rb_err_t err = {{0}};
    rnd_msg(WIRE_HEARTBEAT, &m);
    uint8_t small[6], big[64];
    size_t len = 0;
    ASSERT_EQ(wire_frame_encode_to(&m, NULL, 0, small, sizeof small, &len, &err), RB_ELIMIT);
    ASSERT(len > sizeof small && strstr(err.msg, "does not fit"));
    size_t need = len;
    ASSERT_EQ(wire_frame_encode_to(&m, NULL, 0, big, sizeof big, &len, &err), 0);
    ASSERT_EQ(len, need);
    wire_buf_t b = {0};
    ASSERT_EQ(wire_frame_encode(&m, NULL, 0, &b, &err), 0);
    ASSERT(same_bytes(b.data, b.len, big, len));
    /* Two frames append. */
    ASSERT_EQ(wire_frame_encode(&m, NULL, 0, &b, &err), 0);
    ASSERT_EQ(b.len, 2 * len);
    wire_buf_free(&b);

    /* Over the frame limit. */
    rnd_msg(WIRE_SUBMIT, &m);
    free(m.submit.scene);
    m.submit.scene_len = 5000;
    m.submit.scene = calloc(5000, 1);
    ASSERT_EQ(wire_frame_encode(&m, NULL, 4096, &b, &err), RB_ELIMIT);
    ASSERT(strstr(err.msg, "Submit") && strstr(err.msg, "4096"));
    ASSERT_EQ(b.len, 0);
    wire_msg_clear(&m);

    /* What a peer would refuse is not sent. */
    memset(&m, 0, sizeof m);
    m.type = WIRE_HELLO;
    m.hello.role = WIRE_ROLE_CLIENT;
    ASSERT_EQ(wire_frame_encode(&m, NULL, 0, &b, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "Hello.name is empty"));
    strcpy(m.hello.name, "bad\x01name");
    ASSERT(wire_frame_encode(&m, NULL, 0, &b, &err) < 0 && strstr(err.msg, "Hello.name"));
    ASSERT_EQ(b.len, 0);
}

/* ---- the reader ---------------------------------------------------------------------- */

/* A stream of frames of every type, and the payload offsets. */
static wire_buf_t make_stream(int nframes, size_t *starts, size_t *lens)
{
    wire_buf_t b = {0};
    for (int i = 0; i < nframes; i++) {
        wire_msg_t m;
        rb_err_t err;
        rnd_msg((wire_type_t)(WIRE_HELLO + i % (WIRE_NTYPES - WIRE_HELLO)), &m);
        size_t at = b.len;
        ASSERT_EQ(wire_frame_encode(&m, &test_dims, 0, &b, &err), 0);
        starts[i] = at + 4;
        lens[i] = b.len - at - 4;
        wire_msg_clear(&m);
    }
    return b;
}

/* Feed stream s in chunks from chunk(); check each frame against the
 * expected payloads, and the buffer against the limit. */
static void feed_all(const wire_buf_t *s, const size_t *starts, const size_t *lens, int nframes, size_t (*chunk)(void))
{
    wire_reader_t rd;
    wire_reader_init(&rd, 0);
    size_t off = 0;
    int got = 0;
    while (off < s->len) {
        size_t want = chunk(), n = RB_MIN(want, s->len - off), used;
        rb_err_t err;
        while (n > 0) {
            int rc = wire_reader_feed(&rd, s->data + off, n, &used, &err);
            ASSERT(rc == 0 || rc == 1);
            ASSERT(used <= n);
            ASSERT(wire_reader_buffered(&rd) <= rd.max_frame);
            off += used;
            n -= used;
            if (rc == 1) {
                size_t len;
                const uint8_t *f = wire_reader_frame(&rd, &len);
                if (got >= nframes || !f || len != lens[got] || memcmp(f, s->data + starts[got], len))
                    fprintf(stderr, "frame %d: len %zu, want %zu\n", got, len, got < nframes ? lens[got] : 0);
                ASSERT(got < nframes);
                ASSERT(f && len == lens[got] && !memcmp(f, s->data + starts[got], len));
                wire_msg_t m;
                ASSERT_EQ(wire_decode(f, len, rd.frames, &test_dims, &m, &err), 0);
                ASSERT_EQ(rd.frames, got + 1);
                wire_msg_clear(&m);
                got++;
            } else {
                ASSERT_EQ(n, 0);
            }
        }
    }
    ASSERT_EQ(got, nframes);
    ASSERT_EQ(rd.offset, s->len);
    rb_err_t err;
    ASSERT_EQ(wire_reader_eof(&rd, &err), 0);
    wire_reader_free(&rd);
}

static size_t chunk_one(void)
{
    return 1;
}
static size_t chunk_all(void)
{
    return SIZE_MAX;
}
static size_t chunk_random(void)
{
    return (size_t)rndi(1, 700);
}

TEST(wire_reader_any_split)
{
    enum { N = 60 };
    size_t starts[N], lens[N];
    wire_buf_t s = make_stream(N, starts, lens);
    feed_all(&s, starts, lens, N, chunk_all);
    feed_all(&s, starts, lens, N, chunk_one);
    for (int k = 0; k < 5; k++)
        feed_all(&s, starts, lens, N, chunk_random);
    wire_buf_free(&s);
}

TEST(wire_reader_oversized_refused_before_buffering)
{
    rb_err_t err = {{0}};
    size_t used;
    /* 4 GiB - 1 announced: refused on the header's last byte. */
    wire_reader_t rd;
    wire_reader_init(&rd, 0);
    uint8_t huge[] = {0xff, 0xff, 0xff, 0xff, 1, 2, 3};
    ASSERT_EQ(wire_reader_feed(&rd, huge, sizeof huge, &used, &err), RB_ELIMIT);
    ASSERT_EQ(used, 4);
    ASSERT_EQ(wire_reader_buffered(&rd), 0);
    ASSERT(strstr(err.msg, "frame 1") && strstr(err.msg, "4294967295") && strstr(err.msg, "67108864"));
    ASSERT_EQ(wire_reader_feed(&rd, huge + 4, 3, &used, &err), RB_EPARSE); /* stays failed */
    wire_reader_free(&rd);

    /* One byte over a 1 KiB limit, fed byte by byte; exactly the limit is fine. */
    wire_reader_init(&rd, 1024);
    ASSERT_EQ(rd.max_frame, 1024);
    uint8_t over[] = {0, 0, 4, 1};
    int rc = 0;
    for (int i = 0; i < 4; i++) {
        rc = wire_reader_feed(&rd, over + i, 1, &used, &err);
        ASSERT(i == 3 ? rc == RB_ELIMIT : rc == 0);
    }
    ASSERT_EQ(wire_reader_buffered(&rd), 0);
    wire_reader_free(&rd);
    wire_reader_init(&rd, 1024);
    uint8_t *at = calloc(1028, 1);
    at[2] = 4; /* 1024 */
    for (int i = 0; i < 1028; i++) {
        rc = wire_reader_feed(&rd, at + i, 1, &used, &err);
        ASSERT(rc == (i == 1027 ? 1 : 0));
        ASSERT(wire_reader_buffered(&rd) <= 1024);
    }
    free(at);
    wire_reader_free(&rd);

    /* A peer that announces 60 MiB and sends 100 bytes costs what it sent
     * (rounded up to the first 4 KiB), not 60 MiB. */
    wire_reader_init(&rd, 0);
    uint8_t head[104] = {0x03, 0xc0, 0, 0};
    ASSERT_EQ(wire_reader_feed(&rd, head, sizeof head, &used, &err), 0);
    ASSERT(wire_reader_buffered(&rd) <= 4096);
    ASSERT_EQ(wire_reader_eof(&rd, &err), RB_EPARSE);
    ASSERT(strstr(err.msg, "truncated frame 1: 100 of 62914560 payload bytes"));
    wire_reader_free(&rd);
}

TEST(wire_reader_truncated_at_eof)
{
    size_t starts[3], lens[3];
    wire_buf_t s = make_stream(3, starts, lens);
    for (size_t cut = 0; cut <= s.len; cut++) {
        wire_reader_t rd;
        wire_reader_init(&rd, 0);
        size_t off = 0, used;
        rb_err_t err = {{0}};
        int frames = 0;
        while (off < cut) {
            int rc = wire_reader_feed(&rd, s.data + off, cut - off, &used, &err);
            ASSERT(rc >= 0);
            frames += rc;
            off += used;
        }
        /* The boundaries are the frame starts less their headers, and the end. */
        int boundary = cut == s.len || cut == starts[0] - 4 || cut == starts[1] - 4 || cut == starts[2] - 4;
        int rc = wire_reader_eof(&rd, &err);
        if (boundary) {
            ASSERT_EQ(rc, 0);
        } else {
            ASSERT_EQ(rc, RB_EPARSE);
            char want[32];
            snprintf(want, sizeof want, "truncated frame %d: ", frames + 1);
            ASSERT(strstr(err.msg, want));
            size_t into = cut - (starts[frames] - 4);
            ASSERT(strstr(err.msg, into < 4 ? "of 4 header bytes" : "payload bytes"));
        }
        wire_reader_free(&rd);
    }
    wire_buf_free(&s);
}

/* ---- hostile frames --------------------------------------------------------------------- */

TEST(wire_garbage_never_crashes)
{
    int rejected = 0, frames = 0;
    for (int round = 0; round < 3000; round++) {
        size_t n = (size_t)rndi(0, 600);
        uint8_t *g = rnd_bytes(n);
        if (round % 2) { /* a plausible header, so the payload reaches the decoder */
            if (n >= 4) {
                g[0] = g[1] = 0;
                g[2] = (uint8_t)((n - 4) >> 8);
                g[3] = (uint8_t)(n - 4);
            }
            if (round % 4 == 1 && n >= 6) {
                g[4] = 0x08; /* version 1, then garbage */
                g[5] = 0x01;
            }
        }
        wire_reader_t rd;
        wire_reader_init(&rd, 4096);
        size_t off = 0, used;
        rb_err_t err = {{0}};
        while (off < n) {
            int rc = wire_reader_feed(&rd, g + off, n - off, &used, &err);
            off += used;
            if (rc < 0) {
                ASSERT(err.msg[0]);
                rejected++;
                break;
            }
            if (rc == 1) {
                size_t len;
                const uint8_t *f = wire_reader_frame(&rd, &len);
                wire_msg_t m;
                frames++;
                err.msg[0] = 0;
                if (wire_decode(f, len, rd.frames, NULL, &m, &err) < 0) {
                    ASSERT(!strncmp(err.msg, "frame ", 6));
                    ASSERT_EQ(m.type, WIRE_NONE);
                    rejected++;
                    break;
                }
                ASSERT_EQ(wire_check(&m, NULL, &err), 0);
                wire_msg_clear(&m);
            }
        }
        wire_reader_free(&rd);
        free(g);
    }
    printf("garbage: %d frames reached the decoder, %d streams refused\n", frames, rejected);
    ASSERT(frames > 1000 && rejected > 2000);

    /* Valid frames with bytes flipped: decoded or refused, never a crash,
     * and whatever decodes passes the checks. */
    int ok = 0, bad = 0;
    for (int round = 0; round < 3000; round++) {
        wire_msg_t m, d;
        rb_err_t err;
        rnd_msg((wire_type_t)rndi(WIRE_HELLO, WIRE_NTYPES - 1), &m);
        wire_buf_t b = {0};
        ASSERT_EQ(wire_frame_encode(&m, &test_dims, 0, &b, &err), 0);
        wire_msg_clear(&m);
        for (int k = rndi(1, 4); k > 0; k--)
            b.data[4 + rnd() % (b.len - 4)] ^= (uint8_t)(1u << rndi(0, 7));
        if (wire_decode(b.data + 4, b.len - 4, 1, &test_dims, &d, &err) == 0) {
            ASSERT_EQ(wire_check(&d, &test_dims, &err), 0);
            wire_msg_clear(&d);
            ok++;
        } else {
            bad++;
        }
        wire_buf_free(&b);
    }
    printf("flipped bits: %d still valid, %d refused\n", ok, bad);
    ASSERT(bad > 100);
}

TEST(wire_reject_version_and_body)
{
    /* Version 2, with a valid Heartbeat. */
    pb_t hb = {0};
    pb_uint(&hb, 1, 5);
    pb_t e = pb_envelope(WIRE_VERSION + 1, 15, &hb);
    expect_reject(e.b, e.n, NULL, "protocol version 3, this peer speaks version 2");
    free(e.b);
    pb_uint(&hb, 1, 5); /* pb_envelope took the body */
    e = pb_envelope(1, 15, &hb); /* an older peer's */
    expect_reject(e.b, e.n, NULL, "protocol version 1, this peer speaks version 2");
    free(e.b);
    /* Version 0: an empty frame. */
    expect_reject((const uint8_t *)"", 0, NULL, "protocol version 0");
    /* No body. */
    expect_reject((const uint8_t[]){0x08, WIRE_VERSION}, 2, NULL, "no body");
    /* Two bodies: a Heartbeat and a Status; and one body twice. */
    pb_t a = {0}, b = {0};
    pb_uint(&a, 1, 5);
    pb_uint(&b, 1, 9);
    e = pb_envelope(WIRE_VERSION, 15, &a);
    pb_sub(&e, 21, &b);
    expect_reject(e.b, e.n, NULL, "two bodies (heartbeat and status)");
    free(e.b);
    pb_uint(&a, 1, 5);
    pb_uint(&b, 1, 6);
    e = pb_envelope(WIRE_VERSION, 15, &a);
    pb_sub(&e, 15, &b);
    expect_reject(e.b, e.n, NULL, "field heartbeat (15) appears twice");
    free(e.b);
    /* Version twice. */
    pb_uint(&a, 1, 5);
    e = pb_envelope(WIRE_VERSION, 15, &a);
    pb_uint(&e, 1, 1);
    expect_reject(e.b, e.n, NULL, "field version (1) appears twice");
    free(e.b);
    /* An unknown body and an unknown field inside a known body. */
    pb_uint(&a, 1, 5);
    e = pb_envelope(WIRE_VERSION, 16, &a);
    expect_reject(e.b, e.n, NULL, "Envelope: unknown field 16");
    free(e.b);
    pb_uint(&a, 1, 1);
    pb_lenfield(&a, 2, "a", 1);
    pb_uint(&a, 9, 5);
    e = pb_envelope(WIRE_VERSION, 10, &a);
    expect_reject(e.b, e.n, NULL, "Hello: unknown field 9");
    free(e.b);
    /* Malformed protobuf: a length past the end, inside the body. */
    expect_reject((const uint8_t[]){0x08, WIRE_VERSION, 0x7a, 0x05, 0x08}, 5, NULL, "runs past the frame");
    expect_reject((const uint8_t[]){0x08, WIRE_VERSION, 0x7a, 0x02, 0x0a, 0x09}, 6, NULL, "malformed protobuf");
    /* A body that is there but empty where content is required. */
    pb_t s = {0};
    pb_lenfield(&s, 1, "x.obj", 5);
    pb_uint(&s, 2, 1);
    pb_lenfield(&s, 3, "v", 1);
    e = pb_envelope(WIRE_VERSION, 20, &s);
    expect_reject(e.b, e.n, NULL, "Submit.params missing");
    free(e.b);
}

/* An IterationResult frame from raw gaps and r/g/b differences. */
static pb_t raw_result(const int64_t *gaps, size_t n, size_t nvalues, int64_t value)
{
    pb_t r = {0};
    pb_uint(&r, 1, 1);
    pb_uint(&r, 2, 3);
    pb_packed(&r, 7, gaps, n, 0);
    int64_t *v = calloc(nvalues + 1, sizeof *v);
    for (size_t i = 0; i < nvalues; i++)
        v[i] = i ? 0 : value;
    pb_packed(&r, 8, v, nvalues, 1);
    pb_packed(&r, 9, v, n, 1);
    pb_packed(&r, 10, v, n, 1);
    free(v);
    return pb_envelope(WIRE_VERSION, 43, &r);
}

TEST(wire_reject_bad_fields)
{
    wire_dims_t dims = {1200, 40, 7};
    /* receivers[17] = 9999: gaps of 1 to 16, then 9983. */
    int64_t gaps[40];
    for (int i = 0; i < 40; i++)
        gaps[i] = 1;
    gaps[17] = 9999 - 17;
    pb_t e = raw_result(gaps, 18, 18, 5);
    expect_reject(e.b, e.n, &dims, "IterationResult.receivers[17]=9999 out of range (patches 1200)");
    /* Unknown dims: checked against the protocol's bound only, so accepted. */
    wire_msg_t m;
    rb_err_t err;
    ASSERT_EQ(wire_decode(e.b, e.n, 1, NULL, &m, &err), 0);
    ASSERT_EQ(m.result.receivers[17], 9999);
    wire_msg_clear(&m);
    free(e.b);
    /* Not increasing: a gap of 0 at [5]. */
    gaps[17] = 1;
    gaps[5] = 0;
    e = raw_result(gaps, 10, 10, 5);
    expect_reject(e.b, e.n, &dims, "IterationResult.receivers[5]=5 not above receivers[4]=5");
    free(e.b);
    gaps[5] = 1;
    /* An index past INT_MAX. */
    int64_t big[2] = {0x7fffffff, 1};
    e = raw_result(big, 2, 2, 5);
    expect_reject(e.b, e.n, NULL, "IterationResult.receivers[1]=2147483648 out of range");
    free(e.b);
    /* Counts that disagree, and more receivers than patches. */
    e = raw_result(gaps, 10, 9, 5);
    expect_reject(e.b, e.n, &dims, "10 receivers but 9 r, 10 g, 10 b values");
    free(e.b);
    wire_dims_t tiny = {8, 4, 0};
    e = raw_result(gaps, 10, 10, 5);
    expect_reject(e.b, e.n, &tiny, "IterationResult.receivers: 10 entries, more than the patches 8");
    free(e.b);
    /* Values: -2^62, 2^62, all zero (-1 is an overshooting job's, decoded). */
    e = raw_result(gaps, 3, 3, -WIRE_ACC_LIMIT);
    expect_reject(e.b, e.n, &dims, "IterationResult.r[0]=-4611686018427387904 (receiver 1) out of range");
    free(e.b);
    e = raw_result(gaps, 3, 3, WIRE_ACC_LIMIT);
    expect_reject(e.b, e.n, &dims, "IterationResult.r[0]=4611686018427387904");
    free(e.b);
    e = raw_result(gaps, 3, 3, 0);
    expect_reject(e.b, e.n, &dims, "IterationResult.receivers[0]=1 received nothing");
    free(e.b);

    /* Iterate: 5 unshot values for 2 changed patches; a NaN; a light out of range. */
    pb_t it = {0};
    pb_uint(&it, 1, 1);
    pb_packed(&it, 6, (int64_t[]){2, 3}, 2, 0);
    pb_t d = {0};
    for (int i = 0; i < 5; i++)
        pb_raw(&d, &(double){1.0}, 8);
    pb_sub(&it, 7, &d);
    e = pb_envelope(WIRE_VERSION, 42, &it);
    expect_reject(e.b, e.n, &dims, "Iterate.unshot: 5 values for 2 changed patches");
    free(e.b);
    pb_uint(&it, 1, 1);
    pb_packed(&it, 6, (int64_t[]){2}, 1, 0);
    double nan3[3] = {1, NAN, 2};
    pb_lenfield(&it, 7, nan3, sizeof nan3);
    e = pb_envelope(WIRE_VERSION, 42, &it);
    expect_reject(e.b, e.n, &dims, "Iterate.unshot[0].g=nan");
    free(e.b);
    pb_uint(&it, 1, 1);
    pb_packed(&it, 5, (int64_t[]){2, 5}, 2, 0);
    e = pb_envelope(WIRE_VERSION, 42, &it);
    expect_reject(e.b, e.n, &dims, "Iterate.light_shooters[1]=7 out of range (lights 7)");
    free(e.b);
    pb_uint(&it, 1, 1);
    pb_uint(&it, 3, zigzag(5000));
    e = pb_envelope(WIRE_VERSION, 42, &it);
    expect_reject(e.b, e.n, &dims, "Iterate.exp=5000 out of range");
    free(e.b);
    /* job id 0. */
    pb_uint(&it, 2, 1);
    e = pb_envelope(WIRE_VERSION, 42, &it);
    expect_reject(e.b, e.n, &dims, "Iterate.job_id is 0");
    free(e.b);

    /* Huge counts: 5000 lights, 5000 jobs (each with one double field,
     * 11 bytes, so that decoding stays within its budget). */
    uint8_t one_double[9] = {0x09, 0, 0, 0, 0, 0, 0, 0xf0, 0x3f}; /* field 1 = 1.0 */
    pb_t s = {0};
    for (int i = 0; i < 5000; i++)
        pb_lenfield(&s, 6, one_double, sizeof one_double);
    e = pb_envelope(WIRE_VERSION, 20, &s);
    expect_reject(e.b, e.n, NULL, "Submit.lights: 5000, at most 4096");
    free(e.b);
    pb_t j = {0};
    uint8_t residual[9] = {0x29, 0, 0, 0, 0, 0, 0, 0xf0, 0x3f}; /* field 5 = 1.0 */
    for (int i = 0; i < 5000; i++)
        pb_lenfield(&j, 1, residual, sizeof residual);
    e = pb_envelope(WIRE_VERSION, 31, &j);
    expect_reject(e.b, e.n, NULL, "JobList.jobs: 5000, at most 4096");
    free(e.b);
    /* 500000 empty lights: decoding them would take ~60 x the frame. */
    for (int i = 0; i < 500000; i++)
        pb_lenfield(&s, 6, "", 0);
    e = pb_envelope(WIRE_VERSION, 20, &s);
    expect_reject(e.b, e.n, NULL, "decoding needs more than");
    free(e.b);

    /* Assign: leaves past nleaves, no geometry, a PVS with no_pvs. */
    wire_msg_t a;
    rnd_msg(WIRE_ASSIGN, &a);
    a.assign.leaves[a.assign.nleaves - 1] = 40;
    wire_buf_t b = {0};
    ASSERT(wire_frame_encode(&a, NULL, 0, &b, &err) < 0);
    ASSERT(strstr(err.msg, "Assign.leaves[") && strstr(err.msg, "=40 out of range (leaves 40)"));
    a.assign.leaves[a.assign.nleaves - 1] = 39;
    if (a.assign.nleaves > 1)
        a.assign.leaves[a.assign.nleaves - 1] = a.assign.leaves[a.assign.nleaves - 2];
    else
        a.assign.dims.nleaves = 39;
    ASSERT(wire_frame_encode(&a, NULL, 0, &b, &err) < 0);
    ASSERT(strstr(err.msg, "Assign.leaves["));
    wire_msg_clear(&a);
    /* Texts, names and file names. */
    memset(&a, 0, sizeof a);
    a.type = WIRE_ERROR;
    a.error.code = WIRE_CODE_PROTOCOL;
    strcpy(a.error.text, "bad \xc3\x28 utf-8");
    ASSERT(wire_check(&a, NULL, &err) < 0 && strstr(err.msg, "Error.text: invalid UTF-8 at byte 4"));
    strcpy(a.error.text, "overlong \xc0\xaf");
    ASSERT(wire_check(&a, NULL, &err) < 0 && strstr(err.msg, "invalid UTF-8"));
    strcpy(a.error.text, "cut \xe2\x82");
    ASSERT(wire_check(&a, NULL, &err) < 0 && strstr(err.msg, "invalid UTF-8"));
    strcpy(a.error.text, "bell \a");
    ASSERT(wire_check(&a, NULL, &err) < 0 && strstr(err.msg, "control character 0x07"));
    a.error.code = 0;
    ASSERT(wire_check(&a, NULL, &err) < 0 && strstr(err.msg, "Error.code=0"));
    memset(&a, 0, sizeof a);
    a.type = WIRE_FETCH;
    a.fetch.job_id = 1;
    strcpy(a.fetch.file, "../etc");
    ASSERT(wire_check(&a, NULL, &err) < 0 && strstr(err.msg, "Fetch.file '../etc' starts with '.'"));
    strcpy(a.fetch.file, "a/b");
    ASSERT(wire_check(&a, NULL, &err) < 0 && strstr(err.msg, "not allowed in a file name"));
    /* Bake parameters go through the solver's own check. */
    rnd_msg(WIRE_SUBMIT, &a);
    a.submit.params.vis_rays = 0;
    ASSERT(wire_check(&a, NULL, &err) < 0 && strstr(err.msg, "Submit.params: rad: vis_rays must be in 1..1024"));
    a.submit.params.vis_rays = 4;
    a.submit.params.threshold = INFINITY;
    ASSERT(wire_check(&a, NULL, &err) < 0 && strstr(err.msg, "Submit.params.threshold=inf"));
    a.submit.params.threshold = 0.5;
    if (a.submit.nlights > 0) {
        a.submit.lights[0].intensity.y = -1;
        ASSERT(wire_check(&a, NULL, &err) < 0 && strstr(err.msg, "Submit.lights[0].g=-1"));
    }
    wire_msg_clear(&a);
}

/* ---- the message order ------------------------------------------------------------------- */

static int recv_type(wire_order_t *o, wire_type_t t, wire_role_t role, rb_err_t *err)
{
    wire_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = t;
    if (t == WIRE_HELLO)
        m.hello.role = role;
    return wire_order_recv(o, &m, err);
}

TEST(wire_order_of_a_connection)
{
    rb_err_t err;
    wire_order_t o;
    wire_order_init(&o, WIRE_SIDE_SERVER, 0);
    ASSERT(recv_type(&o, WIRE_SUBMIT, 0, &err) < 0 && strstr(err.msg, "Submit before Hello"));
    ASSERT(recv_type(&o, WIRE_HEARTBEAT, 0, &err) < 0);
    ASSERT_EQ(recv_type(&o, WIRE_ERROR, 0, &err), 0);
    ASSERT_EQ(recv_type(&o, WIRE_HELLO, WIRE_ROLE_CLIENT, &err), 0);
    ASSERT(!wire_order_open(&o));
    ASSERT(recv_type(&o, WIRE_HELLO, WIRE_ROLE_CLIENT, &err) < 0 && strstr(err.msg, "Hello where Auth was due"));
    ASSERT_EQ(recv_type(&o, WIRE_AUTH, 0, &err), 0);
    ASSERT(wire_order_open(&o));
    ASSERT_EQ(recv_type(&o, WIRE_SUBMIT, 0, &err), 0);
    ASSERT_EQ(recv_type(&o, WIRE_FETCH, 0, &err), 0);
    ASSERT_EQ(recv_type(&o, WIRE_HEARTBEAT, 0, &err), 0);
    ASSERT(recv_type(&o, WIRE_RESULT, 0, &err) < 0 && strstr(err.msg, "IterationResult not expected from a client"));
    ASSERT(recv_type(&o, WIRE_AUTH, 0, &err) < 0);
    ASSERT(recv_type(&o, WIRE_JOB_INFO, 0, &err) < 0);

    wire_order_init(&o, WIRE_SIDE_SERVER, 0);
    ASSERT_EQ(recv_type(&o, WIRE_HELLO, WIRE_ROLE_WORKER, &err), 0);
    ASSERT_EQ(recv_type(&o, WIRE_AUTH, 0, &err), 0);
    ASSERT_EQ(recv_type(&o, WIRE_READY, 0, &err), 0);
    ASSERT_EQ(recv_type(&o, WIRE_RESULT, 0, &err), 0);
    ASSERT_EQ(recv_type(&o, WIRE_LIGHT_RESULT, 0, &err), 0);
    ASSERT(recv_type(&o, WIRE_SUBMIT, 0, &err) < 0 && strstr(err.msg, "Submit not expected from a worker"));
    ASSERT(recv_type(&o, WIRE_LIGHT_WORK, 0, &err) < 0 && strstr(err.msg, "LightWork not expected from a worker"));

    wire_order_init(&o, WIRE_SIDE_PEER, WIRE_ROLE_WORKER);
    ASSERT(recv_type(&o, WIRE_WELCOME, 0, &err) < 0 && strstr(err.msg, "Welcome before Challenge"));
    ASSERT_EQ(recv_type(&o, WIRE_CHALLENGE, 0, &err), 0);
    ASSERT(recv_type(&o, WIRE_ASSIGN, 0, &err) < 0 && strstr(err.msg, "where Welcome was due"));
    ASSERT_EQ(recv_type(&o, WIRE_WELCOME, 0, &err), 0);
    ASSERT_EQ(recv_type(&o, WIRE_ASSIGN, 0, &err), 0);
    ASSERT_EQ(recv_type(&o, WIRE_ITERATE, 0, &err), 0);
    ASSERT_EQ(recv_type(&o, WIRE_RELEASE, 0, &err), 0);
    ASSERT_EQ(recv_type(&o, WIRE_LIGHT_WORK, 0, &err), 0);
    ASSERT(recv_type(&o, WIRE_JOB_LIST, 0, &err) < 0 && strstr(err.msg, "JobList not expected from the server to a worker"));
    ASSERT(recv_type(&o, WIRE_LIGHT_RESULT, 0, &err) < 0 &&
           strstr(err.msg, "LightResult not expected from the server to a worker"));

    wire_order_init(&o, WIRE_SIDE_PEER, WIRE_ROLE_CLIENT);
    ASSERT_EQ(recv_type(&o, WIRE_CHALLENGE, 0, &err), 0);
    ASSERT_EQ(recv_type(&o, WIRE_WELCOME, 0, &err), 0);
    ASSERT_EQ(recv_type(&o, WIRE_JOB_LIST, 0, &err), 0);
    ASSERT_EQ(recv_type(&o, WIRE_FETCH_CHUNK, 0, &err), 0);
    ASSERT(recv_type(&o, WIRE_ITERATE, 0, &err) < 0);
    ASSERT(recv_type(&o, WIRE_LIGHT_WORK, 0, &err) < 0);
}

/* ---- the reduction tree's fields ------------------------------------------------------ */

/* A valid Iterate of a tree node below a parent (children borrowed). */
static void tree_iterate(wire_msg_t *m, int *children, int nchildren)
{
    memset(m, 0, sizeof *m);
    m->type = WIRE_ITERATE;
    wire_iterate_t *it = &m->iterate;
    it->job_id = 5;
    it->iteration = 3;
    it->share = 4;
    it->tree = 1;
    strcpy(it->parent, "127.0.0.1:7744");
    it->parent_share = 1;
    it->children = children;
    it->nchildren = nchildren;
    memset(it->tree_key, 0x5a, WIRE_TREE_KEY_BYTES);
    it->wait_ms = 100;
    it->parent_wait_ms = 200;
}

/* wire_check(m) fails with code and a message containing want. */
static void expect_check(const wire_msg_t *m, int code, const char *want)
{
    rb_err_t err = {{0}};
    int rc = wire_check(m, &test_dims, &err);
    if (rc != code || !strstr(err.msg, want)) {
        fprintf(stderr, "want %d \"%s\", got %d \"%s\"\n", code, want, rc, err.msg);
        ASSERT(0);
    }
}

TEST(wire_reject_tree_fields)
{
    int kids[9] = {2, 6, 9, 10, 11, 12, 13, 14, 15};
    wire_msg_t m;
    rb_err_t err;
    tree_iterate(&m, kids, 3);
    ASSERT_EQ(wire_check(&m, &test_dims, &err), 0);
    /* a root: no parent, parent_share and parent_wait_ms 0 */
    m.iterate.parent[0] = 0;
    m.iterate.parent_share = m.iterate.parent_wait_ms = 0;
    ASSERT_EQ(wire_check(&m, &test_dims, &err), 0);
    m.iterate.parent_share = 1;
    expect_check(&m, RB_EINVAL, "Iterate: parent_share=1 parent_wait_ms=0 at the root");
    m.iterate.parent_share = 0, m.iterate.parent_wait_ms = 5;
    expect_check(&m, RB_EINVAL, "at the root (no parent: want 0)");

    /* outside a tree every tree field is 0 */
    tree_iterate(&m, kids, 0);
    m.iterate.tree = 0;
    memset(m.iterate.tree_key, 0, WIRE_TREE_KEY_BYTES);
    m.iterate.wait_ms = m.iterate.parent_wait_ms = m.iterate.parent_share = 0;
    expect_check(&m, RB_EINVAL, "Iterate.parent set with tree=0");
    m.iterate.parent[0] = 0;
    ASSERT_EQ(wire_check(&m, &test_dims, &err), 0);
    m.iterate.nchildren = 1;
    expect_check(&m, RB_EINVAL, "Iterate.children set with tree=0");
    m.iterate.nchildren = 0, m.iterate.wait_ms = 1;
    expect_check(&m, RB_EINVAL, "Iterate.wait_ms set with tree=0");
    m.iterate.wait_ms = 0, m.iterate.parent_share = 2;
    expect_check(&m, RB_EINVAL, "Iterate.parent_share set with tree=0");
    m.iterate.parent_share = 0, m.iterate.tree_key[31] = 1;
    expect_check(&m, RB_EINVAL, "Iterate.tree_key set with tree=0");
    m.iterate.tree_key[31] = 0, m.iterate.tree = 2;
    expect_check(&m, RB_EINVAL, "Iterate.tree=2 out of range (0..1)");

    /* in a tree: a drawn key, the children's order and who they are */
    tree_iterate(&m, kids, 3);
    memset(m.iterate.tree_key, 0, WIRE_TREE_KEY_BYTES);
    expect_check(&m, RB_EINVAL, "Iterate.tree_key is all zero (a key never drawn)");
    int same[2] = {3, 3}, down[2] = {5, 3}, self[2] = {2, 4}, parent[1] = {1}, far[1] = {WIRE_MAX_SHARES};
    tree_iterate(&m, same, 2);
    expect_check(&m, RB_EINVAL, "Iterate.children[1]=3 not above children[0]=3");
    tree_iterate(&m, down, 2);
    expect_check(&m, RB_EINVAL, "Iterate.children[1]=3 not above children[0]=5");
    tree_iterate(&m, self, 2);
    expect_check(&m, RB_EINVAL, "Iterate.children[1]=4 is the share itself");
    tree_iterate(&m, parent, 1);
    expect_check(&m, RB_EINVAL, "Iterate.children[0]=1 is the parent's share");
    tree_iterate(&m, far, 1);
    expect_check(&m, RB_EINVAL, "Iterate.children[0]=65536 out of range (shares at most 65535)");
    tree_iterate(&m, kids, 9);
    expect_check(&m, RB_ELIMIT, "Iterate.children: 9, at most 8");
    tree_iterate(&m, kids + 1, 8);
    ASSERT_EQ(wire_check(&m, &test_dims, &err), 0);

    /* the parent: an address, another share */
    tree_iterate(&m, kids, 3);
    strcpy(m.iterate.parent, "not an address");
    expect_check(&m, RB_EINVAL, "Iterate.parent: bad address \"not an address\"");
    strcpy(m.iterate.parent, "10.0.0.1:99999");
    expect_check(&m, RB_EINVAL, "port 99999 out of range");
    strcpy(m.iterate.parent, "[fd00::1]:7744");
    ASSERT_EQ(wire_check(&m, &test_dims, &err), 0);
    m.iterate.parent_share = 4;
    expect_check(&m, RB_EINVAL, "Iterate.parent_share=4 is the share itself");
    m.iterate.parent_share = WIRE_MAX_SHARES;
    expect_check(&m, RB_EINVAL, "Iterate.parent_share=65536 out of range");
    m.iterate.parent_share = 1, m.iterate.share = WIRE_MAX_SHARES;
    expect_check(&m, RB_EINVAL, "Iterate.share=65536 out of range (0..65535)");
    m.iterate.share = 4, m.iterate.wait_ms = WIRE_MAX_WAIT_MS + 1;
    expect_check(&m, RB_EINVAL, "Iterate.wait_ms=3600001 out of range (0..3600000)");
    m.iterate.wait_ms = WIRE_MAX_WAIT_MS, m.iterate.parent_wait_ms = -1;
    expect_check(&m, RB_EINVAL, "Iterate.parent_wait_ms=-1 out of range");

    /* a sum's shares */
    wire_msg_t r;
    rnd_msg(WIRE_RESULT, &r);
    free(r.result.shares);
    r.result.shares = malloc(2 * sizeof *r.result.shares);
    r.result.shares[0] = r.result.shares[1] = 3;
    r.result.nshares = 2;
    expect_check(&r, RB_EINVAL, "IterationResult.shares[1]=3 not above shares[0]=3");
    r.result.shares[1] = WIRE_MAX_SHARES;
    expect_check(&r, RB_EINVAL, "IterationResult.shares[1]=65536 out of range (shares at most 65535)");
    r.result.nshares = 0;
    ASSERT_EQ(wire_check(&r, &test_dims, &err), 0);
    wire_msg_clear(&r);

    /* Partial and PartialTaken */
    uint8_t sealed[WIRE_PARTIAL_MIN_SEALED] = {0};
    memset(&m, 0, sizeof m);
    m.type = WIRE_PARTIAL;
    m.partial = (wire_partial_t){.job_id = 5, .iteration = 3, .share = 2, .parent_share = 1, .sealed = sealed,
                                 .nsealed = sizeof sealed};
    ASSERT_EQ(wire_check(&m, NULL, &err), 0);
    m.partial.nsealed = WIRE_PARTIAL_MIN_SEALED - 1;
    expect_check(&m, RB_EINVAL, "Partial.sealed: 16 bytes, want at least 17");
    m.partial.nsealed = sizeof sealed, m.partial.parent_share = 2;
    expect_check(&m, RB_EINVAL, "Partial.parent_share=2 is the sender's own share");
    m.partial.parent_share = 1, m.partial.job_id = 0;
    expect_check(&m, RB_EINVAL, "Partial.job_id is 0");
    m.partial.job_id = 5, m.partial.iteration = WIRE_MAX_ITERATION + 1;
    expect_check(&m, RB_EINVAL, "Partial.iteration=100000001 out of range");
    m.partial.iteration = 3, m.partial.sealed = NULL;
    expect_check(&m, RB_EINVAL, "Partial.sealed missing");
    memset(&m, 0, sizeof m);
    m.type = WIRE_PARTIAL_TAKEN;
    m.partial_taken = (wire_partial_taken_t){.job_id = 5, .iteration = 3, .share = WIRE_MAX_SHARES};
    expect_check(&m, RB_EINVAL, "PartialTaken.share=65536 out of range");
    m.partial_taken.share = 0, m.partial_taken.job_id = 0;
    expect_check(&m, RB_EINVAL, "PartialTaken.job_id is 0");

    /* Hello.peer_port: a worker's listener, never a client's */
    rnd_msg(WIRE_HELLO, &m);
    m.hello.role = WIRE_ROLE_CLIENT, m.hello.threads = 0, m.hello.peer_port = 7744;
    expect_check(&m, RB_EINVAL, "Hello.peer_port (a client's)=7744 out of range (0..0)");
    m.hello.role = WIRE_ROLE_WORKER, m.hello.threads = 2;
    ASSERT_EQ(wire_check(&m, NULL, &err), 0);
    m.hello.peer_port = 65536;
    expect_check(&m, RB_EINVAL, "Hello.peer_port=65536 out of range (0..65535)");

    /* What only the wire can get wrong: the key's length, a key without a
     * tree, too many children before they are copied, a gap of 0 between
     * shares, a short seal, a client's port. */
    pb_t it = {0};
    uint8_t key[WIRE_TREE_KEY_BYTES];
    memset(key, 7, sizeof key);
    pb_uint(&it, 1, 5);
    pb_uint(&it, 9, 1);
    pb_lenfield(&it, 13, key, 31);
    pb_t e = pb_envelope(WIRE_VERSION, 42, &it);
    expect_reject(e.b, e.n, &test_dims, "Iterate.tree_key: 31 bytes, want 32 with tree=1");
    free(e.b);
    pb_uint(&it, 1, 5);
    pb_lenfield(&it, 13, key, 32);
    e = pb_envelope(WIRE_VERSION, 42, &it);
    expect_reject(e.b, e.n, &test_dims, "Iterate.tree_key: 32 bytes, want 0 with tree=0");
    free(e.b);
    pb_uint(&it, 1, 5);
    pb_uint(&it, 9, 1);
    pb_packed(&it, 12, (int64_t[]){1, 1, 1, 1, 1, 1, 1, 1, 1}, 9, 0);
    pb_lenfield(&it, 13, key, 32);
    e = pb_envelope(WIRE_VERSION, 42, &it);
    expect_reject(e.b, e.n, &test_dims, "Iterate.children: 9, at most 8");
    free(e.b);
    pb_t res = {0};
    pb_uint(&res, 1, 5);
    pb_packed(&res, 11, (int64_t[]){5, 0}, 2, 0);
    e = pb_envelope(WIRE_VERSION, 43, &res);
    expect_reject(e.b, e.n, &test_dims, "IterationResult.shares[1]=5 not above shares[0]=5");
    free(e.b);
    pb_t p = {0};
    pb_uint(&p, 1, 5);
    pb_uint(&p, 3, 1);
    pb_lenfield(&p, 5, key, 16);
    e = pb_envelope(WIRE_VERSION, 45, &p);
    expect_reject(e.b, e.n, NULL, "Partial.sealed: 16 bytes, want at least 17");
    free(e.b);
    pb_t h = {0};
    pb_uint(&h, 1, 1);
    pb_lenfield(&h, 2, "cli", 3);
    pb_lenfield(&h, 5, key, 32);
    pb_uint(&h, 6, 7744);
    e = pb_envelope(WIRE_VERSION, 10, &h);
    expect_reject(e.b, e.n, NULL, "Hello.peer_port (a client's)=7744");
    free(e.b);
}

/* Partial sums never travel on a coordinator connection, in any phase,
 * from either side. */
TEST(wire_order_refuses_partials)
{
    rb_err_t err;
    wire_order_t o;
    for (int side = 0; side < 2; side++)
        for (int phase = 0; phase < 3; phase++)
            for (int t = WIRE_PARTIAL; t <= WIRE_PARTIAL_TAKEN; t++) {
                wire_order_init(&o, side ? WIRE_SIDE_PEER : WIRE_SIDE_SERVER, WIRE_ROLE_WORKER);
                if (phase >= 1)
                    ASSERT_EQ(recv_type(&o, side ? WIRE_CHALLENGE : WIRE_HELLO, WIRE_ROLE_WORKER, &err), 0);
                if (phase >= 2) {
                    ASSERT_EQ(recv_type(&o, side ? WIRE_WELCOME : WIRE_AUTH, 0, &err), 0);
                    ASSERT(wire_order_open(&o));
                }
                ASSERT_EQ(recv_type(&o, (wire_type_t)t, 0, &err), RB_EINVAL);
                char want[96];
                snprintf(want, sizeof want, "%s on a coordinator connection: partial sums go between workers",
                         wire_type_name((wire_type_t)t));
                ASSERT(!strcmp(err.msg, want));
                /* and the connection's order is where it was */
                ASSERT_EQ(wire_order_open(&o), phase >= 2);
            }
}

/* ---- the luxel phase: LightWork and LightResult ----------------------------------------- */

TEST(wire_light_messages_match_the_proto)
{
    /* LightWork {job 12, nparts 9, parts 2, 3, 7 as gaps 2, 1, 4, radiance of 2 patches} */
    vec3_t rad[2] = {{0.5, 1, -0}, {1e-300, 3, 7}};
    uint32_t parts[3] = {2, 3, 7};
    wire_msg_t m = {.type = WIRE_LIGHT_WORK};
    m.light_work = (wire_light_work_t){.job_id = 12, .nparts = 9, .parts = parts, .nsent = 3};
    m.light_work.radiance = wire_radiance_pack(rad, 2, &m.light_work.radiance_len);
    ASSERT_EQ(m.light_work.radiance_len, 48);
    uint8_t want[48];
    for (int i = 0; i < 6; i++) { /* little-endian doubles, R G B a patch */
        double v = i < 3 ? (&rad[0].x)[i] : (&rad[1].x)[i - 3];
        uint64_t u;
        memcpy(&u, &v, 8);
        for (int k = 0; k < 8; k++)
            want[8 * i + k] = (uint8_t)(u >> (8 * k));
    }
    ASSERT(!memcmp(m.light_work.radiance, want, 48));
    vec3_t back[2];
    rb_err_t err;
    ASSERT_EQ(wire_radiance_unpack(m.light_work.radiance, 48, 2, back, &err), 0);
    ASSERT(!memcmp(back, rad, sizeof rad));
    ASSERT(wire_radiance_unpack(m.light_work.radiance, 48, 3, back, &err) < 0 &&
           strstr(err.msg, "LightWork.radiance: 48 bytes, want 72 (24 x 3 patches)"));
    wire_dims_t two = {2, 1, 0};
    pb_t b = {0};
    pb_uint(&b, 1, 12);
    pb_uint(&b, 2, 9);
    pb_packed(&b, 3, (int64_t[]){2, 1, 4}, 3, 0);
    pb_lenfield(&b, 4, (const char *)want, 48);
    same_as_proto(&m, &two, 47, &b);
    /* without the solution: field 4 left out */
    free(m.light_work.radiance);
    m.light_work.radiance = NULL;
    m.light_work.radiance_len = 0;
    pb_uint(&b, 1, 12);
    pb_uint(&b, 2, 9);
    pb_packed(&b, 3, (int64_t[]){2, 1, 4}, 3, 0);
    same_as_proto(&m, &test_dims, 47, &b);

    /* LightResult {job 12, part 7, charts "abc", seconds 1.5} */
    uint8_t charts[3] = {'a', 'b', 'c'};
    m = (wire_msg_t){.type = WIRE_LIGHT_RESULT};
    m.light_result = (wire_light_result_t){.job_id = 12, .part = 7, .charts = charts, .charts_len = 3, .seconds = 1.5};
    pb_uint(&b, 1, 12);
    pb_uint(&b, 2, 7);
    pb_lenfield(&b, 3, "abc", 3);
    pb_f64(&b, 4, 1.5);
    same_as_proto(&m, &test_dims, 48, &b);
    ASSERT(!strcmp(wire_type_name(WIRE_LIGHT_WORK), "LightWork") &&
           !strcmp(wire_type_name(WIRE_LIGHT_RESULT), "LightResult"));
}

TEST(wire_reject_light_fields)
{
    uint32_t parts[4] = {0, 3, 7, 9};
    vec3_t *rad = calloc((size_t)test_dims.npatches, sizeof *rad);
    size_t rad_len;
    uint8_t *rb = wire_radiance_pack(rad, test_dims.npatches, &rad_len);
    wire_msg_t m = {.type = WIRE_LIGHT_WORK};
    m.light_work = (wire_light_work_t){.job_id = 5, .nparts = 10, .parts = parts, .nsent = 4, .radiance = rb,
                                       .radiance_len = rad_len};
    rb_err_t err;
    ASSERT_EQ(wire_check(&m, &test_dims, &err), 0);
    m.light_work.job_id = 0;
    expect_check(&m, RB_EINVAL, "LightWork.job_id is 0");
    m.light_work.job_id = 5;
    /* parts not increasing, out of range, too many or none */
    parts[2] = 3;
    expect_check(&m, RB_EINVAL, "LightWork.parts[2]=3 not above parts[1]=3");
    parts[2] = 7;
    parts[3] = 10;
    expect_check(&m, RB_EINVAL, "LightWork.parts[3]=10 out of range (nparts 10)");
    parts[3] = 9;
    m.light_work.nparts = 3;
    expect_check(&m, RB_ELIMIT, "LightWork.parts: 4 entries, want 1..nparts (3)");
    m.light_work.nparts = 10;
    m.light_work.nsent = 0;
    expect_check(&m, RB_EINVAL, "LightWork.parts: 0 entries");
    m.light_work.nsent = 4;
    /* nparts 0 or past the plan's bound */
    m.light_work.nparts = 0;
    expect_check(&m, RB_EINVAL, "LightWork.nparts=0 out of range (1..1024)");
    m.light_work.nparts = BAKE_LIGHT_MAX_PARTS + 1;
    expect_check(&m, RB_EINVAL, "LightWork.nparts=1025 out of range (1..1024)");
    m.light_work.nparts = 10;
    /* the radiance: 24 x the job's patches, or none; every double finite */
    m.light_work.radiance_len = rad_len - 24;
    expect_check(&m, RB_EINVAL, "LightWork.radiance: 28776 bytes, want 28800 (24 x 1200 patches) or none");
    ASSERT_EQ(wire_check(&m, NULL, &err), 0); /* without dims: any multiple of 24 */
    m.light_work.radiance_len = rad_len - 1;
    ASSERT(wire_check(&m, NULL, &err) == RB_EINVAL && strstr(err.msg, "LightWork.radiance: 28799 bytes, not a multiple of 24"));
    m.light_work.radiance_len = 0;
    ASSERT_EQ(wire_check(&m, &test_dims, &err), 0);
    m.light_work.radiance_len = rad_len;
    rad[17].y = NAN;
    free(rb);
    rb = m.light_work.radiance = wire_radiance_pack(rad, test_dims.npatches, &rad_len);
    expect_check(&m, RB_EINVAL, "LightWork.radiance[17].g=nan not finite");
    rad[17].y = 0;
    rad[3].z = -INFINITY;
    free(rb);
    rb = m.light_work.radiance = wire_radiance_pack(rad, test_dims.npatches, &rad_len);
    expect_check(&m, RB_EINVAL, "LightWork.radiance[3].b=-inf not finite");
    vec3_t out[1];
    ASSERT(wire_radiance_unpack(rb, rad_len, test_dims.npatches, out, &err) < 0 && strstr(err.msg, "[3].b=-inf"));
    /* the same through the decoder, from bytes built by hand */
    pb_t b = {0};
    pb_uint(&b, 1, 5);
    pb_uint(&b, 2, 10);
    pb_packed(&b, 3, (int64_t[]){0, 4, 0}, 3, 0);
    pb_t e = pb_envelope(WIRE_VERSION, 47, &b);
    expect_reject(e.b, e.n, &test_dims, "LightWork.parts[2]=4 not above parts[1]=4");
    free(e.b);
    pb_uint(&b, 1, 5);
    pb_uint(&b, 2, 10);
    pb_packed(&b, 3, (int64_t[]){0, 0xffffffffu, 2}, 3, 0);
    e = pb_envelope(WIRE_VERSION, 47, &b);
    expect_reject(e.b, e.n, &test_dims, "LightWork.parts[2]=4294967297 out of range");
    free(e.b);
    pb_uint(&b, 1, 5);
    pb_uint(&b, 2, 10);
    pb_packed(&b, 3, (int64_t[]){1}, 1, 0);
    pb_lenfield(&b, 4, "0123456789abcdef01234567", 24);
    e = pb_envelope(WIRE_VERSION, 47, &b);
    expect_reject(e.b, e.n, &test_dims, "LightWork.radiance: 24 bytes, want 28800");
    free(e.b);
    free(rb);
    free(rad);

    /* LightResult: part, charts 1..LMPART_MAX_BYTES, seconds finite >= 0 */
    uint8_t one = 1;
    m = (wire_msg_t){.type = WIRE_LIGHT_RESULT};
    m.light_result = (wire_light_result_t){.job_id = 5, .part = BAKE_LIGHT_MAX_PARTS - 1, .charts = &one,
                                           .charts_len = 1, .seconds = 0};
    ASSERT_EQ(wire_check(&m, &test_dims, &err), 0);
    m.light_result.part = BAKE_LIGHT_MAX_PARTS;
    expect_check(&m, RB_EINVAL, "LightResult.part=1024 out of range (0..1023)");
    m.light_result.part = 3;
    m.light_result.charts_len = 0;
    expect_check(&m, RB_EINVAL, "LightResult.charts is empty");
    m.light_result.charts_len = (size_t)LMPART_MAX_BYTES + 1; /* refused on its length, before any byte is read */
    expect_check(&m, RB_ELIMIT, "LightResult.charts: 50331649 bytes, over the 50331648-byte limit");
    m.light_result.charts_len = 1;
    m.light_result.seconds = -0.5;
    expect_check(&m, RB_EINVAL, "LightResult.seconds=-0.5: want a finite number >= 0");
    m.light_result.seconds = NAN;
    expect_check(&m, RB_EINVAL, "LightResult.seconds=nan");
    m.light_result.seconds = INFINITY;
    expect_check(&m, RB_EINVAL, "LightResult.seconds=inf");
    m.light_result.job_id = 0;
    m.light_result.seconds = 1;
    expect_check(&m, RB_EINVAL, "LightResult.job_id is 0");
    /* an empty charts field decodes to nothing: refused */
    pb_uint(&b, 1, 5);
    pb_uint(&b, 2, 3);
    pb_f64(&b, 4, 2);
    e = pb_envelope(WIRE_VERSION, 48, &b);
    expect_reject(e.b, e.n, &test_dims, "LightResult.charts is empty");
    free(e.b);
}

/* ---- authentication ------------------------------------------------------------------------ */

static void write_file(const char *path, const void *data, size_t n, mode_t mode)
{
    int fd = open(path, O_WRONLY | O_CREAT | O_TRUNC, 0600);
    ASSERT(fd >= 0);
    ASSERT_EQ(write(fd, data, n), (long long)n);
    close(fd);
    ASSERT_EQ(chmod(path, mode), 0);
}

TEST(wire_token_file)
{
    char path[512];
    wire_token_t tok;
    rb_err_t err, warn;
    snprintf(path, sizeof path, "%s/token", test_tmpdir());
    ASSERT_EQ(wire_token_load(path, &tok, &warn, &err), RB_EIO);
    ASSERT(strstr(err.msg, path) && strstr(err.msg, "No such file"));
    write_file(path, "", 0, 0600);
    ASSERT_EQ(wire_token_load(path, &tok, &warn, &err), RB_EEMPTY);
    ASSERT(strstr(err.msg, "is empty"));
    write_file(path, "\n\n", 2, 0600);
    ASSERT_EQ(wire_token_load(path, &tok, &warn, &err), RB_EEMPTY);
    write_file(path, "0123456789abcde\n", 16, 0600); /* 15 bytes + newline */
    ASSERT_EQ(wire_token_load(path, &tok, &warn, &err), RB_ELIMIT);
    ASSERT(strstr(err.msg, "15 bytes, want at least 16"));
    write_file(path, "0123456789abcdef\r\n", 18, 0600);
    ASSERT_EQ(wire_token_load(path, &tok, &warn, &err), 0);
    ASSERT_EQ(tok.len, 16);
    ASSERT(!memcmp(tok.key, "0123456789abcdef", 16));
    ASSERT_EQ(warn.msg[0], 0);
    write_file(path, "0123456789abcdef", 16, 0644);
    ASSERT_EQ(wire_token_load(path, &tok, &warn, &err), 0);
    ASSERT(strstr(warn.msg, "accessible to everyone (mode 644)"));
    write_file(path, "0123456789abcdef", 16, 0640);
    ASSERT_EQ(wire_token_load(path, &tok, &warn, &err), 0);
    ASSERT(strstr(warn.msg, "its group"));
    char *big = malloc(WIRE_TOKEN_MAX + 10);
    memset(big, 'k', WIRE_TOKEN_MAX + 10);
    write_file(path, big, WIRE_TOKEN_MAX + 1, 0600);
    ASSERT_EQ(wire_token_load(path, &tok, &warn, &err), RB_ELIMIT);
    ASSERT(strstr(err.msg, "longer than 4096"));
    write_file(path, big, WIRE_TOKEN_MAX, 0600);
    ASSERT_EQ(wire_token_load(path, &tok, NULL, &err), 0);
    ASSERT_EQ(tok.len, WIRE_TOKEN_MAX);
    free(big);
    ASSERT_EQ(wire_token_load(test_tmpdir(), &tok, NULL, &err), RB_EIO); /* a directory */
    wire_token_wipe(&tok);
    ASSERT_EQ(tok.len, 0);

    unsetenv("RADBAKE_TOKEN_FILE");
    ASSERT(wire_token_path(NULL) == NULL);
    setenv("RADBAKE_TOKEN_FILE", "/x/env", 1);
    ASSERT(!strcmp(wire_token_path(NULL), "/x/env"));
    ASSERT(!strcmp(wire_token_path("/x/opt"), "/x/opt"));
}

/* Both sides of a handshake: peer and server key pairs, the Hello and
 * the Challenge as they travel. */
typedef struct hs_pair {
    wire_kx_t pk, sk;           /* the peer's and the server's key pairs */
    wire_hello_t h;
    wire_challenge_t c;
} hs_pair_t;

static void hs_pair_new(hs_pair_t *p, const char *name)
{
    memset(p, 0, sizeof *p);
    ASSERT_EQ(wire_kx_new(&p->pk), 0);
    ASSERT_EQ(wire_kx_new(&p->sk), 0);
    p->h.role = WIRE_ROLE_WORKER;
    snprintf(p->h.name, sizeof p->h.name, "%s", name);
    snprintf(p->h.software, sizeof p->h.software, "radbake/1");
    p->h.threads = 3;
    p->h.peer_port = 7744;
    memcpy(p->h.kx, p->pk.pk, WIRE_KX_BYTES);
    ASSERT_EQ(wire_nonce(p->c.nonce), 0);
    p->c.token_required = 1;
    memcpy(p->c.kx, p->sk.pk, WIRE_KX_BYTES);
}

static void put_str(uint8_t *buf, size_t *n, const char *s)
{
    buf[(*n)++] = (uint8_t)strlen(s);
    memcpy(buf + *n, s, strlen(s));
    *n += strlen(s);
}

/* The key schedule docs/protocol.md writes down, computed here with
 * libsodium's one-shot functions from the documented byte layout. */
static void hs_reference(const hs_pair_t *p, const wire_token_t *tok, uint8_t p2s[32], uint8_t s2p[32],
                         uint8_t proof[32])
{
    uint8_t q[32], t[32], k[32], msg[512];
    ASSERT_EQ(crypto_scalarmult(q, p->pk.sk, p->c.kx), 0);
    size_t n = 0;
    static const char tag[] = "radbake handshake v2";
    memcpy(msg, tag, sizeof tag); /* with its NUL */
    n = sizeof tag;
    msg[n++] = (uint8_t)p->h.role;
    msg[n++] = 0, msg[n++] = 0, msg[n++] = 0, msg[n++] = (uint8_t)p->h.threads;
    msg[n++] = (uint8_t)(p->h.peer_port >> 8), msg[n++] = (uint8_t)p->h.peer_port;
    put_str(msg, &n, p->h.name);
    put_str(msg, &n, p->h.software);
    memcpy(msg + n, p->h.kx, 32), n += 32;
    memcpy(msg + n, p->c.nonce, 32), n += 32;
    msg[n++] = 1;
    memcpy(msg + n, p->c.kx, 32), n += 32;
    crypto_generichash(t, 32, msg, n, NULL, 0);
    uint8_t qt[64];
    memcpy(qt, q, 32);
    memcpy(qt + 32, t, 32);
    crypto_auth_hmacsha256_state st;
    crypto_auth_hmacsha256_init(&st, tok->key, tok->len);
    crypto_auth_hmacsha256_update(&st, qt, sizeof qt);
    crypto_auth_hmacsha256_final(&st, k);
    crypto_kdf_derive_from_key(p2s, 32, 1, "radbake2", k);
    crypto_kdf_derive_from_key(s2p, 32, 2, "radbake2", k);
    crypto_kdf_derive_from_key(proof, 32, 3, "radbake2", k);
}

TEST(wire_seal_handshake_keys)
{
    ASSERT(sodium_init() >= 0);
    wire_token_t tok = {{0}, 0}, other;
    memcpy(tok.key, "0123456789abcdef0123456789abcdef", 32);
    tok.len = 32;
    other = tok;
    other.key[31] ^= 1;
    hs_pair_t p;
    hs_pair_new(&p, "worker-7");
    rb_err_t err;
    wire_session_t ps, ss;
    ASSERT_EQ(wire_session_derive(&ps, WIRE_SIDE_PEER, &tok, &p.pk, &p.h, &p.c, &err), 0);
    ASSERT_EQ(wire_session_derive(&ss, WIRE_SIDE_SERVER, &tok, &p.sk, &p.h, &p.c, &err), 0);
    /* the documented schedule, computed independently */
    uint8_t p2s[32], s2p[32], proof[32];
    hs_reference(&p, &tok, p2s, s2p, proof);
    ASSERT(!memcmp(ps.tx.k, p2s, 32) && !memcmp(ss.rx.k, p2s, 32));
    ASSERT(!memcmp(ps.rx.k, s2p, 32) && !memcmp(ss.tx.k, s2p, 32));
    ASSERT(!memcmp(ps.proof, proof, 32) && !memcmp(ss.proof, proof, 32));
    ASSERT(memcmp(p2s, s2p, 32) != 0);
    wire_auth_t a = {.has_mac = 1};
    memcpy(a.mac, ps.proof, WIRE_MAC_BYTES);
    ASSERT_EQ(wire_session_verify(&ss, &a), 0);
    a.mac[5] ^= 0x10;
    ASSERT_EQ(wire_session_verify(&ss, &a), RB_EINVAL);
    a.mac[5] ^= 0x10;
    a.has_mac = 0;
    ASSERT_EQ(wire_session_verify(&ss, &a), RB_EINVAL);
    a.has_mac = 1;

    /* What an attacker changes, the server's expected proof follows: the
     * peer's proof is accepted only for the very handshake it was made in. */
    wire_session_t x;
    ASSERT_EQ(wire_session_derive(&x, WIRE_SIDE_SERVER, &other, &p.sk, &p.h, &p.c, &err), 0); /* wrong token */
    ASSERT_EQ(wire_session_verify(&x, &a), RB_EINVAL);
    hs_pair_t q = p;
    snprintf(q.h.name, sizeof q.h.name, "worker-8"); /* a renamed peer */
    ASSERT_EQ(wire_session_derive(&x, WIRE_SIDE_SERVER, &tok, &q.sk, &q.h, &q.c, &err), 0);
    ASSERT_EQ(wire_session_verify(&x, &a), RB_EINVAL);
    q = p;
    q.h.peer_port = 7745; /* a relay pointing the worker's children elsewhere */
    ASSERT_EQ(wire_session_derive(&x, WIRE_SIDE_SERVER, &tok, &q.sk, &q.h, &q.c, &err), 0);
    ASSERT_EQ(wire_session_verify(&x, &a), RB_EINVAL);
    q = p;
    q.h.role = WIRE_ROLE_CLIENT; /* a worker's proof replayed as a client's */
    ASSERT_EQ(wire_session_derive(&x, WIRE_SIDE_SERVER, &tok, &q.sk, &q.h, &q.c, &err), 0);
    ASSERT_EQ(wire_session_verify(&x, &a), RB_EINVAL);
    /* a recorded Hello and Auth replayed to a new connection: the server's
     * nonce and key pair are fresh */
    q = p;
    ASSERT_EQ(wire_kx_new(&q.sk), 0);
    ASSERT_EQ(wire_nonce(q.c.nonce), 0);
    memcpy(q.c.kx, q.sk.pk, WIRE_KX_BYTES);
    ASSERT_EQ(wire_session_derive(&x, WIRE_SIDE_SERVER, &tok, &q.sk, &q.h, &q.c, &err), 0);
    ASSERT_EQ(wire_session_verify(&x, &a), RB_EINVAL);
    /* a relay that puts its own key in the Hello (to read the session):
     * the server's secret is then shared with the relay, not the peer, and
     * the peer's proof does not match */
    q = p;
    wire_kx_t relay;
    ASSERT_EQ(wire_kx_new(&relay), 0);
    memcpy(q.h.kx, relay.pk, WIRE_KX_BYTES);
    ASSERT_EQ(wire_session_derive(&x, WIRE_SIDE_SERVER, &tok, &q.sk, &q.h, &q.c, &err), 0);
    ASSERT_EQ(wire_session_verify(&x, &a), RB_EINVAL);
    /* a low-order point gives no secret: refused */
    q = p;
    memset(q.c.kx, 0, WIRE_KX_BYTES);
    ASSERT_EQ(wire_session_derive(&x, WIRE_SIDE_PEER, &tok, &q.pk, &q.h, &q.c, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "Challenge.kx"));
    /* no token, or a Challenge without one: nothing to seal with */
    q.c.token_required = 0;
    ASSERT_EQ(wire_session_derive(&x, WIRE_SIDE_PEER, &tok, &p.pk, &p.h, &q.c, &err), RB_EINVAL);
    /* a 16-byte token (the minimum) works the same */
    tok.len = 16;
    ASSERT_EQ(wire_session_derive(&ps, WIRE_SIDE_PEER, &tok, &p.pk, &p.h, &p.c, &err), 0);
    hs_reference(&p, &tok, p2s, s2p, proof);
    ASSERT(!memcmp(ps.proof, proof, 32));
    wire_session_wipe(&ps);
    wire_session_wipe(&ss);
    wire_session_wipe(&x);
}

/* Feed a byte stream to a reader that opens every frame with rx; the
 * number of frames that opened and decoded, and whether the stream failed. */
static int feed_sealed(const uint8_t *p, size_t n, wire_key_t *rx, int *failed)
{
    wire_reader_t rd;
    wire_reader_init(&rd, 0);
    int ok = 0;
    *failed = 0;
    while (n > 0) {
        size_t used;
        rb_err_t err;
        int rc = wire_reader_feed(&rd, p, n, &used, &err);
        p += used, n -= used;
        if (rc < 0) {
            *failed = 1;
            break;
        }
        if (rc == 1) {
            if (wire_reader_open(&rd, rx, &err) != 0) {
                ASSERT(strstr(err.msg, "does not open") || strstr(err.msg, "too short"));
                *failed = 1;
                break;
            }
            size_t len;
            const uint8_t *f = wire_reader_frame(&rd, &len);
            wire_msg_t m;
            if (wire_decode(f, len, rd.frames, &test_dims, &m, &err) != 0) {
                *failed = 1;
                break;
            }
            wire_msg_clear(&m);
            ok++;
        }
    }
    wire_reader_free(&rd);
    return ok;
}

TEST(wire_seal_frames)
{
    ASSERT(sodium_init() >= 0);
    wire_key_t tx = {{0}, 0};
    randombytes_buf(tx.k, sizeof tx.k);
    /* three frames, sealed into one stream */
    wire_buf_t s = {0};
    size_t at[4];
    rb_err_t err;
    wire_msg_t ms[3];
    rnd_msg(WIRE_HEARTBEAT, &ms[0]);
    rnd_msg(WIRE_RESULT, &ms[1]);
    rnd_msg(WIRE_STATUS, &ms[2]);
    for (int i = 0; i < 3; i++) {
        at[i] = s.len;
        ASSERT_EQ(wire_frame_encode(&ms[i], &test_dims, 0, &s, &err), 0);
        size_t plain = s.len - at[i];
        ASSERT_EQ(wire_seal_buf(&tx, &s, at[i], &err), 0);
        ASSERT_EQ(s.len - at[i], plain + WIRE_SEAL_BYTES);
        wire_msg_clear(&ms[i]);
    }
    at[3] = s.len;
    ASSERT_EQ(tx.n, 3u);
    int failed;
    /* the receiver with the same key opens all three, in order */
    wire_key_t rx = tx;
    rx.n = 0;
    ASSERT_EQ(feed_sealed(s.data, s.len, &rx, &failed), 3);
    ASSERT_EQ(failed, 0);
    ASSERT_EQ(rx.n, 3u);
    /* any single flipped bit, in a header or a payload, of any frame:
     * that frame and everything after it never opens */
    for (size_t bit = 0; bit < 8 * s.len; bit++) {
        s.data[bit / 8] ^= (uint8_t)(1u << (bit % 8));
        rx.n = 0;
        int ok = feed_sealed(s.data, s.len, &rx, &failed);
        size_t fr = bit / 8 >= at[2] ? 2 : bit / 8 >= at[1] ? 1 : 0;
        ASSERT_EQ(ok, (int)fr);
        s.data[bit / 8] ^= (uint8_t)(1u << (bit % 8));
    }
    /* replayed: frame 0 twice */
    wire_buf_t r = {rb_malloc(2 * s.len), 0, 2 * s.len};
    for (int k = 0; k < 2; k++) {
        memcpy(r.data + r.len, s.data + at[0], at[1] - at[0]);
        r.len += at[1] - at[0];
    }
    rx.n = 0;
    ASSERT_EQ(feed_sealed(r.data, r.len, &rx, &failed), 1);
    ASSERT(failed);
    /* reordered: frame 1 first */
    r.len = 0;
    memcpy(r.data, s.data + at[1], at[2] - at[1]);
    r.len = at[2] - at[1];
    rx.n = 0;
    ASSERT_EQ(feed_sealed(r.data, r.len, &rx, &failed), 0);
    ASSERT(failed);
    /* dropped: frames 0 and 2 (frame 2 is not frame 1) */
    memcpy(r.data, s.data + at[0], at[1] - at[0]);
    memcpy(r.data + (at[1] - at[0]), s.data + at[2], at[3] - at[2]);
    r.len = (at[1] - at[0]) + (at[3] - at[2]);
    rx.n = 0;
    ASSERT_EQ(feed_sealed(r.data, r.len, &rx, &failed), 1);
    ASSERT(failed);
    /* truncated: frame 0 without its last byte, the header fixed to match */
    size_t n0 = at[1] - at[0];
    memcpy(r.data, s.data, n0 - 1);
    uint32_t l = (uint32_t)(n0 - 1 - WIRE_HEADER_BYTES);
    r.data[0] = (uint8_t)(l >> 24), r.data[1] = (uint8_t)(l >> 16), r.data[2] = (uint8_t)(l >> 8), r.data[3] = (uint8_t)l;
    rx.n = 0;
    ASSERT_EQ(feed_sealed(r.data, n0 - 1, &rx, &failed), 0);
    ASSERT(failed);
    /* reflected: a frame sent back to its sender, who opens with the other
     * direction's key */
    wire_key_t back = {{0}, 0};
    randombytes_buf(back.k, sizeof back.k);
    ASSERT_EQ(feed_sealed(s.data, s.len, &back, &failed), 0);
    ASSERT(failed);
    /* a clear frame where a sealed one is due */
    wire_buf_t c = {0};
    wire_msg_t hb = {.type = WIRE_HEARTBEAT, .heartbeat = {.seq = 1}};
    ASSERT_EQ(wire_frame_encode(&hb, NULL, 0, &c, &err), 0);
    rx.n = 0;
    ASSERT_EQ(feed_sealed(c.data, c.len, &rx, &failed), 0);
    ASSERT(failed);
    /* a fixed buffer: the tag must fit */
    uint8_t small[64];
    size_t len = c.len;
    memcpy(small, c.data, c.len);
    ASSERT_EQ(wire_seal_to(&tx, small, c.len + WIRE_SEAL_BYTES - 1, &len, &err), RB_ELIMIT);
    ASSERT_EQ(wire_seal_to(&tx, small, sizeof small, &len, &err), 0);
    ASSERT_EQ(len, c.len + WIRE_SEAL_BYTES);
    wire_buf_free(&c);
    free(r.data);
    wire_buf_free(&s);
}

TEST(wire_loopback_peers)
{
    struct sockaddr_in in4 = {.sin_family = AF_INET};
    struct sockaddr_in6 in6 = {.sin6_family = AF_INET6};
    const char *yes4[] = {"127.0.0.1", "127.255.3.4"}, *no4[] = {"10.0.0.1", "0.0.0.0", "128.0.0.1", "192.168.1.1"};
    for (size_t i = 0; i < RB_COUNTOF(yes4); i++) {
        ASSERT_EQ(inet_pton(AF_INET, yes4[i], &in4.sin_addr), 1);
        ASSERT_EQ(wire_peer_is_loopback((struct sockaddr *)&in4), 1);
    }
    for (size_t i = 0; i < RB_COUNTOF(no4); i++) {
        ASSERT_EQ(inet_pton(AF_INET, no4[i], &in4.sin_addr), 1);
        ASSERT_EQ(wire_peer_is_loopback((struct sockaddr *)&in4), 0);
    }
    const char *yes6[] = {"::1", "::ffff:127.0.0.1"}, *no6[] = {"::", "::2", "::ffff:10.0.0.1", "2001:db8::1", "fe80::1"};
    for (size_t i = 0; i < RB_COUNTOF(yes6); i++) {
        ASSERT_EQ(inet_pton(AF_INET6, yes6[i], &in6.sin6_addr), 1);
        ASSERT_EQ(wire_peer_is_loopback((struct sockaddr *)&in6), 1);
    }
    for (size_t i = 0; i < RB_COUNTOF(no6); i++) {
        ASSERT_EQ(inet_pton(AF_INET6, no6[i], &in6.sin6_addr), 1);
        ASSERT_EQ(wire_peer_is_loopback((struct sockaddr *)&in6), 0);
    }
    struct sockaddr_un un = {.sun_family = AF_UNIX};
    ASSERT_EQ(wire_peer_is_loopback((struct sockaddr *)&un), 0);
    ASSERT_EQ(wire_peer_is_loopback(NULL), 0);
}

/* ---- peer links: the seal of a partial sum ------------------------------------------------ */

static void be32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v >> 24), p[1] = (uint8_t)(v >> 16), p[2] = (uint8_t)(v >> 8), p[3] = (uint8_t)v;
}

/* The seal docs/protocol.md writes down, from libsodium directly: frame
 * (header and Envelope) into out (n + 16 bytes). */
static void seal_by_hand(const uint8_t key[WIRE_TREE_KEY_BYTES], const uint8_t *frame, size_t n, uint64_t job,
                         uint32_t iteration, uint32_t share, uint32_t parent, uint8_t *out)
{
    uint8_t nonce[12] = {0}, ad[20];
    be32(nonce, share);
    be32(ad, (uint32_t)(job >> 32));
    be32(ad + 4, (uint32_t)job);
    be32(ad + 8, iteration);
    be32(ad + 12, share);
    be32(ad + 16, parent);
    unsigned long long clen;
    ASSERT_EQ(crypto_aead_chacha20poly1305_ietf_encrypt(out, &clen, frame, n, ad, sizeof ad, NULL, nonce, key), 0);
    ASSERT_EQ(clen, n + 16);
}

/* A Partial {job, iteration, share, parent} around bytes sealed by hand
 * (p->sealed malloc'd). */
static void partial_by_hand(const uint8_t key[WIRE_TREE_KEY_BYTES], const uint8_t *frame, size_t n, uint64_t job,
                            int iteration, int share, int parent, wire_partial_t *p)
{
    *p = (wire_partial_t){.job_id = job, .iteration = iteration, .share = share, .parent_share = parent,
                          .sealed = malloc(n + 16), .nsealed = n + 16};
    seal_by_hand(key, frame, n, job, (uint32_t)iteration, (uint32_t)share, (uint32_t)parent, p->sealed);
}

/* open(p) fails with code and a message containing want, out left empty. */
static void expect_no_open(const uint8_t key[WIRE_TREE_KEY_BYTES], const wire_partial_t *p, const wire_dims_t *dims,
                           uint32_t max_frame, int code, const char *want)
{
    wire_msg_t out;
    rb_err_t err = {{0}};
    int rc = wire_partial_open(key, p, dims, max_frame, &out, &err);
    if (rc != code || !strstr(err.msg, want)) {
        fprintf(stderr, "want %d \"%s\", got %d \"%s\"\n", code, want, rc, err.msg);
        ASSERT(0);
    }
    ASSERT_EQ(out.type, WIRE_NONE);
}

/* open(seal(r)) is r field for field, and the seal is the documented
 * construction byte for byte. */
TEST(wire_partial_seal_opens_to_the_same_result)
{
    ASSERT(sodium_init() >= 0);
    uint8_t key[WIRE_TREE_KEY_BYTES];
    for (int round = 0; round < 60; round++) {
        randombytes_buf(key, sizeof key);
        wire_msg_t r, p, o;
        rb_err_t err;
        rnd_msg(WIRE_RESULT, &r);
        if (round == 0) { /* an empty sum seals too */
            r.result.nreceivers = r.result.nshooters = r.result.nlight_shooters = r.result.nshares = 0;
        }
        int share = rndi(0, WIRE_MAX_SHARES - 1), parent = (share + rndi(1, 100)) % WIRE_MAX_SHARES;
        ASSERT_EQ(wire_partial_seal(key, &r.result, share, parent, &test_dims, 0, &p, &err), 0);
        ASSERT_EQ(p.type, WIRE_PARTIAL);
        ASSERT(p.partial.job_id == r.result.job_id && p.partial.iteration == r.result.iteration);
        ASSERT(p.partial.share == share && p.partial.parent_share == parent);
        ASSERT_EQ(wire_check(&p, NULL, &err), 0);
        wire_buf_t f = {0};
        ASSERT_EQ(wire_frame_encode(&r, &test_dims, 0, &f, &err), 0);
        ASSERT_EQ(p.partial.nsealed, f.len + 16);
        uint8_t *want = malloc(f.len + 16);
        seal_by_hand(key, f.data, f.len, r.result.job_id, (uint32_t)r.result.iteration, (uint32_t)share,
                     (uint32_t)parent, want);
        ASSERT(!memcmp(want, p.partial.sealed, f.len + 16));
        ASSERT_EQ(wire_partial_open(key, &p.partial, &test_dims, 0, &o, &err), 0);
        ASSERT_EQ(o.type, WIRE_RESULT);
        ASSERT(same_msg(&r, &o));
        free(want);
        wire_buf_free(&f);
        wire_msg_clear(&o);
        wire_msg_clear(&p);
        wire_msg_clear(&r);
    }
}

TEST(wire_partial_refuses_what_does_not_open)
{
    ASSERT(sodium_init() >= 0);
    uint8_t key[WIRE_TREE_KEY_BYTES], other[WIRE_TREE_KEY_BYTES], zero[WIRE_TREE_KEY_BYTES] = {0};
    randombytes_buf(key, sizeof key);
    memcpy(other, key, sizeof key);
    other[17] ^= 0x40;
    wire_msg_t r, p, o;
    rb_err_t err;
    rnd_msg(WIRE_RESULT, &r);
    r.result.job_id = 5, r.result.iteration = 9;
    ASSERT_EQ(wire_partial_seal(key, &r.result, 3, 1, &test_dims, 0, &p, &err), 0);
    wire_partial_t *pp = &p.partial;
    ASSERT_EQ(wire_partial_open(key, pp, &test_dims, 0, &o, &err), 0);
    wire_msg_clear(&o);

    /* a flipped bit in any byte of the sealed bytes (ciphertext or tag) */
    for (size_t i = 0; i < pp->nsealed; i++) {
        uint8_t bit = (uint8_t)(1u << rndi(0, 7));
        pp->sealed[i] ^= bit;
        expect_no_open(key, pp, &test_dims, 0, RB_EINVAL, "Partial from share 3: the seal does not open (wrong key or altered)");
        pp->sealed[i] ^= bit;
    }
    /* another key; and the clear fields, each bound by the seal */
    expect_no_open(other, pp, &test_dims, 0, RB_EINVAL, "does not open");
    pp->share = 2;
    expect_no_open(key, pp, &test_dims, 0, RB_EINVAL, "Partial from share 2: the seal does not open");
    pp->share = 3, pp->parent_share = 0;
    expect_no_open(key, pp, &test_dims, 0, RB_EINVAL, "does not open");
    pp->parent_share = 1, pp->iteration = 10;
    expect_no_open(key, pp, &test_dims, 0, RB_EINVAL, "does not open");
    pp->iteration = 9, pp->job_id = 6;
    expect_no_open(key, pp, &test_dims, 0, RB_EINVAL, "does not open");
    pp->job_id = 5;
    /* cut short by a byte (the tag no longer matches) */
    pp->nsealed--;
    expect_no_open(key, pp, &test_dims, 0, RB_EINVAL, "does not open");
    pp->nsealed++;
    ASSERT_EQ(wire_partial_open(key, pp, &test_dims, 0, &o, &err), 0);
    wire_msg_clear(&o);
    /* a key of zeros was never drawn: it neither seals nor opens */
    expect_no_open(zero, pp, &test_dims, 0, RB_EINVAL, "the tree key is all zero");
    wire_msg_t q;
    ASSERT_EQ(wire_partial_seal(zero, &r.result, 3, 1, &test_dims, 0, &q, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "all zero") && q.type == WIRE_NONE);
    /* the frame limit: a sum too big is neither sealed nor opened */
    wire_buf_t f = {0};
    ASSERT_EQ(wire_frame_encode(&r, &test_dims, 0, &f, &err), 0);
    uint32_t payload = (uint32_t)(f.len - 4);
    ASSERT_EQ(wire_partial_seal(key, &r.result, 3, 1, &test_dims, payload - 1, &q, &err), RB_ELIMIT);
    ASSERT_EQ(q.type, WIRE_NONE);
    expect_no_open(key, pp, &test_dims, payload - 1, RB_ELIMIT, "Partial from share 3: a sum of");
    ASSERT_EQ(wire_partial_open(key, pp, &test_dims, payload, &o, &err), 0);
    wire_msg_clear(&o);
    /* a Partial's own fields: checked before sealing */
    ASSERT_EQ(wire_partial_seal(key, &r.result, 3, 3, &test_dims, 0, &q, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "Partial.parent_share=3 is the sender's own share"));
    ASSERT_EQ(wire_partial_seal(key, &r.result, WIRE_MAX_SHARES, 3, &test_dims, 0, &q, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "Partial.share=65536"));
    wire_msg_clear(&p);
    /* the sum is validated against the job: a receiver past its patches */
    int recv9[] = {3, 9};
    int64_t acc9[] = {1, 1, 1, 2, 2, 2};
    wire_result_t r9 = {.job_id = 5, .iteration = 9, .receivers = recv9, .nreceivers = 2, .acc = acc9};
    ASSERT_EQ(wire_partial_seal(key, &r9, 3, 1, &test_dims, 0, &p, &err), 0);
    wire_dims_t tiny = {8, 4, 0};
    expect_no_open(key, &p.partial, &tiny, 0, RB_EINVAL,
                   "Partial from share 3: frame 1: IterationResult.receivers[1]=9 out of range (patches 8)");
    wire_msg_clear(&p);

    /* Sealed right by a key holder, but not the sum the Partial announces:
     * a Heartbeat; the sum of another job or iteration; bytes that are no
     * frame. */
    wire_msg_t hb = {.type = WIRE_HEARTBEAT, .heartbeat = {.seq = 77}};
    wire_buf_t h = {0};
    ASSERT_EQ(wire_frame_encode(&hb, NULL, 0, &h, &err), 0);
    wire_partial_t x;
    partial_by_hand(key, h.data, h.len, 5, 9, 3, 1, &x);
    expect_no_open(key, &x, &test_dims, 0, RB_EINVAL, "Partial from share 3: holds a Heartbeat, not an IterationResult");
    free(x.sealed);
    partial_by_hand(key, f.data, f.len, 6, 9, 3, 1, &x);
    expect_no_open(key, &x, &test_dims, 0, RB_EINVAL, "holds the sum of job 5 iteration 9, the Partial says job 6 iteration 9");
    free(x.sealed);
    partial_by_hand(key, f.data, f.len, 5, 8, 3, 1, &x);
    expect_no_open(key, &x, &test_dims, 0, RB_EINVAL, "the Partial says job 5 iteration 8");
    free(x.sealed);
    partial_by_hand(key, f.data, f.len - 1, 5, 9, 3, 1, &x);
    expect_no_open(key, &x, &test_dims, 0, RB_EPARSE, "the sealed bytes are not one frame");
    free(x.sealed);
    partial_by_hand(key, (const uint8_t *)"\0\0", 2, 5, 9, 3, 1, &x);
    expect_no_open(key, &x, &test_dims, 0, RB_EPARSE, "a sum of 2 frame bytes");
    free(x.sealed);
    /* a Partial that fails its own checks is refused before anything is opened */
    partial_by_hand(key, f.data, f.len, 5, 9, 3, 3, &x);
    expect_no_open(key, &x, &test_dims, 0, RB_EINVAL, "Partial.parent_share=3 is the sender's own share");
    free(x.sealed);
    wire_buf_free(&h);
    wire_buf_free(&f);
    wire_msg_clear(&r);
}

/* WIRE_PARTIAL_OVERHEAD covers what a Partial adds to the frame it seals,
 * measured with every clear field at its largest. */
TEST(wire_partial_overhead_is_enough)
{
    ASSERT(sodium_init() >= 0);
    uint8_t key[WIRE_TREE_KEY_BYTES];
    randombytes_buf(key, sizeof key);
    rb_err_t err;
    wire_msg_t r, p;
    rnd_msg(WIRE_RESULT, &r);
    r.result.job_id = UINT64_MAX;
    r.result.iteration = WIRE_MAX_ITERATION;
    wire_buf_t f = {0}, b = {0};
    ASSERT_EQ(wire_frame_encode(&r, &test_dims, 0, &f, &err), 0);
    ASSERT_EQ(wire_partial_seal(key, &r.result, WIRE_MAX_SHARES - 1, WIRE_MAX_SHARES - 2, &test_dims,
                                (uint32_t)(f.len - 4), &p, &err), 0);
    ASSERT_EQ(wire_frame_encode(&p, NULL, 0, &b, &err), 0);
    size_t over = (b.len - 4) - (f.len - 4);
    /* Two length varints (the body's, the sealed bytes') each grow by at
     * most 2 bytes more on the way to a 1 GiB frame (5 bytes at most). */
    size_t grow = 0;
    for (size_t v = b.len; v >= 128; v >>= 7)
        grow++;
    printf("a Partial adds %zu bytes to the %zu-byte frame it seals (up to %zu at 1 GiB)\n", over, f.len - 4,
           over + 2 * (4 - grow));
    ASSERT(over + 2 * (4 - grow) <= WIRE_PARTIAL_OVERHEAD);
    ASSERT_EQ(wire_frame_encode(&p, NULL, (uint32_t)(f.len - 4) + WIRE_PARTIAL_OVERHEAD, &b, &err), 0);
    wire_buf_free(&f);
    wire_buf_free(&b);
    wire_msg_clear(&p);
    wire_msg_clear(&r);
}

/* ---- peer links: sockets ------------------------------------------------------------------ */

static int fd_blocking(int fd)
{
    return !(fcntl(fd, F_GETFL) & O_NONBLOCK);
}

static int fd_cloexec(int fd)
{
    return (fcntl(fd, F_GETFD) & FD_CLOEXEC) != 0;
}

/* A listener on 127.0.0.1 and one link to it: *cfd the child's end, *afd
 * the parent's. */
static int link_open(int *cfd, int *afd, char *addr, size_t cap)
{
    rb_err_t err;
    int port = 0, lfd = wire_peer_listen("127.0.0.1", 0, &port, &err);
    ASSERT(lfd >= 0 && port > 0);
    snprintf(addr, cap, "127.0.0.1:%d", port);
    *cfd = wire_peer_connect(addr, 2000, &err);
    ASSERT(*cfd >= 0);
    *afd = wire_peer_accept(lfd, 2000, &err);
    ASSERT(*afd >= 0);
    return lfd;
}

/* A Partial sent, received, opened, and its PartialTaken back, over
 * loopback in one process; the byte counts are the encoded sizes. */
TEST(wire_peer_link_over_loopback)
{
    ASSERT(sodium_init() >= 0);
    rb_err_t err;
    int port = 0;
    int lfd = wire_peer_listen("127.0.0.1", 0, &port, &err);
    ASSERT(lfd >= 0 && port > 0);
    ASSERT(!fd_blocking(lfd) && fd_cloexec(lfd));
    char addr[64];
    snprintf(addr, sizeof addr, "127.0.0.1:%d", port);
    int cfd = wire_peer_connect(addr, 2000, &err);
    ASSERT(cfd >= 0);
    int afd = wire_peer_accept(lfd, 2000, &err);
    ASSERT(afd >= 0);
    ASSERT(fd_blocking(cfd) && fd_cloexec(cfd) && fd_blocking(afd) && fd_cloexec(afd));

    uint8_t key[WIRE_TREE_KEY_BYTES];
    randombytes_buf(key, sizeof key);
    wire_msg_t r, p, got, sum, back;
    rnd_msg(WIRE_RESULT, &r);
    ASSERT_EQ(wire_partial_seal(key, &r.result, 3, 1, &test_dims, 0, &p, &err), 0);
    wire_buf_t b = {0};
    ASSERT_EQ(wire_frame_encode(&p, NULL, 0, &b, &err), 0);
    ASSERT_EQ(wire_peer_send(cfd, &p, NULL, 0, 2000, &err), (long)b.len);
    size_t bytes = 0;
    ASSERT_EQ(wire_peer_recv(afd, NULL, 0, 2000, &got, &bytes, &err), 0);
    ASSERT_EQ(bytes, b.len);
    ASSERT(same_msg(&p, &got));
    ASSERT_EQ(wire_partial_open(key, &got.partial, &test_dims, 0, &sum, &err), 0);
    ASSERT(same_msg(&r, &sum));
    wire_msg_t t = {.type = WIRE_PARTIAL_TAKEN,
                    .partial_taken = {got.partial.job_id, got.partial.iteration, got.partial.share}};
    wire_buf_t tb = {0};
    ASSERT_EQ(wire_frame_encode(&t, NULL, 0, &tb, &err), 0);
    ASSERT_EQ(wire_peer_send(afd, &t, NULL, WIRE_MIN_FRAME, 2000, &err), (long)tb.len);
    ASSERT_EQ(wire_peer_recv(cfd, NULL, WIRE_MIN_FRAME, 2000, &back, &bytes, &err), 0);
    ASSERT_EQ(bytes, tb.len);
    ASSERT(same_msg(&t, &back));
    /* the parent closes: the child's next receive is a closed link */
    close(afd);
    wire_msg_clear(&got);
    ASSERT_EQ(wire_peer_recv(cfd, NULL, 0, 2000, &got, &bytes, &err), RB_ECONN);
    ASSERT(strstr(err.msg, "closed the link before a frame") && bytes == 0 && got.type == WIRE_NONE);
    close(cfd);

    /* Two frames back to back: each receive takes exactly its own. */
    cfd = wire_peer_connect(addr, 2000, &err);
    afd = wire_peer_accept(lfd, 2000, &err);
    ASSERT(cfd >= 0 && afd >= 0);
    ASSERT_EQ(wire_peer_send(cfd, &t, NULL, 0, 2000, &err), (long)tb.len);
    ASSERT_EQ(wire_peer_send(cfd, &p, NULL, 0, 2000, &err), (long)b.len);
    ASSERT_EQ(wire_peer_recv(afd, NULL, 0, 2000, &back, &bytes, &err), 0);
    ASSERT(same_msg(&t, &back) && bytes == tb.len);
    ASSERT_EQ(wire_peer_recv(afd, NULL, 0, 2000, &got, &bytes, &err), 0);
    ASSERT(same_msg(&p, &got) && bytes == b.len);
    close(cfd);
    close(afd);

    /* every IPv4 address (NULL host) takes a loopback connection too */
    int any = 0, lfd2 = wire_peer_listen(NULL, 0, &any, &err);
    ASSERT(lfd2 >= 0 && any > 0);
    snprintf(addr, sizeof addr, "127.0.0.1:%d", any);
    cfd = wire_peer_connect(addr, 2000, &err);
    afd = wire_peer_accept(lfd2, 2000, &err);
    ASSERT(cfd >= 0 && afd >= 0);
    close(cfd);
    close(afd);
    close(lfd2);
    close(lfd);
    wire_buf_free(&b);
    wire_buf_free(&tb);
    wire_msg_clear(&got);
    wire_msg_clear(&sum);
    wire_msg_clear(&p);
    wire_msg_clear(&r);
}

static void write_raw(int fd, const void *p, size_t n)
{
    ASSERT_EQ(send(fd, p, n, MSG_NOSIGNAL), (long)n);
}

TEST(wire_peer_timeouts_and_refusals)
{
    rb_err_t err;
    char addr[64];
    int cfd, afd, lfd = link_open(&cfd, &afd, addr, sizeof addr);
    wire_msg_t m;
    size_t bytes;

    /* nothing sent: a timeout, on time */
    double t0 = rb_now();
    ASSERT_EQ(wire_peer_recv(afd, NULL, 0, 300, &m, &bytes, &err), RB_ETIMEOUT);
    double dt = rb_now() - t0;
    printf("recv timed out after %.3f s (timeout 0.3 s)\n", dt);
    ASSERT(dt >= 0.29 && dt <= 0.45);
    ASSERT(strstr(err.msg, "127.0.0.1:") && strstr(err.msg, "no frame within 300 ms") && bytes == 0);
    /* nobody connects: the same */
    t0 = rb_now();
    ASSERT_EQ(wire_peer_accept(lfd, 200, &err), RB_ETIMEOUT);
    dt = rb_now() - t0;
    ASSERT(dt >= 0.19 && dt <= 0.3);
    ASSERT(strstr(err.msg, "within 200 ms"));
    /* half a header, then silence */
    write_raw(cfd, "\0\0", 2);
    ASSERT_EQ(wire_peer_recv(afd, NULL, 0, 100, &m, &bytes, &err), RB_ETIMEOUT);
    ASSERT(strstr(err.msg, "2 of 4 frame bytes") && bytes == 2);
    close(cfd);
    close(afd);

    /* a header over the limit is refused before its payload is read: the
     * payload is still in the socket afterwards */
    cfd = wire_peer_connect(addr, 2000, &err);
    afd = wire_peer_accept(lfd, 2000, &err);
    uint8_t big[4 + 100] = {0, 0, 0x10, 0}; /* 4096 announced */
    memset(big + 4, 0x5c, 100);
    write_raw(cfd, big, sizeof big);
    usleep(20000);
    ASSERT_EQ(wire_peer_recv(afd, NULL, 1024, 2000, &m, &bytes, &err), RB_ELIMIT);
    ASSERT(strstr(err.msg, "frame announces 4096 bytes, over the 1024-byte limit") && bytes == 4);
    ASSERT_EQ(m.type, WIRE_NONE);
    uint8_t rest[200];
    ASSERT_EQ(recv(afd, rest, sizeof rest, MSG_DONTWAIT), 100);
    close(cfd);
    close(afd);

    /* a frame cut short by a close; a frame that is no Envelope */
    cfd = wire_peer_connect(addr, 2000, &err);
    afd = wire_peer_accept(lfd, 2000, &err);
    uint8_t cut[14] = {0, 0, 0, 100};
    write_raw(cfd, cut, sizeof cut);
    close(cfd);
    ASSERT_EQ(wire_peer_recv(afd, NULL, 0, 2000, &m, &bytes, &err), RB_ECONN);
    ASSERT(strstr(err.msg, "closed the link 14 bytes into a 104-byte frame") && bytes == 14);
    close(afd);
    cfd = wire_peer_connect(addr, 2000, &err);
    afd = wire_peer_accept(lfd, 2000, &err);
    write_raw(cfd, "\0\0\0\3\x08\x02\xff", 7);
    ASSERT(wire_peer_recv(afd, NULL, 0, 2000, &m, &bytes, &err) < 0);
    ASSERT(!strncmp(err.msg, "127.0.0.1:", 10) && strstr(err.msg, ": frame 1: ") && bytes == 7);
    ASSERT_EQ(m.type, WIRE_NONE);

    /* what the limit or the checks refuse is not sent at all */
    wire_msg_t p;
    rnd_msg(WIRE_PARTIAL, &p);
    free(p.partial.sealed);
    p.partial.nsealed = 5000;
    p.partial.sealed = calloc(5000, 1);
    ASSERT_EQ(wire_peer_send(cfd, &p, NULL, 4096, 2000, &err), RB_ELIMIT);
    ASSERT(strstr(err.msg, "Partial") && strstr(err.msg, "4096"));
    p.partial.parent_share = p.partial.share;
    ASSERT_EQ(wire_peer_send(cfd, &p, NULL, 0, 2000, &err), RB_EINVAL);
    ASSERT_EQ(wire_peer_recv(afd, NULL, 0, 100, &m, &bytes, &err), RB_ETIMEOUT);
    ASSERT_EQ(bytes, 0);
    wire_msg_clear(&p);
    close(cfd);
    close(afd);

    /* a port in use; a port out of range; a closed port; not an address */
    int port = atoi(strchr(addr, ':') + 1);
    ASSERT_EQ(wire_peer_listen("127.0.0.1", port, NULL, &err), RB_ECONN);
    char want[160];
    snprintf(want, sizeof want, "cannot listen on %s: ", addr);
    ASSERT(strstr(err.msg, want) && strstr(err.msg, "in use"));
    ASSERT_EQ(wire_peer_listen(NULL, 65536, NULL, &err), RB_EINVAL);
    close(lfd);
    t0 = rb_now();
    ASSERT_EQ(wire_peer_connect(addr, 2000, &err), RB_ECONN);
    snprintf(want, sizeof want, "cannot connect to %s: Connection refused", addr);
    ASSERT(!strcmp(err.msg, want));
    ASSERT(rb_now() - t0 < 1.0);
    ASSERT_EQ(wire_peer_connect("not an address", 2000, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "not an address"));
}

typedef struct send_job {
    int fd;
    const wire_msg_t *m;
    uint32_t max_frame;
    int timeout_ms;
    long rc;
    rb_err_t err;
} send_job_t;

static void *send_thread(void *arg)
{
    send_job_t *j = arg;
    j->rc = wire_peer_send(j->fd, j->m, NULL, j->max_frame, j->timeout_ms, &j->err);
    return NULL;
}

/* A Partial larger than the sockets hold: sent in many writes that resume
 * while the other side reads, received whole; and with nobody reading, the
 * send gives up on time. */
TEST(wire_peer_large_frames)
{
    rb_err_t err;
    char addr[64];
    int cfd, afd, lfd = link_open(&cfd, &afd, addr, sizeof addr);
    wire_msg_t p, got;
    rnd_msg(WIRE_PARTIAL, &p);
    free(p.partial.sealed);
    p.partial.nsealed = 24u << 20;
    p.partial.sealed = malloc(p.partial.nsealed);
    for (size_t i = 0; i < p.partial.nsealed; i++)
        p.partial.sealed[i] = (uint8_t)(i * 131 + (i >> 12));
    wire_buf_t b = {0};
    ASSERT_EQ(wire_frame_encode(&p, NULL, 64u << 20, &b, &err), 0);
    send_job_t j = {.fd = cfd, .m = &p, .max_frame = 64u << 20, .timeout_ms = 20000};
    pthread_t th;
    ASSERT_EQ(pthread_create(&th, NULL, send_thread, &j), 0);
    size_t bytes;
    ASSERT_EQ(wire_peer_recv(afd, NULL, 64u << 20, 20000, &got, &bytes, &err), 0);
    pthread_join(th, NULL);
    ASSERT_EQ(j.rc, (long)b.len);
    ASSERT_EQ(bytes, b.len);
    ASSERT(same_msg(&p, &got));
    wire_msg_clear(&got);

    /* nobody reads: the send times out within ~1.5 x its timeout (the
     * sockets take a few MiB, then it stalls) */
    p.partial.nsealed = 12u << 20;
    double t0 = rb_now();
    long rc = wire_peer_send(cfd, &p, NULL, 64u << 20, 300, &err);
    double dt = rb_now() - t0;
    printf("a send to a peer that does not read gave up after %.3f s: %s\n", dt, err.msg);
    ASSERT_EQ(rc, RB_ETIMEOUT);
    ASSERT(dt >= 0.29 && dt <= 0.45);
    ASSERT(strstr(err.msg, "Partial not sent within 300 ms") && strstr(err.msg, "bytes went"));
    close(cfd);
    close(afd);
    close(lfd);
    wire_buf_free(&b);
    wire_msg_clear(&p);
}

/* ---- the delta ---------------------------------------------------------------------------- */

static rad_delta_t *delta_new(int npatches, int iteration, int exp)
{
    rad_delta_t *d = rb_calloc(1, sizeof *d);
    d->npatches = npatches;
    d->iteration = iteration;
    d->exp = exp;
    d->acc = rb_calloc((size_t)npatches * 3 + 1, sizeof *d->acc);
    return d;
}

/* Equal acc bits, rays, and shooters as sets. */
static int same_delta(const rad_delta_t *a, const rad_delta_t *b)
{
    if (a->npatches != b->npatches || a->iteration != b->iteration || a->exp != b->exp || a->rays != b->rays ||
        a->nshooters != b->nshooters || memcmp(a->acc, b->acc, (size_t)a->npatches * 3 * sizeof *a->acc))
        return 0;
    int *x = malloc(((size_t)a->nshooters + 1) * sizeof *x), *y = malloc(((size_t)a->nshooters + 1) * sizeof *y);
    if (a->nshooters > 0) {
        memcpy(x, a->shooters, (size_t)a->nshooters * sizeof *x);
        memcpy(y, b->shooters, (size_t)a->nshooters * sizeof *y);
    }
    qsort(x, (size_t)a->nshooters, sizeof *x, fx_cmp_int);
    qsort(y, (size_t)a->nshooters, sizeof *y, fx_cmp_int);
    int same = !memcmp(x, y, (size_t)a->nshooters * sizeof *x);
    free(x);
    free(y);
    return same;
}

/* d -> IterationResult -> frame -> decode -> merge into a zero delta;
 * returns the frame's size, and the receivers in *nrecv. */
static size_t delta_roundtrip(const rad_delta_t *d, const wire_dims_t *dims, int *nrecv)
{
    wire_msg_t m, back;
    rb_err_t err;
    ASSERT_EQ(wire_result_from_delta(d, 42, &m, &err), 0);
    wire_buf_t b = {0};
    if (wire_frame_encode(&m, dims, 0, &b, &err) != 0)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(b.len > 0);
    ASSERT_EQ(decode_frame(&b, dims, &back, &err), 0);
    ASSERT(same_msg(&m, &back));
    rad_delta_t *z = delta_new(d->npatches, d->iteration, d->exp);
    ASSERT_EQ(wire_result_merge(&back.result, z, 0, &err), 0);
    ASSERT(same_delta(d, z));
    *nrecv = m.result.nreceivers;
    size_t n = b.len;
    rad_delta_free(z);
    wire_msg_clear(&m);
    wire_msg_clear(&back);
    wire_buf_free(&b);
    return n;
}

TEST(wire_delta_roundtrip_exact)
{
    for (int round = 0; round < 50; round++) {
        int np = rndi(1, 3000), nl = rndi(0, 5);
        rad_delta_t *d = delta_new(np, rndi(0, 1000), rndi(-50, 200));
        for (int i = 0; i < np; i++)
            if (rndi(0, 3) == 0)
                for (int c = 0; c < 3; c++)
                    d->acc[3 * i + c] = rndi(0, 1) ? (int64_t)(rnd() >> 2) : (int64_t)(rnd() % 100);
        for (int i = 0; i < np; i++) /* shooters in the order added: lights and patches mixed */
            if (rndi(0, 20) == 0) {
                rb_grow(&d->shooters, &d->cap_shooters, d->nshooters + 2, sizeof *d->shooters);
                d->shooters[d->nshooters++] = i;
                if (nl && rndi(0, 3) == 0) {
                    int l = rndi(0, nl - 1), dup = 0;
                    for (int k = 0; k < d->nshooters; k++)
                        dup |= d->shooters[k] == RAD_LIGHT_ID(l);
                    if (!dup)
                        d->shooters[d->nshooters++] = RAD_LIGHT_ID(l);
                }
            }
        d->rays = rnd();
        wire_dims_t dims = {np, 10, nl};
        int nrecv;
        delta_roundtrip(d, &dims, &nrecv);
        int want = 0;
        for (int i = 0; i < np; i++)
            want += (d->acc[3 * i] | d->acc[3 * i + 1] | d->acc[3 * i + 2]) != 0;
        ASSERT_EQ(nrecv, want);
        rad_delta_free(d);
    }

    /* Refusals: a value of 2^62, a shooter twice, a merge into another
     * iteration, a sum that would reach 2^62. */
    rb_err_t err;
    wire_msg_t m;
    rad_delta_t *d = delta_new(4, 3, 10);
    d->acc[5] = WIRE_ACC_LIMIT;
    ASSERT_EQ(wire_result_from_delta(d, 1, &m, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "patch 1 channel 2"));
    ASSERT_EQ(m.type, WIRE_NONE);
    d->acc[5] = WIRE_ACC_LIMIT - 1;
    int ids[] = {2, RAD_LIGHT_ID(0), 2};
    rb_grow(&d->shooters, &d->cap_shooters, 3, sizeof *d->shooters);
    memcpy(d->shooters, ids, sizeof ids);
    d->nshooters = 3;
    ASSERT_EQ(wire_result_from_delta(d, 1, &m, &err), RB_EINVAL);
    if (!strstr(err.msg, "shooter 2 named twice"))
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(strstr(err.msg, "shooter 2 named twice"));
    d->nshooters = 2;
    ASSERT_EQ(wire_result_from_delta(d, 1, &m, &err), 0);
    ASSERT_EQ(m.result.nlight_shooters, 1);
    ASSERT_EQ(m.result.light_shooters[0], 0);
    ASSERT_EQ(m.result.nshooters, 1);
    rad_delta_t *other = delta_new(4, 4, 10);
    ASSERT_EQ(wire_result_merge(&m.result, other, 0, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "iteration 3"));
    rad_delta_free(other);
    other = delta_new(4, 3, 10);
    ASSERT_EQ(wire_result_merge(&m.result, other, 0, &err), 0);
    ASSERT_EQ(wire_result_merge(&m.result, other, 0, &err), RB_EINVAL); /* the same again: 2 x (2^62 - 1) */
    ASSERT(strstr(err.msg, "reaches 2^62"));
    ASSERT_EQ(other->acc[5], WIRE_ACC_LIMIT - 1); /* unchanged by the refusal */
    ASSERT_EQ(other->nshooters, 2);
    rad_delta_t *few = delta_new(1, 3, 10);
    ASSERT_EQ(wire_result_merge(&m.result, few, 0, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "out of range (patches 1)"));
    rad_delta_free(few);
    rad_delta_free(other);
    rad_delta_free(d);
    wire_msg_clear(&m);
}

/* Coding 1's predictions on any values the wire allows (negative ones,
 * as an overshooting job sends, the bounds, r of 0 beside g and b that
 * are not): encoded and decoded, every value comes back. And a grey delta
 * (g = b = r) costs one byte a receiver for each of g and b. */
TEST(wire_delta_ratio_coding_any_values)
{
    rb_err_t err;
    for (int round = 0; round < 200; round++) {
        int n = rndi(1, 400);
        wire_msg_t m;
        memset(&m, 0, sizeof m);
        m.type = WIRE_RESULT;
        m.result.job_id = 1;
        m.result.receivers = malloc((size_t)n * sizeof(int));
        m.result.acc = malloc((size_t)n * 3 * sizeof(int64_t));
        for (int i = 0; i < n; i++) {
            m.result.receivers[i] = i;
            for (int c = 0; c < 3; c++) {
                int64_t v;
                switch (rndi(0, 5)) {
                case 0: v = 0; break;
                case 1: v = rndi(0, 1) ? WIRE_ACC_LIMIT - 1 : -(WIRE_ACC_LIMIT - 1); break;
                case 2: v = rndi(-3, 3); break;
                default: v = (int64_t)(rnd() % (uint64_t)(WIRE_ACC_LIMIT - 1)) * (rndi(0, 1) ? 1 : -1); break;
                }
                m.result.acc[3 * i + c] = v;
            }
            if ((m.result.acc[3 * i] | m.result.acc[3 * i + 1] | m.result.acc[3 * i + 2]) == 0)
                m.result.acc[3 * i + 2] = 1; /* no receiver has all three 0 */
        }
        m.result.nreceivers = n;
        wire_dims_t dims = {n, 10, 0};
        wire_buf_t b = {0};
        ASSERT_EQ(wire_frame_encode(&m, &dims, 0, &b, &err), 0);
        wire_msg_t back;
        ASSERT_EQ(decode_frame(&b, &dims, &back, &err), 0);
        ASSERT(same_msg(&m, &back));
        wire_msg_clear(&back);
        wire_buf_free(&b);
        if (round == 0) {
            /* grey (g = b = r, r odd so never 0): every prediction is r
             * itself, so g and b are n zero residuals, a byte each. With
             * g = b = 0 instead, every residual but the first is 0 as well
             * (r x 0 / r), and the first is -r[0]: no shorter. */
            for (int i = 0; i < n; i++) {
                int64_t *a = m.result.acc + 3 * i;
                a[0] |= 1;
                a[1] = a[2] = a[0];
            }
            ASSERT_EQ(wire_frame_encode(&m, &dims, 0, &b, &err), 0);
            size_t grey = b.len;
            wire_buf_free(&b);
            for (int i = 0; i < n; i++)
                m.result.acc[3 * i + 1] = m.result.acc[3 * i + 2] = 0;
            ASSERT_EQ(wire_frame_encode(&m, &dims, 0, &b, &err), 0);
            ASSERT(grey <= b.len);
            ASSERT(b.len - grey <= 2 * 9); /* the first residual's varint, at most 9 bytes more each */
            wire_buf_free(&b);
        }
        wire_msg_clear(&m);
    }
}

/* The Cornell box as radbake bake prepares it (default patch size, PVS). */
static bake_t *cornell_open(void)
{
    scene_t *s = scene_new();
    rb_err_t err = {{0}};
    if (obj_load(s, test_path("scenes/cornell/CornellBox-Original.obj"), &err) != 0)
        fprintf(stderr, "%s\n", err.msg);
    return fx_bake(s, 0, 1, BAKE_READY);
}

/* The bytes per receiving patch of the IterationResult frame (everything:
 * length, envelope, shooters, receivers, values) on the deltas of a real
 * bake of the Cornell box at radbake bake's defaults; the deltas of two
 * workers merged in either order equal the single-process delta. */
TEST(wire_delta_cornell_bytes_per_patch)
{
    bake_t *k = cornell_open();
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    o.threads = 2;
    int *ids = malloc((size_t)rad_select_max(k->rs, &o) * sizeof *ids);
    wire_dims_t dims = {k->patches->n, k->bsp->nleaves, k->scene->nlights};
    double worst = 0, worst_shifted = 0;
    size_t total = 0, total_recv = 0;
    for (int it = 0; it < 6; it++) {
        int n = rad_select(k->rs, st, &o, ids);
        ASSERT(n > 0);
        rad_delta_t *d = rad_delta_new(k->rs, st);
        ASSERT_EQ(rad_shoot(k->rs, st, &o, ids, n, d), 0);
        int nrecv;
        size_t bytes = delta_roundtrip(d, &dims, &nrecv);
        ASSERT(nrecv > 0);
        double per = (double)bytes / nrecv;
        total += bytes;
        total_recv += (size_t)nrecv;
        worst = fmax(worst, per);

        /* The same delta on a scale 2^20 coarser (a fixed-point headroom of
         * 2^42 instead of rad.c's 2^62): what the target needs. */
        rad_delta_t *c = delta_new(d->npatches, d->iteration, d->exp - 20);
        for (int i = 0; i < 3 * d->npatches; i++)
            c->acc[i] = d->acc[i] >> 20;
        rb_grow(&c->shooters, &c->cap_shooters, d->nshooters, sizeof *c->shooters);
        memcpy(c->shooters, d->shooters, (size_t)d->nshooters * sizeof *c->shooters);
        c->nshooters = d->nshooters;
        c->rays = d->rays;
        int nrecv_c;
        size_t bytes_c = delta_roundtrip(c, &dims, &nrecv_c);
        worst_shifted = fmax(worst_shifted, (double)bytes_c / nrecv_c);

        /* Two workers: halves of the shooters, merged in both orders. */
        rad_delta_t *h1 = rad_delta_new(k->rs, st), *h2 = rad_delta_new(k->rs, st);
        ASSERT_EQ(rad_shoot(k->rs, st, &o, ids, n / 2, h1), 0);
        ASSERT_EQ(rad_shoot(k->rs, st, &o, ids + n / 2, n - n / 2, h2), 0);
        wire_msg_t r1, r2;
        rb_err_t err;
        ASSERT_EQ(wire_result_from_delta(h1, 1, &r1, &err), 0);
        ASSERT_EQ(wire_result_from_delta(h2, 1, &r2, &err), 0);
        rad_delta_t *ab = delta_new(d->npatches, d->iteration, d->exp), *ba = delta_new(d->npatches, d->iteration, d->exp);
        ASSERT_EQ(wire_result_merge(&r1.result, ab, 0, &err), 0);
        ASSERT_EQ(wire_result_merge(&r2.result, ab, 0, &err), 0);
        ASSERT_EQ(wire_result_merge(&r2.result, ba, 0, &err), 0);
        ASSERT_EQ(wire_result_merge(&r1.result, ba, 0, &err), 0);
        ASSERT(same_delta(ab, d));
        ASSERT(same_delta(ba, d));
        printf("iteration %d: %d shooters, %d of %d patches receive, %zu bytes: %.2f bytes per receiving patch "
               "(%.2f on a 2^20 coarser scale)\n",
               it, n, nrecv, k->patches->n, bytes, per, (double)bytes_c / nrecv_c);
        ASSERT_EQ(rad_apply(k->rs, st, d), 0);

        /* The other direction: the next Iterate to one worker holding every
         * patch, with the unshot radiance of each patch that changed (it
         * received, or it shot). */
        wire_msg_t im = {.type = WIRE_ITERATE};
        im.iterate.job_id = 1;
        im.iterate.iteration = st->iteration;
        im.iterate.exp = d->exp;
        im.iterate.changed = malloc((size_t)k->patches->n * sizeof(int));
        im.iterate.unshot = malloc((size_t)k->patches->n * sizeof(vec3_t));
        for (int i = 0; i < k->patches->n; i++) {
            int shot = 0;
            for (int j = 0; j < d->nshooters; j++)
                shot |= d->shooters[j] == i;
            if (shot || (d->acc[3 * i] | d->acc[3 * i + 1] | d->acc[3 * i + 2])) {
                im.iterate.changed[im.iterate.nchanged] = i;
                im.iterate.unshot[im.iterate.nchanged++] = st->unshot[i];
            }
        }
        wire_buf_t ib = {0};
        ASSERT_EQ(wire_frame_encode(&im, &dims, 0, &ib, &err), 0);
        printf("  next Iterate: %d changed patches, %.2f bytes per changed patch\n", im.iterate.nchanged,
               (double)ib.len / im.iterate.nchanged);
        wire_buf_free(&ib);
        wire_msg_clear(&im);
        wire_msg_clear(&r1);
        wire_msg_clear(&r2);
        rad_delta_free(ab);
        rad_delta_free(ba);
        rad_delta_free(h1);
        rad_delta_free(h2);
        rad_delta_free(c);
        rad_delta_free(d);
    }
    printf("cornell: %.2f bytes per receiving patch over 6 iterations (worst %.2f; fixed width would be 28); "
           "%.2f at 2^42 headroom\n",
           (double)total / total_recv, worst, worst_shifted);
    /* rad.c's scale leaves ~50 significant bits per channel: 3 x 50 bits
     * would be 19 bytes before any framing. g and b go as their error
     * against r's colour ratio of the receiver before (coding 1), which
     * the Cornell box's walls share with their neighbours, so the frame
     * meets 16 on rad.c's scale too (it took 15.7 with every channel
     * coded as r). */
    ASSERT(worst <= 16);
    ASSERT(worst_shifted <= 16);
    free(ids);
    rad_state_free(st);
    bake_free(k);
}
