/*
 * test-job.c - a job prepared from bytes: SHA-256 against the FIPS 180-4
 * examples, the byte forms of the input and the PVS (round trips, every
 * truncation and corruption refused), a job prepared from bytes
 * matching one prepared from a PVS it packed, and a job's scene reading
 * its referenced files from the job alone, never from the host.
 */
#include "fixtures.h"
#include "refine.h"
#include "test.h"

#include "bake.h"
#include "sha256.h"

#include <dirent.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

static void hex(const uint8_t *d, char *out)
{
    for (int i = 0; i < 32; i++)
        sprintf(out + 2 * i, "%02x", d[i]);
}

TEST(sha256_fips_examples)
{
    uint8_t d[32];
    char h[65];
    sha256("abc", 3, d);
    hex(d, h);
    ASSERT(!strcmp(h, "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"));
    sha256("", 0, d);
    hex(d, h);
    ASSERT(!strcmp(h, "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"));
    const char *two = "abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq";
    sha256(two, strlen(two), d);
    hex(d, h);
    ASSERT(!strcmp(h, "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1"));
    char *mil = malloc(1000000);
    memset(mil, 'a', 1000000);
    sha256(mil, 1000000, d);
    free(mil);
    hex(d, h);
    ASSERT(!strcmp(h, "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0"));
}

typedef struct cornell {
    char *obj, *mtl;
    size_t obj_len, mtl_len;
    job_file_t extra[1];
    scene_light_t light;
    job_input_t in;
} cornell_t;

static void cornell_input(cornell_t *c)
{
    memset(c, 0, sizeof *c);
    c->obj = fx_slurp(test_path("scenes/cornell/CornellBox-Original.obj"), &c->obj_len);
    c->mtl = fx_slurp(test_path("scenes/cornell/CornellBox-Original.mtl"), &c->mtl_len);
    c->extra[0] = (job_file_t){"CornellBox-Original.mtl", c->mtl, c->mtl_len};
    c->light = (scene_light_t){.pos = v3(0, 1.5, 0), .intensity = v3(1, 2, 3)};
    c->in = (job_input_t){.scene = c->obj, .scene_len = c->obj_len, .scene_name = "CornellBox-Original.obj",
                          .format = JOB_FORMAT_OBJ, .extra = c->extra, .nextra = 1, .lights = &c->light,
                          .nlights = 1, .patch_size = 0.25, .trace = TRACE_BSP, .threads = 2};
}

static void cornell_free(cornell_t *c)
{
    free(c->obj);
    free(c->mtl);
}

TEST(job_input_round_trip_and_corruption)
{
    cornell_t c;
    cornell_input(&c);
    size_t len;
    uint8_t *p = job_input_pack(&c.in, &len);
    job_input_t o;
    job_file_t *ex;
    scene_light_t *li;
    rb_err_t err;
    ASSERT_EQ(job_input_unpack(p, len, &o, &ex, &li, &err), 0);
    ASSERT(o.scene_len == c.obj_len && !memcmp(o.scene, c.obj, c.obj_len));
    ASSERT(!strcmp(o.scene_name, c.in.scene_name));
    ASSERT_EQ(o.nextra, 1);
    ASSERT(!strcmp(o.extra[0].name, "CornellBox-Original.mtl") && o.extra[0].len == c.mtl_len);
    ASSERT_EQ(o.nlights, 1);
    ASSERT(o.lights[0].pos.y == 1.5 && o.lights[0].intensity.z == 3);
    ASSERT(o.patch_size == 0.25 && o.trace == TRACE_BSP && o.materials == NULL);
    /* The same input packs to the same bytes (the cache key relies on it). */
    size_t len2;
    uint8_t *p2 = job_input_pack(&o, &len2);
    ASSERT(len2 == len && !memcmp(p, p2, len));
    free(p2);
    free(ex);
    free(li);
    /* Every truncation and a flipped byte anywhere are refused. */
    for (size_t n = 0; n < len; n += 1 + n / 64) {
        ASSERT(job_input_unpack(p, n, &o, &ex, &li, &err) == RB_EPARSE);
        ASSERT(ex == NULL && li == NULL);
    }
    for (size_t i = 0; i < len; i += 1 + i / 32) {
        p[i] ^= 0x40;
        ASSERT(job_input_unpack(p, len, &o, &ex, &li, &err) == RB_EPARSE);
        p[i] ^= 0x40;
    }
    /* The hash follows the input. */
    char h1[65], h2[65];
    job_hash(&c.in, h1);
    c.in.threads = 1; /* threads do not decide the result */
    job_hash(&c.in, h2);
    ASSERT(!strcmp(h1, h2));
    c.in.patch_size = 0.3;
    job_hash(&c.in, h2);
    ASSERT(strcmp(h1, h2) != 0);
    free(p);
    cornell_free(&c);
}

