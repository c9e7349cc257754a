/*
 * maptex.c - Quake texture projection (maptex.h).
 */
#include "maptex.h"

#include <math.h>
#include <string.h>

void maptex_axes(vec3_t n, const double (*axes)[4], const double *proj, double vecs[2][4])
{
    /* per base direction: the normal it stands for, then its s and t axes */
    static const double base[6][3][3] = {
        {{0, 0, 1}, {1, 0, 0}, {0, -1, 0}},  {{0, 0, -1}, {1, 0, 0}, {0, -1, 0}}, {{1, 0, 0}, {0, 1, 0}, {0, 0, -1}},
        {{-1, 0, 0}, {0, 1, 0}, {0, 0, -1}}, {{0, 1, 0}, {1, 0, 0}, {0, 0, -1}},  {{0, -1, 0}, {1, 0, 0}, {0, 0, -1}},
    };
    const double *sc = axes ? proj + 1 : proj + 3;
    double scale[2] = {sc[0] != 0 ? sc[0] : 1, sc[1] != 0 ? sc[1] : 1};
    if (axes) {
        for (int a = 0; a < 2; a++) {
            for (int k = 0; k < 3; k++)
                vecs[a][k] = axes[a][k] / scale[a];
            vecs[a][3] = axes[a][3];
        }
        return;
    }
    /* the nearest base direction; on a tie the first (floors before walls) */
    int best = 0;
    double bd = -2;
    for (int i = 0; i < 6; i++) {
        double d = v3_dot(n, v3(base[i][0][0], base[i][0][1], base[i][0][2]));
        if (d > bd + 1e-12) {
            bd = d;
            best = i;
        }
    }
    double v[2][3];
    memcpy(v, base[best][1], sizeof v);
    /* the rotation, exact at the right angles editors mostly use */
    double r = proj[2], sn, cs;
    if (r == 0)
        sn = 0, cs = 1;
    else if (r == 90)
        sn = 1, cs = 0;
    else if (r == 180)
        sn = 0, cs = -1;
    else if (r == 270)
        sn = -1, cs = 0;
    else
        sn = sin(r * M_PI / 180), cs = cos(r * M_PI / 180);
    /* the axes' own components (each base axis has one), turned in their plane */
    int si = v[0][0] != 0 ? 0 : v[0][1] != 0 ? 1 : 2, ti = v[1][0] != 0 ? 0 : v[1][1] != 0 ? 1 : 2;
    for (int a = 0; a < 2; a++) {
        double ns = cs * v[a][si] - sn * v[a][ti], nt = sn * v[a][si] + cs * v[a][ti];
        v[a][si] = ns;
        v[a][ti] = nt;
        for (int k = 0; k < 3; k++)
            vecs[a][k] = v[a][k] / scale[a];
        vecs[a][3] = proj[a];
    }
}

double (*maptex_coords(const double (*vecs)[4], const scene_material_t *m, const vec3_t *p, int n))[2]
{
    double(*uv)[2] = rb_malloc((size_t)(n > 0 ? n : 1) * sizeof *uv);
    double sw = m->tex_w > 0 ? m->tex_w : 1, sh = m->tex_h > 0 ? m->tex_h : 1;
    for (int k = 0; k < n; k++) {
        uv[k][0] = (p[k].x * vecs[0][0] + p[k].y * vecs[0][1] + p[k].z * vecs[0][2] + vecs[0][3]) / sw;
        uv[k][1] = (p[k].x * vecs[1][0] + p[k].y * vecs[1][1] + p[k].z * vecs[1][2] + vecs[1][3]) / sh;
    }
    return uv;
}
