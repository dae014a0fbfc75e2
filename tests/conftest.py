"""Test configuration: float64 JAX for the tests (the package itself does not set it).

Dtype promotion stays "standard" globally: with
``jax.config.update("jax_numpy_dtype_promotion", "strict")`` the solver fails in
``adhesive_shell/optim.py``, ``minimise`` (L-BFGS branch of ``body``),
``stored = jnp.where(ok, s.stored + store, 0)``: int32 + bool has no strict
promotion path. The mesh and energy tests run under strict promotion locally
(see the ``strict_promotion`` fixture), since that code is clean under it.
"""

import jax

jax.config.update("jax_enable_x64", True)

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
