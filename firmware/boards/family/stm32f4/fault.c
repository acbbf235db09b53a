/* fault: see fault.h. One implementation for both STM32F4 boards. */
#include "fault.h"

#include "stm32f4_regs.h"

/* At the top of SRAM, outside every section (the linker script defines the symbol and
 * keeps everything else below it): neither the startup code nor a loader writes there
 * (QEMU's re-fills every loadable segment, .bss and NOLOAD ones too, on a system reset),
 * so the record survives the reset that follows the fault. */
extern board_fault_record_t fault_record;

/* Its own function, so that a debugger (tests/test_faults.py) can stop where the outputs
 * are off and the record is written, just before the reset. */
__attribute__((noinline, noreturn)) static void system_reset(void)
{
    __asm__ volatile("dsb" ::: "memory");
    SCB_AIRCR = SCB_AIRCR_RESET;
    __asm__ volatile("dsb" ::: "memory");
    for (;;) {
        /* the reset takes effect */
    }
}

void fault_record_and_reset(const uint32_t *frame, uint32_t exc_return)
{
    uint32_t ipsr;
    board_outputs_off();                      /* first: before anything that could fault again */
    __asm__ volatile("mrs %0, ipsr" : "=r"(ipsr));
    fault_record.exception = ipsr & 0x1FFu;
    fault_record.exc_return = exc_return;
    fault_record.pc = frame[6];
    fault_record.lr = frame[5];
    fault_record.xpsr = frame[7];
    fault_record.cfsr = SCB_CFSR;
    fault_record.hfsr = SCB_HFSR;
    fault_record.bfar = SCB_BFAR;
    fault_record.magic = BOARD_FAULT_MAGIC;
    system_reset();
}

int fault_record_present(void)
{
    return fault_record.magic == BOARD_FAULT_MAGIC;
}

int board_fault_record_take(board_fault_record_t *rec)
{
    if (fault_record.magic != BOARD_FAULT_MAGIC) {
        return 0;
    }
    *rec = fault_record;
    fault_record.magic = 0u;
    return 1;
}
