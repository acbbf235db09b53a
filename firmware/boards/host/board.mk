# The host board: board.h's contract in memory, for the firmware application on the
# PC (the cffi extension, bindings/build_wmr.py, which reads these two lists; the
# application fuzzer, `make fuzz`). Not an image target: `make firmware BOARD=host` says
# so. Plain words, paths from the repository root.
HOST_BOARD_SOURCES  := firmware/boards/host/board_host.c
HOST_BOARD_INCLUDES := firmware/boards/host