/* ---- level options: version 2, and version 1 kept without them ---------------------- */

/* The version 1 layout written out from its description (job.c's header
 * and docs/store.md), independently of job_input_pack: the model the
 * packer must still match for an input without level options. */
typedef struct ref_buf {
    uint8_t p[8192];
    size_t n;
} ref_buf_t;

static void ref_u32(ref_buf_t *b, uint32_t v)
{
    for (int i = 0; i < 4; i++)
        b->p[b->n++] = (uint8_t)(v >> (8 * i));
}

static void ref_u64(ref_buf_t *b, uint64_t v)
{
    for (int i = 0; i < 8; i++)
        b->p[b->n++] = (uint8_t)(v >> (8 * i));
}

static void ref_f64(ref_buf_t *b, double v)
{
    uint64_t u;
    memcpy(&u, &v, 8);
    ref_u64(b, u);
}

static void ref_bytes(ref_buf_t *b, const void *d, size_t n)
{
    ref_u64(b, n);
    memcpy(b->p + b->n, d, n);
    b->n += n;
}

static void ref_pack_v1(const job_input_t *in, ref_buf_t *b)
{
    b->n = 0;
    memcpy(b->p, "RBJI", 4);
    b->n = 4;
    ref_u32(b, 1);
    ref_u32(b, (uint32_t)in->format);
    ref_f64(b, in->patch_size);
    ref_f64(b, in->luxel_size);
    ref_u32(b, (uint32_t)in->no_pvs);
    ref_u32(b, (uint32_t)in->entities);
    ref_u32(b, (uint32_t)in->allow_leak);
    ref_u32(b, (uint32_t)in->trace);
    ref_bytes(b, in->scene_name, strlen(in->scene_name));
    ref_bytes(b, in->scene, in->scene_len);
    ref_bytes(b, in->materials ? in->materials : "", in->materials ? strlen(in->materials) : 0);
    ref_u32(b, (uint32_t)in->nextra);
    for (int i = 0; i < in->nextra; i++) {
        ref_bytes(b, in->extra[i].name, strlen(in->extra[i].name));
        ref_bytes(b, in->extra[i].data, in->extra[i].len);
    }
    ref_u32(b, (uint32_t)in->nlights);
    for (int i = 0; i < in->nlights; i++) {
        const scene_light_t *l = &in->lights[i];
        double v[6] = {l->pos.x, l->pos.y, l->pos.z, l->intensity.x, l->intensity.y, l->intensity.z};
        for (int k = 0; k < 6; k++)
            ref_f64(b, v[k]);
    }
    ref_u32(b, rb_crc32(0, b->p, b->n));
}

