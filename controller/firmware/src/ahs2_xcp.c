/* XCP slave: see ahs2_xcp.h. Each handler mirrors the one of controller/xcp/slave.py. */
#define AHS2_XCP_MAP_DEFINE /* the item table lives here */
#include "ahs2_xcp.h"

#include <math.h>
#include <string.h>

#define CONNECT (0xFFu)
#define DISCONNECT (0xFEu)
#define GET_STATUS (0xFDu)
#define SYNCH (0xFCu)
#define GET_COMM_MODE_INFO (0xFBu)
#define GET_ID (0xFAu)
#define SET_MTA (0xF6u)
#define UPLOAD (0xF5u)
#define SHORT_UPLOAD (0xF4u)
#define BUILD_CHECKSUM (0xF3u)
#define DOWNLOAD (0xF0u)
#define SET_DAQ_PTR (0xE2u)
#define WRITE_DAQ (0xE1u)
#define SET_DAQ_LIST_MODE (0xE0u)
#define START_STOP_DAQ_LIST (0xDEu)
#define START_STOP_SYNCH (0xDDu)
#define GET_DAQ_PROCESSOR_INFO (0xDAu)
#define GET_DAQ_RESOLUTION_INFO (0xD9u)
#define GET_DAQ_EVENT_INFO (0xD7u)
#define FREE_DAQ (0xD6u)
#define ALLOC_DAQ (0xD5u)
#define ALLOC_ODT (0xD4u)
#define ALLOC_ODT_ENTRY (0xD3u)

#define ERR_CMD_SYNCH (0x00)
#define ERR_DAQ_ACTIVE (0x11)
#define ERR_CMD_UNKNOWN (0x20)
#define ERR_CMD_SYNTAX (0x21)
#define ERR_OUT_OF_RANGE (0x22)
#define ERR_WRITE_PROTECTED (0x23)
#define ERR_ACCESS_DENIED (0x24)
#define ERR_MODE_NOT_VALID (0x27)
#define ERR_SEQUENCE (0x29)
#define ERR_DAQ_CONFIG (0x2A)
#define ERR_MEMORY_OVERFLOW (0x30)
#define OK (-1)

#define EXT_WORKING (0u)
#define EXT_REFERENCE (1u)
#define MAX_DTO (8u)
#define MAX_ENTRY_SIZE (MAX_DTO - 1u)
#define EVENT_STEP (0u)

uint32_t ahs2_xcp_size(void)
{
    return (uint32_t)sizeof(ahs2_xcp_t);
}

uint32_t ahs2_xcp_crc32(const uint8_t *p, uint32_t n)
{
    uint32_t crc = 0xFFFFFFFFu;
    for (uint32_t i = 0u; i < n; i++) {
        crc ^= p[i];
        for (uint32_t k = 0u; k < 8u; k++) {
            crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
        }
    }
    return ~crc;
}

void ahs2_xcp_init(ahs2_xcp_t *x, const char *ident)
{
    const char *event = AHS2_XCP_EVENT_NAME;
    uint32_t n = 0u, m = 0u;
    memset(x, 0, sizeof *x);
    x->reference = (const ahs2_cal_t *)ahs2_core_reference_calibration();
    x->active = *x->reference;
    x->working = *x->reference;
    x->active_crc = ahs2_core_calibration_crc32();
    while (ident[n] != '\0' && n + strlen(event) < AHS2_XCP_ID_MAX) {
        x->id[n] = ident[n];
        n++;
    }
    x->ident_len = n;
    while (event[m] != '\0') {
        x->id[n + m] = event[m];
        m++;
    }
    x->id_len = n + m;
}

/* ------------------------------------------------------------------ memory */

