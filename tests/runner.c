/*
 * runner.c - runs every registered test in its own forked process under a
 * timeout and ends with the line "N passed, N failed".
 *
 * Usage: build/tests [-t SECONDS] [-l] [NAME_SUBSTRING ...]
 * RB_TEST_TIMEOUT overrides the per-test timeout (default 300 s).
 */
#include "test.h"

#include <dirent.h>
#include <errno.h>
#include <signal.h>
#include <stdarg.h>
#include <string.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#define MAX_TESTS 1024

typedef struct test_entry {
    const char *name;
    test_fn fn;
} test_entry_t;

static test_entry_t tests[MAX_TESTS];
static int ntests;
static char tmpdir[256];

void test_register(const char *name, test_fn fn)
{
    if (ntests >= MAX_TESTS) {
        fprintf(stderr, "too many tests\n");
        exit(2);
    }
    tests[ntests].name = name;
    tests[ntests].fn = fn;
    ntests++;
}

const char *test_path(const char *rel)
{
    static char buf[4096];
    const char *root = getenv("RB_SRCDIR");
    snprintf(buf, sizeof buf, "%s/%s", root && *root ? root : ".", rel);
    return buf;
}

const char *test_bin(const char *name)
{
    static char buf[4096];
    const char *dir = getenv("RB_BINDIR");
    snprintf(buf, sizeof buf, "%s/%s", dir && *dir ? dir : "build", name);
    return buf;
}

const char *test_tmpdir(void)
{
    return tmpdir;
}

char *test_read_file(const char *path, size_t *len)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        return NULL;
    size_t cap = 1 << 16, n = 0, r;
    char *buf = malloc(cap);
    while (buf && (r = fread(buf + n, 1, cap - n - 1, f)) > 0) {
        n += r;
        if (cap - n < 2)
            buf = realloc(buf, cap *= 2);
    }
    fclose(f);
    if (buf)
        buf[n] = 0;
    *len = n;
    return buf;
}

void test_same_file(const char *a_dir, const char *b_dir, const char *name)
{
    char pa[4300], pb[4300];
    snprintf(pa, sizeof pa, "%s/%s", a_dir, name);
    snprintf(pb, sizeof pb, "%s/%s", b_dir, name);
    size_t la, lb;
    char *a = test_read_file(pa, &la), *b = test_read_file(pb, &lb);
    ASSERT(a && b);
    if (la != lb || memcmp(a, b, la) != 0)
        fprintf(stderr, "%s and %s differ\n", pa, pb);
    ASSERT(la == lb && memcmp(a, b, la) == 0);
    free(a);
    free(b);
}

int test_has_file_line(const char *m)
{
    for (const char *p = strchr(m, ':'); p; p = strchr(p + 1, ':')) {
        const char *q = p + 1;
        while (*q >= '0' && *q <= '9')
            q++;
        if (q > p + 1 && *q == ':')
            return 1;
    }
    return 0;
}

int test_corpus_each(const char *rel, test_corpus_fn fn, void *ud)
{
    char dir[4096];
    snprintf(dir, sizeof dir, "%s", test_path(rel));
    DIR *d = opendir(dir);
    ASSERT(d);
    struct dirent *de;
    int files = 0;
    while ((de = readdir(d))) {
        if (de->d_name[0] == '.')
            continue;
        char path[8192];
        snprintf(path, sizeof path, "%s/%s", dir, de->d_name);
        size_t len;
        char *buf = test_read_file(path, &len);
        ASSERT(buf);
        fn(de->d_name, buf, len, ud);
        free(buf);
        files++;
    }
    closedir(d);
    return files;
}

int test_run(const char *cmd, char **out)
{
    char full[8192];
    snprintf(full, sizeof full, "(%s) 2>&1", cmd);
    FILE *f = popen(full, "r");
    if (!f)
        return -1;
    size_t len = 0, cap = 4096;
    char *buf = malloc(cap);
    size_t r;
    while (buf && (r = fread(buf + len, 1, cap - len - 1, f)) > 0) {
        len += r;
        if (cap - len < 2) {
            cap *= 2;
            buf = realloc(buf, cap);
        }
    }
    if (buf)
        buf[len] = 0;
    int st = pclose(f);
    if (out)
        *out = buf;
    else
        free(buf);
    if (st == -1 || !WIFEXITED(st))
        return -1;
    return WEXITSTATUS(st);
}

static int cmp_entry(const void *a, const void *b)
{
    return strcmp(((const test_entry_t *)a)->name, ((const test_entry_t *)b)->name);
}

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static int selected(const char *name, int argc, char **argv, int first)
{
    if (first >= argc)
        return 1;
    for (int i = first; i < argc; i++)
        if (strstr(name, argv[i]))
            return 1;
    return 0;
}

int main(int argc, char **argv)
{
    int timeout = 300, first = 1, list = 0;
    const char *te = getenv("RB_TEST_TIMEOUT");
    if (te && atoi(te) > 0)
        timeout = atoi(te);
    while (first < argc && argv[first][0] == '-') {
        if (!strcmp(argv[first], "-t") && first + 1 < argc) {
            timeout = atoi(argv[first + 1]);
            first += 2;
        } else if (!strcmp(argv[first], "-l")) {
            list = 1;
            first++;
        } else {
            fprintf(stderr, "usage: %s [-t SECONDS] [-l] [NAME ...]\n", argv[0]);
            return 2;
        }
    }
    qsort(tests, (size_t)ntests, sizeof tests[0], cmp_entry);
    if (list) {
        for (int i = 0; i < ntests; i++)
            printf("%s\n", tests[i].name);
        return 0;
    }
    setvbuf(stdout, NULL, _IOLBF, 0);
    int passed = 0, failed = 0;
    double t_all = now();
    for (int i = 0; i < ntests; i++) {
        if (!selected(tests[i].name, argc, argv, first))
            continue;
        snprintf(tmpdir, sizeof tmpdir, "/tmp/rbtest.XXXXXX");
        if (!mkdtemp(tmpdir)) {
            perror("mkdtemp");
            return 2;
        }
        double t0 = now();
        fflush(stdout);
        fflush(stderr);
        pid_t pid = fork();
        if (pid < 0) {
            perror("fork");
            return 2;
        }
        if (pid == 0) {
            alarm((unsigned)timeout);
            tests[i].fn();
            fflush(stdout);
            fflush(stderr);
            exit(0);
        }
        int st = 0;
        while (waitpid(pid, &st, 0) < 0 && errno == EINTR)
            ;
        double dt = now() - t0;
        char rm[512];
        snprintf(rm, sizeof rm, "rm -rf '%s'", tmpdir);
        if (system(rm) != 0)
            fprintf(stderr, "warning: could not remove %s\n", tmpdir);
        if (WIFEXITED(st) && WEXITSTATUS(st) == 0) {
            passed++;
            printf("ok     %-44s %7.2f s\n", tests[i].name, dt);
        } else {
            failed++;
            if (WIFSIGNALED(st))
                printf("FAIL   %-44s %7.2f s  (signal %d%s)\n", tests[i].name, dt,
                       WTERMSIG(st), WTERMSIG(st) == SIGALRM ? ": timeout" : "");
            else
                printf("FAIL   %-44s %7.2f s  (exit %d)\n", tests[i].name, dt, WEXITSTATUS(st));
        }
    }
    printf("total time %.1f s\n", now() - t_all);
    printf("%d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
