/*
 * test-export.c - the OBJ + MTL export read back by a small parser written
 * here (counts, index ranges, UVs in [0, 1] and at the vertices' atlas
 * positions, materials and map_Kd), then by the project's own loader (same
 * polygons, same area, same materials); failed writes name the path and
 * leave nothing behind.
 */
#include "bsp.h"
#include "export.h"
#include "fixtures.h"
#include "lightmap.h"
#include "obj.h"
#include "patch.h"
#include "test.h"

#include <dirent.h>
#include <string.h>
#include <sys/stat.h>

static void bake_cornell(fx_lmbake_t *k)
{
    fx_lmbake_open(k, fx_load_obj(FX_CORNELL), 0.2);
    for (int i = 0; i < k->ps->n; i++)
        k->rad[i] = v3(k->ps->p[i].c.y * 0.5, 0.3, 0.1);
    k->lm = lightmap_build(k->s, k->b, k->ps, k->rad, NULL, 0.05, NULL);
    ASSERT(k->lm);
}

typedef struct objfile {
    int nv, nvt, nvn, nf, nusemtl;
    double (*v)[3];
    double (*vt)[2];
    int cap_v, cap_vt;
    char mtllib[256];
    char **used; /* usemtl names */
    int cap_used;
    long corners; /* face vertices in all */
} objfile_t;

static char *trim(char *p)
{
    while (*p == ' ' || *p == '\t')
        p++;
    size_t n = strlen(p);
    while (n && (p[n - 1] == '\n' || p[n - 1] == '\r' || p[n - 1] == ' '))
        p[--n] = 0;
    return p;
}

/* Reads v, vt, vn, f, usemtl, mtllib; checks every face index on the way. */
static void parse_obj(const char *path, objfile_t *o)
{
    memset(o, 0, sizeof *o);
    FILE *f = fopen(path, "r");
    ASSERT(f);
    char line[4096];
    while (fgets(line, sizeof line, f)) {
        char *p = trim(line);
        if (!strncmp(p, "v ", 2)) {
            if (o->nv == o->cap_v) {
                o->cap_v = o->cap_v ? 2 * o->cap_v : 64;
                o->v = realloc(o->v, (size_t)o->cap_v * sizeof *o->v);
            }
            ASSERT(sscanf(p + 2, "%lf %lf %lf", &o->v[o->nv][0], &o->v[o->nv][1], &o->v[o->nv][2]) == 3);
            o->nv++;
        } else if (!strncmp(p, "vt ", 3)) {
            if (o->nvt == o->cap_vt) {
                o->cap_vt = o->cap_vt ? 2 * o->cap_vt : 64;
                o->vt = realloc(o->vt, (size_t)o->cap_vt * sizeof *o->vt);
            }
            ASSERT(sscanf(p + 3, "%lf %lf", &o->vt[o->nvt][0], &o->vt[o->nvt][1]) == 2);
            o->nvt++;
        } else if (!strncmp(p, "vn ", 3)) {
            o->nvn++;
        } else if (!strncmp(p, "f ", 2)) {
            int n = 0;
            char *save = NULL;
            for (char *t = strtok_r(p + 2, " ", &save); t; t = strtok_r(NULL, " ", &save)) {
                int a, b, c;
                ASSERT(sscanf(t, "%d/%d/%d", &a, &b, &c) == 3);
                /* referenced before use, in range */
                ASSERT(a >= 1 && a <= o->nv);
                ASSERT(b >= 1 && b <= o->nvt);
                ASSERT(c >= 1 && c <= o->nvn);
                n++;
            }
            ASSERT(n >= 3);
            o->corners += n;
            o->nf++;
        } else if (!strncmp(p, "usemtl ", 7)) {
            if (o->nusemtl == o->cap_used) {
                o->cap_used = o->cap_used ? 2 * o->cap_used : 16;
                o->used = realloc(o->used, (size_t)o->cap_used * sizeof *o->used);
            }
            o->used[o->nusemtl++] = strdup(trim(p + 7));
        } else if (!strncmp(p, "mtllib ", 7)) {
            snprintf(o->mtllib, sizeof o->mtllib, "%s", trim(p + 7));
        }
    }
    fclose(f);
}

