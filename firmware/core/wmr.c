/* wmr: the controller step. Each block mirrors host/wmrtrack/golden/ (controller.py,
 * outer.py, reference.py; the velocity laws of inner.py are wmr_law_*.c) expression for
 * expression, in the same order, so that the float32 golden model and this code agree
 * bit for bit. See wmr.h. */
#include "wmr.h"

#include <float.h>

#include "wmr_constants.h"
#include "wmr_frontend.h"
#include "wmr_laws.h"
#include "wmr_math.h"

/* ---- initialisation and modes -------------------------------------------------------- */

/* A channel instance: the configuration's law and gains, the law's constants. */
static void channel_init(wmr_channel_t *ch, const wmr_config_t *cfg, const wmr_gains_t *g)
{
    static const wmr_channel_derived_t none = {0.0f, 0.0f, 0.0f};
    ch->law = wmr_velocity_law(cfg->velocity_loop);
    ch->g = *g;
    ch->d = none;
    ch->law->init(ch);
}

static void reset_reference(wmr_ctx_t *ctx)
{
    ctx->xr = ctx->cfg.ref.x0;
    ctx->yr = ctx->cfg.ref.y0;
    ctx->thetar = wmr_wrapf(ctx->cfg.ref.theta0);
    ctx->half_turn_known = 0;
}

wmr_status_t wmr_init(wmr_ctx_t *ctx, const wmr_config_t *cfg, wmr_param_t *bad)
{
    wmr_status_t st;
    const wmr_reference_t *r;
    if (ctx == NULL || cfg == NULL) {
        return WMR_E_NULL;
    }
    st = wmr_validate(cfg, bad);
    if (st != WMR_OK) {
        return st;
    }
    ctx->cfg = *cfg;
    channel_init(&ctx->ch[WMR_CH_V], cfg, &cfg->v);
    channel_init(&ctx->ch[WMR_CH_OMEGA], cfg, &cfg->omega);
    ctx->ky_ktheta = cfg->ky * cfg->ktheta;
    ctx->max_pos_sq = cfg->max_position_error * cfg->max_position_error;
    ctx->unlimited = cfg->tau_max > FLT_MAX;
    ctx->emf_v = cfg->emf_duty / cfg->frontend.wheel_radius;
    ctx->emf_w = ctx->emf_v * cfg->frontend.half_track;
    r = &cfg->ref;
    ctx->ref_v = r->v;
    ctx->ref_turn_rate = r->turn_rate;
    ctx->side_steps = 1u;
    ctx->turn_steps = 1u;
    if (r->kind == (uint32_t)WMR_REF_SQUARE) {
        ctx->side_steps = wmr_whole_steps(r->side / (r->v * cfg->Ts));
        ctx->turn_steps = wmr_whole_steps(WMR_HALF_PI_F / (r->turn_rate * cfg->Ts));
        ctx->ref_v = r->side / ((float)ctx->side_steps * cfg->Ts);
        ctx->ref_turn_rate = WMR_HALF_PI_F / ((float)ctx->turn_steps * cfg->Ts);
    }
    wmr_frontend_init(&ctx->fe, cfg);
    wmr_reset(ctx);
    return WMR_OK;
}

void wmr_reset(wmr_ctx_t *ctx)
{
    ctx->mode = WMR_MODE_IDLE;
    ctx->fault = WMR_FAULT_NONE;
    ctx->fresh = 0;
    ctx->k_run = 0u;
    ctx->ch[WMR_CH_V].st = wmr_law_zero_state();
    ctx->ch[WMR_CH_OMEGA].st = wmr_law_zero_state();
    reset_reference(ctx);
    wmr_frontend_reset(&ctx->fe, &ctx->cfg);
}

int wmr_ready(const wmr_ctx_t *ctx)
{
    return !(ctx->fe.used && (!ctx->fe.calibrated || ctx->fe.phase == (uint32_t)WMR_EST_LOCATE));
}

wmr_status_t wmr_start(wmr_ctx_t *ctx)
{
    if (!wmr_ready(ctx)) {
        return WMR_E_NOT_READY;
    }
    if (ctx->mode == WMR_MODE_IDLE) {
        ctx->mode = WMR_MODE_RUN;
        ctx->fresh = 1;
        reset_reference(ctx);
    }
    return WMR_OK;
}

