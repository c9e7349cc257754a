/*
 * wire_seal.c - the sealed session's key schedule and frame sealing
 * (wire_seal.h). libsodium does the cryptography: crypto_box's X25519
 * (crypto_scalarmult), BLAKE2b (crypto_generichash) for the transcript,
 * HMAC-SHA256 keyed with the token (a key of any length), crypto_kdf for
 * the three subkeys and crypto_aead_chacha20poly1305_ietf for the frames.
 *
 * Why the token is mixed in through HMAC and not used as a key directly:
 * a token file holds 16 to 4096 bytes, and HMAC takes a key of any length.
 * Why the proof is derived from q as well as from the token: it binds the
 * proof to this connection's key exchange, so a proof seen on one
 * connection is worthless on any other, and a relay that put its own key
 * in the Hello would need the token to make the proof that goes with it.
 */
#include "wire_seal.h"

#include <sodium.h>
#include <string.h>

#define WIRE__KDF_CTX "radbake2" /* crypto_kdf_CONTEXTBYTES = 8 */
#define WIRE__KDF_P2S 1
#define WIRE__KDF_S2P 2
#define WIRE__KDF_PROOF 3

int wire_kx_new(wire_kx_t *kx)
{
    if (sodium_init() < 0)
        return RB_EIO;
    randombytes_buf(kx->sk, sizeof kx->sk);
    return crypto_scalarmult_base(kx->pk, kx->sk) == 0 ? 0 : RB_EIO;
}

void wire_kx_wipe(wire_kx_t *kx)
{
    sodium_memzero(kx, sizeof *kx);
}

void wire_session_wipe(wire_session_t *s)
{
    sodium_memzero(s, sizeof *s);
}

static void wire__hash_str(crypto_generichash_state *h, const char *s)
{
    uint8_t n = (uint8_t)strlen(s); /* names are at most WIRE_MAX_NAME bytes */
    crypto_generichash_update(h, &n, 1);
    crypto_generichash_update(h, (const uint8_t *)s, n);
}

/* Every field of the Hello and the Challenge, each length-prefixed so no
 * two transcripts encode alike. */
static void wire__transcript(uint8_t t[32], const wire_hello_t *h, const wire_challenge_t *c)
{
    static const char tag[] = "radbake handshake v2";
    crypto_generichash_state st;
    crypto_generichash_init(&st, NULL, 0, 32);
    crypto_generichash_update(&st, (const uint8_t *)tag, sizeof tag);
    /* peer_port too: a relay that changed it would send a worker's
     * children elsewhere. */
    uint8_t head[7] = {(uint8_t)h->role, (uint8_t)((uint32_t)h->threads >> 24), (uint8_t)((uint32_t)h->threads >> 16),
                       (uint8_t)((uint32_t)h->threads >> 8), (uint8_t)h->threads,
                       (uint8_t)((uint32_t)h->peer_port >> 8), (uint8_t)h->peer_port};
    crypto_generichash_update(&st, head, sizeof head);
    wire__hash_str(&st, h->name);
    wire__hash_str(&st, h->software);
    crypto_generichash_update(&st, h->kx, WIRE_KX_BYTES);
    crypto_generichash_update(&st, c->nonce, WIRE_NONCE_BYTES);
    uint8_t req = (uint8_t)(c->token_required != 0);
    crypto_generichash_update(&st, &req, 1);
    crypto_generichash_update(&st, c->kx, WIRE_KX_BYTES);
    crypto_generichash_final(&st, t, 32);
}

