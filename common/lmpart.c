/*
 * lmpart.c - the luxel phase in parts (lmpart.h): charts kept per pass
 * and polygon, and their byte form.
 *
 * Bytes, little-endian (docs/formats.md "Luxel parts"):
 *   "RBLP", u32 version (1), u32 first, u32 end, u32 npasses, then per
 *   pass: u32 pass, u32 ncharts, then per chart: u32 poly, u32 w, u32 h,
 *   u8 has_incident, i64 counters[LMPART_COUNTERS], w*h kind bytes,
 *   w*h*3 f32 atlas, and w*h*3 f32 incident if has_incident.
 * Passes and polygons strictly increasing; polygons in [first, end).
 */
#include "lmpart.h"

#include <math.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>

#define LMPART__MAGIC "RBLP"
#define LMPART__VERSION 1u
#define LMPART__MAX_DIM 32767       /* a chart's side: image.h's IMAGE_MAX_DIM */
#define LMPART__MAX_KIND 3          /* lightmap.h's LIGHTMAP_FILL */
#define LMPART__MAX_COUNT (INT64_C(1) << 52)

typedef struct lmpart__chart {
    int held;      /* kept (recording) or put (replaying) */
    int w, h, has_inc;
    const uint8_t *kind;
    const float *atlas, *inc;
    int64_t cnt[LMPART_COUNTERS];
    void *own;     /* recording: the kept arrays, one block */
} lmpart__chart_t;

struct lmpart {
    int npolys;
    int recording;
    uint8_t *want;                            /* per polygon, recording */
    int npasses;                              /* passes begun */
    lmpart__chart_t *pass[LMPART_MAX_PASSES]; /* npolys each, allocated on first use */
    void **blobs;                             /* replaying: the bytes put, which charts point into */
    int nblobs;
    int cap_blobs;
    atomic_long refused, copied;
    vec3_t *bounce[LMPART_MAX_PASSES]; /* lmpart_keep_bounce's, per pass */
    int nbounce[LMPART_MAX_PASSES];
    uint64_t bounce_rays[LMPART_MAX_PASSES];
};

lmpart_t *lmpart_new(int npolys)
{
    lmpart_t *p = rb_calloc(1, sizeof *p);
    p->npolys = npolys > 0 ? npolys : 0;
    p->want = rb_calloc((size_t)RB_MAX(p->npolys, 1), 1);
    return p;
}

void lmpart_free(lmpart_t *p)
{
    if (!p)
        return;
    for (int k = 0; k < LMPART_MAX_PASSES; k++) {
        if (!p->pass[k])
            continue;
        for (int i = 0; i < p->npolys; i++)
            free(p->pass[k][i].own);
        free(p->pass[k]);
    }
    for (int k = 0; k < LMPART_MAX_PASSES; k++)
        free(p->bounce[k]);
    for (int i = 0; i < p->nblobs; i++)
        free(p->blobs[i]);
    free(p->blobs);
    free(p->want);
    free(p);
}

static lmpart__chart_t *lmpart__pass(lmpart_t *p, int pass)
{
    if (!p->pass[pass])
        p->pass[pass] = rb_calloc((size_t)RB_MAX(p->npolys, 1), sizeof *p->pass[pass]);
    return p->pass[pass];
}

void lmpart_want(lmpart_t *p, int first, int end)
{
    p->recording = 1;
    for (int i = RB_MAX(first, 0); i < end && i < p->npolys; i++)
        p->want[i] = 1;
}

void lmpart_rewind(lmpart_t *p)
{
    memset(p->want, 0, (size_t)RB_MAX(p->npolys, 1));
    for (int k = 0; k < LMPART_MAX_PASSES; k++) {
        if (!p->pass[k])
            continue;
        for (int i = 0; i < p->npolys; i++)
            free(p->pass[k][i].own);
        memset(p->pass[k], 0, (size_t)RB_MAX(p->npolys, 1) * sizeof *p->pass[k]);
    }
    p->npasses = 0;
}

const vec3_t *lmpart_bounce(const lmpart_t *p, int pass, int n, uint64_t *rays)
{
    if (!p || pass < 0 || pass >= LMPART_MAX_PASSES || !p->bounce[pass] || p->nbounce[pass] != n)
        return NULL;
    *rays = p->bounce_rays[pass];
    return p->bounce[pass];
}

