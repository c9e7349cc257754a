/*
 * test-preview.c - the preview against scenes whose picture is known: a
 * uniformly lit quad shows its tone-mapped radiance (curve recomputed here)
 * at the centre and the background where rays miss; back faces show the
 * back-face colour; 1 and 2 threads give identical images; the default
 * camera looks into an open box through its open side with the bounds in
 * view; camera strings are parsed with clear errors; failed writes name
 * the path and leave nothing.
 */
#include "bsp.h"
#include "fixtures.h"
#include "lightmap.h"
#include "obj.h"
#include "patch.h"
#include "preview.h"
#include "test.h"
#include "trace.h"

#include <dirent.h>
#include <png.h>
#include <string.h>
#include <sys/stat.h>

static void bake(fx_lmbake_t *k, scene_t *s, double patch, vec3_t (*field)(const scene_t *, const patch_t *))
{
    fx_lmbake_open(k, s, patch);
    for (int i = 0; i < k->ps->n; i++)
        k->rad[i] = field(s, &k->ps->p[i]);
    k->lm = lightmap_build(s, k->b, k->ps, k->rad, k->tr, patch / 4, NULL);
    ASSERT(k->lm);
}

static vec3_t const_field(const scene_t *s, const patch_t *p)
{
    (void)s;
    (void)p;
    return v3(0.7, 0.35, 1.4);
}

/* The display curve as image.h defines it, written again here. */
static double ref_byte(double radiance, double stops)
{
    double x = radiance * pow(2.0, stops);
    if (!(x > 0))
        return 0;
    double y = x / (1 + x);
    double v = y <= 0.0031308 ? 12.92 * y : 1.055 * pow(y, 1 / 2.4) - 0.055;
    return v * 255;
}

static unsigned char *read_png(const char *path, int *w, int *h)
{
    png_image pi;
    memset(&pi, 0, sizeof pi);
    pi.version = PNG_IMAGE_VERSION;
    ASSERT(png_image_begin_read_from_file(&pi, path));
    pi.format = PNG_FORMAT_RGB;
    unsigned char *buf = malloc(PNG_IMAGE_SIZE(pi));
    ASSERT(png_image_finish_read(&pi, NULL, buf, 0, NULL));
    *w = (int)pi.width;
    *h = (int)pi.height;
    png_image_free(&pi);
    return buf;
}

/* A 2 x 2 quad at z = 0 facing +z. */
static scene_t *quad_scene(void)
{
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    vec3_t q[4] = {{-1, -1, 0}, {1, -1, 0}, {1, 1, 0}, {-1, 1, 0}};
    ASSERT(scene_add_face(s, q, 4, m, 0) == 1);
    return s;
}

TEST(preview_lit_quad)
{
    fx_lmbake_t k;
    bake(&k, quad_scene(), 0.25, const_field);
    /* From z = 3 with a 60 degree field the view is 3.46 units tall at the
     * quad: the centre sees the quad, the corners miss it. */
    preview_camera_t cam;
    ASSERT(preview_parse_camera("0,0,3, 0,0,0, 60", &cam, NULL) == 0);
    for (int stops = 0; stops <= 1; stops++) {
        preview_opts_t o = {.width = 64, .height = 48, .exposure = stops};
        char path[512];
        snprintf(path, sizeof path, "%s/quad.png", test_tmpdir());
        rb_err_t err = {{0}};
        ASSERT(preview_write_png(k.lm, k.tr, &cam, &o, path, &err) == 0);
        int w, h;
        unsigned char *px = read_png(path, &w, &h);
        ASSERT_EQ(w, 64);
        ASSERT_EQ(h, 48);
        const unsigned char *c = px + (24 * 64 + 32) * 3;
        ASSERT(fabs(c[0] - ref_byte(0.7, stops)) <= 0.5 + 1e-9);
        ASSERT(fabs(c[1] - ref_byte(0.35, stops)) <= 0.5 + 1e-9);
        ASSERT(fabs(c[2] - ref_byte(1.4, stops)) <= 0.5 + 1e-9);
        int corners[4][2] = {{0, 0}, {63, 0}, {0, 47}, {63, 47}};
        for (int i = 0; i < 4; i++) {
            const unsigned char *q = px + (corners[i][1] * 64 + corners[i][0]) * 3;
            ASSERT(q[0] == 0 && q[1] == 0 && q[2] == 0);
        }
        free(px);
    }
    /* The linear image: exactly the baked constant where the quad is, the
     * background colour elsewhere; the quad's outline where the geometry
     * puts it (a pixel is on the quad iff its ray meets z = 0 in it). */
    preview_opts_t o = {.width = 64, .height = 48, .background = {0.1, 0.2, 0.3}};
    image_t *im = preview_render(k.lm, k.tr, &cam, &o, NULL);
    ASSERT(im);
    int on = 0;
    for (int y = 0; y < 48; y++)
        for (int x = 0; x < 64; x++) {
            vec3_t d = preview_ray(&cam, 64.0 / 48, (x + 0.5) / 64, (y + 0.5) / 48);
            vec3_t hit = v3_add(cam.pos, v3_scale(d, -cam.pos.z / d.z));
            double m = fmax(fabs(hit.x), fabs(hit.y));
            const float *p = image_at(im, x, y);
            if (m < 1 - 1e-3) {
                ASSERT_NEAR(p[0], 0.7, 1e-6);
                ASSERT_NEAR(p[2], 1.4, 1e-6);
                on++;
            } else if (m > 1 + 1e-3) {
                ASSERT_NEAR(p[0], 0.1, 1e-7);
                ASSERT_NEAR(p[1], 0.2, 1e-7);
                ASSERT_NEAR(p[2], 0.3, 1e-7);
            }
        }
    ASSERT(on > 500);
    image_free(im);
    /* From behind: the back-face colour. */
    ASSERT(preview_parse_camera("0.1,0.2,-3,0,0,0,60", &cam, NULL) == 0);
    o.backface = v3(0.5, 0, 0);
    im = preview_render(k.lm, k.tr, &cam, &o, NULL);
    ASSERT(im);
    ASSERT_NEAR(image_at(im, 32, 24)[0], 0.5, 1e-7);
    ASSERT_NEAR(image_at(im, 0, 0)[0], 0.1, 1e-7);
    image_free(im);
    fx_lmbake_free(&k);
}