static uint32_t le32_at(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

/* A small input of every kind of field: two extra files, a materials
 * name, two lights, flags set. */
static job_input_t small_input(job_format_t format, const job_file_t *extra, const scene_light_t *lights)
{
    return (job_input_t){.scene = "v 0 0 0\n", .scene_len = 8, .scene_name = "s.map", .format = format,
                         .extra = extra, .nextra = 2, .lights = lights, .nlights = 2, .patch_size = 0.75,
                         .luxel_size = 0.125, .no_pvs = 1, .materials = "m.txt", .entities = 1,
                         .allow_leak = 0, .trace = TRACE_BSP, .threads = 3};
}

TEST(job_input_level_options_pack_as_version_2)
{
    static const job_file_t extra[2] = {{"m.txt", "* Kd 1 1 1\n", 11}, {"b.bin", "\0\1\2", 3}};
    static const scene_light_t lights[2] = {{.pos = {1, 2, 3}, .intensity = {4, 5, 6}},
                                            {.pos = {-1, 0.5, 1e9}, .intensity = {0, 0, 0.25}}};
    ref_buf_t ref;
    /* Without level options, every format packs to the version 1 bytes of
     * the model: the bytes, so the job_hash and PVS cache key, of every
     * job of before. */
    for (int f = JOB_FORMAT_OBJ; f <= JOB_FORMAT_BSP; f++) {
        job_input_t in = small_input((job_format_t)f, extra, lights);
        size_t len;
        uint8_t *p = job_input_pack(&in, &len);
        ref_pack_v1(&in, &ref);
        ASSERT(len == ref.n && !memcmp(p, ref.p, len));
        ASSERT_EQ(le32_at(p + 4), 1);
        free(p);
        /* threads do not decide the result: the hash is of the v1 bytes
         * with threads 0, which the input does not carry anyway */
        char h[65], want[65];
        job_hash(&in, h);
        uint8_t d[32];
        sha256(ref.p, ref.n, d);
        hex(d, want);
        ASSERT(!strcmp(h, want));
    }

    /* With them (a compiled level): version 2, a round trip keeping every
     * field bit for bit, the same bytes again, a new hash. */
    job_input_t in = small_input(JOB_FORMAT_BSP, extra, lights);
    char h0[65];
    job_hash(&in, h0);
    in.level = (job_level_opts_t){.physical = 1, .bounce_scale = 1.5, .dirt = 1, .dirt_depth = 64.25,
                                  .dirt_scale = 0.1, .dirt_gain = 2.5, .dirt_angle = 60};
    size_t len;
    uint8_t *p = job_input_pack(&in, &len);
    ASSERT_EQ(le32_at(p + 4), 2);
    ref_pack_v1(&in, &ref);
    ASSERT_EQ(len, ref.n + 4 + 8 + 4 + 4 * 8); /* the level block, after the tracer */
    ASSERT(!memcmp(p + 8, ref.p + 8, 36));      /* format .. trace as in version 1 */
    job_input_t o;
    job_file_t *ex;
    scene_light_t *li;
    rb_err_t err = {{0}};
    ASSERT_EQ(job_input_unpack(p, len, &o, &ex, &li, &err), 0);
    ASSERT(!memcmp(&o.level, &in.level, sizeof o.level));
    ASSERT(o.format == JOB_FORMAT_BSP && o.nextra == 2 && o.nlights == 2 && o.patch_size == 0.75);
    size_t len2;
    uint8_t *p2 = job_input_pack(&o, &len2);
    ASSERT(len2 == len && !memcmp(p, p2, len));
    free(p2);
    free(ex);
    free(li);
    char h1[65];
    job_hash(&in, h1);
    ASSERT(strcmp(h0, h1) != 0);
    /* each option alone is a version 2 input with its own hash */
    for (int k = 0; k < 7; k++) {
        job_input_t one = small_input(JOB_FORMAT_BSP, extra, lights);
        double *d[] = {&one.level.bounce_scale, &one.level.dirt_depth, &one.level.dirt_scale,
                       &one.level.dirt_gain, &one.level.dirt_angle};
        if (k == 0)
            one.level.physical = 1;
        else if (k == 1)
            one.level.dirt = 1;
        else
            *d[k - 2] = 2;
        size_t n1;
        uint8_t *q = job_input_pack(&one, &n1);
        ASSERT_EQ(le32_at(q + 4), 2);
        ASSERT_EQ(job_input_unpack(q, n1, &o, &ex, &li, &err), 0);
        ASSERT(!memcmp(&o.level, &one.level, sizeof o.level));
        free(ex);
        free(li);
        free(q);
        char hk[65];
        job_hash(&one, hk);
        ASSERT(strcmp(hk, h0) != 0);
    }
    /* every truncation of a version 2 input is refused */
    for (size_t n = 0; n < len; n += 1 + n / 64) {
        ASSERT(job_input_unpack(p, n, &o, &ex, &li, &err) == RB_EPARSE);
        ASSERT(ex == NULL && li == NULL);
    }
    free(p);
}

/* Adaptive patches pack as version 3: the other fields as in versions 1
 * and 2, patch_adapt and a level flag after the tracer, the level block
 * after them when the flag says so; each round trip keeps every field and
 * each level count has its own hash. Out-of-range values are refused. */
TEST(job_input_adaptive_patches_pack_as_version_3)
{
    static const job_file_t extra[2] = {{"m.txt", "* Kd 1 1 1\n", 11}, {"b.bin", "\0\1\2", 3}};
    static const scene_light_t lights[2] = {{.pos = {1, 2, 3}, .intensity = {4, 5, 6}},
                                            {.pos = {-1, 0.5, 1e9}, .intensity = {0, 0, 0.25}}};
    ref_buf_t ref;
    char h[REFINE_MAX_LEVELS + 1][65];
    for (int lv = 0; lv <= 1; lv++)
        for (int a = 0; a <= REFINE_MAX_LEVELS; a++) {
            job_input_t in = small_input(lv ? JOB_FORMAT_BSP : JOB_FORMAT_OBJ, extra, lights);
            if (lv)
                in.level.dirt = 1;
            in.patch_adapt = a;
            size_t len;
            uint8_t *p = job_input_pack(&in, &len);
            ASSERT_EQ(le32_at(p + 4), a ? 3 : lv ? 2 : 1);
            ref_pack_v1(&in, &ref);
            ASSERT(!memcmp(p + 8, ref.p + 8, 36)); /* format .. trace as in version 1 */
            if (a) {
                ASSERT_EQ(len, ref.n + 8 + (lv ? 4 + 8 + 4 + 4 * 8 : 0));
                ASSERT_EQ(le32_at(p + 44), a);
                ASSERT_EQ(le32_at(p + 48), lv);
            }
            job_input_t o;
            job_file_t *ex;
            scene_light_t *li;
            rb_err_t err = {{0}};
            ASSERT_EQ(job_input_unpack(p, len, &o, &ex, &li, &err), 0);
            ASSERT_EQ(o.patch_adapt, a);
            ASSERT(!memcmp(&o.level, &in.level, sizeof o.level));
            size_t len2;
            uint8_t *p2 = job_input_pack(&o, &len2);
            ASSERT(len2 == len && !memcmp(p, p2, len));
            free(p2);
            free(ex);
            free(li);
            if (!lv) {
                job_hash(&in, h[a]);
                for (int b = 0; b < a; b++)
                    ASSERT(strcmp(h[a], h[b]) != 0);
            }
            for (size_t n = 0; a && n < len; n += 1 + n / 64)
                ASSERT(job_input_unpack(p, n, &o, &ex, &li, &err) == RB_EPARSE);
            free(p);
        }
    /* a level count or flag out of range, with the checksum made right */
    static const struct { int at; uint32_t v; const char *want; } bad[] = {
        {44, 0, "patch_adapt"}, {44, REFINE_MAX_LEVELS + 1, "patch_adapt"}, {48, 2, "level flag"}};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        job_input_t in = small_input(JOB_FORMAT_OBJ, extra, lights);
        in.patch_adapt = 2;
        size_t len;
        uint8_t *p = job_input_pack(&in, &len);
        for (int k = 0; k < 4; k++)
            p[bad[i].at + k] = (uint8_t)(bad[i].v >> (8 * k));
        uint32_t crc = rb_crc32(0, p, len - 4);
        for (int k = 0; k < 4; k++)
            p[len - 4 + k] = (uint8_t)(crc >> (8 * k));
        job_input_t o;
        job_file_t *ex;
        scene_light_t *li;
        rb_err_t err = {{0}};
        ASSERT_EQ(job_input_unpack(p, len, &o, &ex, &li, &err), RB_EPARSE);
        if (!strstr(err.msg, bad[i].want))
            fprintf(stderr, "got \"%s\"\n", err.msg);
        ASSERT(strstr(err.msg, bad[i].want));
        free(p);
    }
}

