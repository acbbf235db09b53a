/* STM32F407VG: 1 MB flash, 128 KB SRAM (112 + 16), 64 KB CCM (core-coupled, no DMA).
 * The stack lives at the top of SRAM, below the fault record (its last 64 bytes, which
 * survive a reset), not in CCM: QEMU's STM32F405 (netduinoplus2) maps no CCM, and the
 * image users flash is the image the emulator tests. CCM stays unused. */
ENTRY(reset_handler)

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K - 128K
    KEYS (r)    : ORIGIN = 0x080E0000, LENGTH = 128K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 128K - 64
    NOINIT (rw) : ORIGIN = 0x20000000 + 128K - 64, LENGTH = 64
}

_estack = ORIGIN(RAM) + LENGTH(RAM);
_stack_size = 16K;

/* The fault record (fault.c): the last 64 bytes of SRAM, in no section, so that no
 * loader or startup code writes it and it survives the reset that follows a fault. */
fault_record = ORIGIN(NOINIT);
boot_count = ORIGIN(NOINIT) + 48;
/* A launcher's session nonce (board_random32: magic, value), written by an emulator's
 * loader where the chip has no RNG (boards/pil.py's Qemu: 0x2001FFF4, 0x2001FFF8). */
launch_nonce = ORIGIN(NOINIT) + 52;

/* The signing key's sector (keystore.h): outside the image, written only at flash time. */
key_record = ORIGIN(KEYS);
ASSERT(LENGTH(NOINIT) >= 60, "the fault record, the boot count and the launch nonce do not fit");
ASSERT(launch_nonce == 0x2001FFF4, "boards/pil.py writes the launch nonce at 0x2001FFF4");

SECTIONS
{
    .isr_vector : { KEEP(*(.isr_vector)) } > FLASH
    .text : { *(.text*) *(.rodata*) . = ALIGN(4); } > FLASH
    .ARM.exidx : { *(.ARM.exidx*) } > FLASH
    _sidata = LOADADDR(.data);
    .data : { _sdata = .; *(.data*) . = ALIGN(4); _edata = .; } > RAM AT > FLASH
    .bss (NOLOAD) : { _sbss = .; *(.bss*) *(COMMON) . = ALIGN(4); _ebss = .; } > RAM
    .stack (NOLOAD) : { . = ALIGN(8); . = . + _stack_size; } > RAM
    ASSERT(. <= _estack, "RAM overflow")
}
