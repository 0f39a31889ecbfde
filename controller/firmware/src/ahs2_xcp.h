/* XCP 1.x slave on CAN for the ECU: the protocol of controller/xcp/slave.py in C.
 *
 * Same commands, memory map and rules as the Python node's slave (docs/xcp.md): CONNECT,
 * DISCONNECT, GET_STATUS, SYNCH, GET_COMM_MODE_INFO, GET_ID, SET_MTA, UPLOAD, SHORT_UPLOAD,
 * DOWNLOAD, BUILD_CHECKSUM (CRC-32) and dynamic DAQ with one event, the control step.
 * MAX_CTO = MAX_DTO = 8, Intel, byte granularity, absolute ODT numbers, no timestamps.
 *
 * Memory (ahs2_xcp_map.h, generated from controller/xcp/memory.py): 0x00010000 the
 * calibration page (ext 0 the working page the master writes, ext 1 the reference page, the
 * compiled calibration, read-only), 0x00020000 the measurements of the last step,
 * 0x00030000 the GET_ID text. The page is the bytes of an ahs2_cal_t (ahs2_cal_page.h).
 *
 * Timing: ahs2_xcp_on_command runs between steps; ahs2_xcp_commit at the step boundary is
 * the only place a DOWNLOAD takes effect (every value written since the last commit
 * complete, the page applied whole or not at all); ahs2_xcp_measure and ahs2_xcp_daq after
 * the step's frames went out. Portable: no OS, no allocation.
 */
#ifndef AHS2_XCP_H
#define AHS2_XCP_H

#include <stdbool.h>
#include <stdint.h>

#include "ahs2_cal_page.h"
#include "ahs2_core.h"
#include "ahs2_xcp_map.h"

#define AHS2_XCP_MAX_CTO (8u)
#define AHS2_XCP_MAX_DAQ (4u)
#define AHS2_XCP_MAX_ODT (32u)       /* ODTs over all lists: DTOs per step at most */
#define AHS2_XCP_MAX_ENTRIES (7u)    /* per ODT: MAX_DTO - 1 bytes, >= 1 byte each */
#define AHS2_XCP_MAX_CHANGES (64u)   /* change records kept (later ones counted) */
#define AHS2_XCP_ID_MAX (64u)

typedef struct {
    uint32_t addr;
    uint8_t ext, size;
} ahs2_xcp_entry_t;

typedef struct {
    uint8_t n;
    ahs2_xcp_entry_t e[AHS2_XCP_MAX_ENTRIES];
} ahs2_xcp_odt_t;

typedef struct {
    uint32_t first_odt, n_odt; /* into ahs2_xcp_t.odt */
    bool has_odts, selected, running;
    uint8_t mode, prescaler, first_pid;
} ahs2_xcp_daq_t;

/* One calibration change, as the Python record: step, characteristic (item + element), old
 * and new value (tables in physical units), or refused. */
typedef struct {
    int64_t step;
    uint32_t item, element;
    double old_value, new_value;
    bool rejected;
} ahs2_xcp_change_t;

typedef struct {
    ahs2_cal_t active;      /* what the core runs (committed) */
    ahs2_cal_t working;     /* the working page the master writes */
    const ahs2_cal_t *reference;
    uint8_t written[AHS2_CAL_PAGE_SIZE]; /* byte written since the last commit */
    bool any_written;
    uint8_t meas[AHS2_XCP_MEAS_SIZE];
    char id[AHS2_XCP_ID_MAX];  /* the GET_ID text, then the event's name */
    uint32_t ident_len, id_len;

    bool connected;
    uint8_t mta_ext;
    uint32_t mta;
    ahs2_xcp_daq_t daq[AHS2_XCP_MAX_DAQ];
    uint32_t n_daq, n_odt;
    ahs2_xcp_odt_t odt[AHS2_XCP_MAX_ODT];
    bool has_ptr;
    uint32_t ptr_list, ptr_odt, ptr_entry;

    uint32_t active_crc;    /* node.calibration_crc: the build's until a change, then the page's */
    ahs2_xcp_change_t changes[AHS2_XCP_MAX_CHANGES];
    uint32_t n_changes, changes_dropped;
    uint32_t commands, daq_steps, dtos;
} ahs2_xcp_t;

/* ident: the GET_ID text (ASCII, truncated to fit). */
void ahs2_xcp_init(ahs2_xcp_t *x, const char *ident);

/* One CTO (len bytes); true and the 8-byte response in res when one is due. */
bool ahs2_xcp_on_command(ahs2_xcp_t *x, const uint8_t *cto, uint32_t len, uint8_t res[8]);

/* The step boundary: the calibration the step about to run reads. */
const ahs2_cal_t *ahs2_xcp_commit(ahs2_xcp_t *x, int64_t step);

/* The step's inputs, decision and internals into the measurement area (only while a
 * master is connected, as the Python node). */
void ahs2_xcp_measure(ahs2_xcp_t *x, int64_t step, int32_t strategy, const ahs2_inputs_t *in,
                      const ahs2_decision_t *d, const ahs2_memory_t *next, uint32_t exec_us);

/* The step event: the running lists' DTOs (8 bytes each) into dto[0..max-1]; their count. */
uint32_t ahs2_xcp_daq(ahs2_xcp_t *x, uint8_t (*dto)[8], uint32_t max);

/* The change records kept (*out, their count returned) and the CRC the measurement
 * node.calibration_crc shows. */
uint32_t ahs2_xcp_changes(const ahs2_xcp_t *x, const ahs2_xcp_change_t **out);

/* commands, DAQ steps, DTOs sent, change records not kept, node.calibration_crc */
void ahs2_xcp_counts(const ahs2_xcp_t *x, uint32_t out[5]);

/* zlib's CRC-32 (XCP_CRC_32). */
uint32_t ahs2_xcp_crc32(const uint8_t *p, uint32_t n);

uint32_t ahs2_xcp_size(void);

#endif /* AHS2_XCP_H */
