/*
 * rad.h - progressive-refinement radiosity (the seed article's RADIOSITY):
 * point lights shoot first, then every iteration each leaf's patch with
 * the most unshot power shoots it to the patches of the leaves in that
 * leaf's PVS, until what is left unshot is a small fraction of what was
 * emitted, an iteration limit is reached, or the caller says stop.
 *
 * Usage:
 *
 *     rad_opts_t o = rad_opts_default();
 *     rad_scene_t *rs = rad_prepare(scene, bsp, pvs, patches, tracer, &err);
 *     rad_state_t *st = rad_state_new(rs);
 *     int why = rad_solve(rs, st, &o, progress, ud);   // RAD_CONVERGED, ...
 *     double rgb[3];
 *     rad_patch_radiance(st, i, rgb);                  // what writers read
 *     rad_state_free(st);
 *     rad_scene_free(rs);
 *
 * Units (docs/formats.md): radiance throughout. A material's Ke is emitted
 * radiance, and a patch's radiance is what a camera would read off it: an
 * emitter with Ke 1 facing the void reads 1.0. Power (flux) is
 * pi * radiance * area per channel for a Lambertian patch, and 4 pi I for a
 * point light of radiant intensity I; every energy figure in rad_state_t
 * is such a flux, per channel.
 *
 * One iteration is split so that a distributed service can run its middle
 * on workers:
 *
 *     rad_select   state -> the shooters of the next iteration
 *     rad_shoot    (scene, state, some shooters) -> a delta; a pure
 *                  function: reads the state, writes only the delta
 *     rad_delta_merge   deltas of disjoint shooter sets add exactly
 *     rad_apply    state + delta -> next state
 *
 * A delta holds, per patch and channel, the light the patch received in
 * int64 fixed point on a scale that is a function of the state alone (so
 * every worker of one iteration uses the same), plus the shooter list and
 * the ray count. Integer addition is associative, so the received light is
 * the same bits whatever the thread count, the schedule, or the split of
 * shooters over workers; rad_apply sorts the shooters before it does any
 * floating-point bookkeeping. See rad.c for the energy bookkeeping.
 *
 * Thread safety: rad_scene_t is read-only after rad_prepare, but for
 * vis_adapt's reuse bits, which each shooter's first rad_shoot fills
 * after claiming them atomically (a concurrent call traces instead);
 * rad_shoot on different deltas may run concurrently on one state.
 */
#ifndef RB_RAD_H
#define RB_RAD_H

#include <stddef.h>
#include <stdint.h>

#include "bsp.h"
#include "patch.h"
#include "pvs.h"
#include "rb.h"
#include "scene.h"
#include "trace.h"
#include "vec.h"

/* ---- options -------------------------------------------------------------- */

typedef enum rad_ff {
    /* ff_point_polygon from the receiver's centre to the shooter's polygon,
     * times the unblocked fraction of vis_rays rays from stratified points
     * on the shooter to the receiver's centre. */
    RAD_FF_AREA = 0,
    /* The article's cos cos A / (pi d^2) between patch centres (clamped to
     * 1, the most a differential area can receive), one ray. */
    RAD_FF_POINT = 1
} rad_ff_t;

/* What to do when a shooter's receivers would take more than it sent (the
 * receiver-centre estimates over-count; see rad.c). */
typedef enum rad_clamp {
    RAD_CLAMP_AUTO = 0,   /* area: scale down only past 10% over what was shot;
                           * point: RAD_CLAMP_ALWAYS */
    RAD_CLAMP_NEVER = 1,  /* deliver the estimate as it is */
    RAD_CLAMP_ALWAYS = 2  /* never deliver more than was shot (biases closed
                           * scenes low: a furnace at rho 0.9 by ~7%) */
} rad_clamp_t;

#define RAD_MAX_VIS_RAYS 1024
#define RAD_MAX_SHOOTERS_PER_LEAF 64
#define RAD_VIS_ADAPT_LEVEL 1e-2 /* vis_adapt for compiled game levels (radbake light, a .bsp job) */
#define RAD_SHOOTERS_AUTO (-1) /* shooters_per_leaf: chosen from the unshot power */

