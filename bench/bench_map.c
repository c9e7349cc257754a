/*
 * bench_map.c - radbake-bench's .map part: id's E1M1 (scenes/quake/) taken
 * from the .map to lightmaps with `radbake bake`'s defaults for a .map
 * (overshooting to a residual of 5e-4: bake_default_threshold), every phase timed: parse, CSG (brushes to faces
 * and their union), the outside flood (a BSP + portals of the pieces),
 * then the final BSP, portals, PVS, patches, the solve and the lightmap;
 * with the faces, leaves, PVS density, patches and peak memory. Then the
 * luxel phase (bench_luxel.c) at Quake's 16-unit luxels, extra 1 and 4,
 * each chain's total (load to the solve plus the phase) against half of
 * the reference chain, and the phase's shadow rays against the raw trace.
 *
 * The comparison is ericw-tools on the same 2-core machine: qbsp 3.0 s,
 * vis 5.2 s, light -bounce 4.7 s, 13 s together: the target is the whole
 * bake under that. The patch size is the bake's default unless
 * --map-patch gives one.
 */
#include "bench.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "bake.h"
#include "bsp.h"
#include "lightmap.h"
#include "luxel.h"
#include "mapscene.h"
#include "patch.h"
#include "portal.h"
#include "pvs.h"
#include "rad.h"
#include "rb.h"
#include "scene.h"
#include "threads.h"
#include "trace.h"

#define TARGET_E1M1_S 13.0 /* ericw-tools qbsp + vis + light -bounce on 2 cores */
/* The luxel chains: half of the reference chain measured again on 2 cores,
 * qbsp + vis + light -bounce 10.4 s, with light -extra4 -bounce 46 s. */
#define TARGET_LUXEL_S 5.0
#define TARGET_LUXEL_X4_S 23.0
#define BMAP_LUXEL 16.0    /* Quake's luxel size, in map units */

static void bmap_fail(bench_t *B, const char *what, const char *msg)
{
    char note[300];
    snprintf(note, sizeof note, "%s: %s", what, msg);
    bench_row(B, "total_s", NAN, "s", 0, note);
    B->failures++;
}

/* The luxel phase after the solve, as bake_write runs it but at Quake's
 * 16-unit luxels: extra 1, then extra 4 (the issue's `light -extra4`
 * comparison: ~20 s more on 2 cores), then the shadow rays against the raw
 * trace. The chain's totals are the solve's (t_pre: load to the solve,
 * c_pre its CPU seconds) plus the phase's. */
static void bmap_luxels(bench_t *B, const scene_t *s, const bake_t *k, const vec3_t *radiance, int converged,
                        double t_pre, double c_pre)
{
    bench_luxel_in_t in = {.s = s, .b = k->bsp, .pvs = k->pvs, .ps = k->patches, .t = k->tracer,
                           .radiance = radiance, .luxel_size = BMAP_LUXEL};
    static const struct {
        int extra;
        const char *prefix, *total, *target;
        double goal;
        const char *ref;
    } run[2] = {
        {1, "luxel", "luxel_total_s", "< 5 s", TARGET_LUXEL_S,
         "half of the reference chain: qbsp + vis + light -bounce measured 10.4 s on 2 cores"},
        {4, "luxel_x4", "luxel_x4_total_s", "< 23 s", TARGET_LUXEL_X4_S,
         "half of qbsp + vis + light -extra4 -bounce, measured 46 s on 2 cores"},
    };
    bench_luxel_run_t r1 = {0};
    for (int i = 0; i < 2; i++) {
        char m[64], note[320];
        luxel_opts_t lo = {.threads = B->o.threads, .seed = 1, .gather = bake_default_gather(JOB_FORMAT_MAP),
                           .extra = run[i].extra};
        bench_luxel_run_t r;
        if (bench_luxel(B, &in, &lo, run[i].prefix, &r) < 0)
            continue;
        if (i == 0)
            r1 = r;
        snprintf(note, sizeof note, "load + bsp + portals + pvs + patches + solve (%.2f s) + luxels (%.2f s); %s",
                 t_pre, r.wall_s, run[i].ref);
        bench_row_target(B, run[i].total, t_pre + r.wall_s, "s", 1, run[i].target, run[i].goal, 0,
                         converged && B->nthreads == 2, note);
        snprintf(m, sizeof m, "%s_total_cpu_s", run[i].prefix);
        snprintf(note, sizeof note, "CPU seconds of that chain, all threads; / %d threads = %.1f s", B->nthreads,
                 (c_pre + r.cpu_s) / B->nthreads);
        bench_row(B, m, c_pre + r.cpu_s, "s", 1, note);
    }
    luxel_opts_t lo = {.threads = B->o.threads, .seed = 1, .gather = bake_default_gather(JOB_FORMAT_MAP), .extra = 1};
    bench_luxel_rays(B, &in, &lo, r1.ok ? &r1 : NULL);
}

