/*
 * bake.c - `radbake bake SCENE -o OUTDIR`: the whole pipeline in one
 * process (load, BSP, portals, PVS, patches, radiosity) and the outputs a
 * level designer gets (bake_out.c writes them).
 *
 * Ctrl-C during the solve stops it after the current iteration and writes
 * the outputs of the state reached: the designer "breaks when it looks
 * good enough". A second Ctrl-C exits at once, leaving nothing written.
 */
#include "bake.h"
#include "cli.h"

#include <errno.h>
#include <getopt.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#define BAKE_MAX_LIGHTS 4096

static volatile sig_atomic_t bake__interrupted;

static void bake__on_sigint(int sig)
{
    (void)sig;
    if (bake__interrupted)
        _exit(130);
    bake__interrupted = 1;
}

static void bake__usage(FILE *f)
{
    fprintf(f,
            "usage: radbake bake SCENE -o OUTDIR [options]\n"
            "  --light X,Y,Z,R,G,B      point light, radiant intensity in W/sr (repeatable)\n"
            "  --patch-size S           patch size in world units (default: from the scene's size)\n"
            "  --form-factor area|point form factor method (default area)\n"
            "  --vis-rays K             visibility rays per patch pair, area method (default 4)\n"
            "  --threshold T            stop when unshot < T x emitted (default 1e-3)\n"
            "  --max-iterations N       stop after N iterations (default: no limit)\n"
            "  --shooters-per-leaf N|auto  shooters per leaf per iteration (default auto: the patches\n"
            "                           holding a good share of the largest unshot power, a few per leaf)\n"
            "  --no-pvs                 every leaf shoots to every leaf (same answer, slower)\n"
            "  --threads N              threads (default: all cores)\n"
            "  --seed N                 random seed of the visibility rays (default 1)\n"
            "  --trace bsp|embree       ray tracer (default: embree when built in)\n"
            "  --luxel-size S           lightmap texel size in world units (default: from the patch size)\n"
            "  --exposure STOPS         exposure of lightmap.png and preview.png (default 0)\n"
            "  --camera X,Y,Z,TX,TY,TZ,FOV  preview camera (default: framed on the bounds)\n"
            "  --size WxH               preview size (default 800x600)\n"
            "  --quiet                  no progress line\n"
            "  --materials FILE         .map: Kd/Ke by texture name (docs/map.md)\n"
            "  --entities               .map: bake brush entities (doors, platforms) too\n"
            "  --allow-leak             .map: bake a level that leaks (the pointfile is still written)\n");
}

static int bake__parse_double(const char *opt, const char *val, double lo, double hi, double *out)
{
    char *end;
    errno = 0;
    double v = strtod(val, &end);
    if (errno || end == val || *end || !isfinite(v) || v < lo || v > hi) {
        fprintf(stderr, "radbake: %s '%s': want a number in [%g, %g]\n", opt, val, lo, hi);
        return -1;
    }
    *out = v;
    return 0;
}