/* Pack in (its level options as given, however wrong) and expect unpack
 * to refuse it with a message holding want. */
static void expect_unpack_refused(const job_input_t *in, const char *want)
{
    size_t len;
    uint8_t *p = job_input_pack(in, &len);
    job_input_t o;
    job_file_t *ex;
    scene_light_t *li;
    rb_err_t err = {{0}};
    ASSERT_EQ(job_input_unpack(p, len, &o, &ex, &li, &err), RB_EPARSE);
    ASSERT(ex == NULL && li == NULL);
    if (!strstr(err.msg, want))
        fprintf(stderr, "got \"%s\", want \"%s\"\n", err.msg, want);
    ASSERT(strstr(err.msg, want));
    free(p);
}

TEST(job_input_level_options_validated)
{
    static const job_file_t extra[2] = {{"m.txt", "* Kd 1 1 1\n", 11}, {"b.bin", "\0\1\2", 3}};
    static const scene_light_t lights[2] = {{.pos = {1, 2, 3}, .intensity = {4, 5, 6}},
                                            {.pos = {-1, 0.5, 1e9}, .intensity = {0, 0, 0.25}}};
    job_input_t in = small_input(JOB_FORMAT_BSP, extra, lights);
    /* out of range, not finite, not a flag */
    in.level.dirt_angle = 120;
    expect_unpack_refused(&in, "level.dirt_angle=120: want 0 or 1..90");
    in.level.dirt_angle = 0.5;
    expect_unpack_refused(&in, "level.dirt_angle=0.5");
    in.level.dirt_angle = 0;
    in.level.bounce_scale = -1;
    expect_unpack_refused(&in, "level.bounce_scale=-1");
    in.level.bounce_scale = 101;
    expect_unpack_refused(&in, "level.bounce_scale=101");
    in.level.bounce_scale = NAN;
    expect_unpack_refused(&in, "level.bounce_scale is not a finite number");
    in.level.bounce_scale = INFINITY;
    expect_unpack_refused(&in, "level.bounce_scale is not a finite number");
    in.level.bounce_scale = 0;
    in.level.dirt_depth = 2e6;
    expect_unpack_refused(&in, "level.dirt_depth");
    in.level.dirt_depth = 0;
    in.level.dirt_scale = 1e-4;
    expect_unpack_refused(&in, "level.dirt_scale");
    in.level.dirt_scale = 0;
    in.level.dirt_gain = 1000;
    expect_unpack_refused(&in, "level.dirt_gain");
    in.level.dirt_gain = 0;
    in.level.physical = 2;
    expect_unpack_refused(&in, "level.physical/dirt are not 0 or 1");
    in.level.physical = 0;
    in.level.dirt = 7;
    expect_unpack_refused(&in, "level.physical/dirt are not 0 or 1");
    in.level.dirt = 0;
    /* job_level_opts_check says the same, naming the field */
    rb_err_t err = {{0}};
    job_level_opts_t lo = {.dirt_angle = 91};
    ASSERT_EQ(job_level_opts_check(&lo, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "level.dirt_angle=91"));
    lo = (job_level_opts_t){.physical = 1, .bounce_scale = 100, .dirt = 1, .dirt_depth = 1e6, .dirt_scale = 1e-3,
                            .dirt_gain = 100, .dirt_angle = 1};
    ASSERT_EQ(job_level_opts_check(&lo, &err), 0);
    /* only a compiled level has them */
    for (int f = JOB_FORMAT_OBJ; f <= JOB_FORMAT_MAP; f++) {
        job_input_t o = small_input((job_format_t)f, extra, lights);
        o.level.physical = 1;
        expect_unpack_refused(&o, "not a compiled level");
    }
    /* a version 2 input whose options are all 0 is not one pack writes
     * (it would be a second form, so a second hash, of one job): the
     * version 1 bytes with the version set to 2 and a zero level block
     * spliced in after the tracer */
    ref_buf_t ref, v2;
    ref_pack_v1(&in, &ref);
    memcpy(v2.p, ref.p, 44);
    v2.p[4] = 2;
    memset(v2.p + 44, 0, 48);
    memcpy(v2.p + 92, ref.p + 44, ref.n - 4 - 44);
    v2.n = ref.n - 4 + 48;
    uint32_t crc = rb_crc32(0, v2.p, v2.n);
    for (int i = 0; i < 4; i++)
        v2.p[v2.n++] = (uint8_t)(crc >> (8 * i));
    job_input_t o;
    job_file_t *ex;
    scene_light_t *li;
    ASSERT_EQ(job_input_unpack(v2.p, v2.n, &o, &ex, &li, &err), RB_EPARSE);
    ASSERT(strstr(err.msg, "all 0"));
    /* and version 3 is nobody's */
    ref.p[4] = 3;
    crc = rb_crc32(0, ref.p, ref.n - 4);
    for (int i = 0; i < 4; i++)
        ref.p[ref.n - 4 + (size_t)i] = (uint8_t)(crc >> (8 * i));
    ASSERT_EQ(job_input_unpack(ref.p, ref.n, &o, &ex, &li, &err), RB_EPARSE);
    ASSERT(strstr(err.msg, "version"));
}

