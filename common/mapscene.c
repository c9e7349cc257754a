/*
 * mapscene.c - a parsed .map to a scene (mapscene.h).
 *
 * Phases: pick the entities and brushes that make static geometry, build
 * each brush's faces and the union (brush.c), put the visible pieces in a
 * scratch scene, build its BSP and portals, flood from every point entity
 * through open portals: a flood that reaches the world box is a leak (the
 * trail goes to the pointfile); otherwise the pieces whose front leaf was
 * not reached face the outside of the level and are dropped, the way
 * qbsp's FillOutside drops them. The kept pieces, the lights and the
 * materials go into the caller's scene.
 *
 * Cost: the union (see brush.c) plus one extra BSP and portal build of
 * the level before the outside is removed (the caller builds the final
 * one). Memory: the map, the brush set and the scratch scene, all
 * proportional to the file.
 */
#include "mapscene.h"

#include "brush.h"
#include "maptex.h"
#include "fs.h"
#include "bsp.h"
#include "portal.h"

#include <ctype.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#define MAPSCENE_DEFAULT_LIGHT 300.0
#define MAPSCENE_DEFAULT_CONE 40.0 /* degrees, the whole cone */

/* ---- textures and entities ---------------------------------------------------- */

/* The texture's name without a Quake 2 "dir/" prefix. */
static const char *mapscene__base(const char *tex)
{
    const char *s = strrchr(tex, '/');
    return s ? s + 1 : tex;
}

/* Sides that bound a brush but are no surface. */
static int mapscene__nodraw(const char *tex)
{
    static const char *const names[] = {"skip", "hint", "hintskip", "nodraw", "null", "caulk"};
    const char *b = mapscene__base(tex);
    for (size_t i = 0; i < RB_COUNTOF(names); i++)
        if (!strcasecmp(b, names[i]))
            return 1;
    return 0;
}

/* Sides that make a brush cast and receive nothing at all. */
static int mapscene__nonsolid(const char *tex)
{
    const char *b = mapscene__base(tex);
    return !strcasecmp(b, "clip") || !strcasecmp(b, "origin") || !strncasecmp(b, "trigger", 7) ||
           !strcasecmp(b, "aaatrigger") || !strcasecmp(b, "playerclip") || !strcasecmp(b, "monsterclip");
}

/* Quake 2's contents and surface flags, as its map tools define them
 * (docs/map.md has what each does here). */
#define Q2_CONTENTS_SOLID 0x1
#define Q2_CONTENTS_WINDOW 0x2
#define Q2_CONTENTS_AUX 0x4
#define Q2_CONTENTS_LAVA 0x8
#define Q2_CONTENTS_SLIME 0x10
#define Q2_CONTENTS_WATER 0x20
#define Q2_CONTENTS_MIST 0x40
#define Q2_CONTENTS_VISIBLE 0x3f /* solid .. water: what qbsp3 calls the visible contents below mist */
#define Q2_CONTENTS_PLAYERCLIP 0x10000
#define Q2_CONTENTS_MONSTERCLIP 0x20000
#define Q2_CONTENTS_ORIGIN 0x1000000
#define Q2_CONTENTS_DETAIL 0x8000000
#define Q2_SURF_LIGHT 0x1
#define Q2_SURF_SKY 0x4
#define Q2_SURF_TRANS33 0x10
#define Q2_SURF_TRANS66 0x20
#define Q2_SURF_NODRAW 0x80
#define Q2_SURF_HINT 0x100
#define Q2_SURF_SKIP 0x200

/* qrad3's share of a surface light's value that it sends as direct light
 * (its direct_scale): the emission of a SURF_LIGHT side below. */
#define MAPSCENE_Q2_DIRECT_SCALE 0.4

/* A side's contents after qbsp3's rules: translucent and clip sides are
 * detail; a side with none of the visible, clip or mist contents is solid
 * (a Quake 1 side, with no fields, is solid); hint and skip sides have
 * none. */
static int mapscene__side_contents(const map_side_t *sd)
{
    int c = sd->contents;
    if (sd->flags & (Q2_SURF_TRANS33 | Q2_SURF_TRANS66))
        c |= Q2_CONTENTS_DETAIL;
    if (c & (Q2_CONTENTS_PLAYERCLIP | Q2_CONTENTS_MONSTERCLIP))
        c |= Q2_CONTENTS_DETAIL;
    if (!(c & (Q2_CONTENTS_VISIBLE | Q2_CONTENTS_PLAYERCLIP | Q2_CONTENTS_MONSTERCLIP | Q2_CONTENTS_MIST)))
        c |= Q2_CONTENTS_SOLID;
    if (sd->flags & (Q2_SURF_HINT | Q2_SURF_SKIP))
        c = 0;
    return c;
}

/* What a brush is in the level. */
enum {
    BR_NONE,   /* casts and receives nothing: clip, trigger, hint, skip, origin, areaportal */
    BR_SOLID,  /* seals the level and hides the faces inside it (world, detail, sky) */
    BR_LIQUID, /* water, slime, lava: two-sided surfaces, seal nothing, hide nothing solid */
    BR_WINDOW  /* Quake 2 window, mist, translucent: one-sided surfaces that seal nothing */
};

/* The brush's kind from its sides: Quake's texture names, then Quake 2's
 * contents (a brush's contents are its first side's, as in qbsp3, and a
 * translucent side turns a solid brush into a window). */
static int mapscene__brush_kind(const map_t *m, const map_brush_t *B)
{
    int named = 0, star = 0, trans = 0;
    for (int k = 0; k < B->nsides; k++) {
        const map_side_t *sd = &m->sides[B->first_side + k];
        if (!strcasecmp(mapscene__base(sd->texture), "origin") || (sd->contents & Q2_CONTENTS_ORIGIN))
            return BR_NONE;
        named += !mapscene__nodraw(sd->texture) && !mapscene__nonsolid(sd->texture);
        star |= mapscene__base(sd->texture)[0] == '*';
        trans |= sd->flags & (Q2_SURF_TRANS33 | Q2_SURF_TRANS66);
    }
    if (named == 0 || B->nsides == 0)
        return BR_NONE; /* only clip, trigger, skip, hint, nodraw ... sides */
    int c = mapscene__side_contents(&m->sides[B->first_side]);
    if (trans && (c & Q2_CONTENTS_SOLID))
        c = (c & ~Q2_CONTENTS_SOLID) | Q2_CONTENTS_WINDOW;
    if (c & (Q2_CONTENTS_PLAYERCLIP | Q2_CONTENTS_MONSTERCLIP))
        return BR_NONE;
    if (star || (c & (Q2_CONTENTS_LAVA | Q2_CONTENTS_SLIME | Q2_CONTENTS_WATER)))
        return BR_LIQUID;
    if (c & Q2_CONTENTS_SOLID)
        return BR_SOLID;
    if (c & (Q2_CONTENTS_WINDOW | Q2_CONTENTS_MIST | Q2_CONTENTS_AUX))
        return BR_WINDOW;
    return BR_NONE; /* no contents: hint and skip brushes */
}

