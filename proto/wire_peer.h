/*
 * wire_peer.h - peer links: the reduction tree's worker-to-worker
 * connections, and the seal of the partial sums that travel on them
 * (docs/protocol.md "Peer links (reduction tree)").
 *
 * A peer link carries one partial sum: the child connects to its parent's
 * listener (Iterate.parent), sends one Partial frame, the parent answers
 * one PartialTaken frame and both close. Frames are the length-prefixed
 * Envelopes of wire.h, in clear: there is no handshake and no token. What
 * needs protecting is inside the Partial, sealed by itself with the
 * iteration's key (Iterate.tree_key), which each worker got from the
 * coordinator over its own sealed link. wire_order is not used here: the
 * link's order is one frame each way.
 *
 * Usage, a child (a tree node with a parent; its sum in `sum`):
 *
 *     wire_msg_t p, t;
 *     size_t n;
 *     wire_partial_seal(it->tree_key, &sum, it->share, it->parent_share, &dims,
 *                       max_frame - WIRE_PARTIAL_OVERHEAD, &p, &err);
 *     int fd = wire_peer_connect(it->parent, left_ms, &err);
 *     wire_peer_send(fd, &p, NULL, max_frame, left_ms, &err);
 *     wire_peer_recv(fd, NULL, WIRE_MIN_FRAME, left_ms, &t, &n, &err);  // PartialTaken
 *     close(fd);
 *     wire_msg_clear(&p);
 *
 * A parent (its listener opened once, its port sent as Hello.peer_port):
 *
 *     int lfd = wire_peer_listen(NULL, 0, &port, &err);
 *     ...
 *     int fd = wire_peer_accept(lfd, left_ms, &err);
 *     wire_peer_recv(fd, NULL, max_frame, left_ms, &m, &n, &err);      // a Partial
 *     // which child, which iteration: the caller's to check, then
 *     wire_partial_open(it->tree_key, &m.partial, &dims, max_frame, &r, &err);
 *     wire_msg_t t = {.type = WIRE_PARTIAL_TAKEN,
 *                     .partial_taken = {m.partial.job_id, m.partial.iteration, m.partial.share}};
 *     wire_peer_send(fd, &t, NULL, WIRE_MIN_FRAME, left_ms, &err);
 *     close(fd);
 *
 * Timeouts are in milliseconds from the call, < 0 for none. Every wait is
 * a poll(), and sends and receives use MSG_DONTWAIT, so they keep their
 * deadline on a blocking socket too.
 *
 * Errors: a negative RB_E* with err naming the address or the share:
 * RB_ECONN (cannot connect, the link closed), RB_ETIMEOUT, RB_ELIMIT (a
 * frame over the limit, refused on its header), RB_EPARSE / RB_EINVAL (a
 * frame that does not decode or validate, a seal that does not open).
 *
 * Thread safety: no state; distinct sockets from distinct threads.
 */
#ifndef RB_WIRE_PEER_H
#define RB_WIRE_PEER_H

#include <stddef.h>
#include <stdint.h>

#include "rb.h"
#include "wire.h"

/* What a Partial adds to the IterationResult frame it seals (its own
 * fields, the tag, the Envelope's): a sum sealed within max_frame -
 * WIRE_PARTIAL_OVERHEAD makes a Partial within max_frame. */
#define WIRE_PARTIAL_OVERHEAD 64

/* ---- sockets ---------------------------------------------------------------------- */

/* A listening TCP socket for partial sums, non-blocking, CLOEXEC, with
 * SO_REUSEADDR, on host (NULL or "": every IPv4 address, 0.0.0.0, the
 * first passive address getaddrinfo gives; "::" for IPv6) and port (0:
 * any free one); *bound (may be NULL) gets the port. Returns the fd, or
 * RB_EINVAL (a bad port or host) / RB_ECONN with err ("cannot listen on
 * 0.0.0.0:7744: Address already in use"). */
int wire_peer_listen(const char *host, int port, int *bound, rb_err_t *err);

/* Accept one connection from listener lfd within timeout_ms (poll). Returns
 * the (blocking, CLOEXEC) fd, RB_ETIMEOUT, or RB_ECONN. The accepted socket
 * gets no special options. A connection reset before it is accepted is
 * skipped (the wait goes on). */
