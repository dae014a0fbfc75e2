"""A batch that does not fit in memory is split, not a crash (adhesive_shell.memory,
relax's ``max_batch`` and its automatic chunks).

The chunks are observed, not inferred: ``solve.relax_batch`` is wrapped by a
spy that records the batch size of every vmapped call relax makes (the
memory estimate's own lowerings go through ``relax_batch.lower`` and are not
calls)."""

import re

import jax
import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell import memory, solve
from adhesive_shell.energy import Adhesion, Bending, Pressure, Scene, SelfAvoidance, Stretching

C_S = np.array([100.0, 150.0, 200.0, 300.0, 500.0])
C_B = np.array([2.0, 9.0, 5.0, 12.0, 3.0])


@pytest.fixture
def calls(monkeypatch):
    """The batch sizes of relax's vmapped calls, in order."""
    real = solve.relax_batch
    sizes = []

    def spy(params, x0, mesh, scene, config):
        sizes.append(int(x0.shape[0]))
        return real(params, x0, mesh, scene, config)

    spy.lower = real.lower
    monkeypatch.setattr(solve, "relax_batch", spy)
    return sizes


@pytest.fixture(scope="module")
def five():
    return a.Params.create(C_S, C_B)


@pytest.fixture(scope="module")
def unsplit(small_mesh, five):
    return a.relax(five, small_mesh)


def distances(x):
    x = np.asarray(x)
    return np.linalg.norm(x[..., :, None, :] - x[..., None, :, :], axis=-1)


def assert_same(split, whole, floating=False):
    """The split run means what one call means: the same shells, in order,
    to round-off (a vmapped batch of another size). ``floating``: a shell
    that has left the substrate can drift along its zero modes (x/y
    translation, rotation about z) by a different amount in a batch of
    another size, so its shape is compared by its bead-bead distances and
    the iterations are not compared."""
    np.testing.assert_array_equal(np.asarray(split.params.C_s), np.asarray(whole.params.C_s))
    np.testing.assert_allclose(np.asarray(split.E_tot), np.asarray(whole.E_tot), rtol=1e-10)
    if floating:
        np.testing.assert_allclose(distances(split.positions), distances(whole.positions),
                                   rtol=0, atol=1e-7)
    else:
        np.testing.assert_allclose(np.asarray(split.positions), np.asarray(whole.positions),
                                   rtol=0, atol=1e-8)
        np.testing.assert_array_equal(np.asarray(split.iterations),
                                      np.asarray(whole.iterations))
    np.testing.assert_array_equal(np.asarray(split.converged), np.asarray(whole.converged))
    for name, value in whole.energies.items():
        np.testing.assert_allclose(np.asarray(split.energies[name]), np.asarray(value),
                                   rtol=1e-9, atol=1e-9)
    assert split.positions.shape == whole.positions.shape
    assert isinstance(split.E_tot, jax.Array)


def test_max_batch_splits_in_order(small_mesh, five, unsplit, calls):
    assert np.all(np.asarray(unsplit.converged))
    # Distinct shells, distinct energies: a permutation would show.
    assert len(set(np.round(np.asarray(unsplit.E_tot), 6))) == len(C_S)
    split = a.relax(five, small_mesh, max_batch=2)
    # 5 shells in chunks of 2: the last (one shell) padded to 2, one program.
    assert calls == [2, 2, 2]
    assert_same(split, unsplit)
    # A cap at or above the batch is one call.
    del calls[:]
    whole = a.relax(five, small_mesh, max_batch=8)
    assert calls == [5]
    np.testing.assert_array_equal(np.asarray(whole.E_tot), np.asarray(unsplit.E_tot))


def test_a_batch_shape_is_kept_when_split(small_mesh, unsplit, calls):
    grid = a.Params.create(C_S[:4].reshape(2, 2), C_B[:4].reshape(2, 2))
    split = a.relax(grid, small_mesh, max_batch=3)
    assert calls == [3, 3]
    assert split.E_tot.shape == (2, 2) and split.positions.shape == (2, 2, small_mesh.n_beads, 3)
    np.testing.assert_allclose(np.asarray(split.E_tot).reshape(-1),
                               np.asarray(unsplit.E_tot)[:4], rtol=1e-10)


def test_estimate_is_a_positive_line_through_xla_plans(small_mesh):
    est = solve.memory_estimate(mesh=small_mesh)
    assert est is not None and est.per_member > 0 and est.fixed >= 0
    peaks = [est.peak(b) for b in (1, 2, 3, 16, 256, 4096)]
    assert all(p < q for p, q in zip(peaks, peaks[1:]))
    # One member holds at least its start, its result and the L-BFGS history
    # (2 m = 10 vectors of 3N floats).
    assert est.per_member > 12 * 3 * small_mesh.n_beads * 8
    # The line lies on or above both probes ...
    for b, planned in est.probes:
        assert est.peak(b) >= planned
    # ... and near XLA's own plan of a batch it did not probe.
    m = small_mesh.astype(np.float64)
    x = jax.ShapeDtypeStruct((8, small_mesh.n_beads, 3), np.float64)
    p = jax.tree_util.tree_map(lambda _: jax.ShapeDtypeStruct((8,), np.float64),
                               a.Params.create(1.0, 1.0))
    stats = solve.relax_batch.lower(p, x, m, a.PAPER_SCENE, solve.solver_config(np.float64)
                                    ).compile().memory_analysis()
    planned = (stats.argument_size_in_bytes + stats.output_size_in_bytes
               + stats.temp_size_in_bytes - stats.alias_size_in_bytes)
    assert 0.9 * planned <= est.peak(8) <= 1.3 * planned
    # Cached: the same object, no compilation.
    assert solve.memory_estimate(mesh=small_mesh) is est
    assert est.largest_batch(est.peak(4)) == 4 and est.largest_batch(est.peak(4) - 1) == 2
    assert est.largest_batch(est.peak(1) - 1) == 0


