/*
 * test-engine.c - a real Quake engine (quakespasm, tests/engine.h) loads a
 * lit level and draws its light: ericw-tools' E1M1 (a stand-in until
 * `radbake light` writes its own; its test calls engine_check_lit_level
 * on radbake's output the same way) against the unlit compile; the
 * harness's failure paths (a garbage .bsp, a machine without the engine);
 * and the map copy's entity filter. The engine's tests are skipped, with
 * one line saying what is missing, where the engine is not installed
 * (make deps installs it).
 */
#include "engine.h"
#include "fixtures.h"
#include "test.h"

#include <string.h>

#define E1M1 "tests/data/bsp/E1M1-edited-ents."

/* 1 if the engine runs here; else prints the one skip line. */
static int engine_or_skip(void)
{
    char why[256];
    if (engine_available(why, sizeof why))
        return 1;
    fprintf(stderr, "skipped: %s\n", why);
    return 0;
}

TEST(engine_e1m1_ericw_light)
{
    if (!engine_or_skip())
        return;
    char lit_bsp[4096], lit_lit[4096], unlit_bsp[4096], why[1024];
    snprintf(lit_bsp, sizeof lit_bsp, "%s", test_path(E1M1 "ericw-direct.bsp"));
    snprintf(lit_lit, sizeof lit_lit, "%s", test_path(E1M1 "ericw-direct.lit"));
    snprintf(unlit_bsp, sizeof unlit_bsp, "%s", test_path(E1M1 "unlit.bsp"));
    int rc = engine_check_lit_level(lit_bsp, lit_lit, unlit_bsp, why, sizeof why);
    if (rc != 0)
        fprintf(stderr, "%s\n", why);
    ASSERT(rc == 0);
}

/* Not a level: the engine stops with its error (Sys_Error, exit 1), the
 * shot fails quickly with that line in why, and nothing is left behind. */
TEST(engine_garbage_bsp)
{
    if (!engine_or_skip())
        return;
    const char *bsp = fx_tmp_path("garbage.bsp");
    FILE *f = fopen(bsp, "wb");
    ASSERT(f);
    for (int i = 0; i < 4096; i++)
        fputc("this is not a level "[i % 20], f);
    ASSERT(fclose(f) == 0);
    image_t *im = (image_t *)1;
    char why[1024];
    double t0 = rb_now();
    int rc = engine_shot(bsp, NULL, NULL, &im, why, sizeof why);
    double dt = rb_now() - t0;
    printf("garbage .bsp: %d in %.2f s: %s\n", rc, dt, why);
    ASSERT(rc == RB_EPARSE);
    ASSERT(im == NULL);
    ASSERT(strstr(why, "garbage.bsp") && strstr(why, "exit status 1"));
    ASSERT(strstr(why, "QUAKE ERROR") && strstr(why, "unsupported version number"));
    ASSERT(dt < 10);
    /* A level that does not exist: no engine run at all. */
    rc = engine_shot(fx_tmp_path("nothing.bsp"), NULL, NULL, &im, why, sizeof why);
    ASSERT(rc == RB_EIO && im == NULL && strstr(why, "nothing.bsp"));
}

/* The timeout's kill path (RB_ENGINE_TIMEOUT: 0.3 s, where a shot takes
 * ~1.5 s): RB_ETIMEOUT, soon after, and no screenshot taken. */
TEST(engine_timeout_kills)
{
    if (!engine_or_skip())
        return;
    ASSERT(setenv("RB_ENGINE_TIMEOUT", "0.3", 1) == 0);
    char bsp[4096], why[1024];
    snprintf(bsp, sizeof bsp, "%s", test_path(E1M1 "unlit.bsp"));
    image_t *im = (image_t *)1;
    double t0 = rb_now();
    int rc = engine_shot(bsp, NULL, NULL, &im, why, sizeof why);
    double dt = rb_now() - t0;
    printf("timeout: %d in %.2f s: %s\n", rc, dt, why);
    ASSERT(rc == RB_ETIMEOUT && im == NULL && strstr(why, "killed"));
    ASSERT(dt < 5);
}

/* Without the programs on $PATH (quakespasm may still be in /usr/games):
 * not available, and why names what is missing. */
TEST(engine_unavailable_says_why)
{
    char why[256] = "";
    ASSERT(setenv("PATH", "/nonexistent", 1) == 0);
    ASSERT(engine_available(why, sizeof why) == 0);
    ASSERT(strstr(why, "not found"));
    ASSERT(strstr(why, "quakespasm") || strstr(why, "xvfb-run"));
}

TEST(engine_entity_filter)
{
    static const char ents[] =
        "{\n\"classname\" \"worldspawn\"\n\"wad\" \"a.wad\"\n}\n"
        "{ \"origin\" \"0 0 24\" \"classname\" \"info_player_start\" }\n"
        "{ \"classname\" \"monster_army\" \"origin\" \"1 2 3\" }\n"
        "{ \"classname\" \"light\" \"light\" \"300\" \"style\" \"32\" \"targetname\" \"t1\" }\n"
        "{ \"classname\" \"light_flame_large_yellow\" }\n"
        "{ \"model\" \"*3\" \"classname\" \"func_door\" \"message\" \"{ not a brace }\" }\n"
        "{ \"classname\" \"item_health\" }\n"
        "{ \"origin\" \"0 0 0\" }\n"
        "{ \"classname\" \"light_fluoro\" }\n";
    char out[sizeof ents + 1];
    long n = engine_filter_entities(ents, sizeof ents, out); /* with its NUL, as in a lump */
    ASSERT(n > 0 && (size_t)n == strlen(out));
    ASSERT(strstr(out, "\"worldspawn\"\n\"wad\" \"a.wad\"") && strstr(out, "info_player_start"));
    ASSERT(strstr(out, "\"style\" \"32\" \"targetname\" \"t1\"")); /* switchable lights kept whole */
    ASSERT(strstr(out, "\"{ not a brace }\"") && strstr(out, "light_fluoro"));
    ASSERT(!strstr(out, "monster") && !strstr(out, "flame") && !strstr(out, "item_") && !strstr(out, "\"0 0 0\""));
    int opens = 0;
    for (const char *p = out; *p; p++)
        opens += *p == '{' && (p == out || p[-1] == '\n');
    ASSERT_EQ(opens, 5);
    /* Not entities: refused. */
    ASSERT(engine_filter_entities("{ \"classname\" \"light\"", 21, out) == -1);
    ASSERT(engine_filter_entities("junk { }", 8, out) == -1);
    ASSERT(engine_filter_entities("{ \"a\" { } }", 11, out) == -1);
    ASSERT(engine_filter_entities("", 0, out) == 0 && out[0] == 0);
}
