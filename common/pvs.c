/*
 * pvs.c - the potentially visible set of every leaf (pvs.h), by Quake vis's
 * portal flow.
 *
 * Sight passes only through open portals between empty leaves; each such
 * portal is used in both directions ("directed portals", plane normal
 * pointing into the leaf it leads to). Two passes per directed portal:
 *
 *   base    which portals might be seen through it at all: those with a
 *           point beyond its plane, while it has a point behind theirs,
 *           reachable through leaves by such portals (BasePortalVis and
 *           SimpleFlood). A valid, loose PVS on its own.
 *   flow    the chains of portals a sight line from the source could take
 *           (RecursiveLeafFlow): the next portal is clipped to the front of
 *           the source and of the portal just passed, and by the separating
 *           planes between the source and the passed portal; if anything is
 *           left, the leaf behind it is visible and the flow goes on.
 *
 * Conservativeness under rounding: every clip keeps what lies within eps
 * behind its plane (the plane is moved back by eps before cutting, and
 * points within tau of the moved plane are kept as they are), a separating
 * plane is only used when the source is behind it and the pass in front of
 * it to within tau, and a portal whose windings could not be clipped
 * robustly is simply not clipped. Windings therefore only grow. The base
 * pass drops a portal only when it lies within tau of the source's plane,
 * which removes lines that would graze the plane to within tau.
 *
 * Pruning (none of it changes what a conservative flow must find):
 *   - a portal of an earlier wave (below) bounds what can be seen through
 *     it by its own final result instead of its base result (vis's
 *     "stat_done" test);
 *   - "nothing new beyond p": if p and everything p could lead to is
 *     already seen from the source, p is skipped;
 *   - at each step the candidate set is cut down to the portals not
 *     entirely behind one of the separating planes of the current source
 *     and pass (lines through later passes are a subset of these lines);
 *   - the separators of a step are computed once and shared by every
 *     portal of the leaf that does not cut the source.
 *
 * Stopping early (this one does coarsen the PVS, never wrongly): a chain
 * is not followed further once at most v->few of the portals it might
 * still lead to are unseen; they are taken as seen. Most of a flow's
 * frames are spent deep in chains confirming the last few portals; a
 * leaf seen too many only costs the solve and the luxels rays that find
 * nothing (pvs.h, PVS_FEW, for the measured trade).
 *
 * Determinism: the flow runs in PVS_WAVES waves of source portals, ordered
 * by base-result size; within a wave the sources run in parallel, each
 * reading only the base results and the final results of earlier waves and
 * writing its own row. The waves are fixed before the flow starts, so
 * nothing depends on the thread schedule (threads=1 and threads=N give the
 * same bytes).
 *
 * Cost: the flow is exponential in the worst case (open areas cut into
 * many cells: every chain of portals a sight line could take is followed).
 * Measured on 2 cores: a generated level of 2,952 empty leaves in 1.1 s,
 * 5,765 in 2.6 s; an open four-storey dungeon of 1,831 empty leaves that
 * each see a quarter of the level, 20 s.
 *
 * Bounds: that worst case is real for a soup of intersecting triangles
 * (500 random ones took over 10 minutes). One portal's flow takes at
 * most PVS_MAX_FLOW_WORK (frames x words); past it the portal keeps its base
 * result. The waves run in chunks of sources (at least PVS_CHUNK, more
 * while the budget left has room for them), and once the frames of all
 * flows so far pass PVS_FLOW_BUDGET, the sources not yet flowed keep
 * their base results too. Both bounds count frames, and a
 * source's frames depend only on the base results and the earlier waves,
 * so what is capped is the same on any machine and thread count. A base
 * result is conservative (a superset of what the portal sees): the PVS
 * becomes coarser, never wrong, and pvs_t says how many portals it cost.
 *
 * Memory: two bit vectors over directed portals per directed portal (P^2/4
 * bytes: 100 MB at 20,000 directed portals), plus an uncompressed leaf
 * matrix while the rows are merged.
 */
#include "pvs.h"
#include "threads.h"

#include <assert.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>

/* Flow waves (see pvs_build). More waves prune more and cost one thread
 * start-up each. */
#define PVS_WAVES 64

/* Sources per chunk of a wave, at the least: the budget is looked at
 * between chunks (pvs_build). */
#define PVS_CHUNK 16

/* A portal seen from the leaf it leaves. */
typedef struct vportal {
    winding_t *w;  /* wound with pl */
    plane_t pl;    /* normal points into `to` */
    int from, to;
    vec3_t center;
    double radius;
    int nflood;
    int wave;      /* flow wave; earlier waves' results are final */
} vportal_t;

typedef struct vsep vsep_t;

typedef struct vthread {
    uint64_t **might; /* per recursion depth */
    uint64_t **fmight; /* per depth: the candidates after pruning */
    vsep_t **sep;     /* per recursion depth: separators of its source and pass */
    int ndepth;
    int *stack;       /* leaves to flood */
    uint64_t *tested, *passed; /* base-pass cache of the portal front test */
    int *cand;        /* the pruning's candidates, and their centres, radii and distances to a
                       * separator (SoA: cx, cy, cz, r, d; v->nvp each) */
    double *cd;
    long long steps;  /* the current portal's flow: frames so far */
    int over;         /* ... past the bound: the flow unwinds */
} vthread_t;

