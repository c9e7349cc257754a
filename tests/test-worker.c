/*
 * test-worker.c - the worker library (worker/worker.c) against a fake
 * coordinator written here with the wire_* functions (tests/wirepeer.h):
 * a distributed bake of a small room, driven the way the coordinator does
 * it (rad_select, Iterate per worker, wire_result_merge, rad_apply), must
 * end bit-identical to rad_solve in-process, with one worker and with the
 * shooters split over two; an Assign whose dims do not match is refused
 * with Error{INVALID} and the connection kept; Iterates that do not fit the
 * loaded job are refused the same way; Release and Error{CANCELLED} free the
 * job; heartbeats flow while idle; worker_stop returns promptly. The luxel
 * phase in parts: LightWork for every part of the plan comes back as one
 * LightResult a part, the bytes a local recording of that part gives, and
 * the outputs written from them are the local bake's byte for byte; a
 * LightWork that does not fit (no solution yet, another job, the wrong
 * part count or radiance size) is refused and the worker keeps serving.
 */
#include "fixtures.h"
#include "test.h"

#include "bake.h"
#include "lmpart.h"
#include "sink.h"
#include "wire.h"
#include "wire_conn.h"
#include "wirepeer.h"
#include "worker.h"

#include <pthread.h>
#include <stdlib.h>
#include <string.h>

/* ---- the scene: a closed room with a floating box, a point light -------------- */

static void obj_box(char *buf, size_t cap, size_t *len, int *nv, vec3_t lo, vec3_t hi, int inward)
{
    /* corners c[bit x | bit y << 1 | bit z << 2]; faces counter-clockwise
     * seen from outside (reversed for inward) */
    static const int f[6][4] = {{0, 4, 6, 2}, {1, 3, 7, 5}, {0, 1, 5, 4}, {2, 6, 7, 3}, {0, 2, 3, 1}, {4, 5, 7, 6}};
    for (int i = 0; i < 8; i++)
        *len += (size_t)snprintf(buf + *len, cap - *len, "v %g %g %g\n", i & 1 ? hi.x : lo.x, i & 2 ? hi.y : lo.y,
                                 i & 4 ? hi.z : lo.z);
    for (int k = 0; k < 6; k++) {
        int a[4];
        for (int j = 0; j < 4; j++)
            a[j] = *nv + 1 + f[k][inward ? 3 - j : j];
        *len += (size_t)snprintf(buf + *len, cap - *len, "f %d %d %d %d\n", a[0], a[1], a[2], a[3]);
    }
    *nv += 8;
}

typedef struct room {
    char obj[4096];
    char mtl[128];
    job_file_t extra[1];
    scene_light_t light;
    job_input_t in;
    bake_t *job;
    rad_opts_t ro;
    void *geometry, *pvs;
    size_t geometry_len, pvs_len;
    int *leaves, lights[1];         /* Assign's initial share: everything */
} room_t;

/* luxel: the job's luxel size (0: the default). */
static void room_open_luxel(room_t *r, double luxel)
{
    memset(r, 0, sizeof *r);
    size_t len = 0;
    int nv = 0;
    len += (size_t)snprintf(r->obj, sizeof r->obj, "mtllib room.mtl\nusemtl white\n");
    obj_box(r->obj, sizeof r->obj, &len, &nv, v3(0, 0, 0), v3(4, 3, 5), 1);
    obj_box(r->obj, sizeof r->obj, &len, &nv, v3(1.2, 0.4, 1.5), v3(2.7, 1.4, 3.5), 0);
    snprintf(r->mtl, sizeof r->mtl, "newmtl white\nKd 0.7 0.6 0.5\n");
    r->extra[0] = (job_file_t){"room.mtl", r->mtl, strlen(r->mtl)};
    r->light = (scene_light_t){.pos = v3(0.7, 2.4, 0.8), .intensity = v3(3, 2, 1)};
    r->in = (job_input_t){.scene = r->obj, .scene_len = len, .scene_name = "room.obj", .format = JOB_FORMAT_OBJ,
                          .extra = r->extra, .nextra = 1, .lights = &r->light, .nlights = 1, .patch_size = 0.5,
                          .luxel_size = luxel, .trace = TRACE_BSP, .threads = 2};
    rb_err_t err;
    r->job = bake_open_job(&r->in, NULL, 0, &err);
    if (!r->job)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(r->job);
    ASSERT(r->job->patches->n > 100);
    r->ro = rad_opts_default();
    r->ro.threads = 2;
    r->ro.max_iterations = 6;
    r->geometry = job_input_pack(&r->in, &r->geometry_len);
    r->pvs = job_pack_pvs(r->job->pvs, &r->pvs_len);
    ASSERT(r->geometry && r->pvs);
    r->leaves = malloc(sizeof *r->leaves * (size_t)r->job->bsp->nleaves);
    for (int i = 0; i < r->job->bsp->nleaves; i++)
        r->leaves[i] = i;
}

