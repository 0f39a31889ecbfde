/* Linux platform layer of the reference ECU: SocketCAN raw socket, CLOCK_MONOTONIC, signals.
 *
 *   ahs2_ecu --bus vcan0 --strategy ecms [--deadline-ms 10] [--idle-exit-s 0]
 *            [--step-clock-ms 100] [--xcp]
 *
 * Everything the bench protocol needs is in the portable node (ahs2_node.c); this file only
 * moves frames between the socket and the node, gives it the time, and reports the
 * counters on exit in the same one-line JSON form as `python -m controller`.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <math.h>
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "ahs2_build_info.h"
#include "ahs2_core.h"
#include "ahs2_node.h"
#include "ahs2_xcp.h"

/* the XCP slave's state (about 31 kB: three calibration pages), served with --xcp */
static ahs2_xcp_t g_xcp;

static volatile sig_atomic_t g_stop = 0;

static void on_signal(int signum)
{
    (void)signum;
    g_stop = 1;
}

static uint64_t monotonic_ns(void *ctx)
{
    struct timespec ts;
    (void)ctx;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

static int usage(FILE *to, const char *prog)
{
    fprintf(to,
            "usage: %s --strategy rb|ecms|aecms|ecms-free [--bus vcan0|socketcan:IFACE]\n"
            "          [--deadline-ms MS] [--idle-exit-s S] [--step-clock-ms MS] [--xcp]\n"
            "AHS-II reference ECU (C firmware) on SocketCAN: answers each step's plant frames\n"
            "with CTRL_COMMAND and CTRL_DIAG, exits on BENCH_CONTROL shutdown or SIGTERM.\n"
            "--step-clock-ms: lock-step, judge data freshness on step time (step x MS)\n"
            "instead of the wall clock, as python -m controller --step-clock-ms.\n"
            "--xcp: serve XCP on CAN (XCP_CMD / XCP_RES of the DBC, docs/xcp.md).\n"
            "Built for DBC crc32 %08x, calibration crc32 %08x.\n",
            prog, AHS2_DBC_CRC32, ahs2_core_calibration_crc32());
    return 2;
}

static int open_can(const char *iface)
{
    struct sockaddr_can addr;
    struct ifreq ifr;
    int s = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (s < 0) {
        fprintf(stderr, "ahs2_ecu: cannot open CAN bus socketcan:%s: %s%s\n", iface,
                strerror(errno), (errno == EAFNOSUPPORT) ? " (no SocketCAN in this kernel: "
                "see docs/vcan.md)" : "");
        return -1;
    }
    memset(&ifr, 0, sizeof ifr);
    if (strlen(iface) >= sizeof ifr.ifr_name) {
        fprintf(stderr, "ahs2_ecu: interface name %s too long\n", iface);
        close(s);
        return -1;
    }
    strcpy(ifr.ifr_name, iface);
    if (ioctl(s, SIOCGIFINDEX, &ifr) < 0) {
        fprintf(stderr, "ahs2_ecu: no CAN interface %s: %s\n", iface, strerror(errno));
        close(s);
        return -1;
    }
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = ifr.ifr_ifindex;
    if (bind(s, (struct sockaddr *)&addr, sizeof addr) < 0) {
        fprintf(stderr, "ahs2_ecu: cannot bind to %s: %s\n", iface, strerror(errno));
        close(s);
        return -1;
    }
    return s;
}

static int send_frame(int s, const ahs2_frame_t *f)
{
    struct can_frame cf;
    memset(&cf, 0, sizeof cf);
    cf.can_id = f->id & CAN_SFF_MASK;
    cf.can_dlc = f->dlc;
    memcpy(cf.data, f->data, sizeof cf.data);
    return (write(s, &cf, sizeof cf) == (ssize_t)sizeof cf) ? 0 : -1;
}

/* The shortest %g that reads back as v (Python's repr for the usual values). */
static void print_double(double v)
{
    char buf[32];
    if (!isfinite(v)) { /* as Python's json.dumps, which json.loads reads back */
        fputs(isnan(v) ? "NaN" : (v > 0.0 ? "Infinity" : "-Infinity"), stderr);
        return;
    }
    for (int prec = 15; prec <= 17; prec++) {
        snprintf(buf, sizeof buf, "%.*g", prec, v);
        if (strtod(buf, NULL) == v) {
            break;
        }
    }
    fputs(buf, stderr);
}

/* "xcp": the calibration changes and counts, the keys of controller/xcp/endpoint.py */
static void print_xcp(const ahs2_xcp_t *x)
{
    fprintf(stderr, ", \"xcp\": {\"calibration_changes\": [");
    for (uint32_t k = 0u; k < x->n_changes; k++) {
        const ahs2_xcp_change_t *c = &x->changes[k];
        const ahs2_xcp_item_t *it = &ahs2_xcp_items[c->item];
        fprintf(stderr, "%s{\"step\": %lld, \"characteristic\": \"%s", k ? ", " : "",
                (long long)c->step, it->name);
        if (it->cols != 0u) {
            fprintf(stderr, "[%u][%u]", c->element / it->cols, c->element % it->cols);
        } else if (it->count > 1u) {
            fprintf(stderr, "[%u]", c->element);
        }
        fprintf(stderr, "\", \"old\": ");
        print_double(c->old_value);
        fprintf(stderr, ", \"new\": ");
        print_double(c->new_value);
        fprintf(stderr, "%s}", c->rejected ? ", \"rejected\": \"refused by the C slave (a grid "
                "size, a value that is not finite or an unknown enum index on the page)\"" : "");
    }
    fprintf(stderr, "], \"changes_not_kept\": %u, \"commands\": %u, \"daq_steps\": %u, "
            "\"dtos\": %u, \"calibration_hash\": \"%08x\"}", x->changes_dropped, x->commands,
            x->daq_steps, x->dtos, x->active_crc);
}

static void print_counters(const ahs2_node_t *n, const char *strategy)
{
    fprintf(stderr,
            "controller: counters {\"bench_rx_errors\": {%s}, \"fallback_entries\": %u, "
            "\"fallback_steps\": %u, \"old_demands\": %u, \"overruns\": %u, "
            "\"refused_starts\": %u, \"rx\": {",
            n->bench_rx_errors ? "\"DecodeError\": 1" : "", n->fallback_entries,
            n->fallback_steps, n->old_demands, n->overruns, n->refused_starts);
    for (uint32_t i = 0u; i < AHS2_N_STATE_MSGS; i++) {
        const ahs2_rx_counters_t *c = &n->rx[i].n;
        fprintf(stderr,
                "\"%s\": {\"crc_errors\": %u, \"format_errors\": %u, \"initial\": %u, "
                "\"lost\": %u, \"ok\": %u, \"range_errors\": %u, \"received\": %u, "
                "\"repeated\": %u, \"some_lost\": %u, \"timeouts\": %u, "
                "\"wrong_sequence\": %u}, ",
                ahs2_node_message_name(i), c->crc_errors, c->format_errors, c->initial, c->lost,
                c->ok, c->range_errors, c->received, c->repeated, c->some_lost, c->timeouts,
                c->wrong_sequence);
    }
    fprintf(stderr, "\"_bus\": {\"ignored\": %u, \"unknown\": %u}}, \"stale_steps\": %u, "
            "\"steps\": %u", n->ignored_frames, n->unknown_frames, n->stale_steps, n->steps);
    if (n->xcp != NULL) {
        print_xcp((const ahs2_xcp_t *)n->xcp);
    }
    fprintf(stderr, "}\n");
    fprintf(stderr, "controller: %s (C firmware) stopped after %u steps, %u overruns, "
            "%u safe-fallback steps\n", strategy, n->steps, n->overruns, n->fallback_steps);
}

typedef struct {
    const char *bus;
    const char *strategy;
    double deadline_ms, idle_exit_s, step_clock_ms;
    bool xcp;
} options_t;

/* The command line into *o: 0, or the exit code (1 after --help, 2 for bad options). */
static int parse_options(int argc, char **argv, options_t *o)
{
    o->bus = "vcan0";
    o->strategy = NULL;
    o->deadline_ms = 10.0;
    o->idle_exit_s = 0.0;
    o->step_clock_ms = 0.0;
    o->xcp = false;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = (i + 1 < argc) ? argv[i + 1] : NULL;
        if (strcmp(a, "--help") == 0 || strcmp(a, "-h") == 0) {
            usage(stdout, argv[0]);
            return 1;
        }
        if (strcmp(a, "--xcp") == 0) {
            o->xcp = true;
            continue;
        }
        if (v == NULL) {
            fprintf(stderr, "ahs2_ecu: %s needs a value\n", a);
            return usage(stderr, argv[0]);
        }
        if (strcmp(a, "--bus") == 0) {
            o->bus = v;
        } else if (strcmp(a, "--strategy") == 0) {
            o->strategy = v;
        } else if (strcmp(a, "--deadline-ms") == 0) {
            o->deadline_ms = atof(v);
        } else if (strcmp(a, "--idle-exit-s") == 0) {
            o->idle_exit_s = atof(v);
        } else if (strcmp(a, "--step-clock-ms") == 0) {
            o->step_clock_ms = atof(v);
        } else {
            fprintf(stderr, "ahs2_ecu: unknown option %s\n", a);
            return usage(stderr, argv[0]);
        }
        i++;
    }
    if (o->strategy == NULL || ahs2_strategy_id(o->strategy) == 0) {
        fprintf(stderr, "ahs2_ecu: --strategy rb|ecms|aecms|ecms-free is required\n");
        return usage(stderr, argv[0]);
    }
    if (!(o->deadline_ms > 0.0) || o->idle_exit_s < 0.0 || !(o->step_clock_ms >= 0.0)) {
        fprintf(stderr, "ahs2_ecu: --deadline-ms must be > 0, --idle-exit-s and "
                "--step-clock-ms >= 0\n");
        return 2;
    }
    if (strncmp(o->bus, "socketcan:", 10) == 0) {
        o->bus += 10;
    } else if (strchr(o->bus, ':') != NULL) {
        fprintf(stderr, "ahs2_ecu: --bus %s: only SocketCAN (vcan0, socketcan:IFACE)\n", o->bus);
        return 2;
    }
    return 0;
}

