/*
 * export.c - OBJ + MTL with lightmap UVs, and the atlas files (export.h).
 *
 * Workload: one pass over the polygons; output size is linear in the
 * vertex count (about 80 bytes per polygon vertex).
 */
#include "export.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "image.h"
#include "outfile.h"

/* obj_path's MTL: ".obj" replaced by ".mtl", or ".mtl" appended. */
static char *export__mtl_path(const char *obj_path)
{
    size_t n = strlen(obj_path);
    char *m = rb_malloc(n + 5);
    memcpy(m, obj_path, n + 1);
    if (n >= 4 && strcmp(obj_path + n - 4, ".obj") == 0)
        memcpy(m + n - 4, ".mtl", 5);
    else
        memcpy(m + n, ".mtl", 5);
    return m;
}

static const char *export__base(const char *path)
{
    const char *b = strrchr(path, '/');
    return b ? b + 1 : path;
}

void export_mtl_stream(const scene_t *s, FILE *f, const char *map_name, int irradiance)
{
    if (irradiance)
        fprintf(f, "# radbake lightmap bake\n"
                   "# map_Kd is the baked irradiance (the light arriving, before Kd):\n"
                   "# multiply it by the surface's own colour or texture.\n");
    else
        fprintf(f, "# radbake lightmap bake\n"
                   "# map_Kd is the baked outgoing radiance (Kd already applied):\n"
                   "# show it unlit (emission / shadeless), not multiplied by Kd.\n");
    for (int i = 0; i < s->nmats; i++) {
        const scene_material_t *m = &s->mats[i];
        fprintf(f, "\nnewmtl %s\n", m->name);
        fprintf(f, "Kd %.6g %.6g %.6g\n", m->kd.x, m->kd.y, m->kd.z);
        fprintf(f, "Ke %.6g %.6g %.6g\n", m->ke.x, m->ke.y, m->ke.z);
        fprintf(f, "map_Kd %s\n", map_name);
    }
}

static int export__mtl(const scene_t *s, const char *path, const char *map_name, rb_err_t *err)
{
    outfile_t of;
    if (outfile_open(&of, path, err) < 0)
        return RB_EIO;
    export_mtl_stream(s, of.f, map_name, 0);
    return outfile_commit(&of, err);
}

int export_obj(const scene_t *s, const lightmap_t *lm, const char *obj_path,
               const char *map_name, rb_err_t *err)
{
    if (!s || !lm || lm->scene != s)
        return rb_err_set(err, RB_EINVAL, "export: the lightmap was not baked for this scene");
    char *mtl = export__mtl_path(obj_path);
    int rc = export__mtl(s, mtl, map_name, err);
    if (rc < 0) {
        free(mtl);
        return rc;
    }
    outfile_t of;
    if (outfile_open(&of, obj_path, err) < 0) {
        free(mtl);
        return RB_EIO;
    }
    export_obj_stream(s, lm, of.f, export__base(mtl));
    free(mtl);
    return outfile_commit(&of, err);
}

void export_obj_stream(const scene_t *s, const lightmap_t *lm, FILE *f, const char *mtl_name)
{
    fprintf(f, "# radbake lightmap bake: %d polygons, atlas %dx%d, luxel %.6g\n", s->npolys, lm->w,
            lm->h, lm->luxel);
    fprintf(f, "mtllib %s\n", mtl_name);
    for (int i = 0; i < s->npolys; i++) {
        const scene_poly_t *p = &s->polys[i];
        for (int k = 0; k < p->n; k++) {
            vec3_t v = s->verts[p->first + k];
            fprintf(f, "v %.10g %.10g %.10g\n", v.x, v.y, v.z);
        }
    }
    for (int i = 0; i < s->npolys; i++) {
        const scene_poly_t *p = &s->polys[i];
        for (int k = 0; k < p->n; k++) {
            const float *uv = lm->uv[p->first + k];
            fprintf(f, "vt %.8f %.8f\n", uv[0], 1.0 - uv[1]);
        }
    }
    /* Normals: the scene's vertex normals where it has them (one per
     * polygon vertex), else one plane normal per polygon. */
    if (s->vnormals)
        for (int v = 0; v < s->nverts; v++)
            fprintf(f, "vn %.10g %.10g %.10g\n", s->vnormals[v].x, s->vnormals[v].y, s->vnormals[v].z);
    else
        for (int i = 0; i < s->npolys; i++) {
            vec3_t n = s->polys[i].plane.n;
            fprintf(f, "vn %.8g %.8g %.8g\n", n.x, n.y, n.z);
        }
    fprintf(f, "s off\n");
    int mat = -1;
    long base = 1; /* OBJ indices are 1-based */
    for (int i = 0; i < s->npolys; i++) {
        const scene_poly_t *p = &s->polys[i];
        if (p->material != mat) {
            mat = p->material;
            fprintf(f, "usemtl %s\n", s->mats[mat].name);
        }
        fputc('f', f);
        for (int k = 0; k < p->n; k++)
            fprintf(f, " %ld/%ld/%ld", base + k, base + k, s->vnormals ? (long)(p->first + k + 1) : (long)(i + 1));
        fputc('\n', f);
        base += p->n;
    }
}

int export_bake(const scene_t *s, const lightmap_t *lm, const char *dir, double exposure_stops,
                rb_err_t *err)
{
    if (!s || !lm)
        return rb_err_set(err, RB_EINVAL, "export: nothing to write");
    size_t n = strlen(dir) + 32;
    char *path = rb_malloc(n);
    int rc;
    snprintf(path, n, "%s/lightmap.hdr", dir);
    rc = image_write_hdr(lm->atlas, path, err);
    if (rc == 0) {
        snprintf(path, n, "%s/lightmap.png", dir);
        rc = image_write_png(lm->atlas, path, exposure_stops, err);
    }
    if (rc == 0) {
        snprintf(path, n, "%s/scene.obj", dir);
        rc = export_obj(s, lm, path, "lightmap.png", err);
    }
    free(path);
    return rc;
}