static void room_open(room_t *r)
{
    room_open_luxel(r, 0);
}

static void room_close(room_t *r)
{
    free(r->geometry);
    free(r->pvs);
    free(r->leaves);
    bake_free(r->job);
}

static wire_dims_t room_dims(const room_t *r)
{
    return (wire_dims_t){r->job->patches->n, r->job->bsp->nleaves, r->job->scene->nlights};
}

static wire_msg_t room_assign(room_t *r, uint64_t job_id)
{
    wire_msg_t m = {.type = WIRE_ASSIGN};
    wire_assign_t *a = &m.assign;
    a->job_id = job_id;
    a->dims = room_dims(r);
    a->params = (wire_params_t){.ff = r->ro.ff, .vis_rays = r->ro.vis_rays, .shooters_per_leaf = r->ro.shooters_per_leaf,
                                .max_iterations = r->ro.max_iterations, .threshold = r->ro.threshold,
                                .clamp = r->ro.clamp, .no_pvs = 0, .seed = r->ro.seed, .patch_size = 0.5,
                                .luxel_size = r->in.luxel_size, .trace = 1 + TRACE_BSP};
    a->leaves = r->leaves;
    a->nleaves = r->job->bsp->nleaves;
    a->lights = r->lights;
    a->nlights = 1;
    a->geometry = r->geometry;
    a->geometry_len = r->geometry_len;
    a->pvs = r->pvs;
    a->pvs_len = r->pvs_len;
    return m;
}

/* ---- workers in threads ---------------------------------------------------------- */

typedef struct wthread {
    worker_t *w;
    int rc;
    pthread_t th;
} wthread_t;

static void *wthread_main(void *ud)
{
    wthread_t *t = ud;
    t->rc = worker_run(t->w);
    return NULL;
}

static void wthread_start(wthread_t *t, int port, int reconnect, const char *name)
{
    char addr[64];
    snprintf(addr, sizeof addr, "127.0.0.1:%d", port);
    worker_opts_t o = worker_opts_default();
    o.server = addr;
    o.name = name;
    o.threads = 2;
    o.reconnect = reconnect;
    o.quiet = 1;
    t->w = worker_new(&o); /* copies addr */
    ASSERT(t->w);
    t->rc = -100;
    ASSERT(pthread_create(&t->th, NULL, wthread_main, t) == 0);
}

static void wthread_join(wthread_t *t)
{
    pthread_join(t->th, NULL);
    worker_free(t->w);
}

static wire_msg_t expect(tp_peer_t *p, wire_type_t type)
{
    wire_msg_t m;
    rb_err_t err = {{0}};
    int rc = tp_recv(p, 20000, &m, &err);
    if (rc)
        fprintf(stderr, "expect %s: %s\n", wire_type_name(type), err.msg);
    ASSERT_EQ(rc, 0);
    if (m.type != type)
        fprintf(stderr, "want %s, got %s (%s)\n", wire_type_name(type), wire_type_name(m.type),
                m.type == WIRE_ERROR ? m.error.text : "");
    ASSERT_EQ(m.type, type);
    return m;
}

/* ---- the distributed bake ---------------------------------------------------------- */

/* Bake the room over nw workers the coordinator's way; shooter k of an
 * iteration goes to worker (k + iteration) % nw, so every worker gets
 * patches and, in turn, the light. Returns the final state. */
