/* Portable energy-management core of the AHS-II reference ECU.
 *
 * The same step as controller/strategy.py decide(): engine switch (paper 3.4), then Table 2
 * (rb), or the mode first by RB's rule and the cheapest engine point in that mode by ECMS
 * eqs (31)-(33) over the bounded candidate set, with the SOC-feedback factor (ecms) or a PI
 * on SOC whose integrator lives in the memory struct (aecms), on the fixed-point tables of
 * the generated calibration header (ahs2_cal.h); or (ecms-free, controller/ecms_free.py)
 * engine on/off, mode and engine point by one equivalent-cost comparison.
 *
 * MCU rules: no allocation, no static mutable state (the caller owns the memory
 * struct; the one exception is the pointer to the calibration page of the decision being
 * made, set by ahs2_decide_cal for that call: the core is not reentrant), fixed-size loops only, libc limited to <stdint.h>, <stdbool.h>, <string.h>
 * and sqrt / floor / fabs / isfinite from <math.h>. Arithmetic is IEEE double in the
 * same evaluation order as the Python controller (no FMA contraction), so both give
 * bit-identical commands.
 */
#ifndef AHS2_CORE_H
#define AHS2_CORE_H

#include <stdbool.h>
#include <stdint.h>

#define AHS2_STRATEGY_RB (1)
#define AHS2_STRATEGY_ECMS (2)
#define AHS2_STRATEGY_AECMS (4) /* 3 is the node's safe fallback (DBC StrategyId) */
#define AHS2_STRATEGY_ECMS_FREE (6) /* 5 is the DBC's "other" (a third-party ECU's own) */

/* Step counters saturate here ("long ago"), as controller/interface.py STEPS_SATURATED. */
#define AHS2_STEPS_SATURATED (1000000)

/* Decision.reason as a base code plus flags (Python: "<base>[+held][+steer]"). */
enum ahs2_reason {
    AHS2_REASON_NONE = 0,
    AHS2_REASON_SOC_LATCH = 1,
    AHS2_REASON_MODE2 = 2,
    AHS2_REASON_MODE1_LOW_SPEED = 3,
    AHS2_REASON_MODE1_MID_SPEED = 4,
    AHS2_REASON_MODE1_HIGH_SPEED = 5,
    AHS2_REASON_ZERO_DEMAND = 6,
    AHS2_REASON_EV_INFEASIBLE = 7,
    AHS2_REASON_BAD_INPUTS = 8,
    /* ecms-free (controller/ecms_free.py): the engine state by equivalent cost */
    AHS2_REASON_COST_ON = 9,
    AHS2_REASON_COST_STOP = 10,
    AHS2_REASON_COST_START = 11,
    AHS2_REASON_COST_EV = 12,
    AHS2_REASON_CRANKING = 13,
    AHS2_REASON_EV_HEADROOM = 14
};
#define AHS2_REASON_FLAG_HELD (0x01u)
#define AHS2_REASON_FLAG_STEER (0x02u)
#define AHS2_REASON_FLAG_GEAR (0x04u)       /* "+gear": a fixed gear commanded */
#define AHS2_REASON_FLAG_GEAR_STEER (0x08u) /* "+gear_steer": engine steered to a gear's speed */

/* One step's measured state and demand (controller/interface.py Inputs). */
typedef struct {
    double out_torque_req_nm; /* transmission output shaft torque demand */
    double out_speed_radps;   /* transmission output shaft speed, step mean */
    double veh_speed_mps;     /* start of step */
    double soc;               /* 0..1 */
    double batt_voltage_v;
    double batt_current_a;    /* positive = discharge */
    double eng_speed_rpm;
    int32_t mode;             /* engaged, 1 or 2, 3..6 = fixed gear FG1..FG4 */
    uint8_t engine_on;
    uint8_t pad_[3];
} ahs2_inputs_t;

