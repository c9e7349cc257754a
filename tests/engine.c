/*
 * engine.c - quakespasm as the tests' oracle for lit levels (engine.h).
 *
 * One shot is: lock, a private basedir, the user folder made ready
 * (config.cfg aside, the screenshots already there listed), the engine
 * run under a timeout, its new screenshot read, the log scanned, and
 * everything undone in the reverse order. ~1.3 s, most of it the engine
 * starting (Xvfb, llvmpipe, the level's lightmaps).
 */
#include "engine.h"

#include <assert.h>
#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <pwd.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "fs.h"
#include "test.h"

#define ENGINE_MAP "rbshot"      /* the level's name in the basedir: maps/rbshot.bsp */
#define ENGINE_MAX_BSP (64 << 20) /* more than any Quake level */
#define ENGINE_MAX_SHOTS 10000    /* spasm0000.png .. spasm9999.png: the engine's names */

/* The console commands every shot runs first, each for a clean, repeatable
 * picture of the level's light alone (extra_cfg can override any):
 *   scr_conspeed: the console is down while the level loads and slides up
 *     at 300 px/s; the 20 frames waited are ~0.3 s, so without this the
 *     shot shows half a console;
 *   con_notifytime 0: no console lines printed over the view;
 *   viewsize 120: no status bar (it covers the bottom 48 rows);
 *   r_drawviewmodel 0, crosshair 0, scr_showfps 0, scr_clock 0: no weapon
 *     model (its own light would be counted), nothing drawn over the view;
 *   gl_polyblend 0: no full-screen tint (contents, damage, powerups) over
 *     the colours test (c) measures;
 *   r_dynamic 0: only the lightmaps light the world;
 *   r_flatlightstyles 1: animated light styles (flicker, pulse) drawn at
 *     their mean, so a shot does not depend on the frame's clock;
 *   gamma 1, contrast 1: the engine's output curve is the identity
 *     (LibreQuake's default.cfg may set others), so bytes are comparable
 *     between shots and with what radbake wrote.
 * r_fullbright and gl_overbright keep the engine's defaults (0 and 1: the
 * lightmaps drawn with Quake's 2x overbright range), which is how players
 * see a level. */
static const char engine_defaults[] =
    "scr_conspeed 100000\n"
    "con_notifytime 0\n"
    "viewsize 120\n"
    "r_drawviewmodel 0\n"
    "crosshair 0\n"
    "scr_showfps 0\n"
    "scr_clock 0\n"
    "gl_polyblend 0\n"
    "r_dynamic 0\n"
    "r_flatlightstyles 1\n"
    "gamma 1\n"
    "contrast 1\n";

/* Console lines that mean the level did not load or draw (the shot is
 * refused), and those that mean a part of it was refused (reported in
 * why, the shot kept). "QUAKE ERROR" is Sys_Error on stderr (the engine
 * then exits 1); a Host_Error leaves the engine running at the console,
 * which the screenshot would show. */
static const char *const engine_errors[] = {
    "QUAKE ERROR", "Host_Error", "Sys_Error", "Bad surface extents", "Mod_LoadLighting",
    "Couldn't spawn server", "Couldn't load map", "SCR_ScreenShot_f",
};
static const char *const engine_warnings[] = {
    "Outdated .lit file", "Unknown .lit file version", "Corrupt .lit file",
};

static int engine__fail(char *why, size_t n, int code, const char *fmt, ...) __attribute__((format(printf, 4, 5)));

static int engine__fail(char *why, size_t n, int code, const char *fmt, ...)
{
    if (why && n) {
        va_list ap;
        va_start(ap, fmt);
        vsnprintf(why, n, fmt, ap);
        va_end(ap);
    }
    return code;
}

/* ---- finding the programs ------------------------------------------------ */

/* name as an executable in dir (if not NULL) or on $PATH, into out. */
static int engine__find(const char *name, const char *dir, char *out, size_t n)
{
    if (dir) {
        snprintf(out, n, "%s/%s", dir, name);
        if (access(out, X_OK) == 0)
            return 1;
    }
    const char *path = getenv("PATH");
    char buf[4096];
    snprintf(buf, sizeof buf, "%s", path && *path ? path : "/usr/local/bin:/usr/bin:/bin");
    for (char *save = NULL, *d = strtok_r(buf, ":", &save); d; d = strtok_r(NULL, ":", &save)) {
        snprintf(out, n, "%s/%s", d, name);
        if (access(out, X_OK) == 0)
            return 1;
    }
    return 0;
}

/* Mesa's software driver (libgl1-mesa-dri): llvmpipe and softpipe live in
 * swrast_dri.so, in the multiarch directory or the plain one. */
static int engine__have_swrast(void)
{
    DIR *d = opendir("/usr/lib");
    if (!d)
        return 0;
    int found = access("/usr/lib/dri/swrast_dri.so", R_OK) == 0;
    struct dirent *de;
    while (!found && (de = readdir(d))) {
        char p[1024];
        snprintf(p, sizeof p, "/usr/lib/%s/dri/swrast_dri.so", de->d_name);
        found = de->d_name[0] != '.' && access(p, R_OK) == 0;
    }
    closedir(d);
    return found;
}