void lmpart_keep_bounce(lmpart_t *p, int pass, const vec3_t *v, int n, uint64_t rays)
{
    if (!p || pass < 0 || pass >= LMPART_MAX_PASSES || n < 0)
        return;
    free(p->bounce[pass]);
    p->bounce[pass] = rb_malloc((size_t)RB_MAX(n, 1) * sizeof *v);
    memcpy(p->bounce[pass], v, (size_t)n * sizeof *v);
    p->nbounce[pass] = n;
    p->bounce_rays[pass] = rays;
}

long lmpart_refused(const lmpart_t *p)
{
    return p ? atomic_load(&((lmpart_t *)p)->refused) : 0;
}

int lmpart_pass(lmpart_t *p)
{
    if (!p || p->npasses >= LMPART_MAX_PASSES)
        return -1;
    int k = p->npasses++;
    lmpart__pass(p, k);
    return k;
}

int lmpart_recording(const lmpart_t *p)
{
    return p && p->recording;
}

int lmpart_lights(const lmpart_t *p, int pass, int poly)
{
    if (!p || pass < 0 || poly < 0 || poly >= p->npolys)
        return 1;
    if (p->recording)
        return p->want[poly];
    return !(p->pass[pass] && p->pass[pass][poly].held);
}

void lmpart_keep(lmpart_t *p, int pass, int poly, int w, int h, const uint8_t *kind, const float *atlas,
                 const float *incident, const int64_t *counters)
{
    if (!p || !p->recording || pass < 0 || poly < 0 || poly >= p->npolys || !p->want[poly] || w < 1 || h < 1)
        return;
    lmpart__chart_t *c = &p->pass[pass][poly];
    size_t n = (size_t)w * (size_t)h, fl = n * 3 * sizeof(float);
    uint8_t *blk = rb_malloc(n + fl * (incident ? 2 : 1));
    memcpy(blk, kind, n);
    memcpy(blk + n, atlas, fl);
    if (incident)
        memcpy(blk + n + fl, incident, fl);
    free(c->own);
    c->own = blk;
    c->kind = blk;
    c->atlas = (const float *)(void *)(blk + n);
    c->inc = incident ? (const float *)(void *)(blk + n + fl) : NULL;
    c->w = w, c->h = h, c->has_inc = incident != NULL;
    for (int k = 0; k < LMPART_LUXEL_AT; k++)
        c->cnt[k] = counters ? counters[k] : 0;
    c->held = 1;
}

void lmpart_keep_luxel(lmpart_t *p, int pass, int poly, const int64_t *counters)
{
    if (!p || !p->recording || pass < 0 || poly < 0 || poly >= p->npolys || !p->pass[pass][poly].held)
        return;
    for (int k = LMPART_LUXEL_AT; k < LMPART_COUNTERS; k++)
        p->pass[pass][poly].cnt[k] = counters[k - LMPART_LUXEL_AT];
}

int lmpart_chart(lmpart_t *p, int pass, int poly, int w, int h, int has_incident, const uint8_t **kind,
                 const float **atlas, const float **incident, const int64_t **counters)
{
    if (!p || p->recording || pass < 0 || poly < 0 || poly >= p->npolys || !p->pass[pass])
        return 0;
    lmpart__chart_t *c = &p->pass[pass][poly];
    if (!c->held)
        return 0;
    if (c->w != w || c->h != h || c->has_inc != (has_incident != 0)) {
        atomic_fetch_add(&p->refused, 1);
        return 0;
    }
    *kind = c->kind;
    *atlas = c->atlas;
    *incident = c->inc;
    *counters = c->cnt;
    atomic_fetch_add(&p->copied, 1);
    return 1;
}

const int64_t *lmpart_counters(const lmpart_t *p, int pass, int poly, int w, int h, int has_incident)
{
    if (!p || p->recording || pass < 0 || poly < 0 || poly >= p->npolys || !p->pass[pass])
        return NULL;
    const lmpart__chart_t *c = &p->pass[pass][poly];
    if (!c->held || c->w != w || c->h != h || c->has_inc != (has_incident != 0))
        return NULL;
    return c->cnt;
}

