/* wmr_rules: the rules params.toml names but cannot say (see wmr_rules.h). */
#include "wmr_rules.h"

#include "wmr_math.h"

/* In the boundary layer the error e feeds back through k2 s, k1 fal(e) (slope
 * 1/sigma^(1-rho) inside |e| <= sigma) and k3 s / phi: forward Euler of de/dt = -G e is
 * stable only for G Ts < 2; beyond it the layer chatters like sign(s). Applies where
 * phi > 0; rho and sigma have passed their own rules. */
int wmr_rule_boundary_layer(const wmr_config_t *c, const wmr_gains_t *g)
{
    return (g->k2 + g->k1 / wmr_powf(g->sigma, 1.0f - g->rho) + g->k3 / g->phi) * c->Ts < 2.0f;
}

/* Trilateration needs a triangle: three anchors within +-1000 m (the positions' range,
 * which a NaN or an infinity is not) whose doubled area |det| is at
 * least 0.01 m^2. */
int wmr_rule_anchors_span(const wmr_config_t *c)
{
    const float (*a)[2] = c->frontend.anchors;
    int inside = 1;
    int i;
    int j;
    float det;
    for (i = 0; i < 3; ++i) {
        for (j = 0; j < 2; ++j) {
            inside = inside && a[i][j] >= -1000.0f && a[i][j] <= 1000.0f;
        }
    }
    det = (a[1][0] - a[0][0]) * (a[2][1] - a[0][1]) - (a[1][1] - a[0][1]) * (a[2][0] - a[0][0]);
    return inside && wmr_absf(det) >= 0.01f;
}

/* The EKF places a fix measured uwb_max_age ago among the odometry displacements of its
 * last WMR_EKF_HISTORY periods: the oldest accepted must be within them. */
int wmr_rule_ekf_history(const wmr_config_t *c)
{
    return wmr_whole_steps(c->frontend.uwb_max_age / c->Ts) <= WMR_EKF_HISTORY - 1u;
}
