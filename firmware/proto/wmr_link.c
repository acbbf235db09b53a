/* wmr_link: see wmr_link.h. */
#include "wmr_link.h"
#include "wmr_crc32c_table.h"

/* Slice-by-4 (Intel, 2006): four bytes folded per step through four generated tables
 * (about 4.5 instructions a byte on the Cortex-M4 against 45 bit by bit; the tables are
 * 4 KiB of flash), bytes one at a time before and after. The words are assembled from
 * bytes, so any alignment of data is fine. tests/test_proto.py holds it to a bitwise
 * CRC-32C and to the crc32c package. */
uint32_t wmr_crc32c(uint32_t crc, const uint8_t *data, size_t n)
{
    const uint32_t (*t)[256] = wmr_crc32c_table;
    crc = ~crc;
    while (n >= 4u) {
        crc ^= (uint32_t)data[0] | ((uint32_t)data[1] << 8) | ((uint32_t)data[2] << 16) | ((uint32_t)data[3] << 24);
        crc = t[3][crc & 0xFFu] ^ t[2][(crc >> 8) & 0xFFu] ^ t[1][(crc >> 16) & 0xFFu] ^ t[0][crc >> 24];
        data += 4;
        n -= 4u;
    }
    while (n > 0u) {
        crc = (crc >> 8) ^ t[0][(crc ^ *data++) & 0xFFu];
        n -= 1u;
    }
    return ~crc;
}

void wmr_digest64(const uint8_t *data, size_t n, uint32_t out[2])
{
    uint64_t h = UINT64_C(0xCBF29CE484222325);     /* FNV-64 offset basis */
    while (n > 0u) {
        uint32_t w;
        if (n >= 4u) {
            w = (uint32_t)data[0] | ((uint32_t)data[1] << 8) | ((uint32_t)data[2] << 16)
                | ((uint32_t)data[3] << 24);
            data += 4;
            n -= 4u;
        } else {
            w = 0u;                                /* the tail, zero-padded */
            while (n > 0u) {
                n -= 1u;
                w |= (uint32_t)data[n] << (8u * n);
            }
        }
        h = (h ^ w) * UINT64_C(0x100000001B3);     /* FNV-64 prime */
        h ^= h >> 32;
    }
    out[0] = (uint32_t)h;
    out[1] = (uint32_t)(h >> 32);
}

/* Canonical COBS (Cheshire and Baker, 1999): a block of 254 non-zero bytes (code 0xFF)
 * that ends the input is not followed by an empty block, so 254 bytes 01..FE encode to
 * FF 01..FE (255 bytes), as the published examples and the Python `cobs` package do. */
size_t wmr_cobs_encode(const uint8_t *in, size_t n, uint8_t *out)
{
    const uint8_t *end = in + n;
    uint8_t *o = out;
    for (;;) {
        uint8_t *code_at = o++;
        const uint8_t *limit = (size_t)(end - in) > 254u ? in + 254 : end;
        while (in < limit && *in != 0u) {
            *o++ = *in++;
        }
        *code_at = (uint8_t)(o - code_at);
        if (in == end) {
            return (size_t)(o - out);  /* a full block that ends the input: no empty block */
        }
        if (*code_at != 0xFFu) {
            ++in;                      /* the zero this block stands for */
        }
    }
}

size_t wmr_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap)
{
    size_t i = 0;
    size_t o = 0;
    while (i < n) {
        size_t code = in[i++];
        size_t k;
        /* the whole block must be in the input and fit the output */
        if (code == 0u || code - 1u > n - i || code - 1u > cap - o) {
            return (size_t)-1;
        }
        for (k = 1; k < code; ++k) {
            uint8_t b = in[i++];
            if (b == 0u) {
                return (size_t)-1;
            }
            out[o++] = b;
        }
        if (code != 0xFFu && i < n) {
            if (o >= cap) {
                return (size_t)-1;
            }
            out[o++] = 0u;
        }
    }
    return o;
}

