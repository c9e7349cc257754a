/*
 * test-obj.c - the OBJ/MTL loader: index forms, relative indices, n-gons,
 * line endings, material libraries, error messages with the right
 * file:line, limits, and the Cornell box against a hand computation from
 * its own coordinates.
 */
#include <fcntl.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "fixtures.h"
#include "obj.h"
#include "scene.h"
#include "test.h"

static void t_write(const char *path, const char *text)
{
    FILE *f = fopen(path, "wb");
    ASSERT(f);
    ASSERT(fwrite(text, 1, strlen(text), f) == strlen(text));
    ASSERT(fclose(f) == 0);
}

/* Same polygons, point for point, and the same materials by name. */
static void t_same_scene(const scene_t *a, const scene_t *b)
{
    ASSERT_EQ(a->npolys, b->npolys);
    ASSERT_EQ(a->nverts, b->nverts);
    for (int i = 0; i < a->npolys; i++) {
        ASSERT_EQ(a->polys[i].n, b->polys[i].n);
        ASSERT_EQ(a->polys[i].first, b->polys[i].first);
        ASSERT(!strcmp(a->mats[a->polys[i].material].name, b->mats[b->polys[i].material].name));
    }
    ASSERT(!memcmp(a->verts, b->verts, (size_t)a->nverts * sizeof *a->verts));
}

/* ---- syntax ---------------------------------------------------------------- */

#define T_VERTS "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nvt 0 0\nvt 1 0\nvt 1 1\nvn 0 0 1\n"

TEST(obj_index_forms_same_polygons)
{
    const char *forms[] = {
        T_VERTS "f 1 2 3 4\nf 1 2 5\n",
        T_VERTS "f 1/1 2/2 3/3 4/1\nf 1/1 2/2 5/3\n",
        T_VERTS "f 1//1 2//1 3//1 4//1\nf 1//1 2//1 5//1\n",
        T_VERTS "f 1/1/1 2/2/1 3/3/1 4/1/1\nf 1/1/1 2/2/1 5/3/1\n",
        T_VERTS "f -5 -4 -3 -2\nf -5/-3/-1 -4//-1 -1/1\n", /* relative, mixed */
    };
    scene_t *ref = fx_load_obj_text(forms[0], 0, NULL);
    /* By hand: the unit square in z = 0 and the triangle (0,0,0) (1,0,0)
     * (0,0,1) in y = 0, facing -y (counter-clockwise seen from -y). */
    ASSERT_EQ(ref->npolys, 2);
    ASSERT_EQ(ref->polys[0].n, 4);
    ASSERT_EQ(ref->polys[1].n, 3);
    ASSERT_NEAR(ref->polys[0].area, 1, 1e-15);
    ASSERT_NEAR(ref->polys[1].area, 0.5, 1e-15);
    ASSERT_NEAR(ref->polys[0].plane.n.z, 1, 1e-15);
    ASSERT_NEAR(ref->polys[1].plane.n.y, -1, 1e-15);
    ASSERT_EQ(ref->polys[0].src_line, 10);
    ASSERT_EQ(ref->polys[1].src_line, 11);
    for (size_t i = 1; i < RB_COUNTOF(forms); i++) {
        scene_t *s = fx_load_obj_text(forms[i], 0, NULL);
        t_same_scene(ref, s);
        scene_free(s);
    }
    scene_free(ref);
}

TEST(obj_negative_indices)
{
    /* Each face refers back to the three vertices just above it. */
    scene_t *s = fx_load_obj_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n"
                            "v 5 0 0\nv 7 0 0\nv 5 2 0\nf -3 -2 -1\n"
                            "f -6 -5 -4\n", 0, NULL);
    ASSERT_EQ(s->stats.input_faces, 3);
    ASSERT_EQ(s->npolys, 3);
    ASSERT_NEAR(s->polys[0].area, 0.5, 1e-15);
    ASSERT_NEAR(s->polys[1].area, 2, 1e-15);
    ASSERT_NEAR(s->polys[2].area, 0.5, 1e-15);
    ASSERT(s->verts[s->polys[1].first].x == 5);
    scene_free(s);
}

