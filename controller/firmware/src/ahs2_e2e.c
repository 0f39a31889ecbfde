/* AUTOSAR E2E Profile 2: see ahs2_e2e.h. */
#include "ahs2_e2e.h"

#define CRC8H2F_POLY (0x2Fu)

uint8_t ahs2_crc8h2f(const uint8_t *data, uint32_t length)
{
    uint32_t crc = 0xFFu;
    for (uint32_t i = 0u; i < length; i++) {
        crc ^= data[i];
        for (uint32_t b = 0u; b < 8u; b++) {
            crc = (crc & 0x80u) ? ((crc << 1) ^ CRC8H2F_POLY) : (crc << 1);
            crc &= 0xFFu;
        }
    }
    return (uint8_t)(crc ^ 0xFFu);
}

uint8_t ahs2_e2e_data_id(uint16_t frame_id, uint8_t counter)
{
    const uint8_t id[3] = {(uint8_t)(frame_id >> 8), (uint8_t)(frame_id & 0xFFu),
                           (uint8_t)(counter & 0x0Fu)};
    return ahs2_crc8h2f(id, 3u);
}

uint8_t ahs2_e2e_crc(const uint8_t frame[AHS2_E2E_FRAME_LENGTH], uint16_t frame_id)
{
    uint8_t buf[AHS2_E2E_FRAME_LENGTH];
    for (uint32_t i = 1u; i < AHS2_E2E_FRAME_LENGTH; i++) {
        buf[i - 1u] = frame[i];
    }
    buf[AHS2_E2E_FRAME_LENGTH - 1u] = ahs2_e2e_data_id(frame_id, (uint8_t)(frame[1] & 0x0Fu));
    return ahs2_crc8h2f(buf, AHS2_E2E_FRAME_LENGTH);
}

void ahs2_e2e_protect(uint8_t frame[AHS2_E2E_FRAME_LENGTH], uint16_t frame_id, uint8_t counter)
{
    frame[1] = (uint8_t)((frame[1] & 0xF0u) | (counter & 0x0Fu));
    frame[0] = ahs2_e2e_crc(frame, frame_id);
}

bool ahs2_e2e_crc_ok(const uint8_t frame[AHS2_E2E_FRAME_LENGTH], uint16_t frame_id)
{
    return frame[0] == ahs2_e2e_crc(frame, frame_id);
}

void ahs2_e2e_receiver_reset(ahs2_e2e_receiver_t *rx)
{
    rx->last_counter = -1;
    rx->lost_data = 0u;
    rx->resyncing = 0u;
}

void ahs2_e2e_receiver_resync(ahs2_e2e_receiver_t *rx)
{
    rx->resyncing = (rx->last_counter >= 0) ? 1u : 0u;
    rx->lost_data = 0u;
}

ahs2_e2e_status_t ahs2_e2e_check(ahs2_e2e_receiver_t *rx, uint8_t counter, bool crc_good)
{
    uint32_t delta;
    if (!crc_good) {
        return AHS2_E2E_WRONG_CRC;
    }
    counter &= 0x0Fu;
    if (rx->last_counter < 0) {
        rx->last_counter = counter;
        rx->lost_data = 0u;
        return AHS2_E2E_INITIAL;
    }
    delta = ((uint32_t)counter + AHS2_E2E_COUNTER_MODULO - (uint32_t)rx->last_counter)
            % AHS2_E2E_COUNTER_MODULO;
    if (rx->resyncing && delta != 0u) {
        rx->resyncing = 0u;
        rx->last_counter = counter;
        return AHS2_E2E_INITIAL;
    }
    if (delta == 1u) {
        rx->last_counter = counter;
        rx->lost_data = 0u;
        return AHS2_E2E_OK;
    }
    if (delta == 0u) {
        return AHS2_E2E_REPEATED;
    }
    rx->last_counter = counter;
    if (delta <= AHS2_E2E_MAX_DELTA_COUNTER) {
        rx->lost_data = (uint8_t)(delta - 1u);
        return AHS2_E2E_OK_SOME_LOST;
    }
    rx->lost_data = 0u;
    return AHS2_E2E_WRONG_SEQUENCE;
}

bool ahs2_e2e_usable(ahs2_e2e_status_t status)
{
    return status == AHS2_E2E_OK || status == AHS2_E2E_OK_SOME_LOST || status == AHS2_E2E_INITIAL;
}
