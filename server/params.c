/*
 * params.c - wire_params_t <-> the text of the store's params column (see
 * params.h). Small and strict: the coordinator wrote the text itself, so
 * anything unexpected in it is a corrupt row and is reported, not guessed.
 * The text holds the solve-side and output fields only; the prepare side
 * lives in the packed job and params_load joins the two.
 */
#include "params.h"

#include <errno.h>
#include <inttypes.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

enum { P_INT, P_U64, P_DBL, P_CAMERA };

typedef struct pfield {
    const char *key;
    int kind;
    size_t off;
} pfield_t;

#define F(k, kind, m) {k, kind, offsetof(wire_params_t, m)}
static const pfield_t fields[] = {
    F("ff", P_INT, ff),
    F("vis_rays", P_INT, vis_rays),
    F("shooters_per_leaf", P_INT, shooters_per_leaf),
    F("max_iterations", P_INT, max_iterations),
    F("threshold", P_DBL, threshold),
    F("clamp", P_INT, clamp),
    F("seed", P_U64, seed),
    /* not here: no_pvs, patch_size, luxel_size, materials, entities,
     * allow_leak, trace. They live in the packed job (job_input_pack) only
     * since schema v3; params_load takes them from there. */
    F("exposure", P_DBL, exposure),
    F("camera", P_CAMERA, camera),
    F("width", P_INT, width),
    F("height", P_INT, height),
    F("lighting", P_INT, lighting),
    F("extra", P_INT, extra),
    F("gather", P_INT, gather),
    F("no_gather", P_INT, no_gather),
    /* a compiled level's outputs [v5]; its prepare-side options (physical,
     * bounce_scale, dirt...) are the packed job's, as above */
    F("minlight", P_DBL, minlight),
    F("bspx", P_INT, bspx),
    F("no_lit", P_INT, no_lit),
    /* what lightmap.hdr/.png hold [v6] */
    F("lightmap", P_INT, lightmap),
    /* the preparation's budget [v8] */
    F("prepare_timeout", P_DBL, prepare_timeout),
    F("prepare_memory", P_U64, prepare_memory),
    /* the solve's rays per pair by form factor [v9] */
    F("vis_adapt", P_DBL, vis_adapt),
    /* overshooting in the solve [v11] */
    F("overshoot", P_INT, overshoot),
};
#undef F

/* ff and clamp are enums: read and written through an int of the same
 * size (asserted), like the other int fields. */
_Static_assert(sizeof(rad_ff_t) == sizeof(int), "rad_ff_t is an int");
_Static_assert(sizeof(rad_clamp_t) == sizeof(int), "rad_clamp_t is an int");

static int put(char *buf, size_t cap, size_t *len, const char *fmt, ...) __attribute__((format(printf, 4, 5)));
static int put(char *buf, size_t cap, size_t *len, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    int n = vsnprintf(buf + *len, cap > *len ? cap - *len : 0, fmt, ap);
    va_end(ap);
    if (n < 0 || *len + (size_t)n >= cap)
        return RB_ELIMIT;
    *len += (size_t)n;
    return 0;
}

int params_format(const wire_params_t *p, char *buf, size_t cap)
{
    size_t len = 0;
    if (cap == 0)
        return RB_ELIMIT;
    buf[0] = 0;
    for (size_t i = 0; i < RB_COUNTOF(fields); i++) {
        const pfield_t *f = &fields[i];
        const char *base = (const char *)p + f->off;
        int rc = 0;
        switch (f->kind) {
        case P_INT: rc = put(buf, cap, &len, "%s=%d\n", f->key, *(const int *)base); break;
        case P_U64: rc = put(buf, cap, &len, "%s=%" PRIu64 "\n", f->key, *(const uint64_t *)base); break;
        case P_DBL: rc = put(buf, cap, &len, "%s=%a\n", f->key, *(const double *)base); break;
        case P_CAMERA:
            if (!p->has_camera) {
                rc = put(buf, cap, &len, "camera=\n");
                break;
            }
            rc = put(buf, cap, &len, "camera=");
            for (int k = 0; k < 7 && rc == 0; k++)
                rc = put(buf, cap, &len, "%s%a", k ? "," : "", p->camera[k]);
            if (rc == 0)
                rc = put(buf, cap, &len, "\n");
            break;
        }
        if (rc < 0)
            return rc;
    }
    return (int)len;
}

static int parse_double(const char *s, double *out)
{
    char *end;
    errno = 0;
    *out = strtod(s, &end);
    return (end == s || *end || errno == ERANGE) ? -1 : 0;
}

