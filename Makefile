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

# ---- default job of `make run` (placeholder: the real demo replaces this line) ----
RUN_CMD = $(MPIRUN) -n 2 --oversubscribe $(VENV)/bin/pardem info && echo "make run: placeholder job: ran '$(MPIRUN) -n 2 $(VENV)/bin/pardem info' only (environment report); no DEM simulation yet"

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
