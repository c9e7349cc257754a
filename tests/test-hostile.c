/*
 * test-hostile.c - the client against a server that lies: a fake
 * coordinator on loopback (tests/wirepeer.h) answers `radbake fetch` with
 * files that no job has, a size past any output's bound, too many files,
 * and the client must write none of them, exit 1 and say why. The wire
 * layer already refuses malformed frames (test-wire.c); these frames are
 * well-formed, only what they ask the client to do is not acceptable.
 */
#include "bake.h"
#include "test.h"
#include "wirepeer.h"

#include <dirent.h>
#include <sodium.h>
#include <stdlib.h>
#include <sys/stat.h>
#include <sys/wait.h>

typedef struct liar_file {
    const char *name;
    uint64_t total; /* announced */
    size_t len;     /* sent in one chunk (zeros) */
} liar_file_t;

/* The fake server's side: one client, its handshake (with tok, or none),
 * its Fetch, then the files as one chunk each (the last marked done). */
static void liar_serve(int lfd, const wire_token_t *tok, const liar_file_t *f, int n)
{
    tp_peer_t p;
    if (tp_accept(lfd, 10000, &p) != 0 || tp_handshake(&p, tok, 1000) != 0)
        _exit(1);
    wire_msg_t m;
    rb_err_t err;
    if (tp_recv(&p, 10000, &m, &err) != 0 || m.type != WIRE_FETCH)
        _exit(2);
    uint64_t job = m.fetch.job_id;
    wire_msg_clear(&m);
    for (int i = 0; i < n; i++) {
        wire_msg_t c = {.type = WIRE_FETCH_CHUNK};
        c.fetch_chunk.job_id = job;
        snprintf(c.fetch_chunk.file, sizeof c.fetch_chunk.file, "%s", f[i].name);
        c.fetch_chunk.total_size = f[i].total;
        c.fetch_chunk.len = f[i].len;
        c.fetch_chunk.data = calloc(1, f[i].len + 1);
        c.fetch_chunk.eof = f[i].len == f[i].total;
        c.fetch_chunk.done = c.fetch_chunk.eof && i == n - 1;
        int rc = tp_send(&p, &c);
        free(c.fetch_chunk.data);
        if (rc != 0)
            break; /* the client hung up: what it should do */
    }
    usleep(200000);
    tp_close(&p);
    _exit(0);
}

/* `radbake fetch 1 -o dir` against the liar; returns the exit code, *out
 * the client's output, *entries what dir holds afterwards. */
static int fetch_from_liar(const liar_file_t *f, int n, const char *dir, char **out, int *entries)
{
    unsetenv("RADBAKE_TOKEN_FILE");
    int port = 0, lfd = tp_listen(&port);
    ASSERT(lfd >= 0);
    pid_t pid = fork();
    ASSERT(pid >= 0);
    if (pid == 0)
        liar_serve(lfd, NULL, f, n);
    close(lfd);
    char cmd[2048];
    snprintf(cmd, sizeof cmd, "%s fetch 1 -o '%s' --server 127.0.0.1:%d", test_bin("radbake"), dir, port);
    int rc = test_run(cmd, out);
    int st;
    ASSERT(waitpid(pid, &st, 0) == pid);
    *entries = 0;
    DIR *d = opendir(dir);
    ASSERT(d);
    for (struct dirent *e; (e = readdir(d));)
        if (strcmp(e->d_name, ".") && strcmp(e->d_name, ".."))
            ++*entries;
    closedir(d);
    return rc;
}

