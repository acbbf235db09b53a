/* libFuzzer harness of the whole firmware application on the host board (make fuzz;
 * built with ASan and UBSan): what a stranger on the link can do to a robot.
 *
 * The input is a program: byte 0 picks the run mode (sensors or frames, step results,
 * telemetry; bit 3: a signing key provisioned), then each operation is one of
 *   a frame of any message type, encoded with a valid CRC: its payload the template of
 *     its type (the board's own configuration for SET_PARAMS and SET_TRAJECTORY, and
 *     its own streams for SET_STREAMS, so that accepted ones are reachable, zeros
 *     otherwise) with up to 7 bytes
 *     overwritten by the input; SET_MODE takes its mode from the input; unsigned, or
 *     signed with the board's key (the host's), or with another key (a stranger's),
 *     with a counter the input moves forward or back;
 *   a control period (the tick), a poll without one, raw bytes (garbage, cut frames),
 *   or new sensor readings (encoders, gyro, UWB bytes; the gyro's byte also says which
 *   peripherals the board misses from now on).
 * After every operation the invariants of the safety issue must hold:
 *   - the outputs are zero unless the controller is in RUN, and never beyond arr + 1;
 *   - the configuration in force passes every rule (wmr_validate) and keeps the board's
 *     period (to the 1 ppm the application allows) and PWM scale: no parameter a rule
 *     refuses was ever accepted;
 *   - the link-loss timer is armed and at most 5 s; the streams are within their bounds;
 *   - a start with the board's sensors happened only with the IMU, encoders and PWM
 *     timer present;
 *   - every byte the board sent decodes as a valid frame;
 *   - with a key, until a frame signed with it has been sent, the board stays in IDLE
 *     with its boot configuration: no stranger's frame, signed or not, moved it.
 * Any assertion, sanitizer report, leak or hang is a finding. */
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "board.h"
#include "board_host.h"
#include "wmr_app.h"
#include "wmr_auth.h"
#include "wmr_frontend.h"
#include "wmr_msgs.h"

#define CHECK(c) do { if (!(c)) { abort(); } } while (0)

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

typedef struct {
    const uint8_t *p;
    size_t n;
} input_t;

static uint8_t take(input_t *in)
{
    uint8_t b = 0u;
    if (in->n > 0u) {
        b = *in->p++;
        in->n -= 1u;
    }
    return b;
}

static wmr_app_t app;
static wmr_link_decoder_t out_dec;
static int keyed;                       /* this program's board has a key */
static int host_signed;                 /* a frame signed with that key was sent */
static uint64_t counter;                /* the signer's counter */
static wmr_config_t boot_cfg;

static const uint8_t HOST_KEY[WMR_AUTH_KEY] = {1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16,
                                               17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31, 32};
static const uint8_t STRANGER_KEY[WMR_AUTH_KEY] = {32, 31, 30, 29, 28, 27, 26, 25, 24, 23, 22, 21, 20, 19, 18, 17,
                                                   16, 15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1};

/* The payload length message id's frames have (the shortest valid one), 0 if none. */
static size_t valid_length(uint8_t id)
{
    size_t len;
    for (len = 0u; len <= WMR_PROTO_MAX_PAYLOAD; ++len) {
        if (wmr_msg_length_ok(id, len)) {
            return len;
        }
    }
    return 0u;
}

static void template_payload(uint8_t id, uint8_t *p, size_t len)
{
    memset(p, 0, len);
    if (id == WMR_MSG_SET_PARAMS) {
        wmr_msg_set_params_t m;
        wmr_msg_set_params_from_c(&m, &app.cfg);
        (void)wmr_msg_set_params_pack(&m, p);
    } else if (id == WMR_MSG_SET_TRAJECTORY) {
        wmr_msg_set_trajectory_t m;
        wmr_msg_set_trajectory_from_c(&m, &app.cfg);
        (void)wmr_msg_set_trajectory_pack(&m, p);
    } else if (id == WMR_MSG_SET_STREAMS) {
        wmr_msg_set_streams_t m;
        m.input = (uint8_t)app.acfg.frames_drive;
        m.step_results = (uint8_t)app.acfg.step_results;
        m.telemetry_every = (uint8_t)app.acfg.telemetry_every;
        m.heartbeat_every = (uint8_t)(app.acfg.heartbeat_every ? app.acfg.heartbeat_every : 1u);
        m.link_timeout_ms = 500u;
        (void)wmr_msg_set_streams_pack(&m, p);
    }
}