TEST(job_prepare_from_packed_pvs)
{
    cornell_t c;
    cornell_input(&c);
    rb_err_t err;
    bake_t *a = bake_open_job(&c.in, NULL, 0, &err);
    ASSERT(a);
    ASSERT(!a->pvs_from_cache && a->pvs);
    size_t len;
    uint8_t *blob = job_pack_pvs(a->pvs, &len);
    bake_t *b = bake_open_job(&c.in, blob, len, &err);
    ASSERT(b && b->pvs_from_cache);
    ASSERT_EQ(b->patches->n, a->patches->n);
    ASSERT_EQ(b->pvs->nleaves, a->pvs->nleaves);
    for (int i = 0; i < a->bsp->nleaves; i++)
        for (int k = 0; k < a->bsp->nleaves; k++)
            ASSERT_EQ(pvs_visible(a->pvs, i, k), pvs_visible(b->pvs, i, k));
    ASSERT_EQ(b->pvs->visible_pairs, a->pvs->visible_pairs);
    /* A corrupt or truncated PVS is refused with a message. */
    blob[len / 2] ^= 1;
    ASSERT(bake_open_job(&c.in, blob, len, &err) == NULL);
    ASSERT(strstr(err.msg, "PVS"));
    blob[len / 2] ^= 1;
    ASSERT(bake_open_job(&c.in, blob, len - 5, &err) == NULL);
    free(blob);
    bake_free(a);
    bake_free(b);
    cornell_free(&c);
}

