/*
 * fixtures.c - the tests' shared helpers (fixtures.h).
 */
#include "fixtures.h"

#include <dirent.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "bspfile.h"
#include "obj.h"
#include "test.h"

/* ---- scenes ------------------------------------------------------------- */

void fx_quad(scene_t *s, vec3_t a, vec3_t b, vec3_t c, vec3_t d, int m)
{
    ASSERT_EQ(scene_add_quad(s, a, b, c, d, m), 1);
}

void fx_box(scene_t *s, vec3_t lo, vec3_t hi, int m, int inward, int skip_mask)
{
    int faces = 0;
    for (int i = 0; i < 6; i++)
        faces += !(skip_mask >> i & 1);
    ASSERT_EQ(scene_add_box(s, lo, hi, m, inward, skip_mask), faces);
}

scene_t *fx_furnace_scene(vec3_t e, vec3_t rho)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "furnace", rho, e);
    fx_box(s, v3(0, 0, 0), v3(4, 3, 5), m, 1, 0);
    fx_box(s, v3(1.2, 0.9, 1.5), v3(2.7, 1.9, 3.5), m, 0, 0);
    return s;
}

scene_t *fx_load_obj_text(const char *text, int want_rc, rb_err_t *err)
{
    scene_t *s = scene_new();
    rb_err_t e;
    if (!err)
        err = &e;
    err->msg[0] = 0;
    int rc = obj_load_mem(s, text, strlen(text), "t.obj", NULL, err);
    if (rc != want_rc)
        fprintf(stderr, "load: rc %d, want %d: %s\n", rc, want_rc, err->msg);
    ASSERT_EQ(rc, want_rc);
    return s;
}

scene_t *fx_load_obj(const char *rel)
{
    scene_t *s = scene_new();
    rb_err_t err = {{0}};
    if (obj_load(s, test_path(rel), &err) != 0) {
        fprintf(stderr, "%s\n", err.msg);
        ASSERT(0);
    }
    return s;
}

int fx_has_warning(const scene_t *s, const char *text)
{
    for (int i = 0; i < s->nwarnings; i++)
        if (strstr(s->warnings[i], text))
            return 1;
    return 0;
}

/* ---- random numbers ----------------------------------------------------- */

double fx_xorshift_unit(fx_rng_t *r)
{
    r->s ^= r->s << 13;
    r->s ^= r->s >> 7;
    r->s ^= r->s << 17;
    return (double)(r->s >> 11) * (1.0 / 9007199254740992.0);
}

