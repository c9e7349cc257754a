/*
 * trace.c - segment occlusion and first hit (trace.h): backend dispatch,
 * the BSP walk and the brute-force reference. The Embree backend lives in
 * trace_embree.c; the struct both share is in trace_impl.h.
 *
 * Workload: every form factor of the radiosity solve asks one occlusion
 * question, so the walk is written for that: an iterative front-to-back
 * descent with an explicit stack on the C stack, reading one flat array of
 * 48-byte nodes, allocating nothing.
 *
 * The walk. A polygon fragment only ever lies on a node's plane, so a
 * segment can only hit the faces of the nodes whose planes it crosses, at
 * the crossing point. At a node the walk holds a sub-interval [t0, t1] of
 * the segment a + t (b - a). Points within `slab` of the plane count as
 * both sides' neighbours: the front child gets the part of [t0, t1] whose
 * distance is >= -slab, the back child the part <= +slab, so a crossing
 * that lands just beside a splitting plane is still seen by the subtree
 * holding the fragment (fragments stick out of their cell by a few eps,
 * see TRACE_SLAB_EPS). Whenever the interval reaches the slab, the node's
 * faces are tested, each against its own polygon's plane with exactly the
 * brute force's arithmetic (trace__cross, then the edge functions), so a
 * walk can only differ from the reference where a fragment's edge and its
 * polygon's edge disagree by rounding. Testing a face too many can never
 * give a wrong answer, only a face too few could. A segment lying in a
 * polygon's plane (both ends within eps) is not blocked by that polygon,
 * in every backend.
 *
 * Occlusion stops at the first face hit, testing a node's faces before
 * either side. First hit goes near side, the node's faces, far side (the
 * faces ride on the far side's stack entry); the slab makes near and far
 * overlap slightly, so a hit prunes later intervals instead of ending the
 * walk.
 *
 * Open segments: a hit within eps (world units) of either end point does
 * not count, i.e. only t in (eps/len, 1 - eps/len) is a hit.
 *
 * Limits: the tree may be at most BSP_MAX_DEPTH deep (trace_new checks),
 * which bounds the stack (one entry per level, 32 bytes); a face may have
 * at most 2^30 - 1 edges.
 */
#include "trace.h"
#include "trace_impl.h"

#include <assert.h>
#include <stdlib.h>
#include <string.h>

/* Half-width of a node plane's two-sided band, in eps. A face may stick out
 * of its node's cell: bsp.c does not cut a polygon that crosses a plane by
 * less than 4 eps (it goes whole to its larger side), splits snap points
 * within eps onto the plane, and a face on a node may belong to a coplanar
 * neighbour's plane up to 4 eps away. 6 covers all of that with a margin;
 * a wider band costs a few node visits, never a wrong answer. */
#define TRACE_SLAB_EPS 6.0

/* ---- backends ------------------------------------------------------------ */

static const char *const trace__names[] = {"bsp", "embree", "brute"};

const char *trace_backend_name(trace_backend_t be)
{
    if ((unsigned)be < RB_COUNTOF(trace__names))
        return trace__names[be];
    return "?";
}

int trace_available(trace_backend_t be)
{
    switch (be) {
    case TRACE_BSP:
    case TRACE_BRUTE:
        return 1;
    case TRACE_EMBREE:
        return trace__embree_available();
    }
    return 0;
}

trace_backend_t trace_default_backend(void)
{
    return trace_available(TRACE_EMBREE) ? TRACE_EMBREE : TRACE_BSP;
}

int trace_parse_backend(const char *s, trace_backend_t *out, rb_err_t *err)
{
    for (int i = 0; i < (int)RB_COUNTOF(trace__names); i++)
        if (s && !strcmp(s, trace__names[i])) {
            *out = (trace_backend_t)i;
            return 0;
        }
    return rb_err_set(err, RB_EINVAL, "unknown trace backend '%s' (choose bsp, embree or brute)",
                      s ? s : "(null)");
}

/* ---- building ------------------------------------------------------------ */

static int trace__dominant_axis(vec3_t n)
{
    double x = fabs(n.x), y = fabs(n.y), z = fabs(n.z);
    if (x >= y && x >= z)
        return 0;
    return y >= z ? 1 : 2;
}

