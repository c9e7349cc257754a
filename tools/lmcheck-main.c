/*
 * lmcheck-main.c - radbake-lmcheck: a bake's lightmap as a viewer reads
 * it, against the path tracer at the same points (lmcheck.h).
 *
 *   radbake-lmcheck BAKEDIR SCENE.obj [--material NAME ...] [--facing X,Y,Z ...]
 *                   [--grid N] [--margin M] [--samples N] [--threads N]
 *                   [--seed S] [--light X,Y,Z,R,G,B ...] [--trace bsp|embree|brute]
 *                   [--csv FILE] [--points-out FILE] [--contact D]
 *
 * BAKEDIR is what `radbake bake SCENE -o BAKEDIR` wrote (scene.obj with its
 * vt, lightmap.hdr); SCENE the scene it baked, with the same --light
 * options (the bake's files do not keep its point lights). Faces: every
 * --material NAME is a face group (the input faces of that material), every
 * --facing X,Y,Z one more (faces whose normal is within 1 degree of that
 * direction); a face goes to the first group that takes it; with neither,
 * one group per material. Per face an N x N grid (default 24), kept
 * --margin world units off the face's outline (default one luxel of
 * the bake, from scene.obj's header; 1% of the scene's diagonal without it); buried points (under a box standing on the floor) are left
 * out. The reference: pt_points with --samples paths per point (default
 * 16384).
 *
 * Example (the measure: the Cornell box's floor and back wall):
 *
 *   radbake bake scenes/cornell/CornellBox-Original.obj -o /tmp/cb
 *   radbake-lmcheck /tmp/cb scenes/cornell/CornellBox-Original.obj \
 *       --material floor --material backWall
 *
 * Prints per group and over all: points, RMS and mean relative error of
 * luminance, the fraction within 5%, the reference's own mean relative
 * standard error, then the worst points. --csv writes one row per point
 * (point,group,face,poly,x,y,z,lm_r,lm_g,lm_b,ref_r,ref_g,ref_b,se_r,
 * se_g,se_b,rel); --points-out the points as radbake-pathtrace --points
 * reads them. Exit status: 0 done, 1 a file or the scene failed, 2 bad
 * usage.
 */
#include "bsp.h"
#include "lmcheck.h"
#include "pathtrace.h"
#include "trace.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define LMM_MAX_ARGS 256  /* of --material, --facing and --light each */
#define LMM_FACING_COS 0.99984769515639 /* cos 1 degree */

static void usage(FILE *f)
{
    fprintf(f, "usage: radbake-lmcheck BAKEDIR SCENE.obj [options]\n"
               "  --material NAME       a face group: the faces of that material (repeatable)\n"
               "  --facing X,Y,Z        a face group: faces with that normal, within 1 degree (repeatable)\n"
               "                        (neither: one group per material)\n"
               "  --grid N              points a side per face (default 24)\n"
               "  --margin M            world units kept off a face's outline (default: one luxel)\n"
               "  --contact D           only points within D world units of another surface in front of\n"
               "                        their face (a box's foot, a corner): the contact shadows\n"
               "  --samples N           reference paths per point (default 16384)\n"
               "  --threads N           threads (default: all cores)\n"
               "  --seed S              reference seed (default 1)\n"
               "  --light X,Y,Z,R,G,B   point light, as given to radbake bake (repeatable)\n"
               "  --trace bsp|embree|brute  ray tracer of the reference (default: embree when built in)\n"
               "  --csv FILE            one row per point\n"
               "  --points-out FILE     the points as \"POLY X Y Z\" lines (radbake-pathtrace --points)\n");
}

typedef struct lmm_group {
    char label[SCENE_MAX_NAME + 32];
    int material; /* >= 0: by material */
    vec3_t facing; /* else by normal */
} lmm_group_t;