static void put16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
}

void wmr_link_header(const wmr_link_frame_t *f, uint8_t *header)
{
    header[0] = (uint8_t)WMR_PROTO_VERSION;
    header[1] = (uint8_t)(f->msg_id | (f->is_signed ? WMR_LINK_SIGNED : 0u));
    put16(header + 2, f->seq);
    put16(header + 4, f->len);
}

/* header | payload | signature (sig_len bytes, 0 when unsigned) | crc, COBS, delimiter */
static size_t encode(const uint8_t *header, const uint8_t *payload, size_t len, const uint8_t *sig, size_t sig_len,
                     uint8_t *out, size_t cap)
{
    uint8_t raw[WMR_LINK_MAX_RAW];
    size_t body = len + sig_len;
    size_t n = 0u;
    uint32_t crc;
    size_t i;
    if (len > WMR_PROTO_MAX_PAYLOAD || cap < body + WMR_LINK_HEADER + WMR_LINK_CRC
                                             + (body + WMR_LINK_HEADER + WMR_LINK_CRC) / 254u + 2u) {
        return 0u;
    }
    for (i = 0; i < WMR_LINK_HEADER; ++i) {
        raw[n++] = header[i];
    }
    for (i = 0; i < len; ++i) {
        raw[n++] = payload[i];
    }
    for (i = 0; i < sig_len; ++i) {
        raw[n++] = sig[i];
    }
    crc = wmr_crc32c(wmr_msg_seed((uint8_t)(header[1] & ~WMR_LINK_SIGNED)), raw, n);
    for (i = 0; i < 4u; ++i) {
        raw[n++] = (uint8_t)(crc >> (8u * i));
    }
    n = wmr_cobs_encode(raw, n, out);
    out[n] = 0u;
    return n + 1u;
}

size_t wmr_link_encode_frame(const wmr_link_frame_t *f, uint8_t *out, size_t cap)
{
    uint8_t header[WMR_LINK_HEADER];
    uint8_t sig[WMR_LINK_SIGNATURE];
    size_t i;
    wmr_link_header(f, header);
    if (f->is_signed) {
        sig[0] = f->link_id;
        for (i = 0; i < 6u; ++i) {
            sig[1u + i] = (uint8_t)(f->counter >> (8u * i));
        }
        for (i = 0; i < WMR_LINK_TAG; ++i) {
            sig[7u + i] = f->tag[i];
        }
    }
    return encode(header, f->payload, f->len, sig, f->is_signed ? WMR_LINK_SIGNATURE : 0u, out, cap);
}

size_t wmr_link_encode(uint8_t msg_id, uint16_t seq, const uint8_t *payload, size_t len,
                       uint8_t *out, size_t cap)
{
    uint8_t header[WMR_LINK_HEADER];
    header[0] = (uint8_t)WMR_PROTO_VERSION;
    header[1] = msg_id;
    put16(header + 2, seq);
    put16(header + 4, (uint16_t)len);
    return encode(header, payload, len, (const uint8_t *)0, 0u, out, cap);
}

void wmr_link_decoder_init(wmr_link_decoder_t *d)
{
    d->n = 0u;
    d->overflow = 0;
    d->frame.msg_id = 0u;
    d->frame.seq = 0u;
    d->frame.len = 0u;
    d->frame.is_signed = 0u;
}

