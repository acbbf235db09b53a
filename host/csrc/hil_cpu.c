/* hil_cpu: see hil_cpu.h. */
#include "hil_cpu.h"

#include <stddef.h>
#include <string.h>

#define OPCODE_WFI 0xBF30u
#define OPCODE_CPSIE_I 0xB662u
#define EXC_RETURN_MIN 0xFFFFFF00u          /* PCs from here up are EXC_RETURN values */
#define XPSR_ALIGNED_BIT (1u << 9)          /* stacked xPSR: the frame was realigned by 4 */
#define XPSR_IT_MASK 0x0600FC00u            /* EPSR.IT[7:0] (bits 26:25, 15:10) */
#define XPSR_T_BIT (1u << 24)
#define CONTROL_SPSEL (1u << 1)
#define CONTROL_FPCA (1u << 2)
#define BASIC_FRAME 8u                       /* words: r0-r3, r12, lr, pc, xpsr */
#define EXTENDED_FRAME 26u                   /* and s0-s15, FPSCR, a reserved word */

/* the host's register models (cffi extern "Python+C": bindings/build_host.py) */
uint64_t hil_host_mmio_read(uint32_t machine, uint32_t address, uint32_t size);
void hil_host_mmio_write(uint32_t machine, uint32_t address, uint32_t size, uint64_t value);

static hil_usart_t *usart_at(hil_cpu_t *c, uint32_t address)
{
    uint32_t i;
    for (i = 0u; i < c->nusarts; ++i) {
        if (address - c->usart[i].base < 0x400u) {
            return &c->usart[i];
        }
    }
    return NULL;
}

static hil_i2c_t *i2c_at(hil_cpu_t *c, uint32_t address)
{
    return (c->i2c != NULL && address - c->i2c->base < 0x400u) ? c->i2c : NULL;
}

static hil_dma_t *dma_at(hil_cpu_t *c, uint32_t address)
{
    return (c->dma != NULL && address - c->dma->base < 0x400u) ? c->dma : NULL;
}

/* A byte or halfword access is to the aligned word (the host's rule too: hil/cpu.py). */
static uint32_t part_of(uint32_t word, uint32_t address, unsigned size)
{
    return size >= 4u ? word : (word >> (8u * (address & 3u))) & ((1u << (8u * size)) - 1u);
}

uint64_t hil_mmio_read(void *uc, uint64_t offset, unsigned size, void *window)
{
    const hil_window_t *w = (const hil_window_t *)window;
    uint32_t address = w->base + (uint32_t)offset, value;
    hil_usart_t *u;
    hil_i2c_t *i2c;
    hil_dma_t *dma;
    (void)uc;
    /* the counters the main loop reads each time it wakes, and the USARTs, without the host */
    if (address >= 0xE0000000u) {
        if (hil_scs_read(w->cpu, address & ~3u, &value)) {
            return part_of(value, address, size);
        }
    } else if ((u = usart_at(w->cpu, address)) != NULL) {
        if (!u->clocked) {
            return 0u;                        /* its clock stopped (RCC): reads 0 */
        }
        if (hil_usart_read(w->cpu, u, (address - u->base) & ~3u, &value)) {
            return part_of(value, address, size);
        }
    } else if ((i2c = i2c_at(w->cpu, address)) != NULL) {
        if (!i2c->clocked) {
            return 0u;
        }
        if (hil_i2c_read(i2c, (address - i2c->base) & ~3u, &value)) {
            return part_of(value, address, size);
        }
    } else if ((dma = dma_at(w->cpu, address)) != NULL) {
        if (!dma->clocked) {
            return 0u;
        }
        if (hil_dma_read(w->cpu, dma, (address - dma->base) & ~3u, &value)) {
            return part_of(value, address, size);
        }
    }
    w->cpu->host_accesses += 1u;
    return hil_host_mmio_read(w->machine, address, size);
}

