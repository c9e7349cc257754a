/*
 * cmd_light.c - `radbake light LEVEL.bsp`: the light step of a Quake
 * build (qbsp, vis, light), on this machine. Reads what qbsp and vis made,
 * lights it (qlight.h) and writes the level back with its LIGHTING lump,
 * in place unless -o, and the .lit colour file beside it; every other lump
 * as it was (the entities gain the styles of switchable lights, as Quake's
 * light tools write them).
 */
#include "bspfile.h"
#include "cli.h"
#include "fs.h"
#include "luxel.h"
#include "materials.h"
#include "qlight.h"
#include "rad.h"
#include "rb.h"
#include "trace.h"

#include <getopt.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

typedef struct light_args {
    const char *in, *out, *materials;
    int lit, bspx, quiet;
    qlight_opts_t q;
    char in_bsp[4096];
} light_args_t;

static void light__usage(FILE *f)
{
    fprintf(f,
            "usage: radbake light LEVEL.bsp [options]\n"
            "\n"
            "Lights a level compiled by qbsp and vis (Quake BSP29, BSP2, 2PSB; Quake 2 IBSP 38) and\n"
            "writes its lightmaps: in place, or to -o OUT.bsp; a Quake level also gets OUT.lit (colour).\n"
            "LEVEL.map names the LEVEL.bsp beside it. See docs/light.md.\n"
            "\n"
            "  -o, --output OUT.bsp     write here instead of over LEVEL.bsp\n"
            "  --physical               inverse-square, Lambertian lights (default: Quake's light model:\n"
            "                           each light's falloff, linear by default, anglescale 0.5)\n"
            "  --extra N                N x N samples per luxel, 1..8 (default 1)\n"
            "  --gather N|off           final gather of the bounce, N x N rays (default 14)\n"
            "  --no-bounce              direct light only\n"
            "  --bounce-scale X         scale every reflectance for the bounce (default 1)\n"
            "  --threshold T            stop bouncing when the unshot light is below T (default 1e-3)\n"
            "  --max-iterations N       at most N radiosity iterations\n"
            "  --vis-rays K             visibility rays per patch pair in the bounce (default 4)\n"
            "  --vis-adapt F|off        rays per pair by form factor F: all K at F or more, one below\n"
            "                           (default 0.01; off: K rays for every pair)\n"
            "  --no-overshoot           the plain solve: no overshooting in the bounce (default: overshooting,\n"
            "                           fewer iterations to the same threshold; --overshoot says so)\n"
            "  --luxel-size W           also a lightmap at W world units per luxel (BSPX DECOUPLED_LM, after\n"
            "                           the standard 16-unit maps, for the engines that read it)\n"
            "  --minlight B             the darkest a luxel gets (default: worldspawn's _minlight)\n"
            "  --patch-size S           radiosity patch size in world units (default: from the level)\n"
            "  --dirt                   dirtmapping (ambient occlusion) on every light, as worldspawn's\n"
            "                           _dirt 1; a light's _dirt -1 opts out\n"
            "  --dirt-depth D           its rays' length (default: worldspawn's _dirtdepth, else 128)\n"
            "  --dirt-scale X           --dirt-gain X --dirt-angle DEG: its scale, exponent and cone\n"
            "                           (default: worldspawn's _dirtscale, _dirtgain, _dirtangle; 1, 1, 88)\n"
            "  --materials FILE         texture reflectances (docs/map.md); default: the textures' colours\n"
            "  --bspx                   also write the BSPX lumps RGBLIGHTING and LIGHTING_E5BGR9 (HDR)\n"
            "  --no-lit                 no .lit file\n"
            "  --threads N              worker threads (default: all cores)\n"
            "  --trace bsp|embree       the ray tracer (default: embree when built in)\n"
            "  -q, --quiet              no progress lines\n"
            "\n"
            "Exit status: 0 lit, 1 the level could not be read, lit or written, 2 bad usage.\n");
}