/* State carried from step to step, owned by the caller (controller/interface.py Memory). */
typedef struct {
    double engine_speed_rpm;
    double engine_torque_nm;
    double soc_error_integral; /* integrator of soc_ref - SOC, SOC s (aecms, ecms-free; else 0) */
    int32_t mode;
    int32_t engine_steps;     /* decisions since the engine state last changed */
    int32_t mode_steps;       /* decisions since the mode last changed */
    uint8_t engine_on;
    uint8_t soc_latch;
    uint8_t pad_[2];
} ahs2_memory_t;

/* The command for the coming step (controller/interface.py Decision). */
typedef struct {
    double engine_speed_rpm;
    double engine_torque_nm;
    int32_t mode;
    uint8_t engine_on;
    uint8_t fallback;
    uint8_t reason;           /* enum ahs2_reason */
    uint8_t reason_flags;     /* AHS2_REASON_FLAG_* */
} ahs2_decision_t;

void ahs2_memory_initial(ahs2_memory_t *memory);

/* AHS2_STRATEGY_RB, _ECMS, _AECMS or _ECMS_FREE. */
bool ahs2_strategy_known(int32_t strategy);

/* "rb", "ecms", "aecms", "ecms-free" -> its AHS2_STRATEGY_*, anything else 0. */
int32_t ahs2_strategy_id(const char *name);

/* One step. Returns 0, or -1 for an unknown strategy (outputs untouched). in and out
 * memory may be the same object. */
int ahs2_decide(const ahs2_inputs_t *inputs, const ahs2_memory_t *memory, int32_t strategy,
                ahs2_decision_t *decision, ahs2_memory_t *next_memory);

/* ecms-free's terms of one step, for tests against controller/ecms_free.py FreeChoice:
 * terms[0] the factor s, [1] J_ev, [2] J_on (g/s; infinite when EV is infeasible / the
 * engine-on point is a fallback), [3] the start band C_start / horizon_s (g/s). Returns 0,
 * or -1 for non-finite inputs (terms untouched). */
int ahs2_free_terms(const ahs2_inputs_t *inputs, const ahs2_memory_t *memory, double terms[4]);

/* The calibration as the XCP page (ahs2_cal_page.h, generated): the core reads every
 * calibration value from the page it is given; ahs2_decide gives it the compiled one. */
struct ahs2_cal;

/* ahs2_decide on the calibration *cal (a working page in RAM); cal must stay valid and
 * unchanged for the call. */
int ahs2_decide_cal(const struct ahs2_cal *cal, const ahs2_inputs_t *inputs,
                    const ahs2_memory_t *memory, int32_t strategy, ahs2_decision_t *decision,
                    ahs2_memory_t *next_memory);

/* The compiled calibration (the reference page) and sizeof(ahs2_cal_t). */
const struct ahs2_cal *ahs2_core_reference_calibration(void);
uint32_t ahs2_core_calibration_size(void);

/* The equivalence factors (S_dis, S_chg) a step on *cal uses at this SOC: ECMS with its SOC
 * feedback, A-ECMS and ecms-free with the integrator value given; 0 for rb. For measurement (XCP). */
void ahs2_core_factors(const struct ahs2_cal *cal, int32_t strategy, double soc,
                       double integral, double *s_dis, double *s_chg);

/* ECMS's candidate search in eCVT mode 1 or 2 at these factors, as a step on *cal ran it
 * (ecms.ecms_point): the cost of the point it takes (*cost_gps, g/s; not finite when
 * none) and counts[0] candidates evaluated, counts[1] of them feasible and commandable.
 * For measurement (XCP): the decision does not carry them. */
void ahs2_core_ecms_search(const struct ahs2_cal *cal, const ahs2_inputs_t *in, int32_t mode,
                           bool steer, double s_dis, double s_chg, double *cost_gps,
                           uint32_t counts[2]);

/* CRC-32 of the calibration the core was compiled with (Calibration.hash). */
uint32_t ahs2_core_calibration_crc32(void);

/* Size of the structs above, so a foreign caller (ctypes) can check its layout. */
uint32_t ahs2_core_abi(void);

#endif /* AHS2_CORE_H */
