/*
 * bakeopts.c - the options of `radbake bake` and `radbake submit`, the
 * scene file with the files it refers to, and the Submit message.
 */
#include "bakeopts.h"
#include "refine.h"
#include "cli.h"
#include "fs.h"
#include "lightmap.h"
#include "luxel.h"
#include "preview.h"

#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <unistd.h>

static int bakeopts__ends_with(const char *s, const char *ext)
{
    size_t n = strlen(s), m = strlen(ext);
    return n >= m && !strcasecmp(s + n - m, ext);
}

static const char *bakeopts__cmd_name(int cmd)
{
    return cmd == BAKEOPTS_CMD_BAKE ? "bake" : "submit";
}

void bakeopts_usage(int cmd, FILE *f)
{
    if (cmd == BAKEOPTS_CMD_BAKE)
        fprintf(f, "usage: radbake bake SCENE -o OUTDIR [options]\n"
                   "  bakes on this machine: an embedded coordinator (its database in OUTDIR) and local workers\n"
                   "  --workers N              local worker processes (default: the number of cores)\n"
                   "  --reduce star|tree       how the workers' results reach the coordinator: each its own\n"
                   "                           (star, default) or added up in a binary tree (tree)\n");
    else
        fprintf(f, "usage: radbake submit SCENE [options]\n"
                   "  submits a bake job to a radbake-server and prints its id on stdout\n"
                   "  --wait                   then show its progress on stderr until it ends (exit status by outcome)\n"
                   "  --server HOST:PORT       the coordinator (default $RADBAKE_SERVER, else 127.0.0.1:7733)\n"
                   "  --token-file F           the shared token (default $RADBAKE_TOKEN_FILE)\n"
                   "  --json                   print the job as JSON instead of its id\n");
    fprintf(f,
            "  --light X,Y,Z,R,G,B      point light, radiant intensity in W/sr (repeatable)\n"
            "  --materials FILE         .map scenes: TEXTURE_PATTERN Kd R G B [Ke R G B] lines\n"
            "  --entities               .map scenes: bake brush entities (doors, platforms) too\n"
            "  --allow-leak             .map scenes: bake a map that leaks\n"
            "  --patch-size S           patch size in world units (default: from the scene's size)\n"
            "  --adaptive N             adaptive patches, 0..4: cells start 2^N patch sizes and split where the\n"
            "                           light varies across them, down to the patch size (default 0: uniform)\n"
            "  --form-factor area|point form factor method (default area)\n"
            "  --vis-rays K             visibility rays per patch pair, area method (default 4)\n"
            "  --vis-adapt F|off        one ray for a pair whose form factor is below F (default: 0.01\n"
            "                           for a .bsp or .map, off for .obj)\n"
            "  --threshold T            stop when unshot < T x emitted (default 1e-3; 5e-4 for a .map,\n"
            "                           which overshoots: its residual counts the light owed back)\n"
            "  --overshoot              overshooting: a shooter also sends an estimate of the light it will\n"
            "                           get back, fewer iterations to the same threshold (default: on for\n"
            "                           a .bsp, as radbake light, and a .map; off for .obj)\n"
            "  --no-overshoot           the plain solve\n"
            "  --max-iterations N       stop after N iterations (default: no limit)\n"
            "  --shooters-per-leaf N|auto  shooters per leaf per iteration (default auto: the patches\n"
            "                           holding a good share of the largest unshot power, a few per leaf)\n"
            "  --no-pvs                 every leaf shoots to every leaf (same answer, slower)\n"
            "  --threads N              threads per local worker (bake; default: cores / workers)\n"
            "  --seed N                 random seed of the visibility rays (default 1)\n"
            "  --trace bsp|embree       ray tracer (default: embree when built in)\n"
            "  --luxel-size S           lightmap texel size in world units (default: from the patch size)\n"
            "  --lighting luxel|patch|none  luxel: direct light per luxel, the bounce from the patches\n"
            "                           (default); patch: every luxel interpolated from the patches;\n"
            "                           none: no lightmap, the solution only (patches.csv, report.json)\n"
            "  --lightmap radiance|irradiance  what lightmap.hdr/.png hold: the outgoing radiance, Kd applied\n"
            "                           (default), or the light arriving, before Kd (scene.glb has both)\n"
            "  --extra N                N x N direct-light samples per luxel, 1..8 (default 1)\n"
            "  --gather N|off           N x N final-gather rays for the bounce near other surfaces, 1..64\n"
            "                           (default 16; 14 for a .map or .bsp); off: the bounce interpolated\n"
            "                           from the patches\n"
            "  --exposure STOPS         exposure of lightmap.png and preview.png (default 0)\n"
            "  --camera X,Y,Z,TX,TY,TZ,FOV  preview camera (default: framed on the bounds)\n"
            "  --size WxH               preview size (default 800x600)\n"
            "  --quiet                  no progress line\n"
            "  --prepare-timeout S      fail the job if its preparation (scene, BSP, PVS, patches) takes\n"
            "                           longer (default: the coordinator's, 3600; at most that)\n"
            "  --prepare-memory BYTES   fail it if its preparation holds more (suffix K, M, G; default: the\n"
            "                           coordinator's, half the machine's memory; at most that)\n"
            "A compiled level (LEVEL.bsp, the light step; as radbake light, docs/light.md):\n"
            "  --physical               inverse-square, Lambertian lights (default: Quake's light model)\n"
            "  --bounce-scale X         scale every reflectance for the bounce, (0, 100] (default 1)\n"
            "  --minlight B             the darkest a luxel gets, 0..255 (default: worldspawn's _minlight)\n"
            "  --dirt                   dirtmapping (ambient occlusion) on every light\n"
            "  --dirt-depth D           --dirt-scale X --dirt-gain X --dirt-angle DEG: its rays' length,\n"
            "                           scale, exponent and cone (default: worldspawn's; 128, 1, 1, 88)\n"
            "  --bspx                   also the BSPX lumps RGBLIGHTING and LIGHTING_E5BGR9 (HDR)\n"
            "  --no-lit                 no NAME.lit\n");
}

