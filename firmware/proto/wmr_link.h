/* wmr_link: framing of the wire protocol (firmware/proto/messages.toml documents it).
 *
 *   frame on the wire = COBS(header | payload [| signature] | crc32c) 0x00
 *   header = version u8, msg_id u8, seq u16, payload length u16 (little-endian);
 *            msg_id bit 7 (WMR_LINK_SIGNED) set when the signature follows the payload
 *   signature = link id u8, counter u48, tag[8] (wmr_auth.h computes and checks it)
 *   crc32c = CRC-32C of everything before it, started from the message's seed
 *
 * Encoder and streaming decoder: no malloc, every buffer bounded and owned by the
 * caller, every failure a distinct status. The decoder resynchronises at the next 0x00
 * after any error. Freestanding C99, the core's warning flags. */
#ifndef WMR_LINK_H
#define WMR_LINK_H

#include <stddef.h>
#include <stdint.h>

#include "wmr_msgs.h"

/* Sizes: header 6 + payload + signature 15 (when signed) + crc 4, COBS adds one byte per
 * 254 and the delimiter. */
#define WMR_LINK_HEADER 6u
#define WMR_LINK_CRC 4u
#define WMR_LINK_SIGNED 0x80u
#define WMR_LINK_TAG 8u
#define WMR_LINK_SIGNATURE (1u + 6u + WMR_LINK_TAG)
#define WMR_LINK_MAX_RAW (WMR_LINK_HEADER + WMR_PROTO_MAX_PAYLOAD + WMR_LINK_SIGNATURE + WMR_LINK_CRC)
#define WMR_LINK_MAX_ENCODED (WMR_LINK_MAX_RAW + WMR_LINK_MAX_RAW / 254u + 2u)

typedef enum {
    WMR_LINK_NONE = 0,        /* no complete frame yet (need more bytes) */
    WMR_LINK_FRAME = 1,       /* a valid frame is in the decoder's frame */
    WMR_LINK_E_COBS = -1,     /* the bytes between two delimiters are not COBS */
    WMR_LINK_E_SHORT = -2,    /* shorter than a header and a CRC */
    WMR_LINK_E_LENGTH = -3,   /* length field disagrees with the frame, or wrong size for the id */
    WMR_LINK_E_UNKNOWN = -4,  /* unknown message id */
    WMR_LINK_E_CRC = -5,      /* CRC mismatch (corruption, or another schema) */
    WMR_LINK_E_VERSION = -6,  /* another protocol version */
    WMR_LINK_E_OVERFLOW = -7  /* longer than the largest frame: dropped up to the next 0x00 */
} wmr_link_status_t;

typedef struct {
    uint8_t msg_id;             /* without WMR_LINK_SIGNED */
    uint16_t seq;
    uint16_t len;
    uint8_t payload[WMR_PROTO_MAX_PAYLOAD];
    uint8_t is_signed;          /* 1: the signature below came with it */
    uint8_t link_id;
    uint64_t counter;           /* 48 bits */
    uint8_t tag[WMR_LINK_TAG];
} wmr_link_frame_t;

typedef struct {
    uint8_t buf[WMR_LINK_MAX_ENCODED];  /* COBS bytes of the frame being received */
    size_t n;                           /* bytes in buf, <= sizeof buf */
    int overflow;                       /* dropping bytes until the next delimiter */
    wmr_link_frame_t frame;             /* the last valid frame */
} wmr_link_decoder_t;

/* CRC-32C (Castagnoli, reflected 0x82F63B78) of data continuing from crc (0 to start):
 * the same convention as the crc32c Python package's crc32c(data, value=crc). */
uint32_t wmr_crc32c(uint32_t crc, const uint8_t *data, size_t n);

/* A 64-bit digest of n bytes for lockstep (STEP_DIGEST), as low and high words: the
 * bytes taken as little-endian 32-bit words (the last zero-padded), each one
 * h = (h ^ w) * FNV-64 prime, h ^= h >> 32, from FNV-64's offset basis. Every stage is
 * a bijection of h, so two inputs of one length that differ in one word always differ
 * in digest; the fold carries high-bit differences (float signs) into the low bits,
 * where a multiplication alone never moves them. A check between deterministic
 * computations, not against an adversary: signing is that. codec.digest64 is the same. */
void wmr_digest64(const uint8_t *data, size_t n, uint32_t out[2]);

/* COBS: encode n bytes into out (no delimiter); returns the encoded length. out must
 * hold n + n / 254 + 1 bytes. */
size_t wmr_cobs_encode(const uint8_t *in, size_t n, uint8_t *out);

/* COBS decode; returns the decoded length, or (size_t)-1 when malformed or when the
 * result would exceed cap. */
size_t wmr_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);

/* A whole frame (COBS bytes and the 0x00 delimiter) into out (cap bytes); returns its
 * length, or 0 when the payload is too long or out too small. */
size_t wmr_link_encode(uint8_t msg_id, uint16_t seq, const uint8_t *payload, size_t len,
                       uint8_t *out, size_t cap);

/* The same for a frame as the decoder gives it, signature included when is_signed. */
size_t wmr_link_encode_frame(const wmr_link_frame_t *f, uint8_t *out, size_t cap);

/* The header bytes of f as they are on the wire (the signed flag included). */
void wmr_link_header(const wmr_link_frame_t *f, uint8_t *header);   /* WMR_LINK_HEADER bytes */

void wmr_link_decoder_init(wmr_link_decoder_t *d);

/* One byte: WMR_LINK_NONE, WMR_LINK_FRAME (d->frame holds it) or an error status. */
wmr_link_status_t wmr_link_feed(wmr_link_decoder_t *d, uint8_t byte);

/* Up to n bytes, stopping after the first frame or error: the status of that event
 * (WMR_LINK_NONE when all n bytes were taken without one); *used = bytes consumed. */
wmr_link_status_t wmr_link_decode(wmr_link_decoder_t *d, const uint8_t *data, size_t n, size_t *used);


#endif /* WMR_LINK_H */
