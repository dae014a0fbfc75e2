"""Numerical stability at the extremes (docs/guide/extremes.md).

In every case: the energy and gradient are finite (or the call says why not),
the solver never accepts a step to z <= 0 or to a non-finite energy (checked
on the whole trajectory, every accepted line-search step, through a recording
wrapper around ``optim._minimise._line_search``), and the result is either converged
(max |grad E| <= tol) or flagged as not converged with a reason; its numbers
are finite and equal an independent NumPy evaluation of the energies.

Run as a script, ``PYTHONPATH=. python tests/test_extremes.py [--long]``, it
prints the table of docs/guide/extremes.md (``--long``: each case
that hit its iteration limit again with relax's default 20000; minutes;
``--precondition``: the cases with precondition="laplacian").
"""

import functools
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import adhesive_shell as a
import reference as ref
from adhesive_shell import optim, solve
from adhesive_shell.optim import STATUS_MESSAGES, SolverConfig, Status, minimise

MAX_ITERATIONS = 3000

# name -> (nu, dtype, Params.create kwargs, start: None (the default) or the
# height of the lowest bead). Small meshes except where N is the point.
CASES = {
    "C_b = 1e-3": (5, "float64", dict(C_s=100.0, C_b=1e-3), None),
    "C_s = 1e5": (5, "float64", dict(C_s=1e5, C_b=10.0), None),
    "C_s/C_b = 1e6 (1e3 / 1e-3)": (5, "float64", dict(C_s=1e3, C_b=1e-3), None),
    "C_s/C_b = 1e6 (1e5 / 0.1)": (5, "float64", dict(C_s=1e5, C_b=0.1), None),
    "eps = 0": (5, "float64", dict(C_s=100.0, C_b=1.0, eps=0.0), None),
    "eps = 1e-8": (5, "float64", dict(C_s=100.0, C_b=1.0, eps=1e-8), None),
    "strong adhesion eps = 1e3, C_s = 10, C_b = 0.1": (
        5, "float64", dict(C_s=10.0, C_b=0.1, eps=1e3), None),
    "start with lowest bead at z = 0.3": (5, "float64", dict(C_s=100.0, C_b=1.0), 0.3),
    "float32, N = 2562": (16, "float32", dict(C_s=300.0, C_b=5.0), None),
}
#: float32 at N = 2562 is kept cheap: a limited run, which must say so.
ITERATIONS = {"float32, N = 2562": 100}
#: The status each case ends with (docs/guide/extremes.md), plain L-BFGS and
#: with precondition="laplacian": C_s = 1e5 needs more than 3000 plain
#: iterations (1e5 / 0.1 converges at 2780, near that limit); strong
#: adhesion's round-off floor stops plain L-BFGS's line search and leaves the
#: preconditioned run short at its limit.
_C, _M, _L = Status.CONVERGED, Status.MAX_ITERATIONS, Status.LINESEARCH_FAILED
EXPECTED = {
    "C_b = 1e-3": (_C, _C),
    "C_s = 1e5": (_M, _C),
    "C_s/C_b = 1e6 (1e3 / 1e-3)": (_C, _C),
    "C_s/C_b = 1e6 (1e5 / 0.1)": (_C, _C),
    "eps = 0": (_C, _C),
    "eps = 1e-8": (_C, _C),
    "strong adhesion eps = 1e3, C_s = 10, C_b = 0.1": (_L, _M),
    "start with lowest bead at z = 0.3": (_C, _C),
    "float32, N = 2562": (_M, _M),
}

_STEPS = []  # (ok, min z, f_new, g finite, f0, dtype eps) of every line search


def _record(ok, zmin, f_new, g_finite, f0, eps):
    _STEPS.append(tuple(np.asarray(v).item() for v in (ok, zmin, f_new, g_finite, f0, eps)))


