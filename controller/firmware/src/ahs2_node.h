/* The ECU's bench protocol, portable (no OS): receive, check, decide, send.
 *
 * Mirrors controller/node.py, carstate.py and carcontroller.py with dbc/tracker.py's
 * receive rules: E2E Profile 2 CRC and counter per plant message, DBC range checks, the
 * step's state frames matched to its PLANT_DEMAND by the E2E counter, a message's last
 * valid data held for at most AHS2_HOLD_STEPS steps (and (HOLD_STEPS + 0.5) cycle times),
 * then the safe strategy (engine off, mode 1) until every message is fresh again.
 * BENCH_CONTROL start is answered with CTRL_HELLO echoing its session nonce and begins a
 * session (fresh receive state and strategy memory); a start with another DBC hash or
 * protocol version is answered too (strategy id 0) but refused (plant frames ignored until
 * a good start), as an ECU stays up; after a shutdown
 * plant frames are ignored until the next start (the Linux binary then exits).
 *
 * Freshness is judged on the platform's clock (now_ns), or, in lock-step where the bench
 * pauses between steps as it likes, on step time (ahs2_node_set_step_clock: node.py's
 * step_clock_s, the step a frame belongs to x the control period).
 *
 * The platform passes every received frame with its arrival time and a clock for the
 * execution time (CTRL_DIAG ExecTime: check + decide + encode, measured here).
 */
#ifndef AHS2_NODE_H
#define AHS2_NODE_H

#include <stdbool.h>
#include <stdint.h>

#include "ahs2_core.h"
#include "ahs2_e2e.h"

#define AHS2_HOLD_STEPS (3)
#define AHS2_PROTOCOL_VERSION (2u) /* BENCH_CONTROL.BenchProtocolVersion this node speaks */
#define AHS2_N_STATE_MSGS (4) /* BATTERY, POWERTRAIN, MG, then DEMAND */
#define AHS2_NODE_MAX_OUT (2u)
#define AHS2_NODE_N_REASONS (16u) /* > the largest enum ahs2_reason */
#define AHS2_NODE_N_RX_COUNTS (11u) /* the counters of ahs2_rx_counters_t */

#define AHS2_FRAME_EXTENDED (0x01u)
#define AHS2_FRAME_REMOTE (0x02u)
#define AHS2_FRAME_ERROR (0x04u)
#define AHS2_FRAME_FD (0x08u)

#define AHS2_FAULT_PLANT_STALE (0x01u)
#define AHS2_FAULT_CRC_ERRORS (0x02u)
#define AHS2_FAULT_COUNTER_ERRORS (0x04u)
#define AHS2_FAULT_FALLBACK (0x08u)

typedef struct {
    uint32_t id;
    uint8_t dlc;
    uint8_t flags; /* AHS2_FRAME_* */
    uint8_t data[8];
} ahs2_frame_t;

typedef enum {
    AHS2_NODE_CONTINUE = 0,
    AHS2_NODE_SHUTDOWN,     /* BENCH_CONTROL shutdown received: the session is over */
    AHS2_NODE_DBC_MISMATCH, /* BENCH_CONTROL start with another DBC hash: session refused */
    AHS2_NODE_VERSION_MISMATCH /* start with another BenchProtocolVersion: session refused */
} ahs2_node_event_t;

/* Per-message receive counters (dbc/tracker.py COUNTER_KEYS). */
typedef struct {
    uint32_t received, ok, initial, some_lost, lost, crc_errors, repeated, wrong_sequence,
        format_errors, range_errors, timeouts;
} ahs2_rx_counters_t;

typedef struct {
    ahs2_e2e_receiver_t e2e;
    ahs2_rx_counters_t n;
    uint64_t last_rx_ns;
    bool has_rx;
    bool stale_latched;
} ahs2_tracker_t;

/* The data of one accepted state frame (the fields the strategy reads). */
typedef struct {
    uint8_t counter;
    bool valid;
    double v[3];
    int32_t i[2];
} ahs2_state_frame_t;

