/*
 * bsp.c - builds the polygon-aligned BSP tree of a scene (bsp.h).
 *
 * Workload: the whole scene's polygons once, O(n log n) node choices when
 * the splitters behave, O(n^2) fragments in the worst case of polygons in
 * general position (levels are mostly axial, which is why axial splitters
 * are preferred on ties).
 *
 * Splitter choice looks at a fixed number of candidate polygons per node and
 * scores each against a bounded sample of the node's polygons, so a node
 * costs O(candidates x sample) whatever its size. Classification uses the
 * scene's epsilon; a polygon that crosses a plane by less than
 * BSP_SLIVER x eps is not cut but sent whole to its larger side, which is
 * what keeps nearly coplanar input from leaving slivers; one that crosses
 * it within BSP_SLIVER x eps on both sides lies on it.
 */
#include "bsp.h"

#include <assert.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define BSP_DEFAULT_CANDIDATES 24
#define BSP_DEFAULT_SPLIT_WEIGHT 4.0
#define BSP_SAMPLE 1024   /* polygons a candidate is scored against */
#define BSP_SLIVER 4.0    /* crossings shallower than this many eps are not cut */

/* A polygon (or piece of one) waiting to be placed. */
typedef struct bsp_bpoly {
    winding_t *w;
    int poly;
    int plane; /* its own plane in bsp->planes */
} bsp_bpoly_t;

typedef struct bsp_list {
    bsp_bpoly_t *p;
    int n, cap;
} bsp_list_t;

typedef struct bsp_builder {
    bsp_t *b;
    int candidates;
    double split_weight;
    int *plane_hash;    /* open addressing over plane keys */
    int hash_cap;
    rb_err_t *err;
    int failed;
    size_t max_bytes;           /* opts: 0 none */
    const volatile int *cancel; /* opts: NULL none */
    size_t bytes;               /* what the build holds, counted (never less: freed pieces stay counted) */
    int last_frags;             /* bsp__push_all: fragments already counted */
} bsp_builder_t;

static size_t bsp__winding_bytes(const winding_t *w)
{
    return w ? sizeof *w + (size_t)w->cap * sizeof(vec3_t) : 0;
}

/* Past a bound (cancel, bytes), the build stops: every node after that
 * becomes a leaf, and bsp_build frees the tree. */
static int bsp__stopped(bsp_builder_t *bb)
{
    if (bb->failed)
        return 1;
    if (bb->cancel && *bb->cancel) {
        rb_err_set(bb->err, RB_ECANCEL, "bsp: the build was stopped");
        bb->failed = 1;
    } else if (bb->max_bytes && bb->bytes > bb->max_bytes) {
        rb_err_set(bb->err, RB_ELIMIT, "bsp: the tree outgrew the %.3g MiB the preparation's memory budget leaves it, "
                   "after %d nodes and %d polygon splits", (double)bb->max_bytes / 1048576.0, bb->b->nnodes,
                   bb->b->stats.splits);
        bb->failed = 1;
    }
    return bb->failed;
}

static void list_push(bsp_list_t *l, bsp_bpoly_t p)
{
    rb_grow(&l->p, &l->cap, l->n + 1, sizeof *l->p);
    l->p[l->n++] = p;
}

/* ---- planes -------------------------------------------------------------- */

static uint64_t bsp__plane_key(plane_t pl, double eps)
{
    /* Quantise the canonical orientation coarsely; nearly equal planes that
     * land in different cells merely stay separate planes, which costs
     * nothing in correctness: classification, not the index, decides what
     * lies on a node. */
    int64_t q[4] = {llround(pl.n.x * 1e6), llround(pl.n.y * 1e6), llround(pl.n.z * 1e6),
                    llround(pl.d / (eps * 4))};
    uint64_t h = 1469598103934665603ull;
    for (int i = 0; i < 4; i++) {
        h ^= (uint64_t)q[i];
        h *= 1099511628211ull;
        h ^= h >> 29;
    }
    return h;
}

static int bsp__same_plane(plane_t a, plane_t b, double eps)
{
    return fabs(a.n.x - b.n.x) < 1e-6 && fabs(a.n.y - b.n.y) < 1e-6 &&
           fabs(a.n.z - b.n.z) < 1e-6 && fabs(a.d - b.d) < eps * 4;
}

