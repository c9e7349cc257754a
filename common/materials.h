/*
 * materials.h - the --materials file: reflectance and emission by texture
 * name, for levels whose textures carry no material (Quake .map).
 *
 * One rule per line: `PATTERN Kd R G B [Ke R G B]`. PATTERN matches a
 * texture name, case-insensitively, with `*` standing for any run of
 * characters, itself included: `*water*` matches the Quake liquid
 * `*water1`, `sky*` every sky. There is no escape. The first rule that
 * matches wins; an unmatched texture gets
 * the default 0.5 grey. Kd is reflectance (0..1), Ke emitted radiance in
 * radbake's units (docs/formats.md). `#` starts a comment; blank lines are
 * ignored. Malformed lines fail with "file:line: what is wrong".
 *
 * Limits: MATERIALS_MAX_RULES rules, patterns up to 63 bytes, files up to
 * 16 MiB.
 */
#ifndef RB_MATERIALS_H
#define RB_MATERIALS_H

#include <stddef.h>

#include "rb.h"
#include "vec.h"

#define MATERIALS_MAX_RULES 65536
#define MATERIALS_MAX_PATTERN 64
#define MATERIALS_MAX_FILE_BYTES ((size_t)16 << 20)

typedef struct materials_rule {
    char pattern[MATERIALS_MAX_PATTERN];
    vec3_t kd, ke;
    int line;
} materials_rule_t;

typedef struct materials {
    materials_rule_t *r;
    int n, cap;
} materials_t;

/* Parse len bytes of buf; name is used in messages. Returns 0 and *out
 * (free with materials_free), or a negative code with err set. */
int materials_parse_mem(const char *buf, size_t len, const char *name, materials_t **out, rb_err_t *err);
int materials_load(const char *path, materials_t **out, rb_err_t *err);
void materials_free(materials_t *m);

/* The first rule matching texture (m may be NULL): returns its index and
 * fills kd, ke; -1 and the default (0.5 grey, no emission) if none. */
int materials_lookup(const materials_t *m, const char *texture, vec3_t *kd, vec3_t *ke);

/* Case-insensitive glob match with `*` wildcards. */
int materials_match(const char *pattern, const char *name);

#endif
