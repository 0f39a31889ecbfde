/* The ECU's bench protocol: see ahs2_node.h. Portable: no OS, no allocation. */
#include "ahs2_node.h"

#include <string.h>

#include "ahs2_bench.h"
#include "ahs2_xcp.h"

#define STEP_MODULO (65536)
#define I_BATTERY (0u)
#define I_POWERTRAIN (1u)
#define I_MG (2u)
#define I_DEMAND (3u)
#define TX_HELLO (0u)
#define TX_COMMAND (1u)
#define TX_DIAG (2u)
#define STRATEGY_SAFE (3u)
#define STRATEGY_REFUSED (0u)

static const uint32_t MSG_IDS[AHS2_N_STATE_MSGS] = {
    AHS2_BENCH_PLANT_BATTERY_FRAME_ID, AHS2_BENCH_PLANT_POWERTRAIN_FRAME_ID,
    AHS2_BENCH_PLANT_MG_FRAME_ID, AHS2_BENCH_PLANT_DEMAND_FRAME_ID};
static const char *const MSG_NAMES[AHS2_N_STATE_MSGS] = {"PLANT_BATTERY", "PLANT_POWERTRAIN",
                                                         "PLANT_MG", "PLANT_DEMAND"};

uint32_t ahs2_node_size(void)
{
    return (uint32_t)sizeof(ahs2_node_t);
}

static uint64_t node_clock(const ahs2_node_t *node)
{
    return (node->clock_ns != NULL) ? node->clock_ns(node->clock_ctx) : 0u;
}

const char *ahs2_node_message_name(uint32_t i)
{
    return (i < AHS2_N_STATE_MSGS) ? MSG_NAMES[i] : "";
}

/* node._new_session: fresh receive state (trackers, the step's frames, the step clock) and
 * strategy memory, so a new session's step 0 is not an old demand of the last one. The
 * transmit counters and the run's counters go on. */
static void new_session(ahs2_node_t *node)
{
    memset(node->rx, 0, sizeof node->rx);
    for (uint32_t i = 0u; i < AHS2_N_STATE_MSGS; i++) {
        ahs2_e2e_receiver_reset(&node->rx[i].e2e);
    }
    memset(node->latest, 0, sizeof node->latest);
    memset(node->fresh, 0, sizeof node->fresh);
    memset(node->data_step, 0, sizeof node->data_step);
    node->last_step = 0;
    node->has_last_step = false;
    node->old_demands = 0u; /* CarState's: this session's */
    node->in_fallback = false;
    ahs2_memory_initial(&node->memory);
    node->clock_step = -1;
}

void ahs2_node_init(ahs2_node_t *node, int32_t strategy, uint32_t dbc_crc32,
                    uint32_t calibration_crc32, uint64_t deadline_ns,
                    uint64_t (*clock_ns)(void *ctx), void *clock_ctx)
{
    memset(node, 0, sizeof *node);
    node->strategy = strategy;
    node->dbc_crc32 = dbc_crc32;
    node->calibration_crc32 = calibration_crc32;
    node->deadline_ns = deadline_ns;
    /* controller/node.py: (HOLD_STEPS + 0.5) x the DBC cycle time (100 ms) */
    node->timeout_ns = (uint64_t)(AHS2_HOLD_STEPS * 2 + 1) * 50000000u;
    node->clock_ns = clock_ns;
    node->clock_ctx = clock_ctx;
    new_session(node);
}

void ahs2_node_set_step_clock(ahs2_node_t *node, uint64_t step_clock_ns)
{
    node->step_clock_ns = step_clock_ns;
}

/* ------------------------------------------------------------------ transmit */

static uint8_t next_counter(ahs2_node_t *node, uint32_t which)
{
    uint8_t c = node->tx_counter[which];
    node->tx_counter[which] = (uint8_t)((c + 1u) % AHS2_E2E_COUNTER_MODULO);
    return c;
}

static void finish(ahs2_frame_t *out, uint32_t id, uint8_t counter)
{
    out->id = id;
    out->dlc = AHS2_E2E_FRAME_LENGTH;
    out->flags = 0u;
    ahs2_e2e_protect(out->data, (uint16_t)id, counter);
}

