/*
 * rb.c - error buffer, allocation and clock helpers shared by the library.
 */
#include "rb.h"

#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <time.h>

int rb_err_set(rb_err_t *err, int code, const char *fmt, ...)
{
    if (err) {
        err->code = code;
        va_list ap;
        va_start(ap, fmt);
        vsnprintf(err->msg, sizeof err->msg, fmt, ap);
        va_end(ap);
    }
    return code;
}

static void rb__oom(size_t n)
{
    fprintf(stderr, "radbake: out of memory allocating %zu bytes\n", n);
    abort();
}

void *rb_malloc(size_t n)
{
    void *p = malloc(n ? n : 1);
    if (!p)
        rb__oom(n);
    return p;
}

void *rb_calloc(size_t n, size_t size)
{
    void *p = calloc(n ? n : 1, size ? size : 1);
    if (!p)
        rb__oom(n * size);
    return p;
}

void *rb_realloc(void *p, size_t n)
{
    void *q = realloc(p, n ? n : 1);
    if (!q)
        rb__oom(n);
    return q;
}

char *rb_strdup(const char *s)
{
    size_t n = strlen(s) + 1;
    char *d = rb_malloc(n);
    memcpy(d, s, n);
    return d;
}

void rb_grow(void *pp, int *cap, int need, size_t elem)
{
    void **p = pp;
    if (need <= *cap)
        return;
    size_t c = *cap > 0 ? (size_t)*cap : 16;
    while (c < (size_t)need)
        c *= 2;
    if (c > INT32_MAX || c > SIZE_MAX / elem)
        rb__oom(SIZE_MAX);
    *p = rb_realloc(*p, c * elem);
    *cap = (int)c;
}

double rb_now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

size_t rb_peak_rss(void)
{
    struct rusage ru;
    if (getrusage(RUSAGE_SELF, &ru) != 0)
        return 0;
    return (size_t)ru.ru_maxrss * 1024u; /* Linux reports KiB */
}