void wmr_force_fault(wmr_ctx_t *ctx, wmr_fault_t code)
{
    if (ctx->mode == WMR_MODE_RUN && code != WMR_FAULT_NONE) {
        ctx->mode = WMR_MODE_FAULT;
        ctx->fault = (int32_t)code;
    }
}

void wmr_stop(wmr_ctx_t *ctx)
{
    if (ctx->mode == WMR_MODE_RUN) {
        ctx->mode = WMR_MODE_IDLE;
    }
}

/* ---- reference (golden/reference.py) --------------------------------------------------- */

static void ref_velocities(const wmr_ctx_t *ctx, uint32_t n, float *vr, float *wr)
{
    const wmr_reference_t *r = &ctx->cfg.ref;
    float t = (float)n * ctx->cfg.Ts;
    float s;
    float c;
    switch (r->kind) {
    case WMR_REF_CIRCLE:
        *vr = r->v;
        *wr = r->omega;
        break;
    case WMR_REF_LINE:
        *vr = r->v;
        *wr = 0.0f;
        break;
    case WMR_REF_FIGURE8: {
        float u = t / r->period;
        float frac = u - wmr_trunc_nonnegf(u);
        wmr_sincosf(WMR_TWO_PI_F * frac, &s, &c);
        *vr = r->v;
        *wr = r->omega0 * s;
        break;
    }
    default: { /* square */
        int on_side = n % (ctx->side_steps + ctx->turn_steps) < ctx->side_steps;
        *vr = on_side ? ctx->ref_v : 0.0f;
        *wr = on_side ? 0.0f : ctx->ref_turn_rate;
        break;
    }
    }
}

static void ref_advance(wmr_ctx_t *ctx, float vr, float wr)
{
    float Ts = ctx->cfg.Ts;
    float delta = wr * Ts;
    float h = delta * 0.5f;
    int straight = wmr_absf(delta) < WMR_STRAIGHT_LIMIT_F;
    float sh;
    float sinc;
    float chord;
    float sphi;
    float cphi;
    if (straight) {
        sinc = 1.0f;
    } else {
        if (!ctx->half_turn_known || ctx->half_turn_bits != wmr_to_bits(h)) {
            wmr_sincosf(h, &ctx->half_turn_sin, &ctx->half_turn_cos);
            ctx->half_turn_bits = wmr_to_bits(h);
            ctx->half_turn_known = 1;
        }
        sh = ctx->half_turn_sin;
        sinc = sh / h;
    }
    chord = vr * Ts * sinc;
    wmr_sincosf(straight ? ctx->thetar : ctx->thetar + h, &sphi, &cphi);
    ctx->xr = ctx->xr + chord * cphi;
    ctx->yr = ctx->yr + chord * sphi;
    ctx->thetar = wmr_wrap_nearf(ctx->thetar + delta);
}

/* ---- what the step records ------------------------------------------------------------ */

/* The finite checks folded into sums of probes: x * 0 is +-0 for a finite x and NaN for
 * an infinite or NaN one, and a sum of zeros stays zero, so a sum of probes compares
 * equal to 0 exactly when every value is finite (a multiply and an add a value, no
 * branch; the same answer as testing each with wmr_isfinitef). */
static float state_probe(const wmr_channel_state_t *s)
{
    return s->z1 * 0.0f + s->z2 * 0.0f + s->yhat * 0.0f + s->dhat * 0.0f + s->I * 0.0f;
}

static float output_probe(const wmr_output_t *o)
{
    const wmr_channel_out_t *v = &o->v;
    const wmr_channel_out_t *w = &o->w;
    float p = o->xr * 0.0f + o->yr * 0.0f + o->thetar * 0.0f + o->xe * 0.0f + o->ye * 0.0f
              + o->thetae * 0.0f + o->ex * 0.0f + o->ey * 0.0f + o->vK * 0.0f + o->omegaK * 0.0f
              + o->tauL * 0.0f + o->tauR * 0.0f + o->dutyL * 0.0f + o->dutyR * 0.0f;
    p = p + v->z1 * 0.0f + v->z2 * 0.0f + v->yhat * 0.0f + v->dhat * 0.0f + v->I * 0.0f + v->s * 0.0f
        + v->e * 0.0f + v->e1 * 0.0f + v->u * 0.0f;
    return p + w->z1 * 0.0f + w->z2 * 0.0f + w->yhat * 0.0f + w->dhat * 0.0f + w->I * 0.0f + w->s * 0.0f
           + w->e * 0.0f + w->e1 * 0.0f + w->u * 0.0f;
}

