/*
 * test-gltf-cli.c - scene.glb from `radbake bake` end to end: the Khronos
 * glTF validator's verdict on the Cornell box, the generated rooms and
 * E1M1; three.js in headless Chromium drawing it from the preview's camera
 * against preview.png; an MTL's map_Kd packed, embedded and read through
 * UV 0; --lightmap irradiance. The validator and the browser come from
 * `make deps` (tests/web/, Debian's nodejs and chromium); without them the
 * test says it skipped, in one line.
 */
#include "fixtures.h"
#include "vec.h"
#include "glbread.h"
#include "image.h"
#include "rb.h"
#include "test.h"

#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

static int bake(char **out, const char *scene, const char *outdir, const char *extra)
{
    char cmd[8192];
    snprintf(cmd, sizeof cmd, "%s bake '%s' -o '%s' --quiet %s", test_bin("radbake"), scene, outdir, extra);
    int rc = test_run(cmd, out);
    if (rc != 0)
        fprintf(stderr, "%s\n", *out);
    return rc;
}

/* 1 if node and the tests/web module `module` are here; else the skip line. */
static int node_or_skip(const char *module)
{
    char cmd[4096], *out = NULL;
    snprintf(cmd, sizeof cmd, "node --version >/dev/null 2>&1 && test -d '%s/node_modules/%s'", test_path("tests/web"),
             module);
    int ok = test_run(cmd, &out) == 0;
    free(out);
    if (!ok)
        fprintf(stderr, "skipped: needs node and tests/web/node_modules/%s (make deps installs them)\n", module);
    return ok;
}

/* The validator's counts for file; asserts it ran. */
static void validate(const char *file, int *errors, int *warnings, char **report)
{
    char cmd[8192];
    snprintf(cmd, sizeof cmd, "node '%s' '%s'", test_path("tests/web/validate.js"), file);
    ASSERT_EQ(test_run(cmd, report), 0);
    ASSERT(sscanf(*report, "errors %d warnings %d", errors, warnings) == 2);
}

static void validate_clean(const char *what, const char *file)
{
    int e = -1, w = -1;
    char *rep = NULL;
    validate(file, &e, &w, &rep);
    fprintf(stderr, "%s: %s", what, rep);
    ASSERT_EQ(e, 0);
    ASSERT_EQ(w, 0);
    free(rep);
}

TEST(gltf_cli_validator_cornell_rooms_e1m1)
{
    if (!node_or_skip("gltf-validator"))
        return;
    char dir[1024], glb[1100], *out = NULL;
    snprintf(dir, sizeof dir, "%s/cornell", test_tmpdir());
    ASSERT_EQ(bake(&out, test_path("scenes/cornell/CornellBox-Original.obj"), dir,
                   "--threshold 1e-2 --patch-size 0.3 --size 80x60"), 0);
    free(out);
    snprintf(glb, sizeof glb, "%s/scene.glb", dir);
    validate_clean("cornell", glb);

    snprintf(dir, sizeof dir, "%s/rooms", test_tmpdir());
    ASSERT_EQ(bake(&out, test_path("scenes/rooms/rooms.obj"), dir,
                   "--max-iterations 5 --patch-size 4 --luxel-size 1 --gather off --size 80x60 --light 4,2,4,50,50,50"),
              0);
    free(out);
    snprintf(glb, sizeof glb, "%s/scene.glb", dir);
    validate_clean("rooms", glb);

    /* E1M1 coarse (the validator reads the file, not the light): ~10 s */
    snprintf(dir, sizeof dir, "%s/e1m1", test_tmpdir());
    ASSERT_EQ(bake(&out, test_path("scenes/quake/E1M1-edited-ents.map"), dir,
                   "--patch-size 256 --luxel-size 32 --max-iterations 4 --gather off --size 80x60"), 0);
    free(out);
    snprintf(glb, sizeof glb, "%s/scene.glb", dir);
    validate_clean("e1m1", glb);
    /* a Quake level is Z-up: the root node turns it to glTF's Y-up */
    size_t len;
    char *bytes = fx_slurp(glb, &len), why[200];
    glb_t g;
    ASSERT_EQ(glb_open(&g, bytes, len, why, sizeof why), 0);
    const jv_t *rot = jv_get(jv_at(jv_get(g.json, "nodes"), 0), "rotation");
    ASSERT(rot && rot->n == 4);
    /* the unit quaternion (x, y, z, w) applied to Quake's up, +Z, and to
     * its north, +Y: v' = v + 2w (q x v) + 2 q x (q x v) */
    vec3_t q = v3(jv_num(jv_at(rot, 0)), jv_num(jv_at(rot, 1)), jv_num(jv_at(rot, 2)));
    double qw = jv_num(jv_at(rot, 3));
    ASSERT_NEAR(v3_dot(q, q) + qw * qw, 1, 1e-12);
    vec3_t up = v3(0, 0, 1), north = v3(0, 1, 0);
    vec3_t t = v3_scale(v3_cross(q, up), 2), up2 = v3_add(up, v3_add(v3_scale(t, qw), v3_cross(q, t)));
    t = v3_scale(v3_cross(q, north), 2);
    vec3_t north2 = v3_add(north, v3_add(v3_scale(t, qw), v3_cross(q, t)));
    ASSERT(v3_dist(up2, v3(0, 1, 0)) < 1e-12);     /* up is glTF's up */
    ASSERT(v3_dist(north2, v3(0, 0, -1)) < 1e-12); /* x kept, so (x, y, z) -> (x, z, -y): a turn, no mirror */
    glb_close(&g);
    free(bytes);
    /* E1M1 compiled: the light step's bake writes one too (the level's faces, their texinfo's UVs) */
    char bsp[1100];
    snprintf(dir, sizeof dir, "%s/e1m1-bsp", test_tmpdir());
    snprintf(bsp, sizeof bsp, "%s/e1m1.bsp", test_tmpdir());
    char cp[4096];
    snprintf(cp, sizeof cp, "cp '%s' '%s'", test_path("tests/data/bsp/E1M1-edited-ents.unlit.bsp"), bsp);
    ASSERT_EQ(test_run(cp, &out), 0);
    free(out);
    ASSERT_EQ(bake(&out, bsp, dir, "--patch-size 256 --max-iterations 2 --gather off"), 0);
    free(out);
    snprintf(glb, sizeof glb, "%s/scene.glb", dir);
    validate_clean("e1m1.bsp", glb);
}