@pytest.fixture(scope="module", autouse=True)
def recording_line_search():
    """Every line search of a relaxation traced in this module reports its
    outcome to the host: the accepted point's lowest z, energy and gradient."""
    original = optim._minimise._line_search  # the private module of the L-BFGS/CG loop

    def line_search(fg, x, f0, g0, p, a0, d0, cfg):
        out = original(fg, x, f0, g0, p, a0, d0, cfg)
        ok, x_new, f_new, g_new = out[:4]
        jax.debug.callback(_record, ok, jnp.min(x_new[2::3], initial=jnp.inf), f_new,
                           jnp.all(jnp.isfinite(g_new)), f0, jnp.finfo(x.dtype).eps)
        return out

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(optim._minimise, "_line_search", line_search)
        yield


@functools.lru_cache(maxsize=None)
def _mesh(nu):
    return a.icosphere(nu, 0.75)


@functools.lru_cache(maxsize=None)
def _relaxer(mesh, config):
    # Our own jit (not relax's cached one), so that it is traced here, with
    # the recording line search; params and start are traced arguments, so
    # the cases on one mesh share one compilation.
    return jax.jit(lambda p, x: solve.relax_one(p, x, mesh, a.PAPER_SCENE, config))


@functools.lru_cache(maxsize=None)
def _value_and_grad(mesh):
    return jax.jit(lambda x, p: a.PAPER_SCENE.value_and_grad(x, p, mesh))


def traced_relax(params, mesh, x0, dtype="float64", max_iterations=MAX_ITERATIONS, **options):
    """relax() of one shell with the trajectory recorded; returns
    (Relaxation, steps). ``options``: further solver options."""
    dt = solve.resolve_dtype(dtype)
    config = solve.solver_config(dt, max_iterations=max_iterations, **options)
    x0 = a.checks.positions(x0, mesh, a.PAPER_SCENE)
    del _STEPS[:]
    r = _relaxer(mesh.astype(dt), config)(params.astype(dt), jnp.asarray(x0, dt))
    jax.block_until_ready(r)
    jax.effects_barrier()
    return r, list(_STEPS)


def assert_trajectory_feasible(steps, r):
    """Every accepted step: all z > 0, finite energy and gradient, and no
    increase of E beyond the line search's round-off allowance."""
    assert len(steps) == int(r.iterations)
    accepted = [s for s in steps if s[0]]
    assert accepted, "no step was accepted"
    for ok, zmin, f_new, g_finite, f0, eps in accepted:
        assert zmin > 0, f"a step went to z = {zmin}"
        assert np.isfinite(f_new) and g_finite
        assert f_new <= f0 + 200 * eps * (abs(f0) + 1), (f_new, f0)


def assert_honest(r, mesh, tol, max_iterations, expected):
    """A result ends with the ``expected`` status: converged (max |grad E| <=
    tol), or not and says why; its numbers are finite and are what an
    independent evaluation gives."""
    x = np.asarray(r.positions, dtype=np.float64)
    status = Status(int(r.status))
    assert status == expected, (status, r.message, float(r.max_grad))
    assert bool(r.converged) == (status == Status.CONVERGED)
    for v in [r.E_tot, r.max_grad, *r.energies.values()]:
        assert np.isfinite(float(v))
    assert np.all(np.isfinite(x)) and x[:, 2].min() > 0
    if expected == Status.CONVERGED:
        assert float(r.max_grad) <= tol
    else:
        assert r.message == STATUS_MESSAGES[status]
        assert r.message.startswith("not converged")
    assert int(r.iterations) <= max_iterations
    assert (status == Status.MAX_ITERATIONS) == (int(r.iterations) == max_iterations)
    p = r.params
    expected = ref.energies(x, mesh, float(p.C_s), float(p.C_b), float(p.eps), float(p.sigma))
    rtol = 1e-4 if np.asarray(r.positions).dtype == np.float32 else 1e-10
    scale = sum(abs(v) for v in expected.values()) + 1.0
    for k, v in expected.items():
        np.testing.assert_allclose(float(r.energies[k]), v, rtol=rtol, atol=rtol * scale)
    # The reported max |grad E| is the gradient at the reported positions.
    _, g = _value_and_grad(mesh.astype(np.asarray(r.positions).dtype))(r.positions, r.params)
    np.testing.assert_allclose(float(r.max_grad), float(jnp.max(jnp.abs(g))), rtol=1e-5)