static void channel_out(wmr_channel_out_t *o, const wmr_channel_state_t *st, const wmr_law_out_t *l, float u)
{
    o->z1 = st->z1;
    o->z2 = st->z2;
    o->yhat = st->yhat;
    o->dhat = st->dhat;
    o->I = st->I;
    o->s = l->s;
    o->e = l->e;
    o->e1 = l->e1;
    o->u = u;
}

static void channel_shown(wmr_channel_out_t *o, const wmr_channel_state_t *held, int shown)
{
    if (!shown) {
        o->z1 = held->z1;
        o->z2 = held->z2;
        o->yhat = held->yhat;
        o->dhat = held->dhat;
        o->I = held->I;
        o->s = 0.0f;
        o->e = 0.0f;
        o->e1 = 0.0f;
        o->u = 0.0f;
    }
}

/* One wheel's duty, applied torque and direction of saturation, from its command, its
 * back-EMF feedforward ff and its duty before the clip (raw: tau_cmd / tau_max + ff, or
 * that scaled with the other wheel's). The applied torque is what the duty leaves after
 * the back-EMF: (duty - ff) tau_max. */
static void saturate(const wmr_ctx_t *ctx, float tau_cmd, float ff, float unscaled, float raw, float *duty,
                     float *tau, float *sat)
{
    *sat = wmr_signf((wmr_absf(unscaled) > 1.0f) ? unscaled : 0.0f);
    *duty = (raw > 1.0f) ? 1.0f : ((raw < -1.0f) ? -1.0f : raw);
    if (ctx->unlimited) {
        *tau = tau_cmd;
    } else {
        *tau = (ctx->cfg.emf_duty > 0.0f) ? (*duty - ff) * ctx->cfg.tau_max : *duty * ctx->cfg.tau_max;
    }
}

/* ---- the step (golden/controller.py), block by block as the golden model's ----------- */

/* 1. The measured state: the frame's, or the front-end's estimate from a raw frame. A
 * frame of neither kind measures nothing: WMR_E_FRAME, and the step faults bad_input. */
static wmr_status_t measured_state(wmr_ctx_t *ctx, const wmr_input_t *in, wmr_output_t *out,
                                   wmr_measured_t *m, wmr_stale_t *stale)
{
    out->gyro_rate = 0.0f;
    out->uwb_x = 0.0f;
    out->uwb_y = 0.0f;
    out->sensor_flags = 0u;
    if (in->kind == (uint32_t)WMR_FRAME_MEASURED) {
        *m = in->measured;
    } else if (in->kind == (uint32_t)WMR_FRAME_RAW) {
        wmr_frontend_process(&ctx->fe, &ctx->cfg, &in->raw, m, out, stale);
    } else {
        m->x = m->y = m->theta = m->v = m->omega = 0.0f;
        return WMR_E_FRAME;
    }
    return WMR_OK;
}

/* A measurement the step cannot use: a value not finite, or a heading beyond the domain
 * the wrap is exact on. */
static int unusable(const wmr_measured_t *m)
{
    return !(wmr_isfinitef(m->x) && wmr_isfinitef(m->y) && wmr_isfinitef(m->theta) && wmr_isfinitef(m->v)
             && wmr_isfinitef(m->omega))
           || !(wmr_absf(m->theta) <= WMR_THETA_DOMAIN_F);
}

/* 3. The outer loop (golden/outer.py): pose error, in the robot frame, and the kinematic
 * law's velocity commands. */
typedef struct {
    float xe, ye, thetae, ex, ey, vK, omegaK;
} outer_t;

static outer_t outer_loop(const wmr_ctx_t *ctx, const wmr_measured_t *m, float theta_m, float vr, float wr)
{
    outer_t o;
    float s_th, c_th, s_e, c_e;
    o.xe = ctx->xr - m->x;
    o.ye = ctx->yr - m->y;
    o.thetae = wmr_wrap_nearf(ctx->thetar - theta_m);
    wmr_sincosf(theta_m, &s_th, &c_th);
    o.ex = c_th * o.xe + s_th * o.ye;
    o.ey = -s_th * o.xe + c_th * o.ye;
    wmr_sincosf(o.thetae, &s_e, &c_e);
    o.vK = vr * c_e + ctx->cfg.kx * o.ex;
    o.omegaK = wr + ctx->cfg.ky * vr * o.ey / wmr_sqrtf(1.0f + o.ex * o.ex + o.ey * o.ey) + ctx->ky_ktheta * s_e;
    return o;
}

