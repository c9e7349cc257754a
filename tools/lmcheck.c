/*
 * lmcheck.c - the lightmap as a viewer reads it, against the path tracer
 * (lmcheck.h).
 *
 * Workload: reading scene.obj is linear in its size; a lookup is a walk
 * over the face's fan triangles and four texel reads; the grid is
 * N^2 x (16 + 1) point-in-polygon tests over the face's pieces and one
 * first-hit ray per point kept. The path tracer dominates everything.
 */
#include "lmcheck.h"

#include "lightmap.h"
#include "patch.h"

#include <assert.h>
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- the bake's files ------------------------------------------------------------ */

void lmc_bake_free(lmc_bake_t *bk)
{
    if (!bk)
        return;
    free(bk->first);
    free(bk->n);
    free(bk->pos);
    free(bk->uv);
    image_free(bk->atlas);
    free(bk);
}

lmc_bake_t *lmc_bake_from_lightmap(const scene_t *s, const lightmap_t *lm, double luxel)
{
    lmc_bake_t *bk = rb_calloc(1, sizeof *bk);
    bk->nfaces = s->npolys;
    bk->luxel = luxel;
    bk->first = rb_malloc((size_t)RB_MAX(s->npolys, 1) * sizeof *bk->first);
    bk->n = rb_malloc((size_t)RB_MAX(s->npolys, 1) * sizeof *bk->n);
    bk->pos = rb_malloc((size_t)RB_MAX(s->nverts, 1) * sizeof *bk->pos);
    bk->uv = rb_malloc((size_t)RB_MAX(s->nverts, 1) * sizeof *bk->uv);
    for (int i = 0; i < s->npolys; i++) {
        bk->first[i] = s->polys[i].first;
        bk->n[i] = s->polys[i].n;
    }
    for (int v = 0; v < s->nverts; v++) {
        bk->pos[v] = s->verts[v];
        bk->uv[v][0] = lm->uv[v][0];
        bk->uv[v][1] = 1.0 - lm->uv[v][1]; /* export.c's vt: v up */
    }
    bk->atlas = image_new(lm->atlas->w, lm->atlas->h);
    memcpy(bk->atlas->px, lm->atlas->px, (size_t)lm->atlas->w * (size_t)lm->atlas->h * 3 * sizeof *lm->atlas->px);
    return bk;
}

/* A growable array of T: *p with *n used of *cap. */
#define LMC__PUSH(p, n, cap)                                                                        \
    do {                                                                                            \
        if ((n) == (cap)) {                                                                         \
            (cap) = (cap) ? 2 * (cap) : 64;                                                         \
            (p) = rb_realloc((p), (size_t)(cap) * sizeof *(p));                                     \
        }                                                                                           \
    } while (0)

/* An OBJ index (1-based, or negative: relative to the count so far) into
 * [0, count); -1 if out of range. */
static long lmc__index(long i, long count)
{
    long k = i > 0 ? i - 1 : count + i;
    return i != 0 && k >= 0 && k < count ? k : -1;
}