TEST(hostile_fetch_names_sizes_and_counts)
{
    char dir[1024];
    snprintf(dir, sizeof dir, "%s/got", test_tmpdir());
    char *out = NULL;
    int entries;
    /* the honest case first: a job's outputs are written */
    liar_file_t ok[] = {{"report.json", 2, 2}, {"e1m1.bsp", 3, 3}, {"e1m1.lit", 1, 1}};
    ASSERT_EQ(fetch_from_liar(ok, 3, dir, &out, &entries), 0);
    ASSERT_EQ(entries, 3);
    free(out);

    static const struct {
        liar_file_t f[2];
        int n;
        const char *want;
    } bad[] = {
        {{{"Makefile", 4, 4}}, 1, "'Makefile', which is not a job's output"},
        {{{"report.json", 2, 2}, {"evil.sh", 4, 4}}, 2, "'evil.sh', which is not a job's output"},
        {{{"radbake.db", 4, 4}}, 1, "'radbake.db'"},
        {{{"scene.obj.sh", 4, 4}}, 1, "'scene.obj.sh'"},
        {{{"patches.csv", 1ULL << 40, 1024}}, 1, "announced patches.csv as 1099511627776 bytes"},
        {{{"lightmap.hdr", BAKE_OUTPUT_MAX_BYTES + 1, 16}}, 1, "over the 1073741824-byte bound"},
    };
    for (size_t i = 0; i < RB_COUNTOF(bad); i++) {
        snprintf(dir, sizeof dir, "%s/bad%zu", test_tmpdir(), i);
        ASSERT_EQ(fetch_from_liar(bad[i].f, bad[i].n, dir, &out, &entries), 1);
        if (!strstr(out, bad[i].want))
            fprintf(stderr, "case %zu: got \"%s\", want \"%s\"\n", i, out, bad[i].want);
        ASSERT(strstr(out, bad[i].want));
        /* nothing of the refused file, only what came before it */
        ASSERT_EQ(entries, bad[i].n - 1);
        free(out);
    }

    /* more files than any job has: the first 16 written, the rest refused */
    liar_file_t many[20];
    char names[20][32];
    for (int i = 0; i < 20; i++) {
        snprintf(names[i], sizeof names[i], "level%d.bsp", i);
        many[i] = (liar_file_t){names[i], 1, 1};
    }
    snprintf(dir, sizeof dir, "%s/many", test_tmpdir());
    ASSERT_EQ(fetch_from_liar(many, 20, dir, &out, &entries), 1);
    ASSERT(strstr(out, "more than 16 files"));
    ASSERT_EQ(entries, 16);
    free(out);
}

/* A token file others can read: the client and the worker warn, as the
 * server does (deploy/README.md says chmod 600); a private one is quiet. */
TEST(hostile_token_file_mode_warned)
{
    char tok[1024], dir[1024], cmd[4096];
    snprintf(tok, sizeof tok, "%s/token", test_tmpdir());
    FILE *f = fopen(tok, "w");
    ASSERT(f);
    fputs("0123456789abcdef0123456789abcdef\n", f);
    fclose(f);
    liar_file_t ok[] = {{"report.json", 2, 2}};
    wire_token_t t;
    rb_err_t err;
    ASSERT_EQ(wire_token_load(tok, &t, NULL, &err), 0);
    for (int mode = 0; mode < 2; mode++) {
        ASSERT(chmod(tok, mode ? 0644 : 0600) == 0);
        setenv("RADBAKE_TOKEN_FILE", tok, 1);
        int port = 0, lfd = tp_listen(&port);
        ASSERT(lfd >= 0);
        pid_t pid = fork();
        ASSERT(pid >= 0);
        if (pid == 0)
            liar_serve(lfd, &t, ok, 1);
        close(lfd);
        snprintf(dir, sizeof dir, "%s/tok%d", test_tmpdir(), mode);
        snprintf(cmd, sizeof cmd, "%s fetch 1 -o '%s' --server 127.0.0.1:%d", test_bin("radbake"), dir, port);
        char *out = NULL;
        ASSERT_EQ(test_run(cmd, &out), 0);
        int st;
        ASSERT(waitpid(pid, &st, 0) == pid);
        const char *want = "token file";
        ASSERT(mode ? strstr(out, want) && strstr(out, "accessible to everyone (mode 644); chmod 600 it") != NULL
                    : strstr(out, want) == NULL);
        free(out);
        /* the worker, once, against nothing listening */
        snprintf(cmd, sizeof cmd, "%s --server 127.0.0.1:1 --once --token-file '%s'", test_bin("radbake-worker"), tok);
        ASSERT(test_run(cmd, &out) != 0);
        ASSERT(mode ? strstr(out, "accessible to everyone") != NULL : strstr(out, "accessible") == NULL);
        free(out);
    }
    unsetenv("RADBAKE_TOKEN_FILE");
}

/* A fake coordinator that does not hold the token, for each connection:
 * mode 0 asks for no token; mode 1 asks for one, takes whatever proof
 * comes, and sends a Welcome sealed with a key of its own making. */
