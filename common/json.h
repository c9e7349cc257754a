/*
 * json.h - a minimal streaming JSON writer: nested objects of numbers,
 * strings and short arrays, pretty-printed, keys in the order written.
 * Enough for report.json and the CLI's --json output; strings are escaped
 * (quotes, backslashes, control characters), non-finite numbers are null.
 *
 *     json_t j;
 *     json_begin(&j, stdout);
 *     json_int(&j, "patches", 120);
 *     json_obj(&j, "energy");  json_num(&j, "emitted", 1.5);  json_close(&j);
 *     json_end(&j);
 */
#ifndef RB_JSON_H
#define RB_JSON_H

#include <stdio.h>

#include "vec.h"

typedef struct json {
    FILE *f;
    int depth;
    int first[16];
} json_t;


void json_begin(json_t *j, FILE *f);
void json_end(json_t *j);
void json_obj(json_t *j, const char *key);  /* opens a nested object */
void json_close(json_t *j);
void json_num(json_t *j, const char *key, double v);
void json_int(json_t *j, const char *key, long long v);
void json_str(json_t *j, const char *key, const char *v);
void json_vec(json_t *j, const char *key, vec3_t v);
void json_str_array(json_t *j, const char *key, char *const *v, int n);

#endif