def run_case(name, **options):
    nu, dtype, kwargs, z_low = CASES[name]
    mesh = _mesh(nu)
    x0 = a.initial_positions(mesh)
    if z_low is not None:
        x0[:, 2] += z_low - x0[:, 2].min()
    iterations = ITERATIONS.get(name, MAX_ITERATIONS)
    r, steps = traced_relax(a.Params.create(**kwargs), mesh, x0, dtype, iterations, **options)
    return mesh, r, steps, iterations


@pytest.fixture(scope="module")
def results():
    return {}


def _case(results, name):
    if name not in results:
        results[name] = run_case(name, precondition="none")
    return results[name]


@pytest.mark.parametrize("name", list(CASES))
def test_extreme_case_is_finite_feasible_and_honest(results, name):
    """Plain L-BFGS (precondition="none")."""
    mesh, r, steps, iterations = _case(results, name)
    assert_trajectory_feasible(steps, r)
    tol = solve.default_tol(np.asarray(r.positions).dtype)
    assert_honest(r, mesh, tol, iterations, EXPECTED[name][0])


@pytest.mark.parametrize("name", list(CASES))
def test_extreme_case_with_the_preconditioner(name):
    """The same cases with precondition="laplacian": the same guarantees."""
    mesh, r, steps, iterations = run_case(name, precondition="laplacian")
    assert_trajectory_feasible(steps, r)
    tol = solve.default_tol(np.asarray(r.positions).dtype)
    assert_honest(r, mesh, tol, iterations, EXPECTED[name][1])


def test_float32_large_mesh_is_float32_and_flagged(results):
    mesh, r, steps, iterations = _case(results, "float32, N = 2562")
    assert mesh.n_beads == 2562 and r.positions.dtype == np.float32
    # 100 iterations is far too few for N = 2562: it must say so.
    assert not bool(r.converged) and int(r.status) == Status.MAX_ITERATIONS
    assert "iteration limit" in r.message


@pytest.mark.parametrize("name", ["eps = 0", "eps = 1e-8"])
def test_without_adhesion_the_shell_stays_a_sphere(results, name):
    mesh, r, _, _ = _case(results, name)
    assert bool(r.converged)
    x = np.asarray(r.positions)
    assert float(a.observables.asphericity(x)) < 1e-12
    # Every bead within 0.5% of R from the centre: the free discrete shell is
    # slightly faceted (bending pulls its 12 five-fold beads in by 0.4% of R),
    # adhesion adds nothing to that.
    radii = np.linalg.norm(x - x.mean(axis=0), axis=1)
    np.testing.assert_allclose(radii, 0.75, rtol=5e-3)
    assert float(r.E_s) < 1e-2 * float(r.E_b)
    if name == "eps = 1e-8":
        _, r0, _, _ = _case(results, "eps = 0")
        assert abs(float(r.E_tot) - float(r0.E_tot)) < 1e-5  # continuous as eps -> 0


def test_strong_adhesion_cannot_beat_the_well_depth(results):
    mesh, r, _, _ = _case(results, "strong adhesion eps = 1e3, C_s = 10, C_b = 0.1")
    # Each bead gains at most eps: W >= -N eps whatever the shape.
    assert float(r.W) >= -mesh.n_beads * 1e3 * (1 + 1e-12)
    # A shell this soft is pressed flat onto the substrate (H/R near 2: both
    # layers in the well, passing through each other, which the paper's scene
    # does not forbid); whether or not it converges, it says which.
    assert float(a.observables.indentation(r.positions, 0.75, mesh.rest_height)) > 1.5


