"""The sweeps' minimum check (stability.check_minima, verify_batch) and the
sweeps built on it: against the dense Hessian, on a scene with an exactly
known pitchfork, and through phase_diagrams."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_arclength import PITCHFORK, TOY

import adhesive_shell as a
from adhesive_shell.implicit import zero_modes
from adhesive_shell.stability import MinimumCheck, check_minima, random_start
from adhesive_shell.transition import coexistence_windows


def _dense_spectrum(mesh, p, x, scene=a.PAPER_SCENE):
    """Eigenvalues of the dense Hessian on the complement of the zero modes."""
    n = x.size
    H = jax.hessian(lambda y: scene.energy(y.reshape(x.shape), p, mesh))(
        jnp.asarray(x).reshape(-1))
    Q = np.asarray(zero_modes(jnp.asarray(x))).reshape(3, n)
    _, _, vt = np.linalg.svd(Q, full_matrices=True)
    comp = vt[3:].T
    return np.linalg.eigvalsh(comp.T @ np.asarray(H) @ comp)


@pytest.fixture(scope="module")
def states():
    """A relaxed minimum at (150, 9) on icosphere(2) and the same shape shrunk
    by 10% (compressed springs: a saddle)."""
    mesh = a.icosphere(2, 0.75)
    p = a.Params.create(150.0, 9.0)
    x = np.asarray(a.relax(p, mesh, tol=1e-10).positions)
    centre = x.mean(axis=0)
    shrunk = centre + 0.9 * (x - centre)
    shrunk[:, 2] += 1.0 - shrunk[:, 2].min()
    return mesh, p, np.stack([x, shrunk])


def test_check_agrees_with_the_dense_hessian(states):
    mesh, p, X = states
    params = a.Params(*(jnp.full(2, v) for v in (150.0, 9.0, 1.0, 1.0)))
    start = random_start(jax.random.PRNGKey(3), 2, mesh, 4)
    # Run to the cap (no early stop on the sign).
    full = check_minima(params, X, start, mesh, check=MinimumCheck(decide=False),
                        iterations=[400, 400])
    quick = check_minima(params, X, start, mesh, iterations=[400, 400])
    for i in range(2):
        dense = _dense_spectrum(mesh, p, X[i])
        theta = np.asarray(full.eigenvalues[i])
        res = np.asarray(full.residuals[i])
        # Ritz values bound the eigenvalues from above and converge to them.
        assert np.all(theta >= dense[:4] - 1e-6)   # round-off: |H| ~ 1e4 here
        np.testing.assert_allclose(theta[:3], dense[:3], rtol=1e-6, atol=1e-6)
        assert res[0] < 1e-4
        # The Kato-Temple bound is a lower bound of the lowest eigenvalue.
        assert float(full.lower_bound[i]) <= dense[0] + 1e-10
        assert float(quick.lower_bound[i]) <= dense[0] + 1e-10
        assert bool(quick.decided[i])
        assert np.sign(float(quick.eigenvalues[i][0])) == np.sign(dense[0])
    assert _dense_spectrum(mesh, p, X[0])[0] > 0 > _dense_spectrum(mesh, p, X[1])[0]
    # Deciding the sign took fewer iterations than converging.
    assert np.all(np.asarray(quick.iterations) <= np.asarray(full.iterations))


def test_eigenvectors_are_orthogonal_to_the_zero_modes(states):
    mesh, p, X = states
    params = a.Params(*(jnp.full(1, v) for v in (150.0, 9.0, 1.0, 1.0)))
    out = check_minima(params, X[:1], random_start(jax.random.PRNGKey(0), 1, mesh, 4), mesh,
                       iterations=[100])
    v = np.asarray(out.eigenvectors[0]).reshape(4, -1)
    modes = np.asarray(zero_modes(jnp.asarray(X[0]))).reshape(3, -1)
    assert np.abs(v @ modes.T).max() < 1e-10
    np.testing.assert_allclose(v @ v.T, np.eye(4), atol=1e-10)


def _pitchfork_start(mesh):
    """The rest shape with mean height exactly 1: an equilibrium at every C_b
    (a saddle below C_b = 1, where the minima are zbar = 1 -+ sqrt(1 - C_b))."""
    rest = np.asarray(mesh.rest_positions, dtype=np.float64)
    return rest + np.array([0.0, 0.0, 1.0 - rest[:, 2].mean()])


def test_a_saddle_fed_into_a_sweep_comes_out_a_minimum_and_a_minimum_is_left_alone():
    mesh = a.icosphere(2, 0.75)
    x0 = _pitchfork_start(mesh)
    cb = [0.5, 0.75, 1.5]
    options = dict(mesh=mesh, scene=PITCHFORK, x0=x0, keep_positions=True, tol=1e-9)
    plain = a.phase_diagram([10.0], cb, "down", check_minima=False, **options)
    checked = a.phase_diagram([10.0], cb, "down", **options)
    zbar = lambda d: d.positions[0, :, :, 2].mean(axis=1)  # noqa: E731
    # Without the check the continuation stays on the symmetric saddle ...
    np.testing.assert_allclose(zbar(plain), 1.0, atol=1e-9)
    assert plain["converged"].all() and (plain["index"] == -1).all()
    # ... with it, the saddles are pushed off to the exact minima.
    assert checked["converged"].all()
    assert (checked["index"] == 0).all() and checked["checked"].all()
    assert checked["eigen_decided"].all()
    pushes = checked["pushes"][0]
    assert pushes[2] == 0 and pushes[1] >= 1
    for j, value in enumerate(cb[:2]):
        assert abs(abs(zbar(checked)[j] - 1.0) - np.sqrt(1.0 - value)) < 1e-6
    # The minimum above C_b = 1 is left alone: the same state as unchecked,
    # its lowest eigenvalue the well's curvature C_b - 1 = 0.5 (or a stiffer
    # mode of the anchor / springs below it).
    np.testing.assert_array_equal(checked.positions[0, 2], plain.positions[0, 2])
    assert 0 < checked["lowest_eigenvalue"][0, 2] <= 0.5 + 1e-6


def test_a_pitchfork_row_has_no_coexistence_of_minima():
    """Down and up on the pitchfork: both branches are minima at every C_b with
    the exact minimum energy, so the transition analysis finds no coexistence
    of different energies (the two sides are mirror images); unchecked, both
    stay on the saddle below C_b = 1, above the minima."""
    mesh = a.icosphere(2, 0.75)
    cb = np.array([0.3, 0.6, 0.9, 1.2, 1.5])
    runs = a.phase_diagrams([10.0], cb, ("down", "up"), mesh=mesh, scene=PITCHFORK,
                            x0=_pitchfork_start(mesh), tol=1e-9)
    n = mesh.n_beads
    exact = np.where(cb < 1, -n * (1 - cb) ** 2 / 4, 0.0)   # N g(z*) at the minima
    for p in ("down", "up"):
        d = runs[p]
        assert d["converged"].all() and (d["index"] == 0).all()
        np.testing.assert_allclose(d["E_tot"][0], exact, atol=1e-7)
    plain = a.phase_diagrams([10.0], cb, ("down",), mesh=mesh, scene=PITCHFORK,
                             x0=_pitchfork_start(mesh), tol=1e-9, check_minima=False)["down"]
    np.testing.assert_allclose(plain["E_tot"][0], 0.0, atol=1e-9)   # the saddle's energy
    assert np.all(exact[cb < 1] < -0.1)


def test_check_minima_bad_input():
    with pytest.raises(ValueError, match="check_minima"):
        a.phase_diagram([100.0], [5.0], "down", mesh=a.icosphere(1, 0.75), check_minima="yes")
    with pytest.raises(ValueError, match="MinimumCheck.block"):
        a.phase_diagram([100.0], [5.0], "down", mesh=a.icosphere(1, 0.75),
                        check_minima=MinimumCheck(block=1))
    with pytest.raises(ValueError, match="x0"):
        a.phase_diagram([100.0], [5.0], "down", mesh=a.icosphere(1, 0.75),
                        x0=np.zeros((3, 3)))


def test_refined_jumps_and_windows_on_an_exact_s_curve():
    """The tilted double well of test_arclength (rigid shape, mean height z
    with f'(z) = z^3 - z + C_b - 1): two minima for |C_b - 1| < 2/(3 sqrt 3),
    the down branch (z < 0) ends at the fold C_b = 1 - 2/(3 sqrt 3), the up
    branch (z > 0) at 1 + 2/(3 sqrt 3), their energies cross at C_b = 1 by
    symmetry. On a 0.1 grid with 3 bisections each fold is bracketed to
    0.0125, the window of two minima is one, and its C_b* is 1."""
    mesh = a.icosphere(1, 0.75)
    rest = np.asarray(mesh.rest_positions, dtype=np.float64)
    x0 = rest + np.array([0.0, 0.0, -1.2 - rest[:, 2].mean()])
    cb = np.round(np.arange(0.2, 1.81, 0.1), 6)
    fold = 2 / (3 * np.sqrt(3))
    runs = a.phase_diagrams([10.0], cb, ("down", "up"), mesh=mesh, scene=TOY, x0=x0, tol=1e-9,
                            refine=3, keep_positions=True)
    down, up = runs["down"], runs["up"]
    assert down["converged"].all() and up["converged"].all()
    assert (down["index"] == 0).all() and (up["index"] == 0).all()
    brackets = {}
    for name, d in (("down", down), ("up", up)):
        j = np.flatnonzero(np.isfinite(d["jump_from"][0]))
        assert len(j) == 1, (name, d["jump_from"][0])
        brackets[name] = sorted((d["jump_from"][0, j[0]], d["jump_to"][0, j[0]]))
    for name, end in (("down", 1 - fold), ("up", 1 + fold)):
        lo, hi = brackets[name]
        assert lo <= end <= hi and hi - lo <= 0.1 / 8 + 1e-9, (name, brackets[name], end)
    row = {p: {k: v[0] for k, v in d.data.items()} for p, d in (("down", down), ("up", up))}
    row["up"]["distance_to_down"] = np.asarray(
        a.observables.shape_distance(down.positions[0], up.positions[0]))
    windows = coexistence_windows(cb, row["down"], row["up"])
    assert len(windows) == 1
    w = windows[0]
    assert w["refined"] == (True, True)
    assert w["bracket"][0][0] <= 1 - fold <= w["bracket"][0][1]
    assert w["bracket"][1][0] <= 1 + fold <= w["bracket"][1][1]
    assert abs(w["cb_star"] - 1.0) < 1e-6


def test_a_crossing_between_grid_points_is_found_beyond_the_window():
    """The same S-curve on a grid whose window of two minima holds C_b = 0.7
    and 0.9 only, both below the crossing at C_b = 1 (the next grid point,
    1.5, lies beyond the up branch's fold 1 + 2/(3 sqrt 3)): no grid point
    brackets C_b*, so the row's search continues both minima beyond 0.9
    (sweep._refine_crossings) and finds C_b* = 1 inside a bracket of
    0.6 / 16."""
    from adhesive_shell.sweep import _refine_crossings

    mesh = a.icosphere(1, 0.75)
    rest = np.asarray(mesh.rest_positions, dtype=np.float64)
    x0 = rest + np.array([0.0, 0.0, -1.2 - rest[:, 2].mean()])
    cb = np.array([0.2, 0.5, 0.7, 0.9, 1.5, 1.8])
    runs = a.phase_diagrams([10.0], cb, ("down", "up"), mesh=mesh, scene=TOY, x0=x0, tol=1e-9,
                            refine=2, keep_positions=True, progress=False)
    down, up = runs["down"], runs["up"]
    row = {p: {k: v[0] for k, v in d.data.items()} for p, d in (("down", down), ("up", up))}
    row["up"]["distance_to_down"] = np.asarray(
        a.observables.shape_distance(down.positions[0], up.positions[0]))
    windows = coexistence_windows(cb, row["down"], row["up"])
    assert [w["C_b"] for w in windows] == [(0.7, 0.9)] and windows[0]["cb_star"] is None
    transitions = [dict(coexistence=None, cb_star=None, windows=windows)]
    _refine_crossings(down, up, transitions, 4, kinds=None)
    w = transitions[0]["windows"][0]
    assert w["crossing"]["found"] and w["crossing"]["searched"] == (0.9, 1.5)
    lo, hi = w["crossing"]["bracket"]
    assert lo <= 1.0 <= hi and hi - lo <= 0.6 / 16 + 1e-12
    assert abs(w["cb_star"] - 1.0) < 1e-3
    # Not a ring formation: the row's own transition is left alone.
    assert transitions[0]["cb_star"] is None
    # By default only the phase diagram's two lines are searched, not "other".
    again = [dict(coexistence=None, cb_star=None,
                  windows=coexistence_windows(cb, row["down"], row["up"]))]
    _refine_crossings(down, up, again, 4)
    assert again[0]["windows"][0]["cb_star"] is None and "crossing" not in again[0]["windows"][0]


def test_crossing_end_follows_the_extrapolated_energy_difference():
    """sweep._crossing_end on injected rows: the end whose straight-line
    extrapolation of E_down - E_up reaches zero within the next grid step,
    None where neither end's does."""
    from adhesive_shell.sweep import _crossing_end

    cb = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    up = dict(E_tot=np.zeros(5))
    # dE falls by 1 a step: 0 is reached 0.5 beyond C_b = 3 (upper end).
    assert _crossing_end(cb, dict(E_tot=np.array([9, 2.5, 1.5, 0.5, 9.0])), up, 1, 3) == (3, 4)
    # dE rises towards the upper end: the lower end, 0.5 below C_b = 2.
    assert _crossing_end(cb, dict(E_tot=np.array([9, 0.5, 1.5, 2.5, 9.0])), up, 1, 3) == (1, 0)
    # Zero lies two steps beyond the end: no search.
    assert _crossing_end(cb, dict(E_tot=np.array([9, 4.0, 3.0, 2.0, 9.0])), up, 1, 3) is None
    # One-point window: the slope is (E_b,down - E_b,up) / C_b.
    d = dict(E_tot=np.array([0, 0, 1.0, 0, 0]), E_b=np.array([0, 0, -6.0, 0, 0]))
    assert _crossing_end(cb, d, dict(E_tot=np.zeros(5), E_b=np.zeros(5)), 2, 2) == (2, 3)


def test_up_keeps_the_continuation_it_did_not_choose():
    """sweep._buckled_envelope on two injected "up" continuations: the chosen
    state is the buckled one, the other's fields come out as other_<name>, and
    minima_found counts the distinct minima (2 where both converged and their
    shapes differ by more than SAME_SHAPE, 1 where they are the same shape or
    one did not converge)."""
    from adhesive_shell.sweep import _buckled_envelope
    from adhesive_shell.transition import SAME_SHAPE

    x = np.asarray(a.icosphere(1, 0.75).rest_positions, dtype=np.float64)
    flat = x * np.array([1.0, 1.0, 0.5])

    def obs(classes, energies, converged, shapes):
        n = len(classes)
        return dict(shape_class=np.array([classes]), E_tot=np.array([energies]),
                    converged=np.array([converged]), positions=np.stack(shapes)[None],
                    H_over_R=np.zeros((1, n)), tilt=np.zeros((1, n)), index=np.zeros((1, n), int))

    a_ = obs(["c", "b", "c"], [-5.0, -9.0, -5.0], [True, True, True], [x, x, x])
    b_ = obs(["b", "c", "c"], [-9.0, -4.0, -6.0], [True, True, False], [x, flat, flat])
    m = _buckled_envelope(a_, b_)
    assert m["shape_class"].tolist() == [["c", "c", "c"]]
    assert m["start"].tolist() == [["down", "fresh", "down"]]
    assert m["other_E_tot"].tolist() == [[-9.0, -9.0, -6.0]]
    assert m["other_shape_class"].tolist() == [["b", "b", "c"]]
    d = m["distance_to_other"][0]
    assert d[0] == 0.0 and d[1] > SAME_SHAPE and np.isnan(d[2])
    assert m["minima_found"].tolist() == [[1, 2, 1]]
