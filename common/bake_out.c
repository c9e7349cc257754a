/*
 * bake_out.c - the write stage of the bake (bake.h): the lightmap, then
 * patches.csv, lightmap.hdr, lightmap.png, scene.obj + scene.mtl,
 * scene.glb, preview.png and report.json (docs/formats.md describes each), each made
 * in memory and handed to a sink (sink.h), report.json last, so a report
 * always describes outputs that exist.
 *
 * patches.csv and lightmap.hdr depend on the state alone (never on times,
 * threads or workers), so they are the files the determinism tests
 * compare bit for bit.
 */
#include "bake.h"

#include "bspfile.h"
#include "qlight.h"

#include "export.h"
#include "gltf.h"
#include "image.h"
#include "json.h"
#include "lightmap.h"
#include "luxel.h"
#include "threads.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

static const char *const bake__files[] = {"patches.csv", "lightmap.hdr", "lightmap.png", "scene.obj", "scene.mtl",
                                          "scene.glb",   "preview.png",  "report.json"};

const char *const *bake_output_names(int *n)
{
    *n = (int)RB_COUNTOF(bake__files);
    return bake__files;
}

int bake_output_name_ok(const char *name)
{
    for (size_t i = 0; i < RB_COUNTOF(bake__files); i++)
        if (!strcmp(name, bake__files[i]))
            return 1;
    size_t n = strlen(name);
    if (n < 5 || n > 255 || name[0] == '.' || (strcmp(name + n - 4, ".bsp") && strcmp(name + n - 4, ".lit")))
        return 0;
    for (size_t i = 0; i < n; i++) {
        char c = name[i];
        if (!((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || strchr("._+-", c)))
            return 0;
    }
    return 1;
}

/* ---- one output in memory ---------------------------------------------------------- */

typedef struct bake__mem {
    FILE *f;
    char *buf;
    size_t len;
} bake__mem_t;

static int bake__open(bake__mem_t *m, rb_err_t *err)
{
    m->buf = NULL;
    m->len = 0;
    m->f = open_memstream(&m->buf, &m->len);
    return m->f ? 0 : rb_err_set(err, RB_EIO, "cannot open a memory stream: %s", strerror(errno));
}

/* Close m and, if rc is 0 and the stream took every byte, put it into k
 * as name. Returns the first failure. */
/* Close m; the first failure of the writer (rc) or of the stream. m->buf
 * then holds every byte written (the caller frees it). */
static int bake__close(bake__mem_t *m, int rc, const char *name, rb_err_t *err)
{
    int bad = ferror(m->f) != 0;
    bad |= fclose(m->f) != 0;
    m->f = NULL;
    if (rc == 0 && bad)
        rc = rb_err_set(err, RB_EIO, "%s: cannot write it in memory", name);
    return rc;
}

static int bake__put(bake__mem_t *m, int rc, sink_t *k, const char *name, rb_err_t *err)
{
    rc = bake__close(m, rc, name, err);
    if (rc == 0)
        rc = k->put(k, name, m->buf, m->len, err);
    free(m->buf);
    m->buf = NULL;
    return rc;
}

static void bake__csv(const bake_t *j, const rad_state_t *st, FILE *f)
{
    fprintf(f, "patch,face,material,cx,cy,cz,nx,ny,nz,area,r,g,b\n");
    const patch_set_t *ps = j->patches;
    for (int i = 0; i < ps->n; i++) {
        const patch_t *p = &ps->p[i];
        double rgb[3];
        rad_patch_radiance(st, i, rgb);
        const char *mat = j->scene->mats[j->scene->polys[p->poly].material].name;
        fprintf(f, "%d,%d,%s,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g\n", i, p->poly, mat, p->c.x,
                p->c.y, p->c.z, p->n.x, p->n.y, p->n.z, p->area, rgb[0], rgb[1], rgb[2]);
    }
}

typedef struct bake__times {
    double lightmap, outputs, total;
} bake__times_t;

/* report.json's figures of the luxel phase shared out, in its service object. */
static void bake__json_parts(json_t *js, const bake_out_opts_t *o)
{
    json_int(js, "luxel_parts", o->light_parts);
    json_int(js, "luxel_parts_by_workers", o->light_parts_workers);
    json_int(js, "luxel_parts_from_store", o->light_parts_stored);
    json_num(js, "luxel_parts_s", o->light_s);
    json_int(js, "luxel_parts_verified", o->light_verified);
    json_int(js, "luxel_parts_refused", o->light_refused);
}

static const char *bake__lighting_name(bake_lighting_t l)
{
    return l == BAKE_LIGHTING_PATCH ? "patch" : l == BAKE_LIGHTING_NONE ? "none" : "luxel";
}

/* lm and ls are zero for a bake without a lightmap (BAKE_LIGHTING_NONE). */
static void bake__report(const bake_t *j, const rad_state_t *st, int why, const bake_out_opts_t *o,
                         const lightmap_t *lm, const luxel_stats_t *ls, const bake__times_t *t, FILE *f)
{
    const scene_t *s = j->scene;
    rad_opts_t ro = o->rad ? *o->rad : rad_opts_default();
    json_t js;
    json_begin(&js, f);
    json_str(&js, "scene", o->scene_label ? o->scene_label : "");
    json_obj(&js, "stats");
    json_int(&js, "polygons", s->npolys);
    json_int(&js, "materials", s->nmats);
    json_int(&js, "lights", s->nlights);
    json_num(&js, "area", scene_area(s));
    json_int(&js, "leaves", j->bsp->nleaves);
    json_int(&js, "empty_leaves", j->portals->empty_leaves);
    json_int(&js, "patches", j->patches->n);
    if (j->o.adapt > 0) { /* what the adaptive patches did (refine.h) */
        json_int(&js, "patches_before_splits", j->refine.before);
        json_int(&js, "patch_splits_light", j->refine.split_light);
        json_int(&js, "patch_splits_contact", j->refine.split_contact);
        json_num(&js, "patch_split_rays", (double)j->refine.rays);
    }
    json_num(&js, "pvs_mean_visible_leaves", j->pvs ? pvs_density(j->pvs, j->bsp) : (double)j->portals->empty_leaves);
    json_int(&js, "pvs_capped_portals", j->pvs ? j->pvs->capped_portals : 0);
    json_int(&js, "lightmap_width", lm->w);
    json_int(&js, "lightmap_height", lm->h);
    json_close(&js);
    json_obj(&js, "parameters");
    json_str(&js, "form_factor", ro.ff == RAD_FF_AREA ? "area" : "point");
    json_int(&js, "vis_rays", ro.vis_rays);
    json_num(&js, "vis_adapt", ro.vis_adapt);
    json_int(&js, "overshoot", ro.overshoot);
    json_num(&js, "patch_size", j->patch_size);
    json_int(&js, "adaptive", j->o.adapt);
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
    json_str(&js, "trace", trace_backend_name(j->o.trace));
    json_num(&js, "exposure", o->exposure);
    json_str(&js, "lightmap", o->lightmap == BAKE_LIGHTMAP_IRRADIANCE && lm->incident ? "irradiance" : "radiance");
    json_close(&js);
    json_obj(&js, "result");
    json_str(&js, "stopped_by", why == RAD_CONVERGED ? "converged" : why == RAD_STOPPED ? "caller" : "max_iterations");
    json_int(&js, "iterations", st->iteration);
    json_num(&js, "residual", rad_residual(st));
    json_int(&js, "rays", (long long)st->rays);
    json_close(&js);
    json_obj(&js, "lighting");
    json_str(&js, "method", bake__lighting_name(o->lighting));
    if (o->lighting == BAKE_LIGHTING_LUXEL) {
        json_int(&js, "extra", o->extra > 0 ? o->extra : 1);
        json_int(&js, "gather", o->gather < 0 ? 0 : o->gather > 0 ? o->gather : LUXEL_GATHER);
        json_int(&js, "luxels", ls->luxels);
        json_int(&js, "samples", ls->samples);
        json_int(&js, "gathered", ls->gathered);
        json_int(&js, "gather_nodes", ls->gather_nodes);
        json_int(&js, "gathered_self", ls->gathered_self);
        json_int(&js, "rays", (long long)ls->rays);
        json_int(&js, "faces", ls->faces);
        json_num(&js, "face_mean_rms", ls->face_rms);
        json_num(&js, "face_mean_max", ls->face_max);
        json_int(&js, "face_mean_worst", ls->face_worst);
    }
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
    if (o->lighting == BAKE_LIGHTING_LUXEL) {
        json_num(&js, "bounce", ls->bounce_s);
        json_num(&js, "luxels", ls->luxel_s);
    }
    json_num(&js, "outputs", t->outputs);
    json_num(&js, "total", t->total);
    json_close(&js);
    if (o->workers > 0 || o->light_parts > 0) {
        json_obj(&js, "service");
        json_int(&js, "workers", o->workers);
        json_int(&js, "bytes_sent", (long long)o->bytes_sent);
        json_int(&js, "bytes_received", (long long)o->bytes_received);
        json_int(&js, "receiving_patches", (long long)o->receivers);
        json_num(&js, "bytes_per_receiving_patch",
                 o->receivers ? (double)(o->bytes_sent + o->bytes_received) / (double)o->receivers : 0);
        json_num(&js, "max_process_bytes_per_iteration", o->max_process_bytes);
        json_num(&js, "coordinator_s_per_iteration", o->serial_s);
        json_num(&js, "coordinator_handout_s_per_iteration", o->handout_s);
        json_num(&js, "coordinator_cpu_s_per_iteration", o->serial_cpu_s);
        json_int(&js, "checkpoints", o->checkpoints);
        json_num(&js, "checkpoint_s", o->checkpoint_s);
        json_int(&js, "redone_shares", o->redone);
        json_int(&js, "verified_shares", o->verified);
        json_int(&js, "tree_sums", o->tree_sums);
        json_int(&js, "tree_redone_shares", o->tree_redone);
        bake__json_parts(&js, o);
        json_close(&js);
    }
    json_obj(&js, "memory");
    json_int(&js, "peak_rss", (long long)rb_peak_rss());
    json_int(&js, "prepare_bytes", (long long)bake_memory(j)); /* what --prepare-memory bounds */
    json_int(&js, "solver_bytes_per_patch", (long long)rad_bytes_per_patch());
    json_close(&js);
    json_end(&js);
}

static int bake__preview(const bake_t *j, const lightmap_t *lm, const bake_out_opts_t *o, FILE *f,
                         rb_err_t *err)
{
    preview_camera_t cam = o->camera;
    preview_opts_t po = {.width = o->width, .height = o->height, .threads = o->threads, .exposure = o->exposure};
    int w = o->width ? o->width : PREVIEW_DEFAULT_W, h = o->height ? o->height : PREVIEW_DEFAULT_H;
    if (!o->has_camera)
        preview_default_camera(j->scene, j->tracer, PREVIEW_DEFAULT_FOV, (double)w / h, &cam);
    image_t *im = preview_render(lm, j->tracer, &cam, &po, err);
    if (!im)
        return RB_EINVAL;
    int rc = image_write_png_stream(im, f, o->exposure, "preview.png", err);
    image_free(im);
    return rc;
}

/* The luxel phase: the atlas lit from state st as o asks (luxel.h or
 * lightmap.h); *ls (if not NULL) gets the luxel figures, zero for patch
 * lighting. */
/* Patch lighting's irradiance atlas: the patches' light arriving,
 * (radiance - Ke) / Kd per channel, interpolated like their radiance. The
 * solver keeps no incident light, so a channel a patch does not reflect
 * (Kd 0) takes the grey of its other channels (what arrives at a grey
 * surface beside it), and a patch reflecting nothing gets 0: defined
 * everywhere, never a division by 0. Same layout as the radiance atlas
 * (the same build, the same inputs but the values). */
static image_t *bake__patch_incident(const bake_t *j, const rad_state_t *st, const lightmap_opts_t *lo)
{
    const patch_set_t *ps = j->patches;
    vec3_t *q = rb_malloc((size_t)RB_MAX(ps->n, 1) * sizeof *q);
    for (int i = 0; i < ps->n; i++) {
        const scene_material_t *m = &j->scene->mats[j->scene->polys[ps->p[i].poly].material];
        double r[3] = {st->radiance[i].x - m->ke.x, st->radiance[i].y - m->ke.y, st->radiance[i].z - m->ke.z};
        double kd[3] = {m->kd.x, m->kd.y, m->kd.z}, out[3], sum = 0, ksum = 0;
        for (int c = 0; c < 3; c++)
            if (kd[c] > 0) {
                sum += fmax(r[c], 0);
                ksum += kd[c];
            }
        for (int c = 0; c < 3; c++)
            out[c] = kd[c] > 0 ? fmax(r[c], 0) / kd[c] : ksum > 0 ? sum / ksum : 0;
        q[i] = v3(out[0], out[1], out[2]);
    }
    rb_err_t e;
    lightmap_t *lm = lightmap_build_opts(j->scene, j->bsp, j->patches, q, j->tracer, j->luxel_size, lo, &e);
    free(q);
    if (!lm)
        return NULL; /* it built once with these inputs: not expected */
    image_t *im = lm->atlas;
    lm->atlas = NULL;
    lightmap_free(lm);
    return im;
}

static lightmap_t *bake__lightmap(const bake_t *j, const rad_state_t *st, const bake_out_opts_t *o,
                                  luxel_stats_t *ls, int no_incident, rb_err_t *err)
{
    if (ls)
        memset(ls, 0, sizeof *ls);
    if (o->lighting == BAKE_LIGHTING_PATCH) {
        lightmap_opts_t lo = {.threads = o->threads};
        lightmap_t *lm = lightmap_build_opts(j->scene, j->bsp, j->patches, st->radiance, j->tracer, j->luxel_size,
                                             &lo, err);
        if (lm && !no_incident)
            lm->incident = bake__patch_incident(j, st, &lo);
        return lm;
    }
    /* Luxels lit one by one resolve light finer than the patches do: by
     * default twice as fine as patch lighting's (an eighth of a patch). */
    double luxel = bake_luxel_size(j);
    rad_opts_t ro = o->rad ? *o->rad : rad_opts_default();
    luxel_opts_t lo = {.extra = o->extra, .threads = o->threads, .seed = ro.seed, .no_pvs = j->pvs == NULL,
                       .gather = o->gather < 0 ? 0 : o->gather > 0 ? o->gather : LUXEL_GATHER,
                       .progress = o->luxels_lit, .incident_atlas = !no_incident, .part = o->part};
    if (j->scene->vnormals) { /* OBJ vn: direct light's cosine from the interpolated vertex normals */
        lo.normal_at = scene_shading_normal_at;
        lo.normal_ud = j->scene;
    }
    return luxel_lightmap(j->scene, j->bsp, j->pvs, j->patches, j->tracer, st->radiance, luxel, &lo, ls, err);
}

int bake_preview_png(bake_t *j, const rad_state_t *st, const bake_out_opts_t *o, void **png, size_t *len,
                     rb_err_t *err)
{
    /* A look at a state still changing: the patches interpolated, in a
     * fraction of the luxel phase's time (the final preview.png is lit
     * per luxel). */
    bake_out_opts_t po = *o;
    po.lighting = BAKE_LIGHTING_PATCH;
    lightmap_t *lm = bake__lightmap(j, st, &po, NULL, 1, err);
    if (!lm)
        return RB_EINVAL;
    bake__mem_t m;
    int rc = bake__open(&m, err);
    if (rc == 0) {
        rc = bake__close(&m, bake__preview(j, lm, o, m.f, err), "preview.png", err);
        if (rc == 0) {
            *png = m.buf;
            *len = m.len;
        } else {
            free(m.buf);
        }
    }
    lightmap_free(lm);
    return rc;
}

/* ---- a compiled level: the lit level, its .lit, the report ------------------------ */

static void bake__level_report(const bake_t *j, const rad_state_t *st, int why, const bake_out_opts_t *o,
                               const qlight_result_t *r, double light_s, FILE *f)
{
    json_t js;
    json_begin(&js, f);
    json_str(&js, "scene", o->scene_label ? o->scene_label : "");
    json_str(&js, "format", "bsp");
    json_obj(&js, "stats");
    json_int(&js, "faces", r->st.faces);
    json_int(&js, "faces_lit", r->st.faces_lit);
    json_int(&js, "polygons", r->st.polys);
    json_int(&js, "lights", r->st.lights);
    json_int(&js, "styles", r->st.styles);
    json_int(&js, "faces_over_4_styles", r->st.too_many_styles);
    json_int(&js, "luxels", r->st.luxels);
    json_int(&js, "patches", j->patches->n);
    json_num(&js, "median_brightness", r->st.median_brightness);
    json_close(&js);
    json_obj(&js, "result");
    json_str(&js, "stopped_by", why == RAD_CONVERGED ? "converged" : why == RAD_STOPPED ? "caller" : "max_iterations");
    json_int(&js, "iterations", st->iteration);
    json_num(&js, "residual", rad_residual(st));
    json_close(&js);
    json_obj(&js, "time");
    json_num(&js, "prepare", j->t.prepare);
    json_num(&js, "pvs", j->t.pvs);
    json_num(&js, "solve", o->solve_s);
    json_num(&js, "luxels", light_s); /* here: with the phase shared out, copying the workers' charts */
    json_close(&js);
    if (o->light_parts > 0) { /* the luxel phase shared out (docs/protocol.md "The luxel phase") */
        json_obj(&js, "service");
        json_int(&js, "workers", o->workers);
        bake__json_parts(&js, o);
        json_close(&js);
    }
    json_str_array(&js, "warnings", r->warnings, r->nwarnings);
    json_end(&js);
}

/* scene.glb of scene s and its lightmap lm (with lm->incident when it
 * has one): the radiance atlas as the emissive image, the irradiance atlas
 * beside it, the job's textures. */
static int bake__glb(const bake_t *j, const lightmap_t *lm, const bake_out_opts_t *o, sink_t *k, rb_err_t *err)
{
    bake__mem_t rad = {0}, inc = {0}, m;
    int rc = bake__open(&rad, err);
    if (rc == 0)
        rc = bake__close(&rad, image_write_png_stream(lm->atlas, rad.f, o->exposure, "scene.glb", err), "scene.glb",
                         err);
    if (rc == 0 && lm->incident && (rc = bake__open(&inc, err)) == 0)
        rc = bake__close(&inc, image_write_png_stream(lm->incident, inc.f, o->exposure, "scene.glb", err),
                         "scene.glb", err);
    if (rc == 0 && (rc = bake__open(&m, err)) == 0) {
        gltf_opts_t go = {.radiance_png = rad.buf, .radiance_len = rad.len, .irradiance_png = inc.buf,
                          .irradiance_len = inc.len, .files = j->textures, .nfiles = j->ntextures,
                          .z_up = j->format == JOB_FORMAT_MAP || j->level != NULL};
        rc = bake__put(&m, gltf_write_stream(j->scene, lm, &go, m.f, err), k, "scene.glb", err);
    }
    free(rad.buf);
    free(inc.buf);
    return rc;
}

/* A compiled level's scene.glb: its faces with their texture coordinates
 * (the texinfo's) and the solution's patches interpolated into an atlas
 * (radiance and the light arriving), a look at the bake in any glTF
 * viewer; the level's own lightmaps, on the engine's grid with its light
 * styles, are the .bsp's and the .lit's. */
static int bake__level_glb(bake_t *j, const rad_state_t *st, const bake_out_opts_t *o, sink_t *k, rb_err_t *err)
{
    bake_out_opts_t po = *o;
    po.lighting = BAKE_LIGHTING_PATCH;
    lightmap_t *lm = bake__lightmap(j, st, &po, NULL, 0, err);
    if (!lm)
        return RB_EINVAL;
    int rc = bake__glb(j, lm, o, k, err);
    lightmap_free(lm);
    return rc;
}

/* The light step's options for a compiled level's outputs: bake_write's
 * and bake_light's are the same, so the two build the same passes. */
static qlight_light_opts_t bake__qlight_opts(const bake_out_opts_t *o)
{
    return (qlight_light_opts_t){.extra = o->extra, .gather = o->gather, .threads = o->threads,
                                 .bspx_hdr = o->bspx, .minlight = o->minlight, .part = o->part};
}

static int bake__write_level(bake_t *j, const rad_state_t *st, int why, const bake_out_opts_t *o, sink_t *k,
                             rb_err_t *err)
{
    qlight_light_opts_t lo = bake__qlight_opts(o);
    qlight_result_t r;
    double t0 = rb_now();
    int rc = qlight_level_light(j->level, j, st, &lo, &r, NULL, NULL, err);
    if (rc < 0)
        return rc;
    double light_s = rb_now() - t0;
    uint8_t *bsp = NULL, *lit = NULL;
    size_t bl = 0, ll = 0;
    rc = qlight_result_bytes(j->level_file, &r, o->bspx, &bsp, &bl, o->no_lit ? NULL : &lit, &ll, err);
    const char *name = j->name[0] ? j->name : "level.bsp";
    char litname[sizeof j->name + 8];
    qlight_lit_name(name, litname, sizeof litname);
    if (rc == 0)
        rc = k->put(k, name, bsp, bl, err);
    if (rc == 0 && lit)
        rc = k->put(k, litname, lit, ll, err);
    if (rc == 0)
        rc = bake__level_glb(j, st, o, k, err);
    bake__mem_t m;
    if (rc == 0 && (rc = bake__open(&m, err)) == 0) {
        bake__level_report(j, st, why, o, &r, light_s, m.f);
        rc = bake__put(&m, 0, k, "report.json", err);
    }
    free(bsp);
    free(lit);
    qlight_result_free(&r);
    return rc;
}

/* The files of lightmap lm: lightmap.hdr and .png (what --lightmap asks),
 * scene.obj + scene.mtl, scene.glb (both atlases) and preview.png. */
static int bake__lightmap_files(const bake_t *j, const lightmap_t *lm, const bake_out_opts_t *o, sink_t *k,
                                rb_err_t *err)
{
    int irr = o->lightmap == BAKE_LIGHTMAP_IRRADIANCE && lm->incident;
    const image_t *files_im = irr ? lm->incident : lm->atlas;
    bake__mem_t m;
    int rc = bake__open(&m, err);
    if (rc == 0) {
        image_write_hdr_stream(files_im, m.f);
        rc = bake__put(&m, 0, k, "lightmap.hdr", err);
    }
    if (rc == 0 && (rc = bake__open(&m, err)) == 0)
        rc = bake__put(&m, image_write_png_stream(files_im, m.f, o->exposure, "lightmap.png", err), k,
                       "lightmap.png", err);
    if (rc == 0 && (rc = bake__open(&m, err)) == 0) {
        export_obj_stream(j->scene, lm, m.f, "scene.mtl");
        rc = bake__put(&m, 0, k, "scene.obj", err);
    }
    if (rc == 0 && (rc = bake__open(&m, err)) == 0) {
        export_mtl_stream(j->scene, m.f, "lightmap.png", irr);
        rc = bake__put(&m, 0, k, "scene.mtl", err);
    }
    if (rc == 0)
        rc = bake__glb(j, lm, o, k, err);
    if (rc == 0 && (rc = bake__open(&m, err)) == 0)
        rc = bake__put(&m, bake__preview(j, lm, o, m.f, err), k, "preview.png", err);
    return rc;
}

int bake_write(bake_t *j, const rad_state_t *st, int why, const bake_out_opts_t *o, sink_t *k, rb_err_t *err)
{
    if (j->level)
        return bake__write_level(j, st, why, o, k, err);
    bake__times_t t = {0};
    double t0 = rb_now();
    /* the luxel phase: direct light per luxel, the bounce from the patches
     * (none with --lighting none: the report then has a zero lightmap) */
    static const lightmap_t no_lightmap;
    luxel_stats_t ls = {0};
    lightmap_t *lm = NULL;
    if (o->lighting != BAKE_LIGHTING_NONE) {
        lm = bake__lightmap(j, st, o, &ls, 0, err);
        t.lightmap = rb_now() - t0;
        if (!lm)
            return RB_EINVAL;
    }
    double t1 = rb_now();
    bake__mem_t m;
    int rc = bake__open(&m, err);
    if (rc == 0) {
        bake__csv(j, st, m.f);
        rc = bake__put(&m, 0, k, "patches.csv", err);
    }
    if (rc == 0 && lm)
        rc = bake__lightmap_files(j, lm, o, k, err);
    t.outputs = rb_now() - t1;
    t.total = j->t.prepare + o->solve_s + (rb_now() - t0);
    if (rc == 0 && (rc = bake__open(&m, err)) == 0) {
        bake__report(j, st, why, o, lm ? lm : &no_lightmap, &ls, &t, m.f);
        rc = bake__put(&m, 0, k, "report.json", err);
    }
    lightmap_free(lm);
    return rc;
}

/* ---- the luxel phase in parts ------------------------------------------------------- */

double bake_luxel_size(const bake_t *b)
{
    return !(b->o.luxel_size > 0) ? lightmap_fit_luxel(b->scene, b->patch_size / LUXEL_DEFAULT_DIV) : b->luxel_size;
}

int bake_light_parted(const bake_t *b, const bake_out_opts_t *o)
{
    return b && b->scene && b->scene->npolys > 0 && (b->level || o->lighting == BAKE_LIGHTING_LUXEL);
}


int bake_light_plan(const bake_t *b, const bake_out_opts_t *o, int **first)
{
    int n = b->scene->npolys;
    double aim = o && o->part_luxels > 0 ? o->part_luxels : BAKE_LIGHT_PART_LUXELS;
    double l = b->level ? 16 : bake_luxel_size(b), total = 0; /* Quake's luxels are 16 units */
    double *w = rb_malloc((size_t)RB_MAX(n, 1) * sizeof *w);
    /* A polygon's weight: its luxels, and a few for its border and its
     * fixed costs, so that many small polygons count too. */
    for (int i = 0; i < n; i++) {
        w[i] = b->scene->polys[i].area / (l * l) + 4;
        total += w[i];
    }
    double want = ceil(total / aim);
    int parts = (int)RB_MIN(RB_MIN(want, (double)BAKE_LIGHT_MAX_PARTS), (double)n);
    parts = RB_MAX(parts, 1);
    int *f = rb_malloc((size_t)(parts + 1) * sizeof *f);
    f[0] = 0;
    double acc = 0;
    int k = 1;
    for (int i = 0; i < n && k < parts; i++) {
        acc += w[i];
        /* cut after polygon i once the part is full, leaving a polygon for each part still to come */
        if (acc >= total * k / parts && i + 1 <= n - (parts - k))
            f[k++] = i + 1;
    }
    for (; k < parts; k++) /* not reached by the rule above, kept for safety */
        f[k] = RB_MIN(f[k - 1] + 1, n);
    f[parts] = n;
    free(w);
    *first = f;
    return parts;
}

int bake_light(bake_t *b, const rad_state_t *st, const bake_out_opts_t *o, rb_err_t *err)
{
    if (b->level) {
        qlight_light_opts_t lo = bake__qlight_opts(o);
        qlight_result_t r;
        int rc = qlight_level_light(b->level, b, st, &lo, &r, NULL, NULL, err);
        if (rc < 0)
            return rc;
        qlight_result_free(&r);
        return 0;
    }
    luxel_stats_t ls;
    lightmap_t *lm = bake__lightmap(b, st, o, &ls, 0, err);
    if (!lm)
        return RB_EINVAL;
    lightmap_free(lm);
    return 0;
}

int bake_write_dir(bake_t *j, const rad_state_t *st, int why, const bake_out_opts_t *o, const char *dir,
                   rb_err_t *err)
{
    sink_dir_t d;
    if (sink_dir_open(&d, dir, err) < 0)
        return RB_EIO;
    int rc = bake_write(j, st, why, o, &d.base, err);
    if (rc < 0) {
        sink_dir_abort(&d);
        return rc;
    }
    return sink_dir_commit(&d, err);
}
