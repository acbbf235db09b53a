/* wmr_app: the portable firmware application (no registers: everything goes through
 * boards/board.h).
 *
 *   boot -> IDLE; HELLO (with the reset cause) and the last HardFault record, if any
 *   every control period (board tick, or each SENSOR_FRAME in frames mode):
 *     1. input: raw sensor frame read from the board (encoders, gyro, UWB reports), or
 *        the SENSOR_FRAME or MEASURED_FRAME received from the host (PIL, virtual board)
 *     2. failsafe: RUN with the host link silent beyond link_timeout -> FAULT link_lost
 *     3. wmr_step; PWM compare values and direction bits to the board (0 unless RUN)
 *     4. STEP_RESULT (when enabled), TELEMETRY and HEARTBEAT at their rates, FAULT once
 *        when the controller faults
 *     5. watchdog fed only when the step completed without overrunning its period
 *   between periods: link bytes decoded (bounded per call), commands answered with
 *   ACK/NACK: SET_MODE, SET_PARAMS and SET_TRAJECTORY (IDLE only, validated by the
 *   core's rules, NACK naming the parameter), SET_STREAMS (IDLE only: sensors or
 *   frames mode, STEP_RESULT on or off, TELEMETRY and HEARTBEAT rates, the link timeout
 *   within one period .. 2 s), GET_PARAMS (-> PARAMS), HELLO. A start in sensors mode
 *   is refused (NACK not_ready) while the board misses the IMU, encoders or PWM timer.
 *   With a signing key provisioned (board_key_read), every frame but HELLO and
 *   HEARTBEAT counts only with a valid tag and a fresh counter (wmr_auth.h; else NACK
 *   "not authenticated" or, for frames, dropped; counted), and only authenticated
 *   frames keep the link alive: a stranger's HEARTBEATs cannot hold off the link-loss
 *   failsafe. HELLO is answered to anyone (its session is what a host signs with). */
#ifndef WMR_APP_H
#define WMR_APP_H

#include <stddef.h>
#include <stdint.h>

#include "uwb_dwm.h"
#include "wmr.h"
#include "wmr_auth.h"
#include "wmr_link.h"

typedef struct {
    float link_timeout;         /* s without a valid frame from the host while RUN -> FAULT; 0 = off */
    uint32_t telemetry_every;   /* periods between TELEMETRY frames, 0 = off */
    uint32_t heartbeat_every;   /* periods between HEARTBEAT frames, 0 = off */
    uint32_t step_results;      /* enum step_results: 0 off, 1 a STEP_RESULT, 2 a STEP_DIGEST per step */
    uint32_t frames_drive;      /* 1: steps are driven by SENSOR_FRAMEs from the link */
} wmr_app_config_t;

typedef struct {
    wmr_app_config_t acfg;
    wmr_config_t cfg;
    wmr_ctx_t ctx;
    wmr_link_decoder_t dec;
    uwb_dwm_t uwb;
    wmr_input_t in;
    wmr_output_t out;
    uint16_t tx_seq;
    uint32_t k;                 /* periods since boot */
    uint32_t link_age;          /* periods since the last valid frame from the host */
    uint32_t frame_age;         /* frames mode: periods since the last SENSOR_FRAME */
    uint32_t ticks;             /* frames mode: periods since boot (heartbeat cadence) */
    uint32_t pwm_L, pwm_R;      /* the compare values applied now (what the motors get) */
    int32_t dir_L, dir_R;       /* and the direction bits */
    uint16_t enc_last_L, enc_last_R;   /* sensors mode: the counts read last period */
    wmr_input_t pending;        /* frames mode: the newest SENSOR_FRAME or MEASURED_FRAME of this poll */
    uint32_t frame_pending;     /* 1: pending holds a frame to step */
    uint32_t frames_skipped;    /* frames superseded by a newer one in the same poll */
    uint32_t rx_refused;        /* frames the decoder refused (COBS, length, CRC, ...) */
    wmr_auth_t auth;            /* signing: on when the board has a key */
    wmr_link_frame_t tx_frame;  /* the frame being signed and sent (off the stack) */
    uint32_t auth_refused;      /* frames refused for their signature */
    uint32_t link_timeout_steps;
    uint32_t overruns;          /* periods whose step did not finish before the next tick */
    uint32_t cycles;            /* cost of the last core step (board_cycles) */
    uint32_t cycles_total;      /* cost of the last whole period: input, step, outputs sent */
    uint32_t period_start;      /* board_cycles() when the current period began (frames mode:
                                   the poll that received its SENSOR_FRAME) */
    uint32_t tx_dropped;        /* frames the transmit buffer had no room for */
    int32_t fault_reported;     /* the fault code already sent in a FAULT frame */
    uint16_t fault_exception;   /* the fault record found at boot (HELLO): exception, 0 none */
    uint32_t fault_pc;          /* and its PC */
    uint8_t reset_cause;
    uint64_t clock_us;          /* board_micros extended past its 71-minute wrap (the signing
                                   streams' time), advanced at every poll */
    uint32_t clock_micros;      /* board_micros when it was */
} wmr_app_t;

/* The defaults at boot: link timeout 0.5 s, TELEMETRY every 2 periods (50 Hz at 100 Hz),
 * HEARTBEAT every 20, no STEP_RESULT, sensors read from the board. SET_STREAMS changes
 * them in IDLE. */
void wmr_app_config_default(wmr_app_config_t *acfg);

/* Boot: the core in IDLE with the paper preset; HELLO and any HardFault record sent. */
void wmr_app_init(wmr_app_t *app, const wmr_app_config_t *acfg);

/* Handle what arrived on the link (at most a bounded number of bytes per call). In
 * frames mode each SENSOR_FRAME or MEASURED_FRAME runs one period. */
void wmr_app_poll(wmr_app_t *app);

/* One control period with the board's sensors (sensors mode; main calls it per tick). */
void wmr_app_period(wmr_app_t *app);

/* The main loop body: poll the link, run a period when the tick came. */
void wmr_app_run_once(wmr_app_t *app);

/* Send a LOG frame (level 0 debug ... 3 error); text beyond the message's capacity is cut. */
void wmr_app_log(wmr_app_t *app, uint8_t level, const char *text);

/* LOG text without a libc: append text (or v in decimal) to the NUL-terminated dst of
 * len characters and capacity cap, cut to fit; returns the new length. */
size_t wmr_text_append(char *dst, size_t len, size_t cap, const char *text);
size_t wmr_text_append_u32(char *dst, size_t len, size_t cap, uint32_t v);

#endif /* WMR_APP_H */