/* The hello: nonce 0 at start-up (it answers no start), else the start's; strategy id 0
 * refuses the session (node.py's hello(nonce, refused=...)). */
static void hello_frame(ahs2_node_t *node, uint8_t nonce, bool refused, ahs2_frame_t *out)
{
    struct ahs2_bench_ctrl_hello_t m;
    uint8_t c = next_counter(node, TX_HELLO);
    memset(&m, 0, sizeof m);
    m.ctrl_hello_counter = c;
    m.hello_strategy_id = refused ? STRATEGY_REFUSED : (uint8_t)node->strategy;
    m.hello_xcp = node->xcp != NULL ? 1u : 0u; /* the tester's XCP cases key on it */
    m.hello_dbc_hash = node->dbc_crc32 & 0xFFFFFFu; /* the low 24 bits */
    m.hello_session_nonce = nonce;
    m.hello_calibration_hash = (uint16_t)(node->calibration_crc32 & 0xFFFFu);
    memset(out->data, 0, sizeof out->data);
    (void)ahs2_bench_ctrl_hello_pack(out->data, &m, sizeof out->data);
    finish(out, AHS2_BENCH_CTRL_HELLO_FRAME_ID, c);
}

void ahs2_node_hello(ahs2_node_t *node, ahs2_frame_t *out)
{
    hello_frame(node, 0u, false, out);
}

static void command_frame(ahs2_node_t *node, uint32_t step, const ahs2_decision_t *d,
                          ahs2_frame_t *out)
{
    struct ahs2_bench_ctrl_command_t m;
    uint8_t c = next_counter(node, TX_COMMAND);
    bool on = d->engine_on != 0u;
    memset(&m, 0, sizeof m);
    m.ctrl_command_counter = c;
    m.engine_on_req = on ? 1u : 0u;
    m.mode_req = (uint8_t)d->mode;
    m.cmd_step = (uint16_t)(step % STEP_MODULO);
    m.eng_speed_req = ahs2_bench_ctrl_command_eng_speed_req_encode(on ? d->engine_speed_rpm : 0.0);
    m.eng_torque_req =
        ahs2_bench_ctrl_command_eng_torque_req_encode(on ? d->engine_torque_nm : 0.0);
    memset(out->data, 0, sizeof out->data);
    (void)ahs2_bench_ctrl_command_pack(out->data, &m, sizeof out->data);
    finish(out, AHS2_BENCH_CTRL_COMMAND_FRAME_ID, c);
}

static void diag_frame(ahs2_node_t *node, uint32_t step, uint8_t strategy_id, uint64_t exec_us,
                       uint8_t flags, ahs2_frame_t *out)
{
    struct ahs2_bench_ctrl_diag_t m;
    uint8_t c = next_counter(node, TX_DIAG);
    memset(&m, 0, sizeof m);
    m.ctrl_diag_counter = c;
    m.strategy_id = strategy_id;
    m.diag_step = (uint16_t)(step % STEP_MODULO);
    m.exec_time = (uint16_t)((exec_us > 65535u) ? 65535u : exec_us);
    m.overrun_count = (uint8_t)((node->overruns > 255u) ? 255u : node->overruns);
    m.fault_flags = flags;
    memset(out->data, 0, sizeof out->data);
    (void)ahs2_bench_ctrl_diag_pack(out->data, &m, sizeof out->data);
    finish(out, AHS2_BENCH_CTRL_DIAG_FRAME_ID, c);
}

/* ------------------------------------------------------------------ receive (tracker.py) */

static bool is_fresh(const ahs2_node_t *node, const ahs2_tracker_t *tr, uint64_t now_ns)
{
    /* signed: on the step clock a frame may carry an earlier time than the last one */
    return tr->has_rx && (int64_t)(now_ns - tr->last_rx_ns) <= (int64_t)node->timeout_ns;
}

/* can_valid with its bookkeeping: count a silence once and resync the E2E receiver. */
static void notice_timeout(const ahs2_node_t *node, ahs2_tracker_t *tr, uint64_t now_ns)
{
    if (!is_fresh(node, tr, now_ns) && tr->has_rx && !tr->stale_latched) {
        tr->stale_latched = true;
        tr->n.timeouts++;
        ahs2_e2e_receiver_resync(&tr->e2e);
    }
}

