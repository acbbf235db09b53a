/* wmr_rules: the configuration's three rules too complex for params.toml's language,
 * private to the core. Each is named in the table, which wmr_params.c (generated from
 * it) checks in order, and each is the C twin of host/wmrtrack/config_rules.py's
 * function of the same name. */
#ifndef WMR_RULES_H
#define WMR_RULES_H

#include "wmr.h"

/* Each is reached only when every rule before it in params.toml holds: 1 when it holds. */
int wmr_rule_boundary_layer(const wmr_config_t *c, const wmr_gains_t *g);
int wmr_rule_anchors_span(const wmr_config_t *c);
int wmr_rule_ekf_history(const wmr_config_t *c);

#endif /* WMR_RULES_H */