static int lmc__read_obj(lmc_bake_t *bk, const char *path, rb_err_t *err)
{
    FILE *f = fopen(path, "r");
    if (!f)
        return rb_err_set(err, RB_EIO, "%s: %s", path, strerror(errno));
    vec3_t *v = NULL;
    double(*vt)[2] = NULL;
    long nv = 0, cv = 0, nvt = 0, cvt = 0, ncorner = 0, ccorner = 0, cfaces = 0;
    int rc = 0, line = 0;
    long total = 0;
    char *buf = NULL;
    size_t bufcap = 0;
    ssize_t len;
    while (rc == 0 && (len = getline(&buf, &bufcap, f)) >= 0) {
        line++;
        total += len;
        if (total > LMC_MAX_OBJ_BYTES) {
            rc = rb_err_set(err, RB_ELIMIT, "%s:%d: larger than %d bytes", path, line, LMC_MAX_OBJ_BYTES);
            break;
        }
        char *p = buf;
        while (*p == ' ' || *p == '\t')
            p++;
        if (p[0] == 'v' && p[1] == ' ') {
            double x, y, z;
            if (sscanf(p + 2, "%lf %lf %lf", &x, &y, &z) != 3) {
                rc = rb_err_set(err, RB_EPARSE, "%s:%d: bad vertex", path, line);
                break;
            }
            LMC__PUSH(v, nv, cv);
            v[nv++] = v3(x, y, z);
        } else if (p[0] == 'v' && p[1] == 't' && p[2] == ' ') {
            double a, b;
            if (sscanf(p + 3, "%lf %lf", &a, &b) != 2) {
                rc = rb_err_set(err, RB_EPARSE, "%s:%d: bad texture coordinate", path, line);
                break;
            }
            LMC__PUSH(vt, nvt, cvt);
            vt[nvt][0] = a;
            vt[nvt][1] = b;
            nvt++;
        } else if (p[0] == 'f' && p[1] == ' ') {
            LMC__PUSH(bk->first, bk->nfaces, cfaces);
            long cfaces2 = cfaces; /* n[] grows with first[] */
            bk->n = rb_realloc(bk->n, (size_t)cfaces2 * sizeof *bk->n);
            bk->first[bk->nfaces] = (int)ncorner;
            int k = 0;
            char *q = p + 2, *end;
            for (;;) {
                while (*q == ' ' || *q == '\t')
                    q++;
                if (!*q || *q == '\n' || *q == '\r' || *q == '#')
                    break;
                long iv = strtol(q, &end, 10), it = 0;
                if (end == q || *end != '/') {
                    rc = rb_err_set(err, RB_EPARSE, "%s:%d: face corner without a texture coordinate", path, line);
                    break;
                }
                q = end + 1;
                it = strtol(q, &end, 10);
                if (end == q) {
                    rc = rb_err_set(err, RB_EPARSE, "%s:%d: face corner without a texture coordinate", path, line);
                    break;
                }
                q = end;
                while (*q && *q != ' ' && *q != '\t' && *q != '\n' && *q != '\r')
                    q++; /* the normal index, if any */
                long kv = lmc__index(iv, nv), kt = lmc__index(it, nvt);
                if (kv < 0 || kt < 0) {
                    rc = rb_err_set(err, RB_EPARSE, "%s:%d: index out of range", path, line);
                    break;
                }
                if (ncorner == ccorner) {
                    ccorner = ccorner ? 2 * ccorner : 256;
                    bk->pos = rb_realloc(bk->pos, (size_t)ccorner * sizeof *bk->pos);
                    bk->uv = rb_realloc(bk->uv, (size_t)ccorner * sizeof *bk->uv);
                }
                bk->pos[ncorner] = v[kv];
                bk->uv[ncorner][0] = vt[kt][0];
                bk->uv[ncorner][1] = vt[kt][1];
                ncorner++;
                k++;
            }
            if (rc == 0 && k < 3)
                rc = rb_err_set(err, RB_EPARSE, "%s:%d: face with fewer than 3 corners", path, line);
            if (rc == 0)
                bk->n[bk->nfaces++] = k;
        } else if (p[0] == '#' && line == 1) {
            const char *l = strstr(p, "luxel ");
            if (l)
                bk->luxel = atof(l + 6);
        }
    }
    if (rc == 0 && ferror(f))
        rc = rb_err_set(err, RB_EIO, "%s: read error", path);
    if (rc == 0 && bk->nfaces == 0)
        rc = rb_err_set(err, RB_EPARSE, "%s: no faces", path);
    free(buf);
    free(v);
    free(vt);
    fclose(f);
    return rc;
}