/* Edge equations of winding w on the plane with unit normal n, dominant
 * axis k, appended to t->edges. Returns the number of edges written. */
static int trace__add_edges(tracer_t *t, int *cap, const winding_t *w, vec3_t n, int k)
{
    int u = (k + 1) % 3, v = (k + 2) % 3;
    double nk = v3_comp(n, k), nu = v3_comp(n, u), nv = v3_comp(n, v);
    /* Orientation from the winding itself, whichever way it was wound. */
    double s = v3_dot(winding_normal(w), n) < 0 ? -1 : 1;
    int added = 0;
    for (int i = 0; i < w->n; i++) {
        vec3_t p = w->p[i], q = w->p[(i + 1) % w->n];
        vec3_t in = v3_scale(v3_cross(n, v3_sub(q, p)), s);
        double l = v3_len(in);
        if (!(l > 0))
            continue;
        in = v3_scale(in, 1 / l);
        /* in . (x - p) restricted to the plane, where the dropped
         * coordinate is x_k = (d - nu x_u - nv x_v) / nk. */
        double iu = v3_comp(in, u), iv = v3_comp(in, v), ik = v3_comp(in, k);
        trace__edge_t e;
        e.a = iu - ik * nu / nk;
        e.b = iv - ik * nv / nk;
        e.c = -(e.a * v3_comp(p, u) + e.b * v3_comp(p, v));
        rb_grow(&t->edges, cap, t->nedges + 1, sizeof *t->edges);
        t->edges[t->nedges++] = e;
        added++;
    }
    return added;
}

/* Copy the tree into the walk's layout, renumbering nodes in depth-first
 * order (front child first) so that a descent reads nearby memory. */
static int trace__build_bsp(tracer_t *t, rb_err_t *err)
{
    const bsp_t *b = t->b;
    t->nnodes = b->nnodes;
    t->nodes = rb_calloc((size_t)RB_MAX(b->nnodes, 1), sizeof *t->nodes);
    t->faces = rb_calloc((size_t)RB_MAX(b->nfaces, 1), sizeof *t->faces);
    int cap_edges = 0;
    if (b->root < 0) {
        t->root = b->root;
        return 0;
    }
    int *newid = rb_malloc((size_t)b->nnodes * sizeof *newid);
    for (int i = 0; i < b->nnodes; i++)
        newid[i] = -1;
    /* Depth-first over (old node, depth); each push is one child. */
    typedef struct {
        int node, depth;
    } item_t;
    item_t *stack = rb_malloc((size_t)(b->nnodes + 1) * sizeof *stack);
    int sp = 0, next = 0;
    stack[sp++] = (item_t){b->root, 1};
    while (sp) {
        item_t it = stack[--sp];
        if (it.depth > BSP_MAX_DEPTH) {
            free(newid);
            free(stack);
            return rb_err_set(err, RB_ELIMIT, "trace: BSP deeper than %d", BSP_MAX_DEPTH);
        }
        if (newid[it.node] >= 0) {
            free(newid);
            free(stack);
            return rb_err_set(err, RB_EINVAL, "trace: BSP node %d reached twice", it.node);
        }
        newid[it.node] = next++;
        const bsp_node_t *bn = &b->nodes[it.node];
        for (int side = 1; side >= 0; side--)
            if (bn->child[side] >= 0)
                stack[sp++] = (item_t){bn->child[side], it.depth + 1};
    }
    free(stack);
    for (int i = 0; i < b->nnodes; i++) {
        if (newid[i] < 0)
            continue; /* unreachable from the root */
        const bsp_node_t *bn = &b->nodes[i];
        trace__node_t *nd = &t->nodes[newid[i]];
        plane_t pl = b->planes[bn->plane];
        nd->n[0] = pl.n.x;
        nd->n[1] = pl.n.y;
        nd->n[2] = pl.n.z;
        nd->d = pl.d;
        for (int side = 0; side < 2; side++) {
            int c = bn->child[side];
            nd->child[side] = c >= 0 ? newid[c] : c;
        }
        nd->first_face = t->nfaces;
        for (int j = 0; j < bn->nfaces; j++) {
            const bsp_face_t *bf = &b->faces[bn->first_face + j];
            if (!bf->w || bf->w->n < 3)
                continue;
            plane_t fp = t->s->polys[bf->poly].plane;
            int k = trace__dominant_axis(fp.n);
            trace__face_t *f = &t->faces[t->nfaces];
            f->n[0] = fp.n.x;
            f->n[1] = fp.n.y;
            f->n[2] = fp.n.z;
            f->d = fp.d;
            f->poly = bf->poly;
            f->axis = (unsigned)k;
            f->first_edge = t->nedges;
            f->nedges = (unsigned)trace__add_edges(t, &cap_edges, bf->w, fp.n, k);
            t->nfaces++;
        }
        nd->nfaces = t->nfaces - nd->first_face;
    }
    t->root = newid[b->root];
    free(newid);
    return 0;
}