/* A corrupt file is what the validator is for: the test would be worth
 * nothing if it said 0 errors to anything. */
TEST(gltf_cli_validator_finds_a_broken_file)
{
    if (!node_or_skip("gltf-validator"))
        return;
    char dir[1024], glb[1100], *out = NULL;
    snprintf(dir, sizeof dir, "%s/cornell", test_tmpdir());
    ASSERT_EQ(bake(&out, test_path("scenes/cornell/CornellBox-Original.obj"), dir,
                   "--threshold 1e-1 --patch-size 0.3 --size 40x30"), 0);
    free(out);
    snprintf(glb, sizeof glb, "%s/scene.glb", dir);
    size_t len;
    char *bytes = fx_slurp(glb, &len);
    /* the first accessor's declared count, one too many: it then reads past its view */
    char *c = strstr(bytes + 20, "\"count\":"); /* the JSON chunk, after the header's NUL bytes */
    ASSERT(c);
    c += 8;
    while (*c >= '0' && *c <= '9')
        c++;
    c[-1] = c[-1] == '9' ? '8' : (char)(c[-1] + 1);
    FILE *f = fopen(glb, "wb");
    ASSERT(f && fwrite(bytes, 1, len, f) == len && fclose(f) == 0);
    free(bytes);
    int e = 0, w = 0;
    char *rep = NULL;
    validate(glb, &e, &w, &rep);
    ASSERT(e > 0);
    free(rep);
}

/* An MTL naming a PNG by map_Kd: `radbake bake` packs it into the job, and
 * scene.glb embeds those very bytes as the material's base colour, read
 * through UV 0 (the OBJ's vt). --lightmap irradiance: lightmap.png is the
 * file's second image, and the emissive one the radiance, as without it. */