static wmr_link_status_t parse(wmr_link_decoder_t *d)
{
    /* room for whatever the buffered COBS bytes decode to, so that a frame whose payload
     * is too long is a length error (as in the Python codec), not a COBS one */
    uint8_t raw[WMR_LINK_MAX_ENCODED];
    size_t n = wmr_cobs_decode(d->buf, d->n, raw, sizeof raw);
    uint16_t len;
    uint32_t crc;
    uint32_t got;
    size_t i;
    uint8_t id;
    size_t sig;
    if (n == (size_t)-1) {
        return WMR_LINK_E_COBS;
    }
    if (n < WMR_LINK_HEADER + WMR_LINK_CRC) {
        return WMR_LINK_E_SHORT;
    }
    id = (uint8_t)(raw[1] & ~WMR_LINK_SIGNED);
    sig = (raw[1] & WMR_LINK_SIGNED) ? WMR_LINK_SIGNATURE : 0u;
    len = (uint16_t)(raw[4] | (uint16_t)(raw[5] << 8));
    if ((size_t)len + sig + WMR_LINK_HEADER + WMR_LINK_CRC != n || n > WMR_LINK_MAX_RAW) {
        return WMR_LINK_E_LENGTH;
    }
    if (!wmr_msg_known(id)) {
        return WMR_LINK_E_UNKNOWN;
    }
    crc = wmr_crc32c(wmr_msg_seed(id), raw, n - WMR_LINK_CRC);
    got = (uint32_t)raw[n - 4u] | ((uint32_t)raw[n - 3u] << 8) | ((uint32_t)raw[n - 2u] << 16)
          | ((uint32_t)raw[n - 1u] << 24);
    if (crc != got) {
        return WMR_LINK_E_CRC;
    }
    if (raw[0] != (uint8_t)WMR_PROTO_VERSION) {
        return WMR_LINK_E_VERSION;
    }
    if (!wmr_msg_length_ok(id, len)) {
        return WMR_LINK_E_LENGTH;
    }
    d->frame.msg_id = id;
    d->frame.seq = (uint16_t)(raw[2] | (uint16_t)(raw[3] << 8));
    d->frame.len = len;
    for (i = 0; i < len; ++i) {
        d->frame.payload[i] = raw[WMR_LINK_HEADER + i];
    }
    d->frame.is_signed = (uint8_t)(sig != 0u);
    if (sig != 0u) {
        const uint8_t *p = raw + WMR_LINK_HEADER + len;
        d->frame.link_id = p[0];
        d->frame.counter = 0u;
        for (i = 0; i < 6u; ++i) {
            d->frame.counter |= (uint64_t)p[1u + i] << (8u * i);
        }
        for (i = 0; i < WMR_LINK_TAG; ++i) {
            d->frame.tag[i] = p[7u + i];
        }
    }
    return WMR_LINK_FRAME;
}

/* A frame ends at its delimiter: what came before it is parsed, everything else is
 * collected (a byte at a time in the loop, no call per byte). */
static wmr_link_status_t end_of_frame(wmr_link_decoder_t *d)
{
    wmr_link_status_t s;
    if (d->overflow) {
        s = WMR_LINK_E_OVERFLOW;
    } else if (d->n == 0u) {
        s = WMR_LINK_NONE;          /* back-to-back delimiters: nothing to report */
    } else {
        s = parse(d);
    }
    d->n = 0u;
    d->overflow = 0;
    return s;
}

wmr_link_status_t wmr_link_decode(wmr_link_decoder_t *d, const uint8_t *data, size_t n, size_t *used)
{
    size_t i;
    size_t k = d->n;                /* (a local: the stores to buf cannot alias it) */
    for (i = 0; i < n; ++i) {
        uint8_t byte = data[i];
        if (byte != 0u) {
            if (k < sizeof d->buf) {
                d->buf[k++] = byte;
            } else {
                d->overflow = 1;    /* the rest up to the delimiter is dropped */
            }
        } else {
            wmr_link_status_t s;
            d->n = k;
            s = end_of_frame(d);
            k = 0u;
            if (s != WMR_LINK_NONE) {
                *used = i + 1u;
                return s;
            }
        }
    }
    d->n = k;
    *used = n;
    return WMR_LINK_NONE;
}

wmr_link_status_t wmr_link_feed(wmr_link_decoder_t *d, uint8_t byte)
{
    size_t used;
    return wmr_link_decode(d, &byte, 1u, &used);
}
