/*
 * chart.c - scenes, pipeline, resampling, error metrics, Pareto front and
 * reference cache of radbake-chart (chart.h).
 *
 * Workload: resampling visits, per reference patch, the patches of its own
 * polygon (a point-in-convex-polygon test each), so it is quadratic in
 * the patches per polygon: fine for the bench scenes (a few thousand
 * patches per polygon at most), not meant for a big level's one huge
 * floor. Everything else is linear.
 */
#include "chart.h"

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- scenes ------------------------------------------------------------------ */

/* The scene builders moved to common/scene.c; these forward to them. */
void chart_quad(scene_t *s, vec3_t p0, vec3_t p1, vec3_t p2, vec3_t p3, int m)
{
    scene_add_quad(s, p0, p1, p2, p3, m);
}

void chart_box(scene_t *s, vec3_t lo, vec3_t hi, int m, int inward, int skip_mask)
{
    scene_add_box(s, lo, hi, m, inward, skip_mask);
}

scene_t *chart_scene_furnace(double rho, double e)
{
    scene_t *s = scene_new();
    scene_set_name(s, "furnace");
    int m = scene_add_material(s, "furnace", v3(rho, rho, rho), v3(e, e, e));
    chart_box(s, v3(0, 0, 0), v3(4, 3, 5), m, 1, 0);
    chart_box(s, v3(1.2, 0.9, 1.5), v3(2.7, 1.9, 3.5), m, 0, 0);
    return s;
}

/* ---- the pipeline ------------------------------------------------------------- */

bake_t *chart_bake_open(scene_t *s, double size_factor, int adapt, int with_pvs, trace_backend_t be, rb_err_t *err)
{
    bake_opts_t o = {.patch_scale = size_factor, .adapt = adapt, .no_pvs = !with_pvs, .trace = be};
    bake_t *k = bake_new(s, &o);
    if (bake_prepare(k, BAKE_READY, err) < 0) {
        bake_free(k);
        return NULL;
    }
    return k;
}

/* ---- resampling ----------------------------------------------------------------- */

double chart_grey(vec3_t v)
{
    return v3_grey(v);
}

/* Is x (on the plane of the convex polygon p[0..n), normal nrm) inside it
 * or on its boundary, to a tolerance relative to the polygon's size? */
static int chart__inside(vec3_t x, const vec3_t *p, int n, vec3_t nrm)
{
    double size = 0;
    for (int k = 0; k < n; k++)
        size = fmax(size, v3_dist(p[k], p[0]));
    double tol = 1e-9 * size;
    for (int k = 0; k < n; k++) {
        vec3_t e = v3_sub(p[(k + 1) % n], p[k]);
        double le = v3_len(e);
        if (!(le > 0))
            continue;
        /* inward edge normal (counter-clockwise around nrm) */
        vec3_t in = v3_scale(v3_cross(nrm, e), 1 / le);
        if (v3_dot(in, v3_sub(x, p[k])) < -tol)
            return 0;
    }
    return 1;
}

