/* wmr_app: see wmr_app.h. */
#include "wmr_app.h"

#include "board.h"
#include "wmr_msgs.h"
#include "wmr_version.h"

#define POLL_BYTES 256u    /* link bytes handled per poll: bounded work between periods */

/* A wheel is "driven" above this share of full duty: its encoder must count then. */
#define ENC_DRIVEN_DIVISOR 4u       /* compare value > arr / 4: more than 25 % duty */

#define LINK_TIMEOUT_DEFAULT 0.5f   /* s; also what an out-of-range link_timeout falls back to */

/* The period the board runs, s, as float32. */
static float board_Ts(void)
{
    return (float)board_period_us() * 1e-6f;
}

/* The link-loss timer in whole periods. The timeout is the image's own (never the host's)
 * and bounded: outside [one period, 5 s] the default applies, so no build
 * setting can switch the failsafe off. */
static uint32_t link_timeout_steps(const wmr_app_config_t *acfg)
{
    float t = acfg->link_timeout;
    if (!(t >= board_Ts() && t <= 5.0f)) {
        t = LINK_TIMEOUT_DEFAULT;
    }
    return wmr_whole_steps(t / board_Ts());
}

void wmr_app_config_default(wmr_app_config_t *acfg)
{
    acfg->link_timeout = LINK_TIMEOUT_DEFAULT;
    acfg->telemetry_every = 2u;
    acfg->heartbeat_every = 20u;
    acfg->step_results = 0u;
    acfg->frames_drive = 0u;
}

static void send_frame(wmr_app_t *app, uint8_t id, const uint8_t *payload, size_t len)
{
    uint8_t out[WMR_LINK_MAX_ENCODED];
    size_t n;
    if (app->auth.enabled) {
        /* with a key the board signs everything it sends (its own link id, its own
         * counter), so that a host on a shared radio cannot be fooled by a forged "PWM 0";
         * the frame lives in app, not on this stack */
        wmr_link_frame_t *f = &app->tx_frame;
        size_t i;
        f->msg_id = id;
        f->seq = app->tx_seq;
        f->len = (uint16_t)len;
        for (i = 0; i < len; ++i) {
            f->payload[i] = payload[i];
        }
        wmr_auth_sign_own(&app->auth, f);
        n = wmr_link_encode_frame(f, out, sizeof out);
    } else {
        n = wmr_link_encode(id, app->tx_seq, payload, len, out, sizeof out);
    }
    app->tx_seq = (uint16_t)(app->tx_seq + 1u);
    if (n == 0u || board_link_write(out, n) != n) {
        app->tx_dropped += 1u;
    }
}

/* The last step's STEP_RESULT payload into p; returns its length. */
static size_t pack_step_result(const wmr_app_t *app, uint8_t *p)
{
    wmr_msg_step_result_t m;
    wmr_msg_step_result_from_c(&m, &app->out);
    m.k = app->in.k;
    m.cycles = app->cycles;
    m.cycles_total = app->cycles_total;
    return wmr_msg_step_result_pack(&m, p);
}

static void send_ack(wmr_app_t *app, uint16_t seq, uint8_t id)
{
    wmr_msg_ack_t m;
    uint8_t p[WMR_PROTO_MAX_PAYLOAD];
    m.seq = seq;
    m.msg_id = id;
    send_frame(app, WMR_MSG_ACK, p, wmr_msg_ack_pack(&m, p));
}

static void send_nack(wmr_app_t *app, uint16_t seq, uint8_t id, uint8_t reason, uint16_t detail)
{
    wmr_msg_nack_t m;
    uint8_t p[WMR_PROTO_MAX_PAYLOAD];
    m.seq = seq;
    m.msg_id = id;
    m.reason = reason;
    m.detail = detail;
    send_frame(app, WMR_MSG_NACK, p, wmr_msg_nack_pack(&m, p));
}

static uint8_t saturate_u8(uint32_t n)
{
    return (uint8_t)((n < 0xFFu) ? n : 0xFFu);
}

/* HELLO, with the challenge of the request it answers (0 at boot): a keyed board signs
 * it, so a host that sent a fresh challenge knows the reply is this boot's. */
