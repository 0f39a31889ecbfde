#define _POSIX_C_SOURCE 199309L
#include "ahs2_host_clock.h"

#include <time.h>

uint64_t ahs2_host_clock_ns(void *ctx)
{
    struct timespec ts;
    (void)ctx;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}