typedef struct vis {
    const bsp_t *b;
    vportal_t *vp;
    int nvp;
    int *leaf_first; /* directed portals leaving each leaf (CSR) */
    int *leaf_vp;
    int words;       /* 64-bit words per portal bit vector */
    uint64_t *flood; /* nvp x words: might see (base pass) */
    uint64_t *seen;  /* nvp x words: does see (flow) */
    int *order;      /* flow order: by wave, largest flood first within one */
    int nwaves, cur_wave;
    int *wave_first; /* order[wave_first[w] ..] is wave w */
    double margin, tau;
    vthread_t *th;
    atomic_int done;
    int total, last_pct;
    pvs_progress_fn progress;
    void *progress_ud;
    long long max_steps;       /* frames one portal's flow may take */
    int few;                   /* a chain stops with at most this many candidates unseen (0: never) */
    atomic_int capped;         /* portals whose flow passed it */
    atomic_llong most_steps;   /* the most frames a finished flow took */
    atomic_llong total_steps;  /* frames of every flow */
    const volatile int *cancel;
    int chunk_first;           /* the chunk being flowed starts at order[chunk_first] */
} vis_t;

static inline int bit_get(const uint64_t *v, int i)
{
    return (int)((v[i >> 6] >> (i & 63)) & 1);
}

static inline void bit_set(uint64_t *v, int i)
{
    v[i >> 6] |= 1ull << (i & 63);
}

/* ---- clipping ------------------------------------------------------------ */

/* The part of w with plane_dist(pl) >= -margin, as a new winding, or NULL
 * if it has no area; *cut = 0 if nothing was removed, and then with borrow
 * w itself is returned (not to be freed). Points within tau of the moved
 * plane are kept where they are: they can only enlarge the result. */
static winding_t *vis__clip_new(const winding_t *w, plane_t pl, double margin, double tau, int borrow,
                                int *cut)
{
    double dstack[64], *d = w->n < 64 ? dstack : rb_malloc((size_t)(w->n + 1) * sizeof *d);
    int front = 0, back = 0;
    double shift = pl.d - margin;
    for (int i = 0; i < w->n; i++) {
        d[i] = v3_dot(pl.n, w->p[i]) - shift;
        if (d[i] > tau)
            front++;
        else if (d[i] < -tau)
            back++;
    }
    winding_t *r = NULL;
    *cut = back > 0;
    if (!back) {
        r = borrow ? (winding_t *)w : winding_copy(w);
    } else if (front) {
        r = winding_new(2 * w->n + 2);
        for (int i = 0; i < w->n; i++) {
            int j = (i + 1) % w->n;
            double di = d[i], dj = d[j];
            if (di >= -tau)
                r->p[r->n++] = w->p[i];
            /* A crossing from clearly in front to clearly behind, or back. */
            if ((di > tau && dj < -tau) || (di < -tau && dj > tau)) {
                double t = di / (di - dj);
                r->p[r->n++] = v3_lerp(w->p[i], w->p[j], t);
            }
        }
        if (r->n < 3) {
            winding_free(r);
            r = NULL;
        }
    }
    if (d != dstack)
        free(d);
    return r;
}

/* The same, taking w: returns w itself when nothing is cut. */
static winding_t *vis__clip(winding_t *w, plane_t pl, double margin, double tau)
{
    int cut;
    /* Cheap pre-check: nothing behind means nothing to do. */
    double shift = pl.d - margin;
    int behind = 0;
    for (int i = 0; i < w->n && !behind; i++)
        behind = v3_dot(pl.n, w->p[i]) - shift < -tau;
    if (!behind)
        return w;
    winding_t *r = vis__clip_new(w, pl, margin, tau, 0, &cut);
    winding_free(w);
    return r;
}

/* A list of clipping planes (the separators of one source and pass). */
struct vsep {
    plane_t *pl;
    int n, cap;
    int valid;
};

/* The planes through an edge of `source` and a point of `pass` that have
 * source behind and pass in front: every line from source through pass
 * ends in front of them. With flip, the other side is kept (the caller
 * exchanges the roles of the two windings). If out is NULL each plane
 * clips *target as soon as it is found; otherwise planes are appended to
 * out. Returns 0 if *target was clipped away. */