/* 4. The states a step starts from: those held, or on the first step in RUN the law's
 * start (the ISMC's TD at the command and ESO at the measurement; the baselines' 0). */
static const wmr_channel_state_t *state_used(const wmr_channel_t *ch, int fresh, float yK, float y,
                                             wmr_channel_state_t *start)
{
    if (!fresh) {
        return &ch->st;           /* read in place: ch->st changes only at the step's commit */
    }
    *start = ch->law->start(ch, yK, y);
    return start;
}

/* 6. What the wheels get: H^-1 of the channel commands, the back-EMF feedforward, the
 * duty saturation (per wheel, or scaling both in the commanded direction), the torques
 * that leaves and the channels' applied inputs. */
typedef struct {
    float dutyL, dutyR, tauL, tauR;
    float satL, satR;       /* sign of a wheel's saturation before any scaling, or 0 */
    float u_v, u_w;         /* the applied channel inputs, H of the applied torques */
} wheels_t;

static wheels_t wheel_inputs(const wmr_ctx_t *ctx, float u_v_cmd, float u_w_cmd, float v, float omega)
{
    const wmr_config_t *cfg = &ctx->cfg;
    wheels_t w;
    float tauL_cmd = (u_v_cmd - u_w_cmd) * 0.5f;
    float tauR_cmd = (u_v_cmd + u_w_cmd) * 0.5f;
    float rawL = tauL_cmd / cfg->tau_max;
    float rawR = tauR_cmd / cfg->tau_max;
    float ffL = 0.0f, ffR = 0.0f, unscaledL, unscaledR;
    if (cfg->emf_duty > 0.0f) {
        /* the measured wheel speeds (v -+ b omega) / r times the back-EMF's duty */
        ffL = ctx->emf_v * v - ctx->emf_w * omega;
        ffR = ctx->emf_v * v + ctx->emf_w * omega;
        rawL = rawL + ffL;
        rawR = rawR + ffR;
    }
    unscaledL = rawL;
    unscaledR = rawR;
    if (cfg->saturation == (uint32_t)WMR_SAT_DIRECTION) {
        /* the larger |duty|; beyond 1 both are divided by it (no NaN passes the test) */
        float most = (wmr_absf(rawL) > wmr_absf(rawR)) ? wmr_absf(rawL) : wmr_absf(rawR);
        if (most > 1.0f) {
            rawL = rawL / most;
            rawR = rawR / most;
        }
    }
    saturate(ctx, tauL_cmd, ffL, unscaledL, rawL, &w.dutyL, &w.tauL, &w.satL);
    saturate(ctx, tauR_cmd, ffR, unscaledR, rawR, &w.dutyR, &w.tauR, &w.satR);
    w.u_v = w.tauL + w.tauR;
    w.u_w = w.tauR - w.tauL;
    return w;
}

/* 7. The states after the step, each channel's law's update (the ISMC's TD, ESO and
 * integral; the PI's integral; nothing for ideal), the integral held while its push
 * would deepen a wheel's saturation: v pushes both wheels alike, omega them apart. */
static void state_updates(const wmr_ctx_t *ctx, float t, const outer_t *o, const wheels_t *w,
                          const wmr_law_out_t *law_v, const wmr_law_out_t *law_w, const wmr_channel_state_t *st_v,
                          const wmr_channel_state_t *st_w, wmr_channel_state_t *new_v, wmr_channel_state_t *new_w)
{
    const wmr_channel_t *cv = &ctx->ch[WMR_CH_V];
    const wmr_channel_t *cw = &ctx->ch[WMR_CH_OMEGA];
    wmr_law_time_t time;
    float push_v = wmr_signf(law_v->fal_e);
    float push_w = wmr_signf(law_w->fal_e);
    int hold_v = (push_v * w->satL > 0.0f) || (push_v * w->satR > 0.0f);
    int hold_w = (-push_w * w->satL > 0.0f) || (push_w * w->satR > 0.0f);
    time.Ts = ctx->cfg.Ts;
    time.t = t;
    time.eso_gain_constant = ctx->cfg.eso_gain_constant;
    time.g_known = 0;
    time.g_eps_bits = 0u;
    time.g = 0.0f;
    *new_v = cv->law->update(cv, &time, st_v, law_v, o->vK, w->u_v, hold_v);
    *new_w = cw->law->update(cw, &time, st_w, law_w, o->omegaK, w->u_w, hold_w);
}

