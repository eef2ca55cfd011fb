# Two commands do everything on a fresh machine:
#   make run    create .venv if missing, install, fly the default scenario (paper-step) with the shipped policy
#   make test   create .venv if missing, install, run the test suite
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run test bench lint clean

$(STAMP): pyproject.toml constraints.txt hatch_build.py $(wildcard sitl_bridge/*/_kernels.pyx)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	PIP_CONSTRAINT=$(CURDIR)/constraints.txt $(BIN)/python -m pip install -q -c constraints.txt -e ".[test]"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/sitl-bridge run paper-step --controller ddpg-adrc

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_loop.py
	-$(BIN)/python benchmarks/bench_mavlink.py
	-$(BIN)/python benchmarks/bench_rl.py
	-$(BIN)/python benchmarks/bench_pacing.py
	-$(BIN)/python benchmarks/bench_realism.py

lint: $(STAMP)
	$(BIN)/ruff check sitl_bridge tests benchmarks

clean:
	rm -rf $(VENV) runs
