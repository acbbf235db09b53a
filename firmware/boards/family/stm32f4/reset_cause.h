/* reset_cause: RCC_CSR's reset flags (RM0090 7.3.21) as a WMR_RESET_CAUSE_* value.
 * Register-free, so the host tests can hold it to the manual's table.
 *
 * Several flags are set at once: every internal reset also drives the NRST pin (PINRSTF),
 * and a power-on sets BORRSTF with PORRSTF. So the causes are tried from the most
 * specific: low-power, window watchdog, independent watchdog, software, power-on,
 * brown-out (BORRSTF without PORRSTF), and the pin alone last. */
#ifndef RESET_CAUSE_H
#define RESET_CAUSE_H

#include <stddef.h>
#include <stdint.h>

#include "stm32f4_regs.h"
#include "wmr_msgs.h"

static inline uint8_t reset_cause_from_csr(uint32_t csr)
{
    /* most specific first; brown-out only without PORRSTF, which is tried before it */
    static const struct {
        uint32_t flag;
        uint8_t cause;
    } order[] = {
        {RCC_CSR_LPWRRSTF, WMR_RESET_CAUSE_LOW_POWER}, {RCC_CSR_WWDGRSTF, WMR_RESET_CAUSE_WINDOW_WATCHDOG},
        {RCC_CSR_IWDGRSTF, WMR_RESET_CAUSE_WATCHDOG},  {RCC_CSR_SFTRSTF, WMR_RESET_CAUSE_SOFTWARE},
        {RCC_CSR_PORRSTF, WMR_RESET_CAUSE_POWER_ON},   {RCC_CSR_BORRSTF, WMR_RESET_CAUSE_BROWN_OUT},
        {RCC_CSR_PINRSTF, WMR_RESET_CAUSE_PIN},
    };
    size_t i;
    for (i = 0; i < sizeof order / sizeof order[0]; ++i) {
        if (csr & order[i].flag) {
            return order[i].cause;
        }
    }
    return (uint8_t)WMR_RESET_CAUSE_UNKNOWN;
}

#endif /* RESET_CAUSE_H */