static rad_state_t *bake_over(room_t *r, tp_peer_t *peers, int nw, int iterations)
{
    const rad_scene_t *rs = r->job->rs;
    wire_dims_t dims = room_dims(r);
    rad_state_t *st = rad_state_new(rs);
    int *ids = malloc(sizeof *ids * (size_t)rad_select_max(rs, &r->ro));
    int np = dims.npatches;
    int *sh = malloc(sizeof *sh * (size_t)np), *lsh = malloc(sizeof *lsh * (size_t)(dims.nlights + 1));
    vec3_t *un = malloc(sizeof *un * (size_t)np);
    while (st->iteration < iterations) {
        int n = rad_select(rs, st, &r->ro, ids);
        ASSERT(n > 0);
        int exp = rad_delta_exp(rs, st);
        rad_delta_t *d = rad_delta_new(rs, st);
        ASSERT_EQ(d->exp, exp);
        for (int k = 0; k < nw; k++) {
            int ns = 0, nl = 0;
            for (int i = 0; i < n; i++) {
                if ((i + st->iteration) % nw != k)
                    continue;
                if (ids[i] >= 0)
                    sh[ns++] = ids[i];
                else
                    lsh[nl++] = RAD_ID_LIGHT(ids[i]);
            }
            qsort(sh, (size_t)ns, sizeof *sh, fx_cmp_int);
            qsort(lsh, (size_t)nl, sizeof *lsh, fx_cmp_int);
            for (int i = 0; i < ns; i++)
                un[i] = st->unshot[sh[i]];
            wire_msg_t m = {.type = WIRE_ITERATE};
            m.iterate = (wire_iterate_t){.job_id = 11, .iteration = st->iteration, .exp = exp, .shooters = sh,
                                         .nshooters = ns, .light_shooters = lsh, .nlight_shooters = nl,
                                         .changed = sh, .nchanged = ns, .unshot = un};
            ASSERT_EQ(wire_check(&m, &dims, NULL), 0);
            ASSERT_EQ(tp_send(&peers[k], &m), 0);
        }
        for (int k = 0; k < nw; k++) {
            wire_msg_t m = expect(&peers[k], WIRE_RESULT);
            ASSERT_EQ(wire_check(&m, &dims, NULL), 0);
            ASSERT_EQ(m.result.job_id, 11);
            ASSERT_EQ(m.result.iteration, st->iteration);
            ASSERT_EQ(m.result.exp, exp);
            rb_err_t err;
            ASSERT_EQ(wire_result_merge(&m.result, d, 0, &err), 0);
            wire_msg_clear(&m);
        }
        ASSERT_EQ(d->nshooters, n);
        ASSERT_EQ(rad_apply(rs, st, d), 0);
        rad_delta_free(d);
    }
    free(ids);
    free(sh);
    free(lsh);
    free(un);
    return st;
}

static void bake_test(int nw)
{
    unsetenv("RADBAKE_TOKEN_FILE");
    room_t r;
    room_open(&r);
    /* the reference: the whole solve in this process */
    rad_state_t *ref = rad_state_new(r.job->rs);
    rad_solve(r.job->rs, ref, &r.ro, NULL, NULL);
    ASSERT(ref->iteration >= 2);

    int port = 0, lfd = tp_listen(&port);
    ASSERT(lfd >= 0);
    ASSERT(lfd >= 0);
    wthread_t wt[2];
    tp_peer_t peers[2];
    char name[16];
    for (int k = 0; k < nw; k++) {
        snprintf(name, sizeof name, "w%d", k);
        wthread_start(&wt[k], port, 0, name);
        ASSERT_EQ(tp_accept(lfd, 5000, &peers[k]), 0);
        ASSERT_EQ(tp_handshake(&peers[k], NULL, 1000), 0);
        ASSERT_EQ(peers[k].threads, 2);
    }
    wire_msg_t a = room_assign(&r, 11);
    for (int k = 0; k < nw; k++)
        ASSERT_EQ(tp_send(&peers[k], &a), 0);
    for (int k = 0; k < nw; k++) {
        wire_msg_t m = expect(&peers[k], WIRE_READY);
        ASSERT_EQ(m.job_id, 11);
    }
    rad_state_t *st = bake_over(&r, peers, nw, ref->iteration);

    ASSERT_EQ(st->iteration, ref->iteration);
    ASSERT_EQ(st->rays, ref->rays);
    size_t bytes = sizeof(vec3_t) * (size_t)st->npatches;
    ASSERT(!memcmp(st->radiance, ref->radiance, bytes));
    ASSERT(!memcmp(st->unshot, ref->unshot, bytes));
    ASSERT(!memcmp(st->light_shot, ref->light_shot, (size_t)st->nlights));
    /* and the bake did something: light reached the walls */
    double sum = 0;
    for (int i = 0; i < st->npatches; i++)
        sum += st->radiance[i].x;
    ASSERT(sum > 0);

    wire_msg_t rel = {.type = WIRE_RELEASE, .job_id = 11};
    for (int k = 0; k < nw; k++) {
        ASSERT_EQ(tp_send(&peers[k], &rel), 0);
        tp_close(&peers[k]); /* a clean close: worker_run returns 0 */
        wthread_join(&wt[k]);
        ASSERT_EQ(wt[k].rc, 0);
    }
    close(lfd);
    rad_state_free(st);
    rad_state_free(ref);
    room_close(&r);
}