static void send_hello(wmr_app_t *app, uint32_t challenge)
{
    wmr_msg_hello_t m;
    uint8_t p[WMR_PROTO_MAX_PAYLOAD];
    const char *name = board_name();
    uint16_t n = 0u;
    m.proto_version = (uint8_t)WMR_PROTO_VERSION;
    m.fw_version = (uint16_t)WMR_FW_VERSION;
    m.schema_hash = WMR_SCHEMA_HASH;
    m.capabilities = (uint32_t)(WMR_CAPABILITY_MEASURED_FRAMES | WMR_CAPABILITY_RAW_FRAMES
                                | WMR_CAPABILITY_STEP_RESULTS | WMR_CAPABILITY_TELEMETRY
                                | WMR_CAPABILITY_STEP_DIGESTS
                                | (app->auth.enabled ? WMR_CAPABILITY_SIGNING | WMR_CAPABILITY_SIGNED_FRAMES : 0));
    m.session = app->auth.session;
    m.reset_cause = app->reset_cause;
    m.period_us = board_period_us();
    m.pwm_arr = (uint16_t)board_pwm_arr();
    m.baud = board_link_baud();
    m.input = (uint8_t)(app->acfg.frames_drive ? WMR_INPUT_FRAMES : WMR_INPUT_SENSORS);
    m.step_results = (uint8_t)app->acfg.step_results;   /* bounded by SET_STREAMS */
    m.telemetry_every = saturate_u8(app->acfg.telemetry_every);
    m.heartbeat_every = saturate_u8(app->acfg.heartbeat_every);
    m.link_timeout_ms = (uint16_t)(app->link_timeout_steps * (board_period_us() / 1000u));
    m.missing = (uint16_t)board_missing();
    m.fault_exception = app->fault_exception;
    m.fault_pc = app->fault_pc;
    m.challenge = challenge;
    while (name[n] != '\0' && n < sizeof m.board) {
        m.board[n] = name[n];
        ++n;
    }
    m.board_len = n;
    send_frame(app, WMR_MSG_HELLO, p, wmr_msg_hello_pack(&m, p));
}

void wmr_app_log(wmr_app_t *app, uint8_t level, const char *text)
{
    wmr_msg_log_t m;
    uint8_t p[WMR_PROTO_MAX_PAYLOAD];
    uint16_t n = 0u;
    while (text[n] != '\0' && n < sizeof m.text) {
        m.text[n] = text[n];
        ++n;
    }
    m.level = level;
    m.text_len = n;
    send_frame(app, WMR_MSG_LOG, p, wmr_msg_log_pack(&m, p));
}

size_t wmr_text_append(char *dst, size_t len, size_t cap, const char *text)
{
    while (*text != '\0' && len + 1u < cap) {
        dst[len++] = *text++;
    }
    dst[len] = '\0';
    return len;
}

size_t wmr_text_append_u32(char *dst, size_t len, size_t cap, uint32_t v)
{
    char digits[11];
    size_t d = sizeof digits - 1u;
    digits[d] = '\0';
    do {
        digits[--d] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v != 0u);
    return wmr_text_append(dst, len, cap, digits + d);
}

static size_t append_hex(char *dst, size_t len, size_t cap, const char *label, uint32_t v)
{
    static const char digits[] = "0123456789abcdef";
    char hex[9];
    int i;
    for (i = 0; i < 8; ++i) {
        hex[i] = digits[(v >> (28 - 4 * i)) & 0xFu];
    }
    hex[8] = '\0';
    len = wmr_text_append(dst, len, cap, label);
    return wmr_text_append(dst, len, cap, hex);
}

/* The record the fault handler left before its reset, as one error LOG:
 * "hardfault pc=... lr=... xpsr=... cfsr=... hfsr=... bfar=..." (or "nmi", "irq <n>",
 * "exception <n>" for the other vectors that end in the handler). */
