/*
 * rb.h - the few things every module of the baker library shares: error
 * codes, the caller-supplied error buffer, and the one place that turns an
 * out-of-memory condition into an abort.
 *
 * Conventions: functions return 0 on success and a negative RB_E* code on
 * failure; a function that can fail for a reason worth telling a user takes
 * an rb_err_t * and fills it with a one-line message (file:line: what).
 * Only main() exits.
 */
#ifndef RB_H
#define RB_H

#include <stddef.h>
#include <stdint.h>

enum {
    RB_OK = 0,
    RB_ENOMEM = -1,  /* never returned: rb_malloc aborts, see below */
    RB_EIO = -2,     /* a file could not be read or written */
    RB_EPARSE = -3,  /* malformed input */
    RB_EINVAL = -4,  /* bad argument or option */
    RB_ELIMIT = -5,  /* input exceeds a documented limit */
    RB_EEMPTY = -6,  /* nothing to work on (no polygons, ...) */
    RB_ETIMEOUT = -7, /* a peer did not answer in time */
    RB_ECONN = -8,    /* a connection could not be made, or closed */
    RB_ECANCEL = -9   /* the caller asked to stop (a cancelled job) */
};

/* What failed and why. code is the RB_E* code rb_err_set was given, so a
 * constructor that returns NULL (bake_open_job, store_open, ...) still tells
 * its caller which failure it was: read err->code instead of guessing one.
 * A zeroed rb_err_t ({0}) is "no error" (code RB_OK, empty message). */
typedef struct rb_err {
    struct {           /* one anonymous member that starts with a scalar, so */
        int code;      /* both `rb_err_t e = {{0}}` (the codebase's idiom) and */
        char msg[256]; /* `= {0}` zero it without a -Wextra warning */
    };
} rb_err_t;

/* Store code and format a message into err (may be NULL). Always returns
 * `code`, so that `return rb_err_set(err, RB_EPARSE, "%s:%d: ...", ...)`
 * reads naturally. */
int rb_err_set(rb_err_t *err, int code, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));

/* Allocation that never returns NULL. Job state lives in the store and
 * workers are disposable, so out-of-memory aborts here, in one place,
 * instead of being threaded through every call. */
void *rb_malloc(size_t n);
void *rb_calloc(size_t n, size_t size);
void *rb_realloc(void *p, size_t n);
char *rb_strdup(const char *s);

/* Grow *p (an array of elem-sized items with capacity *cap) so that it can
 * hold at least `need` items. Doubles; aborts on overflow. */
void rb_grow(void *pp, int *cap, int need, size_t elem);

/* Monotonic wall clock in seconds, for phase timings. */
double rb_now(void);
/* The calling thread's CPU time in seconds (user and system): what a part
 * of one thread's work costs, without the waits for a core that a loaded
 * machine adds to its wall time. */
double rb_thread_cpu_now(void);

/* Peak resident set size of this process in bytes (0 if unknown). */
size_t rb_peak_rss(void);

/* CRC-32 (IEEE 802.3, reflected, the same as zlib's crc32) of len bytes,
 * continuing from crc (0 to start). Thread-safe: the table is const. */
uint32_t rb_crc32(uint32_t crc, const void *data, size_t len);

/* Whole-string numbers from argv. val is the option's value (NULL: "opt
 * needs a value"); leading blanks are allowed, nothing may follow the
 * number. Returns 0 with *out set, or RB_EINVAL with err naming opt, val
 * and the range [lo, hi] (the caller prints it and decides the exit). A
 * double must be finite; out-of-range strtoll/strtod input is refused. */
int rb_parse_int(const char *opt, const char *val, long long lo, long long hi, long long *out, rb_err_t *err);
int rb_parse_double(const char *opt, const char *val, double lo, double hi, double *out, rb_err_t *err);

/* A size in bytes: a number with an optional K, M or G suffix (powers of
 * 1024), in [lo, hi] bytes. RB_EINVAL naming opt and the range otherwise. */
int rb_parse_size(const char *opt, const char *val, double lo, double hi, int64_t *out, rb_err_t *err);

#define RB_MIN(a, b) ((a) < (b) ? (a) : (b))
#define RB_MAX(a, b) ((a) > (b) ? (a) : (b))
#define RB_COUNTOF(a) (sizeof(a) / sizeof((a)[0]))

#endif
