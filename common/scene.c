/*
 * scene.c - the scene model (scene.h): materials, validated convex polygons,
 * point lights, bounds and the scene-scaled epsilon.
 *
 * Every input face goes through scene_add_face: non-finite or out-of-range
 * faces are dropped here; polydecomp.c cleans, validates and splits the
 * rest into convex planar pieces, which are stored here. scene_finish
 * computes the bounds and has scenedup.c drop duplicate faces and report
 * coincident ones. Vertex normals (OBJ's vn) ride along with their
 * points through the split; the shading normal inside a polygon is their
 * mean value interpolation (scene_interp_normal, shared with phong.c).
 *
 * Cost: a face of n points costs O(n^2) at most (polydecomp.c); the
 * duplicate pass O(P log P) for real levels (scenedup.c).
 */
#include "scene.h"

#include "polydecomp.h"
#include "scenedup.h"

#include <assert.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

scene_t *scene_new(void)
{
    return rb_calloc(1, sizeof(scene_t));
}

void scene_free(scene_t *s)
{
    if (!s)
        return;
    free(s->verts);
    free(s->vnormals);
    free(s->texcoords);
    free(s->polys);
    free(s->poly_face);
    free(s->mats);
    free(s->lights);
    free(s->name);
    for (int i = 0; i < s->nwarnings; i++)
        free(s->warnings[i]);
    free(s);
}

size_t scene_memory(const scene_t *s)
{
    size_t m = sizeof *s;
    m += (size_t)s->cap_verts * sizeof *s->verts;
    m += s->vnormals ? (size_t)s->cap_vnormals * sizeof *s->vnormals : 0;
    m += s->texcoords ? (size_t)s->cap_texcoords * sizeof *s->texcoords : 0;
    m += (size_t)s->cap_polys * sizeof *s->polys;
    m += (size_t)s->cap_poly_face * sizeof *s->poly_face;
    m += (size_t)s->cap_mats * sizeof *s->mats;
    m += (size_t)s->cap_lights * sizeof *s->lights;
    return m;
}

void scene_set_name(scene_t *s, const char *name)
{
    free(s->name);
    s->name = name ? rb_strdup(name) : NULL;
}

static void scene__vwarn(scene_t *s, const char *fmt, va_list ap)
{
    s->warnings_total++;
    if (s->nwarnings >= SCENE_MAX_WARNINGS)
        return;
    char buf[512];
    vsnprintf(buf, sizeof buf, fmt, ap);
    s->warnings[s->nwarnings++] = rb_strdup(buf);
}

void scene_warn(scene_t *s, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    scene__vwarn(s, fmt, ap);
    va_end(ap);
}

void scene_warn_at(scene_t *s, int line, const char *fmt, ...)
{
    char what[400];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(what, sizeof what, fmt, ap);
    va_end(ap);
    if (s->src_faces)
        scene_warn(s, "%s: face %d: %s", s->name ? s->name : "scene", line - 1, what);
    else
        scene_warn(s, "%s:%d: %s", s->name ? s->name : "scene", line, what);
}

const char *scene_src_ref(const scene_t *s, int src_line, char buf[32])
{
    snprintf(buf, 32, s->src_faces ? "face %d" : "line %d", s->src_faces ? src_line - 1 : src_line);
    return buf;
}

int scene_find_material(const scene_t *s, const char *name)
{
    for (int i = 0; i < s->nmats; i++)
        if (!strcmp(s->mats[i].name, name))
            return i;
    return -1;
}

int scene_add_material(scene_t *s, const char *name, vec3_t kd, vec3_t ke)
{
    int i = scene_find_material(s, name);
    if (i >= 0)
        return i;
    if (s->nmats >= SCENE_MAX_MATERIALS)
        return RB_ELIMIT;
    rb_grow(&s->mats, &s->cap_mats, s->nmats + 1, sizeof *s->mats);
    scene_material_t *m = &s->mats[s->nmats];
    memset(m, 0, sizeof *m);
    snprintf(m->name, sizeof m->name, "%s", name);
    if (kd.x > 0.99 || kd.y > 0.99 || kd.z > 0.99) {
        s->stats.clamped_kd++;
        scene_warn(s, "material '%s': Kd above 0.99 clamped to 0.99", m->name);
    }
    m->kd = v3(fmin(fmax(kd.x, 0), 0.99), fmin(fmax(kd.y, 0), 0.99), fmin(fmax(kd.z, 0), 0.99));
    m->ke = v3(fmax(ke.x, 0), fmax(ke.y, 0), fmax(ke.z, 0));
    return s->nmats++;
}