static int light__args(int argc, char **argv, light_args_t *a)
{
    enum { O_PHYS = 256, O_EXTRA, O_GATHER, O_NOBOUNCE, O_BSCALE, O_THRESH, O_MAXIT, O_MINL, O_PATCH, O_MAT, O_VIS, O_LUXEL, O_OVER, O_NOOVER,
           O_ADAPT, O_BSPX, O_NOLIT, O_THREADS, O_TRACE, O_HELP, O_DIRT, O_DDEPTH, O_DSCALE, O_DGAIN, O_DANGLE };
    static const struct option opts[] = {
        {"output", required_argument, 0, 'o'},      {"physical", no_argument, 0, O_PHYS},
        {"extra", required_argument, 0, O_EXTRA},   {"gather", required_argument, 0, O_GATHER},
        {"no-bounce", no_argument, 0, O_NOBOUNCE},  {"bounce-scale", required_argument, 0, O_BSCALE},
        {"threshold", required_argument, 0, O_THRESH}, {"max-iterations", required_argument, 0, O_MAXIT},
        {"minlight", required_argument, 0, O_MINL}, {"patch-size", required_argument, 0, O_PATCH},
        {"vis-rays", required_argument, 0, O_VIS},  {"luxel-size", required_argument, 0, O_LUXEL},
        {"overshoot", no_argument, 0, O_OVER},      {"no-overshoot", no_argument, 0, O_NOOVER},
        {"vis-adapt", required_argument, 0, O_ADAPT},
        {"materials", required_argument, 0, O_MAT}, {"bspx", no_argument, 0, O_BSPX},
        {"no-lit", no_argument, 0, O_NOLIT},        {"threads", required_argument, 0, O_THREADS},
        {"trace", required_argument, 0, O_TRACE},   {"quiet", no_argument, 0, 'q'},
        {"dirt", no_argument, 0, O_DIRT},           {"dirt-depth", required_argument, 0, O_DDEPTH},
        {"dirt-scale", required_argument, 0, O_DSCALE}, {"dirt-gain", required_argument, 0, O_DGAIN},
        {"dirt-angle", required_argument, 0, O_DANGLE},
        {"help", no_argument, 0, O_HELP},           {0, 0, 0, 0},
    };
    memset(a, 0, sizeof *a);
    a->lit = 1;
    a->q.trace = trace_available(TRACE_EMBREE) ? TRACE_EMBREE : TRACE_BSP;
    a->q.gather = LUXEL_GATHER_QUAKE;
    optind = 1;
    opterr = 0;
    int ch;
    while ((ch = getopt_long(argc, argv, ":o:q", opts, NULL)) != -1) {
        switch (ch) {
        case 'o': a->out = optarg; break;
        case 'q': a->quiet = 1; break;
        case O_PHYS: a->q.physical = 1; break;
        case O_EXTRA:
            if (cli_parse_int("--extra", optarg, 1, 8, &a->q.extra) < 0)
                return -1;
            break;
        case O_GATHER:
            if (!strcmp(optarg, "off"))
                a->q.gather = -1;
            else if (cli_parse_int("--gather", optarg, 1, 64, &a->q.gather) < 0)
                return -1;
            break;
        case O_NOBOUNCE: a->q.no_bounce = 1; break;
        case O_OVER: a->q.overshoot = 1; break;
        case O_NOOVER: a->q.overshoot = -1; break;
        case O_ADAPT:
            if (!strcmp(optarg, "off"))
                a->q.vis_adapt = -1;
            else if (cli_parse_double("--vis-adapt", optarg, 1e-9, 1, &a->q.vis_adapt) < 0)
                return -1;
            break;
        case O_BSCALE:
            if (cli_parse_double("--bounce-scale", optarg, 0, 100, &a->q.bounce_scale) < 0)
                return -1;
            if (a->q.bounce_scale == 0)
                a->q.no_bounce = 1;
            break;
        case O_THRESH:
            if (cli_parse_double("--threshold", optarg, 1e-9, 1, &a->q.threshold) < 0)
                return -1;
            break;
        case O_MAXIT:
            if (cli_parse_int("--max-iterations", optarg, 1, 1 << 30, &a->q.max_iterations) < 0)
                return -1;
            break;
        case O_MINL:
            if (cli_parse_double("--minlight", optarg, 0, 255, &a->q.minlight) < 0)
                return -1;
            break;
        case O_PATCH:
            if (cli_parse_double("--patch-size", optarg, 1e-3, 1e6, &a->q.patch_size) < 0)
                return -1;
            break;
        case O_VIS:
            if (cli_parse_int("--vis-rays", optarg, 1, RAD_MAX_VIS_RAYS, &a->q.vis_rays) < 0)
                return -1;
            break;
        case O_LUXEL:
            if (cli_parse_double("--luxel-size", optarg, 0.25, 4096, &a->q.luxel_size) < 0)
                return -1;
            break;
        case O_MAT: a->materials = optarg; break;
        case O_BSPX: a->bspx = 1; break;
        case O_NOLIT: a->lit = 0; break;
        case O_THREADS:
            if (cli_parse_int("--threads", optarg, 1, 1024, &a->q.threads) < 0)
                return -1;
            break;
        case O_TRACE:
            if (!strcmp(optarg, "bsp"))
                a->q.trace = TRACE_BSP;
            else if (!strcmp(optarg, "embree") && trace_available(TRACE_EMBREE))
                a->q.trace = TRACE_EMBREE;
            else {
                fprintf(stderr, "radbake light: --trace %s: not available (bsp%s)\n", optarg,
                        trace_available(TRACE_EMBREE) ? ", embree" : "");
                return -1;
            }
            break;
        case O_DIRT: a->q.dirt = 1; break;
        case O_DDEPTH:
            if (cli_parse_double("--dirt-depth", optarg, 1e-3, 1e6, &a->q.dirt_depth) < 0)
                return -1;
            break;
        case O_DSCALE:
            if (cli_parse_double("--dirt-scale", optarg, 1e-3, 100, &a->q.dirt_scale) < 0)
                return -1;
            break;
        case O_DGAIN:
            if (cli_parse_double("--dirt-gain", optarg, 1e-3, 100, &a->q.dirt_gain) < 0)
                return -1;
            break;
        case O_DANGLE:
            if (cli_parse_double("--dirt-angle", optarg, 1, 90, &a->q.dirt_angle) < 0)
                return -1;
            break;
        case O_HELP: light__usage(stdout); return CLI_HELP_SHOWN;
        case ':': fprintf(stderr, "radbake light: %s needs a value\n", argv[optind - 1]); return -1;
        default: fprintf(stderr, "radbake light: unknown option '%s'\n", argv[optind - 1]); return -1;
        }
    }
    if (optind != argc - 1) {
        fprintf(stderr, "radbake light: give exactly one LEVEL.bsp\n");
        return -1;
    }
    a->in = argv[optind];
    size_t n = strlen(a->in);
    if (n > 4 && !strcasecmp(a->in + n - 4, ".map")) {
        /* As the light tools do: the .map names its .bsp (editors pass the .map). */
        snprintf(a->in_bsp, sizeof a->in_bsp, "%.*s.bsp", (int)(n - 4), a->in);
        a->in = a->in_bsp;
    }
    if (!a->out)
        a->out = a->in;
    return 0;
}