static void trace__build_brute(tracer_t *t)
{
    const scene_t *s = t->s;
    int cap = 0;
    t->nbpolys = s->npolys;
    t->bpolys = rb_calloc((size_t)RB_MAX(s->npolys, 1), sizeof *t->bpolys);
    for (int i = 0; i < s->npolys; i++) {
        const scene_poly_t *sp = &s->polys[i];
        const vec3_t *p = &s->verts[sp->first];
        trace__bpoly_t *bp = &t->bpolys[i];
        bp->pl = sp->plane;
        bp->first_edge = t->nbedges;
        for (int j = 0; j < sp->n; j++) {
            vec3_t in = v3_cross(sp->plane.n, v3_sub(p[(j + 1) % sp->n], p[j]));
            double l = v3_len(in);
            if (!(l > 0))
                continue;
            rb_grow(&t->bedges, &cap, t->nbedges + 1, sizeof *t->bedges);
            trace__bedge_t *e = &t->bedges[t->nbedges++];
            e->in = v3_scale(in, 1 / l);
            e->off = v3_dot(e->in, p[j]);
        }
        bp->nedges = t->nbedges - bp->first_edge;
    }
}

tracer_t *trace_new(const scene_t *s, const bsp_t *b, trace_backend_t be, rb_err_t *err)
{
    if (!s || s->npolys < 0) {
        rb_err_set(err, RB_EINVAL, "trace: no scene");
        return NULL;
    }
    if ((unsigned)be >= RB_COUNTOF(trace__names)) {
        rb_err_set(err, RB_EINVAL, "trace: unknown backend %d", (int)be);
        return NULL;
    }
    if (be == TRACE_BSP && !b) {
        rb_err_set(err, RB_EINVAL, "trace: the bsp backend needs a BSP tree");
        return NULL;
    }
    if (!trace_available(be)) {
        rb_err_set(err, RB_EINVAL, "trace: backend '%s' is not compiled in (build with libembree-dev 3 installed)",
                   trace_backend_name(be));
        return NULL;
    }
    tracer_t *t = rb_calloc(1, sizeof *t);
    t->be = be;
    t->s = s;
    t->b = b;
    t->eps = b ? b->eps : scene_epsilon(s);
    t->slab = TRACE_SLAB_EPS * t->eps;
    t->root = -1;
    int rc = 0;
    switch (be) {
    case TRACE_BSP:
        rc = trace__build_bsp(t, err);
        break;
    case TRACE_BRUTE:
        trace__build_brute(t);
        break;
    case TRACE_EMBREE:
        rc = trace__embree_new(t, err);
        break;
    }
    if (rc < 0) {
        trace_free(t);
        return NULL;
    }
    return t;
}

void trace_free(tracer_t *t)
{
    if (!t)
        return;
    if (t->emb)
        trace__embree_free(t);
    free(t->nodes);
    free(t->faces);
    free(t->edges);
    free(t->bpolys);
    free(t->bedges);
    free(t);
}

size_t trace_memory(const tracer_t *t)
{
    if (!t)
        return 0;
    size_t m = sizeof *t;
    m += (size_t)t->nnodes * sizeof *t->nodes + (size_t)t->nfaces * sizeof *t->faces;
    m += (size_t)t->nedges * sizeof *t->edges;
    m += (size_t)t->nbpolys * sizeof *t->bpolys + (size_t)t->nbedges * sizeof *t->bedges;
    if (t->emb)
        m += trace__embree_memory(t);
    return m;
}

