/*
 * pathtrace-main.c - radbake-pathtrace: the path-traced reference
 * (pathtrace.h) for a scene's faces or materials.
 *
 *   radbake-pathtrace SCENE [--light X,Y,Z,R,G,B ...] [--samples N]
 *                     [--threads N] [--seed S] [--by-material]
 *                     [--strategy mis|nee|bsdf] [--rr-depth N]
 *                     [--trace bsp|embree|brute] [--csv FILE]
 *                     [--points FILE]
 *
 * Prints one row per face (the input face: the pieces of a split face are
 * one row) or per material: mean outgoing radiance +- standard error per
 * channel. With --points, one row per point of FILE instead: the outgoing
 * radiance at that point (pt_points). FILE holds one point a line,
 * "POLY X Y Z" (POLY the scene polygon, 0-based, in the order radbake
 * inspect and export write them; X Y Z on its plane within PTM_PLANE_TOL
 * of the scene's diagonal); blank lines and '#' comments are skipped.
 * CSV: point,poly,x,y,z,r,g,b,se_r,se_g,se_b,vertices,rays,time. Exit status: 0 done, 1 the scene or the output failed, 2 bad
 * usage.
 */
#include "bsp.h"
#include "pathtrace.h"
#include "trace.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define PTM_MAX_LIGHTS 4096
#define PTM_MAX_POINTS 10000000 /* lines of a --points file */
#define PTM_PLANE_TOL 1e-4      /* a point's distance from its polygon's plane, x the scene's diagonal */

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
               "  --csv FILE            also write the rows as CSV\n"
               "  --points FILE         one row per point of FILE (lines \"POLY X Y Z\") instead\n");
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

/* Read a --points file into *out (*n points; caller frees): each point's
 * polygon in range, coordinates finite, within PTM_PLANE_TOL x the scene's
 * diagonal of the polygon's plane. Returns 0, or RB_EIO / RB_EPARSE /
 * RB_ELIMIT with err naming path:line. */
static int read_points(const scene_t *s, const char *path, pt_point_t **out, int *n, rb_err_t *err)
{
    *out = NULL;
    *n = 0;
    FILE *f = fopen(path, "r");
    if (!f)
        return rb_err_set(err, RB_EIO, "%s: %s", path, strerror(errno));
    double tol = PTM_PLANE_TOL * v3_len(v3_sub(s->maxs, s->mins));
    int cap = 0, rc = 0, line = 0;
    pt_point_t *p = NULL;
    char buf[1024];
    *n = 0;
    while (rc == 0 && fgets(buf, sizeof buf, f)) {
        line++;
        size_t len = strlen(buf);
        if (len == sizeof buf - 1 && buf[len - 1] != '\n' && !feof(f)) {
            rc = rb_err_set(err, RB_EPARSE, "%s:%d: line too long", path, line);
            break;
        }
        char *hash = strchr(buf, '#');
        if (hash)
            *hash = 0;
        char *q = buf;
        while (*q == ' ' || *q == '\t' || *q == '\r' || *q == '\n')
            q++;
        if (!*q)
            continue;
        long poly;
        double x, y, z;
        char extra;
        if (sscanf(q, "%ld %lf %lf %lf %c", &poly, &x, &y, &z, &extra) != 4) {
            rc = rb_err_set(err, RB_EPARSE, "%s:%d: want \"POLY X Y Z\"", path, line);
            break;
        }
        if (poly < 0 || poly >= s->npolys) {
            rc = rb_err_set(err, RB_EPARSE, "%s:%d: polygon %ld out of range (the scene has %d)", path, line,
                            poly, s->npolys);
            break;
        }
        if (!isfinite(x) || !isfinite(y) || !isfinite(z)) {
            rc = rb_err_set(err, RB_EPARSE, "%s:%d: coordinates not finite", path, line);
            break;
        }
        vec3_t v = v3(x, y, z);
        double d = plane_dist(s->polys[poly].plane, v);
        if (!(fabs(d) <= tol)) {
            rc = rb_err_set(err, RB_EPARSE, "%s:%d: point %g %g %g is %.3g off polygon %ld's plane (tolerance %.3g)",
                            path, line, x, y, z, d, poly, tol);
            break;
        }
        if (*n >= PTM_MAX_POINTS) {
            rc = rb_err_set(err, RB_ELIMIT, "%s:%d: more than %d points", path, line, PTM_MAX_POINTS);
            break;
        }
        if (*n == cap) {
            cap = cap ? 2 * cap : 256;
            p = rb_realloc(p, (size_t)cap * sizeof *p);
        }
        p[*n].x = v;
        p[*n].poly = (int)poly;
        (*n)++;
    }
    if (rc == 0 && ferror(f))
        rc = rb_err_set(err, RB_EIO, "%s: read error", path);
    fclose(f);
    if (rc == 0 && *n == 0)
        rc = rb_err_set(err, RB_EPARSE, "%s: no points", path);
    if (rc != 0) {
        free(p);
        p = NULL;
        *n = 0;
    }
    *out = p;
    return rc;
}

