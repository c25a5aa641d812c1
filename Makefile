# The two commands: `make demo` runs jaxloc's main job on the embedded default,
# `make test` runs the test suite. Both create .venv on a fresh machine.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-$(shell cat pyproject.toml | cksum | cut -d' ' -f1)

.PHONY: test demo install clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install -e '.[test]'
	rm -f $(VENV)/.installed-*
	touch $(STAMP)

install: $(STAMP)

# Test files are spread over TEST_WORKERS processes, one file per worker at a time (so a
# module's fixtures are built once); on 2 cores 11 min instead of 20 (XLA compiles
# are single-threaded; on the slower 2-core machine of the same kind the suite took
# 32 min, 25 min once tests/conftest.py turned off LLVM's optimisation of the tests'
# programs, 23 min on a clean clone before the tests compiled with XLA:CPU's older
# fusion emitters and 18 min after). Three workers on two cores: while one worker waits
# on a `jaxloc` subprocess, a viewer or a file, the others compile; on a 2-core AMD EPYC
# machine, empty cache, 11 min 41 s and 11 min 39 s against 12 min 50 s and 12 min 55 s
# with two workers and 12 min 51 s with four (peak memory 12.4 GB with three).
# tests/conftest.py orders the files longest first, so the run does not end
# with one worker on a long file while the others wait. The 20 slowest tests are
# listed at the end, so that the suite's time can be watched.
TEST_WORKERS ?= 3

test: $(STAMP)
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile --durations=20

demo: $(STAMP)
	$(BIN)/jaxloc demo

clean:
	rm -rf $(VENV) build *.egg-info