typedef struct rad_opts {
    rad_ff_t ff;              /* default RAD_FF_AREA */
    int vis_rays;             /* rays per pair for the area method and per
                               * receiver for point lights, 1..RAD_MAX_VIS_RAYS */
    int shooters_per_leaf;    /* top-k patches per leaf per iteration, 1..64, or
                               * RAD_SHOOTERS_AUTO (the default; see rad_select) */
    int threads;              /* 0: all cores */
    int max_iterations;       /* stop when state->iteration reaches it; 0: no limit */
    double threshold;         /* converged when unshot < threshold * emitted */
    rad_clamp_t clamp;        /* default RAD_CLAMP_AUTO */
    int no_pvs;               /* 1: every leaf sees every leaf (same answer, slower) */
    uint64_t seed;            /* the random numbers' job seed */
    /* 1: overshooting (Feda & Purgathofer): a patch shooter sends its
     * unshot U plus rho x min(U, the scene's mean unshot) per channel, an
     * estimate of the light it will get back; what it sent beyond U stays
     * as negative unshot and is shot back later (shooters are then chosen
     * by |unshot| and the residual counts |unshot|). The ambient is a mean
     * over every patch (rad_ambient): the service's coordinator computes
     * it and sends it with each Iterate (rad_shoot_ambient). Default 0:
     * off, and with it off every result is the same bits as without the
     * option. */
    int overshoot;
    /* Added for large levels, where most pairs are far apart and carry
     * little (E1M1: 62% of the pairs below F = 1e-3 hold 9% of the light):
     * a pair whose form factor F (at the receiver, rad.c) is at least
     * vis_adapt gets vis_rays rays; one below it a single ray, from one of
     * the shooter's vis_rays sample points picked at random (each is
     * uniform on the shooter, so the estimate stays unbiased). A pair in
     * plain sight is exact either way; what it costs is noise where far
     * pairs are partly blocked, which each receiver sums over many
     * shooters. With 2..4 rays a shooter's samples and picks are then
     * keyed by (seed, shooter) alone, the same at every shot, and what its
     * first shot traced is kept (rad_scene_t, up to 24 MiB, a nibble per
     * receiver) and read back by its later ones: E1M1's patches shoot 2.4
     * times each. The picks are keyed by receiver too: the same bits for
     * any thread count, worker split, PVS, or what was kept. Only the area
     * method with vis_rays >= 2 adapts. 0: every pair gets vis_rays rays,
     * keyed by iteration as before. In [0, 1]. (Russian roulette below a
     * hundredth of it was tried and dropped: it cut E1M1's rays by another
     * 12% but left single patches of a furnace at rho 0.9 1.8% off.) */
    double vis_adapt;
} rad_opts_t;

/* The defaults: area method, 4 rays, shooters per leaf auto, all cores,
 * no iteration limit, threshold 1e-3, clamp auto, seed 1, vis_adapt 0. */
rad_opts_t rad_opts_default(void);

/* 0, or RB_EINVAL with err naming the bad field. */
int rad_opts_check(const rad_opts_t *o, rb_err_t *err);

/* ---- the prepared scene ----------------------------------------------------- */

typedef struct rad_scene rad_scene_t;

/* Prepare the solve: per leaf, the patch ranges of the leaves in its PVS
 * (pvs NULL: every leaf sees every leaf), each light's leaf. Everything is
 * borrowed and must outlive the result; nothing is copied per patch.
 * Returns NULL with err set if the patch set or the PVS does not belong to
 * the tree (leaf counts differ). */
rad_scene_t *rad_prepare(const scene_t *s, const bsp_t *b, const pvs_t *pvs, const patch_set_t *ps,
                         const tracer_t *t, rb_err_t *err);
void rad_scene_free(rad_scene_t *rs);

/* Heap bytes held by rs (per leaf ranges, and vis_adapt's reuse bits). */
size_t rad_scene_memory(const rad_scene_t *rs);

/* Rays rad_shoot read back from vis_adapt's reuse instead of tracing,
 * over rs's life (they are counted in every ray figure as if traced). */
uint64_t rad_scene_rays_reused(const rad_scene_t *rs);

/* ---- the state ---------------------------------------------------------------- */

/* Read-only for callers except through the functions below. Power figures
 * are flux per channel (x, y, z = R, G, B). After every rad_apply
 *
 *     emitted = absorbed + unshot + escaped     (per channel, to rounding)
 *
 * holds, and unshot equals the sum of pi * unshot radiance * area over the
 * patches plus 4 pi I over the lights not shot yet. */
