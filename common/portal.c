/*
 * portal.c - portals of a BSP tree and the solid/empty classification of
 * its leaves (portal.h).
 *
 * Construction follows qbsp's MakeTreePortals: the root cell is the world
 * box, bounded by six portals to the outside. Walking down the tree, each
 * node gets a "node portal" (its plane, clipped to its cell by the planes of
 * the portals bounding the cell), every portal of the cell is split by the
 * node plane between the two children, and the node portal joins them. The
 * portals left on the leaves when the walk is done are the final ones.
 *
 * Clipping keeps everything within eps of a plane (the portal grows by at
 * most eps, never shrinks), and no portal is ever dropped for being small:
 * a dropped portal would be a closed door between two cells that do touch,
 * and both the solid flood and the PVS would then miss a path. A portal
 * vanishes only when clipping leaves nothing of it (it lies entirely within
 * eps of a bounding plane), which is a cell face of zero area.
 *
 * Workload: O(portals per cell) per node, so roughly O(n log n) for a
 * balanced tree; the list walk is linear in a cell's portal count. The
 * classification adds 26 rays per leaf of a region that looks cracked
 * (none on a sound one).
 */
#include "portal.h"

#include "trace.h"

#include <assert.h>
#include <limits.h>
#include <stdlib.h>
#include <string.h>

#define PB_OUTSIDE INT_MIN /* child code of the void beyond the world box */

/* Relative coverage below which a portal counts as closed. */
#define PORTAL_COVER_TOL 1e-6
/* Uncovered slits narrower than this many plane epsilons (a millionth of
 * the scene's size each) count as covered: 0.3 units on a Quake level
 * 4,500 units across, 0.2 mm in a 3 m room. */
#define PORTAL_SLIVER 64.0
/* A solid region whose walls seen from in front are at least this share
 * of those seen from behind is voted leaf by leaf. */
#define PORTAL_MIXED 0.05

/* A portal under construction: side[s] are child codes (nodes >= 0, leaves
 * < 0) or PB_OUTSIDE; next[s] links it into the list of side[s]. */
typedef struct pb_portal {
    winding_t *w; /* NULL once the portal was replaced by its pieces */
    plane_t pl;   /* normal points into side[0] */
    int side[2];
    int next[2];
    int node;
} pb_portal_t;

typedef struct pb {
    bsp_t *b;
    pb_portal_t *p;
    int n, cap;
    int *head; /* per slot (nodes, then leaves): first portal, -1 if none */
    double eps;
} pb_t;

static int pb__slot(const pb_t *pb, int code)
{
    assert(code != PB_OUTSIDE);
    return code >= 0 ? code : pb->b->nnodes + BSP_LEAF(code);
}

static void pb__link(pb_t *pb, int pi, int s)
{
    pb_portal_t *p = &pb->p[pi];
    if (p->side[s] == PB_OUTSIDE) {
        p->next[s] = -1;
        return;
    }
    int slot = pb__slot(pb, p->side[s]);
    p->next[s] = pb->head[slot];
    pb->head[slot] = pi;
}

static void pb__unlink(pb_t *pb, int pi, int s)
{
    int code = pb->p[pi].side[s];
    if (code == PB_OUTSIDE)
        return;
    int *link = &pb->head[pb__slot(pb, code)];
    while (*link >= 0) {
        pb_portal_t *q = &pb->p[*link];
        int t = q->side[0] == code ? 0 : 1;
        assert(q->side[t] == code);
        if (*link == pi) {
            *link = q->next[t];
            return;
        }
        link = &q->next[t];
    }
    assert(!"portal not in its cell's list");
}

static int pb__add(pb_t *pb, winding_t *w, plane_t pl, int front, int back, int node)
{
    rb_grow(&pb->p, &pb->cap, pb->n + 1, sizeof *pb->p);
    int pi = pb->n++;
    pb_portal_t *p = &pb->p[pi];
    p->w = w;
    p->pl = pl;
    p->side[0] = front;
    p->side[1] = back;
    p->node = node;
    pb__link(pb, pi, 0);
    pb__link(pb, pi, 1);
    return pi;
}