int wire_peer_accept(int lfd, int timeout_ms, rb_err_t *err);

/* Connect to "HOST:PORT" (wire_parse_hostport) within timeout_ms. Returns
 * a blocking CLOEXEC fd with TCP_NODELAY (a Partial's last segment must
 * not wait for an ACK), or RB_EINVAL (a malformed address), RB_ECONN or
 * RB_ETIMEOUT, err naming the address. */
int wire_peer_connect(const char *hostport, int timeout_ms, rb_err_t *err);

/* Send one plain frame within timeout_ms (poll on POLLOUT; a partial write
 * resumes). Checks m (wire_check with dims, may be NULL) and refuses
 * (RB_ELIMIT) a frame above max_frame (0: WIRE_DEFAULT_MAX_FRAME) before
 * sending anything. Returns the frame's bytes (header included, > 0), or
 * RB_EINVAL / RB_ELIMIT / RB_ETIMEOUT / RB_ECONN. A send that fails
 * half-way leaves the link unusable: close it. */
long wire_peer_send(int fd, const wire_msg_t *m, const wire_dims_t *dims, uint32_t max_frame, int timeout_ms,
                    rb_err_t *err);

/* Receive one plain frame within timeout_ms: refuses a length above
 * max_frame (0: WIRE_DEFAULT_MAX_FRAME) on its header, before any of its
 * payload is read; decodes with wire_decode and dims (validation included)
 * into *m (the caller wire_msg_clear's it; WIRE_NONE on failure). Reads no
 * byte past the frame. *bytes (may be NULL) gets the bytes read, the
 * whole frame's size on success. Returns 0, RB_ETIMEOUT, RB_ECONN (closed,
 * before or inside the frame), RB_EPARSE / RB_ELIMIT / RB_EINVAL. */
int wire_peer_recv(int fd, const wire_dims_t *dims, uint32_t max_frame, int timeout_ms, wire_msg_t *m, size_t *bytes,
                   rb_err_t *err);

/* ---- the seal of a partial sum ------------------------------------------------------ */

/* Seal res as a Partial: out gets type WIRE_PARTIAL, job_id and iteration
 * from res, share, parent_share, and sealed (malloc'd; wire_msg_clear):
 * ChaCha20-Poly1305 IETF of res's whole encoded frame (as wire_encode
 * writes it: length and Envelope) with
 *
 *     key   = key (the iteration's, fresh per iteration)
 *     nonce = share (4 B big-endian) || 8 zero bytes
 *     ad    = job_id (8 B BE) || iteration (4 B BE) || share (4 B BE) || parent_share (4 B BE)
 *
 * The nonce is unique because the key is fresh per iteration and each
 * share seals once per iteration: a share sealed twice under one key (a
 * share redone with the same index and key) would reuse it. Returns 0, or
 * out WIRE_NONE and RB_EINVAL (res fails wire_check with dims, share or
 * parent_share out of range or equal, the key all zero), RB_ELIMIT (the
 * encoded result above max_frame, 0: WIRE_DEFAULT_MAX_FRAME), RB_EIO
 * (libsodium cannot initialise). */
int wire_partial_seal(const uint8_t key[WIRE_TREE_KEY_BYTES], const wire_result_t *res, int share, int parent_share,
                      const wire_dims_t *dims, uint32_t max_frame, wire_msg_t *out, rb_err_t *err);

/* Open p with key: checks p's fields (wire_check), refuses a sum above
 * max_frame (0: WIRE_DEFAULT_MAX_FRAME) before opening, verifies the tag
 * (RB_EINVAL "Partial from share 3: the seal does not open (wrong key or
 * altered)": so a changed job_id, iteration, share or parent_share does
 * not open either), decodes the inner frame with wire_decode and dims
 * (full validation) and checks that it is an IterationResult whose job_id
 * and iteration equal p's. out gets the result (type WIRE_RESULT;
 * wire_msg_clear frees it). Returns 0, or out WIRE_NONE and RB_EINVAL /
 * RB_EPARSE / RB_ELIMIT / RB_EIO, err naming p's share. */
int wire_partial_open(const uint8_t key[WIRE_TREE_KEY_BYTES], const wire_partial_t *p, const wire_dims_t *dims,
                      uint32_t max_frame, wire_msg_t *out, rb_err_t *err);

#endif
