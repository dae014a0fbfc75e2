# make demo: create .venv, install the package, compute the paper's Figure 2 into ./figures
# make test: the test suite (what CI runs)
# make bench: the whole machine against the whole machine: the 64-point grid by the package, LAMMPS
#   and SciPy, each on every core, and the wall time of `reproduce` -> benchmarks/results/RESULTS.md;
#   `make bench-accuracy` speed against accuracy and the one-core baselines (pareto.png),
#   `make bench-quick` a short smoke run of it; `make bench-extra` speed.py, solvers.py, batch.py.
#   What each measures and how long it runs: benchmarks/README.md.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# Separate stamps: `make demo` installs the package alone (`pip install -e .`),
# `make test` the package with its test extra; each reinstalls when
# pyproject.toml changes. Needs only python3 (with its venv module) and make.
VENV_STAMP := $(VENV)/.created
DEMO_STAMP := $(VENV)/.installed-demo
TEST_STAMP := $(VENV)/.installed-test
STAMP := $(TEST_STAMP)
# `make test` runs the test files on this many pytest-xdist worker processes
# (each file on one worker, so its module fixtures are computed once); each
# worker holds a JAX runtime of up to ~4 GB. `make test TEST_WORKERS=1` runs
# them one after the other.
TEST_WORKERS ?= 2

.PHONY: demo test install bench bench-accuracy bench-quick bench-extra bench-deps clean

$(VENV_STAMP):
	$(PYTHON) -m venv $(VENV) || { echo "make: '$(PYTHON) -m venv' failed: install Python's venv module (e.g. apt install python3-venv)" >&2; exit 1; }
	$(BIN)/python -m pip install --quiet --upgrade pip
	touch $(VENV_STAMP)

$(DEMO_STAMP): pyproject.toml $(VENV_STAMP)
	$(BIN)/python -m pip install --quiet -e .
	touch $(DEMO_STAMP)

$(TEST_STAMP): pyproject.toml $(VENV_STAMP)
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $(TEST_STAMP) $(DEMO_STAMP)

install: $(DEMO_STAMP)

demo: $(DEMO_STAMP)
	$(BIN)/adhesive-shell figure2 --out figures

test: $(TEST_STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

bench-deps: $(STAMP)
	$(BIN)/python -m pip install --quiet -e ".[bench]"

bench: bench-deps
	$(BIN)/python benchmarks/machine.py

bench-accuracy: bench-deps
	$(BIN)/python benchmarks/speed_accuracy.py

bench-quick: bench-deps
	$(BIN)/python benchmarks/speed_accuracy.py --quick

bench-extra: bench-deps
	$(BIN)/python benchmarks/speed.py
	$(BIN)/python benchmarks/solvers.py
	$(BIN)/python benchmarks/batch.py

clean:
	rm -rf $(VENV) figures .pytest_cache