/* A square on pl large enough to cover the world box's cross-section,
 * centred near the box's centre (for precision far from the origin). */
static winding_t *pb__base_winding(const bsp_t *b, plane_t pl)
{
    vec3_t c = v3_scale(v3_add(b->world_mins, b->world_maxs), 0.5);
    double half = 0.5 * v3_len(v3_sub(b->world_maxs, b->world_mins));
    winding_t *w = winding_for_plane(pl, half * 1.5 + 1e3 * b->eps);
    /* winding_for_plane centres on pl.n * pl.d; move it to c's projection
     * (the shift is parallel to the plane). */
    vec3_t shift = v3_sub(c, v3_scale(pl.n, v3_dot(pl.n, c)));
    for (int i = 0; i < w->n; i++)
        w->p[i] = v3_add(w->p[i], shift);
    return w;
}

/* The six faces of the world box, normals pointing inward, front = root. */
static void pb__world(pb_t *pb)
{
    const bsp_t *b = pb->b;
    plane_t box[6];
    for (int a = 0; a < 3; a++) {
        vec3_t n = v3(a == 0, a == 1, a == 2);
        box[2 * a] = (plane_t){n, v3_comp(b->world_mins, a)};
        box[2 * a + 1] = (plane_t){v3_neg(n), -v3_comp(b->world_maxs, a)};
    }
    for (int i = 0; i < 6; i++) {
        winding_t *w = pb__base_winding(b, box[i]);
        for (int j = 0; j < 6 && w; j++)
            if (j != i)
                w = winding_clip(w, box[j], pb->eps, 0);
        assert(w);
        pb__add(pb, w, box[i], b->root, PB_OUTSIDE, -1);
    }
}

/* MakeNodePortal + SplitNodePortals for node ni. */
static void pb__node(pb_t *pb, int ni)
{
    const bsp_t *b = pb->b;
    const bsp_node_t *node = &b->nodes[ni];
    plane_t pl = b->planes[node->plane];
    double eps = pb->eps;

    /* The cell's portals, collected first: the lists change below. */
    int *list = NULL, nlist = 0, cap = 0;
    for (int pi = pb->head[ni]; pi >= 0;) {
        rb_grow(&list, &cap, nlist + 1, sizeof *list);
        list[nlist++] = pi;
        const pb_portal_t *p = &pb->p[pi];
        pi = p->next[p->side[0] == ni ? 0 : 1];
    }

    /* The node portal: the plane clipped to the cell's side of each
     * bounding portal. */
    winding_t *w = pb__base_winding(b, pl);
    for (int i = 0; i < nlist && w; i++) {
        const pb_portal_t *p = &pb->p[list[i]];
        plane_t keep = p->side[0] == ni ? p->pl : plane_flip(p->pl);
        w = winding_clip(w, keep, eps, 0);
    }

    /* Hand each portal of the cell to the child (or children) it borders. */
    for (int i = 0; i < nlist; i++) {
        int pi = list[i];
        int s = pb->p[pi].side[0] == ni ? 0 : 1;
        pb__unlink(pb, pi, 0);
        pb__unlink(pb, pi, 1);
        winding_t *f, *k;
        winding_split(pb->p[pi].w, pl, eps, &f, &k);
        if (f && k) {
            pb_portal_t old = pb->p[pi];
            winding_free(old.w);
            pb->p[pi].w = NULL;
            int side[2];
            side[!s] = old.side[!s];
            side[s] = node->child[0];
            pb__add(pb, f, old.pl, side[0], side[1], old.node);
            side[s] = node->child[1];
            pb__add(pb, k, old.pl, side[0], side[1], old.node);
            continue;
        }
        int child;
        if (f) {
            child = node->child[0];
        } else if (k) {
            child = node->child[1];
        } else {
            /* The portal lies on the node plane: the cell is on the side
             * its normal (turned toward the cell) points to. */
            pb_portal_t *p = &pb->p[pi];
            vec3_t in = s == 0 ? p->pl.n : v3_neg(p->pl.n);
            child = node->child[v3_dot(in, pl.n) > 0 ? 0 : 1];
        }
        winding_free(f);
        winding_free(k);
        pb->p[pi].side[s] = child;
        pb__link(pb, pi, 0);
        pb__link(pb, pi, 1);
    }
    free(list);

    if (w)
        pb__add(pb, w, pl, node->child[0], node->child[1], ni);
}