static void send_frame(input_t *in, uint8_t selector)
{
    static uint8_t ids[256];
    static size_t n_ids = 0u;
    static wmr_link_frame_t f;
    uint8_t frame[WMR_LINK_MAX_ENCODED];
    uint8_t id;
    uint8_t how;
    size_t len;
    size_t n;
    int i;
    int edits;
    if (n_ids == 0u) {
        int k;
        for (k = 0; k < 256; ++k) {
            if (wmr_msg_known((uint8_t)k)) {
                ids[n_ids++] = (uint8_t)k;
            }
        }
    }
    id = ids[selector % n_ids];
    len = valid_length(id);
    template_payload(id, f.payload, len);
    if (id == WMR_MSG_SET_MODE) {
        f.payload[0] = (uint8_t)(take(in) % 4u);
    }
    edits = take(in) % 8;
    for (i = 0; i < edits && len > 0u; ++i) {
        size_t at = (size_t)take(in) % len;
        f.payload[at] = take(in);
    }
    f.msg_id = id;
    f.len = (uint16_t)len;
    f.seq = (uint16_t)(take(in) | (take(in) << 8));
    f.is_signed = 0u;
    how = take(in);
    if (how % 3u != 0u) {
        /* signed: the host's key (1) or a stranger's (2); the counter moves by the input,
         * back as well as forward (a replay) */
        wmr_auth_t signer;
        int step = (int)(int8_t)take(in);
        counter = (step < 0 && counter < (uint64_t)(-step)) ? 0u : (uint64_t)((int64_t)counter + step);
        f.link_id = take(in);
        f.counter = counter & WMR_AUTH_COUNTER_MAX;
        wmr_auth_init(&signer, how % 3u == 1u ? HOST_KEY : STRANGER_KEY, app.auth.session);
        wmr_auth_sign(&signer, &f);
        if (how % 3u == 1u) {
            host_signed = 1;
        }
    }
    n = wmr_link_encode_frame(&f, frame, sizeof frame);
    CHECK(n > 0u);
    (void)host_link_push(frame, n);
}

static void check_invariants(void)
{
    uint32_t cl;
    uint32_t cr;
    int dl;
    int dr;
    wmr_param_t bad = WMR_P_NONE;
    uint8_t out[4096];
    size_t n;
    size_t i;
    float Ts = (float)board_period_us() * 1e-6f;
    host_pwm_get(&cl, &dl, &cr, &dr);
    if (app.ctx.mode != WMR_MODE_RUN) {
        CHECK(cl == 0u && cr == 0u);
    }
    CHECK(cl <= board_pwm_arr() + 1u && cr <= board_pwm_arr() + 1u);
    CHECK(wmr_validate(&app.cfg, &bad) == WMR_OK && bad == WMR_P_NONE);
    CHECK(app.cfg.Ts - Ts <= 1e-6f * Ts && Ts - app.cfg.Ts <= 1e-6f * Ts);   /* the app's 1 ppm */
    CHECK(app.cfg.pwm.arr == board_pwm_arr());
    CHECK(app.link_timeout_steps >= 1u && (float)app.link_timeout_steps <= 5.0f / Ts + 1.0f);
    CHECK(app.acfg.frames_drive <= 1u && app.acfg.step_results <= WMR_STEP_RESULTS_DIGEST && app.acfg.heartbeat_every <= 100u);
    if (keyed && !host_signed) {
        CHECK(app.ctx.mode == WMR_MODE_IDLE && cl == 0u && cr == 0u);
        CHECK(memcmp(&app.cfg, &boot_cfg, sizeof boot_cfg) == 0);
    }
    CHECK(app.auth.enabled == keyed);
    for (i = 0u; i < WMR_AUTH_STREAMS; ++i) {
        CHECK(app.auth.streams[i].last_counter <= WMR_AUTH_COUNTER_MAX);
    }
    while ((n = host_link_pop(out, sizeof out)) > 0u) {
        for (i = 0u; i < n; ++i) {
            wmr_link_status_t s = wmr_link_feed(&out_dec, out[i]);
            CHECK(s == WMR_LINK_NONE || s == WMR_LINK_FRAME);
        }
    }
}

