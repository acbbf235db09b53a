/* keystore: the link's signing key in its own flash sector, written at flash time (make
 * provision KEY=FILE: openocd writes the sector; `wmrtrack keygen --image` makes it), for
 * both STM32F4 boards. The firmware only reads it: board_key_read (board.h).
 *
 * Sector 11 (0x080E0000, 128 KB, RM0090 table 5), kept out of the image by the linker
 * script, so flashing a new image leaves the key and no image carries one:
 *   magic u32 "WKEY" (0x59454B57) | key[32] | crc32c u32 of the 36 bytes before it
 * An erased sector (all 0xFF), a wrong magic or CRC: no key, signing off. */
#ifndef KEYSTORE_H
#define KEYSTORE_H

#include <stdint.h>

#define KEYSTORE_MAGIC 0x59454B57u

typedef struct {
    uint32_t magic;
    uint8_t key[32];
    uint32_t crc;
} keystore_record_t;

#endif /* KEYSTORE_H */