static void objfile_free(objfile_t *o)
{
    free(o->v);
    free(o->vt);
    for (int i = 0; i < o->nusemtl; i++)
        free(o->used[i]);
    free(o->used);
}

TEST(export_obj_read_back)
{
    fx_lmbake_t k;
    bake_cornell(&k);
    const scene_t *s = k.s;
    const char *dir = test_tmpdir();
    rb_err_t err = {{0}};
    ASSERT(export_bake(s, k.lm, dir, 0, &err) == 0);
    char path[600];
    struct stat st;
    snprintf(path, sizeof path, "%s/lightmap.hdr", dir);
    ASSERT(stat(path, &st) == 0 && st.st_size > 0);
    snprintf(path, sizeof path, "%s/lightmap.png", dir);
    ASSERT(stat(path, &st) == 0 && st.st_size > 0);
    snprintf(path, sizeof path, "%s/scene.obj", dir);
    objfile_t o;
    parse_obj(path, &o);
    int corners = 0;
    for (int i = 0; i < s->npolys; i++)
        corners += s->polys[i].n;
    ASSERT_EQ(o.nf, s->npolys);
    ASSERT_EQ(o.corners, corners);
    ASSERT_EQ(o.nv, corners);
    ASSERT_EQ(o.nvt, corners);
    ASSERT_EQ(o.nvn, s->npolys);
    /* Positions as in the scene; UVs in [0, 1] and at each vertex's atlas
     * position (OBJ's v counts up from the bottom of the image). */
    int at = 0;
    for (int i = 0; i < s->npolys; i++)
        for (int c = 0; c < s->polys[i].n; c++, at++) {
            vec3_t p = s->verts[s->polys[i].first + c];
            ASSERT_NEAR(o.v[at][0], p.x, 1e-8);
            ASSERT_NEAR(o.v[at][1], p.y, 1e-8);
            ASSERT_NEAR(o.v[at][2], p.z, 1e-8);
            double u = o.vt[at][0], v = o.vt[at][1];
            ASSERT(u >= 0 && u <= 1 && v >= 0 && v <= 1);
            double X, Y;
            lightmap_texel_coords(k.lm, i, p, &X, &Y);
            ASSERT_NEAR(u * k.lm->w, X, 1e-3);
            ASSERT_NEAR((1 - v) * k.lm->h, Y, 1e-3);
        }
    /* The MTL: named by mtllib, beside the OBJ, defines every used
     * material with Kd, Ke and map_Kd lightmap.png. */
    ASSERT(strcmp(o.mtllib, "scene.mtl") == 0);
    ASSERT(o.nusemtl >= 1);
    snprintf(path, sizeof path, "%s/%s", dir, o.mtllib);
    FILE *f = fopen(path, "r");
    ASSERT(f);
    char line[1024], cur[256] = "";
    int defined = 0, maps = 0, kds = 0, kes = 0;
    char names[64][256];
    while (fgets(line, sizeof line, f)) {
        char *p = trim(line);
        if (!strncmp(p, "newmtl ", 7)) {
            snprintf(cur, sizeof cur, "%s", trim(p + 7));
            ASSERT(defined < 64);
            snprintf(names[defined++], 256, "%s", cur);
        } else if (!strncmp(p, "map_Kd ", 7)) {
            ASSERT(strcmp(trim(p + 7), "lightmap.png") == 0);
            maps++;
        } else if (!strncmp(p, "Kd ", 3)) {
            double r, g, b;
            ASSERT(sscanf(p + 3, "%lf %lf %lf", &r, &g, &b) == 3);
            int m = scene_find_material(s, cur);
            ASSERT(m >= 0);
            ASSERT_NEAR(r, s->mats[m].kd.x, 1e-5);
            ASSERT_NEAR(g, s->mats[m].kd.y, 1e-5);
            ASSERT_NEAR(b, s->mats[m].kd.z, 1e-5);
            kds++;
        } else if (!strncmp(p, "Ke ", 3)) {
            double r, g, b;
            ASSERT(sscanf(p + 3, "%lf %lf %lf", &r, &g, &b) == 3);
            int m = scene_find_material(s, cur);
            ASSERT(m >= 0);
            ASSERT_NEAR(r, s->mats[m].ke.x, 1e-5);
            kes++;
        }
    }
    fclose(f);
    ASSERT_EQ(defined, s->nmats);
    ASSERT_EQ(maps, s->nmats);
    ASSERT_EQ(kds, s->nmats);
    ASSERT_EQ(kes, s->nmats);
    for (int i = 0; i < o.nusemtl; i++) {
        int found = 0;
        for (int j = 0; j < defined; j++)
            found |= !strcmp(names[j], o.used[i]);
        ASSERT(found);
    }
    objfile_free(&o);

    /* The project's loader reads it back as the same scene. */
    scene_t *back = scene_new();
    snprintf(path, sizeof path, "%s/scene.obj", dir);
    ASSERT(obj_load(back, path, &err) == 0);
    ASSERT(scene_finish(back, &err) == 0);
    ASSERT_EQ(back->npolys, s->npolys);
    ASSERT_EQ(back->stats.missing_mtl, 0);
    ASSERT_NEAR(scene_area(back), scene_area(s), 1e-6 * scene_area(s));
    for (int i = 0; i < s->npolys; i++) {
        const scene_material_t *a = &s->mats[s->polys[i].material];
        const scene_material_t *b = &back->mats[back->polys[i].material];
        ASSERT(strcmp(a->name, b->name) == 0);
        ASSERT_NEAR(a->ke.y, b->ke.y, 1e-5);
    }
    scene_free(back);
    fx_lmbake_free(&k);
}

