/*
 * test.h - the test runner's interface. A test is a function declared with
 * TEST(name) in any tests/test-*.c file; it registers itself at start-up
 * and the runner (tests/runner.c) runs each in a forked process under a
 * timeout, so a crash or a hang fails that test only.
 *
 * A failed ASSERT prints file:line and the expression and aborts the
 * test's process.
 */
#ifndef RB_TEST_H
#define RB_TEST_H

#include <math.h>
#include <stdio.h>
#include <stdlib.h>

typedef void (*test_fn)(void);
void test_register(const char *name, test_fn fn);

#define TEST(name)                                                          \
    static void test_##name(void);                                          \
    __attribute__((constructor)) static void test_reg_##name(void)          \
    {                                                                       \
        test_register(#name, test_##name);                                  \
    }                                                                       \
    static void test_##name(void)

#define ASSERT(expr)                                                        \
    do {                                                                    \
        if (!(expr)) {                                                      \
            fprintf(stderr, "%s:%d: assertion failed: %s\n", __FILE__,      \
                    __LINE__, #expr);                                       \
            abort();                                                        \
        }                                                                   \
    } while (0)

#define ASSERT_EQ(a, b)                                                     \
    do {                                                                    \
        long long a_ = (long long)(a), b_ = (long long)(b);                 \
        if (a_ != b_) {                                                     \
            fprintf(stderr, "%s:%d: %s == %s failed: %lld != %lld\n",       \
                    __FILE__, __LINE__, #a, #b, a_, b_);                    \
            abort();                                                        \
        }                                                                   \
    } while (0)

/* |a - b| <= tol */
#define ASSERT_NEAR(a, b, tol)                                              \
    do {                                                                    \
        double a_ = (a), b_ = (b), t_ = (tol);                              \
        if (!(fabs(a_ - b_) <= t_)) {                                       \
            fprintf(stderr, "%s:%d: %s ~ %s failed: %.12g vs %.12g (tol %g)\n", \
                    __FILE__, __LINE__, #a, #b, a_, b_, t_);                \
            abort();                                                        \
        }                                                                   \
    } while (0)

/* Path of a file in the source tree (tests run from the project root,
 * or from $RB_SRCDIR). Returns a static buffer. */
const char *test_path(const char *rel);

/* Path of a built binary (build/radbake ...): $RB_BINDIR or build/. */
const char *test_bin(const char *name);

/* Run a shell command; returns its exit status (or -1), and if out is not
 * NULL, a malloc'd copy of its stdout and stderr (caller frees). */
int test_run(const char *cmd, char **out);

/* A fresh temporary directory (removed by the runner after the test). */
const char *test_tmpdir(void);

/* The whole file at path, NUL-terminated (malloc'd; *len its size
 * without the NUL), or NULL if it cannot be opened. */
char *test_read_file(const char *path, size_t *len);

/* Assert that a_dir/name and b_dir/name hold the same bytes (naming both
 * when they differ). */
void test_same_file(const char *a_dir, const char *b_dir, const char *name);

/* 1 if message m names a line: it contains ":<digits>:". */
int test_has_file_line(const char *m);

/* Call fn on every file of the source tree's directory rel (names not
 * starting with '.'), with its bytes. Returns the number of files. */
typedef void (*test_corpus_fn)(const char *name, const char *data, size_t len, void *ud);
int test_corpus_each(const char *rel, test_corpus_fn fn, void *ud);

#endif