TEST(worker_bake_one_worker_matches_rad_solve)
{
    bake_test(1);
}

TEST(worker_bake_two_workers_match_rad_solve)
{
    bake_test(2);
}

/* ---- refusals ---------------------------------------------------------------------------- */

static void expect_invalid(tp_peer_t *p, uint64_t job_id, const char *text)
{
    wire_msg_t m = expect(p, WIRE_ERROR);
    ASSERT_EQ(m.error.code, WIRE_CODE_INVALID);
    ASSERT_EQ(m.error.job_id, job_id);
    if (!strstr(m.error.text, text))
        fprintf(stderr, "error text \"%s\" lacks \"%s\"\n", m.error.text, text);
    ASSERT(strstr(m.error.text, text));
}

TEST(worker_refuses_what_does_not_fit)
{
    unsetenv("RADBAKE_TOKEN_FILE");
    room_t r;
    room_open(&r);
    int port = 0, lfd = tp_listen(&port);
    ASSERT(lfd >= 0);
    wthread_t wt;
    tp_peer_t p;
    wthread_start(&wt, port, 0, "w-refuse");
    ASSERT_EQ(tp_accept(lfd, 5000, &p), 0);
    ASSERT_EQ(tp_handshake(&p, NULL, 1000), 0);
    wire_dims_t dims = room_dims(&r);

    /* wrong dims: refused, the worker stays idle and connected */
    wire_msg_t a = room_assign(&r, 21);
    a.assign.dims.npatches += 1;
    ASSERT_EQ(tp_send(&p, &a), 0);
    expect_invalid(&p, 21, "dims");
    a = room_assign(&r, 22);
    a.assign.dims.nleaves += 3;
    ASSERT_EQ(tp_send(&p, &a), 0);
    expect_invalid(&p, 22, "dims");
    /* geometry that is not a packed input */
    uint8_t junk[16] = {1, 2, 3};
    a = room_assign(&r, 23);
    a.assign.geometry = junk;
    a.assign.geometry_len = sizeof junk;
    ASSERT_EQ(tp_send(&p, &a), 0);
    expect_invalid(&p, 23, "geometry");
    /* every prepare-side parameter the Assign carries is checked against
     * the packed job: each mismatch is refused, naming the field */
    for (int f = 0; f < 9; f++) {
        static const char *const field[] = {"patch_size", "luxel_size", "materials", "entities", "allow_leak",
                                            "trace", "physical", "bounce_scale", "dirt_depth/scale/gain/angle"};
        a = room_assign(&r, 30 + (uint64_t)f);
        wire_params_t *q = &a.assign.params;
        switch (f) {
        case 0: q->patch_size *= 2; break;
        case 1: q->luxel_size = 0.125; break;
        case 2: snprintf(q->materials, sizeof q->materials, "other.txt"); break;
        case 3: q->entities = !q->entities; break;
        case 4: q->allow_leak = !q->allow_leak; break;
        case 5: q->trace = wire_trace_code(wire_trace_backend(q->trace) == TRACE_BSP ? TRACE_EMBREE : TRACE_BSP); break;
        /* a compiled level's options (the packed job has none here) */
        case 6: q->level.physical = 1; break;
        case 7: q->level.bounce_scale = 2; break;
        case 8: q->level.dirt_angle = 45; break;
        }
        ASSERT_EQ(tp_send(&p, &a), 0);
        expect_invalid(&p, 30 + (uint64_t)f, field[f]);
    }

    int sh[2] = {0, 1};
    vec3_t un[2] = {{1, 1, 1}, {1, 1, 1}};
    wire_msg_t it = {.type = WIRE_ITERATE};
    it.iterate = (wire_iterate_t){.job_id = 24, .iteration = 0, .exp = 40, .shooters = sh, .nshooters = 2,
                                  .changed = sh, .nchanged = 2, .unshot = un};
    /* no job loaded */
    ASSERT_EQ(tp_send(&p, &it), 0);
    expect_invalid(&p, 24, "no job is loaded");

    /* load it properly */
    a = room_assign(&r, 24);
    ASSERT_EQ(tp_send(&p, &a), 0);
    wire_msg_t m = expect(&p, WIRE_READY);
    ASSERT_EQ(m.job_id, 24);
    /* another job's Iterate */
    it.iterate.job_id = 25;
    ASSERT_EQ(tp_send(&p, &it), 0);
    expect_invalid(&p, 25, "job 24 is loaded");
    it.iterate.job_id = 24;
    /* a shooter past the job's patches (valid on the wire without dims) */
    int far[2] = {0, dims.npatches + 5};
    it.iterate.shooters = it.iterate.changed = far;
    ASSERT_EQ(tp_send(&p, &it), 0);
    expect_invalid(&p, 24, "shooters");
    /* a light that does not exist */
    int l9 = 9;
    it.iterate.shooters = it.iterate.changed = sh;
    it.iterate.light_shooters = &l9;
    it.iterate.nlight_shooters = 1;
    ASSERT_EQ(tp_send(&p, &it), 0);
    expect_invalid(&p, 24, "light_shooters");
    it.iterate.nlight_shooters = 0;
    /* a shooter without its unshot radiance */
    it.iterate.nchanged = 1;
    ASSERT_EQ(tp_send(&p, &it), 0);
    expect_invalid(&p, 24, "no unshot");
    it.iterate.nchanged = 2;
    /* an overshooting Iterate (an ambient, negative unshot) for a job that
     * does not overshoot: valid on the wire, refused by the job */
    vec3_t neg[2] = {{1, -1, 1}, {1, 1, 1}};
    it.iterate.has_ambient = 1;
    it.iterate.ambient = v3(0.25, 0.25, 0.25);
    it.iterate.unshot = neg;
    ASSERT_EQ(tp_send(&p, &it), 0);
    expect_invalid(&p, 24, "does not overshoot");
    it.iterate.has_ambient = 0;
    it.iterate.ambient = v3(0, 0, 0);
    it.iterate.unshot = un;
    /* and still serving: a valid Iterate is answered */
    ASSERT_EQ(tp_send(&p, &it), 0);
    m = expect(&p, WIRE_RESULT);
    ASSERT_EQ(m.result.job_id, 24);
    ASSERT_EQ(m.result.nshooters, 2);
    wire_msg_clear(&m);

    tp_close(&p);
    wthread_join(&wt);
    ASSERT_EQ(wt.rc, 0);
    close(lfd);
    room_close(&r);
}

