/* hil_cpu: the native part of the virtual HIL's Cortex-M4 (host/wmrtrack/hil/cpu.py).
 *
 * Unicorn (PyPI) executes the instructions; what has to happen once per instruction or
 * once per exception would cost microseconds each as Python callbacks, so it is here:
 *
 * - The clock. A code hook counts every instruction executed, and the instructions of
 *   an IT block whose condition failed too (unicorn runs no hook for those; the core
 *   and QEMU's icount spend one on each): the time base is one
 *   instruction = one cycle of the 168 MHz core clock, as QEMU's `-icount shift=0` and
 *   the PIL tests count (a WFI sleep advances `cycles` by the time slept). The hook
 *   stops the emulation before the instruction that would pass `deadline` (the next
 *   event of a peripheral), and keeps the address of the instruction executing: inside
 *   an MMIO callback unicorn's own PC is stale (seen: the PC of an earlier instruction
 *   of the block), this one is exact.
 * - Coverage: one byte per halfword of the code region, set when an instruction there
 *   executes (`make hil-coverage` maps them to source lines).
 * - Exception entry and return as the ARMv7-M Architecture Reference Manual gives them
 *   (B1.5.6 PushStack and ExceptionTaken, B1.5.8 ExceptionReturn): the basic frame, or
 *   the extended frame with s0-s15 and FPSCR when CONTROL.FPCA is set (stacked eagerly:
 *   lazy stacking is not visible to the program), the 8-byte alignment of the frame and
 *   xPSR bit 9, EXC_RETURN in LR. Unicorn 2.1.4 models none of it for an M-profile core
 *   without its NVIC: a `bx lr` to EXC_RETURN reaches the interrupt hook as an
 *   exception at a PC in 0xFFFFFFxx, which is where the return is done.
 *
 * - The System Control Space's state that a run touches all the time: the NVIC (enable,
 *   pending, active, priority, the lines the peripherals assert, which exception to take:
 *   B1.5.4, B3.4), SysTick's counter (B3.3) and DWT's cycle counter (C1.8.7). With it
 *   here, an interrupt is taken inside the emulation, at the instruction where it
 *   becomes takeable (after the CPSIE that unmasks it, at the access that pends it, at
 *   the return of the handler before it: tail-chaining), without a stop; and the
 *   counters' registers are read without leaving native code. The registers' other
 *   behaviour (writes, the SCB) stays with the host's models (host/wmrtrack/hil/scs.py),
 *   which keep their state here.
 *
 * Only the main stack is modelled: an exception taken with CONTROL.SPSEL set (a thread
 * on the process stack) stops the machine (HIL_STOP_UNSUPPORTED), never silently. */
#ifndef HIL_CPU_H
#define HIL_CPU_H

#include <stdint.h>

/* The few functions of libunicorn used here, given by the host from the library it
 * loaded (no build-time dependency on unicorn's headers; the signatures are unicorn
 * 2's: uc_err is an int-sized enum). */
typedef struct {
    int (*reg_read_batch)(void *uc, const int *regs, void **vals, int count);
    int (*reg_write_batch)(void *uc, const int *regs, void *const *vals, int count);
    /* a PC written with this one from a code hook redirects the core before the hooked
     * instruction executes; written with reg_write_batch it is lost (the block restarts
     * at the hooked instruction: measured on 2.1.4) */
    int (*reg_write)(void *uc, int regid, const void *value);
    int (*mem_read)(void *uc, uint64_t address, void *bytes, uint64_t size);
    int (*mem_write)(void *uc, uint64_t address, const void *bytes, uint64_t size);
    int (*emu_stop)(void *uc);
} hil_uc_api_t;

/* Unicorn's register numbers (unicorn.arm_const), given by the host. */
typedef struct {
    int r[13];              /* r0 .. r12 */
    int sp, lr, pc, xpsr, control, fpscr;
    int s[16];              /* s0 .. s15 */
} hil_regs_t;

/* The NVIC of the STM32F407 (RM0090 10.1: 82 interrupt lines, 4 priority bits). Arrays
 * are by exception number (1 Reset .. 15 SysTick, 16 + n IRQ n) or by IRQ; the sizes
 * are HIL_EXCEPTIONS = 98 and HIL_IRQ_LINES = 82 (literal: cffi reads this header). */