int lmpart_same(const lmpart_t *a, const lmpart_t *b, int first, int end)
{
    if (!a || !b || a->npolys != b->npolys)
        return 0;
    first = RB_MAX(first, 0);
    end = RB_MIN(end, a->npolys);
    for (int k = 0; k < LMPART_MAX_PASSES; k++)
        for (int i = first; i < end; i++) {
            const lmpart__chart_t *x = a->pass[k] ? &a->pass[k][i] : NULL, *y = b->pass[k] ? &b->pass[k][i] : NULL;
            int hx = x && x->held, hy = y && y->held;
            if (hx != hy)
                return 0;
            if (!hx)
                continue;
            size_t n = (size_t)x->w * (size_t)x->h;
            if (x->w != y->w || x->h != y->h || x->has_inc != y->has_inc || memcmp(x->cnt, y->cnt, sizeof x->cnt) ||
                memcmp(x->kind, y->kind, n) || memcmp(x->atlas, y->atlas, n * 3 * sizeof(float)) ||
                (x->has_inc && memcmp(x->inc, y->inc, n * 3 * sizeof(float))))
                return 0;
        }
    return 1;
}

void lmpart_drop(lmpart_t *p, int first, int end)
{
    for (int k = 0; k < LMPART_MAX_PASSES; k++)
        for (int i = RB_MAX(first, 0); p->pass[k] && i < end && i < p->npolys; i++) {
            free(p->pass[k][i].own);
            memset(&p->pass[k][i], 0, sizeof p->pass[k][i]);
        }
}

long lmpart_copied(const lmpart_t *p)
{
    return p ? atomic_load(&((lmpart_t *)p)->copied) : 0;
}

/* ---- bytes ---------------------------------------------------------------------- */

typedef struct lmpart__buf {
    uint8_t *b;
    size_t n;
    int cap;
} lmpart__buf_t;

static void lmpart__put(lmpart__buf_t *o, const void *x, size_t n)
{
    rb_grow(&o->b, &o->cap, (int)(o->n + n), 1); /* bounded by LMPART_MAX_BYTES */
    memcpy(o->b + o->n, x, n);
    o->n += n;
}

static void lmpart__u32(lmpart__buf_t *o, uint32_t v)
{
    uint8_t b[4] = {(uint8_t)v, (uint8_t)(v >> 8), (uint8_t)(v >> 16), (uint8_t)(v >> 24)};
    lmpart__put(o, b, 4);
}

static void lmpart__u64(lmpart__buf_t *o, uint64_t v)
{
    lmpart__u32(o, (uint32_t)v);
    lmpart__u32(o, (uint32_t)(v >> 32));
}

static void lmpart__floats(lmpart__buf_t *o, const float *f, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        uint32_t u;
        memcpy(&u, &f[i], 4);
        lmpart__u32(o, u);
    }
}

/* The size of polygon range [first, end)'s charts in every pass. */
static size_t lmpart__size(const lmpart_t *p, int first, int end, int *npasses)
{
    size_t n = 20;
    *npasses = 0;
    for (int k = 0; k < p->npasses; k++) {
        (*npasses)++;
        n += 8;
        for (int i = first; i < end; i++) {
            const lmpart__chart_t *c = &p->pass[k][i];
            if (c->held)
                n += 13 + 8 * LMPART_COUNTERS + (size_t)c->w * c->h * (1 + 12 * (size_t)(1 + c->has_inc));
        }
    }
    return n;
}

int lmpart_take(const lmpart_t *p, int first, int end, void **bytes, size_t *len, rb_err_t *err)
{
    *bytes = NULL;
    *len = 0;
    first = RB_MAX(first, 0);
    end = RB_MIN(end, p->npolys);
    int np;
    size_t want = lmpart__size(p, first, end, &np);
    if (want > LMPART_MAX_BYTES)
        return rb_err_set(err, RB_ELIMIT, "luxel part of polygons %d..%d: %zu bytes, over the bound of %u", first,
                          end - 1, want, LMPART_MAX_BYTES);
    lmpart__buf_t o = {0};
    lmpart__put(&o, LMPART__MAGIC, 4);
    lmpart__u32(&o, LMPART__VERSION);
    lmpart__u32(&o, (uint32_t)first);
    lmpart__u32(&o, (uint32_t)end);
    lmpart__u32(&o, (uint32_t)np);
    for (int k = 0; k < p->npasses; k++) {
        uint32_t nc = 0;
        for (int i = first; i < end; i++)
            nc += (uint32_t)p->pass[k][i].held;
        lmpart__u32(&o, (uint32_t)k);
        lmpart__u32(&o, nc);
        for (int i = first; i < end; i++) {
            const lmpart__chart_t *c = &p->pass[k][i];
            if (!c->held)
                continue;
            size_t n = (size_t)c->w * (size_t)c->h;
            lmpart__u32(&o, (uint32_t)i);
            lmpart__u32(&o, (uint32_t)c->w);
            lmpart__u32(&o, (uint32_t)c->h);
            uint8_t hi = (uint8_t)c->has_inc;
            lmpart__put(&o, &hi, 1);
            for (int j = 0; j < LMPART_COUNTERS; j++)
                lmpart__u64(&o, (uint64_t)c->cnt[j]);
            lmpart__put(&o, c->kind, n);
            lmpart__floats(&o, c->atlas, n * 3);
            if (c->has_inc)
                lmpart__floats(&o, c->inc, n * 3);
        }
    }
    *bytes = o.b ? o.b : rb_malloc(1);
    *len = o.n;
    return 0;
}

