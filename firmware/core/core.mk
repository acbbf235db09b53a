# Compiler flags of the C core: the single definition, used by the Makefile and by
# bindings/build_wmr.py (which reads CORE_ARITH_FLAGS from this file).

# Arithmetic: IEEE single precision exactly as written on every target (no fused
# multiply-add contraction; fast-math stays off, the default), sqrtf as one instruction
# (-fno-math-errno; note that a later -fno-fast-math would switch math-errno back on and
# bring a call to libm's sqrtf next to each vsqrt.f32 -- the disassembly test catches it).
CORE_ARITH_FLAGS := -std=c99 -O2 -ffp-contract=off -fno-math-errno

# Warnings: the library must build clean with these on host and ARM.
CORE_WARN_FLAGS := -Wall -Wextra -Wpedantic -Wundef -Wdouble-promotion -Wconversion -Wshadow \
                   -Wstrict-prototypes -Wmissing-prototypes -Werror

# Cortex-M4F of the STM32F407.
CORE_ARM_FLAGS := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard
