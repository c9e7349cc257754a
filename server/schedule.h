/*
 * schedule.h - the coordinator's partition of a job over its workers and the
 * bookkeeping of one iteration: which worker holds which share of the
 * shooters, which shares are still out, and the redo of a share whose
 * worker failed.
 *
 * Partition (docs/protocol.md): leaves are split into contiguous ranges of
 * leaf index, one per worker, of equal estimated cost weighted by thread
 * count, cost(leaf) = patches in the leaf x patches in the leaves of its
 * PVS: a shooter's home is the worker owning its leaf (a light's, the
 * leaf the light is in). One iteration shoots only a few patches per leaf
 * with energy, though, so homes alone often leave a worker idle; every
 * worker holds the whole job, so each iteration's shooters are balanced
 * by their own cost (the patches their leaf sees) over the workers'
 * threads, largest first, each staying home when that is no worse.
 *
 * The result never depends on the split (rad.h: deltas of disjoint shooter
 * sets add exactly), so everything here only has to be complete and
 * disjoint: every selected shooter in exactly one live share.
 */
#ifndef RB_SCHED_H
#define RB_SCHED_H

#include <stdint.h>

#include "bake.h"

/* cost(leaf) for every leaf of j (malloc'd, j->bsp->nleaves entries);
 * seen (may be NULL) gets a malloc'd array of the patches each leaf's PVS
 * holds (what one shooter there costs). */
double *sched_leaf_costs(const bake_t *j, double **seen);

/* The leaf each light of j is in (malloc'd, nlights entries, NULL if none). */
int *sched_light_leaves(const bake_t *j);

/* owner[l] in 0..nw-1 for every leaf: contiguous ranges, worker k's share
 * of the total cost proportional to threads[k] (>= 1). nw >= 1. */
void sched_partition(const double *cost, int nleaves, const int *threads, int nw, int *owner);

typedef enum share_state { SHARE_OUT = 0, SHARE_DONE, SHARE_VOID } share_state_t;

typedef struct sched_share {
    uint64_t worker;  /* the worker's session */
    int *patches;     /* strictly increasing */
    int npatches;
    int *lights;      /* strictly increasing */
    int nlights;
    share_state_t state;
    double sent_s;    /* when it was sent (rb_now); the owner's to set */
    double took_s;    /* once done: how long its worker spent on it (< 0: not done) */
    double work;      /* its receivers over its shooters, per thread of its worker (the owner's) */
    /* The reduction tree (sched_tree), if the share is one of its nodes. */
    int tree;         /* 1: a node; its sum comes with its subtree's, through its parent */
    int parent;       /* the parent share, -1 for the root */
    int children[2];  /* the child shares */
    int nchildren;
    int height;       /* 0 for a leaf, else 1 + its children's highest */
    double due_s;     /* a node still out at this time (rb_now) is redone (the owner's to set) */
} sched_share_t;

/* One iteration's shares. {0} is empty. */
typedef struct sched_iter {
    sched_share_t *s;
    int n, cap;
    int out;          /* shares in SHARE_OUT */
    int redone;       /* shares voided and handed out again */
} sched_iter_t;

/* Split the shooters ids[0..n) (patches >= 0, RAD_LIGHT_ID(l) lights) over
 * the workers sessions[0..nw) by owner (a leaf -> worker index map), one
 * new SHARE_OUT share per worker that gets anything. Returns the index of
 * the first new share (the new ones are [first, it->n)). */
int sched_split(sched_iter_t *it, const bake_t *j, const int *light_leaf, const int *owner, const double *seen,
                const int *threads, const uint64_t *sessions, int nw, const int *ids, int n);

/* The shooter ids of share k (patches then lights as RAD_LIGHT_ID) into a
 * malloc'd array; *n its length. */
int *sched_share_ids(const sched_iter_t *it, int k, int *n);

/* Void share k (its worker failed): it no longer counts. The caller hands
 * its ids out again with sched_split. */
void sched_void(sched_iter_t *it, int k);

/* 1 if the result's shooter sets equal share k's exactly. */
int sched_matches(const sched_iter_t *it, int k, const int *patches, int npatches, const int *lights, int nlights);

/* Make the shares nodes[0..n) (indices into it, in that order) a binary
 * reduction tree: nodes[0] the root, nodes[i]'s children nodes[2i + 1]
 * and nodes[2i + 2] (the heap's layout: depth log2(n), so a sum crosses
 * at most that many links and no node adds more than two others). Sets
 * tree, parent, children and height; due_s is the caller's. */
void sched_tree(sched_iter_t *it, const int *nodes, int n);

/* The shooters of the tree nodes shares[0..n): ids (lights first, as
 * RAD_LIGHT_ID, then patches), and both lists sorted, as a sum's
 * IterationResult names them (malloc'd; *nids, *np, *nl their lengths).
 * NULL if a share is not a node of it. */
int *sched_tree_ids(const sched_iter_t *it, const int *shares, int n, int *nids, int **patches, int *np, int **lights,
                    int *nl);

/* Free the shares and zero it. */
void sched_iter_clear(sched_iter_t *it);

#endif
