/*
 * params.h - a job's bake parameters (wire_params_t) as the text kept in
 * the store's `params` column, and their conversion to the library's
 * option structs. The text is one "key=value" line per field; doubles are
 * written as C99 hex floats ("%a") so that a round trip is bit-exact, and
 * every field is always written, so the text alone rebuilds the job's
 * parameters (docs/store.md).
 *
 *     char buf[PARAMS_TEXT_MAX];
 *     params_format(&p, buf, sizeof buf);
 *     wire_params_t q;
 *     if (params_parse(buf, &q, &err) < 0) ...          // q == p, bit for bit
 */
#ifndef RB_PARAMS_H
#define RB_PARAMS_H

#include <stddef.h>

#include "bake.h"
#include "rad.h"
#include "rb.h"
#include "wire.h"

#define PARAMS_TEXT_MAX 2048 /* enough for every field at its longest */

/* Write p as text into buf[0..cap) (NUL-terminated). Returns the length,
 * or RB_ELIMIT if cap is too small. */
int params_format(const wire_params_t *p, char *buf, size_t cap);

/* Parse params_format's text into *p (zeroed first). RB_EPARSE naming the
 * line on an unknown key, a malformed value or a missing field; RB_EINVAL
 * if the values fail rad_opts_check. */
int params_parse(const char *text, wire_params_t *p, rb_err_t *err);

/* The solver's options of p (threads 0: all cores). */
rad_opts_t params_rad_opts(const wire_params_t *p);

/* The output options of p (exposure, preview size and camera). */
bake_out_opts_t params_out_opts(const wire_params_t *p);

/* The tracer p asks for: its trace field, or trace_default_backend() for 0. */
trace_backend_t params_trace(const wire_params_t *p);

#endif