static const uint8_t *region(const ahs2_xcp_t *x, uint8_t ext, uint32_t addr, uint32_t n)
{
    const uint64_t a = addr, end = (uint64_t)addr + n;
    if (ext == EXT_WORKING || ext == EXT_REFERENCE) {
        if (a >= AHS2_XCP_CAL_BASE && end <= (uint64_t)AHS2_XCP_CAL_BASE + AHS2_CAL_PAGE_SIZE) {
            const uint8_t *page = (const uint8_t *)((ext == EXT_WORKING) ? &x->working
                                                                          : x->reference);
            return page + (addr - AHS2_XCP_CAL_BASE);
        }
    }
    if (ext == EXT_WORKING) {
        if (a >= AHS2_XCP_MEAS_BASE && end <= (uint64_t)AHS2_XCP_MEAS_BASE + AHS2_XCP_MEAS_SIZE) {
            return x->meas + (addr - AHS2_XCP_MEAS_BASE);
        }
        if (a >= AHS2_XCP_ID_BASE && end <= (uint64_t)AHS2_XCP_ID_BASE + x->id_len) {
            return (const uint8_t *)x->id + (addr - AHS2_XCP_ID_BASE);
        }
    }
    return NULL;
}

static const ahs2_xcp_item_t *item_at(uint32_t offset)
{
    for (uint32_t k = 0u; k < AHS2_XCP_N_ITEMS; k++) {
        const ahs2_xcp_item_t *it = &ahs2_xcp_items[k];
        if (offset >= it->offset && offset < it->offset + it->count * it->elem_size) {
            return it;
        }
    }
    return NULL;
}

static int write_page(ahs2_xcp_t *x, uint8_t ext, uint32_t addr, const uint8_t *data, uint32_t n)
{
    const uint64_t end = (uint64_t)addr + n;
    uint8_t *page = (uint8_t *)&x->working;
    if (ext != EXT_WORKING || addr < AHS2_XCP_CAL_BASE
        || end > (uint64_t)AHS2_XCP_CAL_BASE + AHS2_CAL_PAGE_SIZE) {
        return (ext == EXT_REFERENCE || addr >= AHS2_XCP_MEAS_BASE) ? ERR_WRITE_PROTECTED
                                                                     : ERR_ACCESS_DENIED;
    }
    for (uint32_t k = 0u; k < n; k++) {
        const ahs2_xcp_item_t *it = item_at(addr - AHS2_XCP_CAL_BASE + k);
        if (it != NULL && (it->flags & AHS2_XCP_READ_ONLY) != 0u) {
            return ERR_WRITE_PROTECTED;
        }
    }
    for (uint32_t k = 0u; k < n; k++) {
        const uint32_t off = addr - AHS2_XCP_CAL_BASE + k;
        page[off] = data[k];
        if (item_at(off) != NULL) {
            x->written[off] = 1u;
            x->any_written = true;
        }
    }
    return OK;
}

/* ------------------------------------------------------------------ step boundary */

static double element_value(const ahs2_xcp_item_t *it, const uint8_t *page, uint32_t e)
{
    const uint8_t *p = page + it->offset + e * it->elem_size;
    double d;
    int32_t i32;
    int16_t i16;
    uint16_t u16;
    switch (it->kind) {
    case AHS2_XCP_KIND_F64:
        memcpy(&d, p, sizeof d);
        return d;
    case AHS2_XCP_KIND_I32:
        memcpy(&i32, p, sizeof i32);
        return (double)i32;
    case AHS2_XCP_KIND_I16:
        memcpy(&i16, p, sizeof i16);
        return (double)i16 * it->scale + it->phys_offset;
    case AHS2_XCP_KIND_U16:
        memcpy(&u16, p, sizeof u16);
        return (double)u16 * it->scale + it->phys_offset;
    default:
        return (double)p[0];
    }
}

/* What the C core cannot run: a grid size it compiled its arrays with, a float that is not
 * finite, an enum index without a name. (The Python calibration's own value rules, e.g.
 * soc_min < soc_max, are checked by the Python slave only.) */
static bool refused(const ahs2_xcp_item_t *it, double v)
{
    if ((it->flags & AHS2_XCP_STRUCTURAL) != 0u) {
        return true;
    }
    if (it->kind == AHS2_XCP_KIND_F64 && !isfinite(v)) {
        return true;
    }
    return (it->flags & AHS2_XCP_ENUM) != 0u && v > 1.0;
}

