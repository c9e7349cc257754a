/*
 * json.c - the small JSON writer of json.h.
 */
#include "json.h"

#include <math.h>
#include <string.h>

#include "rb.h"

static void json__key(json_t *j, const char *key)
{
    if (!j->first[j->depth])
        fputc(',', j->f);
    j->first[j->depth] = 0;
    fprintf(j->f, "\n%*s", 2 * j->depth, "");
    if (key)
        fprintf(j->f, "\"%s\": ", key);
}

static void json__string(FILE *f, const char *s)
{
    fputc('"', f);
    for (const unsigned char *p = (const unsigned char *)s; *p; p++) {
        if (*p == '"' || *p == '\\')
            fprintf(f, "\\%c", *p);
        else if (*p < 0x20)
            fprintf(f, "\\u%04x", *p);
        else
            fputc(*p, f);
    }
    fputc('"', f);
}

void json_begin(json_t *j, FILE *f)
{
    memset(j, 0, sizeof *j);
    j->f = f;
    j->first[0] = 1;
    fputc('{', f);
    j->depth = 1;
    j->first[1] = 1;
}

void json_end(json_t *j)
{
    fputs("\n}\n", j->f);
}

void json_obj(json_t *j, const char *key)
{
    json__key(j, key);
    fputc('{', j->f);
    if (j->depth + 1 < (int)RB_COUNTOF(j->first))
        j->depth++;
    j->first[j->depth] = 1;
}

void json_close(json_t *j)
{
    j->depth--;
    fprintf(j->f, "\n%*s}", 2 * j->depth, "");
}

void json_num(json_t *j, const char *key, double v)
{
    json__key(j, key);
    if (isfinite(v))
        fprintf(j->f, "%.9g", v);
    else
        fputs("null", j->f);
}

void json_int(json_t *j, const char *key, long long v)
{
    json__key(j, key);
    fprintf(j->f, "%lld", v);
}

void json_str(json_t *j, const char *key, const char *v)
{
    json__key(j, key);
    json__string(j->f, v);
}

void json_vec(json_t *j, const char *key, vec3_t v)
{
    json__key(j, key);
    fprintf(j->f, "[%.9g, %.9g, %.9g]", v.x, v.y, v.z);
}

void json_str_array(json_t *j, const char *key, char *const *v, int n)
{
    json__key(j, key);
    fputc('[', j->f);
    for (int i = 0; i < n; i++) {
        if (i)
            fputs(", ", j->f);
        json__string(j->f, v[i]);
    }
    fputc(']', j->f);
}