enum { HIL_IRQ_LINES = 82, HIL_EXCEPTIONS = 98, HIL_IRQ0 = 16 };

typedef struct {
    uint8_t enabled[82];    /* by IRQ: ISER / ICER */
    uint8_t level[82];      /* by IRQ: the line asserted now by its peripheral */
    uint8_t pending[98];    /* by exception */
    uint8_t priority[98];   /* by exception: SHPR for 4 .. 15, IPR for the IRQs (bits 7:4) */
    uint8_t active[98];     /* the active exceptions, innermost last */
    uint32_t nactive;
    uint32_t prigroup;      /* AIRCR.PRIGROUP */
} hil_nvic_t;

/* SysTick (B3.3): the counter read value0 at cycle t0 and counts down from there. */
typedef struct {
    uint32_t csr;           /* ENABLE, TICKINT, CLKSOURCE (COUNTFLAG is countflag) */
    uint32_t rvr;
    uint32_t value0;
    uint32_t countflag;
    uint64_t t0;
} hil_systick_t;

/* DWT's cycle counter (C1.8.7): cyccnt0 at cycle t0, counting while counting != 0
 * (DWT_CTRL.CYCCNTENA and DEMCR.TRCENA, kept by the host). */
typedef struct {
    uint32_t ctrl;
    uint32_t cyccnt0;
    uint32_t counting;
    uint64_t t0;
} hil_dwt_t;

/* A USART (RM0090 30.6) in asynchronous mode, with its far end: the registers a run
 * touches with every byte (SR, DR, CR1) and the byte times are native (hil_usart.c), so
 * that a byte shifted out, a byte arriving and the interrupts they raise cost no stop;
 * the host's model (host/wmrtrack/hil/stm32f4.py Usart) writes the configuration (BRR,
 * CR2, CR3, GTPR, a CR1 the native part refuses) and keeps what this part takes from
 * the clock tree and the pins up to date (pclk_hz, clocked, routed). */
enum { HIL_USARTS = 2, HIL_USART_RX_RING = 65536, HIL_USART_TX_OUT = 4096 };

typedef struct {
    uint32_t base, irq;
    uint32_t sr, dr_rx, brr, cr1, cr2, cr3, gtpr;
    int32_t tdr;            /* the data register's byte waiting for the shift register, or -1 */
    int32_t shifting;       /* the byte in the shift register, or -1 */
    uint32_t sr_read_with;  /* SR as last read (SR then DR clears ORE; SR then a DR write, TC) */
    uint64_t tx_at;         /* the shifting byte is out at this cycle (UINT64_MAX: none) */
    uint64_t rx_at;         /* the next byte from the far end arrives at this cycle */
    double pclk_hz;         /* the bus clock (RCC) */
    double line_baud;       /* the far end's rate */
    uint32_t clocked;       /* RCC's enable bit: 0 reads 0 and ignores writes */
    uint32_t routed;        /* its pins on the USART's alternate function */
    uint32_t garbled;       /* bytes sent at a rate the far end does not understand */
    uint32_t overruns;      /* bytes lost to overruns */
    uint32_t overrun_events;/* times ORE was set */
    uint32_t tx_lost;       /* bytes tx_out had no room for: a fault of this model, refused by the host */
    uint32_t rx_head, rx_tail;
    uint32_t tx_len;
    uint8_t rx_ring[65536]; /* from the far end, not arrived yet */
    uint8_t tx_out[4096];   /* sent to the far end, not collected by the host yet */
} hil_usart_t;

/* Why the last emu_start returned (besides an error unicorn raised). */
/* I2C1 and the devices on its bus (hil_i2c.c), after RM0090 27.3.3 and 27.6 and the
 * devices' datasheets: every access of a transfer is native, as the gyro burst is most of
 * the register accesses of a period. The host's models (hil/stm32f4.py I2c, I2cBus and
 * hil/devices.py Mpu9150, Ak8975) are its facades: they configure it, read its state,
 * and raise what it refuses (`refused`, a HIL_I2C_REFUSED_* naming why). */
