# The C core's compiler flags and the portable firmware's source lists: the single
# definition, read by the Makefile and by bindings/build_wmr.py.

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

# The portable firmware, every path from the repository root: the core, the wire
# protocol (wire encodings, framing, messages, signing) and the application. A board
# adds its own files (firmware/boards/BOARD/board.mk). The Makefile and
# bindings/build_wmr.py both read these lists, so they stay plain words.
CORE_SOURCES  := firmware/core/wmr.c firmware/core/wmr_laws.c firmware/core/wmr_law_ismc.c \
                 firmware/core/wmr_law_pi.c firmware/core/wmr_law_ideal.c firmware/core/wmr_config.c \
                 firmware/core/wmr_params.c firmware/core/wmr_rules.c firmware/core/wmr_math.c \
                 firmware/core/wmr_frontend.c
PROTO_SOURCES := firmware/proto/wmr_wire.c firmware/proto/wmr_link.c firmware/proto/wmr_msgs.c \
                 firmware/proto/wmr_blake2s.c firmware/proto/wmr_auth.c
APP_SOURCES   := firmware/app/wmr_app.c firmware/app/uwb_dwm.c
# The image's entry (board_init, the instrument's calibration, the application's loop):
# on every board with a main, not the host board, whose caller drives the application.
APP_MAIN      := firmware/app/main.c
CORE_INCLUDES := firmware/core firmware/proto
APP_INCLUDES  := firmware/app firmware/boards
