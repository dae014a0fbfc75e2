"""The minimizer and relaxation: convergence, Figure 2 classes, vmap == loop,
honest failure, bad input before compilation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell import solve
from adhesive_shell.paper import FIGURE2_POINTS
from adhesive_shell.optim import SolverConfig, Status, minimise


@pytest.fixture(scope="module")
def paper_mesh():
    return a.icosphere(9, 0.75)


@pytest.fixture(scope="module")
def figure2_batch(paper_mesh):
    params = a.Params.create(C_s=[p[1] for p in FIGURE2_POINTS],
                             C_b=[p[2] for p in FIGURE2_POINTS])
    return a.relax(params, paper_mesh)


def _rosenbrock(x):
    f = jnp.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2)
    return f


@pytest.mark.parametrize("solver", ["lbfgs", "cg"])
def test_minimise_rosenbrock(solver):
    vg = jax.value_and_grad(lambda x, args: _rosenbrock(x))
    x0 = jnp.array([-1.2, 1.0, -0.5, 0.8, 1.5])
    out = jax.jit(lambda x: minimise(vg, x, config=SolverConfig(solver=solver, tol=1e-9,
                                                                max_step=1.0)))(x0)
    assert int(out.status) == Status.CONVERGED
    np.testing.assert_allclose(np.asarray(out.x), 1.0, atol=1e-7)
    assert float(out.max_grad) <= 1e-9
    assert int(out.n_evals) >= int(out.iterations) >= 1


@pytest.mark.parametrize("solver", ["lbfgs", "cg"])
def test_minimise_same_iterates_as_before(solver):
    """The solver with the line search's first trial step outside its loop
    (benchmarks/results/overhead.md) against the one before: the same
    iterates (to round-off, should XLA fuse the two differently) over 60
    iterations of a small shell, and the same minimum when both run to
    convergence. The solver before is the frozen copy benchmarks/optim_before.py;
    its results on these problems are stored in tests/data/optim_before_iterates.npz
    (made by tests/data/make_optim_before_iterates.py)."""
    import os

    path = os.path.join(os.path.dirname(__file__), "data", "optim_before_iterates.npz")
    with np.load(path, allow_pickle=False) as f:
        stored = dict(f)
    mesh = a.icosphere(3, 0.75)
    vg = solve._flat_value_and_grad(mesh, a.PAPER_SCENE)
    p = a.Params.create(C_s=150.0, C_b=2.0)
    x0 = jnp.asarray(solve.initial_positions(mesh, 0)).reshape(-1)
    np.testing.assert_allclose(np.asarray(x0), stored["x0"], rtol=0, atol=1e-12)
    for iterations, tol in ((60, 1e-300), (20000, 1e-8)):
        config = SolverConfig(solver=solver, tol=tol, max_iterations=iterations)
        new = jax.jit(lambda x: minimise(vg, x, p, config=config))(x0)
        old = {k: stored[f"{solver}_{iterations}_{k}"]
               for k in ("x", "value", "status", "iterations", "n_evals")}
        if iterations == 60:
            assert int(new.iterations) == int(old["iterations"]) == 60
            assert int(new.n_evals) == int(old["n_evals"])
            scale = float(np.max(np.abs(old["x"] - stored["x0"])))
            assert float(np.max(np.abs(np.asarray(new.x) - old["x"]))) <= 1e-9 * scale
        else:
            assert int(new.status) == int(old["status"]) == Status.CONVERGED
            np.testing.assert_allclose(float(new.value), float(old["value"]), rtol=1e-12)
            np.testing.assert_allclose(np.asarray(new.x), old["x"], atol=1e-6)


def test_minimise_never_accepts_infeasible_point():
    # f = (x - 3)^2 but x > 1 is "infeasible" (inf): the minimum over the
    # feasible set is at the boundary, which the solver approaches but never passes.
    def vg(x, args):
        f = jnp.sum((x - 3.0) ** 2)
        return jnp.where(jnp.all(x < 1.0), f, jnp.inf), 2 * (x - 3.0)

    out = minimise(vg, jnp.array([0.0]), config=SolverConfig(tol=1e-8, max_iterations=200))
    assert float(out.x[0]) < 1.0
    assert np.isfinite(float(out.value))
    assert int(out.status) in (Status.LINESEARCH_FAILED, Status.STALLED, Status.MAX_ITERATIONS)


def test_figure2_points_converge_and_classify(figure2_batch, paper_mesh):
    r = figure2_batch
    assert np.all(np.asarray(r.converged)), r.message
    assert np.all(np.asarray(r.max_grad) <= solve.default_tol(np.float64))
    classes = []
    for i, (label, cs, cb) in enumerate(FIGURE2_POINTS):
        obs = a.observe(r[i], paper_mesh)
        classes.append(obs["shape_class"])
        # E_tot is the sum of the terms, evaluated independently at the result.
        e = float(a.PAPER_SCENE.energy(jnp.asarray(r.positions[i]), r.params[i], paper_mesh))
        np.testing.assert_allclose(obs["E_tot"], e, rtol=1e-12)
        np.testing.assert_allclose(obs["E_tot"], obs["E_s"] + obs["E_b"] + obs["W"], rtol=1e-12)
        assert np.min(np.asarray(r.positions[i])[:, 2]) > 0
    assert classes == ["a", "b", "c", "d"]


def test_polygon_ridge_count_follows_lattice_orientation():
    # Point (d) folds into a polygon whose ridge count is picked by the lattice
    # symmetry at the contact point: 4 when started edge-down (2-fold axis).
    mesh = a.icosphere(9, 0.75, orientation="edge")
    r = a.relax(a.Params.create(100.0, 1.1), mesh)
    assert bool(r.converged)
    letter, ridges, _ = a.observables.classify(r.positions, mesh)
    assert (letter, ridges) == ("d", 4)


def test_vmap_equals_loop(figure2_batch, paper_mesh):
    batch = figure2_batch
    for i, (label, cs, cb) in enumerate(FIGURE2_POINTS):
        single = a.relax(a.Params.create(cs, cb), paper_mesh)
        assert bool(single.converged)
        obs_s = a.observe(single, paper_mesh)
        obs_b = a.observe(batch[i], paper_mesh)
        assert obs_s["shape_class"] == obs_b["shape_class"]
        if label == "(d)":
            # Buckled polygons have several minima a fraction of a percent apart;
            # last-bit differences between batched and single arithmetic can pick
            # another one (docs/guide/speed-accuracy.md).
            np.testing.assert_allclose(obs_s["E_tot"], obs_b["E_tot"], rtol=1e-2)
            continue
        np.testing.assert_allclose(obs_s["E_tot"], obs_b["E_tot"], rtol=1e-10)
        np.testing.assert_allclose(obs_s["H_over_R"], obs_b["H_over_R"], atol=1e-6)
        np.testing.assert_allclose(obs_s["Delta"], obs_b["Delta"], atol=1e-7)
        # E_tot is stationary at the minimum (second order in the position
        # error left by tol = 1e-6); its parts are first order and trade along
        # soft modes, so they agree to ~|grad E| / lambda_min, not to round-off.
        for k in ("E_s", "E_b", "W"):
            np.testing.assert_allclose(obs_s[k], obs_b[k], rtol=1e-5)


def test_a_batch_of_one_is_relaxed_directly_with_the_same_iterates():
    """relax_batch on one shell skips jax.vmap (faster on a CPU); the iterates
    are those of the vmapped program, so the result is the same to round-off."""
    mesh = a.icosphere(5, 0.75).astype(jnp.float64)
    config = solve.solver_config(np.float64, tol=1e-8)
    p = a.Params.create(jnp.array([150.0]), jnp.array([2.0])).astype(jnp.float64)
    x0 = jnp.asarray(solve.initial_positions(mesh))[None]
    direct = solve.relax_batch(p, x0, mesh, a.PAPER_SCENE, config)
    vmapped = solve.relax_batch(p, x0, mesh, a.PAPER_SCENE, config, vmapped=True)
    assert direct.E_tot.shape == vmapped.E_tot.shape == (1,)
    assert bool(direct.converged[0]) and bool(vmapped.converged[0])
    assert int(direct.iterations[0]) == int(vmapped.iterations[0]) > 100
    np.testing.assert_allclose(np.asarray(direct.positions), np.asarray(vmapped.positions),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(float(direct.E_tot[0]), float(vmapped.E_tot[0]), rtol=1e-13)


def test_batch_shape_is_preserved(paper_mesh):
    p = a.Params.create(C_s=[[150.0, 150.0], [300.0, 300.0]], C_b=[[9.0, 12.0], [9.0, 12.0]])
    r = a.relax(p, a.icosphere(2, 0.75), max_iterations=50)
    assert r.positions.shape == (2, 2, 42, 3)
    assert r.E_tot.shape == (2, 2) and r.converged.shape == (2, 2)
    assert r.E_s.shape == (2, 2) and r.params.C_s.shape == (2, 2)


def test_not_converged_is_flagged(paper_mesh):
    r = a.relax(a.Params.create(150.0, 9.0), paper_mesh, max_iterations=5)
    assert not bool(r.converged)
    assert int(r.status) == Status.MAX_ITERATIONS
    assert int(r.iterations) == 5
    assert "iteration limit" in r.message
    assert float(r.max_grad) > solve.default_tol(np.float64)
    assert np.all(np.isfinite(np.asarray(r.positions)))


def test_float32_runs_and_reports(paper_mesh):
    r = a.relax(a.Params.create(150.0, 9.0), paper_mesh, dtype="float32")
    assert r.positions.dtype == np.float32
    assert np.all(np.isfinite(np.asarray(r.positions)))
    # Converges at float32's default tol 1e-2 (322 iterations; the run reaches
    # 5e-3 when asked, so the default is above the round-off floor here).
    assert bool(r.converged) and float(r.max_grad) <= solve.default_tol(np.float32)
    ref = a.relax(a.Params.create(150.0, 9.0), paper_mesh)
    np.testing.assert_allclose(float(r.E_tot), float(ref.E_tot), rtol=1e-4)


def test_start_is_seeded_and_sits_in_the_well(paper_mesh):
    x0 = a.initial_positions(paper_mesh, seed=3)
    np.testing.assert_array_equal(x0, a.initial_positions(paper_mesh, seed=3))
    assert not np.array_equal(x0, a.initial_positions(paper_mesh, seed=4))
    np.testing.assert_allclose(x0[:, 2].min(), a.energy.WELL_HEIGHT, rtol=1e-14)
    dev = x0 - x0.mean(axis=0) - np.asarray(paper_mesh.rest_positions)
    assert 0 < np.std(dev) < 3 * solve.DEFAULT_PERTURBATION


def test_strong_adhesion_stays_above_substrate(paper_mesh):
    r = a.relax(a.Params.create(100.0, 1.0, eps=20.0), paper_mesh, max_iterations=3000)
    x = np.asarray(r.positions)
    assert np.all(np.isfinite(x)) and x[:, 2].min() > 0
    assert np.isfinite(float(r.E_tot))
    assert bool(r.converged) == (float(r.max_grad) <= 1e-6)


@pytest.mark.parametrize("kwargs, match", [
    (dict(solver="newton"), "solver"),
    (dict(tol=-1.0), "tol"),
    (dict(tol=float("nan")), "tol"),
    (dict(max_iterations=0), "max_iterations"),
    (dict(dtype="int32"), "dtype"),
    (dict(seed=-2), "seed"),
    (dict(x0=np.zeros((10, 3)) + 1), "shape"),
    (dict(x0=np.full((812, 3), np.nan)), "non-finite"),
    (dict(x0=np.zeros((812, 3))), "substrate"),
])
def test_bad_input_raises_before_compiling(paper_mesh, kwargs, match):
    before = solve.relax_batch._cache_size()
    with pytest.raises(ValueError, match=match):
        a.relax(a.Params.create(150.0, 9.0), paper_mesh, **kwargs)
    assert solve.relax_batch._cache_size() == before


def test_bad_params_object():
    with pytest.raises(ValueError, match="Params"):
        a.relax({"C_s": 1.0, "C_b": 1.0})
    with pytest.raises(ValueError, match="C_b"):
        a.relax(a.Params(C_s=np.asarray(1.0), C_b=np.asarray(-3.0), eps=np.asarray(1.0),
                         sigma=np.asarray(1.0)))


def test_float32_default_warns_once_without_x64():
    # A fresh process: JAX's default (x64 off), as a Python user gets it.
    import os
    import subprocess
    import sys

    code = ("import warnings; warnings.simplefilter('always')\n"
            "from adhesive_shell.solve import resolve_dtype\n"
            "print(resolve_dtype(), resolve_dtype(), resolve_dtype('float32'))\n")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=root, JAX_ENABLE_X64="0"), timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["float32", "float32", "float32"]
    assert proc.stderr.count("UserWarning") == 1, proc.stderr
    assert "jax.config.update('jax_enable_x64', True)" in proc.stderr
