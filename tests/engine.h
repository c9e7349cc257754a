/*
 * engine.h - a real Quake engine as the tests' oracle for lit levels:
 * Debian's quakespasm, run headless under xvfb-run on Mesa's software
 * renderer, loads a .bsp (and a .lit beside it), and its screenshot comes
 * back as an image. Test-side only (linked into both test binaries, like
 * fixtures.c); needs common/image.c and libpng, nothing of the service.
 *
 * Usage:
 *
 *     char why[512];
 *     if (!engine_available(why, sizeof why)) {
 *         printf("skipped: %s\n", why);
 *         return;
 *     }
 *     image_t *im = NULL;
 *     if (engine_shot("x.bsp", "x.lit", "r_fullbright 0", &im, why, sizeof why) < 0)
 *         ... why says what the engine said ...
 *     ASSERT(!*why);    // no warnings either (a refused .lit, say)
 *     image_free(im);
 *
 *     // the whole oracle for a lit level, against its unlit compile:
 *     ASSERT(engine_check_lit_level(lit_bsp, lit_lit, unlit_bsp, why, sizeof why) == 0);
 *
 * How a shot is taken (the facts in tests/data/librequake/README.md):
 * a private basedir DIR (mkdtemp) whose id1/ holds symbolic links to
 * tests/data/librequake/id1's files, the map as id1/maps/rbshot.bsp and
 * the .lit as id1/maps/rbshot.lit, and a rbshot.cfg of console commands
 * (the defaults below, extra_cfg, 20 waits, screenshot, wait, quit);
 * `xvfb-run quakespasm -nosound -window -width 640 -height 480 -basedir
 * DIR -condebug +map rbshot +exec rbshot.cfg`, run from DIR (xvfb-run's
 * auth file in DIR too), killed after ENGINE_TIMEOUT_S ($RB_ENGINE_TIMEOUT
 * seconds if set): the engine first, so that xvfb-run stops its X server
 * cleanly, then anything left of the process group. The engine writes its screenshot (spasmNNNN.png) and
 * config.cfg into the user folder ~/.quakespasm/id1 (~ from the password
 * entry): runs of all processes of this user are serialised by a lock
 * file, the screenshot taken is the one that was not there before (read,
 * then deleted), and a config.cfg found there is moved aside for the run
 * and put back after it (the engine's own is deleted), so a player's
 * files are never lost and no setting carries over between runs.
 *
 * The map copy keeps only the entities the minimal id1 can spawn:
 * worldspawn, info_player_start, light, light_fluoro, light_fluorospark
 * and brush entities (func_*). Every other entity precaches a model that
 * LibreQuake's minimal id1 lacks (a Host_Error that stops the map: E1M1's
 * items and monsters), and monsters would move between frames. And every
 * texture is flat grey (a new texture lump, as many textures as before):
 * our levels were compiled without a wad, and quakespasm draws a face
 * whose texture has no pixels as a fullbright checkerboard, without its
 * light; with one grey the shot is the light times a constant. The
 * LIGHTING lump, the faces, the texture coordinates and the light
 * entities' style keys are the input's bytes.
 *
 * Limits: BSP29, BSP2 and 2PSB levels (quakespasm's); a 640x480 shot from
 * the player start; one engine at a time per user.
 */
#ifndef RB_TEST_ENGINE_H
#define RB_TEST_ENGINE_H

#include <stddef.h>

#include "image.h"

#define ENGINE_TIMEOUT_S 30 /* a run takes ~1.3 s; the engine is killed after this */
#define ENGINE_W 640
#define ENGINE_H 480

/* ---- running the engine ------------------------------------------------- */

/* 1 if quakespasm (/usr/games or $PATH), xvfb-run, xauth and Mesa's
 * software GL driver are installed and an X server starts under xvfb-run;
 * else 0 with why saying what is missing ("quakespasm not found (package
 * quakespasm)"). */
int engine_available(char *why, size_t n);

