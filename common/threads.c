/*
 * threads.c - the integer-range thread runner (threads.h).
 */
#include "threads.h"
#include "rb.h"

#include <pthread.h>
#include <stdlib.h>
#include <stdatomic.h>
#include <unistd.h>

typedef struct threads_job {
    int n;
    atomic_int next;
    threads_fn fn;
    void *ud;
} threads_job_t;

typedef struct threads_arg {
    threads_job_t *job;
    int thread;
} threads_arg_t;

int threads_count(int threads)
{
    if (threads > 0)
        return threads;
    long c = sysconf(_SC_NPROCESSORS_ONLN);
    return c > 0 ? (int)c : 1;
}

static void *threads__main(void *p)
{
    threads_arg_t *a = p;
    threads_job_t *job = a->job;
    for (;;) {
        int i = atomic_fetch_add(&job->next, 1);
        if (i >= job->n)
            break;
        job->fn(job->ud, i, a->thread);
    }
    return NULL;
}

void threads_run(int n, int threads, threads_fn fn, void *ud)
{
    int nt = threads_count(threads);
    if (nt > n)
        nt = n > 0 ? n : 1;
    threads_job_t job = {.n = n, .fn = fn, .ud = ud};
    atomic_init(&job.next, 0);
    if (nt == 1) {
        threads_arg_t a = {&job, 0};
        threads__main(&a);
        return;
    }
    pthread_t *tid = rb_malloc((size_t)nt * sizeof *tid);
    threads_arg_t *args = rb_malloc((size_t)nt * sizeof *args);
    for (int i = 0; i < nt; i++) {
        args[i].job = &job;
        args[i].thread = i;
        if (i > 0 && pthread_create(&tid[i], NULL, threads__main, &args[i]) != 0) {
            /* Could not start more threads: run with the ones we have. */
            nt = i;
            break;
        }
    }
    threads__main(&args[0]);
    for (int i = 1; i < nt; i++)
        pthread_join(tid[i], NULL);
    free(tid);
    free(args);
}
