/*
 * test-netns.c - the bake service across hosts: network namespaces stand
 * for a coordinator host and three worker hosts, each worker host joined
 * to the coordinator's by a veth pair with addresses of its own, and a
 * fault proxy (radbake-faultproxy, tests/faultproxy.c) on every worker
 * host between its worker and the coordinator, since this kernel has no
 * netem. Four farms bake at once on those hosts, one per kind of fault:
 *
 *   (a) 50 ms latency each way and a bandwidth cap on every worker's link,
 *   (b) 50 ms latency, connections reset at random,
 *   (c) 50 ms latency, one worker's link held for 20 s mid-bake (a
 *       partition: traffic stopped, sockets kept), then released,
 *   (d) 50 ms latency, one worker started after the job has begun.
 *
 * Each must end with outputs byte-identical to the same job baked on this
 * machine alone, and each asserts what the coordinator saw of its fault,
 * so that a proxy doing nothing fails the test (RB_NETNS_FAULTS=0 runs the
 * scenarios without their faults, to check exactly that).
 *
 * Needs root and `ip netns`; elsewhere it says why and passes. The proxy's
 * own tests (netns_proxy_*) run on loopback anywhere.
 */
#include "test.h"

#include <arpa/inet.h>
#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <pthread.h>
#include <linux/sched.h> /* CLONE_NEWNET */
#include <signal.h>
#include <stdarg.h>
#include <string.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#define NT_SCENE "scenes/cornell/CornellBox-Original.obj"
/* The job: small enough to bake in ~1 s here, but 100 to 306 iterations,
 * each at least one round trip (100 ms at 50 ms each way), so each bake
 * lasts long enough for its fault to land mid-bake. The patch lighting
 * and a small preview keep the coordinator's writing of outputs short. */
#define NT_JOB "--patch-size 0.2 --threshold 1e-4 --lighting patch --size 64x48"
#define NT_DELAY_MS 50
#define NT_RATE 65536 /* (a): bytes/s each way, per connection */
#define NT_HOLD_S 20  /* (c) */
#define NT_HOSTS 3
#define NT_COORD "10.77.0.1"

/* Enter the network namespace named ns: setns(2) by its syscall, since
 * glibc declares setns only under _GNU_SOURCE, which the build does not
 * define. 0 or -1. */
static int nt_enter(const char *ns)
{
    char path[256];
    snprintf(path, sizeof path, "/run/netns/%s", ns);
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    if (fd < 0)
        return -1;
    int rc = (int)syscall(SYS_setns, fd, CLONE_NEWNET);
    close(fd);
    return rc;
}

static double nt_now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void nt_sleep_ms(int ms)
{
    struct timespec ts = {ms / 1000, (long)(ms % 1000) * 1000000L};
    nanosleep(&ts, NULL);
}

/* How many times needle occurs in the file at path (0 if unreadable). */
static int nt_count(const char *path, const char *needle)
{
    size_t len;
    char *s = test_read_file(path, &len);
    int n = 0;
    for (const char *p = s; p && (p = strstr(p, needle)); p += strlen(needle))
        n++;
    free(s);
    return n;
}

/* Stop a child: sig, then at most 5 s for it to go, then SIGKILL. */
static void nt_stop(pid_t *pid, int sig)
{
    if (*pid <= 0)
        return;
    kill(*pid, sig);
    for (int i = 0; i < 100; i++) {
        if (waitpid(*pid, NULL, WNOHANG) == *pid) {
            *pid = -1;
            return;
        }
        nt_sleep_ms(50);
    }
    kill(*pid, SIGKILL);
    waitpid(*pid, NULL, 0);
    *pid = -1;
}

/* ---- the proxy alone, on loopback --------------------------------------------- */

/* An echo server on loopback for the proxy's tests: one thread, poll(). */
typedef struct nt_echo {
    int lfd, port;
    volatile int stop;
    pthread_t th;
} nt_echo_t;

static void *nt_echo_main(void *ud)
{
    nt_echo_t *e = ud;
    int fds[16], n = 0;
    char buf[65536];
    while (!e->stop) {
        struct pollfd pf[17];
        pf[0] = (struct pollfd){.fd = e->lfd, .events = POLLIN};
        for (int i = 0; i < n; i++)
            pf[1 + i] = (struct pollfd){.fd = fds[i], .events = POLLIN};
        if (poll(pf, (nfds_t)(1 + n), 50) <= 0)
            continue;
        for (int i = n - 1; i >= 0; i--) {
            if (!pf[1 + i].revents)
                continue;
            ssize_t got = recv(fds[i], buf, sizeof buf, 0);
            /* blocking sends: the tests send less than the socket buffers
             * hold, and the proxy reads what it is sent */
            if (got <= 0 || send(fds[i], buf, (size_t)got, MSG_NOSIGNAL) != got) {
                close(fds[i]);
                fds[i] = fds[--n];
            }
        }
        if ((pf[0].revents & POLLIN) && n < 16) {
            int c = accept(e->lfd, NULL, NULL);
            if (c >= 0)
                fds[n++] = c;
        }
    }
    for (int i = 0; i < n; i++)
        close(fds[i]);
    return NULL;
}

