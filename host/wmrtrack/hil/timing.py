"""An estimate of the Cortex-M4's cycles from the instruction mix, next to the HIL's
instruction counts (which are its time base: one instruction = one cycle).

Each instruction of the image is given its cost from the Cortex-M4 Technical Reference
Manual (r0p1, 3.3.1, table 3-1) by a static decode of the code (``cost_table``); the
engine adds an instruction's cost each time it executes it, the refill of a taken
branch (or any other change of flow) when the next instruction is not the sequential
one, and the exception entry and return latencies. Labelled an estimate everywhere it
is shown: it leaves out flash wait states (the ART accelerator hides most of them at
5 wait states, not all), the pipelining of consecutive loads and stores, and the
data-dependent cycles of a divide (its mid value is taken).
"""

from __future__ import annotations

#: the table's costs (cycles), by class
COSTS = {
    "default": 1,           # data processing, moves, compares, MUL, UMULL/SMULL, not-taken branches, VADD, VMUL, VCVT
    "load_store": 2,        # LDR*, STR* (single)
    "dual": 3,              # LDRD, STRD
    "mla": 2,               # MLA, MLS
    "divide": 7,            # SDIV, UDIV: 2 to 12, data-dependent
    "vdiv_vsqrt": 14,       # VDIV.F32, VSQRT.F32
    "vldr_vstr": 2,         # VLDR, VSTR
}
BRANCH_REFILL = 2           # a taken branch: 1 + P, P = 1..3 (pipeline refill)
EXCEPTION_LATENCY = 12      # entry, and return (with FP lazy stacking, the same)


def _multiple(regs: int, extra: int = 0) -> int:
    """LDM, STM, PUSH, POP, VLDM, VSTM: 1 + N."""
    return 1 + bin(regs).count("1") + extra


def cost_of(hw1: int, hw2: int) -> tuple[int, int]:
    """(cycles, size in bytes) of the Thumb instruction whose halfwords are hw1, hw2
    (encodings: ARMv7-M Architecture Reference Manual A5.2, A5.3, A7.7)."""
    if hw1 >> 11 < 0x1D:                                    # 16-bit (A5.2)
        if 0x4800 <= hw1 <= 0x9FFF:
            return COSTS["load_store"], 2                   # LDR literal; LDR/STR register, immediate, SP-relative
        if hw1 & 0xFE00 in (0xB400, 0xBC00):                # PUSH, POP (a POP of PC: its refill counted as a branch's)
            return _multiple(hw1 & 0xFF, hw1 >> 8 & 1), 2
        if hw1 & 0xF000 == 0xC000:                          # LDM, STM
            return _multiple(hw1 & 0xFF), 2
        return COSTS["default"], 2
    vfp = (hw2 >> 9) & 7 == 5                               # coprocessor 10 or 11
    if 0xE800 <= hw1 <= 0xE9FF:                             # load/store multiple, dual, exclusive, table branch
        if not hw1 & 0x0040:
            return _multiple(hw2), 4                        # LDM.W, STM.W, PUSH.W, POP.W
        if hw1 & 0x0120 or hw1 & 0x0100:
            return COSTS["dual"], 4                         # LDRD, STRD
        return COSTS["default"], 4                          # LDREX, STREX, TBB, TBH
    if 0xEC00 <= hw1 <= 0xEDFF and vfp:                     # extension register load/store (A7.6)
        if hw1 & 0xFF20 == 0xED00:
            return COSTS["vldr_vstr"], 4                    # VLDR, VSTR
        if hw1 & 0xFFE0 == 0xEC40:
            return COSTS["default"], 4                      # VMOV of two core registers
        return 1 + (hw2 & 0xFF), 4                          # VLDM, VSTM, VPUSH, VPOP: 1 + N
    if hw1 & 0xFFB0 == 0xEE80 and vfp and hw2 & 0x0050 == 0:
        return COSTS["vdiv_vsqrt"], 4                       # VDIV.F32
    if hw1 & 0xFFBF == 0xEEB1 and vfp and hw2 & 0x00D0 == 0x00C0:
        return COSTS["vdiv_vsqrt"], 4                       # VSQRT.F32
    if hw1 & 0xFE00 == 0xF800:
        return COSTS["load_store"], 4                       # LDR*.W, STR*.W (single)
    if hw1 & 0xFFF0 == 0xFB00 and hw2 & 0x00E0 == 0 and hw2 >> 12 != 0xF:
        return COSTS["mla"], 4                              # MLA, MLS (MUL: Ra = 0b1111)
    if hw1 & 0xFFD0 == 0xFB90 and hw2 & 0x00F0 == 0x00F0:
        return COSTS["divide"], 4                           # SDIV (0xFB9x), UDIV (0xFBBx)
    return COSTS["default"], 4


def cost_table(code: bytes | bytearray, base: int, functions) -> bytearray:
    """One byte per halfword of ``code`` (at address ``base``): the cost of the
    instruction starting there (bits 0-6) and whether it is 32 bits (bit 7), decoded
    through each function of ``functions`` ((address, size, name), from the ELF)."""
    table = bytearray(len(code) // 2)
    for address, size, _ in functions:
        at, end = address - base, address - base + size
        while 0 <= at < end and at + 2 <= len(code):
            hw1 = code[at] | code[at + 1] << 8
            hw2 = code[at + 2] | code[at + 3] << 8 if at + 4 <= len(code) else 0
            cycles, n = cost_of(hw1, hw2)
            table[at >> 1] = min(cycles, 0x7F) | (0x80 if n == 4 else 0)
            at += n
    return table
