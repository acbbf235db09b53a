/* No velocity law (kin-only; golden/inner.py's Ideal): the robot's drives track vK and
 * omegaK themselves. The error is reported, nothing is commanded, no state moves. */
#include "wmr_laws.h"

static wmr_law_out_t ideal_law(const wmr_channel_t *ch, const wmr_channel_state_t *st, float yK, float y)
{
    wmr_law_out_t l;
    (void)ch;
    (void)st;
    l.e = yK - y;
    l.s = 0.0f;
    l.e1 = 0.0f;
    l.fal_e = 0.0f;
    l.u_cmd = 0.0f;
    return l;
}

static wmr_channel_state_t ideal_update(const wmr_channel_t *ch, wmr_law_time_t *time, const wmr_channel_state_t *st,
                                        const wmr_law_out_t *l, float yK, float u_applied, int hold)
{
    (void)ch;
    (void)time;
    (void)l;
    (void)yK;
    (void)u_applied;
    (void)hold;
    return *st;
}

const wmr_velocity_law_t wmr_law_ideal = {wmr_law_init_none, wmr_law_start_zero, ideal_law, ideal_update};