/* 1 if the side is a surface of its brush (0: it only bounds it). A
 * Quake 2 sky side is drawn even if marked nodraw: the engine draws the
 * sky box through it, and qbsp keeps it (as sky) in the file. */
static int mapscene__side_drawn(const map_side_t *sd)
{
    int nodraw = (sd->flags & (Q2_SURF_SKIP | Q2_SURF_HINT)) ||
                 ((sd->flags & Q2_SURF_NODRAW) && !(sd->flags & Q2_SURF_SKY));
    return !mapscene__nodraw(sd->texture) && !mapscene__nonsolid(sd->texture) && !nodraw;
}

enum { ENT_POINT, ENT_STATIC, ENT_BRUSH, ENT_TRIGGER };

static int mapscene__kind(const map_t *m, int e)
{
    const char *c = map_classname(m, e);
    if (m->ents[e].nbrushes == 0)
        return ENT_POINT;
    if (e == 0 || !strcmp(c, "worldspawn") || !strcmp(c, "func_group") || !strncmp(c, "func_detail", 11))
        return ENT_STATIC;
    /* A Quake 2 areaportal is a switch between two areas, never geometry. */
    if (!strncmp(c, "trigger_", 8) || !strcmp(c, "func_areaportal"))
        return ENT_TRIGGER;
    return ENT_BRUSH;
}

/* ---- lights ---------------------------------------------------------------------- */

static int mapscene__is_sun_entity(const map_t *m, int e)
{
    const char *v = map_value(m, e, "_sun");
    return m->ents[e].nbrushes == 0 && !strncmp(map_classname(m, e), "light", 5) && v && atoi(v) == 1;
}

static vec3_t mapscene__angles_dir(double yaw_deg, double pitch_deg)
{
    double y = yaw_deg * M_PI / 180, p = pitch_deg * M_PI / 180;
    return v3(cos(y) * cos(p), sin(y) * cos(p), sin(p));
}

static int mapscene__find_target(const map_t *m, const char *name)
{
    for (int e = 0; e < m->nents; e++) {
        const char *t = map_value(m, e, "targetname");
        if (t && !strcmp(t, name))
            return e;
    }
    return -1;
}

/* Entity e (a light*) as a scene light; returns 1 if made, 0 if skipped
 * (with a warning). */
static int mapscene__light(scene_t *s, const map_t *m, int e, scene_light_t *out)
{
    double o[3], v[3];
    memset(out, 0, sizeof *out);
    if (map_numbers(m, e, "origin", o, 3) != 3) {
        scene_warn(s, "%s:%d: entity %d (%s) has no origin: ignored", m->name, m->ents[e].line, e,
                   map_classname(m, e));
        return 0;
    }
    out->pos = v3(o[0], o[1], o[2]);
    double L = MAPSCENE_DEFAULT_LIGHT;
    if (map_numbers(m, e, "light", v, 1) == 1 || map_numbers(m, e, "_light", v, 1) == 1)
        L = v[0];
    if (!(L > 0))
        return 0; /* negative ("dark") lights are not modelled */
    vec3_t color = v3(1, 1, 1);
    int nc = map_numbers(m, e, "_color", v, 3);
    if (nc == 3 && v[0] >= 0 && v[1] >= 0 && v[2] >= 0) {
        if (v[0] > 1 || v[1] > 1 || v[2] > 1) /* 0-255 */
            v[0] /= 255, v[1] /= 255, v[2] /= 255;
        color = v3(v[0], v[1], v[2]);
    }
    out->intensity = v3_scale(color, MAP_LIGHT_SCALE * L);
    double wait = 1, delay = 0;
    if (map_numbers(m, e, "wait", v, 1) == 1 && v[0] > 0)
        wait = v[0];
    if (map_numbers(m, e, "delay", v, 1) == 1)
        delay = v[0];
    out->ref = MAP_LIGHT_REF;
    /* delay is a small integer; anything else (3e51, nan) is the default's
     * case, not a conversion past int's range */
    switch (delay >= -1 && delay < 16 ? (int)delay : -1) {
    case 0:
        out->falloff = SCENE_FALLOFF_LINEAR;
        out->range = L / wait;
        break;
    case 1:
        out->falloff = SCENE_FALLOFF_INVERSE;
        /* wait scales distance: B = L 128 / (wait d) */
        out->ref = MAP_LIGHT_REF / wait;
        break;
    case 2:
        out->falloff = SCENE_FALLOFF_INVERSE_SQUARE;
        out->intensity = v3_scale(out->intensity, 1 / (wait * wait));
        out->ref = 0;
        break;
    case 3:
        out->falloff = SCENE_FALLOFF_NONE;
        break;
    default:
        scene_warn(s, "%s:%d: light %d: delay %g not supported, using inverse-square (2)", m->name,
                   m->ents[e].line, e, delay);
        out->falloff = SCENE_FALLOFF_INVERSE_SQUARE;
        out->ref = 0;
        break;
    }
    /* Spotlights: aimed at the target entity, or along mangle. */
    vec3_t dir = v3(0, 0, 0);
    const char *target = map_value(m, e, "target");
    if (target && *target) {
        int t = mapscene__find_target(m, target);
        double to[3];
        if (t >= 0 && map_numbers(m, t, "origin", to, 3) == 3)
            dir = v3_norm(v3_sub(v3(to[0], to[1], to[2]), out->pos));
    } else if (map_numbers(m, e, "mangle", v, 3) >= 2) {
        dir = mapscene__angles_dir(v[0], v[1]);
    }
    if (v3_len(dir) > 0.5) {
        double cone = MAPSCENE_DEFAULT_CONE;
        if (map_numbers(m, e, "_cone", v, 1) == 1 || map_numbers(m, e, "angle", v, 1) == 1)
            cone = v[0];
        cone = fmin(fmax(cone, 0.1), 359.9);
        double soft = 0;
        if (map_numbers(m, e, "_softangle", v, 1) == 1 && v[0] > 0 && v[0] < cone)
            soft = v[0];
        out->spot_dir = dir;
        out->spot_cos = cos(cone * 0.5 * M_PI / 180);
        out->spot_soft_cos = soft > 0 ? cos(soft * 0.5 * M_PI / 180) : out->spot_cos;
    }
    return 1;
}

/* Worldspawn's colour key (0-1, or 0-255 if any exceeds 1), default white. */
static vec3_t mapscene__color(const map_t *m, int e, const char *key)
{
    double v[3];
    if (map_numbers(m, e, key, v, 3) == 3 && v[0] >= 0 && v[1] >= 0 && v[2] >= 0) {
        if (v[0] > 1 || v[1] > 1 || v[2] > 1)
            v[0] /= 255, v[1] /= 255, v[2] /= 255;
        return v3(v[0], v[1], v[2]);
    }
    return v3(1, 1, 1);
}

/* Worldspawn's sun (_sunlight, _sun_mangle, _sunlight_color) as a
 * SCENE_LIGHT_SUN through the sky polygons from npolys0 on, and its sky
 * dome (_sunlight2, _sunlight2_color) as the sky's emission. */
