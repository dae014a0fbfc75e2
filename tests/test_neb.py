"""Climbing-image nudged elastic band (adhesive_shell/neb.py).

(a) The Mueller-Brown surface (Mueller and Brown, Theor. Chim. Acta 53, 75
(1979)), the 2D test every NEB code uses: its minima and saddles are first
found here by Newton on the exact gradient (and checked against the
published values), then the climbing image must land on the saddle.
(b) The tilted double well TOY of tests/test_arclength.py, whose barrier is
analytic. (c) The paper's scene on a small shell with two coexisting minima:
the climbing image is an equilibrium with exactly one negative Hessian
eigenvalue. Bad input: tests/test_bad_input.py.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell.neb import align_about_z, minimum_energy_path, nudged_elastic_band
from test_arclength import TOY, _roots

# ---------------------------------------------------------------- Mueller-Brown

_A = jnp.array([-200.0, -100.0, -170.0, 15.0])
_a = jnp.array([-1.0, -1.0, -6.5, 0.7])
_b = jnp.array([0.0, 0.0, 11.0, 0.6])
_c = jnp.array([-10.0, -10.0, -6.5, 0.7])
_X0 = jnp.array([1.0, 0.0, -0.5, -1.0])
_Y0 = jnp.array([0.0, 0.5, 1.5, 1.0])


def muller_brown(p):
    dx, dy = p[0] - _X0, p[1] - _Y0
    return jnp.sum(_A * jnp.exp(_a * dx * dx + _b * dx * dy + _c * dy * dy))


def mb_value_and_grad(p, args):
    return jax.value_and_grad(muller_brown)(p)


def mb_feasible_right_of(p, limit):
    return p[0] > limit


def mb_nan_value_and_grad(p, args):
    e, g = jax.value_and_grad(muller_brown)(p)
    return jnp.where(p[1] > 1.0, jnp.nan, e), g


_grad = jax.jit(jax.grad(muller_brown))
_hess = jax.jit(jax.hessian(muller_brown))


def _newton(p):
    p = jnp.asarray(p, jnp.float64)
    for _ in range(40):
        p = p - jnp.linalg.solve(_hess(p), _grad(p))
    assert float(jnp.max(jnp.abs(_grad(p)))) < 1e-10
    return np.asarray(p), float(muller_brown(p)), np.linalg.eigvalsh(np.asarray(_hess(p)))


@pytest.fixture(scope="module")
def stationary():
    """Minima A, B, C and saddles S1 (A-C), S2 (C-B) by Newton from rough guesses."""
    guesses = {"A": (-0.56, 1.44), "B": (0.62, 0.03), "C": (-0.05, 0.47),
               "S1": (-0.82, 0.62), "S2": (0.21, 0.29)}
    return {k: _newton(v) for k, v in guesses.items()}


def test_muller_brown_stationary_points(stationary):
    published = {"A": ((-0.558, 1.442), -146.70), "B": ((0.623, 0.028), -108.17),
                 "C": ((-0.050, 0.467), -80.77), "S1": ((-0.822, 0.624), -40.66),
                 "S2": ((0.212, 0.293), -72.25)}
    for k, (pos, e) in published.items():
        p, ek, w = stationary[k]
        np.testing.assert_allclose(p, pos, atol=1e-3)
        assert ek == pytest.approx(e, abs=0.01)
        assert int(np.sum(w < 0)) == (1 if k.startswith("S") else 0)


def test_climbing_image_lands_on_the_highest_saddle(stationary):
    pa, pb = stationary["A"][0], stationary["B"][0]
    band = nudged_elastic_band(mb_value_and_grad, np.linspace(pa, pb, 15), spring=10.0,
                               tol=1e-8, max_move=0.01)
    assert band.converged and band.max_force <= 1e-8 and "converged" in band.message
    ci = band.climbing
    assert 0 < ci < 14 and ci == int(np.argmax(band.energies))
    # The saddle between A and C is the higher one: the climbing image finds it.
    np.testing.assert_allclose(band.images[ci], stationary["S1"][0], atol=1e-8)
    assert band.barrier_forward == pytest.approx(stationary["S1"][1] - stationary["A"][1],
                                                 abs=1e-9)
    assert band.barrier_backward == pytest.approx(stationary["S1"][1] - stationary["B"][1],
                                                  abs=1e-9)
    # The path passes through the intermediate minimum C: reported, one interior minimum.
    assert len(band.local_minima) == 1 and "intermediate minimum" in band.message
    m = band.local_minima[0]
    assert np.linalg.norm(band.images[m] - stationary["C"][0]) < 0.15
    # Ends fixed, a monotone path length, no perpendicular force left anywhere.
    np.testing.assert_array_equal(band.images[[0, -1]], np.stack([pa, pb]))
    assert np.all(np.diff(band.path_length) > 0) and np.max(band.perpendicular) <= 1e-8


def test_second_saddle_and_climbing_off(stationary):
    pc, pb = stationary["C"][0], stationary["B"][0]
    band = nudged_elastic_band(mb_value_and_grad, np.linspace(pc, pb, 9), spring=10.0,
                               tol=1e-8, max_move=0.01)
    assert band.converged and not band.local_minima
    np.testing.assert_allclose(band.images[band.climbing], stationary["S2"][0], atol=1e-8)
    # Without the climbing image the band converges too, but its highest image
    # lies below the saddle (images sit beside it, not on it).
    plain = nudged_elastic_band(mb_value_and_grad, np.linspace(pc, pb, 9), spring=10.0,
                                tol=1e-8, max_move=0.01, climb=False)
    assert plain.converged and plain.climbing == -1
    assert plain.barrier_forward < band.barrier_forward - 1e-3
    assert band.barrier_forward == pytest.approx(stationary["S2"][1] - stationary["C"][1],
                                                 abs=1e-9)


def test_infeasible_steps_are_refused(stationary):
    # A wall at x = -0.75 cuts the band off from the saddle S1 (x = -0.822):
    # steps across it are refused, every image stays on the feasible side, and
    # the band cannot converge (its force at the wall does not vanish).
    pa, pb = stationary["A"][0], stationary["B"][0]
    start = np.linspace(pa, pb, 11)
    assert np.all(start[:, 0] > -0.75)
    band = nudged_elastic_band(mb_value_and_grad, start, -0.75, spring=10.0, tol=1e-8,
                               max_move=0.01, max_iterations=3000,
                               feasible=mb_feasible_right_of)
    assert band.rejected > 0 and np.all(band.images[:, 0] > -0.75)
    assert not band.converged and "max_iterations=3000" in band.message
    assert np.all(np.isfinite(band.energies)) and np.isfinite(band.max_force)


def test_non_finite_start_is_an_error(stationary):
    pa, pb = stationary["A"][0], stationary["B"][0]
    with pytest.raises(ValueError, match="not finite or not feasible"):
        nudged_elastic_band(mb_nan_value_and_grad, np.linspace(pa, pb, 7))


# ---------------------------------------------------------------- TOY scene

def test_toy_barrier_is_the_analytic_one(rng):
    mesh = a.icosphere(2, 0.75)
    n = mesh.n_beads
    cb = 1.2
    lo, mid, hi = _roots(cb)
    rest = np.asarray(mesh.rest_positions)
    at = lambda z: rest + np.array([0.0, 0.0, z - rest[:, 2].mean()])  # noqa: E731
    f = lambda z: n * (z ** 4 / 4 - z ** 2 / 2 + (cb - 1) * z)  # noqa: E731
    # Start through a deformed midpoint, so the band has to relax onto the MEP.
    # (With 0.05 sigma instead of 0.02 the band relaxes onto another index-1
    # saddle of this scene, 0.028 higher, with a deformed shape: E_s + anchor
    # stored; the rigid path is the MEP of the valley the band starts in here.)
    via = at(0.5 * (lo + hi)) + 0.02 * rng.standard_normal(rest.shape)
    p = a.Params.create(C_s=10.0, C_b=cb)
    band = minimum_energy_path(p, mesh, at(hi), at(lo), via=via, n_images=9, scene=TOY,
                               tol=1e-8, end_tol=1e-8)
    assert band.converged, band.message
    assert band.barrier_forward == pytest.approx(f(mid) - f(hi), rel=1e-9)
    assert band.barrier_backward == pytest.approx(f(mid) - f(lo), rel=1e-9)
    x = band.images[band.climbing]
    # Each bead's z-gradient is f'(zbar), below tol = 1e-8: zbar is within
    # tol / |f''(mid)| (1.2e-8 here) of the middle root.
    assert x[:, 2].mean() == pytest.approx(mid, abs=1e-8 / abs(3 * mid ** 2 - 1) * 1.01)
    # The rest shape, up to the zero modes (the band is free to turn about z).
    np.testing.assert_allclose(align_about_z(x, at(mid)), at(mid), atol=1e-7)
    assert np.all(band.end_max_grad <= 1e-8) and "ends are equilibria" in band.message


def test_band_continued_through_previous_images(rng):
    """``via`` as (K, N, 3): a band started through the interior images of a
    converged band at nearby constants lands on the same barrier, sooner."""
    mesh = a.icosphere(2, 0.75)
    n = mesh.n_beads
    rest = np.asarray(mesh.rest_positions)
    at = lambda z: rest + np.array([0.0, 0.0, z - rest[:, 2].mean()])  # noqa: E731
    f = lambda z, cb: n * (z ** 4 / 4 - z ** 2 / 2 + (cb - 1) * z)  # noqa: E731
    bands = {}
    for cb in (1.2, 1.25):
        lo, mid, hi = _roots(cb)
        p = a.Params.create(C_s=10.0, C_b=cb)
        via = (at(0.5 * (lo + hi)) + 0.02 * rng.standard_normal(rest.shape) if cb == 1.2
               else bands[1.2].images[1:-1])
        bands[cb] = minimum_energy_path(p, mesh, at(hi), at(lo), via=via, n_images=9,
                                        scene=TOY, tol=1e-8, end_tol=1e-8)
        assert bands[cb].converged, bands[cb].message
        assert bands[cb].barrier_forward == pytest.approx(f(mid, cb) - f(hi, cb), rel=1e-9)
    assert bands[1.25].iterations < bands[1.2].iterations
    with pytest.raises(ValueError, match=r"via must have shape"):
        minimum_energy_path(p, mesh, at(hi), at(lo), via=np.stack([rest[:-1]] * 2),
                            scene=TOY)


def test_ends_must_be_equilibria():
    mesh = a.icosphere(2, 0.75)
    rest = np.asarray(mesh.rest_positions)
    lo, _, hi = _roots(1.2)
    at = lambda z: rest + np.array([0.0, 0.0, z - rest[:, 2].mean()])  # noqa: E731
    with pytest.raises(ValueError, match=r"x_b is not an equilibrium"):
        minimum_energy_path(a.Params.create(C_s=10.0, C_b=1.2), mesh, at(hi), at(lo + 0.1),
                            scene=TOY, n_images=5)


def test_align_about_z_undoes_a_rigid_motion(rng):
    x = rng.standard_normal((30, 3))
    t = 0.7
    rot = np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])
    moved = x @ rot.T + np.array([0.3, -1.2, 0.0])
    np.testing.assert_allclose(align_about_z(moved, x), x, atol=1e-12)


# ---------------------------------------------------------------- paper scene

@pytest.fixture(scope="module")
def paper_band(small_mesh):
    # nu = 3 (92 beads) at C_s = 300 has two coexisting minima at C_b = 0.75:
    # the relaxed fresh start (shallow) and the one continued from C_b = 0.6 (deep).
    p = a.Params.create(300.0, 0.75)
    ra = a.relax(p, small_mesh, tol=1e-9, max_iterations=50000)
    deep = a.relax(a.Params.create(300.0, 0.6), small_mesh, tol=1e-9, max_iterations=50000)
    rb = a.relax(p, small_mesh, x0=deep.positions, tol=1e-9, max_iterations=50000)
    assert bool(ra.converged) and bool(rb.converged)
    band = minimum_energy_path(p, small_mesh, np.asarray(ra.positions), np.asarray(rb.positions),
                               n_images=9, tol=1e-6, check_saddle=True)
    return p, ra, rb, band


def test_paper_scene_transition_state_is_a_first_order_saddle(small_mesh, paper_band):
    p, ra, rb, band = paper_band
    xa, xb = np.asarray(ra.positions), np.asarray(rb.positions)
    hr = [a.observables.indentation(x, small_mesh.radius, small_mesh.rest_height) for x in (xa, xb)]
    assert float(hr[1]) - float(hr[0]) > 0.03  # two different shapes
    assert band.converged, band.message
    assert np.all(band.images[:, :, 2] > 0)
    x = band.images[band.climbing]
    grad = np.asarray(a.PAPER_SCENE.value_and_grad(jnp.asarray(x), p, small_mesh)[1])
    assert np.max(np.abs(grad)) <= 1e-6  # an equilibrium
    w = band.saddle_eigenvalues
    assert w[0] < 0 < w[1] and "first-order saddle" in band.message
    # The barrier exceeds both ends' energies, and the ends are the minima given.
    assert band.barrier_forward > 0 and band.barrier_backward > 0
    assert band.energies[0] == pytest.approx(float(ra.E_tot), abs=1e-9)
    # FIRE along the preconditioned force: the same saddle.
    pre = minimum_energy_path(p, small_mesh, xa, xb, n_images=9, tol=1e-6,
                              precondition="laplacian")
    assert pre.converged, pre.message
    assert pre.barrier_forward == pytest.approx(band.barrier_forward, abs=1e-8)
    xp = align_about_z(pre.images[pre.climbing], x)
    assert np.max(np.abs(xp - x)) < 1e-4
    with pytest.raises(ValueError, match="precondition"):
        minimum_energy_path(p, small_mesh, xa, xb, precondition="exact")


def test_relax_to_minimum_leaves_the_transition_state_for_the_lower_minimum(small_mesh,
                                                                             paper_band):
    # Started on the index-1 saddle, relax alone stays there (it is an
    # equilibrium to its tol 1e-6; at 1e-9 it drifts off by itself); relax_to_minimum pushes off along the negative mode both
    # ways, and the two sides are the band's two ends: it keeps the lower.
    p, ra, rb, band = paper_band
    ts = band.images[band.climbing]
    stuck = a.relax(p, small_mesh, x0=ts, tol=1e-6, max_iterations=50000)
    assert bool(stuck.converged) and float(stuck.E_tot) > max(float(ra.E_tot), float(rb.E_tot))
    m = a.relax_to_minimum(p, small_mesh, x0=ts, tol=1e-6, max_iterations=50000)
    assert m.minimum and m.index == 0 and m.pushes == 1, m.message
    assert m.eigenvalues[0] > 0
    low = min((ra, rb), key=lambda r: float(r.E_tot))
    assert float(m.relaxation.E_tot) == pytest.approx(float(low.E_tot), abs=1e-8)
    y = np.asarray(low.positions)
    assert np.max(np.abs(align_about_z(np.asarray(m.relaxation.positions), y) - y)) < 1e-4
    # A minimum is returned as it is, with no push.
    same = a.relax_to_minimum(p, small_mesh, x0=np.asarray(ra.positions), tol=1e-9)
    assert same.minimum and same.pushes == 0
    assert float(same.relaxation.E_tot) == pytest.approx(float(ra.E_tot), abs=1e-10)
    # No pushes allowed: the saddle is reported as one, not as a minimum.
    kept = a.relax_to_minimum(p, small_mesh, x0=ts, tol=1e-6, max_pushes=0)
    assert not kept.minimum and kept.index >= 1 and "saddle" in kept.message
    for bad in (dict(push=0.0), dict(push=float("nan")), dict(max_pushes=-1),
                dict(negative=-1.0)):
        name = next(iter(bad))
        with pytest.raises(ValueError, match=name):
            a.relax_to_minimum(p, small_mesh, x0=ts, **bad)


def test_match_labels_undoes_a_relabelling_mirror_and_rotation(rng):
    from adhesive_shell.mesh import symmetries
    from adhesive_shell.neb import match_labels
    mesh = a.icosphere(2, 0.75)
    x = np.asarray(mesh.rest_positions) + rng.normal(0.0, 0.03, (mesh.n_beads, 3))
    x[:, 2] += 1.1
    t = 0.4
    rot = np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])
    for mirror in (1.0, -1.0):
        moved = (x[symmetries(mesh)[17]] * np.array([mirror, 1.0, 1.0])) @ rot.T + [0.2, -0.4, 0]
        assert np.sqrt(np.mean(np.sum((align_about_z(moved, x) - x) ** 2, axis=1))) > 0.1
        np.testing.assert_allclose(match_labels(moved, x, mesh), x, atol=1e-10)
    # Without the mirror, a mirrored copy is not undone.
    mirrored = x * np.array([-1.0, 1.0, 1.0])
    assert np.max(np.abs(match_labels(mirrored, x, mesh, mirror=False) - x)) > 1e-3