/* ---- shared -------------------------------------------------------------- */

void trace__refine_hit(const tracer_t *t, vec3_t a, vec3_t b, int poly, trace_hit_t *hit)
{
    plane_t pl = t->s->polys[poly].plane;
    double da = plane_dist(pl, a), db = plane_dist(pl, b);
    hit->poly = poly;
    if (da != db) {
        double tt = da / (da - db);
        if (tt >= 0 && tt <= 1)
            hit->t = tt;
    }
    hit->point = v3_lerp(a, b, hit->t);
}

/* ---- brute force --------------------------------------------------------- */

/* t of the crossing of polygon i's plane, or -1 if the open segment does
 * not cross it inside the polygon. */
static double trace__brute_poly(const tracer_t *t, int i, vec3_t a, vec3_t b, double tmin, double tmax)
{
    const trace__bpoly_t *bp = &t->bpolys[i];
    double da = plane_dist(bp->pl, a), db = plane_dist(bp->pl, b);
    double tt = trace__cross(da, db, t->eps, tmin, tmax);
    if (tt < 0)
        return -1;
    vec3_t p = v3_lerp(a, b, tt);
    const trace__bedge_t *e = &t->bedges[bp->first_edge];
    for (int j = 0; j < bp->nedges; j++)
        if (v3_dot(e[j].in, p) - e[j].off < -t->eps)
            return -1;
    return tt;
}

static int trace__brute_occluded(const tracer_t *t, vec3_t a, vec3_t b)
{
    double len = v3_dist(a, b);
    if (!(len > 2 * t->eps))
        return 0;
    double tmin = t->eps / len, tmax = 1 - tmin;
    for (int i = 0; i < t->nbpolys; i++)
        if (trace__brute_poly(t, i, a, b, tmin, tmax) >= 0)
            return 1;
    return 0;
}

static int trace__brute_first_hit(const tracer_t *t, vec3_t a, vec3_t b, trace_hit_t *hit)
{
    double len = v3_dist(a, b);
    if (!(len > 2 * t->eps))
        return 0;
    double tmin = t->eps / len, tmax = 1 - tmin;
    double best = 2;
    int besti = -1;
    for (int i = 0; i < t->nbpolys; i++) {
        double tt = trace__brute_poly(t, i, a, b, tmin, tmax);
        if (tt >= 0 && tt < best) {
            best = tt;
            besti = i;
        }
    }
    if (besti < 0)
        return 0;
    hit->t = best;
    trace__refine_hit(t, a, b, besti, hit);
    return 1;
}

/* ---- BSP walk ------------------------------------------------------------ */

/* A far side waiting on the stack: subtree c over [t0, t1], and for the
 * first-hit walk the node whose faces are to be tested first (-1: none). */
typedef struct trace__span {
    int c;
    int fnode;
    double t0, t1;
} trace__span_t;

/* Does face f contain the crossing of the open segment a-b with its plane?
 * Returns that crossing's t, or -1. The arithmetic is the brute force's. */
static inline double trace__face_hit(const tracer_t *t, const trace__face_t *f, vec3_t a, vec3_t b,
                                     double tmin, double tmax)
{
    double da = f->n[0] * a.x + f->n[1] * a.y + f->n[2] * a.z - f->d;
    double db = f->n[0] * b.x + f->n[1] * b.y + f->n[2] * b.z - f->d;
    double tt = trace__cross(da, db, t->eps, tmin, tmax);
    if (tt < 0)
        return -1;
    double pu, pv;
    switch (f->axis) {
    case 0:
        pu = a.y + (b.y - a.y) * tt;
        pv = a.z + (b.z - a.z) * tt;
        break;
    case 1:
        pu = a.z + (b.z - a.z) * tt;
        pv = a.x + (b.x - a.x) * tt;
        break;
    default:
        pu = a.x + (b.x - a.x) * tt;
        pv = a.y + (b.y - a.y) * tt;
        break;
    }
    const trace__edge_t *e = &t->edges[f->first_edge];
    const double neps = -t->eps;
    for (unsigned j = 0; j < f->nedges; j++)
        if (e[j].a * pu + e[j].b * pv + e[j].c < neps)
            return -1;
    return tt;
}