/* Write the per-point CSV or the points file; returns 0 or RB_EIO. */
static int write_csv(const char *path, const lmc_point_t *p, int n, const vec3_t *lm, const pt_result_t *ref,
                     const lmm_group_t *groups, rb_err_t *err)
{
    FILE *f = fopen(path, "w");
    if (!f)
        return rb_err_set(err, RB_EIO, "cannot write %s: %s", path, strerror(errno));
    fprintf(f, "point,group,face,poly,x,y,z,lm_r,lm_g,lm_b,ref_r,ref_g,ref_b,se_r,se_g,se_b,rel\n");
    for (int i = 0; i < n; i++)
        fprintf(f, "%d,%s,%d,%d,%.9g,%.9g,%.9g,%.7g,%.7g,%.7g,%.7g,%.7g,%.7g,%.4g,%.4g,%.4g,%.6g\n", i,
                groups[p[i].group].label, p[i].face, p[i].poly, p[i].x.x, p[i].x.y, p[i].x.z, lm[i].x, lm[i].y,
                lm[i].z, ref[i].mean.x, ref[i].mean.y, ref[i].mean.z, ref[i].se.x, ref[i].se.y, ref[i].se.z,
                lmc_rel_error(lm[i], ref[i].mean));
    if (fclose(f) != 0)
        return rb_err_set(err, RB_EIO, "cannot write %s: %s", path, strerror(errno));
    return 0;
}

static int write_points(const char *path, const lmc_point_t *p, int n, rb_err_t *err)
{
    FILE *f = fopen(path, "w");
    if (!f)
        return rb_err_set(err, RB_EIO, "cannot write %s: %s", path, strerror(errno));
    fprintf(f, "# radbake-lmcheck points: POLY X Y Z\n");
    for (int i = 0; i < n; i++)
        fprintf(f, "%d %.17g %.17g %.17g\n", p[i].poly, p[i].x.x, p[i].x.y, p[i].x.z);
    if (fclose(f) != 0)
        return rb_err_set(err, RB_EIO, "cannot write %s: %s", path, strerror(errno));
    return 0;
}

static void print_summary(const char *label, const lmc_summary_t *s)
{
    printf("%-16s %6d %5d %8.2f%% %+8.2f%% %8.1f%% %8.2f%% %10.5g %10.5g\n", label, s->points, s->black,
           100 * s->rms, 100 * s->mean, 100 * s->within5, 100 * s->ref_rse, s->lm_mean, s->ref_mean);
}