/* Canonical orientation: the largest normal component positive. */
static plane_t bsp__canonical(plane_t pl, int *flipped)
{
    double ax = fabs(pl.n.x), ay = fabs(pl.n.y), az = fabs(pl.n.z);
    double c = ax >= ay && ax >= az ? pl.n.x : ay >= az ? pl.n.y : pl.n.z;
    *flipped = c < 0;
    return c < 0 ? plane_flip(pl) : pl;
}

/* Index of the canonical plane equal to pl (adding it if new). */
static int bsp__find_plane(bsp_builder_t *bb, plane_t pl)
{
    bsp_t *b = bb->b;
    int fl;
    pl = bsp__canonical(pl, &fl);
    /* Snap axial normals exactly: keeps axial tests cheap and exact. */
    for (int a = 0; a < 3; a++) {
        double c = v3_comp(pl.n, a);
        if (fabs(c) > 1 - 1e-12) {
            pl.n = v3(a == 0, a == 1, a == 2);
            break;
        }
    }
    if (b->nplanes * 2 >= bb->hash_cap) {
        int cap = bb->hash_cap ? bb->hash_cap * 2 : 1024;
        int *h = rb_malloc((size_t)cap * sizeof *h);
        for (int i = 0; i < cap; i++)
            h[i] = -1;
        for (int i = 0; i < b->nplanes; i++) {
            uint64_t k = bsp__plane_key(b->planes[i], b->eps) & (uint64_t)(cap - 1);
            while (h[k] >= 0)
                k = (k + 1) & (uint64_t)(cap - 1);
            h[k] = i;
        }
        free(bb->plane_hash);
        bb->plane_hash = h;
        bb->hash_cap = cap;
    }
    uint64_t k = bsp__plane_key(pl, b->eps) & (uint64_t)(bb->hash_cap - 1);
    while (bb->plane_hash[k] >= 0) {
        int i = bb->plane_hash[k];
        if (bsp__same_plane(b->planes[i], pl, b->eps))
            return i;
        k = (k + 1) & (uint64_t)(bb->hash_cap - 1);
    }
    rb_grow(&b->planes, &b->cap_planes, b->nplanes + 1, sizeof *b->planes);
    b->planes[b->nplanes] = pl;
    bb->plane_hash[k] = b->nplanes;
    return b->nplanes++;
}

/* ---- classification ------------------------------------------------------ */

/* Side of w against pl: WSIDE_FRONT, BACK, ON or CROSS. Shallow crossings
 * (the smaller side within BSP_SLIVER eps) count as the larger side. */
static int bsp__side(const winding_t *w, plane_t pl, double eps)
{
    double dmax = 0, dmin = 0;
    for (int i = 0; i < w->n; i++) {
        double d = plane_dist(pl, w->p[i]);
        if (d > dmax)
            dmax = d;
        if (d < dmin)
            dmin = d;
    }
    int front = dmax > eps, back = dmin < -eps;
    if (front && back) {
        /* Within BSP_SLIVER eps of the plane on both sides: a face meant to
         * be coplanar that is not quite (planes through a level's integer
         * points, a fraction of a degree apart). It lies on the plane:
         * sent whole to one side, it would leave the plane uncovered where
         * it crosses behind, and the portal there open into the brush. */
        if (-dmin <= BSP_SLIVER * eps && dmax <= BSP_SLIVER * eps)
            return WSIDE_ON;
        if (-dmin <= BSP_SLIVER * eps && dmax > -dmin)
            return WSIDE_FRONT;
        if (dmax <= BSP_SLIVER * eps && -dmin > dmax)
            return WSIDE_BACK;
        return WSIDE_CROSS;
    }
    if (front)
        return WSIDE_FRONT;
    if (back)
        return WSIDE_BACK;
    return WSIDE_ON;
}

/* ---- nodes and leaves ---------------------------------------------------- */

static int bsp__new_leaf(bsp_t *b, int parent)
{
    rb_grow(&b->leaves, &b->cap_leaves, b->nleaves + 1, sizeof *b->leaves);
    bsp_leaf_t *l = &b->leaves[b->nleaves];
    memset(l, 0, sizeof *l);
    l->parent = parent;
    l->mins = b->world_mins;
    l->maxs = b->world_maxs;
    return BSP_CHILD_LEAF(b->nleaves++);
}

/* Pick the splitter for polys: the candidate with the lowest
 * split_weight x splits + |front - back|, axial planes first on ties. */