int lmc_bake_read(const char *dir, lmc_bake_t **out, rb_err_t *err)
{
    *out = NULL;
    lmc_bake_t *bk = rb_calloc(1, sizeof *bk);
    size_t n = strlen(dir) + 32;
    char *path = rb_malloc(n);
    snprintf(path, n, "%s/scene.obj", dir);
    int rc = lmc__read_obj(bk, path, err);
    if (rc == 0) {
        snprintf(path, n, "%s/lightmap.hdr", dir);
        bk->atlas = image_read_hdr(path, err);
        if (!bk->atlas)
            rc = err && err->code ? err->code : RB_EIO;
    }
    free(path);
    if (rc != 0) {
        lmc_bake_free(bk);
        return rc;
    }
    *out = bk;
    return 0;
}

int lmc_bake_match(const lmc_bake_t *bk, const scene_t *s, rb_err_t *err)
{
    if (bk->nfaces != s->npolys)
        return rb_err_set(err, RB_EINVAL, "scene.obj has %d faces, the scene %d polygons: not this scene's bake",
                          bk->nfaces, s->npolys);
    double tol = LMC_MATCH_TOL * v3_len(v3_sub(s->maxs, s->mins));
    for (int i = 0; i < s->npolys; i++) {
        const scene_poly_t *p = &s->polys[i];
        if (bk->n[i] != p->n)
            return rb_err_set(err, RB_EINVAL, "scene.obj face %d has %d corners, polygon %d (line %d) %d: not this "
                              "scene's bake", i + 1, bk->n[i], i, p->src_line, p->n);
        for (int k = 0; k < p->n; k++)
            if (!(v3_dist(bk->pos[bk->first[i] + k], s->verts[p->first + k]) <= tol))
                return rb_err_set(err, RB_EINVAL, "scene.obj face %d corner %d is not polygon %d's (line %d): not "
                                  "this scene's bake", i + 1, k + 1, i, p->src_line);
    }
    return 0;
}

/* GL_LINEAR + GL_CLAMP_TO_EDGE at (u, v), OBJ convention (v up). */
static vec3_t lmc__bilinear(const image_t *im, double u, double v)
{
    double fx = u * im->w - 0.5, fy = (1 - v) * im->h - 0.5;
    double x0 = floor(fx), y0 = floor(fy), tx = fx - x0, ty = fy - y0;
    int xs[2], ys[2];
    for (int k = 0; k < 2; k++) {
        double xx = x0 + k, yy = y0 + k;
        xs[k] = xx < 0 ? 0 : xx > im->w - 1 ? im->w - 1 : (int)xx;
        ys[k] = yy < 0 ? 0 : yy > im->h - 1 ? im->h - 1 : (int)yy;
    }
    vec3_t c = v3(0, 0, 0);
    for (int j = 0; j < 2; j++)
        for (int i = 0; i < 2; i++) {
            const float *px = image_at(im, xs[i], ys[j]);
            double w = (i ? tx : 1 - tx) * (j ? ty : 1 - ty);
            c = v3_add(c, v3_scale(v3(px[0], px[1], px[2]), w));
        }
    return c;
}

int lmc_lookup(const lmc_bake_t *bk, int face, vec3_t x, vec3_t *rgb)
{
    if (face < 0 || face >= bk->nfaces)
        return RB_EINVAL;
    const vec3_t *p = bk->pos + bk->first[face];
    const double(*uv)[2] = (const double(*)[2])(bk->uv + bk->first[face]);
    /* The fan triangle that holds x best: the largest smallest
     * barycentric coordinate. */
    double best = -INFINITY, bu = 1, bv = 0, bw = 0;
    int bt = 1;
    for (int k = 1; k + 1 < bk->n[face]; k++) {
        vec3_t e0 = v3_sub(p[k], p[0]), e1 = v3_sub(p[k + 1], p[0]), e2 = v3_sub(x, p[0]);
        double d00 = v3_dot(e0, e0), d01 = v3_dot(e0, e1), d11 = v3_dot(e1, e1);
        double d20 = v3_dot(e2, e0), d21 = v3_dot(e2, e1), den = d00 * d11 - d01 * d01;
        if (!(den > 0))
            continue;
        double b1 = (d11 * d20 - d01 * d21) / den, b2 = (d00 * d21 - d01 * d20) / den, b0 = 1 - b1 - b2;
        double m = fmin(b0, fmin(b1, b2));
        if (m > best) {
            best = m;
            bu = b0;
            bv = b1;
            bw = b2;
            bt = k;
        }
    }
    double u = bu * uv[0][0] + bv * uv[bt][0] + bw * uv[bt + 1][0];
    double v = bu * uv[0][1] + bv * uv[bt][1] + bw * uv[bt + 1][1];
    *rgb = lmc__bilinear(bk->atlas, u, v);
    return 0;
}

