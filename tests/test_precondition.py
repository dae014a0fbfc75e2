"""The spring-network preconditioner (adhesive_shell/precondition.py) and
L-BFGS with it (SolverConfig(precondition="laplacian"))."""

import jax.numpy as jnp
import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell.neb import align_about_z
from adhesive_shell.optim import SolverConfig, minimise
from adhesive_shell.precondition import (graph_laplacian, laplacian_modes, resolved_degree,
                                         laplacian_preconditioner)


@pytest.mark.parametrize("degree", [1, 3])
def test_modes_are_ritz_pairs_of_the_laplacian(small_mesh, degree):
    u, lam = laplacian_modes(small_mesh, degree)
    k = (degree + 1) ** 2
    assert u.shape == (k, small_mesh.n_beads) and lam.shape == (k,)
    np.testing.assert_allclose(u @ u.T, np.eye(k), atol=1e-12)
    lap = graph_laplacian(small_mesh)
    np.testing.assert_allclose(u @ lap @ u.T, np.diag(lam), atol=1e-10)
    assert np.all(np.diff(lam) >= -1e-12)
    # The constant (degree 0) is in the span: the zero eigenvalue is found.
    assert lam[0] == pytest.approx(0.0, abs=1e-10)
    # Rayleigh-Ritz values bound the exact eigenvalues from above, one by one.
    exact = np.linalg.eigvalsh(lap)[:k]
    assert np.all(lam >= exact - 1e-10)


def test_laplacian_matrix_is_the_springs(small_mesh):
    lap = graph_laplacian(small_mesh)
    np.testing.assert_allclose(lap, lap.T)
    np.testing.assert_allclose(lap.sum(axis=1), 0.0, atol=1e-12)
    assert np.trace(lap) == 2 * small_mesh.n_edges


def test_operator_is_symmetric_positive_and_exact_on_the_smooth_modes(small_mesh, rng):
    degree, shift = 2, 0.1
    apply = laplacian_preconditioner(small_mesh, degree, shift)
    u, lam = laplacian_modes(small_mesh, degree)
    n = small_mesh.n_beads
    x, y = rng.standard_normal((2, 3 * n))
    px, py = np.asarray(apply(jnp.asarray(x))), np.asarray(apply(jnp.asarray(y)))
    assert np.dot(px, y) == pytest.approx(np.dot(x, py), rel=1e-12)
    assert np.dot(px, x) > 0
    c = shift * lam[1]
    for i in (0, 3, len(lam) - 1):
        v = np.zeros((n, 3))
        v[:, 1] = u[i]
        np.testing.assert_allclose(np.asarray(apply(jnp.asarray(v.reshape(-1)))),
                                   v.reshape(-1) / (lam[i] + c), rtol=1e-10, atol=1e-12)
    # Orthogonal to every smooth mode: scaled by the tail constant.
    w = rng.standard_normal(n)
    w -= u.T @ (u @ w)
    v = np.zeros((n, 3))
    v[:, 2] = w
    np.testing.assert_allclose(np.asarray(apply(jnp.asarray(v.reshape(-1)))),
                               v.reshape(-1) / (lam[-1] + c), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("point", [(150.0, 9.0), (1000.0, 1000.0)])
def test_preconditioned_relax_reaches_the_same_minimum_in_fewer_iterations(mesh, point):
    p = a.Params.create(*point)
    plain = a.relax(p, mesh, tol=1e-7, precondition="none")
    pre = a.relax(p, mesh, tol=1e-7, precondition="laplacian")
    assert bool(plain.converged) and bool(pre.converged), pre.message
    assert float(pre.max_grad) <= 1e-7
    assert float(pre.E_tot) == pytest.approx(float(plain.E_tot), rel=1e-11)
    x, y = np.asarray(pre.positions), np.asarray(plain.positions)
    assert np.max(np.abs(align_about_z(x, y) - y)) < 1e-5
    assert int(pre.iterations) < 0.6 * int(plain.iterations)


def test_auto_is_the_laplacian_where_the_mesh_resolves_it(mesh):
    # The default ("auto") is the degree-6 preconditioner on the paper's mesh,
    # the highest degree a coarse mesh resolves there, and nothing for CG.
    p = a.Params.create(150.0, 9.0)
    auto = a.relax(p, mesh, max_iterations=50)
    pre = a.relax(p, mesh, max_iterations=50, precondition="laplacian")
    np.testing.assert_array_equal(np.asarray(auto.positions), np.asarray(pre.positions))
    assert resolved_degree(mesh) == 6
    coarse = a.icosphere(2, 0.75)                 # 42 beads: (d + 1)^2 <= 21 -> degree 3
    assert resolved_degree(coarse) == 3
    auto = a.relax(p, coarse, max_iterations=30)
    pre = a.relax(p, coarse, max_iterations=30, precondition="laplacian", precondition_degree=3)
    np.testing.assert_array_equal(np.asarray(auto.positions), np.asarray(pre.positions))
    assert resolved_degree(a.icosphere(1, 0.75)) == 1   # 12 beads: 4 modes <= 6
    cg = a.relax(p, coarse, solver="cg", max_iterations=30)
    plain = a.relax(p, coarse, solver="cg", max_iterations=30, precondition="none")
    np.testing.assert_array_equal(np.asarray(cg.positions), np.asarray(plain.positions))


def test_preconditioned_batch_equals_the_single_relaxations(small_mesh):
    grid = a.Params.create(C_s=[150.0, 300.0], C_b=[9.0, 4.0])
    batch = a.relax(grid, small_mesh, precondition="laplacian", precondition_degree=2)
    for i, (cs, cb) in enumerate([(150.0, 9.0), (300.0, 4.0)]):
        one = a.relax(a.Params.create(cs, cb), small_mesh, precondition="laplacian",
                      precondition_degree=2)
        assert bool(batch.converged[i]) and bool(one.converged)
        assert float(batch.E_tot[i]) == pytest.approx(float(one.E_tot), rel=1e-10)


def test_float32_preconditioned_relax_is_finite_and_flagged(mesh):
    r = a.relax(a.Params.create(150.0, 9.0), mesh, dtype="float32", precondition="laplacian")
    assert r.positions.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(r.positions))) and np.isfinite(float(r.E_tot))
    assert bool(r.converged) == (float(r.max_grad) <= a.default_tol("float32"))


