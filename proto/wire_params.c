/*
 * wire_params.c - the one conversion between a job's bake parameters as
 * they travel (wire_params_t) and the library's option structs (rad_opts_t
 * for the solve, job_input_t for the prepare side, bake_out_opts_t for the
 * outputs), see wire.h. The
 * coordinator, the workers and the CLI convert only through here, so the
 * auto-shooters mapping and the tracer's encoding cannot disagree between
 * them. No protobuf here.
 */
#include "wire.h"

#include <stdio.h>
#include <string.h>

int wire_shooters_to_rad(int v)
{
    return v == 0 ? RAD_SHOOTERS_AUTO : v;
}

uint32_t wire_shooters_to_wire(int v)
{
    return v == RAD_SHOOTERS_AUTO || v <= 0 ? 0u : (uint32_t)v;
}

trace_backend_t wire_trace_backend(int trace)
{
    return trace == 0 ? trace_default_backend() : (trace_backend_t)(trace - 1);
}

int wire_trace_code(trace_backend_t b)
{
    return 1 + (int)b;
}

void wire_params_to_rad_opts(const wire_params_t *p, rad_opts_t *o)
{
    *o = rad_opts_default();
    o->ff = p->ff;
    o->vis_rays = p->vis_rays;
    o->shooters_per_leaf = wire_shooters_to_rad(p->shooters_per_leaf);
    o->max_iterations = p->max_iterations;
    o->threshold = p->threshold;
    o->clamp = p->clamp;
    o->no_pvs = p->no_pvs ? 1 : 0;
    o->seed = p->seed;
    o->vis_adapt = p->vis_adapt;
    o->overshoot = p->overshoot ? 1 : 0;
}

void wire_params_from_rad_opts(wire_params_t *p, const rad_opts_t *o)
{
    p->ff = o->ff;
    p->vis_rays = o->vis_rays;
    p->shooters_per_leaf = wire_shooters_to_rad(o->shooters_per_leaf);
    p->max_iterations = o->max_iterations;
    p->threshold = o->threshold;
    p->clamp = o->clamp;
    p->no_pvs = o->no_pvs ? 1 : 0;
    p->seed = o->seed;
    p->vis_adapt = o->vis_adapt;
    p->overshoot = o->overshoot ? 1 : 0;
}

void wire_params_to_job_input(const wire_params_t *p, job_input_t *in)
{
    in->patch_size = p->patch_size;
    in->luxel_size = p->luxel_size;
    in->no_pvs = p->no_pvs ? 1 : 0;
    in->materials = p->materials[0] ? p->materials : NULL;
    in->entities = p->entities;
    in->allow_leak = p->allow_leak;
    in->patch_adapt = p->patch_adapt;
    in->trace = wire_trace_backend(p->trace);
    in->level = p->level;
}

int wire_params_level_any(const wire_params_t *p)
{
    return job_level_opts_any(&p->level) || p->minlight != 0 || p->bspx != 0 || p->no_lit != 0;
}

int wire_params_from_job_input(wire_params_t *p, const job_input_t *in, rb_err_t *err)
{
    const char *mat = in->materials ? in->materials : "";
    if (strlen(mat) > WIRE_MAX_NAME)
        return rb_err_set(err, RB_ELIMIT, "materials file name of %zu bytes, at most %d", strlen(mat),
                          WIRE_MAX_NAME);
    p->patch_size = in->patch_size;
    p->luxel_size = in->luxel_size;
    p->no_pvs = in->no_pvs ? 1 : 0;
    snprintf(p->materials, sizeof p->materials, "%s", mat);
    p->entities = in->entities ? 1 : 0;
    p->allow_leak = in->allow_leak ? 1 : 0;
    p->patch_adapt = in->patch_adapt;
    p->trace = wire_trace_code(in->trace);
    p->level = in->level;
    return 0;
}