int engine_available(char *why, size_t n)
{
    char p[4096];
    if (!engine__find("quakespasm", "/usr/games", p, sizeof p))
        return engine__fail(why, n, 0, "quakespasm not found in /usr/games or $PATH (package quakespasm)");
    if (!engine__find("xvfb-run", NULL, p, sizeof p))
        return engine__fail(why, n, 0, "xvfb-run not found (package xvfb)");
    if (!engine__find("xauth", NULL, p, sizeof p))
        return engine__fail(why, n, 0, "xauth not found (package xauth; xvfb-run needs it)");
    if (!engine__have_swrast())
        return engine__fail(why, n, 0, "Mesa's software GL driver swrast_dri.so not found (package libgl1-mesa-dri)");
    /* The X server itself (~0.25 s): a broken Xvfb is a skip, not a
     * failure of the level. */
    if (test_run("xvfb-run -a true", NULL) != 0)
        return engine__fail(why, n, 0, "xvfb-run -a true failed: no virtual X server");
    if (why && n)
        why[0] = 0;
    return 1;
}

/* ---- the map copy --------------------------------------------------------- */

/* 1 if an entity of classname c can be spawned with the minimal id1. */
static int engine__keep_class(const char *c, size_t len)
{
    static const char *const keep[] = {"worldspawn", "info_player_start", "light", "light_fluoro",
                                       "light_fluorospark"};
    for (size_t i = 0; i < RB_COUNTOF(keep); i++)
        if (strlen(keep[i]) == len && !memcmp(keep[i], c, len))
            return 1;
    return len > 5 && !memcmp(c, "func_", 5); /* brush entities: their models are in the .bsp */
}

long engine_filter_entities(const char *src, size_t len, char *dst)
{
    size_t i = 0, o = 0;
    for (;;) {
        while (i < len && src[i] != '{' && src[i] != 0) {
            if (src[i] != ' ' && src[i] != '\t' && src[i] != '\r' && src[i] != '\n')
                return -1;
            i++;
        }
        if (i >= len || src[i] == 0)
            break;
        size_t start = i++, cls = 0, clslen = 0;
        int nstr = 0, have_cls = 0;
        while (i < len && src[i] != '}') {
            if (src[i] == '"') {
                size_t s = ++i;
                while (i < len && src[i] != '"' && src[i] != '\n')
                    i++;
                if (i >= len || src[i] != '"')
                    return -1;
                /* Strings alternate key, value: a value after "classname". */
                if (nstr % 2 == 1 && have_cls == 1) {
                    cls = s, clslen = i - s, have_cls = 2;
                } else if (nstr % 2 == 0 && i - s == 9 && !memcmp(src + s, "classname", 9)) {
                    have_cls = 1;
                }
                nstr++;
            } else if (src[i] == '{' || src[i] == 0) {
                return -1;
            }
            i++;
        }
        if (i >= len)
            return -1;
        i++; /* past '}' */
        if (have_cls == 2 && engine__keep_class(src + cls, clslen)) {
            memcpy(dst + o, src + start, i - start);
            o += i - start;
            dst[o++] = '\n';
        }
    }
    dst[o] = 0;
    return (long)o;
}

static uint32_t engine__le32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static void engine__put_le32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v, p[1] = (uint8_t)(v >> 8), p[2] = (uint8_t)(v >> 16), p[3] = (uint8_t)(v >> 24);
}

static int engine__write(const char *path, const void *data, size_t len, char *why, size_t n)
{
    FILE *f = fopen(path, "wb");
    if (!f)
        return engine__fail(why, n, RB_EIO, "%s: cannot create: %s", path, strerror(errno));
    size_t w = fwrite(data, 1, len, f);
    if (fclose(f) != 0 || w != len)
        return engine__fail(why, n, RB_EIO, "%s: write error", path);
    return 0;
}

/* The grey every texture is drawn with: palette index 7 is (107, 107,
 * 107) in Quake's palette and LibreQuake's, not a fullbright colour (those
 * are 224..255), and dark enough that Quake's 2x overbright range (a
 * lightmap byte of 255 draws the texel at 2x) stays below 255: 107 x 2 =
 * 214, so the light is never clipped. */
#define ENGINE_GREY 7
#define ENGINE_TEX 16 /* flat 16 x 16 textures: the texture coordinates'
                         scale then only sets how often a flat colour tiles */

/* A texture lump of nmip flat grey textures, named rbgrey0, rbgrey1, ...
 * (plain names: none is sky, liquid or animated), into a malloc'd buffer
 * of *len bytes. */
static uint8_t *engine__grey_textures(uint32_t nmip, size_t *len)
{
    const size_t pix = ENGINE_TEX * ENGINE_TEX, one = 40 + pix + pix / 4 + pix / 16 + pix / 64;
    *len = 4 + 4 * (size_t)nmip + one * nmip;
    uint8_t *t = rb_calloc(*len, 1);
    engine__put_le32(t, nmip);
    for (uint32_t i = 0; i < nmip; i++) {
        size_t at = 4 + 4 * (size_t)nmip + one * i;
        uint8_t *m = t + at;
        engine__put_le32(t + 4 + 4 * i, (uint32_t)at);
        snprintf((char *)m, 16, "rbgrey%u", (unsigned)(i % 1000000));
        engine__put_le32(m + 16, ENGINE_TEX);
        engine__put_le32(m + 20, ENGINE_TEX);
        size_t o = 40;
        for (int k = 0; k < 4; k++) { /* the four mip levels' offsets */
            engine__put_le32(m + 24 + 4 * k, (uint32_t)o);
            o += pix >> (2 * k);
        }
        memset(m + 40, ENGINE_GREY, one - 40);
    }
    return t;
}

/* bsp into dst, changed in two ways that leave the light alone:
 *   - the entities filtered in place (the lump shrinks; the bytes after
 *     the new text are zeroed; every other lump keeps its offset);
 *   - every texture flat grey: a new texture lump appended (4-byte
 *     aligned) with as many textures as the old one, the old lump's bytes
 *     left where they were, unused. The shot is then the light times one
 *     constant, and the levels we test have no texture pixels anyway
 *     (compiled without a wad: quakespasm draws such faces as a
 *     fullbright checkerboard, without their light).
 * A file that is not a Quake 1 level, or whose lumps do not parse, is
 * copied as it is: the engine's own error is then the answer. */
