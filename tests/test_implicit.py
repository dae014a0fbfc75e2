"""Implicit differentiation of relaxed shapes: against central finite
differences of independent relaxations, zero modes, failure flags."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell import implicit
from adhesive_shell.implicit import equilibrium, sensitivity, zero_modes
from adhesive_shell.optim import Status, linear_cg

TOL = 1e-10  # forward relaxations this tight so finite differences resolve 1e-4


@pytest.fixture(scope="module")
def shell():
    return a.icosphere(4, 0.75)


def _observables(x, mesh, params):
    R = float(np.asarray(mesh.radius))
    return jnp.stack([a.observables.indentation(x, R, mesh.rest_height), a.observables.asphericity(x),
                      a.PAPER_SCENE.energy(x, params, mesh)])


@pytest.mark.parametrize("cs, cb", [(150.0, 9.0), (300.0, 20.0), (100.0, 3.0)])
def test_derivatives_match_finite_differences(shell, cs, cb):
    """d(H/R, Delta, E_tot)/d(C_s, C_b, eps) by implicit differentiation against
    central differences of relaxations started from the same minimum."""
    p0 = a.Params.create(cs, cb)
    x_star, ok = equilibrium(p0, shell, tol=TOL)
    assert bool(ok)

    def obs(p):
        x, _ = equilibrium(p, shell, x0=x_star, tol=TOL)
        return _observables(x, shell, p)

    jac = jax.jacrev(obs)(p0)
    for name, h in (("C_s", 1e-3 * cs), ("C_b", 1e-3 * cb), ("eps", 1e-3)):
        up = dict(C_s=cs, C_b=cb, eps=1.0)
        dn = dict(up)
        up[name] += h
        dn[name] -= h
        fd = (np.asarray(obs(a.Params.create(**up))) - np.asarray(obs(a.Params.create(**dn)))) / (2 * h)
        analytic = np.asarray(getattr(jac, name))
        scale = np.maximum(np.abs(fd), 1e-8)
        np.testing.assert_array_less(np.abs(analytic - fd) / scale, 1e-4,
                                     err_msg=f"d/d{name}: implicit {analytic} vs FD {fd}")


def test_energy_derivative_is_hellmann_feynman(shell):
    """dE*/dC_b = E_b / C_b at a minimum: the implicit term must vanish."""
    p0 = a.Params.create(150.0, 9.0)
    x, ok = equilibrium(p0, shell, tol=TOL)
    dE = jax.grad(lambda p: a.PAPER_SCENE.energy(equilibrium(p, shell, x0=x, tol=TOL)[0], p, shell))(p0)
    E_b = a.PAPER_SCENE.components(x, p0, shell)["E_b"]
    np.testing.assert_allclose(float(dE.C_b), float(E_b) / 9.0, rtol=1e-7)


def test_sensitivity_matches_finite_differences_and_compiles_once(shell):
    """sensitivity's dx*/dC (one Hessian solve per name) against central
    differences of relaxations from the minimum, zero modes projected out of
    both; every set of names is served by one compiled program, and a name's
    tangent is the same whichever set it is asked in."""
    p0 = a.Params.create(150.0, 9.0)
    x, ok = equilibrium(p0, shell, tol=TOL)
    assert bool(ok)
    implicit._sensitivity.cache_clear()
    both, solves = sensitivity(p0, shell, x, ("C_s", "C_b"))
    assert all(bool(s.converged) for s in solves)
    modes = np.asarray(zero_modes(x))

    def free(v):  # v without its zero-mode components
        v = np.asarray(v)
        return v - np.einsum("k,kij->ij", np.einsum("kij,ij->k", modes, v), modes)

    for k, (name, h) in enumerate((("C_s", 1e-3 * 150.0), ("C_b", 1e-3 * 9.0))):
        up, dn = dict(C_s=150.0, C_b=9.0), dict(C_s=150.0, C_b=9.0)
        up[name] += h
        dn[name] -= h
        xu, _ = equilibrium(a.Params.create(**up), shell, x0=x, tol=TOL)
        xd, _ = equilibrium(a.Params.create(**dn), shell, x0=x, tol=TOL)
        fd = free((np.asarray(xu) - np.asarray(xd)) / (2 * h))
        err = np.abs(free(both[k]) - fd).max() / np.abs(fd).max()
        assert err < 1e-5, f"dx/d{name}: relative error {err:.2e} against finite differences"
        alone, _ = sensitivity(p0, shell, x, name)
        np.testing.assert_array_equal(alone[0], both[k])
    solve = implicit._sensitivity(shell.astype(x.dtype), a.PAPER_SCENE, 1e-10, 50000)
    assert solve._cache_size() == 1


def test_zero_modes_are_orthonormal_null_directions(shell):
    p0 = a.Params.create(150.0, 9.0)
    x, _ = equilibrium(p0, shell, tol=TOL)
    modes = zero_modes(x)
    gram = jnp.einsum("kij,lij->kl", modes, modes)
    np.testing.assert_allclose(gram, np.eye(3), atol=1e-12)
    grad = lambda y: a.PAPER_SCENE.value_and_grad(y, p0, shell)[1]  # noqa: E731
    for m in modes:
        Hm = jax.jvp(grad, (x,), (m,))[1]
        assert float(jnp.max(jnp.abs(Hm))) < 1e-6


def test_linear_solve_reports_negative_curvature():
    """A matrix that is not positive definite is reported, not solved."""
    diag = jnp.array([1.0, 2.0, -1.0, 3.0, 4.0, 5.0]).reshape(2, 3)
    rhs = jnp.ones((2, 3))
    out = linear_cg(lambda v, d: d * v, rhs, diag, tol=1e-12, max_iterations=100,
                    modes=jnp.zeros((0, 2, 3)))
    assert not bool(out.converged) and int(out.status) == Status.NEGATIVE_CURVATURE
    assert "non-positive curvature" in out.message
    good = linear_cg(lambda v, d: d * v, rhs, jnp.abs(diag), tol=1e-12, max_iterations=100)
    assert bool(good.converged) and int(good.status) == Status.CONVERGED
    np.testing.assert_allclose(good.solution, 1.0 / jnp.abs(diag), rtol=1e-10)


def test_unconverged_relaxation_gives_nan_gradient_not_a_number(shell):
    p0 = a.Params.create(150.0, 2.0)
    x, ok = equilibrium(p0, shell, max_iterations=3)
    assert not bool(ok)
    g = jax.grad(lambda p: a.observables.asphericity(equilibrium(p, shell, max_iterations=3)[0]))(p0)
    assert np.isnan(float(g.C_b)) and np.isnan(float(g.C_s))


def test_vmap_over_params(shell):
    grid = a.Params.create(C_s=[150.0, 300.0], C_b=[9.0, 20.0])
    f = lambda p: a.observables.asphericity(equilibrium(p, shell, tol=1e-8)[0])  # noqa: E731
    batched = jax.vmap(jax.grad(f))(grid)
    single = jax.grad(f)(grid[1])
    np.testing.assert_allclose(batched.C_b[1], single.C_b, rtol=1e-6)


@pytest.mark.parametrize("kwargs, match", [(dict(linear_tol=0.0), "linear_tol"),
                                           (dict(linear_max_iterations=0), "linear_max")])
def test_bad_linear_settings(shell, kwargs, match):
    with pytest.raises(ValueError, match=match):
        equilibrium(a.Params.create(150.0, 9.0), shell, **kwargs)


def test_batched_params_rejected(shell):
    with pytest.raises(ValueError, match="scalars"):
        equilibrium(a.Params.create(C_s=[150.0, 300.0], C_b=[9.0, 9.0]), shell)
