/* reset_cause: RCC_CSR's reset flags (RM0090 7.3.21) as a WMR_RESET_CAUSE_* value.
 * Register-free, so the host tests can hold it to the manual's table.
 *
 * Several flags are set at once: every internal reset also drives the NRST pin (PINRSTF),
 * and a power-on sets BORRSTF with PORRSTF. So the causes are tried from the most
 * specific: low-power, window watchdog, independent watchdog, software, power-on,
 * brown-out (BORRSTF without PORRSTF), and the pin alone last. */
#ifndef RESET_CAUSE_H
#define RESET_CAUSE_H

#include <stdint.h>

#include "stm32f407_regs.h"
#include "wmr_msgs.h"

static inline uint8_t reset_cause_from_csr(uint32_t csr)
{
    if (csr & RCC_CSR_LPWRRSTF) {
        return (uint8_t)WMR_RESET_CAUSE_LOW_POWER;
    }
    if (csr & RCC_CSR_WWDGRSTF) {
        return (uint8_t)WMR_RESET_CAUSE_WINDOW_WATCHDOG;
    }
    if (csr & RCC_CSR_IWDGRSTF) {
        return (uint8_t)WMR_RESET_CAUSE_WATCHDOG;
    }
    if (csr & RCC_CSR_SFTRSTF) {
        return (uint8_t)WMR_RESET_CAUSE_SOFTWARE;
    }
    if (csr & RCC_CSR_PORRSTF) {
        return (uint8_t)WMR_RESET_CAUSE_POWER_ON;
    }
    if (csr & RCC_CSR_BORRSTF) {
        return (uint8_t)WMR_RESET_CAUSE_BROWN_OUT;
    }
    if (csr & RCC_CSR_PINRSTF) {
        return (uint8_t)WMR_RESET_CAUSE_PIN;
    }
    return (uint8_t)WMR_RESET_CAUSE_UNKNOWN;
}

#endif /* RESET_CAUSE_H */
