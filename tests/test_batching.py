"""The compacted batch (adhesive_shell.batching) and the segmented solver it
runs: the same iterates as one uninterrupted run, each member's result that
of its own relaxation, in the order given, with the slots accounted for."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell.batching import ladder, relax_compacted
from adhesive_shell.energy import PAPER_SCENE
from adhesive_shell.optim import SolverConfig, Status, minimise, minimise_segment, minimise_start
from adhesive_shell.solve import initial_positions, relax_batch, solver_config

MESH = a.icosphere(2, 0.75)
CS = np.array([100.0, 100.0, 300.0, 300.0, 300.0, 900.0, 900.0, 50.0, 500.0, 200.0, 700.0])
CB = np.array([2.0, 9.0, 3.0, 5.0, 12.0, 2.0, 6.0, 1.0, 4.0, 7.0, 10.0])


def _grid():
    n = len(CS)
    p = a.Params(C_s=CS, C_b=CB, eps=np.ones(n), sigma=np.ones(n))
    x0 = np.broadcast_to(initial_positions(MESH, 0, 1e-3, 1.0), (n, MESH.n_beads, 3))
    return p, jnp.asarray(x0)


def test_segments_give_the_iterates_of_one_run():
    """minimise_start + minimise_segment of 7 iterations at a time ends where
    minimise does, bit for bit, with the same counts (Rosenbrock in 6-d)."""
    def rosenbrock(x, c):
        return jnp.sum(c * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2)

    fn = jax.value_and_grad(rosenbrock)
    x0 = jnp.array([-1.2, 1.0, -0.5, 0.3, 2.0, -1.0])
    for solver in ("lbfgs", "cg"):
        cfg = SolverConfig(solver=solver, tol=1e-10, max_iterations=5000, precondition="none")
        whole = jax.jit(lambda x: minimise(fn, x, 100.0, config=cfg))(x0)
        segment = jax.jit(lambda s: minimise_segment(fn, s, 100.0, config=cfg, iterations=7))
        state, k = minimise_start(fn, x0, 100.0, config=cfg), 0
        while True:
            state, out = segment(state)
            k += 1
            assert int(out.iterations) <= 7 * k
            if int(out.status) >= 0:
                break
        assert int(out.status) == int(whole.status) == int(Status.CONVERGED)
        assert int(out.iterations) == int(whole.iterations) and k > 3
        assert int(out.n_evals) == int(whole.n_evals)
        np.testing.assert_array_equal(np.asarray(out.x), np.asarray(whole.x))


def test_ladder():
    assert ladder(16) == (16, 8, 4, 2, 1)
    assert ladder(12) == (12, 8, 4, 2, 1)
    assert ladder(1) == (1,)


@pytest.mark.parametrize("slots, segment", [(2, 8)])
def test_each_member_is_its_own_relaxation(slots, segment):
    """11 shells of different cost through 2 slots (refilled 9 times, then
    packed down the ladder to 1; more slots than shells: test_sweep's batched
    grid): every result is
    the single relaxation of its start (E_tot to 1e-10, the same shape to
    1e-6 sigma; the iteration counts of the slow ones differ, vmap changing
    the last bits), in the order given; the work counted is exactly the
    members' iterations."""
    p, x0 = _grid()
    cfg = solver_config(np.dtype("float64"), "lbfgs", None, 20000)
    r, stats = relax_compacted(p, x0, MESH, PAPER_SCENE, cfg, slots=slots, segment=segment)
    single = [a.relax(a.Params.create(c, b), MESH, x0=np.asarray(x0[0])) for c, b in zip(CS, CB)]
    assert np.asarray(r.converged).all()
    np.testing.assert_allclose(np.asarray(r.E_tot), [float(s.E_tot) for s in single],
                               rtol=0, atol=1e-10)
    np.testing.assert_array_equal(np.asarray(r.params.C_s), CS)
    d = a.observables.shape_distance(np.asarray(r.positions),
                                     np.stack([np.asarray(s.positions) for s in single]))
    assert float(np.max(d)) < 1e-6
    assert stats.work == int(np.asarray(r.iterations).sum())
    assert stats.work <= stats.capacity
    assert all(s in ladder(slots) or s >= len(CS) for s in stats.sizes)
    assert list(stats.sizes) == sorted(stats.sizes, reverse=True)
    if slots < len(CS):
        assert stats.sizes[0] == slots and stats.sizes[-1] == 1


def test_a_member_that_does_not_converge_says_so():
    """An iteration limit below what the shells need: every member stops with
    MAX_ITERATIONS after exactly that many, as relax_batch reports it."""
    p, x0 = _grid()
    cfg = solver_config(np.dtype("float64"), "lbfgs", None, 12)
    r, stats = relax_compacted(p, x0, MESH, PAPER_SCENE, cfg, slots=2, segment=5)
    ref = relax_batch(p, x0, MESH, PAPER_SCENE, cfg)
    np.testing.assert_array_equal(np.asarray(r.status), np.asarray(ref.status))
    assert (np.asarray(r.status) == int(Status.MAX_ITERATIONS)).all()
    assert (np.asarray(r.iterations) == 12).all() and not np.asarray(r.converged).any()


def test_bad_input():
    p, x0 = _grid()
    cfg = solver_config(np.dtype("float64"), "lbfgs", None, 100)
    with pytest.raises(ValueError, match="slots"):
        relax_compacted(p, x0, MESH, PAPER_SCENE, cfg, slots=0)
    with pytest.raises(ValueError, match="segment"):
        relax_compacted(p, x0, MESH, PAPER_SCENE, cfg, segment=0)