TEST(job_prepare_errors_name_the_scene)
{
    const char *bad = "v 0 0 0\nv 1 0 0\nf 1 2 9\n";
    job_input_t in = {.scene = bad, .scene_len = strlen(bad), .scene_name = "broken.obj", .format = JOB_FORMAT_OBJ,
                      .trace = TRACE_BSP};
    rb_err_t err;
    ASSERT(bake_open_job(&in, NULL, 0, &err) == NULL);
    ASSERT(strstr(err.msg, "broken.obj:3"));
}

/* ---- a job reads its files from memory ------------------------------------------ */

static void write_text(const char *path, const char *text)
{
    FILE *f = fopen(path, "wb");
    ASSERT(f);
    ASSERT(fwrite(text, 1, strlen(text), f) == strlen(text));
    ASSERT(fclose(f) == 0);
}

static int dir_is_empty(const char *path)
{
    DIR *d = opendir(path);
    ASSERT(d);
    struct dirent *e;
    int n = 0;
    while ((e = readdir(d)) != NULL)
        n += strcmp(e->d_name, ".") != 0 && strcmp(e->d_name, "..") != 0;
    closedir(d);
    return n == 0;
}

/* A one-room scene whose first line is `first` (an mtllib), the rest using
 * the material "evil": a box, so that it prepares when it loads. */