/* The fields the step computed, before the fault check reads them (the reference at
 * t_k, the outer loop's, the wheels', and each channel's states used and law). */
static void computed_outputs(const wmr_ctx_t *ctx, const outer_t *o, const wheels_t *w,
                             const wmr_channel_state_t *st_v, const wmr_channel_state_t *st_w,
                             const wmr_law_out_t *law_v, const wmr_law_out_t *law_w, wmr_output_t *out)
{
    out->xr = ctx->xr; out->yr = ctx->yr; out->thetar = ctx->thetar;
    out->xe = o->xe; out->ye = o->ye; out->thetae = o->thetae;
    out->ex = o->ex; out->ey = o->ey; out->vK = o->vK; out->omegaK = o->omegaK;
    out->tauL = w->tauL; out->tauR = w->tauR; out->dutyL = w->dutyL; out->dutyR = w->dutyR;
    channel_out(&out->v, st_v, law_v, w->u_v);
    channel_out(&out->w, st_w, law_w, w->u_w);
}

/* 8. The step's fault, by priority: bad input, then a stale sensor (encoder, IMU, UWB,
 * magnetometer), then a value not finite, then a divergence; none outside RUN. */
static int32_t step_fault(const wmr_ctx_t *ctx, int active, int bad_input, const wmr_stale_t *stale,
                          const wmr_output_t *out, const outer_t *o, const wmr_law_out_t *law_v,
                          const wmr_law_out_t *law_w, const wmr_channel_state_t *new_v,
                          const wmr_channel_state_t *new_w)
{
    const wmr_config_t *cfg = &ctx->cfg;
    int finite = output_probe(out) + state_probe(new_v) + state_probe(new_w) == 0.0f;
    int diverged = (o->xe * o->xe + o->ye * o->ye > ctx->max_pos_sq) || (wmr_absf(law_v->e) > cfg->max_v_error)
                   || (wmr_absf(law_w->e) > cfg->max_omega_error);
    int32_t fault_now = !finite ? WMR_FAULT_NONFINITE : (diverged ? WMR_FAULT_DIVERGENCE : WMR_FAULT_NONE);
    if (stale->mag) { fault_now = WMR_FAULT_STALE_MAG; }
    if (stale->uwb) { fault_now = WMR_FAULT_STALE_UWB; }
    if (stale->imu) { fault_now = WMR_FAULT_STALE_IMU; }
    if (stale->enc) { fault_now = WMR_FAULT_STALE_ENCODER; }
    if (bad_input) { fault_now = WMR_FAULT_BAD_INPUT; }
    return active ? fault_now : WMR_FAULT_NONE;
}

/* The outputs as the step leaves them: duty and torque only from a successful RUN step;
 * the computed fields and the states used also from a divergence step; otherwise 0 and
 * the states held before it. Then mode, fault, the measurement and the PWM registers. */
static void shown_outputs(const wmr_ctx_t *ctx, int commit, int shown, const wmr_channel_state_t *held_v,
                          const wmr_channel_state_t *held_w, const wmr_measured_t *m, wmr_output_t *out)
{
    if (!commit) {
        out->tauL = 0.0f; out->tauR = 0.0f; out->dutyL = 0.0f; out->dutyR = 0.0f;
    }
    if (!shown) {
        out->xr = 0.0f; out->yr = 0.0f; out->thetar = 0.0f;
        out->xe = 0.0f; out->ye = 0.0f; out->thetae = 0.0f;
        out->ex = 0.0f; out->ey = 0.0f; out->vK = 0.0f; out->omegaK = 0.0f;
    }
    channel_shown(&out->v, held_v, shown);
    channel_shown(&out->w, held_w, shown);
    out->mode = ctx->mode;
    out->fault = ctx->fault;
    out->meas_x = m->x;
    out->meas_y = m->y;
    out->meas_theta = m->theta;
    out->meas_v = m->v;
    out->meas_omega = m->omega;
    wmr_pwm_outputs(out->dutyL, &ctx->cfg.pwm, &out->pwmL, &out->dirL);
    wmr_pwm_outputs(out->dutyR, &ctx->cfg.pwm, &out->pwmR, &out->dirR);
}