static int mapscene__add_sun(scene_t *s, const map_t *m, int npolys0, double B, vec3_t color, vec3_t dir,
                             rb_err_t *err);

/* Quake's dirt keys of entity e into L (scene_light_t.dirt): dirt_key
 * (-1 / 1), and a light entity's own _dirtscale, _dirtgain. */
static void mapscene__dirt(const map_t *m, int e, const char *dirt_key, scene_light_t *L)
{
    double v[1];
    if (map_numbers(m, e, dirt_key, v, 1) == 1)
        L->dirt = v[0] < 0 ? -1 : v[0] > 0 ? 1 : 0;
    if (e == 0)
        return; /* worldspawn's _dirtscale and _dirtgain are the level's, not its sun's */
    if (map_numbers(m, e, "_dirtscale", v, 1) == 1 && v[0] > 0)
        L->dirt_scale = v[0];
    if (map_numbers(m, e, "_dirtgain", v, 1) == 1 && v[0] > 0)
        L->dirt_gain = v[0];
}

/* The sky dome (_sunlight2) and worldspawn's sun; then the light entities
 * marked "_sun" "1" (ericw-tools), whose light value, _color and mangle
 * or target make a sun the same way. */
static int mapscene__sun(scene_t *s, const map_t *m, int npolys0, rb_err_t *err)
{
    double v[3];
    int rc = 0;
    if (map_numbers(m, 0, "_sunlight2", v, 1) == 1 && v[0] > 0) {
        vec3_t ke = v3_scale(mapscene__color(m, 0, "_sunlight2_color"), v[0] / MAP_LIGHT_REF);
        for (int i = 0; i < s->nmats; i++)
            if (s->mats[i].sky)
                s->mats[i].ke = v3_add(s->mats[i].ke, ke);
    }
    if (map_numbers(m, 0, "_sunlight", v, 1) == 1 && v[0] > 0) {
        double B = v[0], ang[3] = {0, -90, 0};
        if (map_numbers(m, 0, "_sun_mangle", v, 3) >= 2 || map_numbers(m, 0, "_sunlight_mangle", v, 3) >= 2)
            ang[0] = v[0], ang[1] = v[1];
        int before = s->nlights;
        rc = mapscene__add_sun(s, m, npolys0, B, mapscene__color(m, 0, "_sunlight_color"),
                               mapscene__angles_dir(ang[0], ang[1]), err);
        if (s->nlights > before)
            mapscene__dirt(m, 0, "_sunlight_dirt", &s->lights[s->nlights - 1]);
    }
    for (int e = 1; e < m->nents && rc == 0; e++) {
        if (!mapscene__is_sun_entity(m, e))
            continue;
        scene_light_t L;
        if (!mapscene__light(s, m, e, &L))
            continue;
        vec3_t dir = v3_len(L.spot_dir) > 0.5 ? L.spot_dir : v3(0, 0, -1);
        double B = L.intensity.x + L.intensity.y + L.intensity.z; /* L x color x scale, summed */
        vec3_t c = v3_scale(L.intensity, B > 0 ? 3 / B : 0);
        int before = s->nlights;
        rc = mapscene__add_sun(s, m, npolys0, B / (3 * MAP_LIGHT_SCALE), c, dir, err);
        if (s->nlights > before)
            mapscene__dirt(m, e, "_dirt", &s->lights[s->nlights - 1]);
    }
    return rc;
}

static int mapscene__add_sun(scene_t *s, const map_t *m, int npolys0, double B, vec3_t color, vec3_t dir,
                             rb_err_t *err)
{
    scene_light_t L = {0};
    L.falloff = SCENE_LIGHT_SUN;
    L.spot_dir = v3_norm(dir);
    L.sun_e = v3_scale(color, M_PI * B / MAP_LIGHT_REF);
    /* What the sky lets in: sun_e x the sky's area across the beam. */
    double across = 0;
    int first = -1;
    for (int i = npolys0; i < s->npolys; i++) {
        const scene_poly_t *P = &s->polys[i];
        double c = v3_dot(P->plane.n, L.spot_dir);
        if (s->mats[P->material].sky && c > 0) {
            across += P->area * c;
            if (first < 0)
                first = i;
        }
    }
    if (first < 0) {
        scene_warn(s, "%s: worldspawn _sunlight: no sky face lets the sun in: no sun", m->name);
        return 0;
    }
    L.intensity = v3_scale(L.sun_e, across / (4 * M_PI));
    const scene_poly_t *P = &s->polys[first];
    vec3_t c = v3(0, 0, 0);
    for (int k = 0; k < P->n; k++)
        c = v3_add(c, s->verts[P->first + k]);
    L.pos = v3_scale(c, 1.0 / P->n);
    int rc = scene_add_light_full(s, &L);
    if (rc == RB_ELIMIT)
        return rb_err_set(err, rc, "%s: more than %d lights", m->name, SCENE_MAX_LIGHTS);
    if (rc < 0)
        scene_warn(s, "%s: worldspawn _sunlight: invalid values: no sun", m->name);
    return 0;
}

/* ---- the flood -------------------------------------------------------------------- */

typedef struct mapscene__flood {
    int *from;     /* per leaf: portal it was reached through, -2 unreached, -1 a seed */
    int *queue;
} mapscene__flood_t;

/* Flood from the seed leaves through every portal between two leaves
 * that are not solid (qbsp's rule: only solid stops the flood); returns
 * the portal into PORTAL_OUTSIDE that was reached (>= 0), or -1 if
 * sealed. */
static int mapscene__flood(const bsp_t *b, const portal_set_t *ps, const char *solid, const int *seeds, int nseeds,
                           mapscene__flood_t *f)
{
    int head = 0, tail = 0;
    for (int l = 0; l < b->nleaves; l++)
        f->from[l] = -2;
    for (int i = 0; i < nseeds; i++)
        if (f->from[seeds[i]] == -2) {
            f->from[seeds[i]] = -1;
            f->queue[tail++] = seeds[i];
        }
    while (head < tail) {
        int l = f->queue[head++];
        for (int k = ps->leaf_first[l]; k < ps->leaf_first[l + 1]; k++) {
            int pi = ps->leaf_portals[k];
            const portal_t *p = &ps->p[pi];
            int other = p->leaf[0] == l ? p->leaf[1] : p->leaf[0];
            if (other == PORTAL_OUTSIDE)
                return pi;
            if (solid[other])
                continue;
            if (f->from[other] != -2)
                continue;
            f->from[other] = pi;
            f->queue[tail++] = other;
        }
    }
    return -1;
}

/* The solid brushes of set by the cells of a uniform grid over their
 * bounds (about one brush per cell), so that a point is tested against
 * the few brushes near it. */
typedef struct mapscene__grid {
    vec3_t lo, cell;
    int dim[3];
    int *first, *items; /* CSR: the brushes of cell c are items[first[c] .. first[c + 1]) */
} mapscene__grid_t;

