/*
 * genlevel-main.c - radbake-genlevel: write a generated level (genlevel.h)
 * as OBJ + MTL.
 *
 *   radbake-genlevel [--polys N] [--rooms NXxNY] [--floors F] [--seed S]
 *                    [--room-size U] -o FILE.obj
 *
 * Exit status: 0 written, 1 generation or I/O failed, 2 bad usage.
 */
#include "genlevel.h"

#include <errno.h>
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static void usage(FILE *f)
{
    fprintf(f, "usage: radbake-genlevel [--polys N] [--rooms NXxNY] [--floors F] [--seed S]\n"
               "                        [--room-size U] [--tessellate T] -o FILE.obj\n"
               "  --polys N       approximate polygon count (default %d)\n"
               "  --rooms NXxNY   room grid (default: sized from --polys)\n"
               "  --floors F      storeys (default 1)\n"
               "  --seed S        layout seed (default 1)\n"
               "  --room-size U   room pitch in world units (default 8)\n"
               "  --tessellate T  cut each rectangle into T x T coplanar pieces, 1..%d (default 1):\n"
               "                  many polygons on few planes, so few BSP cells\n"
               "  -o FILE.obj     output; FILE.mtl is written next to it\n",
            GENLEVEL_DEFAULT_POLYS, GENLEVEL_MAX_TESSELLATE);
}

static int bad(const char *opt, const char *val, const char *want)
{
    fprintf(stderr, "radbake-genlevel: %s '%s': %s\n", opt, val ? val : "", want);
    return 2;
}

int main(int argc, char **argv)
{
    genlevel_opts_t o = {.seed = 1};
    const char *out = NULL;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (!strcmp(a, "-h") || !strcmp(a, "--help")) {
            usage(stdout);
            return 0;
        }
        int known = !strcmp(a, "--polys") || !strcmp(a, "--rooms") || !strcmp(a, "--floors") ||
                    !strcmp(a, "--seed") || !strcmp(a, "--room-size") || !strcmp(a, "--tessellate") ||
                    !strcmp(a, "-o");
        if (!known) {
            fprintf(stderr, "radbake-genlevel: unknown option '%s'\n", a);
            usage(stderr);
            return 2;
        }
        if (i + 1 >= argc) {
            fprintf(stderr, "radbake-genlevel: %s needs a value\n", a);
            return 2;
        }
        const char *v = argv[++i];
        long long n;
        if (!strcmp(a, "--polys")) {
            if (rb_parse_int(a, v, 1, 50000000, &n, NULL))
                return bad(a, v, "want a polygon count in 1..50000000");
            o.target_polys = (int)n;
        } else if (!strcmp(a, "--rooms")) {
            long long nx, ny;
            char buf[64];
            const char *x = strchr(v, 'x');
            if (!x || (size_t)(x - v) >= sizeof buf)
                return bad(a, v, "want NXxNY, e.g. 8x6");
            memcpy(buf, v, (size_t)(x - v));
            buf[x - v] = 0;
            if (rb_parse_int(a, buf, 1, 4096, &nx, NULL) || rb_parse_int(a, x + 1, 1, 4096, &ny, NULL))
                return bad(a, v, "want NXxNY with each side in 1..4096");
            o.rooms_x = (int)nx;
            o.rooms_y = (int)ny;
        } else if (!strcmp(a, "--floors")) {
            if (rb_parse_int(a, v, 1, 1024, &n, NULL))
                return bad(a, v, "want a storey count in 1..1024");
            o.floors = (int)n;
        } else if (!strcmp(a, "--seed")) {
            if (rb_parse_int(a, v, 0, UINT_MAX, &n, NULL))
                return bad(a, v, "want an unsigned integer");
            o.seed = (unsigned)n;
        } else if (!strcmp(a, "--tessellate")) {
            if (rb_parse_int(a, v, 1, GENLEVEL_MAX_TESSELLATE, &n, NULL))
                return bad(a, v, "want a piece count a side in 1..64");
            o.tessellate = (int)n;
        } else if (!strcmp(a, "--room-size")) {
            double u;
            if (rb_parse_double(a, v, 0, 1e6, &u, NULL) || !(u > 0))
                return bad(a, v, "want a size in (0, 1e6]");
            o.room_size = u;
        } else {
            out = v;
        }
    }
    if (!out) {
        fprintf(stderr, "radbake-genlevel: -o FILE.obj is required\n");
        usage(stderr);
        return 2;
    }
    rb_err_t err = {{0}};
    scene_t *s = scene_new();
    double t0 = rb_now();
    if (genlevel_build(s, &o, &err) < 0) {
        fprintf(stderr, "radbake-genlevel: %s\n", err.msg);
        scene_free(s);
        return 1;
    }
    double t1 = rb_now();
    if (genlevel_write_obj(s, out, &err) < 0) {
        fprintf(stderr, "radbake-genlevel: %s\n", err.msg);
        scene_free(s);
        return 1;
    }
    double t2 = rb_now();
    printf("%s: %d polygons, %d materials, bounds (%g %g %g) - (%g %g %g)\n", out, s->npolys, s->nmats,
           s->mins.x, s->mins.y, s->mins.z, s->maxs.x, s->maxs.y, s->maxs.z);
    printf("built in %.3f s, written in %.3f s\n", t1 - t0, t2 - t1);
    scene_free(s);
    return 0;
}