static int engine__copy_map(const char *bsp, const char *dst, char *why, size_t n)
{
    char *buf;
    size_t len;
    rb_err_t err = {{0}};
    if (fs_read_file(bsp, ENGINE_MAX_BSP, &buf, &len, &err) < 0)
        return engine__fail(why, n, RB_EIO, "%s", err.msg);
    uint8_t *b = (uint8_t *)buf, *tex = NULL;
    size_t texlen = 0, pad = 0;
    if (len >= 4 + 15 * 8 && (engine__le32(b) == 29 || !memcmp(b, "BSP2", 4) || !memcmp(b, "2PSB", 4))) {
        uint32_t ofs = engine__le32(b + 4), elen = engine__le32(b + 8);
        if (ofs <= len && elen <= len - ofs && elen > 0) {
            char *text = rb_malloc(elen + 1);
            long t = engine_filter_entities(buf + ofs, elen, text);
            if (t >= 0 && (size_t)t + 1 <= elen) {
                memset(b + ofs, 0, elen);
                memcpy(b + ofs, text, (size_t)t + 1);
                engine__put_le32(b + 8, (uint32_t)t + 1); /* the NUL is part of the lump */
            }
            free(text);
        }
        uint32_t tofs = engine__le32(b + 4 + 2 * 8), tlen = engine__le32(b + 4 + 2 * 8 + 4);
        if (tofs <= len && tlen <= len - tofs && tlen >= 4) {
            uint32_t nmip = engine__le32(b + tofs);
            if (nmip <= (tlen - 4) / 4 && len + 4 + 400 * (size_t)nmip < UINT32_MAX) {
                tex = engine__grey_textures(nmip, &texlen);
                pad = (4 - len % 4) % 4;
                engine__put_le32(b + 4 + 2 * 8, (uint32_t)(len + pad));
                engine__put_le32(b + 4 + 2 * 8 + 4, (uint32_t)texlen);
            }
        }
    }
    FILE *f = fopen(dst, "wb");
    if (!f) {
        free(buf);
        free(tex);
        return engine__fail(why, n, RB_EIO, "%s: cannot create: %s", dst, strerror(errno));
    }
    static const uint8_t zeros[4];
    int ok = fwrite(buf, 1, len, f) == len && fwrite(zeros, 1, pad, f) == pad &&
             (!tex || fwrite(tex, 1, texlen, f) == texlen);
    ok &= fclose(f) == 0;
    free(buf);
    free(tex);
    return ok ? 0 : engine__fail(why, n, RB_EIO, "%s: write error", dst);
}

static int engine__copy_file(const char *src, const char *dst, char *why, size_t n)
{
    char *buf;
    size_t len;
    rb_err_t err = {{0}};
    if (fs_read_file(src, ENGINE_MAX_BSP, &buf, &len, &err) < 0)
        return engine__fail(why, n, RB_EIO, "%s", err.msg);
    int rc = engine__write(dst, buf, len, why, n);
    free(buf);
    return rc;
}

/* DIR/id1: links to the game data's files, maps/, the .cfg. */
static int engine__basedir(const char *dir, const char *bsp, const char *lit, const char *extra_cfg, char *why,
                           size_t n)
{
    char src[4096], p[4400], q[8400];
    /* Not test_path(): its one static buffer may hold bsp or lit. */
    const char *root = getenv("RB_SRCDIR");
    snprintf(p, sizeof p, "%s/tests/data/librequake/id1", root && *root ? root : ".");
    if (!realpath(p, src))
        return engine__fail(why, n, RB_EIO, "%s: %s", p, strerror(errno));
    snprintf(p, sizeof p, "%s/id1", dir);
    if (mkdir(p, 0755) < 0)
        return engine__fail(why, n, RB_EIO, "%s: cannot create: %s", p, strerror(errno));
    DIR *d = opendir(src);
    if (!d)
        return engine__fail(why, n, RB_EIO, "%s: cannot open: %s", src, strerror(errno));
    struct dirent *de;
    int rc = 0;
    while (rc == 0 && (de = readdir(d))) {
        if (de->d_name[0] == '.' || !strcmp(de->d_name, "maps"))
            continue;
        snprintf(p, sizeof p, "%s/%s", src, de->d_name);
        snprintf(q, sizeof q, "%s/id1/%s", dir, de->d_name);
        if (symlink(p, q) < 0)
            rc = engine__fail(why, n, RB_EIO, "%s: cannot link: %s", q, strerror(errno));
    }
    closedir(d);
    if (rc < 0)
        return rc;
    snprintf(p, sizeof p, "%s/id1/maps", dir);
    if (mkdir(p, 0755) < 0)
        return engine__fail(why, n, RB_EIO, "%s: cannot create: %s", p, strerror(errno));
    snprintf(p, sizeof p, "%s/id1/maps/" ENGINE_MAP ".bsp", dir);
    if ((rc = engine__copy_map(bsp, p, why, n)) < 0)
        return rc;
    if (lit) {
        snprintf(p, sizeof p, "%s/id1/maps/" ENGINE_MAP ".lit", dir);
        if ((rc = engine__copy_file(lit, p, why, n)) < 0)
            return rc;
    }
    /* The commands: the command line is cut at ~256 characters, so they
     * go in a file. 20 frames: >= 6 give the same picture to the pixel. */
    snprintf(p, sizeof p, "%s/id1/" ENGINE_MAP ".cfg", dir);
    FILE *f = fopen(p, "w");
    if (!f)
        return engine__fail(why, n, RB_EIO, "%s: cannot create: %s", p, strerror(errno));
    fputs(engine_defaults, f);
    if (extra_cfg)
        fprintf(f, "%s\n", extra_cfg);
    for (int i = 0; i < 20; i++)
        fputs("wait\n", f);
    /* quit quits only from the console: elsewhere (key_dest is the game
     * once the level is up, most runs) it opens the "really quit?" menu
     * and the engine waits for a key that never comes (a hang, ~1 run in
     * 25). menu_main always leaves us in the menu, and toggleconsole
     * always goes from the menu to the console. */
    fputs("screenshot\nwait\nmenu_main\ntoggleconsole\nquit\n", f);
    if (fclose(f) != 0)
        return engine__fail(why, n, RB_EIO, "%s: write error", p);
    return 0;
}