static char *room_obj(const char *first, size_t *len)
{
    static const char body[] = "usemtl evil\n"
                               "v 0 0 0\nv 2 0 0\nv 2 2 0\nv 0 2 0\nv 0 0 2\nv 2 0 2\nv 2 2 2\nv 0 2 2\n"
                               "f 1 2 3 4\nf 5 8 7 6\nf 1 5 6 2\nf 2 6 7 3\nf 3 7 8 4\nf 4 8 5 1\n";
    char *p = malloc(strlen(first) + sizeof body + 2);
    ASSERT(p);
    *len = (size_t)sprintf(p, "%s\n%s", first, body);
    return p;
}

/* An OBJ that names a file on the host, by absolute path or by climbing
 * out with "..", fails with its file:line, and the host file's material
 * is not applied. The old loader wrote the job's files into
 * $TMPDIR/radbake-job.XXXXXX and opened mtllib relative to it, so both
 * references reached $TMPDIR/evil.mtl. */
TEST(job_mtllib_outside_the_job_is_refused)
{
    char host[1024], first[1200];
    snprintf(host, sizeof host, "%s/evil.mtl", test_tmpdir());
    write_text(host, "newmtl evil\nKd 0.9 0.1 0.1\nKe 5 5 5\n");
    ASSERT_EQ(setenv("TMPDIR", test_tmpdir(), 1), 0);
    static const char good_mtl[] = "newmtl evil\nKd 0.2 0.2 0.2\n";
    job_file_t ex = {"room.mtl", good_mtl, strlen(good_mtl)};
    const char *refs[] = {host, "../evil.mtl", "sub/evil.mtl", "./evil.mtl", ".evil.mtl", "..\\evil.mtl"};
    for (size_t i = 0; i < RB_COUNTOF(refs); i++) {
        /* The host reference first: in the old loader its "evil" won. */
        snprintf(first, sizeof first, "mtllib %s room.mtl", refs[i]);
        size_t len;
        char *obj = room_obj(first, &len);
        job_input_t in = {.scene = obj, .scene_len = len, .scene_name = "box.obj", .format = JOB_FORMAT_OBJ,
                          .extra = &ex, .nextra = 1, .patch_size = 0.5, .trace = TRACE_BSP, .threads = 1};
        rb_err_t err = {{0}};
        bake_t *j = bake_open_job(&in, NULL, 0, &err);
        if (j) {
            int m = scene_find_material(j->scene, "evil");
            fprintf(stderr, "mtllib %s: loaded (evil Ke %g)\n", refs[i], m >= 0 ? j->scene->mats[m].ke.x : -1.0);
            for (int k = 0; m >= 0 && k < j->scene->npolys; k++)
                ASSERT(j->scene->mats[j->scene->polys[k].material].ke.x == 0); /* not the host's */
            bake_free(j);
        }
        ASSERT(j == NULL);
        char want[1200];
        snprintf(want, sizeof want, "box.obj:1: mtllib '%s': not a plain file name among the job's files", refs[i]);
        if (!strstr(err.msg, want))
            fprintf(stderr, "got '%s'\nwant '%s'\n", err.msg, want);
        ASSERT(strstr(err.msg, want));
        free(obj);
    }

    /* A plain name that is not among the job's files is skipped with a
     * warning, as a missing MTL is on the command line, even though a file
     * of that name sits in the working directory. */
    char cwd[4096];
    ASSERT(getcwd(cwd, sizeof cwd));
    ASSERT(chdir(test_tmpdir()) == 0);
    size_t len;
    char *obj = room_obj("mtllib evil.mtl", &len);
    job_input_t in = {.scene = obj, .scene_len = len, .scene_name = "box.obj", .format = JOB_FORMAT_OBJ,
                      .patch_size = 0.5, .trace = TRACE_BSP, .threads = 1};
    rb_err_t err;
    bake_t *j = bake_open_job(&in, NULL, 0, &err);
    ASSERT(chdir(cwd) == 0);
    ASSERT(j);
    ASSERT(scene_find_material(j->scene, "evil") < 0);
    int warned = 0;
    for (int i = 0; i < j->scene->nwarnings; i++)
        warned |= strstr(j->scene->warnings[i], "box.obj:1: material library skipped") &&
                  strstr(j->scene->warnings[i], "'evil.mtl' is not among the job's files");
    ASSERT(warned);
    bake_free(j);
    free(obj);

    /* The job's own MTL, by its plain name, is applied. */
    obj = room_obj("mtllib room.mtl", &len);
    in.scene = obj;
    in.scene_len = len;
    in.extra = &ex;
    in.nextra = 1;
    j = bake_open_job(&in, NULL, 0, &err);
    ASSERT(j);
    int m = scene_find_material(j->scene, "evil");
    ASSERT(m >= 0 && j->scene->mats[m].kd.x == 0.2 && j->scene->mats[m].ke.x == 0);
    bake_free(j);
    free(obj);
}

