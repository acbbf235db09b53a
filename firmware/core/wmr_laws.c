/* wmr_laws: the table of velocity laws and what they share (see wmr_laws.h). */
#include "wmr_laws.h"

#include "wmr_constants.h"
#include "wmr_math.h"

/* the laws, each in its own file */
extern const wmr_velocity_law_t wmr_law_ismc;
extern const wmr_velocity_law_t wmr_law_pi;
extern const wmr_velocity_law_t wmr_law_ideal;
#ifdef WMR_EXTRA_LAW
extern const wmr_velocity_law_t WMR_EXTRA_LAW;
#endif

/* In wmr_velocity_loop_t's order: velocity_loop indexes it (its rule keeps it below
 * WMR_VELOCITY_LAW_COUNT). */
static const wmr_velocity_law_t *const laws[] = {
    &wmr_law_ismc,     /* WMR_LOOP_DCL */
    &wmr_law_pi,       /* WMR_LOOP_PI */
    &wmr_law_ideal,    /* WMR_LOOP_IDEAL */
#ifdef WMR_EXTRA_LAW
    &WMR_EXTRA_LAW,    /* WMR_LOOP_SHIPPED: one under test */
#endif
};

/* a law the enum counts and the table lacks (or the reverse) does not compile */
typedef char wmr_laws_table_complete[(sizeof laws / sizeof laws[0] == WMR_VELOCITY_LAW_COUNT) ? 1 : -1];

const wmr_velocity_law_t *wmr_velocity_law(uint32_t velocity_loop)
{
    return (velocity_loop < WMR_VELOCITY_LAW_COUNT) ? laws[velocity_loop] : NULL;
}

float wmr_law_integrate(float I, float Ts, float fal_e, int hold)
{
    return hold ? I : I + Ts * fal_e;
}

wmr_channel_state_t wmr_law_zero_state(void)
{
    wmr_channel_state_t z = {0.0f, 0.0f, 0.0f, 0.0f, 0.0f};
    return z;
}

void wmr_law_init_none(wmr_channel_t *ch)
{
    (void)ch;
}

wmr_channel_state_t wmr_law_start_zero(const wmr_channel_t *ch, float yK, float y)
{
    (void)ch;
    (void)yK;
    (void)y;
    return wmr_law_zero_state();
}

float wmr_law_eso_gain(wmr_law_time_t *time, float eps)
{
    if (time->eso_gain_constant) {
        return 1.0f;
    }
    if (!time->g_known || time->g_eps_bits != wmr_to_bits(eps)) {
        time->g = WMR_TWO_OVER_PI_F * wmr_atanf(eps * time->t);
        time->g_eps_bits = wmr_to_bits(eps);
        time->g_known = 1;
    }
    return time->g;
}