/* The --points run: trace the points, print and write the rows. Returns
 * the exit status. */
static int run_points(const scene_t *s, const tracer_t *t, const pt_opts_t *o, const char *points,
                      const char *csv, trace_backend_t be)
{
    rb_err_t err = {{0}};
    pt_point_t *p;
    int n;
    if (read_points(s, points, &p, &n, &err) != 0) {
        fprintf(stderr, "radbake-pathtrace: %s\n", err.msg);
        return 1;
    }
    pt_result_t *res = rb_calloc((size_t)n, sizeof *res);
    double t0 = rb_now();
    if (pt_points(s, t, p, n, o, res, &err) != 0) {
        fprintf(stderr, "radbake-pathtrace: %s\n", err.msg);
        free(res);
        free(p);
        return 1;
    }
    double t1 = rb_now();
    int rc = 0;
    FILE *cf = NULL;
    if (csv) {
        cf = fopen(csv, "w");
        if (!cf) {
            fprintf(stderr, "radbake-pathtrace: cannot write %s: %s\n", csv, strerror(errno));
            rc = 1;
        } else {
            fprintf(cf, "point,poly,x,y,z,r,g,b,se_r,se_g,se_b,vertices,rays,time\n");
        }
    }
    printf("%7s %6s %11s %11s %11s  %-26s %-26s %-26s\n", "point", "poly", "x", "y", "z", "r +- se", "g +- se",
           "b +- se");
    char cell[3][40];
    for (int i = 0; i < n; i++) {
        const pt_result_t *r = &res[i];
        for (int ch = 0; ch < 3; ch++)
            snprintf(cell[ch], sizeof cell[ch], "%.6g +- %.2g", v3_comp(r->mean, ch), v3_comp(r->se, ch));
        printf("%7d %6d %11.6g %11.6g %11.6g  %-26s %-26s %-26s\n", i, p[i].poly, p[i].x.x, p[i].x.y, p[i].x.z,
               cell[0], cell[1], cell[2]);
        if (cf)
            fprintf(cf, "%d,%d,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%llu,%.6f\n", i, p[i].poly,
                    p[i].x.x, p[i].x.y, p[i].x.z, r->mean.x, r->mean.y, r->mean.z, r->se.x, r->se.y, r->se.z,
                    r->mean_vertices, (unsigned long long)r->rays, r->time);
    }
    printf("%d points, %d samples each, %s tracer, %.3f s\n", n, o->samples, trace_backend_name(be), t1 - t0);
    if (cf && fclose(cf) != 0) {
        fprintf(stderr, "radbake-pathtrace: cannot write %s: %s\n", csv, strerror(errno));
        rc = 1;
    }
    free(res);
    free(p);
    return rc;
}

int main(int argc, char **argv)
{
    pt_opts_t o = pt_opts_default();
    const char *scene_path = NULL, *csv = NULL, *points = NULL;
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
                    !strcmp(a, "--trace") || !strcmp(a, "--csv") || !strcmp(a, "--points");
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
        } else if (!strcmp(a, "--points")) {
            points = val;
        } else {
            csv = val;
        }
    }
    if (!scene_path) {
        fprintf(stderr, "radbake-pathtrace: want exactly one SCENE\n");
        goto usage_error;
    }

    scene_t *s = scene_new();
    int rc = pt_load_obj(s, scene_path, lights, nlights, &err);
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
    if (points) {
        rc = run_points(s, t, &o, points, csv, be);
        trace_free(t);
        bsp_free(b);
        scene_free(s);
        return rc;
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