TEST(obj_ngon)
{
    /* A regular hexagon of side 1: area 6 * (sqrt 3 / 4) = 3 sqrt 3 / 2. */
    char buf[1024];
    int n = 0;
    for (int i = 0; i < 6; i++)
        n += snprintf(buf + n, sizeof buf - (size_t)n, "v %.17g %.17g 2\n", cos(i * M_PI / 3),
                      sin(i * M_PI / 3));
    snprintf(buf + n, sizeof buf - (size_t)n, "f 1 2 3 4 5 6\n");
    scene_t *s = fx_load_obj_text(buf, 0, NULL);
    ASSERT_EQ(s->npolys, 1);
    ASSERT_EQ(s->polys[0].n, 6);
    ASSERT_EQ(s->stats.split_faces, 0);
    ASSERT_NEAR(s->polys[0].area, 3 * sqrt(3) / 2, 1e-12);
    scene_free(s);
}

TEST(obj_crlf_tabs_comments_same)
{
    const char *lf = "# a comment\nv 0 0 0\nv 2 0 0\nv 2 2 0\nv 0 2 0\no thing\ng group\ns off\n"
                     "f 1 2 3 4\n";
    const char *crlf = "# a comment\r\nv 0 0 0\r\nv 2 0 0\r\nv 2 2 0\r\nv 0 2 0\r\no thing\r\n"
                       "g group\r\ns off\r\nf 1 2 3 4\r\n";
    const char *odd = "   # indented comment\r\nv\t0 0 0 # trailing comment\nv  2\t0   0\t\n"
                      "v 2 2 0\r\nv 0 2 0\nvp 0.5\nl 1 2\np 1\n\n\t\nf 1 2 3 4"; /* no final newline */
    scene_t *a = fx_load_obj_text(lf, 0, NULL), *b = fx_load_obj_text(crlf, 0, NULL), *c = fx_load_obj_text(odd, 0, NULL);
    ASSERT_EQ(a->npolys, 1);
    t_same_scene(a, b);
    t_same_scene(a, c);
    ASSERT_EQ(a->polys[0].src_line, 9);
    ASSERT_EQ(b->polys[0].src_line, 9); /* CR does not count as a line */
    ASSERT_EQ(a->nwarnings, 0);         /* o, g, s are known */
    scene_free(a);
    scene_free(b);
    scene_free(c);
}

TEST(obj_unknown_keyword_warns_once)
{
    scene_t *s = fx_load_obj_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nfoo 1\nbar 2\nfoo 3\nf 1 2 3\n", 0, NULL);
    ASSERT_EQ(s->npolys, 1);
    ASSERT_EQ(s->warnings_total, 1);
    ASSERT(fx_has_warning(s, "t.obj:4:") && fx_has_warning(s, "foo"));
    scene_free(s);
}

TEST(obj_degenerate_faces_counted)
{
    scene_t *s = fx_load_obj_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\n"
                            "f 1\nf 1 2\nf 1 2 4\nf 1 1 2\nf 1 2 3\n", 0, NULL);
    ASSERT_EQ(s->stats.input_faces, 5);
    ASSERT_EQ(s->stats.dropped, 4);
    ASSERT_EQ(s->npolys, 1);
    ASSERT(fx_has_warning(s, "t.obj:7: degenerate face dropped"));
    scene_free(s);
}

/* ---- errors ------------------------------------------------------------------ */