int main(int argc, char **argv)
{
    const char *dir = NULL, *scene_path = NULL, *csv = NULL, *points_out = NULL;
    const char *mats[LMM_MAX_ARGS], *facings[LMM_MAX_ARGS], *lights[LMM_MAX_ARGS];
    int nmat = 0, nfacing = 0, nlights = 0;
    pt_opts_t o = pt_opts_default();
    o.samples = 16384;
    lmc_grid_opts_t go = {.grid = 24, .margin = -1};
    trace_backend_t be = trace_default_backend();
    rb_err_t err = {{0}};
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *val = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "-h") || !strcmp(a, "--help")) {
            usage(stdout);
            return 0;
        }
        if (a[0] != '-' || !a[1]) {
            if (!dir)
                dir = a;
            else if (!scene_path)
                scene_path = a;
            else {
                fprintf(stderr, "radbake-lmcheck: want BAKEDIR and SCENE only\n");
                goto usage_error;
            }
            continue;
        }
        static const char *const known[] = {"--material", "--facing", "--grid",  "--margin", "--samples",
                                            "--threads",  "--seed",   "--light", "--trace",  "--csv",
                                            "--points-out", "--contact"};
        int k = -1;
        for (int j = 0; j < (int)(sizeof known / sizeof known[0]); j++)
            if (!strcmp(a, known[j]))
                k = j;
        if (k < 0) {
            fprintf(stderr, "radbake-lmcheck: unknown option '%s'\n", a);
            goto usage_error;
        }
        if (!val) {
            fprintf(stderr, "radbake-lmcheck: %s needs a value\n", a);
            goto usage_error;
        }
        i++;
        long long x;
        char *end;
        switch (k) {
        case 0:
        case 1:
        case 7: {
            const char **list = k == 0 ? mats : k == 1 ? facings : lights;
            int *cnt = k == 0 ? &nmat : k == 1 ? &nfacing : &nlights;
            if (*cnt >= LMM_MAX_ARGS) {
                fprintf(stderr, "radbake-lmcheck: too many %s options (at most %d)\n", a, LMM_MAX_ARGS);
                goto usage_error;
            }
            list[(*cnt)++] = val;
            break;
        }
        case 2:
        case 4:
        case 5:
        case 6: {
            long long lo = 1, hi = k == 2 ? LMC_MAX_GRID : k == 4 ? PT_MAX_SAMPLES : k == 5 ? 1024 : 2147483647;
            if (k == 6)
                lo = 0;
            if (rb_parse_int(a, val, lo, hi, &x, &err) != 0) {
                fprintf(stderr, "radbake-lmcheck: %s\n", err.msg);
                goto usage_error;
            }
            if (k == 2)
                go.grid = (int)x;
            else if (k == 4)
                o.samples = (int)x;
            else if (k == 5)
                o.threads = (int)x;
            else
                o.seed = (uint64_t)x;
            break;
        }
        case 3:
            errno = 0;
            go.margin = strtod(val, &end);
            if (errno || end == val || *end || !(go.margin >= 0) || !isfinite(go.margin)) {
                fprintf(stderr, "radbake-lmcheck: --margin '%s': want a number >= 0\n", val);
                goto usage_error;
            }
            break;
        case 8:
            if (trace_parse_backend(val, &be, &err) != 0) {
                fprintf(stderr, "radbake-lmcheck: --trace: %s\n", err.msg);
                goto usage_error;
            }
            if (!trace_available(be)) {
                fprintf(stderr, "radbake-lmcheck: --trace %s: not compiled into this build\n", val);
                goto usage_error;
            }
            break;
        case 9:
            csv = val;
            break;
        case 11:
            errno = 0;
            go.contact = strtod(val, &end);
            if (errno || end == val || *end || !(go.contact > 0) || !isfinite(go.contact)) {
                fprintf(stderr, "radbake-lmcheck: --contact '%s': want a distance > 0\n", val);
                goto usage_error;
            }
            break;
        case 10:
            points_out = val;
            break;
        }
    }
    if (!dir || !scene_path) {
        fprintf(stderr, "radbake-lmcheck: want BAKEDIR and SCENE\n");
        goto usage_error;
    }
    lmm_group_t *groups = rb_calloc((size_t)nmat + (size_t)nfacing + 1, sizeof *groups);
    for (int i = 0; i < nfacing; i++) {
        double fx, fy, fz;
        char extra;
        if (sscanf(facings[i], "%lf,%lf,%lf%c", &fx, &fy, &fz, &extra) != 3 || !isfinite(fx) || !isfinite(fy) ||
            !isfinite(fz) || !(fx * fx + fy * fy + fz * fz > 0)) {
            fprintf(stderr, "radbake-lmcheck: --facing '%s': want X,Y,Z, not all zero\n", facings[i]);
            free(groups);
            goto usage_error;
        }
        lmm_group_t *g = &groups[nmat + i];
        g->material = -1;
        g->facing = v3_norm(v3(fx, fy, fz));
        snprintf(g->label, sizeof g->label, "facing(%s)", facings[i]);
    }

    scene_t *s = scene_new();
    int rc = pt_load_obj(s, scene_path, lights, nlights, &err);
    lmc_bake_t *bk = NULL;
    if (rc == 0)
        rc = lmc_bake_read(dir, &bk, &err);
    if (rc == 0)
        rc = lmc_bake_match(bk, s, &err);
    for (int i = 0; rc == 0 && i < nmat; i++) {
        groups[i].material = scene_find_material(s, mats[i]);
        snprintf(groups[i].label, sizeof groups[i].label, "%s", mats[i]);
        if (groups[i].material < 0)
            rc = rb_err_set(&err, RB_EINVAL, "--material %s: no such material in %s", mats[i], scene_path);
    }
    bsp_t *b = NULL;
    tracer_t *t = NULL;
    if (rc == 0) {
        b = be == TRACE_BSP ? bsp_build(s, NULL, &err) : NULL;
        t = (be != TRACE_BSP || b) ? trace_new(s, b, be, &err) : NULL;
        if (!t)
            rc = err.code ? err.code : RB_EINVAL;
    }
    if (rc != 0) {
        fprintf(stderr, "radbake-lmcheck: %s\n", err.msg);
        trace_free(t);
        bsp_free(b);
        lmc_bake_free(bk);
        scene_free(s);
        free(groups);
        return 1;
    }

    /* Face groups. */
    int ngroups = nmat + nfacing;
    if (ngroups == 0) {
        groups = rb_realloc(groups, (size_t)RB_MAX(s->nmats, 1) * sizeof *groups);
        for (int m = 0; m < s->nmats; m++) {
            groups[m].material = m;
            snprintf(groups[m].label, sizeof groups[m].label, "%s", s->mats[m].name);
        }
        ngroups = s->nmats;
    }
    int nfaces = lmc_face_count(s);
    int *face_group = rb_malloc((size_t)RB_MAX(nfaces, 1) * sizeof *face_group);
    for (int f = 0; f < nfaces; f++)
        face_group[f] = -1;
    for (int i = 0; i < s->npolys; i++) {
        int f = s->poly_face ? s->poly_face[i] : i;
        if (face_group[f] >= 0)
            continue;
        for (int g = 0; g < ngroups && face_group[f] < 0; g++)
            if (groups[g].material >= 0 ? s->polys[i].material == groups[g].material
                                        : v3_dot(s->polys[i].plane.n, groups[g].facing) >= LMM_FACING_COS)
                face_group[f] = g;
    }
    if (go.margin < 0) /* one texel: the bilinear footprint of the outline */
        go.margin = bk->luxel > 0 ? bk->luxel : 0.01 * v3_len(v3_sub(s->maxs, s->mins));

    lmc_point_t *p = NULL;
    int n = 0;
    lmc_grid_stats_t gs;
    rc = lmc_grid(s, t, face_group, nfaces, &go, &p, &n, &gs, &err);
    vec3_t *lm = rb_calloc((size_t)RB_MAX(n, 1), sizeof *lm);
    pt_result_t *ref = rb_calloc((size_t)RB_MAX(n, 1), sizeof *ref);
    double t0 = rb_now(), t1 = t0;
    if (rc == 0) {
        for (int i = 0; i < n; i++)
            lmc_lookup(bk, p[i].poly, p[i].x, &lm[i]);
        rc = pt_opts_check(&o, &err);
    }
    if (rc == 0 && n > 0) {
        pt_point_t *pp = rb_malloc((size_t)n * sizeof *pp);
        for (int i = 0; i < n; i++) {
            pp[i].x = p[i].x;
            pp[i].poly = p[i].poly;
        }
        rc = pt_points(s, t, pp, n, &o, ref, &err);
        free(pp);
        t1 = rb_now();
    }
    if (rc == 0 && n == 0)
        rc = rb_err_set(&err, RB_EEMPTY, "no points: no face chosen, or all within the margin or buried");

    if (rc == 0) {
        lmc_summary_t *sum = rb_calloc((size_t)ngroups, sizeof *sum), all;
        lmc_summarize(p, n, lm, ref, ngroups, sum, &all);
        printf("lmcheck: %s against %s: %d points on %d faces (grid %dx%d, margin %.4g: %d off the faces, %d "
               "buried), atlas %dx%d\n",
               dir, scene_path, n, gs.faces, go.grid, go.grid, go.margin, gs.outside, gs.buried, bk->atlas->w,
               bk->atlas->h);
        if (go.contact > 0)
            printf("contact: only the points within %.4g of another surface in front of their face (%d further "
                   "left out)\n",
                   go.contact, gs.far);
        printf("reference: %d samples per point, %s tracer, %.2f s\n", o.samples, trace_backend_name(be), t1 - t0);
        printf("%-16s %6s %5s %9s %9s %9s %9s %10s %10s\n", "group", "points", "black", "rms", "mean", "within5",
               "ref_rse", "lm_Y", "ref_Y");
        for (int g = 0; g < ngroups; g++)
            if (sum[g].points + sum[g].black > 0)
                print_summary(groups[g].label, &sum[g]);
        print_summary("all", &all);
        printf("worst points:\n%-16s %6s %5s %5s %10s %10s %10s %10s %10s %9s %8s\n", "group", "point", "face",
               "poly", "x", "y", "z", "lm_Y", "ref_Y", "+- se", "rel");
        for (int g = 0; g < ngroups; g++)
            for (int k = 0; k < LMC_WORST && sum[g].worst[k] >= 0; k++) {
                int i = sum[g].worst[k];
                printf("%-16s %6d %5d %5d %10.5g %10.5g %10.5g %10.5g %10.5g %9.2g %+7.1f%%\n", groups[g].label, i,
                       p[i].face, p[i].poly, p[i].x.x, p[i].x.y, p[i].x.z, lmc_luminance(lm[i]),
                       lmc_luminance(ref[i].mean), lmc_luminance(ref[i].se),
                       100 * lmc_rel_error(lm[i], ref[i].mean));
            }
        free(sum);
        if (csv)
            rc = write_csv(csv, p, n, lm, ref, groups, &err);
        if (rc == 0 && points_out)
            rc = write_points(points_out, p, n, &err);
    }
    if (rc != 0)
        fprintf(stderr, "radbake-lmcheck: %s\n", err.msg);
    free(ref);
    free(lm);
    free(p);
    free(face_group);
    free(groups);
    trace_free(t);
    bsp_free(b);
    lmc_bake_free(bk);
    scene_free(s);
    return rc == 0 ? 0 : 1;

usage_error:
    usage(stderr);
    return 2;
}