TEST(worker_release_and_cancel_free_the_job)
{
    unsetenv("RADBAKE_TOKEN_FILE");
    room_t r;
    room_open(&r);
    int port = 0, lfd = tp_listen(&port);
    ASSERT(lfd >= 0);
    wthread_t wt;
    tp_peer_t p;
    wthread_start(&wt, port, 0, "w-release");
    ASSERT_EQ(tp_accept(lfd, 5000, &p), 0);
    ASSERT_EQ(tp_handshake(&p, NULL, 200), 0);
    int sh[1] = {3};
    vec3_t un[1] = {{0.5, 0.5, 0.5}};
    wire_msg_t it = {.type = WIRE_ITERATE};
    it.iterate = (wire_iterate_t){.job_id = 31, .iteration = 0, .exp = 40, .shooters = sh, .nshooters = 1,
                                  .changed = sh, .nchanged = 1, .unshot = un};

    /* Release: the job is gone (an Iterate for it is refused) */
    wire_msg_t a = room_assign(&r, 31);
    ASSERT_EQ(tp_send(&p, &a), 0);
    wire_msg_t m = expect(&p, WIRE_READY);
    ASSERT_EQ(tp_send(&p, &it), 0);
    m = expect(&p, WIRE_RESULT);
    wire_msg_clear(&m);
    wire_msg_t rel = {.type = WIRE_RELEASE, .job_id = 31};
    ASSERT_EQ(tp_send(&p, &rel), 0);
    ASSERT_EQ(tp_send(&p, &it), 0);
    expect_invalid(&p, 31, "no job is loaded");

    /* Error{CANCELLED} does the same */
    ASSERT_EQ(tp_send(&p, &a), 0);
    m = expect(&p, WIRE_READY);
    wire_msg_t can = {.type = WIRE_ERROR};
    can.error = (wire_error_t){.code = WIRE_CODE_CANCELLED, .job_id = 31};
    snprintf(can.error.text, sizeof can.error.text, "cancelled by the user");
    ASSERT_EQ(tp_send(&p, &can), 0);
    ASSERT_EQ(tp_send(&p, &it), 0);
    expect_invalid(&p, 31, "no job is loaded");

    /* a Release of another job leaves the loaded one; a second Assign
     * replaces it (the old one is freed: ASan would see a leak) */
    ASSERT_EQ(tp_send(&p, &a), 0);
    m = expect(&p, WIRE_READY);
    rel.job_id = 99;
    ASSERT_EQ(tp_send(&p, &rel), 0);
    ASSERT_EQ(tp_send(&p, &it), 0);
    m = expect(&p, WIRE_RESULT);
    wire_msg_clear(&m);
    a.assign.job_id = 32;
    ASSERT_EQ(tp_send(&p, &a), 0);
    m = expect(&p, WIRE_READY);
    ASSERT_EQ(m.job_id, 32);

    /* heartbeats come while idle, every heartbeat_ms / 2 */
    int hb = 0;
    double t0 = rb_now();
    while (hb < 2 && rb_now() - t0 < 5.0) {
        rb_err_t err;
        if (tp_recv2(&p, 1000, 1, &m, &err) == 0) {
            hb += m.type == WIRE_HEARTBEAT;
            wire_msg_clear(&m);
        }
    }
    ASSERT(hb >= 2);

    /* the connection ends with the job loaded: freed too */
    tp_close(&p);
    wthread_join(&wt);
    ASSERT_EQ(wt.rc, 0);
    close(lfd);
    room_close(&r);
}