void hil_mmio_write(void *uc, uint64_t offset, unsigned size, uint64_t value, void *window)
{
    const hil_window_t *w = (const hil_window_t *)window;
    uint32_t address = w->base + (uint32_t)offset;
    hil_usart_t *u = address < 0xE0000000u ? usart_at(w->cpu, address) : NULL;
    hil_i2c_t *i2c = address < 0xE0000000u ? i2c_at(w->cpu, address) : NULL;
    hil_dma_t *dma = address < 0xE0000000u ? dma_at(w->cpu, address) : NULL;
    /* a byte or halfword store: its lanes of the aligned word */
    uint32_t shift = size >= 4u ? 0u : 8u * (address & 3u);
    uint32_t mask = size >= 4u ? 0xFFFFFFFFu : ((1u << (8u * size)) - 1u) << shift;
    uint32_t lanes = ((uint32_t)value << shift) & mask;
    (void)uc;
    /* a block whose clock is stopped ignores writes; one the native model refuses goes
     * to the host's, which names what is not modelled */
    if (u != NULL && (!u->clocked || hil_usart_write(w->cpu, u, (address - u->base) & ~3u, lanes, mask))) {
        return;
    }
    if (i2c != NULL && (!i2c->clocked || hil_i2c_write(i2c, (address - i2c->base) & ~3u, lanes, mask))) {
        return;
    }
    if (dma != NULL && (!dma->clocked || hil_dma_write(w->cpu, dma, (address - dma->base) & ~3u, lanes, mask))) {
        hil_usart_dma_look(w->cpu);           /* a stream just enabled serves a TXE asking */
        return;
    }
    w->cpu->host_accesses += 1u;
    hil_host_mmio_write(w->machine, address, size, value);
}

/* The host's bytes of [address, address + size) when they are all in one RAM, or NULL.
 * (Words are copied as they are: the host, like the core, is little-endian.) */
static uint8_t *ram_at(const hil_cpu_t *c, uint32_t address, uint32_t size)
{
    uint32_t i;
    for (i = 0u; i < 2u; ++i) {
        if (c->ram[i] != NULL && address - c->ram_base[i] < c->ram_size[i]
            && size <= c->ram_size[i] - (address - c->ram_base[i])) {
            return c->ram[i] + (address - c->ram_base[i]);
        }
    }
    return NULL;
}

static int ram_write(hil_cpu_t *c, void *uc, uint32_t address, const void *bytes, uint32_t size)
{
    uint8_t *p = ram_at(c, address, size);
    if (p != NULL) {
        memcpy(p, bytes, size);
        return 0;
    }
    return c->api.mem_write(uc, address, bytes, size) == 0 ? 0 : -1;
}

static int ram_read(hil_cpu_t *c, void *uc, uint32_t address, void *bytes, uint32_t size)
{
    const uint8_t *p = ram_at(c, address, size);
    if (p != NULL) {
        memcpy(bytes, p, size);
        return 0;
    }
    return c->api.mem_read(uc, address, bytes, size) == 0 ? 0 : -1;
}

/* A vector: from the flash's bytes when VTOR points into them, else through unicorn. */
static int vector_read(hil_cpu_t *c, void *uc, uint32_t address, uint32_t *vector)
{
    uint64_t offset = (uint64_t)address - c->code_base;
    if (address >= c->code_base && offset + 4u <= c->code_size) {
        *vector = (uint32_t)c->code[offset] | ((uint32_t)c->code[offset + 1u] << 8)
                  | ((uint32_t)c->code[offset + 2u] << 16) | ((uint32_t)c->code[offset + 3u] << 24);
        return 0;
    }
    return ram_read(c, uc, address, vector, 4u);
}

static uint16_t halfword_at(const hil_cpu_t *c, uint64_t offset)
{
    return (uint16_t)(c->code[offset] | (c->code[offset + 1u] << 8));
}

/* Thumb: a halfword 0b11101, 0b11110 or 0b11111 in its top bits starts a 32-bit instruction. */
static uint32_t size_at(const hil_cpu_t *c, uint64_t address)
{
    uint64_t offset = address - c->code_base;
    if (address < c->code_base || offset + 2u > c->code_size) {
        return 2u;
    }
    return (halfword_at(c, offset) >> 11) >= 0x1Du ? 4u : 2u;
}

/* The IT block's instructions up to `address` that ran no hook (condition failed) are
 * counted as executed; `address` itself, if it is the next of the block, is passed. */
static void account_it_block(hil_cpu_t *c, uint64_t address)
{
    while (c->it_left > 0u && c->it_next < address) {
        c->cycles += 1u;
        c->instructions += 1u;
        c->est_cycles += 1u;
        c->it_next += size_at(c, c->it_next);
        c->it_left -= 1u;
    }
    if (c->it_left > 0u && c->it_next == address) {
        c->it_next += size_at(c, address);
        c->it_left -= 1u;
    } else if (c->it_left > 0u) {
        c->it_left = 0u;                     /* left the block (an exception): nothing more to count */
    }
}

