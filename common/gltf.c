/*
 * gltf.c - binary glTF 2.0 of a bake (gltf.h).
 *
 * The BIN chunk is built first in memory (one buffer view per accessor or
 * image, each 4-byte aligned), recording the views and accessors; the JSON
 * is then written from those records. Floats in min/max are printed with
 * 17 digits of the float's exact value, so that they read back as the
 * very floats in the buffer (the validator compares them exactly).
 *
 * Workload: one pass over the polygons per material; memory is the BIN
 * chunk (about 40 bytes per polygon vertex plus the images) and the JSON.
 */
#include "gltf.h"

#include <errno.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

enum {
    GLTF__BYTE = 5121,  /* UNSIGNED_BYTE */
    GLTF__SHORT = 5123, /* UNSIGNED_SHORT */
    GLTF__INT = 5125,   /* UNSIGNED_INT */
    GLTF__FLOAT = 5126,
    GLTF__ARRAY = 34962,   /* ARRAY_BUFFER: vertex attributes */
    GLTF__ELEMENTS = 34963 /* ELEMENT_ARRAY_BUFFER: indices */
};

typedef struct gltf__view {
    size_t off, len;
    int target; /* 0: none (images) */
} gltf__view_t;

typedef struct gltf__acc {
    int view, ctype, count, ncomp;
    double min[3], max[3];
} gltf__acc_t;

typedef struct gltf__prim {
    int material;
    int pos, nrm, uv0, uv1, idx; /* accessor indices */
} gltf__prim_t;

typedef struct gltf__w {
    uint8_t *bin;
    size_t len, cap;
    gltf__view_t *views;
    int nviews, cap_views;
    gltf__acc_t *accs;
    int naccs, cap_accs;
} gltf__w_t;

/* Append n bytes as a new buffer view (starting 4-byte aligned); returns
 * its index. */
static int gltf__view(gltf__w_t *w, const void *data, size_t n, int target)
{
    size_t off = (w->len + 3) & ~(size_t)3;
    if (off + n > w->cap) {
        size_t cap = w->cap ? w->cap : 4096;
        while (cap < off + n)
            cap *= 2;
        w->bin = realloc(w->bin, cap);
        if (!w->bin)
            abort(); /* out of memory: the one place it aborts, as rb_malloc */
        w->cap = cap;
    }
    memset(w->bin + w->len, 0, off - w->len);
    if (n)
        memcpy(w->bin + off, data, n);
    w->len = off + n;
    rb_grow(&w->views, &w->cap_views, w->nviews + 1, sizeof *w->views);
    w->views[w->nviews] = (gltf__view_t){off, n, target};
    return w->nviews++;
}

/* A float accessor of count elements of ncomp components (a new view of
 * v), its min and max taken from the floats themselves. */
static int gltf__floats(gltf__w_t *w, const float *v, int count, int ncomp)
{
    gltf__acc_t a = {.view = gltf__view(w, v, (size_t)count * (size_t)ncomp * sizeof *v, GLTF__ARRAY),
                     .ctype = GLTF__FLOAT, .count = count, .ncomp = ncomp};
    for (int c = 0; c < ncomp; c++) {
        a.min[c] = INFINITY;
        a.max[c] = -INFINITY;
    }
    for (int i = 0; i < count; i++)
        for (int c = 0; c < ncomp; c++) {
            double x = v[(size_t)i * (size_t)ncomp + (size_t)c];
            a.min[c] = fmin(a.min[c], x);
            a.max[c] = fmax(a.max[c], x);
        }
    rb_grow(&w->accs, &w->cap_accs, w->naccs + 1, sizeof *w->accs);
    w->accs[w->naccs] = a;
    return w->naccs++;
}

/* The index accessor of idx[0..n), values < nverts, in the smallest type
 * that holds nverts - 1 short of its largest value (255, 65535: the
 * primitive restart value, which glTF forbids as an index). */