typedef struct rad_state {
    int npatches, nlights;
    vec3_t *radiance;    /* per patch: Ke + all light reflected so far */
    vec3_t *unshot;      /* per patch: radiance received but not shot yet */
    uint8_t *light_shot; /* per light: 1 once it has shot */
    int iteration;       /* applied iterations */
    uint64_t rays;       /* visibility rays traced so far */
    vec3_t emitted;      /* patches' pi Ke A plus lights' 4 pi I */
    vec3_t absorbed;     /* (1 - rho) of everything received */
    vec3_t unshot_power;
    vec3_t shot;         /* everything shot so far */
    vec3_t escaped;      /* shot minus delivered: reached no patch, net of
                          * what the estimates over-count, which is at most
                          * a tenth of what was shot (see rad.c) */
    int overshot;        /* 1 once some patch's unshot went negative
                          * (overshooting only) */
    double unshot_abs;   /* while overshot: sum over channels of pi |U| A
                          * plus the unshot lights, what rad_residual uses */
} rad_state_t;

/* A state before any iteration: radiance = unshot = Ke. */
rad_state_t *rad_state_new(const rad_scene_t *rs);
void rad_state_free(rad_state_t *st);

/* unshot / emitted summed over channels (0 when nothing is emitted);
 * once st->overshot, |unshot| / emitted. */
double rad_residual(const rad_state_t *st);

/* Patch i's radiance as RGB doubles (for lightmap writers). */
void rad_patch_radiance(const rad_state_t *st, int i, double rgb[3]);

/* Bytes per patch the solver holds (state + one delta), for reports. */
size_t rad_bytes_per_patch(void);

/* ---- one iteration -------------------------------------------------------------- */

/* Shooter ids: a patch index >= 0, or RAD_LIGHT_ID(l) for point light l. */
#define RAD_LIGHT_ID(l) (-1 - (l))
#define RAD_ID_LIGHT(id) (-1 - (id))

/* Added for workers that may not be honest: could rad_shoot of shooters
 * ids[0..n) on st (with the delta's ambient and exp) have given receivers
 * recv[0..nrecv) the fixed-point values acc (3 each) and counted rays?
 * Checks what the solver guarantees, not the exact bits: every value
 * within what the shooters can give one patch (a form factor is at most
 * 1, a light's q at most its bound), the flux per channel within what
 * they shot (with the area method's tolerated over-count, RAD__OVER in
 * rad.c; a light's 4 pi I times its largest falloff factor; a sun's
 * irradiance over every patch), the rays within K per receiver in their
 * PVS ranges (twice, for the clamp's second pass). Returns 0, or RB_EINVAL
 * with err saying which bound was broken. A value forged below the bounds
 * passes: a second worker's recomputation catches those (bit for bit). */
int rad_share_check(const rad_scene_t *rs, const rad_state_t *st, const rad_opts_t *o, vec3_t ambient,
                    const int *ids, int n, int exp, const int *recv, const int64_t *acc, int nrecv, uint64_t rays,
                    rb_err_t *err);

typedef struct rad_delta {
    int npatches;
    int iteration;       /* the state iteration it was computed against */
    int exp;             /* received radiance-equivalent = acc * 2^-exp */
    int64_t *acc;        /* 3 per patch: E / pi received, E the irradiance */
    int *shooters;       /* the ids shot, in the order added */
    int nshooters, cap_shooters;
    uint64_t rays;
    /* Overshooting (rad_opts_t.overshoot): the scene's mean unshot
     * radiance per channel when the shooters shot, from which each shot's
     * overshoot follows; all zero otherwise. A function of the state, so
     * deltas of one iteration agree on it (rad_delta_merge checks). */
    vec3_t ambient;
} rad_delta_t;

/* The shooters of the next iteration into out (capacity
 * rad_select_max(rs, o)): every light not shot yet, then per leaf the
 * shooters_per_leaf patches with the most unshot power (unshot radiance x
 * area summed over channels; ties to the lower index), skipping patches
 * with none. RAD_SHOOTERS_AUTO: per leaf its (at most 4) patches with the
 * most unshot power among those holding at least 0.3 of the largest
 * patch's, so a leaf with only a negligible share waits and a leaf with
 * several strong patches shoots them together. A pure function of the
 * state. Returns the count (0: nothing left to shoot). */
int rad_select(const rad_scene_t *rs, const rad_state_t *st, const rad_opts_t *o, int *out);
int rad_select_max(const rad_scene_t *rs, const rad_opts_t *o);

/* A zero delta for the next iteration of st (its fixed-point scale is
 * chosen from st's unshot radiance so that no sum can overflow). */
rad_delta_t *rad_delta_new(const rad_scene_t *rs, const rad_state_t *st);

