/* AUTOSAR E2E Profile 2 as the bench uses it (dbc/e2e.py, the autosar-e2e library).
 *
 * byte 0: CRC-8H2F (poly 0x2F, init 0xFF, final XOR 0xFF) over bytes 1..7 and then one
 * Data ID byte, DataIDList[counter]; byte 1 low nibble: the alive counter.
 * DataIDList[c] = CRC-8H2F({frame_id >> 8, frame_id & 0xFF, c}).
 * Receiver: E2E_P02Check with MaxDeltaCounter 3, resync after a timeout (dbc/e2e.py
 * E2EReceiver). Portable: <stdint.h>, <stdbool.h> only.
 */
#ifndef AHS2_E2E_H
#define AHS2_E2E_H

#include <stdbool.h>
#include <stdint.h>

#define AHS2_E2E_FRAME_LENGTH (8u)
#define AHS2_E2E_COUNTER_MODULO (16u)
#define AHS2_E2E_MAX_DELTA_COUNTER (3u)

typedef enum {
    AHS2_E2E_OK = 0,
    AHS2_E2E_OK_SOME_LOST,
    AHS2_E2E_INITIAL,
    AHS2_E2E_REPEATED,
    AHS2_E2E_WRONG_SEQUENCE,
    AHS2_E2E_WRONG_CRC
} ahs2_e2e_status_t;

typedef struct {
    int16_t last_counter; /* -1: nothing accepted yet */
    uint8_t lost_data;    /* frames lost before the last OK_SOME_LOST frame */
    uint8_t resyncing;    /* accept the next new counter as INITIAL (after a timeout) */
} ahs2_e2e_receiver_t;

/* Crc_CalculateCRC8H2F with IsFirstCall = TRUE. */
uint8_t ahs2_crc8h2f(const uint8_t *data, uint32_t length);
uint8_t ahs2_e2e_data_id(uint16_t frame_id, uint8_t counter);
/* CRC byte for frame[1..7] and the Data ID of the counter in frame[1]. */
uint8_t ahs2_e2e_crc(const uint8_t frame[AHS2_E2E_FRAME_LENGTH], uint16_t frame_id);
/* Set the counter nibble and write the CRC into byte 0. */
void ahs2_e2e_protect(uint8_t frame[AHS2_E2E_FRAME_LENGTH], uint16_t frame_id, uint8_t counter);
bool ahs2_e2e_crc_ok(const uint8_t frame[AHS2_E2E_FRAME_LENGTH], uint16_t frame_id);

void ahs2_e2e_receiver_reset(ahs2_e2e_receiver_t *rx);
void ahs2_e2e_receiver_resync(ahs2_e2e_receiver_t *rx);
ahs2_e2e_status_t ahs2_e2e_check(ahs2_e2e_receiver_t *rx, uint8_t counter, bool crc_good);
bool ahs2_e2e_usable(ahs2_e2e_status_t status);

#endif /* AHS2_E2E_H */
