/*
 * rad.c - progressive-refinement radiosity (rad.h).
 *
 * Workload: an iteration shoots from at most (leaves x shooters_per_leaf)
 * patches (plus, once, every point light); each shooter visits the patches
 * of the leaves in its leaf's PVS, computes a form factor for those that
 * face it and traces visibility rays in batches (trace_occluded_many: one
 * sample point on the shooter to many receiver centres). The rays should
 * be the cost. Measured on the Cornell box (one thread, 1895 patches, 4
 * rays per pair): the loop runs at ~69% of the tracer's own rate on the
 * same batches (63% before the four-lane kernel and the window-owned
 * sums); the rest is mostly the area kernel (~15% of the time, 13% of its
 * receivers clipped at the horizon by ff_point_polygon) and the tracer
 * wrapper's own setup is counted as tracing.
 *
 * Free visibility: a BSP cell is convex and empty, and a patch lies on the
 * boundary of the cell in front of it, so two patches of the same leaf (a
 * light and the patches of its leaf) see each other whole: V = 1 with no
 * ray. Exact, not an estimate; on the Cornell box it saves a seventh of
 * the rays.
 *
 * Shooter choice (RAD_SHOOTERS_AUTO, rad_select): a shot costs about as
 * many rays whatever it carries, so a leaf whose best patch holds a
 * negligible share of the unshot power does not shoot this iteration;
 * measured on the Cornell box, skipping those below 0.3 of the largest
 * halves the rays to a residual of 1e-3 with no loss of accuracy against a
 * converged reference, and up to 4 strong patches per leaf shooting
 * together cut the iterations from ~1700 to ~430.
 *
 * Form factors. What receiver r gets from shooter s, as a radiance-like
 * quantity q (irradiance / pi), per channel:
 *
 *   area   q = U_s * F(c_r -> polygon s) * V, where F is the exact
 *          unoccluded point-to-polygon factor (ffkernel_area, the contour
 *          formula; <= 1) and V the visible fraction from K rays from
 *          stratified points on s to r's centre. The points are shared by
 *          all of s's receivers in one iteration (key: seed, iteration,
 *          shooter, RAD__ALL, purpose), which is what lets them be traced
 *          as one origin to many targets. V weighs each unblocked sample by
 *          the kernel cos cos / d^2 (only when some but not all are
 *          blocked): the unweighted fraction estimates the visible area and
 *          left a closed furnace with an occluder 1.4% low at rho 0.9.
 *          Every receiver takes F at its own centre, also one much
 *          larger than its shooter: taking that one by reciprocity from
 *          the shooter's centre instead (a mean over the receiver) let a
 *          receiver's form factors sum past 1 near contact (+13% in a
 *          furnace with a 1e-3 slot); where a big receiver's centre
 *          over-counts a sliver beside it, the clamp below scales the
 *          shot down.
 *   point  q = U_s * min(1, cos cos A_s / (pi d^2)) * H, H one ray between
 *          the centres (the article's Fij).
 *   light  q = I * Omega_r * V / (pi A_r): Omega_r the exact solid angle of
 *          r's polygon seen from the light (Van Oosterom-Strackee over a
 *          fan), V from K rays from the light to stratified points on r
 *          (weighted by cos / d^2 when partly blocked). I Omega_r is exactly
 *          the flux r would catch unoccluded, so a closed, empty room
 *          receives 4 pi I. A light with a non-physical falloff or a spot
 *          cone (map lights) multiplies Omega_r by its factor at r's centre
 *          (scene_light_scale); the over-delivery clamp sums Omega_r alone
 *          (it guards the geometry), so such a light may deliver more than
 *          4 pi I, and escaped goes negative by as much.
 *
 * Fixed point. q is accumulated per receiver and channel in an int64 as
 * floor(q * 2^exp), added atomically, so the sum is exact and does not
 * depend on the order of the adds. exp is chosen from the state only (the
 * sum over patches of the largest unshot channel, plus the bound
 * I / (pi h_min^2) of each light not shot yet), so that even if every
 * shooter gave every receiver all it has (f <= 1), no sum reaches
 * 2^RAD__FIXED_BITS (2^47; the resolution, 2^-47 of the bound, is what
 * keeps the deltas short on the wire: docs/protocol.md).
 *
 * Energy bookkeeping, exact by construction. Units: flux = pi x radiance
 * x area per channel (4 pi I for a light). Shooter s sends
 * shot = pi U_s A_s; receiver r takes in delivered = pi A_r q_r, q_r read
 * back from the fixed point; then
 *   - escaped := shot - delivered, per iteration;
 *   - a receiver's unshot and radiance gain rho q; absorbed takes
 *     incident - (the change of pi A unshot actually stored),
 * so emitted = absorbed + unshot + escaped holds to double rounding
 * whatever the estimates do. Receiver-centre estimates do not sum to what
 * the shooter sent, either way. The gathering sum that decides the answer,
 * sum over s of F(c_r -> s), is exact (1 in a closed room), so clamping
 * every over-delivering shooter to what it shot (the obvious rule) biases
 * a closed furnace low: measured 7% at rho 0.9. Instead (RAD_CLAMP_AUTO)
 * the area method delivers its estimate unless the receivers would take
 * more than 1 + RAD__OVER times the shot, and is scaled down to that; the
 * point method and lights never deliver more than was shot
 * (RAD_CLAMP_ALWAYS). So escaped is net: light that reached no patch minus
 * what the estimates over-counted, >= -RAD__OVER x shot, ~0 in a closed
 * furnace (measured within 0.05% of emitted). Scaling is a second pass
 * that retraces exactly the same rays and adds floor(c v) - floor(v), so
 * no per-shooter buffer is needed; floor keeps every quantised delivery at
 * or below its exact value.
 *
 * Determinism: the shooters' order, the thread count and the split of
 * shooters over deltas change nothing: received light is integer sums,
 * random numbers are keyed by (seed, iteration, shooter, receiver), and
 * rad_apply walks shooters sorted and receivers by index.
 *
 * Memory: state 48 bytes per patch (radiance, unshot), a delta 24 (the
 * fixed point, written without atomics: see RAD__CHUNK), per thread a
 * batch of RAD__BATCH receivers and their candidates; per leaf its
 * PVS as patch ranges; with vis_adapt, a nibble per (shooter, receiver of
 * its PVS list) once the shooter has shot, RAD__VC_BUDGET at most (past
 * it, shooters trace every time). Limits: at most RAD_MAX_VIS_RAYS rays
 * per pair.
 */
#include "rad.h"

#include "ffkernel.h"
#include "formfactor.h"
#include "rng.h"
#include "threads.h"

#include <assert.h>
#include <stdatomic.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define RAD__BATCH 256          /* receivers per batch of rays */
#define RAD__LIGHT_POINTS 4096  /* light sample points per batch */
#define RAD__ALL UINT64_MAX     /* key word: shared by all receivers */
#define RAD__PURPOSE_VIS 1
#define RAD__PURPOSE_LIGHT 2
#define RAD__PURPOSE_ADAPT 3    /* vis_adapt's choices per pair */
#define RAD__MARGIN (1 - 1e-12) /* deliveries scaled to at most this x shot */
#define RAD__OVER 0.1            /* area method: over-count tolerated before scaling */
/* Bits of the fixed point below the iteration's bound (rad_delta_exp): the
 * bound is < 2^RAD__FIXED_BITS, so sums cannot overflow (2^63 even under
 * overshooting), and the resolution is 2^-47 of the bound, far below what
 * a double holds of any patch the bound is made of; fewer bits would make
 * the deltas shorter on the wire still, more only longer. */
#define RAD__FIXED_BITS 47
#define RAD__AUTO_FRAC 0.3      /* auto shooters: at least this share of the largest unshot power */
#define RAD__AUTO_CAP 4         /* auto shooters: at most this many per leaf and iteration */

/* vis_adapt's reuse (rad.h): per shooter patch, the blocked bits of its
 * samples towards every receiver of its PVS list that it traces, one
 * nibble each (bit k: sample k blocked), filled by the first rad_shoot
 * that claims it and read by every later one. */
enum { RAD__VC_EMPTY, RAD__VC_FILLING, RAD__VC_READY };
typedef struct rad__vcache {
    _Atomic int state;
    int no_pvs;             /* the receiver list it was filled for */
    _Atomic uint8_t *bits;  /* (count + 1) / 2 bytes */
} rad__vcache_t;

#define RAD__VC_BUDGET ((size_t)24 << 20) /* bytes of reuse per prepared scene, at most */
#define RAD__VC_MAX_RAYS 4                /* rays per pair a nibble holds */

struct rad_scene {
    const scene_t *s;
    const bsp_t *b;
    const pvs_t *pvs;
    const patch_set_t *ps;
    const tracer_t *t;
    double eps;
    int nleaves;
    int *range_first;  /* nleaves + 1: leaf l's ranges are range[range_first[l] ..] */
    int (*range)[2];   /* [begin, end) patch ranges of the leaves it sees */
    int nranges;
    int *light_leaf;
    double *light_bound; /* max over channels and receivers of q from the light */
    double total_area;   /* of every patch */
    int *range_off;      /* per range: receivers before it in its leaf's list */
    int *pvs_count;      /* per leaf: receivers in its list */
    rad__vcache_t *vc;   /* per patch (vis_adapt's reuse) */
    atomic_size_t vc_bytes;
    atomic_ullong vc_reused; /* rays read back instead of traced */
};

