# The board the image is built for (`make firmware`, the default BOARD): an STM32F407
# wired as docs/hardware.md says, its pins and crystal in board_pins.h; the drivers are
# the family's. The same image runs on QEMU's netduinoplus2 (STM32F405).
# A second board of the family is this folder copied with its own board_pins.h (its
# pins, its crystal): `make firmware BOARD=yours` under firmware/boards/, or
# `make firmware BOARD_DIR=path` elsewhere (tests/test_hil.py builds one so).
BOARD_SOURCES  :=
BOARD_INCLUDES := $(BOARD_DIR)
BOARD_OPENOCD_INTERFACE := interface/stlink.cfg

include firmware/boards/family/stm32f4/family.mk
