/*
 * wire_auth.c - the handshake's inputs (wire.h): the shared token file,
 * the server's nonce, and the loopback rule for servers without a token.
 * What is done with the token (the proofs, the session's keys) is
 * wire_seal.c's. libsodium gives randombytes_buf and sodium_memzero.
 */
#include "wire.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <sodium.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

const char *wire_token_path(const char *opt)
{
    if (opt && *opt)
        return opt;
    const char *env = getenv("RADBAKE_TOKEN_FILE");
    return env && *env ? env : NULL;
}

int wire_token_load(const char *path, wire_token_t *tok, rb_err_t *warn, rb_err_t *err)
{
    memset(tok, 0, sizeof *tok);
    if (warn)
        warn->msg[0] = 0;
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    if (fd < 0)
        return rb_err_set(err, RB_EIO, "token file %s: %s", path, strerror(errno));
    struct stat st;
    if (fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
        close(fd);
        return rb_err_set(err, RB_EIO, "token file %s: not a regular file", path);
    }
    /* One byte more than the limit tells "too long" from "at the limit". */
    uint8_t buf[WIRE_TOKEN_MAX + 1];
    size_t n = 0;
    while (n < sizeof buf) {
        ssize_t r = read(fd, buf + n, sizeof buf - n);
        if (r < 0 && errno == EINTR)
            continue;
        if (r < 0) {
            int e = errno;
            close(fd);
            sodium_memzero(buf, sizeof buf);
            return rb_err_set(err, RB_EIO, "token file %s: %s", path, strerror(e));
        }
        if (r == 0)
            break;
        n += (size_t)r;
    }
    close(fd);
    if (n > WIRE_TOKEN_MAX) {
        sodium_memzero(buf, sizeof buf);
        return rb_err_set(err, RB_ELIMIT, "token file %s: longer than %d bytes", path, WIRE_TOKEN_MAX);
    }
    /* Editors add a newline; "echo secret > file" too. */
    while (n > 0 && (buf[n - 1] == '\n' || buf[n - 1] == '\r' || buf[n - 1] == ' ' || buf[n - 1] == '\t'))
        n--;
    if (n == 0)
        return rb_err_set(err, RB_EEMPTY, "token file %s is empty", path);
    if (n < WIRE_TOKEN_MIN) {
        sodium_memzero(buf, sizeof buf);
        return rb_err_set(err, RB_ELIMIT, "token file %s: %zu bytes, want at least %d", path, n, WIRE_TOKEN_MIN);
    }
    memcpy(tok->key, buf, n);
    tok->len = n;
    sodium_memzero(buf, sizeof buf);
    if (warn && (st.st_mode & (S_IRWXG | S_IRWXO)))
        rb_err_set(warn, 0, "token file %s is accessible to %s (mode %03o); chmod 600 it", path,
                   (st.st_mode & S_IRWXO) ? "everyone" : "its group", (unsigned)(st.st_mode & 0777));
    return 0;
}

void wire_token_wipe(wire_token_t *tok)
{
    if (tok)
        sodium_memzero(tok, sizeof *tok);
}

/* sodium_init is idempotent and thread-safe; it returns 1 when already
 * initialised. */
static int wire__sodium(void)
{
    return sodium_init() < 0 ? RB_EIO : 0;
}

int wire_nonce(uint8_t nonce[WIRE_NONCE_BYTES])
{
    if (wire__sodium() != 0)
        return RB_EIO;
    randombytes_buf(nonce, WIRE_NONCE_BYTES);
    return 0;
}

int wire_peer_is_loopback(const struct sockaddr *sa)
{
    if (!sa)
        return 0;
    if (sa->sa_family == AF_INET) {
        const struct sockaddr_in *in = (const struct sockaddr_in *)sa;
        return (ntohl(in->sin_addr.s_addr) >> 24) == 127;
    }
    if (sa->sa_family == AF_INET6) {
        const struct sockaddr_in6 *in6 = (const struct sockaddr_in6 *)sa;
        const uint8_t *a = in6->sin6_addr.s6_addr;
        if (IN6_IS_ADDR_LOOPBACK(&in6->sin6_addr))
            return 1;
        return IN6_IS_ADDR_V4MAPPED(&in6->sin6_addr) && a[12] == 127;
    }
    return 0;
}