static int vis__separators(const vis_t *v, const winding_t *source, const winding_t *pass, int flip,
                           vsep_t *out, winding_t **target)
{
    double tau = v->tau;
    for (int i = 0; i < source->n; i++) {
        int l = (i + 1) % source->n;
        vec3_t a = source->p[i], v1 = v3_sub(source->p[l], a);
        double l1 = v3_len(v1);
        if (l1 <= tau)
            continue;
        /* Of the planes through this edge, only those touching the pass at
         * an extreme vertex (seen along the edge, the pass spans an angle
         * below 180 degrees) can have the whole pass on one side: find the
         * two extremes by 2-D cross products in a basis across the edge.
         * Whatever is chosen is verified below, so a poor choice can only
         * lose a plane, never add a wrong one. */
        vec3_t e = v3_scale(v1, 1.0 / l1);
        vec3_t ax = fabs(e.x) < 0.6 ? v3(1, 0, 0) : fabs(e.y) < 0.6 ? v3(0, 1, 0) : v3(0, 0, 1);
        vec3_t bu = v3_norm(v3_cross(e, ax)), bw = v3_cross(e, bu);
        int jmin = -1, jmax = -1;
        double umin = 0, wmin = 0, umax = 0, wmax = 0;
        for (int j = 0; j < pass->n; j++) {
            vec3_t r = v3_sub(pass->p[j], a);
            double ru = v3_dot(r, bu), rw = v3_dot(r, bw);
            if (ru * ru + rw * rw <= tau * tau)
                continue; /* on the edge's line */
            if (jmin < 0 || umin * rw - wmin * ru < 0) {
                jmin = j;
                umin = ru;
                wmin = rw;
            }
            if (jmax < 0 || umax * rw - wmax * ru > 0) {
                jmax = j;
                umax = ru;
                wmax = rw;
            }
        }
        for (int c = 0; c < 2; c++) {
            int j = c == 0 ? jmin : jmax;
            if (j < 0 || (c == 1 && j == jmin))
                continue;
            vec3_t v2 = v3_sub(pass->p[j], a);
            /* Unnormalised: distances are compared with tau * len and the
             * plane is normalised only when it is used. */
            vec3_t n = v3_cross(v1, v2);
            double len2 = v3_dot(n, n), l2 = v3_dot(v2, v2);
            if (!(len2 > 1e-18 * l1 * l1 * l2))
                continue; /* the point is on the edge's line */
            double len = sqrt(len2), t = tau * len;
            double dist = v3_dot(n, pass->p[j]);
            /* Which side the source is on: the first vertex off the plane
             * tells (the plane holds an edge of a convex polygon); every
             * other vertex must agree to within tau, or the plane is not
             * used. */
            int k, sgn = 0;
            for (k = 0; k < source->n; k++) {
                double d = v3_dot(n, source->p[k]) - dist;
                if (d > t || d < -t) {
                    sgn = d > 0 ? 1 : -1;
                    break;
                }
            }
            if (!sgn)
                continue; /* the source's own plane */
            for (k++; k < source->n; k++) {
                double d = (v3_dot(n, source->p[k]) - dist) * sgn;
                if (d < -t)
                    break;
            }
            if (k < source->n)
                continue; /* source on both sides: not an edge plane after all */
            /* Turn it so the source is behind; the pass must be in front
             * (to within tau) and not lie on it. */
            if (sgn > 0) {
                n = v3_neg(n);
                dist = -dist;
            }
            int ahead = 0;
            for (k = 0; k < pass->n; k++) {
                double d = v3_dot(n, pass->p[k]) - dist;
                if (d < -t)
                    break;
                if (d > t)
                    ahead = 1;
            }
            if (k < pass->n || !ahead)
                continue;
            plane_t pl = {v3_scale(n, 1.0 / len), dist / len};
            if (flip)
                pl = plane_flip(pl);
            if (out) {
                rb_grow(&out->pl, &out->cap, out->n + 1, sizeof *out->pl);
                out->pl[out->n++] = pl;
            } else {
                *target = vis__clip(*target, pl, v->margin, tau);
                if (!*target)
                    return 0;
            }
        }
    }
    return 1;
}

/* Clip target (taken) by the separating planes of source and pass, both
 * ways round. With a cache, the planes are computed once into it. */
static winding_t *vis__separate(const vis_t *v, const winding_t *source, const winding_t *pass,
                                winding_t *target, vsep_t *cache)
{
    if (!cache) {
        if (vis__separators(v, source, pass, 0, NULL, &target))
            vis__separators(v, pass, source, 1, NULL, &target);
        return target;
    }
    if (!cache->valid) {
        cache->n = 0;
        vis__separators(v, source, pass, 0, cache, NULL);
        vis__separators(v, pass, source, 1, cache, NULL);
        cache->valid = 1;
    }
    for (int i = 0; i < cache->n && target; i++)
        target = vis__clip(target, cache->pl[i], v->margin, v->tau);
    return target;
}

/* ---- base pass ------------------------------------------------------------ */

/* Might a line through p (forward) reach q? q has a point beyond p's plane
 * and p a point behind q's. */
static int vis__front(const vis_t *v, const vportal_t *p, const vportal_t *q)
{
    double tau = v->tau;
    if (plane_dist(p->pl, q->center) + q->radius <= tau)
        return 0;
    if (plane_dist(q->pl, p->center) - p->radius >= -tau)
        return 0;
    int k;
    for (k = 0; k < q->w->n; k++)
        if (plane_dist(p->pl, q->w->p[k]) > tau)
            break;
    if (k == q->w->n)
        return 0;
    for (k = 0; k < p->w->n; k++)
        if (plane_dist(q->pl, p->w->p[k]) < -tau)
            break;
    return k < p->w->n;
}

static void vis__progress(vis_t *v, int thread)
{
    int d = atomic_fetch_add(&v->done, 1) + 1;
    if (thread != 0 || !v->progress || v->total <= 0)
        return;
    int pct = (int)((long long)d * 100 / v->total);
    if (pct > v->last_pct) {
        v->last_pct = pct;
        v->progress(v->progress_ud, d, v->total);
    }
}

static void vis__base(void *ud, int pi, int thread)
{
    vis_t *v = ud;
    vthread_t *th = &v->th[thread];
    const vportal_t *p = &v->vp[pi];
    uint64_t *flood = v->flood + (size_t)pi * v->words;
    memset(th->tested, 0, (size_t)v->words * sizeof *th->tested);
    int sp = 0, n = 0;
    th->stack[sp++] = p->to;
    while (sp) {
        int leaf = th->stack[--sp];
        for (int k = v->leaf_first[leaf]; k < v->leaf_first[leaf + 1]; k++) {
            int qi = v->leaf_vp[k];
            if (qi == pi || bit_get(flood, qi))
                continue;
            if (!bit_get(th->tested, qi)) {
                bit_set(th->tested, qi);
                if (vis__front(v, p, &v->vp[qi]))
                    bit_set(th->passed, qi);
                else
                    th->passed[qi >> 6] &= ~(1ull << (qi & 63));
            }
            if (!bit_get(th->passed, qi))
                continue;
            bit_set(flood, qi);
            n++;
            /* Each portal is pushed once (its bit guards it), so the stack
             * never holds more than nvp leaves. */
            assert(sp < v->nvp + 1);
            th->stack[sp++] = v->vp[qi].to;
        }
    }
    v->vp[pi].nflood = n;
    vis__progress(v, thread);
}

