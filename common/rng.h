/*
 * rng.h - counter-based random numbers: every draw is a pure function of a
 * key, so a bake gives the same bits whatever the thread count, the
 * schedule, or the worker a shooter lands on. There is no generator state
 * to share, seed, or advance.
 *
 * Usage:
 *
 *     // one stream per (job, iteration, shooter, receiver, purpose)
 *     uint64_t key = rng_hash(job_seed, iteration, shooter, receiver, purpose);
 *     for (int i = 0; i < nrays; i++) {
 *         double u = rng_unit_at(key, 2 * i), v = rng_unit_at(key, 2 * i + 1);
 *         ...
 *     }
 *
 * The word order is a convention, not a requirement; what matters is that
 * two uses that must be independent differ in at least one key word (give
 * each purpose its own constant in the last word).
 *
 * Construction: one step absorbs a 64-bit word w into a 64-bit hash h as
 * SplitMix64 would produce its (w+1)-th output from state h:
 * mix(h + (w + 1) * gamma), where mix is Stafford's "Mix13" finaliser and
 * gamma the odd golden-ratio constant. Each step is a bijection in h and in
 * w, so keys that differ in a single word always give different hashes, and
 * rng_at(key, i) never repeats for i < 2^64. rng_at(key, i) over i is
 * exactly the SplitMix64 sequence started from state key, a generator that
 * passes BigCrush. Not cryptographic; not meant to be.
 *
 * All functions are static inline and allocation-free: they sit in the
 * radiosity solver's inner loop.
 */
#ifndef RB_RNG_H
#define RB_RNG_H

#include <stdint.h>

/* 2^64 / golden ratio, rounded to odd: SplitMix64's increment. */
#define RNG_GAMMA 0x9e3779b97f4a7c15ull

/* Stafford's Mix13: a bijection of 64-bit words with full avalanche (each
 * input bit flips each output bit with probability close to 1/2). */
static inline uint64_t rng_mix64(uint64_t z)
{
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}

/* Absorb one key word. Bijective in h for fixed w and in w for fixed h. */
static inline uint64_t rng_step(uint64_t h, uint64_t w)
{
    return rng_mix64(h + (w + 1) * RNG_GAMMA);
}

/* The hash of a five-word key, e.g. (seed, iteration, shooter, receiver,
 * purpose or ray index). Usable directly as 64 random bits or as the key of
 * a stream for rng_at. */
static inline uint64_t rng_hash(uint64_t seed, uint64_t a, uint64_t b, uint64_t c, uint64_t d)
{
    return rng_step(rng_step(rng_step(rng_step(seed, a), b), c), d);
}

/* The i-th 64-bit draw of the stream named by key. */
static inline uint64_t rng_at(uint64_t key, uint64_t i)
{
    return rng_step(key, i);
}

/* The top 53 bits as a double in [0, 1): every value a multiple of 2^-53,
 * 1.0 never returned. */
static inline double rng_to_unit(uint64_t bits)
{
    return (double)(bits >> 11) * (1.0 / 9007199254740992.0);
}

/* Uniform doubles in [0, 1): of a five-word key, and of a stream position. */
static inline double rng_unit(uint64_t seed, uint64_t a, uint64_t b, uint64_t c, uint64_t d)
{
    return rng_to_unit(rng_hash(seed, a, b, c, d));
}

static inline double rng_unit_at(uint64_t key, uint64_t i)
{
    return rng_to_unit(rng_at(key, i));
}

#endif