void chart_resample(const patch_set_t *ps, const patch_set_t *ref, const vec3_t *ref_L, vec3_t *out)
{
    int npolys = 0;
    for (int i = 0; i < ps->n; i++)
        npolys = RB_MAX(npolys, ps->p[i].poly + 1);
    for (int j = 0; j < ref->n; j++)
        npolys = RB_MAX(npolys, ref->p[j].poly + 1);
    /* ps's patches by polygon (CSR) */
    int *first = rb_calloc((size_t)npolys + 2, sizeof *first);
    int *by = rb_malloc((size_t)RB_MAX(ps->n, 1) * sizeof *by);
    for (int i = 0; i < ps->n; i++)
        first[ps->p[i].poly + 2]++;
    for (int q = 0; q < npolys; q++)
        first[q + 2] += first[q + 1];
    for (int i = 0; i < ps->n; i++)
        by[first[ps->p[i].poly + 1]++] = i;
    double *wsum = rb_calloc((size_t)RB_MAX(ps->n, 1), sizeof *wsum);
    vec3_t *sum = rb_calloc((size_t)RB_MAX(ps->n, 1), sizeof *sum);
    for (int j = 0; j < ref->n; j++) {
        const patch_t *R = &ref->p[j];
        for (int k = first[R->poly]; k < first[R->poly + 1]; k++) {
            const patch_t *P = &ps->p[by[k]];
            if (chart__inside(R->c, &ps->pts[P->first], P->npts, P->n)) {
                sum[by[k]] = v3_add(sum[by[k]], v3_scale(ref_L[j], R->area));
                wsum[by[k]] += R->area;
                break; /* a centre on a shared edge counts once */
            }
        }
    }
    for (int i = 0; i < ps->n; i++) {
        if (wsum[i] > 0) {
            out[i] = v3_scale(sum[i], 1 / wsum[i]);
            continue;
        }
        /* No reference centre inside (a patch smaller than the
         * reference's): the nearest reference patch, of its own polygon
         * if it has any. */
        const patch_t *P = &ps->p[i];
        double best = INFINITY, best_any = INFINITY;
        int jb = -1, jany = -1;
        for (int j = 0; j < ref->n; j++) {
            double d = v3_dist(ref->p[j].c, P->c);
            if (ref->p[j].poly == P->poly && d < best)
                best = d, jb = j;
            if (d < best_any)
                best_any = d, jany = j;
        }
        out[i] = jb >= 0 ? ref_L[jb] : jany >= 0 ? ref_L[jany] : v3(0, 0, 0);
    }
    free(first);
    free(by);
    free(wsum);
    free(sum);
}

/* ---- metrics ------------------------------------------------------------------------ */

void chart_errors(const scene_t *s, const patch_set_t *ps, const vec3_t *L, const vec3_t *ref, chart_err_t *e)
{
    memset(e, 0, sizeof *e);
    double area = 0, rmean = 0;
    for (int i = 0; i < ps->n; i++) {
        area += ps->p[i].area;
        rmean += chart_grey(ref[i]) * ps->p[i].area;
    }
    if (!(area > 0))
        return;
    rmean /= area;
    double floor_ = CHART_DARK * fabs(rmean), sq = 0;
    int nfaces = 0;
    for (int i = 0; i < ps->n; i++)
        nfaces = RB_MAX(nfaces, s->poly_face[ps->p[i].poly] + 1);
    double *fa = rb_calloc((size_t)RB_MAX(nfaces, 1), sizeof *fa);
    double *fl = rb_calloc((size_t)RB_MAX(nfaces, 1), sizeof *fl);
    double *fr = rb_calloc((size_t)RB_MAX(nfaces, 1), sizeof *fr);
    for (int i = 0; i < ps->n; i++) {
        double l = chart_grey(L[i]), r = chart_grey(ref[i]), A = ps->p[i].area;
        double rel = (l - r) / fmax(fabs(r), floor_);
        if (!isfinite(rel))
            rel = INFINITY; /* a NaN is as bad as it gets */
        sq += A * rel * rel;
        e->max = fmax(e->max, fabs(rel));
        int f = s->poly_face[ps->p[i].poly];
        fa[f] += A;
        fl[f] += A * l;
        fr[f] += A * r;
    }
    e->rms = sqrt(sq / area);
    double fsq = 0, farea = 0;
    for (int f = 0; f < nfaces; f++) {
        if (!(fa[f] > 0))
            continue;
        double l = fl[f] / fa[f], r = fr[f] / fa[f];
        double rel = (l - r) / fmax(fabs(r), floor_);
        if (!isfinite(rel))
            rel = INFINITY;
        fsq += fa[f] * rel * rel;
        farea += fa[f];
        e->face_max = fmax(e->face_max, fabs(rel));
    }
    e->face_rms = farea > 0 ? sqrt(fsq / farea) : 0;
    free(fa);
    free(fl);
    free(fr);
}

double chart_balance_error(const rad_state_t *st)
{
    vec3_t d = v3_sub(st->emitted, v3_add(st->absorbed, v3_add(st->unshot_power, st->escaped)));
    double e = st->emitted.x + st->emitted.y + st->emitted.z;
    return e > 0 ? (fabs(d.x) + fabs(d.y) + fabs(d.z)) / e : 0;
}

