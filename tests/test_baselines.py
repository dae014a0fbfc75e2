"""The benchmark baselines compute the package's model: the plain-NumPy energy
with hand-written gradients (tests/numpy_model.py) against the package, the
independent reference and central finite differences; the LAMMPS model
(tests/lammps_model.py) against the package, where LAMMPS is installed (the
test extra brings it; skipped with a message without it). Both models
live in tests/ (on sys.path under pytest's rootdir-relative import of test
modules, like reference.py) and benchmarks/speed_accuracy.py imports them
from there."""

from __future__ import annotations

import importlib.util

import jax.numpy as jnp
import numpy as np
import pytest

import adhesive_shell as a
import lammps_model
import reference as ref
from numpy_model import NumpyShell, minimize

CONSTANTS = dict(C_s=300.0, C_b=5.0, eps=1.3, sigma=1.1)


def random_config(mesh, seed, noise=0.02, z_min=1.0):
    r = np.random.default_rng(seed)
    x = np.asarray(mesh.rest_positions) + r.normal(scale=noise, size=(mesh.n_beads, 3))
    x[:, 2] += z_min - x[:, 2].min()
    return x


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_numpy_model_equals_package_and_reference(small_mesh, seed):
    x = random_config(small_mesh, seed)
    shell = NumpyShell(small_mesh, **CONSTANTS)
    e, g = shell.value_and_grad(x.reshape(-1))
    p = a.Params.create(**CONSTANTS)
    e_pkg, g_pkg = a.PAPER_SCENE.value_and_grad(jnp.asarray(x), p, small_mesh)
    assert abs(e / float(e_pkg) - 1) < 1e-10
    np.testing.assert_allclose(g.reshape(-1, 3), np.asarray(g_pkg), rtol=0,
                               atol=1e-10 * float(np.max(np.abs(g_pkg))))
    want = ref.energies(x, small_mesh, **CONSTANTS)
    got = shell.components(x)
    for k in want:
        assert abs(got[k] - want[k]) <= 1e-10 * abs(want[k]), k


def test_numpy_model_gradient_matches_finite_differences(small_mesh):
    x = random_config(small_mesh, 3).reshape(-1)
    shell = NumpyShell(small_mesh, **CONSTANTS)
    _, g = shell.value_and_grad(x)
    h = 1e-6
    for i in np.random.default_rng(4).choice(x.size, 24, replace=False):
        up, down = x.copy(), x.copy()
        up[i] += h
        down[i] -= h
        fd = (shell.value_and_grad(up)[0] - shell.value_and_grad(down)[0]) / (2 * h)
        assert abs(fd - g[i]) <= 1e-6 * max(1.0, abs(g[i])), (i, fd, g[i])


def test_numpy_model_is_infinite_below_the_substrate(small_mesh):
    x = random_config(small_mesh, 0)
    x[5, 2] = -0.1
    e, g = NumpyShell(small_mesh, **CONSTANTS).value_and_grad(x.reshape(-1))
    assert e == np.inf and np.all(g == 0)


def test_scipy_baseline_reaches_the_package_minimum(small_mesh):
    p = a.Params.create(150.0, 9.0)
    ours = a.relax(p, small_mesh, tol=1e-7)
    assert bool(ours.converged)
    x0 = a.initial_positions(small_mesh, 0)
    out = minimize(NumpyShell(small_mesh, 150.0, 9.0), x0, "L-BFGS-B", tol=1e-7)
    assert np.all(out["x"][:, 2] > 0)
    assert abs(out["E_tot"] / float(ours.E_tot) - 1) < 1e-8
    with pytest.raises(ValueError, match="method"):
        minimize(NumpyShell(small_mesh, 150.0, 9.0), x0, "BFGS")


@pytest.mark.skipif(importlib.util.find_spec("lammps") is None,
                    reason="LAMMPS is not installed (the PyPI package lammps[mpi] of the test "
                           "extra: pip install '.[test]')")
@pytest.mark.parametrize("cs, cb, eps", [(300.0, 5.0, 1.3), (37.0, 0.7, 0.4)])
def test_lammps_model_equals_package(small_mesh, cs, cb, eps):
    """LAMMPS's E_s, E_b, W and E_tot equal the package's to 1e-12 relative on
    eight random shapes, mildly and strongly perturbed (measured: at most
    2e-15; the LAMMPS model is written in sigma = 1). Installed but not
    loading is a failure, not a skip: the test extra brings LAMMPS."""
    ok, why = lammps_model.available()
    assert ok, why
    shell = lammps_model.LammpsShell(small_mesh, cs, cb, eps=eps)
    try:
        p = a.Params.create(cs, cb, eps=eps)
        for seed in range(4):
            for noise in (0.02, 0.1):
                x = random_config(small_mesh, seed, noise=noise, z_min=0.9)
                got = shell.energies(x)
                parts = a.PAPER_SCENE.components(jnp.asarray(x), p, small_mesh)
                want = {k: float(v) for k, v in parts.items()}
                want["E_tot"] = sum(want.values())
                assert set(got) == set(want)
                for k in want:
                    assert np.isfinite(got[k]) and abs(got[k] - want[k]) <= 1e-12 * abs(want[k]), (
                        k, seed, noise, got[k], want[k])
    finally:
        shell.close()