typedef enum { FRAME_OK = 0, FRAME_FORMAT, FRAME_CRC, FRAME_RANGE } frame_check_t;

static frame_check_t check_shape_and_crc(const ahs2_frame_t *f)
{
    if ((f->flags & (AHS2_FRAME_REMOTE | AHS2_FRAME_ERROR | AHS2_FRAME_FD)) != 0u
        || f->dlc != AHS2_E2E_FRAME_LENGTH) {
        return FRAME_FORMAT;
    }
    return ahs2_e2e_crc_ok(f->data, (uint16_t)f->id) ? FRAME_OK : FRAME_CRC;
}

/* DBC range checks and physical values of one state frame (dbc/codec.py decode). */
static frame_check_t decode_state(uint32_t i, const uint8_t *data, ahs2_state_frame_t *out)
{
    memset(out, 0, sizeof *out);
    if (i == I_BATTERY) {
        struct ahs2_bench_plant_battery_t m;
        (void)ahs2_bench_plant_battery_unpack(&m, data, AHS2_E2E_FRAME_LENGTH);
        if (!ahs2_bench_plant_battery_soc_is_in_range(m.soc)
            || !ahs2_bench_plant_battery_batt_voltage_is_in_range(m.batt_voltage)
            || !ahs2_bench_plant_battery_batt_current_is_in_range(m.batt_current)) {
            return FRAME_RANGE;
        }
        out->v[0] = ahs2_bench_plant_battery_soc_decode(m.soc);
        out->v[1] = ahs2_bench_plant_battery_batt_voltage_decode(m.batt_voltage);
        out->v[2] = ahs2_bench_plant_battery_batt_current_decode(m.batt_current);
    } else if (i == I_POWERTRAIN) {
        struct ahs2_bench_plant_powertrain_t m;
        (void)ahs2_bench_plant_powertrain_unpack(&m, data, AHS2_E2E_FRAME_LENGTH);
        if (!ahs2_bench_plant_powertrain_engine_on_is_in_range(m.engine_on)
            || !ahs2_bench_plant_powertrain_mode_actual_is_in_range(m.mode_actual)
            || !ahs2_bench_plant_powertrain_trace_miss_is_in_range(m.trace_miss)
            || !ahs2_bench_plant_powertrain_eng_speed_is_in_range(m.eng_speed)
            || !ahs2_bench_plant_powertrain_veh_speed_is_in_range(m.veh_speed)
            || !ahs2_bench_plant_powertrain_eng_torque_is_in_range(m.eng_torque)) {
            return FRAME_RANGE;
        }
        out->v[0] = ahs2_bench_plant_powertrain_eng_speed_decode(m.eng_speed);
        out->v[1] = ahs2_bench_plant_powertrain_veh_speed_decode(m.veh_speed);
        out->i[0] = m.engine_on;
        out->i[1] = m.mode_actual;
    } else if (i == I_MG) {
        struct ahs2_bench_plant_mg_t m;
        (void)ahs2_bench_plant_mg_unpack(&m, data, AHS2_E2E_FRAME_LENGTH);
        if (!ahs2_bench_plant_mg_gear_actual_is_in_range(m.gear_actual)
            || !ahs2_bench_plant_mg_mg1_speed_is_in_range(m.mg1_speed)
            || !ahs2_bench_plant_mg_mg2_speed_is_in_range(m.mg2_speed)
            || !ahs2_bench_plant_mg_friction_brake_torque_is_in_range(m.friction_brake_torque)) {
            return FRAME_RANGE;
        }
        out->i[0] = m.gear_actual;
    } else {
        struct ahs2_bench_plant_demand_t m;
        (void)ahs2_bench_plant_demand_unpack(&m, data, AHS2_E2E_FRAME_LENGTH);
        if (!ahs2_bench_plant_demand_step_is_in_range(m.step)
            || !ahs2_bench_plant_demand_out_torque_req_is_in_range(m.out_torque_req)
            || !ahs2_bench_plant_demand_out_speed_is_in_range(m.out_speed)) {
            return FRAME_RANGE;
        }
        out->v[0] = ahs2_bench_plant_demand_out_torque_req_decode(m.out_torque_req);
        out->v[1] = ahs2_bench_plant_demand_out_speed_decode(m.out_speed);
        out->i[0] = m.step;
    }
    out->counter = (uint8_t)(data[1] & 0x0Fu);
    out->valid = true;
    return FRAME_OK;
}

