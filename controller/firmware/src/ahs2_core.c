/* Portable energy-management core: see ahs2_core.h.
 *
 * Every expression below keeps the operand order of the Python module named next to it,
 * because IEEE double arithmetic is only reproducible in the same order. Comments name the
 * Python function each piece mirrors; the reasons behind the rules are in
 * docs/controller.md.
 */
#include "ahs2_core.h"

#include <math.h>
#include <string.h>

#include "ahs2_cal.h"

/* The calibration this decision reads (XCP: a working page in RAM): set by ahs2_decide_cal
 * for the length of one call, the only static state of the core. Every calibration value
 * of ahs2_cal.h below reads through it (ahs2_cal_page.h); axes and sizes stay compiled. */
static const struct ahs2_cal *ahs2_core_cal;
#define AHS2_CAL (*ahs2_core_cal)
#include "ahs2_cal_page.h"

static const ahs2_cal_t ahs2_cal_reference = AHS2_CAL_REFERENCE_INIT;

#define PI (3.141592653589793) /* numpy.pi */
#define I32_MIN_D (-2147483648.0)
#define I32_MAX_D (2147483647.0)

static const double RPM_PER_RADPS = 30.0 / PI;
static const double RADPS_PER_RPM = PI / 30.0;

/* Candidate set (controller/ecms.py): grid speeds plus four step-dependent ones. */
#define N_EXTRA_SPEEDS (4)
#define N_SPEEDS (AHS2_ECMS_SPEED_COUNT + N_EXTRA_SPEEDS)
#define N_TORQUES (AHS2_ECMS_TORQUE_COUNT)
#define N_PER_MODE (N_SPEEDS * N_TORQUES)
#if N_PER_MODE != AHS2_ECMS_CANDIDATE_COUNT
#error "candidate set of ahs2_core.c differs from the calibration's candidate_count"
#endif

/* ------------------------------------------------------------------ tables (tables.py) */

/* Axis.to_raw: round to nearest (ties up), saturated to int32. */
static int32_t to_raw(double x, double scale)
{
    double r = x / scale + 0.5;
    if (r <= I32_MIN_D) {
        return INT32_MIN;
    }
    if (r >= I32_MAX_D) {
        return INT32_MAX;
    }
    return (int32_t)floor(r);
}

