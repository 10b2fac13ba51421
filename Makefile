# pardem: `make run` and `make test` are all you need (both run setup first).
SHELL := /bin/bash
VENV  := .venv
PY    := $(VENV)/bin/python
MPIRUN ?= mpirun

# Open MPI refuses to run as root unless told it may.
ifeq ($(shell id -u),0)
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1
endif

# ---- default job of `make run`: the uniaxial demo on 2 ranks (experiments/uniaxial/demo.toml) ----
RUN_CMD = $(MPIRUN) -n 2 --oversubscribe $(VENV)/bin/pardem run experiments/uniaxial/demo.toml --out runs/demo --overwrite && echo "make run: flow function in runs/demo/summary.json, plots in runs/demo/plots/"

.PHONY: setup run test bench

setup:
	@scripts/setup.sh

run: setup
	$(RUN_CMD)

test: setup
	$(PY) -m pytest -q $(PYTEST_ARGS)

bench: setup
	@shopt -s nullglob; scripts=(benchmarks/*.py); \
	if [ $${#scripts[@]} -eq 0 ]; then echo "bench: no benchmarks/*.py scripts yet"; exit 0; fi; \
	for s in "$${scripts[@]}"; do echo "bench: $(PY) $$s $(BENCH_ARGS)"; $(PY) "$$s" $(BENCH_ARGS) || exit 1; done
