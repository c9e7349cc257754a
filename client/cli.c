/*
 * cli.c - helpers shared by the radbake subcommands (cli.h).
 */
#include "cli.h"

#include "bspfile.h"
#include "qlight.h"
#include "materials.h"
#include "obj.h"

#include <limits.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <unistd.h>

static int cli__has_ext(const char *path, const char *ext)
{
    size_t n = strlen(path), e = strlen(ext);
    return n >= e && strcasecmp(path + n - e, ext) == 0;
}

scene_t *cli_load_scene(const char *path, char **light_specs, int nlights, rb_err_t *err)
{
    return cli_load_scene_opts(path, light_specs, nlights, NULL, err);
}

scene_t *cli_load_scene_opts(const char *path, char **light_specs, int nlights, const cli_scene_opts_t *o,
                             rb_err_t *err)
{
    scene_t *s = scene_new();
    int rc;
    if (cli__has_ext(path, ".obj")) {
        rc = obj_load(s, path, err);
    } else if (cli__has_ext(path, ".map")) {
        materials_t *mats = NULL;
        rc = o && o->materials ? materials_load(o->materials, &mats, err) : 0;
        if (rc == 0) {
            char pts[4096];
            snprintf(pts, sizeof pts, "%.*s.pts", (int)(strlen(path) - 4), path);
            map_opts_t mo = {.entities = o ? o->entities : 0,
                             .allow_leak = o ? o->allow_leak : 0,
                             .materials = mats,
                             .pointfile = pts,
                             .info = o ? o->info : NULL};
            rc = map_load(s, path, &mo, err);
        }
        materials_free(mats);
    } else if (cli__has_ext(path, ".bsp")) {
        /* a compiled level: its faces and lights, as `radbake light` sees them */
        materials_t *mats = NULL;
        bspfile_t *f = NULL;
        rc = o && o->materials ? materials_load(o->materials, &mats, err) : 0;
        if (rc == 0)
            rc = bspfile_load(path, &f, err);
        if (rc == 0) {
            qlight_opts_t qo = {.materials = mats};
            scene_free(s);
            qlight_level_t *L = qlight_level_new(f, &qo, &s, err);
            rc = L ? 0 : RB_EPARSE;
            if (!s)
                s = scene_new();
            qlight_level_free(L);
        }
        bspfile_free(f);
        materials_free(mats);
    } else {
        rc = rb_err_set(err, RB_EINVAL, "%s: unknown scene format (expected .obj, .map or .bsp)", path);
    }
    for (int i = 0; rc == 0 && i < nlights; i++) {
        scene_light_t l;
        rc = scene_parse_light(light_specs[i], &l, err);
        if (rc == 0 && scene_add_light(s, l.pos, l.intensity) != 0)
            rc = rb_err_set(err, RB_ELIMIT, "--light: too many lights");
    }
    if (rc == 0)
        rc = scene_finish(s, err);
    if (rc != 0) {
        if (rc == RB_EEMPTY) {
            char msg[sizeof err->msg];
            snprintf(msg, sizeof msg, "%s", err->msg);
            rb_err_set(err, rc, "%s: %s", path, msg);
        }
        scene_free(s);
        return NULL;
    }
    return s;
}

void cli_print_warnings(const scene_t *s)
{
    for (int i = 0; i < s->nwarnings; i++)
        fprintf(stderr, "warning: %s\n", s->warnings[i]);
    if (s->warnings_total > s->nwarnings)
        fprintf(stderr, "warning: ... and %d more warnings\n", s->warnings_total - s->nwarnings);
}

int cli_parse_int(const char *opt, const char *val, int lo, int hi, int *out)
{
    rb_err_t err;
    long long v;
    if (rb_parse_int(opt, val, lo, hi, &v, &err) != 0) {
        fprintf(stderr, "radbake: %s\n", err.msg);
        return -1;
    }
    *out = (int)v;
    return 0;
}

int cli_parse_double(const char *opt, const char *val, double lo, double hi, double *out)
{
    rb_err_t err;
    if (rb_parse_double(opt, val, lo, hi, out, &err) != 0) {
        fprintf(stderr, "radbake: %s\n", err.msg);
        return -1;
    }
    return 0;
}

static int cli__progress_shown;

void cli_progress(const char *phase, int done, int total)
{
    if (!isatty(STDERR_FILENO) || total <= 0)
        return;
    fprintf(stderr, "\r%s: %3d%% (%d/%d)", phase, (int)(100.0 * done / total), done, total);
    fflush(stderr);
    cli__progress_shown = 1;
}

void cli_progress_done(void)
{
    if (cli__progress_shown) {
        fprintf(stderr, "\r\033[K");
        fflush(stderr);
        cli__progress_shown = 0;
    }
}
