/*
 * fs.c - whole-file reads and directory-tree removal (fs.h).
 *
 * fs_read_file sizes its buffer from fstat and grows it only if the file
 * grows while it is read (up to the caller's limit), so a file costs one
 * allocation and a few read() calls. fs_rmtree recurses once per directory
 * level: its depth is the tree's (job directories are one or two levels).
 */
#include "fs.h"

#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

int fs_read_file(const char *path, size_t max, char **out, size_t *len, rb_err_t *err)
{
    int fd = open(path, O_RDONLY);
    if (fd < 0)
        return rb_err_set(err, RB_EIO, "%s: cannot open: %s", path, strerror(errno));
    struct stat st;
    if (fstat(fd, &st) < 0 || !S_ISREG(st.st_mode)) {
        close(fd);
        return rb_err_set(err, RB_EIO, "%s: not a regular file", path);
    }
    if ((unsigned long long)st.st_size > max) {
        close(fd);
        return rb_err_set(err, RB_ELIMIT, "%s: file of %lld bytes exceeds the limit of %zu bytes", path,
                          (long long)st.st_size, max);
    }
    size_t cap = (size_t)st.st_size, n = 0;
    char *buf = rb_malloc(cap + 1);
    for (;;) {
        if (n == cap) {
            /* At the size fstat gave: one more byte says whether it grew. */
            char probe;
            ssize_t r = read(fd, &probe, 1);
            if (r < 0 && errno == EINTR)
                continue;
            if (r <= 0)
                break;
            if (cap >= max) {
                free(buf);
                close(fd);
                return rb_err_set(err, RB_ELIMIT, "%s: file exceeds the limit of %zu bytes", path, max);
            }
            cap = RB_MIN(max, cap * 2 + 4096);
            buf = rb_realloc(buf, cap + 1);
            buf[n++] = probe;
            continue;
        }
        ssize_t r = read(fd, buf + n, cap - n);
        if (r < 0 && errno == EINTR)
            continue;
        if (r < 0) {
            int e = errno;
            free(buf);
            close(fd);
            return rb_err_set(err, RB_EIO, "%s: read error: %s", path, strerror(e));
        }
        if (r == 0)
            break;
        n += (size_t)r;
    }
    close(fd);
    buf[n] = 0;
    *out = buf;
    *len = n;
    return 0;
}

int fs_rmtree(const char *dir)
{
    DIR *d = opendir(dir);
    if (d) {
        struct dirent *e;
        while ((e = readdir(d)) != NULL) {
            if (!strcmp(e->d_name, ".") || !strcmp(e->d_name, ".."))
                continue;
            size_t m = strlen(dir) + 1 + strlen(e->d_name) + 1;
            char *p = rb_malloc(m);
            snprintf(p, m, "%s/%s", dir, e->d_name);
            struct stat st;
            if (lstat(p, &st) == 0 && S_ISDIR(st.st_mode))
                fs_rmtree(p);
            else
                unlink(p);
            free(p);
        }
        closedir(d);
    }
    if (rmdir(dir) == 0 || errno == ENOENT)
        return 0;
    return RB_EIO;
}