typedef struct lmpart__rd {
    const uint8_t *b;
    size_t n, at;
} lmpart__rd_t;

static int lmpart__get(lmpart__rd_t *r, size_t n, const uint8_t **out)
{
    if (n > r->n - r->at)
        return -1;
    *out = r->b + r->at;
    r->at += n;
    return 0;
}

static int lmpart__r32(lmpart__rd_t *r, uint32_t *v)
{
    const uint8_t *b;
    if (lmpart__get(r, 4, &b) < 0)
        return -1;
    *v = (uint32_t)b[0] | (uint32_t)b[1] << 8 | (uint32_t)b[2] << 16 | (uint32_t)b[3] << 24;
    return 0;
}

/* n floats from the bytes into f, each finite and >= 0. */
static int lmpart__rfloats(lmpart__rd_t *r, float *f, size_t n)
{
    const uint8_t *b;
    if (n > (r->n - r->at) / 4 || lmpart__get(r, n * 4, &b) < 0)
        return -1;
    for (size_t i = 0; i < n; i++) {
        uint32_t u = (uint32_t)b[4 * i] | (uint32_t)b[4 * i + 1] << 8 | (uint32_t)b[4 * i + 2] << 16 |
                     (uint32_t)b[4 * i + 3] << 24;
        memcpy(&f[i], &u, 4);
        if (!isfinite(f[i]) || f[i] < 0)
            return -2;
    }
    return 0;
}

