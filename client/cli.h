/*
 * cli.h - what the radbake subcommands share: option helpers, scene loading
 * by file type, a terminal progress line, and a small JSON writer.
 *
 * Exit codes: 0 success, 1 the work failed (bad input file, I/O error),
 * 2 bad usage (unknown option, malformed value).
 */
#ifndef RB_CLI_H
#define RB_CLI_H

#include <stdio.h>

#include "json.h"
#include "mapscene.h"
#include "scene.h"

#define CLI_EXIT_FAIL 1
#define CLI_EXIT_USAGE 2

/* What an option parser returns after printing --help to stdout: not an
 * error, but nothing more to do; the command returns 0. Parsers never
 * exit (only main() does). */
#define CLI_HELP_SHOWN 1

int cmd_inspect(int argc, char **argv);
int cmd_light(int argc, char **argv);

/* Load the scene at path (by extension: .obj, .map) and add the lights given as
 * --light specs; scene_finish is called. Returns NULL with err set. */
scene_t *cli_load_scene(const char *path, char **light_specs, int nlights, rb_err_t *err);

/* Options of the level loaders (.map: docs/map.md). */
typedef struct cli_scene_opts {
    const char *materials;   /* --materials FILE, or NULL */
    int entities;            /* --entities: brush entities too */
    int allow_leak;          /* --allow-leak */
    map_info_t *info;        /* .map: filled if not NULL (map_info_free) */
} cli_scene_opts_t;

/* cli_load_scene with loader options (o may be NULL). A .map's leak trail
 * is written beside it as NAME.pts. */
scene_t *cli_load_scene_opts(const char *path, char **light_specs, int nlights, const cli_scene_opts_t *o,
                             rb_err_t *err);

/* Print the scene's warnings to stderr (the first ones, then a count). */
void cli_print_warnings(const scene_t *s);

/* Parse an option's value as an integer or a finite number in [lo, hi]
 * (rb_parse_int, rb_parse_double); returns 0, or prints the error naming
 * the option ("radbake: ...") and returns -1. */
int cli_parse_int(const char *opt, const char *val, int lo, int hi, int *out);
int cli_parse_double(const char *opt, const char *val, double lo, double hi, double *out);

/* Progress line on stderr, only when stderr is a terminal. */
void cli_progress(const char *phase, int done, int total);
void cli_progress_done(void);

#endif
