/*
 * threads.h - run a function over an integer range on several threads.
 *
 * Work is handed out one index at a time from an atomic counter, so uneven
 * items balance themselves. Results must be written per index (or per
 * thread and reduced in a fixed order) so that they never depend on the
 * schedule.
 */
#ifndef RB_THREADS_H
#define RB_THREADS_H

/* fn(ud, index, thread) for every index in [0, n); thread is in
 * [0, threads). threads <= 0 means all cores. Returns when all are done. */
typedef void (*threads_fn)(void *ud, int index, int thread);
void threads_run(int n, int threads, threads_fn fn, void *ud);

/* Number of threads threads_run uses for `threads` (resolves 0). */
int threads_count(int threads);

#endif
