# wmrtrack: the two commands of the README are `make demo` and `make test`.
# Both do their own set-up: a virtual environment in .venv with wmrtrack installed
# editable (which builds the C core's cffi extension), and the Debian packages the
# firmware needs (gcc-arm-none-eabi), installed with apt-get when run as root.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
WMR    := $(VENV)/bin/wmrtrack
STAMP  := $(VENV)/.installed
OUT    := out
BUILD  := build

# The portable firmware's sources and flags (core.mk), the host board's sources, and the
# board the image is built for: BOARD names a folder of firmware/boards with its board.mk,
# which includes its family's family.mk (`make firmware BOARD=yours`); BOARD_DIR, a board
# folder anywhere else (`make firmware BOARD_DIR=../myboard BUILD=build-myboard`).
include firmware/core/core.mk
include firmware/boards/host/board.mk
BOARD ?= stm32f407
BOARD_DIR ?= firmware/boards/$(BOARD)
ifeq ($(BOARD),host)
$(error BOARD=host: the host board is built into the Python extension (make setup), not an image)
endif
ifeq ($(wildcard $(BOARD_DIR)/board.mk),)
$(error BOARD=$(BOARD): $(BOARD_DIR)/board.mk does not exist)
endif
include $(BOARD_DIR)/board.mk

