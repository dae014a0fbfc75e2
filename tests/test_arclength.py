"""Pseudo-arclength continuation (adhesive_shell/arclength.py).

A scene with an exactly known S-curve: stretching, a tilted double well in the
mean height zbar, N f(zbar) with f(z) = z^4/4 - z^2/2 + (C_b - 1) z, and a
harmonic anchor that keeps the shape's heights relative to zbar at rest (it
removes the rotations about x and y, which no other term resists, and keeps
the shape rigid). Equilibria: the rest shape at any zbar with
f'(zbar) = zbar^3 - zbar + C_b - 1 = 0, three of them for
|C_b - 1| < 2 / (3 sqrt 3), folds at C_b = 1 -+ 2 / (3 sqrt 3), and the
uniform z translation is an eigenvector with eigenvalue f''(zbar) = 3 zbar^2 - 1.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell.arclength import barriers, follow, stability_changes

FOLD = 2 / (3 * np.sqrt(3))


@dataclasses.dataclass(frozen=True)
class TiltedWell:
    name: str = "T"

    def energy(self, x, params, mesh):
        z = jnp.mean(x[:, 2])
        return x.shape[0] * (z ** 4 / 4 - z ** 2 / 2 + (params.C_b - 1) * z)


@dataclasses.dataclass(frozen=True)
class Anchor:
    name: str = "A"

    def energy(self, x, params, mesh):
        rest = mesh.rest_positions[:, 2]
        d = (x[:, 2] - jnp.mean(x[:, 2])) - (rest - jnp.mean(rest))
        return 0.5 * jnp.sum(d * d)


TOY = a.Scene((a.Stretching(), TiltedWell(), Anchor()))


@dataclasses.dataclass(frozen=True)
class PitchforkWell:
    """N g(zbar), g(z) = (z - 1)^4 / 4 + (C_b - 1) (z - 1)^2 / 2: zbar = 1 is an
    equilibrium at every C_b, stable above C_b = 1 and unstable below, with
    g''(1) = C_b - 1; no fold on that branch (a pitchfork)."""
    name: str = "P"

    def energy(self, x, params, mesh):
        d = jnp.mean(x[:, 2]) - 1
        return x.shape[0] * (d ** 4 / 4 + (params.C_b - 1) * d ** 2 / 2)


PITCHFORK = a.Scene((a.Stretching(), PitchforkWell(), Anchor()))


def _roots(cb):
    r = np.roots([1.0, 0.0, -1.0, cb - 1.0])
    return np.sort(r[np.abs(r.imag) < 1e-9].real)


@pytest.fixture(scope="module")
def toy_branch():
    mesh = a.icosphere(2, 0.75)
    z0 = _roots(0.3)[-1]
    x0 = np.asarray(mesh.rest_positions) + np.array([0.0, 0.0, z0 - float(
        np.mean(np.asarray(mesh.rest_positions)[:, 2]))])
    p = a.Params.create(C_s=10.0, C_b=0.3)
    return mesh, follow(p, mesh, x0, scene=TOY, direction=1, bounds=(0.2, 1.8), ds=0.05,
                        ds_max=0.15, n_steps=400)


def test_toy_s_curve_folds_and_stability(toy_branch):
    mesh, b = toy_branch
    assert b.converged and "left the bounds" in b.message
    assert np.all(b.max_grad <= 1e-8)
    zbar = b.positions[:, :, 2].mean(axis=1)
    np.testing.assert_allclose(zbar ** 3 - zbar + b.values - 1, 0, atol=1e-8)  # = tol
    # The shape stays the rest shape, moved rigidly.
    rest = np.asarray(mesh.rest_positions)
    centred = b.positions - b.positions.mean(axis=1, keepdims=True)
    np.testing.assert_allclose(centred, np.broadcast_to(rest - rest.mean(axis=0), centred.shape),
                               atol=1e-7)
    # It went around both folds: two of them, where the analysis puts them.
    assert len(b.folds) == 2
    np.testing.assert_allclose([f["value"] for f in b.folds], [1 + FOLD, 1 - FOLD], atol=2e-3)
    # Stable, unstable (index 1), stable, and the soft eigenvalue is f''(zbar).
    i1, i2 = b.folds[0]["between"][1], b.folds[1]["between"][1]
    assert np.all(b.index[: i1 - 1] == 0) and np.all(b.index[i2 + 1:] == 0)
    assert np.all(b.index[i1 + 1: i2 - 1] == 1)
    soft = 3 * zbar ** 2 - 1
    near = np.abs(soft) < 0.2
    assert near.sum() > 5
    err = np.min(np.abs(b.eigenvalues[near] - soft[near, None]), axis=1)
    assert np.max(err) < 1e-6


def test_max_folds_stops_after_the_first_spinodal(toy_branch):
    mesh, full = toy_branch
    z0 = _roots(0.3)[-1]
    rest = np.asarray(mesh.rest_positions)
    x0 = rest + np.array([0.0, 0.0, z0 - rest[:, 2].mean()])
    b = follow(a.Params.create(C_s=10.0, C_b=0.3), mesh, x0, scene=TOY, direction=1,
               bounds=(0.2, 1.8), ds=0.05, ds_max=0.15, n_steps=400, max_folds=1,
               stability=False)
    assert "max_folds" in b.message and len(b.folds) == 1 and b.index is None
    assert b.folds[0]["value"] == pytest.approx(full.folds[0]["value"], abs=1e-9)
    assert len(b.values) == full.folds[0]["between"][1] + 1


def test_stability_changes_are_the_two_folds(toy_branch):
    _, b = toy_branch
    changes = stability_changes(b)
    assert [c["kind"] for c in changes] == ["fold", "fold"]
    assert [c["index"] for c in changes] == [(0, 1), (1, 0)]
    np.testing.assert_allclose([c["value"] for c in changes], [1 + FOLD, 1 - FOLD], atol=2e-3)


def test_stop_at_instability_ends_at_the_first_spinodal(toy_branch):
    mesh, full = toy_branch
    rest = np.asarray(mesh.rest_positions)
    x0 = rest + np.array([0.0, 0.0, _roots(0.3)[-1] - rest[:, 2].mean()])
    b = follow(a.Params.create(C_s=10.0, C_b=0.3), mesh, x0, scene=TOY, direction=1,
               bounds=(0.2, 1.8), ds=0.05, ds_max=0.15, n_steps=400, stop_at_instability=True)
    assert "index changed (0 -> 1)" in b.message
    first = stability_changes(b)
    assert len(first) == 1 and first[0]["kind"] == "fold"
    assert first[0]["value"] == pytest.approx(stability_changes(full)[0]["value"], abs=1e-9)
    assert len(b.values) == first[0]["between"][1] + 1


def test_a_symmetry_breaking_bifurcation_is_not_a_fold():
    mesh = a.icosphere(2, 0.75)
    rest = np.asarray(mesh.rest_positions)
    x0 = rest + np.array([0.0, 0.0, 1.0 - rest[:, 2].mean()])
    b = follow(a.Params.create(C_s=10.0, C_b=1.5), mesh, x0, scene=PITCHFORK, direction=-1,
               bounds=(0.5, 2.0), ds=0.05, ds_max=0.1, n_steps=100, stop_at_instability=True)
    assert not b.folds and np.all(np.diff(b.values) < 0)
    np.testing.assert_allclose(b.positions[:, :, 2].mean(axis=1), 1.0, atol=1e-8)
    (change,) = stability_changes(b)
    assert change["kind"] == "bifurcation" and change["index"] == (0, 1)
    # The soft eigenvalue is C_b - 1, linear in C_b: the interpolated zero is exact.
    assert change["value"] == pytest.approx(1.0, abs=1e-6)
    assert change["value"] < b.values[change["between"][0]]
    assert change["value"] > b.values[change["between"][1]]


def test_toy_barriers_match_the_analytic_ones(toy_branch):
    mesh, b = toy_branch
    n = mesh.n_beads
    values = np.array([0.8, 1.0, 1.2])
    out = barriers(b, values)
    f = lambda z: n * (z ** 4 / 4 - z ** 2 / 2 + (values - 1) * z)  # noqa: E731
    roots = np.array([_roots(c) for c in values])  # (low, middle, high) per value
    # The branch starts on the high-z piece (zbar > 0).
    np.testing.assert_allclose(out["forward"], f(roots[:, 1]) - f(roots[:, 2]), rtol=2e-3)
    np.testing.assert_allclose(out["backward"], f(roots[:, 1]) - f(roots[:, 0]), rtol=2e-3)
    assert np.all(np.isnan(barriers(b, [0.3, 1.7])["forward"]))


def test_paper_scene_branch_is_the_relaxed_one_with_the_dense_spectrum():
    mesh = a.icosphere(2, 0.75)
    p = a.Params.create(150.0, 6.0)
    r = a.relax(p, mesh, tol=1e-10, max_iterations=50000)
    assert bool(r.converged)
    b = follow(p, mesh, r.positions, bounds=(4.0, 6.5), n_steps=5, ds=0.05, ds_max=0.1)
    assert len(b.values) == 5 and np.all(np.diff(b.values) < 0)
    assert np.all(b.max_grad <= 1e-8)
    # A stable point equals the minimum a warm-started relaxation finds.
    j = 4
    rj = a.relax(a.Params.create(150.0, float(b.values[j])), mesh, x0=b.positions[j - 1],
                 tol=1e-10, max_iterations=50000)
    np.testing.assert_allclose(float(rj.E_tot), b.E_tot[j], rtol=1e-10)
    # The k eigenvalues closest to zero, against the dense Hessian minus the zero modes.
    x = jnp.asarray(b.positions[j])
    pj = a.Params.create(150.0, float(b.values[j]))
    H = np.asarray(jax.hessian(lambda y: a.PAPER_SCENE.energy(y.reshape(x.shape), pj, mesh))(
        x.reshape(-1)))
    from adhesive_shell.implicit import zero_modes
    M = np.asarray(zero_modes(x)).reshape(3, -1)
    Q = np.linalg.svd(np.eye(H.shape[0]) - M.T @ M)[0][:, : H.shape[0] - 3]
    w = np.linalg.eigvalsh(Q.T @ H @ Q)
    expect = np.sort(w[np.argsort(np.abs(w))[:4]])
    np.testing.assert_allclose(b.eigenvalues[j], expect, rtol=1e-7, atol=1e-9)
    assert b.index[j] == int(np.sum(expect < 0))


@pytest.mark.parametrize("kw, match", [
    (dict(parameter="sigma"), "parameter must be one of"),
    (dict(bounds=(7.0, 9.0)), "bounds must satisfy"),
    (dict(ds=-0.1), "ds"),
    (dict(direction=0), "direction"),
    (dict(n_steps=0), "n_steps"),
    (dict(max_folds=0), "max_folds"),
    (dict(stop_at_instability=True, stability=False), "stop_at_instability"),
])
def test_bad_arguments_raise_before_any_work(kw, match):
    mesh = a.icosphere(2, 0.75)
    x0 = a.initial_positions(mesh)
    with pytest.raises(ValueError, match=match):
        follow(a.Params.create(150.0, 6.0), mesh, x0, **kw)


def test_a_start_that_is_not_an_equilibrium_is_refused():
    mesh = a.icosphere(2, 0.75)
    x0 = a.initial_positions(mesh, perturbation=0.05)
    with pytest.raises(ValueError, match="not an equilibrium"):
        follow(a.Params.create(150.0, 6.0), mesh, x0, max_newton=1)