static int bsp__choose(bsp_builder_t *bb, const bsp_list_t *l)
{
    bsp_t *b = bb->b;
    int ncand = RB_MIN(bb->candidates, l->n);
    int step_s = l->n > BSP_SAMPLE ? l->n / BSP_SAMPLE : 1;
    int best = -1, best_axial = 0;
    double best_score = INFINITY;
    int last_plane = -1;
    for (int c = 0; c < ncand; c++) {
        int ci = (int)((long long)c * l->n / ncand);
        int pi = l->p[ci].plane;
        if (pi == last_plane)
            continue;
        last_plane = pi;
        plane_t pl = b->planes[pi];
        int front = 0, back = 0, splits = 0;
        for (int i = 0; i < l->n; i += step_s) {
            switch (bsp__side(l->p[i].w, pl, b->eps)) {
            case WSIDE_FRONT: front++; break;
            case WSIDE_BACK: back++; break;
            case WSIDE_CROSS: splits++; front++; back++; break;
            default: break;
            }
        }
        double score = bb->split_weight * splits + abs(front - back);
        int axial = plane_axial(pl) >= 0;
        if (score < best_score || (score == best_score && axial && !best_axial)) {
            best_score = score;
            best = pi;
            best_axial = axial;
        }
    }
    assert(best >= 0);
    return best;
}

static void bsp__add_face(bsp_t *b, int node, winding_t *w, int poly, int flipped)
{
    rb_grow(&b->faces, &b->cap_faces, b->nfaces + 1, sizeof *b->faces);
    bsp_face_t *f = &b->faces[b->nfaces++];
    f->w = w;
    f->poly = poly;
    f->node = node;
    f->flipped = flipped;
}

/* Build the subtree for l (consumed). Returns its child code. */
static int bsp__build(bsp_builder_t *bb, bsp_list_t *l, int parent, int depth)
{
    bsp_t *b = bb->b;
    if (depth > b->stats.depth)
        b->stats.depth = depth;
    if (l->n == 0) {
        free(l->p);
        return bsp__new_leaf(b, parent);
    }
    if (depth >= BSP_MAX_DEPTH || bsp__stopped(bb)) {
        if (!bb->failed)
            rb_err_set(bb->err, RB_ELIMIT, "BSP deeper than %d levels: degenerate input?", BSP_MAX_DEPTH);
        bb->failed = 1;
        for (int i = 0; i < l->n; i++)
            winding_free(l->p[i].w);
        free(l->p);
        return bsp__new_leaf(b, parent);
    }
    int pi = bsp__choose(bb, l);
    plane_t pl = b->planes[pi];

    rb_grow(&b->nodes, &b->cap_nodes, b->nnodes + 1, sizeof *b->nodes);
    int ni = b->nnodes++;
    bb->bytes += sizeof *b->nodes + sizeof(bsp_leaf_t) + (size_t)l->n * sizeof *l->p;
    bsp_node_t *node = &b->nodes[ni];
    node->plane = pi;
    node->parent = parent;

    /* Faces on the plane are stored contiguously: add them before recursing. */
    bsp_list_t front = {0}, back = {0};
    node->first_face = b->nfaces;
    for (int i = 0; i < l->n; i++) {
        bsp_bpoly_t p = l->p[i];
        /* A polygon always lies on its own plane, even when its planarity
         * tolerance exceeds eps: that is what guarantees progress. */
        int side = p.plane == pi ? WSIDE_ON : bsp__side(p.w, pl, b->eps);
        if (side == WSIDE_ON) {
            vec3_t pn = b->scene->polys[p.poly].plane.n;
            bb->bytes += sizeof(bsp_face_t);
            bsp__add_face(b, ni, p.w, p.poly, v3_dot(pn, pl.n) < 0);
        } else if (side == WSIDE_FRONT) {
            list_push(&front, p);
        } else if (side == WSIDE_BACK) {
            list_push(&back, p);
        } else {
            winding_t *f, *k;
            winding_split(p.w, pl, b->eps, &f, &k);
            winding_free(p.w);
            b->stats.splits++;
            bb->bytes += bsp__winding_bytes(f) + bsp__winding_bytes(k);
            if (f)
                list_push(&front, (bsp_bpoly_t){f, p.poly, p.plane});
            if (k)
                list_push(&back, (bsp_bpoly_t){k, p.poly, p.plane});
        }
    }
    b->nodes[ni].nfaces = b->nfaces - b->nodes[ni].first_face;
    free(l->p);
    l->p = NULL;

    int c0 = bsp__build(bb, &front, ni, depth + 1);
    b->nodes[ni].child[0] = c0;
    int c1 = bsp__build(bb, &back, ni, depth + 1);
    b->nodes[ni].child[1] = c1;
    return ni;
}