/* ---- options ------------------------------------------------------------------- */

rad_opts_t rad_opts_default(void)
{
    rad_opts_t o = {
        .ff = RAD_FF_AREA,
        .vis_rays = 4,
        .shooters_per_leaf = RAD_SHOOTERS_AUTO,
        .threads = 0,
        .max_iterations = 0,
        .threshold = 1e-3,
        .clamp = RAD_CLAMP_AUTO,
        .no_pvs = 0,
        .seed = 1,
        .overshoot = 0,
        .vis_adapt = 0,
    };
    return o;
}

int rad_opts_check(const rad_opts_t *o, rb_err_t *err)
{
    if (o->ff != RAD_FF_AREA && o->ff != RAD_FF_POINT)
        return rb_err_set(err, RB_EINVAL, "rad: unknown form factor method %d", (int)o->ff);
    if (o->vis_rays < 1 || o->vis_rays > RAD_MAX_VIS_RAYS)
        return rb_err_set(err, RB_EINVAL, "rad: vis_rays must be in 1..%d (got %d)", RAD_MAX_VIS_RAYS,
                          o->vis_rays);
    if (o->shooters_per_leaf != RAD_SHOOTERS_AUTO &&
        (o->shooters_per_leaf < 1 || o->shooters_per_leaf > RAD_MAX_SHOOTERS_PER_LEAF))
        return rb_err_set(err, RB_EINVAL, "rad: shooters_per_leaf must be in 1..%d (got %d)",
                          RAD_MAX_SHOOTERS_PER_LEAF, o->shooters_per_leaf);
    if (o->clamp != RAD_CLAMP_AUTO && o->clamp != RAD_CLAMP_NEVER && o->clamp != RAD_CLAMP_ALWAYS)
        return rb_err_set(err, RB_EINVAL, "rad: unknown clamp mode %d", (int)o->clamp);
    if (o->max_iterations < 0)
        return rb_err_set(err, RB_EINVAL, "rad: max_iterations must be >= 0 (got %d)", o->max_iterations);
    if (o->overshoot != 0 && o->overshoot != 1)
        return rb_err_set(err, RB_EINVAL, "rad: overshoot must be 0 or 1 (got %d)", o->overshoot);
    if (!(o->vis_adapt >= 0 && o->vis_adapt <= 1))
        return rb_err_set(err, RB_EINVAL, "rad: vis_adapt must be in [0, 1] (got %g)", o->vis_adapt);
    if (!(o->threshold >= 0) || !isfinite(o->threshold))
        return rb_err_set(err, RB_EINVAL, "rad: threshold must be a number >= 0 (got %g)", o->threshold);
    return 0;
}

/* ---- the prepared scene --------------------------------------------------------- */

static const scene_material_t *rad__mat(const rad_scene_t *rs, int i)
{
    return &rs->s->mats[rs->s->polys[rs->ps->p[i].poly].material];
}

/* Append [a, b) to the list that starts at range[first]. */
static void rad__add_range(rad_scene_t *rs, int *cap, int first, int a, int b)
{
    if (a >= b)
        return;
    /* Leaves are visited in index order and patches are sorted by leaf, so
     * neighbours merge. */
    if (rs->nranges > first && rs->range[rs->nranges - 1][1] == a) {
        rs->range[rs->nranges - 1][1] = b;
        return;
    }
    rb_grow(&rs->range, cap, rs->nranges + 1, sizeof *rs->range);
    rs->range[rs->nranges][0] = a;
    rs->range[rs->nranges][1] = b;
    rs->nranges++;
}

/* Leaf l's ranges (pvs NULL or no_pvs: every patch). */
static void rad__ranges(const rad_scene_t *rs, int no_pvs, int l, const int (**r)[2], int *n)
{
    static const int none[1][2] = {{0, 0}};
    if (l < 0 || l >= rs->nleaves) {
        *r = none;
        *n = 0;
        return;
    }
    *r = (const int(*)[2])&rs->range[rs->range_first[l]];
    *n = rs->range_first[l + 1] - rs->range_first[l];
    if (no_pvs && !rs->b->leaves[l].solid) {
        /* The last range is the all-patches one (see rad_prepare). */
        *r = (const int(*)[2])&rs->range[rs->nranges - 1];
        *n = rs->ps->n > 0;
    }
}

/* An inverse-square omni light with Lambert's cosine: its delivery needs
 * no factor. */
static int rad__physical(const scene_light_t *L)
{
    return L->falloff == SCENE_FALLOFF_INVERSE_SQUARE && L->spot_dir.x == 0 && L->spot_dir.y == 0 &&
           L->spot_dir.z == 0 && L->angle_floor == 0;
}

rad_scene_t *rad_prepare(const scene_t *s, const bsp_t *b, const pvs_t *pvs, const patch_set_t *ps,
                         const tracer_t *t, rb_err_t *err)
{
    if (!s || !b || !ps || !t) {
        rb_err_set(err, RB_EINVAL, "rad: scene, tree, patches and tracer are required");
        return NULL;
    }
    if (ps->nleaves != b->nleaves || (pvs && pvs->nleaves != b->nleaves)) {
        rb_err_set(err, RB_EINVAL, "rad: patches (%d leaves) or pvs (%d leaves) do not match the tree (%d)",
                   ps->nleaves, pvs ? pvs->nleaves : -1, b->nleaves);
        return NULL;
    }
    rad_scene_t *rs = rb_calloc(1, sizeof *rs);
    rs->s = s;
    rs->b = b;
    rs->pvs = pvs;
    rs->ps = ps;
    rs->t = t;
    rs->eps = b->eps;
    rs->nleaves = b->nleaves;
    rs->range_first = rb_calloc((size_t)rs->nleaves + 1, sizeof *rs->range_first);
    int cap = 0;
    uint8_t *row = pvs ? rb_malloc((size_t)pvs->row_bytes) : NULL;
    for (int l = 0; l < rs->nleaves; l++) {
        rs->range_first[l] = rs->nranges;
        if (!pvs) {
            rad__add_range(rs, &cap, rs->nranges, 0, ps->n);
            continue;
        }
        if (b->leaves[l].solid)
            continue; /* sees nothing */
        pvs_row(pvs, l, row);
        for (int v = 0; v < rs->nleaves; v++) {
            /* A leaf always sees itself, whether or not its row says so. */
            if (v == l || (row[v >> 3] >> (v & 7) & 1))
                rad__add_range(rs, &cap, rs->range_first[l], ps->leaf_first[v], ps->leaf_first[v + 1]);
        }
    }
    rs->range_first[rs->nleaves] = rs->nranges;
    /* The all-patches range used by no_pvs, last. */
    rb_grow(&rs->range, &cap, rs->nranges + 1, sizeof *rs->range);
    rs->range[rs->nranges][0] = 0;
    rs->range[rs->nranges][1] = ps->n;
    rs->nranges++;
    free(row);
    rs->range_off = rb_calloc((size_t)rs->nranges, sizeof *rs->range_off);
    rs->pvs_count = rb_calloc((size_t)rs->nleaves + 1, sizeof *rs->pvs_count);
    for (int l = 0; l < rs->nleaves; l++)
        for (int k = rs->range_first[l]; k < rs->range_first[l + 1]; k++) {
            rs->range_off[k] = rs->pvs_count[l];
            rs->pvs_count[l] += rs->range[k][1] - rs->range[k][0];
        }
    rs->vc = rb_calloc((size_t)RB_MAX(ps->n, 1), sizeof *rs->vc);
    for (int i = 0; i < ps->n; i++)
        atomic_init(&rs->vc[i].state, RAD__VC_EMPTY);
    atomic_init(&rs->vc_bytes, 0);
    atomic_init(&rs->vc_reused, 0);

    rs->light_leaf = rb_calloc((size_t)RB_MAX(s->nlights, 1), sizeof *rs->light_leaf);
    rs->light_bound = rb_calloc((size_t)RB_MAX(s->nlights, 1), sizeof *rs->light_bound);
    for (int i = 0; i < ps->n; i++)
        rs->total_area += ps->p[i].area;
    for (int l = 0; l < s->nlights; l++) {
        vec3_t x = s->lights[l].pos, I = s->lights[l].intensity;
        rs->light_leaf[l] = bsp_point_leaf(b, x);
        /* q = I Omega V / (pi A) <= I / (pi h^2): a patch's solid angle is
         * at most its area over the squared distance to its plane. Only
         * patches the light is in front of by more than eps receive. */
        /* A falloff or spot factor m (scene_light_scale, taken at the
         * receiver's centre by rad__shoot_light) scales it: the bound is
         * the largest m / h^2. */
        const scene_light_t *L = &s->lights[l];
        if (L->falloff == SCENE_LIGHT_SUN) {
            /* q = sun_e cos V / pi <= sun_e / pi */
            rs->light_bound[l] = fmax(L->sun_e.x, fmax(L->sun_e.y, L->sun_e.z)) / M_PI;
            continue;
        }
        int physical = rad__physical(L);
        double bmax = 0;
        for (int i = 0; i < ps->n; i++) {
            double h = v3_dot(ps->p[i].n, v3_sub(x, ps->p[i].c));
            if (h > rs->eps) {
                double m = physical ? 1 : scene_light_scale(L, ps->p[i].c);
                bmax = fmax(bmax, m / (h * h));
            }
        }
        double imax = fmax(fabs(I.x), fmax(fabs(I.y), fabs(I.z)));
        rs->light_bound[l] = imax * bmax / M_PI;
    }
    return rs;
}