/* ---- flow ------------------------------------------------------------------ */

typedef struct vstack {
    const winding_t *source;
    const winding_t *pass;  /* NULL before the first portal beyond the source */
    plane_t pass_plane;     /* plane of the last portal passed */
    const uint64_t *might;
} vstack_t;

static uint64_t *vis__might(vis_t *v, vthread_t *th, int depth)
{
    if (depth >= th->ndepth) {
        int n = RB_MAX(depth + 1, th->ndepth * 2);
        th->might = rb_realloc(th->might, (size_t)n * sizeof *th->might);
        th->sep = rb_realloc(th->sep, (size_t)n * sizeof *th->sep);
        th->fmight = rb_realloc(th->fmight, (size_t)n * sizeof *th->fmight);
        for (int i = th->ndepth; i < n; i++) {
            th->might[i] = rb_malloc((size_t)v->words * sizeof(uint64_t));
            th->fmight[i] = rb_malloc((size_t)v->words * sizeof(uint64_t));
            th->sep[i] = rb_calloc(1, sizeof *th->sep[i]);
        }
        th->ndepth = n;
    }
    return th->might[depth];
}

/* d[j] = plane_dist(s, (x[j], y[j], z[j])), the same operations in the
 * same order (so the same bits), over arrays the compiler may vectorise. */
static void vis__dists(plane_t s, const double *restrict x, const double *restrict y, const double *restrict z,
                       double *restrict d, int n)
{
    int j = 0;
    for (; j + 2 <= n; j += 2) { /* in pairs, which -O2's block vectoriser packs */
        d[j] = s.n.x * x[j] + s.n.y * y[j] + s.n.z * z[j] - s.d;
        d[j + 1] = s.n.x * x[j + 1] + s.n.y * y[j + 1] + s.n.z * z[j + 1] - s.d;
    }
    for (; j < n; j++)
        d[j] = s.n.x * x[j] + s.n.y * y[j] + s.n.z * z[j] - s.d;
}

static void vis__flow(vis_t *v, vthread_t *th, const vportal_t *src, uint64_t *seen, int leaf,
                      int depth, const vstack_t *prev)
{
    /* A flow past its bound unwinds; its portal keeps the base pass's
     * (conservative) set. Counted in frames, so the result does not
     * depend on time or on the schedule. */
    if (th->over || ++th->steps > v->max_steps || (v->cancel && *v->cancel)) {
        th->over = 1;
        return;
    }
    uint64_t *might = vis__might(v, th, depth);
    const uint64_t *pm = prev->might;
    /* Anything to do here? A candidate portal leaving this leaf. */
    int any = 0;
    for (int k = v->leaf_first[leaf]; k < v->leaf_first[leaf + 1] && !any; k++)
        any = bit_get(pm, v->leaf_vp[k]);
    if (!any)
        return;
    /* The separators of prev's source and pass serve every portal that
     * does not cut the source: computed once per frame. */
    vsep_t *sep = th->sep[depth]; /* stable: the array holds pointers */
    sep->valid = 0;
    if (prev->pass) {
        sep->n = 0;
        vis__separators(v, prev->source, prev->pass, 0, sep, NULL);
        vis__separators(v, prev->pass, prev->source, 1, sep, NULL);
        sep->valid = 1;
        /* Prune the candidates: a portal entirely behind a separator (by
         * more than the margin) cannot be seen through this pass nor any
         * pass beyond it, since those lines are a subset of these. */
        if (sep->n) {
            /* A candidate goes if some separator has it wholly behind:
             * the same set whatever order the separators are tried in, so
             * they are taken one at a time over the candidates still
             * kept, their centres in arrays (the distances are the same
             * operations as plane_dist's, so the same bits). */
            uint64_t *fm = th->fmight[depth];
            int nc = 0, nvp = v->nvp;
            int *cand = th->cand;
            double *cx = th->cd, *cy = cx + nvp, *cz = cy + nvp, *cr = cz + nvp, *dd = cr + nvp;
            for (int w = 0; w < v->words; w++) {
                fm[w] = pm[w];
                for (uint64_t x = pm[w]; x; x &= x - 1) {
                    int q = w * 64 + __builtin_ctzll(x);
                    const vportal_t *vq = &v->vp[q];
                    cand[nc] = q;
                    cx[nc] = vq->center.x, cy[nc] = vq->center.y, cz[nc] = vq->center.z, cr[nc] = vq->radius;
                    nc++;
                }
            }
            double m = -v->margin;
            for (int i = 0; i < sep->n && nc; i++) {
                plane_t s = sep->pl[i];
                vis__dists(s, cx, cy, cz, dd, nc);
                int kept = 0;
                for (int j = 0; j < nc; j++) {
                    int q = cand[j], drop;
                    if (dd[j] + cr[j] < m) {
                        drop = 1;
                    } else if (dd[j] - cr[j] > m) {
                        drop = 0;
                    } else {
                        const winding_t *wq = v->vp[q].w;
                        int k;
                        for (k = 0; k < wq->n; k++)
                            if (plane_dist(s, wq->p[k]) >= m)
                                break;
                        drop = k == wq->n;
                    }
                    if (drop) {
                        fm[q >> 6] &= ~(1ull << (q & 63));
                    } else {
                        cand[kept] = q;
                        cx[kept] = cx[j], cy[kept] = cy[j], cz[kept] = cz[j], cr[kept] = cr[j];
                        kept++;
                    }
                }
                nc = kept;
            }
            pm = fm;
        }
    }
    /* Little left to find (pvs.h, PVS_FEW): the few candidates not yet
     * seen are taken as seen, a superset of what the chain would find. */
    if (v->few > 0) {
        int unseen = 0;
        for (int w = 0; w < v->words && unseen <= v->few; w++)
            unseen += __builtin_popcountll(pm[w] & ~seen[w]);
        if (unseen <= v->few) {
            for (int w = 0; w < v->words; w++)
                seen[w] |= pm[w];
            return;
        }
    }
    for (int k = v->leaf_first[leaf]; k < v->leaf_first[leaf + 1]; k++) {
        int pi = v->leaf_vp[k];
        if (!bit_get(pm, pi))
            continue;
        /* What p itself sees, if final (an earlier wave), bounds what
         * can be seen through it; else what it might see. */
        const uint64_t *pf = (v->vp[pi].wave < v->cur_wave ? v->seen : v->flood) + (size_t)pi * v->words;
        uint64_t more = 0;
        for (int w = 0; w < v->words; w++) {
            might[w] = pm[w] & pf[w];
            more |= might[w] & ~seen[w];
        }
        /* Everything p could lead to is already seen, and p itself. */
        if (!more && bit_get(seen, pi))
            continue;
        const vportal_t *p = &v->vp[pi];
        int cut, scut;
        winding_t *target = vis__clip_new(p->w, src->pl, v->margin, v->tau, 0, &cut);
        if (!target)
            continue;
        /* The source behind p (shared with prev when nothing is cut). */
        winding_t *source = vis__clip_new(prev->source, plane_flip(p->pl), v->margin, v->tau, 1, &scut);
        if (!source) {
            winding_free(target);
            continue;
        }
        if (prev->pass) {
            target = vis__clip(target, prev->pass_plane, v->margin, v->tau);
            if (target)
                target = vis__separate(v, source, prev->pass, target, scut ? NULL : sep);
            if (!target) {
                if (scut)
                    winding_free(source);
                continue;
            }
        }
        bit_set(seen, pi);
        /* Beyond p lies nothing unseen: marking p was all there was. */
        if (more) {
            vstack_t next = {source, target, p->pl, might};
            vis__flow(v, th, src, seen, p->to, depth + 1, &next);
        }
        if (scut)
            winding_free(source);
        winding_free(target);
    }
}