typedef struct {
    uint8_t regs[128];
    uint32_t pointer;       /* the register the next byte reads or writes */
    uint32_t first;         /* a write transfer's first byte is the pointer */
    uint32_t read_from, read_count;
    uint32_t present;       /* 0: acknowledges nothing (the IMU gone) */
    uint32_t samples;       /* samples taken into the data registers */
    uint32_t bursts;        /* complete reads of the 14 sensor bytes from 0x3B */
} hil_mpu_t;

typedef struct {
    uint8_t regs[0x13];
    uint32_t pointer, first;
    int32_t field[3];       /* the field the next measurement gives, LSB */
    uint32_t measurements;
    uint32_t data_reads;    /* reads that reached ST2 (0x09): a measurement taken */
    const hil_mpu_t *mpu;   /* reachable only behind its bypass */
} hil_ak_t;

typedef struct {
    uint32_t sda_held;      /* a device holds SDA low (a transfer cut mid-byte) ... */
    uint32_t sda_release_clocks;    /* ... until this many SCL pulses (the recovery's nine) */
    uint32_t scl_pulses;
    hil_mpu_t *mpu;         /* the devices on the bus (NULL: none) */
    hil_ak_t *ak;
} hil_i2c_bus_t;

enum {
    HIL_I2C_REFUSED_NONE = 0,
    HIL_I2C_REFUSED_REGISTER = 1,   /* no such register modelled */
    HIL_I2C_REFUSED_CR1 = 2,        /* SMBus, PEC, general call, clock-stretching options */
    HIL_I2C_REFUSED_CR2 = 3         /* interrupts and DMA */
};

typedef struct {
    uint32_t base;
    uint32_t cr1, cr2, oar1, oar2, ccr, trise, fltr, sr1, dr;
    uint32_t msl, tra;
    int32_t rx_shift;       /* a received byte waiting behind DR (BTF), or -1 */
    uint32_t rx_busy;       /* a byte being received */
    uint32_t stop_pending;
    uint32_t sr1_read;      /* SR1 as last read (SR1 then SR2 clears ADDR; SR1 then DR, SB) */
    int32_t dev;            /* the device addressed: -1 none, 0 the MPU-9150, 1 the AK8975 */
    uint32_t clocked;       /* RCC's enable bit: 0 reads 0 and ignores writes */
    uint32_t routed;        /* SCL and SDA on the I2C's alternate function */
    uint32_t refused;       /* HIL_I2C_REFUSED_* of the last access left undone */
    hil_i2c_bus_t *bus;
} hil_i2c_t;

/* DMA2 (hil_dma.c), after RM0090 10: its streams' registers and interrupt flags, and the
 * transfers a modelled request serves: memory to USART1's data register on stream 7,
 * channel 4 (Table 43), a byte each time the USART's TXE asks (CR3 DMAT), in direct mode.
 * Any other configuration is refused when its stream is enabled (`refused`). */
enum { HIL_DMA_STREAMS = 8 };

typedef struct {
    uint32_t cr, ndtr, par, m0ar, m1ar, fcr;
    uint32_t moved;         /* items moved since the stream was enabled */
    uint32_t total;         /* NDTR when it was enabled */
} hil_dma_stream_t;

enum {
    HIL_DMA_REFUSED_NONE = 0,
    HIL_DMA_REFUSED_REGISTER = 1,   /* no such register modelled */
    HIL_DMA_REFUSED_REQUEST = 2,    /* a stream and channel whose peripheral is not modelled */
    HIL_DMA_REFUSED_MODE = 3        /* a direction, size, increment, FIFO, burst, circular or
                                       double-buffer mode not modelled */
};

typedef struct {
    uint32_t base;
    uint32_t isr[2];        /* LISR (streams 0-3), HISR (4-7) */
    hil_dma_stream_t s[8];
    uint32_t irq[8];        /* each stream's NVIC line */
    uint32_t clocked;       /* RCC's enable bit (AHB1ENR DMA2EN) */
    uint32_t refused;       /* HIL_DMA_REFUSED_* of the last access left undone */
    uint32_t refused_stream;
    uint32_t transfer_errors;
} hil_dma_t;