static int parse_value(const pfield_t *f, const char *v, wire_params_t *p)
{
    char *base = (char *)p + f->off;
    char *end;
    switch (f->kind) {
    case P_INT: {
        errno = 0;
        long x = strtol(v, &end, 10);
        if (end == v || *end || errno || x < INT32_MIN || x > INT32_MAX)
            return -1;
        *(int *)base = (int)x;
        return 0;
    }
    case P_U64: {
        errno = 0;
        if (*v == '-')
            return -1;
        unsigned long long x = strtoull(v, &end, 10);
        if (end == v || *end || errno)
            return -1;
        *(uint64_t *)base = x;
        return 0;
    }
    case P_DBL:
        return parse_double(v, (double *)base);
    case P_CAMERA: {
        if (!*v) {
            p->has_camera = 0;
            return 0;
        }
        char tmp[512];
        if (strlen(v) >= sizeof tmp)
            return -1;
        strcpy(tmp, v);
        char *save = NULL, *tok = strtok_r(tmp, ",", &save);
        int k = 0;
        for (; tok && k < 7; k++, tok = strtok_r(NULL, ",", &save))
            if (parse_double(tok, &p->camera[k]) < 0)
                return -1;
        if (k != 7 || tok)
            return -1;
        p->has_camera = 1;
        return 0;
    }
    }
    return -1;
}

int params_parse(const char *text, wire_params_t *p, rb_err_t *err)
{
    memset(p, 0, sizeof *p);
    unsigned seen = 0;
    _Static_assert(RB_COUNTOF(fields) < 32, "seen is a 32-bit mask");
    int line = 0;
    const char *s = text ? text : "";
    while (*s) {
        line++;
        const char *nl = strchr(s, '\n');
        size_t n = nl ? (size_t)(nl - s) : strlen(s);
        char buf[600];
        if (n >= sizeof buf)
            return rb_err_set(err, RB_EPARSE, "params line %d: too long", line);
        memcpy(buf, s, n);
        buf[n] = 0;
        s += n + (nl ? 1 : 0);
        if (!*buf)
            continue;
        char *eq = strchr(buf, '=');
        if (!eq)
            return rb_err_set(err, RB_EPARSE, "params line %d: no '=' in \"%.40s\"", line, buf);
        *eq = 0;
        size_t i = 0;
        while (i < RB_COUNTOF(fields) && strcmp(fields[i].key, buf) != 0)
            i++;
        if (i == RB_COUNTOF(fields))
            return rb_err_set(err, RB_EPARSE, "params line %d: unknown key \"%.40s\"", line, buf);
        if (seen & (1u << i))
            return rb_err_set(err, RB_EPARSE, "params line %d: %s given twice", line, buf);
        if (parse_value(&fields[i], eq + 1, p) < 0)
            return rb_err_set(err, RB_EPARSE, "params line %d: bad value for %s: \"%.40s\"", line, buf, eq + 1);
        seen |= 1u << i;
    }
    for (size_t i = 0; i < RB_COUNTOF(fields); i++)
        if (!(seen & (1u << i)))
            return rb_err_set(err, RB_EPARSE, "params: %s missing", fields[i].key);
    if (!(p->minlight >= 0 && p->minlight <= 255))
        return rb_err_set(err, RB_EPARSE, "params: minlight=%g: want 0..255", p->minlight);
    if ((p->bspx != 0 && p->bspx != 1) || (p->no_lit != 0 && p->no_lit != 1))
        return rb_err_set(err, RB_EPARSE, "params: bspx=%d no_lit=%d: want 0 or 1", p->bspx, p->no_lit);
    if (p->lighting < BAKE_LIGHTING_LUXEL || p->lighting > BAKE_LIGHTING_NONE)
        return rb_err_set(err, RB_EPARSE, "params: lighting=%d: want 0 (luxel), 1 (patch) or 2 (none)", p->lighting);
    rad_opts_t o;
    wire_params_to_rad_opts(p, &o);
    return rad_opts_check(&o, err);
}

int params_load(const char *text, const void *job, size_t job_len, wire_params_t *p, rb_err_t *err)
{
    int rc = params_parse(text, p, err);
    if (rc < 0)
        return rc;
    job_input_t in;
    job_file_t *extra = NULL;
    scene_light_t *lights = NULL;
    rc = job_input_unpack(job, job_len, &in, &extra, &lights, err);
    if (rc == 0)
        rc = wire_params_from_job_input(p, &in, err);
    free(extra);
    free(lights);
    if (rc < 0)
        return rc;
    rad_opts_t o;
    wire_params_to_rad_opts(p, &o); /* now with no_pvs */
    return rad_opts_check(&o, err);
}

bake_out_opts_t params_out_opts(const wire_params_t *p)
{
    return wire_params_to_out_opts(p); /* one conversion, shared with the workers' luxel parts */
}
