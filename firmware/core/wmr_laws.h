/* wmr_laws: the velocity laws a channel can run, private to the core. A law is one
 * table entry of four functions (init, start, law, update) in a file of its own
 * (wmr_law_ismc.c, wmr_law_pi.c, wmr_law_ideal.c), the twin of one class of
 * host/wmrtrack/golden/inner.py; wmr_step (wmr.c) calls them per channel and does the
 * rest: the wheels' inputs, the integral's hold, the faults. docs/design.md, "adding a
 * velocity law", has the recipe. */
#ifndef WMR_LAWS_H
#define WMR_LAWS_H

#include "wmr.h"

/* What a law computes in a step from the states of step k: the channel's error, sliding
 * variable and observer error as the run file shows them, what its integral adds up
 * (the integral is held while that pushes a saturated wheel further), and its command. */
typedef struct {
    float e;       /* yK - y */
    float s;       /* the sliding variable (0 where the law has none) */
    float e1;      /* yhat - y (0 where the law has no observer) */
    float fal_e;   /* what I integrates: fal(e) (ISMC), e (PI), 0 (none) */
    float u_cmd;   /* the channel's commanded input, N m */
} wmr_law_out_t;

/* The step's time for the laws that need it: the period, the time since RUN, and the
 * ESO gain g(t) of the last eps asked for (a cache of a pure function: two channels with
 * the paper's equal eps compute one atan, the same bits either way). */
typedef struct {
    float Ts;
    float t;                   /* s since RUN */
    uint32_t eso_gain_constant;
    int g_known;
    uint32_t g_eps_bits;
    float g;
} wmr_law_time_t;

struct wmr_velocity_law {
    /* the constants the law derives once from ch->g into ch->d */
    void (*init)(wmr_channel_t *ch);
    /* the states of the first step in RUN, from the command yK and the measurement y */
    wmr_channel_state_t (*start)(const wmr_channel_t *ch, float yK, float y);
    /* the law with the states st of step k */
    wmr_law_out_t (*law)(const wmr_channel_t *ch, const wmr_channel_state_t *st, float yK, float y);
    /* the states after the step, every right-hand side with step-k values; u_applied the
     * channel input the wheels got, hold 1 where the integral must not move */
    wmr_channel_state_t (*update)(const wmr_channel_t *ch, wmr_law_time_t *time, const wmr_channel_state_t *st,
                                  const wmr_law_out_t *l, float yK, float u_applied, int hold);
};

/* The law at velocity_loop (the only switch on the law: a table), NULL beyond it. */
const wmr_velocity_law_t *wmr_velocity_law(uint32_t velocity_loop);

/* Shared by the laws: I += Ts fal_e unless held (conditional integration); the zero
 * states; g(t) = (2/pi) atan(eps t), or 1 with eso_gain constant. */
float wmr_law_integrate(float I, float Ts, float fal_e, int hold);
wmr_channel_state_t wmr_law_zero_state(void);

/* The init and start of a law without constants or a start of its own (PI, none): nothing
 * derived, every state 0 on the first step in RUN. */
void wmr_law_init_none(wmr_channel_t *ch);
wmr_channel_state_t wmr_law_start_zero(const wmr_channel_t *ch, float yK, float y);
float wmr_law_eso_gain(wmr_law_time_t *time, float eps);

#endif /* WMR_LAWS_H */