enum {
    HIL_STOP_NONE = 0,      /* nothing asked for a stop (unicorn's own return) */
    HIL_STOP_DEADLINE = 1,  /* the next instruction would pass the deadline */
    HIL_STOP_WFI = 2,       /* a WFI executed: the core sleeps until an interrupt */
    HIL_STOP_REQUESTED = 3, /* stop_next was set by the host (a model changed what the core
                               must see now), or an interrupt could not be taken here */
    HIL_STOP_EXCEPTION = 5, /* the core raised an exception of its own (intno, pc) */
    HIL_STOP_UNSUPPORTED = 6 /* an exception return or entry this model does not do */
};

typedef struct {
    hil_uc_api_t api;
    hil_regs_t regs;
    uint64_t cycles;        /* core clock cycles since power-on (the time base) */
    uint64_t instructions;  /* instructions executed since power-on */
    uint64_t deadline;      /* no instruction starts at cycles >= deadline */
    uint32_t pc;            /* the instruction executing now (exact in MMIO callbacks) */
    uint32_t next_pc;       /* where execution resumes after the last stop (no register read) */
    uint32_t attention;     /* an exception may be takeable: look before the next instruction
                               (set when one pends, after a CPSIE, after a return) */
    uint32_t vtor;          /* SCB VTOR: where exception entry reads the vector */
    uint32_t primask_reg;   /* unicorn's number for PRIMASK */
    uint32_t entries;       /* exceptions taken inside the emulation (counted, for the tests) */
    uint64_t host_accesses; /* MMIO accesses that reached the host's models (`wmrtrack bench`) */
    uint32_t stop;          /* HIL_STOP_* of the last stop */
    uint32_t stop_next;     /* stop before the next instruction. An MMIO callback must ask
                               for its stop here, never with uc_emu_stop: stopped inside an
                               access, unicorn resumes at its stale PC and executes
                               instructions of the block a second time (seen) */
    uint32_t intno;         /* HIL_STOP_EXCEPTION: unicorn's exception number */
    uint32_t exc_return;    /* the last EXC_RETURN taken */
    uint32_t it_left;       /* instructions of the current IT block not yet accounted */
    uint32_t it_next;       /* the address of the next of them */
    /* the estimate of the Cortex-M4's cycles from the instruction mix (hil/timing.py):
     * per halfword of code the cost of the instruction there (bits 0-6) and its size
     * (bit 7: 32 bits); a change of flow costs est_refill, an exception entry or return
     * est_exception. NULL: no estimate. */
    const uint8_t *cost;
    uint64_t est_cycles;
    uint32_t next_seq;      /* the sequential next instruction's address */
    uint32_t est_refill, est_exception;
    const uint8_t *code;    /* the code region's bytes (flash), for the opcode checks */
    uint64_t code_base, code_size;
    uint8_t *executed;      /* code_size / 2 bytes: 1 where an instruction executed */
    /* the RAMs' bytes (SRAM, CCM: the host's buffers unicorn maps), where exception entry
     * and return move their frames directly; a frame outside them goes through unicorn,
     * which faults where nothing is mapped. No code runs from them (mapped without
     * execute), so no translated code can go stale behind a direct write. */
    uint8_t *ram[2];
    uint32_t ram_base[2], ram_size[2];
    hil_nvic_t nvic;
    hil_systick_t systick;
    hil_dwt_t dwt;
    uint64_t native_at;     /* the next event of a native peripheral (UINT64_MAX: none) */
    uint32_t nusarts;
    hil_usart_t usart[2];
    hil_i2c_t *i2c;         /* I2C1, native (NULL: the host's model alone) */
    hil_dma_t *dma;         /* DMA2, native (NULL: none) */
} hil_cpu_t;

/* The hooks, registered by the host with uc_hook_add and `cpu` as their user data. */
void hil_code_hook(void *uc, uint64_t address, uint32_t size, void *cpu);
void hil_intr_hook(void *uc, uint32_t intno, void *cpu);

/* The callbacks' own addresses, for unicorn: cffi's lib.hil_code_hook taken as a pointer
 * is a wrapper that calls the function, an extra call and a PLT jump on each of the
 * hook's calls (one an instruction: measured, 5 % of a HIL run). */