int wire_session_derive(wire_session_t *s, wire_side_t side, const wire_token_t *tok, const wire_kx_t *mine,
                        const wire_hello_t *h, const wire_challenge_t *c, rb_err_t *err)
{
    memset(s, 0, sizeof *s);
    if (sodium_init() < 0)
        return rb_err_set(err, RB_EIO, "libsodium cannot initialise");
    if (!tok || tok->len == 0 || !c->token_required)
        return rb_err_set(err, RB_EINVAL, "a sealed session needs a token on both sides");
    const uint8_t *theirs = side == WIRE_SIDE_PEER ? c->kx : h->kx;
    uint8_t q[crypto_scalarmult_BYTES], t[32], k[crypto_kdf_KEYBYTES];
    /* crypto_scalarmult refuses a result of all zeros: the other side sent
     * a low-order point, which would make q known to anyone. */
    if (crypto_scalarmult(q, mine->sk, theirs) != 0)
        return rb_err_set(err, RB_EINVAL, "%s.kx is not a usable X25519 key", side == WIRE_SIDE_PEER ? "Challenge" : "Hello");
    wire__transcript(t, h, c);
    crypto_auth_hmacsha256_state hm;
    int rc = crypto_auth_hmacsha256_init(&hm, tok->key, tok->len) == 0 &&
                     crypto_auth_hmacsha256_update(&hm, q, sizeof q) == 0 &&
                     crypto_auth_hmacsha256_update(&hm, t, sizeof t) == 0 && crypto_auth_hmacsha256_final(&hm, k) == 0
                 ? 0
                 : RB_EIO;
    sodium_memzero(&hm, sizeof hm);
    sodium_memzero(q, sizeof q);
    uint8_t p2s[WIRE_KEY_BYTES], s2p[WIRE_KEY_BYTES];
    if (rc == 0 && (crypto_kdf_derive_from_key(p2s, sizeof p2s, WIRE__KDF_P2S, WIRE__KDF_CTX, k) != 0 ||
                    crypto_kdf_derive_from_key(s2p, sizeof s2p, WIRE__KDF_S2P, WIRE__KDF_CTX, k) != 0 ||
                    crypto_kdf_derive_from_key(s->proof, sizeof s->proof, WIRE__KDF_PROOF, WIRE__KDF_CTX, k) != 0))
        rc = RB_EIO;
    sodium_memzero(k, sizeof k);
    if (rc == 0) {
        memcpy(s->tx.k, side == WIRE_SIDE_PEER ? p2s : s2p, WIRE_KEY_BYTES);
        memcpy(s->rx.k, side == WIRE_SIDE_PEER ? s2p : p2s, WIRE_KEY_BYTES);
    }
    sodium_memzero(p2s, sizeof p2s);
    sodium_memzero(s2p, sizeof s2p);
    if (rc != 0) {
        wire_session_wipe(s);
        return rb_err_set(err, RB_EIO, "libsodium failed to derive the session keys");
    }
    return 0;
}

int wire_session_verify(const wire_session_t *s, const wire_auth_t *a)
{
    return a->has_mac && crypto_verify_32(s->proof, a->mac) == 0 ? 0 : RB_EINVAL;
}

/* The frame counter as the 12-byte IETF nonce: 4 zero bytes, then the
 * counter little-endian. Each direction has its own key, so a counter
 * value is never used twice under one key. */
static void wire__nonce(uint8_t nonce[crypto_aead_chacha20poly1305_IETF_NPUBBYTES], uint64_t n)
{
    memset(nonce, 0, crypto_aead_chacha20poly1305_IETF_NPUBBYTES);
    for (int i = 0; i < 8; i++)
        nonce[4 + i] = (uint8_t)(n >> (8 * i));
}

static void wire__be32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v >> 24);
    p[1] = (uint8_t)(v >> 16);
    p[2] = (uint8_t)(v >> 8);
    p[3] = (uint8_t)v;
}

/* Seal frame[0..len) (header + payload) in place; frame has room for the
 * tag after it. */