static vec3_t cornell_field(const scene_t *s, const patch_t *p)
{
    /* Not physics, just something with structure: emission plus albedo
     * times a falloff from the light. */
    const scene_material_t *m = &s->mats[s->polys[p->poly].material];
    double d = v3_dist(p->c, v3(0, 1.98, 0));
    double e = 1.5 / (1 + 2 * d * d);
    return v3_add(m->ke, v3_scale(m->kd, e));
}

TEST(preview_threads_and_supersampling_deterministic)
{
    scene_t *s = scene_new();
    ASSERT(obj_load(s, test_path("scenes/cornell/CornellBox-Original.obj"), NULL) == 0);
    fx_lmbake_t k;
    bake(&k, s, 0.1, cornell_field);
    preview_camera_t cam;
    preview_default_camera(k.s, k.tr, PREVIEW_DEFAULT_FOV, 4.0 / 3, &cam);
    for (int ss = 1; ss <= 2; ss++) {
        preview_opts_t o1 = {.width = 160, .height = 120, .threads = 1, .supersample = ss};
        preview_opts_t o2 = o1;
        o2.threads = 2;
        image_t *a = preview_render(k.lm, k.tr, &cam, &o1, NULL);
        image_t *b = preview_render(k.lm, k.tr, &cam, &o2, NULL);
        ASSERT(a && b);
        ASSERT(memcmp(a->px, b->px, sizeof(float) * 3 * 160 * 120) == 0);
        image_free(a);
        image_free(b);
    }
    /* The full-size picture, for looking at. */
    char path[512];
    snprintf(path, sizeof path, "%s/cornell.png", test_tmpdir());
    preview_opts_t o = {.supersample = 2};
    ASSERT(preview_write_png(k.lm, k.tr, &cam, &o, path, NULL) == 0);
    const char *keep = getenv("RB_PREVIEW_KEEP");
    if (keep && *keep)
        ASSERT(preview_write_png(k.lm, k.tr, &cam, &o, keep, NULL) == 0);
    fx_lmbake_free(&k);
}

/* Is point p inside the camera's view (|ndc| <= 1)? */
static int in_view(const preview_camera_t *cam, double aspect, vec3_t p)
{
    vec3_t f = v3_norm(v3_sub(cam->target, cam->pos));
    vec3_t up = fabs(f.y) > 0.999999 ? v3(0, 0, 1) : v3(0, 1, 0);
    vec3_t r = v3_norm(v3_cross(f, up)), u = v3_cross(r, f);
    vec3_t d = v3_sub(p, cam->pos);
    double z = v3_dot(d, f);
    if (z <= 0)
        return 0;
    double t = tan(cam->fov * M_PI / 360);
    return fabs(v3_dot(d, r) / z) <= t * aspect && fabs(v3_dot(d, u) / z) <= t;
}