static void report_fault_record(wmr_app_t *app, const board_fault_record_t *rec)
{
    board_fault_record_t r = *rec;
    char text[128];
    size_t len = 0u;
    if (r.exception == 3u) {
        len = wmr_text_append(text, len, sizeof text, "hardfault");
    } else if (r.exception == 2u) {
        len = wmr_text_append(text, len, sizeof text, "nmi");
    } else if (r.exception >= 16u) {
        len = wmr_text_append(text, len, sizeof text, "irq ");
        len = wmr_text_append_u32(text, len, sizeof text, r.exception - 16u);
    } else {
        len = wmr_text_append(text, len, sizeof text, "exception ");
        len = wmr_text_append_u32(text, len, sizeof text, r.exception);
    }
    len = append_hex(text, len, sizeof text, " pc=", r.pc);
    len = append_hex(text, len, sizeof text, " lr=", r.lr);
    len = append_hex(text, len, sizeof text, " xpsr=", r.xpsr);
    len = append_hex(text, len, sizeof text, " cfsr=", r.cfsr);
    len = append_hex(text, len, sizeof text, " hfsr=", r.hfsr);
    (void)append_hex(text, len, sizeof text, " bfar=", r.bfar);     /* the last field: its end unused */
    wmr_app_log(app, 3u, text);
}

/* The only way the application drives the wheels: what it applies, it also remembers
 * (HEARTBEAT reports it). */
static void apply_pwm(wmr_app_t *app, uint32_t compare_L, int dir_L, uint32_t compare_R, int dir_R)
{
    board_pwm_set(compare_L, dir_L, compare_R, dir_R);
    app->pwm_L = compare_L;
    app->pwm_R = compare_R;
    app->dir_L = dir_L;
    app->dir_R = dir_R;
}

void wmr_app_init(wmr_app_t *app, const wmr_app_config_t *acfg)
{
    app->acfg = *acfg;
    wmr_config_default(&app->cfg);
    app->cfg.Ts = board_Ts();                  /* the board's timing and PWM scale */
    app->cfg.pwm.arr = board_pwm_arr();
    /* the defaults on the board's timing validate (test_app holds it for every board) */
    (void)wmr_init(&app->ctx, &app->cfg, (wmr_param_t *)0);
    wmr_link_decoder_init(&app->dec);
    uwb_dwm_init(&app->uwb);
    app->tx_seq = 0u;
    app->k = 0u;
    app->link_age = 0u;
    app->clock_micros = board_micros();
    app->clock_us = app->clock_micros;
    app->link_timeout_steps = link_timeout_steps(acfg);
    app->overruns = 0u;
    app->cycles = 0u;
    app->cycles_total = 0u;
    app->period_start = 0u;
    app->tx_dropped = 0u;
    app->fault_reported = WMR_FAULT_NONE;
    app->reset_cause = board_reset_cause();
    {
        static const wmr_output_t none;        /* GET_STEP_RESULT before any step: zeros */
        app->out = none;
    }
    app->in.k = 0u;
    app->in.kind = WMR_FRAME_RAW;
    app->frame_age = 0u;
    app->ticks = 0u;
    app->frame_pending = 0u;
    app->frames_skipped = 0u;
    app->rx_refused = 0u;
    app->auth_refused = 0u;
    {
        uint8_t key[WMR_AUTH_KEY];
        uint32_t session = 0u;
        int fresh = board_random32(&session);
        wmr_auth_init(&app->auth, board_key_read(key) ? key : (const uint8_t *)0, session);
        if (!fresh) {
            wmr_auth_refuse(&app->auth);       /* a session that may repeat: signed mode refused */
        }
    }
    app->enc_last_L = app->enc_last_R = 0u;
    apply_pwm(app, 0u, 0, 0u, 0);
    {
        /* the record is taken (cleared) once; HELLO keeps its exception and PC for a host
         * that asks later, the LOG tells the whole record once */
        board_fault_record_t r;
        int have = board_fault_record_take(&r);
        static const uint8_t delimiter = 0u;
        app->fault_exception = (uint16_t)(have ? r.exception : 0u);
        app->fault_pc = have ? r.pc : 0u;
        /* a delimiter first: a reset that cut a frame short left its head on the line,
         * and the host's decoder would join it to this HELLO and lose both (the virtual
         * HIL's reset tests found it); an empty frame is nothing to any decoder */
        (void)board_link_write(&delimiter, 1u);
        send_hello(app, 0u);
        if (have) {
            report_fault_record(app, &r);
        }
    }
}

/* The board owns its timing and PWM scale: a configuration may only repeat them (Ts to
 * within 1 ppm of the board's period), never change them. */
static wmr_param_t board_mismatch(const wmr_config_t *cand)
{
    float Ts = board_Ts();
    float d = cand->Ts - Ts;
    if (!(d <= 1e-6f * Ts && -d <= 1e-6f * Ts)) {
        return WMR_P_TS;
    }
    if (cand->pwm.arr != board_pwm_arr()) {
        return WMR_P_PWM_ARR;
    }
    return WMR_P_NONE;
}

