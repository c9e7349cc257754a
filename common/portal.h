/*
 * portal.h - portals: the convex pieces of splitting planes through which
 * one leaf's cell touches another's (as Quake's qbsp builds them), and the
 * solid/empty classification of leaves that follows from them.
 *
 * A portal is "closed" when polygon fragments lying on its plane cover it
 * completely; light and sight cannot pass it. Leaves are flooded through
 * open portals into connected regions. A region whose closed boundary is
 * seen mostly from the back of its polygons (the inside of a closed object,
 * or the outside of a closed world) is solid; every other region, and an
 * open scene's outside, is empty space. Slits narrower than 64 plane
 * epsilons do not open a portal, and a solid region that also sees many
 * front faces (an inside joined to a wall's inside by a crack where faces
 * meant to meet do not quite) is decided leaf by leaf: a leaf whose rays
 * first meet mostly the fronts of polygons is empty.
 */
#ifndef RB_PORTAL_H
#define RB_PORTAL_H

#include "bsp.h"
#include "rb.h"
#include "winding.h"

#define PORTAL_OUTSIDE (-1) /* the "leaf" beyond the world box */

typedef struct portal {
    winding_t *w;
    plane_t plane;    /* normal points from leaf[1] into leaf[0] */
    int leaf[2];      /* [0] front, [1] back; PORTAL_OUTSIDE past the world box */
    int node;         /* node whose plane it lies on, -1 for the world box */
    int open;         /* 1 unless fully covered by polygons */
} portal_t;

typedef struct portal_set {
    portal_t *p;
    int n, cap;
    /* Per leaf, the portals touching it: leaf_portals[leaf_first[l] ..
     * leaf_first[l + 1]] are indices into p[]. */
    int *leaf_first;
    int *leaf_portals;
    int nleaves;
    int solid_leaves;
    int empty_leaves;
} portal_set_t;

/* Build the portals of b, then mark b's solid leaves and set every leaf's
 * cell bounds. Returns NULL with err set on failure. */
portal_set_t *portal_build(bsp_t *b, rb_err_t *err);

/* The portals alone: every one open, the leaves' solidity left as it is,
 * the cell bounds set. For a caller that knows which leaves are solid
 * from elsewhere (a .map's brushes, mapscene.c's outside flood). */
portal_set_t *portal_build_cells(bsp_t *b, rb_err_t *err);
void portal_free(portal_set_t *ps);

/* A point inside leaf l: the mean of its portals' corners (the leaf is
 * convex). Returns 0 if it has no portals (*c unchanged). */
int portal_leaf_centre(const portal_set_t *ps, int l, vec3_t *c);

size_t portal_memory(const portal_set_t *ps);

#endif