TEST(gltf_cli_texture_and_lightmap_kinds)
{
    const char *dir = test_tmpdir();
    char p[2048];
    snprintf(p, sizeof p, "%s/box.obj", dir);
    FILE *f = fopen(p, "w");
    ASSERT(f);
    fputs("mtllib box.mtl\n"
          "v 0 0 0\nv 2 0 0\nv 2 0 2\nv 0 0 2\nv 0 2 0\nv 2 2 0\nv 2 2 2\nv 0 2 2\n"
          "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
          "usemtl floor\nf 1/1 4/4 3/3 2/2\n"
          "usemtl wall\nf 1/1 2/2 6/3 5/4\nf 1/1 5/2 8/3 4/4\n"
          "usemtl lamp\nf 5 6 7 8\n",
          f);
    ASSERT(fclose(f) == 0);
    snprintf(p, sizeof p, "%s/box.mtl", dir);
    f = fopen(p, "w");
    ASSERT(f);
    fputs("newmtl floor\nKd 0.6 0.6 0.6\nmap_Kd -bm 1 tiles.png\n"
          "newmtl wall\nKd 0.5 0.2 0.2\nmap_Kd missing.png\n"
          "newmtl lamp\nKd 0 0 0\nKe 4 4 4\n",
          f);
    ASSERT(fclose(f) == 0);
    image_t *tex = image_new(8, 8);
    for (int i = 0; i < 64 * 3; i++)
        tex->px[i] = (float)(i % 7) / 7;
    snprintf(p, sizeof p, "%s/tiles.png", dir);
    rb_err_t err = {{0}};
    ASSERT_EQ(image_write_png(tex, p, 0, &err), 0);
    image_free(tex);
    size_t tl;
    char *tpng = fx_slurp(p, &tl);

    char obj[1024], out1[1024], out2[1024], *out = NULL;
    snprintf(obj, sizeof obj, "%s/box.obj", dir);
    snprintf(out1, sizeof out1, "%s/rad", dir);
    snprintf(out2, sizeof out2, "%s/irr", dir);
    ASSERT_EQ(bake(&out, obj, out1, "--patch-size 0.5 --threshold 1e-2 --size 40x30"), 0);
    free(out);
    ASSERT_EQ(bake(&out, obj, out2, "--patch-size 0.5 --threshold 1e-2 --size 40x30 --lightmap irradiance"), 0);
    free(out);
    for (int run = 0; run < 2; run++) {
        const char *o = run ? out2 : out1;
        size_t len, pl;
        snprintf(p, sizeof p, "%s/scene.glb", o);
        char *bytes = fx_slurp(p, &len), why[200];
        snprintf(p, sizeof p, "%s/lightmap.png", o);
        char *lpng = fx_slurp(p, &pl);
        glb_t g;
        ASSERT_EQ(glb_open(&g, bytes, len, why, sizeof why), 0);
        ASSERT_EQ(jv_get(g.json, "images")->n, 3); /* radiance, irradiance, tiles.png (missing.png left out) */
        size_t il;
        const char *mime;
        const uint8_t *im = glb_image(&g, run ? 1 : 0, &il, &mime);
        ASSERT(im && il == pl && !memcmp(im, lpng, pl)); /* lightmap.png is what --lightmap says */
        im = glb_image(&g, 2, &il, &mime);
        ASSERT(im && il == tl && !memcmp(im, tpng, tl) && !strcmp(mime, "image/png"));
        const jv_t *mats = jv_get(g.json, "materials");
        int textured = 0;
        for (int m = 0; m < mats->n; m++) {
            const jv_t *M = jv_at(mats, m);
            const jv_t *bt = jv_get(jv_get(M, "pbrMetallicRoughness"), "baseColorTexture");
            const char *name = jv_get(M, "name")->str;
            ASSERT(!bt == !!strcmp(name, "floor"));
            if (bt) {
                ASSERT_EQ(jv_int(jv_get(bt, "texCoord")), 0);
                ASSERT_EQ(jv_int(jv_get(jv_at(jv_get(g.json, "textures"), jv_int(jv_get(bt, "index"))), "source")),
                          2);
                textured++;
            }
            const jv_t *irr = jv_get(jv_get(jv_get(M, "extras"), "radbake"), "irradiance");
            ASSERT(irr && jv_int(jv_get(irr, "texCoord")) == 1);
            ASSERT_EQ(jv_int(jv_get(jv_at(jv_get(g.json, "textures"), jv_int(jv_get(irr, "index"))), "source")), 1);
        }
        ASSERT_EQ(textured, 1);
        glb_close(&g);
        free(bytes);
        free(lpng);
    }
    /* The lamp (Kd 0): its radiance is its Ke whatever arrives, but light
     * does arrive (from the floor and walls): the irradiance is not black
     * there, where radiance / Kd could say nothing. The lightmaps' HDR
     * files: radiance reads Ke = 4 on the lamp's chart. */
    snprintf(p, sizeof p, "%s/lightmap.hdr", out1);
    image_t *rad = image_read_hdr(p, &err);
    snprintf(p, sizeof p, "%s/lightmap.hdr", out2);
    image_t *irr = image_read_hdr(p, &err);
    ASSERT(rad && irr && rad->w == irr->w && rad->h == irr->h);
    long lamp = 0, lit = 0;
    for (int i = 0; i < rad->w * rad->h; i++)
        if (fabs(rad->px[3 * i] - 4) < 0.05 && fabs(rad->px[3 * i + 2] - 4) < 0.05) {
            lamp++;
            lit += irr->px[3 * i] > 0.01;
        }
    ASSERT(lamp > 10 && lit > lamp / 2);
    image_free(rad);
    image_free(irr);
    free(tpng);
}