/* ---- the user folder ------------------------------------------------------ */

typedef struct engine_user {
    char dir[4096];        /* ~/.quakespasm/id1 */
    char cfg[4200];        /* dir/config.cfg */
    char saved[4200];      /* dir/config.cfg.radbake-saved: the player's, during our run */
    unsigned char *before; /* ENGINE_MAX_SHOTS flags: spasmNNNN.png there before the run */
    int lock_fd;
    int aside;             /* config.cfg is ours to delete (the player's, if any, is saved) */
} engine_user_t;

/* NNNN if name is spasmNNNN.png, else -1. */
static int engine__shot_number(const char *name)
{
    int k = -1;
    char tail[8];
    if (strlen(name) == 13 && sscanf(name, "spasm%4d%7s", &k, tail) == 2 && !strcmp(tail, ".png"))
        return k;
    return -1;
}

static int engine__mkdirs(char *path)
{
    for (char *s = strchr(path + 1, '/');; s = strchr(s + 1, '/')) {
        if (s)
            *s = 0;
        int bad = mkdir(path, 0755) < 0 && errno != EEXIST;
        if (s)
            *s = '/';
        if (bad)
            return -1;
        if (!s)
            return 0;
    }
}

/* Lock (all engine runs of this uid, whatever their $HOME), find the user
 * folder, put a player's config.cfg aside, list the screenshots there. */
static int engine__user_open(engine_user_t *u, char *why, size_t n)
{
    memset(u, 0, sizeof *u);
    u->lock_fd = -1;
    char lock[128];
    snprintf(lock, sizeof lock, "/tmp/radbake-engine-%u.lock", (unsigned)getuid());
    /* O_CLOEXEC: the engine must not inherit it (a killed test would leave
     * its engine holding the lock). */
    u->lock_fd = open(lock, O_RDWR | O_CREAT | O_CLOEXEC, 0600);
    if (u->lock_fd < 0)
        return engine__fail(why, n, RB_EIO, "%s: cannot open: %s", lock, strerror(errno));
    while (flock(u->lock_fd, LOCK_EX) < 0)
        if (errno != EINTR)
            return engine__fail(why, n, RB_EIO, "%s: cannot lock: %s", lock, strerror(errno));
    struct passwd *pw = getpwuid(getuid());
    if (!pw || !pw->pw_dir || !*pw->pw_dir)
        return engine__fail(why, n, RB_EIO, "no password entry (home directory) for uid %u", (unsigned)getuid());
    snprintf(u->dir, sizeof u->dir, "%s/.quakespasm/id1", pw->pw_dir);
    if (engine__mkdirs(u->dir) < 0)
        return engine__fail(why, n, RB_EIO, "%s: cannot create: %s", u->dir, strerror(errno));
    snprintf(u->cfg, sizeof u->cfg, "%s/config.cfg", u->dir);
    snprintf(u->saved, sizeof u->saved, "%s/config.cfg.radbake-saved", u->dir);
    /* A saved copy already there is from a run that died before it could
     * put it back: the config.cfg beside it is that run's (the engine's),
     * and the saved one the player's. */
    if (access(u->saved, F_OK) == 0)
        unlink(u->cfg);
    else if (rename(u->cfg, u->saved) < 0 && errno != ENOENT)
        return engine__fail(why, n, RB_EIO, "%s: cannot move aside: %s", u->cfg, strerror(errno));
    u->aside = 1;
    u->before = rb_calloc(ENGINE_MAX_SHOTS, 1);
    DIR *d = opendir(u->dir);
    if (!d)
        return engine__fail(why, n, RB_EIO, "%s: cannot open: %s", u->dir, strerror(errno));
    struct dirent *de;
    while ((de = readdir(d))) {
        int k = engine__shot_number(de->d_name);
        if (k >= 0)
            u->before[k] = 1;
    }
    closedir(d);
    return 0;
}

/* The screenshot this run wrote (the highest new number) into path, and
 * every new one deleted after *out is read. Returns 1 if one was found. */
static int engine__user_take_shot(engine_user_t *u, image_t **out, char *why, size_t n)
{
    DIR *d = opendir(u->dir);
    if (!d)
        return 0;
    int best = -1;
    struct dirent *de;
    while ((de = readdir(d))) {
        int k = engine__shot_number(de->d_name);
        if (k >= 0 && !u->before[k] && k > best)
            best = k;
    }
    closedir(d);
    if (best < 0)
        return 0;
    char p[4300];
    snprintf(p, sizeof p, "%s/spasm%04d.png", u->dir, best);
    rb_err_t err = {{0}};
    *out = image_read_png(p, &err);
    if (!*out)
        engine__fail(why, n, RB_EPARSE, "the engine's screenshot: %s", err.msg);
    for (int k = 0; k <= best; k++)
        if (!u->before[k]) {
            snprintf(p, sizeof p, "%s/spasm%04d.png", u->dir, k);
            unlink(p);
        }
    return 1;
}