/* ---- the luxel phase in parts ------------------------------------------------------------ */

static wire_msg_t light_work(uint64_t job_id, int nparts, uint32_t *parts, int nsent, uint8_t *rad, size_t rad_len)
{
    wire_msg_t m = {.type = WIRE_LIGHT_WORK};
    m.light_work = (wire_light_work_t){.job_id = job_id, .nparts = (uint32_t)nparts, .parts = parts, .nsent = nsent,
                                       .radiance = rad, .radiance_len = rad_len};
    return m;
}

/* Every output but report.json (it holds times) of a and b the same bytes. */
static void same_outputs(const sink_mem_t *a, const sink_mem_t *b)
{
    ASSERT_EQ(a->n, b->n);
    ASSERT(a->n >= 3);
    for (int i = 0; i < a->n; i++) {
        ASSERT(!strcmp(a->files[i].name, b->files[i].name));
        if (!strcmp(a->files[i].name, "report.json"))
            continue;
        if (a->files[i].len != b->files[i].len || memcmp(a->files[i].data, b->files[i].data, a->files[i].len))
            fprintf(stderr, "%s differs\n", a->files[i].name);
        ASSERT_EQ(a->files[i].len, b->files[i].len);
        ASSERT(!memcmp(a->files[i].data, b->files[i].data, a->files[i].len));
    }
}

