/* uwb_dwm: a bounded parser of DWM1001-style TLV reports from a UWB tag module.
 *
 * The module sends type-length-value records, type u8, length u8, length value bytes.
 * A range report (type 0x49) holds a count n and n anchor entries of 20 bytes each:
 * anchor address u16, distance u32 (mm, little-endian), quality u8, position 13 bytes.
 * The first three entries are taken as anchors 0, 1, 2. Other records are skipped;
 * a malformed record is dropped and counted. Never more than 255 bytes buffered. */
#ifndef UWB_DWM_H
#define UWB_DWM_H

#include <stddef.h>
#include <stdint.h>

#define UWB_DWM_RANGES 0x49u

typedef struct {
    uint8_t state;          /* 0 type, 1 length, 2 value */
    uint8_t type, len, n;
    uint8_t value[255];
    uint32_t reports, malformed;
} uwb_dwm_t;

void uwb_dwm_init(uwb_dwm_t *p);

/* Feed bytes; returns 1 and fills mm[3] when a complete range report with at least
 * three anchors was parsed (the last one in the bytes given), else 0. */
int uwb_dwm_feed(uwb_dwm_t *p, const uint8_t *data, size_t n, int32_t mm[3]);

#endif /* UWB_DWM_H */