/* The engine's config.cfg deleted, the player's put back, the lock let go. */
static void engine__user_close(engine_user_t *u)
{
    if (u->aside) {
        unlink(u->cfg);
        if (rename(u->saved, u->cfg) < 0 && errno != ENOENT)
            fprintf(stderr, "warning: %s: cannot put back: %s\n", u->saved, strerror(errno));
    }
    free(u->before);
    if (u->lock_fd >= 0)
        close(u->lock_fd); /* releases the flock */
}

/* ---- the run --------------------------------------------------------------- */

static double engine__now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* SIGKILL the quakespasm processes of process group pg (found in /proc).
 * The engine alone: xvfb-run then sees its child gone and cleans up as
 * on any exit (stops its Xvfb, which removes its display lock). TERM would
 * not do: SDL turns it into a quit event, which opens the quit menu. */
static void engine__kill_engine(pid_t pg)
{
    DIR *d = opendir("/proc");
    if (!d)
        return;
    struct dirent *de;
    while ((de = readdir(d))) {
        if (de->d_name[0] < '1' || de->d_name[0] > '9')
            continue;
        char p[300], stat[512];
        snprintf(p, sizeof p, "/proc/%s/stat", de->d_name);
        FILE *f = fopen(p, "r");
        if (!f)
            continue;
        size_t len = fread(stat, 1, sizeof stat - 1, f);
        fclose(f);
        stat[len] = 0;
        /* pid (comm) state ppid pgrp ...: comm may hold spaces, so from the last ')' */
        const char *open = strchr(stat, '('), *close = strrchr(stat, ')');
        int ppid, pgrp;
        char state;
        if (!open || !close || sscanf(close + 1, " %c %d %d", &state, &ppid, &pgrp) != 3 || pgrp != pg)
            continue;
        if (close - open - 1 == 10 && !memcmp(open + 1, "quakespasm", 10))
            kill((pid_t)atoi(de->d_name), SIGKILL);
    }
    closedir(d);
}

/* The timeout: ENGINE_TIMEOUT_S, or $RB_ENGINE_TIMEOUT seconds (the tests
 * set a short one to drive the kill path). */
static double engine__timeout(void)
{
    const char *e = getenv("RB_ENGINE_TIMEOUT");
    double t = e ? atof(e) : 0;
    return t > 0 ? t : ENGINE_TIMEOUT_S;
}

/* Runs xvfb-run quakespasm ... in dir (its own process group), stdout
 * and stderr to dir/engine.out and dir/engine.err. Returns the exit
 * status (>= 0), 128 + signal, or RB_ETIMEOUT / RB_EIO. */
static int engine__run(const char *dir, char *why, size_t n)
{
    char qs[4096], xr[4096], out[4200], err[4200], xerr[4200], auth[4200];
    if (!engine__find("quakespasm", "/usr/games", qs, sizeof qs) || !engine__find("xvfb-run", NULL, xr, sizeof xr))
        return engine__fail(why, n, RB_EIO, "quakespasm or xvfb-run not found");
    snprintf(out, sizeof out, "%s/engine.out", dir);
    snprintf(err, sizeof err, "%s/engine.err", dir);
    snprintf(xerr, sizeof xerr, "%s/xvfb.err", dir);
    snprintf(auth, sizeof auth, "%s/Xauthority", dir); /* else xvfb-run makes a directory in /tmp */
    fflush(stdout);
    fflush(stderr);
    pid_t pid = fork();
    if (pid < 0)
        return engine__fail(why, n, RB_EIO, "fork: %s", strerror(errno));
    if (pid == 0) {
        setpgid(0, 0);
        int fo = open(out, O_WRONLY | O_CREAT | O_TRUNC, 0644), fe = open(err, O_WRONLY | O_CREAT | O_TRUNC, 0644);
        if (fo < 0 || fe < 0 || chdir(dir) < 0)
            _exit(126);
        dup2(fo, 1);
        dup2(fe, 2);
        close(fo);
        close(fe);
        /* The screen a little larger than the window (no window manager
         * places it); 24-bit, as the engine asks for. */
        execl(xr, "xvfb-run", "-a", "-e", xerr, "-f", auth, "-s", "-screen 0 800x600x24 -nolisten tcp", qs, "-nosound",
              "-window", "-width", "640", "-height", "480", "-basedir", dir, "-condebug", "+map", ENGINE_MAP,
              "+exec", ENGINE_MAP ".cfg", (char *)NULL);
        _exit(127);
    }
    setpgid(pid, pid); /* either side may get there first */
    double t0 = engine__now(), limit = engine__timeout();
    int st = 0, signalled = 0;
    for (;;) {
        pid_t r = waitpid(pid, &st, WNOHANG);
        if (r == pid)
            break;
        if (r < 0 && errno != EINTR)
            return engine__fail(why, n, RB_EIO, "waitpid: %s", strerror(errno));
        double t = engine__now() - t0;
        /* The engine first (xvfb-run then cleans up); the whole group 5 s
         * later if anything is left. */
        if (t > limit && signalled <= 1) {
            engine__kill_engine(pid); /* again each time: it may not have started yet */
            signalled = 1;
        }
        if (t > limit + 5 && signalled == 1) {
            kill(-pid, SIGKILL);
            signalled = 2;
        }
        struct timespec ts = {0, 20 * 1000 * 1000};
        nanosleep(&ts, NULL);
    }
    if (signalled) {
        /* xvfb-run has sent its Xvfb a TERM on the way out: let it remove
         * its display lock (up to 2 s), then KILL whatever is left. */
        for (int i = 0; i < 100 && kill(-pid, 0) == 0; i++) {
            struct timespec ts = {0, 20 * 1000 * 1000};
            nanosleep(&ts, NULL);
        }
        kill(-pid, SIGKILL);
        return engine__fail(why, n, RB_ETIMEOUT, "the engine did not quit within %g s: killed", limit);
    }
    if (WIFSIGNALED(st))
        return 128 + WTERMSIG(st);
    return WEXITSTATUS(st);
}

