/*
 * reduce.c - a worker's node of the reduction tree (reduce.h): the
 * children's sums in over the peer listener, the node's sum out to its
 * parent.
 *
 * One peer link per sum: the child connects, sends its Partial, the parent
 * answers PartialTaken once the sum is added, and both close. Nothing is
 * kept between iterations, so a link that failed costs nothing the next
 * time; a connection left from an earlier iteration (a child that gave up
 * waiting) names that iteration and is dropped unanswered.
 */
#include "reduce.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "rb.h"
#include "wire_peer.h"

#define REDUCE_TAKEN_MS 1000 /* the parent's answer to one child, once its sum is added */
#define REDUCE_FRAME_MS 2000 /* a child's Partial, from its connection (64 MiB at 256 Mb/s) */

void reduce_node_init(reduce_node_t *nd, const wire_iterate_t *it)
{
    memset(nd, 0, sizeof *nd);
    nd->shares = rb_malloc(sizeof *nd->shares);
    nd->shares[0] = it->share;
    nd->nshares = 1;
}

void reduce_node_free(reduce_node_t *nd)
{
    free(nd->shares);
    memset(nd, 0, sizeof *nd);
}

static int ms_until(double deadline)
{
    double ms = (deadline - rb_now()) * 1000.0;
    return ms <= 0 ? 0 : ms > 3.6e6 ? 3600000 : (int)ms + 1;
}

