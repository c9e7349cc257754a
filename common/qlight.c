/*
 * qlight.c - the light step of a compiled Quake level (qlight.h).
 *
 * Workload: the bake of the level's faces (bake.h), one luxel pass for
 * style 0 (direct light, bounce, final gather) and one direct-only pass
 * per other style, whose lights are few. Memory: the bake, the luxel
 * atlas (17 bytes a luxel) and the result (8 bytes a luxel with HDR).
 */
#include "qlight.h"

#include "bake.h"
#include "luxel.h"
#include "map.h"
#include "mapscene.h"
#include "phong.h"
#include "rad.h"
#include "scene.h"

#include <float.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#define QLIGHT__MAX_POINTS 1024 /* vertices of one face */
#define QLIGHT__MAX_STYLE 63    /* styles a light may name */

typedef struct qlight__style {
    int style;
    scene_light_t *lights;
    int n, cap;
} qlight__style_t;

/* The level between its scene and its lighting (qlight.h). */
typedef struct qlight_level {
    const bspfile_t *f;
    const qlight_opts_t *o; /* &oc */
    qlight_opts_t oc;     /* the options the scene was made with (materials not kept) */
    qlight_result_t *r;   /* where warnings go: &pending until the lighting */
    qlight_result_t pending;
    void (*progress)(void *, const char *);
    void *ud;
    map_t *ents;          /* the entities lump parsed */
    int *face_input;      /* per bsp face: its scene input face, -1 if not in the scene */
    int *face_poly;       /* per bsp face: the scene polygon holding its grid, -1 none */
    double *face_minlight; /* per bsp face */
    qlight__style_t *styles; /* the styles besides 0 */
    int nstyles;
    int *ent_style;       /* per entity: the style given to it by targetname (0: none) */
    struct qlight__shade *shade; /* phong and dirt (qlight__shade_new) */
} qlight__ctx_t;

