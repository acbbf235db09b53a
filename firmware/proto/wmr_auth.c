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
    /* the key block compressed once, not in every tag: two of the five compressions of a
     * signed period (a SENSOR_FRAME checked, a STEP_DIGEST signed); sizes are constants */
    (void)wmr_blake2s_init(&a->keyed, WMR_LINK_TAG, a->key, WMR_AUTH_KEY);
    wmr_blake2s_flush(&a->keyed);
    for (i = 0; i < WMR_AUTH_STREAMS; ++i) {
        a->streams[i].used = 0u;
        a->streams[i].link_id = 0u;
        a->streams[i].last_counter = 0u;
        a->streams[i].last_us = 0u;
    }
    a->no_session = 0;
    a->tx_counter = 0u;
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
    size_t i;
    for (i = 0; i < 4u; ++i) {
        head[i] = (uint8_t)(a->session >> (8u * i));
    }
    wmr_link_header(f, head + 4);
    head[4 + 1] |= (uint8_t)WMR_LINK_SIGNED;  /* the header as sent: the signed flag set */
    tail[0] = f->link_id;
    for (i = 0; i < 6u; ++i) {
        tail[1u + i] = (uint8_t)(f->counter >> (8u * i));
    }
    s = a->keyed;                        /* the key block done: session, header ... follow */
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

void wmr_auth_sign_own(wmr_auth_t *a, wmr_link_frame_t *f)
{
    if (!a->enabled) {
        f->is_signed = 0u;
        return;
    }
    a->tx_counter += 1u;
    f->link_id = (uint8_t)WMR_AUTH_OWN_LINK_ID;
    f->counter = a->tx_counter;
    wmr_auth_sign(a, f);
}

/* The stream of f's link id, or a free one for it; NULL when all are taken. */
static wmr_auth_stream_t *stream_of(wmr_auth_t *a, uint32_t link_id)
{
    size_t i;
    wmr_auth_stream_t *free_one = (wmr_auth_stream_t *)0;
    for (i = 0; i < WMR_AUTH_STREAMS; ++i) {
        wmr_auth_stream_t *s = &a->streams[i];
        if (s->used && s->link_id == link_id) {
            return s;
        }
        if (!s->used && free_one == (wmr_auth_stream_t *)0) {
            free_one = s;
        }
    }
    return free_one;
}

wmr_auth_status_t wmr_auth_check(wmr_auth_t *a, const wmr_link_frame_t *f, uint64_t now_us)
{
    wmr_auth_stream_t *s;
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
    if (f->counter > WMR_AUTH_COUNTER_MAX) {
        return WMR_AUTH_REPLAY;
    }
    if (f->link_id == WMR_AUTH_OWN_LINK_ID) {
        return WMR_AUTH_BOARD_LINK;
    }
    s = stream_of(a, f->link_id);
    if (s == (wmr_auth_stream_t *)0) {
        return WMR_AUTH_STREAMS_FULL;
    }
    if (s->used) {
        uint64_t allowed = (now_us - s->last_us) / WMR_AUTH_COUNTER_US + WMR_AUTH_AHEAD_SLACK;
        if (f->counter <= s->last_counter) {
            return WMR_AUTH_REPLAY;
        }
        if (f->counter - s->last_counter > allowed) {
            return WMR_AUTH_AHEAD;
        }
    }
    s->used = 1u;
    s->link_id = f->link_id;
    s->last_counter = f->counter;
    s->last_us = now_us;
    return WMR_AUTH_OK;
}