static void record(ahs2_xcp_t *x, int64_t step, uint32_t item, uint32_t e, double old_v,
                   double new_v, bool rejected)
{
    ahs2_xcp_change_t *c;
    if (x->n_changes >= AHS2_XCP_MAX_CHANGES) {
        x->changes_dropped++;
        return;
    }
    c = &x->changes[x->n_changes++];
    c->step = step;
    c->item = item;
    c->element = e;
    c->old_value = old_v;
    c->new_value = new_v;
    c->rejected = rejected;
}

/* Every element written since the last commit complete (a float64 takes two DOWNLOADs). */
static bool complete(const ahs2_xcp_t *x)
{
    for (uint32_t k = 0u; k < AHS2_XCP_N_ITEMS; k++) {
        const ahs2_xcp_item_t *it = &ahs2_xcp_items[k];
        for (uint32_t e = 0u; e < it->count; e++) {
            const uint8_t *w = x->written + it->offset + e * it->elem_size;
            uint32_t n = 0u;
            for (uint32_t b = 0u; b < it->elem_size; b++) {
                n += w[b];
            }
            if (n != 0u && n != it->elem_size) {
                return false;
            }
        }
    }
    return true;
}

const ahs2_cal_t *ahs2_xcp_commit(ahs2_xcp_t *x, int64_t step)
{
    const uint8_t *old_page = (const uint8_t *)&x->active;
    const uint8_t *new_page = (const uint8_t *)&x->working;
    bool bad = false, changed = false;
    uint32_t first = x->n_changes;
    if (!x->any_written || !complete(x)) {
        return &x->active; /* nothing new, or half a value on the page: not yet */
    }
    memset(x->written, 0, sizeof x->written);
    x->any_written = false;
    for (uint32_t k = 0u; k < AHS2_XCP_N_ITEMS; k++) {
        const ahs2_xcp_item_t *it = &ahs2_xcp_items[k];
        for (uint32_t e = 0u; e < it->count; e++) {
            const uint32_t off = it->offset + e * it->elem_size;
            double a, b;
            if (memcmp(old_page + off, new_page + off, it->elem_size) == 0) {
                continue;
            }
            a = element_value(it, old_page, e);
            b = element_value(it, new_page, e);
            bad = bad || refused(it, b);
            changed = true;
            record(x, step, k, e, a, b, false);
        }
    }
    if (bad) { /* refused as a whole, and the page shows again what runs */
        for (uint32_t c = first; c < x->n_changes; c++) {
            x->changes[c].rejected = true;
        }
        x->working = x->active;
        return &x->active;
    }
    x->active = x->working;
    if (changed) { /* a value written equal to the old one changes nothing */
        x->active_crc = ahs2_xcp_crc32((const uint8_t *)&x->active, AHS2_CAL_PAGE_SIZE);
    }
    return &x->active;
}

uint32_t ahs2_xcp_changes(const ahs2_xcp_t *x, const ahs2_xcp_change_t **out)
{
    *out = x->changes;
    return x->n_changes;
}

void ahs2_xcp_counts(const ahs2_xcp_t *x, uint32_t out[5])
{
    out[0] = x->commands;
    out[1] = x->daq_steps;
    out[2] = x->dtos;
    out[3] = x->changes_dropped;
    out[4] = x->active_crc;
}

/* ------------------------------------------------------------------ DAQ */

static bool daq_running(const ahs2_xcp_t *x)
{
    for (uint32_t k = 0u; k < x->n_daq; k++) {
        if (x->daq[k].running) {
            return true;
        }
    }
    return false;
}

static void put_f32(ahs2_xcp_t *x, uint32_t off, double v)
{
    float f = (float)v;
    memcpy(x->meas + off, &f, sizeof f);
}

static void put_u32(ahs2_xcp_t *x, uint32_t off, uint32_t v)
{
    memcpy(x->meas + off, &v, sizeof v);
}

