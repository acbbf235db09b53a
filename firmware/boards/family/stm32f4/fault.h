/* fault: what the STM32F4 boards (stm32f407, qemu) do when the core takes an exception
 * the firmware has no handler for, HardFault included (fault.c).
 *
 * The handler, in order: the outputs to zero (board_outputs_off: registers only, no RAM
 * state trusted), the exception number, the stacked frame and the fault status
 * registers into a record in no-init RAM, a system reset (SCB AIRCR SYSRESETREQ). After
 * the reset the application reads the record once (board_fault_record_take) and reports
 * it in a LOG; the board reports the reset as "software" while a record is present. */
#ifndef FAULT_H
#define FAULT_H

#include "board.h"

/* Every vector without a handler of its own ends here (startup.c's default_handler:
 * NMI, HardFault, to which MemManage, BusFault and UsageFault escalate as they are not
 * enabled, SVCall, PendSV, unused IRQs): frame is the stacked exception frame, exc_return
 * the LR on entry. Does not return. */
void fault_record_and_reset(const uint32_t *frame, uint32_t exc_return);

/* 1 when the last reset was the fault handler's (a record is waiting). */
int fault_record_present(void);

#endif /* FAULT_H */