/* Apply a candidate configuration: IDLE only, on the board's timing, validated by the core. */
static void apply_config(wmr_app_t *app, const wmr_config_t *cand, uint16_t seq, uint8_t id)
{
    wmr_param_t bad = WMR_P_NONE;
    if (app->ctx.mode != WMR_MODE_IDLE) {
        send_nack(app, seq, id, WMR_NACK_REASON_MODE, 0u);
        return;
    }
    bad = board_mismatch(cand);
    if (bad != WMR_P_NONE) {
        send_nack(app, seq, id, WMR_NACK_REASON_PARAM, (uint16_t)bad);
        return;
    }
    if (wmr_validate(cand, &bad) != WMR_OK) {
        send_nack(app, seq, id, WMR_NACK_REASON_PARAM, (uint16_t)bad);
        return;
    }
    app->cfg = *cand;
    (void)wmr_init(&app->ctx, &app->cfg, (wmr_param_t *)0);    /* cannot fail: validated above */
    app->link_timeout_steps = link_timeout_steps(&app->acfg);
    send_ack(app, seq, id);
}

static void step(wmr_app_t *app);

/* The peripherals a start with the board's sensors needs: without them it would drive
 * blind (no IMU, no encoders) or not at all (no PWM timer). */
#define SENSORS_NEED (WMR_PERIPHERAL_IMU | WMR_PERIPHERAL_ENCODERS | WMR_PERIPHERAL_PWM)

/* SET_STREAMS, IDLE only: every field within its bounds (else NACK "invalid field" with
 * the field's index in the message), so no stream setting switches the link-loss
 * failsafe off: its timeout stays within one period .. 2 s. */
static void apply_streams(wmr_app_t *app, const wmr_msg_set_streams_t *m, uint16_t seq)
{
    uint32_t period_ms = board_period_us() / 1000u;
    int bad = -1;
    if (app->ctx.mode != WMR_MODE_IDLE) {
        send_nack(app, seq, WMR_MSG_SET_STREAMS, WMR_NACK_REASON_MODE, 0u);
        return;
    }
    if (m->input > WMR_INPUT_FRAMES) {
        bad = 0;
    } else if (m->step_results > WMR_STEP_RESULTS_DIGEST) {
        bad = 1;
    } else if (m->heartbeat_every < 1u || m->heartbeat_every > 100u) {
        bad = 3;
    } else if (m->link_timeout_ms < period_ms || m->link_timeout_ms > 2000u) {
        bad = 4;
    }
    if (bad >= 0) {
        send_nack(app, seq, WMR_MSG_SET_STREAMS, WMR_NACK_REASON_FIELD, (uint16_t)bad);
        return;
    }
    app->acfg.frames_drive = m->input == WMR_INPUT_FRAMES ? 1u : 0u;
    app->acfg.step_results = m->step_results;
    app->acfg.telemetry_every = m->telemetry_every;
    app->acfg.heartbeat_every = m->heartbeat_every;
    app->acfg.link_timeout = (float)m->link_timeout_ms * 1e-3f;
    app->link_timeout_steps = link_timeout_steps(&app->acfg);
    app->frame_pending = 0u;
    app->frame_age = 0u;
    send_ack(app, seq, WMR_MSG_SET_STREAMS);
}

/* Whether a frame may act, and whether it keeps the link alive. Without a key every
 * valid frame does both. With one, every frame needs a valid tag and a fresh counter
 * (the commands, the sensor stream, and the reads of the configuration and the results,
 * which are the owner's to read) except two open to anyone: HELLO, as its session is
 * what a host signs with, and HEARTBEAT, which nothing answers; only an authenticated
 * frame is liveness. (ArduPilot drops unsigned messages but RADIO_STATUS.) */
