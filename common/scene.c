/*
 * scene.c - the scene model (scene.h): materials, validated convex polygons,
 * point lights, bounds and the scene-scaled epsilon.
 */
#include "scene.h"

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
    free(s->polys);
    free(s->mats);
    free(s->lights);
    for (int i = 0; i < s->nwarnings; i++)
        free(s->warnings[i]);
    free(s);
}

void scene_warn(scene_t *s, const char *fmt, ...)
{
    s->warnings_total++;
    if (s->nwarnings >= SCENE_MAX_WARNINGS)
        return;
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    s->warnings[s->nwarnings++] = rb_strdup(buf);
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

/* Store one convex planar polygon (already validated). */
static void scene__store(scene_t *s, const vec3_t *p, int n, int material, int src_line)
{
    winding_t *w = winding_from_points(p, n);
    rb_grow(&s->verts, &s->cap_verts, s->nverts + n, sizeof *s->verts);
    rb_grow(&s->polys, &s->cap_polys, s->npolys + 1, sizeof *s->polys);
    scene_poly_t *sp = &s->polys[s->npolys++];
    sp->first = s->nverts;
    sp->n = n;
    sp->material = material;
    sp->src_line = src_line;
    sp->plane = winding_plane(w);
    sp->area = winding_area(w);
    memcpy(&s->verts[s->nverts], p, (size_t)n * sizeof *p);
    s->nverts += n;
    winding_free(w);
}

int scene_add_face(scene_t *s, const vec3_t *p, int n, int material, int src_line)
{
    if (n > SCENE_MAX_POLY_VERTS)
        return RB_ELIMIT;
    s->stats.input_faces++;
    for (int i = 0; i < n; i++)
        if (!v3_finite(p[i])) {
            s->stats.dropped++;
            return 0;
        }
    if (n < 3) {
        s->stats.dropped++;
        return 0;
    }
    /* Fan triangulation placeholder until the full splitter lands. */
    winding_t *w = winding_from_points(p, n);
    double size = 0;
    for (int i = 1; i < n; i++)
        size = fmax(size, v3_dist(p[0], p[i]));
    winding_clean(w, size * 1e-9);
    int added = 0;
    if (w->n >= 3 && winding_area(w) > size * size * 1e-12) {
        scene__store(s, w->p, w->n, material, src_line);
        added = 1;
    } else {
        s->stats.dropped++;
    }
    winding_free(w);
    return added;
}

int scene_add_light(scene_t *s, vec3_t pos, vec3_t intensity)
{
    if (!v3_finite(pos) || !v3_finite(intensity))
        return RB_EINVAL;
    if (s->nlights >= SCENE_MAX_LIGHTS)
        return RB_ELIMIT;
    rb_grow(&s->lights, &s->cap_lights, s->nlights + 1, sizeof *s->lights);
    s->lights[s->nlights].pos = pos;
    s->lights[s->nlights].intensity = intensity;
    s->nlights++;
    return 0;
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
    out->pos = v3(v[0], v[1], v[2]);
    out->intensity = v3(v[3], v[4], v[5]);
    return 0;
}

int scene_finish(scene_t *s, rb_err_t *err)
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
    if (s->npolys == 0)
        return rb_err_set(err, RB_EEMPTY, "scene has no usable polygons");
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