void rad_scene_free(rad_scene_t *rs)
{
    if (!rs)
        return;
    for (int i = 0; i < rs->ps->n; i++)
        free((void *)rs->vc[i].bits);
    free(rs->vc);
    free(rs->range_off);
    free(rs->pvs_count);
    free(rs->range_first);
    free(rs->range);
    free(rs->light_leaf);
    free(rs->light_bound);
    free(rs);
}

uint64_t rad_scene_rays_reused(const rad_scene_t *rs)
{
    return atomic_load(&((rad_scene_t *)rs)->vc_reused);
}

size_t rad_scene_memory(const rad_scene_t *rs)
{
    return sizeof *rs + ((size_t)rs->nleaves + 1) * (sizeof *rs->range_first + sizeof *rs->pvs_count) +
           (size_t)rs->nranges * (sizeof *rs->range + sizeof *rs->range_off) +
           (size_t)RB_MAX(rs->ps->n, 1) * sizeof *rs->vc + atomic_load(&rs->vc_bytes) +
           (size_t)RB_MAX(rs->s->nlights, 1) * (sizeof *rs->light_leaf + sizeof *rs->light_bound);
}

/* ---- the state ------------------------------------------------------------------- */

rad_state_t *rad_state_new(const rad_scene_t *rs)
{
    const patch_set_t *ps = rs->ps;
    const scene_t *s = rs->s;
    rad_state_t *st = rb_calloc(1, sizeof *st);
    st->npatches = ps->n;
    st->nlights = s->nlights;
    st->radiance = rb_calloc((size_t)RB_MAX(ps->n, 1), sizeof *st->radiance);
    st->unshot = rb_calloc((size_t)RB_MAX(ps->n, 1), sizeof *st->unshot);
    st->light_shot = rb_calloc((size_t)RB_MAX(s->nlights, 1), 1);
    vec3_t e = v3(0, 0, 0);
    for (int i = 0; i < ps->n; i++) {
        vec3_t ke = rad__mat(rs, i)->ke;
        st->radiance[i] = ke;
        st->unshot[i] = ke;
        e = v3_add(e, v3_scale(ke, M_PI * ps->p[i].area));
    }
    for (int l = 0; l < s->nlights; l++)
        e = v3_add(e, v3_scale(s->lights[l].intensity, 4 * M_PI));
    st->emitted = e;
    st->unshot_power = e;
    return st;
}

void rad_state_free(rad_state_t *st)
{
    if (!st)
        return;
    free(st->radiance);
    free(st->unshot);
    free(st->light_shot);
    free(st);
}

double rad_residual(const rad_state_t *st)
{
    double e = st->emitted.x + st->emitted.y + st->emitted.z;
    double u = st->unshot_power.x + st->unshot_power.y + st->unshot_power.z;
    if (st->overshot) /* positive and negative unshot must not cancel */
        u = st->unshot_abs;
    /* The running sum is emitted less shot plus received: once everything
     * is shot it is zero up to rounding, and may come out a few ulps below. */
    return e > 0 ? fmax(u, 0.0) / e : 0;
}

void rad_patch_radiance(const rad_state_t *st, int i, double rgb[3])
{
    assert(i >= 0 && i < st->npatches);
    rgb[0] = st->radiance[i].x;
    rgb[1] = st->radiance[i].y;
    rgb[2] = st->radiance[i].z;
}

size_t rad_bytes_per_patch(void)
{
    rad_state_t st;
    return sizeof *st.radiance + sizeof *st.unshot + 3 * sizeof(int64_t);
}

/* ---- selection ---------------------------------------------------------------------- */

int rad_select_max(const rad_scene_t *rs, const rad_opts_t *o)
{
    int k = o->shooters_per_leaf == RAD_SHOOTERS_AUTO ? RAD__AUTO_CAP : o->shooters_per_leaf;
    return rs->s->nlights + rs->nleaves * RB_MAX(k, 1);
}

static double rad__power(const rad_scene_t *rs, const rad_state_t *st, int i, int absolute)
{
    vec3_t u = st->unshot[i];
    if (absolute) /* overshooting: negative unshot must be shot back too */
        return (fabs(u.x) + fabs(u.y) + fabs(u.z)) * rs->ps->p[i].area;
    return (u.x + u.y + u.z) * rs->ps->p[i].area;
}

/* What patch shooter i sends (radiance per channel) with the ambient a of
 * its delta: its unshot U, plus under overshooting (a not zero, U's power
 * positive) rho x min(a, U) per channel -- the first bounce of light it
 * will get back, estimated from the scene's mean unshot and never more
 * than its own (a dim patch in a bright scene must not shoot the scene's
 * light). Exactly U when a is zero. */
static vec3_t rad__shot_u(const rad_scene_t *rs, const rad_state_t *st, vec3_t a, int i)
{
    vec3_t u = st->unshot[i];
    if ((a.x == 0 && a.y == 0 && a.z == 0) || !(u.x + u.y + u.z > 0))
        return u;
    vec3_t rho = rad__mat(rs, i)->kd;
    return v3(u.x + rho.x * fmax(0, fmin(a.x, u.x)), u.y + rho.y * fmax(0, fmin(a.y, u.y)),
              u.z + rho.z * fmax(0, fmin(a.z, u.z)));
}

vec3_t rad_ambient(const rad_scene_t *rs, const rad_state_t *st)
{
    vec3_t sum = v3(0, 0, 0);
    double area = 0;
    for (int i = 0; i < st->npatches; i++) {
        vec3_t u = st->unshot[i];
        double A = rs->ps->p[i].area;
        sum = v3_add(sum, v3(fmax(u.x, 0) * A, fmax(u.y, 0) * A, fmax(u.z, 0) * A));
        area += A;
    }
    return area > 0 ? v3_scale(sum, 1 / area) : sum;
}

int rad_select(const rad_scene_t *rs, const rad_state_t *st, const rad_opts_t *o, int *out)
{
    int n = 0, k;
    double pfloor = 0;
    if (o->shooters_per_leaf == RAD_SHOOTERS_AUTO) {
        /* Only patches holding at least RAD__AUTO_FRAC of the largest
         * unshot power shoot: a leaf whose best is negligible waits (its
         * shot would cost as many rays as the best leaf's and move next
         * to nothing), and a leaf with several strong patches shoots up
         * to RAD__AUTO_CAP of them at once. */
        double pmax = 0;
        for (int i = 0; i < rs->ps->n; i++) {
            double p = rad__power(rs, st, i, o->overshoot);
            if (p > pmax)
                pmax = p;
        }
        k = RAD__AUTO_CAP;
        pfloor = RAD__AUTO_FRAC * pmax;
    } else {
        k = RB_MAX(1, RB_MIN(o->shooters_per_leaf, RAD_MAX_SHOOTERS_PER_LEAF));
    }
    for (int l = 0; l < rs->s->nlights; l++) {
        vec3_t I = rs->s->lights[l].intensity;
        if (!st->light_shot[l] && (I.x != 0 || I.y != 0 || I.z != 0))
            out[n++] = RAD_LIGHT_ID(l);
    }
    int best[RAD_MAX_SHOOTERS_PER_LEAF];
    double bp[RAD_MAX_SHOOTERS_PER_LEAF];
    for (int l = 0; l < rs->nleaves; l++) {
        int m = 0;
        for (int i = rs->ps->leaf_first[l]; i < rs->ps->leaf_first[l + 1]; i++) {
            double p = rad__power(rs, st, i, o->overshoot);
            if (!(p > 0) || p < pfloor)
                continue;
            /* Insert keeping bp descending; equal powers keep index order
             * (strict comparison: an equal later index goes after). */
            if (m == k && !(p > bp[k - 1]))
                continue;
            int j = m < k ? m++ : k - 1;
            while (j > 0 && p > bp[j - 1]) {
                bp[j] = bp[j - 1];
                best[j] = best[j - 1];
                j--;
            }
            bp[j] = p;
            best[j] = i;
        }
        for (int j = 0; j < m; j++)
            out[n++] = best[j];
    }
    return n;
}

/* ---- deltas ------------------------------------------------------------------------------ */

/* The fixed-point exponent for the next iteration of st: a bound on what
 * any receiver can get in one iteration, times 2^exp, stays below 2^RAD__FIXED_BITS. */
int rad_delta_exp(const rad_scene_t *rs, const rad_state_t *st)
{
    double bound = 0;
    for (int i = 0; i < st->npatches; i++) {
        /* |u|: overshooting leaves negative unshot, shot like the rest.
         * An overshooting shooter sends at most 2|U| (rad__shot_u), and
         * a receiver gets f <= 1 of each shooter, so its sum stays below
         * 2 x 2^62 = 2^63: the headroom the bound keeps covers it. */
        vec3_t u = st->unshot[i];
        bound += fmax(fabs(u.x), fmax(fabs(u.y), fabs(u.z)));
    }
    for (int l = 0; l < st->nlights; l++)
        if (!st->light_shot[l])
            bound += rs->light_bound[l];
    if (!(bound > 0) || !isfinite(bound))
        return 0;
    int e;
    frexp(bound, &e); /* bound < 2^e */
    return RAD__FIXED_BITS - e;
}