static int gltf__indices(gltf__w_t *w, const uint32_t *idx, int n, int nverts)
{
    int ctype = nverts <= 255 ? GLTF__BYTE : nverts <= 65535 ? GLTF__SHORT : GLTF__INT;
    size_t sz = ctype == GLTF__BYTE ? 1 : ctype == GLTF__SHORT ? 2 : 4;
    uint8_t *buf = rb_malloc((size_t)RB_MAX(n, 1) * sz);
    uint32_t lo = UINT32_MAX, hi = 0;
    for (int i = 0; i < n; i++) {
        uint32_t v = idx[i];
        lo = v < lo ? v : lo;
        hi = v > hi ? v : hi;
        if (sz == 1) {
            buf[i] = (uint8_t)v;
        } else if (sz == 2) {
            uint16_t s16 = (uint16_t)v;
            memcpy(buf + 2 * (size_t)i, &s16, 2); /* glTF is little-endian, as every host we build on */
        } else {
            memcpy(buf + 4 * (size_t)i, &v, 4);
        }
    }
    gltf__acc_t a = {.view = gltf__view(w, buf, (size_t)n * sz, GLTF__ELEMENTS), .ctype = ctype, .count = n,
                     .ncomp = 1, .min = {lo}, .max = {hi}};
    free(buf);
    rb_grow(&w->accs, &w->cap_accs, w->naccs + 1, sizeof *w->accs);
    w->accs[w->naccs] = a;
    return w->naccs++;
}

/* ---- JSON ------------------------------------------------------------------- */

/* The length of the valid UTF-8 sequence at p (1..4), or 0. */
static int gltf__utf8(const unsigned char *p)
{
    int n = p[0] < 0x80 ? 1 : (p[0] & 0xe0) == 0xc0 ? 2 : (p[0] & 0xf0) == 0xe0 ? 3 : (p[0] & 0xf8) == 0xf0 ? 4 : 0;
    if (n == 2 && p[0] < 0xc2)
        return 0; /* overlong */
    for (int k = 1; k < n; k++)
        if ((p[k] & 0xc0) != 0x80)
            return 0;
    return n;
}

/* A JSON string: escaped, and any byte that is not valid UTF-8 (names
 * come from input files) shown as '?', since JSON must be UTF-8. */
static void gltf__str(FILE *f, const char *s)
{
    fputc('"', f);
    for (const unsigned char *p = (const unsigned char *)s; *p;) {
        int n = gltf__utf8(p);
        if (n == 1 && (*p == '"' || *p == '\\'))
            fprintf(f, "\\%c", *p);
        else if (n == 1 && *p < 0x20)
            fprintf(f, "\\u%04x", *p);
        else if (n >= 1)
            fwrite(p, 1, (size_t)n, f);
        else
            fputc('?', f);
        p += n ? n : 1;
    }
    fputc('"', f);
}

static void gltf__nums(FILE *f, const double *v, int n, int as_int)
{
    fputc('[', f);
    for (int i = 0; i < n; i++)
        fprintf(f, as_int ? "%s%.0f" : "%s%.17g", i ? "," : "", v[i]);
    fputc(']', f);
}

static const char *gltf__type(int ncomp)
{
    return ncomp == 1 ? "SCALAR" : ncomp == 2 ? "VEC2" : "VEC3";
}

const gltf_file_t *gltf_material_texture(const scene_material_t *m, const gltf_file_t *files, int nfiles,
                                         const char **mime)
{
    if (!m->texture[0])
        return NULL;
    for (int i = 0; i < nfiles; i++) {
        const gltf_file_t *g = &files[i];
        if (strcmp(g->name, m->texture) != 0)
            continue;
        const unsigned char *d = g->data;
        if (g->len >= 8 && !memcmp(d, "\x89PNG\r\n\x1a\n", 8)) {
            *mime = "image/png";
            return g;
        }
        if (g->len >= 3 && d[0] == 0xff && d[1] == 0xd8 && d[2] == 0xff) {
            *mime = "image/jpeg";
            return g;
        }
        return NULL; /* glTF's core reads PNG and JPEG only */
    }
    return NULL;
}