/* RxMonitor.feed: the frame's data when it is usable, else false (counted). */
static bool feed(ahs2_node_t *node, uint32_t i, const ahs2_frame_t *f, uint64_t now_ns,
                 ahs2_state_frame_t *out)
{
    ahs2_tracker_t *tr = &node->rx[i];
    frame_check_t chk;
    ahs2_e2e_status_t st;
    notice_timeout(node, tr, now_ns); /* a silence ended by this frame is still a timeout */
    tr->n.received++;
    chk = check_shape_and_crc(f);
    if (chk == FRAME_OK) {
        chk = decode_state(i, f->data, out);
    }
    if (chk == FRAME_FORMAT) {
        tr->n.format_errors++;
        return false;
    }
    if (chk == FRAME_CRC) {
        tr->n.crc_errors++;
        return false;
    }
    if (chk == FRAME_RANGE) {
        tr->n.range_errors++;
        return false;
    }
    st = ahs2_e2e_check(&tr->e2e, out->counter, true);
    switch (st) {
    case AHS2_E2E_OK:
        tr->n.ok++;
        break;
    case AHS2_E2E_OK_SOME_LOST:
        tr->n.ok++;
        tr->n.some_lost++;
        tr->n.lost += tr->e2e.lost_data;
        break;
    case AHS2_E2E_INITIAL:
        tr->n.ok++;
        tr->n.initial++;
        break;
    case AHS2_E2E_REPEATED:
        tr->n.repeated++;
        return false;
    default:
        tr->n.wrong_sequence++;
        return false;
    }
    tr->last_rx_ns = now_ns;
    tr->has_rx = true;
    tr->stale_latched = false;
    return true;
}

/* ------------------------------------------------------------------ step (node.py) */

static void safe_memory(ahs2_memory_t *m)
{
    int32_t eng = (m->engine_on != 0u) ? 1 : m->engine_steps + 1;
    int32_t mode = (m->mode != 1) ? 1 : m->mode_steps + 1;
    m->engine_on = 0u;
    m->mode = 1;
    m->engine_speed_rpm = 0.0;
    m->engine_torque_nm = 0.0;
    m->engine_steps = (eng > AHS2_STEPS_SATURATED) ? AHS2_STEPS_SATURATED : eng;
    m->mode_steps = (mode > AHS2_STEPS_SATURATED) ? AHS2_STEPS_SATURATED : mode;
}

static uint8_t fault_flags(const ahs2_node_t *node, bool stale)
{
    uint32_t crc = 0u, seq = 0u;
    for (uint32_t i = 0u; i < AHS2_N_STATE_MSGS; i++) {
        const ahs2_rx_counters_t *n = &node->rx[i].n;
        crc += n->crc_errors;
        seq += n->repeated + n->wrong_sequence + n->lost;
    }
    return (uint8_t)((stale ? AHS2_FAULT_PLANT_STALE : 0u) | (crc ? AHS2_FAULT_CRC_ERRORS : 0u)
                     | (seq ? AHS2_FAULT_COUNTER_ERRORS : 0u)
                     | (node->in_fallback ? AHS2_FAULT_FALLBACK : 0u));
}

/* The strategy's inputs: the step's demand and the latest data of the other messages. */
static void step_inputs(const ahs2_node_t *node, const ahs2_state_frame_t *dem,
                        ahs2_inputs_t *in)
{
    memset(in, 0, sizeof *in);
    in->out_torque_req_nm = dem->v[0];
    in->out_speed_radps = dem->v[1];
    in->soc = node->latest[I_BATTERY].v[0];
    in->batt_voltage_v = node->latest[I_BATTERY].v[1];
    in->batt_current_a = node->latest[I_BATTERY].v[2];
    in->eng_speed_rpm = node->latest[I_POWERTRAIN].v[0];
    in->veh_speed_mps = node->latest[I_POWERTRAIN].v[1];
    in->engine_on = (uint8_t)(node->latest[I_POWERTRAIN].i[0] != 0);
    /* a fixed gear (GearActual 1..4) is mode 3..6, as controller/carstate.py */
    in->mode = (node->latest[I_MG].i[0] != 0) ? 2 + node->latest[I_MG].i[0]
                                               : node->latest[I_POWERTRAIN].i[1];
}

