/*
 * outfile.c - temporary-then-rename output files (outfile.h).
 */
#include "outfile.h"

#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

int outfile_open(outfile_t *of, const char *path, rb_err_t *err)
{
    memset(of, 0, sizeof *of);
    if (!path || !*path)
        return rb_err_set(err, RB_EINVAL, "output path is empty");
    size_t n = strlen(path);
    char *tmp = rb_malloc(n + 16);
    memcpy(tmp, path, n);
    memcpy(tmp + n, ".tmp.XXXXXX", 12);
    int fd = mkstemp(tmp);
    if (fd < 0) {
        int e = errno;
        free(tmp);
        return rb_err_set(err, RB_EIO, "%s: cannot create: %s", path, strerror(e));
    }
    /* mkstemp makes the file 0600; outputs are meant to be read by other
     * tools and users. (Not 0666 & ~umask: reading the umask means setting
     * it, which races with other threads.) A failure is not fatal. */
    (void)fchmod(fd, 0644);
    FILE *f = fdopen(fd, "wb");
    if (!f) {
        int e = errno;
        close(fd);
        unlink(tmp);
        free(tmp);
        return rb_err_set(err, RB_EIO, "%s: cannot open: %s", path, strerror(e));
    }
    of->f = f;
    of->tmp = tmp;
    of->path = rb_strdup(path);
    return 0;
}

static void outfile__release(outfile_t *of)
{
    free(of->path);
    free(of->tmp);
    memset(of, 0, sizeof *of);
}

int outfile_commit(outfile_t *of, rb_err_t *err)
{
    int bad = ferror(of->f) != 0;
    int e = bad ? EIO : 0;
    if (fflush(of->f) != 0 && !bad) {
        bad = 1;
        e = errno;
    }
    if (fclose(of->f) != 0 && !bad) {
        bad = 1;
        e = errno;
    }
    of->f = NULL;
    if (!bad && rename(of->tmp, of->path) != 0) {
        bad = 1;
        e = errno;
    }
    int rc = 0;
    if (bad) {
        unlink(of->tmp);
        rc = rb_err_set(err, RB_EIO, "%s: cannot write: %s", of->path, strerror(e));
    }
    outfile__release(of);
    return rc;
}

void outfile_abort(outfile_t *of)
{
    if (of->f)
        fclose(of->f);
    if (of->tmp)
        unlink(of->tmp);
    outfile__release(of);
}
