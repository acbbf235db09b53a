/* hil_scs: the NVIC, SysTick's counter and DWT's cycle counter of the virtual HIL's
 * Cortex-M4 (see hil_cpu.h), after the ARMv7-M Architecture Reference Manual: B1.5.4
 * (priorities and preemption), B3.3 (SysTick), B3.4 (NVIC), C1.8.7 (DWT_CYCCNT). The
 * host's model of the registers (host/wmrtrack/hil/scs.py) calls these; the tests
 * (tests/test_hil_models.py) hold them to the manual through it. */
#include "hil_cpu.h"

#include <string.h>

#define EXC_RESET 1u
#define EXC_NMI 2u
#define EXC_HARDFAULT 3u
#define EXC_SYSTICK 15u
#define NO_PRIORITY 256                       /* thread mode: below every exception */

void hil_nvic_reset(hil_cpu_t *c)
{
    memset(&c->nvic, 0, sizeof c->nvic);
}

static int takeable(const hil_cpu_t *c, uint32_t exception)
{
    if (exception >= HIL_IRQ0) {
        return c->nvic.enabled[exception - HIL_IRQ0] != 0u;
    }
    return 1;
}

/* Reset, NMI and HardFault have the fixed priorities -3, -2 and -1; PRIGROUP n makes
 * bits n..0 the subpriority, which decides nothing about preemption. */
int hil_nvic_group_priority(const hil_cpu_t *c, uint32_t exception)
{
    uint32_t sub = c->nvic.prigroup + 1u;
    if (exception == EXC_RESET) {
        return -3;
    }
    if (exception == EXC_NMI) {
        return -2;
    }
    if (exception == EXC_HARDFAULT) {
        return -1;
    }
    return (int)((c->nvic.priority[exception] >> sub) << sub);
}

static int execution_priority(const hil_cpu_t *c)
{
    int best = NO_PRIORITY;
    uint32_t i;
    for (i = 0u; i < c->nvic.nactive; ++i) {
        int p = hil_nvic_group_priority(c, c->nvic.active[i]);
        if (p < best) {
            best = p;
        }
    }
    return best;
}

uint32_t hil_nvic_candidate(const hil_cpu_t *c)
{
    uint32_t e, best = 0u;
    int best_priority = NO_PRIORITY;
    for (e = 1u; e < HIL_EXCEPTIONS; ++e) {
        if (c->nvic.pending[e] && takeable(c, e)) {
            int p = hil_nvic_group_priority(c, e);
            if (best == 0u || p < best_priority) {   /* ties: the lower number, met first */
                best = e;
                best_priority = p;
            }
        }
    }
    if (best == 0u || c->nvic.nactive == 0u) {
        return best;
    }
    return best_priority < execution_priority(c) ? best : 0u;
}

void hil_nvic_set_pending(hil_cpu_t *c, uint32_t exception)
{
    if (exception == 0u || exception >= HIL_EXCEPTIONS || c->nvic.pending[exception]) {
        return;
    }
    c->nvic.pending[exception] = 1u;
    if (takeable(c, exception)) {
        c->attention = 1u;                    /* the core looks before its next instruction */
    }
}

void hil_nvic_clear_pending(hil_cpu_t *c, uint32_t exception)
{
    if (exception == 0u || exception >= HIL_EXCEPTIONS) {
        return;
    }
    c->nvic.pending[exception] = 0u;
    if (exception >= HIL_IRQ0 && c->nvic.level[exception - HIL_IRQ0]) {
        c->nvic.pending[exception] = 1u;      /* still asserted: pending again */
    }
}

void hil_nvic_set_level(hil_cpu_t *c, uint32_t irq, int high)
{
    if (irq >= HIL_IRQ_LINES) {
        return;
    }
    if (high && !c->nvic.level[irq]) {
        c->nvic.level[irq] = 1u;
        hil_nvic_set_pending(c, HIL_IRQ0 + irq);
    } else if (!high) {
        c->nvic.level[irq] = 0u;
    }
}

void hil_nvic_entered(hil_cpu_t *c, uint32_t exception)
{
    c->nvic.pending[exception] = 0u;
    if (c->nvic.nactive < HIL_EXCEPTIONS) {
        c->nvic.active[c->nvic.nactive++] = (uint8_t)exception;
    }
}

void hil_nvic_returned(hil_cpu_t *c)
{
    uint32_t e;
    if (c->nvic.nactive == 0u) {
        return;
    }
    e = c->nvic.active[--c->nvic.nactive];
    if (e >= HIL_IRQ0 && c->nvic.level[e - HIL_IRQ0]) {
        c->nvic.pending[e] = 1u;
    }
    c->attention = 1u;                        /* what was held back by the handler may go now */
}

/* ---- SysTick ---- */

static uint64_t systick_divider(const hil_cpu_t *c)
{
    return (c->systick.csr & 4u) ? 1u : 8u;   /* CLKSOURCE: the core clock, or the core clock / 8 */
}

uint32_t hil_systick_value(const hil_cpu_t *c, uint64_t now)
{
    const hil_systick_t *s = &c->systick;
    uint64_t n;
    if (!(s->csr & 1u)) {
        return s->value0;
    }
    n = (now - s->t0) / systick_divider(c);
    if (n <= s->value0) {
        return s->value0 - (uint32_t)n;
    }
    /* past 0: reloaded from RVR, then RVR + 1 counts a period */
    return s->rvr ? s->rvr - (uint32_t)((n - s->value0 - 1u) % ((uint64_t)s->rvr + 1u)) : 0u;
}

uint64_t hil_systick_next_wrap(const hil_cpu_t *c, uint64_t now)
{
    const hil_systick_t *s = &c->systick;
    uint64_t div = systick_divider(c), n, period, j, tick;
    if (!(s->csr & 1u)) {
        return UINT64_MAX;
    }
    n = (now - s->t0) / div;                  /* counts since the anchor */
    if (s->value0 >= 1u && n < s->value0) {
        tick = s->value0;                     /* the step from 1 to 0 of the count now running */
    } else if (s->rvr == 0u) {
        return UINT64_MAX;                    /* RVR 0: the counter stops at 0 */
    } else {
        period = (uint64_t)s->rvr + 1u;
        j = (n - s->value0 + period - 1u) / period;
        if (j < 1u) {
            j = 1u;
        }
        tick = s->value0 + j * period;
        if (tick <= n) {
            tick += period;
        }
    }
    return s->t0 + tick * div;
}

uint32_t hil_dwt_cyccnt(const hil_cpu_t *c, uint64_t now)
{
    return (uint32_t)(c->dwt.cyccnt0 + (c->dwt.counting ? (uint32_t)(now - c->dwt.t0) : 0u));
}

int hil_scs_read(hil_cpu_t *c, uint32_t address, uint32_t *value)
{
    switch (address) {
    case 0xE0001004u:                         /* DWT_CYCCNT */
        *value = hil_dwt_cyccnt(c, c->cycles);
        return 1;
    case 0xE000E010u:                         /* SYST_CSR: COUNTFLAG reads as 1 once per wrap */
        *value = c->systick.csr | (c->systick.countflag << 16);
        c->systick.countflag = 0u;
        return 1;
    case 0xE000E014u:                         /* SYST_RVR */
        *value = c->systick.rvr;
        return 1;
    case 0xE000E018u:                         /* SYST_CVR */
        *value = hil_systick_value(c, c->cycles);
        return 1;
    default:
        return 0;
    }
}
