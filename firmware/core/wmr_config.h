/* wmr_config: the configuration's rules, private to the core. wmr_params.c (generated
 * from params.toml) checks the rules the table's language can say, in the table's
 * order; the three too complex for it are here, each named in the table, each the C
 * twin of host/wmrtrack/config_rules.py's function of the same name. */
#ifndef WMR_CONFIG_H
#define WMR_CONFIG_H

#include "wmr.h"

/* The first broken rule of params.toml, WMR_P_NONE when every one holds (wmr_params.c). */
wmr_param_t wmr_first_broken(const wmr_config_t *c);

/* Each is reached only when every rule before it in params.toml holds: 1 when it holds. */
int wmr_rule_boundary_layer(const wmr_config_t *c, const wmr_gains_t *g);
int wmr_rule_anchors_span(const wmr_config_t *c);
int wmr_rule_ekf_history(const wmr_config_t *c);

#endif /* WMR_CONFIG_H */