static void vis__flow_one(void *ud, int index, int thread)
{
    vis_t *v = ud;
    int pi = v->order[v->chunk_first + index];
    const vportal_t *src = &v->vp[pi];
    uint64_t *seen = v->seen + (size_t)pi * v->words;
    vstack_t first = {src->w, NULL, src->pl, v->flood + (size_t)pi * v->words};
    vthread_t *th = &v->th[thread];
    th->steps = 0;
    th->over = 0;
    vis__flow(v, th, src, seen, src->to, 0, &first);
    atomic_fetch_add(&v->total_steps, th->steps);
    if (th->over) {
        /* what the base pass found it might see: a superset of what it sees */
        memcpy(seen, v->flood + (size_t)pi * v->words, (size_t)v->words * sizeof *seen);
        atomic_fetch_add(&v->capped, 1);
    } else {
        long long m = atomic_load(&v->most_steps);
        while (th->steps > m && !atomic_compare_exchange_weak(&v->most_steps, &m, th->steps))
            ;
    }
    vis__progress(v, thread);
}

/* qsort has no user pointer in C11: sort (key, index) pairs instead. */
typedef struct vkey {
    int key, index;
} vkey_t;

static int vis__cmp_key(const void *a, const void *b)
{
    const vkey_t *x = a, *y = b;
    if (x->key != y->key)
        return x->key > y->key ? -1 : 1;
    return x->index < y->index ? -1 : x->index > y->index;
}

/* ---- setup ----------------------------------------------------------------- */

static void vis__add(vis_t *v, const winding_t *w, plane_t pl, int from, int to, int reverse)
{
    vportal_t *p = &v->vp[v->nvp++];
    p->w = reverse ? winding_reverse(w) : winding_copy(w);
    p->pl = pl;
    p->from = from;
    p->to = to;
    p->center = winding_centroid(p->w);
    double r = 0;
    for (int i = 0; i < p->w->n; i++)
        r = fmax(r, v3_dist(p->center, p->w->p[i]));
    p->radius = r * (1 + 1e-9);
    p->nflood = 0;
}