/* The exponent rad_delta_new chooses for st: 62 minus the binary exponent
 * of a bound on everything the next iteration can deliver to one patch
 * (all unshot radiance plus the unshot lights' bounds). */
int rad_delta_exp(const rad_scene_t *rs, const rad_state_t *st);

/* A zero delta with a given scale: for a worker that holds only its
 * shooters' unshot radiance and gets the iteration's exponent from the
 * coordinator (which computed it with rad_delta_exp on the whole state). */
rad_delta_t *rad_delta_alloc(int npatches, int iteration, int exp);
void rad_delta_free(rad_delta_t *d);

/* Shoot: add what the shooters ids[0..n) deliver from st to d. A pure
 * function of (rs, st, o, ids, d->exp) into d that reads of st only the
 * iteration and the shooters' unshot radiance (with o->overshoot, every
 * patch's: d->ambient is their mean; RB_EINVAL if d already holds shots
 * of another ambient); st is not modified. Uses
 * o->threads threads. d->exp must come from rad_delta_exp of the whole
 * state (else sums may overflow). Returns 0, or RB_EINVAL (nothing added)
 * if d was not made for st's iteration or an id is out of range. */
int rad_shoot(const rad_scene_t *rs, const rad_state_t *st, const rad_opts_t *o, const int *ids, int n,
              rad_delta_t *d);

/* The overshooting ambient of st (rad_opts_t.overshoot): the area-weighted
 * mean of the positive unshot radiance over every patch, per channel. */
vec3_t rad_ambient(const rad_scene_t *rs, const rad_state_t *st);

/* rad_shoot with the iteration's ambient given: for a worker, whose state
 * holds only its shooters' unshot radiance, while the ambient is a mean
 * over every patch (the coordinator's rad_ambient, sent with the
 * Iterate). It must be (0, 0, 0) without o->overshoot, finite and >= 0
 * with it (else RB_EINVAL); rad_shoot is this with rad_ambient(rs, st). */
int rad_shoot_ambient(const rad_scene_t *rs, const rad_state_t *st, const rad_opts_t *o, const int *ids, int n,
                      vec3_t ambient, rad_delta_t *d);

/* dst += src (exact). Returns RB_EINVAL if they belong to different
 * iterations or scales. */
int rad_delta_merge(rad_delta_t *dst, const rad_delta_t *src);

/* Apply d to st: the shooters' unshot becomes zero, receivers gain rho
 * times what they received as radiance and as unshot, the bookkeeping is
 * updated and st->iteration advances. Returns RB_EINVAL (st unchanged) if
 * d belongs to another iteration or names a shooter twice. */
int rad_apply(const rad_scene_t *rs, rad_state_t *st, const rad_delta_t *d);

/* select + new delta + shoot + apply. Returns the number of shooters (0:
 * nothing was left to shoot, st unchanged) or a negative RB_E* code. */
int rad_iterate(const rad_scene_t *rs, rad_state_t *st, const rad_opts_t *o);

/* ---- the solve -------------------------------------------------------------------- */

enum {
    RAD_CONVERGED = 0,      /* residual < threshold, or nothing left to shoot */
    RAD_MAX_ITERATIONS = 1, /* st->iteration reached o->max_iterations */
    RAD_STOPPED = 2         /* the callback returned non-zero */
};

/* The stop rule, asked before every iteration by rad_solve and by the
 * coordinator: RAD_CONVERGED once the residual is under o->threshold,
 * RAD_MAX_ITERATIONS once st->iteration reached a set o->max_iterations,
 * else -1 (go on). An iteration with nothing left to shoot also ends a
 * solve as RAD_CONVERGED. */
int rad_stop(const rad_state_t *st, const rad_opts_t *o);

/* Called after every iteration: the iteration just applied, the residual
 * (unshot / emitted), rays traced so far, seconds since rad_solve started.
 * Return non-zero to stop. */
typedef int (*rad_progress_fn)(void *ud, int iteration, double residual, uint64_t rays, double elapsed_s);

/* Iterate until one of the reasons above; st may come from an earlier
 * solve (it continues). Returns RAD_CONVERGED, RAD_MAX_ITERATIONS,
 * RAD_STOPPED, or RB_EINVAL for bad options (err-less: see rad_opts_check). */
int rad_solve(const rad_scene_t *rs, rad_state_t *st, const rad_opts_t *o, rad_progress_fn cb, void *ud);

#endif
