"""Lowest Hessian eigenpairs by Lanczos against the dense Hessian."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell.implicit import zero_modes
from adhesive_shell.stability import lowest_modes


@pytest.fixture(scope="module")
def relaxed():
    mesh = a.icosphere(2, 0.75)
    p = a.Params.create(150.0, 9.0)
    r = a.relax(p, mesh, tol=1e-10)
    assert bool(r.converged)
    return mesh, p, np.asarray(r.positions)


def _dense_spectrum(mesh, p, x):
    """Eigenvalues of the dense Hessian restricted to the complement of the
    zero modes (an orthonormal basis of it from an SVD)."""
    n = x.size
    H = jax.hessian(lambda y: a.PAPER_SCENE.energy(y.reshape(x.shape), p, mesh))(
        jnp.asarray(x).reshape(-1))
    Q = np.asarray(zero_modes(jnp.asarray(x))).reshape(3, n)
    _, _, vt = np.linalg.svd(Q, full_matrices=True)
    comp = vt[3:].T  # (n, n - 3), orthogonal to the modes
    return np.linalg.eigvalsh(comp.T @ np.asarray(H) @ comp)


def test_lanczos_matches_dense_hessian(relaxed):
    mesh, p, x = relaxed
    dense = _dense_spectrum(mesh, p, x)
    modes = lowest_modes(p, mesh, x, k=6, iterations=3 * mesh.n_beads - 3)
    np.testing.assert_allclose(modes.eigenvalues, dense[:6], rtol=1e-8, atol=1e-8)
    assert float(jnp.max(modes.residuals)) < 1e-6 * float(dense[-1])
    assert dense[0] > 0  # a relaxed shape is a minimum


def test_eigenvectors_are_orthogonal_to_zero_modes_and_eigen(relaxed):
    mesh, p, x = relaxed
    modes = lowest_modes(p, mesh, x, k=4, iterations=3 * mesh.n_beads - 3)
    Q = np.asarray(zero_modes(jnp.asarray(x))).reshape(3, -1)
    V = np.asarray(modes.eigenvectors).reshape(4, -1)
    assert np.max(np.abs(Q @ V.T)) < 1e-10
    np.testing.assert_allclose(V @ V.T, np.eye(4), atol=1e-8)


def test_an_unstable_shape_has_a_negative_eigenvalue(relaxed):
    """Shrunk by 10%, every spring is compressed, so it has negative stiffness
    sideways (d2/du2 of C_s/2 (L - L0)^2 / L0^2 across the spring is
    C_s (L - L0) / (L L0^2) < 0): not a minimum, and Lanczos sees the same
    negative eigenvalues as the dense Hessian."""
    mesh, p, x = relaxed
    centre = x.mean(axis=0)
    shrunk = centre + 0.9 * (x - centre)
    shrunk[:, 2] += 1.0 - shrunk[:, 2].min()
    dense = _dense_spectrum(mesh, p, shrunk)
    modes = lowest_modes(p, mesh, shrunk, k=3, iterations=3 * mesh.n_beads - 3)
    assert dense[0] < 0 and float(modes.eigenvalues[0]) < 0
    np.testing.assert_allclose(modes.eigenvalues, dense[:3], rtol=1e-8, atol=1e-8)


def test_fewer_iterations_bound_from_above_with_residuals(relaxed):
    """Truncated Lanczos: Ritz values are upper bounds of the true ones, and
    the residual says how far off each one may be."""
    mesh, p, x = relaxed
    dense = _dense_spectrum(mesh, p, x)
    modes = lowest_modes(p, mesh, x, k=2, iterations=40)
    lam, res = np.asarray(modes.eigenvalues), np.asarray(modes.residuals)
    assert np.all(lam >= dense[:2] - 1e-9)
    # Each Ritz value is within its residual of some true eigenvalue.
    for v, rr in zip(lam, res):
        assert np.min(np.abs(dense - v)) <= rr + 1e-9


def test_bad_arguments(relaxed):
    mesh, p, x = relaxed
    with pytest.raises(ValueError, match="shape"):
        lowest_modes(p, mesh, x[:-1])
    with pytest.raises(ValueError, match="k="):
        lowest_modes(p, mesh, x, k=0)


def test_screen_of_a_phase_diagram_equals_single_calls():
    import dataclasses

    from adhesive_shell.stability import screen
    from adhesive_shell.sweep import phase_diagram
    mesh = a.icosphere(2, 0.75)
    pd = phase_diagram([100.0, 300.0], [2.0, 6.0], "fresh", mesh=mesh, keep_positions=True,
                       progress=False)
    assert pd["converged"].all()
    # Mark one point unconverged: it must be left out, not screened.
    data = dict(pd.data, converged=pd["converged"].copy())
    data["converged"][1, 0] = False
    pd = dataclasses.replace(pd, data=data)
    out = screen(pd, mesh, k=3, chunk=2)
    assert np.all(np.isnan(out["eigenvalues"][1, 0])) and out["index"][1, 0] == -1
    assert not out["minimum"][1, 0]
    for i, j in [(0, 0), (0, 1), (1, 1)]:
        m = lowest_modes(a.Params.create(pd.C_s[i], pd.C_b[j]), mesh, pd.positions[i, j], k=3)
        np.testing.assert_allclose(out["eigenvalues"][i, j], m.eigenvalues, rtol=1e-8, atol=1e-10)
        assert out["index"][i, j] == int(np.sum(np.asarray(m.eigenvalues) < 0))
        assert out["minimum"][i, j] == bool(np.all(np.asarray(m.eigenvalues) > 0))
    # Chunks in two worker processes: the same numbers as one process.
    two = screen(pd, mesh, k=3, chunk=2, workers=2)
    for name in ("eigenvalues", "residuals", "index", "minimum"):
        np.testing.assert_array_equal(two[name], out[name])
    with pytest.raises(ValueError, match="workers=0"):
        screen(pd, mesh, workers=0)
    with pytest.raises(ValueError, match="keep_positions"):
        screen(dataclasses.replace(pd, positions=None), mesh)