/* ---- PUSH-POLYGON -------------------------------------------------------- */

/* Push w (consumed) down from child code c; pieces land in leaves. */
static void bsp__push(bsp_t *b, int c, winding_t *w, int face, vec3_t normal)
{
    while (c >= 0) {
        const bsp_node_t *n = &b->nodes[c];
        plane_t pl = b->planes[n->plane];
        int side = bsp__side(w, pl, b->eps);
        if (side == WSIDE_ON)
            side = v3_dot(normal, pl.n) >= 0 ? WSIDE_FRONT : WSIDE_BACK;
        if (side == WSIDE_CROSS) {
            winding_t *f, *k;
            winding_split(w, pl, b->eps, &f, &k);
            winding_free(w);
            if (k)
                bsp__push(b, n->child[1], k, face, normal);
            if (!f)
                return;
            w = f;
            c = n->child[0];
            continue;
        }
        c = n->child[side == WSIDE_FRONT ? 0 : 1];
    }
    rb_grow(&b->frags, &b->cap_frags, b->nfrags + 1, sizeof *b->frags);
    bsp_frag_t *fr = &b->frags[b->nfrags++];
    fr->w = w;
    fr->face = face;
    fr->poly = b->faces[face].poly;
    fr->leaf = BSP_LEAF(c);
}

static int bsp__cmp_frag(const void *a, const void *b)
{
    const bsp_frag_t *x = a, *y = b;
    if (x->leaf != y->leaf)
        return x->leaf < y->leaf ? -1 : 1;
    return x->face < y->face ? -1 : x->face > y->face;
}

/* Push every face into the leaves; with bb (bsp_build), the pieces count
 * against its bounds, checked per face: 0, or -1 with bb->err set. */
static int bsp__push_all(bsp_t *b, bsp_builder_t *bb)
{
    for (int f = 0; f < b->nfaces; f++) {
        if (bb) {
            /* a fragment: its entry and a winding of about 8 points */
            bb->bytes += (size_t)(b->nfrags - bb->last_frags) * (sizeof *b->frags + sizeof(winding_t) + 8 * sizeof(vec3_t));
            bb->last_frags = b->nfrags;
            if (bsp__stopped(bb))
                return -1;
        }
        const bsp_face_t *face = &b->faces[f];
        vec3_t normal = b->scene->polys[face->poly].plane.n;
        if (face->node < 0) { /* an adopted tree's polygon on no node: from the root */
            bsp__push(b, b->root, winding_copy(face->w), f, normal);
            continue;
        }
        const bsp_node_t *n = &b->nodes[face->node];
        bsp__push(b, n->child[face->flipped ? 1 : 0], winding_copy(face->w), f, normal);
    }
    /* Group by leaf; ties by face keep the order deterministic. */
    qsort(b->frags, (size_t)b->nfrags, sizeof *b->frags, bsp__cmp_frag);
    for (int i = 0; i < b->nleaves; i++) {
        b->leaves[i].first_frag = 0;
        b->leaves[i].nfrags = 0;
    }
    for (int i = b->nfrags - 1; i >= 0; i--) {
        bsp_leaf_t *l = &b->leaves[b->frags[i].leaf];
        l->first_frag = i;
        l->nfrags++;
    }
    return 0;
}

/* ---- public -------------------------------------------------------------- */

/* An empty tree of s: its epsilon, and the world box -- the scene's
 * bounds with room around them, so that the outside of a closed level is
 * a band of cells of its own. */
static bsp_t *bsp__new_tree(const scene_t *s)
{
    bsp_t *b = rb_calloc(1, sizeof *b);
    b->scene = s;
    b->eps = scene_epsilon(s);
    double pad = 0.01 * v3_len(v3_sub(s->maxs, s->mins)) + 64 * b->eps;
    b->world_mins = v3_sub(s->mins, v3(pad, pad, pad));
    b->world_maxs = v3_add(s->maxs, v3(pad, pad, pad));
    return b;
}