wmr_status_t wmr_step(wmr_ctx_t *ctx, const wmr_input_t *in, wmr_output_t *out)
{
    const wmr_config_t *cfg = &ctx->cfg;
    int active = ctx->mode == WMR_MODE_RUN;
    int fresh = active && ctx->fresh;
    wmr_channel_t *cv = &ctx->ch[WMR_CH_V];
    wmr_channel_t *cw = &ctx->ch[WMR_CH_OMEGA];
    wmr_channel_state_t start_v, start_w, new_v, new_w;
    const wmr_channel_state_t *st_v, *st_w;
    wmr_stale_t stale = {0, 0, 0, 0};
    wmr_measured_t m;
    wmr_status_t status;
    int bad_input, commit;
    uint32_t n_run;
    int32_t fault_now;
    float theta_m, t, vr, wr;
    outer_t o;
    wmr_law_out_t law_v, law_w;
    wheels_t w;

    if (fresh) {
        ctx->k_run = in->k;
    }
    /* 1. measured state */
    status = measured_state(ctx, in, out, &m, &stale);
    bad_input = status != WMR_OK || unusable(&m);
    theta_m = wmr_wrap_nearf(m.theta);    /* a measured heading is most often wrapped already */
    /* 2. reference at t_k */
    n_run = in->k - ctx->k_run;
    t = (float)n_run * cfg->Ts;
    ref_velocities(ctx, n_run, &vr, &wr);
    /* 3. outer loop; 4. the states used */
    o = outer_loop(ctx, &m, theta_m, vr, wr);
    if (out->sensor_flags & (uint32_t)WMR_SF_EST_STARTING) {
        /* held (golden/outer.py held_outer): the reference's own velocities while the
         * estimate starts; the errors as ever, so the divergence bound still applies */
        o.vK = vr;
        o.omegaK = wr;
    }
    st_v = state_used(cv, fresh, o.vK, m.v, &start_v);
    st_w = state_used(cw, fresh, o.omegaK, m.omega, &start_w);
    /* 5. channel laws; 6. the wheels' inputs; 7. state updates */
    law_v = cv->law->law(cv, st_v, o.vK, m.v);
    law_w = cw->law->law(cw, st_w, o.omegaK, m.omega);
    w = wheel_inputs(ctx, law_v.u_cmd, law_w.u_cmd, m.v, m.omega);
    state_updates(ctx, t, &o, &w, &law_v, &law_w, st_v, st_w, &new_v, &new_w);
    computed_outputs(ctx, &o, &w, st_v, st_w, &law_v, &law_w, out);
    /* 8. faults */
    fault_now = step_fault(ctx, active, bad_input, &stale, out, &o, &law_v, &law_w, &new_v, &new_w);
    commit = active && fault_now == WMR_FAULT_NONE;
    /* commit: new states where the step succeeded, else the states held before it */
    if (commit) {
        cv->st = new_v;
        cw->st = new_w;
        ref_advance(ctx, vr, wr);
    }
    if (active) {
        ctx->fresh = 0;
    }
    if (fault_now != WMR_FAULT_NONE) {
        ctx->mode = WMR_MODE_FAULT;
        ctx->fault = fault_now;
    }
    /* a step whose outputs are not shown did not commit: the states held are still in place */
    shown_outputs(ctx, commit, commit || fault_now == WMR_FAULT_DIVERGENCE, &cv->st, &cw->st, &m, out);
    return status;
}

wmr_status_t wmr_step_many(wmr_ctx_t *ctx, size_t n, const wmr_input_t *in, wmr_output_t *out)
{
    wmr_status_t worst = WMR_OK;
    size_t i;
    for (i = 0; i < n; ++i) {
        wmr_status_t s = wmr_step(&ctx[i], &in[i], &out[i]);
        if (s != WMR_OK) {
            worst = s;
        }
    }
    return worst;
}

wmr_status_t wmr_run(wmr_ctx_t *ctx, size_t n, const wmr_input_t *in, wmr_output_t *out)
{
    wmr_status_t worst = WMR_OK;
    size_t i;
    for (i = 0; i < n; ++i) {
        wmr_status_t s = wmr_step(ctx, &in[i], &out[i]);
        if (s != WMR_OK) {
            worst = s;
        }
    }
    return worst;
}