rad_delta_t *rad_delta_alloc(int npatches, int iteration, int exp)
{
    rad_delta_t *d = rb_calloc(1, sizeof *d);
    d->npatches = npatches;
    d->iteration = iteration;
    d->exp = exp;
    d->acc = rb_calloc((size_t)RB_MAX(npatches, 1) * 3, sizeof *d->acc);
    return d;
}

rad_delta_t *rad_delta_new(const rad_scene_t *rs, const rad_state_t *st)
{
    return rad_delta_alloc(st->npatches, st->iteration, rad_delta_exp(rs, st));
}

void rad_delta_free(rad_delta_t *d)
{
    if (!d)
        return;
    free(d->acc);
    free(d->shooters);
    free(d);
}

/* Bitwise equality of two vectors (the ambient deltas must agree on). */
static int rad__eq_bits(vec3_t a, vec3_t b)
{
    return memcmp(&a, &b, sizeof a) == 0;
}

static void rad__delta_add_shooters(rad_delta_t *d, const int *ids, int n)
{
    rb_grow(&d->shooters, &d->cap_shooters, d->nshooters + n, sizeof *d->shooters);
    memcpy(d->shooters + d->nshooters, ids, (size_t)n * sizeof *ids);
    d->nshooters += n;
}

int rad_delta_merge(rad_delta_t *dst, const rad_delta_t *src)
{
    if (dst->iteration != src->iteration || dst->exp != src->exp || dst->npatches != src->npatches)
        return RB_EINVAL;
    /* Overshooting: both shot with the same ambient (or one shot nothing). */
    if (dst->nshooters && src->nshooters && !rad__eq_bits(dst->ambient, src->ambient))
        return RB_EINVAL;
    if (!dst->nshooters)
        dst->ambient = src->ambient;
    for (size_t i = 0; i < (size_t)dst->npatches * 3; i++)
        dst->acc[i] += src->acc[i];
    rad__delta_add_shooters(dst, src->shooters, src->nshooters);
    dst->rays += src->rays;
    return 0;
}

/* ---- shooting --------------------------------------------------------------------------- */

/* Receivers are visited in windows of RAD__CHUNK patch indices. A work
 * item is one window with every (shooter, window) pair that meets it, the
 * shooters in the order given: only the thread that holds a window writes
 * its receivers' sums (plain adds, no atomics, no per-thread copies), and
 * windows are small enough that even an iteration with one shooter keeps
 * every thread busy. Windows are fixed in index space, not in the range
 * list, so a shooter's sum of deliveries (partials added in window order)
 * is the same bits with or without the PVS: windows the PVS drops hold
 * only receivers that get exactly 0. */
#define RAD__CHUNK 256

typedef struct rad__scratch {
    int idx[RAD__BATCH];
    double f[RAD__BATCH];      /* form factor (area, point) or solid angle (light) */
    vec3_t tgt[RAD__BATCH];
    int cnt[RAD__BATCH];
    int pick[RAD__BATCH];      /* area method: -1, every sample; else the one sample traced */
    uint64_t adapt_key;        /* vis_adapt: the shot's key for its choices */
    int pos[RAD__BATCH];       /* receiver's place in the shooter's PVS list (reuse) */
    int cand_pos[RAD__BATCH];
    _Atomic uint8_t *vc;       /* the shooter's reuse bits, or NULL */
    int vc_fill;               /* 1: write them; 0: read them */
    int tj[RAD__BATCH];        /* a batch's receivers traced for one sample */
    vec3_t tt[RAD__BATCH];
    uint8_t tout[RAD__BATCH];
    uint8_t out[RAD__BATCH * RAD_MAX_VIS_RAYS]; /* sample k of receiver j: out[k * m + j] */
    vec3_t pts[RAD__LIGHT_POINTS]; /* light: sample points of a batch of receivers */
    double lscale[RAD__BATCH];     /* light: falloff and cone factor (scene_light_scale) */
    vec3_t samples[RAD_MAX_VIS_RAYS];
    int cand_idx[RAD__BATCH];  /* area method: receivers waiting for their form factor */
    vec3_t cand_c[RAD__BATCH], cand_n[RAD__BATCH];
    double cand_f[RAD__BATCH];
    int ncand;
    uint64_t rays;
} rad__scratch_t;

typedef struct rad__task {
    int shooter; /* index into ids */
    int first;   /* first patch index of its window */
} rad__task_t;  /* one (shooter, window) pair */

typedef struct rad__shoot {
    const rad_scene_t *rs;
    const rad_state_t *st;
    const rad_opts_t *o;
    const int *ids;
    rad_delta_t *d;
    double scale;        /* 2^exp */
    rad__task_t *tasks;  /* the pairs, shooter by shooter, windows ascending */
    int *by_window;      /* pair indices grouped by window, shooters in order */
    int *window_first;   /* work item w: by_window[window_first[w] .. window_first[w + 1]) */
    double *partial;     /* per pair: sum of f A (patch) or Omega V (light) */
    double *corr;        /* per shooter: 1, or the scale of the second pass */
    int *vmode;          /* per shooter: 0 no reuse, 1 fill its bits, 2 read them */
    int mode;            /* 0: first pass; 1: corrections */
    rad__scratch_t **scratch;
} rad__shoot_t;

/* floor(x) as an int64 (x within range): truncation when x >= 0. */
static inline int64_t rad__floor64(double x)
{
    return x >= 0 ? (int64_t)x : (int64_t)floor(x);
}

/* Add floor(v * scale) per channel to receiver r (mode 0), or the
 * correction floor(c v scale) - floor(v scale) (mode 1). */
static void rad__add(rad__shoot_t *sh, int r, vec3_t v, int mode, double c)
{
    double a[3] = {v.x * sh->scale, v.y * sh->scale, v.z * sh->scale};
    int64_t *acc = &sh->d->acc[3 * (size_t)r];
    for (int k = 0; k < 3; k++) {
        /* a >= 0 (unshot and f are) unless overshooting left negative
         * unshot: truncation is floor for the former, which keeps every
         * path of the non-overshooting solve as it was. */
        int64_t q = rad__floor64(a[k]);
        if (mode)
            q = rad__floor64(a[k] * c) - q;
        acc[k] += q; /* only this window's thread writes r (rad__task) */
    }
}

/* The visible fraction of a partly blocked pair: the samples weighted by
 * the kernel cos_r cos_s / d^2 between the receiver point r (normal nr)
 * and each sample (normal ns), so that a shooter hidden on its near side
 * loses more than one hidden on its far side. Uniform samples alone
 * estimate the visible area, which biases a closed furnace low by about a
 * per cent at rho 0.9. Falls back to the unweighted fraction if every
 * weight is 0. */
static double rad__weighted_fraction(vec3_t r, vec3_t nr, const vec3_t *samples, vec3_t ns, const uint8_t *out,
                                     int stride, int K, int cnt)
{
    double all = 0, vis = 0;
    for (int k = 0; k < K; k++) {
        vec3_t d = v3_sub(samples[k], r);
        double d2 = v3_dot(d, d), cr = v3_dot(nr, d), cs = -v3_dot(ns, d);
        double w = cr > 0 && cs > 0 && d2 > 0 ? cr * cs / (d2 * d2) : 0;
        all += w;
        if (!out[k * stride])
            vis += w;
    }
    return all > 0 ? vis / all : (double)cnt / K;
}

/* Trace the batch of a patch shooter and deliver; returns sum of f * A_r. */
static double rad__flush_patch(rad__shoot_t *sh, rad__scratch_t *sc, int m, int nsamp, const patch_t *P, vec3_t u,
                               int mode, double c)
{
    const patch_t *p = sh->rs->ps->p;
    uint64_t rays = 0;
    for (int j = 0; j < m; j++) {
        sc->cnt[j] = 0;
        rays += sc->pick[j] < 0 ? (uint64_t)nsamp : 1; /* traced or reused alike */
    }
    sc->rays += rays;
    int reuse = sc->vc && !sc->vc_fill;
    if (reuse) {
        atomic_fetch_add_explicit(&((rad_scene_t *)sh->rs)->vc_reused, rays, memory_order_relaxed);
        /* Every answer from the bits: each receiver's nibble read once. */
        for (int j = 0; j < m; j++) {
            unsigned nib = (unsigned)atomic_load_explicit(&sc->vc[sc->pos[j] >> 1], memory_order_relaxed) >>
                           (4 * (sc->pos[j] & 1));
            for (int k = 0; k < nsamp; k++) {
                if (sc->pick[j] >= 0 && sc->pick[j] != k)
                    continue;
                uint8_t o = (uint8_t)(nib >> k & 1);
                sc->out[k * m + j] = o;
                sc->cnt[j] += !o;
            }
        }
    }
    for (int k = 0; !reuse && k < nsamp; k++) { /* else traced, filling the bits if claimed */
        /* The receivers that trace sample k: every one with all samples,
         * and those whose one sample (vis_adapt) it is. */
        int nt = 0;
        uint8_t *out = &sc->out[k * m];
        for (int j = 0; j < m; j++) {
            if (sc->pick[j] >= 0 && sc->pick[j] != k)
                continue;
            sc->tj[nt] = j;
            sc->tt[nt++] = sc->tgt[j];
        }
        if (!nt)
            continue;
        trace_occluded_many(sh->rs->t, sc->samples[k], sc->tt, nt, sc->tout);
        for (int q = 0; q < nt; q++) {
            int j = sc->tj[q];
            out[j] = sc->tout[q];
            sc->cnt[j] += !sc->tout[q];
            if (sc->vc && out[j]) /* filling: only set bits, so threads sharing a byte do not race */
                atomic_fetch_or_explicit(&sc->vc[sc->pos[j] >> 1], (uint8_t)(1u << (4 * (sc->pos[j] & 1) + k)),
                                         memory_order_relaxed);
        }
    }
    double sum = 0;
    for (int j = 0; j < m; j++) {
        int cnt = sc->cnt[j];
        if (!cnt)
            continue;
        const patch_t *R = &p[sc->idx[j]];
        double vis = sc->pick[j] >= 0 || cnt == nsamp
                         ? 1
                         : rad__weighted_fraction(R->c, R->n, sc->samples, P->n, &sc->out[j], m, nsamp, cnt);
        double f = sc->f[j] * vis;
        sum += f * R->area;
        rad__add(sh, sc->idx[j], v3_scale(u, f), mode, c);
    }
    return sum;
}

