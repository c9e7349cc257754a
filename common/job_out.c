/*
 * job_out.c - the outputs of a job (job.h): patches.csv, lightmap.hdr,
 * lightmap.png, scene.obj + scene.mtl, preview.png and report.json
 * (docs/formats.md describes each).
 *
 * Everything is written into a staging directory inside the output
 * directory first and renamed into place once all of it exists,
 * report.json last: a job that fails half-way leaves the directory as it
 * was, and a report.json always describes the files beside it.
 *
 * patches.csv and lightmap.hdr depend on the state alone (never on times,
 * threads or workers), so they are the files the determinism tests
 * compare bit for bit.
 */
#include "job.h"

#include "export.h"
#include "json.h"
#include "outfile.h"
#include "threads.h"

#include <dirent.h>
#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

static const char *const job__files[] = {"patches.csv", "lightmap.hdr", "lightmap.png", "scene.obj",
                                         "scene.mtl",   "preview.png",  "report.json"};

const char *const *job_output_names(int *n)
{
    *n = (int)RB_COUNTOF(job__files);
    return job__files;
}

static int job__write_csv(const job_t *j, const rad_state_t *st, const char *path, rb_err_t *err)
{
    outfile_t of;
    if (outfile_open(&of, path, err) != 0)
        return RB_EIO;
    fprintf(of.f, "patch,face,material,cx,cy,cz,nx,ny,nz,area,r,g,b\n");
    const patch_set_t *ps = j->patches;
    for (int i = 0; i < ps->n; i++) {
        const patch_t *p = &ps->p[i];
        double rgb[3];
        rad_patch_radiance(st, i, rgb);
        const char *mat = j->scene->mats[j->scene->polys[p->poly].material].name;
        fprintf(of.f, "%d,%d,%s,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g\n", i, p->poly, mat, p->c.x,
                p->c.y, p->c.z, p->n.x, p->n.y, p->n.z, p->area, rgb[0], rgb[1], rgb[2]);
    }
    return outfile_commit(&of, err);
}

typedef struct job__times {
    double lightmap, outputs, total;
} job__times_t;

static int job__write_report(const job_t *j, const rad_state_t *st, int why, const job_out_opts_t *o,
                             const lightmap_t *lm, const job__times_t *t, const char *path, rb_err_t *err)
{
    outfile_t of;
    if (outfile_open(&of, path, err) != 0)
        return RB_EIO;
    const scene_t *s = j->scene;
    rad_opts_t ro = o->rad ? *o->rad : rad_opts_default();
    json_t js;
    json_begin(&js, of.f);
    json_str(&js, "scene", o->scene_label ? o->scene_label : "");
    json_obj(&js, "stats");
    json_int(&js, "polygons", s->npolys);
    json_int(&js, "materials", s->nmats);
    json_int(&js, "lights", s->nlights);
    json_num(&js, "area", scene_area(s));
    json_int(&js, "leaves", j->bsp->nleaves);
    json_int(&js, "empty_leaves", j->portals->empty_leaves);
    json_int(&js, "patches", j->patches->n);
    json_num(&js, "pvs_mean_visible_leaves", j->pvs ? pvs_density(j->pvs, j->bsp) : (double)j->portals->empty_leaves);
    json_int(&js, "lightmap_width", lm->w);
    json_int(&js, "lightmap_height", lm->h);
    json_close(&js);
    json_obj(&js, "parameters");
    json_str(&js, "form_factor", ro.ff == RAD_FF_AREA ? "area" : "point");
    json_int(&js, "vis_rays", ro.vis_rays);
    json_num(&js, "patch_size", j->patch_size);
    json_num(&js, "luxel_size", lm->luxel);
    json_num(&js, "threshold", ro.threshold);
    json_int(&js, "max_iterations", ro.max_iterations);
    if (ro.shooters_per_leaf == RAD_SHOOTERS_AUTO)
        json_str(&js, "shooters_per_leaf", "auto");
    else
        json_int(&js, "shooters_per_leaf", ro.shooters_per_leaf);
    json_int(&js, "threads", threads_count(ro.threads));
    json_int(&js, "seed", (long long)ro.seed);
    json_int(&js, "pvs", j->pvs != NULL);
    json_str(&js, "trace", trace_backend_name(j->trace));
    json_num(&js, "exposure", o->exposure);
    json_close(&js);
    json_obj(&js, "result");
    json_str(&js, "stopped_by", why == RAD_CONVERGED ? "converged" : why == RAD_STOPPED ? "caller" : "max_iterations");
    json_int(&js, "iterations", st->iteration);
    json_num(&js, "residual", rad_residual(st));
    json_int(&js, "rays", (long long)st->rays);
    json_close(&js);
    json_obj(&js, "energy");
    json_vec(&js, "emitted", st->emitted);
    json_vec(&js, "absorbed", st->absorbed);
    json_vec(&js, "unshot", st->unshot_power);
    json_vec(&js, "escaped", st->escaped);
    double e = st->emitted.x + st->emitted.y + st->emitted.z;
    double bal = e - (st->absorbed.x + st->absorbed.y + st->absorbed.z) -
                 (st->unshot_power.x + st->unshot_power.y + st->unshot_power.z) -
                 (st->escaped.x + st->escaped.y + st->escaped.z);
    json_num(&js, "balance_error", e > 0 ? fabs(bal) / e : 0);
    json_close(&js);
    json_obj(&js, "time");
    json_num(&js, "load", j->t.load);
    json_num(&js, "bsp", j->t.bsp);
    json_num(&js, "portals", j->t.portals);
    json_num(&js, "pvs", j->t.pvs);
    json_int(&js, "pvs_cached", j->pvs_from_cache);
    json_num(&js, "patches", j->t.patches);
    json_num(&js, "solve", o->solve_s);
    json_num(&js, "lightmap", t->lightmap);
    json_num(&js, "outputs", t->outputs);
    json_num(&js, "total", t->total);
    json_close(&js);
    if (o->workers > 0) {
        json_obj(&js, "service");
        json_int(&js, "workers", o->workers);
        json_int(&js, "bytes_sent", (long long)o->bytes_sent);
        json_int(&js, "bytes_received", (long long)o->bytes_received);
        json_int(&js, "receiving_patches", (long long)o->receivers);
        json_num(&js, "bytes_per_receiving_patch",
                 o->receivers ? (double)(o->bytes_sent + o->bytes_received) / (double)o->receivers : 0);
        json_int(&js, "checkpoints", o->checkpoints);
        json_num(&js, "checkpoint_s", o->checkpoint_s);
        json_int(&js, "redone_shares", o->redone);
        json_close(&js);
    }
    json_obj(&js, "memory");
    json_int(&js, "peak_rss", (long long)rb_peak_rss());
    json_int(&js, "solver_bytes_per_patch", (long long)rad_bytes_per_patch());
    json_close(&js);
    json_end(&js);
    return outfile_commit(&of, err);
}

