/* wmr_wire: the wire's scalar encodings, below both the messages (wmr_msgs, generated)
 * and the framing (wmr_link): a float's IEEE-754 bits, and the saturating fixed point of
 * the scaled fields. Freestanding C99, the core's warning flags. */
#ifndef WMR_WIRE_H
#define WMR_WIRE_H

#include <stdint.h>

/* float <-> its IEEE-754 bits (every bit kept: NaN payloads, -0) */
uint32_t wmr_f32_bits(float x);
float wmr_f32_from_bits(uint32_t u);

/* round(x * inv_scale) half away from zero, clamped to int16, 0 for NaN */
int16_t wmr_q16(float x, float inv_scale);

#endif /* WMR_WIRE_H */