static void light__progress(void *ud, const char *line)
{
    if (!*(const int *)ud)
        fprintf(stderr, "radbake light: %s\n", line);
}

static int light__write(const light_args_t *a, const bspfile_t *f, const qlight_result_t *r, rb_err_t *err)
{
    uint8_t *bsp = NULL, *lit = NULL;
    size_t bl = 0, ll = 0;
    int rc = qlight_result_bytes(f, r, a->bspx, &bsp, &bl, a->lit ? &lit : NULL, &ll, err);
    if (rc == 0)
        rc = fs_write_atomic(a->out, bsp, bl, err);
    if (rc == 0 && lit) {
        size_t pn = strlen(a->out) + 5;
        char *path = rb_malloc(pn);
        qlight_lit_name(a->out, path, pn);
        rc = fs_write_atomic(path, lit, ll, err);
        free(path);
    }
    free(bsp);
    free(lit);
    return rc;
}

int cmd_light(int argc, char **argv)
{
    light_args_t a;
    int pr = light__args(argc, argv, &a);
    if (pr == CLI_HELP_SHOWN)
        return 0;
    if (pr < 0)
        return CLI_EXIT_USAGE;
    a.q.bspx_hdr = a.bspx;
    rb_err_t err = {{0}};
    materials_t *mat = NULL;
    if (a.materials && materials_load(a.materials, &mat, &err) < 0) {
        fprintf(stderr, "radbake light: %s\n", err.msg);
        return CLI_EXIT_FAIL;
    }
    a.q.materials = mat;
    bspfile_t *f = NULL;
    if (bspfile_load(a.in, &f, &err) < 0) {
        fprintf(stderr, "radbake light: %s\n", err.msg);
        materials_free(mat);
        return CLI_EXIT_FAIL;
    }
    qlight_result_t r;
    int rc = qlight_bake(f, &a.q, &r, light__progress, &a.quiet, &err);
    for (int i = 0; i < r.nwarnings && rc == 0; i++)
        fprintf(stderr, "radbake light: warning: %s\n", r.warnings[i]);
    if (rc == 0)
        rc = light__write(&a, f, &r, &err);
    if (rc == 0 && !a.quiet)
        fprintf(stderr,
                "radbake light: wrote %s: %d of %d faces lit, %ld luxels, median brightness %.0f; %.1f s "
                "(prepare %.1f, bounce %.1f, luxels %.1f)\n",
                a.out, r.st.faces_lit, r.st.faces, r.st.luxels, r.st.median_brightness, r.st.t_total,
                r.st.t_prepare, r.st.t_solve, r.st.t_luxels);
    if (rc < 0)
        fprintf(stderr, "radbake light: %s\n", err.msg);
    qlight_result_free(&r);
    bspfile_free(f);
    materials_free(mat);
    return rc < 0 ? CLI_EXIT_FAIL : 0;
}