static void vis__setup(vis_t *v, const bsp_t *b, const portal_set_t *ps)
{
    v->b = b;
    v->vp = rb_malloc((size_t)(2 * ps->n + 1) * sizeof *v->vp);
    v->nvp = 0;
    for (int i = 0; i < ps->n; i++) {
        const portal_t *p = &ps->p[i];
        if (!p->open || p->leaf[0] < 0 || p->leaf[1] < 0)
            continue;
        if (b->leaves[p->leaf[0]].solid || b->leaves[p->leaf[1]].solid)
            continue;
        /* p->plane points from leaf[1] into leaf[0]. */
        vis__add(v, p->w, p->plane, p->leaf[1], p->leaf[0], 0);
        vis__add(v, p->w, plane_flip(p->plane), p->leaf[0], p->leaf[1], 1);
    }
    v->leaf_first = rb_calloc((size_t)b->nleaves + 1, sizeof *v->leaf_first);
    for (int i = 0; i < v->nvp; i++)
        v->leaf_first[v->vp[i].from + 1]++;
    for (int l = 0; l < b->nleaves; l++)
        v->leaf_first[l + 1] += v->leaf_first[l];
    v->leaf_vp = rb_malloc((size_t)(v->nvp + 1) * sizeof *v->leaf_vp);
    int *fill = rb_malloc((size_t)b->nleaves * sizeof *fill);
    memcpy(fill, v->leaf_first, (size_t)b->nleaves * sizeof *fill);
    for (int i = 0; i < v->nvp; i++)
        v->leaf_vp[fill[v->vp[i].from]++] = i;
    free(fill);
    v->words = (v->nvp + 63) / 64;
    if (v->words == 0)
        v->words = 1;
    v->flood = rb_calloc((size_t)v->nvp * v->words + 1, sizeof *v->flood);
    v->seen = rb_calloc((size_t)v->nvp * v->words + 1, sizeof *v->seen);
    v->margin = b->eps;
    v->tau = b->eps * 1e-3;
}

static void vis__free(vis_t *v, int nthreads)
{
    for (int i = 0; i < v->nvp; i++)
        winding_free(v->vp[i].w);
    free(v->vp);
    free(v->leaf_first);
    free(v->leaf_vp);
    free(v->flood);
    free(v->seen);
    free(v->order);
    free(v->wave_first);
    if (v->th)
        for (int t = 0; t < nthreads; t++) {
            for (int d = 0; d < v->th[t].ndepth; d++) {
                free(v->th[t].might[d]);
                free(v->th[t].fmight[d]);
                free(v->th[t].sep[d]->pl);
                free(v->th[t].sep[d]);
            }
            free(v->th[t].might);
            free(v->th[t].fmight);
            free(v->th[t].sep);
            free(v->th[t].stack);
            free(v->th[t].tested);
            free(v->th[t].cand);
            free(v->th[t].cd);
            free(v->th[t].passed);
        }
    free(v->th);
}

/* ---- rows ------------------------------------------------------------------ */

size_t pvs_compress_row(const uint8_t *row, int row_bytes, uint8_t *out)
{
    size_t o = 0;
    for (int j = 0; j < row_bytes; j++) {
        out[o++] = row[j];
        if (row[j])
            continue;
        int rep = 1;
        while (j + 1 < row_bytes && !row[j + 1] && rep < 255) {
            rep++;
            j++;
        }
        out[o++] = (uint8_t)rep;
    }
    return o;
}

int pvs_decompress_row(const uint8_t *in, size_t in_len, uint8_t *row, int row_bytes)
{
    size_t i = 0;
    int o = 0;
    int rc = 0;
    while (o < row_bytes) {
        if (i >= in_len) {
            rc = RB_EPARSE;
            break;
        }
        uint8_t c = in[i++];
        if (c) {
            row[o++] = c;
            continue;
        }
        if (i >= in_len) {
            rc = RB_EPARSE;
            break;
        }
        int rep = in[i++];
        if (rep == 0 || rep > row_bytes - o) {
            rc = RB_EPARSE;
            break;
        }
        memset(row + o, 0, (size_t)rep);
        o += rep;
    }
    if (rc && o < row_bytes)
        memset(row + o, 0, (size_t)(row_bytes - o));
    return rc;
}

void pvs_row(const pvs_t *v, int leaf, uint8_t *row)
{
    assert(leaf >= 0 && leaf < v->nleaves);
    int rc = pvs_decompress_row(v->data + v->row_offset[leaf],
                                v->row_offset[leaf + 1] - v->row_offset[leaf], row, v->row_bytes);
    assert(rc == 0);
    (void)rc;
}

int pvs_visible(const pvs_t *v, int a, int b)
{
    if (a < 0 || b < 0 || a >= v->nleaves || b >= v->nleaves)
        return 0;
    uint8_t stack[512], *row = v->row_bytes <= 512 ? stack : rb_malloc((size_t)v->row_bytes);
    pvs_row(v, a, row);
    int r = (row[b >> 3] >> (b & 7)) & 1;
    if (row != stack)
        free(row);
    return r;
}

double pvs_density(const pvs_t *v, const bsp_t *b)
{
    int empty = 0;
    for (int l = 0; l < b->nleaves; l++)
        empty += !b->leaves[l].solid;
    return empty ? (double)v->visible_pairs / empty : 0;
}

size_t pvs_memory(const pvs_t *v)
{
    if (!v)
        return 0;
    return sizeof *v + v->row_offset[v->nleaves] + (size_t)(v->nleaves + 1) * sizeof *v->row_offset;
}

void pvs_free(pvs_t *v)
{
    if (!v)
        return;
    free(v->data);
    free(v->row_offset);
    free(v);
}

/* ---- build ----------------------------------------------------------------- */

/* The PVS of matrix m (nleaves rows of row_bytes, bit c of row a: a
 * sees c), made symmetric, solid leaves' rows emptied, rows compressed. */
