# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
# Both create .venv and install pydesign from pyproject.toml into it.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo example test test-quick bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/pydesign demo

# Regenerate the shipped example examples/fuser.toml: `pydesign fit` on the
# public training logs, then the fixed point `pydesign sweep --cpu` picks for
# it (scripts/make_example.py; deterministic, several minutes).
example: $(STAMP)
	$(BIN)/python scripts/make_example.py

# Three workers on two cores: many tests wait on compilers, the emulator or
# subprocesses, so a third worker keeps both cores busy (155 % CPU with -n 2);
# worksteal rebalances the long corpus / fuzz / wheel tests; --durations
# prints the slowest tests so a slow new test is seen in the CI log.
test: $(STAMP)
	$(BIN)/python -m pytest -q -n 3 --dist worksteal --durations=25

# The quick loop: everything but the slow tier (tests/conftest.py).
test-quick: $(STAMP)
	$(BIN)/python -m pytest -q -n 3 --dist worksteal -m "not slow"

bench: $(STAMP)
	$(BIN)/python bench/bench_core.py

clean:
	rm -rf build .pytest_cache
