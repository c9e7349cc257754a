/*
 * bsp.h - the BSP tree of a scene (GENERATE-BSP-TREE and PUSH-POLYGON).
 *
 * Every splitting plane is the plane of an input polygon (a polygon-aligned,
 * or "node", BSP). The fragments of the polygons lying on a node's plane are
 * kept on that node as "faces"; the ray tracer tests exactly those when a
 * segment crosses the plane. Each face is then pushed down the subtree on
 * its front side and split by the planes there, so every piece ("fragment")
 * ends in exactly one leaf: the convex cell in front of it. Fragment areas
 * sum to the input area.
 *
 * Leaves are convex cells. Which of them are solid (inside closed geometry
 * or outside a closed world) is decided by the portal stage, which sees how
 * the cells connect (portal.h); until then every leaf is empty.
 *
 * Children: c >= 0 is a node index, c < 0 is the leaf BSP_LEAF(c).
 */
#ifndef RB_BSP_H
#define RB_BSP_H

#include "rb.h"
#include "scene.h"
#include "vec.h"
#include "winding.h"

#define BSP_LEAF(c) (-1 - (c))    /* child code -> leaf index */
#define BSP_CHILD_LEAF(l) (-1 - (l)) /* leaf index -> child code */
#define BSP_MAX_DEPTH 1024

typedef struct bsp_node {
    int plane;        /* index into bsp->planes */
    int child[2];     /* [0] front, [1] back */
    int parent;       /* node index, -1 for the root */
    int first_face;   /* faces lying on the plane: bsp->faces[first_face ..] */
    int nfaces;
} bsp_node_t;

typedef struct bsp_leaf {
    int solid;        /* set by portal_build; 0 until then */
    int parent;       /* node index, -1 if the tree is a single leaf */
    int first_frag;   /* fragments in this cell: bsp->frags[first_frag ..] */
    int nfrags;
    vec3_t mins, maxs; /* cell bounds within the world box, set by portal_build */
} bsp_leaf_t;

/* A polygon fragment lying on a node's plane. */
typedef struct bsp_face {
    winding_t *w;
    int poly;         /* scene polygon it comes from */
    int node;
    int flipped;      /* 1 if the polygon faces the node plane's back side */
} bsp_face_t;

/* A piece of a face, in the leaf on its front side. */
typedef struct bsp_frag {
    winding_t *w;
    int poly;
    int face;         /* index into bsp->faces */
    int leaf;
} bsp_frag_t;

typedef struct bsp_opts {
    int candidates;     /* splitter candidates examined per node (0: default 24) */
    double split_weight;  /* cost of one split against one unit of imbalance (0: default 4) */
    /* A preparation's bounds (0 / NULL: none). The build counts the bytes
     * its nodes, faces and polygon pieces take as it goes and fails with
     * RB_ELIMIT past max_bytes; once *cancel is set it fails with
     * RB_ECANCEL at its next node. */
    size_t max_bytes;
    const volatile int *cancel;
} bsp_opts_t;

typedef struct bsp_stats {
    int splits;       /* polygons cut while building */
    int depth;        /* deepest leaf */
    double build_s;   /* seconds to build and push */
} bsp_stats_t;

typedef struct bsp {
    const scene_t *scene; /* borrowed; must outlive the tree */
    double eps;           /* plane epsilon (scene_epsilon) */
    vec3_t world_mins, world_maxs; /* scene bounds padded: the box portals live in */
    plane_t *planes;
    int nplanes, cap_planes;
    bsp_node_t *nodes;
    int nnodes, cap_nodes;
    bsp_leaf_t *leaves;
    int nleaves, cap_leaves;
    bsp_face_t *faces;
    int nfaces, cap_faces;
    bsp_frag_t *frags;
    int nfrags, cap_frags;
    int root;             /* child code of the root: a node, or a leaf if no polygons */
    bsp_stats_t stats;
} bsp_t;

/* Build the tree of s. opts may be NULL. Returns NULL with err set if the
 * scene has no polygons or the tree would exceed BSP_MAX_DEPTH, or as
 * opts' bounds say. */
bsp_t *bsp_build(const scene_t *s, const bsp_opts_t *opts, rb_err_t *err);
/* A tree given whole instead of built (a compiled level's, whose leaves
 * the level's own PVS numbers): planes, nodes in the child-code
 * convention above, each leaf's solidity, and per scene polygon the node
 * whose plane it lies on (-1: on none, e.g. a brush entity's face: pushed
 * from the root). Only the nodes reachable from root are kept (renumbered);
 * leaves keep their numbers. Faces are pushed into leaves as bsp_build
 * does. A tree that is not one (a node or leaf reached twice, except
 * shared_leaf, the one every solid child may share; an index out of
 * range; deeper than BSP_MAX_DEPTH) fails with err, RB_EPARSE. */
typedef struct bsp_given_node {
    int plane;
    int child[2];
} bsp_given_node_t;

typedef struct bsp_given {
    const plane_t *planes;
    int nplanes;
    const bsp_given_node_t *nodes;
    int nnodes;
    int root;              /* child code */
    const int *leaf_solid; /* nleaves */
    int nleaves;
    int shared_leaf;       /* a leaf many children may name (Quake's solid leaf 0), or -1 */
    const int *poly_node;  /* per scene polygon: its node, or -1 */
} bsp_given_t;

bsp_t *bsp_adopt(const scene_t *s, const bsp_given_t *g, rb_err_t *err);

void bsp_free(bsp_t *b);

/* The leaf containing p (points on a plane go to its front). */
int bsp_point_leaf(const bsp_t *b, vec3_t p);

/* Total area of all fragments (equals scene_area, see the tests). */
double bsp_frag_area(const bsp_t *b);

/* Approximate heap bytes held by the tree. */
size_t bsp_memory(const bsp_t *b);

#endif