typedef struct {
    int32_t strategy;          /* AHS2_STRATEGY_RB / _ECMS / _AECMS */
    uint32_t dbc_crc32;
    uint32_t calibration_crc32;
    uint64_t deadline_ns;
    uint64_t timeout_ns;       /* (HOLD_STEPS + 0.5) cycle times */
    uint64_t (*clock_ns)(void *ctx);
    void *clock_ctx;
    uint64_t step_clock_ns;    /* 0: freshness on now_ns; else on step time x this */
    int64_t clock_step;        /* latest step seen on a PLANT_DEMAND (before E2E checks) */

    ahs2_tracker_t rx[AHS2_N_STATE_MSGS];
    ahs2_state_frame_t latest[AHS2_N_STATE_MSGS - 1];
    ahs2_state_frame_t fresh[AHS2_N_STATE_MSGS - 1];
    int64_t data_step[AHS2_N_STATE_MSGS - 1];
    int64_t last_step;
    bool has_last_step;
    ahs2_memory_t memory;
    bool in_fallback;
    bool refused;              /* the last start named another DBC or version: no session */
    bool shutdown_requested;   /* the session is over until the next start */
    uint8_t tx_counter[3];     /* CTRL_HELLO, CTRL_COMMAND, CTRL_DIAG */

    uint32_t steps, overruns, stale_steps, fallback_steps, fallback_entries, old_demands;
    uint32_t bench_rx_errors, unknown_frames, ignored_frames, refused_starts;
    uint32_t last_exec_us;

    /* XCP (ahs2_xcp.h), NULL without: served between steps, its calibration page committed
     * at each PLANT_DEMAND, the step's internals measured after the step's frames */
    void *xcp;
    bool xcp_step;             /* a step's internals wait for ahs2_node_xcp_poll */
    int64_t xcp_step_index;
    int32_t xcp_strategy;
    ahs2_inputs_t xcp_in;
    ahs2_decision_t xcp_decision;

    /* steps decided per enum ahs2_reason (not counting the safe strategy's): the run's
     * drivability overrides, as node.py's NodeStats.drivability_overrides */
    uint32_t reason_steps[AHS2_NODE_N_REASONS];
} ahs2_node_t;

void ahs2_node_init(ahs2_node_t *node, int32_t strategy, uint32_t dbc_crc32,
                    uint32_t calibration_crc32, uint64_t deadline_ns,
                    uint64_t (*clock_ns)(void *ctx), void *clock_ctx);
/* clock_ns NULL: no execution timing (ExecTime 0), for reproducible tests. */

/* Lock-step: judge freshness on step time, (step) x step_clock_ns, instead of the now_ns
 * the platform passes (0: back to now_ns). */
void ahs2_node_set_step_clock(ahs2_node_t *node, uint64_t step_clock_ns);

/* The start-up CTRL_HELLO (nonce 0: it answers no start); answers to a start come out of
 * ahs2_node_on_frame. */
void ahs2_node_hello(ahs2_node_t *node, ahs2_frame_t *out);

/* Handle one received frame; writes up to AHS2_NODE_MAX_OUT answers into out and their
 * count into *n_out. */
ahs2_node_event_t ahs2_node_on_frame(ahs2_node_t *node, const ahs2_frame_t *in,
                                     uint64_t now_ns, ahs2_frame_t *out, uint32_t *n_out);

/* ahs2_node_on_frame for in[0..n_in-1] in order, all at now_ns: their answers into
 * out[0..max_out-1] (answers beyond max_out are dropped and counted in the return value
 * minus max_out: the caller sizes out), the first event other than CONTINUE into *event
 * (CONTINUE if none). One call for a step's frames: what a host pays per call is paid once. */
uint32_t ahs2_node_on_frames(ahs2_node_t *node, const ahs2_frame_t *in, uint32_t n_in,
                             uint64_t now_ns, ahs2_frame_t *out, uint32_t max_out,
                             ahs2_node_event_t *event);

/* Serve XCP from *xcp (an ahs2_xcp_t the caller owns and initialised with ahs2_xcp_init);
 * NULL: no XCP (XCP_CMD frames are then not ours). */
void ahs2_node_attach_xcp(ahs2_node_t *node, void *xcp);

/* After the frames of ahs2_node_on_frame went out: the XCP step event's DAQ DTOs (XCP_RES
 * frames) into out[0..max-1], their count; 0 when no step waits or no master is connected. */
uint32_t ahs2_node_xcp_poll(ahs2_node_t *node, ahs2_frame_t *out, uint32_t max);

/* The run's counts for a foreign caller: steps, overruns, stale_steps, fallback_steps,
 * fallback_entries, old_demands, refused_starts, bench_rx_errors. */
void ahs2_node_counts(const ahs2_node_t *node, uint32_t out[8]);

/* The receive counters of state message i (0..AHS2_N_STATE_MSGS-1, ahs2_node_message_name)
 * in ahs2_rx_counters_t's order (dbc/tracker.py COUNTER_KEYS), this session's. */
void ahs2_node_rx_counts(const ahs2_node_t *node, uint32_t i,
                         uint32_t out[AHS2_NODE_N_RX_COUNTS]);

/* Steps decided per enum ahs2_reason, out[0..n-1] (n at most AHS2_NODE_N_REASONS). */
void ahs2_node_reason_steps(const ahs2_node_t *node, uint32_t *out, uint32_t n);

/* sizeof(ahs2_node_t), for a foreign caller that allocates the node (ctypes). */
uint32_t ahs2_node_size(void);

/* Name of monitored message i (for reports). */
const char *ahs2_node_message_name(uint32_t i);

#endif /* AHS2_NODE_H */
