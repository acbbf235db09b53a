# The board the image is built for (`make firmware`, the default BOARD): an STM32F407
# wired as docs/hardware.md says, its pins and crystal in board_pins.h; the drivers are
# the family's. The same image runs on QEMU's netduinoplus2 (STM32F405).
# A board of your own: copy this folder, change board_pins.h, `make firmware BOARD=yours`.
BOARD_SOURCES  :=
BOARD_INCLUDES := $(BOARD_DIR)
BOARD_OPENOCD_INTERFACE := interface/stlink.cfg

include firmware/boards/family/stm32f4/family.mk