/* Run body for every receiver i of the range list r[0..nr) in the index
 * window [w0, w0 + RAD__CHUNK). */
#define RAD__FOR_WINDOW(r, nr, w0, i, body)                                   \
    do {                                                                      \
        int w1_ = (w0) + RAD__CHUNK;                                          \
        for (int k_ = 0; k_ < (nr); k_++) {                                   \
            int lo_ = RB_MAX((r)[k_][0], (w0)), hi_ = RB_MIN((r)[k_][1], w1_); \
            for (int i = lo_; i < hi_; i++)                                   \
                body;                                                         \
        }                                                                     \
    } while (0)

/* Receiver i with form factor f from the shooter: delivered at once if it
 * shares the shooter's cell, else queued for rays (flushing full batches).
 * Returns what was delivered (sum of f A). */
static double rad__receive(rad__shoot_t *sh, rad__scratch_t *sc, int *m, int nsamp, const patch_t *P, vec3_t u,
                           int i, int pos, double f, int mode, double c)
{
    const patch_t *R = &sh->rs->ps->p[i];
    if (!(f > 0))
        return 0;
    if (R->leaf == P->leaf) {
        /* The same cell: convex and empty, with both patches on its
         * boundary, so every segment between them is clear. */
        rad__add(sh, i, v3_scale(u, f), mode, c);
        return f * R->area;
    }
    sc->pick[*m] = -1;
    if (nsamp > 1 && f < sh->o->vis_adapt) { /* vis_adapt (rad.h): one ray */
        int k = (int)(rng_unit_at(sc->adapt_key, (uint64_t)i) * nsamp);
        sc->pick[*m] = RB_MIN(k, nsamp - 1);
    }
    sc->idx[*m] = i;
    sc->pos[*m] = pos;
    sc->f[*m] = f;
    sc->tgt[*m] = R->c;
    if (++*m < RAD__BATCH)
        return 0;
    *m = 0;
    return rad__flush_patch(sh, sc, RAD__BATCH, nsamp, P, u, mode, c);
}

/* The queued area-method receivers: their form factors four at a time,
 * then on to rad__receive. */
static double rad__flush_candidates(rad__shoot_t *sh, rad__scratch_t *sc, int *m, int nsamp, const patch_t *P,
                                    vec3_t u, int mode, double c)
{
    const vec3_t *pts = &sh->rs->ps->pts[P->first];
    ffkernel_area_many(sc->cand_c, sc->cand_n, sc->ncand, pts, P->npts, sc->cand_f);
    double sum = 0;
    for (int j = 0; j < sc->ncand; j++)
        sum += rad__receive(sh, sc, m, nsamp, P, u, sc->cand_idx[j], sc->cand_pos[j], sc->cand_f[j], mode, c);
    sc->ncand = 0;
    return sum;
}

/* vis_adapt's reuse applies to this solve (rad.h): the area method with
 * 2..RAD__VC_MAX_RAYS rays. */
static int rad__reuse(const rad_opts_t *o)
{
    return o->vis_adapt > 0 && o->ff == RAD_FF_AREA && o->vis_rays >= 2 && o->vis_rays <= RAD__VC_MAX_RAYS;
}

static double rad__shoot_patch(rad__shoot_t *sh, rad__scratch_t *sc, int si, int s, int first, int mode, double c)
{
    const rad_scene_t *rs = sh->rs;
    const patch_set_t *ps = rs->ps;
    const patch_t *P = &ps->p[s];
    const vec3_t *pts = &ps->pts[P->first];
    vec3_t u = rad__shot_u(rs, sh->st, sh->d->ambient, s);
    int area = sh->o->ff == RAD_FF_AREA;
    int nsamp = area ? sh->o->vis_rays : 1;
    /* With reuse a shooter's samples and picks are the same at every
     * shot, so that what its first shot traced holds for the next. */
    uint64_t it = rad__reuse(sh->o) ? 0 : (uint64_t)sh->st->iteration;
    if (area) {
        uint64_t key = rng_hash(sh->o->seed, it, (uint64_t)s, RAD__ALL, RAD__PURPOSE_VIS);
        ff_sample_polygon(pts, P->npts, nsamp, key, sc->samples);
        sc->adapt_key = rng_hash(sh->o->seed, it, (uint64_t)s, RAD__ALL, RAD__PURPOSE_ADAPT);
    } else {
        sc->samples[0] = P->c;
    }
    sc->vc = sh->vmode[si] ? rs->vc[s].bits : NULL;
    sc->vc_fill = sh->vmode[si] == 1;
    double ds = v3_dot(P->n, P->c), eps = rs->eps, sum = 0;
    /* The shooter's radius about its centroid, a hair over: a receiver
     * whose plane has the whole ball behind it has every shooter vertex
     * below its horizon, where the area kernel gives exactly 0 (a third
     * of a level's candidates: box tops seen from the floor). Skipping
     * those is the same result, without their kernel. */
    double prad = 0;
    for (int k = 0; k < P->npts; k++)
        prad = fmax(prad, v3_dist(pts[k], P->c));
    prad = prad * (1 + 1e-9) + eps;
    const int(*r)[2];
    int nr, m = 0;
    sc->ncand = 0;
    rad__ranges(rs, sh->o->no_pvs, P->leaf, &r, &nr);
    const int *off = nr > 0 ? rs->range_off + (r - (const int(*)[2])rs->range) : NULL;
    int w1 = first + RAD__CHUNK;
    for (int k = 0; k < nr; k++) {
        int lo = RB_MAX(r[k][0], first), hi = RB_MIN(r[k][1], w1);
        for (int i = lo; i < hi; i++) {
            const patch_t *R = &ps->p[i];
            int pos = off[k] + (i - r[k][0]); /* i's place in the list */
            /* Receivers whose centre is not in front of the shooter get
             * nothing from either kernel. */
            if (i == s || v3_dot(P->n, R->c) - ds <= eps)
                continue;
            if (!area) {
                sum += rad__receive(sh, sc, &m, nsamp, P, u, i, pos,
                                    fmin(1.0, ff_point_point(R->c, R->n, P->c, P->n, P->area)), mode, c);
            } else {
                if (v3_dot(R->n, v3_sub(P->c, R->c)) < -prad)
                    continue; /* faces away from the whole shooter: the kernel's 0 */
                sc->cand_idx[sc->ncand] = i;
                sc->cand_pos[sc->ncand] = pos;
                sc->cand_c[sc->ncand] = R->c;
                sc->cand_n[sc->ncand] = R->n;
                if (++sc->ncand == RAD__BATCH)
                    sum += rad__flush_candidates(sh, sc, &m, nsamp, P, u, mode, c);
            }
        }
    }
    if (sc->ncand)
        sum += rad__flush_candidates(sh, sc, &m, nsamp, P, u, mode, c);
    if (m)
        sum += rad__flush_patch(sh, sc, m, nsamp, P, u, mode, c);
    return sum;
}

static double rad__flush_light(rad__shoot_t *sh, rad__scratch_t *sc, int m, int K, vec3_t x, vec3_t I,
                               int mode, double c)
{
    const patch_t *p = sh->rs->ps->p;
    trace_occluded_many(sh->rs->t, x, sc->pts, m * K, sc->out);
    sc->rays += (uint64_t)m * (uint64_t)K;
    double sum = 0;
    for (int j = 0; j < m; j++) {
        int cnt = 0;
        for (int k = 0; k < K; k++)
            cnt += !sc->out[j * K + k];
        if (!cnt)
            continue;
        /* Partly blocked: weigh each sample by its solid angle density
         * cos_r / d^2, as rad__weighted_fraction does for patches. */
        double vis = 1;
        if (cnt < K) {
            vec3_t n = p[sc->idx[j]].n;
            double all = 0, seen = 0;
            for (int k = 0; k < K; k++) {
                vec3_t d = v3_sub(x, sc->pts[j * K + k]);
                double d2 = v3_dot(d, d), cr = v3_dot(n, d);
                double w = cr > 0 && d2 > 0 ? cr / (d2 * sqrt(d2)) : 0;
                all += w;
                if (!sc->out[j * K + k])
                    seen += w;
            }
            vis = all > 0 ? seen / all : (double)cnt / K;
        }
        double f = sc->f[j] * vis;
        /* The sum checks the geometry (overlapping receivers), so it takes
         * the solid angle alone; a non-physical falloff may deliver more
         * than 4 pi I by design (escaped goes negative by as much). */
        sum += f;
        rad__add(sh, sc->idx[j], v3_scale(I, f * sc->lscale[j] / (M_PI * p[sc->idx[j]].area)), mode, c);
    }
    return sum;
}

