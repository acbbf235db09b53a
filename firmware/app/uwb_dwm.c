/* uwb_dwm: see uwb_dwm.h. */
#include "uwb_dwm.h"

void uwb_dwm_init(uwb_dwm_t *p)
{
    p->state = 0u;
    p->type = 0u;
    p->len = 0u;
    p->n = 0u;
    p->reports = 0u;
    p->malformed = 0u;
}

static int32_t le32(const uint8_t *b)
{
    uint32_t u = (uint32_t)b[0] | ((uint32_t)b[1] << 8) | ((uint32_t)b[2] << 16) | ((uint32_t)b[3] << 24);
    return (u > 0x7FFFFFFFu) ? -1 : (int32_t)u;
}

static int finish(uwb_dwm_t *p, int32_t mm[3])
{
    uint8_t count;
    int i;
    if (p->type != UWB_DWM_RANGES) {
        return 0;
    }
    count = (p->len > 0u) ? p->value[0] : 0u;
    if (p->len == 0u || (unsigned)p->len != 1u + 20u * (unsigned)count || count < 3u) {
        p->malformed += 1u;
        return 0;
    }
    for (i = 0; i < 3; ++i) {
        mm[i] = le32(&p->value[1 + 20 * i + 2]);
    }
    p->reports += 1u;
    return 1;
}

int uwb_dwm_feed(uwb_dwm_t *p, const uint8_t *data, size_t n, int32_t mm[3])
{
    int got = 0;
    size_t i;
    for (i = 0; i < n; ++i) {
        uint8_t b = data[i];
        if (p->state == 0u) {
            p->type = b;
            p->state = 1u;
        } else if (p->state == 1u) {
            p->len = b;
            p->n = 0u;
            p->state = 2u;
            if (b == 0u) {
                got |= finish(p, mm);
                p->state = 0u;
            }
        } else {
            p->value[p->n++] = b;
            if (p->n == p->len) {
                got |= finish(p, mm);
                p->state = 0u;
            }
        }
    }
    return got;
}