CORE_DIR     := firmware/core
# every header the portable firmware and the host board include
PORTABLE_HEADERS := $(foreach d,$(CORE_INCLUDES) $(APP_INCLUDES) $(HOST_BOARD_INCLUDES),$(wildcard $(d)/*.h))
HOST_CC      ?= gcc
ARM_CC       := arm-none-eabi-gcc

.PHONY: all demo test test-fast test-deep screenshot bench choose-phi setup gen check-gen core-check core-host core-arm arm-toolchain clean FORCE
.PHONY: hil-coverage hil-long attacks mcap-check node-toolchain convergence bytecode

# An object depends on the flags it was compiled with: $(BUILD)/NAME.flags holds the
# command line of a build and is rewritten only when that changes (an edit of core.mk
# or of this file, or `make VAR=...`), so a flag change rebuilds everything it touched.
# $(call flags_stamp,NAME,FLAGS) is that file's rule.
define flags_stamp
$(BUILD)/$(1).flags: FORCE
	@mkdir -p $(BUILD)
	@echo '$(2)' | cmp -s - $$@ || echo '$(2)' > $$@
endef

all: test

setup: $(STAMP)

# Reinstalled (and the extension rebuilt) whenever the package or the C it is built from changes.
$(STAMP): pyproject.toml setup.py tools/bootstrap.sh bindings/build_wmr.py bindings/build_host.py bindings/wmr_cdef.h \
          $(wildcard host/csrc/*.[ch]) $(CORE_DIR)/core.mk firmware/boards/host/board.mk \
          $(CORE_SOURCES) $(PROTO_SOURCES) $(APP_SOURCES) $(HOST_BOARD_SOURCES) $(PORTABLE_HEADERS)
	bash tools/bootstrap.sh $(PYTHON) $(VENV)
	touch $@

# Every module of the package compiled to bytecode (host/wmrtrack/__pycache__; only what
# changed since): where PYTHONDONTWRITEBYTECODE is set, as on this machine, Python keeps
# no bytecode of its own, and every `wmrtrack` process (the suite starts hundreds) would
# compile every module again: `wmrtrack --help` took 0.5 s to start, against 0.2 s.
bytecode: $(STAMP)
	@$(PY) -m compileall -q host/wmrtrack

# The paper scenario in both numeric modes and the C core, metrics side by side, an MCAP
# file, plots written.
demo: $(STAMP) bytecode
	mkdir -p $(OUT)/demo
	$(WMR) sim --scenario paper --model f64 --out $(OUT)/demo/paper-f64.csv --quiet
	$(WMR) sim --scenario paper --model f32 --out $(OUT)/demo/paper-f32.csv --quiet
	$(WMR) sim --scenario paper --model c --out $(OUT)/demo/paper-c.csv --quiet
	$(WMR) sim --scenario paper --model c --out $(OUT)/demo/paper-c.mcap --quiet   # for Foxglove, ros2 bag
	$(WMR) metrics $(OUT)/demo/paper-f64.csv $(OUT)/demo/paper-f32.csv $(OUT)/demo/paper-c.csv
	$(WMR) lockstep --scenario paper
	$(WMR) plot $(OUT)/demo/paper-f32.csv --out $(OUT)/demo/plots
	$(MAKE) -s qemu-toolchain
	$(WMR) pil --scenario paper --duration 5
	$(WMR) hil --scenario field --duration 5 --quiet --out $(OUT)/demo/field-hil.csv
	$(WMR) report --out $(OUT)/report

# The whole suite, on a worker per core (pytest-xdist; each file's tests in one worker, in
# their order, with their module's fixtures). With CI=true a test that needs a missing
# tool fails instead of skipping. The virtual HIL's tests leave the engine's marks of
# every instruction they ran in HIL_COVERAGE (each process adds its own under a lock);
# the line coverage of the board's sources they reach is checked after. The image is
# built first, so that no two workers build it at once.
HIL_COVERAGE := $(BUILD)/hil-coverage.bin
HIL_COVERAGE_MIN := 95
test: $(STAMP) bytecode check-gen arm-toolchain arm-libc fuzz-toolchain qemu-toolchain mcap-check firmware
	@mkdir -p $(BUILD) && rm -f $(HIL_COVERAGE).*
	WMRTRACK_HIL_COVERAGE=$(abspath $(HIL_COVERAGE)) $(PY) -m pytest -n auto --dist loadfile
	$(PY) -m wmrtrack.hil.coverage $(FW_ELF) $(HIL_COVERAGE) --min $(HIL_COVERAGE_MIN) > $(BUILD)/hil-coverage.txt \
	    || { cat $(BUILD)/hil-coverage.txt; exit 1; }
	@grep "board and family" $(BUILD)/hil-coverage.txt

# The lines of firmware/boards/ and firmware/app/ the HIL tests execute, and why each
# other one is not (firmware/boards/hil-coverage.toml): at least HIL_COVERAGE_MIN % of
# the board and family lines.
hil-coverage: $(STAMP) arm-toolchain arm-libc
	@mkdir -p $(BUILD) && rm -f $(HIL_COVERAGE).*
	WMRTRACK_HIL_COVERAGE=$(abspath $(HIL_COVERAGE)) $(PY) -m pytest -m hil -q
	$(PY) -m wmrtrack.hil.coverage $(FW_ELF) $(HIL_COVERAGE) --min $(HIL_COVERAGE_MIN)

# The HIL's closed-loop checks and faults at the scenarios' full duration (40 s each:
# paper-sensors-pwm and field bit for bit, every period).
hil-long: $(STAMP) arm-toolchain arm-libc
	WMRTRACK_HIL_FULL=1 $(PY) -m pytest -m hil -q -k "closed_loop or ends_in"

# Issue 30's attacks as a stranger runs them (tests/test_attacks.py: its own codec and
# hashlib signer) against the virtual board and the image on QEMU; the first line printed
# is the table: tried, refused, accepted, lost.
attacks: $(STAMP) arm-toolchain arm-libc qemu-toolchain firmware
	$(PY) tests/test_attacks.py

# The inner loop: the `fast` tier (tests/conftest.py), every test neither `slow` nor
# needing a tool beyond gcc (`arm`, `qemu`, `fuzz`), on a worker per core (pytest-xdist;
# each file's tests in one worker, in their order, with their module's fixtures; the
# MCAP reader installed first, so that no two workers install it at once). `make test`
# runs every tier the same way.
test-fast: $(STAMP) bytecode check-gen mcap-check
	$(PY) -m pytest -m fast -q -n auto --dist loadfile

# The property tests (hypothesis) with a random seed and 20 times the examples; `make
# test` replays the same derandomized ones every run. A failure prints the seed and a
# reproduction blob.
test-deep: $(STAMP)
	HYPOTHESIS_PROFILE=deep $(PY) -m pytest -m hypothesis -q --hypothesis-show-statistics

# The README's picture of the live view: `wmrtrack view` drawing 20 s of `field` streamed
# by `sim --live` (the view listens first; the count leaves room for a datagram lost
# before it does).
screenshot: $(STAMP)
	mkdir -p docs/img
	$(WMR) view udp://127.0.0.1:9871 --snapshot docs/img/live-view.png --count 1990 --timeout 120 & \
	  sleep 3; $(WMR) sim --scenario field --duration 20 --model c --live udp://127.0.0.1:9871 --quiet; wait

# The plant's integrator: the RK4 substeps each scenario needs for 1e-6 m over a whole
# run, and the integrator's error over a Monte Carlo's robots (docs/measurements.md,
# "The plant's integrator"; about 2 minutes).
convergence: $(STAMP)
	$(PY) -m wmrtrack.analysis.convergence

bench: $(STAMP) bytecode arm-toolchain arm-libc
	$(WMR) bench

# dcl-bl's boundary layers from a sweep over a grid (tools/choose_phi.py; a few minutes)
choose-phi: $(STAMP)
	$(PY) tools/choose_phi.py

# Generated files (C constants and the cffi cdef) against their sources.
gen: $(STAMP)
	$(PY) tools/gen

check-gen: $(STAMP)
	$(PY) tools/gen --check

# The C core built warning-free with the strict flags, freestanding, for the host and
# (compile only) for the Cortex-M4F; the objects are what the disassembly test reads.
core-check: core-host core-arm

core-host:
	mkdir -p $(BUILD)/core/host
	for src in $(CORE_SOURCES) $(PROTO_SOURCES); do \
	    $(HOST_CC) $(CORE_ARITH_FLAGS) $(CORE_WARN_FLAGS) -ffreestanding $(addprefix -I,$(CORE_INCLUDES)) -c $$src \
	        -o $(BUILD)/core/host/$$(basename $$src .c).o || exit 1; done

core-arm: arm-toolchain
	mkdir -p $(BUILD)/core/arm
	for src in $(CORE_SOURCES) $(PROTO_SOURCES); do \
	    $(ARM_CC) $(CORE_ARITH_FLAGS) $(CORE_WARN_FLAGS) $(CORE_ARM_FLAGS) -ffreestanding $(addprefix -I,$(CORE_INCLUDES)) -c $$src \
	        -o $(BUILD)/core/arm/$$(basename $$src .c).o || exit 1; done

arm-toolchain:
	@command -v $(ARM_CC) >/dev/null 2>&1 || bash tools/need-debian-packages.sh gcc-arm-none-eabi binutils-arm-none-eabi

clean:
	rm -rf $(OUT) $(BUILD) .pytest_cache .hypothesis host/wmrtrack/_wmr*.so

# Coverage-guided fuzzing with libFuzzer, ASan and UBSan, every target for FUZZ_SECONDS
# (`make fuzz FUZZ_SECONDS=60`): the protocol decoder (fuzz_decoder, its corpus seeded
# with real frames of the C encoder) and the whole application on the host board
# (fuzz_app: programs of valid-CRC frames of every type, ticks, sensors and garbage,
# checked against the failsafe invariants after every operation).
FUZZ_SECONDS ?= 600
# libFuzzer's seed: a run is reproducible by its seed and its count of executions (both
# printed); `make fuzz FUZZ_SEED=0` lets libFuzzer draw one
FUZZ_SEED ?= 1
FUZZ_DIR     := $(BUILD)/fuzz
FUZZ_CC      ?= clang
FUZZ_APP_C   ?= firmware/app/wmr_app.c      # (tests/test_fuzz.py builds a broken variant)
FUZZ_APP_SOURCES := $(CORE_SOURCES) $(PROTO_SOURCES) $(FUZZ_APP_C) $(filter-out firmware/app/wmr_app.c,$(APP_SOURCES)) \
                    $(HOST_BOARD_SOURCES)

.PHONY: fuzz fuzz-build fuzz-toolchain

# clang, and the libFuzzer runtime of whichever clang that is (Debian's package for
# clang N is libclang-rt-N-dev): not pinned to one version.
fuzz-toolchain:
	@command -v $(FUZZ_CC) >/dev/null 2>&1 || bash tools/need-debian-packages.sh clang
	@ls "$$($(FUZZ_CC) -print-runtime-dir)"/libclang_rt.fuzzer*.a >/dev/null 2>&1 || \
	    bash tools/need-debian-packages.sh libclang-rt-$$($(FUZZ_CC) -dumpversion | cut -d. -f1)-dev

FUZZ_CFLAGS  := -std=c99 -g -O1 -ffp-contract=off -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all

$(eval $(call flags_stamp,fuzz,$(FUZZ_CC) $(FUZZ_CFLAGS)))

fuzz-build: fuzz-toolchain $(FUZZ_DIR)/fuzz_decoder $(FUZZ_DIR)/fuzz_app

$(FUZZ_DIR)/fuzz_decoder: $(PROTO_SOURCES) $(PORTABLE_HEADERS) firmware/proto/fuzz/fuzz_decoder.c $(BUILD)/fuzz.flags
	mkdir -p $(FUZZ_DIR)
	$(FUZZ_CC) $(FUZZ_CFLAGS) $(addprefix -I,$(CORE_INCLUDES)) firmware/proto/fuzz/fuzz_decoder.c $(PROTO_SOURCES) -o $@

$(FUZZ_DIR)/fuzz_app: $(FUZZ_APP_SOURCES) $(PORTABLE_HEADERS) firmware/app/fuzz/fuzz_app.c $(BUILD)/fuzz.flags
	mkdir -p $(FUZZ_DIR)
	$(FUZZ_CC) $(FUZZ_CFLAGS) $(addprefix -I,$(CORE_INCLUDES) $(APP_INCLUDES) $(HOST_BOARD_INCLUDES)) \
	    firmware/app/fuzz/fuzz_app.c $(FUZZ_APP_SOURCES) -o $@

# The two targets run side by side, one core each (FUZZ_SECONDS of wall time for both);
# their logs are printed when both are done, the decoder's first, and either's failure
# fails the target.
fuzz: fuzz-build $(STAMP)
	$(PY) tools/fuzz_corpus.py $(FUZZ_DIR)/corpus
	$(PY) tools/fuzz_corpus.py $(FUZZ_DIR)/corpus-app app
	$(FUZZ_DIR)/fuzz_decoder -max_total_time=$(FUZZ_SECONDS) -max_len=4096 -timeout=5 -print_final_stats=1 \
	    -seed=$(FUZZ_SEED) -artifact_prefix=$(FUZZ_DIR)/ \
	    $(FUZZ_DIR)/corpus > $(FUZZ_DIR)/decoder.log 2>&1 & decoder=$$!; \
	$(FUZZ_DIR)/fuzz_app -max_total_time=$(FUZZ_SECONDS) -max_len=8192 -timeout=10 -print_final_stats=1 \
	    -seed=$(FUZZ_SEED) -artifact_prefix=$(FUZZ_DIR)/ \
	    $(FUZZ_DIR)/corpus-app > $(FUZZ_DIR)/app.log 2>&1; app=$$?; \
	wait $$decoder; decoder=$$?; cat $(FUZZ_DIR)/decoder.log $(FUZZ_DIR)/app.log; \
	test $$decoder -eq 0 && test $$app -eq 0

# ---- the firmware image of BOARD -------------------------------------------------------------
FW_DIR     := $(BUILD)/firmware
FW_SOURCES := $(CORE_SOURCES) $(PROTO_SOURCES) $(APP_SOURCES) $(APP_MAIN) $(FAMILY_SOURCES) $(BOARD_SOURCES)
FW_HEADERS := $(foreach d,$(CORE_INCLUDES) $(APP_INCLUDES) $(FAMILY_INCLUDES) $(BOARD_INCLUDES),$(wildcard $(d)/*.h))
FW_OBJECTS := $(patsubst %.c,$(FW_DIR)/obj/%.o,$(FW_SOURCES))
FW_CFLAGS  := $(CORE_ARITH_FLAGS) $(CORE_WARN_FLAGS) $(FAMILY_CFLAGS) -ffunction-sections -fdata-sections \
              -fstack-usage -g $(addprefix -I,$(CORE_INCLUDES) $(APP_INCLUDES) $(FAMILY_INCLUDES) $(BOARD_INCLUDES))
FW_LDFLAGS := $(FAMILY_CFLAGS) -T $(FAMILY_LDSCRIPT) -nostartfiles --specs=nano.specs \
              -Wl,--gc-sections -Wl,-Map=$(FW_DIR)/wmrtrack.map
FW_ELF     := $(FW_DIR)/wmrtrack.elf

.PHONY: firmware size flash provision arm-libc qemu-toolchain

arm-libc: arm-toolchain
	@test -f "$$($(ARM_CC) -print-file-name=libc_nano.a)" || bash tools/need-debian-packages.sh libnewlib-arm-none-eabi

$(eval $(call flags_stamp,firmware,$(ARM_CC) $(FW_CFLAGS) $(FW_LDFLAGS)))

$(FW_DIR)/obj/%.o: %.c $(FW_HEADERS) $(BUILD)/firmware.flags | arm-toolchain
	@mkdir -p $(dir $@)
	$(ARM_CC) $(FW_CFLAGS) -c $< -o $@

$(FW_ELF): $(FW_OBJECTS) $(FAMILY_LDSCRIPT) $(BUILD)/firmware.flags | arm-libc
	$(ARM_CC) $(FW_LDFLAGS) $(FW_OBJECTS) -o $@
	arm-none-eabi-objcopy -O binary $@ $(FW_DIR)/wmrtrack.bin
	arm-none-eabi-objcopy -O ihex $@ $(FW_DIR)/wmrtrack.hex

# An MCAP reader independent of the Python ones the project writes with: the MCAP
# project's TypeScript library with Foxglove's zstd, message parser and CDR deserializer,
# pinned by tools/mcap-check/package-lock.json, from the npm registry (tests/test_mcap.py).
MCAP_CHECK := $(BUILD)/mcap-check
mcap-check: $(MCAP_CHECK)/node_modules/.installed $(MCAP_CHECK)/check.mjs
node-toolchain:
	@command -v node >/dev/null 2>&1 && command -v npm >/dev/null 2>&1 || bash tools/need-debian-packages.sh nodejs npm
$(MCAP_CHECK)/node_modules/.installed: tools/mcap-check/package.json tools/mcap-check/package-lock.json | node-toolchain
	@mkdir -p $(MCAP_CHECK)
	cp tools/mcap-check/package.json tools/mcap-check/package-lock.json $(MCAP_CHECK)/
	cd $(MCAP_CHECK) && npm ci --no-audit --no-fund --loglevel=error > npm.log 2>&1 || { cat npm.log; exit 1; }
	@touch $@
$(MCAP_CHECK)/check.mjs: tools/mcap-check/check.mjs
	@mkdir -p $(MCAP_CHECK)
	cp $< $@

qemu-toolchain:
	@command -v qemu-system-arm >/dev/null 2>&1 || bash tools/need-debian-packages.sh qemu-system-arm

# ELF, BIN and HEX (and the map) of the firmware: the image users flash, and the one
# `wmrtrack pil` and the tests run on QEMU's netduinoplus2.
firmware: $(FW_ELF)
	@echo "built $(FW_ELF) $(FW_DIR)/wmrtrack.bin $(FW_DIR)/wmrtrack.hex"

# Flash and RAM use, and the worst-case stack from -fstack-usage over the call graph.
size: firmware
	arm-none-eabi-size $(FW_ELF)
	$(PYTHON) tools/stack_usage.py $(FW_ELF) $(FW_DIR)/obj

# Write the image to a board through an ST-LINK (openocd, Debian package openocd).
flash: firmware
	@command -v openocd >/dev/null 2>&1 || bash tools/need-debian-packages.sh openocd
	openocd -f $(BOARD_OPENOCD_INTERFACE) -f $(FAMILY_OPENOCD_TARGET) -c "program $(FW_ELF) verify reset exit"

# Write a signing key into the board's key sector (FAMILY_KEY_SECTOR: sector 11 of an STM32F4) through an
# ST-LINK, at flash time only: KEY_IMAGE from `wmrtrack keygen --out K --image K.bin`.
# The firmware only reads that sector; flashing a new image leaves the key in place.
provision:
	@test -n "$(KEY_IMAGE)" || { echo "usage: make provision KEY_IMAGE=key.bin (wmrtrack keygen --image)"; exit 2; }
	@command -v openocd >/dev/null 2>&1 || bash tools/need-debian-packages.sh openocd
	openocd -f $(BOARD_OPENOCD_INTERFACE) -f $(FAMILY_OPENOCD_TARGET) \
	    -c "init; reset halt; flash erase_address $(FAMILY_KEY_SECTOR) $(FAMILY_KEY_SECTOR_SIZE); flash write_image $(KEY_IMAGE) $(FAMILY_KEY_SECTOR) bin; verify_image $(KEY_IMAGE) $(FAMILY_KEY_SECTOR) bin; reset run; exit"
