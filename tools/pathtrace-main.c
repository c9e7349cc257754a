/*
 * pathtrace-main.c - radbake-pathtrace: the path-traced reference
 * (pathtrace.h) for a scene's faces or materials.
 *
 *   radbake-pathtrace SCENE [--light X,Y,Z,R,G,B ...] [--samples N]
 *                     [--threads N] [--seed S] [--by-material]
 *                     [--strategy mis|nee|bsdf] [--rr-depth N]
 *                     [--trace bsp|embree|brute] [--csv FILE]
 *
 * Prints one row per face (the input face: the pieces of a split face are
 * one row) or per material: mean outgoing radiance +- standard error per
 * channel. Exit status: 0 done, 1 the scene or the output failed, 2 bad
 * usage.
 */
#include "bsp.h"
#include "obj.h"
#include "pathtrace.h"
#include "trace.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define PTM_MAX_LIGHTS 4096

static void usage(FILE *f)
{
    fprintf(f, "usage: radbake-pathtrace SCENE [options]\n"
               "  --light X,Y,Z,R,G,B   point light, radiant intensity in W/sr (repeatable)\n"
               "  --samples N           paths per face or material (default 65536)\n"
               "  --threads N           threads (default: all cores)\n"
               "  --seed S              random seed (default 1)\n"
               "  --by-material         one row per material instead of per face\n"
               "  --strategy mis|nee|bsdf  direct light: both combined (default), light\n"
               "                        sampling only, bounce hits only\n"
               "  --rr-depth N          bounces before Russian roulette (default 3)\n"
               "  --trace bsp|embree|brute  ray tracer (default: embree when built in)\n"
               "  --csv FILE            also write the rows as CSV\n");
}

/* An integer option; prints the error and returns -1 if val is not one
 * in [lo, hi]. */
static int parse_long(const char *opt, const char *v, long lo, long hi, long *out)
{
    rb_err_t err;
    long long x;
    if (rb_parse_int(opt, v, lo, hi, &x, &err) != 0) {
        fprintf(stderr, "radbake-pathtrace: %s\n", err.msg);
        return -1;
    }
    *out = (long)x;
    return 0;
}

/* One output row's label: the material and the OBJ line of the face. */
static void row_label(const scene_t *s, const int *group, int g, int by_material, char *buf, size_t n)
{
    if (by_material) {
        snprintf(buf, n, "%s", s->mats[g].name);
        return;
    }
    for (int i = 0; i < s->npolys; i++)
        if (group[i] == g) {
            snprintf(buf, n, "%s:%d", s->mats[s->polys[i].material].name, s->polys[i].src_line);
            return;
        }
    snprintf(buf, n, "?");
}