uint64_t fx_splitmix(fx_rng_t *r)
{
    uint64_t z = (r->s += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}

double fx_splitmix_unit(fx_rng_t *r)
{
    return (double)(fx_splitmix(r) >> 11) * (1.0 / 9007199254740992.0);
}

/* ---- files -------------------------------------------------------------- */

char *fx_slurp(const char *path, size_t *len)
{
    size_t n;
    char *p = test_read_file(path, &n);
    if (!p)
        fprintf(stderr, "cannot read %s\n", path);
    ASSERT(p);
    if (len)
        *len = n;
    return p;
}

const char *fx_tmp_path(const char *name)
{
    static char buf[8][512];
    static int k;
    k = (k + 1) % 8;
    snprintf(buf[k], sizeof buf[k], "%s/%s", test_tmpdir(), name);
    return buf[k];
}

int fx_count_entries(const char *dir)
{
    DIR *d = opendir(dir);
    ASSERT(d);
    int n = 0;
    struct dirent *e;
    while ((e = readdir(d)))
        if (strcmp(e->d_name, ".") && strcmp(e->d_name, ".."))
            n++;
    closedir(d);
    return n;
}

/* ---- closed forms and comparisons --------------------------------------- */

double fx_rect_solid_angle(double h, double x0, double x1, double y0, double y1)
{
    /* The corner terms, + on the diagonal (x0, y0), (x1, y1). */
    double xs[2] = {x0, x1}, ys[2] = {y0, y1}, sum = 0;
    for (int i = 0; i < 2; i++)
        for (int j = 0; j < 2; j++) {
            double x = xs[i], y = ys[j];
            double f = atan(x * y / (h * sqrt(x * x + y * y + h * h)));
            sum += (i == j) ? f : -f;
        }
    return fabs(sum);
}

double fx_unshot_sum(const scene_t *s, const patch_set_t *ps, const rad_state_t *st, int c)
{
    double us = 0;
    for (int i = 0; i < ps->n; i++)
        us += M_PI * ps->p[i].area * v3_comp(st->unshot[i], c);
    for (int l = 0; l < s->nlights; l++)
        if (!st->light_shot[l])
            us += 4 * M_PI * v3_comp(s->lights[l].intensity, c);
    return us;
}

int fx_same_state(const rad_state_t *a, const rad_state_t *b)
{
    return a->npatches == b->npatches && a->nlights == b->nlights && a->iteration == b->iteration &&
           a->rays == b->rays && !memcmp(&a->emitted, &b->emitted, sizeof a->emitted) &&
           !memcmp(&a->absorbed, &b->absorbed, sizeof a->absorbed) &&
           !memcmp(&a->unshot_power, &b->unshot_power, sizeof a->unshot_power) &&
           !memcmp(&a->shot, &b->shot, sizeof a->shot) && !memcmp(&a->escaped, &b->escaped, sizeof a->escaped) &&
           !memcmp(a->radiance, b->radiance, sizeof(vec3_t) * (size_t)a->npatches) &&
           !memcmp(a->unshot, b->unshot, sizeof(vec3_t) * (size_t)a->npatches) &&
           !memcmp(a->light_shot, b->light_shot, (size_t)a->nlights) && a->overshot == b->overshot &&
           !memcmp(&a->unshot_abs, &b->unshot_abs, sizeof a->unshot_abs);
}

int fx_cmp_int(const void *a, const void *b)
{
    int x = *(const int *)a, y = *(const int *)b;
    return (x > y) - (x < y);
}

bake_t *fx_bake(scene_t *s, double size, int with_pvs, bake_phase_t until)
{
    bake_opts_t o = {
        .patch_size = size > 0 ? size : 0,
        .patch_scale = size < 0 ? -size : 1,
        .no_pvs = !with_pvs,
        .trace = trace_default_backend(),
        .threads = 2,
    };
    bake_t *k = bake_new(s, &o);
    rb_err_t err = {{0}};
    if (bake_prepare(k, until, &err) < 0) {
        fprintf(stderr, "%s\n", err.msg);
        ASSERT(0);
    }
    return k;
}

void fx_lmbake_open(fx_lmbake_t *k, scene_t *s, double patch)
{
    memset(k, 0, sizeof *k);
    k->bk = fx_bake(s, patch, 0, BAKE_TRACER);
    k->s = k->bk->scene;
    k->b = k->bk->bsp;
    k->ps = k->bk->patches;
    k->tr = k->bk->tracer;
    k->rad = calloc((size_t)RB_MAX(k->ps->n, 1), sizeof *k->rad);
    ASSERT(k->rad);
}

void fx_lmbake_free(fx_lmbake_t *k)
{
    lightmap_free(k->lm);
    free(k->rad);
    bake_free(k->bk);
    memset(k, 0, sizeof *k);
}

fx_traced_t fx_traced_open(scene_t *s)
{
    fx_traced_t k = {s, NULL, NULL};
    rb_err_t err = {{0}};
    ASSERT(scene_finish(s, &err) == 0);
    k.b = bsp_build(s, NULL, &err);
    ASSERT(k.b);
    k.t = trace_new(s, k.b, TRACE_BSP, &err);
    ASSERT(k.t);
    return k;
}

void fx_traced_close(fx_traced_t *k)
{
    trace_free(k->t);
    bsp_free(k->b);
    scene_free(k->s);
}

struct bspfile *fx_load_lit_ref(const char *rel)
{
    rb_err_t err = {{0}};
    bspfile_t *f = NULL;
    size_t n = strlen(rel);
    char faces[4096], unlit[4096];
    const char *tail = ".ericw-bounce.bsp";
    size_t tl = strlen(tail);
    ASSERT(n > tl && n + 16 < sizeof faces);
    snprintf(faces, sizeof faces, "%.*s.ericw-bounce.faces", (int)(n - tl), rel);
    snprintf(unlit, sizeof unlit, "%.*s.unlit.bsp", (int)(n - tl), rel);
    FILE *probe = fopen(test_path(rel), "rb");
    if (probe || strcmp(rel + n - tl, tail) != 0) {
        if (probe)
            fclose(probe);
        ASSERT(bspfile_load(test_path(rel), &f, &err) == 0);
        return f;
    }
    size_t len = 0;
    uint8_t *rec = (uint8_t *)fx_slurp(test_path(faces), &len);
    ASSERT(rec && len >= 12 && !memcmp(rec, "RBLO", 4));
    uint32_t nf = (uint32_t)rec[4] | (uint32_t)rec[5] << 8 | (uint32_t)rec[6] << 16 | (uint32_t)rec[7] << 24;
    uint32_t ll = (uint32_t)rec[8] | (uint32_t)rec[9] << 8 | (uint32_t)rec[10] << 16 | (uint32_t)rec[11] << 24;
    bspfile_t *u = NULL;
    ASSERT(bspfile_load(test_path(unlit), &u, &err) == 0);
    ASSERT(len == 12 + 8 * (size_t)nf && (int)nf == u->nfaces);
    int32_t *ofs = rb_malloc((size_t)nf * sizeof *ofs);
    uint8_t(*st)[BSPFILE_MAX_STYLES] = rb_malloc((size_t)nf * sizeof *st);
    for (uint32_t k = 0; k < nf; k++) {
        const uint8_t *r = rec + 12 + 8 * (size_t)k;
        ofs[k] = (int32_t)((uint32_t)r[0] | (uint32_t)r[1] << 8 | (uint32_t)r[2] << 16 | (uint32_t)r[3] << 24);
        memcpy(st[k], r + 4, BSPFILE_MAX_STYLES);
    }
    uint8_t *light = rb_calloc(RB_MAX(ll, 1), 1);
    bspfile_out_t o = {.styles = (const uint8_t(*)[BSPFILE_MAX_STYLES])st, .lightofs = ofs, .lighting = light,
                       .lightlen = ll};
    uint8_t *buf = NULL;
    size_t bl = 0;
    ASSERT(bspfile_write_mem(u, &o, &buf, &bl, &err) == 0);
    ASSERT(bspfile_parse(buf, bl, rel, &f, &err) == 0);
    free(buf);
    free(light);
    free(st);
    free(ofs);
    free(rec);
    bspfile_free(u);
    return f;
}

