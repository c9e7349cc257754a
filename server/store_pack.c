/*
 * store_pack.c - the checkpoint format: a rad_state_t as a versioned
 * little-endian byte blob with a CRC-32, packed and unpacked in 64 KiB
 * pieces so that store.c can stream it into and out of the database
 * without a copy of the whole. Layout in store.h and docs/store.md.
 *
 * Unpacking is strict: length, magic, version, header size, the counts
 * the caller expects, the checksum, finite doubles, 0/1 light flags; all
 * of it is checked in a first pass before the second pass writes the
 * state, so a bad blob leaves the state as it was. No SQL here.
 */
#include "store.h"
#include "store_int.h"

#include <assert.h>
#include <limits.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define PACK_MAGIC "RBCK"
#define PACK_HEADER 160
/* Version 2 (a state that overshot): the overshot flag, a zero word and
 * unshot_abs after version 1's header. */
#define PACK_HEADER_OVERSHOT 176

static size_t pack_size(uint32_t ver, int npatches, int nlights)
{
    assert(npatches >= 0 && nlights >= 0);
    return (ver == STORE_PACK_VERSION_OVERSHOT ? PACK_HEADER_OVERSHOT : PACK_HEADER) + (size_t)npatches * 48 +
           (size_t)nlights + 4;
}

size_t store_pack_size(int npatches, int nlights)
{
    return pack_size(STORE_PACK_VERSION, npatches, nlights);
}

size_t store_pack_state_size(const rad_state_t *s)
{
    return pack_size(s->overshot ? STORE_PACK_VERSION_OVERSHOT : STORE_PACK_VERSION, s->npatches, s->nlights);
}


static void sink_drain(store__sink_t *k)
{
    if (k->n && k->rc == 0)
        k->rc = k->flush(k, k->buf, k->n, k->off);
    k->off += k->n;
    k->n = 0;
}

static void sink_bytes(store__sink_t *k, const void *p, size_t n, int in_crc)
{
    if (in_crc)
        k->crc = rb_crc32(k->crc, p, n);
    const uint8_t *b = p;
    while (n) {
        size_t m = RB_MIN(n, sizeof k->buf - k->n);
        memcpy(k->buf + k->n, b, m);
        k->n += m;
        b += m;
        n -= m;
        if (k->n == sizeof k->buf)
            sink_drain(k);
    }
}

static void put_u32(store__sink_t *k, uint32_t v)
{
    uint8_t b[4] = {(uint8_t)v, (uint8_t)(v >> 8), (uint8_t)(v >> 16), (uint8_t)(v >> 24)};
    sink_bytes(k, b, 4, 1);
}

static void put_u64(store__sink_t *k, uint64_t v)
{
    uint8_t b[8];
    for (int i = 0; i < 8; i++)
        b[i] = (uint8_t)(v >> (8 * i));
    sink_bytes(k, b, 8, 1);
}

static void put_f64(store__sink_t *k, double d)
{
    uint64_t v;
    memcpy(&v, &d, 8);
    put_u64(k, v);
}

static void put_vec3(store__sink_t *k, vec3_t v)
{
    put_f64(k, v.x);
    put_f64(k, v.y);
    put_f64(k, v.z);
}

int store__pack(store__sink_t *k, const rad_state_t *s)
{
    assert(s->npatches >= 0 && s->nlights >= 0 && s->iteration >= 0);
    size_t total = store_pack_state_size(s);
    /* A state that never overshot keeps version 1's bytes (every job of
     * before, and every job that does not overshoot). */
    int v2 = s->overshot != 0;
    sink_bytes(k, PACK_MAGIC, 4, 1);
    put_u32(k, v2 ? STORE_PACK_VERSION_OVERSHOT : STORE_PACK_VERSION);
    put_u32(k, (uint32_t)s->npatches);
    put_u32(k, (uint32_t)s->nlights);
    put_u32(k, (uint32_t)s->iteration);
    put_u32(k, v2 ? PACK_HEADER_OVERSHOT : PACK_HEADER);
    put_u64(k, s->rays);
    put_u64(k, total);
    put_vec3(k, s->emitted);
    put_vec3(k, s->absorbed);
    put_vec3(k, s->unshot_power);
    put_vec3(k, s->shot);
    put_vec3(k, s->escaped);
    if (v2) {
        put_u32(k, 1);
        put_u32(k, 0);
        put_f64(k, s->unshot_abs);
    }
    assert(k->off + k->n == (v2 ? PACK_HEADER_OVERSHOT : PACK_HEADER));
    for (int i = 0; i < s->npatches; i++)
        put_vec3(k, s->radiance[i]);
    for (int i = 0; i < s->npatches; i++)
        put_vec3(k, s->unshot[i]);
    sink_bytes(k, s->light_shot, (size_t)s->nlights, 1);
    uint32_t c = k->crc;
    uint8_t b[4] = {(uint8_t)c, (uint8_t)(c >> 8), (uint8_t)(c >> 16), (uint8_t)(c >> 24)};
    sink_bytes(k, b, 4, 0);
    sink_drain(k);
    assert(k->rc != 0 || k->off == total);
    return k->rc;
}

