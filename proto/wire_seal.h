/*
 * wire_seal.h - sealed sessions: the key schedule of the mutual token
 * handshake and the per-frame authenticated encryption that every frame
 * after it goes through (docs/protocol.md "Sealed sessions").
 *
 * The handshake (a server with a token; without one nothing is sealed and
 * only loopback peers are let in):
 *
 *     peer   -> server  Hello     {role, name, software, threads, kx = peer's X25519 key, peer_port}
 *     server -> peer    Challenge {nonce, token_required = 1, kx = server's X25519 key}
 *         both:  q = X25519(own secret, the other's kx)
 *                T = BLAKE2b-256(every field of Hello and Challenge)
 *                K = HMAC-SHA256(key = token, q || T)
 *                peer->server key, server->peer key, peer proof = KDF(K, 1 / 2 / 3)
 *     peer   -> server  Auth      {mac = peer proof}            (clear)
 *     server -> peer    Welcome                                 (sealed)
 *     ... every later frame, both ways, sealed
 *
 * The peer proves the token with its proof, the server by sealing the
 * Welcome with a key only the token gives. Both ephemeral keys are fresh
 * per connection, so a recorded handshake replayed gets a different K; a
 * relay that forwards a real handshake cannot compute q, so it can neither
 * read the session nor inject into it; a relay that substitutes its own
 * keys changes T and q and fails the proofs.
 *
 * A sealed frame keeps the 4-byte length header, now the length of the
 * ciphertext: ChaCha20-Poly1305 (IETF) of the Envelope, WIRE_SEAL_BYTES
 * longer, with the header as associated data and the direction's frame
 * counter (from 0) as the nonce. A flipped bit, a reordered, replayed,
 * dropped or truncated frame does not open.
 *
 * Usage, the peer's side:
 *
 *     wire_kx_t kx;  wire_kx_new(&kx);  memcpy(hello.kx, kx.pk, WIRE_KX_BYTES);
 *     ... send Hello, receive Challenge ...
 *     wire_session_t s;
 *     wire_session_derive(&s, WIRE_SIDE_PEER, &tok, &kx, &hello, &challenge, &err);
 *     memcpy(auth.mac, s.proof, WIRE_MAC_BYTES); ... send Auth (clear)
 *     ... every frame received from now: wire_reader_open(&rd, &s.rx, &err) before wire_decode
 *     ... every frame sent: wire_frame_encode(m, ..., max_frame - WIRE_SEAL_BYTES, &b, ...), then
 *         wire_seal_buf(&s.tx, &b, 0, &err)
 *
 * The server's side is the same with WIRE_SIDE_SERVER, wire_session_verify
 * on the Auth, and its first sealed frame the Welcome.
 *
 * Thread safety: a wire_key_t counts frames: one sender (or one lock) per
 * direction. Secrets are wiped with wire_kx_wipe / wire_session_wipe.
 */
#ifndef RB_WIRE_SEAL_H
#define RB_WIRE_SEAL_H

#include <stddef.h>
#include <stdint.h>

#include "wire.h"

#define WIRE_SEAL_BYTES 16 /* what sealing adds to a frame's payload (the tag) */
#define WIRE_KEY_BYTES 32

/* One direction of a session: its key and the number of the next frame. */
typedef struct wire_key {
    uint8_t k[WIRE_KEY_BYTES];
    uint64_t n;
} wire_key_t;

/* An ephemeral X25519 key pair, fresh per connection. */
typedef struct wire_kx {
    uint8_t pk[WIRE_KX_BYTES];
    uint8_t sk[32];
} wire_kx_t;

typedef struct wire_session {
    wire_key_t tx, rx;              /* this side's sending and receiving directions */
    uint8_t proof[WIRE_MAC_BYTES];  /* the peer's Auth.mac */
} wire_session_t;

/* A fresh key pair. 0, or RB_EIO if libsodium cannot initialise. */
int wire_kx_new(wire_kx_t *kx);
void wire_kx_wipe(wire_kx_t *kx);

/* The session of a handshake seen from side (WIRE_SIDE_PEER: mine is the
 * Hello's kx; WIRE_SIDE_SERVER: the Challenge's). c must require a token.
 * RB_EINVAL if the other side's kx is not a usable X25519 key (a low-order
 * point gives no secret) or the token is empty; RB_EIO if libsodium fails. */
int wire_session_derive(wire_session_t *s, wire_side_t side, const wire_token_t *tok, const wire_kx_t *mine,
                        const wire_hello_t *h, const wire_challenge_t *c, rb_err_t *err);

/* The server's check of the peer's Auth: 0 if it carries the proof
 * (compared in constant time), else RB_EINVAL. */
int wire_session_verify(const wire_session_t *s, const wire_auth_t *a);

void wire_session_wipe(wire_session_t *s);

/* Seal the one frame at b->data[off..b->len) (a header and its payload,
 * as wire_frame_encode appends them) in place: the payload becomes its
 * ciphertext and tag, the header the new length; k->n advances. The
 * caller encodes within its peer's limit less WIRE_SEAL_BYTES. 0, or
 * RB_EINVAL if b holds no whole frame there. */
int wire_seal_buf(wire_key_t *k, wire_buf_t *b, size_t off, rb_err_t *err);

/* The same for a frame of *len bytes in buf[0..cap); *len grows by
 * WIRE_SEAL_BYTES. RB_ELIMIT if it does not fit. */
int wire_seal_to(wire_key_t *k, uint8_t *buf, size_t cap, size_t *len, rb_err_t *err);

/* Open the payload p[0..len) of frame frame_no (len: the header's value)
 * in place: 0 with *plain its Envelope's length and k->n advanced, or
 * RB_EPARSE ("frame 7: does not open: tampered with, replayed, reordered
 * or not sealed") with p's content lost and k unchanged. */
int wire_open(wire_key_t *k, uint8_t *p, size_t len, uint64_t frame_no, size_t *plain, rb_err_t *err);

/* wire_open on the frame r just completed: wire_reader_frame then gives
 * the Envelope. */
int wire_reader_open(wire_reader_t *r, wire_key_t *rx, rb_err_t *err);

#endif
