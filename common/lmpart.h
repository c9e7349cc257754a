/*
 * lmpart.h - the luxel phase in parts, so that several processes share it.
 *
 * A lightmap is a set of charts, one per polygon, and each chart is lit
 * from the solution alone (lightmap.h, luxel.h: every sample is keyed by
 * its texel, nothing depends on the order or the thread). So the polygons
 * can be split into ranges (bake_light_plan) that different processes
 * light, and a chart carried as bytes is the chart the receiver would
 * have lit itself, to the bit.
 *
 * One lmpart_t follows a whole output step: every lightmap built with it
 * is a pass, numbered in build order, and the same options build the same
 * passes everywhere. It is used one of two ways:
 *
 *   recording (a worker): lmpart_want the ranges to light; every pass then
 *     lights only their charts (the others are left blank) and keeps them;
 *     lmpart_take gives one range's charts of every pass as bytes;
 *   replaying (the coordinator): lmpart_put the bytes that came back; every
 *     pass copies the charts it holds and lights the rest itself.
 *
 * The bytes come from the network: lmpart_put checks their structure and
 * values, and a chart whose size does not match the pass's own layout is
 * lit locally instead (lmpart_refused counts them). Format: docs/formats.md
 * "Luxel parts".
 */
#ifndef RB_LMPART_H
#define RB_LMPART_H

#include <stddef.h>
#include <stdint.h>

#include "rb.h"
#include "vec.h"

#define LMPART_MAX_PASSES 64      /* lightmaps one output step builds */
#define LMPART_COUNTERS 16        /* per chart: lightmap.c's first, then luxel.c's (LMPART_LUXEL_AT) */
#define LMPART_LUXEL_AT 8
#define LMPART_MAX_BYTES (48u << 20) /* one part's bytes: under the wire's default frame */

typedef struct lmpart lmpart_t;

/* For a scene of npolys polygons. */
lmpart_t *lmpart_new(int npolys);
void lmpart_free(lmpart_t *p); /* accepts NULL */

/* Recording: polygons [first, end) are this process's to light and keep. */
void lmpart_want(lmpart_t *p, int first, int end);

/* Recording again with the same solution (a worker's next batch): no
 * polygon wanted, no chart kept, passes counted from 0; what the passes
 * computed for every polygon alike (lmpart_bounce) is kept. */
void lmpart_rewind(lmpart_t *p);

/* Replaying: the bytes lmpart_take gave for polygons [first, end). Returns
 * 0, or RB_EINVAL with err naming the field when they do not parse or a
 * value is out of bounds (nothing is kept then). */
int lmpart_put(lmpart_t *p, int first, int end, const void *bytes, size_t len, rb_err_t *err);

/* Recording: the charts of polygons [first, end) (all wanted) of every
 * pass, as bytes (malloc'd into *bytes). Returns 0, or RB_ELIMIT when
 * they would be over LMPART_MAX_BYTES. */
int lmpart_take(const lmpart_t *p, int first, int end, void **bytes, size_t *len, rb_err_t *err);

/* Charts held but not used, their size not the pass's (replaying). */
long lmpart_refused(const lmpart_t *p);

/* Charts copied into the lightmaps (replaying). */
long lmpart_copied(const lmpart_t *p);

/* 1 if a and b hold the same charts of polygons [first, end) in every
 * pass, bit for bit, counters included (a worker's part against the
 * coordinator's own recording of it: radbake-server --verify). */
int lmpart_same(const lmpart_t *a, const lmpart_t *b, int first, int end);

/* Replaying: forget the charts of polygons [first, end) (a part that did
 * not verify): the writer lights them itself. */
void lmpart_drop(lmpart_t *p, int first, int end);

/* ---- for the lighting code (lightmap.c, luxel.c) ------------------------------ */

/* The next lightmap build's pass number (0, 1, ...); -1 past
 * LMPART_MAX_PASSES (that build then lights everything and keeps nothing). */
int lmpart_pass(lmpart_t *p);

/* 1 if p is recording (lmpart_want was called). */
int lmpart_recording(const lmpart_t *p);

/* 1 if this process lights polygon poly in pass: recording, a wanted
 * polygon; replaying, one whose chart it does not hold; p NULL or pass
 * -1: always. */
int lmpart_lights(const lmpart_t *p, int pass, int poly);

/* Recording: keep polygon poly's chart of pass: w x h texels of kinds,
 * atlas and (NULL if none) incident RGB, and its counters (slots below
 * LMPART_LUXEL_AT). Safe from several threads for different polygons. */
void lmpart_keep(lmpart_t *p, int pass, int poly, int w, int h, const uint8_t *kind, const float *atlas,
                 const float *incident, const int64_t *counters);

/* Recording: the luxel counters of a kept chart (slots LMPART_LUXEL_AT..). */
void lmpart_keep_luxel(lmpart_t *p, int pass, int poly, const int64_t *counters);

/* Replaying: polygon poly's chart of pass if held with this size and
 * incident layer (has_incident): pointers into the held bytes, else 0
 * (and a size mismatch counted as refused). */
int lmpart_chart(lmpart_t *p, int pass, int poly, int w, int h, int has_incident, const uint8_t **kind,
                 const float **atlas, const float **incident, const int64_t **counters);

/* Per pass, what it computes for every polygon alike whoever lights
 * them (luxel.c's bounce field: n values and the rays they took), kept
 * across lmpart_rewind: the cached values (NULL if none of n) and *rays. */
const vec3_t *lmpart_bounce(const lmpart_t *p, int pass, int n, uint64_t *rays);
void lmpart_keep_bounce(lmpart_t *p, int pass, const vec3_t *v, int n, uint64_t rays);

/* Replaying: the counters of a chart lmpart_chart gave (NULL if none),
 * without counting it again. */
const int64_t *lmpart_counters(const lmpart_t *p, int pass, int poly, int w, int h, int has_incident);

#endif