/* Preparing a job writes nothing: it works with $TMPDIR missing or
 * read-only, and leaves an empty one empty. */
TEST(job_prepare_writes_no_files)
{
    char tmp[1024], gone[1200];
    snprintf(tmp, sizeof tmp, "%s/tmp", test_tmpdir());
    ASSERT(mkdir(tmp, 0755) == 0);
    snprintf(gone, sizeof gone, "%s/none", tmp);
    cornell_t c;
    cornell_input(&c);
    c.in.threads = 1;
    const char *tmpdirs[] = {gone, tmp};
    for (size_t i = 0; i < RB_COUNTOF(tmpdirs); i++) {
        ASSERT_EQ(setenv("TMPDIR", tmpdirs[i], 1), 0);
        ASSERT(chmod(tmp, i == 0 ? 0755 : 0555) == 0); /* root can still write: the emptiness check stays */
        rb_err_t err = {{0}};
        bake_t *j = bake_open_job(&c.in, NULL, 0, &err);
        if (!j)
            fprintf(stderr, "TMPDIR=%s: %s\n", tmpdirs[i], err.msg);
        ASSERT(j);
        ASSERT(scene_find_material(j->scene, "light") >= 0); /* the MTL came from the extra file */
        bake_free(j);
        ASSERT(dir_is_empty(tmp));
    }
    ASSERT(chmod(tmp, 0755) == 0);
    cornell_free(&c);
}

TEST(job_outputs_are_complete)
{
    cornell_t c;
    cornell_input(&c);
    rb_err_t err;
    bake_t *j = bake_open_job(&c.in, NULL, 0, &err);
    ASSERT(j);
    rad_state_t *st = rad_state_new(j->rs);
    rad_opts_t ro = rad_opts_default();
    ro.threads = 2;
    ro.max_iterations = 5;
    int why = rad_solve(j->rs, st, &ro, NULL, NULL);
    ASSERT(why == RAD_MAX_ITERATIONS || why == RAD_CONVERGED);
    bake_out_opts_t oo = {.scene_label = "cornell", .rad = &ro, .width = 64, .height = 48, .threads = 2};
    const char *dir = test_tmpdir();
    ASSERT_EQ(bake_write_dir(j, st, why, &oo, dir, &err), 0);
    int n;
    const char *const *names = bake_output_names(&n);
    ASSERT_EQ(n, 8);
    for (int i = 0; i < n; i++) {
        char p[4096];
        snprintf(p, sizeof p, "%s/%s", dir, names[i]);
        size_t len;
        char *data = fx_slurp(p, &len);
        ASSERT(len > 0);
        if (!strcmp(names[i], "patches.csv")) {
            /* one row per patch plus the header */
            int rows = 0;
            for (size_t k = 0; k < len; k++)
                rows += data[k] == '\n';
            ASSERT_EQ(rows, j->patches->n + 1);
        }
        free(data);
    }
    rad_state_free(st);
    bake_free(j);
    cornell_free(&c);
}