static void job__rmdir_stage(const char *dir)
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

static int job__preview(const job_t *j, const lightmap_t *lm, const job_out_opts_t *o, const char *path,
                        rb_err_t *err)
{
    preview_camera_t cam = o->camera;
    preview_opts_t po = {.width = o->width, .height = o->height, .threads = o->threads, .exposure = o->exposure};
    int w = o->width ? o->width : PREVIEW_DEFAULT_W, h = o->height ? o->height : PREVIEW_DEFAULT_H;
    if (!o->has_camera)
        preview_default_camera(j->scene, j->tracer, PREVIEW_DEFAULT_FOV, (double)w / h, &cam);
    return preview_write_png(lm, j->tracer, &cam, &po, path, err);
}

int job_write_preview(job_t *j, const rad_state_t *st, const job_out_opts_t *o, const char *path, rb_err_t *err)
{
    lightmap_t *lm = lightmap_build(j->scene, j->bsp, j->patches, st->radiance, j->tracer, j->luxel_size, err);
    if (!lm)
        return RB_EINVAL;
    int rc = job__preview(j, lm, o, path, err);
    lightmap_free(lm);
    return rc;
}

int job_write_outputs(job_t *j, const rad_state_t *st, int why, const job_out_opts_t *o, const char *dir,
                      rb_err_t *err)
{
    char stage[4096], path[4200];
    job__times_t t = {0};
    double t0 = rb_now();
    lightmap_t *lm = lightmap_build(j->scene, j->bsp, j->patches, st->radiance, j->tracer, j->luxel_size, err);
    t.lightmap = rb_now() - t0;
    if (!lm)
        return RB_EINVAL;
    snprintf(stage, sizeof stage, "%s/.radbake-stage.XXXXXX", dir);
    if (!mkdtemp(stage)) {
        lightmap_free(lm);
        return rb_err_set(err, RB_EIO, "cannot write into %s: %s", dir, strerror(errno));
    }
    double t1 = rb_now();
    snprintf(path, sizeof path, "%s/patches.csv", stage);
    int rc = job__write_csv(j, st, path, err);
    if (rc == 0)
        rc = export_bake(j->scene, lm, stage, o->exposure, err);
    if (rc == 0) {
        snprintf(path, sizeof path, "%s/preview.png", stage);
        rc = job__preview(j, lm, o, path, err);
    }
    t.outputs = rb_now() - t1;
    t.total = j->t.prepare + o->solve_s + (rb_now() - t0);
    if (rc == 0) {
        snprintf(path, sizeof path, "%s/report.json", stage);
        rc = job__write_report(j, st, why, o, lm, &t, path, err);
    }
    /* Move into place; report.json is last in the list. */
    for (size_t i = 0; rc == 0 && i < RB_COUNTOF(job__files); i++) {
        char from[4200], to[4200];
        snprintf(from, sizeof from, "%s/%s", stage, job__files[i]);
        snprintf(to, sizeof to, "%s/%s", dir, job__files[i]);
        if (rename(from, to) != 0)
            rc = rb_err_set(err, RB_EIO, "%s: %s", to, strerror(errno));
    }
    job__rmdir_stage(stage);
    lightmap_free(lm);
    return rc;
}
