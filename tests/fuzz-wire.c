/*
 * fuzz-wire.c - the frame reader and decoder under hostile input.
 *
 * Built with RB_FUZZ_LIBFUZZER (make fuzz-wire) it is a libFuzzer target; in
 * the test suite it is TEST(wire_corpus), which replays every file of
 * tests/corpus/wire (written by tests/corpus/gen-wire-corpus.py) through the
 * same function. Each input is a byte stream fed to a wire_reader_t whole
 * and again byte by byte; the two must agree frame for frame. Every frame
 * must decode, or fail with a "frame N: " message; whatever decodes must
 * pass wire_check and re-encode to a frame that decodes and encodes again
 * to the same bytes; the reader never holds more than its limit.
 *
 * Each frame is also sealed as a peer link's Partial (wire_peer.h, with a
 * fixed key, by the documented construction) and opened again: the open
 * must give back exactly what the decoder gave when that was an
 * IterationResult and refuse anything else, naming the share. This
 * reaches what wire_partial_open does after the tag, which bytes from the
 * network cannot reach without the iteration's key.
 */
#include <sodium.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "wire.h"
#include "wire_peer.h"

#define FUZZ_MAX_FRAMES 64

static const wire_dims_t fuzz_dims = {1200, 40, 7};

typedef struct fuzz_outcome {
    int frames;         /* frames the reader yielded */
    int decoded;        /* of which decoded */
    int failed;         /* 1: the reader or the decoder refused something */
    int eof_rc;         /* wire_reader_eof at the end (if nothing failed) */
    uint64_t sums[FUZZ_MAX_FRAMES]; /* per frame: a checksum of the re-encoded bytes, or 0 */
} fuzz_outcome_t;

static uint64_t fuzz__sum(const uint8_t *p, size_t n)
{
    uint64_t h = 1469598103934665603ull;
    for (size_t i = 0; i < n; i++)
        h = (h ^ p[i]) * 1099511628211ull;
    return h | 1;
}

static void fuzz__be32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v >> 24), p[1] = (uint8_t)(v >> 16), p[2] = (uint8_t)(v >> 8), p[3] = (uint8_t)v;
}

/* The frame with payload f[0..len) sealed as a Partial of share 2 for
 * share 1 (job and iteration those of the result it decoded to, if it
 * did), opened again. decoded: the frame's re-encoding, or NULL if it did
 * not decode. */
static void fuzz__partial(const uint8_t *f, size_t len, const wire_msg_t *m, const wire_buf_t *decoded)
{
    static const uint8_t key[WIRE_TREE_KEY_BYTES] = {0x52, 0x61, 0x64, 0x62, 0x61, 0x6b, 0x65, 1};
    int is_result = decoded && m->type == WIRE_RESULT;
    wire_partial_t p = {.job_id = is_result ? m->result.job_id : 1, .iteration = is_result ? m->result.iteration : 0,
                        .share = 2, .parent_share = 1};
    size_t n = WIRE_HEADER_BYTES + len;
    uint8_t *plain = malloc(n), nonce[12] = {0}, ad[20];
    fuzz__be32(plain, (uint32_t)len);
    memcpy(plain + WIRE_HEADER_BYTES, f, len);
    fuzz__be32(nonce, (uint32_t)p.share);
    fuzz__be32(ad, (uint32_t)(p.job_id >> 32));
    fuzz__be32(ad + 4, (uint32_t)p.job_id);
    fuzz__be32(ad + 8, (uint32_t)p.iteration);
    fuzz__be32(ad + 12, (uint32_t)p.share);
    fuzz__be32(ad + 16, (uint32_t)p.parent_share);
    p.nsealed = n + crypto_aead_chacha20poly1305_IETF_ABYTES;
    p.sealed = malloc(p.nsealed);
    if (sodium_init() < 0 ||
        crypto_aead_chacha20poly1305_ietf_encrypt(p.sealed, NULL, plain, n, ad, sizeof ad, NULL, nonce, key) != 0)
        abort();
    free(plain);
    wire_msg_t out;
    rb_err_t err;
    err.msg[0] = 0;
    int rc = wire_partial_open(key, &p, &fuzz_dims, WIRE_MAX_FRAME_LIMIT, &out, &err);
    if ((rc == 0) != is_result)
        abort(); /* opens exactly the IterationResults */
    if (rc != 0) {
        if (strncmp(err.msg, "Partial from share 2: ", 22) != 0 || out.type != WIRE_NONE)
            abort();
    } else {
        wire_buf_t b = {0};
        if (wire_frame_encode(&out, &fuzz_dims, WIRE_MAX_FRAME_LIMIT, &b, &err) != 0 || b.len != decoded->len ||
            memcmp(b.data, decoded->data, b.len) != 0)
            abort(); /* and gives back what the decoder gave */
        wire_buf_free(&b);
        wire_msg_clear(&out);
    }
    free(p.sealed);
}