void bench_map(bench_t *B, double patch_size)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/scenes/quake/E1M1-edited-ents.map", B->o.scenes_dir);
    B->scene = "e1m1";
    B->polys = 0;
    printf("\n.map: E1M1 from the .map to lightmaps, overshooting to a residual of %g, %d threads; target < %.0f s "
           "(ericw-tools qbsp 3.0 + vis 5.2 + light -bounce 4.7 s)\n\n",
           bake_default_threshold(JOB_FORMAT_MAP, bake_default_overshoot(JOB_FORMAT_MAP)), B->nthreads, TARGET_E1M1_S);
    bench_print_header();
    rb_err_t err = {{0}};
    map_info_t info = {0};
    map_opts_t mo = {.info = &info};
    scene_t *s = scene_new();
    double t0 = rb_now(), c0 = bench_cpu();
    int rc = map_load(s, path, &mo, &err);
    if (rc == 0)
        rc = scene_finish(s, &err);
    double t_load = rb_now() - t0;
    if (rc) {
        bmap_fail(B, "load", err.msg);
        map_info_free(&info);
        scene_free(s);
        return;
    }
    B->polys = s->npolys;
    /* The CPU seconds of the PVS phase alone: the bake is taken up to it
     * first, then the rest of the way. */
    bake_opts_t bo = {.patch_size = patch_size, .trace = trace_default_backend(), .threads = B->o.threads};
    bake_t *k = bake_new(s, &bo);
    double c = bench_cpu();
    rc = bake_prepare(k, BAKE_PORTALS, &err);
    c = bench_cpu();
    rc = rc ? rc : bake_prepare(k, BAKE_PVS, &err);
    double c_pvs = bench_cpu() - c;
    rc = rc ? rc : bake_prepare(k, BAKE_READY, &err);
    double t_bsp = k->t.bsp, t_portals = k->t.portals, t_pvs = k->t.pvs, t_patches = k->t.patches;
    double size = k->patch_size;
    const bsp_t *b = k->bsp;
    const portal_set_t *po = k->portals;
    const pvs_t *pvs = k->pvs;
    const patch_set_t *ps = k->patches;
    const tracer_t *tr = k->tracer;
    const rad_scene_t *rs = k->rs;
    double t;
    if (!rs) {
        bmap_fail(B, "pipeline", err.msg);
    } else {
        rad_state_t *st = rad_state_new(rs);
        rad_opts_t ro = rad_opts_default(); /* what radbake bake gives a .map (bakeopts.c) */
        ro.threads = B->o.threads;
        ro.overshoot = bake_default_overshoot(JOB_FORMAT_MAP);
        ro.threshold = bake_default_threshold(JOB_FORMAT_MAP, ro.overshoot);
        ro.vis_adapt = bake_default_vis_adapt(JOB_FORMAT_MAP);
        t = rb_now();
        c = bench_cpu();
        int why = rad_solve(rs, st, &ro, NULL, NULL);
        double t_solve = rb_now() - t, c_solve = bench_cpu() - c;
        t = rb_now();
        c = bench_cpu();
        lightmap_t *lm = lightmap_build(s, b, ps, st->radiance, tr, lightmap_default_luxel(s, size), &err);
        double t_lm = rb_now() - t, c_lm = bench_cpu() - c;
        double total = rb_now() - t0, c_total = bench_cpu() - c0;
        double t_pre = total - t_lm, c_pre = c_total - c_lm;
        char note[320];
        bench_row(B, "parse_s", info.t_parse, "s", 1, "");
        snprintf(note, sizeof note, "%d brushes used of %d, %d brush faces -> %d pieces", info.brushes_used,
                 info.brushes, info.faces_brush, info.faces_csg);
        bench_row(B, "csg_s", info.t_csg, "s", 1, note);
        snprintf(note, sizeof note, "BSP + portals of the pieces: %d facing the outside removed", info.faces_outside);
        bench_row(B, "outside_flood_s", info.t_flood, "s", 1, note);
        bench_row(B, "load_s", t_load, "s", 1, "parse + csg + flood + scene");
        bench_row(B, "bsp_s", t_bsp, "s", 1, "");
        bench_row(B, "portals_s", t_portals, "s", 1, "");
        bench_row(B, "pvs_s", t_pvs, "s", 1, "");
        bench_row(B, "pvs_cpu_s", c_pvs, "s", 1, "CPU seconds, all threads");
        bench_row(B, "patches_s", t_patches, "s", 1, "");
        snprintf(note, sizeof note, "%s after %d iterations, residual %.2e, %.1f M rays",
                 why == RAD_CONVERGED ? "converged" : "stopped", st->iteration, rad_residual(st),
                 (double)st->rays * 1e-6);
        bench_row(B, "bake_s", t_solve, "s", 1, note);
        bench_row(B, "bake_cpu_s", c_solve, "s", 1, "CPU seconds, all threads");
        bench_row(B, "lightmap_s", lm ? t_lm : NAN, "s", 1, lm ? "" : err.msg);
        snprintf(note, sizeof note, "patch size %g%s", size, patch_size > 0 ? "" : " (the bake's default)");
        bench_row_target(B, "total_s", total, "s", 1, "< 13 s", TARGET_E1M1_S, 0, why == RAD_CONVERGED, note);
        snprintf(note, sizeof note, "CPU seconds, all threads; / %d threads = %.1f s (an idle machine's best)",
                 B->nthreads, c_total / B->nthreads);
        bench_row(B, "total_cpu_s", c_total, "s", 1, note);
        bench_row(B, "faces", s->npolys, "", 1, "scene polygons after CSG and the outside removal");
        snprintf(note, sizeof note, "%d empty, %d solid", po->empty_leaves, po->solid_leaves);
        bench_row(B, "leaves", b->nleaves, "", 1, note);
        snprintf(note, sizeof note, "%.1f%% of the empty leaves",
                 po->empty_leaves ? 100.0 * pvs_density(pvs, b) / po->empty_leaves : 0.0);
        bench_row(B, "pvs_density", pvs_density(pvs, b), "leaves", 1, note);
        bench_row(B, "patches", ps->n, "", 1, "");
        bench_row(B, "lights", s->nlights, "", 1, "");
        bench_row(B, "peak_rss", (double)rb_peak_rss() / (1 << 20), "MiB", 1, "process peak so far");
        lightmap_free(lm);
        bmap_luxels(B, s, k, st->radiance, why == RAD_CONVERGED, t_pre, c_pre);
        rad_state_free(st);
    }
    bake_free(k); /* and s */
    map_info_free(&info);
}
