/* Host tool (not firmware): time ahs2_decide() on recorded steps.
 *
 *   bench_decide FILE STRATEGY REPEATS > ns.txt
 *
 * FILE holds records of (ahs2_inputs_t, ahs2_memory_t) as the machine lays them out
 * (written by benchmarks/bench_firmware.py through ctypes). Each call is timed with
 * CLOCK_MONOTONIC and printed in ns, one per line.
 */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "ahs2_core.h"

typedef struct {
    ahs2_inputs_t in;
    ahs2_memory_t mem;
} record_t;

static long long now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long long)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

int main(int argc, char **argv)
{
    FILE *f;
    long size;
    size_t n;
    record_t *rec;
    int strategy, repeats;
    if (argc != 4) {
        fprintf(stderr, "usage: %s FILE rb|ecms|aecms|ecms-free REPEATS\n", argv[0]);
        return 2;
    }
    strategy = ahs2_strategy_id(argv[2]);
    if (strategy == 0) {
        fprintf(stderr, "bench_decide: unknown strategy %s\n", argv[2]);
        return 2;
    }
    repeats = atoi(argv[3]);
    f = fopen(argv[1], "rb");
    if (f == NULL || fseek(f, 0, SEEK_END) != 0 || (size = ftell(f)) <= 0) {
        fprintf(stderr, "bench_decide: cannot read %s\n", argv[1]);
        return 2;
    }
    rewind(f);
    n = (size_t)size / sizeof(record_t);
    rec = malloc(n * sizeof(record_t));
    if (rec == NULL || fread(rec, sizeof(record_t), n, f) != n) {
        fprintf(stderr, "bench_decide: short read of %s\n", argv[1]);
        return 2;
    }
    fclose(f);
    for (int r = 0; r < repeats; r++) {
        for (size_t i = 0; i < n; i++) {
            ahs2_decision_t d;
            ahs2_memory_t m;
            long long t0 = now_ns();
            ahs2_decide(&rec[i].in, &rec[i].mem, strategy, &d, &m);
            long long t1 = now_ns();
            printf("%lld\n", t1 - t0);
        }
    }
    free(rec);
    return 0;
}
