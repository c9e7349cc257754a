/*
 * store_int.h - internal to the store: the streaming form of the
 * checkpoint format, shared by store_pack.c (the format) and store.c
 * (which streams it into and out of database blobs). Not for the
 * coordinator: it uses store.h.
 */
#ifndef RB_STORE_INT_H
#define RB_STORE_INT_H

#include <stddef.h>
#include <stdint.h>

#include "rad.h"
#include "rb.h"

/* A sink packs into a 64 KiB buffer and hands it to flush when full. */
typedef struct store__sink {
    uint8_t buf[1 << 16];
    size_t n, off;
    uint32_t crc;
    int (*flush)(struct store__sink *k, const uint8_t *p, size_t n, size_t off);
    void *ud;
    int rc; /* the first flush failure */
} store__sink_t;

/* A source reads a blob in 64 KiB pieces through fill. */
typedef struct store__source {
    uint8_t buf[1 << 16];
    size_t pos, n;     /* buf[pos..n) not consumed yet */
    size_t off, total; /* bytes fetched so far, blob size */
    uint32_t crc;
    int (*fill)(struct store__source *r, void *dst, size_t n, size_t off);
    void *ud;
    int rc; /* the first fill failure */
} store__source_t;

/* Pack the whole state through k (flushing the last piece); returns k->rc,
 * 0 or the first flush failure. */
int store__pack(store__sink_t *k, const rad_state_t *s);

/* Validate the blob behind r fully against s's counts, then decode it into
 * s. Returns 0, RB_EPARSE (err set; s unchanged), or RB_EIO if r->fill
 * failed (r->rc holds its code; err not set; s may be partly written if
 * that happened during the second, decoding pass). */
int store__unpack(store__source_t *r, rad_state_t *s, rb_err_t *err);

#endif