static int nt_listen_any(int *port)
{
    int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
    socklen_t len = sizeof a;
    ASSERT(fd >= 0 && bind(fd, (struct sockaddr *)&a, sizeof a) == 0 && listen(fd, 16) == 0);
    ASSERT(getsockname(fd, (struct sockaddr *)&a, &len) == 0);
    *port = ntohs(a.sin_port);
    return fd;
}

static int nt_connect(const char *ip, int port)
{
    int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons((uint16_t)port)};
    inet_pton(AF_INET, ip, &a.sin_addr);
    if (fd >= 0 && connect(fd, (struct sockaddr *)&a, sizeof a) != 0) {
        close(fd);
        fd = -1;
    }
    return fd;
}

/* Start argv (argv[0] a built binary's name) with its output in log,
 * inside the network namespace named ns (NULL: this one). It is killed
 * if the process that started it dies, so a failed ASSERT leaves nothing
 * running. */
static pid_t nt_spawn(const char *ns, const char *log, char *const argv[])
{
    pid_t parent = getpid();
    pid_t pid = fork();
    ASSERT(pid >= 0);
    if (pid == 0) {
        prctl(PR_SET_PDEATHSIG, SIGKILL);
        if (getppid() != parent)
            _exit(127);
        int fd = open(log, O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
        if (fd >= 0) {
            dup2(fd, 1);
            dup2(fd, 2);
        }
        if (ns && nt_enter(ns) != 0) {
            fprintf(stderr, "cannot enter network namespace %s: %s\n", ns, strerror(errno));
            _exit(127);
        }
        execv(test_bin(argv[0]), argv);
        fprintf(stderr, "cannot run %s: %s\n", test_bin(argv[0]), strerror(errno));
        _exit(127);
    }
    return pid;
}

/* Wait at most ms for text to appear in the file at path. */
static int nt_wait_text(const char *path, const char *text, int ms)
{
    for (int i = 0; i < ms / 20; i++) {
        if (nt_count(path, text) > 0)
            return 1;
        nt_sleep_ms(20);
    }
    return nt_count(path, text) > 0;
}

/* A proxy on loopback in front of port, with extra options (NULL-ended). */
static pid_t nt_proxy_local(const char *log, int port, int *listen_port, char **extra)
{
    int fd = nt_listen_any(listen_port);
    close(fd); /* a free port; the proxy binds it at once */
    char lis[64], tgt[64];
    snprintf(lis, sizeof lis, "127.0.0.1:%d", *listen_port);
    snprintf(tgt, sizeof tgt, "127.0.0.1:%d", port);
    char *argv[16] = {"radbake-faultproxy", "--listen", lis, "--target", tgt};
    int n = 5;
    for (int i = 0; extra && extra[i] && n < 15; i++)
        argv[n++] = extra[i];
    argv[n] = NULL;
    pid_t p = nt_spawn(NULL, log, argv);
    ASSERT(nt_wait_text(log, "listening on", 5000));
    return p;
}

/* Read exactly n bytes within ms; returns what arrived. */
static size_t nt_recv_all(int fd, char *buf, size_t n, int ms)
{
    size_t got = 0;
    double end = nt_now() + ms * 1e-3;
    while (got < n) {
        int left = (int)((end - nt_now()) * 1e3);
        struct pollfd pf = {.fd = fd, .events = POLLIN};
        if (left <= 0 || poll(&pf, 1, left) <= 0)
            break;
        ssize_t r = recv(fd, buf + got, n - got, 0);
        if (r <= 0)
            break;
        got += (size_t)r;
    }
    return got;
}

/* The proxy's faults, measured from outside: latency, the rate cap, a
 * hold and its release, and a reset. */
TEST(netns_proxy_delays_caps_holds_resets)
{
    char log[4200];
    nt_echo_t e = {0};
    e.lfd = nt_listen_any(&e.port);
    ASSERT(pthread_create(&e.th, NULL, nt_echo_main, &e) == 0);

    /* 50 ms each way: a round trip takes 100 ms; 100 kB at 100 kB/s each
     * way takes a second, not the 0.1 s the latency alone would make it */
    char *shaped[] = {"--delay-ms", "50", "--rate", "100000", NULL};
    int pport;
    snprintf(log, sizeof log, "%s/shaped.log", test_tmpdir());
    pid_t p = nt_proxy_local(log, e.port, &pport, shaped);
    int fd = nt_connect("127.0.0.1", pport);
    ASSERT(fd >= 0);
    double t0 = nt_now();
    char one = 'x', back = 0;
    ASSERT(send(fd, &one, 1, 0) == 1 && nt_recv_all(fd, &back, 1, 3000) == 1 && back == 'x');
    double rtt = nt_now() - t0;
    enum { BULK = 100000 };
    char *out = malloc(BULK), *in = malloc(BULK);
    for (int i = 0; i < BULK; i++)
        out[i] = (char)(i * 7 + 1);
    t0 = nt_now();
    ASSERT(send(fd, out, BULK, 0) == BULK); /* the loopback socket buffers hold it */
    ASSERT(nt_recv_all(fd, in, BULK, 10000) == BULK && memcmp(in, out, BULK) == 0);
    double bulk = nt_now() - t0;
    close(fd);
    free(out);
    free(in);
    fprintf(stderr, "proxy: round trip %.3f s, 100 kB echoed at 100 kB/s in %.3f s\n", rtt, bulk);
    ASSERT(rtt >= 0.1 && rtt < 1.0);
    ASSERT(bulk >= 0.9 && bulk < 5.0);
    nt_stop(&p, SIGTERM);
    ASSERT(nt_count(log, "summary: 1 connections, 0 resets") == 1);

    /* SIGUSR1 holds for --hold-for: nothing passes, then it all does */
    char *held[] = {"--hold-for", "0.8", NULL};
    snprintf(log, sizeof log, "%s/held.log", test_tmpdir());
    p = nt_proxy_local(log, e.port, &pport, held);
    fd = nt_connect("127.0.0.1", pport);
    ASSERT(fd >= 0);
    ASSERT(send(fd, &one, 1, 0) == 1 && nt_recv_all(fd, &back, 1, 3000) == 1);
    kill(p, SIGUSR1);
    ASSERT(nt_wait_text(log, "hold: traffic held", 3000));
    t0 = nt_now();
    ASSERT(send(fd, &one, 1, 0) == 1);
    ASSERT(nt_recv_all(fd, &back, 1, 400) == 0);
    ASSERT(nt_recv_all(fd, &back, 1, 3000) == 1 && back == 'x');
    double hold = nt_now() - t0;
    fprintf(stderr, "proxy: held 0.8 s, the echo came back after %.3f s\n", hold);
    ASSERT(hold >= 0.5 && hold < 3.0);
    close(fd);
    nt_stop(&p, SIGTERM);
    ASSERT(nt_count(log, "hold: released after") == 1);

    /* 4 resets a second: an idle connection is reset within a second or
     * so (the seed fixes when) */
    char *resets[] = {"--reset-prob", "4", "--seed", "3", NULL};
    snprintf(log, sizeof log, "%s/resets.log", test_tmpdir());
    p = nt_proxy_local(log, e.port, &pport, resets);
    fd = nt_connect("127.0.0.1", pport);
    ASSERT(fd >= 0);
    t0 = nt_now();
    struct pollfd pf = {.fd = fd, .events = POLLIN};
    ASSERT(poll(&pf, 1, 5000) == 1);
    ssize_t r = recv(fd, &back, 1, 0);
    int err = errno;
    fprintf(stderr, "proxy: reset after %.3f s (recv %zd, %s)\n", nt_now() - t0, r, r < 0 ? strerror(err) : "eof");
    ASSERT(r < 0 && err == ECONNRESET);
    close(fd);
    nt_stop(&p, SIGTERM);
    ASSERT(nt_count(log, "conn 1: reset after") == 1);

    char *bad[] = {"radbake-faultproxy", "--listen", "127.0.0.1:1", NULL};
    char cmd[4400], *o = NULL;
    snprintf(cmd, sizeof cmd, "%s %s %s", test_bin(bad[0]), bad[1], bad[2]);
    ASSERT_EQ(test_run(cmd, &o), 2); /* no target: usage */
    free(o);
    e.stop = 1;
    pthread_join(e.th, NULL);
    close(e.lfd);
}

/* ---- the hosts ---------------------------------------------------------------- */

/* Namespace names carry the test's pid, so two runs (the plain and the
 * sanitized suite) never meet, and a run that died is recognised as stale
 * by its pid. [0] the coordinator host, [1..3] the worker hosts. */
static char nt_ns[1 + NT_HOSTS][48];
static int nt_ns_made;
static pid_t nt_children[8];
static int nt_nchildren;

/* ip netns del NAME, from a signal handler too: fork and exec only. */
static void nt_ns_del(const char *name)
{
    pid_t p = fork();
    if (p == 0) {
        int fd = open("/dev/null", O_WRONLY);
        if (fd >= 0) {
            dup2(fd, 1);
            dup2(fd, 2);
        }
        execlp("ip", "ip", "netns", "del", name, (char *)NULL);
        _exit(127);
    }
    if (p > 0)
        waitpid(p, NULL, 0);
}

static void nt_net_down(void)
{
    for (int i = 0; i < nt_ns_made; i++)
        nt_ns_del(nt_ns[i]);
    nt_ns_made = 0;
}

/* A failed ASSERT (abort) or the runner's timeout (SIGALRM) in the test's
 * own process: the scenarios' processes and the namespaces go first. */
static void nt_on_fatal(int sig)
{
    for (int i = 0; i < nt_nchildren; i++)
        if (nt_children[i] > 0)
            kill(nt_children[i], SIGKILL);
    nt_net_down();
    signal(sig, SIG_DFL);
    raise(sig);
}

/* Namespaces rbt-PID-* left by a run whose process is gone. */
static void nt_net_clean_stale(void)
{
    DIR *d = opendir("/run/netns");
    if (!d)
        return;
    struct dirent *de;
    char stale[32][300];
    int n = 0;
    while ((de = readdir(d)) && n < 32) {
        long pid;
        char tail[16];
        if (sscanf(de->d_name, "rbt-%ld-%15s", &pid, tail) != 2 || pid <= 0)
            continue;
        if (kill((pid_t)pid, 0) != 0 && errno == ESRCH)
            snprintf(stale[n++], sizeof stale[0], "%s", de->d_name);
    }
    closedir(d);
    for (int i = 0; i < n; i++) {
        fprintf(stderr, "removing the stale network namespace %s\n", stale[i]);
        nt_ns_del(stale[i]);
    }
}

/* Run a command for the topology; on failure, why holds its output. */
static int nt_ip(char *why, size_t cap, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
static int nt_ip(char *why, size_t cap, const char *fmt, ...)
{
    char cmd[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(cmd, sizeof cmd, fmt, ap);
    va_end(ap);
    char *out = NULL;
    int rc = test_run(cmd, &out);
    if (rc != 0) {
        int k = out ? (int)strcspn(out, "\n") : 0;
        snprintf(why, cap, "%.400s: %.*s", cmd, k > 400 ? 400 : k, out ? out : "");
    }
    free(out);
    return rc;
}

/* The coordinator host holds NT_COORD on its loopback and one veth end per
 * worker host (10.77.K.1/24); worker host K has the other end as eth0
 * (10.77.K.2/24) and its default route through it. Routed, one link per
 * host, no bridge: only veth is needed of the kernel. 0, or -1 with why. */
static int nt_net_up(char *why, size_t cap)
{
    for (int i = 0; i <= NT_HOSTS; i++) {
        if (i == 0)
            snprintf(nt_ns[i], sizeof nt_ns[i], "rbt-%ld-c", (long)getpid());
        else
            snprintf(nt_ns[i], sizeof nt_ns[i], "rbt-%ld-w%d", (long)getpid(), i);
        if (nt_ip(why, cap, "ip netns add %s", nt_ns[i]) != 0)
            return -1;
        nt_ns_made = i + 1;
        if (nt_ip(why, cap, "ip -n %s link set lo up", nt_ns[i]) != 0)
            return -1;
    }
    const char *c = nt_ns[0];
    if (nt_ip(why, cap, "ip -n %s addr add %s/32 dev lo", c, NT_COORD) != 0)
        return -1;
    for (int k = 1; k <= NT_HOSTS; k++) {
        const char *w = nt_ns[k];
        if (nt_ip(why, cap, "ip link add v%d netns %s type veth peer name eth0 netns %s", k, c, w) != 0 ||
            nt_ip(why, cap, "ip -n %s addr add 10.77.%d.1/24 dev v%d && ip -n %s link set v%d up", c, k, k, c, k) ||
            nt_ip(why, cap, "ip -n %s addr add 10.77.%d.2/24 dev eth0 && ip -n %s link set eth0 up", w, k, w) ||
            nt_ip(why, cap, "ip -n %s route add default via 10.77.%d.1", w, k) != 0)
            return -1;
    }
    return 0;
}

/* ---- the scenarios -------------------------------------------------------------- */

typedef struct nt_scn {
    char key;
    const char *title;
    const char *proxy_opts;  /* every worker host's proxy, besides the latency */
    int converge;            /* 1: to the threshold (306 iterations); 0: 100 iterations */
    int hold_host, late_host; /* 1-based; 0: none */
    int at_iteration;        /* when the hold starts / the late worker starts */
} nt_scn_t;

static const nt_scn_t nt_scns[] = {
    {'a', "latency + bandwidth cap", "--rate 65536", 0, 0, 0, 0},
    {'b', "random connection resets", "--reset-prob 0.25", 0, 0, 0, 0},
    {'c', "20 s partition of one worker", "--hold-for 20", 1, 2, 0, 10},
    {'d', "a worker joining late", "", 0, 0, 3, 20},
};
#define NT_NSCN ((int)(sizeof nt_scns / sizeof nt_scns[0]))

typedef struct nt_run {
    const nt_scn_t *sc;
    int faults; /* 2: all; 1: the latency only; 0: none (RB_NETNS_FAULTS) */
    char dir[4096], token[4200], db[4200], slog[4200], addr[64], ref[4200], got[4200];
    char plog[NT_HOSTS][4200], wlog[NT_HOSTS][4200];
    int port;
    pid_t server, proxy[NT_HOSTS], worker[NT_HOSTS];
    long job;
} nt_run_t;

static int nt_cli(const nt_run_t *r, char **out, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
static int nt_cli(const nt_run_t *r, char **out, const char *fmt, ...)
{
    char args[4096], cmd[16384];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(args, sizeof args, fmt, ap);
    va_end(ap);
    snprintf(cmd, sizeof cmd, "%s %s --server %s --token-file %s", test_bin("radbake"), args, r->addr, r->token);
    return test_run(cmd, out);
}

static int nt_status(const nt_run_t *r, char *state, size_t cap)
{
    char *out = NULL;
    state[0] = 0;
    if (nt_cli(r, &out, "status %ld --json", r->job) != 0) {
        free(out);
        return -1;
    }
    const char *it = strstr(out, "\"iteration\": ");
    int n = it ? atoi(it + 13) : -1;
    const char *st = strstr(out, "\"state\": \"");
    if (st) {
        st += 10;
        size_t k = 0;
        while (st[k] && st[k] != '"' && k + 1 < cap) {
            state[k] = st[k];
            k++;
        }
        state[k] = 0;
    }
    free(out);
    return n;
}

static void nt_start_worker(nt_run_t *r, int k)
{
    char name[16], server[64];
    snprintf(name, sizeof name, "w%d", k + 1);
    snprintf(server, sizeof server, "127.0.0.1:%d", r->port + 100);
    char *argv[] = {"radbake-worker", "--server", server, "--threads", "1", "--name", name,
                    "--token-file", r->token, NULL};
    r->worker[k] = nt_spawn(nt_ns[1 + k], r->wlog[k], argv);
}

static double nt_json_num(const char *js, const char *key)
{
    char k[128];
    snprintf(k, sizeof k, "\"%s\": ", key);
    const char *p = js ? strstr(js, k) : NULL;
    return p ? atof(p + strlen(k)) : -1;
}

/* Lines of the coordinator's log about worker host k's connections: the
 * coordinator sees each worker at its host's address. */
static int nt_host_lines(const nt_run_t *r, int k, const char *what)
{
    size_t len;
    char *log = test_read_file(r->slog, &len), addr[32];
    snprintf(addr, sizeof addr, "10.77.%d.2:", k + 1);
    int n = 0;
    for (char *line = log; line && *line;) {
        char *end = strchr(line, '\n');
        if (end)
            *end = 0;
        if (strstr(line, addr) && strstr(line, what))
            n++;
        line = end ? end + 1 : NULL;
    }
    free(log);
    return n;
}

/* One scenario, in a process of its own inside the coordinator's
 * namespace (so its CLI calls and the coordinator are there; workers and
 * proxies are started inside their hosts'). */
static void nt_scenario(const nt_scn_t *sc, int idx, const char *top, const char *token, int faults)
{
    nt_run_t r;
    memset(&r, 0, sizeof r);
    r.sc = sc;
    r.faults = faults;
    snprintf(r.dir, sizeof r.dir, "%s/%c", top, sc->key);
    ASSERT(mkdir(r.dir, 0777) == 0);
    snprintf(r.token, sizeof r.token, "%s", token);
    snprintf(r.db, sizeof r.db, "%s/radbake.db", r.dir);
    snprintf(r.slog, sizeof r.slog, "%s/server.log", r.dir);
    snprintf(r.ref, sizeof r.ref, "%s/ref-%s", top, sc->converge ? "converged" : "100");
    snprintf(r.got, sizeof r.got, "%s/out", r.dir);
    r.port = 7701 + idx;
    snprintf(r.addr, sizeof r.addr, "%s:%d", NT_COORD, r.port);
    ASSERT(nt_enter(nt_ns[0]) == 0);

    double t0 = nt_now();
    /* heartbeats every 250 ms; a worker silent for 3 s is dropped, so a
     * 20 s partition is long past it */
    char *sargv[] = {"radbake-server", "--listen", r.addr, "--db", r.db, "--token-file", r.token,
                     "--heartbeat-ms", "250", "--worker-timeout-ms", "3000", NULL};
    r.server = nt_spawn(NULL, r.slog, sargv);
    int up = 0;
    for (int i = 0; i < 250 && !up; i++) {
        int fd = nt_connect(NT_COORD, r.port);
        if (fd >= 0)
            close(fd), up = 1;
        else
            nt_sleep_ms(20);
    }
    ASSERT(up);
    for (int k = 0; k < NT_HOSTS; k++) {
        snprintf(r.plog[k], sizeof r.plog[k], "%s/proxy%d.log", r.dir, k + 1);
        snprintf(r.wlog[k], sizeof r.wlog[k], "%s/worker%d.log", r.dir, k + 1);
        char lis[64], delay[16], opts[256], seed[16];
        snprintf(lis, sizeof lis, "127.0.0.1:%d", r.port + 100);
        snprintf(delay, sizeof delay, "%d", NT_DELAY_MS);
        snprintf(seed, sizeof seed, "%d", 10 * (idx + 1) + k);
        char *argv[24] = {"radbake-faultproxy", "--listen", lis, "--target", r.addr, "--seed", seed};
        int n = 7;
        if (faults) {
            argv[n++] = "--delay-ms";
            argv[n++] = delay;
        }
        if (faults == 2) {
            snprintf(opts, sizeof opts, "%s", sc->proxy_opts);
            for (char *tok = strtok(opts, " "); tok && n < 22; tok = strtok(NULL, " "))
                argv[n++] = tok;
        }
        argv[n] = NULL;
        r.proxy[k] = nt_spawn(nt_ns[1 + k], r.plog[k], argv);
    }
    for (int k = 0; k < NT_HOSTS; k++)
        ASSERT(nt_wait_text(r.plog[k], "listening on", 5000));
    for (int k = 0; k < NT_HOSTS; k++)
        if (!(faults == 2 && sc->late_host == k + 1))
            nt_start_worker(&r, k);

    char *out = NULL;
    int rc = nt_cli(&r, &out, "submit %s %s%s --quiet", test_path(NT_SCENE), NT_JOB,
                    sc->converge ? "" : " --max-iterations 100");
    if (rc != 0)
        fprintf(stderr, "(%c) submit: %s\n", sc->key, out);
    ASSERT_EQ(rc, 0);
    r.job = strtol(out, NULL, 10);
    free(out);
    ASSERT(r.job > 0);
    double t_submit = nt_now(), t_event = 0;
    int event_it = -1, it = 0;
    char state[32] = "";
    char joined[64] = "";
    double t_rejoin = 0;
    if (sc->hold_host)
        snprintf(joined, sizeof joined, "worker \"w%d\" joined", sc->hold_host);
    while (nt_now() - t_submit < 180) {
        it = nt_status(&r, state, sizeof state);
        if (joined[0] && t_event > 0 && t_rejoin == 0 && nt_count(r.slog, joined) >= 2)
            t_rejoin = nt_now();
        if (!strcmp(state, "done") || !strcmp(state, "failed") || !strcmp(state, "stopped") ||
            !strcmp(state, "cancelled"))
            break;
        if (faults == 2 && event_it < 0 && sc->at_iteration && it >= sc->at_iteration && !strcmp(state, "running")) {
            event_it = it;
            t_event = nt_now();
            if (sc->hold_host)
                kill(r.proxy[sc->hold_host - 1], SIGUSR1);
            if (sc->late_host)
                nt_start_worker(&r, sc->late_host - 1);
        }
        nt_sleep_ms(100);
    }
    double t_done = nt_now();
    if (strcmp(state, "done") != 0) {
        fprintf(stderr, "(%c) the job ended %s at iteration %d; server log:\n", sc->key, state, it);
        char *log = test_read_file(r.slog, &(size_t){0});
        fprintf(stderr, "%s\n", log ? log : "");
        free(log);
    }
    ASSERT(!strcmp(state, "done"));
    rc = nt_cli(&r, &out, "fetch %ld -o %s --quiet", r.job, r.got);
    if (rc != 0)
        fprintf(stderr, "(%c) fetch: %s\n", sc->key, out);
    free(out);
    ASSERT_EQ(rc, 0);
    char mark[4200];
    snprintf(mark, sizeof mark, "%s/ref-ok", top);
    for (int i = 0; i < 1200 && access(mark, F_OK) != 0; i++)
        nt_sleep_ms(100); /* the references bake meanwhile; a failure there fails the test anyway */
    ASSERT(access(mark, F_OK) == 0);
    test_same_file(r.ref, r.got, "patches.csv");
    test_same_file(r.ref, r.got, "lightmap.hdr");

    char rp[4300];
    snprintf(rp, sizeof rp, "%s/report.json", r.got);
    size_t len;
    char *rep = test_read_file(rp, &len);
    ASSERT(rep);
    double solve = nt_json_num(rep, "solve"), iters = nt_json_num(rep, "iterations");
    double received = nt_json_num(rep, "bytes_received"), redone = nt_json_num(rep, "redone_shares");
    free(rep);

    /* what the coordinator saw, per worker host */
    int joins[NT_HOSTS], silent[NT_HOSTS], lost[NT_HOSTS], again[NT_HOSTS], ready[NT_HOSTS];
    if (sc->hold_host && faults == 2 && t_rejoin == 0) {
        /* the partitioned worker comes back once the link is released
         * (it retries at most every 5 s, each try waiting 5 s for the
         * coordinator's answer): wait for that, even past the job's end */
        while (nt_count(r.slog, joined) < 2 && nt_now() - t_event < NT_HOLD_S + 30)
            nt_sleep_ms(100);
        if (nt_count(r.slog, joined) >= 2)
            t_rejoin = nt_now();
    }
    for (int k = 0; k < NT_HOSTS; k++) {
        char w[64];
        snprintf(w, sizeof w, "worker \"w%d\" joined", k + 1);
        joins[k] = nt_count(r.slog, w);
        snprintf(w, sizeof w, "worker \"w%d\" silent for", k + 1);
        silent[k] = nt_count(r.slog, w);
        snprintf(w, sizeof w, "of \"w%d\" handed out again", k + 1);
        again[k] = nt_count(r.slog, w);
        snprintf(w, sizeof w, "worker \"w%d\" ready for job", k + 1);
        ready[k] = nt_count(r.slog, w);
        /* a connection that ended: reset ("read: ..."), or closed */
        lost[k] = nt_host_lines(&r, k, "read: ") + nt_host_lines(&r, k, "disconnected");
    }
    /* a worker logs the job's Release 50 ms after the coordinator sent it */
    if (sc->late_host)
        nt_wait_text(r.wlog[sc->late_host - 1], "released after ", 5000);
    for (int k = 0; k < NT_HOSTS; k++) {
        nt_stop(&r.worker[k], SIGTERM);
        nt_stop(&r.proxy[k], SIGTERM);
    }
    nt_stop(&r.server, SIGTERM);
    int resets = 0;
    for (int k = 0; k < NT_HOSTS; k++)
        resets += nt_count(r.plog[k], ": reset after");

    char line[1024];
    int n = snprintf(line, sizeof line,
                     "netns (%c) %s: done in %.1f s (%.0f iterations, solve %.1f s, %.0f shares redone); "
                     "coordinator, per worker host: joined %d/%d/%d, connections lost %d/%d/%d, "
                     "dropped silent %d/%d/%d, shares handed out again %d/%d/%d",
                     sc->key, sc->title, t_done - t0, iters, solve, redone, joins[0], joins[1], joins[2], lost[0],
                     lost[1], lost[2], silent[0], silent[1], silent[2], again[0], again[1], again[2]);
    if (sc->key == 'a')
        n += snprintf(line + n, sizeof line - (size_t)n, "; results %.0f bytes, so the solve takes at least %.1f s",
                      received, iters * 2 * NT_DELAY_MS * 1e-3 + received / NT_HOSTS / NT_RATE);
    if (sc->key == 'b')
        n += snprintf(line + n, sizeof line - (size_t)n, "; proxies reset %d connections", resets);
    if (sc->hold_host && t_event > 0)
        n += snprintf(line + n, sizeof line - (size_t)n, "; held at iteration %d, %.1f s before the end%s%.1f s after the hold began",
                      event_it, t_done - t_event, t_rejoin > 0 ? ", w2 rejoined " : ", w2 never rejoined",
                      t_rejoin > 0 ? t_rejoin - t_event : 0.0);
    if (sc->hold_host && t_event > 0)
        n += snprintf(line + n, sizeof line - (size_t)n, " (%s the job's end), ready %d times",
                      t_rejoin > 0 && t_rejoin < t_done ? "before" : "after", ready[sc->hold_host - 1]);
    if (sc->late_host && t_event > 0)
        n += snprintf(line + n, sizeof line - (size_t)n, "; w3 started at iteration %d, %.1f s before the end", event_it,
                      t_done - t_event);
    printf("%s\n", line);
    fflush(stdout);

    /* Every scenario: the latency was there. An iteration is at least
     * one round trip through a proxy (Iterate down, result up). */
    ASSERT(faults == 0 || solve >= 0.9 * iters * 2 * NT_DELAY_MS * 1e-3);
    switch (sc->key) {
    case 'a':
        /* ... and the cap: each iteration also waits for the largest
         * worker's result to pass at NT_RATE, and the largest is at least
         * the mean (a fifth off for the bucket's bursts and overlaps) */
        ASSERT(solve >= 0.8 * (iters * 2 * NT_DELAY_MS * 1e-3 + received / NT_HOSTS / NT_RATE));
        break;
    case 'b':
        /* connections were cut and the workers came back */
        ASSERT(joins[0] + joins[1] + joins[2] > NT_HOSTS);
        ASSERT(lost[0] + lost[1] + lost[2] >= 1);
        break;
    case 'c': {
        int h = sc->hold_host - 1;
        /* the coordinator gave up on the held worker and redid its share;
         * the worker came back after the release */
        ASSERT(silent[h] >= 1);
        ASSERT(again[h] >= 1);
        ASSERT(joins[h] >= 2);
        ASSERT(nt_count(r.plog[h], "hold: released after 20.") == 1);
        break;
    }
    case 'd': {
        int h = sc->late_host - 1;
        /* the late worker joined after the job had begun running, and
         * shot iterations of it */
        size_t sl;
        char *log = test_read_file(r.slog, &sl), w[64];
        snprintf(w, sizeof w, "worker \"w%d\" joined", h + 1);
        const char *run = log ? strstr(log, "running:") : NULL, *join = log ? strstr(log, w) : NULL;
        ASSERT(run && join && join > run);
        free(log);
        char *wl = test_read_file(r.wlog[h], &sl);
        const char *rel = wl ? strstr(wl, "released after ") : NULL;
        ASSERT(rel && atoi(rel + 15) >= 1);
        free(wl);
        break;
    }
    }
}

TEST(netns_multi_host_faults)
{
    char why[1024] = "";
    if (geteuid() != 0) {
        printf("skipped: network namespaces need root and ip netns (not root)\n");
        return;
    }
    if (test_run("ip netns list", NULL) != 0) {
        printf("skipped: network namespaces need root and ip netns (no working ip command)\n");
        return;
    }
    /* RB_NETNS_FAULTS=0: no faults at all; =latency: the latency only,
     * without each scenario's own fault. Either should fail: the test's
     * check of itself. */
    const char *fe = getenv("RB_NETNS_FAULTS");
    int faults = !fe || !*fe ? 2 : !strcmp(fe, "latency") ? 1 : !strcmp(fe, "0") ? 0 : 2;
    nt_net_clean_stale();
    signal(SIGABRT, nt_on_fatal);
    signal(SIGALRM, nt_on_fatal);
    signal(SIGTERM, nt_on_fatal);
    if (nt_net_up(why, sizeof why) != 0) {
        nt_net_down();
        printf("skipped: network namespaces need root and ip netns (%s)\n", why);
        return;
    }
    const char *top = test_tmpdir();
    char token[4200], cmd[8192], *out = NULL;
    snprintf(token, sizeof token, "%s/token", top);
    FILE *f = fopen(token, "w");
    ASSERT(f && fputs("the multi-host test farm's shared secret\n", f) >= 0 && fclose(f) == 0);
    ASSERT(chmod(token, 0600) == 0);

    /* the truth: the same jobs baked on this machine alone, in a process
     * of their own while the farms bake (those mostly wait on the
     * network), so the scenarios compare with them once they are there */
    double t0 = nt_now();
    fflush(stdout);
    fflush(stderr);
    pid_t ref = fork();
    ASSERT(ref >= 0);
    if (ref == 0) {
        signal(SIGABRT, SIG_DFL);
        signal(SIGALRM, SIG_DFL);
        signal(SIGTERM, SIG_DFL);
        prctl(PR_SET_PDEATHSIG, SIGKILL);
        int ok = 1;
        for (int conv = 0; conv < 2 && ok; conv++) {
            snprintf(cmd, sizeof cmd, "%s bake %s -o %s/ref-%s %s%s --workers 1 --quiet", test_bin("radbake"),
                     test_path(NT_SCENE), top, conv ? "converged" : "100", NT_JOB, conv ? "" : " --max-iterations 100");
            int rc = test_run(cmd, &out);
            if (rc != 0)
                fprintf(stderr, "%s: %s\n", cmd, out);
            free(out);
            ok = rc == 0;
        }
        printf("netns: references baked in %.1f s\n", nt_now() - t0);
        char mark[4200];
        snprintf(mark, sizeof mark, "%s/ref-%s", top, ok ? "ok" : "failed");
        FILE *m = fopen(mark, "w");
        if (m)
            fclose(m);
        exit(ok ? 0 : 1);
    }
    nt_children[nt_nchildren++] = ref;
    if (faults < 2)
        printf("RB_NETNS_FAULTS=%s: %s; the fault assertions should fail\n", fe,
               faults ? "the latency only" : "the proxies only forward");

    /* the four farms at once: the partition's 20 s bound the whole */
    for (int i = 0; i < NT_NSCN; i++) {
        fflush(stdout);
        fflush(stderr);
        pid_t p = fork();
        ASSERT(p >= 0);
        if (p == 0) {
            signal(SIGABRT, SIG_DFL);
            signal(SIGALRM, SIG_DFL);
            signal(SIGTERM, SIG_DFL);
            prctl(PR_SET_PDEATHSIG, SIGKILL);
            nt_scenario(&nt_scns[i], i, top, token, faults);
            exit(0); /* not _exit: under ASan, the leak check runs here too */
        }
        nt_children[nt_nchildren++] = p;
    }
    int failed = 0, left = nt_nchildren;
    double deadline = nt_now() + 240;
    while (left > 0 && nt_now() < deadline) {
        int st;
        pid_t p = waitpid(-1, &st, WNOHANG);
        if (p <= 0) {
            nt_sleep_ms(100);
            continue;
        }
        for (int i = 0; i < nt_nchildren; i++)
            if (nt_children[i] == p) {
                nt_children[i] = -1;
                left--;
                if (!WIFEXITED(st) || WEXITSTATUS(st) != 0) {
                    if (i == 0)
                        fprintf(stderr, "netns: the reference bakes failed\n");
                    else
                        fprintf(stderr, "netns (%c) %s failed (RB_NETNS_KEEP=1 keeps its logs in /tmp/rbt-netns-logs/%c/)\n",
                                nt_scns[i - 1].key, nt_scns[i - 1].title, nt_scns[i - 1].key);
                    failed++;
                }
            }
    }
    for (int i = 0; i < nt_nchildren; i++)
        if (nt_children[i] > 0) {
            fprintf(stderr, "netns: %s did not end in time\n", i == 0 ? "the reference bakes" : nt_scns[i - 1].title);
            kill(nt_children[i], SIGKILL);
            waitpid(nt_children[i], NULL, 0);
            nt_children[i] = -1;
            failed++;
        }
    printf("netns: %.1f s in all\n", nt_now() - t0);
    if (getenv("RB_NETNS_KEEP")) { /* the logs, for a look after the runner removed its tmpdir */
        snprintf(cmd, sizeof cmd, "rm -rf /tmp/rbt-netns-logs && cp -r %s /tmp/rbt-netns-logs", top);
        test_run(cmd, NULL);
    }
    nt_net_down();
    signal(SIGABRT, SIG_DFL);
    signal(SIGALRM, SIG_DFL);
    signal(SIGTERM, SIG_DFL);
    ASSERT_EQ(failed, 0);
}