static int admit(wmr_app_t *app, const wmr_link_frame_t *f)
{
    wmr_auth_status_t s = wmr_auth_check(&app->auth, f, app->clock_us);
    int open_to_anyone = f->msg_id == WMR_MSG_HELLO || f->msg_id == WMR_MSG_HEARTBEAT;
    if (s == WMR_AUTH_OK) {
        app->link_age = 0u;
        return 1;
    }
    if ((s == WMR_AUTH_UNSIGNED || s == WMR_AUTH_NO_SESSION) && open_to_anyone) {
        return 1;
    }
    app->auth_refused += 1u;
    if (!open_to_anyone && f->msg_id != WMR_MSG_SENSOR_FRAME && f->msg_id != WMR_MSG_MEASURED_FRAME) {
        send_nack(app, f->seq, f->msg_id, WMR_NACK_REASON_UNAUTHENTICATED, (uint16_t)s);
    }
    return 0;
}

/* SET_MODE: 0 stop (outputs off at once), 1 start (refused while a fault is latched or a
 * sensor the run needs is missing), 2 reset. */
static void set_mode(wmr_app_t *app, const wmr_link_frame_t *f)
{
    wmr_msg_set_mode_t m;
    (void)wmr_msg_set_mode_unpack(&m, f->payload, f->len);     /* cannot fail: see handle() */
    if (m.mode == 0u) {
        wmr_stop(&app->ctx);
        apply_pwm(app, 0u, 0, 0u, 0);      /* at once, whether or not another step follows */
    } else if (m.mode == 1u) {
        if (app->ctx.mode == WMR_MODE_FAULT) {
            /* a latched fault is cleared only by reset: starting would silently do nothing */
            send_nack(app, f->seq, f->msg_id, WMR_NACK_REASON_FAULT_LATCHED, (uint16_t)app->ctx.fault);
            return;
        }
        if (!app->acfg.frames_drive && (board_missing() & SENSORS_NEED) != 0u) {
            send_nack(app, f->seq, f->msg_id, WMR_NACK_REASON_NOT_READY,
                      (uint16_t)(board_missing() & SENSORS_NEED));
            return;
        }
        if (wmr_start(&app->ctx) != WMR_OK) {
            send_nack(app, f->seq, f->msg_id, WMR_NACK_REASON_NOT_READY, 0u);
            return;
        }
        app->link_age = 0u;
        app->frame_age = 0u;
    } else if (m.mode == 2u) {
        wmr_reset(&app->ctx);
        apply_pwm(app, 0u, 0, 0u, 0);
        app->fault_reported = WMR_FAULT_NONE;
    } else {
        send_nack(app, f->seq, f->msg_id, WMR_NACK_REASON_MALFORMED, 0u);
        return;
    }
    send_ack(app, f->seq, f->msg_id);
}

/* SENSOR_FRAME or MEASURED_FRAME (frames mode only): a poll steps only its newest frame
 * (latest wins, the others counted), after every command it carried, so no flood keeps a
 * command waiting behind it. Unpacked here into the step's input rather than the whole
 * frame copied (its payload buffer is the largest message's). A MEASURED_FRAME is the
 * SENSOR_FRAME of kind measured whose raw fields are zero, in fewer bytes. */
static void take_frame(wmr_app_t *app, const wmr_link_frame_t *f)
{
    static const wmr_input_t zero;      /* every field 0, whatever wmr_input_t holds */
    if (!app->acfg.frames_drive) {
        return;
    }
    if (app->frame_pending) {
        app->frames_skipped += 1u;
    }
    if (f->msg_id == WMR_MSG_MEASURED_FRAME) {
        wmr_msg_measured_frame_t m;
        (void)wmr_msg_measured_frame_unpack(&m, f->payload, f->len);     /* see handle() */
        app->pending = zero;
        app->pending.kind = (uint32_t)WMR_FRAME_MEASURED;
        wmr_msg_measured_frame_to_c(&m, &app->pending);
    } else {
        wmr_msg_sensor_frame_t m;
        (void)wmr_msg_sensor_frame_unpack(&m, f->payload, f->len);
        wmr_msg_sensor_frame_to_c(&m, &app->pending);
    }
    app->frame_pending = 1u;
    app->frame_age = 0u;
}

/* One admitted frame. Its unpack cannot fail: the link's decoder refused every frame
 * whose length is not its message's (wmr_msg_length_ok), so a status is not looked
 * at twice. */
