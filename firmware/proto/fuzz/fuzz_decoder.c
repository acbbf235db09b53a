/* libFuzzer harness of the protocol decoder (make fuzz; built with ASan and UBSan).
 *
 * The input is fed twice: byte by byte through wmr_link_feed, and in chunks whose sizes
 * come from the input itself through wmr_link_decode; both must see the same events.
 * Every decoded frame must unpack with the generated unpacker of its id and pack back
 * to the same payload (wmr_msg_roundtrip_ok). Any assertion, sanitizer report, leak or hang is a
 * finding. */
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>

#include "wmr_link.h"

#define CHECK(c) do { if (!(c)) { abort(); } } while (0)

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static wmr_link_decoder_t a, b;
    int events_a[64];
    int na = 0;
    int nb = 0;
    size_t i;
    size_t pos = 0;
    wmr_link_decoder_init(&a);
    wmr_link_decoder_init(&b);
    for (i = 0; i < size; ++i) {
        wmr_link_status_t s = wmr_link_feed(&a, data[i]);
        CHECK(a.n <= sizeof a.buf);
        CHECK(s >= WMR_LINK_E_OVERFLOW && s <= WMR_LINK_FRAME);
        if (s == WMR_LINK_FRAME) {
            CHECK(wmr_msg_known(a.frame.msg_id) && wmr_msg_length_ok(a.frame.msg_id, a.frame.len));
            CHECK(wmr_msg_roundtrip_ok(a.frame.msg_id, a.frame.payload, a.frame.len));
        }
        if (s != WMR_LINK_NONE && na < 64) {
            events_a[na++] = (int)s;
        }
    }
    while (pos < size) {
        size_t used = 0;
        size_t chunk = 1u + (size_t)(data[pos] % 97u);
        wmr_link_status_t s = wmr_link_decode(&b, data + pos, (chunk < size - pos) ? chunk : size - pos, &used);
        CHECK(used >= 1u && used <= chunk);
        pos += used;
        if (s != WMR_LINK_NONE && nb < 64) {
            CHECK(nb < na && events_a[nb] == (int)s);
            ++nb;
        }
    }
    CHECK(nb == na);
    return 0;
}