/* The receivers of light l: its leaf's PVS; every patch for a sun, which
 * has no leaf (it enters through every sky face). */
static void rad__light_ranges(const rad_scene_t *rs, int no_pvs, int l, const int (**r)[2], int *n)
{
    if (rs->s->lights[l].falloff == SCENE_LIGHT_SUN) {
        *r = (const int(*)[2])&rs->range[rs->nranges - 1]; /* the all-patches range, last */
        *n = 1;
        return;
    }
    rad__ranges(rs, no_pvs, rs->light_leaf[l], r, n);
}

/* A sun: each receiver facing it gets q = E cos V / pi, V the fraction of
 * K stratified points on it whose ray against the light's direction
 * first meets a sky polygon. The sum returned is in the units of the
 * lights' (4 pi for all the sun lets in): the clamp of rad_shoot keeps
 * the centre estimates from delivering more than the sky admits. */
static double rad__shoot_sun(rad__shoot_t *sh, rad__scratch_t *sc, int l, int first, int mode, double c)
{
    const rad_scene_t *rs = sh->rs;
    const patch_set_t *ps = rs->ps;
    const scene_t *s = rs->s;
    const scene_light_t *L = &s->lights[l];
    vec3_t E = L->sun_e, I = L->intensity, back = v3_neg(L->spot_dir);
    double emax = fmax(E.x, fmax(E.y, E.z)), imax = fmax(I.x, fmax(I.y, I.z));
    double far = 4 * v3_dist(s->mins, s->maxs) + 1;
    int K = RB_MIN(sh->o->vis_rays, RAD__LIGHT_POINTS);
    const int(*r)[2];
    int nr;
    double sum = 0;
    rad__light_ranges(rs, sh->o->no_pvs, l, &r, &nr);
    RAD__FOR_WINDOW(r, nr, first, i, {
        const patch_t *R = &ps->p[i];
        double cs = v3_dot(R->n, back);
        if (cs <= 1e-9 || rad__mat(rs, i)->sky)
            continue;
        uint64_t key = rng_hash(sh->o->seed, (uint64_t)sh->st->iteration, (uint64_t)(int64_t)RAD_LIGHT_ID(l),
                                (uint64_t)i, RAD__PURPOSE_LIGHT);
        ff_sample_polygon(&ps->pts[R->first], R->npts, K, key, sc->pts);
        int seen = 0;
        for (int k = 0; k < K; k++) {
            trace_hit_t hit;
            if (trace_first_hit(rs->t, sc->pts[k], v3_add(sc->pts[k], v3_scale(back, far)), &hit) &&
                s->mats[s->polys[hit.poly].material].sky)
                seen++;
        }
        sc->rays += (uint64_t)K;
        if (!seen)
            continue;
        double f = cs * scene_light_angle(L, cs) * seen / K;
        sum += imax > 0 ? f * R->area * emax / imax : 0;
        rad__add(sh, i, v3_scale(E, f / M_PI), mode, c);
    });
    return sum;
}

/* Light L's factor at receiver R (rad.h "light"): its falloff, cone and
 * Quake's angle model at R's centre; 1 for a physical light
 * (rad__physical(L), decided once per light, not per receiver). */
static double rad__light_factor(const scene_light_t *L, int physical, const patch_t *R)
{
    if (physical)
        return 1;
    vec3_t xc = v3_sub(L->pos, R->c);
    return scene_light_scale(L, R->c) * scene_light_angle(L, v3_dot(R->n, xc) / v3_len(xc));
}

static double rad__shoot_light(rad__shoot_t *sh, rad__scratch_t *sc, int l, int first, int mode, double c)
{
    if (sh->rs->s->lights[l].falloff == SCENE_LIGHT_SUN)
        return rad__shoot_sun(sh, sc, l, first, mode, c);
    const rad_scene_t *rs = sh->rs;
    const patch_set_t *ps = rs->ps;
    vec3_t x = rs->s->lights[l].pos, I = rs->s->lights[l].intensity;
    const scene_light_t *L = &rs->s->lights[l];
    int physical = rad__physical(L);
    int K = sh->o->vis_rays;
    int per = RB_MAX(1, RB_MIN(RAD__BATCH, RAD__LIGHT_POINTS / K));
    const int(*r)[2];
    int nr, m = 0;
    double sum = 0;
    rad__ranges(rs, sh->o->no_pvs, rs->light_leaf[l], &r, &nr);
    RAD__FOR_WINDOW(r, nr, first, i, {
        const patch_t *R = &ps->p[i];
        if (v3_dot(R->n, v3_sub(x, R->c)) <= rs->eps)
            continue;
        double om = ff_solid_angle(x, &ps->pts[R->first], R->npts);
        double ls = rad__light_factor(L, physical, R); /* falloff, cone and Quake's angle model, at the receiver's centre */
        if (!(om > 0) || !(ls > 0))
            continue;
        if (R->leaf == rs->light_leaf[l]) {
            /* In the light's own (convex, empty) cell: nothing between. */
            sum += om;
            rad__add(sh, i, v3_scale(I, om * ls / (M_PI * R->area)), mode, c);
            continue;
        }
        uint64_t key = rng_hash(sh->o->seed, (uint64_t)sh->st->iteration, (uint64_t)(int64_t)RAD_LIGHT_ID(l),
                                (uint64_t)i, RAD__PURPOSE_LIGHT);
        ff_sample_polygon(&ps->pts[R->first], R->npts, K, key, &sc->pts[m * K]);
        sc->idx[m] = i;
        sc->f[m] = om;
        sc->lscale[m] = ls;
        if (++m == per) {
            sum += rad__flush_light(sh, sc, m, K, x, I, mode, c);
            m = 0;
        }
    });
    if (m)
        sum += rad__flush_light(sh, sc, m, K, x, I, mode, c);
    return sum;
}

static void rad__task(void *ud, int index, int thread)
{
    rad__shoot_t *sh = ud;
    rad__scratch_t *sc = sh->scratch[thread];
    for (int k = sh->window_first[index]; k < sh->window_first[index + 1]; k++) {
        int pair = sh->by_window[k];
        const rad__task_t *t = &sh->tasks[pair];
        int id = sh->ids[t->shooter];
        double c = sh->corr[t->shooter];
        if (sh->mode && c == 1)
            continue; /* this shooter needs no correction */
        if (id >= 0)
            sh->partial[pair] = rad__shoot_patch(sh, sc, t->shooter, id, t->first, sh->mode, c);
        else
            sh->partial[pair] = rad__shoot_light(sh, sc, RAD_ID_LIGHT(id), t->first, sh->mode, c);
    }
}

/* Append the tasks of shooter index si (id): the windows its ranges meet,
 * in index order. */
static void rad__add_tasks(const rad_scene_t *rs, const rad_opts_t *o, int si, int id, rad__task_t **tasks, int *n,
                           int *cap)
{
    const int(*r)[2];
    int nr, last = -1;
    if (id >= 0)
        rad__ranges(rs, o->no_pvs, rs->ps->p[id].leaf, &r, &nr);
    else
        rad__light_ranges(rs, o->no_pvs, RAD_ID_LIGHT(id), &r, &nr);
    for (int k = 0; k < nr; k++)
        for (int w = r[k][0] / RAD__CHUNK; w <= (r[k][1] - 1) / RAD__CHUNK; w++) {
            if (w <= last)
                continue; /* ranges are ascending; a window shared by two */
            last = w;
            rb_grow(tasks, cap, *n + 1, sizeof **tasks);
            (*tasks)[*n].shooter = si;
            (*tasks)[*n].first = w * RAD__CHUNK;
            (*n)++;
        }
}

/* Per shooter, how this shot uses vis_adapt's reuse: 2 if its bits are
 * ready for this receiver list, 1 if this call claimed them to fill (the
 * budget allowing), else 0 (another call is filling them, or no room). */