void ahs2_xcp_measure(ahs2_xcp_t *x, int64_t step, int32_t strategy, const ahs2_inputs_t *in,
                      const ahs2_decision_t *d, const ahs2_memory_t *next, uint32_t exec_us)
{
    double s_dis = 0.0, s_chg = 0.0, cost = 0.0;
    uint32_t counts[2] = {0u, 0u};
    const double v[7] = {in->out_torque_req_nm, in->out_speed_radps, in->veh_speed_mps,
                         in->soc, in->batt_voltage_v, in->batt_current_a, in->eng_speed_rpm};
    bool finite = true;
    if (!x->connected) {
        return;
    }
    for (uint32_t k = 0u; k < 7u; k++) {
        finite = finite && isfinite(v[k]);
    }
    if (finite) {
        ahs2_core_factors(&x->active, strategy, in->soc, next->soc_error_integral, &s_dis,
                          &s_chg);
    }
    put_u32(x, AHS2_XCP_M_STEP, (uint32_t)step);
    put_f32(x, AHS2_XCP_M_STRATEGY_S_DIS, s_dis);
    put_f32(x, AHS2_XCP_M_STRATEGY_S_CHG, s_chg);
    /* cost and candidate counts are not in the decision: the step's candidate search again,
     * after the command went out (as the Python node does), for an engine-on eCVT point */
    if (finite && (strategy == AHS2_STRATEGY_ECMS || strategy == AHS2_STRATEGY_AECMS
                   || strategy == AHS2_STRATEGY_ECMS_FREE)
        && d->engine_on && (d->mode == 1 || d->mode == 2)) {
        ahs2_core_ecms_search(&x->active, in, d->mode,
                              (d->reason_flags & AHS2_REASON_FLAG_STEER) != 0u, s_dis, s_chg,
                              &cost, counts);
    }
    put_f32(x, AHS2_XCP_M_STRATEGY_COST_GPS, isfinite(cost) ? cost : 0.0);
    put_u32(x, AHS2_XCP_M_STRATEGY_CANDIDATES_EVALUATED, counts[0]);
    put_u32(x, AHS2_XCP_M_STRATEGY_CANDIDATES_FEASIBLE, counts[1]);
    put_f32(x, AHS2_XCP_M_STRATEGY_AECMS_INTEGRAL, next->soc_error_integral);
    x->meas[AHS2_XCP_M_CHOSEN_ENGINE_ON] = d->engine_on;
    x->meas[AHS2_XCP_M_CHOSEN_MODE] = (uint8_t)d->mode;
    put_f32(x, AHS2_XCP_M_CHOSEN_ENGINE_SPEED_RPM, d->engine_speed_rpm);
    put_f32(x, AHS2_XCP_M_CHOSEN_ENGINE_TORQUE_NM, d->engine_torque_nm);
    x->meas[AHS2_XCP_M_CHOSEN_FALLBACK] = d->fallback;
    put_u32(x, AHS2_XCP_M_NODE_EXEC_TIME_US, exec_us);
    put_u32(x, AHS2_XCP_M_NODE_CALIBRATION_CRC, x->active_crc);
    put_f32(x, AHS2_XCP_M_IN_OUT_TORQUE_REQ_NM, in->out_torque_req_nm);
    put_f32(x, AHS2_XCP_M_IN_OUT_SPEED_RADPS, in->out_speed_radps);
    put_f32(x, AHS2_XCP_M_IN_VEH_SPEED_MPS, in->veh_speed_mps);
    put_f32(x, AHS2_XCP_M_IN_SOC, in->soc);
    put_f32(x, AHS2_XCP_M_IN_BATT_VOLTAGE_V, in->batt_voltage_v);
    put_f32(x, AHS2_XCP_M_IN_BATT_CURRENT_A, in->batt_current_a);
    x->meas[AHS2_XCP_M_IN_ENGINE_ON] = in->engine_on;
    x->meas[AHS2_XCP_M_IN_MODE] = (uint8_t)in->mode;
    put_f32(x, AHS2_XCP_M_IN_ENG_SPEED_RPM, in->eng_speed_rpm);
}