def test_close_start_relaxes_away_from_the_wall(results):
    mesh, r, steps, _ = _case(results, "start with lowest bead at z = 0.3")
    # The start is deep in the repulsive core (W'(0.3) ~ 1e8 eps/sigma); the
    # first accepted steps must stay above the substrate and lower E.
    assert steps[0][0] and steps[0][2] < steps[0][4]
    assert float(np.min(np.asarray(r.positions)[:, 2])) > 0.9


def _degenerate_starts(mesh):
    """x0 with one face collapsed: exactly collinear corners (zero area, edges
    of non-zero length), and two coincident corners (zero area and a
    zero-length spring)."""
    f = np.asarray(mesh.faces)[0]
    collinear = a.initial_positions(mesh)
    c = np.round(collinear[f[0]] * 1024) / 1024  # dyadic: the cross product is exactly 0
    collinear[f[0]], collinear[f[1]], collinear[f[2]] = c, c + [0, 0, 1 / 128], c + [0, 0, 1 / 64]
    coincident = a.initial_positions(mesh)
    coincident[f[1]] = coincident[f[0]]
    return f, {"collinear": collinear, "coincident": coincident}


@pytest.mark.parametrize("kind", ["collinear", "coincident"])
def test_degenerate_triangle_energy_and_gradient(kind):
    mesh = _mesh(5)
    f, starts = _degenerate_starts(mesh)
    x = starts[kind]
    assert float(a.geometry.face_areas(jnp.asarray(x), mesh.faces)[0]) == 0.0
    p = a.Params.create(100.0, 1.0)
    e, g = _value_and_grad(mesh)(jnp.asarray(x), p)
    g_auto = jax.jit(jax.grad(a.PAPER_SCENE.energy), static_argnums=2)(jnp.asarray(x), p, mesh)
    assert np.isfinite(float(e)) and np.all(np.isfinite(np.asarray(g)))
    # The reference takes the normal of a zero-area triangle to be 0, as the package.
    np.testing.assert_allclose(float(e), sum(ref.energies(x, mesh, 100.0, 1.0).values()),
                               rtol=1e-12)
    # Hand-written and autodiff gradients agree here too (before the fix,
    # autodiff differentiated v / 1 at the zero cross product).
    np.testing.assert_allclose(np.asarray(g), np.asarray(g_auto), rtol=1e-10, atol=1e-9)
    # The energy is smooth in every bead not of the collapsed face: central
    # differences there.
    rng = np.random.default_rng(5)
    others = np.setdiff1d(np.arange(mesh.n_beads), f)
    energy = jax.jit(lambda y: a.PAPER_SCENE.energy(y, p, mesh))
    h = 1e-6
    for i in rng.choice(others, 4, replace=False):
        for k in range(3):
            step = np.zeros_like(x)
            step[i, k] = h
            fd = (float(energy(jnp.asarray(x + step))) - float(energy(jnp.asarray(x - step)))) / (2 * h)
            np.testing.assert_allclose(float(g[i, k]), fd, rtol=1e-5, atol=1e-5)
    # Hessian-vector products (implicit differentiation, stability) are finite.
    hvp = jax.jit(lambda y, v: jax.jvp(lambda z: a.PAPER_SCENE.value_and_grad(z, p, mesh)[1],
                                       (y,), (v,))[1])(jnp.asarray(x),
                                                       jnp.asarray(rng.standard_normal(x.shape)))
    assert np.all(np.isfinite(np.asarray(hvp)))


@pytest.mark.parametrize("kind", ["collinear", "coincident"])
def test_relax_from_a_degenerate_triangle(kind):
    mesh = _mesh(5)
    _, starts = _degenerate_starts(mesh)
    r, steps = traced_relax(a.Params.create(100.0, 1.0), mesh, starts[kind])
    assert_trajectory_feasible(steps, r)
    assert_honest(r, mesh, 1e-6, MAX_ITERATIONS, Status.CONVERGED)
    # The collapsed face opens up again.
    assert float(a.geometry.face_areas(jnp.asarray(r.positions), mesh.faces)[0]) > 1e-3