static int wire__seal(wire_key_t *k, uint8_t *frame, size_t len, rb_err_t *err)
{
    if (len < WIRE_HEADER_BYTES)
        return rb_err_set(err, RB_EINVAL, "seal: not a frame (%zu bytes)", len);
    size_t n = len - WIRE_HEADER_BYTES;
    uint32_t head = (uint32_t)frame[0] << 24 | (uint32_t)frame[1] << 16 | (uint32_t)frame[2] << 8 | frame[3];
    if (head != n || n + WIRE_SEAL_BYTES > WIRE_MAX_FRAME_LIMIT)
        return rb_err_set(err, RB_EINVAL, "seal: not one whole frame (header %u, %zu bytes)", head, n);
    if (sodium_init() < 0)
        return rb_err_set(err, RB_EIO, "libsodium cannot initialise");
    wire__be32(frame, (uint32_t)(n + WIRE_SEAL_BYTES));
    uint8_t nonce[crypto_aead_chacha20poly1305_IETF_NPUBBYTES];
    wire__nonce(nonce, k->n);
    unsigned long long clen = 0;
    crypto_aead_chacha20poly1305_ietf_encrypt(frame + WIRE_HEADER_BYTES, &clen, frame + WIRE_HEADER_BYTES, n, frame,
                                              WIRE_HEADER_BYTES, NULL, nonce, k->k);
    k->n++;
    return 0;
}

int wire_seal_buf(wire_key_t *k, wire_buf_t *b, size_t off, rb_err_t *err)
{
    if (off > b->len)
        return rb_err_set(err, RB_EINVAL, "seal: offset %zu past the buffer's %zu bytes", off, b->len);
    if (b->len + WIRE_SEAL_BYTES > b->cap) {
        b->data = rb_realloc(b->data, b->len + WIRE_SEAL_BYTES);
        b->cap = b->len + WIRE_SEAL_BYTES;
    }
    int rc = wire__seal(k, b->data + off, b->len - off, err);
    if (rc == 0)
        b->len += WIRE_SEAL_BYTES;
    return rc;
}

int wire_seal_to(wire_key_t *k, uint8_t *buf, size_t cap, size_t *len, rb_err_t *err)
{
    if (*len > cap || cap - *len < WIRE_SEAL_BYTES)
        return rb_err_set(err, RB_ELIMIT, "seal: a %zu-byte frame and its tag do not fit %zu bytes", *len, cap);
    int rc = wire__seal(k, buf, *len, err);
    if (rc == 0)
        *len += WIRE_SEAL_BYTES;
    return rc;
}

int wire_open(wire_key_t *k, uint8_t *p, size_t len, uint64_t frame_no, size_t *plain, rb_err_t *err)
{
    *plain = 0;
    if (len < WIRE_SEAL_BYTES || len > WIRE_MAX_FRAME_LIMIT)
        return rb_err_set(err, RB_EPARSE, "frame %llu: %zu bytes, too short to be sealed", (unsigned long long)frame_no,
                          len);
    if (sodium_init() < 0)
        return rb_err_set(err, RB_EIO, "libsodium cannot initialise");
    uint8_t head[WIRE_HEADER_BYTES], nonce[crypto_aead_chacha20poly1305_IETF_NPUBBYTES];
    wire__be32(head, (uint32_t)len);
    wire__nonce(nonce, k->n);
    unsigned long long mlen = 0;
    if (crypto_aead_chacha20poly1305_ietf_decrypt(p, &mlen, NULL, p, len, head, sizeof head, nonce, k->k) != 0)
        return rb_err_set(err, RB_EPARSE,
                          "frame %llu: does not open (tampered with, replayed, reordered, or not sealed with this "
                          "session's key)",
                          (unsigned long long)frame_no);
    k->n++;
    *plain = (size_t)mlen;
    return 0;
}

int wire_reader_open(wire_reader_t *r, wire_key_t *rx, rb_err_t *err)
{
    if (!r->ready)
        return rb_err_set(err, RB_EINVAL, "no frame to open");
    uint8_t empty[1];
    size_t plain;
    int rc = wire_open(rx, r->buf ? r->buf : empty, r->len, r->frames, &plain, err);
    if (rc != 0) {
        r->failed = 1; /* the stream is over: nothing after it can be trusted */
        return rc;
    }
    r->len = plain;
    return 0;
}