int wire_params_match_job_input(const wire_params_t *p, const job_input_t *in, rb_err_t *err)
{
    /* Doubles compare by value: both sides hold the bits the coordinator
     * wrote (%a text and job_input_pack are bit-exact). */
    if (p->patch_size != in->patch_size)
        return rb_err_set(err, RB_EINVAL, "params.patch_size=%g but the job says %g", p->patch_size, in->patch_size);
    if (p->luxel_size != in->luxel_size)
        return rb_err_set(err, RB_EINVAL, "params.luxel_size=%g but the job says %g", p->luxel_size, in->luxel_size);
    if ((p->no_pvs ? 1 : 0) != (in->no_pvs ? 1 : 0))
        return rb_err_set(err, RB_EINVAL, "params.no_pvs=%d but the job says %d", p->no_pvs, in->no_pvs);
    const char *mat = in->materials ? in->materials : "";
    if (strcmp(p->materials, mat) != 0)
        return rb_err_set(err, RB_EINVAL, "params.materials='%s' but the job says '%.64s'", p->materials, mat);
    if ((p->entities ? 1 : 0) != (in->entities ? 1 : 0))
        return rb_err_set(err, RB_EINVAL, "params.entities=%d but the job says %d", p->entities, in->entities);
    if ((p->allow_leak ? 1 : 0) != (in->allow_leak ? 1 : 0))
        return rb_err_set(err, RB_EINVAL, "params.allow_leak=%d but the job says %d", p->allow_leak, in->allow_leak);
    if (p->patch_adapt != in->patch_adapt)
        return rb_err_set(err, RB_EINVAL, "params.patch_adapt=%d but the job says %d", p->patch_adapt,
                          in->patch_adapt);
    if (wire_trace_backend(p->trace) != in->trace)
        return rb_err_set(err, RB_EINVAL, "params.trace=%s but the job says %s",
                          trace_backend_name(wire_trace_backend(p->trace)), trace_backend_name(in->trace));
    const job_level_opts_t *a = &p->level, *b = &in->level;
    if (a->physical != b->physical)
        return rb_err_set(err, RB_EINVAL, "params.physical=%d but the job says %d", a->physical, b->physical);
    if (a->bounce_scale != b->bounce_scale)
        return rb_err_set(err, RB_EINVAL, "params.bounce_scale=%g but the job says %g", a->bounce_scale,
                          b->bounce_scale);
    if (a->dirt != b->dirt)
        return rb_err_set(err, RB_EINVAL, "params.dirt=%d but the job says %d", a->dirt, b->dirt);
    if (a->dirt_depth != b->dirt_depth || a->dirt_scale != b->dirt_scale || a->dirt_gain != b->dirt_gain ||
        a->dirt_angle != b->dirt_angle)
        return rb_err_set(err, RB_EINVAL,
                          "params.dirt_depth/scale/gain/angle=%g/%g/%g/%g but the job says %g/%g/%g/%g",
                          a->dirt_depth, a->dirt_scale, a->dirt_gain, a->dirt_angle, b->dirt_depth, b->dirt_scale,
                          b->dirt_gain, b->dirt_angle);
    return 0;
}

bake_out_opts_t wire_params_to_out_opts(const wire_params_t *p)
{
    bake_out_opts_t o;
    memset(&o, 0, sizeof o);
    o.exposure = p->exposure;
    o.lighting = (bake_lighting_t)p->lighting;
    o.lightmap = (bake_lightmap_t)p->lightmap;
    o.extra = p->extra;
    o.gather = p->no_gather ? -1 : p->gather;
    o.width = p->width;
    o.height = p->height;
    o.has_camera = p->has_camera;
    if (p->has_camera) {
        o.camera.pos = (vec3_t){p->camera[0], p->camera[1], p->camera[2]};
        o.camera.target = (vec3_t){p->camera[3], p->camera[4], p->camera[5]};
        o.camera.fov = p->camera[6];
    }
    o.minlight = p->minlight;
    o.bspx = p->bspx;
    o.no_lit = p->no_lit;
    return o;
}