uint32_t ahs2_xcp_daq(ahs2_xcp_t *x, uint8_t (*dto)[8], uint32_t max)
{
    uint32_t n = 0u;
    if (!x->connected || !daq_running(x)) {
        return 0u;
    }
    x->daq_steps++;
    for (uint32_t k = 0u; k < x->n_daq; k++) {
        const ahs2_xcp_daq_t *d = &x->daq[k];
        if (!d->running || (x->daq_steps - 1u) % (d->prescaler ? d->prescaler : 1u) != 0u) {
            continue;
        }
        for (uint32_t o = 0u; o < d->n_odt && n < max; o++) {
            const ahs2_xcp_odt_t *odt = &x->odt[d->first_odt + o];
            uint32_t at = 1u;
            memset(dto[n], 0, 8u);
            dto[n][0] = (uint8_t)(d->first_pid + o);
            for (uint32_t e = 0u; e < odt->n; e++) {
                const ahs2_xcp_entry_t *en = &odt->e[e];
                const uint8_t *src = region(x, en->ext, en->addr, en->size);
                if (src != NULL && at + en->size <= 8u) {
                    memcpy(&dto[n][at], src, en->size);
                }
                at += en->size;
            }
            n++;
        }
    }
    x->dtos += n;
    return n;
}

/* ------------------------------------------------------------------ commands */

typedef struct {
    const uint8_t *c;
    uint32_t len;
    uint8_t *body; /* res + 1 */
    uint32_t n;    /* body bytes */
} cmd_t;

static uint16_t u16_at(const uint8_t *c, uint32_t i)
{
    return (uint16_t)(c[i] | (uint16_t)(c[i + 1u] << 8));
}

static uint32_t u32_at(const uint8_t *c, uint32_t i)
{
    return (uint32_t)c[i] | (uint32_t)c[i + 1u] << 8 | (uint32_t)c[i + 2u] << 16
           | (uint32_t)c[i + 3u] << 24;
}

static void put_body(cmd_t *m, const uint8_t *b, uint32_t n)
{
    memcpy(m->body + m->n, b, n);
    m->n += n;
}

static void put_body_u32(cmd_t *m, uint32_t v)
{
    const uint8_t b[4] = {(uint8_t)v, (uint8_t)(v >> 8), (uint8_t)(v >> 16), (uint8_t)(v >> 24)};
    put_body(m, b, 4u);
}

static void stop_all(ahs2_xcp_t *x)
{
    for (uint32_t k = 0u; k < x->n_daq; k++) {
        x->daq[k].running = false;
        x->daq[k].selected = false;
    }
}

static int upload_from(ahs2_xcp_t *x, cmd_t *m, uint8_t ext, uint32_t addr, uint32_t n)
{
    const uint8_t *src;
    if (n < 1u || n > AHS2_XCP_MAX_CTO - 1u) {
        return ERR_OUT_OF_RANGE;
    }
    src = region(x, ext, addr, n);
    if (src == NULL) {
        return ERR_ACCESS_DENIED;
    }
    put_body(m, src, n);
    x->mta_ext = ext;
    x->mta = addr + n;
    return OK;
}

static int checksum(ahs2_xcp_t *x, cmd_t *m)
{
    const uint32_t n = u32_at(m->c, 4u);
    const uint8_t *src = region(x, x->mta_ext, x->mta, n);
    const uint8_t head[3] = {0x09u, 0u, 0u}; /* XCP_CRC_32 */
    if (src == NULL) {
        return ERR_ACCESS_DENIED;
    }
    put_body(m, head, 3u);
    put_body_u32(m, ahs2_xcp_crc32(src, n));
    x->mta += n;
    return OK;
}

static int daq_list(const ahs2_xcp_t *x, const uint8_t *c, ahs2_xcp_daq_t **d)
{
    const uint32_t number = u16_at(c, 2u);
    if (number >= x->n_daq) {
        return ERR_OUT_OF_RANGE;
    }
    *d = (ahs2_xcp_daq_t *)&x->daq[number];
    return OK;
}