static void handle(wmr_app_t *app, const wmr_link_frame_t *f)
{
    uint8_t p[WMR_PROTO_MAX_PAYLOAD];
    if (!admit(app, f)) {
        return;
    }
    switch (f->msg_id) {
    case WMR_MSG_SET_MODE:
        set_mode(app, f);
        break;
    case WMR_MSG_SET_PARAMS: {
        /* the candidate in the case's own scope: it shares its stack with the other cases' */
        wmr_msg_set_params_t m;
        wmr_config_t cand = app->cfg;
        (void)wmr_msg_set_params_unpack(&m, f->payload, f->len);
        wmr_msg_set_params_to_c(&m, &cand);
        apply_config(app, &cand, f->seq, f->msg_id);
        break;
    }
    case WMR_MSG_SET_TRAJECTORY: {
        wmr_msg_set_trajectory_t m;
        wmr_config_t cand = app->cfg;
        (void)wmr_msg_set_trajectory_unpack(&m, f->payload, f->len);
        wmr_msg_set_trajectory_to_c(&m, &cand);
        apply_config(app, &cand, f->seq, f->msg_id);
        break;
    }
    case WMR_MSG_SET_STREAMS: {
        wmr_msg_set_streams_t m;
        (void)wmr_msg_set_streams_unpack(&m, f->payload, f->len);
        apply_streams(app, &m, f->seq);
        break;
    }
    case WMR_MSG_GET_PARAMS: {
        wmr_msg_params_t m;
        wmr_msg_params_from_c(&m, &app->cfg);
        send_frame(app, WMR_MSG_PARAMS, p, wmr_msg_params_pack(&m, p));
        send_ack(app, f->seq, f->msg_id);
        break;
    }
    case WMR_MSG_GET_STEP_RESULT:
        /* read-only: the whole state behind the last STEP_DIGEST (all zero before a step) */
        send_frame(app, WMR_MSG_STEP_RESULT, p, pack_step_result(app, p));
        send_ack(app, f->seq, f->msg_id);
        break;
    case WMR_MSG_HELLO: {
        wmr_msg_hello_t m;
        (void)wmr_msg_hello_unpack(&m, f->payload, f->len);
        send_hello(app, m.challenge);
        break;
    }
    case WMR_MSG_SENSOR_FRAME:
    case WMR_MSG_MEASURED_FRAME:
        take_frame(app, f);
        break;
    default:            /* HEARTBEAT and replies: liveness only */
        break;
    }
}

/* board_micros wraps after 71 minutes; the main loop polls far more often than that */
static void advance_clock(wmr_app_t *app)
{
    uint32_t now = board_micros();
    app->clock_us += (uint32_t)(now - app->clock_micros);
    app->clock_micros = now;
}

/* Returns the bytes it handled. */
static size_t poll_link(wmr_app_t *app)
{
    uint8_t buf[POLL_BYTES];
    uint32_t t0 = board_cycles();
    size_t n = board_link_read(buf, sizeof buf);
    size_t pos = 0u;
    advance_clock(app);                 /* the time the signing streams judge these frames by */
    while (pos < n) {
        size_t used = 0u;
        wmr_link_status_t s = wmr_link_decode(&app->dec, buf + pos, n - pos, &used);
        pos += used;
        if (s == WMR_LINK_FRAME) {
            handle(app, &app->dec.frame);
        } else if (s != WMR_LINK_NONE) {
            app->rx_refused += 1u;     /* a refused frame is not liveness: link_age runs on */
        }
    }
    if (app->frame_pending) {
        app->frame_pending = 0u;
        app->period_start = t0;        /* frames mode: the period is this poll, receiving included */
        app->in = app->pending;
        step(app);
    }
    return n;
}

void wmr_app_poll(wmr_app_t *app)
{
    (void)poll_link(app);       /* the bytes handled: what only the idle loop's timing uses */
}

static uint16_t saturate_u16(uint32_t n)
{
    return (uint16_t)((n < 0xFFFFu) ? n : 0xFFFFu);
}

static void send_heartbeat(wmr_app_t *app)
{
    uint8_t p[WMR_PROTO_MAX_PAYLOAD];
    wmr_msg_heartbeat_t m;
    m.uptime_ms = board_micros() / 1000u;
    m.mode = (uint8_t)app->ctx.mode;
    m.fault = (uint8_t)app->ctx.fault;
    m.overruns = saturate_u16(app->overruns);
    m.tx_dropped = saturate_u16(app->tx_dropped);
    m.pwm_L = app->pwm_L;
    m.pwm_R = app->pwm_R;
    m.dir = (uint8_t)((app->dir_L != 0 ? 1u : 0u) | (app->dir_R != 0 ? 2u : 0u));
    m.frames_skipped = saturate_u16(app->frames_skipped);
    m.rx_dropped = saturate_u16(board_link_rx_dropped());
    m.rx_refused = saturate_u16(app->rx_refused);
    m.auth_refused = saturate_u16(app->auth_refused);
    send_frame(app, WMR_MSG_HEARTBEAT, p, wmr_msg_heartbeat_pack(&m, p));
}