static void check_bounds_in_view(const scene_t *s, const preview_camera_t *cam, double aspect)
{
    for (int i = 0; i < 8; i++) {
        vec3_t p = v3(i & 1 ? s->maxs.x : s->mins.x, i & 2 ? s->maxs.y : s->mins.y,
                      i & 4 ? s->maxs.z : s->mins.z);
        ASSERT(in_view(cam, aspect, p));
    }
    /* Outside the bounds, aimed at their centre. */
    vec3_t c = v3_scale(v3_add(s->mins, s->maxs), 0.5);
    ASSERT(v3_dist(cam->target, c) < 1e-9);
    ASSERT(cam->pos.x < s->mins.x || cam->pos.x > s->maxs.x || cam->pos.y < s->mins.y ||
           cam->pos.y > s->maxs.y || cam->pos.z < s->mins.z || cam->pos.z > s->maxs.z);
}

/* An open box: five inward-facing unit walls, the side `open` (0..5 for
 * +x, -x, +y, -y, +z, -z) left out. */
static scene_t *open_box(int open)
{
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    for (int f = 0; f < 6; f++) {
        if (f == open)
            continue;
        int axis = f / 2;
        double side = f % 2 ? -1 : 1;
        /* the wall at axis = side, facing inwards (normal -side) */
        vec3_t n = v3(0, 0, 0), a = v3(0, 0, 0), b = v3(0, 0, 0);
        if (axis == 0) n.x = -side, a.y = 1, b.z = 1;
        if (axis == 1) n.y = -side, a.z = 1, b.x = 1;
        if (axis == 2) n.z = -side, a.x = 1, b.y = 1;
        vec3_t c = v3_scale(n, -1);
        if (v3_dot(v3_cross(a, b), n) < 0) {
            vec3_t t = a;
            a = b;
            b = t;
        }
        vec3_t q[4] = {v3_sub(v3_sub(c, a), b), v3_sub(v3_add(c, a), b), v3_add(v3_add(c, a), b),
                       v3_add(v3_sub(c, a), b)};
        ASSERT(scene_add_face(s, q, 4, m, 0) == 1);
    }
    ASSERT(scene_finish(s, NULL) == 0);
    for (int i = 0; i < s->npolys; i++) {
        winding_t *w = scene_poly_winding(s, i);
        ASSERT(v3_dot(s->polys[i].plane.n, winding_centroid(w)) < 0); /* facing inwards */
        winding_free(w);
    }
    return s;
}

TEST(preview_default_camera_looks_in)
{
    /* The Cornell box is open towards +z. */
    scene_t *s = scene_new();
    ASSERT(obj_load(s, test_path("scenes/cornell/CornellBox-Original.obj"), NULL) == 0);
    ASSERT(scene_finish(s, NULL) == 0);
    bsp_t *b = bsp_build(s, NULL, NULL);
    tracer_t *tr = trace_new(s, b, TRACE_BSP, NULL);
    preview_camera_t cam;
    preview_default_camera(s, tr, 50, 4.0 / 3, &cam);
    ASSERT(cam.pos.z > s->maxs.z);
    ASSERT_NEAR(cam.pos.x, cam.target.x, 1e-9);
    ASSERT_NEAR(cam.pos.y, cam.target.y, 1e-9);
    check_bounds_in_view(s, &cam, 4.0 / 3);
    preview_default_camera(s, tr, 50, 0.5, &cam);
    check_bounds_in_view(s, &cam, 0.5);
    trace_free(tr);
    bsp_free(b);
    scene_free(s);
    /* Boxes open on each side are looked into through that side. */
    static const vec3_t want[6] = {{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}, {0, 0, -1}};
    for (int open = 0; open < 6; open++) {
        s = open_box(open);
        b = bsp_build(s, NULL, NULL);
        tr = trace_new(s, b, TRACE_BSP, NULL);
        preview_default_camera(s, tr, 40, 4.0 / 3, &cam);
        vec3_t d = v3_norm(v3_sub(cam.pos, cam.target));
        ASSERT(v3_dist(d, want[open]) < 1e-9);
        check_bounds_in_view(s, &cam, 4.0 / 3);
        trace_free(tr);
        bsp_free(b);
        scene_free(s);
    }
    /* A closed box (open_box(6) leaves nothing out): every outside view
     * sees back faces only, so the camera stands inside, half-way up, and
     * looks at a front face. */
    s = open_box(6);
    ASSERT_EQ(s->npolys, 6);
    b = bsp_build(s, NULL, NULL);
    tr = trace_new(s, b, TRACE_BSP, NULL);
    preview_default_camera(s, tr, 50, 4.0 / 3, &cam);
    ASSERT(fabs(cam.pos.x) < 1 && fabs(cam.pos.y) < 1 && fabs(cam.pos.z) < 1);
    ASSERT_NEAR(cam.pos.y, 0, 1e-4);
    ASSERT_NEAR(cam.target.y, cam.pos.y, 1e-9);
    vec3_t d = v3_norm(v3_sub(cam.target, cam.pos));
    trace_hit_t hit;
    ASSERT(trace_first_hit(tr, cam.pos, v3_add(cam.pos, v3_scale(d, 10)), &hit));
    ASSERT(v3_dot(s->polys[hit.poly].plane.n, d) < 0);
    trace_free(tr);
    bsp_free(b);
    scene_free(s);
}