void chart_pareto(int n, const double *time, const double *err, int *front)
{
    for (int i = 0; i < n; i++) {
        front[i] = isfinite(time[i]) && isfinite(err[i]);
        for (int j = 0; j < n && front[i]; j++) {
            if (j == i || !isfinite(time[j]) || !isfinite(err[j]))
                continue;
            if (time[j] <= time[i] && err[j] <= err[i] && (time[j] < time[i] || err[j] < err[i]))
                front[i] = 0;
        }
    }
}

/* ---- the reference cache -------------------------------------------------------------- */

#define CHART_REF_MAGIC 0x31464552u /* "REF1" */

static uint64_t chart__checksum(const patch_set_t *ps)
{
    /* FNV-1a over the centres' and areas' bits */
    uint64_t h = 1469598103934665603ull;
    for (int i = 0; i < ps->n; i++) {
        double v[4] = {ps->p[i].c.x, ps->p[i].c.y, ps->p[i].c.z, ps->p[i].area};
        const unsigned char *b = (const unsigned char *)v;
        for (size_t k = 0; k < sizeof v; k++)
            h = (h ^ b[k]) * 1099511628211ull;
    }
    return h;
}

int chart_ref_save(const char *path, const patch_set_t *ps, const vec3_t *L, rb_err_t *err)
{
    char tmp[4096];
    snprintf(tmp, sizeof tmp, "%s.tmp", path);
    FILE *f = fopen(tmp, "wb");
    if (!f)
        return rb_err_set(err, RB_EIO, "%s: cannot write", tmp);
    uint32_t magic = CHART_REF_MAGIC;
    int32_t n = ps->n;
    uint64_t sum = chart__checksum(ps);
    int ok = fwrite(&magic, sizeof magic, 1, f) == 1 && fwrite(&n, sizeof n, 1, f) == 1 &&
             fwrite(&sum, sizeof sum, 1, f) == 1 && fwrite(L, sizeof *L, (size_t)ps->n, f) == (size_t)ps->n;
    ok &= fclose(f) == 0;
    if (!ok || rename(tmp, path) != 0) {
        remove(tmp);
        return rb_err_set(err, RB_EIO, "%s: cannot write", path);
    }
    return 0;
}

int chart_ref_load(const char *path, const patch_set_t *ps, vec3_t *L, rb_err_t *err)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        return rb_err_set(err, RB_EIO, "%s: cannot read", path);
    uint32_t magic = 0;
    int32_t n = -1;
    uint64_t sum = 0;
    int ok = fread(&magic, sizeof magic, 1, f) == 1 && fread(&n, sizeof n, 1, f) == 1 &&
             fread(&sum, sizeof sum, 1, f) == 1;
    if (!ok || magic != CHART_REF_MAGIC || n != ps->n || sum != chart__checksum(ps)) {
        fclose(f);
        return rb_err_set(err, RB_EPARSE, "%s: not a reference of this patching", path);
    }
    ok = fread(L, sizeof *L, (size_t)n, f) == (size_t)n;
    fclose(f);
    if (!ok)
        return rb_err_set(err, RB_EPARSE, "%s: truncated", path);
    for (int i = 0; i < n; i++)
        if (!v3_finite(L[i]))
            return rb_err_set(err, RB_EPARSE, "%s: patch %d is not finite", path, i);
    return 0;
}

/* ---- memory ------------------------------------------------------------------------------ */

void chart_peak_reset(void)
{
    /* "5" resets the kernel's high-water mark of the resident set (Linux). */
    FILE *f = fopen("/proc/self/clear_refs", "w");
    if (f) {
        fputs("5", f);
        fclose(f);
    }
}

size_t chart_peak_rss(void)
{
    FILE *f = fopen("/proc/self/status", "r");
    char line[256];
    size_t kb = 0;
    while (f && fgets(line, sizeof line, f))
        if (sscanf(line, "VmHWM: %zu kB", &kb) == 1)
            break;
    if (f)
        fclose(f);
    return kb ? kb * 1024 : rb_peak_rss();
}