/* three.js loads scene.glb in headless Chromium and draws it from the
 * preview's camera, the lightmap unlit through UV 1 with its bytes passed
 * to the screen as they are; the picture must match preview.png.
 *
 * The bound, 0.5 levels (of 255) of mean absolute difference per pixel
 * and channel. Both pictures show the same tone curve's bytes of the same
 * atlas from the same camera and differ in two ways only: preview.png
 * samples the linear atlas bilinearly per ray and then tone maps, the
 * browser filters the tone-mapped 8-bit PNG (the curve is concave: a level
 * or two apart where neighbouring texels differ, at shadow edges, and
 * nothing on smooth light); and the rasteriser decides silhouette pixels
 * (a box against the wall behind) by coverage of the pixel centre in
 * float, the preview's ray in double, so a few of them go the other way at
 * full contrast. Measured here: 0.085 levels, 0.03% of samples more than
 * 16 levels apart. What the bound must catch is a picture that is not the
 * bake seen from that camera: moving the camera by three quarters of a
 * pixel gives 0.7 levels, a field of view 2% wider 2.9, the lightmap
 * read with V flipped 19.5, and decoded as sRGB (three.js's default for an
 * emissive map) 24. 0.5 sits between, six times above what filtering
 * gives. (The Cornell box has no vt: its TEXCOORD_0 is the lightmap's
 * too, so which UV set is read is test-gltf.c's round trip to check.) */
TEST(gltf_cli_three_js_in_chromium_matches_the_preview)
{
    if (!node_or_skip("three"))
        return;
    char *out = NULL;
    if (test_run("command -v chromium >/dev/null 2>&1", &out) != 0) {
        free(out);
        fprintf(stderr, "skipped: needs chromium (apt-get install chromium; make deps)\n");
        return;
    }
    free(out);
    const char *cam = "0,1,3.4,0,1,0,50", *size = "320x240";
    char dir[1024], args[512], cmd[8192];
    snprintf(dir, sizeof dir, "%s/cornell", test_tmpdir());
    snprintf(args, sizeof args, "--threshold 1e-2 --size %s --camera %s", size, cam);
    ASSERT_EQ(bake(&out, test_path("scenes/cornell/CornellBox-Original.obj"), dir, args), 0);
    free(out);
    snprintf(cmd, sizeof cmd, "node '%s' '%s/scene.glb' '%s/shot.png' %s %s", test_path("tests/web/render.js"), dir,
             dir, size, cam);
    int rc = test_run(cmd, &out);
    if (rc != 0)
        fprintf(stderr, "%s\n", out);
    ASSERT_EQ(rc, 0);
    free(out);
    rb_err_t err = {{0}};
    char p[1100];
    snprintf(p, sizeof p, "%s/shot.png", dir);
    image_t *shot = image_read_png(p, &err);
    snprintf(p, sizeof p, "%s/preview.png", dir);
    image_t *prev = image_read_png(p, &err);
    ASSERT(shot && prev);
    ASSERT(shot->w == prev->w && shot->h == prev->h);
    double sum = 0, lit = 0;
    long far = 0;
    size_t n = (size_t)shot->w * (size_t)shot->h * 3;
    for (size_t i = 0; i < n; i++) {
        double d = fabs(shot->px[i] - prev->px[i]) * 255;
        sum += d;
        far += d > 16;
        lit += prev->px[i];
    }
    double mad = sum / (double)n;
    fprintf(stderr, "three.js vs preview.png: mean absolute difference %.3f levels, %.2f%% of samples > 16 levels\n",
            mad, 100.0 * (double)far / (double)n);
    ASSERT(lit / (double)n > 0.1); /* a picture, not two black frames */
    ASSERT(mad < 0.5);
    image_free(shot);
    image_free(prev);
}