/* Append to why the first line of text containing any of pats[0..np)
 * (once per pattern); returns the number of patterns found. */
static int engine__scan(const char *text, const char *const *pats, size_t np, char *why, size_t n)
{
    int found = 0;
    for (size_t k = 0; text && k < np; k++) {
        const char *hit = strstr(text, pats[k]);
        if (!hit)
            continue;
        const char *a = hit, *b = hit;
        while (a > text && a[-1] != '\n')
            a--;
        while (*b && *b != '\n' && *b != '\r')
            b++;
        size_t used = strlen(why);
        if (used + 4 < n)
            snprintf(why + used, n - used, "%s%.*s", used ? "; " : "", (int)(b - a), a);
        found++;
    }
    return found;
}

static char *engine__slurp(const char *dir, const char *name)
{
    char p[4200], *buf = NULL;
    size_t len;
    snprintf(p, sizeof p, "%s/%s", dir, name);
    rb_err_t err = {{0}};
    if (fs_read_file(p, 16 << 20, &buf, &len, &err) < 0)
        return NULL;
    return buf;
}

int engine_shot(const char *bsp_arg, const char *lit_arg, const char *extra_cfg, image_t **out, char *why, size_t n)
{
    char tmpl[256], scratch[512], bsp[4096], litbuf[4096], *lit = NULL;
    /* Copies: a caller's test_path() buffer is overwritten by the next. */
    snprintf(bsp, sizeof bsp, "%s", bsp_arg);
    if (lit_arg)
        lit = litbuf, snprintf(litbuf, sizeof litbuf, "%s", lit_arg);
    if (!why || n == 0) /* why is where warnings go: never lost */
        why = scratch, n = sizeof scratch;
    why[0] = 0;
    *out = NULL;
    const char *td = getenv("TMPDIR");
    snprintf(tmpl, sizeof tmpl, "%s/rbengine.XXXXXX", td && *td ? td : "/tmp");
    if (!mkdtemp(tmpl))
        return engine__fail(why, n, RB_EIO, "%s: mkdtemp: %s", tmpl, strerror(errno));
    engine_user_t u;
    int rc = engine__basedir(tmpl, bsp, lit, extra_cfg, why, n);
    if (rc == 0)
        rc = engine__user_open(&u, why, n);
    else
        memset(&u, 0, sizeof u), u.lock_fd = -1;
    if (rc == 0) {
        int st = engine__run(tmpl, why, n);
        image_t *im = NULL;
        char shot_why[512] = "";
        int have = engine__user_take_shot(&u, &im, shot_why, sizeof shot_why);
        /* The log: -condebug writes qconsole.log in the working directory
         * (this quakespasm) or in the game directory (others). */
        char *log = engine__slurp(tmpl, "qconsole.log");
        if (!log) {
            char p[300];
            snprintf(p, sizeof p, "%s/id1", tmpl);
            log = engine__slurp(p, "qconsole.log");
        }
        char *eout = engine__slurp(tmpl, "engine.out"), *eerr = engine__slurp(tmpl, "engine.err");
        char *xerr = engine__slurp(tmpl, "xvfb.err");
        if (st < 0) {
            rc = st; /* why is set */
            const char *t = log ? log : eout;
            size_t l = t ? strlen(t) : 0;
            while (l > 0 && (t[l - 1] == '\n' || t[l - 1] == '\r'))
                l--;
            size_t a = l;
            while (a > 0 && t[a - 1] != '\n')
                a--;
            size_t used = strlen(why);
            if (l > a && used + 4 < n) /* where it stopped: the hang's place */
                snprintf(why + used, n - used, "; its last console line: %.*s", (int)(l - a), t + a);
        } else {
            char errs[1024] = "";
            int bad = engine__scan(eerr, engine_errors, RB_COUNTOF(engine_errors), errs, sizeof errs);
            if (!bad)
                bad = engine__scan(log ? log : eout, engine_errors, RB_COUNTOF(engine_errors), errs, sizeof errs);
            if (bad || st != 0) {
                /* Xvfb's own complaint when the engine said nothing. */
                if (!errs[0] && xerr)
                    engine__scan(xerr, (const char *const[]){"rror"}, 1, errs, sizeof errs);
                if (st > 128)
                    snprintf(why, n, "quakespasm on %s: killed by signal %d%s%s", bsp, st - 128,
                             errs[0] ? ": " : "", errs);
                else if (st)
                    snprintf(why, n, "quakespasm on %s: exit status %d%s%s", bsp, st, errs[0] ? ": " : "", errs);
                else
                    snprintf(why, n, "quakespasm on %s: %s", bsp, errs);
                rc = RB_EPARSE;
            } else if (!have || !im) {
                rc = engine__fail(why, n, RB_EPARSE, "quakespasm on %s: %s", bsp,
                                  shot_why[0] ? shot_why : "no screenshot written");
            } else {
                engine__scan(log ? log : eout, engine_warnings, RB_COUNTOF(engine_warnings), why, n);
                *out = im;
                im = NULL;
            }
        }
        image_free(im);
        free(log);
        free(eout);
        free(eerr);
        free(xerr);
    }
    engine__user_close(&u);
    if (fs_rmtree(tmpl) < 0)
        fprintf(stderr, "warning: could not remove %s\n", tmpl);
    return rc;
}