static int flush_mem(store__sink_t *k, const uint8_t *p, size_t n, size_t off)
{
    memcpy((uint8_t *)k->ud + off, p, n);
    return 0;
}

void *store_pack_state(const rad_state_t *s, size_t *len)
{
    size_t n = store_pack_state_size(s);
    store__sink_t *k = rb_calloc(1, sizeof *k);
    k->ud = rb_malloc(n);
    k->flush = flush_mem;
    store__pack(k, s);
    void *out = k->ud;
    free(k);
    *len = n;
    return out;
}


static void src_rewind(store__source_t *r)
{
    r->pos = r->n = r->off = 0;
    r->crc = 0;
}

/* n bytes (the caller checked they exist) into dst. */
static void src_bytes(store__source_t *r, void *dst, size_t n, int in_crc)
{
    uint8_t *d = dst;
    while (n) {
        if (r->pos == r->n) {
            size_t m = RB_MIN(sizeof r->buf, r->total - r->off);
            assert(m > 0);
            if (r->rc == 0)
                r->rc = r->fill(r, r->buf, m, r->off);
            if (r->rc != 0)
                memset(r->buf, 0, m);
            r->off += m;
            r->pos = 0;
            r->n = m;
        }
        size_t m = RB_MIN(n, r->n - r->pos);
        if (in_crc)
            r->crc = rb_crc32(r->crc, r->buf + r->pos, m);
        memcpy(d, r->buf + r->pos, m);
        r->pos += m;
        d += m;
        n -= m;
    }
}

static uint32_t get_u32(store__source_t *r)
{
    uint8_t b[4];
    src_bytes(r, b, 4, 1);
    return (uint32_t)b[0] | (uint32_t)b[1] << 8 | (uint32_t)b[2] << 16 | (uint32_t)b[3] << 24;
}

static uint64_t get_u64(store__source_t *r)
{
    uint8_t b[8];
    src_bytes(r, b, 8, 1);
    uint64_t v = 0;
    for (int i = 0; i < 8; i++)
        v |= (uint64_t)b[i] << (8 * i);
    return v;
}

/* Reads a vector; counts it in *bad if a component is not finite. */
static vec3_t get_vec3(store__source_t *r, int *bad)
{
    double d[3];
    for (int i = 0; i < 3; i++) {
        uint64_t v = get_u64(r);
        memcpy(&d[i], &v, 8);
        if (!isfinite(d[i]))
            (*bad)++;
    }
    return v3(d[0], d[1], d[2]);
}

/* One pass over the blob: check it against s's counts and, if out is not
 * NULL, decode into out. A pass with out NULL finds every problem a
 * decoding pass could meet. */
