/* AUTOSAR E2E Profile 1 for the EHA bench's frames (DATAID_BOTH), header-only, C99.
 * CRC byte 0, alive counter in the low nibble of byte 1 (0..14); the CRC-8 SAE J1850
 * (polynomial 0x1D) runs over the data ID's low and high byte, then bytes 1..len-1,
 * from register 0x00 with no final XOR (P01's chaining of Crc_CalculateCRC8). */
#ifndef EHA_E2E_P01_H
#define EHA_E2E_P01_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

static inline uint8_t eha_p01_crc_step(uint8_t crc, uint8_t byte)
{
    crc ^= byte;
    for (int i = 0; i < 8; i++) {
        crc = (uint8_t)((crc & 0x80u) ? (((unsigned)crc << 1) ^ 0x1Du) : ((unsigned)crc << 1));
    }
    return crc;
}

static inline uint8_t eha_p01_crc(const uint8_t *data, size_t len, uint16_t data_id)
{
    uint8_t crc = eha_p01_crc_step(0x00u, (uint8_t)(data_id & 0xFFu));
    crc = eha_p01_crc_step(crc, (uint8_t)(data_id >> 8));
    for (size_t i = 1; i < len; i++) {
        crc = eha_p01_crc_step(crc, data[i]);
    }
    return crc;
}

/* Sender: call after <msg>_pack(); *counter is this frame's state, starting at 0. */
static inline void eha_p01_protect(uint8_t *data, size_t len, uint16_t data_id, uint8_t *counter)
{
    data[1] = (uint8_t)((data[1] & 0xF0u) | (*counter & 0x0Fu));
    data[0] = eha_p01_crc(data, len, data_id);
    *counter = (uint8_t)((*counter + 1u) % 15u);
}

/* Receiver: true when the CRC and counter range hold; sequence checking is the caller's. */
static inline bool eha_p01_valid(const uint8_t *data, size_t len, uint16_t data_id)
{
    return (data[1] & 0x0Fu) <= 14u && data[0] == eha_p01_crc(data, len, data_id);
}

#endif