/* Split [t0, t1] at node nd between near and far children (see the file
 * comment): the near child's code is returned with its interval in *n0, *n1,
 * the far child's in *far, *f0, *f1. da: distance of a; ds = db - da. */
static inline int trace__split(const trace__node_t *nd, double da, double ds, double slab, double t0,
                               double t1, double *n0, double *n1, int *far, double *f0, double *f1)
{
    if (ds > 0) { /* back to front */
        double tb = (slab - da) / ds, tf = (-slab - da) / ds;
        *n0 = t0;
        *n1 = RB_MIN(t1, tb);
        *far = nd->child[0];
        *f0 = RB_MAX(t0, tf);
        *f1 = t1;
        return nd->child[1];
    }
    if (ds < 0) { /* front to back */
        double tf = (-slab - da) / ds, tb = (slab - da) / ds;
        *n0 = t0;
        *n1 = RB_MIN(t1, tf);
        *far = nd->child[1];
        *f0 = RB_MAX(t0, tb);
        *f1 = t1;
        return nd->child[0];
    }
    /* parallel, inside the slab: both sides whole */
    *n0 = *f0 = t0;
    *n1 = *f1 = t1;
    *far = nd->child[1];
    return nd->child[0];
}

static int trace__bsp_occluded(const tracer_t *t, vec3_t a, vec3_t b)
{
    vec3_t ab = v3_sub(b, a);
    double len = v3_len(ab);
    const double eps = t->eps, slab = t->slab;
    if (!(len > 2 * eps))
        return 0;
    const double tmin = eps / len, tmax = 1 - tmin;
    const trace__node_t *nodes = t->nodes;
    trace__span_t stack[BSP_MAX_DEPTH];
    int sp = 0;
    int c = t->root;
    double t0 = tmin, t1 = tmax;
    for (;;) {
        while (c >= 0) {
            const trace__node_t *nd = &nodes[c];
            double da = nd->n[0] * a.x + nd->n[1] * a.y + nd->n[2] * a.z - nd->d;
            double db = nd->n[0] * b.x + nd->n[1] * b.y + nd->n[2] * b.z - nd->d;
            double ds = db - da;
            double d0 = da + t0 * ds, d1 = da + t1 * ds;
            if (d0 > slab && d1 > slab) {
                c = nd->child[0];
                continue;
            }
            if (d0 < -slab && d1 < -slab) {
                c = nd->child[1];
                continue;
            }
            /* The interval reaches the plane's slab. Order does not matter
             * for occlusion: the faces first. */
            const trace__face_t *f = &t->faces[nd->first_face];
            for (int i = 0; i < nd->nfaces; i++)
                if (trace__face_hit(t, &f[i], a, b, tmin, tmax) >= 0)
                    return 1;
            int far;
            double n0, n1, f0, f1;
            c = trace__split(nd, da, ds, slab, t0, t1, &n0, &n1, &far, &f0, &f1);
            if (far >= 0) {
                assert(sp < BSP_MAX_DEPTH);
                stack[sp].c = far;
                stack[sp].t0 = f0;
                stack[sp].t1 = f1;
                sp++;
            }
            t0 = n0;
            t1 = n1;
        }
        if (sp == 0)
            return 0;
        sp--;
        c = stack[sp].c;
        t0 = stack[sp].t0;
        t1 = stack[sp].t1;
    }
}