@pytest.mark.parametrize("options, match", [
    (dict(precondition="jacobi"), "precondition"),
    (dict(precondition="laplacian", solver="cg"), "needs solver='lbfgs'"),
    (dict(precondition="laplacian", precondition_degree=0), "precondition_degree"),
    (dict(precondition="laplacian", precondition_degree=2.5), "precondition_degree"),
    (dict(precondition="laplacian", precondition_shift=0.0), "precondition_shift"),
    (dict(precondition="laplacian", precondition_shift=float("nan")), "precondition_shift"),
])
def test_bad_preconditioner_settings_are_refused(small_mesh, options, match):
    with pytest.raises(ValueError, match=match):
        a.relax(a.Params.create(150.0, 9.0), small_mesh, **options)


def test_degree_too_high_for_the_mesh():
    tiny = a.icosphere(1, 0.75)       # 12 beads: at most degree 2 (9 harmonics)
    with pytest.raises(ValueError, match="precondition_degree=3 is too high"):
        laplacian_modes(tiny, 3)


def test_minimise_needs_an_operator_with_the_setting():
    f = lambda x, args: (jnp.sum(x ** 2), 2 * x)  # noqa: E731
    x0 = jnp.ones(3)
    with pytest.raises(ValueError, match="needs a precondition operator"):
        minimise(f, x0, config=SolverConfig(precondition="laplacian"))
    with pytest.raises(ValueError, match="needs a precondition operator"):
        minimise(f, x0, config=SolverConfig(precondition="none"), precondition=lambda v, args: v)
    with pytest.raises(ValueError, match="needs a precondition operator"):
        minimise(f, x0, config=SolverConfig(solver="cg"), precondition=lambda v, args: v)
    # "auto" (the default) runs plain without an operator and uses one given.
    plain = minimise(f, x0, config=SolverConfig())
    assert int(plain.status) == 0 and float(plain.max_grad) <= 1e-6
    out = minimise(f, x0, config=SolverConfig(precondition="laplacian"),
                   precondition=lambda v, args: 2 * v)
    assert int(out.status) == 0 and float(out.max_grad) <= 1e-6
