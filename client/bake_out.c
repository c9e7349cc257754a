/*
 * bake_out.c - the outputs of `radbake bake`: patches.csv, lightmap.hdr,
 * lightmap.png, scene.obj + scene.mtl, preview.png and report.json
 * (docs/formats.md describes each).
 *
 * Everything is written into a staging directory inside OUTDIR first and
 * renamed into place once all of it exists, report.json last: a bake that
 * fails half-way leaves OUTDIR as it was, and a report.json always
 * describes the files beside it.
 */
#include "bake.h"
#include "cli.h"
#include "outfile.h"
#include "threads.h"

#include <dirent.h>
#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

static const char *const bake__files[] = {"patches.csv", "lightmap.hdr", "lightmap.png", "scene.obj",
                                          "scene.mtl",   "preview.png",  "report.json"};

static int bake__write_csv(const bake_t *bk, const char *path, rb_err_t *err)
{
    outfile_t of;
    if (outfile_open(&of, path, err) != 0)
        return RB_EIO;
    fprintf(of.f, "patch,face,material,cx,cy,cz,nx,ny,nz,area,r,g,b\n");
    const patch_set_t *ps = bk->patches;
    for (int i = 0; i < ps->n; i++) {
        const patch_t *p = &ps->p[i];
        double rgb[3];
        rad_patch_radiance(bk->state, i, rgb);
        const char *mat = bk->scene->mats[bk->scene->polys[p->poly].material].name;
        fprintf(of.f, "%d,%d,%s,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g\n", i, p->poly, mat,
                p->c.x, p->c.y, p->c.z, p->n.x, p->n.y, p->n.z, p->area, rgb[0], rgb[1], rgb[2]);
    }
    return outfile_commit(&of, err);
}

static int bake__write_report(const bake_t *bk, const char *path, rb_err_t *err)
{
    outfile_t of;
    if (outfile_open(&of, path, err) != 0)
        return RB_EIO;
    const scene_t *s = bk->scene;
    const rad_state_t *st = bk->state;
    const bake_opts_t *o = &bk->opts;
    json_t j;
    json_begin(&j, of.f);
    json_str(&j, "scene", o->scene_path);
    json_obj(&j, "stats");
    json_int(&j, "polygons", s->npolys);
    json_int(&j, "materials", s->nmats);
    json_int(&j, "lights", s->nlights);
    json_num(&j, "area", scene_area(s));
    json_int(&j, "leaves", bk->bsp->nleaves);
    json_int(&j, "empty_leaves", bk->portals->empty_leaves);
    json_int(&j, "patches", bk->patches->n);
    json_num(&j, "pvs_mean_visible_leaves", bk->pvs ? pvs_density(bk->pvs, bk->bsp) : (double)bk->portals->empty_leaves);
    json_int(&j, "lightmap_width", bk->lm->w);
    json_int(&j, "lightmap_height", bk->lm->h);
    json_close(&j);
    json_obj(&j, "parameters");
    json_str(&j, "form_factor", o->rad.ff == RAD_FF_AREA ? "area" : "point");
    json_int(&j, "vis_rays", o->rad.vis_rays);
    json_num(&j, "patch_size", bk->patch_size);
    json_num(&j, "luxel_size", bk->lm->luxel);
    json_num(&j, "threshold", o->rad.threshold);
    json_int(&j, "max_iterations", o->rad.max_iterations);
    if (o->rad.shooters_per_leaf == RAD_SHOOTERS_AUTO)
        json_str(&j, "shooters_per_leaf", "auto");
    else
        json_int(&j, "shooters_per_leaf", o->rad.shooters_per_leaf);
    json_int(&j, "threads", threads_count(o->rad.threads));
    json_int(&j, "seed", (long long)o->rad.seed);
    json_int(&j, "pvs", !o->rad.no_pvs);
    json_str(&j, "trace", trace_backend_name(o->trace));
    json_num(&j, "exposure", o->exposure);
    json_close(&j);
    json_obj(&j, "result");
    json_str(&j, "stopped_by", bk->why == RAD_CONVERGED ? "converged"
                                   : bk->why == RAD_STOPPED ? "caller" : "max_iterations");
    json_int(&j, "iterations", st->iteration);
    json_num(&j, "residual", rad_residual(st));
    json_int(&j, "rays", (long long)st->rays);
    json_close(&j);
    json_obj(&j, "energy");
    json_vec(&j, "emitted", st->emitted);
    json_vec(&j, "absorbed", st->absorbed);
    json_vec(&j, "unshot", st->unshot_power);
    json_vec(&j, "escaped", st->escaped);
    double e = st->emitted.x + st->emitted.y + st->emitted.z;
    double bal = e - (st->absorbed.x + st->absorbed.y + st->absorbed.z) -
                 (st->unshot_power.x + st->unshot_power.y + st->unshot_power.z) -
                 (st->escaped.x + st->escaped.y + st->escaped.z);
    json_num(&j, "balance_error", e > 0 ? fabs(bal) / e : 0);
    json_close(&j);
    json_obj(&j, "time");
    json_num(&j, "load", bk->t.load);
    json_num(&j, "bsp", bk->t.bsp);
    json_num(&j, "portals", bk->t.portals);
    json_num(&j, "pvs", bk->t.pvs);
    json_num(&j, "patches", bk->t.patches);
    json_num(&j, "solve", bk->t.solve);
    json_num(&j, "lightmap", bk->t.lightmap);
    json_num(&j, "outputs", bk->t.outputs);
    json_num(&j, "total", bk->t.total);
    json_close(&j);
    json_obj(&j, "memory");
    json_int(&j, "peak_rss", (long long)rb_peak_rss());
    json_int(&j, "solver_bytes_per_patch", (long long)rad_bytes_per_patch());
    json_close(&j);
    json_end(&j);
    return outfile_commit(&of, err);
}

