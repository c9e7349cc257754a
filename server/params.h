/*
 * params.h - a job's bake parameters (wire_params_t) as they are stored:
 * the solve-side and output fields as the text of the store's `params`
 * column, the prepare-side fields (no_pvs, patch and luxel size, the .map
 * flags, the tracer, a compiled level's options) in the packed job (the
 * `job_inputs` blob, the bytes of job_input_pack) and nowhere else, so
 * that no field has two stored copies that could disagree
 * (docs/store.md). The text is one "key=value" line per field; doubles
 * are written as C99 hex floats ("%a") so that a round trip is
 * bit-exact, and every text field is always written.
 * Conversion to the library's option structs is proto/'s
 * (wire_params_to_rad_opts, wire_params_to_job_input).
 *
 *     char buf[PARAMS_TEXT_MAX];
 *     params_format(&p, buf, sizeof buf);                // the text fields of p
 *     wire_params_t q;
 *     if (params_load(buf, job, job_len, &q, &err) < 0) ...  // q == p, bit for bit
 */
#ifndef RB_PARAMS_H
#define RB_PARAMS_H

#include <stddef.h>

#include "bake.h"
#include "rad.h"
#include "rb.h"
#include "wire.h"

#define PARAMS_TEXT_MAX 2048 /* enough for every field at its longest */

/* Write the text fields of p (not the prepare side) into buf[0..cap)
 * (NUL-terminated). Returns the length, or RB_ELIMIT if cap is too small. */
int params_format(const wire_params_t *p, char *buf, size_t cap);

/* Parse params_format's text into *p (zeroed first, so the prepare-side
 * fields are 0: enough for the threshold or a resume's rewrite). RB_EPARSE
 * naming the line on an unknown key (a v2 row's prepare-side keys included:
 * the store's migration removes them), a malformed value or a missing
 * field; RB_EINVAL if the values fail rad_opts_check. */
int params_parse(const char *text, wire_params_t *p, rb_err_t *err);

/* A job's whole parameters: params_parse of text, then the prepare-side
 * fields from the packed job job[0..job_len) (job_input_unpack). Errors
 * as params_parse, or job_input_unpack's RB_EPARSE. */
int params_load(const char *text, const void *job, size_t job_len, wire_params_t *p, rb_err_t *err);

/* The output options of p (exposure, preview size and camera, the
 * lighting; a compiled level's minlight, bspx and no_lit). */
bake_out_opts_t params_out_opts(const wire_params_t *p);

#endif