static int unpack_pass(store__source_t *r, const rad_state_t *s, rad_state_t *out, rb_err_t *err)
{
    src_rewind(r);
    if (r->total < PACK_HEADER + 4)
        return rb_err_set(err, RB_EPARSE, "checkpoint: %zu bytes, shorter than a header", r->total);
    char magic[4];
    src_bytes(r, magic, 4, 1);
    uint32_t ver = get_u32(r), np = get_u32(r), nl = get_u32(r), it = get_u32(r), hdr = get_u32(r);
    uint64_t rays = get_u64(r), total = get_u64(r);
    if (r->rc)
        return RB_EIO;
    if (memcmp(magic, PACK_MAGIC, 4))
        return rb_err_set(err, RB_EPARSE, "checkpoint: bad magic (not a packed radiosity state)");
    if (ver != STORE_PACK_VERSION && ver != STORE_PACK_VERSION_OVERSHOT)
        return rb_err_set(err, RB_EPARSE, "checkpoint: format version %u, expected %d or %d", ver, STORE_PACK_VERSION,
                          STORE_PACK_VERSION_OVERSHOT);
    uint32_t want_hdr = ver == STORE_PACK_VERSION_OVERSHOT ? PACK_HEADER_OVERSHOT : PACK_HEADER;
    if (hdr != want_hdr)
        return rb_err_set(err, RB_EPARSE, "checkpoint: header size %u, expected %u", hdr, want_hdr);
    if (np != (uint32_t)s->npatches || nl != (uint32_t)s->nlights)
        return rb_err_set(err, RB_EPARSE, "checkpoint: %u patches and %u lights, the job has %d and %d", np, nl,
                          s->npatches, s->nlights);
    size_t want = pack_size(ver, s->npatches, s->nlights);
    if (total != want || r->total != want)
        return rb_err_set(err, RB_EPARSE, "checkpoint: %zu bytes (header says %llu), expected %zu", r->total,
                          (unsigned long long)total, want);
    if (it > INT_MAX)
        return rb_err_set(err, RB_EPARSE, "checkpoint: bad iteration %u", it);
    int bad = 0;
    vec3_t pw[5];
    for (int i = 0; i < 5; i++)
        pw[i] = get_vec3(r, &bad);
    uint32_t overshot = 0, zero = 0;
    double unshot_abs = 0;
    if (ver == STORE_PACK_VERSION_OVERSHOT) {
        overshot = get_u32(r);
        zero = get_u32(r);
        uint64_t v = get_u64(r);
        memcpy(&unshot_abs, &v, 8);
    }
    /* Patches, then lights, decoded straight into out (if any). */
    for (int i = 0; i < s->npatches; i++) {
        vec3_t v = get_vec3(r, &bad);
        if (out)
            out->radiance[i] = v;
    }
    for (int i = 0; i < s->npatches; i++) {
        vec3_t v = get_vec3(r, &bad);
        if (out)
            out->unshot[i] = v;
    }
    int badflag = 0;
    for (int l = 0; l < s->nlights; l++) {
        uint8_t f;
        src_bytes(r, &f, 1, 1);
        badflag += f > 1;
        if (out)
            out->light_shot[l] = f;
    }
    uint32_t crc = r->crc;
    uint8_t b[4];
    src_bytes(r, b, 4, 0);
    if (r->rc)
        return RB_EIO;
    uint32_t stored = (uint32_t)b[0] | (uint32_t)b[1] << 8 | (uint32_t)b[2] << 16 | (uint32_t)b[3] << 24;
    /* The checksum first: a flipped bit is reported as what it is, not as
     * the NaN it may have made. */
    if (crc != stored)
        return rb_err_set(err, RB_EPARSE, "checkpoint: checksum mismatch (crc32 %08x, stored %08x)", crc, stored);
    if (bad)
        return rb_err_set(err, RB_EPARSE, "checkpoint: %d non-finite values", bad);
    if (badflag)
        return rb_err_set(err, RB_EPARSE, "checkpoint: %d light flags not 0 or 1", badflag);
    if (ver == STORE_PACK_VERSION_OVERSHOT && (overshot != 1 || zero != 0 || !isfinite(unshot_abs) || unshot_abs < 0))
        return rb_err_set(err, RB_EPARSE, "checkpoint: version %d with overshot %u, word %u, unshot_abs %g (want 1, 0, "
                          "a finite number >= 0)", STORE_PACK_VERSION_OVERSHOT, overshot, zero, unshot_abs);
    if (out) {
        out->overshot = (int)overshot;
        out->unshot_abs = unshot_abs;
        out->iteration = (int)it;
        out->rays = rays;
        out->emitted = pw[0];
        out->absorbed = pw[1];
        out->unshot_power = pw[2];
        out->shot = pw[3];
        out->escaped = pw[4];
    }
    return 0;
}

int store__unpack(store__source_t *r, rad_state_t *s, rb_err_t *err)
{
    int rc = unpack_pass(r, s, NULL, err);
    if (rc == 0)
        rc = unpack_pass(r, s, s, err);
    return rc;
}

static int fill_mem(store__source_t *r, void *dst, size_t n, size_t off)
{
    memcpy(dst, (const uint8_t *)r->ud + off, n);
    return 0;
}

int store_unpack_state(const void *blob, size_t len, rad_state_t *s, rb_err_t *err)
{
    store__source_t *r = rb_calloc(1, sizeof *r);
    r->ud = (void *)blob;
    r->total = blob ? len : 0;
    r->fill = fill_mem;
    int rc = store__unpack(r, s, err);
    free(r);
    return rc;
}