/* ---- coverage ------------------------------------------------------------ */

/* The inward edge planes of w (normal n): front = inside. */
static int portal__edge_planes(const winding_t *w, vec3_t n, plane_t *out)
{
    int k = 0;
    for (int i = 0; i < w->n; i++) {
        vec3_t a = w->p[i], e = v3_sub(w->p[(i + 1) % w->n], a);
        vec3_t in = v3_cross(n, e);
        double l = v3_len(in);
        if (l == 0)
            continue;
        in = v3_scale(in, 1.0 / l);
        out[k].n = in;
        out[k].d = v3_dot(in, a);
        k++;
    }
    return k;
}

typedef struct wlist {
    winding_t **w;
    int n, cap;
} wlist_t;

static void wlist_push(wlist_t *l, winding_t *w)
{
    rb_grow(&l->w, &l->cap, l->n + 1, sizeof *l->w);
    l->w[l->n++] = w;
}

/* Area of the part of portal p not covered by the faces of its node
 * (face windings subtracted from it piece by piece, so overlapping faces
 * are not counted twice), leaving out the pieces thinner than sliver
 * (twice the area over the perimeter: a strip's width). Such slits are
 * the seams between faces meant to be coplanar that are not quite (a
 * level's non-axial planes through integer points, a fraction of a
 * degree apart, far from the origin): no player or light goes through
 * them, and counted open they would join a level's inside to the inside
 * of its walls. */
static double portal__uncovered(const bsp_t *b, const portal_t *p, double eps, double sliver)
{
    const bsp_node_t *node = &b->nodes[p->node];
    wlist_t rem = {0}, next = {0};
    wlist_push(&rem, winding_copy(p->w));
    plane_t *ep = NULL;
    int ep_cap = 0;
    for (int f = 0; f < node->nfaces && rem.n; f++) {
        const winding_t *fw = b->faces[node->first_face + f].w;
        rb_grow(&ep, &ep_cap, fw->n, sizeof *ep);
        /* Edge planes in the face's own orientation point inward. */
        int ne = portal__edge_planes(fw, winding_normal(fw), ep);
        if (ne < 3)
            continue;
        next.n = 0;
        for (int r = 0; r < rem.n; r++) {
            winding_t *in = rem.w[r];
            for (int e = 0; e < ne && in; e++) {
                winding_t *front, *back;
                winding_split(in, ep[e], eps, &front, &back);
                if (!front && !back) { /* degenerate sliver: keep it outside */
                    wlist_push(&next, in);
                    in = NULL;
                    break;
                }
                if (back)
                    wlist_push(&next, back);
                winding_free(in);
                in = front;
            }
            winding_free(in); /* inside the face: covered */
        }
        wlist_t t = rem;
        rem = next;
        next = t;
    }
    double a = 0;
    for (int r = 0; r < rem.n; r++) {
        const winding_t *w = rem.w[r];
        double area = winding_area(w), perim = 0;
        for (int i = 0; i < w->n; i++)
            perim += v3_dist(w->p[i], w->p[(i + 1) % w->n]);
        if (2 * area > sliver * perim)
            a += area;
        winding_free(rem.w[r]);
    }
    free(rem.w);
    free(next.w);
    free(ep);
    return a;
}