def test_little_memory_splits_automatically(small_mesh, five, unsplit, calls, monkeypatch):
    est = solve.memory_estimate(mesh=small_mesh)
    # Room (after MEMORY_FRACTION) for 2 or 3 shells, not 4: chunks of 2.
    room = (est.peak(2) + est.peak(3)) / 2 / memory.MEMORY_FRACTION
    monkeypatch.setattr(memory, "ESTIMATE_MIN_BATCH", 0)
    monkeypatch.setattr(memory, "available_bytes", lambda device=None: int(room))
    split = a.relax(five, small_mesh)
    assert calls == [2, 2, 2]
    assert_same(split, unsplit)
    # Room for all five: one call.
    del calls[:]
    room = est.peak(5) / memory.MEMORY_FRACTION + 1
    a.relax(five, small_mesh)
    assert calls == [5]
    # An explicit cap below what fits wins; one above it does not.
    del calls[:]
    room = (est.peak(2) + est.peak(3)) / 2 / memory.MEMORY_FRACTION
    a.relax(five, small_mesh, max_batch=1)
    a.relax(five, small_mesh, max_batch=4)
    assert calls == [1] * 5 + [2, 2, 2]


def test_batch_sizes_at_or_below_the_threshold_are_not_estimated(small_mesh, five, calls,
                                                                 monkeypatch):
    # No estimate below the threshold: a budget of nothing does not matter.
    monkeypatch.setattr(memory, "available_bytes", lambda device=None: 0)
    assert memory.ESTIMATE_MIN_BATCH >= len(C_S)
    a.relax(five, small_mesh)
    assert calls == [5]


def test_not_even_one_member_fits_raises_with_the_numbers(small_mesh, five, calls,
                                                          monkeypatch):
    est = solve.memory_estimate(mesh=small_mesh)
    room = int(est.peak(1) / memory.MEMORY_FRACTION) - 1
    monkeypatch.setattr(memory, "ESTIMATE_MIN_BATCH", 0)
    monkeypatch.setattr(memory, "available_bytes", lambda device=None: room)
    with pytest.raises(MemoryError) as info:
        a.relax(five, small_mesh)
    message = str(info.value)
    assert f"{est.peak(1) / 2**20:.1f} MiB" in message       # one member's estimate
    assert f"{room / 2**20:.1f} MiB is available" in message
    assert "5 shells" in message and f"{small_mesh.n_beads} beads" in message
    assert calls == []   # nothing ran


def test_chunk_size_rules():
    est = memory.MemoryEstimate(fixed=100, per_member=10)
    # Everything fits: the batch, or the cap.
    assert memory.chunk_size(1000, est, 10**9) == 1000
    assert memory.chunk_size(1000, est, 10**9, max_batch=7) == 7
    # Budget 0.5 * 2000 = 1000 bytes: 100 + 10 k <= 1000 -> k <= 90 -> 64.
    assert memory.chunk_size(1000, est, 2000) == 64
    assert memory.chunk_size(1000, est, 2000, max_batch=50) == 50
    assert memory.chunk_size(1000, est, 2000, max_batch=80) == 80   # 900 bytes fit
    assert memory.chunk_size(1000, est, 2000, max_batch=95) == 64   # 1050 do not
    # Unknown estimate or availability: only the cap.
    assert memory.chunk_size(1000, None, 2000) == 1000
    assert memory.chunk_size(1000, est, None, max_batch=3) == 3
    with pytest.raises(MemoryError, match="0.0 MiB is available"):
        memory.chunk_size(1000, est, 200)


def test_available_memory_is_positive_and_below_the_machine():
    free = memory.available_bytes()
    assert free > 0
    device = jax.local_devices()[0]
    if device.platform == "cpu":
        import os
        total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        assert free <= total


def test_rebuilding_scene_splits(small_mesh, calls):
    """Self-avoidance (neighbour lists rebuilt between rounds) in chunks: the
    same minima as one call, and its estimate counts the list. The inflated
    shell (pressure 1000) lifts off and floats along its zero modes."""
    scene = Scene((Stretching(), Bending(), Adhesion(), Pressure(), SelfAvoidance()))
    p = a.Params.create([150.0, 150.0], [9.0, 9.0], pressure=[0.0, 1000.0])
    whole = a.relax(p, small_mesh, scene=scene)
    n_whole = len(calls)
    split = a.relax(p, small_mesh, scene=scene, max_batch=1)
    # Rounds of two, then each shell's rounds alone (at least one rebuild).
    assert n_whole >= 2 and set(calls[:n_whole]) == {2}
    assert len(calls) - n_whole >= 3 and set(calls[n_whole:]) == {1}
    assert np.all(np.asarray(whole.converged))
    assert_same(split, whole, floating=True)
    est = solve.memory_estimate(p, small_mesh, scene=scene)
    assert est.per_member > solve.memory_estimate(mesh=small_mesh).per_member


@pytest.mark.parametrize("bad", [0, -3, 1.5, 2.0, True, "2"])
def test_max_batch_must_be_a_positive_integer(small_mesh, five, bad):
    events = []

    def listener(event, duration, **kwargs):
        if event.startswith("/jax/core/compile/"):
            events.append(event)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        jax.clear_caches()
        with pytest.raises(ValueError, match=re.escape(f"max_batch={bad!r}")):
            a.relax(five, small_mesh, max_batch=bad)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert not events, f"compiled before raising: {events}"