TEST(obj_errors_name_the_line)
{
    static const struct {
        const char *text, *want;
        int rc;
    } cases[] = {
        {"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 1\nv 2 2 2\nv 3 3 3\nv 4 4 4\nv 5 5 5\n\n\n\nf 1 2 9\n",
         "t.obj:12: face index 9 out of range (8 vertices so far)", RB_EPARSE},
        {"v 0 0 0\nv 1 0 0\nf 0 1 2\n", "t.obj:3: face index 0", RB_EPARSE},
        {"v 0 0 0\nf -2 -1 -1\n", "t.obj:2: face index -2 out of range (1 vertices so far)", RB_EPARSE},
        {"v 0 0 0\nf 99999999999999999999 1 1\n", "t.obj:2: face index 99999999999999999999 out of range",
         RB_EPARSE},
        {"# x\nv 1 2\n", "t.obj:2: v needs 3 numbers", RB_EPARSE},
        {"v 1 2 nan\n", "t.obj:1:", RB_EPARSE},
        {"v 1 2 nan\n", "not a finite number", RB_EPARSE},
        {"v 1 inf 2\n", "t.obj:1: vertex coordinate: 'inf' is not a finite number", RB_EPARSE},
        {"\n\nv 1e999 0 0\n", "t.obj:3: vertex coordinate: '1e999' is not a finite number", RB_EPARSE},
        {"v 1 2 3x\n", "t.obj:1: vertex coordinate: '3x' is not a number", RB_EPARSE},
        {"v 0 0 0\nf 1/ 1 1\n", "t.obj:2: bad face vertex '1/'", RB_EPARSE},
        {"v 0 0 0\nf 1/2/3/4 1 1\n", "t.obj:2: bad face vertex", RB_EPARSE},
        {"v 0 0 0\nf\n", "t.obj:2: face with no vertices", RB_EPARSE},
        {"v 0 0 0\r\nusemtl\r\n", "t.obj:2: usemtl needs a material name", RB_EPARSE},
        {"mtllib\n", "t.obj:1: mtllib needs a file name", RB_EPARSE},
        {"v 0 0 0\nv 1 0\0 0\n", "t.obj:2: NUL byte", RB_EPARSE},
    };
    for (size_t i = 0; i < RB_COUNTOF(cases); i++) {
        scene_t *s = scene_new();
        rb_err_t err;
        size_t len = strlen(cases[i].text);
        if (strstr(cases[i].want, "NUL"))
            len += 1 + strlen(cases[i].text + len + 1); /* include the NUL */
        int rc = obj_load_mem(s, cases[i].text, len, "t.obj", NULL, &err);
        if (rc != cases[i].rc || !strstr(err.msg, cases[i].want))
            fprintf(stderr, "case %zu: rc %d msg '%s', want '%s'\n", i, rc, err.msg, cases[i].want);
        ASSERT_EQ(rc, cases[i].rc);
        ASSERT(strstr(err.msg, cases[i].want));
        scene_free(s);
    }
}

