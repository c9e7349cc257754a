/*
 * preview.c - render the baked lightmap from a camera (preview.h).
 *
 * Workload: one first-hit trace and one bilinear lookup per ray; 800 x 600
 * is 480 000 rays (four times that with supersampling).
 */
#include "preview.h"

#include <errno.h>
#include <stdlib.h>
#include <string.h>

#include "patch.h"
#include "threads.h"

#define PREVIEW_PROBE_W 32
#define PREVIEW_PROBE_H 24

int preview_parse_camera(const char *spec, preview_camera_t *cam, rb_err_t *err)
{
    static const char *const names[7] = {"X", "Y", "Z", "TX", "TY", "TZ", "FOV"};
    double f[7];
    const char *p = spec ? spec : "";
    for (int i = 0; i < 7; i++) {
        char *end;
        errno = 0;
        f[i] = strtod(p, &end);
        if (end == p || !isfinite(f[i]))
            return rb_err_set(err, RB_EINVAL,
                              "camera '%s': %s (field %d) is not a number; want X,Y,Z,TX,TY,TZ,FOV",
                              spec ? spec : "", names[i], i + 1);
        p = end;
        while (*p == ' ' || *p == '\t')
            p++;
        if (i < 6) {
            if (*p != ',')
                return rb_err_set(err, RB_EINVAL,
                                  "camera '%s': expected 7 comma-separated numbers X,Y,Z,TX,TY,TZ,FOV, "
                                  "got %d",
                                  spec ? spec : "", i + 1);
            p++;
        }
    }
    if (*p)
        return rb_err_set(err, RB_EINVAL,
                          "camera '%s': unexpected text after the 7th number (want X,Y,Z,TX,TY,TZ,FOV)",
                          spec);
    if (!(f[6] > 0 && f[6] < 180))
        return rb_err_set(err, RB_EINVAL,
                          "camera '%s': field of view must be between 0 and 180 degrees (got %g)", spec,
                          f[6]);
    cam->pos = v3(f[0], f[1], f[2]);
    cam->target = v3(f[3], f[4], f[5]);
    cam->fov = f[6];
    if (!(v3_dist(cam->pos, cam->target) > 0))
        return rb_err_set(err, RB_EINVAL, "camera '%s': position and target are the same point", spec);
    return 0;
}

/* Orthonormal camera frame: forward, right, up. */
static void preview__frame(const preview_camera_t *cam, vec3_t *f, vec3_t *r, vec3_t *u)
{
    *f = v3_norm(v3_sub(cam->target, cam->pos));
    vec3_t up = v3(0, 1, 0);
    if (v3_len(v3_cross(*f, up)) < 1e-9)
        up = v3(0, 0, 1);
    *r = v3_norm(v3_cross(*f, up));
    *u = v3_cross(*r, *f);
}

vec3_t preview_ray(const preview_camera_t *cam, double aspect, double x, double y)
{
    vec3_t f, r, u;
    preview__frame(cam, &f, &r, &u);
    double t = tan(cam->fov * M_PI / 360.0);
    double sx = (2 * x - 1) * t * aspect, sy = (1 - 2 * y) * t;
    return v3_norm(v3_add(f, v3_add(v3_scale(r, sx), v3_scale(u, sy))));
}

/* Length of a ray that surely leaves the scene. */
static double preview__far(const scene_t *s, vec3_t pos)
{
    vec3_t c = v3_scale(v3_add(s->mins, s->maxs), 0.5);
    return 2 * (v3_dist(pos, c) + v3_dist(s->maxs, s->mins)) + 1;
}

/* A closed level shows only back faces from outside: stand in it instead,
 * half-way up above the middle of the largest floor (the largest polygon
 * facing up, else the largest one), looking along the horizontal
 * direction with the longest free sight line. */