/* Parse argv into *o. Returns 0, or prints the problem and returns -1. */
static int bake__parse(int argc, char **argv, bake_opts_t *o)
{
    enum { O_LIGHT = 256, O_PATCH, O_FF, O_VIS, O_THR, O_MAXIT, O_SPL, O_NOPVS, O_THREADS, O_SEED,
           O_TRACE, O_LUXEL, O_EXPO, O_CAM, O_SIZE, O_QUIET, O_HELP, O_MATS, O_ENTS, O_LEAK };
    static const struct option opts[] = {
        {"light", required_argument, NULL, O_LIGHT},
        {"patch-size", required_argument, NULL, O_PATCH},
        {"form-factor", required_argument, NULL, O_FF},
        {"vis-rays", required_argument, NULL, O_VIS},
        {"threshold", required_argument, NULL, O_THR},
        {"max-iterations", required_argument, NULL, O_MAXIT},
        {"shooters-per-leaf", required_argument, NULL, O_SPL},
        {"no-pvs", no_argument, NULL, O_NOPVS},
        {"threads", required_argument, NULL, O_THREADS},
        {"seed", required_argument, NULL, O_SEED},
        {"trace", required_argument, NULL, O_TRACE},
        {"luxel-size", required_argument, NULL, O_LUXEL},
        {"exposure", required_argument, NULL, O_EXPO},
        {"camera", required_argument, NULL, O_CAM},
        {"size", required_argument, NULL, O_SIZE},
        {"quiet", no_argument, NULL, O_QUIET},
        {"help", no_argument, NULL, O_HELP},
        {"materials", required_argument, NULL, O_MATS},
        {"entities", no_argument, NULL, O_ENTS},
        {"allow-leak", no_argument, NULL, O_LEAK},
        {NULL, 0, NULL, 0},
    };
    rb_err_t err;
    int c, v;
    optind = 1;
    opterr = 0;
    while ((c = getopt_long(argc, argv, "o:h", opts, NULL)) != -1) {
        switch (c) {
        case 'o':
            o->outdir = optarg;
            break;
        case O_LIGHT: {
            scene_light_t l;
            if (o->nlights >= BAKE_MAX_LIGHTS) {
                fprintf(stderr, "radbake: too many --light options (at most %d)\n", BAKE_MAX_LIGHTS);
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
            if (bake__parse_double("--patch-size", optarg, 1e-9, 1e12, &o->patch_size) != 0)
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
        case O_THR:
            if (bake__parse_double("--threshold", optarg, 0, 1, &o->rad.threshold) != 0)
                return -1;
            break;
        case O_MAXIT:
            if (cli_parse_int("--max-iterations", optarg, 1, 100000000, &o->rad.max_iterations) != 0)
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
            if (trace_parse_backend(optarg, &o->trace, &err) != 0) {
                fprintf(stderr, "radbake: --trace: %s\n", err.msg);
                return -1;
            }
            if (!trace_available(o->trace)) {
                fprintf(stderr, "radbake: --trace %s: not compiled into this build\n", optarg);
                return -1;
            }
            break;
        case O_LUXEL:
            if (bake__parse_double("--luxel-size", optarg, 1e-9, 1e12, &o->luxel_size) != 0)
                return -1;
            break;
        case O_EXPO:
            if (bake__parse_double("--exposure", optarg, -64, 64, &o->exposure) != 0)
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
            o->width = w;
            o->height = h;
            break;
        }
        case O_QUIET:
            o->quiet = 1;
            break;
        case O_MATS:
            o->materials = optarg;
            break;
        case O_ENTS:
            o->entities = 1;
            break;
        case O_LEAK:
            o->allow_leak = 1;
            break;
        case O_HELP:
        case 'h':
            bake__usage(stdout);
            exit(0);
        default:
            fprintf(stderr, "radbake bake: unknown or incomplete option '%s'\n", argv[optind - 1]);
            return -1;
        }
    }
    if (optind != argc - 1) {
        fprintf(stderr, "radbake bake: want exactly one SCENE\n");
        return -1;
    }
    o->scene_path = argv[optind];
    if (!o->outdir) {
        fprintf(stderr, "radbake bake: -o OUTDIR is required\n");
        return -1;
    }
    if (rad_opts_check(&o->rad, &err) != 0) {
        fprintf(stderr, "radbake: %s\n", err.msg);
        return -1;
    }
    return 0;
}

/* OUTDIR exists (created if missing, one level) and is writable. */
static int bake__check_outdir(const char *dir)
{
    struct stat st;
    if (stat(dir, &st) != 0) {
        if (errno != ENOENT || mkdir(dir, 0777) != 0) {
            fprintf(stderr, "radbake: cannot create output directory %s: %s\n", dir, strerror(errno));
            return -1;
        }
    } else if (!S_ISDIR(st.st_mode)) {
        fprintf(stderr, "radbake: output %s exists and is not a directory\n", dir);
        return -1;
    }
    if (access(dir, W_OK | X_OK) != 0) {
        fprintf(stderr, "radbake: output directory %s is not writable: %s\n", dir, strerror(errno));
        return -1;
    }
    return 0;
}

/* ---- progress ------------------------------------------------------------ */

typedef struct bake_progress {
    const bake_opts_t *o;
    int tty;
    double first_residual, first_t;
    double last_print;
    int shown;
} bake_progress_t;

static int bake__progress(void *ud, int iteration, double residual, uint64_t rays, double elapsed)
{
    bake_progress_t *p = ud;
    /* At most ten updates a second: iterations can be far faster. */
    if (!p->o->quiet && p->tty && (elapsed - p->last_print >= 0.1 || iteration == 1)) {
        p->last_print = elapsed;
        /* ETA: the residual falls roughly geometrically, so extrapolate
         * its logarithm linearly from the first iteration to now. */
        char eta[32] = "?";
        if (p->first_residual == 0) {
            p->first_residual = residual;
            p->first_t = elapsed;
        } else if (residual > 0 && p->first_residual > residual && elapsed > p->first_t) {
            double rate = log(p->first_residual / residual) / (elapsed - p->first_t);
            double left = log(residual / p->o->rad.threshold) / rate;
            snprintf(eta, sizeof eta, "%.1f s", left > 0 ? left : 0);
        }
        fprintf(stderr, "\rbake: iteration %d  residual %.3e  %.2f Mrays/s  ETA %s\033[K", iteration,
                residual, elapsed > 0 ? (double)rays / elapsed * 1e-6 : 0.0, eta);
        fflush(stderr);
        p->shown = 1;
    }
    return bake__interrupted ? 1 : 0;
}

/* ---- the pipeline ---------------------------------------------------------- */

static void bake__free(bake_t *bk)
{
    lightmap_free(bk->lm);
    rad_state_free(bk->state);
    rad_scene_free(bk->rs);
    trace_free(bk->tracer);
    patch_free(bk->patches);
    pvs_free(bk->pvs);
    portal_free(bk->portals);
    bsp_free(bk->bsp);
    scene_free(bk->scene);
}

static void bake__pvs_progress(void *ud, int done, int total)
{
    const bake_opts_t *o = ud;
    if (!o->quiet)
        cli_progress("pvs", done, total);
}

/* Run every phase up to the solved state. Returns 0 or CLI_EXIT_*. */
static int bake__run(bake_t *bk)
{
    const bake_opts_t *o = &bk->opts;
    rb_err_t err = {{0}};
    double t = rb_now();
    cli_scene_opts_t so = {.materials = o->materials, .entities = o->entities, .allow_leak = o->allow_leak};
    bk->scene = cli_load_scene_opts(o->scene_path, (char **)o->lights, o->nlights, &so, &err);
    if (!bk->scene) {
        fprintf(stderr, "radbake: %s\n", err.msg);
        return CLI_EXIT_FAIL;
    }
    cli_print_warnings(bk->scene);
    bk->t.load = rb_now() - t;

    t = rb_now();
    bk->bsp = bsp_build(bk->scene, NULL, &err);
    bk->t.bsp = rb_now() - t;
    t = rb_now();
    if (bk->bsp)
        bk->portals = portal_build(bk->bsp, &err);
    bk->t.portals = rb_now() - t;
    t = rb_now();
    if (bk->portals && !o->rad.no_pvs) {
        pvs_opts_t po = {.threads = o->rad.threads, .progress = bake__pvs_progress, .progress_ud = (void *)o};
        bk->pvs = pvs_build(bk->bsp, bk->portals, &po, &err);
        cli_progress_done();
    }
    bk->t.pvs = rb_now() - t;
    if (!bk->portals || (!bk->pvs && !o->rad.no_pvs)) {
        fprintf(stderr, "radbake: %s: %s\n", o->scene_path, err.msg);
        return CLI_EXIT_FAIL;
    }

    t = rb_now();
    bk->patch_size = o->patch_size > 0 ? o->patch_size : patch_default_size(bk->scene);
    bk->patches = patch_build(bk->bsp, bk->patch_size, &err);
    bk->t.patches = rb_now() - t;
    if (!bk->patches) {
        fprintf(stderr, "radbake: %s: %s (try a larger --patch-size)\n", o->scene_path, err.msg);
        return o->patch_size > 0 ? CLI_EXIT_USAGE : CLI_EXIT_FAIL;
    }
    if (!o->quiet)
        fprintf(stderr, "bake: %d polygons, %d leaves, %d patches of at most %g%s\n", bk->scene->npolys,
                bk->bsp->nleaves, bk->patches->n, bk->patch_size,
                o->patch_size > 0 ? "" : " (default: 4% of the scene's diagonal)");

    bk->tracer = trace_new(bk->scene, bk->bsp, o->trace, &err);
    if (!bk->tracer) {
        fprintf(stderr, "radbake: %s\n", err.msg);
        return CLI_EXIT_FAIL;
    }
    bk->rs = rad_prepare(bk->scene, bk->bsp, bk->pvs, bk->patches, bk->tracer, &err);
    if (!bk->rs) {
        fprintf(stderr, "radbake: %s\n", err.msg);
        return CLI_EXIT_FAIL;
    }
    bk->state = rad_state_new(bk->rs);

    t = rb_now();
    bake_progress_t prog = {.o = o, .tty = isatty(STDERR_FILENO)};
    struct sigaction sa, old;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = bake__on_sigint;
    sigaction(SIGINT, &sa, &old);
    bk->why = rad_solve(bk->rs, bk->state, &o->rad, bake__progress, &prog);
    sigaction(SIGINT, &old, NULL);
    if (prog.shown)
        fprintf(stderr, "\r\033[K");
    bk->t.solve = rb_now() - t;
    if (bk->why < 0) {
        fprintf(stderr, "radbake: the solver failed (%d)\n", bk->why);
        return CLI_EXIT_FAIL;
    }
    if (!o->quiet)
        fprintf(stderr, "bake: %s after %d iterations, residual %.3e, %llu rays, %.2f s\n",
                bk->why == RAD_CONVERGED ? "converged" : bk->why == RAD_STOPPED ? "stopped" : "iteration limit",
                bk->state->iteration, rad_residual(bk->state), (unsigned long long)bk->state->rays,
                bk->t.solve);
    return 0;
}

int cmd_bake(int argc, char **argv)
{
    bake_t bk;
    memset(&bk, 0, sizeof bk);
    bk.opts.rad = rad_opts_default();
    bk.opts.trace = trace_default_backend();
    bk.opts.lights = calloc(BAKE_MAX_LIGHTS, sizeof *bk.opts.lights);
    int rc = bake__parse(argc, argv, &bk.opts);
    if (rc != 0) {
        bake__usage(stderr);
        free(bk.opts.lights);
        return CLI_EXIT_USAGE;
    }
    if (bake__check_outdir(bk.opts.outdir) != 0) {
        free(bk.opts.lights);
        return CLI_EXIT_FAIL;
    }
    double t0 = rb_now();
    rc = bake__run(&bk);
    if (rc == 0)
        rc = bake_write_outputs(&bk, t0);
    bake__free(&bk);
    free(bk.opts.lights);
    return rc;
}