static void say(reduce_log_fn *log, void *ud, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
static void say(reduce_log_fn *log, void *ud, const char *fmt, ...)
{
    if (!log)
        return;
    char line[640];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(line, sizeof line, fmt, ap);
    va_end(ap);
    log(ud, line);
}

/* 1 if the increasing lists a and b share an element. */
static int overlap(const int *a, int na, const int *b, int nb)
{
    for (int i = 0, j = 0; i < na && j < nb;) {
        if (a[i] == b[j])
            return 1;
        a[i] < b[j] ? i++ : j++;
    }
    return 0;
}

/* nd->shares += b (disjoint, both increasing). */
static void add_shares(reduce_node_t *nd, const int *b, int nb)
{
    int n = nd->nshares + nb, *m = rb_malloc((size_t)n * sizeof *m);
    for (int i = 0, j = 0, k = 0; k < n; k++)
        m[k] = j == nb || (i < nd->nshares && nd->shares[i] < b[j]) ? nd->shares[i++] : b[j++];
    free(nd->shares);
    nd->shares = m;
    nd->nshares = n;
}

/* Which of it->children share is, -1 if none. */
static int child_slot(const wire_iterate_t *it, int share)
{
    for (int c = 0; c < it->nchildren; c++)
        if (it->children[c] == share)
            return c;
    return -1;
}

/* One child's Partial on fd: checked, opened, added to d. 0 if taken. */
static int take_one(int fd, const wire_iterate_t *it, const wire_dims_t *dims, uint32_t max_frame, double deadline,
                    rad_delta_t *d, reduce_node_t *nd, const int *got, int *slot, rb_err_t *err)
{
    wire_msg_t m = {.type = WIRE_NONE}, r = {.type = WIRE_NONE};
    size_t nb = 0;
    /* A child connects with its sum ready: the frame follows at once. A
     * connection that sends nothing holds the node REDUCE_FRAME_MS at
     * most, not its whole wait. */
    int rc = wire_peer_recv(fd, dims, max_frame, RB_MIN(ms_until(deadline), REDUCE_FRAME_MS), &m, &nb, err);
    nd->own += nb;
    if (rc < 0)
        return rc;
    const wire_partial_t *p = &m.partial;
    if (m.type != WIRE_PARTIAL) {
        rc = rb_err_set(err, RB_EINVAL, "a %s instead of a Partial", wire_type_name(m.type));
    } else if (p->job_id != it->job_id || p->iteration != it->iteration || p->parent_share != it->share) {
        rc = rb_err_set(err, RB_EINVAL, "a Partial for job %llu iteration %d parent %d, not this node's (%llu, %d, %d)",
                        (unsigned long long)p->job_id, p->iteration, p->parent_share,
                        (unsigned long long)it->job_id, it->iteration, it->share);
    } else if ((*slot = child_slot(it, p->share)) < 0 || got[*slot]) {
        rc = rb_err_set(err, RB_EINVAL, "a Partial from share %d, not a child still awaited", p->share);
    } else if ((rc = wire_partial_open(it->tree_key, p, dims, max_frame, &r, err)) == 0) {
        const wire_result_t *res = &r.result;
        int has = 0;
        for (int i = 0; i < res->nshares; i++)
            has |= res->shares[i] == p->share;
        if (res->exp != it->exp || !has || overlap(res->shares, res->nshares, nd->shares, nd->nshares))
            rc = rb_err_set(err, RB_EINVAL, "the sum from share %d does not fit (exponent %d, %d shares)", p->share,
                            res->exp, res->nshares);
        else if ((rc = wire_result_merge(res, d, it->has_ambient, err)) == 0) {
            add_shares(nd, res->shares, res->nshares);
            if (res->peer_bytes > nd->bytes)
                nd->bytes = res->peer_bytes;
            /* taken: the child need not send it to the coordinator. An
             * answer that is lost makes the child send it there too;
             * the coordinator then counts the first and redoes the rest
             * (docs/protocol.md), never both. */
            wire_msg_t t = {.type = WIRE_PARTIAL_TAKEN};
            t.partial_taken.job_id = it->job_id;
            t.partial_taken.iteration = it->iteration;
            t.partial_taken.share = p->share;
            rb_err_t terr;
            long sent = wire_peer_send(fd, &t, NULL, max_frame, REDUCE_TAKEN_MS, &terr);
            if (sent > 0)
                nd->own += (uint64_t)sent;
        }
    }
    wire_msg_clear(&r);
    wire_msg_clear(&m);
    return rc;
}

void reduce_collect(int lfd, const wire_iterate_t *it, const wire_dims_t *dims, uint32_t max_frame, double t0,
                    rad_delta_t *d, reduce_node_t *nd, reduce_log_fn *log, void *ud)
{
    double deadline = t0 + it->wait_ms / 1000.0;
    int got[WIRE_MAX_CHILDREN] = {0};
    while (nd->children_in < it->nchildren) {
        int left = ms_until(deadline);
        if (left <= 0 || lfd < 0)
            break;
        rb_err_t err = {{0}};
        int fd = wire_peer_accept(lfd, left, &err);
        if (fd == RB_ETIMEOUT)
            break;
        if (fd < 0) {
            say(log, ud, "iteration %d: peer listener: %s", it->iteration, err.msg);
            break;
        }
        int slot = -1;
        uint64_t before = nd->own;
        if (take_one(fd, it, dims, max_frame, deadline, d, nd, got, &slot, &err) == 0) {
            got[slot] = 1;
            nd->children_in++;
        } else if (err.code != RB_ECONN || nd->own != before) {
            say(log, ud, "iteration %d: a partial sum refused: %s", it->iteration, err.msg);
        } /* else closed without a byte: the coordinator's probe, a port scan */
        close(fd);
    }
    for (int c = 0; c < it->nchildren; c++)
        if (!got[c])
            say(log, ud, "iteration %d: share %d's sum did not come within %d ms: sent on without it", it->iteration,
                it->children[c], it->wait_ms);
}

int reduce_send_up(const wire_iterate_t *it, const wire_result_t *res, const wire_dims_t *dims, uint32_t max_frame,
                   double t0, reduce_node_t *nd, rb_err_t *err)
{
    double deadline = t0 + it->parent_wait_ms / 1000.0;
    wire_msg_t p = {.type = WIRE_NONE}, a = {.type = WIRE_NONE};
    int rc = wire_partial_seal(it->tree_key, res, it->share, it->parent_share, dims,
                               max_frame - WIRE_PARTIAL_OVERHEAD, &p, err);
    if (rc < 0)
        return rc;
    int fd = wire_peer_connect(it->parent, RB_MAX(ms_until(deadline), 1), err);
    if (fd < 0) {
        wire_msg_clear(&p);
        return fd;
    }
    long sent = wire_peer_send(fd, &p, NULL, max_frame, RB_MAX(ms_until(deadline), 1), err);
    wire_msg_clear(&p);
    if (sent < 0) {
        close(fd);
        return (int)sent;
    }
    nd->own += (uint64_t)sent;
    size_t nb = 0;
    rc = wire_peer_recv(fd, NULL, WIRE_MIN_FRAME, RB_MAX(ms_until(deadline), 1), &a, &nb, err);
    nd->own += nb;
    close(fd);
    if (rc == 0 && (a.type != WIRE_PARTIAL_TAKEN || a.partial_taken.job_id != it->job_id ||
                    a.partial_taken.iteration != it->iteration || a.partial_taken.share != it->share))
        rc = rb_err_set(err, RB_EINVAL, "the parent %s answered with something else than taking share %d",
                        it->parent, it->share);
    wire_msg_clear(&a);
    return rc;
}