/* CarState.update for a usable PLANT_DEMAND, then decide and answer. */
static uint32_t on_demand(ahs2_node_t *node, const ahs2_state_frame_t *dem, uint64_t now_ns,
                          uint64_t t0, ahs2_frame_t *out)
{
    uint32_t raw_step = (uint32_t)dem->i[0];
    int64_t step;
    int64_t max_age = 0;
    bool stale = false, too_old;
    ahs2_inputs_t in;
    ahs2_decision_t d;
    uint64_t exec_ns;
    const struct ahs2_cal *cal = ahs2_core_reference_calibration();

    if (!node->has_last_step) {
        step = raw_step;
    } else {
        int64_t ahead = ((int64_t)raw_step - node->last_step) % STEP_MODULO;
        if (ahead < 0) {
            ahead += STEP_MODULO;
        }
        if (ahead == 0 || ahead > STEP_MODULO / 2) {
            node->old_demands++; /* a step already answered (duplicate / replay): ignore */
            return 0u;
        }
        step = node->last_step + ahead;
    }
    node->last_step = step;
    node->has_last_step = true;
    /* only this step's frames (same E2E counter) refresh the data */
    for (uint32_t i = 0u; i < AHS2_N_STATE_MSGS - 1u; i++) {
        if (node->fresh[i].valid && node->fresh[i].counter == dem->counter) {
            node->latest[i] = node->fresh[i];
            node->data_step[i] = step;
        }
        node->fresh[i].valid = false;
    }
    for (uint32_t i = 0u; i < AHS2_N_STATE_MSGS - 1u; i++) {
        int64_t age;
        if (!node->latest[i].valid) {
            return 0u;
        }
        age = step - node->data_step[i];
        stale = stale || age > 0;
        max_age = (age > max_age) ? age : max_age;
    }
    if (stale) {
        node->stale_steps++;
    }
    if (node->xcp != NULL) { /* the step boundary: a DOWNLOAD takes effect here */
        cal = ahs2_xcp_commit((ahs2_xcp_t *)node->xcp, step);
    }
    too_old = max_age > AHS2_HOLD_STEPS;
    for (uint32_t i = 0u; i < AHS2_N_STATE_MSGS - 1u; i++) {
        too_old = too_old || !is_fresh(node, &node->rx[i], now_ns);
    }
    step_inputs(node, dem, &in);
    if (too_old) {
        if (!node->in_fallback) {
            node->fallback_entries++;
        }
        node->in_fallback = true;
        node->fallback_steps++;
        memset(&d, 0, sizeof d);
        d.mode = 1;
        d.fallback = 1u;
        safe_memory(&node->memory);
    } else {
        node->in_fallback = false;
        (void)ahs2_decide_cal(cal, &in, &node->memory, node->strategy, &d, &node->memory);
        if (d.reason < AHS2_NODE_N_REASONS) {
            node->reason_steps[d.reason]++;
        }
    }
    command_frame(node, raw_step, &d, &out[0]);
    exec_ns = node_clock(node) - t0;
    node->steps++;
    if (exec_ns > node->deadline_ns) {
        node->overruns++;
    }
    node->last_exec_us = (uint32_t)(exec_ns / 1000u);
    diag_frame(node, raw_step, too_old ? STRATEGY_SAFE : (uint8_t)node->strategy,
               exec_ns / 1000u, fault_flags(node, stale), &out[1]);
    if (node->xcp != NULL) { /* references only: the work waits for ahs2_node_xcp_poll */
        node->xcp_step = true;
        node->xcp_step_index = step;
        node->xcp_strategy = too_old ? (int32_t)STRATEGY_SAFE : node->strategy;
        node->xcp_in = in;
        node->xcp_decision = d;
    }
    return 2u;
}

