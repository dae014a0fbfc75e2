# make demo: create .venv, install the package, compute the paper's Figure 2 into ./figures
# make test: the test suite (what CI runs)
# make bench: speed against accuracy, SciPy and LAMMPS baselines -> benchmarks/RESULTS.md, pareto.png
#   (~26 min on 2 shared cores, estimated from the sections of the last full run (67 min) less what was cut:
#   the baselines' grid is 16 points, not 64; float32 at 2 tolerances; CG to 1e-6; the batched 2x2 grid up
#   to N = 812. `make bench-quick` is a ~10 min smoke run (565 s at load ~10); `make bench-extra` reruns the older,
#   longer studies speed.py, solvers.py, batch.py; benchmarks/overhead.py, ~10 min, the solver's overhead)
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
