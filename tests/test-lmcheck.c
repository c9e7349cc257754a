/*
 * test-lmcheck.c - the lightmap check's parts (tools/lmcheck.h) on files
 * written by hand: the viewer's lookup (barycentric -> vt -> bilinear,
 * v flipped, clamped at the image's edges) against texels picked by hand,
 * a bake that is not the scene's refused, the grid's margin and buried
 * points, the summary's arithmetic, and the chart's reading of a
 * lightmap in memory against the reading of the files a bake writes of
 * it. The end-to-end run on a real bake is in test-lmcheck-cli.c (it runs
 * build/radbake).
 */
#include "bsp.h"
#include "fixtures.h"
#include "image.h"
#include "lmcheck.h"
#include "test.h"
#include "trace.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

static void lmt_write(const char *path, const char *text)
{
    FILE *f = fopen(path, "w");
    ASSERT(f);
    fputs(text, f);
    ASSERT(fclose(f) == 0);
}

/* A bake directory: one unit quad at z = 0 whose vt are its x, y, and a
 * 2 x 2 atlas with the given texels (row 0 at the top). */
static const char *lmt_bake_dir(const float px[4][3])
{
    const char *dir = fx_tmp_path("bake");
    char path[4096];
    snprintf(path, sizeof path, "mkdir -p '%s'", dir);
    ASSERT(system(path) == 0);
    snprintf(path, sizeof path, "%s/scene.obj", dir);
    lmt_write(path, "# radbake lightmap bake: 1 polygons, atlas 2x2, luxel 0.5\nmtllib scene.mtl\n"
                    "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\n"
                    "usemtl m\nf 1/1/1 2/2/1 3/3/1 4/4/1\n");
    image_t *im = image_new(2, 2);
    for (int i = 0; i < 4; i++)
        memcpy(image_at(im, i % 2, i / 2), px[i], sizeof px[i]);
    snprintf(path, sizeof path, "%s/lightmap.hdr", dir);
    rb_err_t err = {{0}};
    ASSERT(image_write_hdr(im, path, &err) == 0);
    image_free(im);
    return dir;
}