static ahs2_node_event_t on_bench_control(ahs2_node_t *node, const ahs2_frame_t *f,
                                          ahs2_frame_t *out, uint32_t *n_out)
{
    struct ahs2_bench_bench_control_t m;
    if (check_shape_and_crc(f) != FRAME_OK) {
        node->bench_rx_errors++;
        return AHS2_NODE_CONTINUE;
    }
    (void)ahs2_bench_bench_control_unpack(&m, f->data, AHS2_E2E_FRAME_LENGTH);
    if (!ahs2_bench_bench_control_bench_command_is_in_range(m.bench_command)) {
        node->bench_rx_errors++;
        return AHS2_NODE_CONTINUE;
    }
    if (m.bench_command == 2u) {
        node->shutdown_requested = true;
        return AHS2_NODE_SHUTDOWN;
    }
    if (m.bench_command == 1u) {
        /* any start ends the session that runs; a refused one leaves none */
        ahs2_node_event_t ev = AHS2_NODE_CONTINUE;
        node->shutdown_requested = false;
        if (m.bench_dbc_hash != node->dbc_crc32) {
            ev = AHS2_NODE_DBC_MISMATCH;
        } else if (m.bench_protocol_version != AHS2_PROTOCOL_VERSION) {
            ev = AHS2_NODE_VERSION_MISMATCH;
        }
        if (ev != AHS2_NODE_CONTINUE) {
            /* refuse the session but stay up; the hello names our DBC and the start's nonce */
            node->refused_starts++;
            node->refused = true;
        } else {
            node->refused = false;
            new_session(node);
        }
        hello_frame(node, m.bench_session_nonce, node->refused, &out[0]);
        *n_out = 1u;
        return ev;
    }
    return AHS2_NODE_CONTINUE;
}

static int64_t floor_mod(int64_t a, int64_t m)
{
    int64_t r = a % m;
    return (r < 0) ? r + m : r;
}

/* node._step_time: the step a plant frame belongs to, for the lock-step clock. A
 * PLANT_DEMAND names its step (read before any E2E check, only for the clock; a frame that
 * does not decode says nothing); the other state frames go before their step's demand, so
 * their E2E counter says how many steps after the last demand they are (1..7; anything
 * else counts as the next step). */
static int64_t step_time(ahs2_node_t *node, uint32_t i, const ahs2_frame_t *f)
{
    const int64_t last = node->clock_step;
    ahs2_state_frame_t d;
    int64_t ahead;
    frame_check_t chk = check_shape_and_crc(f);
    if (chk == FRAME_OK) {
        chk = decode_state(i, f->data, &d);
    }
    if (chk != FRAME_OK) {
        return last + 1;
    }
    if (i == I_DEMAND) {
        ahead = (last >= 0) ? floor_mod((int64_t)d.i[0] - last, STEP_MODULO) : d.i[0] + 1;
        if (0 < ahead && ahead < STEP_MODULO / 2) {
            node->clock_step = last + ahead;
        }
        return node->clock_step;
    }
    ahead = floor_mod((int64_t)d.counter - last, AHS2_E2E_COUNTER_MODULO);
    return (1 <= ahead && ahead <= 7) ? last + ahead : last + 1;
}

ahs2_node_event_t ahs2_node_on_frame(ahs2_node_t *node, const ahs2_frame_t *in,
                                     uint64_t now_ns, ahs2_frame_t *out, uint32_t *n_out)
{
    uint64_t t0 = node_clock(node);
    ahs2_state_frame_t data;
    *n_out = 0u;
    if ((in->flags & AHS2_FRAME_EXTENDED) != 0u) {
        return AHS2_NODE_CONTINUE; /* not a bench frame */
    }
    if (in->id == AHS2_BENCH_XCP_CMD_FRAME_ID) {
        if (node->xcp != NULL && ahs2_xcp_on_command((ahs2_xcp_t *)node->xcp, in->data, in->dlc,
                                                     out[0].data)) {
            out[0].id = AHS2_BENCH_XCP_RES_FRAME_ID;
            out[0].dlc = 8u;
            out[0].flags = 0u;
            *n_out = 1u;
        }
        return AHS2_NODE_CONTINUE; /* between steps: the node is single-threaded */
    }
    if (in->id == AHS2_BENCH_BENCH_CONTROL_FRAME_ID) {
        return on_bench_control(node, in, out, n_out);
    }
    for (uint32_t i = 0u; i < AHS2_N_STATE_MSGS; i++) {
        if (in->id != MSG_IDS[i]) {
            continue;
        }
        if (node->refused || node->shutdown_requested) {
            return AHS2_NODE_CONTINUE; /* no session: these frames are not ours to answer */
        }
        if (node->step_clock_ns != 0u) { /* two's complement: step -1 is a time before 0 */
            now_ns = (uint64_t)step_time(node, i, in) * node->step_clock_ns;
        }
        if (!feed(node, i, in, now_ns, &data)) {
            return AHS2_NODE_CONTINUE;
        }
        if (i == I_DEMAND) {
            *n_out = on_demand(node, &data, now_ns, t0, out);
        } else {
            node->fresh[i] = data;
        }
        return AHS2_NODE_CONTINUE;
    }
    return AHS2_NODE_CONTINUE; /* our own frames echoed back, or traffic that is not ours */
}