static void mapscene__grid_range(const mapscene__grid_t *g, vec3_t lo, vec3_t hi, int a[3], int z[3])
{
    for (int k = 0; k < 3; k++) {
        double l = (v3_comp(lo, k) - v3_comp(g->lo, k)) / v3_comp(g->cell, k);
        double h = (v3_comp(hi, k) - v3_comp(g->lo, k)) / v3_comp(g->cell, k);
        a[k] = (int)fmax(0, fmin(g->dim[k] - 1, floor(l)));
        z[k] = (int)fmax(0, fmin(g->dim[k] - 1, floor(h)));
    }
}

static void mapscene__grid_build(mapscene__grid_t *g, const brush_set_t *set, double tol)
{
    vec3_t lo = v3(INFINITY, INFINITY, INFINITY), hi = v3(-INFINITY, -INFINITY, -INFINITY);
    int n = 0;
    for (int i = 0; i < set->n; i++)
        if (set->b[i].hides) {
            lo = v3_min(lo, set->b[i].mins);
            hi = v3_max(hi, set->b[i].maxs);
            n++;
        }
    if (n == 0)
        lo = hi = v3(0, 0, 0);
    lo = v3_sub(lo, v3(tol, tol, tol));
    hi = v3_add(hi, v3(tol, tol, tol));
    g->lo = lo;
    /* About one brush per cell; coarser while the brushes would fill more
     * than 16 entries each (large brushes overlapping, a hostile file):
     * memory stays proportional to the brushes. */
    int d = (int)fmin(64, fmax(1, ceil(cbrt((double)n))));
    for (;; d = (d + 1) / 2) {
        g->dim[0] = g->dim[1] = g->dim[2] = d;
        g->cell = v3_max(v3_scale(v3_sub(hi, lo), 1.0 / d), v3(1e-9, 1e-9, 1e-9));
        double total = 0;
        for (int i = 0; i < set->n; i++) {
            if (!set->b[i].hides)
                continue;
            int a[3], z[3];
            mapscene__grid_range(g, v3_sub(set->b[i].mins, v3(tol, tol, tol)), v3_add(set->b[i].maxs, v3(tol, tol, tol)),
                                 a, z);
            total += (double)(z[0] - a[0] + 1) * (z[1] - a[1] + 1) * (z[2] - a[2] + 1);
        }
        if (d == 1 || total <= 16.0 * n + 4096)
            break;
    }
    int ncells = d * d * d;
    g->first = rb_calloc((size_t)ncells + 1, sizeof *g->first);
    for (int pass = 0; pass < 2; pass++) {
        for (int i = 0; i < set->n; i++) {
            if (!set->b[i].hides)
                continue;
            int a[3], z[3];
            mapscene__grid_range(g, v3_sub(set->b[i].mins, v3(tol, tol, tol)), v3_add(set->b[i].maxs, v3(tol, tol, tol)),
                                 a, z);
            for (int x = a[0]; x <= z[0]; x++)
                for (int y = a[1]; y <= z[1]; y++)
                    for (int w = a[2]; w <= z[2]; w++) {
                        int c = (x * d + y) * d + w;
                        if (pass == 0)
                            g->first[c + 1]++;
                        else
                            g->items[g->first[c]++] = i;
                    }
        }
        if (pass == 0) {
            for (int c = 0; c < ncells; c++)
                g->first[c + 1] += g->first[c];
            g->items = rb_malloc((size_t)RB_MAX(g->first[ncells], 1) * sizeof *g->items);
        } else {
            /* the fill moved each first[c] to first[c + 1]: shift back */
            for (int c = ncells; c > 0; c--)
                g->first[c] = g->first[c - 1];
            g->first[0] = 0;
        }
    }
}

/* Per leaf of b (the tree of the solid brushes' pieces): 1 if its cell
 * lies inside a solid (sealing) brush. No piece crosses a cell, so a
 * cell is wholly inside the brushes' union or wholly outside it, and one
 * point of it tells: the mean of its portals' corners, inside the convex
 * cell. "Inside" includes a hair (1e-3 eps) outside the planes, for a
 * cell whose point falls on the plane where two brushes touch. A cell
 * without portals has no volume and counts as solid. This is qbsp's leaf
 * contents, from the brushes rather than from which faces cover which
 * portal (a test that cracks open at the seams of non-axial faces far
 * from the origin). */
static char *mapscene__solid_leaves(const bsp_t *b, const portal_set_t *ps, const brush_set_t *set)
{
    char *solid = rb_calloc((size_t)RB_MAX(b->nleaves, 1), 1);
    double tol = 1e-3 * set->eps;
    mapscene__grid_t g;
    mapscene__grid_build(&g, set, tol);
    for (int l = 0; l < b->nleaves; l++) {
        vec3_t c;
        if (!portal_leaf_centre(ps, l, &c)) {
            solid[l] = 1;
            continue;
        }
        int a[3], z[3];
        mapscene__grid_range(&g, c, c, a, z);
        int cell = (a[0] * g.dim[1] + a[1]) * g.dim[2] + a[2];
        for (int j = g.first[cell]; j < g.first[cell + 1] && !solid[l]; j++) {
            const brush_t *B = &set->b[g.items[j]];
            if (c.x < B->mins.x - tol || c.x > B->maxs.x + tol || c.y < B->mins.y - tol || c.y > B->maxs.y + tol ||
                c.z < B->mins.z - tol || c.z > B->maxs.z + tol)
                continue;
            int in = 1;
            for (int k = 0; k < B->nfaces && in; k++)
                in = plane_dist(set->f[B->first_face + k].plane, c) <= tol;
            solid[l] = (char)in;
        }
    }
    free(g.first);
    free(g.items);
    return solid;
}

/* Write the trail from the seed to the outside: the seed, then the centre
 * of every portal crossed, one "x y z" per line as qbsp writes. */
static int mapscene__pointfile(const char *path, const bsp_t *b, const portal_set_t *ps, const mapscene__flood_t *f,
                               int out_portal, const vec3_t *seed_pos, const int *seed_leaf, int nseeds,
                               int *npoints, rb_err_t *err)
{
    /* Walk back from the portal to the outside. */
    int cap = 0, n = 0;
    vec3_t *pts = NULL;
    const portal_t *p = &ps->p[out_portal];
    int l = p->leaf[0] == PORTAL_OUTSIDE ? p->leaf[1] : p->leaf[0];
    /* A point beyond the world box, then the portal on it. */
    vec3_t c = winding_centroid(p->w);
    vec3_t into_l = v3_sub(v3_scale(v3_add(b->leaves[l].mins, b->leaves[l].maxs), 0.5), c);
    rb_grow(&pts, &cap, n + 2, sizeof *pts);
    pts[n++] = v3_sub(c, v3_scale(v3_norm(into_l), 64));
    pts[n++] = c;
    for (int guard = 0; l >= 0 && f->from[l] >= 0 && guard < b->nleaves; guard++) {
        const portal_t *q = &ps->p[f->from[l]];
        rb_grow(&pts, &cap, n + 1, sizeof *pts);
        pts[n++] = winding_centroid(q->w);
        l = q->leaf[0] == l ? q->leaf[1] : q->leaf[0];
    }
    for (int i = 0; i < nseeds; i++)
        if (seed_leaf[i] == l) {
            rb_grow(&pts, &cap, n + 1, sizeof *pts);
            pts[n++] = seed_pos[i];
            break;
        }
    *npoints = n;
    if (!path) {
        free(pts);
        return 0;
    }
    FILE *fp = fopen(path, "w");
    if (!fp) {
        free(pts);
        return rb_err_set(err, RB_EIO, "%s: cannot write the pointfile", path);
    }
    for (int i = n - 1; i >= 0; i--) /* from the entity to the outside */
        fprintf(fp, "%g %g %g\n", pts[i].x, pts[i].y, pts[i].z);
    int bad = fclose(fp) != 0;
    free(pts);
    return bad ? rb_err_set(err, RB_EIO, "%s: cannot write the pointfile", path) : 0;
}

