/*
 * trace.h - ray tracing against the scene's polygons: segment occlusion and
 * first hit. This is the hot path of the whole product (every form factor
 * needs a visibility test), so the calls allocate nothing and are safe to
 * call from any number of threads on one tracer.
 *
 * Backends behind one interface:
 *   bsp    - iterative front-to-back walk of the BSP, testing the faces on
 *            each node plane the segment crosses;
 *   embree - Intel Embree 3 (compiled in when libembree-dev is present);
 *   brute  - every polygon, the reference the tests check the others with.
 *
 * Segments are open: a hit within eps of either end point does not count,
 * so a segment between two points on surfaces is not blocked by those
 * surfaces themselves. Likewise a segment lying in a polygon's plane (both
 * ends within eps of it) is not blocked by that polygon. eps is the tree's
 * (b->eps) when one is given, else scene_epsilon(s); it is the same number.
 * Polygons block from both sides. Backends agree except in grazing cases:
 * a crossing within a few eps of a polygon's edge, or of the eps cut-off
 * at an end point (Embree works in floats, so its margins are wider and
 * grow as the segment turns parallel to the plane).
 */
#ifndef RB_TRACE_H
#define RB_TRACE_H

#include <stdint.h>

#include "bsp.h"
#include "rb.h"
#include "scene.h"
#include "vec.h"

typedef enum trace_backend {
    TRACE_BSP = 0,
    TRACE_EMBREE = 1,
    TRACE_BRUTE = 2
} trace_backend_t;

typedef struct tracer tracer_t;

typedef struct trace_hit {
    double t;     /* fraction along a -> b */
    int poly;     /* scene polygon hit */
    vec3_t point;
} trace_hit_t;

/* Is the backend compiled in? */
int trace_available(trace_backend_t be);

/* The default: embree when compiled in, else bsp. */
trace_backend_t trace_default_backend(void);

/* Parse "bsp", "embree" or "brute"; returns 0 or RB_EINVAL (err names the
 * value and the choices). */
int trace_parse_backend(const char *s, trace_backend_t *out, rb_err_t *err);
const char *trace_backend_name(trace_backend_t be);

/* Create a tracer. The bsp backend needs b (may be NULL for the others);
 * s and b are borrowed and must outlive the tracer. */
tracer_t *trace_new(const scene_t *s, const bsp_t *b, trace_backend_t be, rb_err_t *err);
void trace_free(tracer_t *t);

/* 1 if some polygon blocks the open segment a-b. */
int trace_occluded(const tracer_t *t, vec3_t a, vec3_t b);

/* First polygon hit on the open segment a-b: returns 1 and fills hit, or 0. */
int trace_first_hit(const tracer_t *t, vec3_t a, vec3_t b, trace_hit_t *hit);

/* One origin to many targets (one shooter to many receivers): out[i] = 1 if
 * a-b[i] is blocked. Backends use packets or streams where they have them. */
void trace_occluded_many(const tracer_t *t, vec3_t a, const vec3_t *b, int n, uint8_t *out);

/* One origin, many segments (a final gather): hit[i] as trace_first_hit
 * fills it for a-b[i], with hit[i].poly = -1 where nothing is hit. */
void trace_first_hit_many(const tracer_t *t, vec3_t a, const vec3_t *b, int n, trace_hit_t *hit);

size_t trace_memory(const tracer_t *t);

#endif
