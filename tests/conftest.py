"""Test configuration: float64 JAX and strict dtype promotion, for the tests only.

The package itself sets neither (its docstring tells users to enable x64).
Strict promotion turns any silent int/bool/float mixing in the package into an
error. (An earlier optim.py failed under it at ``minimise``'s L-BFGS update,
``s.stored + store``, int32 + bool; that line now casts.) The mesh and energy
modules additionally request the ``strict_promotion`` fixture, so they stay
strict even if the global setting below has to be relaxed for other modules.
"""

import os
import shutil
import tempfile

# One persistent compilation cache for the whole run, shared by every process
# the tests start (command-line runs, notebook kernels, the processes of a
# distributed job, pytest-xdist workers): they compile the same programs, and
# a cache hit skips XLA. A fresh directory per run (set before jax is
# imported, so that this process and its children read it), removed at the
# end; a directory already given in JAX_COMPILATION_CACHE_DIR is used as it is
# and kept.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="adhesive-shell-jax-cache-")
    os.environ["ADHESIVE_SHELL_TEST_CACHE_OWNER"] = str(os.getpid())
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import adhesive_shell as a  # noqa: E402


@pytest.fixture(scope="session")
def mesh():
    """The paper's shell: nu = 9, R = 0.75 sigma (812 beads)."""
    return a.icosphere(9, 0.75)


@pytest.fixture(scope="session")
def small_mesh():
    """A small shell for quick checks: nu = 3, R = 0.75 sigma (92 beads)."""
    return a.icosphere(3, 0.75)


@pytest.fixture
def rng():
    """A fresh seeded generator per test, so tests do not depend on their order."""
    return np.random.default_rng(20240613)


@pytest.fixture
def strict_promotion():
    """Run the test under jax_numpy_dtype_promotion='strict'."""
    with jax.numpy_dtype_promotion("strict"):
        yield


# The test files that take longest, heaviest first (ranked roughly, from the
# slowest tests of a `pytest --durations=40` run). `make test` hands each file whole to the next
# free pytest-xdist worker in collection order (`--dist loadfile`); starting
# the long files first keeps one worker from running the last of them while
# the other idles. Within a file the order is unchanged, and the rest follow
# in their usual (alphabetical) order.
_HEAVY_FIRST = ("test_sweep.py", "test_gpu_script.py", "test_notebooks.py", "test_reproduce.py", "test_fit.py",
                "test_science.py", "test_minima.py", "test_fit_independent.py",
                "test_precondition.py", "test_distributed.py", "test_implicit.py",
                "test_measurement.py", "test_docs.py", "test_memory.py",
                "test_arclength.py", "test_neb.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(_HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable


def pytest_sessionfinish():
    """The process that made the compilation cache removes it."""
    if os.environ.get("ADHESIVE_SHELL_TEST_CACHE_OWNER") == str(os.getpid()):
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