static int alloc(ahs2_xcp_t *x, const uint8_t *c, uint8_t pid)
{
    ahs2_xcp_daq_t *d;
    int r;
    if (pid == ALLOC_DAQ) {
        const uint32_t n = u16_at(c, 2u);
        if (x->n_daq > 0u) {
            return ERR_SEQUENCE;
        }
        if (n > AHS2_XCP_MAX_DAQ) {
            return ERR_MEMORY_OVERFLOW;
        }
        memset(x->daq, 0, sizeof x->daq);
        x->n_daq = n;
        return OK;
    }
    if ((r = daq_list(x, c, &d)) != OK) {
        return r;
    }
    if (pid == ALLOC_ODT) {
        if (d->has_odts && d->n_odt > 0u) {
            return ERR_SEQUENCE;
        }
        if (x->n_odt + c[4] > AHS2_XCP_MAX_ODT) {
            return ERR_MEMORY_OVERFLOW;
        }
        d->first_odt = x->n_odt;
        d->n_odt = c[4];
        d->has_odts = true;
        memset(&x->odt[x->n_odt], 0, c[4] * sizeof x->odt[0]);
        x->n_odt += c[4];
        return OK;
    }
    /* ALLOC_ODT_ENTRY */
    if (c[4] >= d->n_odt) {
        return ERR_OUT_OF_RANGE;
    }
    if (c[5] > AHS2_XCP_MAX_ENTRIES) {
        return ERR_MEMORY_OVERFLOW;
    }
    memset(&x->odt[d->first_odt + c[4]], 0, sizeof x->odt[0]);
    x->odt[d->first_odt + c[4]].n = c[5];
    return OK;
}

static int set_daq_ptr(ahs2_xcp_t *x, const uint8_t *c)
{
    ahs2_xcp_daq_t *d;
    int r = daq_list(x, c, &d);
    if (r != OK) {
        return r;
    }
    if (c[4] >= d->n_odt || c[5] >= x->odt[d->first_odt + c[4]].n) {
        return ERR_OUT_OF_RANGE;
    }
    x->has_ptr = true;
    x->ptr_list = u16_at(c, 2u);
    x->ptr_odt = c[4];
    x->ptr_entry = c[5];
    return OK;
}

static int write_daq(ahs2_xcp_t *x, const uint8_t *c)
{
    ahs2_xcp_daq_t *d;
    ahs2_xcp_odt_t *odt;
    const uint8_t size = c[2], ext = c[3];
    const uint32_t addr = u32_at(c, 4u);
    uint32_t used = 0u;
    if (!x->has_ptr) {
        return ERR_SEQUENCE;
    }
    d = &x->daq[x->ptr_list];
    if (d->running) {
        return ERR_DAQ_ACTIVE;
    }
    if (c[1] != 0xFFu || size < 1u || size > MAX_ENTRY_SIZE) {
        return ERR_OUT_OF_RANGE; /* no bit-wise entries */
    }
    odt = &x->odt[d->first_odt + x->ptr_odt];
    if (x->ptr_entry >= odt->n) {
        return ERR_OUT_OF_RANGE;
    }
    for (uint32_t e = 0u; e < odt->n; e++) {
        used += (e != x->ptr_entry) ? odt->e[e].size : 0u;
    }
    if (used + size > MAX_DTO - 1u) {
        return ERR_DAQ_CONFIG;
    }
    if (region(x, ext, addr, size) == NULL) {
        return ERR_ACCESS_DENIED; /* the entry must be readable memory */
    }
    odt->e[x->ptr_entry].addr = addr;
    odt->e[x->ptr_entry].ext = ext;
    odt->e[x->ptr_entry].size = size;
    x->ptr_entry++;
    x->has_ptr = x->ptr_entry < odt->n;
    return OK;
}

static int set_daq_list_mode(ahs2_xcp_t *x, const uint8_t *c)
{
    ahs2_xcp_daq_t *d;
    int r = daq_list(x, c, &d);
    if (r != OK) {
        return r;
    }
    if (u16_at(c, 4u) != EVENT_STEP) {
        return ERR_OUT_OF_RANGE;
    }
    if ((c[1] & 0x12u) != 0u) { /* timestamps or STIM: not offered */
        return ERR_MODE_NOT_VALID;
    }
    d->mode = c[1];
    d->prescaler = (c[6] > 1u) ? c[6] : 1u;
    return OK;
}