TEST(obj_limits)
{
    /* A face of SCENE_MAX_POLY_VERTS + 1 vertices fails with a message. */
    size_t cap = 64 + 8 * (SCENE_MAX_POLY_VERTS + 1);
    char *buf = malloc(cap);
    int n = snprintf(buf, cap, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf");
    for (int i = 0; i <= SCENE_MAX_POLY_VERTS; i++)
        n += snprintf(buf + n, cap - (size_t)n, " %d", 1 + i % 3);
    scene_t *s = scene_new();
    rb_err_t err;
    ASSERT_EQ(obj_load_mem(s, buf, (size_t)n, "big.obj", NULL, &err), RB_ELIMIT);
    ASSERT(strstr(err.msg, "big.obj:4: face has more than 4096 vertices"));
    scene_free(s);
    free(buf);

    /* A 1 GiB + 1 file (sparse: nothing is written) is refused unread. */
    char path[512];
    snprintf(path, sizeof path, "%s/huge.obj", test_tmpdir());
    int fd = open(path, O_CREAT | O_WRONLY | O_TRUNC, 0644);
    ASSERT(fd >= 0);
    ASSERT(ftruncate(fd, (off_t)OBJ_MAX_FILE_BYTES + 1) == 0);
    close(fd);
    s = scene_new();
    ASSERT_EQ(obj_load(s, path, &err), RB_ELIMIT);
    ASSERT(strstr(err.msg, "huge.obj") && strstr(err.msg, "limit"));
    scene_free(s);

    /* A missing OBJ is an I/O error naming the file. */
    snprintf(path, sizeof path, "%s/none.obj", test_tmpdir());
    s = scene_new();
    ASSERT_EQ(obj_load(s, path, &err), RB_EIO);
    ASSERT(strstr(err.msg, "none.obj"));
    scene_free(s);
}

/* ---- materials ------------------------------------------------------------------ */

/* tmp/sub/scene.obj using tmp/sub/a.mtl and tmp/sub/b.mtl. */
static void t_write_material_scene(char *dir, size_t cap)
{
    char path[2048];
    snprintf(dir, cap, "%s/sub", test_tmpdir());
    ASSERT(mkdir(dir, 0755) == 0);
    snprintf(path, sizeof path, "%s/a.mtl", dir);
    t_write(path, "# comment\nnewmtl red\n  Ns 10\n  Ka 0.63 0.065 0.05 # Red\n"
                  "  Kd 0.63 0.065 0.05 # also red\n  Ke 0 0 0\n\nnewmtl lamp\nKd 0.78 0.78 0.78\r\n"
                  "Ke 17 12 4\r\nillum 2\n");
    snprintf(path, sizeof path, "%s/b.mtl", dir);
    t_write(path, "newmtl white\nKd 1 1 1\n");
    snprintf(path, sizeof path, "%s/scene.obj", dir);
    t_write(path, "mtllib a.mtl b.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\n"
                  "f 1 2 3\nusemtl red\nf 1 2 3\nusemtl lamp\nf 1 2 3\nusemtl white\nf 1 2 3\n");
}

static void t_check_materials(const scene_t *s)
{
    ASSERT_EQ(s->npolys, 4 - 3); /* the same triangle four times: 3 duplicates */
    ASSERT_EQ(s->stats.duplicates, 3);
    int red = scene_find_material(s, "red"), lamp = scene_find_material(s, "lamp");
    int white = scene_find_material(s, "white");
    ASSERT(red >= 0 && lamp >= 0 && white >= 0);
    ASSERT_NEAR(s->mats[red].kd.x, 0.63, 1e-15);
    ASSERT_NEAR(s->mats[red].kd.y, 0.065, 1e-15);
    ASSERT_NEAR(s->mats[red].kd.z, 0.05, 1e-15);
    ASSERT_NEAR(s->mats[lamp].ke.x, 17, 0);
    ASSERT_NEAR(s->mats[lamp].ke.y, 12, 0);
    ASSERT_NEAR(s->mats[lamp].ke.z, 4, 0);
    ASSERT_NEAR(s->mats[white].kd.x, 0.99, 0); /* clamped */
    ASSERT_EQ(s->stats.clamped_kd, 1);
    ASSERT(fx_has_warning(s, "'white'") && fx_has_warning(s, "clamped"));
    ASSERT_EQ(s->stats.missing_mtl, 0);
    /* The face before any usemtl has the default material. */
    ASSERT(!strcmp(s->mats[s->polys[0].material].name, "default"));
}

TEST(obj_mtllib_relative_to_obj)
{
    char dir[1024], path[2048], cwd[4096];
    t_write_material_scene(dir, sizeof dir);
    ASSERT(getcwd(cwd, sizeof cwd));
    /* From somewhere else entirely, by absolute path... */
    ASSERT(chdir("/") == 0);
    snprintf(path, sizeof path, "%s/scene.obj", dir);
    scene_t *s = scene_new();
    rb_err_t err;
    ASSERT_EQ(obj_load(s, path, &err), 0);
    ASSERT_EQ(scene_finish(s, &err), 0);
    t_check_materials(s);
    scene_free(s);
    /* ... and by a relative path from a sibling directory. */
    snprintf(path, sizeof path, "%s/other", test_tmpdir());
    ASSERT(mkdir(path, 0755) == 0);
    ASSERT(chdir(path) == 0);
    s = scene_new();
    ASSERT_EQ(obj_load(s, "../sub/scene.obj", &err), 0);
    ASSERT_EQ(scene_finish(s, &err), 0);
    t_check_materials(s);
    scene_free(s);
    ASSERT(chdir(cwd) == 0);
}

/* The CLI's loader follows the service: an mtllib is a plain name beside
 * the OBJ. A subdirectory, a parent or an absolute path is an error naming
 * the line, though the file exists (and would have been read before). */
TEST(obj_mtllib_plain_names_only)
{
    char dir[1024], path[2048], abs[2048], text[4200];
    snprintf(dir, sizeof dir, "%s/sub", test_tmpdir());
    ASSERT(mkdir(dir, 0755) == 0);
    snprintf(path, sizeof path, "%s/lib", dir);
    ASSERT(mkdir(path, 0755) == 0);
    snprintf(path, sizeof path, "%s/lib/b.mtl", dir);
    t_write(path, "newmtl red\nKd 1 0 0\n");
    snprintf(abs, sizeof abs, "%s/up.mtl", test_tmpdir());
    t_write(abs, "newmtl red\nKd 1 0 0\n");
    const char *refs[] = {"lib/b.mtl", "../up.mtl", abs, "./up.mtl", "..", ".hidden.mtl"};
    for (size_t i = 0; i < RB_COUNTOF(refs); i++) {
        snprintf(path, sizeof path, "%s/scene.obj", dir);
        snprintf(text, sizeof text, "v 0 0 0\nmtllib %s\nusemtl red\nf 1 1 1\n", refs[i]);
        t_write(path, text);
        scene_t *s = scene_new();
        rb_err_t err;
        ASSERT_EQ(obj_load(s, path, &err), RB_EPARSE);
        char want[2200];
        snprintf(want, sizeof want, "scene.obj:2: mtllib '%s': not a plain file name (an MTL must sit beside the OBJ",
                 refs[i]);
        if (!strstr(err.msg, want))
            fprintf(stderr, "got '%s'\nwant '%s'\n", err.msg, want);
        ASSERT(strstr(err.msg, want));
        ASSERT(scene_find_material(s, "red") < 0);
        scene_free(s);
    }
    /* From memory too, with no files at all: the name is refused first. */
    rb_err_t err;
    scene_t *s = fx_load_obj_text("mtllib /etc/x.mtl\n", RB_EPARSE, &err);
    ASSERT(strstr(err.msg, "t.obj:1: mtllib '/etc/x.mtl': not a plain file name"));
    scene_free(s);
}

/* A lookup over a table of files, counting what it is asked for. */
typedef struct t_files {
    const char *name[4], *data[4];
    int n;
    int asked;
    char last[64];
    int fail_with; /* nonzero: return this for every name */
} t_files_t;

static int t_files_open(void *ud, const char *name, const void **data, size_t *len, rb_err_t *err)
{
    t_files_t *t = ud;
    t->asked++;
    snprintf(t->last, sizeof t->last, "%s", name);
    if (t->fail_with)
        return rb_err_set(err, t->fail_with, "lookup says no to '%s'", name);
    for (int i = 0; i < t->n; i++)
        if (!strcmp(t->name[i], name)) {
            *data = t->data[i];
            *len = strlen(t->data[i]);
            return 0;
        }
    return rb_err_set(err, RB_EIO, "'%s' is not here", name);
}

TEST(obj_load_mem_files_lookup)
{
    t_files_t t = {.name = {"a.mtl", "bad.mtl"},
                   .data = {"newmtl red\nKd 0.63 0.065 0.05\nnewmtl lamp\nKe 17 12 4\n", "newmtl x\nKd 1 2\n"},
                   .n = 2};
    obj_files_t files = {.open = t_files_open, .ud = &t, .where = "in the table"};
    const char *text = "mtllib a.mtl gone.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl lamp\nf 1 2 3\n";
    scene_t *s = scene_new();
    rb_err_t err;
    ASSERT_EQ(obj_load_mem(s, text, strlen(text), "dir/t.obj", &files, &err), 0);
    ASSERT_EQ(t.asked, 2);
    int lamp = scene_find_material(s, "lamp"), red = scene_find_material(s, "red");
    ASSERT(lamp >= 0 && red >= 0);
    ASSERT(s->mats[lamp].ke.x == 17 && s->mats[red].kd.y == 0.065);
    ASSERT_EQ(s->polys[0].material, lamp);
    /* The missing one is a warning carrying the lookup's message. */
    ASSERT(fx_has_warning(s, "dir/t.obj:1: material library skipped: 'gone.mtl' is not here"));
    scene_free(s);

    /* An MTL's errors are named beside the OBJ. */
    s = scene_new();
    ASSERT_EQ(obj_load_mem(s, "mtllib bad.mtl\n", 15, "dir/t.obj", &files, &err), RB_EPARSE);
    ASSERT(strstr(err.msg, "dir/bad.mtl:2: Kd needs 3 numbers"));
    scene_free(s);

    /* A refused name never reaches the lookup; the message uses where. */
    t.asked = 0;
    s = scene_new();
    ASSERT_EQ(obj_load_mem(s, "mtllib a.mtl ../a.mtl\n", 22, "t.obj", &files, &err), RB_EPARSE);
    ASSERT(strstr(err.msg, "t.obj:1: mtllib '../a.mtl': not a plain file name in the table"));
    ASSERT_EQ(t.asked, 1);
    ASSERT(!strcmp(t.last, "a.mtl"));
    scene_free(s);

    /* A lookup failure other than RB_EIO fails the load, at the line. */
    t.fail_with = RB_ELIMIT;
    s = scene_new();
    ASSERT_EQ(obj_load_mem(s, "\nmtllib a.mtl\n", 14, "t.obj", &files, &err), RB_ELIMIT);
    ASSERT(strstr(err.msg, "t.obj:2: lookup says no to 'a.mtl'"));
    scene_free(s);
}

TEST(obj_missing_materials_default)
{
    char path[1024];
    snprintf(path, sizeof path, "%s/m.obj", test_tmpdir());
    t_write(path, "mtllib nowhere.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n"
                  "usemtl ghost\nf 1 2 3\nusemtl ghost\nf 1 2 4\nusemtl spook\nf 1 3 4\n");
    scene_t *s = scene_new();
    rb_err_t err;
    ASSERT_EQ(obj_load(s, path, &err), 0);
    ASSERT_EQ(s->npolys, 3);
    int def = scene_find_material(s, "default");
    ASSERT(def >= 0);
    for (int i = 0; i < 3; i++)
        ASSERT_EQ(s->polys[i].material, def);
    ASSERT_NEAR(s->mats[def].kd.x, 0.5, 0);
    ASSERT_EQ(s->stats.missing_mtl, 2); /* ghost, spook: once per name */
    ASSERT(fx_has_warning(s, "m.obj:1: material library skipped") && fx_has_warning(s, "nowhere.mtl"));
    ASSERT(fx_has_warning(s, "m.obj:6:") && fx_has_warning(s, "'ghost'"));
    ASSERT(fx_has_warning(s, "m.obj:10:") && fx_has_warning(s, "'spook'"));
    ASSERT(!fx_has_warning(s, "m.obj:8:"));
    scene_free(s);

    /* From memory without files, mtllib is skipped with a warning. */
    s = fx_load_obj_text("mtllib x.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", 0, NULL);
    ASSERT(fx_has_warning(s, "t.obj:1: mtllib ignored"));
    scene_free(s);
}

TEST(obj_mtl_errors_name_the_line)
{
    static const struct {
        const char *mtl, *want;
    } cases[] = {
        {"newmtl a\n\nKd 0.5 0.5\n", "bar.mtl:3: Kd needs 3 numbers"},
        {"newmtl a\nKd 0.5 0.5 0.5 0.5\n", "bar.mtl:2: Kd needs 3 numbers"},
        {"Kd 0.5 0.5 0.5\n", "bar.mtl:1: Kd before any newmtl"},
        {"newmtl a\nKe 1 nan 1\n", "bar.mtl:2: Ke: 'nan' is not a finite number"},
        {"newmtl\n", "bar.mtl:1: newmtl needs a material name"},
    };
    for (size_t i = 0; i < RB_COUNTOF(cases); i++) {
        char obj[1024], mtl[1024];
        snprintf(obj, sizeof obj, "%s/foo.obj", test_tmpdir());
        snprintf(mtl, sizeof mtl, "%s/bar.mtl", test_tmpdir());
        t_write(obj, "v 0 0 0\nmtllib bar.mtl\n");
        t_write(mtl, cases[i].mtl);
        scene_t *s = scene_new();
        rb_err_t err;
        ASSERT_EQ(obj_load(s, obj, &err), RB_EPARSE);
        if (!strstr(err.msg, cases[i].want))
            fprintf(stderr, "case %zu: '%s', want '%s'\n", i, err.msg, cases[i].want);
        ASSERT(strstr(err.msg, cases[i].want));
        scene_free(s);
    }
}

/* ---- the Cornell box ------------------------------------------------------------ */

/* The face lines of scenes/cornell/CornellBox-Original.obj, by reading
 * the file: returns how many, their line numbers in lines[]. */
static int t_face_lines(const char *path, int *lines, int cap)
{
    FILE *f = fopen(path, "r");
    ASSERT(f);
    char buf[512];
    int n = 0, line = 0;
    while (fgets(buf, sizeof buf, f)) {
        line++;
        if (buf[0] == 'f' && (buf[1] == ' ' || buf[1] == '\t')) {
            ASSERT(n < cap);
            lines[n++] = line;
        }
    }
    fclose(f);
    return n;
}

/* Area of a planar quadrilateral: half the cross product of its diagonals. */
static double t_quad_area(const double q[4][3])
{
    vec3_t a = v3(q[2][0] - q[0][0], q[2][1] - q[0][1], q[2][2] - q[0][2]);
    vec3_t b = v3(q[3][0] - q[1][0], q[3][1] - q[1][1], q[3][2] - q[1][2]);
    return 0.5 * v3_len(v3_cross(a, b));
}

static double t_tri_area(const double *a, const double *b, const double *c)
{
    vec3_t u = v3(b[0] - a[0], b[1] - a[1], b[2] - a[2]), w = v3(c[0] - a[0], c[1] - a[1], c[2] - a[2]);
    return 0.5 * v3_len(v3_cross(u, w));
}

TEST(obj_cornell_box)
{
    const char *path = test_path("scenes/cornell/CornellBox-Original.obj");
    int lines[64];
    int nf = t_face_lines(path, lines, 64);
    ASSERT_EQ(nf, 18);
    scene_t *s = scene_new();
    rb_err_t err;
    ASSERT_EQ(obj_load(s, path, &err), 0);
    ASSERT_EQ(s->stats.input_faces, nf);
    ASSERT_EQ(s->stats.dropped, 0);
    ASSERT_EQ(scene_finish(s, &err), 0);

    /* Read off the file: the short box's "Bottom Face" (line 107) is
     * "f -12 -11 -10 -9", which names the four vertices of its "Right Face"
     * (line 93) again, in the same order; the tall box's bottom (line 155)
     * is "f -8 -7 -6 -5", its "Front Face" (line 148) again. Neither box
     * has a real bottom. */
    ASSERT_EQ(s->stats.duplicates, 2);
    ASSERT(fx_has_warning(s, "CornellBox-Original.obj:107: face duplicates line 93"));
    ASSERT(fx_has_warning(s, "CornellBox-Original.obj:155: face duplicates line 148"));
    ASSERT_EQ(s->stats.coincident, 0);

    /* The left wall (line 62): x runs -1.01, -0.99, -1.02, -1.02 over a
     * 2 m face, ~3 mm off planar: split into two triangles. */
    ASSERT_EQ(s->stats.split_faces, 1);
    int left = 0;
    for (int i = 0; i < s->npolys; i++)
        if (s->polys[i].src_line == 62) {
            left++;
            ASSERT_EQ(s->polys[i].n, 3);
        }
    ASSERT_EQ(left, 2);
    ASSERT_EQ(s->npolys, nf - 2 + 1);
    for (int i = 0; i < s->npolys; i++)
        ASSERT(s->polys[i].src_line != 107 && s->polys[i].src_line != 155);

    /* Materials and emission, from the MTL. */
    int light = scene_find_material(s, "light"), red = scene_find_material(s, "leftWall");
    ASSERT(light >= 0 && red >= 0);
    ASSERT(s->mats[light].ke.x == 17 && s->mats[light].ke.y == 12 && s->mats[light].ke.z == 4);
    ASSERT(s->mats[red].kd.x == 0.63 && s->mats[red].kd.y == 0.065 && s->mats[red].kd.z == 0.05);
    ASSERT_EQ(s->stats.missing_mtl, 0);
    for (int i = 0; i < s->npolys; i++)
        if (s->polys[i].src_line == 168)
            ASSERT_EQ(s->polys[i].material, light);

    /* Total area by hand from the file's coordinates: every face except
     * the two duplicates; planar quads by their diagonals. */
    static const double quads[][4][3] = {
        {{-1.01, 0, 0.99}, {1, 0, 0.99}, {1, 0, -1.04}, {-0.99, 0, -1.04}},         /* floor */
        {{-1.02, 1.99, 0.99}, {-1.02, 1.99, -1.04}, {1, 1.99, -1.04}, {1, 1.99, 0.99}}, /* ceiling */
        {{-0.99, 0, -1.04}, {1, 0, -1.04}, {1, 1.99, -1.04}, {-1.02, 1.99, -1.04}}, /* back */
        {{1, 0, -1.04}, {1, 0, 0.99}, {1, 1.99, 0.99}, {1, 1.99, -1.04}},           /* right */
        {{0.53, 0.6, 0.75}, {0.7, 0.6, 0.17}, {0.13, 0.6, 0}, {-0.05, 0.6, 0.57}},  /* short top */
        {{-0.05, 0, 0.57}, {-0.05, 0.6, 0.57}, {0.13, 0.6, 0}, {0.13, 0, 0}},
        {{0.53, 0, 0.75}, {0.53, 0.6, 0.75}, {-0.05, 0.6, 0.57}, {-0.05, 0, 0.57}},
        {{0.7, 0, 0.17}, {0.7, 0.6, 0.17}, {0.53, 0.6, 0.75}, {0.53, 0, 0.75}},
        {{0.13, 0, 0}, {0.13, 0.6, 0}, {0.7, 0.6, 0.17}, {0.7, 0, 0.17}},
        {{-0.53, 1.2, 0.09}, {0.04, 1.2, -0.09}, {-0.14, 1.2, -0.67}, {-0.71, 1.2, -0.49}}, /* tall top */
        {{-0.53, 0, 0.09}, {-0.53, 1.2, 0.09}, {-0.71, 1.2, -0.49}, {-0.71, 0, -0.49}},
        {{-0.71, 0, -0.49}, {-0.71, 1.2, -0.49}, {-0.14, 1.2, -0.67}, {-0.14, 0, -0.67}},
        {{-0.14, 0, -0.67}, {-0.14, 1.2, -0.67}, {0.04, 1.2, -0.09}, {0.04, 0, -0.09}},
        {{0.04, 0, -0.09}, {0.04, 1.2, -0.09}, {-0.53, 1.2, 0.09}, {-0.53, 0, 0.09}},
        {{-0.24, 1.98, 0.16}, {-0.24, 1.98, -0.22}, {0.23, 1.98, -0.22}, {0.23, 1.98, 0.16}}, /* light */
    };
    double planar = 0;
    for (size_t i = 0; i < RB_COUNTOF(quads); i++)
        planar += t_quad_area(quads[i]);
    /* The warped left wall depends on the diagonal: either split is a
     * valid answer, and the loader's must be one of them. */
    static const double lw[4][3] = {{-1.01, 0, 0.99}, {-0.99, 0, -1.04}, {-1.02, 1.99, -1.04},
                                    {-1.02, 1.99, 0.99}};
    double d02 = t_tri_area(lw[0], lw[1], lw[2]) + t_tri_area(lw[0], lw[2], lw[3]);
    double d13 = t_tri_area(lw[0], lw[1], lw[3]) + t_tri_area(lw[1], lw[2], lw[3]);
    double wall = 0;
    for (int i = 0; i < s->npolys; i++)
        if (s->polys[i].src_line == 62)
            wall += s->polys[i].area;
    /* The two splits differ by ~1e-8 m^2, which the wall's own sum
     * resolves (1e-13) while the 1e-9 relative total accepts either. */
    ASSERT(fabs(d02 - d13) > 1e-9);
    ASSERT(fabs(wall - d02) < 1e-13 || fabs(wall - d13) < 1e-13);
    double got = scene_area(s), want = planar + (fabs(wall - d02) < 1e-13 ? d02 : d13);
    ASSERT(fabs(got - want) <= 1e-9 * want);
    scene_free(s);
}