static int preview__inside_camera(const scene_t *s, const tracer_t *tr, preview_camera_t *cam)
{
    int pick = -1, pick_floor = 0;
    for (int i = 0; i < s->npolys; i++) {
        int floor = s->polys[i].plane.n.y > 0.7;
        if (pick < 0 || floor > pick_floor || (floor == pick_floor && s->polys[i].area > s->polys[pick].area)) {
            pick = i;
            pick_floor = floor;
        }
    }
    if (pick < 0)
        return 0;
    winding_t *w = scene_poly_winding(s, pick);
    vec3_t base = winding_centroid(w), n = s->polys[pick].plane.n;
    winding_free(w);
    double far = preview__far(s, base);
    trace_hit_t h;
    vec3_t from = v3_add(base, v3_scale(n, 1e-6 * far));
    double up = trace_first_hit(tr, from, v3_add(from, v3_scale(n, far)), &h) ? h.t * far : 0.25 * far;
    vec3_t pos = v3_add(base, v3_scale(n, 0.5 * up));
    /* Horizontal directions in the polygon's plane basis. */
    vec3_t u, v;
    patch_basis(n, &u, &v);
    double best = -1;
    vec3_t look = u;
    for (int k = 0; k < 8; k++) {
        double a = k * M_PI / 4;
        vec3_t d = v3_add(v3_scale(u, cos(a)), v3_scale(v, sin(a)));
        double free = trace_first_hit(tr, pos, v3_add(pos, v3_scale(d, far)), &h) ? h.t * far : far;
        if (free > best + 1e-9 * far) {
            best = free;
            look = d;
        }
    }
    cam->pos = pos;
    cam->target = v3_add(pos, v3_scale(look, fmax(best * 0.5, 1e-3 * far)));
    return 1;
}

/* How many of a coarse grid of the camera's rays hit a polygon's front. */
static int preview__score(const scene_t *s, const tracer_t *tr, const preview_camera_t *k, double aspect)
{
    int score = 0;
    double far = preview__far(s, k->pos);
    for (int j = 0; j < PREVIEW_PROBE_H; j++)
        for (int i = 0; i < PREVIEW_PROBE_W; i++) {
            vec3_t dir = preview_ray(k, aspect, (i + 0.5) / PREVIEW_PROBE_W, (j + 0.5) / PREVIEW_PROBE_H);
            trace_hit_t h;
            if (trace_first_hit(tr, k->pos, v3_add(k->pos, v3_scale(dir, far)), &h) &&
                v3_dot(s->polys[h.poly].plane.n, dir) < 0)
                score++;
        }
    return score;
}

void preview_default_camera(const scene_t *s, const tracer_t *tr, double fov, double aspect,
                            preview_camera_t *cam)
{
    static const vec3_t dirs[6] = {{0, 0, 1}, {0, 0, -1}, {1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}};
    if (!(fov > 0 && fov < 180))
        fov = PREVIEW_DEFAULT_FOV;
    if (!(aspect > 0) || !isfinite(aspect))
        aspect = 4.0 / 3.0;
    if (s->has_view) {
        /* The input says where a player stands (a map's start). */
        cam->pos = s->view_pos;
        cam->target = v3_add(s->view_pos, s->view_dir);
        cam->fov = fov;
        return;
    }
    vec3_t c = v3_scale(v3_add(s->mins, s->maxs), 0.5);
    double radius = 0.5 * v3_dist(s->maxs, s->mins);
    if (!(radius > 0))
        radius = 1;
    /* The enclosing sphere fits the narrower of the two fields of view. */
    double half_v = fov * M_PI / 360.0, half_h = atan(tan(half_v) * aspect);
    double dist = radius / sin(fmin(half_v, half_h)) * 1.02;
    int best = 0, best_score = -1;
    for (int d = 0; d < 6 && tr; d++) {
        preview_camera_t k = {v3_add(c, v3_scale(dirs[d], dist)), c, fov};
        int score = preview__score(s, tr, &k, aspect);
        if (score > best_score) {
            best_score = score;
            best = d;
        }
    }
    cam->pos = v3_add(c, v3_scale(dirs[best], dist));
    cam->target = c;
    cam->fov = fov;
    if (tr) {
        preview_camera_t in = *cam;
        /* Only when outside views are poor: a room open on one side is
         * better seen through that side than from within. */
        if (best_score < PREVIEW_PROBE_W * PREVIEW_PROBE_H / 8 && preview__inside_camera(s, tr, &in) &&
            preview__score(s, tr, &in, aspect) > best_score)
            *cam = in;
    }
}

typedef struct preview_ctx {
    const lightmap_t *lm;
    const tracer_t *tr;
    const preview_camera_t *cam;
    const preview_opts_t *o;
    image_t *im;
    vec3_t f, r, u;
    double tx, ty; /* tan(half fov) scaled by the aspect, and vertical */
    double far;
} preview_ctx_t;