static pvs_t *pvs__from_matrix(const bsp_t *b, uint8_t *m)
{
    int nl = b->nleaves, rb = (nl + 7) / 8;
    for (int a = 0; a < nl; a++) {
        const uint8_t *row = m + (size_t)a * rb;
        for (int j = 0; j < rb; j++)
            for (unsigned x = row[j]; x; x &= x - 1) {
                int c = j * 8 + __builtin_ctz(x);
                m[(size_t)c * rb + (a >> 3)] |= (uint8_t)(1u << (a & 7));
            }
    }

    pvs_t *pv = rb_calloc(1, sizeof *pv);
    pv->nleaves = nl;
    pv->row_bytes = rb;
    pv->row_offset = rb_malloc((size_t)(nl + 1) * sizeof *pv->row_offset);
    size_t cap = 1024, len = 0;
    pv->data = rb_malloc(cap);
    uint8_t *tmp = rb_malloc((size_t)2 * rb + 2);
    for (int l = 0; l < nl; l++) {
        uint8_t *row = m + (size_t)l * rb;
        if (b->leaves[l].solid)
            memset(row, 0, (size_t)rb);
        for (int j = 0; j < rb; j++)
            pv->visible_pairs += __builtin_popcount(row[j]);
        size_t n = pvs_compress_row(row, rb, tmp);
        while (len + n > cap)
            cap *= 2;
        pv->data = rb_realloc(pv->data, cap);
        memcpy(pv->data + len, tmp, n);
        pv->row_offset[l] = len;
        len += n;
    }
    pv->row_offset[nl] = len;
    free(tmp);
    return pv;
}

pvs_t *pvs_from_rows(const bsp_t *b, int (*row)(void *ud, int leaf, uint8_t *bits, int row_bytes), void *ud,
                     rb_err_t *err)
{
    double t0 = rb_now();
    int nl = b->nleaves, rb = (nl + 7) / 8;
    uint8_t *m = rb_calloc((size_t)nl * rb, 1);
    for (int l = 0; l < nl; l++) {
        if (b->leaves[l].solid)
            continue;
        uint8_t *r = m + (size_t)l * rb;
        if (row(ud, l, r, rb) < 0) {
            free(m);
            rb_err_set(err, RB_EPARSE, "pvs: the given row of leaf %d is malformed", l);
            return NULL;
        }
        r[l >> 3] |= (uint8_t)(1u << (l & 7)); /* a leaf sees itself */
    }
    pvs_t *pv = pvs__from_matrix(b, m);
    free(m);
    pv->build_s = rb_now() - t0;
    return pv;
}

