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
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

int fs_read_file(const char *path, size_t max, char **out, size_t *len, rb_err_t *err)
{
    /* Non-blocking, so that a FIFO (or a device) named where a file is
     * expected is refused below instead of blocking the open until a
     * writer comes; on a regular file the flag changes nothing. */
    int fd = open(path, O_RDONLY | O_NONBLOCK | O_CLOEXEC);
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

int fs_write_atomic(const char *path, const void *bytes, size_t len, rb_err_t *err)
{
    const uint8_t *data = bytes;
    size_t pl = strlen(path);
    const char *slash = strrchr(path, '/');
    size_t dl = slash ? (size_t)(slash - path) : 0;
    const char *base = slash ? slash + 1 : path;
    char *tmp = rb_malloc(pl + 16);
    if (slash)
        snprintf(tmp, pl + 16, "%.*s/.%s.XXXXXX", (int)dl, path, base);
    else
        snprintf(tmp, pl + 16, ".%s.XXXXXX", base);
    int fd = mkstemp(tmp);
    if (fd < 0) {
        int e = errno;
        free(tmp);
        return rb_err_set(err, RB_EIO, "%s: cannot create a temporary file beside it: %s", path, strerror(e));
    }
    const char *what = NULL;
    int e = 0;
    struct stat st;
    mode_t mode = stat(path, &st) == 0 ? (st.st_mode & 07777) : 0644;
    size_t done = 0;
    while (done < len) {
        ssize_t w = write(fd, data + done, len - done);
        if (w < 0 && errno == EINTR)
            continue;
        if (w <= 0) {
            what = "write";
            e = w < 0 ? errno : ENOSPC;
            break;
        }
        done += (size_t)w;
    }
    if (!what && fchmod(fd, mode) != 0)
        what = "chmod", e = errno;
    if (!what && fsync(fd) != 0)
        what = "fsync", e = errno;
    if (close(fd) != 0 && !what)
        what = "close", e = errno;
    if (!what && rename(tmp, path) != 0)
        what = "rename", e = errno;
    if (what) {
        unlink(tmp);
        free(tmp);
        return rb_err_set(err, RB_EIO, "%s: %s failed: %s", path, what, strerror(e));
    }
    free(tmp);
    /* the rename is durable once the directory is: best effort */
    char *dir = rb_malloc(dl + 2);
    if (!slash)
        snprintf(dir, dl + 2, ".");
    else if (dl == 0)
        snprintf(dir, dl + 2, "/");
    else
        snprintf(dir, dl + 2, "%.*s", (int)dl, path);
    int dfd = open(dir, O_RDONLY);
    if (dfd >= 0) {
        (void)fsync(dfd);
        close(dfd);
    }
    free(dir);
    return 0;
}