/* Area of face winding fw inside portal winding pw (same plane). */
static double portal__overlap(const winding_t *pw, vec3_t n, const winding_t *fw, double eps)
{
    plane_t ep[64], *e = pw->n <= 64 ? ep : rb_malloc((size_t)pw->n * sizeof *e);
    int ne = portal__edge_planes(pw, n, e);
    winding_t *w = winding_copy(fw);
    for (int i = 0; i < ne && w; i++)
        w = winding_clip(w, e[i], eps, 0);
    double a = w ? winding_area(w) : 0;
    winding_free(w);
    if (e != ep)
        free(e);
    return a;
}

/* ---- regions ------------------------------------------------------------- */

static int uf_find(int *par, int x)
{
    while (par[x] != x) {
        par[x] = par[par[x]];
        x = par[x];
    }
    return x;
}

static void uf_union(int *par, int a, int b)
{
    a = uf_find(par, a);
    b = uf_find(par, b);
    /* Smaller index is the root: deterministic. */
    if (a < b)
        par[b] = a;
    else if (b < a)
        par[a] = b;
}

/* 1 if leaf l, seen from a point inside its cell (the mean of its
 * portals' corners), is mostly surrounded by the backs of polygons: of
 * 26 rays in directions spread over the sphere (the 26 of a
 * cube's faces, edges and corners, turned a little off the axes so as
 * not to graze axial walls), more first hit a polygon from behind than
 * hit one from in front. A ray that leaves the world counts as behind if
 * miss_solid (beyond the polygons of a closed world is its outside). */
int portal_leaf_centre(const portal_set_t *ps, int l, vec3_t *c)
{
    vec3_t s = v3(0, 0, 0);
    int n = 0;
    for (int k = ps->leaf_first[l]; k < ps->leaf_first[l + 1]; k++) {
        const winding_t *w = ps->p[ps->leaf_portals[k]].w;
        for (int i = 0; i < w->n; i++)
            s = v3_add(s, w->p[i]);
        n += w->n;
    }
    if (n == 0)
        return 0;
    *c = v3_scale(s, 1.0 / n);
    return 1;
}

static int portal__vote(const tracer_t *t, const bsp_t *b, const portal_set_t *ps, int l, double far, int miss_solid)
{
    vec3_t c;
    if (!portal_leaf_centre(ps, l, &c))
        return 1; /* no portals at all: nothing to see it from, as solid as a leaf can be */
    int behind = 0, other = 0;
    for (int i = 0; i < 27; i++) {
        if (i == 13)
            continue; /* (0 0 0) */
        vec3_t d = v3(i % 3 - 1 + 0.0123, i / 3 % 3 - 1 + 0.0371, i / 9 - 1 + 0.0217);
        d = v3_norm(d);
        trace_hit_t h;
        int hit = trace_first_hit(t, c, v3_add(c, v3_scale(d, far)), &h);
        if (hit ? v3_dot(b->scene->polys[h.poly].plane.n, d) > 0 : miss_solid)
            behind++;
        else
            other++;
    }
    return behind > other;
}

/* Flood leaves through open portals and mark the regions that see the back
 * of their closed boundary as solid; a solid region that sees much of the
 * fronts too (a crack) has each leaf voted by rays instead. */