/* ---- the points -------------------------------------------------------------------- */

int lmc_face_count(const scene_t *s)
{
    if (!s->poly_face)
        return s->npolys;
    int n = 0;
    for (int i = 0; i < s->npolys; i++)
        n = RB_MAX(n, s->poly_face[i] + 1);
    return n;
}

/* 1 if x (on p's plane) is inside convex polygon p, within tol. */
static int lmc__inside(const scene_t *s, const scene_poly_t *p, vec3_t x, double tol)
{
    for (int k = 0; k < p->n; k++) {
        vec3_t a = s->verts[p->first + k], b = s->verts[p->first + (k + 1) % p->n];
        vec3_t e = v3_sub(b, a);
        double el = v3_len(e);
        if (!(el > 0))
            continue;
        if (v3_dot(v3_cross(e, v3_sub(x, a)), p->plane.n) / el < -tol)
            return 0;
    }
    return 1;
}

/* The first of polys[0 .. n) holding x, or -1. */
static int lmc__which(const scene_t *s, const int *polys, int n, vec3_t x, double tol)
{
    for (int i = 0; i < n; i++)
        if (lmc__inside(s, &s->polys[polys[i]], x, tol))
            return polys[i];
    return -1;
}

/* The distance from x to segment a-b. */
static double lmc__seg_dist(vec3_t x, vec3_t a, vec3_t b)
{
    vec3_t e = v3_sub(b, a);
    double ee = v3_dot(e, e), t = ee > 0 ? v3_dot(v3_sub(x, a), e) / ee : 0;
    t = t < 0 ? 0 : t > 1 ? 1 : t;
    return v3_dist(x, v3_add(a, v3_scale(e, t)));
}

double lmc_contact_distance(const scene_t *s, int poly, vec3_t x)
{
    const plane_t *pl = &s->polys[poly].plane;
    double diag = v3_len(v3_sub(s->maxs, s->mins)), tol = 1e-6 * diag, best = INFINITY;
    for (int q = 0; q < s->npolys; q++) {
        const scene_poly_t *Q = &s->polys[q];
        const vec3_t *qv = s->verts + Q->first;
        int front = 0, off = 0;
        for (int k = 0; k < Q->n; k++) {
            double h = plane_dist(*pl, qv[k]);
            front |= h > tol;
            off |= fabs(h) > tol;
        }
        if (!front || !off) /* behind the face, or on its plane (its own pieces, a coplanar neighbour) */
            continue;
        /* x's nearest point of Q: its projection if inside, else an edge's. */
        double h = plane_dist(Q->plane, x);
        vec3_t y = v3_sub(x, v3_scale(Q->plane.n, h));
        double d = lmc__inside(s, Q, y, 0) ? fabs(h) : INFINITY;
        for (int k = 0; k < Q->n && d > fabs(h); k++)
            d = fmin(d, lmc__seg_dist(x, qv[k], qv[(k + 1) % Q->n]));
        best = fmin(best, d);
    }
    return best;
}

#define LMC__RING 16 /* points around a grid point at distance margin */