/* The exception takeable before the instruction at `address`, taken: 1 when the core
 * now runs its handler (the instruction at `address` is its return address), 0 when
 * none is takeable here, -1 when one is but its entry failed here (the host takes it
 * after the stop, and escalates). Masked by PRIMASK, the CPSIE that unmasks it looks
 * again; inside an IT block, the next instruction does (the host's rule: never in the
 * middle of an IT block). */
static int take_takeable(hil_cpu_t *c, void *uc, uint32_t address)
{
    uint32_t exception = hil_nvic_candidate(c);
    int state;
    if (exception == 0u) {
        c->attention = 0u;
        return 0;
    }
    state = hil_interrupt_state(c, uc, address);
    if (state < 0) {
        return -1;
    }
    if ((state & 1) && exception != 2u && exception != 3u) {    /* PRIMASK: all but NMI and HardFault */
        c->attention = 0u;
        return 0;
    }
    if (state & 2) {
        return 0;
    }
    c->attention = 0u;
    if (hil_exception_enter(c, uc, exception, address) != 0) {
        return -1;
    }
    c->entries += 1u;
    return 1;
}

static void stop_before(hil_cpu_t *c, void *uc, uint64_t address, uint32_t why)
{
    c->stop = why;
    c->stop_next = 0u;
    c->next_pc = (uint32_t)address;
    (void)c->api.emu_stop(uc);
}

/* The instruction at `address` belongs to the IT block running now: after the block's
 * instructions skipped on the way (a failed condition runs no hook), it is the next one. */
static int in_it_block(const hil_cpu_t *c, uint32_t address)
{
    uint32_t left = c->it_left, next = c->it_next;
    while (left > 0u && next < address) {
        next += size_at(c, next);
        left -= 1u;
    }
    return left > 0u && next == address;
}

void hil_code_hook(void *uc, uint64_t address, uint32_t size, void *user)
{
    hil_cpu_t *c = (hil_cpu_t *)user;
    uint64_t offset = address - c->code_base;
    (void)size;
    if (c->cycles >= c->native_at) {
        hil_native_fire(c);                   /* a byte out or in: may pend an interrupt, taken below */
    }
    /* a stop asked for here is taken before this instruction executes (unicorn checks
     * for it after every code hook): it runs when the emulation resumes at it */
    if (c->stop_next || c->cycles >= c->deadline) {
        stop_before(c, uc, address, c->stop_next ? HIL_STOP_REQUESTED : HIL_STOP_DEADLINE);
        return;
    }
    if (c->attention) {
        /* taken: unicorn goes on at the handler, this instruction not executed (a PC
         * written from a code hook redirects the core: SPEC 13) */
        int taken = take_takeable(c, uc, (uint32_t)address);
        if (taken != 0) {
            if (taken < 0) {
                stop_before(c, uc, address, HIL_STOP_REQUESTED);
            }
            return;
        }
    }
    account_it_block(c, address);
    c->cycles += 1u;
    c->instructions += 1u;
    c->pc = (uint32_t)address;
    if (address >= c->code_base && offset + 2u <= c->code_size) {
        uint16_t op = halfword_at(c, offset);
        c->executed[offset >> 1] = 1u;
        if (c->cost != NULL) {
            uint8_t e = c->cost[offset >> 1];
            c->est_cycles += (uint64_t)(e & 0x7Fu) + ((uint32_t)address != c->next_seq ? c->est_refill : 0u);
            c->next_seq = (uint32_t)address + ((e & 0x80u) ? 4u : 2u);
        }
        if ((op & 0xFF00u) == 0xBF00u && (op & 0xFu) != 0u) {
            /* IT: its mask's lowest set bit says how many instructions follow (4 .. 1) */
            uint32_t mask = op & 0xFu;
            c->it_left = (mask & 1u) ? 4u : (mask & 2u) ? 3u : (mask & 4u) ? 2u : 1u;
            c->it_next = (uint32_t)address + 2u;
        } else if (op == OPCODE_WFI) {
            /* asleep until an interrupt, through the native events; woken before the
             * host's next event, the core goes on after the WFI (not executed by unicorn,
             * which would return) */
            uint32_t after = ((uint32_t)address + 2u) | 1u;
            c->next_pc = (uint32_t)address + 2u;
            if (hil_sleep(c, c->deadline) && c->api.reg_write(uc, c->regs.pc, &after) == 0) {
                return;
            }
            c->stop = HIL_STOP_WFI;          /* unicorn returns right after a WFI */
        } else if (op == OPCODE_CPSIE_I && hil_nvic_candidate(c) != 0u) {
            c->attention = 1u;               /* the waiting interrupt is taken after it */
        }
    }
}

