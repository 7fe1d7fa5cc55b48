/* Core-to-core round trip: threads pinned to CPUs 0 and 1 hand one cache
 * line back and forth; prints ns per round trip. On the 2-vCPU VM of
 * BENCHMARKS.md (session 14) it reads ≈ 80–120 ns or ≈ 350–400 ns,
 * switching every few seconds as the host moves the vCPUs between near
 * and distant cores, and the 2-thread step of the 10⁴-body tree follows it
 * (≈ 1.9× or ≈ 1.5× one thread).
 *
 *   cc -O2 -pthread -o /tmp/core_round_trip benches/probes/core_round_trip.c
 *   /tmp/core_round_trip
 */
#define _GNU_SOURCE
#include <pthread.h>
#include <sched.h>
#include <stdatomic.h>
#include <stdio.h>
#include <time.h>

#define ROUNDS 200000

static _Atomic long line __attribute__((aligned(64)));

static void pin(int cpu)
{
    cpu_set_t s;
    CPU_ZERO(&s);
    CPU_SET(cpu, &s);
    pthread_setaffinity_np(pthread_self(), sizeof s, &s);
}

/* CPU 1: answer each odd value with the next even one. */
static void *answer(void *unused)
{
    (void)unused;
    pin(1);
    for (long i = 0; i < ROUNDS; i++) {
        while (atomic_load_explicit(&line, memory_order_acquire) != 2 * i + 1)
            ;
        atomic_store_explicit(&line, 2 * i + 2, memory_order_release);
    }
    return 0;
}

int main(void)
{
    pthread_t t;
    struct timespec a, b;
    pin(0);
    pthread_create(&t, 0, answer, 0);
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (long i = 0; i < ROUNDS; i++) {
        atomic_store_explicit(&line, 2 * i + 1, memory_order_release);
        while (atomic_load_explicit(&line, memory_order_acquire) != 2 * i + 2)
            ;
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    pthread_join(t, 0);
    printf("%.0f ns per round trip\n",
           ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / ROUNDS);
    return 0;
}
