/* wmr_auth: see wmr_auth.h. */
#include "wmr_auth.h"

#include "wmr_blake2s.h"

void wmr_auth_init(wmr_auth_t *a, const uint8_t *key, uint32_t session)
{
    size_t i;
    a->enabled = key != (const uint8_t *)0;
    for (i = 0; i < WMR_AUTH_KEY; ++i) {
        a->key[i] = a->enabled ? key[i] : 0u;
    }
    a->session = session;
    a->last_counter = 0u;
    a->any = 0;
    a->no_session = 0;
}

void wmr_auth_refuse(wmr_auth_t *a)
{
    a->no_session = 1;
}

void wmr_auth_tag(const wmr_auth_t *a, const wmr_link_frame_t *f, uint8_t *tag)
{
    wmr_blake2s_t s;
    uint8_t head[4 + WMR_LINK_HEADER];
    uint8_t tail[7];
    wmr_link_frame_t signed_form = *f;
    size_t i;
    signed_form.is_signed = 1u;             /* the header as sent: the signed flag set */
    for (i = 0; i < 4u; ++i) {
        head[i] = (uint8_t)(a->session >> (8u * i));
    }
    wmr_link_header(&signed_form, head + 4);
    tail[0] = f->link_id;
    for (i = 0; i < 6u; ++i) {
        tail[1u + i] = (uint8_t)(f->counter >> (8u * i));
    }
    (void)wmr_blake2s_init(&s, WMR_LINK_TAG, a->key, WMR_AUTH_KEY);   /* sizes are constants: cannot fail */
    wmr_blake2s_update(&s, head, sizeof head);
    wmr_blake2s_update(&s, f->payload, f->len);
    wmr_blake2s_update(&s, tail, sizeof tail);
    wmr_blake2s_final(&s, tag);
}

void wmr_auth_sign(const wmr_auth_t *a, wmr_link_frame_t *f)
{
    f->is_signed = 1u;
    wmr_auth_tag(a, f, f->tag);
}

wmr_auth_status_t wmr_auth_check(wmr_auth_t *a, const wmr_link_frame_t *f)
{
    uint8_t tag[WMR_LINK_TAG];
    uint8_t diff = 0u;
    size_t i;
    if (!a->enabled) {
        return WMR_AUTH_OK;
    }
    if (a->no_session) {
        return WMR_AUTH_NO_SESSION;
    }
    if (!f->is_signed) {
        return WMR_AUTH_UNSIGNED;
    }
    wmr_auth_tag(a, f, tag);
    for (i = 0; i < WMR_LINK_TAG; ++i) {
        diff |= (uint8_t)(tag[i] ^ f->tag[i]);      /* constant time: no early exit */
    }
    if (diff != 0u) {
        return WMR_AUTH_BAD_TAG;
    }
    if (f->counter > WMR_AUTH_COUNTER_MAX || (a->any && f->counter <= a->last_counter)) {
        return WMR_AUTH_REPLAY;
    }
    a->last_counter = f->counter;
    a->any = 1;
    return WMR_AUTH_OK;
}