/* ---- the whole conversion ---------------------------------------------------------- */

static int mapscene__sky(const char *tex)
{
    return !strncasecmp(mapscene__base(tex), "sky", 3);
}

/* A surface light: light entities with "_surface" "TEX" (ericw-tools)
 * make every face of that texture glow instead of lighting from their
 * origin. radbake makes those faces emitters (docs/map.md). */
typedef struct mapscene__surflight {
    char texture[MAP_MAX_TEXTURE];
    vec3_t ke;
} mapscene__surflight_t;

typedef struct mapscene__surflights {
    mapscene__surflight_t *v;
    int n, cap;
} mapscene__surflights_t;

/* The material of a side: its texture's, or for a Quake 2 SURF_LIGHT side
 * with a value, its own ("TEX@VALUE"): it emits as qrad3 lights it, the
 * value times the texture's colour (here its Kd, 0.5 grey by default)
 * scaled so its brightest channel is the colour's, times the share qrad3
 * sends as direct light, read in radbake's units (B -> pi B / 128). */
static int mapscene__material(scene_t *s, const map_opts_t *o, const mapscene__surflights_t *sl, const map_side_t *sd)
{
    const char *tex = sd->texture;
    char name[SCENE_MAX_NAME];
    int q2light = (sd->flags & Q2_SURF_LIGHT) && sd->value > 0;
    if (q2light)
        snprintf(name, sizeof name, "%.50s@%d", tex, sd->value);
    else
        snprintf(name, sizeof name, "%s", tex);
    int mi = scene_find_material(s, name);
    if (mi >= 0)
        return mi;
    vec3_t kd, ke;
    int rule = materials_lookup(o->materials, tex, &kd, &ke);
    vec3_t color = rule >= 0 ? kd : v3(0.5, 0.5, 0.5);
    int sky = mapscene__sky(tex) || (sd->flags & Q2_SURF_SKY);
    if (rule < 0 && sky)
        kd = v3(0, 0, 0); /* an opening onto the sky reflects nothing */
    int explicit_ke = rule >= 0 && (ke.x != 0 || ke.y != 0 || ke.z != 0);
    /* An explicit Ke in the materials file wins over a surface light. */
    if (!explicit_ke)
        for (int i = 0; i < sl->n; i++)
            if (!strcasecmp(sl->v[i].texture, tex)) {
                ke = sl->v[i].ke;
                break;
            }
    if (!explicit_ke && q2light) {
        double top = fmax(color.x, fmax(color.y, color.z));
        if (!(top > 0))
            color = v3(0.5, 0.5, 0.5), top = 0.5; /* a black texture: qrad3's default grey */
        double k = sd->value * MAPSCENE_Q2_DIRECT_SCALE * M_PI / MAP_LIGHT_REF / top;
        ke = v3_add(ke, v3(color.x * color.x * k, color.y * color.y * k, color.z * color.z * k));
    }
    mi = scene_add_material(s, name, kd, ke);
    if (mi >= 0 && sky)
        s->mats[mi].sky = 1;
    return mi;
}

static void mapscene__left_out(map_info_t *info, const map_t *m, int e)
{
    if (!info)
        return;
    info->left_total++;
    if (info->nleft >= MAP_MAX_LEFT_OUT)
        return;
    info->left = rb_realloc(info->left, (size_t)(info->nleft + 1) * sizeof *info->left);
    map_left_out_t *L = &info->left[info->nleft++];
    L->entity = e;
    snprintf(L->classname, sizeof L->classname, "%s", map_classname(m, e));
    L->brushes = m->ents[e].nbrushes;
    L->line = m->ents[e].line;
}

/* The point entities: light entities into s (their entity numbers in
 * pt->light_ent, by scene light), surface-light templates into surf, the
 * player start as s's view, and every origin as a seed of the flood. */
typedef struct mapscene__points {
    vec3_t *pos;             /* seeds of the flood */
    int *ent;
    int n, cap_pos, cap_ent;
    int *light_ent;          /* per scene light: the entity it came from (-1: not from one) */
    int cap_le;
    double angle_floor;      /* the lights' default (scene_light_t.angle_floor) */
    int view_named;          /* the view is a start with a targetname (an unnamed one wins) */
} mapscene__points_t;

/* A light's angle_floor: its own _anglescale, else worldspawn's, else dflt. */
static double mapscene__angle_floor(const map_t *m, int e, double dflt)
{
    double v[1];
    if (map_numbers(m, e, "_anglescale", v, 1) == 1 || map_numbers(m, e, "_anglesense", v, 1) == 1 ||
        map_numbers(m, 0, "_anglescale", v, 1) == 1 || map_numbers(m, 0, "_anglesense", v, 1) == 1)
        if (v[0] >= 0 && v[0] <= 1)
            return 1 - v[0];
    return dflt;
}

