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


def machine_line() -> str:
    """"Machine: ..., N CPU cores (shared), jax V (backend); run at TIME,
    load average A, B, C." for a report's command line."""
    import platform
    import time

    from adhesive_shell import parallel

    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    return (f"Machine: {platform.machine()}, {parallel.available_cores()} CPU cores (shared), "
            f"jax {jax.__version__} ({jax.default_backend()}); run at "
            f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average {load}.")


def cli_command() -> list:
    """The argv that runs ``adhesive-shell`` of this environment."""
    import shutil

    exe = shutil.which("adhesive-shell", path=os.path.dirname(sys.executable))
    return [exe] if exe else [sys.executable, "-m", "adhesive_shell.cli"]


def cache_env(directory) -> dict:
    """This environment with the command line's compilation cache in
    ``directory`` (JAX's own cache settings removed, so that they do not win)."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("JAX_COMPILATION_CACHE", "JAX_PERSISTENT_CACHE"))}
    env["ADHESIVE_SHELL_CACHE"] = directory
    return env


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