/* ---- measuring shots -------------------------------------------------------- */

double engine_lum(const float *p)
{
    return 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2];
}

static int engine__cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

/* The q-quantile of v[0..n) (sorted in place; nearest rank). */
static double engine__quantile(double *v, int n, double q)
{
    if (n <= 0)
        return NAN;
    qsort(v, (size_t)n, sizeof *v, engine__cmp_double);
    int k = (int)(q * (n - 1) + 0.5);
    return v[k];
}

void engine_light_stats(const image_t *lit, const image_t *unlit, engine_light_stats_t *st)
{
    memset(st, 0, sizeof *st);
    assert(lit->w == unlit->w && lit->h == unlit->h);
    int np = lit->w * lit->h, differ = 0;
    double *ratio = rb_malloc(sizeof *ratio * (size_t)np), *lum = rb_malloc(sizeof *lum * (size_t)np);
    for (int i = 0; i < np; i++) {
        const float *a = lit->px + 3 * (size_t)i, *b = unlit->px + 3 * (size_t)i;
        int d = 0;
        for (int k = 0; k < 3; k++)
            d |= fabs(a[k] - b[k]) * 255 > 2.5;
        differ += d;
        double la = engine_lum(a), lb = engine_lum(b);
        lum[i] = la;
        if (lb >= ENGINE_DARK)
            ratio[st->pixels++] = la / lb;
    }
    st->differ = (double)differ / np;
    st->ratio_median = engine__quantile(ratio, st->pixels, 0.5);
    st->ratio_p99 = engine__quantile(ratio, st->pixels, 0.99);
    st->lum_p5 = engine__quantile(lum, np, 0.05);
    st->lum_p95 = engine__quantile(lum, np, 0.95);
    free(ratio);
    free(lum);
}

void engine_light_colour(const image_t *lit, const image_t *unlit, double rgb[3])
{
    assert(lit->w == unlit->w && lit->h == unlit->h);
    double sum[3] = {0, 0, 0};
    int cnt = 0;
    for (size_t i = 0; i < (size_t)lit->w * (size_t)lit->h; i++) {
        const float *a = lit->px + 3 * i, *b = unlit->px + 3 * i;
        if (b[0] < ENGINE_DARK || b[1] < ENGINE_DARK || b[2] < ENGINE_DARK)
            continue;
        for (int k = 0; k < 3; k++)
            sum[k] += a[k] / b[k];
        cnt++;
    }
    for (int k = 0; k < 3; k++)
        rgb[k] = cnt ? sum[k] / cnt : NAN;
}

/* ---- the oracle for a lit level ---------------------------------------------- */

/* lit's bytes into dir/name with, when zero_gb, every luxel's green and
 * blue zeroed (the 8-byte "QLIT" 1 header kept), or, when cut > 0, the
 * last cut bytes dropped. */
static int engine__lit_variant(const char *lit, const char *path, int zero_gb, size_t cut, char *why, size_t n)
{
    char *buf;
    size_t len;
    rb_err_t err = {{0}};
    if (fs_read_file(lit, ENGINE_MAX_BSP, &buf, &len, &err) < 0)
        return engine__fail(why, n, RB_EIO, "%s", err.msg);
    if (len < 8 || memcmp(buf, "QLIT", 4) != 0) {
        free(buf);
        return engine__fail(why, n, RB_EPARSE, "%s: not a QLIT file", lit);
    }
    if (zero_gb)
        for (size_t i = 8; i + 2 < len; i += 3)
            buf[i + 1] = buf[i + 2] = 0;
    len -= cut < len - 8 ? cut : 0;
    int rc = engine__write(path, buf, len, why, n);
    free(buf);
    return rc;
}

/* The largest difference between a and b's bytes (255 if the sizes differ). */
static int engine__max_diff(const image_t *a, const image_t *b)
{
    if (a->w != b->w || a->h != b->h)
        return 255;
    double m = 0;
    for (size_t i = 0; i < (size_t)a->w * (size_t)a->h * 3; i++)
        m = fmax(m, fabs(a->px[i] - b->px[i]));
    return (int)(m * 255 + 0.5);
}

/* Thresholds, against the numbers measured on E1M1 compiled by ericw-tools'
 * light (direct light only; its lights are all white), from the player
 * start, engine defaults above:
 *   (a) 99.6% of the pixels differ by more than 2/255 between the lit and
 *       the unlit shot (only the far void does not): need > 50%;
 *   (b) lit/unlit: median 0.44, 99th percentile 1.09, so p99/median =
 *       2.49 (the corridor's light pool against its walls; an evenly lit
 *       level gives 1); need > 1.5. The lit shot's luminance: p5 0.071,
 *       p95 0.318, a spread of 0.247 (unlit: 0, flat grey); need > 0.1;
 *   (c) the light's colour (mean lit/unlit per channel): 0.454 in all
 *       three with the .lit and without one; with green and blue zeroed
 *       red stays 0.454 and green and blue become 0.000, so red/green goes
 *       from 1.00 to infinity: need > 4x the plain .lit's, red within 5%
 *       of the plain .lit's, and without a .lit channels within 2%;
 *   (d) a .lit 3 bytes short: quakespasm prints "Outdated .lit file
 *       (maps/rbshot.lit should be N bytes, not N - 3)" and draws the
 *       LIGHTING lump's white light: the shot is the no-.lit one to the
 *       byte (max difference 0); need the warning and max difference <= 2. */