/* One decoded frame: checks, re-encode, decode, encode again. */
static uint64_t fuzz__frame(const uint8_t *f, size_t len, uint64_t no, int *ok)
{
    wire_msg_t m, again;
    rb_err_t err;
    err.msg[0] = 0;
    if (wire_decode(f, len, no, &fuzz_dims, &m, &err) != 0) {
        char want[32];
        snprintf(want, sizeof want, "frame %llu: ", (unsigned long long)no);
        if (strncmp(err.msg, want, strlen(want)) != 0 || m.type != WIRE_NONE)
            abort(); /* a failure must say which frame, and leave nothing */
        fuzz__partial(f, len, &m, NULL);
        *ok = 0;
        return 0;
    }
    if (wire_check(&m, &fuzz_dims, &err) != 0)
        abort();
    wire_buf_t b1 = {0}, b2 = {0};
    if (wire_frame_encode(&m, &fuzz_dims, WIRE_MAX_FRAME_LIMIT, &b1, &err) != 0)
        abort();
    if (wire_decode(b1.data + 4, b1.len - 4, no, &fuzz_dims, &again, &err) != 0)
        abort();
    if (wire_frame_encode(&again, &fuzz_dims, WIRE_MAX_FRAME_LIMIT, &b2, &err) != 0)
        abort();
    if (b1.len != b2.len || memcmp(b1.data, b2.data, b1.len) != 0)
        abort();
    fuzz__partial(f, len, &m, &b1);
    uint64_t h = fuzz__sum(b1.data, b1.len);
    wire_buf_free(&b1);
    wire_buf_free(&b2);
    wire_msg_clear(&m);
    wire_msg_clear(&again);
    *ok = 1;
    return h;
}

/* Feed data in chunks of `step` bytes (0: all at once). */
static void fuzz__run(const uint8_t *data, size_t size, size_t step, fuzz_outcome_t *out)
{
    memset(out, 0, sizeof *out);
    wire_reader_t rd;
    wire_reader_init(&rd, 0);
    size_t off = 0;
    rb_err_t err;
    while (off < size && !out->failed) {
        size_t n = step ? RB_MIN(step, size - off) : size - off;
        while (n > 0 && !out->failed) {
            size_t used;
            err.msg[0] = 0;
            int rc = wire_reader_feed(&rd, data + off, n, &used, &err);
            if (used > n || wire_reader_buffered(&rd) > rd.max_frame)
                abort();
            off += used;
            n -= used;
            if (rc < 0) {
                if (!err.msg[0])
                    abort();
                out->failed = 1;
            } else if (rc == 1) {
                size_t len;
                const uint8_t *f = wire_reader_frame(&rd, &len);
                int ok;
                uint64_t h = fuzz__frame(f, len, rd.frames, &ok);
                if (out->frames < FUZZ_MAX_FRAMES)
                    out->sums[out->frames] = h;
                out->frames++;
                out->decoded += ok;
                if (!ok)
                    out->failed = 1; /* the connection would close here */
            } else if (n != 0) {
                abort(); /* 0 means every byte was taken */
            }
        }
    }
    if (!out->failed) {
        out->eof_rc = wire_reader_eof(&rd, &err);
        if (out->eof_rc != 0 && !strstr(err.msg, "truncated frame"))
            abort();
    }
    wire_reader_free(&rd);
}

/* The whole check of one input; returns 1 if accepted whole (every frame
 * decoded, the stream ended on a boundary). */
static int fuzz_wire_one(const uint8_t *data, size_t size)
{
    fuzz_outcome_t whole, bytewise;
    fuzz__run(data, size, 0, &whole);
    /* Byte by byte is slow for big inputs; a prime step stands in. */
    fuzz__run(data, size, size <= 1 << 16 ? 1 : 4093, &bytewise);
    if (memcmp(&whole, &bytewise, sizeof whole) != 0)
        abort();
    return !whole.failed && whole.eof_rc == 0;
}

#ifdef RB_FUZZ_LIBFUZZER

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    fuzz_wire_one(data, size);
    return 0;
}

#else

#include <dirent.h>

#include "test.h"

static uint8_t *fuzz__read(const char *path, size_t *len)
{
    FILE *f = fopen(path, "rb");
    ASSERT(f);
    size_t cap = 1 << 12, n = 0, r;
    uint8_t *buf = malloc(cap);
    while ((r = fread(buf + n, 1, cap - n, f)) > 0) {
        n += r;
        if (n == cap)
            buf = realloc(buf, cap *= 2);
    }
    fclose(f);
    *len = n;
    return buf;
}

TEST(wire_corpus)
{
    char dir[4096];
    snprintf(dir, sizeof dir, "%s", test_path("tests/corpus/wire"));
    DIR *d = opendir(dir);
    ASSERT(d);
    struct dirent *de;
    int files = 0, oks = 0, bads = 0;
    while ((de = readdir(d))) {
        if (de->d_name[0] == '.')
            continue;
        char path[8192];
        snprintf(path, sizeof path, "%s/%s", dir, de->d_name);
        size_t len;
        uint8_t *buf = fuzz__read(path, &len);
        int accepted = fuzz_wire_one(buf, len);
        free(buf);
        files++;
        int want_ok = !strncmp(de->d_name, "ok-", 3), want_bad = !strncmp(de->d_name, "bad-", 4);
        ASSERT(want_ok || want_bad);
        if (accepted != want_ok)
            fprintf(stderr, "%s: %s\n", de->d_name, accepted ? "accepted" : "refused");
        ASSERT(accepted == want_ok);
        oks += want_ok;
        bads += want_bad;
    }
    closedir(d);
    printf("wire corpus: %d files, %d accepted, %d refused\n", files, oks, bads);
    ASSERT(oks >= 25 && bads >= 30);
}

#endif
