/*
 * test-gltf.c - scene.glb (common/gltf.c) read back by the tests' own
 * reader (glbread.h, written from the glTF specification): the container
 * and its alignment, the positions, both UV sets and the lightmap equal to
 * the bake's, min/max, the index type; texture coordinates from OBJ vt
 * and from a .map's projection against Quake's rule worked by hand; the
 * irradiance atlas against the furnace's closed form.
 */
#include "test.h"

#include "fixtures.h"
#include "glbread.h"

#include "bake.h"
#include "bspfile.h"
#include "job.h"
#include "qlight.h"
#include "gltf.h"
#include "image.h"
#include "luxel.h"
#include "mapscene.h"
#include "obj.h"

#include <string.h>

/* ---- helpers ------------------------------------------------------------------ */

/* PNG bytes of im (malloc'd). */
static char *png_bytes(const image_t *im, size_t *len)
{
    char *buf = NULL;
    FILE *f = open_memstream(&buf, len);
    ASSERT(f);
    rb_err_t err = {{0}};
    ASSERT_EQ(image_write_png_stream(im, f, 0, "test.png", &err), 0);
    ASSERT(fclose(f) == 0);
    return buf;
}

/* The GLB of s and lm (the lightmap's PNG embedded), malloc'd. */
static char *glb_of(const scene_t *s, const lightmap_t *lm, const gltf_opts_t *extra, size_t *len, char **png,
                    size_t *png_len)
{
    *png = png_bytes(lm->atlas, png_len);
    gltf_opts_t o = extra ? *extra : (gltf_opts_t){0};
    o.radiance_png = *png;
    o.radiance_len = *png_len;
    char *buf = NULL;
    FILE *f = open_memstream(&buf, len);
    ASSERT(f);
    rb_err_t err = {{0}};
    int rc = gltf_write_stream(s, lm, &o, f, &err);
    if (rc)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT_EQ(rc, 0);
    ASSERT(fclose(f) == 0);
    return buf;
}

static double *attr(const glb_t *g, const jv_t *prim, const char *name, int *count, int *nc)
{
    int ct;
    double *v = glb_accessor(g, jv_int(jv_get(jv_get(prim, "attributes"), name)), count, nc, &ct);
    ASSERT(v);
    ASSERT_EQ(ct, 5126);
    return v;
}

/* Every accessor's declared min/max are its data's, and every buffer view
 * starts on a 4-byte boundary (the specification's layout). */
static void check_layout(const glb_t *g)
{
    const jv_t *views = jv_get(g->json, "bufferViews"), *accs = jv_get(g->json, "accessors");
    ASSERT(views && accs);
    for (int i = 0; i < views->n; i++)
        ASSERT_EQ((long long)jv_num(jv_get(jv_at(views, i), "byteOffset")) % 4, 0);
    for (int i = 0; i < accs->n; i++) {
        int n, nc, ct;
        double *v = glb_accessor(g, i, &n, &nc, &ct);
        ASSERT(v && n > 0);
        const jv_t *mn = jv_get(jv_at(accs, i), "min"), *mx = jv_get(jv_at(accs, i), "max");
        ASSERT(mn && mx && mn->n == nc && mx->n == nc);
        for (int c = 0; c < nc; c++) {
            double lo = INFINITY, hi = -INFINITY;
            for (int e = 0; e < n; e++)
                lo = fmin(lo, v[e * nc + c]), hi = fmax(hi, v[e * nc + c]);
            /* the declared values read back as the very floats */
            ASSERT((float)jv_num(jv_at(mn, c)) == (float)lo);
            ASSERT((float)jv_num(jv_at(mx, c)) == (float)hi);
        }
        free(v);
    }
}

/* ---- the round trip ------------------------------------------------------------ */

/* Two materials, vt and vn, a non-convex face the loader splits (its
 * pieces must keep their points' vt) and a face without vt. */