TEST(preview_parse_camera_errors)
{
    preview_camera_t cam;
    ASSERT(preview_parse_camera("1,2,3,4,5,6,45", &cam, NULL) == 0);
    ASSERT(cam.pos.x == 1 && cam.pos.y == 2 && cam.pos.z == 3);
    ASSERT(cam.target.x == 4 && cam.target.y == 5 && cam.target.z == 6 && cam.fov == 45);
    ASSERT(preview_parse_camera(" -1.5e1 , 0,0, 0,0,1, 90 ", &cam, NULL) == 0);
    ASSERT(cam.pos.x == -15);
    struct {
        const char *spec, *want;
    } bad[] = {
        {"1,2,3,4,5,6", "7 comma-separated"},
        {"1,2,3,4,5,6,7,8", "after the 7th"},
        {"1,2,x,4,5,6,45", "Z (field 3) is not a number"},
        {"", "X (field 1)"},
        {"1,2,3,4,5,6,0", "between 0 and 180"},
        {"1,2,3,4,5,6,180", "between 0 and 180"},
        {"1,2,3,1,2,3,45", "same point"},
        {"1,2,3,4,5,nan,45", "TZ (field 6)"},
        {"1,2,3,4,5,inf,45", "not a number"},
        {"1;2;3;4;5;6;45", "7 comma-separated"},
    };
    for (int i = 0; i < (int)RB_COUNTOF(bad); i++) {
        rb_err_t err = {{0}};
        ASSERT_EQ(preview_parse_camera(bad[i].spec, &cam, &err), RB_EINVAL);
        if (!strstr(err.msg, bad[i].want))
            fprintf(stderr, "'%s' -> '%s'\n", bad[i].spec, err.msg);
        ASSERT(strstr(err.msg, bad[i].want));
        ASSERT(strstr(err.msg, "camera"));
    }
    ASSERT(preview_parse_camera(NULL, &cam, NULL) == RB_EINVAL);
}

TEST(preview_unwritable_and_bad_options)
{
    fx_lmbake_t k;
    bake(&k, quad_scene(), 0.5, const_field);
    preview_camera_t cam;
    ASSERT(preview_parse_camera("0,0,3,0,0,0,60", &cam, NULL) == 0);
    preview_opts_t o = {.width = 32, .height = 24};
    char path[600];
    snprintf(path, sizeof path, "%s/no/such/dir/preview.png", test_tmpdir());
    rb_err_t err = {{0}};
    ASSERT_EQ(preview_write_png(k.lm, k.tr, &cam, &o, path, &err), RB_EIO);
    ASSERT(strstr(err.msg, path));
    snprintf(path, sizeof path, "%s/taken.png", test_tmpdir());
    ASSERT(mkdir(path, 0755) == 0);
    memset(&err, 0, sizeof err);
    ASSERT_EQ(preview_write_png(k.lm, k.tr, &cam, &o, path, &err), RB_EIO);
    ASSERT(strstr(err.msg, path));
    ASSERT_EQ(fx_count_entries(test_tmpdir()), 1);
    o.supersample = 3;
    ASSERT(preview_render(k.lm, k.tr, &cam, &o, &err) == NULL);
    ASSERT(strstr(err.msg, "supersampling"));
    o.supersample = 1;
    o.width = -5;
    ASSERT(preview_render(k.lm, k.tr, &cam, &o, &err) == NULL);
    /* each side within IMAGE_MAX_DIM but 12.9 GB of pixels: refused before
     * anything is allocated (under ASan the allocation itself would abort) */
    o.width = o.height = IMAGE_MAX_DIM;
    ASSERT(preview_render(k.lm, k.tr, &cam, &o, &err) == NULL);
    ASSERT(strstr(err.msg, "1073676289 pixels, over the limit of 16777216"));
    fx_lmbake_free(&k);
}
