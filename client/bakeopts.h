/*
 * bakeopts.h - what `radbake bake` and `radbake submit` share: the bake
 * options (one parser for both, so a job submitted to a server and a job
 * baked here take the same flags), the scene file read with the files it
 * refers to, and the Submit message built from both.
 */
#ifndef RB_BAKEOPTS_H
#define RB_BAKEOPTS_H

#include <stdio.h>

#include "bake.h"
#include "job.h"
#include "preview.h"
#include "rad.h"
#include "trace.h"
#include "wire.h"

#define BAKEOPTS_MAX_LIGHTS WIRE_MAX_LIGHTS

typedef struct bakeopts {
    const char *scene_path;
    const char *outdir;       /* bake: -o */
    const char **lights;      /* --light specs, validated */
    int nlights;
    double patch_size;        /* 0: default */
    int patch_adapt;          /* --adaptive N: 0 uniform, else refine.h's levels */
    double luxel_size;        /* 0: default */
    double exposure;
    bake_lighting_t lighting; /* --lighting */
    int extra;                /* --extra N; 0: 1 */
    bake_lightmap_t lightmap; /* --lightmap radiance|irradiance */
    int gather;               /* --gather N; 0: default; -1: off */
    int width, height;        /* preview; 0: default */
    preview_camera_t camera;
    int has_camera;
    int quiet;
    int has_trace;            /* --trace given */
    int has_threshold;        /* --threshold given (else the format's default, bake_default_threshold) */
    trace_backend_t trace;
    rad_opts_t rad;
    const char *materials;    /* --materials FILE (.map) */
    int entities, allow_leak; /* .map flags */
    /* a compiled level's light step (.bsp only, as radbake light's flags) */
    job_level_opts_t level;   /* --physical, --bounce-scale, --dirt, --dirt-depth/-scale/-gain/-angle */
    double minlight;          /* --minlight B; 0: worldspawn's */
    int bspx, no_lit;         /* --bspx, --no-lit */
    const char *level_flag;   /* the first of those given, for the error on another format */
    double prepare_timeout;   /* --prepare-timeout S; 0: the coordinator's */
    int64_t prepare_memory;   /* --prepare-memory BYTES; 0: the coordinator's */
    double vis_adapt;         /* --vis-adapt F|off; 0: the format's default (RAD_VIS_ADAPT_LEVEL
                               * for a .bsp, else off), < 0: off */
    int overshoot;            /* --overshoot 1, --no-overshoot -1; 0: the format's default (on for
                               * a .bsp, as radbake light, and a .map; off for .obj) */
    /* bake only */
    int workers;              /* --workers N; 0: the number of cores */
    int reduce_tree;          /* --reduce tree */
    /* submit only */
    int wait;                 /* --wait */
    int json;                 /* --json */
    const char *server;       /* --server */
    const char *token_file;   /* --token-file */
} bakeopts_t;

enum { BAKEOPTS_CMD_BAKE = 0, BAKEOPTS_CMD_SUBMIT = 1 };

/* Parse argv (argv[0] is the command) into *o for cmd. Returns 0, or
 * prints the problem and returns -1 (usage error), or CLI_HELP_SHOWN
 * after --help printed the usage to stdout (the command returns 0). */
int bakeopts_parse(int cmd, int argc, char **argv, bakeopts_t *o);
void bakeopts_usage(int cmd, FILE *f);

/* A scene file read whole, with the files it refers to (an OBJ's mtllib
 * files from its directory, a map's --materials file). */
typedef struct bakeopts_file {
    char *data;
    size_t len;
    char name[WIRE_MAX_NAME + 1];     /* the file's base name */
    job_format_t format;
    wire_file_t extra[WIRE_MAX_EXTRA_FILES];
    int nextra;
    char materials[WIRE_MAX_NAME + 1]; /* the extra file holding --materials, or "" */
} bakeopts_file_t;

/* Read o->scene_path (and what it refers to). RB_EIO / RB_EINVAL with err
 * naming the file on failure (nothing to free then). */
int bakeopts_file_read(const bakeopts_t *o, bakeopts_file_t *f, rb_err_t *err);
void bakeopts_file_free(bakeopts_file_t *f);

/* The Submit of o and f into *m (type WIRE_SUBMIT; m's arrays borrow
 * from f and from lights[], which must hold o->nlights entries). */
void bakeopts_submit_msg(const bakeopts_t *o, const bakeopts_file_t *f, scene_light_t *lights, wire_msg_t *m);

/* Load the scene here first: its errors (file:line), warnings and, for a
 * leaking map, the pointfile beside it reach the user before anything is
 * submitted. Returns 0, or prints why and returns CLI_EXIT_FAIL. */
int bakeopts_check_scene(const bakeopts_t *o);

/* What bake and submit do first. bakeopts_begin: o's defaults for cmd,
 * then argv; returns -1 to go on, or the exit status (0 after --help, 2
 * after a usage error, printed) with o released. bakeopts_load: the
 * scene checked here (bakeopts_check_scene) and read with its files into
 * f; -1 to go on, or CLI_EXIT_FAIL (printed) with o released.
 * bakeopts_end releases o and, if not NULL, f. */
int bakeopts_begin(int cmd, int argc, char **argv, bakeopts_t *o);
int bakeopts_load(bakeopts_t *o, bakeopts_file_t *f);
void bakeopts_end(bakeopts_t *o, bakeopts_file_t *f);

int cmd_bake(int argc, char **argv);
int cmd_submit(int argc, char **argv);

#endif