static const char *obj_text =
    "mtllib x.mtl\n"
    "v 0 0 0\nv 4 0 0\nv 4 0 4\nv 2 0 2\nv 0 0 4\n"           /* floor, an arrow: non-convex */
    "v 0 0 0\nv 0 3 0\nv 4 3 0\nv 4 0 0\n"                    /* back wall, facing +z */
    "v 0 0 4\nv 0 3 4\nv 0 3 0\n"                             /* a triangle, no vt */
    "vt 0 0\nvt 1 0\nvt 1 1\nvt 0.5 0.5\nvt 0 1\n"
    "vt 0.25 0.125\nvt 0.25 0.875\nvt 0.75 0.875\nvt 0.75 0.125\n"
    "vn 0 1 0\nvn 0 0 1\n"
    "f 1/1/1 5/5/1 4/4/1 3/3/1 2/2/1\n"
    "usemtl red\n"
    "f 6/6/2 9/9/2 8/8/2 7/7/2\n"
    "f 10 11 12\n";

TEST(gltf_round_trip_positions_uvs_and_lightmap)
{
    rb_err_t err = {{0}};
    scene_t *s = scene_new();
    ASSERT_EQ(obj_load_mem(s, obj_text, strlen(obj_text), "x.obj", NULL, &err), 0);
    int red = scene_add_material(s, "red", v3(0.8, 0.1, 0.1), v3(0, 0, 0));
    ASSERT(red >= 0);
    /* The loader without files gives the default material to every face;
     * make the wall red, as its usemtl says, by hand. */
    for (int i = 0; i < s->npolys; i++)
        if (s->polys[i].src_line == 27)
            s->polys[i].material = red;
    ASSERT(s->texcoords && s->npolys >= 4); /* the arrow split into at least two pieces */
    fx_lmbake_t k;
    fx_lmbake_open(&k, s, 0.5);
    for (int i = 0; i < k.ps->n; i++) /* any radiance field: it is the lightmap's pixels that must come back */
        k.rad[i] = v3(0.1 + 0.01 * (i % 17), 0.5, 1.0 / (1 + i % 5));
    k.lm = lightmap_build(k.s, k.b, k.ps, k.rad, k.tr, 0.25, &err);
    ASSERT(k.lm);
    size_t len, png_len;
    char *png;
    char *bytes = glb_of(k.s, k.lm, NULL, &len, &png, &png_len);
    glb_t g;
    char why[200];
    ASSERT_EQ(glb_open(&g, bytes, len, why, sizeof why), 0);
    check_layout(&g);

    /* the lightmap: image 0, the PNG given, byte for byte */
    size_t il;
    const char *mime;
    const uint8_t *im = glb_image(&g, 0, &il, &mime);
    ASSERT(im && il == png_len && !memcmp(im, png, il) && !strcmp(mime, "image/png"));

    /* the input's points and their vt, as the file says: what TEXCOORD_0 must be (v flipped: glTF's v runs down) */
    const double pts[12][3] = {{0, 0, 0}, {4, 0, 0}, {4, 0, 4}, {2, 0, 2}, {0, 0, 4}, {0, 0, 0},
                               {0, 3, 0}, {4, 3, 0}, {4, 0, 0}, {0, 0, 4}, {0, 3, 4}, {0, 3, 0}};
    const double vt[12][2] = {{0, 0},      {1, 0},      {1, 1},      {0.5, 0.5},  {0, 1}, {0.25, 0.125},
                              {0.25, 0.875}, {0.75, 0.875}, {0.75, 0.125}, {0, 0}, {0, 0}, {0, 0}};
    const jv_t *prims = jv_get(jv_at(jv_get(g.json, "meshes"), 0), "primitives");
    ASSERT(prims && prims->n == 2);
    double tri_area = 0;
    int seen = 0;
    for (int pi = 0; pi < prims->n; pi++) {
        const jv_t *p = jv_at(prims, pi);
        int m = jv_int(jv_get(p, "material")), n, nc, n2, nc2, n3, nc3, n4, nc4;
        double *pos = attr(&g, p, "POSITION", &n, &nc), *nrm = attr(&g, p, "NORMAL", &n2, &nc2);
        double *uv0 = attr(&g, p, "TEXCOORD_0", &n3, &nc3), *uv1 = attr(&g, p, "TEXCOORD_1", &n4, &nc4);
        ASSERT(nc == 3 && nc2 == 3 && nc3 == 2 && nc4 == 2 && n == n2 && n == n3 && n == n4);
        /* vertex k of the primitive: the k-th vertex of material m's polygons */
        int v = 0;
        for (int i = 0; i < k.s->npolys; i++) {
            const scene_poly_t *P = &k.s->polys[i];
            if (P->material != m)
                continue;
            for (int j = 0; j < P->n; j++, v++) {
                ASSERT(v < n);
                vec3_t x = k.s->verts[P->first + j];
                ASSERT(pos[3 * v] == (float)x.x && pos[3 * v + 1] == (float)x.y && pos[3 * v + 2] == (float)x.z);
                ASSERT(uv1[2 * v] == k.lm->uv[P->first + j][0] && uv1[2 * v + 1] == k.lm->uv[P->first + j][1]);
                ASSERT_NEAR(nrm[3 * v] * nrm[3 * v] + nrm[3 * v + 1] * nrm[3 * v + 1] + nrm[3 * v + 2] * nrm[3 * v + 2],
                            1, 1e-6);
                /* TEXCOORD_0: the vt of the input point here (the last
                 * face has none: (0, 0)) */
                int found = 0;
                for (int q = 0; q < 12 && !found; q++) {
                    int face = q < 5 ? 0 : q < 9 ? 1 : 2;
                    int pface = P->src_line == 25 ? 0 : P->src_line == 27 ? 1 : 2;
                    if (face != pface || pts[q][0] != x.x || pts[q][1] != x.y || pts[q][2] != x.z)
                        continue;
                    double eu = vt[q][0], ev = face == 2 ? 0 : 1 - vt[q][1];
                    ASSERT(uv0[2 * v] == (float)eu && uv0[2 * v + 1] == (float)ev);
                    found = 1;
                }
                ASSERT(found);
                seen++;
            }
        }
        ASSERT_EQ(v, n);
        /* indices: the smallest type, triangles facing the polygon's front, areas adding up */
        int ni, ncomp, ct;
        double *idx = glb_accessor(&g, jv_int(jv_get(p, "indices")), &ni, &ncomp, &ct);
        ASSERT(idx && ncomp == 1 && ni % 3 == 0);
        /* the smallest type whose all-ones value (primitive restart) is no index */
        ASSERT_EQ(ct, n - 1 < 255 ? 5121 : n - 1 < 65535 ? 5123 : 5125);
        for (int t = 0; t < ni; t += 3) {
            vec3_t a = v3(pos[3 * (int)idx[t]], pos[3 * (int)idx[t] + 1], pos[3 * (int)idx[t] + 2]);
            vec3_t b = v3(pos[3 * (int)idx[t + 1]], pos[3 * (int)idx[t + 1] + 1], pos[3 * (int)idx[t + 1] + 2]);
            vec3_t c = v3(pos[3 * (int)idx[t + 2]], pos[3 * (int)idx[t + 2] + 1], pos[3 * (int)idx[t + 2] + 2]);
            vec3_t cr = v3_cross(v3_sub(b, a), v3_sub(c, a));
            vec3_t nn = v3(nrm[3 * (int)idx[t]], nrm[3 * (int)idx[t] + 1], nrm[3 * (int)idx[t] + 2]);
            ASSERT(v3_dot(cr, nn) > 0); /* counter-clockwise seen from the front */
            tri_area += 0.5 * v3_len(cr);
        }
        free(idx);
        free(pos);
        free(nrm);
        free(uv0);
        free(uv1);
    }
    ASSERT_EQ(seen, k.s->nverts);
    /* the arrow (16 - 4) + the wall (12) + the triangle (8, its half of 4 x 4... of 3 x 4: 6) */
    ASSERT_NEAR(tri_area, 12 + 12 + 6, 1e-5);

    /* materials: one per scene material, Kd as the base colour, the lightmap emissive through UV 1 */
    const jv_t *mats = jv_get(g.json, "materials");
    ASSERT(mats && mats->n == k.s->nmats);
    for (int m = 0; m < mats->n; m++) {
        const jv_t *M = jv_at(mats, m);
        ASSERT(!strcmp(jv_get(M, "name")->str, k.s->mats[m].name));
        const jv_t *bc = jv_get(jv_get(M, "pbrMetallicRoughness"), "baseColorFactor");
        ASSERT(jv_num(jv_at(bc, 0)) == k.s->mats[m].kd.x && jv_num(jv_at(bc, 2)) == k.s->mats[m].kd.z);
        ASSERT(jv_num(jv_at(bc, 3)) == 1);
        const jv_t *em = jv_get(M, "emissiveTexture");
        ASSERT(jv_int(jv_get(em, "texCoord")) == 1);
        int tex = jv_int(jv_get(em, "index"));
        ASSERT(jv_int(jv_get(jv_at(jv_get(g.json, "textures"), tex), "source")) == 0);
    }
    glb_close(&g);
    free(bytes);
    free(png);
    fx_lmbake_free(&k);
}