int lmc_grid(const scene_t *s, const tracer_t *t, const int *face_group, int nfaces, const lmc_grid_opts_t *o,
             lmc_point_t **out, int *n, lmc_grid_stats_t *st, rb_err_t *err)
{
    *out = NULL;
    *n = 0;
    memset(st, 0, sizeof *st);
    if (o->grid < 1 || o->grid > LMC_MAX_GRID)
        return rb_err_set(err, RB_EINVAL, "lmcheck: grid must be in 1..%d (got %d)", LMC_MAX_GRID, o->grid);
    if (!(o->margin >= 0) || !isfinite(o->margin))
        return rb_err_set(err, RB_EINVAL, "lmcheck: margin must be >= 0 (got %g)", o->margin);
    if (!(o->contact >= 0) || !isfinite(o->contact))
        return rb_err_set(err, RB_EINVAL, "lmcheck: contact distance must be >= 0 (got %g)", o->contact);
    double diag = v3_len(v3_sub(s->maxs, s->mins)), tol = 1e-9 * diag, far = 2 * diag + 1e-300;
    /* Polygons bucketed by face, in index order. */
    int *start = rb_calloc((size_t)nfaces + 1, sizeof *start), *polys = rb_malloc((size_t)RB_MAX(s->npolys, 1) * sizeof *polys);
    for (int i = 0; i < s->npolys; i++) {
        int f = s->poly_face ? s->poly_face[i] : i;
        assert(f >= 0 && f < nfaces);
        start[f + 1]++;
    }
    for (int f = 0; f < nfaces; f++)
        start[f + 1] += start[f];
    int *fill = rb_malloc((size_t)RB_MAX(nfaces, 1) * sizeof *fill);
    memcpy(fill, start, (size_t)nfaces * sizeof *fill);
    for (int i = 0; i < s->npolys; i++)
        polys[fill[s->poly_face ? s->poly_face[i] : i]++] = i;
    free(fill);

    lmc_point_t *p = NULL;
    int np = 0, cap = 0;
    const int N = o->grid;
    for (int f = 0; f < nfaces; f++) {
        if (face_group[f] < 0 || start[f + 1] == start[f])
            continue;
        st->faces++;
        const int *fp = polys + start[f];
        int fn = start[f + 1] - start[f];
        /* The face's rectangle in its first piece's plane basis (the
         * pieces of a split face are planar to within the loader's
         * tolerance, or the piece found below has its own plane). */
        vec3_t nrm = s->polys[fp[0]].plane.n, bu, bv;
        patch_basis(nrm, &bu, &bv);
        double u0 = INFINITY, u1 = -INFINITY, v0 = INFINITY, v1 = -INFINITY;
        vec3_t origin = s->verts[s->polys[fp[0]].first];
        for (int i = 0; i < fn; i++) {
            const scene_poly_t *sp = &s->polys[fp[i]];
            for (int k = 0; k < sp->n; k++) {
                vec3_t d = v3_sub(s->verts[sp->first + k], origin);
                u0 = fmin(u0, v3_dot(d, bu));
                u1 = fmax(u1, v3_dot(d, bu));
                v0 = fmin(v0, v3_dot(d, bv));
                v1 = fmax(v1, v3_dot(d, bv));
            }
        }
        double m = o->margin, du = (u1 - u0 - 2 * m) / N, dv = (v1 - v0 - 2 * m) / N;
        for (int j = 0; j < N; j++)
            for (int i = 0; i < N; i++) {
                st->tried++;
                double pu = u0 + m + (i + 0.5) * du, pv = v0 + m + (j + 0.5) * dv;
                vec3_t x = v3_add(origin, v3_add(v3_scale(bu, pu), v3_scale(bv, pv)));
                int poly = du > 0 && dv > 0 ? lmc__which(s, fp, fn, x, tol) : -1;
                for (int r = 0; poly >= 0 && m > 0 && r < LMC__RING; r++) {
                    double a = 2 * M_PI * r / LMC__RING;
                    vec3_t y = v3_add(x, v3_add(v3_scale(bu, m * cos(a)), v3_scale(bv, m * sin(a))));
                    if (lmc__which(s, fp, fn, y, tol) < 0)
                        poly = -1;
                }
                if (poly < 0) {
                    st->outside++;
                    continue;
                }
                /* Onto the piece's own plane. */
                const plane_t *pl = &s->polys[poly].plane;
                x = v3_sub(x, v3_scale(pl->n, plane_dist(*pl, x)));
                trace_hit_t hit;
                if (trace_first_hit(t, x, v3_add(x, v3_scale(pl->n, far)), &hit) &&
                    v3_dot(s->polys[hit.poly].plane.n, pl->n) > 0) {
                    st->buried++;
                    continue;
                }
                if (o->contact > 0 && !(lmc_contact_distance(s, poly, x) <= o->contact)) {
                    st->far++;
                    continue;
                }
                LMC__PUSH(p, np, cap);
                p[np].x = x;
                p[np].poly = poly;
                p[np].face = f;
                p[np].group = face_group[f];
                np++;
            }
    }
    free(start);
    free(polys);
    *out = p;
    *n = np;
    return 0;
}