static void fake_serve(int lfd, int mode, int conns)
{
    for (int k = 0; k < conns; k++) {
        tp_peer_t p;
        if (tp_accept(lfd, 20000, &p) != 0)
            _exit(1);
        wire_msg_t m;
        rb_err_t err;
        if (tp_recv(&p, 5000, &m, &err) != 0 || m.type != WIRE_HELLO)
            _exit(2);
        wire_msg_clear(&m);
        wire_msg_t c = {.type = WIRE_CHALLENGE};
        wire_nonce(c.challenge.nonce);
        c.challenge.token_required = mode == 1;
        wire_kx_t kx;
        wire_kx_new(&kx);
        if (mode == 1)
            memcpy(c.challenge.kx, kx.pk, WIRE_KX_BYTES);
        tp_send(&p, &c);
        /* mode 0: a peer with a token hangs up here, before any Auth */
        if (tp_recv(&p, 5000, &m, &err) == 0) {
            wire_msg_clear(&m);
            if (mode == 1) {
                randombytes_buf(p.sess.tx.k, sizeof p.sess.tx.k);
                p.sealed = 1;
            }
            wire_msg_t w = {.type = WIRE_WELCOME};
            w.welcome.session = 9;
            snprintf(w.welcome.software, sizeof w.welcome.software, "fake");
            w.welcome.heartbeat_ms = 1000;
            w.welcome.max_frame = WIRE_DEFAULT_MAX_FRAME;
            tp_send(&p, &w);
            usleep(300000);
        }
        tp_close(&p);
    }
    _exit(0);
}

/* A peer that holds a token refuses a coordinator that cannot prove it
 * holds the same: the CLI and the worker exit non-zero and say why,
 * before any job or work is exchanged. */
TEST(hostile_fake_server_without_the_token_refused)
{
    char tok[1024], cmd[4096];
    snprintf(tok, sizeof tok, "%s/token", test_tmpdir());
    FILE *f = fopen(tok, "w");
    ASSERT(f && fputs("0123456789abcdef0123456789abcdef\n", f) >= 0 && fclose(f) == 0);
    ASSERT(chmod(tok, 0600) == 0);
    unsetenv("RADBAKE_TOKEN_FILE");
    static const char *want[] = {"asks for no token, but this side has one",
                                 "Welcome does not open with our token"};
    for (int mode = 0; mode < 2; mode++) {
        int port = 0, lfd = tp_listen(&port);
        ASSERT(lfd >= 0);
        pid_t pid = fork();
        ASSERT(pid >= 0);
        if (pid == 0)
            fake_serve(lfd, mode, 2);
        close(lfd);
        char *out = NULL;
        snprintf(cmd, sizeof cmd, "%s list --server 127.0.0.1:%d --token-file '%s'", test_bin("radbake"), port, tok);
        ASSERT_EQ(test_run(cmd, &out), 1);
        if (!strstr(out, want[mode]))
            fprintf(stderr, "radbake list, mode %d: %s\n", mode, out);
        ASSERT(strstr(out, want[mode]));
        free(out);
        snprintf(cmd, sizeof cmd, "%s --server 127.0.0.1:%d --once --token-file '%s'", test_bin("radbake-worker"), port,
                 tok);
        ASSERT(test_run(cmd, &out) != 0);
        if (!strstr(out, want[mode]))
            fprintf(stderr, "radbake-worker, mode %d: %s\n", mode, out);
        ASSERT(strstr(out, want[mode]));
        free(out);
        int st;
        ASSERT(waitpid(pid, &st, 0) == pid);
        ASSERT(WIFEXITED(st) && WEXITSTATUS(st) == 0);
    }
}

/* The rule itself, beside the names bake_write really produces. */
TEST(hostile_output_names)
{
    int n;
    const char *const *names = bake_output_names(&n);
    for (int i = 0; i < n; i++)
        ASSERT(bake_output_name_ok(names[i]));
    const char *good[] = {"E1M1-edited-ents.unlit.bsp", "q2_base1.lit", "a+b_c.bsp"};
    for (size_t i = 0; i < RB_COUNTOF(good); i++)
        ASSERT(bake_output_name_ok(good[i]));
    const char *no[] = {"Makefile", ".bsp", ".x.bsp", "a/b.bsp", "../x.lit", "x.bsp.sh", "x.BSP", "x bsp.bsp",
                        "radbake.db", "report.json~", "", "lit"};
    for (size_t i = 0; i < RB_COUNTOF(no); i++)
        ASSERT(!bake_output_name_ok(no[i]));
}