TEST(lmcheck_lookup_viewer)
{
    /* Powers of two: exact in RGBE. Top-left, top-right, bottom-left,
     * bottom-right. */
    static const float px[4][3] = {{1, 0.5f, 0.25f}, {2, 2, 2}, {4, 4, 4}, {0.5f, 0.5f, 0.5f}};
    const char *dir = lmt_bake_dir(px);
    lmc_bake_t *bk = NULL;
    rb_err_t err = {{0}};
    ASSERT(lmc_bake_read(dir, &bk, &err) == 0);
    ASSERT(bk->nfaces == 1 && bk->n[0] == 4 && bk->luxel == 0.5 && bk->atlas->w == 2);
    /* The texels as read back (RGBE decodes to the middle of its step). */
    double T[4];
    for (int i = 0; i < 4; i++) {
        T[i] = image_at(bk->atlas, i % 2, i / 2)[0];
        ASSERT(fabs(T[i] / px[i][0] - 1) < 1.0 / 128);
    }
    vec3_t c;
    /* (0.25, 0.75): u W - 1/2 = 0, (1 - v) H - 1/2 = 0: the top-left texel
     * centre (v is up in OBJ, row 0 is the top of the image). */
    ASSERT(lmc_lookup(bk, 0, v3(0.25, 0.75, 0), &c) == 0);
    ASSERT(c.x == T[0] && c.y == image_at(bk->atlas, 0, 0)[1] && c.z == image_at(bk->atlas, 0, 0)[2]);
    ASSERT(lmc_lookup(bk, 0, v3(0.75, 0.25, 0), &c) == 0 && c.x == T[3]);
    /* The centre: the mean of the four. */
    ASSERT(lmc_lookup(bk, 0, v3(0.5, 0.5, 0), &c) == 0);
    ASSERT_NEAR(c.x, (T[0] + T[1] + T[2] + T[3]) / 4, 1e-6);
    /* Near the corner (0, 0): clamped to the bottom-left texel. */
    ASSERT(lmc_lookup(bk, 0, v3(0.05, 0.1, 0), &c) == 0 && c.x == T[2]);
    /* Halfway between the top texels, in the second fan triangle. */
    ASSERT(lmc_lookup(bk, 0, v3(0.5, 0.75, 0), &c) == 0);
    ASSERT_NEAR(c.x, (T[0] + T[1]) / 2, 1e-6);
    ASSERT(lmc_lookup(bk, 1, v3(0.5, 0.5, 0), &c) == RB_EINVAL);

    /* Matched against the scene it came from, and not another. */
    scene_t *s = scene_new();
    int m = scene_add_material(s, "m", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    fx_quad(s, v3(0, 0, 0), v3(1, 0, 0), v3(1, 1, 0), v3(0, 1, 0), m);
    ASSERT(scene_finish(s, &err) == 0);
    ASSERT(lmc_bake_match(bk, s, &err) == 0);
    scene_free(s);
    s = scene_new();
    m = scene_add_material(s, "m", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    fx_quad(s, v3(0, 0, 0), v3(1, 0, 0), v3(1, 1.5, 0), v3(0, 1, 0), m);
    ASSERT(scene_finish(s, &err) == 0);
    ASSERT(lmc_bake_match(bk, s, &err) == RB_EINVAL && strstr(err.msg, "corner 3"));
    fx_quad(s, v3(0, 0, 1), v3(1, 0, 1), v3(1, 1, 1), v3(0, 1, 1), m);
    ASSERT(lmc_bake_match(bk, s, &err) == RB_EINVAL && strstr(err.msg, "2 polygons"));
    scene_free(s);
    lmc_bake_free(bk);

    /* Broken files: file:line. */
    char path[4096];
    snprintf(path, sizeof path, "%s/scene.obj", dir);
    lmt_write(path, "v 0 0 0\nv 1 0 0\nv 1 1 0\nvt 0 0\nf 1/1 2/1 3/2\n");
    ASSERT(lmc_bake_read(dir, &bk, &err) == RB_EPARSE && strstr(err.msg, "scene.obj:5: index out of range"));
    lmt_write(path, "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\n");
    ASSERT(lmc_bake_read(dir, &bk, &err) == RB_EPARSE && strstr(err.msg, "scene.obj:4:"));
    ASSERT(bk == NULL);
    lmc_bake_free(NULL);
}

TEST(lmcheck_grid_margin_buried)
{
    /* A 2 x 2 floor and an open-bottom unit box standing on its middle. */
    scene_t *s = scene_new();
    int m = scene_add_material(s, "m", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    fx_quad(s, v3(-1, -1, 0), v3(1, -1, 0), v3(1, 1, 0), v3(-1, 1, 0), m);
    fx_box(s, v3(-0.5, -0.5, 0), v3(0.5, 0.5, 1), m, 0, 1 << 4); /* no bottom (axis z, low side) */
    rb_err_t err = {{0}};
    ASSERT(scene_finish(s, &err) == 0);
    bsp_t *b = bsp_build(s, NULL, &err);
    ASSERT(b);
    tracer_t *t = trace_new(s, b, TRACE_BSP, &err);
    ASSERT(t);
    int nf = lmc_face_count(s);
    ASSERT(nf == 6);
    int *fg = malloc((size_t)nf * sizeof *fg);
    for (int f = 0; f < nf; f++)
        fg[f] = f == 0 ? 0 : -1;
    lmc_point_t *p;
    int n;
    lmc_grid_stats_t st;
    /* 4 x 4 on the floor: the middle four under the box. */
    lmc_grid_opts_t go = {.grid = 4, .margin = 0};
    ASSERT(lmc_grid(s, t, fg, nf, &go, &p, &n, &st, &err) == 0);
    ASSERT(st.faces == 1 && st.tried == 16 && st.buried == 4 && st.outside == 0 && n == 12);
    for (int i = 0; i < n; i++)
        ASSERT(p[i].poly == 0 && p[i].group == 0 && p[i].x.z == 0 && (fabs(p[i].x.x) > 0.5 || fabs(p[i].x.y) > 0.5));
    free(p);
    /* The margin insets the grid: cell centres of [-0.9, 0.9]^2. */
    go.margin = 0.1;
    ASSERT(lmc_grid(s, t, fg, nf, &go, &p, &n, &st, &err) == 0);
    ASSERT(n == 12);
    for (int i = 0; i < n; i++)
        ASSERT(fabs(fabs(p[i].x.x) - 0.675) < 1e-9 || fabs(fabs(p[i].x.x) - 0.225) < 1e-9);
    free(p);
    /* Contact: the distance to the box's sides (the floor's own plane
     * and the box's top, far above, are not it); within 0.3, the eight
     * points beside the box's sides, not the four off its corners
     * (sqrt(0.125) from its vertical edges). */
    ASSERT_NEAR(lmc_contact_distance(s, 0, v3(0.75, 0.25, 0)), 0.25, 1e-12);
    ASSERT_NEAR(lmc_contact_distance(s, 0, v3(0.75, 0.75, 0)), sqrt(0.125), 1e-12);
    ASSERT_NEAR(lmc_contact_distance(s, 0, v3(0.5, 0.1, 0)), 0, 1e-12);
    go.margin = 0;
    go.contact = 0.3;
    ASSERT(lmc_grid(s, t, fg, nf, &go, &p, &n, &st, &err) == 0);
    ASSERT(n == 8 && st.far == 4 && st.buried == 4);
    for (int i = 0; i < n; i++)
        ASSERT(fabs(p[i].x.x) < 0.5 || fabs(p[i].x.y) < 0.5);
    free(p);
    /* The box's faces: nothing stands in front of its top, and in front
     * of a side only the floor (the neighbouring sides lie behind its
     * plane): of each side's 4 x 4, the row at z = 0.125. */
    for (int f = 0; f < nf; f++)
        fg[f] = f == 0 ? -1 : 0;
    ASSERT(lmc_grid(s, t, fg, nf, &go, &p, &n, &st, &err) == 0);
    ASSERT(n == 16 && st.far == 4 * 12 + 16);
    for (int i = 0; i < n; i++)
        ASSERT_NEAR(p[i].x.z, 0.125, 1e-9);
    free(p);
    go.contact = -1;
    ASSERT(lmc_grid(s, t, fg, nf, &go, &p, &n, &st, &err) == RB_EINVAL && strstr(err.msg, "contact"));
    go.contact = 0;
    go.grid = 0;
    ASSERT(lmc_grid(s, t, fg, nf, &go, &p, &n, &st, &err) == RB_EINVAL && strstr(err.msg, "grid"));
    free(fg);
    trace_free(t);
    bsp_free(b);
    scene_free(s);
}

TEST(lmcheck_summary)
{
    lmc_point_t p[4] = {{v3(0, 0, 0), 0, 0, 0}, {v3(0, 0, 0), 0, 0, 0}, {v3(0, 0, 0), 1, 1, 1}, {v3(0, 0, 0), 1, 1, 1}};
    vec3_t lm[4] = {v3(1.1, 1.1, 1.1), v3(0.97, 0.97, 0.97), v3(2, 2, 2), v3(1, 1, 1)};
    pt_result_t ref[4];
    memset(ref, 0, sizeof ref);
    ref[0].mean = ref[1].mean = ref[2].mean = v3(1, 1, 1);
    ref[0].se = v3(0.01, 0.01, 0.01);
    lmc_summary_t sum[2], all;
    lmc_summarize(p, 4, lm, ref, 2, sum, &all);
    ASSERT(sum[0].points == 2 && sum[0].black == 0);
    ASSERT_NEAR(sum[0].rms, sqrt((0.01 + 0.0009) / 2), 1e-9);
    ASSERT_NEAR(sum[0].mean, 0.035, 1e-9);
    ASSERT_NEAR(sum[0].within5, 0.5, 1e-12);
    ASSERT_NEAR(sum[0].ref_rse, 0.005, 1e-9);
    ASSERT(sum[0].worst[0] == 0 && sum[0].worst[1] == 1 && sum[0].worst[2] == -1);
    ASSERT(sum[1].points == 1 && sum[1].black == 1 && sum[1].worst[0] == 2);
    ASSERT(all.points == 3 && all.black == 1 && all.worst[0] == 2 && all.worst[1] == 0 && all.worst[2] == 1);
    ASSERT_NEAR(all.rms, sqrt((0.01 + 0.0009 + 1) / 3), 1e-9);
    ASSERT(isnan(lmc_rel_error(v3(1, 1, 1), v3(0, 0, 0))));
}

/* The chart's reading of a lightmap in memory (lmc_bake_from_lightmap) is
 * the reading of the files a bake writes of it (lmc_bake_read), at points
 * all over a room with a block: the same faces, corners and texels, the
 * UVs within what scene.obj's 8 digits keep. */
TEST(lmcheck_lightmap_in_memory_reads_as_its_files)
{
    scene_t *s = fx_furnace_scene(v3(0, 0, 0), v3(0.6, 0.5, 0.4));
    fx_box(s, v3(0.3, 0, 0.3), v3(0.6, 0.4, 0.5), 0, 0, 0);
    ASSERT_EQ(scene_add_light(s, v3(0.6, 2.5, 0.7), v3(3, 3, 3)), 0);
    bake_t *k = fx_bake(s, -2, 1, BAKE_READY);
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t ro = rad_opts_default();
    ro.threads = 2;
    ro.max_iterations = 30;
    bake_solve(k, st, &ro, NULL, NULL);
    rb_err_t err = {{0}};
    bake_out_opts_t oo = {.rad = &ro, .threads = 2, .lighting = BAKE_LIGHTING_PATCH, .width = 16, .height = 16};
    const char *dir = test_tmpdir();
    ASSERT_EQ(bake_write_dir(k, st, RAD_MAX_ITERATIONS, &oo, dir, &err), 0);
    lmc_bake_t *files = NULL;
    ASSERT_EQ(lmc_bake_read(dir, &files, &err), 0);
    /* the lightmap bake_write made: patch lighting, the bake's luxel */
    lightmap_opts_t lo = {.threads = 2};
    lightmap_t *lm = lightmap_build_opts(k->scene, k->bsp, k->patches, st->radiance, k->tracer, k->luxel_size, &lo, &err);
    ASSERT(lm);
    lmc_bake_t *mem = lmc_bake_from_lightmap(k->scene, lm, k->luxel_size);
    ASSERT_EQ(mem->nfaces, files->nfaces);
    ASSERT(mem->atlas->w == files->atlas->w && mem->atlas->h == files->atlas->h);
    fx_rng_t rng = {7};
    int tried = 0;
    for (int i = 0; i < 4000; i++) {
        int poly = (int)(fx_splitmix_unit(&rng) * k->scene->npolys);
        const scene_poly_t *sp = &k->scene->polys[poly];
        /* a random point of the polygon: a mix of its corners */
        vec3_t x = v3(0, 0, 0);
        double wsum = 0;
        for (int c = 0; c < sp->n; c++) {
            double w = fx_splitmix_unit(&rng);
            x = v3_add(x, v3_scale(k->scene->verts[sp->first + c], w));
            wsum += w;
        }
        x = v3_scale(x, 1 / wsum);
        vec3_t a, b;
        ASSERT_EQ(lmc_lookup(mem, poly, x, &a), 0);
        ASSERT_EQ(lmc_lookup(files, poly, x, &b), 0);
        /* RGBE keeps 8 bits of mantissa: within a step of the texels read */
        double ya = lmc_luminance(a), yb = lmc_luminance(b);
        ASSERT(fabs(ya - yb) <= 1.0 / 64 * fmax(ya, yb) + 1e-9);
        tried++;
    }
    ASSERT(tried == 4000);
    lmc_bake_free(mem);
    lmc_bake_free(files);
    lightmap_free(lm);
    rad_state_free(st);
    bake_free(k);
}