TEST(worker_lights_parts_as_the_local_bake_does)
{
    unsetenv("RADBAKE_TOKEN_FILE");
    room_t r;
    room_open_luxel(&r, 0.06); /* fine enough for several parts */
    rad_state_t *ref = rad_state_new(r.job->rs);
    int why = rad_solve(r.job->rs, ref, &r.ro, NULL, NULL);
    ASSERT(why >= 0);
    int np = ref->npatches;

    int port = 0, lfd = tp_listen(&port);
    ASSERT(lfd >= 0);
    wthread_t wt;
    tp_peer_t p;
    wthread_start(&wt, port, 0, "w-light");
    ASSERT_EQ(tp_accept(lfd, 5000, &p), 0);
    ASSERT_EQ(tp_handshake(&p, NULL, 1000), 0);
    wire_msg_t a = room_assign(&r, 41);
    ASSERT_EQ(tp_send(&p, &a), 0);
    wire_msg_t m = expect(&p, WIRE_READY);
    ASSERT_EQ(m.job_id, 41);

    /* the plan, as the coordinator makes it */
    bake_out_opts_t o = wire_params_to_out_opts(&a.assign.params);
    o.threads = 2;
    o.rad = &r.ro;
    ASSERT(bake_light_parted(r.job, &o));
    int *first = NULL;
    int n = bake_light_plan(r.job, &o, &first);
    ASSERT(n >= 3);
    size_t rad_len;
    uint8_t *rad = wire_radiance_pack(ref->radiance, np, &rad_len);
    ASSERT_EQ(rad_len, 24 * (size_t)np);
    uint32_t *parts = malloc(sizeof *parts * (size_t)n);

    /* refusals, each answered with the connection kept */
    parts[0] = 0;
    wire_msg_t lw = light_work(41, n, parts, 1, NULL, 0);
    ASSERT_EQ(tp_send(&p, &lw), 0);
    expect_invalid(&p, 41, "LightWork for job 41 without the solution");
    lw = light_work(42, n, parts, 1, rad, rad_len);
    ASSERT_EQ(tp_send(&p, &lw), 0);
    expect_invalid(&p, 42, "LightWork for job 42, but job 41 is loaded");
    lw = light_work(41, n, parts, 1, rad, rad_len - 24); /* valid on the wire without dims */
    ASSERT_EQ(tp_send(&p, &lw), 0);
    expect_invalid(&p, 41, "LightWork.radiance");
    lw = light_work(41, n, parts, 1, NULL, 0); /* nothing was kept from the refused ones */
    ASSERT_EQ(tp_send(&p, &lw), 0);
    expect_invalid(&p, 41, "without the solution");
    char text[128];
    snprintf(text, sizeof text, "job 41 splits into %d parts here, the coordinator says %d", n, n + 1);
    lw = light_work(41, n + 1, parts, 1, rad, rad_len);
    ASSERT_EQ(tp_send(&p, &lw), 0);
    expect_invalid(&p, 41, text);

    /* the even parts with the solution, then the odd ones without it
     * (the worker kept it): one LightResult a part, in order */
    lmpart_t *replay = lmpart_new(r.job->scene->npolys);
    void *held = NULL; /* part 1's bytes, compared with a local recording below */
    size_t held_len = 0;
    int got = 0;
    for (int odd = 0; odd < 2; odd++) {
        int k = 0;
        for (int i = odd; i < n; i += 2)
            parts[k++] = (uint32_t)i;
        lw = light_work(41, n, parts, k, odd ? NULL : rad, odd ? 0 : rad_len);
        ASSERT_EQ(tp_send(&p, &lw), 0);
        for (int i = 0; i < k; i++) {
            m = expect(&p, WIRE_LIGHT_RESULT);
            const wire_light_result_t *lr = &m.light_result;
            ASSERT_EQ(lr->job_id, 41);
            ASSERT_EQ(lr->part, parts[i]);
            ASSERT(lr->seconds >= 0 && lr->seconds < 600);
            rb_err_t err = {{0}};
            int rc = lmpart_put(replay, first[lr->part], first[lr->part + 1], lr->charts, lr->charts_len, &err);
            if (rc)
                fprintf(stderr, "lmpart_put part %u: %s\n", lr->part, err.msg);
            ASSERT_EQ(rc, 0);
            if (lr->part == 1) {
                held = malloc(lr->charts_len);
                memcpy(held, lr->charts, lr->charts_len);
                held_len = lr->charts_len;
            }
            got++;
            wire_msg_clear(&m);
        }
    }
    ASSERT_EQ(got, n);
    ASSERT(held);

    /* part 1 is what a recording here gives, to the byte */
    rb_err_t err = {{0}};
    lmpart_t *rec = lmpart_new(r.job->scene->npolys);
    lmpart_want(rec, first[1], first[2]);
    bake_out_opts_t ro = o;
    ro.part = rec;
    ASSERT_EQ(bake_light(r.job, ref, &ro, &err), 0);
    void *mine = NULL;
    size_t mine_len = 0;
    ASSERT_EQ(lmpart_take(rec, first[1], first[2], &mine, &mine_len, &err), 0);
    ASSERT_EQ(mine_len, held_len);
    ASSERT(!memcmp(mine, held, held_len));
    free(mine);
    free(held);
    lmpart_free(rec);

    /* the outputs from the worker's charts are the local bake's */
    sink_mem_t plain, parted;
    sink_mem_init(&plain);
    sink_mem_init(&parted);
    ASSERT_EQ(bake_write(r.job, ref, why, &o, &plain.base, &err), 0);
    bake_out_opts_t po = o;
    po.part = replay;
    ASSERT_EQ(bake_write(r.job, ref, why, &po, &parted.base, &err), 0);
    ASSERT_EQ(lmpart_refused(replay), 0);
    same_outputs(&plain, &parted);
    sink_mem_clear(&plain);
    sink_mem_clear(&parted);
    lmpart_free(replay);

    /* Release frees the solution with the job */
    wire_msg_t rel = {.type = WIRE_RELEASE, .job_id = 41};
    ASSERT_EQ(tp_send(&p, &rel), 0);
    parts[0] = 0;
    lw = light_work(41, n, parts, 1, NULL, 0);
    ASSERT_EQ(tp_send(&p, &lw), 0);
    expect_invalid(&p, 41, "no job is loaded");

    tp_close(&p);
    wthread_join(&wt);
    ASSERT_EQ(wt.rc, 0);
    close(lfd);
    free(parts);
    free(rad);
    free(first);
    rad_state_free(ref);
    room_close(&r);
}

