# make demo: create .venv, install the package, compute the paper's Figure 2 into ./figures
# make test: the test suite (what CI runs)
# make bench: speed against accuracy, SciPy and LAMMPS baselines -> benchmarks/RESULTS.md, pareto.png
#   (808 s in its last full run on 2 shared cores at load 2-4, 2026-12-13; the preconditioned rows added
#   since cost ~1 min more. `make bench-quick` is a ~10 min smoke run (565 s at load ~10); `make bench-extra`
#   reruns the older, longer studies speed.py, solvers.py, batch.py; benchmarks/overhead.py, ~10 min, the
#   solver's overhead; benchmarks/precondition.py, ~12 min, the preconditioner's knobs)
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test install bench bench-quick bench-extra bench-deps clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/adhesive-shell figure2 --out figures

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench-deps: $(STAMP)
	$(BIN)/python -m pip install --quiet -e ".[bench]"

bench: bench-deps
	$(BIN)/python benchmarks/speed_accuracy.py

bench-quick: bench-deps
	$(BIN)/python benchmarks/speed_accuracy.py --quick

bench-extra: bench-deps
	$(BIN)/python benchmarks/speed.py
	$(BIN)/python benchmarks/solvers.py
	$(BIN)/python benchmarks/batch.py

clean:
	rm -rf $(VENV) figures .pytest_cache