static int start_stop_daq_list(ahs2_xcp_t *x, cmd_t *m)
{
    ahs2_xcp_daq_t *d;
    const uint8_t mode = m->c[1];
    const uint32_t number = u16_at(m->c, 2u);
    uint32_t pid = 0u;
    int r = daq_list(x, m->c, &d);
    if (r != OK) {
        return r;
    }
    if (mode > 2u) {
        return ERR_MODE_NOT_VALID;
    }
    for (uint32_t o = 0u; mode != 0u && o < d->n_odt; o++) {
        const ahs2_xcp_odt_t *odt = &x->odt[d->first_odt + o];
        for (uint32_t e = 0u; e < odt->n; e++) {
            if (odt->e[e].size == 0u) {
                return ERR_DAQ_CONFIG; /* an entry never written */
            }
        }
    }
    for (uint32_t k = 0u; k < number; k++) {
        pid += x->daq[k].n_odt; /* absolute ODT numbers, list by list */
    }
    d->first_pid = (uint8_t)pid;
    if (mode == 0u) {
        d->running = false;
        d->selected = false;
    } else if (mode == 1u) {
        d->running = true;
    } else {
        d->selected = true;
    }
    put_body(m, &d->first_pid, 1u);
    return OK;
}

static int start_stop_synch(ahs2_xcp_t *x, uint8_t mode)
{
    if (mode == 0u) {
        stop_all(x);
        return OK;
    }
    if (mode > 2u) {
        return ERR_MODE_NOT_VALID;
    }
    for (uint32_t k = 0u; k < x->n_daq; k++) {
        if (x->daq[k].selected) {
            x->daq[k].running = mode == 1u;
            x->daq[k].selected = false;
        }
    }
    return OK;
}

static int info(ahs2_xcp_t *x, cmd_t *m, uint8_t pid)
{
    if (pid == CONNECT) { /* CAL/PAG + DAQ; Intel, byte granularity, optional info */
        const uint8_t b[7] = {0x05u, 0x80u, AHS2_XCP_MAX_CTO, MAX_DTO, 0u, 1u, 1u};
        x->connected = true;
        put_body(m, b, 7u);
    } else if (pid == GET_STATUS) {
        const uint8_t b[5] = {daq_running(x) ? 0x40u : 0u, 0u, 0u, 0u, 0u};
        put_body(m, b, 5u);
    } else if (pid == GET_COMM_MODE_INFO) { /* no block modes, no interleaving, driver 1.0 */
        const uint8_t b[7] = {0u, 0u, 0u, 0u, 0u, 0u, 0x10u};
        put_body(m, b, 7u);
    } else if (pid == GET_DAQ_PROCESSOR_INFO) { /* dynamic, prescaler, 4 lists, 1 event */
        const uint8_t b[7] = {0x03u, AHS2_XCP_MAX_DAQ, 0u, 1u, 0u, 0u, 0u};
        put_body(m, b, 7u);
    } else if (pid == GET_DAQ_RESOLUTION_INFO) {
        const uint8_t b[7] = {1u, MAX_ENTRY_SIZE, 1u, 0u, 0u, 0u, 0u};
        put_body(m, b, 7u);
    } else { /* GET_DAQ_EVENT_INFO: DAQ, 255 lists, name length, cycle 100 x 1 ms */
        const uint8_t b[6] = {0x04u, 0xFFu, (uint8_t)(x->id_len - x->ident_len), 100u, 6u, 0u};
        if (u16_at(m->c, 2u) != EVENT_STEP) {
            return ERR_OUT_OF_RANGE;
        }
        x->mta_ext = EXT_WORKING;
        x->mta = AHS2_XCP_ID_BASE + x->ident_len;
        put_body(m, b, 6u);
    }
    return OK;
}

