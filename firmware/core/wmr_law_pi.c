/* The PI baseline (kin-pi; golden/inner.py's Pi): u = (kp e + ki I) / b0 with I the
 * integral of e, held as the ISMC's is; s reports e, e1 is 0, fal_e carries e. The TD
 * and ESO states stay 0. */
#include "wmr_laws.h"

static wmr_law_out_t pi_law(const wmr_channel_t *ch, const wmr_channel_state_t *st, float yK, float y)
{
    const wmr_gains_t *g = &ch->g;
    wmr_law_out_t l;
    l.e = yK - y;
    l.s = l.e;
    l.e1 = 0.0f;
    l.fal_e = l.e;
    l.u_cmd = (g->kp * l.e + g->ki * st->I) / g->b0;
    return l;
}

static wmr_channel_state_t pi_update(const wmr_channel_t *ch, wmr_law_time_t *time, const wmr_channel_state_t *st,
                                     const wmr_law_out_t *l, float yK, float u_applied, int hold)
{
    wmr_channel_state_t n = *st;
    (void)ch;
    (void)yK;
    (void)u_applied;
    n.I = wmr_law_integrate(st->I, time->Ts, l->fal_e, hold);
    return n;
}

const wmr_velocity_law_t wmr_law_pi = {wmr_law_init_none, wmr_law_start_zero, pi_law, pi_update};
