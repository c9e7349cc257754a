/*
 * test-lmcheck-cli.c - radbake-lmcheck end to end on a real bake: the
 * furnace (every point reads e / (1 - rho), in the lightmap as in the path
 * tracer) baked by build/radbake at small settings, then checked: ~0
 * error, the output's lines and CSV; and what a wrong scene, a missing
 * directory and bad usage do. In SERVICE_TEST_SRC: it runs build/radbake.
 */
#include "fixtures.h"
#include "test.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

/* s as OBJ + MTL at dir/name.obj (polygons as they are, materials by name). */
static void lmct_write_obj(const scene_t *s, const char *dir, const char *name)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/%s.mtl", dir, name);
    FILE *f = fopen(path, "w");
    ASSERT(f);
    for (int i = 0; i < s->nmats; i++)
        fprintf(f, "newmtl %s\nKd %.17g %.17g %.17g\nKe %.17g %.17g %.17g\n", s->mats[i].name, s->mats[i].kd.x,
                s->mats[i].kd.y, s->mats[i].kd.z, s->mats[i].ke.x, s->mats[i].ke.y, s->mats[i].ke.z);
    ASSERT(fclose(f) == 0);
    snprintf(path, sizeof path, "%s/%s.obj", dir, name);
    f = fopen(path, "w");
    ASSERT(f);
    fprintf(f, "mtllib %s.mtl\n", name);
    for (int i = 0; i < s->nverts; i++)
        fprintf(f, "v %.17g %.17g %.17g\n", s->verts[i].x, s->verts[i].y, s->verts[i].z);
    for (int i = 0; i < s->npolys; i++) {
        fprintf(f, "usemtl %s\nf", s->mats[s->polys[i].material].name);
        for (int k = 0; k < s->polys[i].n; k++)
            fprintf(f, " %d", s->polys[i].first + k + 1);
        fputc('\n', f);
    }
    ASSERT(fclose(f) == 0);
}

TEST(lmcheck_cli_furnace)
{
    const char *tmp = test_tmpdir();
    scene_t *s = fx_furnace_scene(v3(0.5, 0.25, 0.1), v3(0.5, 0.5, 0.5)); /* L = 1, 0.5, 0.2 */
    lmct_write_obj(s, tmp, "furnace");
    scene_free(s);
    char cmd[8192], *out = NULL;
    snprintf(cmd, sizeof cmd,
             "%s bake '%s/furnace.obj' -o '%s/bake' --quiet --threshold 1e-5 --patch-size 0.5 --size 64x48 "
             "--workers 1 --threads 2",
             test_bin("radbake"), tmp, tmp);
    int rc = test_run(cmd, &out);
    if (rc != 0)
        fprintf(stderr, "%s\n", out ? out : "");
    ASSERT(rc == 0);
    free(out);

    snprintf(cmd, sizeof cmd,
             "%s '%s/bake' '%s/furnace.obj' --grid 4 --samples 2048 --threads 2 --csv '%s/lm.csv' "
             "--points-out '%s/pts.txt'",
             test_bin("radbake-lmcheck"), tmp, tmp, tmp, tmp);
    rc = test_run(cmd, &out);
    printf("%s", out ? out : "");
    ASSERT(rc == 0);
    /* 12 faces (the room's 6, the box's 6) x 16 points, none buried (the
     * box floats). */
    int n = -1, faces = -1;
    const char *l = strstr(out, " against ");
    ASSERT(l && (l = strstr(l, ": ")) && sscanf(l + 2, "%d points on %d faces", &n, &faces) == 2);
    ASSERT(faces == 12 && n == 12 * 16);
    ASSERT(strstr(out, "reference: 2048 samples per point"));
    ASSERT(strstr(out, "\ngroup ") && strstr(out, "\nall ") && strstr(out, "worst points:"));
    /* The "all" row: points, black, rms, mean, within5, ref_rse. */
    const char *all = strstr(out, "\nall ");
    int pts, black;
    double rms, mean, w5, rse;
    ASSERT(sscanf(all + 5, "%d %d %lf%% %lf%% %lf%% %lf%%", &pts, &black, &rms, &mean, &w5, &rse) == 6);
    printf("furnace: rms %.2f%%, mean %+.2f%%, within 5%% %.1f%%, reference noise %.2f%%\n", rms, mean, w5, rse);
    ASSERT(pts == n && black == 0);
    ASSERT(rse < 2.5);
    ASSERT(rms < 2 * rse + 0.5); /* the lightmap is exact to RGBE's 1/256; the rest is the reference's noise */
    ASSERT(fabs(mean) < 1);
    ASSERT(w5 > 95);
    free(out);

    /* The CSV: a header and one row per point, each error small. */
    char path[4096], line[2048];
    snprintf(path, sizeof path, "%s/lm.csv", tmp);
    FILE *f = fopen(path, "r");
    ASSERT(f);
    ASSERT(fgets(line, sizeof line, f));
    ASSERT(!strcmp(line, "point,group,face,poly,x,y,z,lm_r,lm_g,lm_b,ref_r,ref_g,ref_b,se_r,se_g,se_b,rel\n"));
    int rows = 0;
    while (fgets(line, sizeof line, f)) {
        const char *last = strrchr(line, ',');
        ASSERT(last && fabs(atof(last + 1)) < 0.1);
        rows++;
    }
    fclose(f);
    ASSERT(rows == n);
    /* The points file feeds radbake-pathtrace --points. */
    snprintf(cmd, sizeof cmd, "%s '%s/furnace.obj' --points '%s/pts.txt' --samples 16 --threads 2",
             test_bin("radbake-pathtrace"), tmp, tmp);
    out = NULL;
    ASSERT(test_run(cmd, &out) == 0 && strstr(out, "192 points, 16 samples"));
    free(out);

    /* Another scene's bake, a missing directory, an unknown material: 1. */
    snprintf(cmd, sizeof cmd, "%s '%s/bake' '%s' --samples 16", test_bin("radbake-lmcheck"), tmp, test_path(FX_CORNELL));
    out = NULL;
    ASSERT(test_run(cmd, &out) == 1 && strstr(out, "not this scene's bake"));
    free(out);
    snprintf(cmd, sizeof cmd, "%s '%s/nothing' '%s/furnace.obj'", test_bin("radbake-lmcheck"), tmp, tmp);
    out = NULL;
    ASSERT(test_run(cmd, &out) == 1 && strstr(out, "scene.obj"));
    free(out);
    snprintf(cmd, sizeof cmd, "%s '%s/bake' '%s/furnace.obj' --material nosuch", test_bin("radbake-lmcheck"), tmp, tmp);
    out = NULL;
    ASSERT(test_run(cmd, &out) == 1 && strstr(out, "nosuch"));
    free(out);
    /* Bad usage: 2. */
    snprintf(cmd, sizeof cmd, "%s '%s/bake'", test_bin("radbake-lmcheck"), tmp);
    ASSERT(test_run(cmd, NULL) == 2);
    snprintf(cmd, sizeof cmd, "%s '%s/bake' '%s/furnace.obj' --grid 0", test_bin("radbake-lmcheck"), tmp, tmp);
    ASSERT(test_run(cmd, NULL) == 2);
    snprintf(cmd, sizeof cmd, "%s '%s/bake' '%s/furnace.obj' --facing 0,0,0", test_bin("radbake-lmcheck"), tmp, tmp);
    ASSERT(test_run(cmd, NULL) == 2);
}