static void portal__classify(bsp_t *b, portal_set_t *ps)
{
    int nl = b->nleaves, outside = nl;
    int *par = rb_malloc((size_t)(nl + 1) * sizeof *par);
    for (int i = 0; i <= nl; i++)
        par[i] = i;
    for (int i = 0; i < ps->n; i++) {
        const portal_t *p = &ps->p[i];
        if (!p->open)
            continue;
        int a = p->leaf[0] == PORTAL_OUTSIDE ? outside : p->leaf[0];
        int c = p->leaf[1] == PORTAL_OUTSIDE ? outside : p->leaf[1];
        uf_union(par, a, c);
    }
    double *front = rb_calloc((size_t)(nl + 1), sizeof *front);
    double *back = rb_calloc((size_t)(nl + 1), sizeof *back);
    double ceps = b->eps * 1e-3;
    for (int i = 0; i < ps->n; i++) {
        const portal_t *p = &ps->p[i];
        if (p->open)
            continue;
        assert(p->node >= 0 && p->leaf[0] >= 0 && p->leaf[1] >= 0);
        int r0 = uf_find(par, p->leaf[0]), r1 = uf_find(par, p->leaf[1]);
        const bsp_node_t *node = &b->nodes[p->node];
        for (int f = 0; f < node->nfaces; f++) {
            const bsp_face_t *face = &b->faces[node->first_face + f];
            double a = portal__overlap(p->w, p->plane.n, face->w, ceps);
            if (a <= 0)
                continue;
            vec3_t fn = b->scene->polys[face->poly].plane.n;
            if (v3_dot(fn, p->plane.n) > 0) { /* faces leaf[0] */
                front[r0] += a;
                back[r1] += a;
            } else {
                front[r1] += a;
                back[r0] += a;
            }
        }
    }
    ps->solid_leaves = ps->empty_leaves = 0;
    tracer_t *t = NULL;
    double far = 2 * v3_dist(b->world_mins, b->world_maxs);
    for (int l = 0; l < nl; l++) {
        int r = uf_find(par, l);
        /* A region seeing its walls from both sides equally (one region on
         * both sides of every closed portal) is empty; the margin keeps
         * rounding from tipping it. */
        int solid = back[r] > front[r] * (1 + 1e-9) + 1e-12 * b->eps * b->eps;
        /* A solid region that also sees much of the walls' fronts is
         * likely two joined by a crack (the inside of a level and the
         * inside of its walls, where faces meant to meet do not quite):
         * its leaves are told apart one by one, by rays, and those that
         * see mostly fronts are empty. Only that way: an empty region
         * stays empty (an open scene's outside is one with its inside). */
        if (solid && front[r] > PORTAL_MIXED * back[r] && ps->leaf_first[l] < ps->leaf_first[l + 1]) {
            if (!t) {
                rb_err_t terr;
                t = trace_new(b->scene, b, TRACE_BSP, &terr);
            }
            if (t)
                solid = portal__vote(t, b, ps, l, far, 1);
        }
        b->leaves[l].solid = solid;
        if (solid)
            ps->solid_leaves++;
        else
            ps->empty_leaves++;
    }
    trace_free(t);
    free(front);
    free(back);
    free(par);
}

/* ---- public -------------------------------------------------------------- */