/* STEP_RESULT's payload from this byte on is what a STEP_DIGEST digests: all but k,
 * cycles and cycles_total, its first three fields (u32 each), which a host's models do
 * not compute (test_proto.py holds the schema to it). */
#define STEP_DIGEST_START 12u

static void send_step_digest(wmr_app_t *app, uint8_t *p)
{
    wmr_msg_step_digest_t m;
    uint32_t d[2];
    size_t n = pack_step_result(app, p);
    wmr_digest64(p + STEP_DIGEST_START, n - STEP_DIGEST_START, d);
    m.k = app->in.k;
    m.cycles = app->cycles;
    m.cycles_total = app->cycles_total;
    m.mode = (uint8_t)app->ctx.mode;
    m.fault = (uint8_t)app->ctx.fault;
    m.digest_lo = d[0];
    m.digest_hi = d[1];
    send_frame(app, WMR_MSG_STEP_DIGEST, p, wmr_msg_step_digest_pack(&m, p));
}

static void send_outputs(wmr_app_t *app)
{
    uint8_t p[WMR_PROTO_MAX_PAYLOAD];
    if (app->acfg.step_results == WMR_STEP_RESULTS_FULL) {
        send_frame(app, WMR_MSG_STEP_RESULT, p, pack_step_result(app, p));
    } else if (app->acfg.step_results == WMR_STEP_RESULTS_DIGEST) {
        send_step_digest(app, p);
    }
    if (app->acfg.telemetry_every != 0u && app->k % app->acfg.telemetry_every == 0u) {
        wmr_msg_telemetry_t m;
        wmr_msg_telemetry_from_c(&m, &app->out);
        m.k = app->in.k;
        m.cycles = app->cycles;
        send_frame(app, WMR_MSG_TELEMETRY, p, wmr_msg_telemetry_pack(&m, p));
    }
    /* (in frames mode the heartbeat keeps the tick's cadence: link_tick sends it) */
    if (!app->acfg.frames_drive && app->acfg.heartbeat_every != 0u && app->k % app->acfg.heartbeat_every == 0u) {
        send_heartbeat(app);
    }
    if (app->ctx.fault != WMR_FAULT_NONE && app->ctx.fault != app->fault_reported) {
        static const char reason[] = "controller fault";
        wmr_msg_fault_t m;
        uint16_t i;
        m.code = (uint8_t)app->ctx.fault;
        m.step = app->in.k;
        for (i = 0u; i < sizeof reason - 1u; ++i) {
            m.reason[i] = reason[i];
        }
        m.reason_len = (uint16_t)(sizeof reason - 1u);
        send_frame(app, WMR_MSG_FAULT, p, wmr_msg_fault_pack(&m, p));
        app->fault_reported = app->ctx.fault;
    }
}

/* One period with app->in prepared. */
static void step(wmr_app_t *app)
{
    uint32_t t0 = board_cycles();
    if (app->link_timeout_steps != 0u && app->ctx.mode == WMR_MODE_RUN
        && app->link_age > app->link_timeout_steps) {
        wmr_force_fault(&app->ctx, WMR_FAULT_LINK_LOST);
    }
    /* its one error (a frame kind it does not know) cannot arise: this file sets the kind */
    (void)wmr_step(&app->ctx, &app->in, &app->out);
    apply_pwm(app, app->out.pwmL, (int)app->out.dirL, app->out.pwmR, (int)app->out.dirR);
    app->cycles = board_cycles() - t0;
    send_outputs(app);
    app->cycles_total = board_cycles() - app->period_start;
    app->k += 1u;
}

/* One tick of the link-loss timer: RUN with a silent host beyond the timeout faults
 * the controller; in frames mode (no step without a frame) the outputs go to zero here. */