int bakeopts_parse(int cmd, int argc, char **argv, bakeopts_t *o)
{
    enum { O_LIGHT = 256, O_PATCH, O_FF, O_VIS, O_ADAPT, O_THR, O_MAXIT, O_SPL, O_NOPVS, O_THREADS, O_SEED,
           O_TRACE, O_LUXEL, O_EXPO, O_CAM, O_SIZE, O_QUIET, O_HELP, O_MAT, O_ENT, O_LEAK, O_WORKERS, O_REDUCE,
           O_WAIT, O_JSON, O_SERVER, O_TOKEN, O_LIGHTING, O_LIGHTMAP, O_EXTRA, O_GATHER, O_PHYS, O_BSCALE, O_MINL,
           O_DIRT, O_DDEPTH, O_DSCALE, O_DGAIN, O_DANGLE, O_BSPX, O_NOLIT, O_PTIME, O_PMEM, O_PADAPT, O_OVER, O_NOOVER };
    static const struct option opts[] = {
        {"light", required_argument, NULL, O_LIGHT},
        {"patch-size", required_argument, NULL, O_PATCH},
        {"adaptive", required_argument, NULL, O_PADAPT},
        {"form-factor", required_argument, NULL, O_FF},
        {"vis-rays", required_argument, NULL, O_VIS},
        {"vis-adapt", required_argument, NULL, O_ADAPT},
        {"threshold", required_argument, NULL, O_THR},
        {"overshoot", no_argument, NULL, O_OVER},
        {"no-overshoot", no_argument, NULL, O_NOOVER},
        {"max-iterations", required_argument, NULL, O_MAXIT},
        {"shooters-per-leaf", required_argument, NULL, O_SPL},
        {"no-pvs", no_argument, NULL, O_NOPVS},
        {"threads", required_argument, NULL, O_THREADS},
        {"seed", required_argument, NULL, O_SEED},
        {"trace", required_argument, NULL, O_TRACE},
        {"luxel-size", required_argument, NULL, O_LUXEL},
        {"lighting", required_argument, NULL, O_LIGHTING},
        {"lightmap", required_argument, NULL, O_LIGHTMAP},
        {"extra", required_argument, NULL, O_EXTRA},
        {"gather", required_argument, NULL, O_GATHER},
        {"exposure", required_argument, NULL, O_EXPO},
        {"camera", required_argument, NULL, O_CAM},
        {"size", required_argument, NULL, O_SIZE},
        {"quiet", no_argument, NULL, O_QUIET},
        {"help", no_argument, NULL, O_HELP},
        {"materials", required_argument, NULL, O_MAT},
        {"entities", no_argument, NULL, O_ENT},
        {"allow-leak", no_argument, NULL, O_LEAK},
        {"workers", required_argument, NULL, O_WORKERS},
        {"reduce", required_argument, NULL, O_REDUCE},
        {"wait", no_argument, NULL, O_WAIT},
        {"json", no_argument, NULL, O_JSON},
        {"server", required_argument, NULL, O_SERVER},
        {"token-file", required_argument, NULL, O_TOKEN},
        {"physical", no_argument, NULL, O_PHYS},
        {"bounce-scale", required_argument, NULL, O_BSCALE},
        {"minlight", required_argument, NULL, O_MINL},
        {"dirt", no_argument, NULL, O_DIRT},
        {"dirt-depth", required_argument, NULL, O_DDEPTH},
        {"dirt-scale", required_argument, NULL, O_DSCALE},
        {"dirt-gain", required_argument, NULL, O_DGAIN},
        {"dirt-angle", required_argument, NULL, O_DANGLE},
        {"bspx", no_argument, NULL, O_BSPX},
        {"no-lit", no_argument, NULL, O_NOLIT},
        {"prepare-timeout", required_argument, NULL, O_PTIME},
        {"prepare-memory", required_argument, NULL, O_PMEM},
        {NULL, 0, NULL, 0},
    };
    const char *name = bakeopts__cmd_name(cmd);
    rb_err_t err;
    int c, v;
    optind = 1;
    opterr = 0;
    int li = -1;
    while ((c = getopt_long(argc, argv, "o:h", opts, &li)) != -1) {
        int bake_only = c == 'o' || c == O_WORKERS || c == O_REDUCE;
        int submit_only = c == O_WAIT || c == O_JSON || c == O_SERVER || c == O_TOKEN;
        if ((bake_only && cmd != BAKEOPTS_CMD_BAKE) || (submit_only && cmd != BAKEOPTS_CMD_SUBMIT)) {
            fprintf(stderr, "radbake %s: option '%s' belongs to radbake %s\n", name, argv[optind - 1],
                    bake_only ? "bake" : "submit");
            return -1;
        }
        if (c >= O_PHYS && c <= O_NOLIT && !o->level_flag && li >= 0)
            o->level_flag = opts[li].name;
        switch (c) {
        case 'o':
            o->outdir = optarg;
            break;
        /* the bounds of radbake light's (cmd_light.c) and of job.h; a
         * --bounce-scale of 0 (light's: no bounce) has no service form */
        case O_PHYS:
            o->level.physical = 1;
            break;
        case O_BSCALE:
            if (cli_parse_double("--bounce-scale", optarg, 1e-6, 100, &o->level.bounce_scale) != 0)
                return -1;
            break;
        case O_MINL:
            if (cli_parse_double("--minlight", optarg, 0, 255, &o->minlight) != 0)
                return -1;
            break;
        case O_DIRT:
            o->level.dirt = 1;
            break;
        case O_DDEPTH:
            if (cli_parse_double("--dirt-depth", optarg, 1e-3, 1e6, &o->level.dirt_depth) != 0)
                return -1;
            break;
        case O_DSCALE:
            if (cli_parse_double("--dirt-scale", optarg, 1e-3, 100, &o->level.dirt_scale) != 0)
                return -1;
            break;
        case O_DGAIN:
            if (cli_parse_double("--dirt-gain", optarg, 1e-3, 100, &o->level.dirt_gain) != 0)
                return -1;
            break;
        case O_DANGLE:
            if (cli_parse_double("--dirt-angle", optarg, 1, 90, &o->level.dirt_angle) != 0)
                return -1;
            break;
        case O_BSPX:
            o->bspx = 1;
            break;
        case O_NOLIT:
            o->no_lit = 1;
            break;
        case O_PTIME:
            if (cli_parse_double("--prepare-timeout", optarg, WIRE_MIN_PREPARE_TIMEOUT, WIRE_MAX_PREPARE_TIMEOUT,
                                 &o->prepare_timeout) != 0)
                return -1;
            break;
        case O_PMEM: {
            rb_err_t e;
            if (rb_parse_size("--prepare-memory", optarg, (double)WIRE_MIN_PREPARE_MEMORY,
                              (double)WIRE_MAX_PREPARE_MEMORY, &o->prepare_memory, &e) != 0) {
                fprintf(stderr, "radbake: %s\n", e.msg);
                return -1;
            }
            break;
        }
        case O_LIGHT: {
            scene_light_t l;
            if (o->nlights >= BAKEOPTS_MAX_LIGHTS) {
                fprintf(stderr, "radbake: too many --light options (at most %d)\n", BAKEOPTS_MAX_LIGHTS);
                return -1;
            }
            if (scene_parse_light(optarg, &l, &err) != 0) {
                fprintf(stderr, "radbake: %s\n", err.msg);
                return -1;
            }
            o->lights[o->nlights++] = optarg;
            break;
        }
        case O_PATCH:
            if (cli_parse_double("--patch-size", optarg, 1e-9, 1e12, &o->patch_size) != 0)
                return -1;
            break;
        case O_FF:
            if (!strcmp(optarg, "area"))
                o->rad.ff = RAD_FF_AREA;
            else if (!strcmp(optarg, "point"))
                o->rad.ff = RAD_FF_POINT;
            else {
                fprintf(stderr, "radbake: --form-factor '%s': want area or point\n", optarg);
                return -1;
            }
            break;
        case O_VIS:
            if (cli_parse_int("--vis-rays", optarg, 1, RAD_MAX_VIS_RAYS, &o->rad.vis_rays) != 0)
                return -1;
            break;
        case O_ADAPT:
            if (!strcmp(optarg, "off"))
                o->vis_adapt = -1;
            else if (cli_parse_double("--vis-adapt", optarg, WIRE_MIN_VIS_ADAPT, 1, &o->vis_adapt) != 0)
                return -1;
            break;
        case O_THR:
            o->has_threshold = 1;
            if (cli_parse_double("--threshold", optarg, 0, 1, &o->rad.threshold) != 0)
                return -1;
            break;
        case O_OVER:
            o->overshoot = 1;
            break;
        case O_NOOVER:
            o->overshoot = -1;
            break;
        case O_MAXIT:
            if (cli_parse_int("--max-iterations", optarg, 1, WIRE_MAX_ITERATION, &o->rad.max_iterations) != 0)
                return -1;
            break;
        case O_SPL:
            if (!strcmp(optarg, "auto"))
                o->rad.shooters_per_leaf = RAD_SHOOTERS_AUTO;
            else if (cli_parse_int("--shooters-per-leaf", optarg, 1, RAD_MAX_SHOOTERS_PER_LEAF,
                                   &o->rad.shooters_per_leaf) != 0)
                return -1;
            break;
        case O_NOPVS:
            o->rad.no_pvs = 1;
            break;
        case O_THREADS:
            if (cli_parse_int("--threads", optarg, 1, 1024, &o->rad.threads) != 0)
                return -1;
            break;
        case O_SEED:
            if (cli_parse_int("--seed", optarg, 0, 2147483647, &v) != 0)
                return -1;
            o->rad.seed = (uint64_t)v;
            break;
        case O_TRACE:
            if (trace_parse_backend(optarg, &o->trace, &err) != 0 || o->trace == TRACE_BRUTE) {
                fprintf(stderr, "radbake: --trace '%s': want bsp or embree\n", optarg);
                return -1;
            }
            if (!trace_available(o->trace)) {
                fprintf(stderr, "radbake: --trace %s: not compiled into this build\n", optarg);
                return -1;
            }
            o->has_trace = 1;
            break;
        case O_LUXEL:
            if (cli_parse_double("--luxel-size", optarg, 1e-9, 1e12, &o->luxel_size) != 0)
                return -1;
            break;
        case O_LIGHTING:
            if (!strcmp(optarg, "luxel")) {
                o->lighting = BAKE_LIGHTING_LUXEL;
            } else if (!strcmp(optarg, "patch")) {
                o->lighting = BAKE_LIGHTING_PATCH;
            } else if (!strcmp(optarg, "none")) {
                o->lighting = BAKE_LIGHTING_NONE;
            } else {
                fprintf(stderr, "radbake: --lighting '%s': want luxel, patch or none\n", optarg);
                return -1;
            }
            break;
        case O_LIGHTMAP:
            if (!strcmp(optarg, "radiance")) {
                o->lightmap = BAKE_LIGHTMAP_RADIANCE;
            } else if (!strcmp(optarg, "irradiance")) {
                o->lightmap = BAKE_LIGHTMAP_IRRADIANCE;
            } else {
                fprintf(stderr, "radbake: --lightmap '%s': want radiance or irradiance\n", optarg);
                return -1;
            }
            break;
        case O_EXTRA:
            if (cli_parse_int("--extra", optarg, 1, LIGHTMAP_MAX_EXTRA, &v) != 0)
                return -1;
            o->extra = v;
            break;
        case O_PADAPT:
            if (cli_parse_int("--adaptive", optarg, 0, REFINE_MAX_LEVELS, &v) != 0)
                return -1;
            o->patch_adapt = v;
            break;
        case O_GATHER:
            if (!strcmp(optarg, "off")) {
                o->gather = -1;
                break;
            }
            if (cli_parse_int("--gather", optarg, 1, LUXEL_MAX_GATHER, &v) != 0)
                return -1;
            o->gather = v;
            break;
        case O_EXPO:
            if (cli_parse_double("--exposure", optarg, -64, 64, &o->exposure) != 0)
                return -1;
            break;
        case O_CAM:
            if (preview_parse_camera(optarg, &o->camera, &err) != 0) {
                fprintf(stderr, "radbake: --camera: %s\n", err.msg);
                return -1;
            }
            o->has_camera = 1;
            break;
        case O_SIZE: {
            int w, h;
            char tail;
            if (sscanf(optarg, "%dx%d%c", &w, &h, &tail) != 2 || w < 1 || h < 1 || w > IMAGE_MAX_DIM ||
                h > IMAGE_MAX_DIM) {
                fprintf(stderr, "radbake: --size '%s': want WxH, each in [1, %d]\n", optarg, IMAGE_MAX_DIM);
                return -1;
            }
            if ((long)w * h > PREVIEW_MAX_PIXELS) {
                fprintf(stderr, "radbake: --size '%s': %ld pixels, at most %ld (4096x4096)\n", optarg, (long)w * h,
                        PREVIEW_MAX_PIXELS);
                return -1;
            }
            o->width = w;
            o->height = h;
            break;
        }
        case O_QUIET:
            o->quiet = 1;
            break;
        case O_MAT:
            o->materials = optarg;
            break;
        case O_ENT:
            o->entities = 1;
            break;
        case O_LEAK:
            o->allow_leak = 1;
            break;
        case O_WORKERS:
            if (cli_parse_int("--workers", optarg, 1, 256, &o->workers) != 0)
                return -1;
            break;
        case O_REDUCE:
            if (strcmp(optarg, "star") && strcmp(optarg, "tree")) {
                fprintf(stderr, "radbake: --reduce %s: want star or tree\n", optarg);
                return -1;
            }
            o->reduce_tree = !strcmp(optarg, "tree");
            break;
        case O_WAIT:
            o->wait = 1;
            break;
        case O_JSON:
            o->json = 1;
            break;
        case O_SERVER:
            o->server = optarg;
            break;
        case O_TOKEN:
            o->token_file = optarg;
            break;
        case O_HELP:
        case 'h':
            bakeopts_usage(cmd, stdout);
            return CLI_HELP_SHOWN;
        default:
            fprintf(stderr, "radbake %s: unknown or incomplete option '%s'\n", name, argv[optind - 1]);
            return -1;
        }
    }
    if (optind != argc - 1) {
        fprintf(stderr, "radbake %s: want exactly one SCENE\n", name);
        return -1;
    }
    o->scene_path = argv[optind];
    if (o->level_flag && !bakeopts__ends_with(o->scene_path, ".bsp")) {
        fprintf(stderr, "radbake %s: --%s is for a compiled level (LEVEL.bsp), not %s\n", name, o->level_flag,
                o->scene_path);
        return -1;
    }
    if (o->lighting == BAKE_LIGHTING_NONE && bakeopts__ends_with(o->scene_path, ".bsp")) {
        fprintf(stderr, "radbake %s: --lighting none: a compiled level's output is its lightmaps (%s)\n", name,
                o->scene_path);
        return -1;
    }
    if (cmd == BAKEOPTS_CMD_BAKE && !o->outdir) {
        fprintf(stderr, "radbake bake: -o OUTDIR is required\n");
        return -1;
    }
    if (rad_opts_check(&o->rad, &err) != 0) {
        fprintf(stderr, "radbake: %s\n", err.msg);
        return -1;
    }
    return 0;
}