uint32_t ahs2_node_on_frames(ahs2_node_t *node, const ahs2_frame_t *in, uint32_t n_in,
                             uint64_t now_ns, ahs2_frame_t *out, uint32_t max_out,
                             ahs2_node_event_t *event)
{
    ahs2_frame_t answers[AHS2_NODE_MAX_OUT];
    uint32_t total = 0u;
    *event = AHS2_NODE_CONTINUE;
    for (uint32_t k = 0u; k < n_in; k++) {
        uint32_t n = 0u;
        ahs2_node_event_t ev = ahs2_node_on_frame(node, &in[k], now_ns, answers, &n);
        if (*event == AHS2_NODE_CONTINUE) {
            *event = ev;
        }
        for (uint32_t j = 0u; j < n; j++, total++) {
            if (total < max_out) {
                out[total] = answers[j];
            }
        }
    }
    return total;
}

void ahs2_node_attach_xcp(ahs2_node_t *node, void *xcp)
{
    node->xcp = xcp;
    node->xcp_step = false;
}

uint32_t ahs2_node_xcp_poll(ahs2_node_t *node, ahs2_frame_t *out, uint32_t max)
{
    ahs2_xcp_t *x = (ahs2_xcp_t *)node->xcp;
    uint8_t dto[AHS2_XCP_MAX_ODT][8];
    uint32_t n;
    if (x == NULL || !node->xcp_step) {
        return 0u;
    }
    node->xcp_step = false;
    ahs2_xcp_measure(x, node->xcp_step_index, node->xcp_strategy, &node->xcp_in,
                     &node->xcp_decision, &node->memory, node->last_exec_us);
    n = ahs2_xcp_daq(x, dto, (max < AHS2_XCP_MAX_ODT) ? max : AHS2_XCP_MAX_ODT);
    for (uint32_t k = 0u; k < n; k++) {
        out[k].id = AHS2_BENCH_XCP_RES_FRAME_ID;
        out[k].dlc = 8u;
        out[k].flags = 0u;
        memcpy(out[k].data, dto[k], 8u);
    }
    return n;
}

void ahs2_node_rx_counts(const ahs2_node_t *node, uint32_t i,
                         uint32_t out[AHS2_NODE_N_RX_COUNTS])
{
    const ahs2_rx_counters_t *n;
    if (i >= AHS2_N_STATE_MSGS) {
        memset(out, 0, AHS2_NODE_N_RX_COUNTS * sizeof out[0]);
        return;
    }
    n = &node->rx[i].n;
    out[0] = n->received;
    out[1] = n->ok;
    out[2] = n->initial;
    out[3] = n->some_lost;
    out[4] = n->lost;
    out[5] = n->crc_errors;
    out[6] = n->repeated;
    out[7] = n->wrong_sequence;
    out[8] = n->format_errors;
    out[9] = n->range_errors;
    out[10] = n->timeouts;
}

void ahs2_node_reason_steps(const ahs2_node_t *node, uint32_t *out, uint32_t n)
{
    for (uint32_t k = 0u; k < n && k < AHS2_NODE_N_REASONS; k++) {
        out[k] = node->reason_steps[k];
    }
}

void ahs2_node_counts(const ahs2_node_t *node, uint32_t out[8])
{
    out[0] = node->steps;
    out[1] = node->overruns;
    out[2] = node->stale_steps;
    out[3] = node->fallback_steps;
    out[4] = node->fallback_entries;
    out[5] = node->old_demands;
    out[6] = node->refused_starts;
    out[7] = node->bench_rx_errors;
}
