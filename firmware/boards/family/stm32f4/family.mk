# The STM32F4 family (RM0090: STM32F405/407/415/417): a Cortex-M4F with its FPU, the
# register map, start-up and vector table, the fault handler, the key sector, the
# linker script of the 1 MB / 192 KB parts, the firmware's entry (its calibration loop
# is Thumb-2), and the drivers: clock, GPIO, TIM1 PWM and the encoder timers, USART,
# I2C1 and the MPU-9150 on it, and board.h itself (family.c), all taking the pins from
# the board's board_pins.h. A board of the family is a folder with its board_pins.h and
# a board.mk that includes this one (TinyUSB's hw/bsp family/board split).
FAMILY_DIR      := firmware/boards/family/stm32f4
FAMILY_SOURCES  := $(addprefix $(FAMILY_DIR)/,startup.c fault.c keystore.c family.c clock.c gpio.c \
                     timers.c uart.c i2c.c mpu9150.c)
FAMILY_INCLUDES := $(FAMILY_DIR)
FAMILY_LDSCRIPT := $(FAMILY_DIR)/stm32f407.ld
FAMILY_CFLAGS   := $(CORE_ARM_FLAGS)

# openocd's target, and the flash sector the signing key lives in (sector 11, 128 KB,
# written by `make provision` only; keystore.h reads it)
FAMILY_OPENOCD_TARGET  := target/stm32f4x.cfg
FAMILY_KEY_SECTOR      := 0x080E0000
FAMILY_KEY_SECTOR_SIZE := 0x20000