pvs_t *pvs_build(const bsp_t *b, const portal_set_t *ps, const pvs_opts_t *opts, rb_err_t *err)
{
    if (!b || !ps || ps->nleaves != b->nleaves) {
        rb_err_set(err, RB_EINVAL, "pvs_build: portals do not belong to this tree");
        return NULL;
    }
    double t0 = rb_now();
    int nthreads = threads_count(opts ? opts->threads : 0);
    /* The memory the flow would take, before any of it is allocated. */
    long long ndir = 0;
    for (int i = 0; i < ps->n; i++) {
        const portal_t *p = &ps->p[i];
        ndir += 2 * (p->open && p->leaf[0] >= 0 && p->leaf[1] >= 0 && !b->leaves[p->leaf[0]].solid &&
                     !b->leaves[p->leaf[1]].solid);
    }
    /* The base pass alone is quadratic in the directed portals (4.3e9
     * tests, 140 s, for a soup of 500 triangles cut into 65,852): past
     * PVS_MAX_BASE_WORK there is no PVS to compute that would pay, and the
     * caller bakes as with --no-pvs (bake.c does, with a warning). */
    if ((double)ndir * (double)ndir > PVS_MAX_BASE_WORK) {
        rb_err_set(err, RB_EEMPTY,
                   "pvs: %lld directed portals, whose base pass alone would take %.3g tests (bound %.3g): "
                   "every leaf sees every leaf, as with --no-pvs (the scene is cut into very many cells: "
                   "intersecting polygons?)",
                   ndir, (double)ndir * (double)ndir, PVS_MAX_BASE_WORK);
        return NULL;
    }
    unsigned long long cap = opts && opts->max_bytes ? opts->max_bytes : PVS_MAX_BYTES;
    double need = 2.0 * (double)ndir * (double)((ndir + 63) / 64) * 8 + (double)b->nleaves * ((b->nleaves + 7) / 8);
    if (need > (double)cap) {
        rb_err_set(err, RB_ELIMIT,
                   "pvs: %d leaves and %lld directed portals would need %.3g GB for the portal flow (limit %.3g GB, or "
                   "what the preparation's memory budget has left): "
                   "the scene is cut into too many cells (intersecting polygons?); --no-pvs bakes without a PVS",
                   b->nleaves, ndir, need / 1e9, (double)cap / 1e9);
        return NULL;
    }
    vis_t v;
    memset(&v, 0, sizeof v);
    vis__setup(&v, b, ps);
    v.progress = opts ? opts->progress : NULL;
    v.progress_ud = opts ? opts->progress_ud : NULL;
    v.max_steps = opts && opts->max_flow_steps > 0 ? opts->max_flow_steps : RB_MAX(1, PVS_MAX_FLOW_WORK / v.words);
    v.cancel = opts ? opts->cancel : NULL;
    v.few = !opts || opts->few == 0 ? (v.nvp >= PVS_FEW_PORTALS ? PVS_FEW : 0) : RB_MAX(opts->few, 0);
    atomic_init(&v.capped, 0);
    atomic_init(&v.most_steps, 0);
    atomic_init(&v.total_steps, 0);
    v.total = 2 * v.nvp;
    v.last_pct = -1;
    atomic_init(&v.done, 0);
    v.th = rb_calloc((size_t)nthreads, sizeof *v.th);
    for (int t = 0; t < nthreads; t++) {
        v.th[t].stack = rb_malloc((size_t)(v.nvp + 2) * sizeof *v.th[t].stack);
        v.th[t].tested = rb_calloc((size_t)v.words, sizeof(uint64_t));
        v.th[t].cand = rb_malloc((size_t)(v.nvp + 1) * sizeof *v.th[t].cand);
        v.th[t].cd = rb_malloc((size_t)(v.nvp + 1) * 5 * sizeof *v.th[t].cd);
        v.th[t].passed = rb_calloc((size_t)v.words, sizeof(uint64_t));
    }

    /* Base pass, then the flow in waves of growing candidate sets (as vis
     * sorts its portals): a portal of a later wave may use the final
     * results of the earlier ones to bound what is seen through them,
     * which prunes most of the recursion. The waves are fixed before the
     * flow starts, so the result does not depend on the schedule. Within a
     * wave the largest go first, so that they do not end up last. */
    threads_run(v.nvp, nthreads, vis__base, &v);
    vkey_t *keys = rb_malloc((size_t)(v.nvp + 1) * sizeof *keys);
    for (int i = 0; i < v.nvp; i++)
        keys[i] = (vkey_t){v.vp[i].nflood, i};
    qsort(keys, (size_t)v.nvp, sizeof *keys, vis__cmp_key); /* descending */
    v.nwaves = RB_MAX(1, RB_MIN(PVS_WAVES, v.nvp));
    v.order = rb_malloc((size_t)(v.nvp + 1) * sizeof *v.order);
    v.wave_first = rb_malloc((size_t)(v.nwaves + 1) * sizeof *v.wave_first);
    /* Wave w holds ranks [n*w/W, n*(w+1)/W) of the ascending order. */
    int o = 0;
    for (int w = 0; w < v.nwaves; w++) {
        int lo = (int)((long long)v.nvp * w / v.nwaves), hi = (int)((long long)v.nvp * (w + 1) / v.nwaves);
        v.wave_first[w] = o;
        /* ascending ranks lo..hi-1 are descending positions nvp-hi..nvp-lo-1 */
        for (int k = v.nvp - hi; k < v.nvp - lo; k++) {
            v.vp[keys[k].index].wave = w;
            v.order[o++] = keys[k].index;
        }
    }
    v.wave_first[v.nwaves] = o;
    free(keys);
    long long budget = opts && opts->flow_budget > 0 ? opts->flow_budget : RB_MAX(1, PVS_FLOW_BUDGET / v.words);
    for (v.cur_wave = 0; v.cur_wave < v.nwaves; v.cur_wave++)
        for (int k = v.wave_first[v.cur_wave], n; k < v.wave_first[v.cur_wave + 1]; k += n) {
            /* A chunk holds as many sources as the budget left has room
             * for, each flow taking at most max_steps + 1 frames, and at
             * least PVS_CHUNK: so it passes the budget by no more than
             * PVS_CHUNK flows, as fixed chunks did, with fewer barriers,
             * at each of which one long flow holds up the threads (E1M1:
             * 3.0 to 2.8 s on 2 cores). The frames so far are the same on
             * any machine, and so are the chunks. */
            long long used = atomic_load(&v.total_steps);
            long long room = used < budget ? (budget - used) / (v.max_steps + 1) : 0;
            n = (int)RB_MIN((long long)(v.wave_first[v.cur_wave + 1] - k), RB_MAX((long long)PVS_CHUNK, room));
            if (atomic_load(&v.total_steps) >= budget || (v.cancel && *v.cancel)) {
                /* over the budget: the rest keep their base results */
                for (int i = 0; i < n; i++) {
                    int pi = v.order[k + i];
                    memcpy(v.seen + (size_t)pi * v.words, v.flood + (size_t)pi * v.words,
                           (size_t)v.words * sizeof *v.seen);
                }
                atomic_fetch_add(&v.capped, n);
                continue;
            }
            v.chunk_first = k;
            threads_run(n, nthreads, vis__flow_one, &v);
        }

    /* Leaf rows: the leaf, the leaves behind its portals, and every leaf
     * behind a portal its portals' flows reached; then made symmetric. */
    int nl = b->nleaves, rb = (nl + 7) / 8;
    uint8_t *m = rb_calloc((size_t)nl * rb, 1);
    for (int l = 0; l < nl; l++) {
        if (b->leaves[l].solid)
            continue;
        uint8_t *row = m + (size_t)l * rb;
        row[l >> 3] |= (uint8_t)(1u << (l & 7));
        for (int k = v.leaf_first[l]; k < v.leaf_first[l + 1]; k++) {
            int pi = v.leaf_vp[k];
            int to = v.vp[pi].to;
            row[to >> 3] |= (uint8_t)(1u << (to & 7));
            const uint64_t *s = v.seen + (size_t)pi * v.words;
            for (int w = 0; w < v.words; w++)
                for (uint64_t x = s[w]; x; x &= x - 1) {
                    int q = w * 64 + __builtin_ctzll(x);
                    int t = v.vp[q].to;
                    row[t >> 3] |= (uint8_t)(1u << (t & 7));
                }
        }
    }
    if (v.cancel && *v.cancel) {
        free(m);
        vis__free(&v, nthreads);
        rb_err_set(err, RB_ECANCEL, "pvs: cancelled");
        return NULL;
    }
    pvs_t *pv = pvs__from_matrix(b, m);
    free(m);
    pv->capped_portals = atomic_load(&v.capped);
    pv->flow_portals = v.nvp;
    pv->most_flow_steps = atomic_load(&v.most_steps);
    pv->flow_steps = atomic_load(&v.total_steps);
    vis__free(&v, nthreads);
    if (opts && opts->progress)
        opts->progress(opts->progress_ud, v.total, v.total);
    pv->build_s = rb_now() - t0;
    return pv;
}