typedef struct {
    void (*code_hook)(void *uc, uint64_t address, uint32_t size, void *cpu);
    void (*intr_hook)(void *uc, uint32_t intno, void *cpu);
    uint64_t (*mmio_read)(void *uc, uint64_t offset, unsigned size, void *window);
    void (*mmio_write)(void *uc, uint64_t offset, unsigned size, uint64_t value, void *window);
} hil_callbacks_t;
extern const hil_callbacks_t hil_callbacks;

/* An MMIO window (uc_mmio_map): accesses reach the host's register models through
 * hil_host_mmio_read / _write (cffi extern "Python+C" functions, declared by the build
 * in bindings/build_host.py) with the absolute address. Unicorn's own Python binding
 * takes a ctypes callback and two wrappers per access: about 7 us of an access's 10 on
 * this machine, the largest cost of a HIL run before this path. */
typedef struct {
    uint32_t machine;       /* the host's number for the machine the window belongs to */
    uint32_t base;          /* the window's first address */
    hil_cpu_t *cpu;         /* the registers read natively (hil_mmio_read) */
} hil_window_t;

uint64_t hil_mmio_read(void *uc, uint64_t offset, unsigned size, void *window);
void hil_mmio_write(void *uc, uint64_t offset, unsigned size, uint64_t value, void *window);

/* Take exception `exception` (its number: 3 HardFault, 15 SysTick, 16 + n IRQ n) with
 * `return_address` stacked as the frame's PC, the handler's address read from the
 * vector table at cpu->vtor, and mark it active in the NVIC. 0, or -1 with cpu->stop =
 * HIL_STOP_UNSUPPORTED (process stack) or a unicorn error (a frame outside memory: the
 * caller escalates). */
int hil_exception_enter(hil_cpu_t *cpu, void *uc, uint32_t exception, uint32_t return_address);

/* PRIMASK (bit 0) and whether the instruction at `address` is inside an IT block (bit
 * 1, from the instruction clock's own tracking): what decides whether a pending
 * interrupt is taken before it. -1 on a unicorn error. */
int hil_interrupt_state(hil_cpu_t *cpu, void *uc, uint32_t address);

/* ---- the NVIC (hil_scs.c) ----
 * The pending exception that would preempt now, PRIMASK aside (B1.5.4: the highest
 * group priority, then the lowest number; taken only above the execution priority);
 * 0 for none. An IRQ is a candidate only while enabled. */
uint32_t hil_nvic_candidate(const hil_cpu_t *cpu);
int hil_nvic_group_priority(const hil_cpu_t *cpu, uint32_t exception);
void hil_nvic_reset(hil_cpu_t *cpu);
/* A line asserted or released by its peripheral: asserted, its interrupt pends. */
void hil_nvic_set_level(hil_cpu_t *cpu, uint32_t irq, int high);
void hil_nvic_set_pending(hil_cpu_t *cpu, uint32_t exception);
/* ICPR: clear; a line still asserted pends again (level-sensitive, B3.4.1). */
void hil_nvic_clear_pending(hil_cpu_t *cpu, uint32_t exception);
void hil_nvic_entered(hil_cpu_t *cpu, uint32_t exception);
/* The innermost active exception returned; an IRQ whose line is still asserted pends again. */
void hil_nvic_returned(hil_cpu_t *cpu);

/* ---- SysTick and DWT (hil_scs.c) ---- */
uint32_t hil_systick_value(const hil_cpu_t *cpu, uint64_t now);
/* The cycle of the first 1 -> 0 step after `now`, or UINT64_MAX while it never comes. */
uint64_t hil_systick_next_wrap(const hil_cpu_t *cpu, uint64_t now);
uint32_t hil_dwt_cyccnt(const hil_cpu_t *cpu, uint64_t now);
/* The registers the core reads natively: 1 with *value set, or 0 (the host's model). */
int hil_scs_read(hil_cpu_t *cpu, uint32_t address, uint32_t *value);

/* ---- I2C1 and its devices (hil_i2c.c) ---- */
void hil_i2c_reset(hil_i2c_t *i2c);
/* A register of I2C1 (offset from its base, word-aligned): 1 when done, 0 when refused
 * (i2c->refused says why; nothing changed). */
