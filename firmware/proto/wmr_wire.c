/* wmr_wire: see wmr_wire.h. */
#include "wmr_wire.h"

typedef union {
    float f;
    uint32_t u;
} f32_bits_t;

uint32_t wmr_f32_bits(float x)
{
    f32_bits_t b;
    b.f = x;
    return b.u;
}

float wmr_f32_from_bits(uint32_t u)
{
    f32_bits_t b;
    b.u = u;
    return b.f;
}

int16_t wmr_q16(float x, float inv_scale)
{
    float y = x * inv_scale;
    if (!(y == y)) {
        return 0;
    }
    if (y >= 32767.0f) {
        return 32767;
    }
    if (y <= -32768.0f) {
        return -32768;
    }
    return (int16_t)(y + ((y >= 0.0f) ? 0.5f : -0.5f));
}