int scene_default_material(scene_t *s)
{
    return scene_add_material(s, "default", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
}

/* ---- storing ------------------------------------------------------------ */

/* v scaled to unit length, or zero if it has none (zero or non-finite).
 * Scaled by its largest component first, so that subnormal or 1e300
 * components normalise too. */
static vec3_t scene__unit(vec3_t v)
{
    if (!v3_finite(v))
        return v3(0, 0, 0);
    double m = fmax(fabs(v.x), fmax(fabs(v.y), fabs(v.z)));
    if (!(m > 0))
        return v3(0, 0, 0);
    v = v3(v.x / m, v.y / m, v.z / m); /* not 1 / m: a subnormal's inverse overflows */
    return v3_scale(v, 1 / v3_len(v));
}

static int scene__given(vec3_t v)
{
    return v.x != 0 || v.y != 0 || v.z != 0;
}

/* The vertex normals of the polygon just stored, from vn (unit or zero,
 * indexed by src; NULL: none given) and facing its front (scene.h's rule
 * for those that do not). */
static void scene__store_normals(scene_t *s, const scene_poly_t *sp, const vec3_t *vn, const int *src)
{
    vec3_t *out = &s->vnormals[sp->first], np = sp->plane.n;
    int given = 0, behind = 0, away = 0;
    for (int k = 0; k < sp->n; k++) {
        out[k] = vn ? vn[src[k]] : v3(0, 0, 0);
        if (!scene__given(out[k]))
            continue;
        double d = v3_dot(out[k], np);
        given++;
        behind += d < 0;
        away += !(d > 0);
    }
    int flip = given > 0 && behind == given;
    for (int k = 0; k < sp->n; k++) {
        if (!scene__given(out[k]))
            out[k] = np;
        else if (flip)
            out[k] = v3_neg(out[k]);
        else if (!(v3_dot(out[k], np) > 0))
            out[k] = np;
    }
    if (flip)
        scene_warn_at(s, sp->src_line, "vertex normals all face away from the face (wound against them?): flipped");
    else if (away)
        scene_warn_at(s, sp->src_line, "%d vertex normal%s facing away from the face replaced by its normal", away,
                      away == 1 ? "" : "s");
}

/* Store one convex planar polygon (already validated); vn and src as
 * scene__store_normals reads them, uv (or NULL) indexed by src too. */
static void scene__store(scene_t *s, const vec3_t *p, const vec3_t *vn, const double (*uv)[2], const int *src, int n,
                         int material, int src_line)
{
    winding_t *w = winding_from_points(p, n);
    rb_grow(&s->verts, &s->cap_verts, s->nverts + n, sizeof *s->verts);
    rb_grow(&s->polys, &s->cap_polys, s->npolys + 1, sizeof *s->polys);
    rb_grow(&s->poly_face, &s->cap_poly_face, s->npolys + 1, sizeof *s->poly_face);
    s->poly_face[s->npolys] = s->stats.input_faces - 1;
    scene_poly_t *sp = &s->polys[s->npolys++];
    sp->first = s->nverts;
    sp->n = n;
    sp->material = material;
    sp->src_line = src_line;
    sp->plane = winding_plane(w);
    sp->area = winding_area(w);
    memcpy(&s->verts[s->nverts], p, (size_t)n * sizeof *p);
    if (s->vnormals) {
        rb_grow(&s->vnormals, &s->cap_vnormals, s->nverts + n, sizeof *s->vnormals);
        scene__store_normals(s, sp, vn, src);
    }
    if (s->texcoords) {
        rb_grow(&s->texcoords, &s->cap_texcoords, s->nverts + n, sizeof *s->texcoords);
        for (int k = 0; k < n; k++) {
            double a = uv ? uv[src[k]][0] : 0, b = uv ? uv[src[k]][1] : 0;
            s->texcoords[s->nverts + k][0] = isfinite(a) ? a : 0;
            s->texcoords[s->nverts + k][1] = isfinite(b) ? b : 0;
        }
    }
    s->nverts += n;
    winding_free(w);
}

/* Create s->vnormals: every polygon's vertices so far get its plane's
 * normal. */
static void scene__start_normals(scene_t *s)
{
    rb_grow(&s->vnormals, &s->cap_vnormals, RB_MAX(s->nverts, 1), sizeof *s->vnormals);
    for (int i = 0; i < s->npolys; i++)
        for (int k = 0; k < s->polys[i].n; k++)
            s->vnormals[s->polys[i].first + k] = s->polys[i].plane.n;
}

/* Create s->texcoords: every vertex so far gets (0, 0). */
static void scene__start_texcoords(scene_t *s)
{
    rb_grow(&s->texcoords, &s->cap_texcoords, RB_MAX(s->nverts, 1), sizeof *s->texcoords);
    memset(s->texcoords, 0, (size_t)RB_MAX(s->nverts, 1) * sizeof *s->texcoords);
}

/* Where the pieces of the face being added go. */
typedef struct scene__piece_ctx {
    scene_t *s;
    const vec3_t *vn; /* per input point, unit or zero; NULL: none */
    const double (*uv)[2]; /* per input point; NULL: none */
    int material, src_line;
} scene__piece_ctx_t;

static void scene__store_piece(void *ud, const vec3_t *p, const int *src, int n)
{
    const scene__piece_ctx_t *c = ud;
    scene__store(c->s, p, c->vn, c->uv, src, n, c->material, c->src_line);
}

static int scene__drop(scene_t *s, int src_line, const char *why)
{
    s->stats.dropped++;
    scene_warn_at(s, src_line, "degenerate face dropped (%s)", why);
    return 0;
}

int scene_add_face(scene_t *s, const vec3_t *p, int n, int material, int src_line)
{
    return scene_add_face_attr(s, p, NULL, NULL, n, material, src_line);
}

int scene_add_face_vn(scene_t *s, const vec3_t *p, const vec3_t *vn, int n, int material, int src_line)
{
    return scene_add_face_attr(s, p, vn, NULL, n, material, src_line);
}

int scene_add_face_attr(scene_t *s, const vec3_t *p, const vec3_t *vn, const double (*uv)[2], int n, int material,
                        int src_line)
{
    if (n > SCENE_MAX_POLY_VERTS)
        return RB_ELIMIT;
    s->stats.input_faces++;
    for (int i = 0; i < n; i++) {
        if (!v3_finite(p[i]))
            return scene__drop(s, src_line, "non-finite coordinate");
        if (fabs(p[i].x) > SCENE_MAX_COORD || fabs(p[i].y) > SCENE_MAX_COORD ||
            fabs(p[i].z) > SCENE_MAX_COORD)
            return scene__drop(s, src_line, "coordinate beyond the 1e30 limit");
    }
    if (n < 3)
        return scene__drop(s, src_line, "fewer than 3 vertices");
    vec3_t *un = NULL;
    if (vn) {
        int any = 0;
        un = rb_malloc((size_t)n * sizeof *un);
        for (int i = 0; i < n; i++)
            any |= scene__given(un[i] = scene__unit(vn[i]));
        if (any && !s->vnormals)
            scene__start_normals(s);
    }
    if (uv && !s->texcoords)
        scene__start_texcoords(s);
    scene__piece_ctx_t c = {s, un, uv, material, src_line};
    polydecomp_result_t r;
    polydecomp_face(p, n, scene__store_piece, &c, &r);
    free(un);
    if (r.pieces == 0)
        return scene__drop(s, src_line, r.why);
    if (r.split) {
        s->stats.split_faces++;
        if (!(r.planar && s->quiet_rounding))
            scene_warn_at(s, src_line, "%s face split into %d %s", r.planar ? "non-convex" : "non-planar",
                          r.pieces, r.planar ? "convex pieces" : "triangles");
    }
    return r.pieces;
}

int scene_add_quad(scene_t *s, vec3_t p0, vec3_t p1, vec3_t p2, vec3_t p3, int m)
{
    vec3_t p[4] = {p0, p1, p2, p3};
    return scene_add_face(s, p, 4, m, 0);
}

int scene_add_box(scene_t *s, vec3_t lo, vec3_t hi, int m, int inward, int skip_mask)
{
    vec3_t c = v3_scale(v3_add(lo, hi), 0.5), h = v3_scale(v3_sub(hi, lo), 0.5);
    int added = 0;
    for (int a = 0; a < 3; a++)
        for (int side = 0; side < 2; side++) {
            if (skip_mask >> (2 * a + side) & 1)
                continue;
            int ua = (a + 1) % 3, va = (a + 2) % 3; /* e_ua x e_va = e_a */
            double sg = side ? 1 : -1;
            vec3_t n = v3(a == 0 ? sg : 0, a == 1 ? sg : 0, a == 2 ? sg : 0);
            vec3_t f = v3_add(c, v3_mul(n, h));
            vec3_t u = v3(ua == 0 ? h.x : 0, ua == 1 ? h.y : 0, ua == 2 ? h.z : 0);
            vec3_t v = v3(va == 0 ? h.x : 0, va == 1 ? h.y : 0, va == 2 ? h.z : 0);
            /* (u, v) is counter-clockwise around +e_a: flip for -e_a, and
             * again for a face looking into the box. */
            if ((sg < 0) != (inward != 0)) {
                vec3_t t = u;
                u = v;
                v = t;
            }
            int r = scene_add_quad(s, v3_sub(v3_sub(f, u), v), v3_sub(v3_add(f, u), v), v3_add(v3_add(f, u), v),
                                   v3_add(v3_sub(f, u), v), m);
            if (r < 0)
                return r;
            added += r;
        }
    return added;
}

int scene_add_light(scene_t *s, vec3_t pos, vec3_t intensity)
{
    if (!v3_finite(pos) || !v3_finite(intensity))
        return RB_EINVAL;
    if (s->nlights >= SCENE_MAX_LIGHTS)
        return RB_ELIMIT;
    rb_grow(&s->lights, &s->cap_lights, s->nlights + 1, sizeof *s->lights);
    memset(&s->lights[s->nlights], 0, sizeof s->lights[s->nlights]);
    s->lights[s->nlights].pos = pos;
    s->lights[s->nlights].intensity = intensity;
    s->nlights++;
    return 0;
}

int scene_add_light_full(scene_t *s, const scene_light_t *l)
{
    if (!v3_finite(l->pos) || !v3_finite(l->intensity) || !v3_finite(l->spot_dir) || !isfinite(l->ref) ||
        !isfinite(l->range) || !isfinite(l->spot_cos) || !isfinite(l->spot_soft_cos) ||
        !(l->angle_floor >= 0 && l->angle_floor <= 1))
        return RB_EINVAL;
    if (l->falloff == SCENE_LIGHT_SUN) {
        if (!v3_finite(l->sun_e) || l->sun_e.x < 0 || l->sun_e.y < 0 || l->sun_e.z < 0 ||
            fabs(v3_len(l->spot_dir) - 1) > 1e-9)
            return RB_EINVAL;
        int rc = scene_add_light(s, l->pos, l->intensity);
        if (rc == 0)
            s->lights[s->nlights - 1] = *l;
        return rc;
    }
    if (l->falloff < SCENE_FALLOFF_INVERSE_SQUARE || l->falloff > SCENE_FALLOFF_NONE ||
        (l->falloff != SCENE_FALLOFF_INVERSE_SQUARE && !(l->ref > 0)) ||
        (l->falloff == SCENE_FALLOFF_LINEAR && !(l->range > 0)))
        return RB_EINVAL;
    double dl = v3_len(l->spot_dir);
    if (dl != 0 && (fabs(dl - 1) > 1e-9 || l->spot_cos < -1 || l->spot_cos > 1 || l->spot_soft_cos < l->spot_cos ||
                    l->spot_soft_cos > 1))
        return RB_EINVAL;
    int rc = scene_add_light(s, l->pos, l->intensity);
    if (rc == 0)
        s->lights[s->nlights - 1] = *l;
    return rc;
}

double scene_light_scale(const scene_light_t *l, vec3_t p)
{
    vec3_t d = v3_sub(p, l->pos);
    double dist = v3_len(d), m = 1;
    if (l->falloff == SCENE_LIGHT_SUN)
        return 1; /* not a point light: rad.c shoots it on its own */
    switch (l->falloff) {
    case SCENE_FALLOFF_LINEAR:
        m = fmax(0, 1 - dist / l->range) * dist * dist / (l->ref * l->ref);
        break;
    case SCENE_FALLOFF_INVERSE:
        m = dist / l->ref;
        break;
    case SCENE_FALLOFF_NONE:
        m = dist * dist / (l->ref * l->ref);
        break;
    default:
        break;
    }
    if (l->spot_dir.x != 0 || l->spot_dir.y != 0 || l->spot_dir.z != 0) {
        double c = dist > 0 ? v3_dot(d, l->spot_dir) / dist : 1;
        if (c < l->spot_cos)
            return 0;
        if (c < l->spot_soft_cos) /* a linear ramp in cos across the soft edge */
            m *= (c - l->spot_cos) / (l->spot_soft_cos - l->spot_cos);
    }
    return m;
}

double scene_light_angle(const scene_light_t *l, double c)
{
    if (l->angle_floor == 0 || !(c > 0))
        return 1;
    return (l->angle_floor + (1 - l->angle_floor) * c) / c;
}

int scene_parse_light(const char *spec, scene_light_t *out, rb_err_t *err)
{
    double v[6];
    const char *p = spec;
    for (int i = 0; i < 6; i++) {
        char *end;
        v[i] = strtod(p, &end);
        if (end == p || !isfinite(v[i]))
            return rb_err_set(err, RB_EINVAL,
                              "--light '%s': value %d is not a number (want X,Y,Z,R,G,B)", spec, i + 1);
        p = end;
        if (i < 5) {
            if (*p != ',')
                return rb_err_set(err, RB_EINVAL, "--light '%s': want 6 comma-separated numbers X,Y,Z,R,G,B", spec);
            p++;
        }
    }
    if (*p)
        return rb_err_set(err, RB_EINVAL, "--light '%s': trailing characters after B", spec);
    if (v[3] < 0 || v[4] < 0 || v[5] < 0)
        return rb_err_set(err, RB_EINVAL, "--light '%s': intensity must not be negative", spec);
    memset(out, 0, sizeof *out);
    out->pos = v3(v[0], v[1], v[2]);
    out->intensity = v3(v[3], v[4], v[5]);
    return 0;
}

static void scene__bounds(scene_t *s)
{
    vec3_t lo = v3(INFINITY, INFINITY, INFINITY), hi = v3(-INFINITY, -INFINITY, -INFINITY);
    for (int i = 0; i < s->nverts; i++) {
        lo = v3_min(lo, s->verts[i]);
        hi = v3_max(hi, s->verts[i]);
    }
    for (int i = 0; i < s->nlights; i++) {
        lo = v3_min(lo, s->lights[i].pos);
        hi = v3_max(hi, s->lights[i].pos);
    }
    s->mins = lo;
    s->maxs = hi;
}

int scene_finish(scene_t *s, rb_err_t *err)
{
    /* Loaders that finish their scene hand it to a bake, which finishes
     * whatever it is given: the second call must change nothing. */
    if (s->finished)
        return 0;
    /* Bounds first: the duplicate test's epsilon is scaled to them. */
    scene__bounds(s);
    if (s->npolys == 0)
        return rb_err_set(err, RB_EEMPTY, "scene has no usable polygons");
    if (s->npolys >= 2) {
        scenedup_find(s);
        scene__bounds(s);
    }
    s->finished = 1;
    return 0;
}

double scene_epsilon(const scene_t *s)
{
    /* A millionth of the scene's size: far above double rounding at any
     * coordinate scale, far below any feature a level would model. */
    double ext = v3_len(v3_sub(s->maxs, s->mins));
    if (!(ext > 0))
        ext = 1;
    return ext * 1e-6;
}

winding_t *scene_poly_winding(const scene_t *s, int i)
{
    assert(i >= 0 && i < s->npolys);
    return winding_from_points(&s->verts[s->polys[i].first], s->polys[i].n);
}

double scene_area(const scene_t *s)
{
    double a = 0;
    for (int i = 0; i < s->npolys; i++)
        a += s->polys[i].area;
    return a;
}

/* ---- shading normals ---------------------------------------------------- */

static vec3_t scene__vert(const scene_t *s, int p, int k)
{
    return s->verts[s->polys[p].first + k];
}

/* tan(alpha / 2) of the angle from a to b (lengths la, lb) signed about n,
 * in whichever form does not cancel. */
static double scene__half_tan(vec3_t a, vec3_t b, double la, double lb, vec3_t n)
{
    double A = v3_dot(v3_cross(a, b), n), D = v3_dot(a, b), rr = la * lb;
    if (D >= 0)
        return A / (rr + D);
    return (rr - D) / A;
}

/* Edge k of the polygon seen from x: the half-angle tangent, or on = 1 if
 * x lies on the edge (f: where, 0 at vertex k, 1 at the next). */
typedef struct scene__edge {
    double t;
    int on;
    double f;
} scene__edge_t;

static scene__edge_t scene__edge(const scene_t *s, int poly, int k, vec3_t x)
{
    const scene_poly_t *P = &s->polys[poly];
    vec3_t a = v3_sub(scene__vert(s, poly, k), x), b = v3_sub(scene__vert(s, poly, (k + 1) % P->n), x);
    double ra = v3_len(a), rb = v3_len(b);
    double A = v3_dot(v3_cross(a, b), P->plane.n), D = v3_dot(a, b);
    scene__edge_t e = {0, 0, 0};
    if (fabs(A) <= 1e-12 * ra * rb && D < 0) {
        e.on = 1;
        e.f = ra / (ra + rb);
        return e;
    }
    e.t = scene__half_tan(a, b, ra, rb, P->plane.n);
    return e;
}

vec3_t scene_interp_normal(const scene_t *s, int poly, const vec3_t *vn, vec3_t p)
{
    const scene_poly_t *P = &s->polys[poly];
    int n = P->n;
    vec3_t x = v3_sub(p, v3_scale(P->plane.n, plane_dist(P->plane, p)));
    double tiny = 1e-9 * sqrt(P->area);
    for (int k = 0; k < n; k++)
        if (v3_dist(scene__vert(s, poly, k), x) <= tiny)
            return vn[k];
    /* mean value weights: w_k = (tan(a_{k-1} / 2) + tan(a_k / 2)) / r_k */
    scene__edge_t prev = scene__edge(s, poly, n - 1, x);
    if (prev.on)
        return v3_norm(v3_add(v3_scale(vn[n - 1], 1 - prev.f), v3_scale(vn[0], prev.f)));
    vec3_t sum = v3(0, 0, 0);
    for (int k = 0; k < n; k++) {
        scene__edge_t e = scene__edge(s, poly, k, x);
        if (e.on) /* on edge k: the blend of its two ends */
            return v3_norm(v3_add(v3_scale(vn[k], 1 - e.f), v3_scale(vn[(k + 1) % n], e.f)));
        double w = (prev.t + e.t) / v3_dist(scene__vert(s, poly, k), x);
        sum = v3_add(sum, v3_scale(vn[k], w));
        prev = e;
    }
    double l = v3_len(sum);
    if (!(l > 0) || v3_dot(sum, P->plane.n) <= 0)
        return P->plane.n;
    return v3_scale(sum, 1 / l);
}

vec3_t scene_shading_normal(const scene_t *s, int poly, vec3_t p)
{
    const scene_poly_t *P = &s->polys[poly];
    if (!s->vnormals)
        return P->plane.n;
    const vec3_t *vn = &s->vnormals[P->first];
    /* a polygon given no normals of its own keeps its plane's, bit for bit */
    int k = 0;
    while (k < P->n && vn[k].x == P->plane.n.x && vn[k].y == P->plane.n.y && vn[k].z == P->plane.n.z)
        k++;
    return k == P->n ? P->plane.n : scene_interp_normal(s, poly, vn, p);
}

vec3_t scene_shading_normal_at(void *ud, int poly, vec3_t p)
{
    return scene_shading_normal(ud, poly, p);
}