void hil_intr_hook(void *uc, uint32_t intno, void *user)
{
    hil_cpu_t *c = (hil_cpu_t *)user;
    uint32_t pc = 0u;
    void *vals[1];
    vals[0] = &pc;
    (void)c->api.reg_read_batch(uc, &c->regs.pc, vals, 1);
    if (pc >= EXC_RETURN_MIN) {
        /* a branch to EXC_RETURN in handler mode (bit 0 of the value is the Thumb bit
         * the branch consumed): done here, and the core goes on; an exception pending
         * behind the handler is taken before the next instruction (hil_nvic_returned
         * asks for the look), which is tail-chaining as the program sees it */
        if (hil_exception_return(c, uc, pc | 1u) == 0) {
            hil_nvic_returned(c);
            return;
        }
        c->stop = HIL_STOP_UNSUPPORTED;
    } else {
        c->stop = HIL_STOP_EXCEPTION;
        c->intno = intno;
        c->pc = pc;
        c->next_pc = pc;
    }
    (void)c->api.emu_stop(uc);
}

/* The registers of a frame, in frame order: r0-r3, r12, lr, pc (return address), xpsr,
 * then s0-s15 and fpscr. */
static int frame_regs(const hil_cpu_t *c, int *ids)
{
    int i, n = 0;
    for (i = 0; i < 4; ++i) {
        ids[n++] = c->regs.r[i];
    }
    ids[n++] = c->regs.r[12];
    ids[n++] = c->regs.lr;
    ids[n++] = c->regs.pc;
    ids[n++] = c->regs.xpsr;
    for (i = 0; i < 16; ++i) {
        ids[n++] = c->regs.s[i];
    }
    ids[n++] = c->regs.fpscr;
    return n;
}

/* SP and CONTROL read (write = 0) or written (write = 1) together. */
static int sp_control(const hil_cpu_t *c, void *uc, uint32_t *sp, uint32_t *control, int write)
{
    int ids[2];
    void *vals[2];
    ids[0] = c->regs.sp;
    ids[1] = c->regs.control;
    vals[0] = sp;
    vals[1] = control;
    return (write ? c->api.reg_write_batch(uc, ids, vals, 2) : c->api.reg_read_batch(uc, ids, vals, 2)) == 0 ? 0 : -1;
}

int hil_exception_enter(hil_cpu_t *c, void *uc, uint32_t exception, uint32_t return_address)
{
    int ids[BASIC_FRAME + 17u];
    uint32_t frame[EXTENDED_FRAME], vector, sp, control, words, exc_return, frameptr, xpsr;
    void *vals[BASIC_FRAME + 17u];
    int i, n = frame_regs(c, ids);
    if (sp_control(c, uc, &sp, &control, 0) != 0) {
        return -1;
    }
    /* the handler runs on the main stack; a thread on the process stack is not modelled */
    if (control & CONTROL_SPSEL) {
        c->stop = HIL_STOP_UNSUPPORTED;
        return -1;
    }
    words = (control & CONTROL_FPCA) ? EXTENDED_FRAME : BASIC_FRAME;
    for (i = 0; i < n; ++i) {
        vals[i] = &frame[i];
    }
    frame[EXTENDED_FRAME - 1u] = 0u;
    if (c->api.reg_read_batch(uc, ids, vals, words == EXTENDED_FRAME ? n : (int)BASIC_FRAME) != 0) {
        return -1;
    }
    xpsr = frame[7];
    /* B1.5.6: the frame is 8-byte aligned (CCR.STKALIGN, 1 on the Cortex-M4): a stack
     * pointer at 4 mod 8 gets a padding word, recorded in the stacked xPSR's bit 9. No
     * exception is taken inside an IT block here, so the stacked IT bits are 0 (the ones
     * unicorn reads may be stale: hil_interrupt_state) */
    frameptr = (sp - 4u * words) & ~7u;
    frame[6] = return_address;
    frame[7] = (xpsr & ~(XPSR_ALIGNED_BIT | XPSR_IT_MASK)) | ((sp & 4u) ? XPSR_ALIGNED_BIT : 0u);
    if (ram_write(c, uc, frameptr, frame, 4u * words) != 0) {
        return -1;
    }
    if (vector_read(c, uc, c->vtor + 4u * exception, &vector) != 0) {
        return -1;
    }
    /* EXC_RETURN: bit 4 clear = an extended frame; 0x1 back to handler mode (nested),
     * 0x9 back to thread mode on the main stack */
    exc_return = 0xFFFFFFE0u | ((words == EXTENDED_FRAME) ? 0u : 0x10u) | (((xpsr & 0x1FFu) != 0u) ? 0x1u : 0x9u);
    {
        int ids2[4];
        uint32_t v[5];
        void *vp[4];
        ids2[0] = c->regs.sp;
        v[0] = frameptr;
        ids2[1] = c->regs.lr;
        v[1] = exc_return;
        ids2[2] = c->regs.xpsr;      /* IPSR = the exception, EPSR: Thumb, no IT block */
        v[2] = (xpsr & 0xF80F0000u & ~XPSR_IT_MASK) | XPSR_T_BIT | exception;
        ids2[3] = c->regs.control;   /* a new FP context starts with the handler's first FP instruction */
        v[3] = control & ~CONTROL_FPCA;
        v[4] = vector | 1u;                  /* bit 0 set: unicorn takes a PC's bit 0 as the Thumb
                                                state, which an M-profile core never leaves */
        c->next_pc = vector & ~1u;
        c->est_cycles += c->est_exception;
        c->next_seq = vector & ~1u;          /* (the entry's latency includes the fetch) */
        for (i = 0; i < 4; ++i) {
            vp[i] = &v[i];
        }
        if (c->api.reg_write_batch(uc, ids2, vp, 4) != 0 || c->api.reg_write(uc, c->regs.pc, &v[4]) != 0) {
            return -1;
        }
    }
    hil_nvic_entered(c, exception);
    return 0;
}