#define LOOKUP1(name, NAME, x)                                                        \
    ((double)ahs2_##name##_lookup(to_raw((x), AHS2_##NAME##_X_SCALE)) * AHS2_##NAME##_SCALE \
     + AHS2_##NAME##_OFFSET)
static double dmax(double a, double b)
{
    return (b > a) ? b : a; /* Python max(a, b) and np.maximum for non-NaN */
}

static double dmin(double a, double b)
{
    return (b < a) ? b : a;
}

/* max(x, 0) / d for d > 0, without the division when x <= 0 (the result is 0 then; the
 * sign of a zero violation never matters, violations are only compared). */
static double excess(double x, double d)
{
    return (x > 0.0) ? x / d : 0.0;
}

/* Peak of the MG torque table: the normaliser of MG torque violations (powerflow._t_ref). */
static double mg_torque_ref(void)
{
    double best = -1.0e300;
    for (uint32_t i = 0u; i < AHS2_MG_MAX_TORQUE_X_N; i++) {
        double v = (double)ahs2_mg_max_torque[i] * AHS2_MG_MAX_TORQUE_SCALE
                   + AHS2_MG_MAX_TORQUE_OFFSET;
        best = dmax(best, v);
    }
    return dmax(best, 1e-9);
}

/* ------------------------------------------------------------------ powerflow.py */

typedef struct {
    double soc, voc_v, r_dis_ohm, r_chg_ohm, p_max_w, p_min_w;
} battery_t;

static battery_t battery_state(double soc)
{
    battery_t b;
    b.soc = soc;
    b.voc_v = LOOKUP1(batt_voc, BATT_VOC, soc);
    b.r_dis_ohm = dmax(LOOKUP1(batt_r_dis, BATT_R_DIS, soc), 1e-6);
    b.r_chg_ohm = dmax(LOOKUP1(batt_r_chg, BATT_R_CHG, soc), 1e-6);
    b.p_max_w = dmin(AHS2_LIMITS_BATT_POWER_MAX_W, b.voc_v * b.voc_v / (4.0 * b.r_dis_ohm));
    b.p_min_w = AHS2_LIMITS_BATT_POWER_MIN_W;
    return b;
}

/* kinematics.mg_speeds: eqs (5)-(6) in mode 1, (9)-(10) in mode 2. */
static void mg_speeds(int32_t mode, double w_e, double w_out, double *w1, double *w2)
{
    const double i1 = AHS2_POWERTRAIN_I1;
    const double i2 = AHS2_POWERTRAIN_I2;
    const double k = 1.0 - i1 - i1 * i2;
    if (mode == 2) {
        *w1 = -i2 / k * w_e + (1.0 - i1) * (1.0 + i2) / k * w_out;
        *w2 = w_e / k - i1 * (1.0 + i2) / k * w_out;
    } else {
        *w1 = w_e / i1 - (1.0 - i1) * (1.0 + i2) / (i1 * i2) * w_out;
        *w2 = (1.0 + i2) / i2 * w_out;
    }
}

/* kinematics.mg_torques: eqs (7)-(8) in mode 1, (11)-(12) in mode 2. */
static void mg_torques(int32_t mode, double t_e, double t_out, double *t1, double *t2)
{
    const double i1 = AHS2_POWERTRAIN_I1;
    const double i2 = AHS2_POWERTRAIN_I2;
    if (mode == 2) {
        *t1 = -i1 * t_e + t_out / (1.0 + i2);
    } else {
        *t1 = -i1 * t_e + 0.0 * t_out;
    }
    *t2 = (-(1.0 - i1) * t_e + i2 / (1.0 + i2) * t_out) + 0.0;
}

/* One machine's terms that depend on its speed only / on its torque only, so that the
 * ECMS loop computes each once per speed and once per torque (same values, same order). */
typedef struct {
    double w, t_max, v_speed;
    int32_t x_raw;
} mg_speed_t;

typedef struct {
    double t;
    int32_t y_raw;
} mg_torque_t;

typedef struct {
    double p_w, viol;
} mg_t;

static mg_speed_t mg_speed_terms(double w)
{
    mg_speed_t sp;
    double n = w * RPM_PER_RADPS;
    double an = fabs(n);
    sp.w = w;
    sp.x_raw = to_raw(n, AHS2_MG_ELEC_POWER_X_SCALE);
    sp.t_max = LOOKUP1(mg_max_torque, MG_MAX_TORQUE, an);
    sp.v_speed = dmax(an - AHS2_LIMITS_MG_SPEED_MAX_RPM, 0.0) * (1.0 / AHS2_LIMITS_MG_SPEED_MAX_RPM);
    return sp;
}

static mg_torque_t mg_torque_terms(double t)
{
    mg_torque_t tq;
    tq.t = t;
    tq.y_raw = to_raw(t, AHS2_MG_ELEC_POWER_Y_SCALE);
    return tq;
}

/* Electrical power (quantized table) and normalised violation of one machine. */
static mg_t mg_point(const mg_speed_t *sp, const mg_torque_t *tq, double inv_t_ref)
{
    mg_t m;
    double v = sp->v_speed;
    m.p_w = (double)ahs2_mg_elec_power_lookup(sp->x_raw, tq->y_raw) * AHS2_MG_ELEC_POWER_SCALE
            + AHS2_MG_ELEC_POWER_OFFSET;
    v += dmax(fabs(tq->t) - sp->t_max, 0.0) * inv_t_ref;
    v += dmax(fabs(tq->t * sp->w) - AHS2_LIMITS_MG_POWER_MAX_W, 0.0)
         * (1.0 / AHS2_LIMITS_MG_POWER_MAX_W);
    m.viol = v;
    return m;
}

static mg_t mg_terms(double w, double t, double inv_t_ref)
{
    mg_speed_t sp = mg_speed_terms(w);
    mg_torque_t tq = mg_torque_terms(t);
    return mg_point(&sp, &tq, inv_t_ref);
}

/* powerflow.chemical_power: Voc * I with the root of eq (22) that -> 0 with P. */
static double chemical_power(const battery_t *b, double p)
{
    double r = (p > 0.0) ? b->r_dis_ohm : b->r_chg_ohm;
    double disc = dmax(b->voc_v * b->voc_v - 4.0 * r * p, 0.0);
    double current = 2.0 * p / (b->voc_v + sqrt(disc));
    return b->voc_v * current;
}

/* Battery power and violation of a point; its chemical power (eq 22) is computed only where
 * a cost is needed (chemical_power), which spares a sqrt and a division per point. */
typedef struct {
    double p_batt_w, violation;
} flow_t;

/* Battery side of powerflow.evaluate from both machines' terms. */
static flow_t battery_side(const battery_t *b, mg_t m1, mg_t m2, double engine_violation)
{
    double p = m1.p_w + m2.p_w;
    double viol = m1.viol + m2.viol;
    flow_t f;
    viol += engine_violation;
    viol += excess(p - b->p_max_w, dmax(b->p_max_w, 1.0));
    viol += excess(b->p_min_w - p, dmax(-b->p_min_w, 1.0));
    if (b->soc <= AHS2_LIMITS_SOC_MIN) {
        viol += (p > 0.0) ? (1e-6 + p / dmax(b->p_max_w, 1.0)) : 0.0;
    }
    if (b->soc >= AHS2_LIMITS_SOC_MAX) {
        viol += (p < 0.0) ? (1e-6 - p / dmax(-b->p_min_w, 1.0)) : 0.0;
    }
    f.p_batt_w = p;
    f.violation = viol;
    return f;
}

/* powerflow.evaluate for one point. */
static flow_t evaluate(const battery_t *b, int32_t mode, double w_e, double t_e, double w_out,
                       double t_out, double engine_violation, double inv_t_ref)
{
    double w1, w2, t1, t2;
    mg_t m1, m2;
    mg_speeds(mode, w_e, w_out, &w1, &w2);
    mg_torques(mode, t_e, t_out, &t1, &t2);
    m1 = mg_terms(w1, t1, inv_t_ref);
    m2 = mg_terms(w2, t2, inv_t_ref);
    return battery_side(b, m1, m2, engine_violation);
}

/* ------------------------------------------------------------------ mode.py */

static bool dwell_ok(int32_t mode_steps)
{
    return (double)mode_steps * AHS2_CONTROL_PERIOD_S >= AHS2_MODE_MIN_DWELL_S - 1e-9;
}

static double out_speed_start_radps(const ahs2_inputs_t *in)
{
    return in->veh_speed_mps * AHS2_POWERTRAIN_FINAL_DRIVE / AHS2_POWERTRAIN_TIRE_RADIUS_M;
}

static double out_speed_end_radps(const ahs2_inputs_t *in)
{
    return dmax(2.0 * in->out_speed_radps - out_speed_start_radps(in), 0.0);
}

static bool is_synchronous(const ahs2_inputs_t *in, int32_t mode)
{
    double w1, w2;
    mg_speeds(mode, in->eng_speed_rpm * PI / 30.0, out_speed_start_radps(in), &w1, &w2);
    return fabs(w1 * RPM_PER_RADPS) <= AHS2_MODE_SYNC_TOLERANCE_RPM;
}

static double sync_speed_next_rpm(const ahs2_inputs_t *in)
{
    return AHS2_POWERTRAIN_SYNC_RATIO * out_speed_end_radps(in) * RPM_PER_RADPS;
}

static int32_t natural_mode(double engine_speed_rpm, double w_out_radps, int32_t current_mode)
{
    const double r_sync = AHS2_POWERTRAIN_SYNC_RATIO;
    const double h = AHS2_MODE_SYNC_HYSTERESIS;
    double n_out;
    if (w_out_radps < AHS2_MODE_MIN_OUT_SPEED_RADPS) {
        return 1;
    }
    n_out = w_out_radps * RPM_PER_RADPS;
    if (current_mode == 2) {
        return (engine_speed_rpm > r_sync * (1.0 + h) * n_out) ? 1 : 2;
    }
    return (engine_speed_rpm < r_sync * (1.0 - h) * n_out) ? 2 : 1;
}

/* ev_mode: index 0 = mode 1. */
static int32_t ev_mode(const flow_t ev[2], int32_t current_mode, bool synchronous, bool may_shift)
{
    int32_t cur = current_mode - 1;
    int32_t other = 1 - cur;
    bool feasible_cur = ev[cur].violation <= 0.0;
    bool feasible_other = ev[other].violation <= 0.0;
    double margin;
    if (!feasible_other) {
        return current_mode;
    }
    if (synchronous) {
        margin = 1.0;
    } else if (may_shift) {
        margin = AHS2_MODE_EV_SHIFT_GAIN_W;
    } else {
        return current_mode;
    }
    if (!feasible_cur || ev[other].p_batt_w < ev[cur].p_batt_w - margin) {
        return other + 1;
    }
    return current_mode;
}

/* ------------------------------------------------------------------ switch.py */

typedef struct {
    bool engine_on;
    bool soc_latch;
    uint8_t reason;
    uint8_t flags;
} switch_t;

static bool update_latch(double soc, bool latch)
{
    if (latch && soc < AHS2_SWITCH_SOC_LATCH_RELEASE) {
        latch = false;
    }
    if (soc > AHS2_SWITCH_SOC_LATCH_SET) {
        latch = true;
    }
    return latch;
}

/* Rules 1-3, the paper's Figure 10 (latch already updated). */
static bool paper_rule(double soc, double veh_speed_mps, int32_t mode, bool latch,
                       uint8_t *reason)
{
    double v_kph;
    if (latch) {
        *reason = AHS2_REASON_SOC_LATCH;
        return false;
    }
    if (mode == 2) {
        *reason = AHS2_REASON_MODE2;
        return soc <= AHS2_SWITCH_SOC_ON_MAX_MODE2;
    }
    v_kph = veh_speed_mps * 3.6;
    if (v_kph < AHS2_SWITCH_V_LOW_KPH) {
        *reason = AHS2_REASON_MODE1_LOW_SPEED;
        return soc < AHS2_SWITCH_SOC_OFF_LOW_SPEED;
    }
    if (v_kph < AHS2_SWITCH_V_HIGH_KPH) {
        *reason = AHS2_REASON_MODE1_MID_SPEED;
        return soc < AHS2_SWITCH_SOC_OFF_MID_SPEED;
    }
    *reason = AHS2_REASON_MODE1_HIGH_SPEED;
    return soc < AHS2_SWITCH_SOC_OFF_HIGH_SPEED;
}

static switch_t engine_switch(const ahs2_inputs_t *in, const ahs2_memory_t *mem, bool ev_feasible)
{
    switch_t s;
    bool zero_demand;
    bool mem_on = mem->engine_on != 0u;
    s.flags = 0u;
    s.soc_latch = update_latch(in->soc, mem->soc_latch != 0u);
    s.engine_on = paper_rule(in->soc, in->veh_speed_mps, mem->mode, s.soc_latch, &s.reason);
    zero_demand = in->out_torque_req_nm <= AHS2_SWITCH_ZERO_DEMAND_TORQUE_NM;
    if (zero_demand) {
        s.engine_on = false;
        s.reason = AHS2_REASON_ZERO_DEMAND;
    }
    if (s.engine_on != mem_on && !(zero_demand && !s.engine_on)) {
        double held_s = mem_on ? AHS2_SWITCH_MIN_ON_TIME_S : AHS2_SWITCH_MIN_OFF_TIME_S;
        if ((double)mem->engine_steps * AHS2_CONTROL_PERIOD_S < held_s - 1e-9) {
            s.engine_on = mem_on;
            s.flags |= AHS2_REASON_FLAG_HELD;
        }
    }
    if (!s.engine_on && !ev_feasible) {
        s.engine_on = true;
        s.reason = AHS2_REASON_EV_INFEASIBLE;
        s.flags = 0u;
    }
    return s;
}

/* ------------------------------------------------------------------ rules.py */

static uint32_t band(const double *edges, uint32_t n, double value)
{
    uint32_t i = 0u; /* bisect_right: edges <= value */
    while (i < n && edges[i] <= value) {
        i++;
    }
    return i;
}

static void rb_setpoint(double out_torque_nm, double soc, double *n_out, double *t_out)
{
    /* rb.band_reading: output shaft (scale 1) or wheel (K_f), as controller/rules.py */
    uint32_t r = band(ahs2_rb_torque_edges_nm, AHS2_RB_ROWS - 1,
                      out_torque_nm * AHS2_RB_BAND_TORQUE_SCALE);
    uint32_t c = band(ahs2_rb_soc_edges, AHS2_RB_COLS - 1, soc);
    double n = ahs2_rb_engine_speed_rpm[r][c];
    double t = ahs2_rb_engine_torque_nm[r][c];
    double t_max, t_pow;
    n = dmin(dmax(n, AHS2_LIMITS_ENG_SPEED_MIN_RPM), AHS2_LIMITS_ENG_SPEED_MAX_RPM);
    t_max = LOOKUP1(engine_max_torque, ENGINE_MAX_TORQUE, n);
    t_pow = AHS2_LIMITS_ENG_POWER_MAX_W / (n * PI / 30.0);
    *n_out = n;
    *t_out = dmax(0.0, dmin(dmin(t, t_max), t_pow));
}

/* ------------------------------------------------------------------ ecms.py */

/* Candidate generation: the speeds of one step (grid, then measured -/0/+ rate step and
 * the next synchronous speed, clamped) and the torque of index j. */
static void ecms_speeds(const ahs2_inputs_t *in, double step, double n_sync,
                        double speeds[N_SPEEDS])
{
    const double extra[N_EXTRA_SPEEDS] = {in->eng_speed_rpm - step, in->eng_speed_rpm,
                                          in->eng_speed_rpm + step, n_sync};
    for (int32_t s = 0; s < AHS2_ECMS_SPEED_COUNT; s++) {
        speeds[s] = AHS2_ECMS_SPEED_START_RPM + AHS2_ECMS_SPEED_STEP_RPM * (double)s;
    }
    for (int32_t e = 0; e < N_EXTRA_SPEEDS; e++) {
        speeds[AHS2_ECMS_SPEED_COUNT + e] =
            dmin(dmax(extra[e], AHS2_LIMITS_ENG_SPEED_MIN_RPM), AHS2_LIMITS_ENG_SPEED_MAX_RPM);
    }
}

static double ecms_torque(int32_t j)
{
    return AHS2_ECMS_TORQUE_START_NM + AHS2_ECMS_TORQUE_STEP_NM * (double)j;
}

/* ecms.engine_terms: fuel rate and the engine's own limit violation. */
static void engine_terms(double n, double t, double t_max, int32_t n_raw, int32_t t_raw,
                         double *fuel, double *viol)
{
    *viol = excess(AHS2_LIMITS_ENG_SPEED_MIN_RPM - n, AHS2_LIMITS_ENG_SPEED_MIN_RPM)
            + excess(n - AHS2_LIMITS_ENG_SPEED_MAX_RPM, AHS2_LIMITS_ENG_SPEED_MAX_RPM)
            + excess(t - t_max, dmax(t_max, 1.0))
            + excess(t * n * RADPS_PER_RPM - AHS2_LIMITS_ENG_POWER_MAX_W,
                     AHS2_LIMITS_ENG_POWER_MAX_W);
    /* n_raw / t_raw: the axis counts of n and t, converted once per speed / torque */
    *fuel = (double)ahs2_engine_fuel_rate_lookup(n_raw, t_raw) * AHS2_ENGINE_FUEL_RATE_SCALE
            + AHS2_ENGINE_FUEL_RATE_OFFSET;
}

static double soc_factor(double soc)
{
    const double half = 0.5 * (AHS2_LIMITS_SOC_MAX - AHS2_LIMITS_SOC_MIN);
    double p = 1.0 + AHS2_ECMS_SOC_GAIN * (AHS2_ECMS_SOC_REF - soc) / half;
    return dmin(dmax(p, AHS2_ECMS_FACTOR_MIN), AHS2_ECMS_FACTOR_MAX);
}

/* Equivalence factors of this step, (S_dis, S_chg) of eq (32). */
typedef struct {
    double s_dis, s_chg;
} factors_t;

/* ecms.ecms_factors: the calibrated factors times the SOC feedback. */
static factors_t ecms_factors(double soc)
{
    const double p = soc_factor(soc);
    factors_t f;
    f.s_dis = p * AHS2_ECMS_S_DIS;
    f.s_chg = p * AHS2_ECMS_S_CHG;
    return f;
}

/* ecms.pi_integral_next: a PI factor's I + (soc_ref - SOC) dt, clamped (anti-windup). */
static double pi_integral_next(double soc, double integral, double limit)
{
    double i = integral + (AHS2_ECMS_SOC_REF - soc) * AHS2_CONTROL_PERIOD_S;
    return dmin(dmax(i, -limit), limit);
}

/* ecms.pi_factor: clamp(s0 + kp e + ki I, s_min, s_max), e = soc_ref - SOC. */
static double pi_factor(double soc, double integral, double s0, double kp, double ki,
                        double s_min, double s_max)
{
    double s = s0 + kp * (AHS2_ECMS_SOC_REF - soc) + ki * integral;
    return dmin(dmax(s, s_min), s_max);
}

/* ecms.aecms_integral_next */
static double aecms_integral_next(double soc, double integral)
{
    return pi_integral_next(soc, integral, AHS2_AECMS_INTEGRAL_MAX);
}

/* ecms.aecms_factor: one PI factor for both directions. */
static factors_t aecms_factors(double soc, double integral)
{
    const double s = pi_factor(soc, integral, AHS2_AECMS_S0, AHS2_AECMS_KP, AHS2_AECMS_KI,
                               AHS2_AECMS_S_MIN, AHS2_AECMS_S_MAX);
    factors_t f;
    f.s_dis = s;
    f.s_chg = s;
    return f;
}

/* ecms.equivalent_fuel_gps, eqs (31)-(33): J = m_fc + (S k) P_chem, k = BSFC_ref / 3.6e6. */
static double ecms_cost(double fuel, double p_chem_w, const factors_t *f)
{
    const double k = AHS2_ECMS_BSFC_REF_G_PER_KWH / 3.6e6;
    double s = (p_chem_w > 0.0) ? f->s_dis : f->s_chg;
    return fuel + s * k * p_chem_w;
}

/* Running argmin with numpy's tie rule (first index). */
typedef struct {
    double cost;
    int32_t idx;
} pick_t;

static void pick_init(pick_t *p)
{
    p->cost = 0.0;
    p->idx = -1;
}

static void pick_offer(pick_t *p, double cost, int32_t idx)
{
    if (p->idx < 0 || cost < p->cost || (cost == p->cost && idx < p->idx)) {
        p->cost = cost;
        p->idx = idx;
    }
}

/* Least violation, then cheapest among the least (the fallback's rule). */
typedef struct {
    double viol;
    pick_t pick;
} least_t;

static void least_init(least_t *l)
{
    l->viol = 0.0;
    pick_init(&l->pick);
}

static void least_offer(least_t *l, double viol, double cost, int32_t idx)
{
    if (l->pick.idx < 0 || viol < l->viol) {
        l->viol = viol;
        l->pick.cost = cost;
        l->pick.idx = idx;
    } else if (viol == l->viol) {
        pick_offer(&l->pick, cost, idx);
    }
}

/* Could a point with this violation still be read by a fallback pool? */
static bool least_may_take(const least_t *l, double viol)
{
    return l->pick.idx < 0 || viol <= l->viol;
}

/* The choice over the evaluated set (ecms.ecms_point after the costs), one mode. */
typedef struct {
    pick_t best;                /* commandable & feasible */
    pick_t steer[N_SPEEDS];     /* commandable & feasible, per speed */
    least_t pool_cmd, pool_all; /* fallback pools: commandable, every evaluated point */
} choice_t;

static void choice_init(choice_t *c)
{
    pick_init(&c->best);
    for (int32_t s = 0; s < N_SPEEDS; s++) {
        pick_init(&c->steer[s]);
    }
    least_init(&c->pool_cmd);
    least_init(&c->pool_all);
}

/* Does a point's cost matter? When it is feasible, or could be the least-violating point
 * of a fallback pool; otherwise no choice reads it (and its sqrt is spared). */
static bool cost_needed(const choice_t *c, bool commandable, double viol)
{
    return viol <= 0.0 || least_may_take(&c->pool_all, viol)
           || (commandable && least_may_take(&c->pool_cmd, viol));
}

static void choice_offer(choice_t *c, int32_t idx, int32_t s, bool commandable, double cost,
                         double viol)
{
    if (commandable && viol <= 0.0) {
        pick_offer(&c->best, cost, idx);
        pick_offer(&c->steer[s], cost, idx);
    }
    if (commandable) {
        least_offer(&c->pool_cmd, viol, cost, idx);
    }
    least_offer(&c->pool_all, viol, cost, idx);
}

/* Steering target: among the commandable feasible speeds, those nearest the next
 * synchronous speed (within 1e-6 rpm), the cheapest point there (its cost in *cost). */
static int32_t steer_pick(const choice_t *c, const double speeds[N_SPEEDS], double n_sync,
                          double *cost)
{
    double dist_min = 0.0;
    bool any = false;
    pick_t near;
    for (int32_t s = 0; s < N_SPEEDS; s++) {
        if (c->steer[s].idx >= 0) {
            double d = fabs(speeds[s] - n_sync);
            if (!any || d < dist_min) {
                dist_min = d;
                any = true;
            }
        }
    }
    pick_init(&near);
    for (int32_t s = 0; any && s < N_SPEEDS; s++) {
        if (c->steer[s].idx >= 0 && fabs(speeds[s] - n_sync) <= dist_min + 1e-6) {
            pick_offer(&near, c->steer[s].cost, c->steer[s].idx);
        }
    }
    *cost = near.cost;
    return near.idx;
}

/* ecms.ecms_point: the cheapest feasible commandable (speed, torque) in the given mode.
 * With the engine running only the grid speeds it reaches this step are evaluated (plus
 * the four step-dependent ones); while it cranks, every grid speed. *best_cost: the cost of
 * the point taken (EcmsResult.cost_gps: the steering or fallback point's when it is one). */
static void ecms_decision(const ahs2_inputs_t *in, const battery_t *b, int32_t mode, bool steer,
                          const factors_t *factors, ahs2_decision_t *d, double *best_cost,
                          uint32_t *counts)
{
    const double n0 = in->eng_speed_rpm;
    const double step = AHS2_LIMITS_ENG_SPEED_RATE_MAX_RPM_PER_S * AHS2_CONTROL_PERIOD_S;
    const double n_sync = sync_speed_next_rpm(in);
    const double inv_t_ref = 1.0 / mg_torque_ref();
    const bool running = in->engine_on != 0u && n0 >= AHS2_LIMITS_ENG_SPEED_MIN_RPM;
    double speeds[N_SPEEDS];
    mg_torque_t tq[2][N_TORQUES]; /* [machine][torque] */
    mg_t mg2_mode1[N_TORQUES];    /* mode 1: MG2 runs at (1+i2)/i2 w_out whatever n_e */
    int32_t t_raw[N_TORQUES];     /* candidate torques in fuel-table counts */
    choice_t c;
    int32_t best;
    bool steering = false;
    uint32_t n_evaluated = 0u, n_feasible = 0u; /* EcmsResult's counts, for measurement */

    ecms_speeds(in, step, n_sync, speeds);
    for (int32_t j = 0; j < N_TORQUES; j++) {
        double t1, t2;
        t_raw[j] = to_raw(ecms_torque(j), AHS2_ENGINE_FUEL_RATE_Y_SCALE);
        mg_torques(mode, ecms_torque(j), in->out_torque_req_nm, &t1, &t2);
        tq[0][j] = mg_torque_terms(t1);
        tq[1][j] = mg_torque_terms(t2);
    }
    if (mode == 1) {
        double w1, w2;
        mg_speed_t sp2;
        mg_speeds(1, 0.0, in->out_speed_radps, &w1, &w2);
        sp2 = mg_speed_terms(w2);
        for (int32_t j = 0; j < N_TORQUES; j++) {
            mg2_mode1[j] = mg_point(&sp2, &tq[1][j], inv_t_ref);
        }
    }
    choice_init(&c);
    for (int32_t s = 0; s < N_SPEEDS; s++) {
        const double n = speeds[s];
        const bool reach = !running || fabs(n - n0) <= step + 1e-6;
        double w1, w2, eng_t_max;
        int32_t n_raw;
        mg_speed_t sp1, sp2;
        if (!reach && s < AHS2_ECMS_SPEED_COUNT) {
            continue; /* a grid speed the running engine cannot reach: not a candidate */
        }
        eng_t_max = LOOKUP1(engine_max_torque, ENGINE_MAX_TORQUE, n);
        n_raw = to_raw(n, AHS2_ENGINE_FUEL_RATE_X_SCALE);
        mg_speeds(mode, n * RADPS_PER_RPM, in->out_speed_radps, &w1, &w2);
        sp1 = mg_speed_terms(w1);
        sp2 = mg_speed_terms(w2);
        for (int32_t j = 0; j < N_TORQUES; j++) {
            double fuel, eviol, cost;
            mg_t m1 = mg_point(&sp1, &tq[0][j], inv_t_ref);
            mg_t m2 = (mode == 1) ? mg2_mode1[j] : mg_point(&sp2, &tq[1][j], inv_t_ref);
            flow_t f;
            engine_terms(n, ecms_torque(j), eng_t_max, n_raw, t_raw[j], &fuel, &eviol);
            f = battery_side(b, m1, m2, eviol);
            /* 0.0 stands in for a cost no choice reads (see cost_needed) */
            cost = cost_needed(&c, reach, f.violation)
                       ? ecms_cost(fuel, chemical_power(b, f.p_batt_w), factors)
                       : 0.0;
            choice_offer(&c, s * N_TORQUES + j, s, reach, cost, f.violation);
            n_evaluated++;
            n_feasible += (reach && f.violation <= 0.0) ? 1u : 0u;
        }
    }
    if (counts != NULL) {
        counts[0] = n_evaluated;
        counts[1] = n_feasible;
    }

    best = c.best.idx;
    *best_cost = c.best.cost;
    if (best >= 0 && running && steer) {
        double pick_cost = 0.0;
        int32_t pick = steer_pick(&c, speeds, n_sync, &pick_cost);
        if (pick >= 0) {
            best = pick;
            *best_cost = pick_cost;
            steering = true;
        }
    }
    d->fallback = 0u;
    if (best < 0) {
        const pick_t *pool = (c.pool_cmd.pick.idx >= 0) ? &c.pool_cmd.pick : &c.pool_all.pick;
        d->fallback = 1u;
        best = pool->idx;
        *best_cost = pool->cost;
    }
    d->engine_on = 1u;
    d->mode = mode;
    d->engine_speed_rpm = speeds[best / N_TORQUES];
    d->engine_torque_nm = ecms_torque(best % N_TORQUES);
    if (steering) {
        d->reason_flags |= AHS2_REASON_FLAG_STEER;
    }
}

/* ------------------------------------------------------------------ gears.py */

#define FIRST_GEAR_MODE (3)

static bool is_gear(int32_t mode)
{
    return mode >= FIRST_GEAR_MODE && mode < FIRST_GEAR_MODE + 4;
}

static bool gear_enterable_from(int32_t k, int32_t mode)
{
    return ahs2_fixed_gears_base_mode[k] == mode || ahs2_fixed_gears_mg1_ratio[k] == 0.0;
}

static bool gear_in_window(double n)
{
    return AHS2_LIMITS_ENG_SPEED_MIN_RPM + AHS2_FIXED_GEARS_SPEED_MARGIN_RPM <= n
           && n <= AHS2_LIMITS_ENG_SPEED_MAX_RPM - AHS2_FIXED_GEARS_SPEED_MARGIN_RPM;
}

/* gears.slip_rpm: largest slip of the clutches gear k closes, from the engaged eCVT mode */
static double gear_slip_rpm(const ahs2_inputs_t *in, int32_t k)
{
    const double w_s = out_speed_start_radps(in);
    const double n0 = in->eng_speed_rpm;
    double w1, w2;
    mg_speeds(in->mode, n0 * RADPS_PER_RPM, w_s, &w1, &w2);
    return dmax(dmax(fabs(n0 - ahs2_fixed_gears_engine_ratio[k] * w_s * RPM_PER_RADPS),
                     fabs(w1 - ahs2_fixed_gears_mg1_ratio[k] * w_s) * RPM_PER_RADPS),
                fabs(w2 - ahs2_fixed_gears_mg2_ratio[k] * w_s) * RPM_PER_RADPS);
}

static double gear_engine_violation(double n, double t, double t_max)
{
    return excess(AHS2_LIMITS_ENG_SPEED_MIN_RPM - n, AHS2_LIMITS_ENG_SPEED_MIN_RPM)
           + excess(n - AHS2_LIMITS_ENG_SPEED_MAX_RPM, AHS2_LIMITS_ENG_SPEED_MAX_RPM)
           + excess(t - t_max, dmax(t_max, 1.0))
           + excess(t * n * RADPS_PER_RPM - AHS2_LIMITS_ENG_POWER_MAX_W,
                    AHS2_LIMITS_ENG_POWER_MAX_W);
}

static double fuel_at(double n, double t)
{
    return (double)ahs2_engine_fuel_rate_lookup(to_raw(n, AHS2_ENGINE_FUEL_RATE_X_SCALE),
                                                to_raw(t, AHS2_ENGINE_FUEL_RATE_Y_SCALE))
               * AHS2_ENGINE_FUEL_RATE_SCALE
           + AHS2_ENGINE_FUEL_RATE_OFFSET;
}

/* gears.gear_point: cheapest feasible engine torque of gear k (first on ties); false if none */
static bool gear_point(const ahs2_inputs_t *in, const battery_t *b, int32_t k,
                       const factors_t *f, double inv_t_ref, double *cost_out, double *t_out)
{
    const double w_out = in->out_speed_radps;
    const double g = ahs2_fixed_gears_engine_ratio[k];
    const double r1 = ahs2_fixed_gears_mg1_ratio[k];
    const double r2 = ahs2_fixed_gears_mg2_ratio[k];
    const double n = g * w_out * RPM_PER_RADPS;
    const double w1 = r1 * w_out;
    const double w2 = r2 * w_out;
    const bool free1 = ahs2_fixed_gears_free_machine[k] == 1;
    const double t_max_free = LOOKUP1(mg_max_torque, MG_MAX_TORQUE,
                                      fabs((free1 ? w1 : w2) * RPM_PER_RADPS));
    const double eng_t_max = LOOKUP1(engine_max_torque, ENGINE_MAX_TORQUE, n);
    bool any = false;
    for (int32_t j = 0; j < N_TORQUES; j++) {
        const double t = ecms_torque(j);
        const double eviol = gear_engine_violation(n, t, eng_t_max);
        const double x = in->out_torque_req_nm - g * t;
        const double r_free = free1 ? r1 : r2;
        const double r_other = free1 ? r2 : r1;
        const double t_free = dmin(dmax(x / r_free, -t_max_free), t_max_free);
        const double rest = x - r_free * t_free;
        const double t_other = (r_other > 0.0) ? rest / r_other : 0.0;
        const double stuck = (r_other > 0.0) ? 0.0 : fabs(rest);
        const double t1 = free1 ? t_free : t_other;
        const double t2 = free1 ? t_other : t_free;
        mg_t m1, m2;
        flow_t fl;
        double cost;
        if (r1 > 0.0) {
            m1 = mg_terms(w1, t1, inv_t_ref);
        } else {
            m1.p_w = 0.0;
            m1.viol = stuck * inv_t_ref;
        }
        if (r2 > 0.0) {
            m2 = mg_terms(w2, t2, inv_t_ref);
        } else {
            m2.p_w = 0.0;
            m2.viol = stuck * inv_t_ref;
        }
        fl = battery_side(b, m1, m2, eviol);
        if (fl.violation > 0.0) {
            continue;
        }
        cost = ecms_cost(fuel_at(n, t), chemical_power(b, fl.p_batt_w), f);
        if (!any || cost < *cost_out) {
            *cost_out = cost;
            *t_out = t;
            any = true;
        }
    }
    return any;
}

/* gears._steer: cheapest feasible torque at engine speed n in eCVT mode; false if none */
static bool gear_steer(const ahs2_inputs_t *in, const battery_t *b, int32_t mode, double n,
                       double inv_t_ref, const factors_t *f, double *t_out, double *cost_out)
{
    const double eng_t_max = LOOKUP1(engine_max_torque, ENGINE_MAX_TORQUE, n);
    double w1, w2, best = 0.0;
    bool any = false;
    mg_speeds(mode, n * RADPS_PER_RPM, in->out_speed_radps, &w1, &w2);
    for (int32_t j = 0; j < N_TORQUES; j++) {
        const double t = ecms_torque(j);
        double t1, t2, cost;
        flow_t fl;
        mg_torques(mode, t, in->out_torque_req_nm, &t1, &t2);
        fl = battery_side(b, mg_terms(w1, t1, inv_t_ref), mg_terms(w2, t2, inv_t_ref),
                          gear_engine_violation(n, t, eng_t_max));
        if (fl.violation > 0.0) {
            continue;
        }
        cost = ecms_cost(fuel_at(n, t), chemical_power(b, fl.p_batt_w), f);
        if (!any || cost < best) {
            best = cost;
            *t_out = t;
            any = true;
        }
    }
    *cost_out = best;
    return any;
}

/* gears.gear_decision: the fixed gears beside the eCVT choice d (its cost ecvt_cost). */
static void gear_decision(const ahs2_inputs_t *in, const battery_t *b, int32_t mode,
                          bool may_shift, const factors_t *f, double ecvt_cost,
                          ahs2_decision_t *d)
{
    const double inv_t_ref = 1.0 / mg_torque_ref();
    const double w_s = out_speed_start_radps(in);
    const double w_end = out_speed_end_radps(in);
    const double n0 = in->eng_speed_rpm;
    const bool running = in->engine_on != 0u && n0 >= AHS2_LIMITS_ENG_SPEED_MIN_RPM;
    const double step = AHS2_LIMITS_ENG_SPEED_RATE_MAX_RPM_PER_S * AHS2_CONTROL_PERIOD_S;
    int32_t best_k = -1;
    double best_cost = 0.0, best_t = 0.0, steer_cost = 0.0, n_end;
    bool engaged, take;
    if (!AHS2_FIXED_GEARS_ENABLED || d->fallback != 0u
        || (d->reason_flags & AHS2_REASON_FLAG_STEER) != 0u) {
        return;
    }
    for (int32_t k = 0; k < 4; k++) {
        const double g = ahs2_fixed_gears_engine_ratio[k];
        double cost = 0.0, t = 0.0;
        if (in->mode != FIRST_GEAR_MODE + k && !(may_shift && gear_enterable_from(k, mode))) {
            continue;
        }
        if (!(gear_in_window(g * w_s * RPM_PER_RADPS) && gear_in_window(g * w_end * RPM_PER_RADPS))) {
            continue;
        }
        if (gear_point(in, b, k, f, inv_t_ref, &cost, &t) && (best_k < 0 || cost < best_cost)) {
            best_k = k;
            best_cost = cost;
            best_t = t;
        }
    }
    if (best_k < 0) {
        return;
    }
    engaged = in->mode == FIRST_GEAR_MODE + best_k;
    take = engaged ? best_cost <= ecvt_cost + AHS2_FIXED_GEARS_HYSTERESIS_GPS
                   : best_cost < ecvt_cost - AHS2_FIXED_GEARS_HYSTERESIS_GPS;
    if (!take) {
        return;
    }
    n_end = ahs2_fixed_gears_engine_ratio[best_k] * w_end * RPM_PER_RADPS;
    if (engaged || (running && gear_slip_rpm(in, best_k) <= AHS2_FIXED_GEARS_SLIP_TOLERANCE_RPM)) {
        d->mode = FIRST_GEAR_MODE + best_k;
        d->engine_speed_rpm = n_end;
        d->engine_torque_nm = best_t;
        d->reason_flags |= AHS2_REASON_FLAG_GEAR;
        return;
    }
    if (!running || !(fabs(n_end - n0) <= step)) {
        return;
    }
    /* steering pays only if the gear also beats the eCVT mode at its own tied speed */
    if (gear_steer(in, b, mode, n_end, inv_t_ref, f, &best_t, &steer_cost)
        && best_cost < steer_cost - AHS2_FIXED_GEARS_HYSTERESIS_GPS) {
        d->mode = mode;
        d->engine_speed_rpm = n_end;
        d->engine_torque_nm = best_t;
        d->reason_flags |= AHS2_REASON_FLAG_GEAR_STEER;
    }
}

/* gears.rb_gear_decision: RB's gear whose tied speed is nearest Table 2's, within its band */
static void rb_gear_decision(const ahs2_inputs_t *in, int32_t mode, bool may_shift,
                             ahs2_decision_t *d)
{
    const double w_s = out_speed_start_radps(in);
    const double w_end = out_speed_end_radps(in);
    const double n_rule = d->engine_speed_rpm;
    const double p_rule = d->engine_torque_nm * d->engine_speed_rpm;
    const double n0 = in->eng_speed_rpm;
    const bool running = in->engine_on != 0u && n0 >= AHS2_LIMITS_ENG_SPEED_MIN_RPM;
    const double step = AHS2_LIMITS_ENG_SPEED_RATE_MAX_RPM_PER_S * AHS2_CONTROL_PERIOD_S;
    int32_t best_k = -1;
    double best_dev = 0.0, g, n_end, n_mean;
    if (!AHS2_FIXED_GEARS_ENABLED || (d->reason_flags & AHS2_REASON_FLAG_STEER) != 0u) {
        return;
    }
    for (int32_t k = 0; k < 4; k++) {
        const bool engaged = in->mode == FIRST_GEAR_MODE + k;
        double n, dev, band;
        g = ahs2_fixed_gears_engine_ratio[k];
        if (!engaged && !(may_shift && gear_enterable_from(k, mode))) {
            continue;
        }
        if (!(gear_in_window(g * w_s * RPM_PER_RADPS) && gear_in_window(g * w_end * RPM_PER_RADPS))) {
            continue;
        }
        n = g * in->out_speed_radps * RPM_PER_RADPS;
        if (p_rule / n > LOOKUP1(engine_max_torque, ENGINE_MAX_TORQUE, n)) {
            continue;
        }
        dev = fabs(n - n_rule) / n_rule;
        band = AHS2_FIXED_GEARS_RB_SPEED_BAND + (engaged ? AHS2_FIXED_GEARS_RB_BAND_HYSTERESIS : 0.0);
        if (dev <= band && (best_k < 0 || dev < best_dev)) {
            best_k = k;
            best_dev = dev;
        }
    }
    if (best_k < 0) {
        return;
    }
    g = ahs2_fixed_gears_engine_ratio[best_k];
    n_end = g * w_end * RPM_PER_RADPS;
    n_mean = g * in->out_speed_radps * RPM_PER_RADPS;
    if (in->mode == FIRST_GEAR_MODE + best_k
        || (running && gear_slip_rpm(in, best_k) <= AHS2_FIXED_GEARS_SLIP_TOLERANCE_RPM)) {
        d->mode = FIRST_GEAR_MODE + best_k;
        d->engine_speed_rpm = n_end;
        d->engine_torque_nm = p_rule / n_mean;
        d->reason_flags |= AHS2_REASON_FLAG_GEAR;
        return;
    }
    if (!running || !(fabs(n_end - n0) <= step)) {
        return;
    }
    d->mode = mode;
    d->engine_speed_rpm = n_end;
    d->engine_torque_nm = p_rule / n_end;
    d->reason_flags |= AHS2_REASON_FLAG_GEAR_STEER;
}

/* ------------------------------------------------------------------ strategy.py */

/* strategy.mode_plan: the mode of this step by the RB rule on Table 2's engine speed
 * (every strategy); *steer: a shift is wanted but the state is not synchronous yet. */
static int32_t mode_plan(const ahs2_inputs_t *in, const ahs2_memory_t *mem, bool may_shift,
                         double rule_speed_rpm, bool *steer)
{
    int32_t mode = mem->mode;
    int32_t want = natural_mode(rule_speed_rpm, in->out_speed_radps, mode);
    *steer = false;
    if (want == mode || !may_shift) {
        return mode;
    }
    if (is_synchronous(in, mode)) {
        return want;
    }
    *steer = true;
    return mode;
}

/* strategy._rb_decision */
static void rb_decision(const ahs2_inputs_t *in, const ahs2_memory_t *mem, bool may_shift,
                        ahs2_decision_t *d)
{
    double n, t;
    bool steer;
    int32_t mode;
    rb_setpoint(in->out_torque_req_nm, in->soc, &n, &t);
    mode = mode_plan(in, mem, may_shift, n, &steer);
    if (steer) {
        double n_sync = sync_speed_next_rpm(in);
        if (AHS2_LIMITS_ENG_SPEED_MIN_RPM <= n_sync && n_sync <= AHS2_LIMITS_ENG_SPEED_MAX_RPM) {
            n = n_sync;
            d->reason_flags |= AHS2_REASON_FLAG_STEER;
        }
    }
    d->engine_on = 1u;
    d->mode = mode;
    d->engine_speed_rpm = n;
    d->engine_torque_nm = t;
}

/* The ECMS / A-ECMS branch of strategy.decide: mode first, then the engine point. */
static void ecms_branch(const ahs2_inputs_t *in, const ahs2_memory_t *mem, const battery_t *b,
                        bool may_shift, const factors_t *factors, ahs2_decision_t *d)
{
    double n_rule, t_rule;
    bool steer;
    int32_t mode;
    rb_setpoint(in->out_torque_req_nm, in->soc, &n_rule, &t_rule);
    double cost = 0.0;
    mode = mode_plan(in, mem, may_shift, n_rule, &steer);
    ecms_decision(in, b, mode, steer, factors, d, &cost, NULL);
    gear_decision(in, b, mode, may_shift, factors, cost, d);
}

/* ------------------------------------------------------------------ ecms_free.py */

/* ecms_free.free_integral_next: I + (soc_ref - SOC) dt, clamped (its own anti-windup). */
static double free_integral_next(double soc, double integral)
{
    return pi_integral_next(soc, integral, AHS2_ECMS_FREE_INTEGRAL_MAX);
}

/* ecms_free.factor: A-ECMS's PI form with the ecms-free gains. */
static double free_factor(double soc, double integral)
{
    return pi_factor(soc, integral, AHS2_ECMS_FREE_S0, AHS2_ECMS_FREE_KP, AHS2_ECMS_FREE_KI,
                     AHS2_ECMS_FREE_S_MIN, AHS2_ECMS_FREE_S_MAX);
}

/* ecms_free.start_cost_g: the crank's kinetic energy at factor s, plus the hysteresis
 * (Python's left-to-right order: ((s * bsfc) / 3.6e6) * E, not s * (bsfc / 3.6e6) * E). */
static double start_cost_g(double s)
{
    const double w = AHS2_LIMITS_ENG_SPEED_MIN_RPM * PI / 30.0;
    const double e_j = 0.5 * AHS2_ECMS_FREE_ENGINE_INERTIA_KGM2 * w * w;
    return s * AHS2_ECMS_BSFC_REF_G_PER_KWH / 3.6e6 * e_j + AHS2_ECMS_FREE_START_HYSTERESIS_G;
}

/* ecms_free._ev_cost: EV's equivalent fuel rate in mode index idx, inf if infeasible. */
static double free_ev_cost(const battery_t *b, const flow_t ev[2], int32_t idx, double s)
{
    if (!(ev[idx].violation <= 0.0)) {
        return (double)INFINITY;
    }
    return s * AHS2_ECMS_BSFC_REF_G_PER_KWH / 3.6e6 * chemical_power(b, ev[idx].p_batt_w);
}

/* One ecms_point result: the decision it gives and its cost_gps. */
typedef struct {
    ahs2_decision_t d;
    double cost;
} free_point_t;

static free_point_t free_point(const ahs2_inputs_t *in, const battery_t *b, int32_t mode,
                               bool steer, const factors_t *f)
{
    free_point_t p;
    memset(&p, 0, sizeof p);
    ecms_decision(in, b, mode, steer, f, &p.d, &p.cost, NULL);
    return p;
}

/* ecms_free.crank_flow: the next crank step in mode, with the machines' speeds and torques
 * (headroom_ok needs them; evaluate() keeps only the battery side). */
typedef struct {
    flow_t flow;
    double w1, w2, t1, t2;
} crank_t;

static crank_t crank_flow(const ahs2_inputs_t *in, const battery_t *b, int32_t mode,
                          double inv_t_ref)
{
    const double rate = AHS2_LIMITS_ENG_SPEED_RATE_MAX_RPM_PER_S;
    const double n = dmax(in->eng_speed_rpm, 0.0) + 0.5 * rate * AHS2_CONTROL_PERIOD_S;
    const double t_crank = -AHS2_ECMS_FREE_ENGINE_INERTIA_KGM2 * rate * RADPS_PER_RPM;
    crank_t c;
    mg_speeds(mode, n * RADPS_PER_RPM, in->out_speed_radps, &c.w1, &c.w2);
    mg_torques(mode, t_crank, in->out_torque_req_nm, &c.t1, &c.t2);
    c.flow = battery_side(b, mg_terms(c.w1, c.t1, inv_t_ref), mg_terms(c.w2, c.t2, inv_t_ref),
                          0.0);
    return c;
}

/* ecms_free.start_mode: the engaged mode if it can crank the engine, else the other if that
 * can, else the engaged one (crank[0], crank[1]: modes 1 and 2). */
static int32_t free_start_mode(const crank_t crank[2], int32_t mode)
{
    if (crank[mode - 1].flow.violation <= 0.0 || !(crank[2 - mode].flow.violation <= 0.0)) {
        return mode;
    }
    return 3 - mode;
}

/* ecms_free.headroom_ok: the crank step feasible within the start shares of the discharge
 * limit and of each machine's torque limit. */
static bool free_headroom_ok(const battery_t *b, const crank_t *c)
{
    const double w[2] = {c->w1, c->w2};
    const double t[2] = {c->t1, c->t2};
    int32_t j;
    if (!(c->flow.violation <= 0.0)
        || c->flow.p_batt_w > AHS2_ECMS_FREE_START_POWER_SHARE * b->p_max_w) {
        return false;
    }
    for (j = 0; j < 2; ++j) {
        const double t_max = LOOKUP1(mg_max_torque, MG_MAX_TORQUE, fabs(w[j]) * RPM_PER_RADPS);
        if (fabs(t[j]) > AHS2_ECMS_FREE_START_TORQUE_SHARE * t_max) {
            return false;
        }
    }
    return true;
}

/* ecms_free._engine_on: an engine at rest or cranking runs in its start mode; a running one
 * in the engaged mode, or the other while a shift is allowed (steering to it while not
 * synchronous). */
static free_point_t free_engine_on(const ahs2_inputs_t *in, const ahs2_memory_t *mem,
                                   const battery_t *b, bool may_shift, const factors_t *f,
                                   const crank_t crank[2])
{
    const int32_t cur = mem->mode;
    free_point_t best;
    free_point_t alt;
    if (in->engine_on == 0u) {
        /* its start mode, or the other when a shift is allowed, it cranks there, and runs
         * cheaper */
        const int32_t first = free_start_mode(crank, cur);
        best = free_point(in, b, first, false, f);
        if (!(may_shift && crank[2 - first].flow.violation <= 0.0)) {
            return best;
        }
        alt = free_point(in, b, 3 - first, false, f);
        if (alt.d.fallback == 0u
            && (best.d.fallback != 0u
                || alt.cost < best.cost - AHS2_ECMS_FREE_MODE_HYSTERESIS_GPS)) {
            return alt;
        }
        return best;
    }
    best = free_point(in, b, cur, false, f);
    if (!may_shift) {
        return best;
    }
    alt = free_point(in, b, 3 - cur, false, f);
    if (alt.d.fallback != 0u || !(alt.cost < best.cost - AHS2_ECMS_FREE_MODE_HYSTERESIS_GPS)) {
        return best;
    }
    if (best.d.fallback != 0u || is_synchronous(in, cur)) {
        return alt;
    }
    if (!(in->engine_on != 0u && in->eng_speed_rpm >= AHS2_LIMITS_ENG_SPEED_MIN_RPM)) {
        return best; /* ecms_point steers only a running engine: the same point again */
    }
    return free_point(in, b, cur, true, f);
}

/* ecms_free.free_decision (memory with a gear replaced by its base mode); terms, unless
 * NULL: s, J_ev, J_on and the start band, as ahs2_free_terms reports them. */
static void free_decision(const ahs2_inputs_t *in, const ahs2_memory_t *mem, const battery_t *b,
                          const flow_t ev[2], bool ev_feasible, bool may_shift, double integral,
                          ahs2_decision_t *d, double *terms)
{
    const double s = free_factor(in->soc, integral);
    const factors_t f = {s, s};
    const bool mem_on = mem->engine_on != 0u;
    const bool sync = may_shift && is_synchronous(in, mem->mode);
    const int32_t ev_m = ev_mode(ev, mem->mode, sync, may_shift);
    const double j_ev = ev_feasible ? free_ev_cost(b, ev, ev_m - 1, s) : (double)INFINITY;
    const double inv_t_ref = 1.0 / mg_torque_ref();
    const crank_t crank[2] = {crank_flow(in, b, 1, inv_t_ref), crank_flow(in, b, 2, inv_t_ref)};
    const free_point_t on = free_engine_on(in, mem, b, may_shift, &f, crank);
    /* the start this step would make (engine at rest), or the restart a stop would need */
    const int32_t crank_mode =
        (in->engine_on == 0u) ? on.d.mode : free_start_mode(crank, mem->mode);
    const double j_on = (on.d.fallback == 0u) ? on.cost : (double)INFINITY;
    const bool cranking = mem_on && in->engine_on == 0u;
    const double band_g = start_cost_g(s) / AHS2_ECMS_FREE_HORIZON_S;
    const bool traction = in->out_torque_req_nm > AHS2_SWITCH_ZERO_DEMAND_TORQUE_NM;
    bool want;
    uint8_t reason;
    if (terms != NULL) {
        terms[0] = s;
        terms[1] = j_ev;
        terms[2] = j_on;
        terms[3] = band_g;
    }
    if (!ev_feasible) {
        want = true;
        reason = AHS2_REASON_EV_INFEASIBLE;
    } else if (traction && !free_headroom_ok(b, &crank[crank_mode - 1])) {
        want = true;
        reason = AHS2_REASON_EV_HEADROOM;
    } else if (cranking) {
        want = true;
        reason = AHS2_REASON_CRANKING;
    } else if (mem_on) {
        want = !(j_ev < j_on - band_g);
        reason = want ? AHS2_REASON_COST_ON : AHS2_REASON_COST_STOP;
    } else {
        want = j_on < j_ev - band_g;
        reason = want ? AHS2_REASON_COST_START : AHS2_REASON_COST_EV;
    }
    memset(d, 0, sizeof *d);
    d->reason = reason;
    if (!want) {
        d->mode = ev_m;
        return;
    }
    *d = on.d; /* engine on, its mode, point, fallback and +steer */
    d->reason = reason;
    gear_decision(in, b, on.d.mode, may_shift, &f, on.cost, d);
}

static int32_t saturate_steps(int32_t steps)
{
    return (steps >= AHS2_STEPS_SATURATED) ? AHS2_STEPS_SATURATED : steps + 1;
}

static void next_memory(const ahs2_memory_t *m, const ahs2_decision_t *d, bool latch,
                        double integral, ahs2_memory_t *out)
{
    ahs2_memory_t n;
    memset(&n, 0, sizeof n);
    n.engine_steps = (d->engine_on != m->engine_on) ? 1 : saturate_steps(m->engine_steps);
    n.mode_steps = (d->mode != m->mode) ? 1 : saturate_steps(m->mode_steps);
    n.engine_on = d->engine_on;
    n.mode = d->mode;
    n.engine_speed_rpm = d->engine_speed_rpm;
    n.engine_torque_nm = d->engine_torque_nm;
    n.soc_latch = latch ? 1u : 0u;
    n.soc_error_integral = integral;
    *out = n;
}

void ahs2_memory_initial(ahs2_memory_t *memory)
{
    memset(memory, 0, sizeof *memory);
    memory->mode = 1;
    memory->engine_steps = AHS2_STEPS_SATURATED;
    memory->mode_steps = AHS2_STEPS_SATURATED;
    memory->soc_error_integral = 0.0;
}

static bool inputs_finite(const ahs2_inputs_t *in)
{
    return isfinite(in->out_torque_req_nm) && isfinite(in->out_speed_radps)
           && isfinite(in->veh_speed_mps) && isfinite(in->soc) && isfinite(in->batt_voltage_v)
           && isfinite(in->batt_current_a) && isfinite(in->eng_speed_rpm);
}

bool ahs2_strategy_known(int32_t strategy)
{
    return strategy == AHS2_STRATEGY_RB || strategy == AHS2_STRATEGY_ECMS
           || strategy == AHS2_STRATEGY_AECMS || strategy == AHS2_STRATEGY_ECMS_FREE;
}

int32_t ahs2_strategy_id(const char *name)
{
    if (strcmp(name, "rb") == 0) {
        return AHS2_STRATEGY_RB;
    }
    if (strcmp(name, "ecms") == 0) {
        return AHS2_STRATEGY_ECMS;
    }
    if (strcmp(name, "aecms") == 0) {
        return AHS2_STRATEGY_AECMS;
    }
    if (strcmp(name, "ecms-free") == 0) {
        return AHS2_STRATEGY_ECMS_FREE;
    }
    return 0;
}

/* ahs2_decide on the calibration ahs2_core_cal, and ecms-free's terms when terms is not NULL */
static int decide_step(const ahs2_inputs_t *in, const ahs2_memory_t *memory, int32_t strategy,
                       ahs2_decision_t *decision, ahs2_memory_t *next, double *terms)
{
    ahs2_memory_t mem = *memory; /* in and next may alias */
    ahs2_memory_t full;
    ahs2_decision_t d;
    battery_t b;
    flow_t ev[2];
    bool may_shift, traction, ev_feasible;
    switch_t sw;
    double integral;

    if (!ahs2_strategy_known(strategy)) {
        return -1;
    }
    if (!is_gear(mem.mode)) {
        mem.mode = (mem.mode == 2) ? 2 : 1; /* only 1, 2 and the gears 3..6 exist */
    }
    full = mem;
    memset(&d, 0, sizeof d);
    d.mode = mem.mode;
    if (!inputs_finite(in)) {
        d.fallback = 1u;
        d.reason = AHS2_REASON_BAD_INPUTS;
        *decision = d;
        next_memory(&mem, &d, mem.soc_latch != 0u, mem.soc_error_integral, next);
        return 0;
    }
    if (is_gear(mem.mode)) { /* the eCVT rules see the gear's base mode */
        mem.mode = ahs2_fixed_gears_base_mode[mem.mode - FIRST_GEAR_MODE];
    }
    integral = mem.soc_error_integral;
    if (strategy == AHS2_STRATEGY_AECMS) {
        integral = aecms_integral_next(in->soc, integral); /* every step, engine on or off */
    } else if (strategy == AHS2_STRATEGY_ECMS_FREE) {
        integral = free_integral_next(in->soc, integral);
    }

    b = battery_state(in->soc);
    may_shift = dwell_ok(mem.mode_steps);
    for (int32_t m = 0; m < 2; m++) {
        ev[m] = evaluate(&b, m + 1, 0.0, 0.0, in->out_speed_radps, in->out_torque_req_nm, 0.0,
                         1.0 / mg_torque_ref());
    }
    traction = in->out_torque_req_nm > AHS2_SWITCH_ZERO_DEMAND_TORQUE_NM;
    ev_feasible = !traction;
    for (int32_t m = 0; m < 2; m++) {
        if (ev[m].violation <= 0.0
            && ev[m].p_batt_w <= AHS2_SWITCH_EV_POWER_MARGIN * b.p_max_w) {
            ev_feasible = true;
        }
    }
    if (strategy == AHS2_STRATEGY_ECMS_FREE) { /* its own on/off: no switch rules, no latch */
        free_decision(in, &mem, &b, ev, ev_feasible, may_shift, integral, &d, terms);
        *decision = d;
        next_memory(&full, &d, false, integral, next);
        return 0;
    }
    sw = engine_switch(in, &mem, ev_feasible);
    d.reason = sw.reason;
    d.reason_flags = sw.flags;

    if (!sw.engine_on) {
        bool sync = may_shift && is_synchronous(in, mem.mode);
        d.mode = ev_mode(ev, mem.mode, sync, may_shift);
    } else if (strategy == AHS2_STRATEGY_RB) {
        rb_decision(in, &mem, may_shift, &d);
        rb_gear_decision(in, d.mode, may_shift, &d);
    } else {
        factors_t f = (strategy == AHS2_STRATEGY_AECMS) ? aecms_factors(in->soc, integral)
                                                         : ecms_factors(in->soc);
        ecms_branch(in, &mem, &b, may_shift, &f, &d);
    }
    *decision = d;
    next_memory(&full, &d, sw.soc_latch, integral, next);
    return 0;
}

int ahs2_free_terms(const ahs2_inputs_t *in, const ahs2_memory_t *memory, double terms[4])
{
    ahs2_decision_t d;
    ahs2_memory_t next;
    if (!inputs_finite(in)) {
        return -1;
    }
    ahs2_core_cal = &ahs2_cal_reference;
    return decide_step(in, memory, AHS2_STRATEGY_ECMS_FREE, &d, &next, terms);
}

uint32_t ahs2_core_calibration_crc32(void)
{
    return AHS2_CAL_CRC32;
}

uint32_t ahs2_core_abi(void)
{
    return (uint32_t)(sizeof(ahs2_inputs_t) << 16 | sizeof(ahs2_memory_t) << 8
                      | sizeof(ahs2_decision_t));
}

/* ------------------------------------------------------------------ calibration page (XCP) */

int ahs2_decide_cal(const struct ahs2_cal *cal, const ahs2_inputs_t *in,
                    const ahs2_memory_t *memory, int32_t strategy, ahs2_decision_t *decision,
                    ahs2_memory_t *next)
{
    ahs2_core_cal = cal;
    return decide_step(in, memory, strategy, decision, next, NULL);
}

int ahs2_decide(const ahs2_inputs_t *in, const ahs2_memory_t *memory, int32_t strategy,
                ahs2_decision_t *decision, ahs2_memory_t *next)
{
    return ahs2_decide_cal(&ahs2_cal_reference, in, memory, strategy, decision, next);
}

const struct ahs2_cal *ahs2_core_reference_calibration(void)
{
    return &ahs2_cal_reference;
}

uint32_t ahs2_core_calibration_size(void)
{
    return (uint32_t)sizeof(ahs2_cal_t);
}

void ahs2_core_factors(const struct ahs2_cal *cal, int32_t strategy, double soc,
                       double integral, double *s_dis, double *s_chg)
{
    factors_t f = {0.0, 0.0};
    ahs2_core_cal = cal;
    if (strategy == AHS2_STRATEGY_ECMS) {
        f = ecms_factors(soc);
    } else if (strategy == AHS2_STRATEGY_AECMS) {
        f = aecms_factors(soc, integral);
    } else if (strategy == AHS2_STRATEGY_ECMS_FREE) {
        f.s_dis = free_factor(soc, integral);
        f.s_chg = f.s_dis;
    }
    *s_dis = f.s_dis;
    *s_chg = f.s_chg;
}

void ahs2_core_ecms_search(const struct ahs2_cal *cal, const ahs2_inputs_t *in, int32_t mode,
                           bool steer, double s_dis, double s_chg, double *cost_gps,
                           uint32_t counts[2])
{
    const factors_t f = {s_dis, s_chg};
    ahs2_decision_t d;
    battery_t b;
    ahs2_core_cal = cal;
    b = battery_state(in->soc);
    memset(&d, 0, sizeof d);
    ecms_decision(in, &b, mode, steer, &f, &d, cost_gps, counts);
}