static void link_tick(wmr_app_t *app)
{
    if (app->link_age < 0x40000000u) {
        app->link_age += 1u;
    }
    if (!app->acfg.frames_drive) {
        return;
    }
    if (app->frame_age < 0x40000000u) {
        app->frame_age += 1u;
    }
    app->ticks += 1u;
    if (app->ctx.mode == WMR_MODE_RUN && (app->link_age > app->link_timeout_steps
                                          || app->frame_age > app->link_timeout_steps)) {
        /* a silent host, or one that keeps the link alive but sends no input: the PWM
         * of the last step must not stay on */
        wmr_force_fault(&app->ctx, app->link_age > app->link_timeout_steps ? WMR_FAULT_LINK_LOST
                                                                           : WMR_FAULT_STALE_INPUT);
        app->period_start = board_cycles();
        step(app);                     /* in FAULT: outputs 0, reported with the last input's k */
    }
    if (app->acfg.heartbeat_every != 0u && app->ticks % app->acfg.heartbeat_every == 0u) {
        send_heartbeat(app);
    }
}

/* An encoder cannot report its own death (a cut wire, a loose magnet, a stalled wheel
 * all read as a count that stops): a wheel that was driven above a quarter of full duty
 * through the whole period just ended and whose count did not change makes this
 * period's encoder sample stale, and the front-end's enc_timeout turns a run of stale
 * samples into the stale_encoder fault. Below that duty a wheel may rightly rest. */
static uint8_t encoders_counting(wmr_app_t *app, uint16_t left, uint16_t right)
{
    uint32_t driven = board_pwm_arr() / ENC_DRIVEN_DIVISOR;
    int frozen = (app->pwm_L > driven && left == app->enc_last_L)
                 || (app->pwm_R > driven && right == app->enc_last_R);
    app->enc_last_L = left;
    app->enc_last_R = right;
    return (uint8_t)(frozen ? 0u : 1u);
}

/* A period's UART bytes from the UWB module at most: 115200 baud carry 144 bytes in
 * 10 ms, so four chunks of 64 drain a period's worth with room for a late tick. */
#define UWB_CHUNKS_PER_PERIOD 4u

void wmr_app_period(wmr_app_t *app)
{
    wmr_raw_t *r = &app->in.raw;
    int32_t mm[3];
    uint8_t uwb[64];
    size_t n;
    uint32_t chunk;
    app->period_start = board_cycles();
    app->in.k = app->k;
    app->in.kind = WMR_FRAME_RAW;
    board_encoders_read(&r->enc_L, &r->enc_R);
    r->enc_fresh = encoders_counting(app, r->enc_L, r->enc_R);
    r->imu_fresh = (uint8_t)(board_imu_read(&r->gyro_zout_h, &r->gyro_zout_l) ? 1u : 0u);
    r->mag_fresh = (uint8_t)(board_mag_read(&r->mag_xl, &r->mag_xh, &r->mag_yl, &r->mag_yh) ? 1u : 0u);
    r->uwb_fresh = 0u;
    r->uwb_age_ms = 0u;
    /* everything the module sent since the last period, in bounded chunks: its report
     * with status and position records is 81 bytes for three anchors, and one chunk a
     * period left the rest of it for the next (the virtual HIL showed the fix a period
     * late) */
    for (chunk = 0u; chunk < UWB_CHUNKS_PER_PERIOD; ++chunk) {
        n = board_uwb_read(uwb, sizeof uwb);
        if (n == 0u) {
            break;
        }
        if (uwb_dwm_feed(&app->uwb, uwb, n, mm)) {
            r->uwb_fresh = 1u;
            r->uwb_range_mm0 = mm[0];
            r->uwb_range_mm1 = mm[1];
            r->uwb_range_mm2 = mm[2];
        }
    }
    link_tick(app);
    step(app);
}

void wmr_app_run_once(wmr_app_t *app)
{
    size_t got = poll_link(app);
    if (!board_tick_pending()) {
        if (got == 0u) {
            board_idle();
        }
        return;
    }
    if (app->acfg.frames_drive) {
        link_tick(app);
        board_watchdog_kick();
        return;
    }
    wmr_app_period(app);
    if (board_tick_pending()) {
        app->overruns += 1u;           /* the next tick came during this step: no feeding */
        wmr_app_period(app);
    } else {
        board_watchdog_kick();
    }
}
