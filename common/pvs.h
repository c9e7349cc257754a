/*
 * pvs.h - the potentially visible set of every leaf (TRACE-VISIBILITY).
 *
 * Computed on portals, as Quake's vis does: sight lines from a leaf are
 * followed through chains of open portals and clipped by the separating
 * planes between the portals on the way. The result is conservative: if an
 * unobstructed segment joins a point of leaf A to a point of leaf B, B is in
 * A's PVS (and the relation is made symmetric). Solid leaves see nothing.
 *
 * Rows are stored compressed (Quake's run-length encoding of zero bytes) so
 * that memory follows what the level's visibility is, not leaves squared.
 */
#ifndef RB_PVS_H
#define RB_PVS_H

#include <stddef.h>
#include <stdint.h>

#include "bsp.h"
#include "portal.h"
#include "rb.h"

typedef struct pvs {
    int nleaves;
    int row_bytes;        /* (nleaves + 7) / 8 */
    uint8_t *data;        /* compressed rows, concatenated */
    size_t *row_offset;   /* nleaves + 1 offsets into data */
    double build_s;
    long long visible_pairs; /* sum over empty leaves of PVS size */
    int capped_portals;      /* directed portals past a flow bound (PVS_MAX_FLOW_WORK,
                              * PVS_FLOW_BUDGET): they keep the base pass's conservative set (more
                              * visible, never less) */
    int flow_portals;        /* directed portals flowed */
    long long most_flow_steps; /* the most frames an uncapped portal's flow took */
    long long flow_steps;    /* frames of every portal's flow */
} pvs_t;

/* Progress callback: done of total work units; called from one thread. */
typedef void (*pvs_progress_fn)(void *ud, int done, int total);

/* The portal flow's matrices (two bits per pair of directed portals) and
 * the leaf matrix (a bit per pair of leaves) together at most this many
 * bytes by default: a scene cut into hundreds of thousands of cells (a
 * soup of intersecting polygons: 800 random triangles would ask 76 GB) is
 * refused with a message instead of exhausting memory. */
#define PVS_MAX_BYTES (4ULL << 30)

/* The flow's work is counted in frames (one step along a chain of
 * portals) times the 64-bit words of a portal set, which is what a frame
 * costs. One directed portal's flow may take PVS_MAX_FLOW_WORK before it
 * gives up and keeps the base pass's set, which is conservative: the leaf
 * then sees more than it would, never less. All flows together may take
 * PVS_FLOW_BUDGET; past it the portals not yet flowed keep their base sets.
 * Measured (frames x words): E1M1 at most 4.1e6 for one portal and 2.2e8
 * in all, Quake 2's base1 7.9e6 and 1.5e9 (22 s on 2 cores); a soup of 500
 * intersecting triangles would take over 5e10 (6 minutes here, more than
 * 10 before the bound) and stops at the budget with most of its portals
 * conservative. */
#define PVS_MAX_FLOW_WORK 200000000LL
/* Directed portals squared (the base pass's tests) past which pvs_build
 * computes nothing and returns NULL with RB_EEMPTY: every empty leaf sees
 * every empty leaf (44,721 directed portals; Quake 2's base1 has 13,202). */
#define PVS_MAX_BASE_WORK 2e9
#define PVS_FLOW_BUDGET 10000000000LL
/* A flow stops following a chain once at most PVS_FEW of the portals it
 * might still lead to are unseen, and takes them as seen (pvs.c): a
 * trade of the PVS's time against the solve's and the luxels' (docs/map.md
 * "Chains stopped with little left to find"). */
#define PVS_FEW 8
/* ... on levels of at least this many directed portals: on smaller ones
 * the full flow takes a fraction of a second, and a few portals are a
 * large part of what a leaf sees (E1M1 has 7,246). */
#define PVS_FEW_PORTALS 2048

typedef struct pvs_opts {
    int threads;          /* 0: all cores */
    unsigned long long max_bytes; /* 0: PVS_MAX_BYTES */
    long long max_flow_steps; /* frames one portal's flow may take; 0: PVS_MAX_FLOW_WORK / words */
    long long flow_budget;    /* frames of all flows; 0: PVS_FLOW_BUDGET / words */
    int few;                  /* a chain stops with at most this many portals unseen (pvs.c);
                               * 0: PVS_FEW from PVS_FEW_PORTALS on, else never;
                               * < 0: never (the full flow) */
    const volatile int *cancel; /* not NULL: the build stops (RB_ECANCEL) once *cancel is set */
    pvs_progress_fn progress;
    void *progress_ud;
} pvs_opts_t;

/* NULL with err: RB_ELIMIT past the memory bound, RB_ECANCEL when
 * cancelled, RB_EEMPTY past PVS_MAX_BASE_WORK (no PVS worth computing:
 * bake as if every leaf saw every leaf). */
pvs_t *pvs_build(const bsp_t *b, const portal_set_t *ps, const pvs_opts_t *opts, rb_err_t *err);
/* A PVS given row by row (a compiled level's visdata, on a tree adopted
 * from the same file: bsp_adopt): row(ud, leaf, bits, row_bytes) fills
 * the empty leaf's row (bit c: it sees leaf c) and returns 0, or < 0 if
 * it cannot (then NULL, err set). Made symmetric, each leaf seeing itself
 * and solid leaves nothing, as pvs_build's rows are. */
pvs_t *pvs_from_rows(const bsp_t *b, int (*row)(void *ud, int leaf, uint8_t *bits, int row_bytes), void *ud,
                     rb_err_t *err);

void pvs_free(pvs_t *v);

/* Decompress leaf's row into row (row_bytes bytes). */
void pvs_row(const pvs_t *v, int leaf, uint8_t *row);

/* Is b in a's PVS? (Decompresses; use pvs_row for loops.) */
int pvs_visible(const pvs_t *v, int a, int b);

/* Quake-style compression: a zero byte is followed by a count of zero bytes.
 * Returns the compressed size; out must hold 2 * row_bytes bytes. */
size_t pvs_compress_row(const uint8_t *row, int row_bytes, uint8_t *out);

/* Inverse of the above; returns 0, or RB_EPARSE if in is malformed
 * (never reads past in_len nor writes past row_bytes). */
int pvs_decompress_row(const uint8_t *in, size_t in_len, uint8_t *row, int row_bytes);

/* Mean number of leaves visible from an empty leaf. */
double pvs_density(const pvs_t *v, const bsp_t *b);

size_t pvs_memory(const pvs_t *v);

#endif
