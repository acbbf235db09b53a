/* wmr_config: the configuration's rules, private to the core. wmr_params.c (generated
 * from params.toml) checks them in the table's order: those the table's language can
 * say itself, the three too complex for it through wmr_rules.h. */
#ifndef WMR_CONFIG_H
#define WMR_CONFIG_H

#include "wmr.h"

/* The first broken rule of params.toml, WMR_P_NONE when every one holds (wmr_params.c). */
wmr_param_t wmr_first_broken(const wmr_config_t *c);

#endif /* WMR_CONFIG_H */