def test_start_that_rounds_onto_the_substrate_in_float32():
    # z = 1e-50 is > 0 in float64 (so accepted as input) but 0 in float32:
    # the solver refuses the start and says so; nothing is NaN. (The mesh and
    # settings of the float32 case, to share its compilation.)
    mesh = _mesh(16)
    x0 = a.initial_positions(mesh)
    x0[0, 2] = 1e-50
    r, steps = traced_relax(a.Params.create(100.0, 1.0), mesh, x0, "float32",
                            ITERATIONS["float32, N = 2562"])
    assert steps == []
    assert int(r.status) == Status.NONFINITE and not bool(r.converged)
    assert "not finite at the start" in r.message
    assert int(r.iterations) == 0
    assert float(r.E_tot) == np.inf and float(r.max_grad) == np.inf
    assert not any(np.isnan(float(v)) for v in r.energies.values())


def test_every_trial_step_infeasible_has_its_own_status():
    # Feasible only at the start itself: every trial point of every line
    # search is infeasible, so the solver stops and says that, not "no decrease".
    def vg(x, args):
        f = jnp.sum((x - 3.0) ** 2)
        return jnp.where(jnp.all(x == 0.0), f, jnp.inf), 2 * (x - 3.0)

    out = minimise(vg, jnp.zeros(2), config=SolverConfig(tol=1e-8, max_iterations=50))
    assert int(out.status) == Status.INFEASIBLE_STEPS == 5
    assert "every trial step" in STATUS_MESSAGES[Status.INFEASIBLE_STEPS]
    np.testing.assert_array_equal(np.asarray(out.x), 0.0)
    assert float(out.value) == 18.0


def test_status_codes_are_stable():
    assert [(s.name, int(s)) for s in Status] == [
        ("CONVERGED", 0), ("MAX_ITERATIONS", 1), ("LINESEARCH_FAILED", 2), ("NONFINITE", 3),
        ("STALLED", 4), ("INFEASIBLE_STEPS", 5), ("NEGATIVE_CURVATURE", 6),
        ("SUBSOLVE_FAILED", 7), ("WRONG_STATIONARY_POINT", 8)]
    assert set(STATUS_MESSAGES) == set(Status)
    assert all(m.startswith("not converged") for s, m in STATUS_MESSAGES.items() if s)


if __name__ == "__main__":
    # --long: also rerun every case that hit its limit with relax's default
    # 20000 iterations (minutes: N = 2562 in float32 is the slow one).
    jax.config.update("jax_enable_x64", True)
    long = "--long" in sys.argv
    # --precondition: the same cases with precondition="laplacian".
    options = dict(precondition="laplacian" if "--precondition" in sys.argv else "none")
    print("| case | N | dtype | converged | status | iterations | max abs grad E | E_tot | H/R |"
          " min z |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in CASES:
        mesh, r, _, _ = run_case(name, **options)
        x = np.asarray(r.positions)
        print(f"| {name} | {mesh.n_beads} | {CASES[name][1]} | {bool(r.converged)} | "
              f"{Status(int(r.status)).name} | {int(r.iterations)} | "
              f"{float(r.max_grad):.2e} | {float(r.E_tot):.6g} | "
              f"{float(a.observables.indentation(x, 0.75, mesh.rest_height)):.3f} | "
              f"{float(x[:, 2].min()):.4f} |", flush=True)
        if long and int(r.status) == Status.MAX_ITERATIONS:
            ITERATIONS[name] = 20000
            r = run_case(name, **options)[1]
            print(f"|   same, 20000 iterations | | | {bool(r.converged)} | "
                  f"{Status(int(r.status)).name} | {int(r.iterations)} | "
                  f"{float(r.max_grad):.2e} | {float(r.E_tot):.6g} | | |", flush=True)