static int *rad__vc_claim(const rad_scene_t *rs_, const rad_opts_t *o, const int *ids, int n)
{
    rad_scene_t *rs = (rad_scene_t *)rs_; /* the reuse bits only (rad.h: thread safety) */
    int *vm = rb_calloc((size_t)RB_MAX(n, 1), sizeof *vm);
    if (!rad__reuse(o))
        return vm;
    for (int i = 0; i < n; i++) {
        if (ids[i] < 0)
            continue;
        rad__vcache_t *v = &rs->vc[ids[i]];
        int state = atomic_load_explicit(&v->state, memory_order_acquire);
        if (state == RAD__VC_READY) {
            vm[i] = v->no_pvs == (o->no_pvs ? 1 : 0) ? 2 : 0;
            continue;
        }
        int leaf = rs->ps->p[ids[i]].leaf;
        const int(*r)[2];
        int nr;
        rad__ranges(rs, o->no_pvs, leaf, &r, &nr);
        size_t count = nr > 0 ? (size_t)(o->no_pvs ? rs->ps->n : rs->pvs_count[leaf]) : 0;
        size_t need = (count + 1) / 2;
        int empty = RAD__VC_EMPTY;
        if (state != RAD__VC_EMPTY || !need ||
            atomic_fetch_add(&rs->vc_bytes, need) + need > RAD__VC_BUDGET) {
            if (state == RAD__VC_EMPTY && need)
                atomic_fetch_sub(&rs->vc_bytes, need);
            continue;
        }
        if (!atomic_compare_exchange_strong(&v->state, &empty, RAD__VC_FILLING)) {
            atomic_fetch_sub(&rs->vc_bytes, need);
            continue;
        }
        v->no_pvs = o->no_pvs ? 1 : 0;
        v->bits = rb_calloc(need, 1);
        vm[i] = 1;
    }
    return vm;
}

int rad_shoot(const rad_scene_t *rs, const rad_state_t *st, const rad_opts_t *o, const int *ids, int n,
              rad_delta_t *d)
{
    return rad_shoot_ambient(rs, st, o, ids, n, o->overshoot ? rad_ambient(rs, st) : v3(0, 0, 0), d);
}

int rad_shoot_ambient(const rad_scene_t *rs, const rad_state_t *st, const rad_opts_t *o, const int *ids, int n,
                      vec3_t ambient, rad_delta_t *d)
{
    if (rad_opts_check(o, NULL) || d->iteration != st->iteration || d->npatches != st->npatches)
        return RB_EINVAL;
    for (int i = 0; i < n; i++) {
        int id = ids[i];
        if (id >= st->npatches || (id < 0 && RAD_ID_LIGHT(id) >= st->nlights))
            return RB_EINVAL;
    }
    if (n == 0)
        return 0;
    if (o->overshoot) {
        /* Every delta of an iteration must shoot with the same ambient. */
        if (!(ambient.x >= 0 && ambient.y >= 0 && ambient.z >= 0 && v3_finite(ambient)) ||
            (d->nshooters && !rad__eq_bits(ambient, d->ambient)))
            return RB_EINVAL;
        d->ambient = ambient;
    } else if (!rad__eq_bits(v3(0, 0, 0), ambient) || (d->nshooters && !rad__eq_bits(v3(0, 0, 0), d->ambient))) {
        return RB_EINVAL;
    }
    rad__shoot_t sh = {rs, st, o, ids, d, ldexp(1.0, d->exp), NULL, NULL, NULL, NULL, NULL, NULL, 0, NULL};
    /* Tasks: (shooter, slice), shooters in the order given. */
    int ntasks = 0, cap = 0;
    int *task_first = rb_malloc(((size_t)n + 1) * sizeof *task_first);
    for (int i = 0; i < n; i++) {
        task_first[i] = ntasks;
        rad__add_tasks(rs, o, i, ids[i], &sh.tasks, &ntasks, &cap);
    }
    task_first[n] = ntasks;
    /* Group the pairs by window (a stable counting sort). */
    int nwin = (st->npatches + RAD__CHUNK - 1) / RAD__CHUNK;
    sh.window_first = rb_calloc((size_t)nwin + 2, sizeof *sh.window_first);
    sh.by_window = rb_malloc((size_t)RB_MAX(ntasks, 1) * sizeof *sh.by_window);
    for (int t = 0; t < ntasks; t++)
        sh.window_first[sh.tasks[t].first / RAD__CHUNK + 2]++;
    for (int w = 0; w < nwin; w++)
        sh.window_first[w + 2] += sh.window_first[w + 1];
    for (int t = 0; t < ntasks; t++)
        sh.by_window[sh.window_first[sh.tasks[t].first / RAD__CHUNK + 1]++] = t;
    /* Now window_first[w] .. window_first[w + 1] is window w; drop the
     * empty windows from the work items. */
    int nitems = 0;
    for (int w = 0; w < nwin; w++)
        if (sh.window_first[w + 1] > sh.window_first[w])
            sh.window_first[nitems++] = sh.window_first[w];
    sh.window_first[nitems] = ntasks;
    sh.partial = rb_calloc((size_t)RB_MAX(ntasks, 1), sizeof *sh.partial);
    sh.corr = rb_malloc((size_t)n * sizeof *sh.corr);
    for (int i = 0; i < n; i++)
        sh.corr[i] = 1;
    sh.vmode = rad__vc_claim(rs, o, ids, n);
    int nt = RB_MAX(1, RB_MIN(threads_count(o->threads), nitems));
    sh.scratch = rb_malloc((size_t)nt * sizeof *sh.scratch);
    for (int i = 0; i < nt; i++) {
        sh.scratch[i] = rb_malloc(sizeof **sh.scratch);
        sh.scratch[i]->rays = 0;
    }
    threads_run(nitems, nt, rad__task, &sh);

    /* Shooters whose receivers would take more than they sent: a second
     * pass adds the corrections to c times the first pass. Sums in task
     * order, so c does not depend on the schedule. */
    int ncorr = 0;
    rad_clamp_t clamp = o->clamp != RAD_CLAMP_AUTO ? o->clamp : o->ff == RAD_FF_POINT ? RAD_CLAMP_ALWAYS : RAD_CLAMP_AUTO;
    for (int i = 0; i < n; i++) {
        double sum = 0;
        for (int t = task_first[i]; t < task_first[i + 1]; t++)
            sum += sh.partial[t];
        double lim = (ids[i] >= 0 ? rs->ps->p[ids[i]].area : 4 * M_PI) * RAD__MARGIN;
        /* The tolerated over-count: none for lights (exact solid angles:
         * only overlapping receivers could over-count) and RAD_CLAMP_ALWAYS, RAD__OVER for the area method's estimate,
         * unbounded for RAD_CLAMP_NEVER. */
        double tol = ids[i] < 0 || clamp == RAD_CLAMP_ALWAYS ? 1 : clamp == RAD_CLAMP_NEVER ? INFINITY : 1 + RAD__OVER;
        if (sum > lim * tol) {
            sh.corr[i] = lim * tol / sum;
            ncorr++;
        }
    }
    /* The bits filled are complete: publish them, and read them in the
     * second pass. */
    for (int i = 0; i < n; i++)
        if (sh.vmode[i] == 1) {
            atomic_store_explicit(&rs->vc[ids[i]].state, RAD__VC_READY, memory_order_release);
            sh.vmode[i] = 2;
        }
    if (ncorr) {
        sh.mode = 1;
        threads_run(nitems, nt, rad__task, &sh);
    }
    for (int i = 0; i < nt; i++) {
        d->rays += sh.scratch[i]->rays;
        free(sh.scratch[i]);
    }
    free(sh.scratch);
    free(sh.tasks);
    free(sh.by_window);
    free(sh.window_first);
    free(sh.partial);
    free(sh.corr);
    free(sh.vmode);
    free(task_first);
    rad__delta_add_shooters(d, ids, n);
    return 0;
}

/* ---- checking a share ------------------------------------------------------------------- */

