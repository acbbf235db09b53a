/* The paper's velocity law (design §6, eq. 26; golden/inner.py's Ismc): a linear
 * tracking differentiator of the command, an extended state observer with the
 * time-varying gain g(t), integral sliding mode control; the switching term k3 sign(s),
 * or k3 sat(s / phi) inside a boundary layer phi > 0 (dcl-bl). */
#include "wmr_laws.h"

#include "wmr_math.h"

static void ismc_init(wmr_channel_t *ch)
{
    float two_R = 2.0f * ch->g.R;
    ch->d.td_a = two_R * ch->g.R;
    ch->d.td_b = two_R;
    ch->d.fal_den = wmr_powf(ch->g.sigma, 1.0f - ch->g.rho);
}

/* the TD at the command, the ESO at the measurement: no peaking from stale states */
static wmr_channel_state_t ismc_start(const wmr_channel_t *ch, float yK, float y)
{
    wmr_channel_state_t st;
    (void)ch;
    st.z1 = yK;
    st.z2 = 0.0f;
    st.yhat = y;
    st.dhat = 0.0f;
    st.I = 0.0f;
    return st;
}

/* fal(kappa): linear inside |kappa| <= sigma, |kappa|^rho sign(kappa) outside */
static float fal(const wmr_channel_t *ch, float kappa)
{
    float a = wmr_absf(kappa);
    float linear = kappa / ch->d.fal_den;
    float power = wmr_powf(a, ch->g.rho) * wmr_signf(kappa);
    return (a <= ch->g.sigma) ? linear : power;
}

/* sign(s), or sat(s / phi) inside a boundary layer phi > 0 (NaN stays NaN) */
static float switching(const wmr_channel_t *ch, float s)
{
    float q;
    if (ch->g.phi == 0.0f) {
        return wmr_signf(s);
    }
    q = s / ch->g.phi;
    return (q > 1.0f) ? 1.0f : ((q < -1.0f) ? -1.0f : q);
}

static wmr_law_out_t ismc_law(const wmr_channel_t *ch, const wmr_channel_state_t *st, float yK, float y)
{
    const wmr_gains_t *g = &ch->g;
    wmr_law_out_t l;
    l.e = yK - y;
    l.s = l.e + g->k1 * st->I;
    l.e1 = st->yhat - y;
    l.fal_e = fal(ch, l.e);
    l.u_cmd = (st->z2 - st->dhat + g->k1 * l.fal_e + g->k2 * l.s + g->k3 * switching(ch, l.s)) / g->b0;
    return l;
}

static wmr_channel_state_t ismc_update(const wmr_channel_t *ch, wmr_law_time_t *time, const wmr_channel_state_t *st,
                                       const wmr_law_out_t *l, float yK, float u_applied, int hold)
{
    const wmr_gains_t *g = &ch->g;
    float Ts = time->Ts;
    float gt = wmr_law_eso_gain(time, g->eps);
    wmr_channel_state_t n;
    n.z1 = st->z1 + Ts * st->z2;
    n.z2 = st->z2 + Ts * (-ch->d.td_a * (st->z1 - yK) - ch->d.td_b * st->z2);
    n.yhat = st->yhat + Ts * (st->dhat - g->alpha1 * l->e1 + g->b0 * u_applied);
    n.dhat = st->dhat + Ts * (-g->alpha2 * gt * wmr_sqrtf(wmr_absf(l->e1)) * wmr_signf(l->e1));
    n.I = wmr_law_integrate(st->I, Ts, l->fal_e, hold);
    return n;
}

const wmr_velocity_law_t wmr_law_ismc = {ismc_init, ismc_start, ismc_law, ismc_update};