int lmpart_put(lmpart_t *p, int first, int end, const void *bytes, size_t len, rb_err_t *err)
{
    if (len > LMPART_MAX_BYTES)
        return rb_err_set(err, RB_ELIMIT, "luxel part: %zu bytes, over the bound of %u", len, LMPART_MAX_BYTES);
    lmpart__rd_t r = {.b = bytes, .n = len};
    const uint8_t *m;
    uint32_t ver = 0, f0 = 0, e0 = 0, np = 0;
    if (lmpart__get(&r, 4, &m) < 0 || memcmp(m, LMPART__MAGIC, 4) != 0)
        return rb_err_set(err, RB_EINVAL, "luxel part: not a luxel part (magic)");
    if (lmpart__r32(&r, &ver) < 0 || ver != LMPART__VERSION)
        return rb_err_set(err, RB_EINVAL, "luxel part: version %u, expected %u", ver, LMPART__VERSION);
    if (lmpart__r32(&r, &f0) < 0 || lmpart__r32(&r, &e0) < 0 || f0 != (uint32_t)first || e0 != (uint32_t)end)
        return rb_err_set(err, RB_EINVAL, "luxel part: polygons %u..%u, expected %d..%d", f0, e0, first, end);
    if (first < 0 || end > p->npolys || first > end)
        return rb_err_set(err, RB_EINVAL, "luxel part: polygons %d..%d outside the scene's %d", first, end,
                          p->npolys);
    if (lmpart__r32(&r, &np) < 0 || np > LMPART_MAX_PASSES)
        return rb_err_set(err, RB_EINVAL, "luxel part: %u passes, at most %d", np, LMPART_MAX_PASSES);
    /* Parsed into a private copy first: nothing is kept unless all of it is good. */
    typedef struct { int pass, poly; lmpart__chart_t c; } got_t;
    got_t *got = NULL;
    int ngot = 0, capgot = 0;
    float *data = NULL;
    size_t ndata = 0;
    int capdata = 0;
    int rc = 0;
    long prev_pass = -1;
    const char *why = NULL;
    for (uint32_t k = 0; k < np && !why; k++) {
        uint32_t pass, nc;
        if (lmpart__r32(&r, &pass) < 0 || lmpart__r32(&r, &nc) < 0) {
            why = "truncated pass header";
            break;
        }
        if ((long)pass <= prev_pass || pass >= LMPART_MAX_PASSES) {
            why = "passes out of order or past the bound";
            break;
        }
        prev_pass = pass;
        if (nc > (uint32_t)(end - first)) {
            why = "more charts than polygons";
            break;
        }
        long prev_poly = -1;
        for (uint32_t j = 0; j < nc; j++) {
            uint32_t poly, w, h;
            const uint8_t *hi, *kind;
            if (lmpart__r32(&r, &poly) < 0 || lmpart__r32(&r, &w) < 0 || lmpart__r32(&r, &h) < 0 ||
                lmpart__get(&r, 1, &hi) < 0) {
                why = "truncated chart header";
                break;
            }
            if ((long)poly <= prev_poly || poly < (uint32_t)first || poly >= (uint32_t)end) {
                why = "chart polygon out of order or outside the part";
                break;
            }
            prev_poly = poly;
            if (w < 1 || h < 1 || w > LMPART__MAX_DIM || h > LMPART__MAX_DIM || *hi > 1) {
                why = "chart size or incident flag out of bounds";
                break;
            }
            got_t g = {.pass = (int)pass, .poly = (int)poly};
            g.c.w = (int)w, g.c.h = (int)h, g.c.has_inc = *hi;
            for (int c = 0; c < LMPART_COUNTERS && !why; c++) {
                uint32_t lo32, hi32;
                if (lmpart__r32(&r, &lo32) < 0 || lmpart__r32(&r, &hi32) < 0)
                    why = "truncated counters";
                else if ((g.c.cnt[c] = (int64_t)((uint64_t)hi32 << 32 | lo32)) < 0 ||
                         g.c.cnt[c] > LMPART__MAX_COUNT)
                    why = "counter out of bounds";
            }
            if (why)
                break;
            size_t n = (size_t)w * h;
            if (n > r.n - r.at || lmpart__get(&r, n, &kind) < 0) {
                why = "truncated kinds";
                break;
            }
            for (size_t t = 0; t < n && !why; t++)
                if (kind[t] > LMPART__MAX_KIND)
                    why = "texel kind out of bounds";
            if (why)
                break;
            size_t nf = n * 3 * (size_t)(1 + g.c.has_inc);
            if (nf > (r.n - r.at) / 4) {
                why = "truncated texels";
                break;
            }
            rb_grow(&data, &capdata, (int)(ndata + nf), sizeof *data); /* nf < len / 4 */
            int fr = lmpart__rfloats(&r, data + ndata, nf);
            if (fr < 0) {
                why = fr == -1 ? "truncated texels" : "a texel not finite or negative";
                break;
            }
            /* kinds are kept as offsets for now: data may move */
            g.c.kind = kind;
            g.c.atlas = (const float *)(uintptr_t)ndata;
            ndata += nf;
            rb_grow(&got, &capgot, ngot + 1, sizeof *got);
            got[ngot++] = g;
        }
    }
    if (!why && r.at != r.n)
        why = "bytes after the last chart";
    if (why) {
        rc = rb_err_set(err, RB_EINVAL, "luxel part of polygons %d..%d: %s", first, end - 1, why);
    } else {
        /* One block for the kinds and floats of this part. */
        size_t nk = 0;
        for (int i = 0; i < ngot; i++)
            nk += (size_t)got[i].c.w * got[i].c.h;
        uint8_t *blk = rb_malloc(ndata * sizeof *data + nk + 1);
        memcpy(blk, data, ndata * sizeof *data);
        uint8_t *kp = blk + ndata * sizeof *data;
        for (int i = 0; i < ngot; i++) {
            got_t *g = &got[i];
            size_t n = (size_t)g->c.w * g->c.h;
            memcpy(kp, g->c.kind, n);
            lmpart__chart_t *c = &lmpart__pass(p, g->pass)[g->poly];
            free(c->own);
            *c = g->c;
            c->own = NULL;
            c->kind = kp;
            c->atlas = (const float *)(void *)blk + (uintptr_t)g->c.atlas;
            c->inc = c->has_inc ? c->atlas + n * 3 : NULL;
            c->held = 1;
            kp += n;
        }
        rb_grow(&p->blobs, &p->cap_blobs, p->nblobs + 1, sizeof *p->blobs);
        p->blobs[p->nblobs++] = blk;
    }
    free(got);
    free(data);
    return rc;
}