/* ---- stopping ------------------------------------------------------------------------------- */

TEST(worker_stop_returns_promptly)
{
    unsetenv("RADBAKE_TOKEN_FILE");
    /* connected and idle, with reconnect on */
    int port = 0, lfd = tp_listen(&port);
    ASSERT(lfd >= 0);
    wthread_t wt;
    tp_peer_t p;
    wthread_start(&wt, port, 1, "w-stop");
    ASSERT_EQ(tp_accept(lfd, 5000, &p), 0);
    ASSERT_EQ(tp_handshake(&p, NULL, 1000), 0);
    double t0 = rb_now();
    worker_stop(wt.w);
    wthread_join(&wt);
    ASSERT(rb_now() - t0 < 5.0);
    ASSERT_EQ(wt.rc, 0);
    /* the worker closed its side */
    wire_msg_t m;
    rb_err_t err;
    ASSERT_EQ(tp_recv(&p, 5000, &m, &err), RB_ECONN);
    tp_close(&p);
    close(lfd);

    /* no server at all, reconnecting with backoff */
    lfd = tp_listen(&port);
    close(lfd);
    wthread_start(&wt, port, 1, "w-stop2");
    usleep(300 * 1000);
    t0 = rb_now();
    worker_stop(wt.w);
    wthread_join(&wt);
    ASSERT(rb_now() - t0 < 5.0);
    ASSERT_EQ(wt.rc, 0);

    /* without reconnect, a refused connection is RB_ECONN with the message */
    wthread_start(&wt, port, 0, "w-once");
    pthread_join(wt.th, NULL);
    ASSERT_EQ(wt.rc, RB_ECONN);
    ASSERT(strstr(worker_last_error(wt.w), "Connection refused"));
    worker_free(wt.w);
}

TEST(worker_reconnects_after_the_server_closes)
{
    unsetenv("RADBAKE_TOKEN_FILE");
    int port = 0, lfd = tp_listen(&port);
    ASSERT(lfd >= 0);
    wthread_t wt;
    tp_peer_t p;
    wthread_start(&wt, port, 1, "w-again");
    ASSERT_EQ(tp_accept(lfd, 5000, &p), 0);
    ASSERT_EQ(tp_handshake(&p, NULL, 1000), 0);
    tp_close(&p);
    /* it comes back (after its 0.2 s backoff) with the same name */
    ASSERT_EQ(tp_accept(lfd, 5000, &p), 0);
    ASSERT_EQ(tp_handshake(&p, NULL, 1000), 0);
    ASSERT(!strcmp(p.name, "w-again"));
    worker_stop(wt.w);
    wthread_join(&wt);
    ASSERT_EQ(wt.rc, 0);
    tp_close(&p);
    close(lfd);
}