static void gltf__json(FILE *f, const scene_t *s, const gltf_opts_t *o, const gltf__w_t *w, const gltf__prim_t *prims,
                       int nprims, int img_view0, const int *tex_of, const int *tex_view, const char *const *tex_mime,
                       int ntex)
{
    fprintf(f, "{\"asset\":{\"version\":\"2.0\",\"generator\":\"radbake\"},\"scene\":0,"
               "\"scenes\":[{\"nodes\":[0]}],\"nodes\":[{\"name\":\"bake\",\"mesh\":0");
    if (o->z_up) /* -90 degrees about X: (x, y, z) -> (x, z, -y), so +Z becomes +Y */
        fprintf(f, ",\"rotation\":[%.17g,0,0,%.17g]", -sqrt(0.5), sqrt(0.5));
    fprintf(f, "}],\"meshes\":[{\"name\":\"scene\",\"primitives\":[");
    for (int i = 0; i < nprims; i++) {
        const gltf__prim_t *p = &prims[i];
        fprintf(f,
                "%s{\"attributes\":{\"POSITION\":%d,\"NORMAL\":%d,\"TEXCOORD_0\":%d,\"TEXCOORD_1\":%d},"
                "\"indices\":%d,\"material\":%d,\"mode\":4}",
                i ? "," : "", p->pos, p->nrm, p->uv0, p->uv1, p->idx, p->material);
    }
    fprintf(f, "]}],\"materials\":[");
    int irr = o->irradiance_png != NULL;
    for (int m = 0; m < s->nmats; m++) {
        const scene_material_t *M = &s->mats[m];
        fprintf(f, "%s{\"name\":", m ? "," : "");
        gltf__str(f, M->name);
        double kd[4] = {M->kd.x, M->kd.y, M->kd.z, 1};
        fprintf(f, ",\"pbrMetallicRoughness\":{\"baseColorFactor\":");
        gltf__nums(f, kd, 4, 0);
        if (tex_of[m] >= 0)
            fprintf(f, ",\"baseColorTexture\":{\"index\":%d,\"texCoord\":0}", tex_of[m]);
        fprintf(f, ",\"metallicFactor\":0,\"roughnessFactor\":1},"
                   "\"emissiveTexture\":{\"index\":0,\"texCoord\":1},\"emissiveFactor\":[1,1,1]");
        if (irr)
            fprintf(f, ",\"extras\":{\"radbake\":{\"irradiance\":{\"index\":1,\"texCoord\":1}}}");
        fputc('}', f);
    }
    /* Images: 0 the radiance lightmap, 1 the irradiance atlas (if any),
     * then the material textures; texture i reads image i. Lightmaps are
     * sampled bilinearly and never repeat (clamped at the atlas edge). */
    int nimg = 1 + irr + ntex;
    fprintf(f, "],\"samplers\":[{\"magFilter\":9729,\"minFilter\":9729,\"wrapS\":33071,\"wrapT\":33071}%s],"
               "\"textures\":[",
            ntex ? ",{\"magFilter\":9729,\"minFilter\":9987,\"wrapS\":10497,\"wrapT\":10497}" : "");
    for (int i = 0; i < nimg; i++)
        fprintf(f, "%s{\"sampler\":%d,\"source\":%d}", i ? "," : "", i < 1 + irr ? 0 : 1, i);
    fprintf(f, "],\"images\":[");
    for (int i = 0; i < nimg; i++) {
        const char *name = i == 0 ? "lightmap" : i == 1 && irr ? "irradiance" : NULL;
        int view = i < 1 + irr ? img_view0 + i : tex_view[i - 1 - irr];
        fprintf(f, "%s{\"bufferView\":%d,\"mimeType\":\"%s\"", i ? "," : "", view,
                i < 1 + irr ? "image/png" : tex_mime[i - 1 - irr]);
        if (name)
            fprintf(f, ",\"name\":\"%s\"", name);
        fputc('}', f);
    }
    fprintf(f, "],\"accessors\":[");
    for (int i = 0; i < w->naccs; i++) {
        const gltf__acc_t *a = &w->accs[i];
        fprintf(f, "%s{\"bufferView\":%d,\"componentType\":%d,\"count\":%d,\"type\":\"%s\",\"min\":", i ? "," : "",
                a->view, a->ctype, a->count, gltf__type(a->ncomp));
        gltf__nums(f, a->min, a->ncomp, a->ctype != GLTF__FLOAT);
        fprintf(f, ",\"max\":");
        gltf__nums(f, a->max, a->ncomp, a->ctype != GLTF__FLOAT);
        fputc('}', f);
    }
    fprintf(f, "],\"bufferViews\":[");
    for (int i = 0; i < w->nviews; i++) {
        const gltf__view_t *v = &w->views[i];
        fprintf(f, "%s{\"buffer\":0,\"byteOffset\":%zu,\"byteLength\":%zu", i ? "," : "", v->off, v->len);
        if (v->target)
            fprintf(f, ",\"target\":%d", v->target);
        fputc('}', f);
    }
    fprintf(f, "],\"buffers\":[{\"byteLength\":%zu}]}", w->len);
}