/* Sends n frames; 0, or 2 after naming the CAN error (the rest are not sent). */
static int send_all(int s, const ahs2_frame_t *frames, uint32_t n, const char *bus)
{
    for (uint32_t k = 0u; k < n; k++) {
        if (send_frame(s, &frames[k]) != 0) {
            fprintf(stderr, "ahs2_ecu: CAN error on %s: %s\n", bus, strerror(errno));
            return 2;
        }
    }
    return 0;
}

static void frame_from_can(const struct can_frame *cf, ahs2_frame_t *in)
{
    memset(in, 0, sizeof *in);
    in->id = cf->can_id & CAN_EFF_MASK;
    in->flags = (uint8_t)(((cf->can_id & CAN_EFF_FLAG) ? AHS2_FRAME_EXTENDED : 0u)
                          | ((cf->can_id & CAN_RTR_FLAG) ? AHS2_FRAME_REMOTE : 0u)
                          | ((cf->can_id & CAN_ERR_FLAG) ? AHS2_FRAME_ERROR : 0u));
    in->dlc = cf->can_dlc;
    memcpy(in->data, cf->data, sizeof in->data);
}

int main(int argc, char **argv)
{
    options_t o;
    int s, code = parse_options(argc, argv, &o);
    ahs2_node_t node;
    ahs2_frame_t out[AHS2_NODE_MAX_OUT];
    struct sigaction sa;
    uint64_t last_rx;
    const char *bus;

    if (code != 0) {
        return code == 1 ? 0 : code;
    }
    bus = o.bus;
    ahs2_node_init(&node, ahs2_strategy_id(o.strategy), AHS2_DBC_CRC32,
                   ahs2_core_calibration_crc32(), (uint64_t)(o.deadline_ms * 1e6), monotonic_ns,
                   NULL);
    ahs2_node_set_step_clock(&node, (uint64_t)(o.step_clock_ms * 1e6 + 0.5));
    if (o.xcp) {
        ahs2_xcp_init(&g_xcp, "AHS2 C firmware");
        ahs2_node_attach_xcp(&node, &g_xcp);
    }
    s = open_can(bus);
    if (s < 0) {
        return 2;
    }
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);

    ahs2_node_hello(&node, &out[0]);
    if (send_all(s, out, 1u, bus) != 0) {
        close(s);
        return 2;
    }
    last_rx = monotonic_ns(NULL);
    while (!g_stop) {
        struct pollfd pfd = {s, POLLIN, 0};
        struct can_frame cf;
        ahs2_frame_t in;
        uint32_t n_out;
        uint64_t now;
        ahs2_node_event_t ev;
        int r = poll(&pfd, 1, 200);
        if (r < 0) {
            if (errno == EINTR) {
                continue;
            }
            fprintf(stderr, "ahs2_ecu: poll on %s: %s\n", bus, strerror(errno));
            code = 2;
            break;
        }
        now = monotonic_ns(NULL);
        if (r == 0) {
            if (o.idle_exit_s > 0.0 && (double)(now - last_rx) > o.idle_exit_s * 1e9) {
                fprintf(stderr, "controller: no frame for %.1f s on socketcan:%s, exiting\n",
                        o.idle_exit_s, bus);
                code = 3;
                break;
            }
            continue;
        }
        if (read(s, &cf, sizeof cf) != (ssize_t)sizeof cf) {
            continue;
        }
        last_rx = now;
        frame_from_can(&cf, &in);
        ev = ahs2_node_on_frame(&node, &in, now, out, &n_out);
        if (send_all(s, out, n_out, bus) != 0) {
            code = 2;
            g_stop = 1;
        }
        if (n_out > 0u && !g_stop) { /* the step event's DTOs, after the step's frames */
            ahs2_frame_t dto[AHS2_XCP_MAX_ODT];
            uint32_t n_dto = ahs2_node_xcp_poll(&node, dto, AHS2_XCP_MAX_ODT);
            if (send_all(s, dto, n_dto, bus) != 0) {
                code = 2;
                g_stop = 1;
            }
        }
        if (ev == AHS2_NODE_SHUTDOWN) {
            break;
        }
        if (ev == AHS2_NODE_DBC_MISMATCH) { /* refused, answered, still up: as node.py */
            fprintf(stderr, "controller: bench DBC hash != controller DBC hash %08x: session "
                    "refused, both sides must load the same DBC file\n", AHS2_DBC_CRC32);
        }
        if (ev == AHS2_NODE_VERSION_MISMATCH) {
            fprintf(stderr, "controller: bench protocol version != %u: session refused\n",
                    AHS2_PROTOCOL_VERSION);
        }
    }
    close(s);
    print_counters(&node, o.strategy);
    return code;
}
