# Two entry points (see README): `make demo` runs the main job, `make test` runs the test suite.
# Both create or reuse the virtual environment at .venv and install the package into it.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.flexlink-installed
NUMBA_WARM := $(VENV)/.numba-warm
# the modules that define numba kernels (flexlink_common/kernels.py's decorator)
NUMBA_MODULES := flexlink_common/kernels.py $(shell grep -lE '^from flexlink_common.kernels import' flexlink_*/*.py)
# the kernels the nodes call, compiled ahead of time (tools/build_kernels.py); its table last
AOT_KERNELS := flexlink_common/_kernels_aot.json
# message packages without a PyPI wheel, built from source into the venv (interfaces/build.sh)
INTERFACES := interfaces/build.sh interfaces/wheel_python_targets.cmake $(wildcard interfaces/*/package.xml interfaces/*/CMakeLists.txt interfaces/*/msg/*.msg interfaces/*/action/*.action)
OUT ?= out/demo

.PHONY: demo test bench venv clean firmware

venv: $(STAMP) $(NUMBA_WARM) $(AOT_KERNELS)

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

# The kernels the nodes call, compiled into an extension module (docs/performance.md, "Kernels
# compiled ahead of time"): a node that finds them current never imports numba, most of its
# start-up. Rebuilt whenever a kernel's module changes; until then the nodes warn and use
# numba's JIT.
$(AOT_KERNELS): $(STAMP) $(NUMBA_MODULES) tools/build_kernels.py
	$(PY) tools/build_kernels.py > $(VENV)/kernels-build.log 2>&1 || { cat $(VENV)/kernels-build.log; exit 1; }

demo: $(NUMBA_WARM) $(AOT_KERNELS)
	$(VENV)/bin/flexlink-bringup --plant sim --controller mpc --estimator kalman --scenario test1 --lockstep --record $(OUT)

# Three workers (pytest-xdist) on the 2-core CI machine: the real-time tests spend about half their
# time waiting on the wall clock, and the third worker fills the core they leave idle (docs/testing.md,
# "Three workers"). Each file runs in one worker, the real-time tests in one of their own
# (test/conftest.py). TEST_WORKERS=0 runs in one process.
TEST_WORKERS ?= 3
test: $(NUMBA_WARM) $(AOT_KERNELS) firmware
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadgroup

bench: $(NUMBA_WARM) $(AOT_KERNELS)
	$(PY) bench/run_all.py

# The reference device library in C (docs/firmware.md): the system gcc, no venv needed.
firmware:
	$(MAKE) -C firmware O=$(CURDIR)/build/firmware

clean:
	rm -rf build install log out .pytest_cache
	rm -f flexlink_common/_kernels_aot*
