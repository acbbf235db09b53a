/* wmr_auth: authenticated frames from the host, as MAVLink 2 signing does and a little
 * more (docs: README "Signing").
 *
 * A signed frame carries after its payload: link id u8, counter u48, tag[8], where
 *   tag = BLAKE2s-64(key; session u32 | header | payload | link id | counter)
 * with the board's 32-byte secret key, and `session` the board's boot nonce (HELLO
 * reports it): a frame recorded in one session is refused in every other, so a replay
 * across a reset fails too (MAVLink's timestamps do not cover that). Within a session
 * the counter must increase strictly from frame to frame; the host starts it from its
 * clock in 10 us units (MAVLink's timestamp), so a restarted host continues above
 * what it sent before. A counter at 2^48 - 1 is the last: nothing follows it until the
 * board's next session. The tag is compared in constant time. */
#ifndef WMR_AUTH_H
#define WMR_AUTH_H

#include <stddef.h>
#include <stdint.h>

#include "wmr_link.h"

#define WMR_AUTH_KEY 32u
#define WMR_AUTH_COUNTER_MAX 0xFFFFFFFFFFFFull

/* WMR_AUTH_OK, or why a frame is refused: WMR_AUTH_UNSIGNED (no signature while a key
 * is provisioned), WMR_AUTH_BAD_TAG (wrong key, or a byte changed), WMR_AUTH_REPLAY
 * (counter not above the last accepted one), WMR_AUTH_NO_SESSION (wmr_auth_refuse):
 * messages.toml's enum auth, which NACK carries, so the host names them alike. */
typedef int wmr_auth_status_t;

typedef struct {
    int enabled;                /* a key is provisioned */
    uint8_t key[WMR_AUTH_KEY];
    uint32_t session;
    uint64_t last_counter;      /* the highest accepted this session */
    int any;                    /* a frame was accepted this session */
    int no_session;             /* the session may repeat across boots: every frame refused */
} wmr_auth_t;

/* key NULL: no key, every frame passes unchecked. */
void wmr_auth_init(wmr_auth_t *a, const uint8_t *key, uint32_t session);

/* The board could not draw a session that never repeats (no RNG, no nonce from its
 * launcher): with a key, every frame is refused from now on (WMR_AUTH_NO_SESSION), as a
 * session that repeats after a reboot lets a recorded one replay. Without a key,
 * nothing changes (nothing is checked). */
void wmr_auth_refuse(wmr_auth_t *a);

/* f's tag under a's key and session (whatever f->tag holds). */
void wmr_auth_tag(const wmr_auth_t *a, const wmr_link_frame_t *f, uint8_t *tag);   /* WMR_LINK_TAG bytes */

/* Sign f (link id and counter as set): its tag computed, is_signed set. */
void wmr_auth_sign(const wmr_auth_t *a, wmr_link_frame_t *f);

/* Check f: WMR_AUTH_OK (and the counter taken) or why it is refused. Without a key,
 * WMR_AUTH_OK for every frame. */
wmr_auth_status_t wmr_auth_check(wmr_auth_t *a, const wmr_link_frame_t *f);

#endif /* WMR_AUTH_H */
