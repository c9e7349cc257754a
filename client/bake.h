/*
 * bake.h - what `radbake bake` and `radbake submit` share: the bake
 * options (one parser for both, so a job submitted to a server and a job
 * baked here take the same flags), the scene file read with the files it
 * refers to, and the Submit message built from both.
 */
#ifndef RB_BAKE_H
#define RB_BAKE_H

#include <stdio.h>

#include "job.h"
#include "preview.h"
#include "rad.h"
#include "trace.h"
#include "wire.h"

#define BAKE_MAX_LIGHTS WIRE_MAX_LIGHTS

typedef struct bake_opts {
    const char *scene_path;
    const char *outdir;       /* bake: -o */
    const char **lights;      /* --light specs, validated */
    int nlights;
    double patch_size;        /* 0: default */
    double luxel_size;        /* 0: default */
    double exposure;
    int width, height;        /* preview; 0: default */
    preview_camera_t camera;
    int has_camera;
    int quiet;
    int has_trace;            /* --trace given */
    trace_backend_t trace;
    rad_opts_t rad;
    const char *materials;    /* --materials FILE (.map) */
    int entities, allow_leak; /* .map flags */
    /* bake only */
    int workers;              /* --workers N; 0: the number of cores */
    /* submit only */
    int wait;                 /* --wait */
    int json;                 /* --json */
    const char *server;       /* --server */
    const char *token_file;   /* --token-file */
} bake_opts_t;

enum { BAKE_CMD_BAKE = 0, BAKE_CMD_SUBMIT = 1 };

/* Parse argv (argv[0] is the command) into *o for cmd. Returns 0, or
 * prints the problem and returns -1 (usage error), or CLI_HELP_SHOWN
 * after --help printed the usage to stdout (the command returns 0). */
int bake_parse_opts(int cmd, int argc, char **argv, bake_opts_t *o);
void bake_usage(int cmd, FILE *f);

/* A scene file read whole, with the files it refers to (an OBJ's mtllib
 * files from its directory, a map's --materials file). */
typedef struct bake_scene_file {
    char *data;
    size_t len;
    char name[WIRE_MAX_NAME + 1];     /* the file's base name */
    job_format_t format;
    wire_file_t extra[WIRE_MAX_EXTRA_FILES];
    int nextra;
    char materials[WIRE_MAX_NAME + 1]; /* the extra file holding --materials, or "" */
} bake_scene_file_t;

/* Read o->scene_path (and what it refers to). RB_EIO / RB_EINVAL with err
 * naming the file on failure (nothing to free then). */
int bake_scene_file_read(const bake_opts_t *o, bake_scene_file_t *f, rb_err_t *err);
void bake_scene_file_free(bake_scene_file_t *f);

/* The Submit of o and f into *m (type WIRE_SUBMIT; m's arrays borrow
 * from f and from lights[], which must hold o->nlights entries). */
void bake_submit_msg(const bake_opts_t *o, const bake_scene_file_t *f, scene_light_t *lights, wire_msg_t *m);

/* Load the scene here first: its errors (file:line), warnings and, for a
 * leaking map, the pointfile beside it reach the user before anything is
 * submitted. Returns 0, or prints why and returns CLI_EXIT_FAIL. */
int bake_check_scene(const bake_opts_t *o);

int cmd_bake(int argc, char **argv);
int cmd_submit(int argc, char **argv);

#endif
