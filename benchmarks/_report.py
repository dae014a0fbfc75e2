"""Shared helpers of the benchmark scripts: float64, the package (repository
root) and the baseline models (tests/numpy_model.py, tests/lammps_model.py)
on sys.path, reports written to benchmarks/results/."""

import os
import sys

import jax

jax.config.update("jax_enable_x64", True)

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
#: Where every benchmark writes its results.
RESULTS_DIR = os.path.join(HERE, "results")
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))   # numpy_model, lammps_model


def write_markdown(name, lines):
    """Write ``lines`` to benchmarks/results/<name> and say so."""
    os.makedirs(RESULTS_DIR, exist_ok=True)
    path = os.path.join(RESULTS_DIR, name)
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    print("wrote", path)


def write_section(name, title, lines):
    """Replace (or append) the section whose heading contains ``title`` in
    benchmarks/results/<name>, keeping the other sections: several scripts
    share RESULTS.md."""
    os.makedirs(RESULTS_DIR, exist_ok=True)
    path = os.path.join(RESULTS_DIR, name)
    text = open(path).read() if os.path.exists(path) else "# Benchmark results\n"
    sections = text.split("\n## ")
    head, rest = sections[0], sections[1:]
    body = "\n".join(lines[1:] if lines[0].startswith("## ") else lines).strip("\n")
    heading = lines[0][3:] if lines[0].startswith("## ") else title
    new = f"{heading}\n{body}\n"
    rest = [new if title in s.splitlines()[0] else s for s in rest]
    if not any(title in s.splitlines()[0] for s in rest):
        rest.append(new)
    with open(path, "w") as f:
        f.write("\n## ".join([head.rstrip("\n") + "\n"] + rest))
    print("wrote", path)
