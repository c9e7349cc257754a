/*
 * reduce.h - a worker's node of an iteration's reduction tree
 * (docs/protocol.md "The reduction tree"). With radbake-server --reduce
 * tree, the coordinator makes the iteration's shares a binary tree: each
 * node adds its children's partial sums to its own delta and sends one
 * sum to its parent over a peer link (proto/wire_peer.h), the root to the
 * coordinator. Integer adds: the sum has the same bits whatever arrives
 * first, so the tree changes the bytes each process moves, never the
 * result.
 *
 * Usage, in the worker's Iterate (it->tree set), after its own shot:
 *
 *     reduce_node_t nd;
 *     reduce_node_init(&nd, it);
 *     reduce_collect(lfd, it, &dims, max_frame, t0, d, &nd, log, ud);  // children into d
 *     ... wire_result_from_delta(d) -> res; res.shares = nd.shares ...
 *     if (it->parent[0] && reduce_send_up(it, &res, ...) == 0) -> done: the parent has it
 *     else -> send res to the coordinator (its own fallback)
 *     reduce_node_free(&nd);
 *
 * Every wait ends at a deadline counted from t0, when the Iterate came:
 * it->wait_ms for the children, it->parent_wait_ms for the parent's
 * answer. A child that does not come in time is left out (the coordinator
 * redoes its share); a parent that does not answer in time is bypassed
 * (the sum goes to the coordinator). Nothing a peer sends is trusted: a
 * Partial that does not open with the iteration's key, names another
 * iteration, share or parent, or whose shares overlap the node's is
 * dropped unanswered.
 */
#ifndef RB_REDUCE_H
#define RB_REDUCE_H

#include <stdint.h>

#include "rad.h"
#include "wire.h"

typedef struct reduce_node {
    int *shares;       /* the shares the node's sum holds, increasing (its own first of all) */
    int nshares;
    int children_in;   /* children whose sums were added */
    uint64_t bytes;    /* the most one process of the subtree moved this iteration, as reported */
    uint64_t own;      /* this process's bytes on peer links this iteration */
} reduce_node_t;

typedef void reduce_log_fn(void *ud, const char *line);

/* Start a node for it: shares {it->share}, no bytes. */
void reduce_node_init(reduce_node_t *nd, const wire_iterate_t *it);
void reduce_node_free(reduce_node_t *nd);

/* Take it->children's sums from listener lfd until all are in or
 * t0 + it->wait_ms, adding each to d (wire_result_merge: d unchanged by a
 * sum that does not fit) and its shares to nd. log (may be NULL) gets one
 * line per sum refused or child missing. */
void reduce_collect(int lfd, const wire_iterate_t *it, const wire_dims_t *dims, uint32_t max_frame, double t0,
                    rad_delta_t *d, reduce_node_t *nd, reduce_log_fn *log, void *ud);

/* Seal res (the node's sum, its shares set) for it->parent and send it
 * there, waiting for the parent's PartialTaken until t0 +
 * it->parent_wait_ms. 0 when the parent took it; else RB_E* with err
 * (the caller sends res to the coordinator instead). Adds the link's
 * bytes to nd->own. */
int reduce_send_up(const wire_iterate_t *it, const wire_result_t *res, const wire_dims_t *dims, uint32_t max_frame,
                   double t0, reduce_node_t *nd, rb_err_t *err);

#endif
