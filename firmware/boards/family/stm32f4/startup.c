/* Startup of the STM32F407: a typed vector table with weak default handlers (fault.c:
 * outputs off, a record, a reset), and the reset handler that copies .data, zeroes .bss,
 * enables the FPU and calls main. */
#include <stdint.h>

#include "fault.h"
#include "stm32f4_regs.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void reset_handler(void);
void default_handler(void);

typedef void (*vector_t)(void);

typedef struct {
    uint32_t *initial_sp;
    vector_t reset, nmi, hard_fault, mem_manage, bus_fault, usage_fault;
    vector_t reserved1[4];
    vector_t sv_call, debug_monitor, reserved2, pend_sv, systick;
    vector_t irq[82];              /* RM0090 table 61: positions 0..81 */
} vector_table_t;

#define WEAK_ALIAS __attribute__((weak, alias("default_handler")))
void nmi_handler(void) WEAK_ALIAS;
void hard_fault_handler(void) WEAK_ALIAS;
void mem_manage_handler(void) WEAK_ALIAS;
void bus_fault_handler(void) WEAK_ALIAS;
void usage_fault_handler(void) WEAK_ALIAS;
void sv_call_handler(void) WEAK_ALIAS;
void debug_monitor_handler(void) WEAK_ALIAS;
void pend_sv_handler(void) WEAK_ALIAS;
void systick_handler(void) WEAK_ALIAS;
void usart1_irq_handler(void) WEAK_ALIAS;
void usart2_irq_handler(void) WEAK_ALIAS;
void dma2_stream7_irq_handler(void) WEAK_ALIAS;

__attribute__((section(".isr_vector"), used))
const vector_table_t vector_table = {
    .initial_sp = &_estack,
    .reset = reset_handler,
    .nmi = nmi_handler,
    .hard_fault = hard_fault_handler,
    .mem_manage = mem_manage_handler,
    .bus_fault = bus_fault_handler,
    .usage_fault = usage_fault_handler,
    .reserved1 = {0, 0, 0, 0},
    .sv_call = sv_call_handler,
    .debug_monitor = debug_monitor_handler,
    .reserved2 = 0,
    .pend_sv = pend_sv_handler,
    .systick = systick_handler,
    .irq = {   /* position: handler (37 USART1, 38 USART2, 70 DMA2 stream 7) */
        default_handler, default_handler, default_handler, default_handler,  /* 0.. */
        default_handler, default_handler, default_handler, default_handler,  /* 4.. */
        default_handler, default_handler, default_handler, default_handler,  /* 8.. */
        default_handler, default_handler, default_handler, default_handler,  /* 12.. */
        default_handler, default_handler, default_handler, default_handler,  /* 16.. */
        default_handler, default_handler, default_handler, default_handler,  /* 20.. */
        default_handler, default_handler, default_handler, default_handler,  /* 24.. */
        default_handler, default_handler, default_handler, default_handler,  /* 28.. */
        default_handler, default_handler, default_handler, default_handler,  /* 32.. */
        default_handler, usart1_irq_handler, usart2_irq_handler, default_handler,  /* 36.. */
        default_handler, default_handler, default_handler, default_handler,  /* 40.. */
        default_handler, default_handler, default_handler, default_handler,  /* 44.. */
        default_handler, default_handler, default_handler, default_handler,  /* 48.. */
        default_handler, default_handler, default_handler, default_handler,  /* 52.. */
        default_handler, default_handler, default_handler, default_handler,  /* 56.. */
        default_handler, default_handler, default_handler, default_handler,  /* 60.. */
        default_handler, default_handler, default_handler, default_handler,  /* 64.. */
        default_handler, default_handler, dma2_stream7_irq_handler, default_handler,  /* 68.. */
        default_handler, default_handler, default_handler, default_handler,  /* 72.. */
        default_handler, default_handler, default_handler, default_handler,  /* 76.. */
        default_handler, default_handler,  /* 80.. */
    },
};

/* Naked: no prologue may touch a stack that could be the fault's cause. The frame is on
 * the stack the interrupted code used (EXC_RETURN bit 2: 0 MSP, 1 PSP). */
__attribute__((naked)) void default_handler(void)
{
    __asm__ volatile(
        "tst lr, #4\n\t"
        "ite eq\n\t"
        "mrseq r0, msp\n\t"
        "mrsne r0, psp\n\t"
        "mov r1, lr\n\t"
        "b fault_record_and_reset\n\t");
}

void reset_handler(void)
{
    uint32_t *src = &_sidata;
    uint32_t *dst;
    for (dst = &_sdata; dst < &_edata; ++dst) {
        *dst = *src++;
    }
    for (dst = &_sbss; dst < &_ebss; ++dst) {
        *dst = 0u;
    }
    SCB_CPACR |= SCB_CPACR_CP10_CP11_FULL;      /* FPU on before any float instruction */
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    (void)main();
    for (;;) {
    }
}
