/*
 * sink.c - the directory and memory sinks (sink.h).
 */
#include "sink.h"

#include "fs.h"
#include "outfile.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

/* Output names come from bake_output_names, but a sink is an interface:
 * refuse anything that would leave the directory. */
static int sink__plain(const char *name)
{
    return name && name[0] && name[0] != '.' && !strchr(name, '/');
}

/* ---- directory ------------------------------------------------------------------ */

static int sink__dir_put(sink_t *k, const char *name, const void *data, size_t len, rb_err_t *err)
{
    sink_dir_t *d = (sink_dir_t *)k;
    if (!sink__plain(name))
        return rb_err_set(err, RB_EINVAL, "output '%s': not a plain file name", name ? name : "");
    if (d->n == SINK_MAX_FILES)
        return rb_err_set(err, RB_ELIMIT, "%s: more than %d outputs", d->dir, SINK_MAX_FILES);
    char path[4500];
    snprintf(path, sizeof path, "%s/%s", d->stage, name);
    outfile_t of;
    if (outfile_open(&of, path, err) < 0)
        return RB_EIO;
    if (len && fwrite(data, 1, len, of.f) != len) {
        outfile_abort(&of);
        return rb_err_set(err, RB_EIO, "%s/%s: cannot write: %s", d->dir, name, strerror(errno));
    }
    if (outfile_commit(&of, err) < 0)
        return RB_EIO;
    for (int i = 0; i < d->n; i++)
        if (!strcmp(d->names[i], name))
            return 0;
    d->names[d->n++] = rb_strdup(name);
    return 0;
}

int sink_dir_open(sink_dir_t *d, const char *dir, rb_err_t *err)
{
    memset(d, 0, sizeof *d);
    d->base.put = sink__dir_put;
    if (strlen(dir) >= sizeof d->dir)
        return rb_err_set(err, RB_EINVAL, "%.64s...: path too long", dir);
    snprintf(d->dir, sizeof d->dir, "%s", dir);
    snprintf(d->stage, sizeof d->stage, "%s/.radbake-stage.XXXXXX", dir);
    if (!mkdtemp(d->stage)) {
        int e = errno;
        d->stage[0] = 0;
        return rb_err_set(err, RB_EIO, "cannot write into %s: %s", dir, strerror(e));
    }
    return 0;
}

static void sink__dir_release(sink_dir_t *d)
{
    for (int i = 0; i < d->n; i++)
        free(d->names[i]);
    d->n = 0;
    if (d->stage[0])
        fs_rmtree(d->stage);
    d->stage[0] = 0;
}

int sink_dir_commit(sink_dir_t *d, rb_err_t *err)
{
    int rc = 0;
    for (int i = 0; rc == 0 && i < d->n; i++) {
        char from[4500], to[4500];
        snprintf(from, sizeof from, "%s/%s", d->stage, d->names[i]);
        snprintf(to, sizeof to, "%s/%s", d->dir, d->names[i]);
        if (rename(from, to) != 0)
            rc = rb_err_set(err, RB_EIO, "%s: %s", to, strerror(errno));
    }
    sink__dir_release(d);
    return rc;
}

void sink_dir_abort(sink_dir_t *d)
{
    sink__dir_release(d);
}

/* ---- memory --------------------------------------------------------------------- */

static int sink__mem_put(sink_t *k, const char *name, const void *data, size_t len, rb_err_t *err)
{
    sink_mem_t *m = (sink_mem_t *)k;
    if (!sink__plain(name))
        return rb_err_set(err, RB_EINVAL, "output '%s': not a plain file name", name ? name : "");
    sink_file_t *f = (sink_file_t *)sink_mem_find(m, name);
    if (!f) {
        if (m->n == m->cap)
            rb_grow(&m->files, &m->cap, m->n + 1, sizeof *m->files);
        f = &m->files[m->n++];
        f->name = rb_strdup(name);
    } else {
        free(f->data);
    }
    f->data = rb_malloc(len ? len : 1);
    if (len)
        memcpy(f->data, data, len);
    f->len = len;
    return 0;
}

void sink_mem_init(sink_mem_t *m)
{
    memset(m, 0, sizeof *m);
    m->base.put = sink__mem_put;
}

const sink_file_t *sink_mem_find(const sink_mem_t *m, const char *name)
{
    for (int i = 0; i < m->n; i++)
        if (!strcmp(m->files[i].name, name))
            return &m->files[i];
    return NULL;
}

void sink_mem_clear(sink_mem_t *m)
{
    for (int i = 0; i < m->n; i++) {
        free(m->files[i].name);
        free(m->files[i].data);
    }
    free(m->files);
    sink_mem_init(m);
}