int rad_share_check(const rad_scene_t *rs, const rad_state_t *st, const rad_opts_t *o, vec3_t ambient,
                    const int *ids, int n, int exp, const int *recv, const int64_t *acc, int nrecv, uint64_t rays,
                    rb_err_t *err)
{
    const patch_set_t *ps = rs->ps;
    double qmax = 0;      /* what one receiver can get from the share */
    double cap[3] = {0};  /* the flux the share can deliver, per channel */
    double rmax = 0;      /* the rays it can trace */
    int K = o->ff == RAD_FF_AREA ? o->vis_rays : 1;
    for (int i = 0; i < n; i++) {
        const int(*r)[2];
        int nr;
        if (ids[i] >= 0) {
            if (ids[i] >= ps->n)
                return rb_err_set(err, RB_EINVAL, "shooter %d out of range (patches %d)", ids[i], ps->n);
            /* f <= 1 per receiver (a form factor, clamped or scaled
             * down), and the receivers together take at most 1 + RAD__OVER
             * of what was shot (rad_shoot's clamp) */
            vec3_t u = rad__shot_u(rs, st, ambient, ids[i]);
            double a = M_PI * ps->p[ids[i]].area * (o->ff == RAD_FF_AREA ? 1 + RAD__OVER : 1);
            qmax += fmax(fabs(u.x), fmax(fabs(u.y), fabs(u.z)));
            cap[0] += a * fabs(u.x), cap[1] += a * fabs(u.y), cap[2] += a * fabs(u.z);
            rad__ranges(rs, o->no_pvs, ps->p[ids[i]].leaf, &r, &nr);
        } else {
            int l = RAD_ID_LIGHT(ids[i]);
            if (l >= rs->s->nlights)
                return rb_err_set(err, RB_EINVAL, "light shooter %d out of range (lights %d)", l, rs->s->nlights);
            const scene_light_t *L = &rs->s->lights[l];
            vec3_t I = L->intensity;
            double imax = fmax(fabs(I.x), fmax(fabs(I.y), fabs(I.z)));
            if (L->falloff == SCENE_LIGHT_SUN) {
                qmax += rs->light_bound[l]; /* E cos V per unit area, over every patch at most */
                vec3_t E = L->sun_e;
                cap[0] += fabs(E.x) * rs->total_area, cap[1] += fabs(E.y) * rs->total_area,
                    cap[2] += fabs(E.z) * rs->total_area;
            }
            rad__light_ranges(rs, o->no_pvs, l, &r, &nr);
            if (L->falloff != SCENE_LIGHT_SUN) {
                /* I times the receivers' solid angles times its factor at
                 * each: what it delivers unoccluded (at most 4 pi I for a
                 * physical light), over the receivers it shoots to */
                double a = 0, qm = 0;
                int physical = rad__physical(L);
                for (int k = 0; k < nr; k++)
                    for (int j = r[k][0]; j < r[k][1]; j++) {
                        const patch_t *R = &ps->p[j];
                        if (v3_dot(R->n, v3_sub(L->pos, R->c)) <= rs->eps)
                            continue;
                        double f = ff_solid_angle(L->pos, &ps->pts[R->first], R->npts) * rad__light_factor(L, physical, R);
                        a += f;
                        qm = fmax(qm, f / (M_PI * R->area)); /* its q unoccluded, per unit of I */
                    }
                cap[0] += a * fabs(I.x), cap[1] += a * fabs(I.y), cap[2] += a * fabs(I.z);
                qmax += qm * imax;
            }
            K = RB_MAX(K, o->vis_rays);
        }
        for (int k = 0; k < nr; k++)
            rmax += (double)(r[k][1] - r[k][0]);
    }
    /* one quantum and a hair of rounding on top of each bound */
    double quantum = ldexp(1.0, -exp), tol = 1 + 1e-9;
    double got[3] = {0};
    for (int i = 0; i < nrecv; i++) {
        int p = recv[i];
        if (p < 0 || p >= ps->n)
            return rb_err_set(err, RB_EINVAL, "receiver %d out of range (patches %d)", p, ps->n);
        for (int c = 0; c < 3; c++) {
            double q = ldexp((double)acc[3 * (size_t)i + (size_t)c], -exp);
            /* overshooting shoots negative unshot back: negative light */
            if (!(o->overshoot ? fabs(q) <= qmax * tol + quantum : q >= 0 && q <= qmax * tol + quantum))
                return rb_err_set(err, RB_EINVAL,
                                  "receiver %d channel %d gets %.6g, %s the %.6g its share's shooters can give one "
                                  "patch",
                                  p, c, q, q < 0 && !o->overshoot ? "below 0, not within" : "over", qmax);
            got[c] += M_PI * ps->p[p].area * fabs(q);
        }
    }
    for (int c = 0; c < 3; c++)
        if (got[c] > cap[c] * tol + quantum * M_PI * rs->total_area)
            return rb_err_set(err, RB_EINVAL,
                              "channel %d: the receivers get %.6g W, over the %.6g W its %d shooters can deliver", c,
                              got[c], cap[c], n);
    /* each receiver in a shooter's ranges: K rays, twice if the clamp's
     * second pass retraced them */
    double rlim = 2 * (double)K * rmax;
    if ((double)rays > rlim)
        return rb_err_set(err, RB_EINVAL, "%llu rays, over the %.0f its shooters can trace", (unsigned long long)rays,
                          rlim);
    return 0;
}

/* ---- applying ------------------------------------------------------------------------------ */

static int rad__cmp_int(const void *a, const void *b)
{
    int x = *(const int *)a, y = *(const int *)b;
    return (x > y) - (x < y);
}

int rad_apply(const rad_scene_t *rs, rad_state_t *st, const rad_delta_t *d)
{
    if (d->iteration != st->iteration || d->npatches != st->npatches)
        return RB_EINVAL;
    int n = d->nshooters;
    int *ids = rb_malloc((size_t)RB_MAX(n, 1) * sizeof *ids);
    memcpy(ids, d->shooters, (size_t)n * sizeof *ids);
    qsort(ids, (size_t)n, sizeof *ids, rad__cmp_int);
    for (int i = 0; i < n; i++) {
        int id = ids[i];
        if ((i > 0 && ids[i - 1] == id) || id >= st->npatches || (id < 0 && RAD_ID_LIGHT(id) >= st->nlights) ||
            (id < 0 && st->light_shot[RAD_ID_LIGHT(id)])) {
            free(ids);
            return RB_EINVAL;
        }
    }
    const patch_set_t *ps = rs->ps;
    vec3_t shot = v3(0, 0, 0);
    for (int i = 0; i < n; i++) {
        int id = ids[i];
        if (id >= 0) {
            /* u: what it sent; overshooting leaves U - u (negative). */
            vec3_t u = rad__shot_u(rs, st, d->ambient, id);
            vec3_t p = v3_scale(u, M_PI * ps->p[id].area);
            shot = v3_add(shot, p);
            st->unshot_power = v3_sub(st->unshot_power, p);
            st->unshot[id] = rad__eq_bits(u, st->unshot[id]) ? v3(0, 0, 0) : v3_sub(st->unshot[id], u);
            if (st->unshot[id].x < 0 || st->unshot[id].y < 0 || st->unshot[id].z < 0)
                st->overshot = 1;
        } else {
            int l = RAD_ID_LIGHT(id);
            vec3_t p = v3_scale(rs->s->lights[l].intensity, 4 * M_PI);
            shot = v3_add(shot, p);
            st->unshot_power = v3_sub(st->unshot_power, p);
            st->light_shot[l] = 1;
        }
    }
    free(ids);
    vec3_t delivered = v3(0, 0, 0), absorbed = v3(0, 0, 0), stored = v3(0, 0, 0);
    for (int i = 0; i < st->npatches; i++) {
        const int64_t *a = &d->acc[3 * (size_t)i];
        if (!a[0] && !a[1] && !a[2])
            continue;
        double pa = M_PI * ps->p[i].area;
        vec3_t q = v3(ldexp((double)a[0], -d->exp), ldexp((double)a[1], -d->exp), ldexp((double)a[2], -d->exp));
        vec3_t rho = rad__mat(rs, i)->kd;
        vec3_t refl = v3_mul(rho, q);
        vec3_t u0 = st->unshot[i], u1 = v3_add(u0, refl);
        st->unshot[i] = u1;
        if (u1.x < 0 || u1.y < 0 || u1.z < 0)
            st->overshot = 1;
        st->radiance[i] = v3_add(st->radiance[i], refl);
        vec3_t in = v3_scale(q, pa), kept = v3_scale(v3_sub(u1, u0), pa);
        delivered = v3_add(delivered, in);
        stored = v3_add(stored, kept);
        absorbed = v3_add(absorbed, v3_sub(in, kept));
    }
    st->unshot_power = v3_add(st->unshot_power, stored);
    st->absorbed = v3_add(st->absorbed, absorbed);
    st->escaped = v3_add(st->escaped, v3_sub(shot, delivered));
    st->shot = v3_add(st->shot, shot);
    st->rays += d->rays;
    st->iteration++;
    if (st->overshot) {
        /* The residual then counts |unshot|: positive and negative
         * unshot cancel in unshot_power. */
        double ua = 0;
        for (int i = 0; i < st->npatches; i++) {
            vec3_t u = st->unshot[i];
            ua += M_PI * ps->p[i].area * (fabs(u.x) + fabs(u.y) + fabs(u.z));
        }
        for (int l = 0; l < st->nlights; l++)
            if (!st->light_shot[l]) {
                vec3_t I = rs->s->lights[l].intensity;
                ua += 4 * M_PI * (fabs(I.x) + fabs(I.y) + fabs(I.z));
            }
        st->unshot_abs = ua;
    }
    return 0;
}

int rad_iterate(const rad_scene_t *rs, rad_state_t *st, const rad_opts_t *o)
{
    if (rad_opts_check(o, NULL))
        return RB_EINVAL;
    int *ids = rb_malloc((size_t)RB_MAX(rad_select_max(rs, o), 1) * sizeof *ids);
    int n = rad_select(rs, st, o, ids);
    int rc = n;
    if (n > 0) {
        rad_delta_t *d = rad_delta_new(rs, st);
        rc = rad_shoot(rs, st, o, ids, n, d);
        if (rc == 0)
            rc = rad_apply(rs, st, d);
        if (rc == 0)
            rc = n;
        rad_delta_free(d);
    }
    free(ids);
    return rc;
}

/* ---- the solve -------------------------------------------------------------------------------- */

int rad_stop(const rad_state_t *st, const rad_opts_t *o)
{
    if (rad_residual(st) < o->threshold)
        return RAD_CONVERGED;
    if (o->max_iterations > 0 && st->iteration >= o->max_iterations)
        return RAD_MAX_ITERATIONS;
    return -1;
}

int rad_solve(const rad_scene_t *rs, rad_state_t *st, const rad_opts_t *o, rad_progress_fn cb, void *ud)
{
    if (rad_opts_check(o, NULL))
        return RB_EINVAL;
    double t0 = rb_now();
    for (;;) {
        int why = rad_stop(st, o);
        if (why >= 0)
            return why;
        int n = rad_iterate(rs, st, o);
        if (n < 0)
            return n;
        if (n == 0)
            break;
        if (cb && cb(ud, st->iteration, rad_residual(st), st->rays, rb_now() - t0))
            return RAD_STOPPED;
    }
    return RAD_CONVERGED;
}
