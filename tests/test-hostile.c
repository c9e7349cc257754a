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
#include <stdlib.h>
#include <sys/stat.h>
#include <sys/wait.h>

typedef struct liar_file {
    const char *name;
    uint64_t total; /* announced */
    size_t len;     /* sent in one chunk (zeros) */
} liar_file_t;

/* The fake server's side: one client, its handshake, its Fetch, then the
 * files as one chunk each (the last marked done). */
static void liar_serve(int lfd, const liar_file_t *f, int n)
{
    tp_peer_t p;
    if (tp_accept(lfd, 10000, &p) != 0 || tp_handshake(&p, NULL, 1000) != 0)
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
        liar_serve(lfd, f, n);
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
    for (int mode = 0; mode < 2; mode++) {
        ASSERT(chmod(tok, mode ? 0644 : 0600) == 0);
        setenv("RADBAKE_TOKEN_FILE", tok, 1);
        int port = 0, lfd = tp_listen(&port);
        ASSERT(lfd >= 0);
        pid_t pid = fork();
        ASSERT(pid >= 0);
        if (pid == 0)
            liar_serve(lfd, ok, 1);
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