bsp_t *bsp_build(const scene_t *s, const bsp_opts_t *opts, rb_err_t *err)
{
    if (!s || s->npolys == 0) {
        rb_err_set(err, RB_EEMPTY, "scene has no polygons to build a BSP from");
        return NULL;
    }
    double t0 = rb_now();
    bsp_t *b = bsp__new_tree(s);

    bsp_builder_t bb = {0};
    bb.b = b;
    bb.err = err;
    bb.candidates = opts && opts->candidates > 0 ? opts->candidates : BSP_DEFAULT_CANDIDATES;
    bb.split_weight = opts && opts->split_weight > 0 ? opts->split_weight : BSP_DEFAULT_SPLIT_WEIGHT;
    bb.max_bytes = opts ? opts->max_bytes : 0;
    bb.cancel = opts ? opts->cancel : NULL;

    bsp_list_t all = {0};
    for (int i = 0; i < s->npolys; i++) {
        bsp_bpoly_t p;
        p.w = scene_poly_winding(s, i);
        p.poly = i;
        p.plane = bsp__find_plane(&bb, s->polys[i].plane);
        bb.bytes += bsp__winding_bytes(p.w);
        list_push(&all, p);
    }
    b->root = bsp__build(&bb, &all, -1, 0);
    free(bb.plane_hash);
    if (bb.failed) {
        bsp_free(b);
        return NULL;
    }
    if (bsp__push_all(b, &bb) < 0) {
        bsp_free(b);
        return NULL;
    }
    b->stats.build_s = rb_now() - t0;
    return b;
}

/* ---- a tree given whole ---------------------------------------------------- */

static int bsp__cmp_face_node(const void *a, const void *b)
{
    const bsp_face_t *x = a, *y = b;
    if (x->node != y->node)
        return x->node < y->node ? -1 : 1;
    return x->poly < y->poly ? -1 : x->poly > y->poly;
}

bsp_t *bsp_adopt(const scene_t *s, const bsp_given_t *g, rb_err_t *err)
{
    if (!s || s->npolys == 0 || !g || g->nleaves < 1) {
        rb_err_set(err, RB_EEMPTY, "bsp: no polygons or no leaves to adopt");
        return NULL;
    }
    double t0 = rb_now();
    bsp_t *b = bsp__new_tree(s);
    /* Nodes renumbered in the order a walk from the root meets them: a
     * node met twice (a cycle, or a DAG) or a child out of range is an
     * error, so every walk below ends. */
    int *map = rb_malloc((size_t)RB_MAX(g->nnodes, 1) * sizeof *map);
    for (int i = 0; i < g->nnodes; i++)
        map[i] = -1;
    int *stack = rb_malloc((size_t)(2 * g->nnodes + 2) * sizeof *stack), sp = 0;
    int *leaf_seen = rb_calloc((size_t)g->nleaves, sizeof *leaf_seen);
    const char *bad = NULL;
    int root = g->root;
    if (root >= g->nnodes || (root < 0 && BSP_LEAF(root) >= g->nleaves))
        bad = "the root is out of range";
    else if (root >= 0)
        stack[sp++] = root;
    while (sp && !bad) {
        int ni = stack[--sp];
        if (map[ni] >= 0) {
            bad = "a node is reached twice";
            break;
        }
        const bsp_given_node_t *n = &g->nodes[ni];
        if (n->plane < 0 || n->plane >= g->nplanes) {
            bad = "a node's plane is out of range";
            break;
        }
        map[ni] = b->nnodes;
        rb_grow(&b->nodes, &b->cap_nodes, b->nnodes + 1, sizeof *b->nodes);
        b->nodes[b->nnodes++] = (bsp_node_t){.plane = n->plane, .parent = -1, .child = {n->child[0], n->child[1]}};
        for (int c = 1; c >= 0; c--) {
            int ch = n->child[c];
            if (ch >= g->nnodes || (ch < 0 && BSP_LEAF(ch) >= g->nleaves)) {
                bad = "a child is out of range";
                break;
            }
            if (ch >= 0)
                stack[sp++] = ch;
            else if (leaf_seen[BSP_LEAF(ch)]++ && BSP_LEAF(ch) != g->shared_leaf)
                bad = "a leaf is reached twice";
        }
        if (sp > 2 * g->nnodes)
            bad = "the tree is not a tree";
    }
    free(stack);
    free(leaf_seen);
    if (!bad) {
        for (int i = 0; i < b->nnodes; i++)
            for (int c = 0; c < 2; c++)
                if (b->nodes[i].child[c] >= 0)
                    b->nodes[i].child[c] = map[b->nodes[i].child[c]];
        for (int i = 0; i < b->nnodes; i++)
            for (int c = 0; c < 2; c++)
                if (b->nodes[i].child[c] >= 0)
                    b->nodes[b->nodes[i].child[c]].parent = i;
        b->root = root >= 0 ? map[root] : root;
        /* the depth, bounded as bsp_build's */
        for (int i = 0; i < b->nnodes && !bad; i++) {
            int d = 0;
            for (int k = i; k >= 0 && d <= BSP_MAX_DEPTH; k = b->nodes[k].parent)
                d++;
            if (d > BSP_MAX_DEPTH)
                bad = "the tree is deeper than the limit";
            b->stats.depth = RB_MAX(b->stats.depth, d);
        }
    }
    if (bad) {
        rb_err_set(err, RB_EPARSE, "bsp: the given tree is not usable: %s", bad);
        free(map);
        bsp_free(b);
        return NULL;
    }
    b->planes = rb_malloc((size_t)RB_MAX(g->nplanes, 1) * sizeof *b->planes);
    memcpy(b->planes, g->planes, (size_t)g->nplanes * sizeof *b->planes);
    b->nplanes = b->cap_planes = g->nplanes;
    b->leaves = rb_calloc((size_t)g->nleaves, sizeof *b->leaves);
    b->nleaves = b->cap_leaves = g->nleaves;
    for (int l = 0; l < g->nleaves; l++) {
        b->leaves[l].solid = g->leaf_solid[l] != 0;
        b->leaves[l].parent = -1;
        b->leaves[l].mins = b->world_mins;
        b->leaves[l].maxs = b->world_maxs;
    }
    for (int i = 0; i < b->nnodes; i++)
        for (int c = 0; c < 2; c++)
            if (b->nodes[i].child[c] < 0)
                b->leaves[BSP_LEAF(b->nodes[i].child[c])].parent = i;
    /* Faces on their nodes (grouped by node); polygons on none are pushed
     * from the root. */
    for (int p = 0; p < s->npolys; p++) {
        int gn = g->poly_node[p];
        int n = gn >= 0 && gn < g->nnodes ? map[gn] : -1;
        int flipped = n >= 0 && v3_dot(s->polys[p].plane.n, b->planes[b->nodes[n].plane].n) < 0;
        bsp__add_face(b, n, scene_poly_winding(s, p), p, flipped);
    }
    free(map);
    qsort(b->faces, (size_t)b->nfaces, sizeof *b->faces, bsp__cmp_face_node);
    for (int i = 0; i < b->nnodes; i++)
        b->nodes[i].nfaces = 0;
    for (int f = b->nfaces - 1; f >= 0; f--)
        if (b->faces[f].node >= 0) {
            b->nodes[b->faces[f].node].first_face = f;
            b->nodes[b->faces[f].node].nfaces++;
        }
    bsp__push_all(b, NULL);
    b->stats.build_s = rb_now() - t0;
    return b;
}