portal_set_t *portal_build_cells(bsp_t *b, rb_err_t *err)
{
    if (!b) {
        rb_err_set(err, RB_EINVAL, "portal_build: no tree");
        return NULL;
    }
    pb_t pb = {0};
    pb.b = b;
    pb.eps = b->eps;
    int nslots = b->nnodes + b->nleaves;
    pb.head = rb_malloc((size_t)(nslots > 0 ? nslots : 1) * sizeof *pb.head);
    for (int i = 0; i < nslots; i++)
        pb.head[i] = -1;

    pb__world(&pb);
    /* Parents before children: an explicit stack, front child first. */
    if (b->root >= 0) {
        int *stack = rb_malloc((size_t)b->nnodes * sizeof *stack), sp = 0;
        stack[sp++] = b->root;
        while (sp) {
            int ni = stack[--sp];
            pb__node(&pb, ni);
            for (int c = 1; c >= 0; c--)
                if (b->nodes[ni].child[c] >= 0) {
                    assert(sp < b->nnodes);
                    stack[sp++] = b->nodes[ni].child[c];
                }
        }
        free(stack);
    }

    portal_set_t *ps = rb_calloc(1, sizeof *ps);
    ps->nleaves = b->nleaves;
    for (int i = 0; i < pb.n; i++) {
        pb_portal_t *q = &pb.p[i];
        if (!q->w)
            continue;
        assert(q->side[0] < 0 && q->side[1] < 0);
        rb_grow(&ps->p, &ps->cap, ps->n + 1, sizeof *ps->p);
        portal_t *p = &ps->p[ps->n++];
        p->w = q->w;
        p->plane = q->pl;
        for (int s = 0; s < 2; s++)
            p->leaf[s] = q->side[s] == PB_OUTSIDE ? PORTAL_OUTSIDE : BSP_LEAF(q->side[s]);
        assert(p->leaf[0] != p->leaf[1]);
        p->node = q->node;
        p->open = 1;
    }
    free(pb.p);
    free(pb.head);

    /* Per-leaf lists (CSR), in portal order. */
    ps->leaf_first = rb_calloc((size_t)b->nleaves + 1, sizeof *ps->leaf_first);
    for (int i = 0; i < ps->n; i++)
        for (int s = 0; s < 2; s++)
            if (ps->p[i].leaf[s] >= 0)
                ps->leaf_first[ps->p[i].leaf[s] + 1]++;
    for (int l = 0; l < b->nleaves; l++)
        ps->leaf_first[l + 1] += ps->leaf_first[l];
    int total = ps->leaf_first[b->nleaves];
    ps->leaf_portals = rb_malloc((size_t)(total > 0 ? total : 1) * sizeof *ps->leaf_portals);
    int *fill = rb_malloc((size_t)(b->nleaves > 0 ? b->nleaves : 1) * sizeof *fill);
    for (int l = 0; l < b->nleaves; l++)
        fill[l] = ps->leaf_first[l];
    for (int i = 0; i < ps->n; i++)
        for (int s = 0; s < 2; s++)
            if (ps->p[i].leaf[s] >= 0)
                ps->leaf_portals[fill[ps->p[i].leaf[s]]++] = i;
    free(fill);

    /* Cell bounds from the portal windings (a cell is the hull of its
     * boundary). A leaf without portals has no volume: it gets a point. */
    for (int l = 0; l < b->nleaves; l++) {
        vec3_t lo = v3(INFINITY, INFINITY, INFINITY), hi = v3(-INFINITY, -INFINITY, -INFINITY);
        for (int k = ps->leaf_first[l]; k < ps->leaf_first[l + 1]; k++) {
            vec3_t a, c;
            winding_bounds(ps->p[ps->leaf_portals[k]].w, &a, &c);
            lo = v3_min(lo, a);
            hi = v3_max(hi, c);
        }
        if (ps->leaf_first[l] == ps->leaf_first[l + 1])
            lo = hi = b->world_mins;
        b->leaves[l].mins = lo;
        b->leaves[l].maxs = hi;
    }
    return ps;
}

portal_set_t *portal_build(bsp_t *b, rb_err_t *err)
{
    portal_set_t *ps = portal_build_cells(b, err);
    if (!ps)
        return NULL;
    /* Open or closed: covered by the faces on its plane. */
    double ceps = b->eps * 1e-3;
    for (int i = 0; i < ps->n; i++) {
        portal_t *p = &ps->p[i];
        if (p->node < 0 || b->nodes[p->node].nfaces == 0)
            continue;
        double area = winding_area(p->w);
        double un = portal__uncovered(b, p, ceps, PORTAL_SLIVER * b->eps);
        p->open = !(un <= area * PORTAL_COVER_TOL);
    }

    portal__classify(b, ps);
    return ps;
}

void portal_free(portal_set_t *ps)
{
    if (!ps)
        return;
    for (int i = 0; i < ps->n; i++)
        winding_free(ps->p[i].w);
    free(ps->p);
    free(ps->leaf_first);
    free(ps->leaf_portals);
    free(ps);
}

size_t portal_memory(const portal_set_t *ps)
{
    if (!ps)
        return 0;
    size_t m = sizeof *ps + (size_t)ps->cap * sizeof *ps->p;
    for (int i = 0; i < ps->n; i++)
        m += sizeof(winding_t) + (size_t)ps->p[i].w->cap * sizeof(vec3_t);
    m += (size_t)(ps->nleaves + 1) * sizeof *ps->leaf_first;
    if (ps->leaf_first)
        m += (size_t)ps->leaf_first[ps->nleaves] * sizeof *ps->leaf_portals;
    return m;
}
