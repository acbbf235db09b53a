# The board the image is built for (`make firmware`, the default BOARD): an STM32F407
# wired as docs/hardware.md says: clocks, timers, pins, UARTs, I2C and their DMA, in
# board_stm32f407.c; the same image runs on QEMU's netduinoplus2 (STM32F405).
# A board of your own: copy this folder, change the pins, `make firmware BOARD=yours`.
BOARD_SOURCES  := firmware/boards/stm32f407/board_stm32f407.c
BOARD_INCLUDES := firmware/boards/stm32f407
BOARD_OPENOCD_INTERFACE := interface/stlink.cfg

include firmware/boards/family/stm32f4/family.mk
