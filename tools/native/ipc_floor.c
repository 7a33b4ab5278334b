/* The lockstep ping-pong of `fswemu bench --only ipc` without an interpreter: plant -> relay -> fsw ->
 * relay -> plant, three processes on one CPU, one SOCK_SEQPACKET socket pair per link as the hub uses.
 * The relay forwards and does nothing else, so this is what the kernel and the VM cost a tick.
 *
 *   ipc_floor TICKS UP_BYTES DOWN_BYTES CPU   ->   {"ticks_per_s": ..., "us_per_tick": ...} on stdout
 *
 * Every process ends by itself: each sees the end of its input when the one before it has gone,
 * and an alarm bounds all three should anything hang. */
#define _GNU_SOURCE
#include <poll.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

enum { MAX_PACKET = 4096, BOUND_S = 120 };

static void pin(int cpu) {
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(cpu, &set);
    if (sched_setaffinity(0, sizeof set, &set) != 0) perror("ipc_floor: sched_setaffinity");
}

static double now_s(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static void relay(int plant, int fsw) {
    char buf[MAX_PACKET];
    struct pollfd p[2] = {{plant, POLLIN, 0}, {fsw, POLLIN, 0}};
    for (;;) {
        if (poll(p, 2, -1) < 0) _exit(1);
        for (int i = 0; i < 2; i++) {
            if (!(p[i].revents & (POLLIN | POLLHUP))) continue;
            ssize_t n = read(p[i].fd, buf, sizeof buf);
            if (n <= 0) _exit(0);
            if (write(p[1 - i].fd, buf, (size_t)n) != n) _exit(1);
        }
    }
}

static void fsw(int hub, size_t down) {
    char buf[MAX_PACKET];
    memset(buf, 2, sizeof buf);
    for (;;) {
        ssize_t n = read(hub, buf, sizeof buf);
        if (n <= 0) _exit(0);
        if (write(hub, buf, down) != (ssize_t)down) _exit(1);
    }
}

int main(int argc, char **argv) {
    if (argc != 5) {
        fprintf(stderr, "usage: ipc_floor TICKS UP_BYTES DOWN_BYTES CPU\n");
        return 2;
    }
    long ticks = atol(argv[1]);
    size_t up = (size_t)atol(argv[2]), down = (size_t)atol(argv[3]);
    int cpu = atoi(argv[4]);
    if (ticks <= 0 || up == 0 || down == 0 || up > MAX_PACKET || down > MAX_PACKET) {
        fprintf(stderr, "ipc_floor: TICKS > 0 and 0 < bytes <= %d\n", MAX_PACKET);
        return 2;
    }
    int ph[2], hf[2];  /* plant-hub and hub-fsw links */
    if (socketpair(AF_UNIX, SOCK_SEQPACKET, 0, ph) != 0 || socketpair(AF_UNIX, SOCK_SEQPACKET, 0, hf) != 0) {
        perror("ipc_floor: socketpair");
        return 1;
    }
    pin(cpu);
    alarm(BOUND_S);  /* inherited by both children */
    if (fork() == 0) {
        close(ph[0]);
        close(hf[1]);
        relay(ph[1], hf[0]);
    }
    if (fork() == 0) {
        close(ph[0]);
        close(ph[1]);
        close(hf[0]);
        fsw(hf[1], down);
    }
    close(ph[1]);
    close(hf[0]);
    close(hf[1]);
    char buf[MAX_PACKET];
    memset(buf, 1, sizeof buf);
    double t0 = now_s();
    for (long k = 0; k < ticks; k++) {
        if (write(ph[0], buf, up) != (ssize_t)up || read(ph[0], buf, sizeof buf) != (ssize_t)down) {
            fprintf(stderr, "ipc_floor: tick %ld: the chain broke\n", k);
            return 1;
        }
    }
    double dt = now_s() - t0;
    close(ph[0]);  /* the relay sees the end, then the fsw */
    int status, bad = 0;
    while (wait(&status) > 0) bad |= !WIFEXITED(status) || WEXITSTATUS(status) != 0;
    if (bad) {
        fprintf(stderr, "ipc_floor: a child failed\n");
        return 1;
    }
    printf("{\"ticks_per_s\": %.1f, \"us_per_tick\": %.3f}\n", (double)ticks / dt, 1e6 * dt / (double)ticks);
    return 0;
}
