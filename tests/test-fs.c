/*
 * test-fs.c - the shared utilities: fs_read_file and fs_rmtree against the
 * file system, rb_crc32 against the standard check value and a bitwise
 * reference, rb_parse_int/rb_parse_double on edge cases.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "fs.h"
#include "rb.h"
#include "test.h"

TEST(fs_read_file_limits)
{
    char p[4096];
    snprintf(p, sizeof p, "%s/fs-read.txt", test_tmpdir());
    FILE *f = fopen(p, "wb");
    ASSERT(f);
    fputs("hello", f);
    fclose(f);
    char *buf = NULL;
    size_t len = 0;
    rb_err_t err;
    ASSERT_EQ(fs_read_file(p, 5, &buf, &len, &err), 0);
    ASSERT_EQ(len, 5);
    ASSERT(!strcmp(buf, "hello"));
    free(buf);
    ASSERT_EQ(fs_read_file(p, 4, &buf, &len, &err), RB_ELIMIT);
    ASSERT_EQ(fs_read_file(test_tmpdir(), 100, &buf, &len, &err), RB_EIO);
    ASSERT(strstr(err.msg, "not a regular file"));
    snprintf(p, sizeof p, "%s/fs-none", test_tmpdir());
    ASSERT_EQ(fs_read_file(p, 100, &buf, &len, &err), RB_EIO);
    ASSERT(strstr(err.msg, "cannot open"));
}

/* A FIFO where a file is expected (an OBJ's mtllib, a submitted scene):
 * refused at once, not waited on until some writer opens it. Blocking
 * would hang this test until the runner's timeout. */
TEST(fs_read_file_refuses_fifo)
{
    char path[1024];
    snprintf(path, sizeof path, "%s/pipe.mtl", test_tmpdir());
    ASSERT(mkfifo(path, 0600) == 0);
    char *buf = NULL;
    size_t len = 0;
    rb_err_t err = {{0}};
    ASSERT_EQ(fs_read_file(path, 1024, &buf, &len, &err), RB_EIO);
    ASSERT(strstr(err.msg, "pipe.mtl: not a regular file"));
    ASSERT(buf == NULL);
}

TEST(fs_rmtree_nested)
{
    char d[4096], p[4200];
    snprintf(d, sizeof d, "%s/fs-tree", test_tmpdir());
    ASSERT_EQ(mkdir(d, 0700), 0);
    snprintf(p, sizeof p, "%s/sub", d);
    ASSERT_EQ(mkdir(p, 0700), 0);
    snprintf(p, sizeof p, "%s/sub/f", d);
    FILE *f = fopen(p, "wb");
    ASSERT(f);
    fclose(f);
    snprintf(p, sizeof p, "%s/g", d);
    f = fopen(p, "wb");
    ASSERT(f);
    fclose(f);
    ASSERT_EQ(fs_rmtree(d), 0);
    ASSERT(access(d, F_OK) != 0);
    ASSERT_EQ(fs_rmtree(d), 0); /* already gone */
}

TEST(rb_crc32_reference)
{
    ASSERT_EQ(rb_crc32(0, "123456789", 9), 0xcbf43926u);
    ASSERT_EQ(rb_crc32(rb_crc32(0, "1234", 4), "56789", 5), 0xcbf43926u);
    unsigned char b[300];
    for (int i = 0; i < 300; i++)
        b[i] = (unsigned char)(i * 37 + 11);
    uint32_t c = 0xffffffffu; /* bit by bit */
    for (int i = 0; i < 300; i++) {
        c ^= b[i];
        for (int k = 0; k < 8; k++)
            c = (c >> 1) ^ (0xedb88320u & (0u - (c & 1)));
    }
    ASSERT_EQ(rb_crc32(0, b, sizeof b), ~c);
}

TEST(rb_parse_numbers)
{
    long long i;
    double d;
    rb_err_t err;
    ASSERT_EQ(rb_parse_int("--n", "42", 0, 100, &i, &err), 0);
    ASSERT_EQ(i, 42);
    ASSERT_EQ(rb_parse_int("--n", "101", 0, 100, &i, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "--n '101'"));
    ASSERT_EQ(rb_parse_int("--n", "4x", 0, 100, &i, &err), RB_EINVAL);
    ASSERT_EQ(rb_parse_int("--n", "", 0, 100, &i, &err), RB_EINVAL);
    ASSERT_EQ(rb_parse_int("--n", "99999999999999999999", 0, 100, &i, &err), RB_EINVAL);
    ASSERT_EQ(rb_parse_int("--n", NULL, 0, 100, &i, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "--n needs a value"));
    ASSERT_EQ(rb_parse_double("--x", "0.25", 0, 1, &d, &err), 0);
    ASSERT_EQ(d, 0.25);
    ASSERT_EQ(rb_parse_double("--x", "nan", 0, 1, &d, &err), RB_EINVAL);
    ASSERT_EQ(rb_parse_double("--x", "inf", 0, 1e308, &d, &err), RB_EINVAL);
    ASSERT_EQ(rb_parse_double("--x", "1.5", 0, 1, &d, &err), RB_EINVAL);
    ASSERT_EQ(rb_parse_double("--x", "1e-3 ", 0, 1, &d, &err), RB_EINVAL);
}
