/*
 * sha256.h - SHA-256 (FIPS 180-4), for content keys: the PVS cache is
 * keyed by the hash of a job's input, and a key that a submitter
 * could collide on purpose would let one job poison another's cache entry.
 */
#ifndef RB_SHA256_H
#define RB_SHA256_H

#include <stddef.h>
#include <stdint.h>

/* out = SHA-256 of data[0..len). */
void sha256(const void *data, size_t len, uint8_t out[32]);

#endif