TEST(export_unwritable_paths)
{
    fx_lmbake_t k;
    bake_cornell(&k);
    char dir[600], path[700];
    snprintf(dir, sizeof dir, "%s/missing", test_tmpdir());
    rb_err_t err = {{0}};
    ASSERT_EQ(export_bake(k.s, k.lm, dir, 0, &err), RB_EIO);
    ASSERT(strstr(err.msg, dir));
    ASSERT_EQ(fx_count_entries(test_tmpdir()), 0);
    /* The OBJ's name is taken by a directory: the MTL was written, the OBJ
     * fails with its path and leaves no temporary. */
    snprintf(path, sizeof path, "%s/scene.obj", test_tmpdir());
    ASSERT(mkdir(path, 0755) == 0);
    memset(&err, 0, sizeof err);
    ASSERT_EQ(export_obj(k.s, k.lm, path, "lightmap.png", &err), RB_EIO);
    ASSERT(strstr(err.msg, path));
    ASSERT_EQ(fx_count_entries(test_tmpdir()), 2); /* scene.obj/ and scene.mtl */
    fx_lmbake_free(&k);
}

/* A scene with vertex normals (OBJ vn) exports them, one per polygon
 * vertex: the loader reads back the very normals the bake shaded with. */
TEST(export_obj_keeps_vertex_normals)
{
    const char *text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\n"
                       "vn 0.1 0 1\nvn 0 0.2 1\nvn -0.1 0.1 1\nvn 0 0 1\nvn 0 1 0.1\nvn 0.2 1 0\n"
                       "f 1//1 2//2 3//3 4//4\nf 1//5 5//6 6//5 2//6\n";
    scene_t *s = fx_load_obj_text(text, 0, NULL);
    rb_err_t err = {{0}};
    ASSERT(scene_finish(s, &err) == 0 && s->vnormals);
    fx_lmbake_t k;
    fx_lmbake_open(&k, s, 0.25);
    for (int i = 0; i < k.ps->n; i++)
        k.rad[i] = v3(0.5, 0.5, 0.5);
    k.lm = lightmap_build(k.s, k.b, k.ps, k.rad, NULL, 0.1, NULL);
    ASSERT(k.lm);
    const char *dir = test_tmpdir();
    ASSERT(export_bake(k.s, k.lm, dir, 0, &err) == 0);
    char path[4096];
    snprintf(path, sizeof path, "%s/scene.obj", dir);
    scene_t *back = scene_new();
    ASSERT(obj_load(back, path, &err) == 0 && scene_finish(back, &err) == 0);
    ASSERT(back->vnormals && back->npolys == k.s->npolys && back->nverts == k.s->nverts);
    for (int v = 0; v < back->nverts; v++)
        ASSERT(v3_dist(back->vnormals[v], k.s->vnormals[v]) < 1e-8);
    scene_free(back);
    fx_lmbake_free(&k);
}
