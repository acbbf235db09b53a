# wmrtrack: the two commands of the README are `make demo` and `make test`.
# Both do their own set-up: a virtual environment in .venv with wmrtrack installed
# editable (and, in later stages, the Debian packages the firmware needs).

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
WMR    := $(VENV)/bin/wmrtrack
STAMP  := $(VENV)/.installed
OUT    := out

.PHONY: all demo test bench setup clean

all: test

setup: $(STAMP)

$(STAMP): pyproject.toml tools/bootstrap.sh
	bash tools/bootstrap.sh $(PYTHON) $(VENV)
	touch $@

# The paper scenario in both numeric modes, metrics side by side, plots written.
demo: $(STAMP)
	mkdir -p $(OUT)/demo
	$(WMR) sim --scenario paper --model f64 --out $(OUT)/demo/paper-f64.csv --quiet
	$(WMR) sim --scenario paper --model f32 --out $(OUT)/demo/paper-f32.csv --quiet
	$(WMR) metrics $(OUT)/demo/paper-f64.csv $(OUT)/demo/paper-f32.csv
	$(WMR) plot $(OUT)/demo/paper-f32.csv --out $(OUT)/demo/plots

# The whole suite. With CI=true a test that needs a missing tool fails instead of skipping.
test: $(STAMP)
	$(PY) -m pytest

bench: $(STAMP)
	$(WMR) bench

clean:
	rm -rf $(OUT) build .pytest_cache .hypothesis
