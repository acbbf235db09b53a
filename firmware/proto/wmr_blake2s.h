/* wmr_blake2s: BLAKE2s (RFC 7693), keyed, for the link's message authentication.
 *
 * Why BLAKE2s: its keyed mode is a MAC by construction (one pass, no HMAC wrapping, so
 * half the compressions of HMAC-SHA-256 on a short frame), it works on 32-bit words
 * (the Cortex-M4's own), it is small, and Python's hashlib has it for the host
 * (hashlib.blake2s(data, key=..., digest_size=...)). Freestanding C99: no malloc, no
 * libc; checked against RFC 7693's test vector and against hashlib (tests/test_signing.py). */
#ifndef WMR_BLAKE2S_H
#define WMR_BLAKE2S_H

#include <stddef.h>
#include <stdint.h>

#define WMR_BLAKE2S_BLOCK 64u
#define WMR_BLAKE2S_MAX_OUT 32u
#define WMR_BLAKE2S_MAX_KEY 32u

typedef struct {
    uint32_t h[8];
    uint32_t t[2];                      /* bytes compressed so far */
    uint8_t buf[WMR_BLAKE2S_BLOCK];
    size_t n;                           /* bytes in buf */
    size_t outlen;
} wmr_blake2s_t;

/* outlen 1..32 bytes, keylen 0..32 (key may be NULL when 0); 0, or -1 for bad sizes. */
int wmr_blake2s_init(wmr_blake2s_t *s, size_t outlen, const uint8_t *key, size_t keylen);
void wmr_blake2s_update(wmr_blake2s_t *s, const uint8_t *data, size_t n);
void wmr_blake2s_final(wmr_blake2s_t *s, uint8_t *out);

/* Compress a full buffered block now, as the next update would, so that a state taken
 * right after a keyed init has its key block done once for every message that follows
 * (wmr_auth keeps one per key). Only for a state more data will follow: a full last
 * block must stay buffered for final. */
void wmr_blake2s_flush(wmr_blake2s_t *s);

/* One call: out = BLAKE2s-outlen(key; data). 0, or -1 for bad sizes. */
int wmr_blake2s(uint8_t *out, size_t outlen, const uint8_t *key, size_t keylen, const uint8_t *data, size_t n);

#endif /* WMR_BLAKE2S_H */