void bsp_free(bsp_t *b)
{
    if (!b)
        return;
    for (int i = 0; i < b->nfaces; i++)
        winding_free(b->faces[i].w);
    for (int i = 0; i < b->nfrags; i++)
        winding_free(b->frags[i].w);
    free(b->planes);
    free(b->nodes);
    free(b->leaves);
    free(b->faces);
    free(b->frags);
    free(b);
}

int bsp_point_leaf(const bsp_t *b, vec3_t p)
{
    int c = b->root;
    while (c >= 0) {
        const bsp_node_t *n = &b->nodes[c];
        c = n->child[plane_dist(b->planes[n->plane], p) >= 0 ? 0 : 1];
    }
    return BSP_LEAF(c);
}

double bsp_frag_area(const bsp_t *b)
{
    double a = 0;
    for (int i = 0; i < b->nfrags; i++)
        a += winding_area(b->frags[i].w);
    return a;
}

size_t bsp_memory(const bsp_t *b)
{
    size_t m = sizeof *b;
    m += (size_t)b->cap_planes * sizeof *b->planes;
    m += (size_t)b->cap_nodes * sizeof *b->nodes;
    m += (size_t)b->cap_leaves * sizeof *b->leaves;
    m += (size_t)b->cap_faces * sizeof *b->faces;
    m += (size_t)b->cap_frags * sizeof *b->frags;
    for (int i = 0; i < b->nfaces; i++)
        m += sizeof(winding_t) + (size_t)b->faces[i].w->cap * sizeof(vec3_t);
    for (int i = 0; i < b->nfrags; i++)
        m += sizeof(winding_t) + (size_t)b->frags[i].w->cap * sizeof(vec3_t);
    return m;
}