/* ---- the measure --------------------------------------------------------------------- */

double lmc_luminance(vec3_t c)
{
    return 0.2126 * c.x + 0.7152 * c.y + 0.0722 * c.z;
}

double lmc_rel_error(vec3_t lm, vec3_t ref)
{
    double r = lmc_luminance(ref);
    return r > 0 ? lmc_luminance(lm) / r - 1 : NAN;
}

static void lmc__add(lmc_summary_t *s, const lmc_point_t *p, const vec3_t *lm, const pt_result_t *ref, int i,
                     double *sum2)
{
    double e = lmc_rel_error(lm[i], ref[i].mean);
    if (isnan(e)) {
        s->black++;
        return;
    }
    s->points++;
    *sum2 += e * e;
    s->mean += e;
    s->within5 += fabs(e) <= 0.05;
    s->ref_rse += lmc_luminance(ref[i].se) / lmc_luminance(ref[i].mean);
    s->lm_mean += lmc_luminance(lm[i]);
    s->ref_mean += lmc_luminance(ref[i].mean);
    /* Insert into the worst list (ties: the earlier point first). */
    int k = LMC_WORST;
    while (k > 0 && (s->worst[k - 1] < 0 || fabs(lmc_rel_error(lm[s->worst[k - 1]], ref[s->worst[k - 1]].mean)) < fabs(e)))
        k--;
    if (k < LMC_WORST) {
        memmove(&s->worst[k + 1], &s->worst[k], (size_t)(LMC_WORST - 1 - k) * sizeof s->worst[0]);
        s->worst[k] = i;
    }
    (void)p;
}

static void lmc__finish(lmc_summary_t *s, double sum2)
{
    if (s->points == 0)
        return;
    double n = s->points;
    s->rms = sqrt(sum2 / n);
    s->mean /= n;
    s->within5 /= n;
    s->ref_rse /= n;
    s->lm_mean /= n;
    s->ref_mean /= n;
}

void lmc_summarize(const lmc_point_t *p, int n, const vec3_t *lm, const pt_result_t *ref, int ngroups,
                   lmc_summary_t *sum, lmc_summary_t *all)
{
    double *s2 = rb_calloc((size_t)ngroups + 1, sizeof *s2);
    for (int g = 0; g <= ngroups; g++) {
        lmc_summary_t *s = g < ngroups ? &sum[g] : all;
        memset(s, 0, sizeof *s);
        for (int k = 0; k < LMC_WORST; k++)
            s->worst[k] = -1;
    }
    for (int i = 0; i < n; i++) {
        assert(p[i].group >= 0 && p[i].group < ngroups);
        lmc__add(&sum[p[i].group], p, lm, ref, i, &s2[p[i].group]);
        lmc__add(all, p, lm, ref, i, &s2[ngroups]);
    }
    for (int g = 0; g < ngroups; g++)
        lmc__finish(&sum[g], s2[g]);
    lmc__finish(all, s2[ngroups]);
    free(s2);
}