int main(int argc, char **argv)
{
    pt_opts_t o = pt_opts_default();
    const char *scene_path = NULL, *csv = NULL;
    const char **lights = calloc(PTM_MAX_LIGHTS, sizeof *lights);
    int nlights = 0, by_material = 0;
    trace_backend_t be = trace_default_backend();
    rb_err_t err = {{0}};
    long v;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *val = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "-h") || !strcmp(a, "--help")) {
            usage(stdout);
            free(lights);
            return 0;
        } else if (!strcmp(a, "--by-material")) {
            by_material = 1;
            continue;
        } else if (a[0] != '-' || !a[1]) {
            if (scene_path) {
                fprintf(stderr, "radbake-pathtrace: want exactly one SCENE\n");
                goto usage_error;
            }
            scene_path = a;
            continue;
        }
        int known = !strcmp(a, "--light") || !strcmp(a, "--samples") || !strcmp(a, "--threads") ||
                    !strcmp(a, "--seed") || !strcmp(a, "--strategy") || !strcmp(a, "--rr-depth") ||
                    !strcmp(a, "--trace") || !strcmp(a, "--csv");
        if (!known) {
            fprintf(stderr, "radbake-pathtrace: unknown option '%s'\n", a);
            goto usage_error;
        }
        if (!val) {
            fprintf(stderr, "radbake-pathtrace: %s needs a value\n", a);
            goto usage_error;
        }
        i++;
        if (!strcmp(a, "--light")) {
            scene_light_t l;
            if (nlights >= PTM_MAX_LIGHTS) {
                fprintf(stderr, "radbake-pathtrace: too many --light options (at most %d)\n", PTM_MAX_LIGHTS);
                goto usage_error;
            }
            if (scene_parse_light(val, &l, &err) != 0) {
                fprintf(stderr, "radbake-pathtrace: %s\n", err.msg);
                goto usage_error;
            }
            lights[nlights++] = val;
        } else if (!strcmp(a, "--samples")) {
            if (parse_long(a, val, 1, PT_MAX_SAMPLES, &v))
                goto usage_error;
            o.samples = (int)v;
        } else if (!strcmp(a, "--threads")) {
            if (parse_long(a, val, 1, 1024, &v))
                goto usage_error;
            o.threads = (int)v;
        } else if (!strcmp(a, "--seed")) {
            if (parse_long(a, val, 0, 2147483647, &v))
                goto usage_error;
            o.seed = (uint64_t)v;
        } else if (!strcmp(a, "--rr-depth")) {
            if (parse_long(a, val, 0, PT_MAX_DEPTH, &v))
                goto usage_error;
            o.rr_depth = (int)v;
        } else if (!strcmp(a, "--strategy")) {
            if (!strcmp(val, "mis"))
                o.strategy = PT_MIS;
            else if (!strcmp(val, "nee"))
                o.strategy = PT_NEE;
            else if (!strcmp(val, "bsdf"))
                o.strategy = PT_BSDF;
            else {
                fprintf(stderr, "radbake-pathtrace: --strategy '%s': want mis, nee or bsdf\n", val);
                goto usage_error;
            }
        } else if (!strcmp(a, "--trace")) {
            if (trace_parse_backend(val, &be, &err) != 0) {
                fprintf(stderr, "radbake-pathtrace: --trace: %s\n", err.msg);
                goto usage_error;
            }
            if (!trace_available(be)) {
                fprintf(stderr, "radbake-pathtrace: --trace %s: not compiled into this build\n", val);
                goto usage_error;
            }
        } else {
            csv = val;
        }
    }
    if (!scene_path) {
        fprintf(stderr, "radbake-pathtrace: want exactly one SCENE\n");
        goto usage_error;
    }

    /* Load: OBJ, then the lights, then finish (as radbake does). */
    scene_t *s = scene_new();
    int rc = obj_load(s, scene_path, &err);
    for (int i = 0; rc == 0 && i < nlights; i++) {
        scene_light_t l;
        rc = scene_parse_light(lights[i], &l, &err);
        if (rc == 0 && scene_add_light(s, l.pos, l.intensity) != 0)
            rc = rb_err_set(&err, RB_ELIMIT, "--light: too many lights");
    }
    if (rc == 0)
        rc = scene_finish(s, &err);
    free(lights);
    if (rc != 0) {
        fprintf(stderr, "radbake-pathtrace: %s\n", err.msg);
        scene_free(s);
        return 1;
    }
    for (int i = 0; i < s->nwarnings; i++)
        fprintf(stderr, "warning: %s\n", s->warnings[i]);

    double t0 = rb_now();
    bsp_t *b = be == TRACE_BSP ? bsp_build(s, NULL, &err) : NULL;
    tracer_t *t = (be != TRACE_BSP || b) ? trace_new(s, b, be, &err) : NULL;
    if (!t) {
        fprintf(stderr, "radbake-pathtrace: %s\n", err.msg);
        bsp_free(b);
        scene_free(s);
        return 1;
    }
    int *group = rb_malloc((size_t)(s->npolys > 0 ? s->npolys : 1) * sizeof *group);
    int ng = by_material ? pt_groups_by_material(s, group) : pt_groups_by_face(s, group);
    pt_result_t *res = rb_calloc((size_t)(ng > 0 ? ng : 1), sizeof *res);
    double t1 = rb_now();
    rc = pt_estimate(s, t, group, ng, &o, res, &err);
    double t2 = rb_now();
    if (rc < 0) {
        fprintf(stderr, "radbake-pathtrace: %s\n", err.msg);
        free(res);
        free(group);
        trace_free(t);
        bsp_free(b);
        scene_free(s);
        return 1;
    }

    FILE *cf = NULL;
    if (csv) {
        cf = fopen(csv, "w");
        if (!cf) {
            fprintf(stderr, "radbake-pathtrace: cannot write %s: %s\n", csv, strerror(errno));
            rc = 1;
        } else {
            fprintf(cf, "%s,area,samples,r,g,b,se_r,se_g,se_b,vertices,rays,time\n", by_material ? "material" : "face");
        }
    }
    printf("%-20s %10s %9s  %-26s %-26s %-26s %6s %8s\n", by_material ? "material" : "face", "area", "samples",
           "r +- se", "g +- se", "b +- se", "verts", "time s");
    char label[SCENE_MAX_NAME + 16], cell[3][40];
    int rows = 0;
    for (int g = 0; g < ng; g++) {
        const pt_result_t *r = &res[g];
        if (r->samples == 0)
            continue;
        rows++;
        row_label(s, group, g, by_material, label, sizeof label);
        for (int ch = 0; ch < 3; ch++)
            snprintf(cell[ch], sizeof cell[ch], "%.6g +- %.2g", v3_comp(r->mean, ch), v3_comp(r->se, ch));
        printf("%-20s %10.5g %9lld  %-26s %-26s %-26s %6.2f %8.3f\n", label, r->area, r->samples, cell[0], cell[1],
               cell[2], r->mean_vertices, r->time);
        if (cf)
            fprintf(cf, "%s,%.17g,%lld,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%llu,%.6f\n", label, r->area,
                    r->samples, r->mean.x, r->mean.y, r->mean.z, r->se.x, r->se.y, r->se.z, r->mean_vertices,
                    (unsigned long long)r->rays, r->time);
    }
    printf("%d %s, %d samples each, %s tracer, %.3f s (setup %.3f s)\n", rows, by_material ? "materials" : "faces",
           o.samples, trace_backend_name(be), t2 - t1, t1 - t0);
    if (cf && fclose(cf) != 0) {
        fprintf(stderr, "radbake-pathtrace: cannot write %s: %s\n", csv, strerror(errno));
        rc = 1;
    }
    free(res);
    free(group);
    trace_free(t);
    bsp_free(b);
    scene_free(s);
    return rc;

usage_error:
    usage(stderr);
    free(lights);
    return 2;
}