int hil_i2c_read(hil_i2c_t *i2c, uint32_t offset, uint32_t *value);
int hil_i2c_write(hil_i2c_t *i2c, uint32_t offset, uint32_t value, uint32_t mask);
void hil_i2c_scl_edge(hil_i2c_bus_t *bus, int level);
void hil_mpu_power_reset(hil_mpu_t *mpu);
/* A sample of the physical quantities into the data registers, unless asleep: 0, or -1
 * for a value that is not a finite number (nothing changed). */
int hil_mpu_sample(hil_mpu_t *mpu, const double gyro_dps[3], const double accel_g[3], double temp_c);
void hil_mpu_start(hil_mpu_t *mpu, int write);
int hil_mpu_write(hil_mpu_t *mpu, uint8_t byte);
uint8_t hil_mpu_read(hil_mpu_t *mpu);
void hil_mpu_stop(hil_mpu_t *mpu);
void hil_ak_init(hil_ak_t *ak, const hil_mpu_t *mpu);
int hil_ak_present(const hil_ak_t *ak);
void hil_ak_start(hil_ak_t *ak, int write);
int hil_ak_write(hil_ak_t *ak, uint8_t byte);
uint8_t hil_ak_read(hil_ak_t *ak);
void hil_ak_stop(hil_ak_t *ak);

/* ---- DMA2 (hil_dma.c) ---- */
void hil_dma_reset(hil_cpu_t *cpu, hil_dma_t *dma);
/* A register (offset from the base, word-aligned): 1 when done, 0 when refused. After a
 * write the caller lets the USARTs look (hil_usart_dma_look): a stream just enabled
 * serves a TXE already asking. */
int hil_dma_read(hil_cpu_t *cpu, hil_dma_t *dma, uint32_t offset, uint32_t *value);
int hil_dma_write(hil_cpu_t *cpu, hil_dma_t *dma, uint32_t offset, uint32_t value, uint32_t mask);
/* The next byte for USART `u`'s transmitter from the stream serving its TX request
 * (its DMAT set and TXE asking): 1 and the byte, or 0 when none is due. */
int hil_dma_tx_byte(hil_cpu_t *cpu, const hil_usart_t *u, uint8_t *byte);

/* ---- the USARTs and the native events (hil_usart.c) ---- */
void hil_usart_reset(hil_cpu_t *cpu, hil_usart_t *u);
double hil_usart_baud(const hil_usart_t *u);
/* core cycles a frame takes: start bit, 8 or 9 data bits, 1 or 2 stop bits */
uint64_t hil_usart_byte_cycles(const hil_usart_t *u);
/* the far end understands it: its pins routed and its rate within 2.5 % of the line's */
int hil_usart_legible(const hil_usart_t *u);
/* A register at `offset`: 1 with *value (a read) or done (a write), 0 when it is the
 * host model's (the configuration, an unmodelled register). */
int hil_usart_read(hil_cpu_t *cpu, hil_usart_t *u, uint32_t offset, uint32_t *value);
int hil_usart_write(hil_cpu_t *cpu, hil_usart_t *u, uint32_t offset, uint32_t value, uint32_t mask);
/* Bytes from the far end, arriving a byte time apart from now: how many the ring took. */
uint32_t hil_usart_receive(hil_cpu_t *cpu, hil_usart_t *u, const uint8_t *data, uint32_t n);
uint32_t hil_usart_rx_waiting(const hil_usart_t *u);
/* A DMA request may be served now (a stream was enabled): the USARTs' TXE looked at. */
void hil_usart_dma_look(hil_cpu_t *cpu);
/* The next native event recomputed (after the host changed a USART's timing). */
void hil_native_reschedule(hil_cpu_t *cpu);
/* Every native event due at cpu->cycles, in time order. */
void hil_native_fire(hil_cpu_t *cpu);
/* A core asleep (WFI) until an exception is pending and enabled (1: woken, at the cycle
 * of the event that pended it) or `until` (0: the host's next event comes first);
 * native events on the way fire. */
int hil_sleep(hil_cpu_t *cpu, uint64_t until);

/* Return from the active exception with EXC_RETURN `exc_return` (unstack, restore
 * xPSR, CONTROL.FPCA and SP): 0, or -1 (unsupported EXC_RETURN, or a unicorn error). */
int hil_exception_return(hil_cpu_t *cpu, void *uc, uint32_t exc_return);

#endif /* HIL_CPU_H */