static vec3_t preview__shade(const preview_ctx_t *c, vec3_t dir)
{
    const scene_t *s = c->lm->scene;
    trace_hit_t h;
    if (!trace_first_hit(c->tr, c->cam->pos, v3_add(c->cam->pos, v3_scale(dir, c->far)), &h))
        return c->o->background;
    if (v3_dot(s->polys[h.poly].plane.n, dir) >= 0)
        return c->o->backface;
    vec3_t rgb;
    if (lightmap_sample(c->lm, h.poly, h.point, &rgb) < 0)
        return c->o->background;
    return rgb;
}

static void preview__row(void *ud, int y, int thread)
{
    (void)thread;
    preview_ctx_t *c = ud;
    int W = c->im->w, H = c->im->h, ss = c->o->supersample;
    for (int x = 0; x < W; x++) {
        vec3_t acc = v3(0, 0, 0);
        for (int sj = 0; sj < ss; sj++)
            for (int si = 0; si < ss; si++) {
                double px = (x + (si + 0.5) / ss) / W, py = (y + (sj + 0.5) / ss) / H;
                double sx = (2 * px - 1) * c->tx, sy = (1 - 2 * py) * c->ty;
                vec3_t dir = v3_norm(v3_add(c->f, v3_add(v3_scale(c->r, sx), v3_scale(c->u, sy))));
                acc = v3_add(acc, preview__shade(c, dir));
            }
        acc = v3_scale(acc, 1.0 / (ss * ss));
        float *p = image_at(c->im, x, y);
        p[0] = (float)acc.x;
        p[1] = (float)acc.y;
        p[2] = (float)acc.z;
    }
}

image_t *preview_render(const lightmap_t *lm, const tracer_t *tr, const preview_camera_t *cam,
                        const preview_opts_t *opts, rb_err_t *err)
{
    preview_opts_t o = {0};
    if (opts)
        o = *opts;
    if (o.width == 0)
        o.width = PREVIEW_DEFAULT_W;
    if (o.height == 0)
        o.height = PREVIEW_DEFAULT_H;
    if (o.supersample == 0)
        o.supersample = 1;
    if (!lm || !tr || !cam) {
        rb_err_set(err, RB_EINVAL, "preview: a lightmap, a tracer and a camera are required");
        return NULL;
    }
    if (o.width < 1 || o.height < 1 || o.width > IMAGE_MAX_DIM || o.height > IMAGE_MAX_DIM) {
        rb_err_set(err, RB_EINVAL, "preview size %dx%d is outside 1..%d", o.width, o.height, IMAGE_MAX_DIM);
        return NULL;
    }
    if ((long)o.width * o.height > PREVIEW_MAX_PIXELS) {
        rb_err_set(err, RB_ELIMIT, "preview size %dx%d is %ld pixels, over the limit of %ld (4096x4096)", o.width,
                   o.height, (long)o.width * o.height, PREVIEW_MAX_PIXELS);
        return NULL;
    }
    if (o.supersample != 1 && o.supersample != 2) {
        rb_err_set(err, RB_EINVAL, "preview supersampling must be 1 or 2 (got %d)", o.supersample);
        return NULL;
    }
    if (!(cam->fov > 0 && cam->fov < 180) || !(v3_dist(cam->pos, cam->target) > 0) ||
        !v3_finite(cam->pos) || !v3_finite(cam->target)) {
        rb_err_set(err, RB_EINVAL, "preview: bad camera (fov %g, position equal to target or not finite)",
                   cam->fov);
        return NULL;
    }
    preview_ctx_t c = {0};
    c.lm = lm;
    c.tr = tr;
    c.cam = cam;
    c.o = &o;
    c.im = image_new(o.width, o.height);
    preview__frame(cam, &c.f, &c.r, &c.u);
    c.ty = tan(cam->fov * M_PI / 360.0);
    c.tx = c.ty * o.width / o.height;
    c.far = preview__far(lm->scene, cam->pos);
    threads_run(o.height, o.threads, preview__row, &c);
    return c.im;
}

int preview_write_png(const lightmap_t *lm, const tracer_t *tr, const preview_camera_t *cam,
                      const preview_opts_t *opts, const char *path, rb_err_t *err)
{
    image_t *im = preview_render(lm, tr, cam, opts, err);
    if (!im)
        return RB_EINVAL;
    int rc = image_write_png(im, path, opts ? opts->exposure : 0, err);
    image_free(im);
    return rc;
}
