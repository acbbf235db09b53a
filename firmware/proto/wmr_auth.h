/* wmr_auth: authenticated frames from the host, as MAVLink 2 signing does and a little
 * more (docs: README "Signing").
 *
 * A signed frame carries after its payload: link id u8, counter u48, tag[8], where
 *   tag = BLAKE2s-64(key; session u32 | header | payload | link id | counter)
 * with the board's 32-byte secret key, and `session` the board's boot nonce (HELLO
 * reports it): a frame recorded in one session is refused in every other, so a replay
 * across a reset fails too (MAVLink's timestamps do not cover that). Within a session
 * each link id is a stream of its own (MAVLink keeps one per link), up to
 * WMR_AUTH_STREAMS of them (WMR_AUTH_OWN_LINK_ID is the board's own): its counter
 * must increase strictly from frame to frame, and
 * by no more than the board's own time since its last frame allows (the host starts
 * the counter from its clock in 10 us units, MAVLink's timestamp) plus
 * WMR_AUTH_AHEAD_SLACK: one frame from a host whose clock is days fast is refused
 * ("ahead") and cannot lock the owner out. The first frame of a stream sets where it
 * starts; a stream that did start far ahead is left by using another link id (or a
 * reset). A counter at 2^48 - 1 is the last: nothing follows it on that link until the
 * board's next session. The tag is compared in constant time. */
#ifndef WMR_AUTH_H
#define WMR_AUTH_H

#include <stddef.h>
#include <stdint.h>

#include "wmr_blake2s.h"
#include "wmr_link.h"

#define WMR_AUTH_KEY 32u
#define WMR_AUTH_COUNTER_MAX 0xFFFFFFFFFFFFull
#define WMR_AUTH_STREAMS 4u                  /* link ids a session keeps a counter for */
#define WMR_AUTH_COUNTER_US 10u              /* the host's counter ticks every 10 us */
#define WMR_AUTH_AHEAD_SLACK 6000000ull      /* counts: 60 s of a host clock stepping forward */
/* The link id of the board's own frames (it signs them all when it has a key, counting
 * from 1 each session): refused from a host, so that none of the board's frames sent
 * back to it counts as the owner's (a stranger reflecting HEARTBEATs would otherwise
 * keep the link alive), and a host takes only this one from the board, so that none of
 * its own frames sent back to it passes for the board's (a reflected HEARTBEAT of zeroes
 * would read "PWM 0"). */
#define WMR_AUTH_OWN_LINK_ID 255u

/* WMR_AUTH_OK, or why a frame is refused: WMR_AUTH_UNSIGNED (no signature while a key
 * is provisioned), WMR_AUTH_BAD_TAG (wrong key, or a byte changed), WMR_AUTH_REPLAY
 * (counter not above the last accepted one), WMR_AUTH_NO_SESSION (wmr_auth_refuse),
 * WMR_AUTH_AHEAD, WMR_AUTH_STREAMS_FULL, WMR_AUTH_BOARD_LINK (the board's own link id):
 * messages.toml's enum auth, which NACK carries, so the host names them alike. */
typedef int wmr_auth_status_t;

typedef struct {
    uint32_t used;              /* a frame was accepted on this link id this session */
    uint32_t link_id;
    uint64_t last_counter;      /* the highest accepted */
    uint64_t last_us;           /* the board's clock when it was */
} wmr_auth_stream_t;

typedef struct {
    int enabled;                /* a key is provisioned */
    uint8_t key[WMR_AUTH_KEY];
    wmr_blake2s_t keyed;        /* BLAKE2s-64 with the key block compressed: every tag starts here */
    uint32_t session;
    wmr_auth_stream_t streams[WMR_AUTH_STREAMS];
    int no_session;             /* the session may repeat across boots: every frame refused */
    uint64_t tx_counter;        /* the counter of the board's last signed frame */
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

/* Sign f as the board's own frame, when a key is provisioned: link id
 * WMR_AUTH_OWN_LINK_ID, the session's next counter. Without a key f is left unsigned. */
void wmr_auth_sign_own(wmr_auth_t *a, wmr_link_frame_t *f);

/* Check f, received at the board's monotonic clock now_us: WMR_AUTH_OK (and the counter
 * taken) or why it is refused (nothing kept). Without a key, WMR_AUTH_OK for every frame. */
wmr_auth_status_t wmr_auth_check(wmr_auth_t *a, const wmr_link_frame_t *f, uint64_t now_us);

#endif /* WMR_AUTH_H */