#define ENGINE_MIN_DIFFER 0.5
#define ENGINE_MIN_POOL 1.5
#define ENGINE_MIN_SPREAD 0.1
#define ENGINE_MIN_REDDER 4.0
#define ENGINE_GREY_TOL 0.02

int engine_check_lit_level(const char *lit_bsp, const char *lit_lit, const char *unlit_bsp, char *why, size_t n)
{
    char red[4200], bad[4200], w[1024];
    snprintf(red, sizeof red, "%s/engine-red.lit", test_tmpdir());
    snprintf(bad, sizeof bad, "%s/engine-short.lit", test_tmpdir());
    if (engine__lit_variant(lit_lit, red, 1, 0, why, n) < 0 || engine__lit_variant(lit_lit, bad, 0, 3, why, n) < 0)
        return -1;
    struct {
        const char *bsp, *lit, *what;
        image_t *im;
        char why[512];
    } s[5] = {
        {unlit_bsp, NULL, "unlit", NULL, ""},
        {lit_bsp, lit_lit, "lit + .lit", NULL, ""},
        {lit_bsp, NULL, "lit, no .lit", NULL, ""},
        {lit_bsp, red, "lit + red .lit", NULL, ""},
        {lit_bsp, bad, "lit + short .lit", NULL, ""},
    };
    int rc = 0;
    for (int i = 0; i < 5 && rc == 0; i++) {
        double t0 = engine__now();
        if (engine_shot(s[i].bsp, s[i].lit, NULL, &s[i].im, s[i].why, sizeof s[i].why) < 0)
            rc = engine__fail(why, n, -1, "shot %s: %s", s[i].what, s[i].why);
        else
            printf("engine: shot %-16s %.2f s%s%s\n", s[i].what, engine__now() - t0, s[i].why[0] ? ": " : "",
                   s[i].why);
        if (rc == 0 && i < 4 && s[i].why[0])
            rc = engine__fail(why, n, -1, "shot %s: the engine warned: %s", s[i].what, s[i].why);
    }
    if (rc == 0) {
        engine_light_stats_t st;
        engine_light_stats(s[1].im, s[0].im, &st);
        double cl[3], cw[3], cr[3];
        engine_light_colour(s[1].im, s[0].im, cl);
        engine_light_colour(s[2].im, s[0].im, cw);
        engine_light_colour(s[3].im, s[0].im, cr);
        double rg_l = cl[0] / cl[1], rg_r = cr[1] > 0 ? cr[0] / cr[1] : INFINITY;
        double grey = fmax(fabs(cw[0] - cw[1]), fabs(cw[2] - cw[1])) / fmax(cw[1], 1e-9);
        int md = engine__max_diff(s[4].im, s[2].im);
        printf("engine: (a) differ %.3f  (b) lit/unlit median %.3f p99 %.3f (x%.2f), luminance p5 %.3f p95 %.3f\n",
               st.differ, st.ratio_median, st.ratio_p99, st.ratio_p99 / st.ratio_median, st.lum_p5, st.lum_p95);
        printf("engine: (c) light rgb .lit %.3f %.3f %.3f, none %.3f %.3f %.3f, red %.3f %.3f %.3f; r/g %.2f -> %.2f\n",
               cl[0], cl[1], cl[2], cw[0], cw[1], cw[2], cr[0], cr[1], cr[2], rg_l, rg_r);
        printf("engine: (d) short .lit: max difference from no .lit %d/255\n", md);
        if (!(st.differ > ENGINE_MIN_DIFFER))
            snprintf(w, sizeof w, "(a) lit and unlit shots differ in %.1f%% of the pixels (need > %.0f%%)",
                     100 * st.differ, 100 * ENGINE_MIN_DIFFER);
        else if (!(st.ratio_p99 > ENGINE_MIN_POOL * st.ratio_median))
            snprintf(w, sizeof w, "(b) no light pool: lit/unlit p99 %.3f, median %.3f (need p99 > %.1f x median)",
                     st.ratio_p99, st.ratio_median, ENGINE_MIN_POOL);
        else if (!(st.lum_p95 - st.lum_p5 > ENGINE_MIN_SPREAD))
            snprintf(w, sizeof w, "(b) flat light: luminance p5 %.3f, p95 %.3f (need a spread > %.2f)", st.lum_p5,
                     st.lum_p95, ENGINE_MIN_SPREAD);
        else if (!(rg_r > ENGINE_MIN_REDDER * rg_l) || !(fabs(cr[0] - cl[0]) <= 0.05 * cl[0]))
            snprintf(w, sizeof w,
                     "(c) the .lit does not colour the light: red/green %.2f with green and blue zeroed, %.2f "
                     "without (need > %.0fx), red %.3f vs %.3f",
                     rg_r, rg_l, ENGINE_MIN_REDDER, cr[0], cl[0]);
        else if (!(grey <= ENGINE_GREY_TOL))
            snprintf(w, sizeof w, "(c) without a .lit the light is not grey: rgb %.3f %.3f %.3f", cw[0], cw[1], cw[2]);
        else if (!strstr(s[4].why, "Outdated .lit file"))
            snprintf(w, sizeof w, "(d) a .lit 3 bytes short: no \"Outdated .lit file\" warning (engine: '%s')",
                     s[4].why);
        else if (md > 2)
            snprintf(w, sizeof w, "(d) a .lit 3 bytes short is not ignored: %d/255 from the no-.lit shot", md);
        else
            w[0] = 0;
        if (w[0])
            rc = engine__fail(why, n, -1, "%s: %s", lit_bsp, w);
    }
    for (int i = 0; i < 5; i++)
        image_free(s[i].im);
    return rc;
}
