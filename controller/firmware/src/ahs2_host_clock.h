/* A clock for a host that runs the node in its own process (controller/firmware/host.py,
 * the runner's offline C node): the Linux ECU's, so ExecTime means the same in both. Not
 * part of the portable firmware (the ECU binary links platform_linux.c's). */
#ifndef AHS2_HOST_CLOCK_H
#define AHS2_HOST_CLOCK_H

#include <stdint.h>

/* CLOCK_MONOTONIC in ns; ctx unused (the signature of ahs2_node_init's clock_ns). */
uint64_t ahs2_host_clock_ns(void *ctx);

#endif /* AHS2_HOST_CLOCK_H */