/* The RMS column of radbake-lmcheck's summary row for group, as a
 * fraction (e.g. "2.90%" -> 0.029), or NAN. */
static double lmct_rms(const char *out, const char *group)
{
    char pat[64];
    snprintf(pat, sizeof pat, "\n%s ", group);
    const char *p = strstr(out, pat);
    if (!p)
        return NAN;
    int points, black;
    double rms;
    char name[64];
    if (sscanf(p + 1, "%63s %d %d %lf%%", name, &points, &black, &rms) != 4)
        return NAN;
    return rms / 100;
}

/* The Cornell box at default settings, read the way a viewer reads it
 * (scene.obj's UVs into lightmap.hdr, bilinear) against the path tracer
 * at 1,000 points of its floor and back wall: within 3% RMS (issue 11's
 * target; the patch lightmap of before was 15%). The reference's own
 * noise at 16,384 samples is about 0.7% (printed). Then the same bake's
 * contact shadows (below). */
TEST(lmcheck_cornell_luxels_within_3_percent)
{
    const char *tmp = test_tmpdir();
    char cmd[8192], *out = NULL;
    snprintf(cmd, sizeof cmd, "%s bake '%s' -o '%s/cb' --quiet --size 64x48", test_bin("radbake"),
             test_path(FX_CORNELL), tmp);
    int rc = test_run(cmd, &out);
    if (rc != 0)
        fprintf(stderr, "%s\n", out ? out : "");
    ASSERT(rc == 0);
    free(out);
    snprintf(cmd, sizeof cmd, "%s '%s/cb' '%s' --material floor --material backWall --samples 16384 --threads 2",
             test_bin("radbake-lmcheck"), tmp, test_path(FX_CORNELL));
    rc = test_run(cmd, &out);
    if (rc != 0)
        fprintf(stderr, "%s\n", out ? out : "");
    ASSERT(rc == 0);
    double all = lmct_rms(out, "all"), floor_ = lmct_rms(out, "floor"), wall = lmct_rms(out, "backWall");
    fprintf(stderr, "Cornell lightmap vs path tracer: all %.2f%%, floor %.2f%%, back wall %.2f%% RMS\n",
            100 * all, 100 * floor_, 100 * wall);
    ASSERT(all < 0.03);
    ASSERT(wall < 0.025);
    free(out);

    /* The contact shadows: the floor within four luxels (0.07; the
     * default luxel is 0.0174) of another surface standing on it, the
     * boxes' feet and the walls, on a grid fine enough to put about 1,600
     * points there. Within 10% RMS (issue 11's target; 5.7% measured; the
     * patch lightmap of before read them up to 2.5x too bright). The
     * reference's noise at 4,096 samples is about 2%, well inside it. */
    snprintf(cmd, sizeof cmd,
             "%s '%s/cb' '%s' --material floor --grid 96 --contact 0.07 --samples 4096 --threads 2",
             test_bin("radbake-lmcheck"), tmp, test_path(FX_CORNELL));
    out = NULL;
    rc = test_run(cmd, &out);
    if (rc != 0)
        fprintf(stderr, "%s\n", out ? out : "");
    ASSERT(rc == 0);
    int pts = 0;
    const char *row = strstr(out, "\nfloor ");
    ASSERT(row && sscanf(row + 7, "%d", &pts) == 1);
    double contact = lmct_rms(out, "floor");
    fprintf(stderr, "Cornell contact shadows (floor within 0.07 of a box or wall, %d points): %.2f%% RMS\n", pts,
            100 * contact);
    ASSERT(strstr(out, "contact: only the points within 0.07"));
    ASSERT(pts > 1000);
    ASSERT(contact < 0.10);
    free(out);
}