/* The application booted in the configuration the input's first byte chooses: frames
 * or sensors drive it, digests on or off, telemetry and heartbeat rates, a key or none. */
static void boot(uint8_t mode)
{
    wmr_app_config_t acfg;
    host_reset();
    wmr_link_decoder_init(&out_dec);
    keyed = (mode >> 3) & 1u;
    host_signed = 0;
    counter = 0u;
    host_set_key(keyed ? HOST_KEY : (const uint8_t *)0);
    wmr_app_config_default(&acfg);
    acfg.frames_drive = mode & 1u;
    acfg.step_results = ((mode >> 1) & 1u) ? WMR_STEP_RESULTS_DIGEST : WMR_STEP_RESULTS_OFF;
    acfg.telemetry_every = (mode >> 2) & 3u;
    acfg.heartbeat_every = (uint32_t)(mode >> 4);
    wmr_app_init(&app, &acfg);
    boot_cfg = app.cfg;
}

/* Raw bytes on the link, framed or not. A full receive buffer drops what does not fit,
 * as the UART's does: what follows is fuzzed either way. */
static void push_link_bytes(input_t *in)
{
    uint8_t raw[64];
    size_t n = take(in) % sizeof raw;
    size_t i;
    for (i = 0u; i < n; ++i) {
        raw[i] = take(in);
    }
    (void)host_link_push(raw, n);
}

/* The sensors' next values: encoder counters, a gyro sample, the peripherals missing,
 * a magnetometer measurement (when the flags' top bit says so), bytes from the UWB
 * module (dropped past its buffer, as above). */
static void set_sensors(input_t *in)
{
    uint8_t uwb[32];
    uint8_t h, l, g;
    size_t n;
    size_t i;
    host_set_encoders((uint16_t)(take(in) | (take(in) << 8)), (uint16_t)(take(in) | (take(in) << 8)));
    h = take(in);
    l = take(in);
    g = take(in);
    host_set_gyro(h, l, g & 1);
    host_set_missing((uint32_t)(g >> 1) & 0x3Fu);
    if (g & 0x80u) {
        uint8_t m[4];
        for (i = 0u; i < sizeof m; ++i) {
            m[i] = take(in);
        }
        host_set_mag(m[0], m[1], m[2], m[3]);
    }
    n = take(in) % sizeof uwb;
    for (i = 0u; i < n; ++i) {
        uwb[i] = take(in);
    }
    (void)host_uwb_push(uwb, n);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    input_t in;
    int ops = 0;
    in.p = data;
    in.n = size;
    boot(take(&in));
    check_invariants();
    while (in.n > 0u && ops < 4096) {
        uint8_t op = take(&in);
        int32_t mode_before = app.ctx.mode;
        switch (op % 8u) {
        case 0: case 1: case 2: case 3:
            send_frame(&in, (uint8_t)(op >> 3));
            break;
        case 4:
            host_tick(board_period_us());
            wmr_app_run_once(&app);
            break;
        case 5:
            wmr_app_run_once(&app);
            break;
        case 6:
            push_link_bytes(&in);
            break;
        default:
            set_sensors(&in);
            break;
        }
        if (mode_before != WMR_MODE_RUN && app.ctx.mode == WMR_MODE_RUN && !app.acfg.frames_drive) {
            CHECK((board_missing() & (WMR_PERIPHERAL_IMU | WMR_PERIPHERAL_ENCODERS | WMR_PERIPHERAL_PWM)) == 0u);
        }
        check_invariants();
        ++ops;
    }
    return 0;
}