/* A material's map_Kd among the files: its bytes embedded, read through
 * TEXCOORD_0; the same file named by two materials, once. A file that is
 * neither PNG nor JPEG is left out (glTF's core reads those two). */
TEST(gltf_material_texture_embedded_once)
{
    rb_err_t err = {{0}};
    scene_t *s = scene_new();
    ASSERT_EQ(obj_load_mem(s, obj_text, strlen(obj_text), "x.obj", NULL, &err), 0);
    int a = scene_add_material(s, "a", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    int b = scene_add_material(s, "b", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    int c = scene_add_material(s, "c", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    snprintf(s->mats[a].texture, sizeof s->mats[a].texture, "brick.png");
    snprintf(s->mats[b].texture, sizeof s->mats[b].texture, "brick.png");
    snprintf(s->mats[c].texture, sizeof s->mats[c].texture, "brick.tga");
    fx_lmbake_t k;
    fx_lmbake_open(&k, s, 1);
    k.lm = lightmap_build(k.s, k.b, k.ps, k.rad, k.tr, 0.5, &err);
    ASSERT(k.lm);
    image_t *tex = image_new(4, 4);
    size_t tl;
    char *tpng = png_bytes(tex, &tl);
    gltf_file_t files[2] = {{"brick.tga", "TRUEVISION", 10}, {"brick.png", tpng, tl}};
    gltf_opts_t o = {.files = files, .nfiles = 2};
    size_t len, png_len;
    char *png, *bytes = glb_of(k.s, k.lm, &o, &len, &png, &png_len);
    glb_t g;
    char why[200];
    ASSERT_EQ(glb_open(&g, bytes, len, why, sizeof why), 0);
    ASSERT_EQ(jv_get(g.json, "images")->n, 2); /* the lightmap, the brick (no irradiance given here) */
    size_t il;
    const char *mime;
    const uint8_t *im = glb_image(&g, 1, &il, &mime);
    ASSERT(im && il == tl && !memcmp(im, tpng, tl) && !strcmp(mime, "image/png"));
    const jv_t *mats = jv_get(g.json, "materials");
    for (int m = 0; m < mats->n; m++) {
        const jv_t *bt = jv_get(jv_get(jv_at(mats, m), "pbrMetallicRoughness"), "baseColorTexture");
        if (m == a || m == b) {
            ASSERT(bt && jv_int(jv_get(bt, "texCoord")) == 0);
            ASSERT(jv_int(jv_get(jv_at(jv_get(g.json, "textures"), jv_int(jv_get(bt, "index"))), "source")) == 1);
        } else {
            ASSERT(!bt);
        }
    }
    glb_close(&g);
    free(bytes);
    free(png);
    free(tpng);
    image_free(tex);
    fx_lmbake_free(&k);
}

TEST(gltf_refuses_a_lightmap_of_another_scene)
{
    scene_t *s = fx_furnace_scene(v3(1, 1, 1), v3(0.5, 0.5, 0.5));
    fx_lmbake_t k;
    fx_lmbake_open(&k, s, 1);
    rb_err_t err = {{0}};
    k.lm = lightmap_build(k.s, k.b, k.ps, k.rad, k.tr, 0.5, &err);
    scene_t *other = scene_new();
    gltf_opts_t o = {.radiance_png = "x", .radiance_len = 1};
    ASSERT_EQ(gltf_write_stream(other, k.lm, &o, stdout, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "scene.glb"));
    gltf_opts_t none = {0};
    ASSERT_EQ(gltf_write_stream(k.s, k.lm, &none, stdout, &err), RB_EINVAL);
    scene_free(other);
    fx_lmbake_free(&k);
}

/* ---- texture coordinates of a .map ------------------------------------------------ */

/* Quake's standard projection, by hand for the faces of this box: the top
 * (normal +z) takes the floor's axes s = +x, t = -y; the +x side a west
 * wall's, s = +y, t = -z; then s / scale + offset. Rotated 90 degrees the
 * top's axes turn: s = +y... (x, -y) rotated by 90 about the texture's
 * normal is (y, x). Valve 220 states its axes. */
TEST(gltf_map_texcoords_follow_the_projection)
{
    const char *map =
        "{\n\"classname\" \"worldspawn\"\n{\n"
        "( -64 -64 -16 ) ( -64 -63 -16 ) ( -64 -64 -15 ) a 0 0 0 1 1\n"
        "( -64 -64 -16 ) ( -64 -64 -15 ) ( -63 -64 -16 ) a 0 0 0 1 1\n"
        "( -64 -64 -16 ) ( -63 -64 -16 ) ( -64 -63 -16 ) a 0 0 0 1 1\n"
        "( 64 64 16 ) ( 64 65 16 ) ( 65 64 16 ) top 16 8 0 2 4\n"
        "( 64 64 16 ) ( 65 64 16 ) ( 64 64 17 ) a 0 0 0 1 1\n"
        "( 64 64 16 ) ( 64 64 17 ) ( 64 65 16 ) side 3 5 0 0.5 0.25\n"
        "}\n}\n";
    rb_err_t err = {{0}};
    scene_t *s = scene_new();
    int rc = map_load_mem(s, map, strlen(map), "box.map", NULL, &err);
    if (rc)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT_EQ(rc, 0);
    ASSERT(s->texcoords);
    int top = scene_find_material(s, "top"), side = scene_find_material(s, "side"), nt = 0, ns = 0;
    ASSERT(top >= 0 && side >= 0);
    for (int i = 0; i < s->npolys; i++) {
        const scene_poly_t *P = &s->polys[i];
        for (int j = 0; j < P->n; j++) {
            vec3_t x = s->verts[P->first + j];
            const double *uv = s->texcoords[P->first + j];
            if (P->material == top) {
                ASSERT_NEAR(uv[0], x.x / 2 + 16, 1e-9);
                ASSERT_NEAR(uv[1], -x.y / 4 + 8, 1e-9);
                nt++;
            } else if (P->material == side) {
                ASSERT_NEAR(uv[0], x.y / 0.5 + 3, 1e-9);
                ASSERT_NEAR(uv[1], -x.z / 0.25 + 5, 1e-9);
                ns++;
            }
        }
    }
    ASSERT(nt >= 4 && ns >= 4);
    scene_free(s);

    const char *valve =
        "{\n\"classname\" \"worldspawn\"\n\"mapversion\" \"220\"\n{\n"
        "( -64 -64 -16 ) ( -64 -63 -16 ) ( -64 -64 -15 ) a [ 0 1 0 0 ] [ 0 0 -1 0 ] 0 1 1\n"
        "( -64 -64 -16 ) ( -64 -64 -15 ) ( -63 -64 -16 ) a [ 1 0 0 0 ] [ 0 0 -1 0 ] 0 1 1\n"
        "( -64 -64 -16 ) ( -63 -64 -16 ) ( -64 -63 -16 ) a [ 1 0 0 0 ] [ 0 -1 0 0 ] 0 1 1\n"
        "( 64 64 16 ) ( 64 65 16 ) ( 65 64 16 ) top [ 0.6 0.8 0 4 ] [ 0.8 -0.6 0 2 ] 37 0.5 2\n"
        "( 64 64 16 ) ( 65 64 16 ) ( 64 64 17 ) a [ 1 0 0 0 ] [ 0 0 -1 0 ] 0 1 1\n"
        "( 64 64 16 ) ( 64 64 17 ) ( 64 65 16 ) a [ 0 1 0 0 ] [ 0 0 -1 0 ] 0 1 1\n"
        "}\n}\n";
    s = scene_new();
    ASSERT_EQ(map_load_mem(s, valve, strlen(valve), "valve.map", NULL, &err), 0);
    top = scene_find_material(s, "top");
    nt = 0;
    for (int i = 0; i < s->npolys; i++)
        for (int j = 0; s->polys[i].material == top && j < s->polys[i].n; j++) {
            vec3_t x = s->verts[s->polys[i].first + j];
            const double *uv = s->texcoords[s->polys[i].first + j];
            /* Valve 220: the axes as written, over their scales (the rotation is the editor's note) */
            ASSERT_NEAR(uv[0], (0.6 * x.x + 0.8 * x.y) / 0.5 + 4, 1e-9);
            ASSERT_NEAR(uv[1], (0.8 * x.x - 0.6 * x.y) / 2 + 2, 1e-9);
            nt++;
        }
    ASSERT(nt >= 4);
    scene_free(s);
}

/* OBJ vt: bad numbers fail with file:line; an index out of range is a
 * warning (the file loads, as it did before vt was read). */
TEST(gltf_obj_vt_errors)
{
    rb_err_t err = {{0}};
    scene_t *s = fx_load_obj_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 x\nf 1 2 3\n", RB_EPARSE, &err);
    ASSERT(strstr(err.msg, ":4:") && strstr(err.msg, "texture coordinate"));
    scene_free(s);
    s = fx_load_obj_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt\nf 1 2 3\n", RB_EPARSE, &err);
    ASSERT(strstr(err.msg, ":4:") && strstr(err.msg, "vt needs"));
    scene_free(s);
    s = fx_load_obj_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0.5\nf 1/1 2/9 3/1\n", 0, &err);
    ASSERT(fx_has_warning(s, "texture index"));
    /* the point with the bad index reads (0, 0); the others the vt (0.5, default v 0 -> 1 flipped) */
    ASSERT(s->texcoords);
    ASSERT(s->texcoords[0][0] == 0.5 && s->texcoords[0][1] == 1);
    ASSERT(s->texcoords[1][0] == 0 && s->texcoords[1][1] == 0);
    scene_free(s);
}

/* ---- the irradiance atlas ------------------------------------------------------------ */

/* In the furnace every surface sees radiance L = e / (1 - rho) over its
 * whole hemisphere, so the light arriving (radiance-equivalent E / pi) is L
 * too, in every channel, also the one the surface does not reflect
 * (rho 0: L = e there), where dividing the radiance by Kd could not tell.
 * The luxels get the solution's closed form as the patches' radiance and
 * light themselves; per texel radiance = Ke + Kd x incident (the one
 * value both come from). */
TEST(gltf_irradiance_atlas_of_the_furnace)
{
    vec3_t e = v3(1, 1, 1), rho = v3(0.5, 0.75, 0);
    vec3_t L = v3(e.x / (1 - rho.x), e.y / (1 - rho.y), e.z / (1 - rho.z));
    fx_lmbake_t k;
    fx_lmbake_open(&k, fx_furnace_scene(e, rho), 0.5);
    for (int i = 0; i < k.ps->n; i++)
        k.rad[i] = L;
    rb_err_t err = {{0}};
    luxel_opts_t lo = {.threads = 2, .seed = 1, .no_pvs = 1, .incident_atlas = 1};
    k.lm = luxel_lightmap(k.s, k.b, NULL, k.ps, k.tr, k.rad, 0.25, &lo, NULL, &err);
    ASSERT(k.lm && k.lm->incident);
    long n = 0;
    double sum[3] = {0, 0, 0}, worst = 0;
    for (int y = 0; y < k.lm->h; y++)
        for (int x = 0; x < k.lm->w; x++) {
            size_t at = (size_t)y * (size_t)k.lm->w + (size_t)x;
            if (k.lm->kind[at] != LIGHTMAP_INSIDE)
                continue;
            const float *r = image_at(k.lm->atlas, x, y), *q = image_at(k.lm->incident, x, y);
            const scene_material_t *m = &k.s->mats[k.s->polys[k.lm->owner[at]].material];
            ASSERT_NEAR(r[0], m->ke.x + m->kd.x * q[0], 1e-5 * (1 + r[0]));
            ASSERT_NEAR(r[1], m->ke.y + m->kd.y * q[1], 1e-5 * (1 + r[1]));
            ASSERT_NEAR(r[2], m->ke.z + m->kd.z * q[2], 1e-5 * (1 + r[2]));
            for (int c = 0; c < 3; c++)
                sum[c] += q[c];
            worst = fmax(worst, fabs(q[2] - L.z) / L.z);
            n++;
        }
    ASSERT(n > 1000);
    /* The mean over the luxels: direct light from the emitting surfaces is
     * sampled, the bounce interpolated; both are within a percent or two
     * of the closed form on average. */
    ASSERT_NEAR(sum[0] / n, L.x, 0.03 * L.x);
    ASSERT_NEAR(sum[1] / n, L.y, 0.03 * L.y);
    ASSERT_NEAR(sum[2] / n, L.z, 0.03 * L.z);
    fprintf(stderr, "furnace incident mean %.4f %.4f %.4f (closed form %.4f %.4f %.4f), blue worst %.3f\n",
            sum[0] / n, sum[1] / n, sum[2] / n, L.x, L.y, L.z, worst);
    /* EMPTY atlas stays black in both */
    for (size_t i = 0; i < (size_t)k.lm->w * (size_t)k.lm->h; i++)
        if (k.lm->kind[i] == LIGHTMAP_EMPTY)
            ASSERT(k.lm->incident->px[3 * i] == 0 && k.lm->atlas->px[3 * i] == 0);
    fx_lmbake_free(&k);
}

/* ---- texture coordinates of a compiled level ------------------------------------------- */

/* A Quake level's polygons carry their faces' texinfo projection over the
 * miptex's size where the file has it: in texels, each face's points must span the
 * texture-space bounds the engines' lightmap rule finds for it
 * (bspfile_face_extents, bspfile.c's own code): the smallest coordinate
 * within [texmins, texmins + 16), the largest within 16 below texmins +
 * extents. */
TEST(gltf_level_texcoords_span_the_engine_extents)
{
    size_t len;
    char *bytes = fx_slurp(test_path("tests/data/bsp/E1M1-edited-ents.unlit.bsp"), &len);
    job_input_t in = {.scene = bytes, .scene_len = len, .scene_name = "e1m1.bsp", .format = JOB_FORMAT_BSP};
    bspfile_t *f = NULL;
    qlight_level_t *L = NULL;
    scene_t *s = NULL;
    rb_err_t err = {{0}};
    ASSERT_EQ(job_load_level(&in, &f, &L, &s, &err), 0);
    ASSERT(s->texcoords);
    double *lo = malloc(2 * (size_t)f->nfaces * sizeof *lo), *hi = malloc(2 * (size_t)f->nfaces * sizeof *hi);
    for (int k = 0; k < 2 * f->nfaces; k++)
        lo[k] = INFINITY, hi[k] = -INFINITY;
    int sized = 0;
    for (int i = 0; i < s->npolys; i++) {
        const scene_poly_t *P = &s->polys[i];
        int k = P->src_line - 1;
        ASSERT(k >= 0 && k < f->nfaces);
        const scene_material_t *M = &s->mats[P->material];
        const bspfile_texinfo_t *T = &f->texinfo[f->faces[k].texinfo];
        int known = T->miptex >= 0 && T->miptex < f->ntextures; /* -1: not in the lump */
        ASSERT(M->tex_w == (known ? f->textures[T->miptex].width : 0));
        ASSERT(M->tex_h == (known ? f->textures[T->miptex].height : 0));
        sized += M->tex_w > 0;
        for (int j = 0; j < P->n; j++)
            for (int a = 0; a < 2; a++) {
                int size = a ? M->tex_h : M->tex_w; /* 0: unknown, the coordinates are texels */
                double t = s->texcoords[P->first + j][a] * (size > 0 ? size : 1);
                lo[2 * k + a] = fmin(lo[2 * k + a], t);
                hi[2 * k + a] = fmax(hi[2 * k + a], t);
            }
    }
    /* this E1M1 was compiled without its wad (tests/data/bsp/README.md):
     * its miptex entries hold no size, the coordinates stay in texels */
    fprintf(stderr, "%d of %d polygons with their texture's size\n", sized, s->npolys);
    int faces = 0;
    for (int k = 0; k < f->nfaces; k++) {
        int tm[2], ext[2];
        if (!(lo[2 * k] < INFINITY) || !bspfile_face_lit(f, k) || bspfile_face_extents(f, k, tm, ext, &err) < 0)
            continue;
        for (int a = 0; a < 2; a++) {
            ASSERT(lo[2 * k + a] >= tm[a] - 1e-3 && lo[2 * k + a] < tm[a] + 16 + 1e-3);
            ASSERT(hi[2 * k + a] <= tm[a] + ext[a] + 1e-3 && hi[2 * k + a] > tm[a] + ext[a] - 16 - 1e-3);
        }
        faces++;
    }
    ASSERT(faces > 1000);
    free(lo);
    free(hi);
    scene_free(s);
    qlight_level_free(L);
    bspfile_free(f);
    free(bytes);
}

/* ---- map_Kd ------------------------------------------------------------------------------ */

static const char *mtl_text;
static int mtl_open(void *ud, const char *name, const void **data, size_t *len, rb_err_t *err)
{
    *data = mtl_text;
    *len = strlen(mtl_text);
    return 0;
}

/* The texture of a material is its map_Kd's last token (options before
 * it), a plain name; a path is warned about and left out; map_Kd outside
 * a material or without a file fails with file:line. */
TEST(gltf_mtl_map_kd)
{
    const char *obj = "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n";
    obj_files_t files = {.open = mtl_open};
    rb_err_t err = {{0}};
    mtl_text = "newmtl a\nKd 0.5 0.5 0.5\nmap_Kd -s 1 1 1 -bm 0.5 wall.png\nnewmtl b\nmap_Kd ../up.png\nnewmtl c\n";
    scene_t *s = scene_new();
    ASSERT_EQ(obj_load_mem(s, obj, strlen(obj), "t.obj", &files, &err), 0);
    ASSERT(!strcmp(s->mats[scene_find_material(s, "a")].texture, "wall.png"));
    ASSERT(!strcmp(s->mats[scene_find_material(s, "b")].texture, ""));
    ASSERT(!strcmp(s->mats[scene_find_material(s, "c")].texture, ""));
    ASSERT(fx_has_warning(s, "map_Kd not a plain file name"));
    scene_free(s);
    const char *bad[] = {"map_Kd x.png\n", "newmtl a\nmap_Kd\n"};
    for (int i = 0; i < 2; i++) {
        mtl_text = bad[i];
        s = scene_new();
        ASSERT_EQ(obj_load_mem(s, obj, strlen(obj), "t.obj", &files, &err), RB_EPARSE);
        ASSERT(strstr(err.msg, "map_Kd") && test_has_file_line(err.msg));
        scene_free(s);
    }
}
