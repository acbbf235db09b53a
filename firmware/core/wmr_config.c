/* wmr_config: validation of a configuration (see wmr_config.h). */
#include "wmr_config.h"

wmr_status_t wmr_validate(const wmr_config_t *cfg, wmr_param_t *bad)
{
    wmr_param_t p;
    if (cfg == NULL) {
        return WMR_E_NULL;
    }
    p = wmr_first_broken(cfg);
    if (bad != NULL) {
        *bad = p;
    }
    return (p == WMR_P_NONE) ? WMR_OK : WMR_E_PARAM;
}