static int mapscene__points(scene_t *s, const map_t *m, mapscene__surflights_t *surf, mapscene__points_t *pt,
                            rb_err_t *err)
{
    int rc = 0;
    for (int e = 0; e < m->nents; e++) {
        if (mapscene__kind(m, e) != ENT_POINT)
            continue;
        const char *cls = map_classname(m, e);
        if (mapscene__is_sun_entity(m, e))
            continue; /* a sun (mapscene__sun), wherever it is parked */
        const char *stex = map_value(m, e, "_surface");
        if (!strncmp(cls, "light", 5) && stex && *stex) {
            /* A template, often parked outside the level: no point light
             * and no seed of the flood. Radiance color x L / 128: next to
             * a large glowing face, Quake brightness ~L (docs/map.md). */
            double v[3], L = MAPSCENE_DEFAULT_LIGHT;
            if (map_numbers(m, e, "light", v, 1) == 1 || map_numbers(m, e, "_light", v, 1) == 1)
                L = v[0];
            vec3_t c = v3(1, 1, 1);
            if (map_numbers(m, e, "_color", v, 3) == 3 && v[0] >= 0 && v[1] >= 0 && v[2] >= 0) {
                if (v[0] > 1 || v[1] > 1 || v[2] > 1)
                    v[0] /= 255, v[1] /= 255, v[2] /= 255;
                c = v3(v[0], v[1], v[2]);
            }
            if (L > 0 && strlen(stex) < MAP_MAX_TEXTURE && surf->n < 4096) {
                rb_grow(&surf->v, &surf->cap, surf->n + 1, sizeof *surf->v);
                snprintf(surf->v[surf->n].texture, sizeof surf->v[surf->n].texture, "%s", stex);
                surf->v[surf->n++].ke = v3_scale(c, L / MAP_LIGHT_REF);
            }
            continue;
        }
        double org[3];
        /* The start a new game spawns at: Quake 2 levels also hold starts
         * for arrivals from other levels, named by a "targetname". */
        const char *tn = map_value(m, e, "targetname");
        int unnamed = !tn || !*tn;
        if ((!s->has_view || (unnamed && pt->view_named)) && !strcmp(cls, "info_player_start") &&
            map_numbers(m, e, "origin", org, 3) == 3) {
            pt->view_named = !unnamed;
            /* Quake's eye is 22 units above the origin; "angle" is the yaw
             * in degrees (-1 up, -2 down), "mangle" pitch yaw roll. */
            double a[3], yaw = 0, pitch = 0;
            if (map_numbers(m, e, "mangle", a, 3) == 3) {
                pitch = a[0];
                yaw = a[1];
            } else if (map_numbers(m, e, "angle", a, 1) == 1) {
                yaw = a[0] == -1 ? 0 : a[0] == -2 ? 0 : a[0];
                pitch = a[0] == -1 ? 89 : a[0] == -2 ? -89 : 0;
            }
            double y = yaw * M_PI / 180, p = pitch * M_PI / 180;
            s->has_view = 1;
            s->view_pos = v3(org[0], org[1], org[2] + 22);
            s->view_dir = v3(cos(p) * cos(y), cos(p) * sin(y), sin(p));
        }
        if (map_numbers(m, e, "origin", org, 3) == 3) {
            rb_grow(&pt->pos, &pt->cap_pos, pt->n + 1, sizeof *pt->pos);
            rb_grow(&pt->ent, &pt->cap_ent, pt->n + 1, sizeof *pt->ent);
            pt->pos[pt->n] = v3(org[0], org[1], org[2]);
            pt->ent[pt->n++] = e;
        }
        if (!strncmp(cls, "light", 5)) {
            scene_light_t L;
            if (mapscene__light(s, m, e, &L)) {
                L.angle_floor = mapscene__angle_floor(m, e, pt->angle_floor);
                mapscene__dirt(m, e, "_dirt", &L);
                int lr = scene_add_light_full(s, &L);
                if (lr == 0) {
                    rb_grow(&pt->light_ent, &pt->cap_le, s->nlights, sizeof *pt->light_ent);
                    pt->light_ent[s->nlights - 1] = e;
                }
                if (lr == RB_ELIMIT && rc == 0)
                    rc = rb_err_set(err, RB_ELIMIT, "%s:%d: more than %d lights", m->name, m->ents[e].line,
                                    SCENE_MAX_LIGHTS);
                else if (lr < 0)
                    scene_warn(s, "%s:%d: light %d has invalid values: ignored", m->name, m->ents[e].line, e);
            }
        }
    }
    return rc;
}

