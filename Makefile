# Two entry points (see README): `make demo` runs the main job, `make test` runs the test suite.
# Both create or reuse the virtual environment at .venv and install the package into it.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.flexlink-installed
NUMBA_WARM := $(VENV)/.numba-warm
NUMBA_MODULES := $(shell grep -lE '^(import|from) numba' flexlink_*/*.py)
# message packages without a PyPI wheel, built from source into the venv (interfaces/build.sh)
INTERFACES := interfaces/build.sh interfaces/wheel_python_targets.cmake $(wildcard interfaces/*/package.xml interfaces/*/CMakeLists.txt interfaces/*/msg/*.msg interfaces/*/action/*.action)
OUT ?= out/demo

.PHONY: demo test bench venv clean firmware

venv: $(STAMP) $(NUMBA_WARM)

$(STAMP): requirements.txt requirements-interfaces.txt setup.py setup.cfg package.xml $(INTERFACES)
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt -r requirements-interfaces.txt
	interfaces/build.sh $(VENV)
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	@touch $(STAMP)

# Compile the numba kernels now (cache=True writes them next to their modules): a short
# offline run of both controllers calls every kernel the nodes call, so no node of the first
# run spends its start-up compiling (a minute on a loaded machine). Again whenever a kernel's
# module changes (a pull, a checkout): numba then finds its cache stale, and every node process
# that calls the kernel before one has rewritten it compiles it (20 CPU s for the Kalman kernel).
$(NUMBA_WARM): $(STAMP) $(NUMBA_MODULES)
	$(VENV)/bin/flexlink-experiment --scenario test1 --controllers mpc lq --duration 0.6 --no-progress --json /dev/null > $(VENV)/numba-warmup.log 2>&1 || { cat $(VENV)/numba-warmup.log; exit 1; }
	@touch $(NUMBA_WARM)

demo: $(NUMBA_WARM)
	$(VENV)/bin/flexlink-bringup --plant sim --controller mpc --estimator kalman --scenario test1 --lockstep --record $(OUT)

# Three workers (pytest-xdist) on the 2-core CI machine: the real-time tests spend about half their
# time waiting on the wall clock, and the third worker fills the core they leave idle (docs/testing.md,
# "Three workers"). Each file runs in one worker, the real-time tests in one of their own
# (test/conftest.py). TEST_WORKERS=0 runs in one process.
TEST_WORKERS ?= 3
test: $(NUMBA_WARM) firmware
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadgroup

bench: $(NUMBA_WARM)
	$(PY) bench/run_all.py

# The reference device library in C (docs/firmware.md): the system gcc, no venv needed.
firmware:
	$(MAKE) -C firmware O=$(CURDIR)/build/firmware

clean:
	rm -rf build install log out .pytest_cache