/* ---- the scene file ------------------------------------------------------------ */

/* The wire's file names: 1..64 bytes of [A-Za-z0-9._+-], not starting with '.'. */
static int bakeopts__wire_name(const char *path, char out[WIRE_MAX_NAME + 1], rb_err_t *err)
{
    const char *base = strrchr(path, '/');
    base = base ? base + 1 : path;
    size_t n = strlen(base);
    if (n == 0 || n > WIRE_MAX_NAME || base[0] == '.')
        return rb_err_set(err, RB_EINVAL, "%s: file names must be 1..%d characters, not starting with '.'", path,
                          WIRE_MAX_NAME);
    for (size_t i = 0; i < n; i++) {
        char c = base[i];
        if (!((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '.' ||
              c == '_' || c == '-' || c == '+'))
            return rb_err_set(err, RB_EINVAL, "%s: file names may hold only A-Z a-z 0-9 . _ + -", path);
    }
    memcpy(out, base, n + 1);
    return 0;
}

/* A scene or extra file, whole (a regular file of at most 1 GiB). */
static int bakeopts__slurp(const char *path, char **data, size_t *len, rb_err_t *err)
{
    return fs_read_file(path, (size_t)1 << 30, data, len, err);
}

static int bakeopts__add_extra(bakeopts_file_t *f, const char *path, rb_err_t *err)
{
    char name[WIRE_MAX_NAME + 1];
    int rc = bakeopts__wire_name(path, name, err);
    if (rc)
        return rc;
    if (!strcmp(name, f->name))
        return rb_err_set(err, RB_EINVAL, "%s: has the scene's own file name", path);
    for (int i = 0; i < f->nextra; i++)
        if (!strcmp(f->extra[i].name, name))
            return 0; /* named twice */
    if (f->nextra >= WIRE_MAX_EXTRA_FILES)
        return rb_err_set(err, RB_ELIMIT, "%s: more than %d files referred to", f->name, WIRE_MAX_EXTRA_FILES);
    wire_file_t *e = &f->extra[f->nextra];
    char *data;
    size_t len;
    if ((rc = bakeopts__slurp(path, &data, &len, err)))
        return rc;
    memcpy(e->name, name, sizeof e->name);
    e->data = (uint8_t *)data;
    e->len = len;
    f->nextra++;
    return 0;
}

/* The textures an MTL (data, len bytes) names by map_Kd, looked up in
 * dir: scene.glb embeds them. The file is the line's last token; one that
 * is not a plain name, not a wire name, or missing is left out (the bake
 * still runs: its materials keep their Kd colour). */
static int bakeopts__textures(bakeopts_file_t *f, const char *dir, const char *data, size_t len, rb_err_t *err)
{
    const char *p = data, *end = data + len;
    while (p < end) {
        const char *eol = memchr(p, '\n', (size_t)(end - p));
        if (!eol)
            eol = end;
        while (p < eol && (*p == ' ' || *p == '\t'))
            p++;
        if (eol - p > 7 && !strncmp(p, "map_Kd", 6) && (p[6] == ' ' || p[6] == '\t')) {
            const char *e = eol;
            while (e > p && (e[-1] == ' ' || e[-1] == '\t' || e[-1] == '\r'))
                e--;
            const char *s = e;
            while (s > p + 6 && s[-1] != ' ' && s[-1] != '\t')
                s--;
            if (e > s && e - s < 1024 && !memchr(s, '/', (size_t)(e - s)) && !memchr(s, '\\', (size_t)(e - s))) {
                char path[4096 + 1100];
                snprintf(path, sizeof path, "%s/%.*s", dir, (int)(e - s), s);
                rb_err_t ignore;
                int rc = access(path, R_OK) == 0 ? bakeopts__add_extra(f, path, &ignore) : 0;
                if (rc == RB_ELIMIT)
                    return rb_err_set(err, rc, "%s", ignore.msg);
            }
        }
        p = eol + 1;
    }
    return 0;
}

/* The mtllib names of an OBJ, looked up beside it (and the textures they
 * name). A name that is not a plain file name is left to the loader,
 * which reports it. */
static int bakeopts__mtllibs(bakeopts_file_t *f, const char *scene_path, rb_err_t *err)
{
    char dir[4096];
    const char *slash = strrchr(scene_path, '/');
    snprintf(dir, sizeof dir, "%.*s", slash ? (int)(slash - scene_path) : 1, slash ? scene_path : ".");
    const char *p = f->data, *end = f->data + f->len;
    while (p < end) {
        const char *eol = memchr(p, '\n', (size_t)(end - p));
        if (!eol)
            eol = end;
        while (p < eol && (*p == ' ' || *p == '\t'))
            p++;
        if (eol - p > 7 && !strncmp(p, "mtllib", 6) && (p[6] == ' ' || p[6] == '\t')) {
            const char *q = p + 7;
            while (q < eol) {
                while (q < eol && (*q == ' ' || *q == '\t' || *q == '\r'))
                    q++;
                const char *s = q;
                while (q < eol && *q != ' ' && *q != '\t' && *q != '\r')
                    q++;
                if (q > s && q - s < 1024 && !memchr(s, '/', (size_t)(q - s))) {
                    char path[4096 + 1100];
                    snprintf(path, sizeof path, "%s/%.*s", dir, (int)(q - s), s);
                    int before = f->nextra;
                    int rc = bakeopts__add_extra(f, path, err);
                    if (rc == RB_EIO) { /* the reason (missing, a FIFO, ...) kept */
                        char why[sizeof err->msg];
                        snprintf(why, sizeof why, "%s", err->msg);
                        return rb_err_set(err, RB_EIO, "%s: mtllib %.*s: %s", f->name, (int)(q - s), s, why);
                    }
                    if (rc)
                        return rc;
                    if (f->nextra > before &&
                        (rc = bakeopts__textures(f, dir, (const char *)f->extra[before].data, f->extra[before].len,
                                                 err)))
                        return rc;
                }
            }
        }
        p = eol + 1;
    }
    return 0;
}

int bakeopts_file_read(const bakeopts_t *o, bakeopts_file_t *f, rb_err_t *err)
{
    memset(f, 0, sizeof *f);
    const char *path = o->scene_path;
    int rc;
    if (bakeopts__ends_with(path, ".obj"))
        f->format = JOB_FORMAT_OBJ;
    else if (bakeopts__ends_with(path, ".map"))
        f->format = JOB_FORMAT_MAP;
    else if (bakeopts__ends_with(path, ".bsp"))
        f->format = JOB_FORMAT_BSP;
    else
        return rb_err_set(err, RB_EINVAL, "%s: unknown scene format (expected .obj, .map or .bsp)", path);
    if ((rc = bakeopts__wire_name(path, f->name, err)))
        return rc;
    if ((rc = bakeopts__slurp(path, &f->data, &f->len, err)))
        return rc;
    if (f->len == 0) {
        bakeopts_file_free(f);
        return rb_err_set(err, RB_EEMPTY, "%s: empty file", path);
    }
    if (f->format == JOB_FORMAT_OBJ)
        rc = bakeopts__mtllibs(f, path, err);
    if (rc == 0 && o->materials) {
        rc = bakeopts__add_extra(f, o->materials, err);
        if (rc == 0)
            bakeopts__wire_name(o->materials, f->materials, err);
    }
    if (rc)
        bakeopts_file_free(f);
    return rc;
}

int bakeopts_check_scene(const bakeopts_t *o)
{
    rb_err_t err = {{0}};
    cli_scene_opts_t so = {.materials = o->materials, .entities = o->entities, .allow_leak = o->allow_leak};
    scene_t *s = cli_load_scene_opts(o->scene_path, (char **)o->lights, o->nlights, &so, &err);
    if (!s) {
        fprintf(stderr, "radbake: %s\n", err.msg);
        return CLI_EXIT_FAIL;
    }
    if (!o->quiet)
        cli_print_warnings(s);
    scene_free(s);
    return 0;
}

void bakeopts_file_free(bakeopts_file_t *f)
{
    free(f->data);
    for (int i = 0; i < f->nextra; i++)
        free(f->extra[i].data);
    memset(f, 0, sizeof *f);
}

void bakeopts_submit_msg(const bakeopts_t *o, const bakeopts_file_t *f, scene_light_t *lights, wire_msg_t *m)
{
    memset(m, 0, sizeof *m);
    m->type = WIRE_SUBMIT;
    wire_submit_t *s = &m->submit;
    memcpy(s->scene_name, f->name, sizeof s->scene_name);
    s->format = f->format == JOB_FORMAT_MAP ? WIRE_FORMAT_MAP : f->format == JOB_FORMAT_BSP ? WIRE_FORMAT_BSP : WIRE_FORMAT_OBJ;
    s->scene = (uint8_t *)f->data;
    s->scene_len = f->len;
    s->extra = (wire_file_t *)f->extra;
    s->nextra = f->nextra;
    for (int i = 0; i < o->nlights; i++)
        scene_parse_light(o->lights[i], &lights[i], NULL);
    s->lights = lights;
    s->nlights = o->nlights;
    wire_params_t *p = &s->params;
    wire_params_from_rad_opts(p, &o->rad);
    p->overshoot = o->overshoot > 0 || (o->overshoot == 0 && bake_default_overshoot(f->format));
    if (!o->has_threshold)
        p->threshold = bake_default_threshold(f->format, p->overshoot);
    p->vis_adapt = o->vis_adapt < 0 ? 0 : o->vis_adapt > 0 ? o->vis_adapt : bake_default_vis_adapt(f->format);
    p->patch_size = o->patch_size;
    p->patch_adapt = o->patch_adapt;
    p->luxel_size = o->luxel_size;
    memcpy(p->materials, f->materials, sizeof p->materials);
    p->entities = o->entities;
    p->allow_leak = o->allow_leak;
    p->trace = o->has_trace ? wire_trace_code(o->trace) : 0;
    p->exposure = o->exposure;
    p->lighting = (int)o->lighting;
    p->lightmap = (int)o->lightmap;
    p->extra = o->extra;
    /* Explicit in the job, so that a job stored before a default changed
     * resumes as it began (the service reads 0 as LUXEL_GATHER). */
    p->gather = o->gather > 0 ? o->gather : o->gather < 0 ? 0 : bake_default_gather(f->format);
    p->no_gather = o->gather < 0;
    p->has_camera = o->has_camera;
    if (o->has_camera) {
        double c[7] = {o->camera.pos.x,    o->camera.pos.y,    o->camera.pos.z, o->camera.target.x,
                       o->camera.target.y, o->camera.target.z, o->camera.fov};
        memcpy(p->camera, c, sizeof c);
    }
    p->width = o->width;
    p->height = o->height;
    p->level = o->level;
    p->minlight = o->minlight;
    p->bspx = o->bspx;
    p->no_lit = o->no_lit;
    p->prepare_timeout = o->prepare_timeout;
    p->prepare_memory = (uint64_t)o->prepare_memory;
}

int bakeopts_begin(int cmd, int argc, char **argv, bakeopts_t *o)
{
    memset(o, 0, sizeof *o);
    o->rad = rad_opts_default();
    if (cmd == BAKEOPTS_CMD_BAKE)
        o->trace = trace_default_backend(); /* a submit leaves it to the server */
    o->lights = calloc(BAKEOPTS_MAX_LIGHTS, sizeof *o->lights);
    int rc = bakeopts_parse(cmd, argc, argv, o);
    if (rc == 0)
        return -1;
    if (rc != CLI_HELP_SHOWN)
        bakeopts_usage(cmd, stderr);
    bakeopts_end(o, NULL);
    return rc == CLI_HELP_SHOWN ? 0 : CLI_EXIT_USAGE;
}

int bakeopts_load(bakeopts_t *o, bakeopts_file_t *f)
{
    rb_err_t err = {{0}};
    if (bakeopts_check_scene(o) != 0) {
        bakeopts_end(o, NULL);
        return CLI_EXIT_FAIL;
    }
    if (bakeopts_file_read(o, f, &err) != 0) {
        fprintf(stderr, "radbake: %s\n", err.msg);
        bakeopts_end(o, NULL);
        return CLI_EXIT_FAIL;
    }
    return -1;
}

void bakeopts_end(bakeopts_t *o, bakeopts_file_t *f)
{
    if (f)
        bakeopts_file_free(f);
    free(o->lights);
    o->lights = NULL;
}