static void bake__rmdir(const char *dir)
{
    DIR *d = opendir(dir);
    if (d) {
        struct dirent *e;
        char p[4096 + 512];
        while ((e = readdir(d)) != NULL) {
            if (!strcmp(e->d_name, ".") || !strcmp(e->d_name, ".."))
                continue;
            snprintf(p, sizeof p, "%s/%s", dir, e->d_name);
            unlink(p);
        }
        closedir(d);
    }
    rmdir(dir);
}

int bake_write_outputs(bake_t *bk, double t0)
{
    const bake_opts_t *o = &bk->opts;
    rb_err_t err = {{0}};
    char stage[4096], path[4200];
    double t = rb_now();

    double luxel = o->luxel_size > 0 ? o->luxel_size : lightmap_default_luxel(bk->scene, bk->patch_size);
    bk->lm = lightmap_build(bk->scene, bk->bsp, bk->patches, bk->state->radiance, bk->tracer, luxel, &err);
    bk->t.lightmap = rb_now() - t;
    if (!bk->lm) {
        fprintf(stderr, "radbake: lightmap: %s\n", err.msg);
        return CLI_EXIT_FAIL;
    }

    t = rb_now();
    snprintf(stage, sizeof stage, "%s/.radbake-stage.XXXXXX", o->outdir);
    if (!mkdtemp(stage)) {
        fprintf(stderr, "radbake: cannot write into %s: %s\n", o->outdir, strerror(errno));
        return CLI_EXIT_FAIL;
    }
    int rc = 0;
    snprintf(path, sizeof path, "%s/patches.csv", stage);
    rc = bake__write_csv(bk, path, &err);
    if (rc == 0)
        rc = export_bake(bk->scene, bk->lm, stage, o->exposure, &err);
    if (rc == 0) {
        preview_camera_t cam = o->camera;
        preview_opts_t po = {.width = o->width, .height = o->height, .threads = o->rad.threads,
                             .exposure = o->exposure};
        int w = o->width ? o->width : PREVIEW_DEFAULT_W, h = o->height ? o->height : PREVIEW_DEFAULT_H;
        if (!o->has_camera)
            preview_default_camera(bk->scene, bk->tracer, PREVIEW_DEFAULT_FOV, (double)w / h, &cam);
        snprintf(path, sizeof path, "%s/preview.png", stage);
        rc = preview_write_png(bk->lm, bk->tracer, &cam, &po, path, &err);
    }
    bk->t.outputs = rb_now() - t;
    bk->t.total = rb_now() - t0;
    if (rc == 0) {
        snprintf(path, sizeof path, "%s/report.json", stage);
        rc = bake__write_report(bk, path, &err);
    }
    /* Move into place; report.json is last in the list. */
    for (size_t i = 0; rc == 0 && i < RB_COUNTOF(bake__files); i++) {
        char from[4200], to[4200];
        snprintf(from, sizeof from, "%s/%s", stage, bake__files[i]);
        snprintf(to, sizeof to, "%s/%s", o->outdir, bake__files[i]);
        if (rename(from, to) != 0)
            rc = rb_err_set(&err, RB_EIO, "%s: %s", to, strerror(errno));
    }
    bake__rmdir(stage);
    if (rc != 0) {
        fprintf(stderr, "radbake: %s\n", err.msg);
        return CLI_EXIT_FAIL;
    }
    if (!o->quiet)
        fprintf(stderr, "bake: wrote %s/{patches.csv,lightmap.hdr,lightmap.png,scene.obj,scene.mtl,"
                        "preview.png,report.json} (%dx%d atlas) in %.2f s total\n",
                o->outdir, bk->lm->w, bk->lm->h, bk->t.total);
    return 0;
}