int map_to_scene(scene_t *s, const map_t *m, const map_opts_t *opts, rb_err_t *err)
{
    map_opts_t dflt = {0};
    const map_opts_t *o = opts ? opts : &dflt;
    map_info_t scratch_info = {0};
    map_info_t *info = o->info ? o->info : &scratch_info;
    double t0 = rb_now();
    info->entities = m->nents;
    info->brushes = m->nbrushes;
    scene_set_name(s, m->name);
    if (m->skipped)
        scene_warn(s, "%s:%d: %d Quake 3 brushDef/patchDef block%s skipped (not supported)", m->name,
                   m->skipped_line, m->skipped, m->skipped == 1 ? "" : "s");
    /* The plane epsilon from the extent of the brushes, as scene_epsilon
     * does from the polygons. */
    vec3_t lo = v3(INFINITY, INFINITY, INFINITY), hi = v3(-INFINITY, -INFINITY, -INFINITY);
    for (int i = 0; i < m->nsides; i++)
        for (int k = 0; k < 3; k++) {
            lo = v3_min(lo, m->sides[i].p[k]);
            hi = v3_max(hi, m->sides[i].p[k]);
        }
    double eps = m->nsides ? fmax(1e-6 * v3_dist(lo, hi), 1e-9) : 1e-6;

    /* Lights, and the seeds of the flood: every point entity with an
     * origin. */
    int nlights0 = s->nlights, npolys0 = s->npolys;
    mapscene__surflights_t surf = {0};
    mapscene__points_t pt = {0};
    int rc = mapscene__points(s, m, &surf, &pt, err);
    vec3_t *seed_pos = pt.pos;
    int *seed_ent = pt.ent, nseeds = pt.n;
    free(pt.light_ent);
    info->lights = s->nlights - nlights0;

    brush_set_t set;
    brush_set_init(&set, eps);
    plane_t *pl = NULL;
    int *tags = NULL, *emit = NULL, cap = 0;
    char *bkinds = NULL; /* per brush of set: BR_* */
    int cap_bk = 0;
    for (int e = 0; e < m->nents; e++) {
        int kind = mapscene__kind(m, e);
        if (kind == ENT_POINT)
            continue;
        if (kind == ENT_TRIGGER || (kind == ENT_BRUSH && !o->entities)) {
            if (kind == ENT_BRUSH)
                mapscene__left_out(info, m, e);
            continue;
        }
        const map_entity_t *E = &m->ents[e];
        for (int bi = E->first_brush; bi < E->first_brush + E->nbrushes; bi++) {
            const map_brush_t *B = &m->brushes[bi];
            int ns = B->nsides, bkind = mapscene__brush_kind(m, B);
            /* ericw-tools' illusionary detail is seen but is not there:
             * it seals nothing and hides nothing. */
            if (bkind == BR_SOLID && !strcmp(map_classname(m, e), "func_detail_illusionary"))
                bkind = BR_WINDOW;
            if (bkind == BR_NONE) {
                info->brushes_nonsolid++;
                continue;
            }
            rb_grow(&pl, &cap, ns, sizeof *pl);
            tags = rb_realloc(tags, (size_t)cap * sizeof *tags);
            emit = rb_realloc(emit, (size_t)cap * sizeof *emit);
            for (int k = 0; k < ns; k++) {
                const map_side_t *sd = &m->sides[B->first_side + k];
                pl[k] = sd->plane;
                tags[k] = B->first_side + k;
                emit[k] = mapscene__side_drawn(sd);
            }
            char why[160];
            int r = brush_add(&set, pl, tags, emit, ns, bi, bkind == BR_SOLID, why, sizeof why);
            if (r < 0) {
                info->brushes_invalid++;
                scene_warn(s, "%s:%d: entity %d (%s) brush %d %s: skipped", m->name, B->line, e,
                           map_classname(m, e), B->index, why);
                continue;
            }
            info->brushes_used++;
            rb_grow(&bkinds, &cap_bk, r + 1, sizeof *bkinds);
            bkinds[r] = (char)bkind;
            for (int k = 0; k < set.b[r].nfaces; k++)
                info->faces_brush += set.f[set.b[r].first_face + k].emit;
        }
    }
    free(pl);
    free(tags);
    free(emit);
    /* Lights buried in a solid brush light nothing (every ray from them
     * meets a wall's back): say so, as qbsp does of entities in solid. */
    for (int l = nlights0; l < s->nlights; l++)
        for (int bi = 0; bi < set.n; bi++)
            if (set.b[bi].hides && brush_contains(&set, bi, s->lights[l].pos)) {
                const map_brush_t *B = &m->brushes[set.b[bi].id];
                scene_warn(s, "%s:%d: light at (%g %g %g) is inside a solid brush (entity %d brush %d): it lights nothing",
                           m->name, B->line, s->lights[l].pos.x, s->lights[l].pos.y, s->lights[l].pos.z, B->entity,
                           B->index);
                break;
            }

    brush_piece_t *pieces = NULL;
    int np = brush_csg_sealed(&set, &pieces);
    /* Per piece its material and its brush's kind (a liquid's pieces are
     * two-sided): the group merging works within, after the flood. */
    scene_t *T = scene_new();
    scene_set_name(T, m->name);
    int *group = rb_malloc((size_t)RB_MAX(np, 1) * sizeof *group);
    info->faces_csg = 0;
    for (int i = 0; i < np; i++) {
        int mi = mapscene__material(T, o, &surf, &m->sides[set.f[pieces[i].face].tag]);
        if (mi < 0 && rc == 0)
            rc = rb_err_set(err, RB_ELIMIT, "%s: more than %d textures", m->name, SCENE_MAX_MATERIALS);
        group[i] = 4 * RB_MAX(mi, 0) + bkinds[pieces[i].brush];
        info->faces_csg += set.f[pieces[i].face].emit;
    }
    info->t_csg = rb_now() - t0;

    /* The scratch scene of the solid brushes' pieces (those that only
     * bound a brush too: a nodraw or skip side seals as well as any), to
     * find the outside. Liquids and windows seal nothing (qbsp floods
     * through them): they are left out here and classified by a point
     * beside them below. */
    double t1 = rb_now();
    int *face_piece = rb_malloc((size_t)RB_MAX(np, 1) * sizeof *face_piece); /* T input face -> piece */
    int nfaces_in = 0;
    for (int i = 0; i < np && rc == 0; i++) {
        int side = set.f[pieces[i].face].tag;
        if (!set.b[pieces[i].brush].hides)
            continue;
        int n = scene_add_face(T, pieces[i].w->p, pieces[i].w->n, group[i] / 4, m->sides[side].line);
        face_piece[nfaces_in++] = i;
        if (n < 0) {
            rc = rb_err_set(err, n, "%s:%d: face rejected", m->name, m->sides[side].line);
            break;
        }
    }
    rb_err_t ferr;
    if (rc == 0 && scene_finish(T, &ferr) != 0)
        rc = rb_err_set(err, RB_EEMPTY, "%s: no visible brush faces (every brush rejected or hidden)", m->name);

    /* The seeds, by qbsp's rules: an entity at (0 0 0) is none (a brush
     * model's), the point 1 unit above the origin ("so objects on the
     * floor are ok"), the player start nudged by 16 units until it is
     * clear, and an entity inside a solid brush occupies nothing. */
    char *keep = NULL;
    bsp_t *b = NULL;
    portal_set_t *ps = NULL;
    char *solid = NULL;
    int *seed_leaf = NULL, nin = 0;
    if (rc == 0 && nseeds > 0) {
        b = bsp_build(T, NULL, err);
        ps = b ? portal_build_cells(b, err) : NULL;
        if (!ps)
            rc = RB_EINVAL;
    }
    if (ps) {
        solid = mapscene__solid_leaves(b, ps, &set);
        seed_leaf = rb_malloc((size_t)nseeds * sizeof *seed_leaf);
        for (int i = 0; i < nseeds; i++) {
            vec3_t q = seed_pos[i];
            if (q.x == 0 && q.y == 0 && q.z == 0)
                continue;
            q.z += 1;
            int l = bsp_point_leaf(b, q);
            if (solid[l] && !strcmp(map_classname(m, seed_ent[i]), "info_player_start"))
                for (int k = 0; k < 9 && solid[l]; k++) {
                    vec3_t t = v3_add(q, v3(16 * (k / 3 - 1), 16 * (k % 3 - 1), 0));
                    if (!solid[bsp_point_leaf(b, t)])
                        q = t, l = bsp_point_leaf(b, t);
                }
            if (solid[l])
                continue;
            seed_pos[nin] = seed_pos[i]; /* the trail starts where the file puts the entity */
            seed_ent[nin] = seed_ent[i];
            seed_leaf[nin++] = l;
        }
    }

    /* The flood. */
    if (ps && nin > 0) {
        mapscene__flood_t f;
        f.from = rb_malloc((size_t)b->nleaves * sizeof *f.from);
        f.queue = rb_malloc((size_t)b->nleaves * sizeof *f.queue);
        int out = mapscene__flood(b, ps, solid, seed_leaf, nin, &f);
        if (out >= 0) {
            info->leaked = 1;
            int npts = 0;
            int wr = mapscene__pointfile(o->pointfile, b, ps, &f, out, seed_pos, seed_leaf, nin, &npts, err);
            /* Which entity: the seed whose leaf the trail starts in. */
            int l = -1, who = -1;
            const portal_t *p = &ps->p[out];
            l = p->leaf[0] == PORTAL_OUTSIDE ? p->leaf[1] : p->leaf[0];
            for (int guard = 0; l >= 0 && f.from[l] >= 0 && guard < b->nleaves; guard++) {
                const portal_t *q = &ps->p[f.from[l]];
                l = q->leaf[0] == l ? q->leaf[1] : q->leaf[0];
            }
            for (int i = 0; i < nin && who < 0; i++)
                if (seed_leaf[i] == l)
                    who = i;
            vec3_t at = who >= 0 ? seed_pos[who] : v3(0, 0, 0);
            char msg[200];
            snprintf(msg, sizeof msg, "leak: the outside is reachable from entity %d (%s) at (%g %g %g)%s%s",
                     who >= 0 ? seed_ent[who] : -1, who >= 0 ? map_classname(m, seed_ent[who]) : "?", at.x, at.y,
                     at.z, o->pointfile && wr == 0 ? "; trail in " : "", o->pointfile && wr == 0 ? o->pointfile : "");
            if (wr < 0) /* the leak is the news; an unwritable pointfile only a warning */
                scene_warn(s, "%s", err->msg);
            if (!o->allow_leak)
                rc = rb_err_set(err, RB_EINVAL, "%s:%d: %s (--allow-leak bakes anyway)", m->name,
                                who >= 0 ? m->ents[seed_ent[who]].line : 1, msg);
            else
                scene_warn(s, "%s: %s; baking anyway (--allow-leak): the outside is kept", m->name, msg);
        } else {
            /* Sealed: keep the pieces that face a reached leaf. */
            keep = rb_calloc((size_t)RB_MAX(np, 1), 1);
            for (int i = 0; i < b->nfrags; i++)
                if (f.from[b->frags[i].leaf] != -2)
                    keep[face_piece[T->poly_face[b->frags[i].poly]]] = 1;
            /* A liquid's piece is seen from both sides: kept if the space
             * on either side of its centre was reached; a window's if the
             * space in front of it was. */
            for (int i = 0; i < np; i++) {
                if (set.b[pieces[i].brush].hides)
                    continue;
                vec3_t c = winding_centroid(pieces[i].w), n = set.f[pieces[i].face].plane.n;
                int l0 = bsp_point_leaf(b, v3_add(c, v3_scale(n, 4 * eps)));
                int l1 = bsp_point_leaf(b, v3_sub(c, v3_scale(n, 4 * eps)));
                keep[i] = f.from[l0] != -2 || (bkinds[pieces[i].brush] == BR_LIQUID && f.from[l1] != -2);
            }
        }
        free(f.from);
        free(f.queue);
    } else if (rc == 0) {
        scene_warn(s, "%s: no point entities%s: the outside of the level cannot be told from its inside and is kept",
                   m->name, nseeds > 0 ? " in the open (every one is inside a solid brush)" : "");
    }
    free(seed_leaf);
    free(solid);
    portal_free(ps);
    bsp_free(b);
    /* Faces that only bound a brush (skip, nodraw) sealed; they show not. */
    if (!keep && np > 0)
        keep = memset(rb_malloc((size_t)np), 1, (size_t)np);
    for (int i = 0; i < np; i++)
        if (!set.f[pieces[i].face].emit)
            keep[i] = 2;
    free(seed_pos);
    free(seed_ent);
    info->t_flood = rb_now() - t1;

    /* Merge the kept pieces (the flood saw them unmerged, so that no
     * merged polygon straddles the inside and the outside), then into the
     * caller's scene. */
    int nkept = 0;
    for (int i = 0; i < np; i++) {
        if (keep && keep[i] != 1) {
            winding_free(pieces[i].w);
            info->faces_outside += keep[i] == 0;
            continue;
        }
        group[nkept] = group[i];
        pieces[nkept++] = pieces[i];
    }
    np = brush_merge(&set, pieces, group, nkept);
    info->faces_merged = np;
    for (int i = 0; i < np && rc == 0; i++) {
        int side = set.f[pieces[i].face].tag;
        int liquid = group[i] % 4 == BR_LIQUID;
        const scene_material_t *M = &T->mats[group[i] / 4];
        int mi = scene_find_material(s, M->name);
        if (mi < 0)
            mi = scene_add_material(s, M->name, M->kd, M->ke);
        if (mi < 0) {
            rc = rb_err_set(err, RB_ELIMIT, "%s: more than %d materials", m->name, SCENE_MAX_MATERIALS);
            break;
        }
        s->mats[mi].sky |= M->sky;
        for (int pass = 0; pass < 1 + liquid && rc == 0; pass++) {
            winding_t *w = pieces[i].w;
            if (pass) {
                /* A liquid's underside: reversed, and 16 eps below the top
                 * so that the scene does not take the pair for duplicates
                 * (the scene compares polygons regardless of facing). */
                w = winding_reverse(w);
                vec3_t off = v3_scale(set.f[pieces[i].face].plane.n, -16 * eps);
                for (int k = 0; k < w->n; k++)
                    w->p[k] = v3_add(w->p[k], off);
            }
            double(*uv)[2] = maptex_coords((const double(*)[4])m->sides[side].vecs, &s->mats[mi], w->p, w->n);
            int n = scene_add_face_attr(s, w->p, NULL, (const double(*)[2])uv, w->n, mi, m->sides[side].line);
            free(uv);
            if (pass)
                winding_free(w);
            if (n < 0)
                rc = rb_err_set(err, n, "%s:%d: face rejected", m->name, m->sides[side].line);
        }
    }
    if (rc == 0)
        rc = mapscene__sun(s, m, npolys0, err);
    brush_pieces_free(pieces, np);
    brush_set_free(&set);
    free(group);
    free(bkinds);
    free(face_piece);
    free(surf.v);
    /* Pieces of one face were split by the union, not by the loader. */
    s->stats.split_faces = 0;
    /* Warnings of the scratch scene (degenerate pieces) are not the user's. */
    free(keep);
    scene_free(T);
    if (!o->info)
        map_info_free(&scratch_info);
    return rc;
}