/* Load bsp (with lit as the .lit beside it when not NULL) in the engine
 * and take a screenshot from the player start. extra_cfg, if not NULL,
 * is console commands (lines, or ';'-separated) run after the defaults
 * and before the frames are waited for, so it can override any default.
 * Returns 0 with *out the ENGINE_W x ENGINE_H shot (display values,
 * image_read_png; caller frees) and why "" or the engine's warnings that
 * did not stop it (a .lit refused: "Outdated .lit file (...)"; one line
 * each, '; '-separated). Returns RB_EIO when a file cannot be made or the
 * engine cannot be started, RB_ETIMEOUT when it was killed, RB_EPARSE when
 * it exited non-zero, printed an error (Host_Error, Sys_Error, "Bad
 * surface extents", ...) or wrote no screenshot; why says which, with the
 * engine's error line. *out is NULL on failure. Nothing of the run is left
 * behind either way. */
int engine_shot(const char *bsp, const char *lit, const char *extra_cfg, image_t **out, char *why, size_t n);

/* ---- the map copy --------------------------------------------------------- */

/* The entities text src[0..len) (it may end with its NUL) less the
 * entities whose classname the minimal id1 cannot spawn (above; an entity
 * without a classname goes too), into dst (at least len + 1 bytes), each
 * kept entity's text as it was and a newline after it, NUL-terminated.
 * Returns the length, or -1 if the text is not a sequence of
 * { "key" "value" ... } (dst is then undefined). */
long engine_filter_entities(const char *src, size_t len, char *dst);

/* ---- what the tests measure in shots ------------------------------------- */

/* Luminance of a display-valued pixel: Rec. 709 weights on the values. */
double engine_lum(const float *p);

/* Lit against unlit shots of one level from one viewpoint. The unlit one
 * is drawn fullbright, so per pixel lit / unlit is the light the engine
 * drew there and the textures cancel. Pixels whose unlit luminance is
 * below ENGINE_DARK are left out (their ratio is noise). */
#define ENGINE_DARK (8.0 / 255.0)
typedef struct engine_light_stats {
    int pixels;          /* pixels compared (unlit luminance >= ENGINE_DARK) */
    double differ;       /* fraction of all pixels whose lit and unlit bytes differ by > 2 */
    double ratio_median; /* percentiles of lit / unlit over the compared pixels */
    double ratio_p99;
    double lum_p5;       /* percentiles of the lit shot's luminance (all pixels) */
    double lum_p95;
} engine_light_stats_t;

void engine_light_stats(const image_t *lit, const image_t *unlit, engine_light_stats_t *st);

/* The colour of the drawn light: the mean over pixels of lit / unlit per
 * channel (pixels where unlit is below ENGINE_DARK in any channel left
 * out), as rgb[3]. White light gives three equal values. */
void engine_light_colour(const image_t *lit, const image_t *unlit, double rgb[3]);

/* The whole oracle for a lit level: lit_bsp (its LIGHTING lump) and
 * lit_lit (its .lit) against unlit_bsp (the same level compiled without
 * light). Takes 5 shots (~8 s) and checks (the thresholds, and the
 * numbers measured on ericw-tools' E1M1 behind them, are in engine.c):
 *   (a) the lit shot differs from the unlit one in > 50% of the pixels;
 *   (b) it has light pools: lit/unlit's 99th percentile > 1.5 x its
 *       median, and the lit shot's luminance p95 - p5 > 0.1;
 *   (c) the light is coloured through the .lit: with its green and blue
 *       bytes zeroed, the light's red/green is > 4 x the plain .lit's and
 *       its red within 5% of it; without any .lit the light is grey
 *       (channels within 2%);
 *   (d) a .lit 3 bytes short is refused with quakespasm's "Outdated .lit
 *       file" warning and the level drawn as without one (<= 2/255).
 * A warning from the engine on any other shot fails too. The .lit
 * variants are written into test_tmpdir().
 * Returns 0, or -1 with why naming the check and its numbers. Prints the
 * numbers measured. */
int engine_check_lit_level(const char *lit_bsp, const char *lit_lit, const char *unlit_bsp, char *why, size_t n);

#endif