static void qlight__say(qlight__ctx_t *c, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void qlight__say(qlight__ctx_t *c, const char *fmt, ...)
{
    if (!c->progress)
        return;
    char line[256];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(line, sizeof line, fmt, ap);
    va_end(ap);
    c->progress(c->ud, line);
}

static void qlight__warn(qlight_result_t *r, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void qlight__warn(qlight_result_t *r, const char *fmt, ...)
{
    if (r->nwarnings >= SCENE_MAX_WARNINGS)
        return;
    char line[256];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(line, sizeof line, fmt, ap);
    va_end(ap);
    r->warnings = rb_realloc(r->warnings, (size_t)(r->nwarnings + 1) * sizeof *r->warnings);
    r->warnings[r->nwarnings++] = rb_strdup(line);
}

/* ---- the scene ---------------------------------------------------------------------- */

/* What a Quake face with no texture name is: a file compiled without its
 * wad keeps no names, but qbsp marked its sky and liquid faces special
 * (TEX_SPECIAL) and put the contents behind them in the tree -- sky or a
 * liquid -- so the leaf just behind the face's centre tells. */
enum { QLIGHT__SOLID, QLIGHT__SKY, QLIGHT__LIQUID };

static int qlight__unnamed(const bspfile_t *f, int face)
{
    if (!(f->texinfo[f->faces[face].texinfo].flags & 1))
        return QLIGHT__SOLID;
    vec3_t pts[QLIGHT__MAX_POINTS];
    int n = bspfile_face_points(f, face, pts, QLIGHT__MAX_POINTS);
    if (n < 3)
        return QLIGHT__SOLID;
    vec3_t c = v3(0, 0, 0);
    for (int i = 0; i < n; i++)
        c = v3_add(c, pts[i]);
    c = v3_scale(c, 1.0 / n);
    vec3_t nrm = f->planes[f->faces[face].plane].n;
    if (f->faces[face].side)
        nrm = v3_neg(nrm);
    int leaf = bspfile_point_leaf(f, v3_sub(c, v3_scale(nrm, 0.5)));
    int ct = leaf >= 0 && leaf < f->nleafs ? f->leafs[leaf].contents : -2;
    return ct == -6 ? QLIGHT__SKY : (ct == -3 || ct == -4 || ct == -5) ? QLIGHT__LIQUID : QLIGHT__SOLID;
}

/* The face's texture name: the file's, or for an unnamed special face what
 * it is ("(sky)", "(liquid)"), so that materials tell them apart. */
static const char *qlight__texname(const bspfile_t *f, int face)
{
    const char *n = f->texinfo[f->faces[face].texinfo].name;
    if (n[0] || f->format == BSPFILE_IBSP38)
        return n;
    int k = qlight__unnamed(f, face);
    return k == QLIGHT__SKY ? "(sky)" : k == QLIGHT__LIQUID ? "(liquid)" : n;
}

/* Liquids: no lightmap, and no occluder either (light reaches the floor
 * of a pool, as the light tools let it). */
static int qlight__liquid(const bspfile_t *f, int face)
{
    const char *n = qlight__texname(f, face);
    if (f->format == BSPFILE_IBSP38)
        return (f->texinfo[f->faces[face].texinfo].flags & 0x38) != 0; /* SURF_WARP | TRANS33 | TRANS66 */
    return n[0] == '*' || !strcmp(n, "(liquid)");
}

static int qlight__sky(const bspfile_t *f, int face)
{
    if (f->format == BSPFILE_IBSP38)
        return (f->texinfo[f->faces[face].texinfo].flags & 0x4) != 0; /* SURF_SKY */
    const char *n = qlight__texname(f, face);
    return !strncasecmp(n, "sky", 3) || !strcmp(n, "(sky)");
}

/* Per model: 1 if its faces are left out (a trigger's: invisible in the
 * game, and they would cast shadows). */
static char *qlight__skipped_models(const qlight__ctx_t *c)
{
    const bspfile_t *f = c->f;
    char *skip = rb_calloc((size_t)RB_MAX(f->nmodels, 1), 1);
    for (int e = 0; c->ents && e < c->ents->nents; e++) {
        const char *model = map_value(c->ents, e, "model");
        if (!model || model[0] != '*')
            continue;
        int k = atoi(model + 1);
        if (k > 0 && k < f->nmodels && !strncmp(map_classname(c->ents, e), "trigger_", 8))
            skip[k] = 1;
    }
    return skip;
}

/* The material of a face's texture: the materials file, else the
 * texture's mean colour, else grey; sky reflects nothing. */
static int qlight__material(qlight__ctx_t *c, scene_t *s, int face)
{
    const bspfile_t *f = c->f;
    const char *name = qlight__texname(f, face);
    int mi = scene_find_material(s, name);
    if (mi >= 0)
        return mi;
    vec3_t kd, ke;
    int rule = materials_lookup(c->o->materials, name, &kd, &ke);
    int tex = f->format == BSPFILE_IBSP38 ? -1 : f->texinfo[f->faces[face].texinfo].miptex;
    if (rule < 0 && tex >= 0 && tex < f->ntextures && f->textures[tex].has_pixels)
        kd = f->textures[tex].mean;
    if (rule < 0 && qlight__sky(f, face))
        kd = v3(0, 0, 0);
    double bs = c->o->bounce_scale > 0 ? c->o->bounce_scale : 1;
    kd = v3_min(v3_scale(kd, bs), v3(0.99, 0.99, 0.99));
    mi = scene_add_material(s, name, kd, ke);
    if (mi >= 0)
        s->mats[mi].sky = qlight__sky(f, face);
    return mi;
}

/* A compiled face is convex by construction (qbsp clips it from a
 * brush's convex side), but its points are stored as floats: a point on
 * a straight edge may land a float's rounding inside the line through its
 * neighbours (E1M1: 14 faces, each by about 3e-5 units), and the scene
 * then splits the face into exact convex pieces. That split is harmless
 * and not the mapper's to mend, so it is not warned about: 1 if every
 * point that turns against fn lies closer to the line through its
 * neighbours than a few floats' rounding at the face's coordinates (at
 * least QLIGHT__STRAIGHT units). Dropping those points instead was tried:
 * it moved E1M1's light by 1.7 bytes RMS, up to 20 on a face beside one. */
#define QLIGHT__STRAIGHT 1e-3
static int qlight__rounding_only(const vec3_t *pts, int n, vec3_t fn)
{
    double big = 0;
    for (int i = 0; i < n; i++)
        big = fmax(big, fmax(fabs(pts[i].x), fmax(fabs(pts[i].y), fabs(pts[i].z))));
    double tol = fmax(QLIGHT__STRAIGHT, 64 * FLT_EPSILON * big);
    for (int i = 0; i < n; i++) {
        vec3_t a = pts[(i + n - 1) % n], b = pts[i], c = pts[(i + 1) % n];
        vec3_t cr = v3_cross(v3_sub(b, a), v3_sub(c, b));
        double ac = v3_len(v3_sub(c, a));
        if (v3_dot(cr, fn) < 0 && !(ac > 0 && v3_len(cr) / ac < tol))
            return 0;
    }
    return 1;
}

/* Every face of every model but triggers' and liquids' as a polygon,
 * counter-clockwise seen from its front. */
static int qlight__scene(qlight__ctx_t *c, scene_t *s, rb_err_t *err)
{
    const bspfile_t *f = c->f;
    char *skip = qlight__skipped_models(c);
    vec3_t *pts = rb_malloc(QLIGHT__MAX_POINTS * sizeof *pts);
    int rc = 0, input = 0;
    for (int k = 0; k < f->nfaces; k++)
        c->face_input[k] = -1;
    for (int m = 0; m < f->nmodels && rc == 0; m++) {
        if (skip[m])
            continue;
        const bspfile_model_t *M = &f->models[m];
        for (int k = M->firstface; k < M->firstface + M->numfaces && rc == 0; k++) {
            if (c->face_input[k] >= 0 || qlight__liquid(f, k))
                continue;
            int n = bspfile_face_points(f, k, pts, QLIGHT__MAX_POINTS);
            if (n < 3) {
                qlight__warn(c->r, "%s: face %d has %d vertices: not lit", f->name, k, n);
                continue;
            }
            const bspfile_face_t *F = &f->faces[k];
            vec3_t fn = f->planes[F->plane].n;
            if (F->side)
                fn = v3_neg(fn);
            vec3_t nw = v3(0, 0, 0); /* Newell's normal of the winding as stored */
            for (int i = 0; i < n; i++) {
                vec3_t a = pts[i], b = pts[(i + 1) % n];
                nw.x += (a.y - b.y) * (a.z + b.z);
                nw.y += (a.z - b.z) * (a.x + b.x);
                nw.z += (a.x - b.x) * (a.y + b.y);
            }
            if (v3_dot(nw, fn) < 0)
                for (int i = 0; i < n / 2; i++) {
                    vec3_t t = pts[i];
                    pts[i] = pts[n - 1 - i];
                    pts[n - 1 - i] = t;
                }
            int mi = qlight__material(c, s, k);
            if (mi < 0) {
                rc = rb_err_set(err, RB_ELIMIT, "%s: more than %d textures", f->name, SCENE_MAX_MATERIALS);
                break;
            }
            c->face_input[k] = input++;
            s->quiet_rounding = qlight__rounding_only(pts, n, fn);
            int added = scene_add_face(s, pts, n, mi, k + 1);
            s->quiet_rounding = 0;
            if (added < 0)
                rc = rb_err_set(err, added, "%s: face %d: rejected", f->name, k);
        }
    }
    free(pts);
    free(skip);
    return rc;
}

/* ---- lights and styles ---------------------------------------------------------------- */

static qlight__style_t *qlight__style(qlight__ctx_t *c, int style)
{
    for (int i = 0; i < c->nstyles; i++)
        if (c->styles[i].style == style)
            return &c->styles[i];
    c->styles = rb_realloc(c->styles, (size_t)(c->nstyles + 1) * sizeof *c->styles);
    qlight__style_t *S = &c->styles[c->nstyles++];
    memset(S, 0, sizeof *S);
    S->style = style;
    return S;
}

static double qlight__range(const qlight_opts_t *o)
{
    return o->physical ? 1 : o->range_scale > 0 ? o->range_scale : QLIGHT_RANGESCALE;
}

/* Lights into s; those of a style other than 0 moved out of it into
 * their style (the solution carries style 0 only). */
static int qlight__lights(qlight__ctx_t *c, scene_t *s, rb_err_t *err)
{
    const map_t *m = c->ents;
    if (!m)
        return 0;
    map_light_opts_t lo = {.angle_floor = c->o->physical ? 0 : 1 - QLIGHT_ANGLESCALE};
    int *light_ent = NULL;
    int rc = map_add_lights(s, m, 0, &lo, &light_ent, err);
    if (rc < 0) {
        free(light_ent);
        return rc;
    }
    /* Switchable lights: a style per targetname, in the order of the file. */
    int next = QLIGHT_FIRST_SWITCHABLE;
    c->ent_style = rb_calloc((size_t)RB_MAX(m->nents, 1), sizeof *c->ent_style);
    int keep = 0;
    for (int l = 0; l < s->nlights; l++) {
        scene_light_t L = s->lights[l];
        int e = light_ent[l], style = 0;
        if (L.falloff == SCENE_LIGHT_SUN)
            L.angle_floor = lo.angle_floor; /* Quake's tools scale sunlight by anglescale too */
        if (!c->o->physical && L.falloff != SCENE_LIGHT_SUN)
            L.intensity = v3_scale(L.intensity, qlight__range(c->o));
        if (c->o->physical && L.falloff != SCENE_LIGHT_SUN) {
            /* The physical model: the light's value as an inverse-square
             * intensity (docs/map.md: I = 128 pi L), Lambert's cosine. */
            L.falloff = SCENE_FALLOFF_INVERSE_SQUARE;
            L.ref = 0;
            L.angle_floor = 0;
        }
        if (e >= 0) {
            double v[1];
            const char *tn = map_value(m, e, "targetname");
            if (map_numbers(m, e, "style", v, 1) == 1 && v[0] >= 1 && v[0] <= QLIGHT__MAX_STYLE) {
                style = (int)v[0];
            } else if (tn && *tn) {
                for (int p = 0; p < e && !style; p++) { /* an earlier light of the same name */
                    const char *pn = map_value(m, p, "targetname");
                    if (c->ent_style[p] && pn && !strcmp(pn, tn))
                        style = c->ent_style[p];
                }
                if (!style) {
                    if (next > QLIGHT__MAX_STYLE) {
                        qlight__warn(c->r, "%s: light %d (targetname %s): more than %d switchable styles: always on",
                                     c->f->name, e, tn, QLIGHT__MAX_STYLE - QLIGHT_FIRST_SWITCHABLE + 1);
                    } else {
                        style = next++;
                    }
                }
                c->ent_style[e] = style;
            }
        }
        if (style == 0) {
            s->lights[keep++] = L;
            continue;
        }
        qlight__style_t *S = qlight__style(c, style);
        rb_grow(&S->lights, &S->cap, S->n + 1, sizeof *S->lights);
        S->lights[S->n++] = L;
    }
    s->nlights = keep;
    free(light_ent);
    return 0;
}

/* The entities text with "style" "N" written into each switchable light
 * that has none (the game switches the style its entity names). NULL if
 * nothing changes. */
static char *qlight__entities(const qlight__ctx_t *c)
{
    const map_t *m = c->ents;
    int any = 0;
    for (int e = 0; m && e < m->nents; e++)
        any |= c->ent_style[e] >= QLIGHT_FIRST_SWITCHABLE && !map_value(m, e, "style");
    if (!any)
        return NULL;
    const char *t = c->f->entities;
    size_t n = c->f->entities_len, cap = n + 64 * (size_t)m->nents + 1, len = 0;
    char *out = rb_malloc(cap);
    int depth = 0, ent = -1, quoted = 0;
    for (size_t i = 0; i < n; i++) {
        char ch = t[i];
        if (quoted) {
            quoted = ch != '"';
        } else if (ch == '"') {
            quoted = 1;
        } else if (ch == '{' && depth++ == 0) {
            ent++;
        } else if (ch == '}' && depth > 0 && --depth == 0 && ent >= 0 && ent < m->nents &&
                   c->ent_style[ent] >= QLIGHT_FIRST_SWITCHABLE && !map_value(m, ent, "style")) {
            len += (size_t)snprintf(out + len, cap - len, "\"style\" \"%d\"\n", c->ent_style[ent]);
        }
        out[len++] = ch;
    }
    out[len] = 0;
    return out;
}

/* ---- the grid ---------------------------------------------------------------------------- */

/* Face k's luxel grid in world space on its plane: luxel (i, j) at
 * o + i du + j dv, where the texture axes put texture coordinates
 * (texmins + 16 i, texmins + 16 j). 0, or -1 if the axes lie in the
 * face's normal (no grid). */
static int qlight__grid(const bspfile_t *f, int k, const int texmins[2], lightmap_grid_t *g)
{
    const bspfile_face_t *F = &f->faces[k];
    const bspfile_texinfo_t *T = &f->texinfo[F->texinfo];
    const bspfile_plane_t *P = &f->planes[F->plane];
    vec3_t a = v3(T->vecs[0][0], T->vecs[0][1], T->vecs[0][2]);
    vec3_t b = v3(T->vecs[1][0], T->vecs[1][1], T->vecs[1][2]);
    vec3_t n = P->n;
    double det = v3_dot(a, v3_cross(b, n));
    if (!(fabs(det) > 1e-12 * v3_len(a) * v3_len(b)))
        return -1;
    /* Cramer: p = ((s - a3) (b x n) + (t - b3) (n x a) + d (a x b)) / det */
    vec3_t bn = v3_scale(v3_cross(b, n), 1 / det), na = v3_scale(v3_cross(n, a), 1 / det);
    vec3_t ab = v3_scale(v3_cross(a, b), P->d / det);
    double s0 = texmins[0] - T->vecs[0][3], t0 = texmins[1] - T->vecs[1][3];
    g->o = v3_add(v3_add(v3_scale(bn, s0), v3_scale(na, t0)), ab);
    g->du = v3_scale(bn, 16);
    g->dv = v3_scale(na, 16);
    return 0;
}

/* ---- quantising ----------------------------------------------------------------------------- */

static uint8_t qlight__byte(double B)
{
    if (!(B > 0))
        return 0;
    return B >= 255 ? 255 : (uint8_t)(B + 0.5);
}

void qlight_lit_name(const char *bsp, char *out, size_t n)
{
    size_t l = strlen(bsp);
    if (l > 4 && !strcasecmp(bsp + l - 4, ".bsp"))
        l -= 4;
    snprintf(out, n, "%.*s.lit", (int)l, bsp);
}

uint32_t qlight_e5bgr9(double r, double g, double b)
{
    /* Shared exponent, 9-bit mantissas, bias 15 (OpenGL's RGB9_E5). */
    r = r > 0 ? r : 0, g = g > 0 ? g : 0, b = b > 0 ? b : 0;
    double mx = fmax(r, fmax(g, b));
    if (!(mx > 0))
        return 0;
    int e = (int)floor(log2(mx)) + 1 + 15; /* so that mx / 2^(e-15-9) < 512 */
    if (e < 0)
        e = 0;
    if (e > 31)
        e = 31;
    double scale = ldexp(1.0, e - 15 - 9);
    if (floor(mx / scale + 0.5) > 511 && e < 31)
        scale = ldexp(1.0, ++e - 15 - 9);
    uint32_t ri = (uint32_t)fmin(511, floor(r / scale + 0.5)), gi = (uint32_t)fmin(511, floor(g / scale + 0.5));
    uint32_t bi = (uint32_t)fmin(511, floor(b / scale + 0.5));
    return ((uint32_t)e << 27) | (bi << 18) | (gi << 9) | ri;
}

static int qlight__dcmp(const void *x, const void *y)
{
    double a = *(const double *)x, b = *(const double *)y;
    return a < b ? -1 : a > b;
}

/* ---- the whole step ---------------------------------------------------------------------------- */

/* The luxels of face k in lm (its polygon's chart), Quake brightness. */
static vec3_t qlight__luxel(const lightmap_t *lm, int poly, int i, int j)
{
    const lightmap_chart_t *ch = &lm->charts[poly];
    const float *px = image_at(lm->atlas, ch->x + i, ch->y + j);
    return v3(128.0 * px[0], 128.0 * px[1], 128.0 * px[2]);
}

/* ---- phong and dirt ------------------------------------------------------------------------ */

/* What the luxel passes take from the keys of docs/light.md: the phong
 * normals of the models with _phong / _phong_angle, the dirt settings
 * (command line over worldspawn over the defaults) and the polygons of
 * models with _dirt -1. */
typedef struct qlight__shade {
    phong_t *phong;      /* NULL: no model is phong shaded */
    int dirt;            /* dirt on for every light that does not opt out */
    dirt_opts_t dopt;
    double scale, gain;
    uint8_t *dirt_off;   /* per polygon, or NULL */
} qlight__shade_t;

/* The entity of brush model k (worldspawn for 0), or -1. */
static int qlight__model_ent(const qlight__ctx_t *c, int k)
{
    if (k == 0)
        return c->ents && c->ents->nents > 0 ? 0 : -1;
    for (int e = 1; c->ents && e < c->ents->nents; e++) {
        const char *model = map_value(c->ents, e, "model");
        if (model && model[0] == '*' && atoi(model + 1) == k)
            return e;
    }
    return -1;
}

static double qlight__key(const qlight__ctx_t *c, int e, const char *key, double dflt)
{
    double v[1];
    return e >= 0 && c->ents && map_numbers(c->ents, e, key, v, 1) == 1 ? v[0] : dflt;
}

static qlight__shade_t *qlight__shade_new(qlight__ctx_t *c, const scene_t *S, rb_err_t *err)
{
    const bspfile_t *f = c->f;
    const qlight_opts_t *o = c->o;
    qlight__shade_t *sh = rb_calloc(1, sizeof *sh);
    sh->dirt = o->dirt > 0 || qlight__key(c, 0, "_dirt", 0) > 0;
    double d = qlight__key(c, 0, "_dirtdepth", 0), a = qlight__key(c, 0, "_dirtangle", 0);
    sh->dopt.depth = o->dirt_depth > 0 ? o->dirt_depth : d > 0 ? d : DIRT_DEFAULT_DEPTH;
    sh->dopt.angle = o->dirt_angle > 0 ? o->dirt_angle : a > 0 ? a : DIRT_DEFAULT_ANGLE;
    double sc = qlight__key(c, 0, "_dirtscale", 0), g = qlight__key(c, 0, "_dirtgain", 0);
    sh->scale = o->dirt_scale > 0 ? o->dirt_scale : sc > 0 ? sc : 1;
    sh->gain = o->dirt_gain > 0 ? o->dirt_gain : g > 0 ? g : 1;
    /* _dirtmode 0 / 1 (ordered / random): one stratified, jittered
     * pattern serves both (dirt.h). Per model: its phong group and angle,
     * and whether it takes dirt. */
    int *group = rb_malloc((size_t)RB_MAX(S->npolys, 1) * sizeof *group);
    double *angle = rb_calloc((size_t)RB_MAX(S->npolys, 1), sizeof *angle);
    int *input_face = rb_malloc((size_t)RB_MAX(S->stats.input_faces, 1) * sizeof *input_face);
    int *face_model = rb_calloc((size_t)RB_MAX(f->nfaces, 1), sizeof *face_model);
    double *model_angle = rb_calloc((size_t)RB_MAX(f->nmodels, 1), sizeof *model_angle);
    uint8_t *model_nodirt = rb_calloc((size_t)RB_MAX(f->nmodels, 1), 1);
    int any_phong = 0, any_nodirt = 0;
    for (int k = 0; k < f->nmodels; k++) {
        int e = qlight__model_ent(c, k);
        double pa = qlight__key(c, e, "_phong_angle", 0);
        model_angle[k] = pa > 0 ? pa : qlight__key(c, e, "_phong", 0) > 0 ? PHONG_DEFAULT_ANGLE : 0;
        model_nodirt[k] = k > 0 && qlight__key(c, e, "_dirt", 0) < 0;
        any_phong |= model_angle[k] > 0;
        any_nodirt |= model_nodirt[k];
        for (int j = f->models[k].firstface; j < f->models[k].firstface + f->models[k].numfaces; j++)
            if (j >= 0 && j < f->nfaces)
                face_model[j] = k;
    }
    for (int i = 0; i < S->stats.input_faces; i++)
        input_face[i] = -1;
    for (int k = 0; k < f->nfaces; k++)
        if (c->face_input[k] >= 0 && c->face_input[k] < S->stats.input_faces)
            input_face[c->face_input[k]] = k;
    if (any_nodirt)
        sh->dirt_off = rb_calloc((size_t)RB_MAX(S->npolys, 1), 1);
    for (int p = 0; p < S->npolys; p++) {
        int in = S->poly_face[p], k = in >= 0 && in < S->stats.input_faces ? input_face[in] : -1;
        int mdl = k >= 0 ? face_model[k] : -1;
        group[p] = mdl >= 0 && model_angle[mdl] > 0 ? mdl : -1;
        angle[p] = mdl >= 0 ? model_angle[mdl] : 0;
        if (sh->dirt_off && mdl >= 0)
            sh->dirt_off[p] = model_nodirt[mdl];
    }
    if (any_phong)
        sh->phong = phong_new(S, group, angle, err);
    free(group);
    free(angle);
    free(input_face);
    free(face_model);
    free(model_angle);
    free(model_nodirt);
    if (any_phong && !sh->phong) {
        free(sh->dirt_off);
        free(sh);
        return NULL;
    }
    return sh;
}

static void qlight__shade_free(qlight__shade_t *sh)
{
    if (!sh)
        return;
    phong_free(sh->phong);
    free(sh->dirt_off);
    free(sh);
}

/* Phong and dirt into a pass's options for its n lights L; returns the
 * per-light dirt responses lo now points at (free it after the pass), or
 * NULL if no light of the pass uses dirt. */
static direct_dirt_t *qlight__shade_pass(const qlight__shade_t *sh, const scene_light_t *L, int n, luxel_opts_t *lo)
{
    if (sh->phong) {
        lo->normal_at = phong_normal_at;
        lo->normal_ud = sh->phong;
    }
    direct_dirt_t *dd = rb_calloc((size_t)RB_MAX(n, 1), sizeof *dd);
    int any = 0;
    for (int l = 0; l < n; l++) {
        if (!(L[l].dirt > 0 || (L[l].dirt == 0 && sh->dirt)))
            continue;
        dd[l].scale = L[l].dirt_scale > 0 ? L[l].dirt_scale : sh->scale;
        dd[l].gain = L[l].dirt_gain > 0 ? L[l].dirt_gain : sh->gain;
        any = 1;
    }
    if (!any) {
        free(dd);
        return NULL;
    }
    lo->dirt = &sh->dopt;
    lo->light_dirt = dd;
    lo->dirt_off = sh->dirt_off;
    return dd;
}

static lightmap_t *qlight__pass(qlight__ctx_t *c, const bake_t *b, const rad_state_t *st, const lightmap_grid_t *grid,
                                const qlight__style_t *S, luxel_stats_t *ls, rb_err_t *err)
{
    const qlight_opts_t *o = c->o;
    luxel_opts_t lo = {
        .extra = o->extra,
        .threads = o->threads,
        .seed = o->seed ? o->seed : 1,
        .gather = o->gather < 0 ? 0 : o->gather > 0 ? o->gather : LUXEL_GATHER,
        .incident = 1,
        .grid = grid,
        .part = o->part,
    };
    if (S || o->no_bounce)
        lo.no_bounce = 1;
    if (S) {
        lo.lights = S->lights;
        lo.nlights = S->n;
        lo.no_emitters = 1;
    }
    direct_dirt_t *dd = qlight__shade_pass(c->shade, S ? S->lights : b->scene->lights, S ? S->n : b->scene->nlights, &lo);
    lightmap_t *lm = luxel_lightmap(b->scene, b->bsp, b->pvs, b->patches, b->tracer, st->radiance, 16, &lo, ls, err);
    free(dd);
    return lm;
}

/* grid, less the polygons no light of S can reach: behind every one of
 * them, or beyond a linear light's range (its distance to the polygon's
 * bounding sphere). */
static lightmap_grid_t *qlight__reach(const scene_t *s, const lightmap_grid_t *grid, const qlight__style_t *S)
{
    lightmap_grid_t *g = rb_malloc((size_t)RB_MAX(s->npolys, 1) * sizeof *g);
    for (int p = 0; p < s->npolys; p++) {
        g[p] = grid[p];
        if (!g[p].w)
            continue;
        const scene_poly_t *P = &s->polys[p];
        vec3_t ctr = v3(0, 0, 0);
        for (int k = 0; k < P->n; k++)
            ctr = v3_add(ctr, s->verts[P->first + k]);
        ctr = v3_scale(ctr, 1.0 / P->n);
        double rad = 0;
        for (int k = 0; k < P->n; k++)
            rad = fmax(rad, v3_dist(ctr, s->verts[P->first + k]));
        int reached = 0;
        for (int l = 0; l < S->n && !reached; l++) {
            const scene_light_t *L = &S->lights[l];
            if (plane_dist(P->plane, L->pos) <= 0)
                continue;
            reached = L->falloff != SCENE_FALLOFF_LINEAR || v3_dist(L->pos, ctr) - rad <= L->range;
        }
        if (!reached)
            g[p].w = g[p].h = 0;
    }
    return g;
}

static void qlight__level_clear(qlight__ctx_t *c)
{
    for (int i = 0; i < c->nstyles; i++)
        free(c->styles[i].lights);
    free(c->styles);
    free(c->ent_style);
    free(c->face_input);
    free(c->face_poly);
    free(c->face_minlight);
    map_free(c->ents);
    qlight_result_free(&c->pending);
}

qlight_level_t *qlight_level_new(const bspfile_t *f, const qlight_opts_t *o, scene_t **scene, rb_err_t *err)
{
    *scene = NULL;
    qlight__ctx_t *c = rb_calloc(1, sizeof *c);
    c->f = f;
    if (o)
        c->oc = *o;
    c->o = &c->oc;
    c->r = &c->pending;
    int nf = f->nfaces, rc = 0;
    if (f->entities_len > 0)
        rc = map_parse_mem(f->entities, f->entities_len, f->name, &c->ents, err);
    c->face_input = rb_malloc((size_t)RB_MAX(nf, 1) * sizeof *c->face_input);
    c->face_poly = rb_malloc((size_t)RB_MAX(nf, 1) * sizeof *c->face_poly);
    c->face_minlight = rb_calloc((size_t)RB_MAX(nf, 1), sizeof *c->face_minlight);
    scene_t *s = scene_new();
    scene_set_name(s, f->name);
    s->src_faces = 1; /* warnings name faces by their index in the faces lump */
    if (rc == 0)
        rc = qlight__scene(c, s, err);
    if (rc == 0)
        rc = qlight__lights(c, s, err);
    c->oc.materials = NULL; /* used by the scene only; not kept */
    if (rc < 0) {
        scene_free(s);
        qlight__level_clear(c);
        free(c);
        return NULL;
    }
    *scene = s;
    return c;
}

void qlight_level_free(qlight_level_t *L)
{
    if (!L)
        return;
    qlight__level_clear(L);
    free(L);
}

const bspfile_t *qlight_level_file(const qlight_level_t *L)
{
    return L->f;
}


/* ---- the file's own tree and PVS ------------------------------------------------------ */

bsp_t *qlight_level_tree(const qlight_level_t *c, const scene_t *s, rb_err_t *err)
{
    const bspfile_t *f = c->f;
    if (f->nmodels < 1 || f->nleafs < 1)
        return rb_err_set(err, RB_EPARSE, "%s: no world model to take the tree from", f->name), NULL;
    plane_t *pl = rb_malloc((size_t)RB_MAX(f->nplanes, 1) * sizeof *pl);
    for (int i = 0; i < f->nplanes; i++)
        pl[i] = (plane_t){f->planes[i].n, f->planes[i].d};
    bsp_given_node_t *nodes = rb_malloc((size_t)RB_MAX(f->nnodes, 1) * sizeof *nodes);
    int *face_node = rb_malloc((size_t)RB_MAX(f->nfaces, 1) * sizeof *face_node);
    for (int k = 0; k < f->nfaces; k++)
        face_node[k] = -1;
    for (int i = 0; i < f->nnodes; i++) {
        const bspfile_node_t *n = &f->nodes[i];
        nodes[i] = (bsp_given_node_t){.plane = n->plane, .child = {n->children[0], n->children[1]}};
        for (int k = n->firstface; k < n->firstface + n->numfaces; k++)
            face_node[k] = i;
    }
    int *solid = rb_malloc((size_t)f->nleafs * sizeof *solid);
    /* solid and sky are outside the level (Quake 2: CONTENTS_SOLID) */
    for (int l = 0; l < f->nleafs; l++) {
        int ct = f->leafs[l].contents;
        solid[l] = f->format == BSPFILE_IBSP38 ? (ct & 1) != 0 : (ct == -2 || ct == -6);
    }
    /* the input face of each scene polygon back to its file face */
    int *input_face = rb_malloc((size_t)RB_MAX(f->nfaces, 1) * sizeof *input_face);
    for (int k = 0; k < f->nfaces; k++)
        if (c->face_input[k] >= 0)
            input_face[c->face_input[k]] = k;
    int *poly_node = rb_malloc((size_t)RB_MAX(s->npolys, 1) * sizeof *poly_node);
    for (int p = 0; p < s->npolys; p++) {
        int in = s->poly_face[p];
        poly_node[p] = in >= 0 && in < f->nfaces ? face_node[input_face[in]] : -1;
    }
    bsp_given_t g = {.planes = pl,
                     .nplanes = f->nplanes,
                     .nodes = nodes,
                     .nnodes = f->nnodes,
                     .root = f->models[0].headnode,
                     .leaf_solid = solid,
                     .nleaves = f->nleafs,
                     .shared_leaf = 0,
                     .poly_node = poly_node};
    bsp_t *b = bsp_adopt(s, &g, err);
    if (!b) {
        char msg[sizeof err->msg];
        snprintf(msg, sizeof msg, "%s", err->msg);
        rb_err_set(err, RB_EPARSE, "%s: lump nodes: %s", f->name, msg);
    }
    free(pl);
    free(nodes);
    free(face_node);
    free(solid);
    free(input_face);
    free(poly_node);
    return b;
}

typedef struct qlight__vis {
    const bspfile_t *f;
    uint8_t *file_row;
    int file_bytes;
} qlight__vis_t;

/* The row of leaf l in the tree's numbering (every leaf of the file) from
 * the file's visdata: Quake's rows skip leaf 0 (bit j is leaf j + 1);
 * Quake 2's are per cluster. */
static int qlight__vis_row(void *ud, int l, uint8_t *bits, int row_bytes)
{
    qlight__vis_t *v = ud;
    const bspfile_t *f = v->f;
    if (f->format == BSPFILE_IBSP38) {
        int cl = f->leafs[l].cluster;
        if (cl < 0)
            return 0; /* outside every cluster: sees nothing but itself */
        if (bspfile_cluster_pvs(f, cl, v->file_row, v->file_bytes) < 0)
            return -1;
        for (int m = 0; m < f->nleafs; m++) {
            int cm = f->leafs[m].cluster;
            if (cm >= 0 && (v->file_row[cm >> 3] >> (cm & 7) & 1))
                bits[m >> 3] |= (uint8_t)(1u << (m & 7));
        }
        return 0;
    }
    if (l == 0 || l > f->models[0].visleafs)
        return 0; /* the shared solid leaf; brush models' own leaves */
    if (bspfile_leaf_pvs(f, l, v->file_row, v->file_bytes) < 0)
        return -1;
    for (int j = 0; j < f->models[0].visleafs && j + 1 < f->nleafs; j++)
        if (v->file_row[j >> 3] >> (j & 7) & 1)
            bits[(j + 1) >> 3] |= (uint8_t)(1u << ((j + 1) & 7));
    (void)row_bytes;
    return 0;
}

pvs_t *qlight_level_pvs(const qlight_level_t *c, const bsp_t *b, rb_err_t *err)
{
    const bspfile_t *f = c->f;
    qlight__vis_t v = {.f = f};
    v.file_bytes = f->format == BSPFILE_IBSP38 ? (f->nclusters + 7) / 8 : (f->models[0].visleafs + 7) / 8;
    v.file_row = rb_malloc((size_t)RB_MAX(v.file_bytes, 1));
    pvs_t *pv = pvs_from_rows(b, qlight__vis_row, &v, err);
    free(v.file_row);
    if (!pv) {
        char msg[sizeof err->msg];
        snprintf(msg, sizeof msg, "%s", err->msg);
        rb_err_set(err, RB_EPARSE, "%s: lump visibility: %s", f->name, msg);
    }
    return pv;
}

/* Each lit face's grid on its polygon of b's scene; face_poly and
 * face_minlight filled. */
static lightmap_grid_t *qlight__grids(qlight__ctx_t *c, const scene_t *S)
{
    const bspfile_t *f = c->f;
    const qlight_opts_t *o = c->o;
    int nf = f->nfaces;
    /* A face the scene split keeps its grid on one piece; the others'
     * points are reached as EDGE texels of the same surface. */
    lightmap_grid_t *grid = rb_calloc((size_t)RB_MAX(S->npolys, 1), sizeof *grid);
    int *first_poly = rb_malloc((size_t)RB_MAX(S->stats.input_faces, 1) * sizeof *first_poly);
    for (int i = 0; i < S->stats.input_faces; i++)
        first_poly[i] = -1;
    for (int p = S->npolys - 1; p >= 0; p--)
        first_poly[S->poly_face[p]] = p;
    double world_min = o->minlight > 0 ? o->minlight : -1;
    double v[1];
    if (world_min < 0 && c->ents &&
        (map_numbers(c->ents, 0, "_minlight", v, 1) == 1 || map_numbers(c->ents, 0, "light", v, 1) == 1))
        world_min = v[0] * qlight__range(o);
    for (int k = 0; k < nf; k++) {
        c->face_poly[k] = -1;
        c->face_minlight[k] = fmax(world_min, 0);
        if (c->face_input[k] < 0 || !bspfile_face_lit(f, k))
            continue;
        int tm[2], ext[2];
        rb_err_t ferr = {{0}};
        if (bspfile_face_extents(f, k, tm, ext, &ferr) < 0) {
            qlight__warn(c->r, "%s", ferr.msg);
            continue;
        }
        int p = first_poly[c->face_input[k]];
        if (p < 0)
            continue; /* dropped as degenerate: written black (or minlight) */
        lightmap_grid_t g;
        if (qlight__grid(f, k, tm, &g) < 0) {
            qlight__warn(c->r, "%s: face %d: texture axes along its normal: not lit", f->name, k);
            continue;
        }
        g.w = (ext[0] >> 4) + 1;
        g.h = (ext[1] >> 4) + 1;
        grid[p] = g;
        c->face_poly[k] = p;
    }
    /* Brush entities' own _minlight (ericw-tools). */
    for (int e = 1; c->ents && e < c->ents->nents; e++) {
        const char *model = map_value(c->ents, e, "model");
        if (!model || model[0] != '*' || map_numbers(c->ents, e, "_minlight", v, 1) != 1)
            continue;
        int mi = atoi(model + 1);
        if (mi <= 0 || mi >= f->nmodels)
            continue;
        for (int k = f->models[mi].firstface; k < f->models[mi].firstface + f->models[mi].numfaces; k++)
            c->face_minlight[k] = fmax(c->face_minlight[k], v[0]);
    }
    free(first_poly);
    return grid;
}

/* Which styles each face holds (style 0 first, then the brightest that
 * reach it, up to four) and where its maps go; r->styles, lightofs. */
static int qlight__layout(qlight__ctx_t *c, lightmap_t **maps, lightmap_grid_t *const *grids,
                          int (*pick)[BSPFILE_MAX_STYLES], size_t *total_out, rb_err_t *err)
{
    const lightmap_grid_t *grid = grids[0];
    const bspfile_t *f = c->f;
    qlight_result_t *r = c->r;
    int nf = f->nfaces;
    size_t total = 0;
    for (int k = 0; k < nf; k++) {
        memset(r->styles[k], BSPFILE_NO_STYLE, BSPFILE_MAX_STYLES);
        r->lightofs[k] = -1;
        for (int i = 0; i < BSPFILE_MAX_STYLES; i++)
            pick[k][i] = -1;
        int p = c->face_poly[k];
        if (p < 0)
            continue;
        int n = grid[p].w * grid[p].h, ns = 0;
        pick[k][ns++] = 0;
        double peak[QLIGHT__MAX_STYLE + 1];
        int cand[QLIGHT__MAX_STYLE + 1], nc = 0;
        for (int i = 1; i <= c->nstyles; i++) {
            double mx = 0;
            if (!grids[i][p].w)
                continue; /* out of the style's reach */
            for (int j = 0; j < grid[p].h; j++)
                for (int q = 0; q < grid[p].w; q++) {
                    vec3_t L = qlight__luxel(maps[i], p, q, j);
                    mx = fmax(mx, fmax(L.x, fmax(L.y, L.z)));
                }
            if (mx >= 1) {
                int at = nc++;
                while (at > 0 && peak[at - 1] < mx) {
                    peak[at] = peak[at - 1];
                    cand[at] = cand[at - 1];
                    at--;
                }
                peak[at] = mx;
                cand[at] = i;
            }
        }
        if (nc > BSPFILE_MAX_STYLES - 1) {
            r->st.too_many_styles++;
            qlight__warn(r, "%s: face %d (%s): lit by %d light styles, more than the %d a face holds: the %d dimmest left out",
                         f->name, k, qlight__texname(f, k), nc + 1, BSPFILE_MAX_STYLES, nc + 1 - BSPFILE_MAX_STYLES);
            nc = BSPFILE_MAX_STYLES - 1;
        }
        for (int i = 0; i < nc; i++)
            pick[k][ns++] = cand[i];
        for (int i = 0; i < ns; i++)
            r->styles[k][i] = (uint8_t)(pick[k][i] ? c->styles[pick[k][i] - 1].style : 0);
        if (total + (size_t)n * ns > (size_t)INT32_MAX / 4)
            return rb_err_set(err, RB_ELIMIT, "%s: the lightmaps would exceed 2 GiB", f->name);
        r->lightofs[k] = (int32_t)total;
        total += (size_t)n * ns;
    }
    *total_out = total;
    return 0;
}

/* The luxels into the lump's bytes (grey, RGB, HDR), minlight applied to
 * style 0. */
/* The luxels of maps (on grid) into the lump's bytes (grey, RGB, HDR)
 * at each face's offset ofs[k], minlight applied to style 0; the median
 * of style 0 into the stats when median is set. */
static void qlight__quantise(qlight__ctx_t *c, lightmap_t **maps, const lightmap_grid_t *grid,
                             int (*pick)[BSPFILE_MAX_STYLES], const int32_t *ofs, int median_stats)
{
    const bspfile_t *f = c->f;
    qlight_result_t *r = c->r;
    double *median = median_stats ? rb_malloc(RB_MAX(r->greylen, 1) * sizeof *median) : NULL;
    size_t nmed = 0;
    for (int k = 0; k < f->nfaces; k++) {
        int p = c->face_poly[k];
        if (p < 0 || ofs[k] < 0)
            continue;
        size_t at = (size_t)ofs[k];
        for (int si = 0; si < BSPFILE_MAX_STYLES && pick[k][si] >= 0; si++) {
            const lightmap_t *lm = maps[pick[k][si]];
            for (int j = 0; j < grid[p].h; j++)
                for (int q = 0; q < grid[p].w; q++, at++) {
                    vec3_t L = qlight__luxel(lm, p, q, j);
                    if (si == 0) {
                        double floor_ = c->face_minlight[k];
                        L = v3_max(L, v3(floor_, floor_, floor_));
                        if (median)
                            median[nmed++] = (L.x + L.y + L.z) / 3;
                    }
                    r->rgb[3 * at] = qlight__byte(L.x);
                    r->rgb[3 * at + 1] = qlight__byte(L.y);
                    r->rgb[3 * at + 2] = qlight__byte(L.z);
                    r->grey[at] = qlight__byte((L.x + L.y + L.z) / 3);
                    if (r->e5)
                        r->e5[at] = qlight_e5bgr9(L.x / 128, L.y / 128, L.z / 128); /* 1.0: identity */
                }
        }
    }
    if (nmed) {
        qsort(median, nmed, sizeof *median, qlight__dcmp);
        r->st.median_brightness = median[nmed / 2];
    }
    free(median);
}

/* ---- decoupled lightmaps (BSPX DECOUPLED_LM) ------------------------------------------ */

/* Face k's decoupled grid at luxel world units: the texture axes made unit
 * and scaled to 1 / luxel, offset so the face starts at luxel 0, stored
 * as the file stores them (floats) and the grid taken from the stored
 * values, so the engine's mapping and ours are the same numbers. Luxel
 * (i, j) is where the mapping reads (i, j). 0, or -1 (no grid). */
static int qlight__decoupled(const bspfile_t *f, int k, double luxel, float m[2][4], lightmap_grid_t *g)
{
    const bspfile_face_t *F = &f->faces[k];
    const bspfile_texinfo_t *T = &f->texinfo[F->texinfo];
    vec3_t pts[QLIGHT__MAX_POINTS];
    int n = bspfile_face_points(f, k, pts, QLIGHT__MAX_POINTS);
    if (n < 3)
        return -1;
    vec3_t ax[2];
    for (int a = 0; a < 2; a++) {
        ax[a] = v3(T->vecs[a][0], T->vecs[a][1], T->vecs[a][2]);
        double l = v3_len(ax[a]);
        if (!(l > 0))
            return -1;
        ax[a] = v3_scale(ax[a], 1 / (l * luxel));
    }
    int size[2];
    for (int a = 0; a < 2; a++) {
        double lo = INFINITY, hi = -INFINITY;
        for (int i = 0; i < n; i++) {
            double v = (double)(float)ax[a].x * pts[i].x + (double)(float)ax[a].y * pts[i].y +
                       (double)(float)ax[a].z * pts[i].z;
            lo = fmin(lo, v);
            hi = fmax(hi, v);
        }
        double s0 = floor(lo);
        if (!(ceil(hi) - s0 + 1 <= QLIGHT_MAX_DECOUPLED))
            return -1;
        size[a] = (int)(ceil(hi) - s0) + 1;
        m[a][0] = (float)ax[a].x;
        m[a][1] = (float)ax[a].y;
        m[a][2] = (float)ax[a].z;
        m[a][3] = (float)-s0;
    }
    /* luxel (i, j): on the plane where the stored rows read (i, j) */
    const bspfile_plane_t *P = &f->planes[F->plane];
    vec3_t a = v3(m[0][0], m[0][1], m[0][2]), b = v3(m[1][0], m[1][1], m[1][2]), nn = P->n;
    double det = v3_dot(a, v3_cross(b, nn));
    if (!(fabs(det) > 1e-12 * v3_len(a) * v3_len(b)))
        return -1;
    vec3_t bn = v3_scale(v3_cross(b, nn), 1 / det), na = v3_scale(v3_cross(nn, a), 1 / det);
    vec3_t ab = v3_scale(v3_cross(a, b), P->d / det);
    g->o = v3_add(v3_add(v3_scale(bn, -(double)m[0][3]), v3_scale(na, -(double)m[1][3])), ab);
    g->du = bn;
    g->dv = na;
    g->w = size[0];
    g->h = size[1];
    return 0;
}

/* The decoupled maps of every lit face, after the standard ones in the
 * lump: their grids, passes (the styles each face chose), luxels and the
 * DECOUPLED_LM records. */
static int qlight__light_decoupled(qlight__ctx_t *c, const bake_t *b, const rad_state_t *st,
                                   int (*pick)[BSPFILE_MAX_STYLES], size_t total, rb_err_t *err)
{
    const bspfile_t *f = c->f;
    const scene_t *S = b->scene;
    qlight_result_t *r = c->r;
    int nf = f->nfaces, rc = 0;
    lightmap_grid_t *dgrid = rb_calloc((size_t)RB_MAX(S->npolys, 1), sizeof *dgrid);
    int32_t *dofs = rb_malloc((size_t)RB_MAX(nf, 1) * sizeof *dofs);
    r->decoupled = rb_calloc((size_t)RB_MAX(nf, 1), QLIGHT_DECOUPLED_RECORD);
    r->decoupled_len = (size_t)nf * QLIGHT_DECOUPLED_RECORD;
    size_t dtotal = 0;
    for (int k = 0; k < nf; k++) {
        uint8_t *rec = r->decoupled + (size_t)k * QLIGHT_DECOUPLED_RECORD;
        float m[2][4] = {{0}};
        lightmap_grid_t g = {0};
        int p = c->face_poly[k];
        dofs[k] = -1;
        if (p >= 0 && qlight__decoupled(f, k, c->o->luxel_size, m, &g) == 0) {
            int ns = 0;
            while (ns < BSPFILE_MAX_STYLES && pick[k][ns] >= 0)
                ns++;
            dofs[k] = (int32_t)(total + dtotal);
            dtotal += (size_t)g.w * (size_t)g.h * (size_t)ns;
            dgrid[p] = g;
        } else if (p >= 0) {
            qlight__warn(r, "%s: face %d: no decoupled lightmap (degenerate axes, or more than %d luxels a side)",
                         f->name, k, QLIGHT_MAX_DECOUPLED);
        }
        uint16_t w = (uint16_t)(dofs[k] >= 0 ? g.w : 0), h = (uint16_t)(dofs[k] >= 0 ? g.h : 0);
        int32_t o = dofs[k];
        rec[0] = (uint8_t)w, rec[1] = (uint8_t)(w >> 8), rec[2] = (uint8_t)h, rec[3] = (uint8_t)(h >> 8);
        for (int i = 0; i < 4; i++)
            rec[4 + i] = (uint8_t)((uint32_t)o >> (8 * i));
        for (int a = 0; a < 2; a++)
            for (int q = 0; q < 4; q++) {
                uint32_t u;
                memcpy(&u, &m[a][q], 4);
                for (int i = 0; i < 4; i++)
                    rec[8 + 16 * a + 4 * q + i] = (uint8_t)(u >> (8 * i));
            }
    }
    if (total + dtotal > (size_t)INT32_MAX / 4)
        rc = rb_err_set(err, RB_ELIMIT, "%s: the lightmaps would exceed 2 GiB", f->name);
    /* the lump grows by the decoupled maps */
    if (rc == 0) {
        r->greylen = total + dtotal;
        r->grey = rb_realloc(r->grey, RB_MAX(r->greylen, 1));
        r->rgb = rb_realloc(r->rgb, RB_MAX(r->greylen, 1) * 3);
        if (r->e5)
            r->e5 = rb_realloc(r->e5, RB_MAX(r->greylen, 1) * sizeof *r->e5);
    }
    lightmap_t **maps = rb_calloc((size_t)c->nstyles + 1, sizeof *maps);
    for (int i = 0; i <= c->nstyles && rc == 0; i++) {
        lightmap_grid_t *gi = i ? qlight__reach(S, dgrid, &c->styles[i - 1]) : dgrid;
        maps[i] = qlight__pass(c, b, st, gi, i ? &c->styles[i - 1] : NULL, NULL, err);
        if (i)
            free(gi);
        if (!maps[i])
            rc = err ? err->code : RB_EINVAL;
    }
    if (rc == 0)
        qlight__quantise(c, maps, dgrid, pick, dofs, 0);
    for (int i = 0; i <= c->nstyles; i++)
        lightmap_free(maps[i]);
    free(maps);
    free(dgrid);
    free(dofs);
    return rc;
}

int qlight_level_light(qlight_level_t *c, const bake_t *b, const rad_state_t *st, const qlight_light_opts_t *lo,
                       qlight_result_t *r, void (*progress)(void *, const char *), void *ud, rb_err_t *err)
{
    memset(r, 0, sizeof *r);
    double t0 = rb_now();
    if (lo) { /* what the lighting may change after the scene was made */
        c->oc.extra = lo->extra;
        c->oc.gather = lo->gather;
        c->oc.minlight = lo->minlight;
        c->oc.bspx_hdr = lo->bspx_hdr;
        c->oc.threads = lo->threads;
        c->oc.no_bounce |= lo->no_bounce;
        c->oc.luxel_size = lo->luxel_size;
        c->oc.part = lo->part;
    }
    c->progress = progress;
    c->ud = ud;
    /* the warnings of the scene first */
    for (int i = 0; i < c->pending.nwarnings; i++)
        qlight__warn(r, "%s", c->pending.warnings[i]);
    for (int i = 0; i < b->scene->nwarnings; i++)
        qlight__warn(r, "%s", b->scene->warnings[i]);
    c->r = r;
    const bspfile_t *f = c->f;
    int nf = f->nfaces, rc = 0;
    r->st.faces = nf;
    r->st.polys = b->scene->npolys;
    r->st.patches = b->patches->n;
    r->st.lights = b->scene->nlights;
    for (int i = 0; i < c->nstyles; i++)
        r->st.lights += c->styles[i].n;
    r->st.styles = c->nstyles;
    r->st.iterations = st->iteration;
    r->st.residual = rad_residual(st);
    lightmap_grid_t *grid = qlight__grids(c, b->scene);
    /* style 0, then each other style's direct light on the faces it can
     * reach (a handful of switchable lights light a few rooms: the other
     * faces get no luxels in their pass) */
    lightmap_t **maps = rb_calloc((size_t)c->nstyles + 1, sizeof *maps);
    c->shade = qlight__shade_new(c, b->scene, err);
    if (!c->shade)
        rc = err ? err->code : RB_EINVAL;
    lightmap_grid_t **grids = rb_calloc((size_t)c->nstyles + 1, sizeof *grids);
    grids[0] = grid;
    for (int i = 1; i <= c->nstyles; i++)
        grids[i] = qlight__reach(b->scene, grid, &c->styles[i - 1]);
    for (int i = 0; i <= c->nstyles && rc == 0; i++) {
        luxel_stats_t ls;
        maps[i] = qlight__pass(c, b, st, grids[i], i ? &c->styles[i - 1] : NULL, &ls, err);
        if (!maps[i])
            rc = err ? err->code : RB_EINVAL;
        else if (i == 0)
            qlight__say(c, "luxels: style 0 lit (%.1f s): %ld luxels, %.1fM rays, the bounce gathered at %ld nodes "
                           "and %ld luxels",
                        rb_now() - t0, ls.luxels, (double)ls.rays / 1e6, ls.gather_nodes, ls.gathered_self);
        else
            qlight__say(c, "luxels: style %d lit (%.1f s)", c->styles[i - 1].style, rb_now() - t0);
    }
    r->st.t_luxels = rb_now() - t0;
    int(*pick)[BSPFILE_MAX_STYLES] = rb_malloc((size_t)RB_MAX(nf, 1) * sizeof *pick);
    size_t total = 0;
    if (rc == 0) {
        r->styles = rb_malloc((size_t)RB_MAX(nf, 1) * sizeof *r->styles);
        r->lightofs = rb_malloc((size_t)RB_MAX(nf, 1) * sizeof *r->lightofs);
        rc = qlight__layout(c, maps, grids, pick, &total, err);
    }
    if (rc == 0) {
        r->greylen = total;
        r->grey = rb_malloc(RB_MAX(total, 1));
        r->rgb = rb_malloc(RB_MAX(total, 1) * 3);
        if (c->o->bspx_hdr)
            r->e5 = rb_malloc(RB_MAX(total, 1) * sizeof *r->e5);
        for (int k = 0; k < nf; k++)
            r->st.faces_lit += c->face_poly[k] >= 0;
        qlight__quantise(c, maps, grid, pick, r->lightofs, 1);
        r->entities = qlight__entities(c);
    }
    /* other luxel sizes: decoupled maps after the standard ones (engines
     * that read DECOUPLED_LM take those, the others the standard grid) */
    if (rc == 0 && c->o->luxel_size > 0 && c->o->luxel_size != 16)
        rc = qlight__light_decoupled(c, b, st, pick, total, err);
    r->st.luxels = (long)r->greylen;
    free(pick);
    for (int i = 0; i <= c->nstyles; i++) {
        lightmap_free(maps[i]);
        if (i)
            free(grids[i]);
    }
    free(maps);
    free(grids);
    free(grid);
    qlight__shade_free(c->shade);
    c->shade = NULL;
    c->r = &c->pending;
    c->progress = NULL;
    r->st.t_total = rb_now() - t0;
    if (rc < 0)
        qlight_result_free(r);
    return rc;
}

int qlight_bake(const bspfile_t *f, const qlight_opts_t *o, qlight_result_t *r, void (*progress)(void *, const char *),
                void *ud, rb_err_t *err)
{
    memset(r, 0, sizeof *r);
    qlight_opts_t dflt = {0};
    if (!o)
        o = &dflt;
    double t0 = rb_now();
    scene_t *s = NULL;
    qlight_level_t *L = qlight_level_new(f, o, &s, err);
    if (!L)
        return err ? err->code : RB_EINVAL;
    L->progress = progress;
    L->ud = ud;
    bake_opts_t bo = {.patch_size = o->patch_size, .trace = o->trace, .threads = o->threads};
    bake_t *b = bake_new_level(L, s, &bo); /* takes s and L */
    int rc = bake_prepare(b, BAKE_READY, err);
    rad_state_t *st = NULL;
    double t_solve = 0;
    if (rc == 0) {
        qlight__say(L, "scene: %d faces, %d polygons, %d patches; prepared in %.1f s (pvs %.1f)", f->nfaces,
                    b->scene->npolys, b->patches->n, b->t.prepare, b->t.pvs);
        st = rad_state_new(b->rs);
        if (!o->no_bounce) {
            rad_opts_t ro = rad_opts_default();
            ro.threads = o->threads;
            if (o->threshold > 0)
                ro.threshold = o->threshold;
            ro.max_iterations = o->max_iterations;
            if (o->vis_rays > 0)
                ro.vis_rays = o->vis_rays;
            ro.vis_adapt = o->vis_adapt < 0 ? 0 : o->vis_adapt > 0 ? o->vis_adapt : RAD_VIS_ADAPT_LEVEL;
            ro.overshoot = o->overshoot >= 0;
            double ts = rb_now();
            int why = bake_solve(b, st, &ro, NULL, NULL);
            t_solve = rb_now() - ts;
            if (why < 0)
                rc = rb_err_set(err, why, "%s: the radiosity solve failed", f->name);
            else
                qlight__say(L, "bounce: %d iterations, unshot %.2g, %.1f s", st->iteration, rad_residual(st), t_solve);
        }
    }
    if (rc == 0)
        rc = qlight_level_light(L, b, st, NULL, r, progress, ud, err);
    if (rc == 0) {
        r->st.t_scene = b->t.load;
        r->st.t_prepare = b->t.prepare;
        r->st.t_solve = t_solve;
        r->st.t_total = rb_now() - t0;
    }
    rad_state_free(st);
    bake_free(b); /* and L */
    return rc;
}

int qlight_result_bytes(const bspfile_t *f, const qlight_result_t *r, int bspx, uint8_t **bsp, size_t *bsp_len,
                        uint8_t **lit, size_t *lit_len, rb_err_t *err)
{
    *bsp = NULL;
    *bsp_len = 0;
    if (lit) {
        *lit = NULL;
        *lit_len = 0;
    }
    int q2 = f->format == BSPFILE_IBSP38;
    int32_t *ofs = rb_malloc((size_t)RB_MAX(f->nfaces, 1) * sizeof *ofs);
    for (int k = 0; k < f->nfaces; k++)
        ofs[k] = r->lightofs[k] < 0 ? -1 : r->lightofs[k] * (q2 ? 3 : 1); /* Quake 2's lump is RGB */
    uint8_t *e5 = NULL;
    bspfile_lump_out_t bx[3];
    int nbx = 0;
    if (r->decoupled) /* always: the luxel size asked for is only there */
        bx[nbx++] = (bspfile_lump_out_t){"DECOUPLED_LM", r->decoupled, r->decoupled_len};
    if (bspx && !q2) {
        bx[nbx++] = (bspfile_lump_out_t){"RGBLIGHTING", r->rgb, r->greylen * 3};
        if (r->e5) {
            e5 = rb_malloc(RB_MAX(r->greylen, 1) * 4);
            for (size_t i = 0; i < r->greylen; i++)
                for (int k = 0; k < 4; k++)
                    e5[4 * i + (size_t)k] = (uint8_t)(r->e5[i] >> (8 * k)); /* little-endian */
            bx[nbx++] = (bspfile_lump_out_t){"LIGHTING_E5BGR9", e5, r->greylen * 4};
        }
    }
    bspfile_out_t o = {
        .styles = (const uint8_t(*)[BSPFILE_MAX_STYLES])r->styles,
        .lightofs = ofs,
        .lighting = q2 ? r->rgb : r->grey,
        .lightlen = q2 ? 3 * r->greylen : r->greylen,
        .entities = r->entities,
        .bspx = nbx ? bx : NULL,
        .nbspx = nbx,
    };
    int rc = bspfile_write_mem(f, &o, bsp, bsp_len, err);
    free(e5);
    free(ofs);
    if (rc == 0 && lit && !q2) {
        *lit_len = 8 + 3 * r->greylen;
        *lit = rb_malloc(*lit_len);
        memcpy(*lit, "QLIT\1\0\0\0", 8);
        memcpy(*lit + 8, r->rgb, 3 * r->greylen);
    }
    return rc;
}

void qlight_result_free(qlight_result_t *r)
{
    if (!r)
        return;
    free(r->styles);
    free(r->lightofs);
    free(r->grey);
    free(r->rgb);
    free(r->e5);
    free(r->entities);
    free(r->decoupled);
    for (int i = 0; i < r->nwarnings; i++)
        free(r->warnings[i]);
    free(r->warnings);
    qlight_stats_t keep = r->st;
    memset(r, 0, sizeof *r);
    r->st = keep;
}