int hil_exception_return(hil_cpu_t *c, void *uc, uint32_t exc_return)
{
    int ids[BASIC_FRAME + 17u];
    uint32_t frame[EXTENDED_FRAME], sp, control, words;
    void *vals[BASIC_FRAME + 17u];
    int i, n = frame_regs(c, ids);
    c->exc_return = exc_return;
    /* B1.5.8: 0xFFFFFFF1 / F9 (basic frame) and E1 / E9 (extended) on the main stack;
     * a return to the process stack (xD) is not modelled */
    if ((exc_return & 0xFFFFFFE0u) != 0xFFFFFFE0u || (exc_return & 0xFu) == 0xDu
        || ((exc_return & 0xFu) != 0x1u && (exc_return & 0xFu) != 0x9u)) {
        return -1;
    }
    if (sp_control(c, uc, &sp, &control, 0) != 0) {
        return -1;
    }
    words = (exc_return & 0x10u) ? BASIC_FRAME : EXTENDED_FRAME;
    if (ram_read(c, uc, sp, frame, 4u * words) != 0) {
        return -1;
    }
    for (i = 0; i < n; ++i) {
        vals[i] = &frame[i];
    }
    frame[6] &= ~1u;
    c->next_pc = frame[6];
    c->est_cycles += c->est_exception;
    c->next_seq = frame[6];
    sp += 4u * words + ((frame[7] & XPSR_ALIGNED_BIT) ? 4u : 0u);
    frame[7] &= ~XPSR_ALIGNED_BIT;
    frame[7] |= XPSR_T_BIT;
    if (c->api.reg_write_batch(uc, ids, vals, words == EXTENDED_FRAME ? n : (int)BASIC_FRAME) != 0) {
        return -1;
    }
    control = (words == EXTENDED_FRAME) ? (control | CONTROL_FPCA) : (control & ~CONTROL_FPCA);
    return sp_control(c, uc, &sp, &control, 1);
}

int hil_interrupt_state(hil_cpu_t *c, void *uc, uint32_t address)
{
    int ids[1];
    uint32_t primask = 0u;
    void *vals[1];
    ids[0] = (int)c->primask_reg;
    vals[0] = &primask;
    if (c->api.reg_read_batch(uc, ids, vals, 1) != 0) {
        return -1;
    }
    /* inside an IT block: the instruction at `address` is the block's next one. Not from
     * xPSR: QEMU keeps the IT state at translation time, and the IT bits unicorn reads
     * are stale between its own exceptions (an interrupt was taken inside a block) */
    return (int)((primask & 1u) | (in_it_block(c, address) ? 2u : 0u));
}

const hil_callbacks_t hil_callbacks = {hil_code_hook, hil_intr_hook, hil_mmio_read, hil_mmio_write};
