/*
 * test-cli.c - the radbake command line end to end: the inspect report on
 * the sample scenes, and bad input and bad usage (exit status and message).
 */
#include "test.h"

#include <string.h>

static int run(char **out, const char *fmt, const char *arg)
{
    char cmd[4096];
    char bin[1024];
    snprintf(bin, sizeof bin, "%s", test_bin("radbake"));
    char args[2048];
    snprintf(args, sizeof args, fmt, arg);
    snprintf(cmd, sizeof cmd, "%s %s", bin, args);
    return test_run(cmd, out);
}

static long json_int(const char *json, const char *key)
{
    char pat[128];
    snprintf(pat, sizeof pat, "\"%s\": ", key);
    const char *p = strstr(json, pat);
    ASSERT(p);
    return strtol(p + strlen(pat), NULL, 10);
}

TEST(cli_inspect_cornell_json)
{
    char *out = NULL;
    int rc = run(&out, "inspect %s --json", test_path("scenes/cornell/CornellBox-Original.obj"));
    ASSERT_EQ(rc, 0);
    /* The file has 18 face lines; two block faces repeat others (dropped)
     * and the non-planar left wall becomes two triangles: 17 polygons. */
    ASSERT_EQ(json_int(out, "input"), 18);
    ASSERT_EQ(json_int(out, "duplicates"), 2);
    ASSERT_EQ(json_int(out, "polygons"), 17);
    ASSERT(strstr(out, "\"leaves\": {"));
    ASSERT(strstr(out, "\"pvs\": {"));
    ASSERT(json_int(out, "empty") > 0);
    ASSERT(json_int(out, "solid") > 0); /* the insides of the two blocks */
    free(out);
}

TEST(cli_inspect_text_rooms)
{
    char *out = NULL;
    int rc = run(&out, "inspect %s --threads 2", test_path("scenes/rooms/rooms.obj"));
    ASSERT_EQ(rc, 0);
    ASSERT(strstr(out, "polygons"));
    ASSERT(strstr(out, "pvs"));
    ASSERT(strstr(out, "time"));
    free(out);
}

TEST(cli_bad_input_names_file_and_line)
{
    char path[1024];
    snprintf(path, sizeof path, "%s/bad.obj", test_tmpdir());
    FILE *f = fopen(path, "w");
    ASSERT(f);
    fprintf(f, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 7\n");
    fclose(f);
    char *out = NULL;
    int rc = run(&out, "inspect %s", path);
    ASSERT_EQ(rc, 1);
    ASSERT(strstr(out, "bad.obj:5:"));
    free(out);
    rc = run(&out, "inspect %s", "/nonexistent/scene.obj");
    ASSERT_EQ(rc, 1);
    ASSERT(strstr(out, "/nonexistent/scene.obj"));
    free(out);
}

TEST(cli_bad_usage_exit_2)
{
    char *out = NULL;
    ASSERT_EQ(run(&out, "inspect %s --bogus", test_path("scenes/cornell/CornellBox-Original.obj")), 2);
    ASSERT(strstr(out, "--bogus"));
    free(out);
    ASSERT_EQ(run(&out, "inspect %s --light 1,2,3", test_path("scenes/cornell/CornellBox-Original.obj")), 2);
    ASSERT(strstr(out, "--light"));
    free(out);
    ASSERT_EQ(run(&out, "inspect %s --threads 0", test_path("scenes/cornell/CornellBox-Original.obj")), 2);
    free(out);
    ASSERT_EQ(run(&out, "%s", "frobnicate"), 2);
    free(out);
    ASSERT_EQ(run(&out, "%s", "inspect"), 2);
    free(out);
}
