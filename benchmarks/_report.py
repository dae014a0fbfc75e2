"""Shared helpers of the benchmark scripts: the package on sys.path, float64, reports."""

import os
import sys

import jax

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

HERE = os.path.dirname(os.path.abspath(__file__))


def write_markdown(name, lines):
    """Write ``lines`` to benchmarks/<name> and say so."""
    path = os.path.join(HERE, name)
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    print("wrote", path)