int map_load_mem(scene_t *s, const char *buf, size_t len, const char *name, const map_opts_t *opts, rb_err_t *err)
{
    map_t *m;
    double t0 = rb_now();
    int rc = map_parse_mem(buf, len, name, &m, err);
    if (rc)
        return rc;
    double tp = rb_now() - t0;
    rc = map_to_scene(s, m, opts, err);
    if (opts && opts->info)
        opts->info->t_parse = tp;
    map_free(m);
    return rc;
}

int map_load(scene_t *s, const char *path, const map_opts_t *opts, rb_err_t *err)
{
    char *buf;
    size_t len;
    int rc = fs_read_file(path, MAP_MAX_FILE_BYTES, &buf, &len, err);
    if (rc)
        return rc;
    rc = map_load_mem(s, buf, len, path, opts, err);
    free(buf);
    return rc;
}

void map_info_free(map_info_t *info)
{
    if (!info)
        return;
    free(info->left);
    info->left = NULL;
    info->nleft = 0;
}

int map_add_lights(scene_t *s, const map_t *m, int npolys0, const map_light_opts_t *o, int **light_ent,
                   rb_err_t *err)
{
    mapscene__surflights_t surf = {0};
    mapscene__points_t pt = {.angle_floor = o ? o->angle_floor : 0};
    int nlights0 = s->nlights;
    int rc = mapscene__points(s, m, &surf, &pt, err);
    int nl = s->nlights;
    /* Surface lights: the materials already named by their texture glow,
     * unless the materials file gave them a Ke of their own. */
    for (int i = 0; i < s->nmats && rc == 0; i++) {
        scene_material_t *M = &s->mats[i];
        if (v3_any_positive(M->ke))
            continue;
        for (int k = 0; k < surf.n; k++)
            if (!strcasecmp(surf.v[k].texture, M->name)) {
                M->ke = surf.v[k].ke;
                break;
            }
    }
    if (rc == 0)
        rc = mapscene__sun(s, m, npolys0, err);
    if (light_ent) {
        int *le = rb_malloc((size_t)RB_MAX(s->nlights, 1) * sizeof *le);
        for (int l = 0; l < s->nlights; l++)
            le[l] = l >= nlights0 && l < nl ? pt.light_ent[l] : -1;
        *light_ent = le;
    }
    free(pt.light_ent);
    free(pt.pos);
    free(pt.ent);
    free(surf.v);
    return rc;
}