/* Bytes of the CTO each command reads; a shorter one is a syntax error. */
static uint32_t needs(uint8_t pid)
{
    switch (pid) {
    case SET_MTA: case SHORT_UPLOAD: case BUILD_CHECKSUM: case WRITE_DAQ:
        return 8u;
    case SET_DAQ_LIST_MODE:
        return 7u;
    case ALLOC_ODT_ENTRY: case SET_DAQ_PTR: case ALLOC_ODT:
        return 6u;
    case ALLOC_DAQ: case START_STOP_DAQ_LIST: case GET_DAQ_EVENT_INFO:
        return 4u;
    case GET_ID: case UPLOAD: case DOWNLOAD: case START_STOP_SYNCH:
        return 2u;
    default:
        return 1u;
    }
}

static int dispatch(ahs2_xcp_t *x, cmd_t *m)
{
    const uint8_t *c = m->c;
    const uint8_t pid = c[0];
    if (m->len < needs(pid)) {
        return ERR_CMD_SYNTAX;
    }
    switch (pid) {
    case CONNECT: case GET_STATUS: case GET_COMM_MODE_INFO: case GET_DAQ_PROCESSOR_INFO:
    case GET_DAQ_RESOLUTION_INFO: case GET_DAQ_EVENT_INFO:
        return info(x, m, pid);
    case DISCONNECT:
        x->connected = false;
        stop_all(x);
        return OK;
    case GET_ID: {
        const uint8_t head[3] = {0u, 0u, 0u};
        put_body(m, head, 3u);
        put_body_u32(m, (c[1] == 0u) ? x->ident_len : 0u); /* only ASCII text is known */
        if (c[1] == 0u) {
            x->mta_ext = EXT_WORKING;
            x->mta = AHS2_XCP_ID_BASE;
        }
        return OK;
    }
    case SET_MTA:
        x->mta_ext = c[3];
        x->mta = u32_at(c, 4u);
        return OK;
    case UPLOAD:
        return upload_from(x, m, x->mta_ext, x->mta, c[1]);
    case SHORT_UPLOAD:
        return upload_from(x, m, c[3], u32_at(c, 4u), c[1]);
    case DOWNLOAD: {
        int r;
        if (c[1] < 1u || c[1] > AHS2_XCP_MAX_CTO - 2u || m->len < 2u + c[1]) {
            return ERR_OUT_OF_RANGE;
        }
        if ((r = write_page(x, x->mta_ext, x->mta, c + 2, c[1])) == OK) {
            x->mta += c[1];
        }
        return r;
    }
    case BUILD_CHECKSUM:
        return checksum(x, m);
    case FREE_DAQ:
        stop_all(x);
        x->n_daq = 0u;
        x->n_odt = 0u;
        x->has_ptr = false;
        return OK;
    case ALLOC_DAQ: case ALLOC_ODT: case ALLOC_ODT_ENTRY:
        return alloc(x, c, pid);
    case SET_DAQ_PTR:
        return set_daq_ptr(x, c);
    case WRITE_DAQ:
        return write_daq(x, c);
    case SET_DAQ_LIST_MODE:
        return set_daq_list_mode(x, c);
    case START_STOP_DAQ_LIST:
        return start_stop_daq_list(x, m);
    case START_STOP_SYNCH:
        return start_stop_synch(x, c[1]);
    default:
        return (pid == SYNCH) ? ERR_CMD_SYNCH : ERR_CMD_UNKNOWN;
    }
}

bool ahs2_xcp_on_command(ahs2_xcp_t *x, const uint8_t *cto, uint32_t len, uint8_t res[8])
{
    uint8_t c[8] = {0u};
    cmd_t m;
    int r;
    if (len == 0u) {
        return false;
    }
    if (!x->connected && cto[0] != CONNECT) {
        return false; /* XCP: a slave not connected answers nothing but CONNECT */
    }
    memcpy(c, cto, (len < 8u) ? len : 8u);
    x->commands++;
    memset(res, 0, 8u);
    m.c = c;
    m.len = len;
    m.body = res + 1;
    m.n = 0u;
    r = dispatch(x, &m);
    if (r != OK) {
        memset(res, 0, 8u);
        res[0] = 0xFEu;
        res[1] = (uint8_t)r;
    } else {
        res[0] = 0xFFu;
    }
    return true;
}