/* ---- the file ------------------------------------------------------------------ */

static void gltf__u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v, p[1] = (uint8_t)(v >> 8), p[2] = (uint8_t)(v >> 16), p[3] = (uint8_t)(v >> 24);
}

/* One material's primitive: its polygons' vertices in scene order, each
 * polygon a fan. Returns 0, or 1 if no polygon has material m. */
static int gltf__prim(gltf__w_t *w, const scene_t *s, const lightmap_t *lm, int m, gltf__prim_t *out)
{
    int nv = 0, ni = 0;
    for (int i = 0; i < s->npolys; i++)
        if (s->polys[i].material == m) {
            nv += s->polys[i].n;
            ni += 3 * (s->polys[i].n - 2);
        }
    if (nv == 0)
        return 1;
    float *pos = rb_malloc((size_t)nv * 3 * sizeof *pos), *nrm = rb_malloc((size_t)nv * 3 * sizeof *nrm);
    float *uv0 = rb_malloc((size_t)nv * 2 * sizeof *uv0), *uv1 = rb_malloc((size_t)nv * 2 * sizeof *uv1);
    uint32_t *idx = rb_malloc((size_t)ni * sizeof *idx);
    int v = 0, k = 0;
    for (int i = 0; i < s->npolys; i++) {
        const scene_poly_t *p = &s->polys[i];
        if (p->material != m)
            continue;
        for (int j = 0; j < p->n; j++, v++) {
            int g = p->first + j;
            vec3_t x = s->verts[g], n = s->vnormals ? s->vnormals[g] : p->plane.n;
            n = v3_scale(n, 1 / v3_len(n)); /* unit in float too: the validator checks it */
            pos[3 * v] = (float)x.x, pos[3 * v + 1] = (float)x.y, pos[3 * v + 2] = (float)x.z;
            nrm[3 * v] = (float)n.x, nrm[3 * v + 1] = (float)n.y, nrm[3 * v + 2] = (float)n.z;
            uv1[2 * v] = lm->uv[g][0], uv1[2 * v + 1] = lm->uv[g][1];
            if (s->texcoords)
                uv0[2 * v] = (float)s->texcoords[g][0], uv0[2 * v + 1] = (float)s->texcoords[g][1];
            else
                uv0[2 * v] = uv1[2 * v], uv0[2 * v + 1] = uv1[2 * v + 1];
            if (j >= 2) {
                idx[k++] = (uint32_t)(v - j);
                idx[k++] = (uint32_t)(v - 1);
                idx[k++] = (uint32_t)v;
            }
        }
    }
    out->material = m;
    out->pos = gltf__floats(w, pos, nv, 3);
    out->nrm = gltf__floats(w, nrm, nv, 3);
    out->uv0 = gltf__floats(w, uv0, nv, 2);
    out->uv1 = gltf__floats(w, uv1, nv, 2);
    out->idx = gltf__indices(w, idx, ni, nv);
    free(pos);
    free(nrm);
    free(uv0);
    free(uv1);
    free(idx);
    return 0;
}