static int trace__bsp_first_hit(const tracer_t *t, vec3_t a, vec3_t b, trace_hit_t *hit)
{
    vec3_t ab = v3_sub(b, a);
    double len = v3_len(ab);
    const double eps = t->eps, slab = t->slab;
    if (!(len > 2 * eps))
        return 0;
    const double tmin = eps / len, tmax = 1 - tmin;
    const trace__node_t *nodes = t->nodes;
    trace__span_t stack[BSP_MAX_DEPTH];
    int sp = 0;
    int c = t->root;
    double t0 = tmin, t1 = tmax;
    /* Nearest hit so far (ties to the lower polygon index, as the brute
     * force). The slab makes near and far intervals overlap a little, so a
     * hit does not end the walk: it prunes every interval beyond it. */
    double best = 2;
    int bestpoly = -1;
    for (;;) {
        while (c >= 0 && t0 <= best) {
            const trace__node_t *nd = &nodes[c];
            double da = nd->n[0] * a.x + nd->n[1] * a.y + nd->n[2] * a.z - nd->d;
            double db = nd->n[0] * b.x + nd->n[1] * b.y + nd->n[2] * b.z - nd->d;
            double ds = db - da;
            double d0 = da + t0 * ds, d1 = da + t1 * ds;
            if (d0 > slab && d1 > slab) {
                c = nd->child[0];
                continue;
            }
            if (d0 < -slab && d1 < -slab) {
                c = nd->child[1];
                continue;
            }
            /* Near side, then this plane's faces, then the far side: the
             * faces ride on the far side's stack entry. */
            int far;
            double n0, n1, f0, f1;
            int near = trace__split(nd, da, ds, slab, t0, t1, &n0, &n1, &far, &f0, &f1);
            if (far >= 0 || nd->nfaces) {
                assert(sp < BSP_MAX_DEPTH);
                stack[sp] = (trace__span_t){far, nd->nfaces ? c : -1, f0, f1};
                sp++;
            }
            c = near;
            t0 = n0;
            t1 = n1;
        }
        if (sp == 0)
            break;
        sp--;
        const trace__span_t *e = &stack[sp];
        if (e->fnode >= 0) {
            const trace__node_t *nd = &nodes[e->fnode];
            const trace__face_t *f = &t->faces[nd->first_face];
            for (int i = 0; i < nd->nfaces; i++) {
                double tt = trace__face_hit(t, &f[i], a, b, tmin, tmax);
                if (tt >= 0 && (tt < best || (tt == best && f[i].poly < bestpoly))) {
                    best = tt;
                    bestpoly = f[i].poly;
                }
            }
        }
        c = e->c;
        t0 = e->t0;
        t1 = e->t1;
    }
    if (bestpoly < 0)
        return 0;
    hit->t = best;
    trace__refine_hit(t, a, b, bestpoly, hit);
    return 1;
}

/* ---- dispatch ------------------------------------------------------------ */

int trace_occluded(const tracer_t *t, vec3_t a, vec3_t b)
{
    switch (t->be) {
    case TRACE_BSP:
        return trace__bsp_occluded(t, a, b);
    case TRACE_EMBREE:
        return trace__embree_occluded(t, a, b);
    case TRACE_BRUTE:
        return trace__brute_occluded(t, a, b);
    }
    return 0;
}

int trace_first_hit(const tracer_t *t, vec3_t a, vec3_t b, trace_hit_t *hit)
{
    switch (t->be) {
    case TRACE_BSP:
        return trace__bsp_first_hit(t, a, b, hit);
    case TRACE_EMBREE:
        return trace__embree_first_hit(t, a, b, hit);
    case TRACE_BRUTE:
        return trace__brute_first_hit(t, a, b, hit);
    }
    return 0;
}

void trace_occluded_many(const tracer_t *t, vec3_t a, const vec3_t *b, int n, uint8_t *out)
{
    switch (t->be) {
    case TRACE_EMBREE:
        trace__embree_occluded_many(t, a, b, n, out);
        return;
    case TRACE_BSP:
        for (int i = 0; i < n; i++)
            out[i] = (uint8_t)trace__bsp_occluded(t, a, b[i]);
        return;
    case TRACE_BRUTE:
        for (int i = 0; i < n; i++)
            out[i] = (uint8_t)trace__brute_occluded(t, a, b[i]);
        return;
    }
}

void trace_first_hit_many(const tracer_t *t, vec3_t a, const vec3_t *b, int n, trace_hit_t *hit)
{
    if (t->be == TRACE_EMBREE) {
        trace__embree_first_hit_many(t, a, b, n, hit);
        return;
    }
    for (int i = 0; i < n; i++)
        if (!trace_first_hit(t, a, b[i], &hit[i]))
            hit[i].poly = -1;
}