int gltf_write_stream(const scene_t *s, const lightmap_t *lm, const gltf_opts_t *o, FILE *f, rb_err_t *err)
{
    if (!s || !lm || lm->scene != s || !o || !o->radiance_png || !o->radiance_len)
        return rb_err_set(err, RB_EINVAL, "scene.glb: needs the scene, its lightmap and the lightmap's PNG");
    if (s->nverts > INT32_MAX / 4)
        return rb_err_set(err, RB_ELIMIT, "scene.glb: more than %d vertices", INT32_MAX / 4);
    gltf__w_t w;
    memset(&w, 0, sizeof w);
    gltf__prim_t *prims = rb_malloc((size_t)RB_MAX(s->nmats, 1) * sizeof *prims);
    int nprims = 0;
    for (int m = 0; m < s->nmats; m++)
        nprims += gltf__prim(&w, s, lm, m, &prims[nprims]) == 0;
    int img0 = gltf__view(&w, o->radiance_png, o->radiance_len, 0);
    if (o->irradiance_png)
        gltf__view(&w, o->irradiance_png, o->irradiance_len, 0);
    /* Material textures: each file once, in the order materials name them. */
    int *tex_of = rb_malloc((size_t)RB_MAX(s->nmats, 1) * sizeof *tex_of);
    int *tex_view = rb_malloc((size_t)RB_MAX(s->nmats, 1) * sizeof *tex_view);
    const char **tex_mime = rb_malloc((size_t)RB_MAX(s->nmats, 1) * sizeof *tex_mime);
    const gltf_file_t **tex_file = rb_malloc((size_t)RB_MAX(s->nmats, 1) * sizeof *tex_file);
    int ntex = 0, first_tex = 1 + (o->irradiance_png != NULL);
    for (int m = 0; m < s->nmats; m++) {
        const char *mime = NULL;
        const gltf_file_t *g = gltf_material_texture(&s->mats[m], o->files, o->nfiles, &mime);
        tex_of[m] = -1;
        if (!g)
            continue;
        int t = 0;
        while (t < ntex && tex_file[t] != g)
            t++;
        if (t == ntex) {
            tex_file[ntex] = g;
            tex_mime[ntex] = mime;
            tex_view[ntex++] = gltf__view(&w, g->data, g->len, 0);
        }
        tex_of[m] = first_tex + t;
    }
    size_t bin_len = (w.len + 3) & ~(size_t)3;
    char *js = NULL;
    size_t jl = 0;
    FILE *jf = open_memstream(&js, &jl);
    int rc = 0;
    if (!jf) {
        rc = rb_err_set(err, RB_EIO, "scene.glb: cannot open a memory stream: %s", strerror(errno));
    } else {
        gltf__json(jf, s, o, &w, prims, nprims, img0, tex_of, tex_view, tex_mime, ntex);
        if (fclose(jf) != 0)
            rc = rb_err_set(err, RB_EIO, "scene.glb: cannot write its JSON in memory");
    }
    size_t js_len = (jl + 3) & ~(size_t)3;
    uint64_t total = 12 + 8 + (uint64_t)js_len + 8 + (uint64_t)bin_len;
    if (rc == 0 && total > UINT32_MAX)
        rc = rb_err_set(err, RB_ELIMIT, "scene.glb: %llu bytes exceeds glTF's 4 GiB", (unsigned long long)total);
    if (rc == 0) {
        uint8_t h[20];
        memcpy(h, "glTF", 4);
        gltf__u32(h + 4, 2);
        gltf__u32(h + 8, (uint32_t)total);
        gltf__u32(h + 12, (uint32_t)js_len);
        memcpy(h + 16, "JSON", 4);
        fwrite(h, 1, 20, f);
        fwrite(js, 1, jl, f);
        for (size_t i = jl; i < js_len; i++)
            fputc(' ', f);
        gltf__u32(h, (uint32_t)bin_len);
        memcpy(h + 4, "BIN\0", 4);
        fwrite(h, 1, 8, f);
        fwrite(w.bin, 1, w.len, f);
        for (size_t i = w.len; i < bin_len; i++)
            fputc(0, f);
        if (ferror(f))
            rc = rb_err_set(err, RB_EIO, "scene.glb: cannot write it");
    }
    free(js);
    free(w.bin);
    free(w.views);
    free(w.accs);
    free(prims);
    free(tex_of);
    free(tex_view);
    free(tex_mime);
    free(tex_file);
    return rc;
}
