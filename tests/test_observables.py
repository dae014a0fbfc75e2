"""Observables: inertia tensor, asphericity, indentation, contact, thickness."""

import jax.numpy as jnp
import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell import observables as obs


def test_inertia_tensor_equals_pair_formula(rng):
    x = rng.normal(size=(57, 3)) * [1.0, 2.0, 0.5]
    n = len(x)
    diff = x[:, None, :] - x[None, :, :]
    pair = np.einsum("ijp,ijq->pq", diff, diff) / (2 * n ** 2)  # eq. (4) as written
    np.testing.assert_allclose(np.asarray(obs.inertia_tensor(jnp.asarray(x))), pair, rtol=1e-12)


def _delta_reference(lam):
    l1, l2, l3 = np.sort(lam)
    return (l1 ** 2 + l2 ** 2 + l3 ** 2 - l1 * l2 - l2 * l3 - l3 * l1) / (l1 + l2 + l3) ** 2


def test_asphericity_limits(rng):
    rod = np.zeros((101, 3))
    rod[:, 2] = np.linspace(-1, 1, 101)
    np.testing.assert_allclose(float(obs.asphericity(rod)), 1.0, rtol=1e-12)
    t = rng.uniform(0, 2 * np.pi, 4000)
    ring = np.stack([np.cos(t), np.sin(t), np.zeros_like(t)], axis=1)
    lam = np.linalg.eigvalsh(np.cov(ring.T, bias=True))
    np.testing.assert_allclose(float(obs.asphericity(ring)), _delta_reference(lam), rtol=1e-10)
    assert abs(float(obs.asphericity(ring)) - 0.25) < 0.01  # a flat isotropic disc: 1/4


@pytest.mark.parametrize("nu", [2, 5, 9])
def test_sphere_is_isotropic_and_not_indented(nu):
    mesh = a.icosphere(nu, 0.75)
    x = np.asarray(mesh.rest_positions) + [0.3, -0.2, 2.0]
    assert float(obs.asphericity(x)) < 1e-20
    assert abs(float(obs.indentation(x, 0.75, mesh.rest_height))) < 1e-12
    if nu % 3 == 0:  # beads at both poles: the height is exactly 2R
        assert abs(float(obs.indentation(x, 0.75))) < 1e-12
    letter, ridges, _ = obs.classify(x, mesh)
    assert (letter, ridges) == ("a", 0)


def test_indentation_of_a_squashed_sphere(mesh):
    x = np.asarray(mesh.rest_positions).copy()
    x[:, 2] *= 0.8  # height 1.2 instead of 1.5: H = 0.3, H/R = 0.4
    np.testing.assert_allclose(float(obs.indentation(x, 0.75)), 0.4, rtol=1e-12)


def test_contact_of_a_flattened_and_an_inverted_bottom(mesh):
    R, plane, well = 0.75, 1.0, a.energy.WELL_HEIGHT
    rest = np.asarray(mesh.rest_positions)
    # Flatten the cap of a sphere whose bottom is 0.15 below the plane z = 1:
    # a flat disc of radius sqrt(R^2 - (R - 0.15)^2) = 0.45 at z = 1, and beads
    # up to z = 2^(2/9) are in contact (a spherical zone above the disc).
    disc = rest + [0.0, 0.0, plane - 0.15 + R]
    disc[:, 2] = np.maximum(disc[:, 2], plane)
    c = obs.contact(disc, mesh)
    assert not c["is_ring"] and abs(c["centre_lift"]) < 1e-12
    np.testing.assert_array_equal(c["mask"], disc[:, 2] < well)
    zone = 2 * np.pi * R * (well - plane)
    np.testing.assert_allclose(c["area"], np.pi * 0.45 ** 2 + zone, rtol=0.1)
    assert abs(c["radius"] - np.sqrt(R ** 2 - (R - 0.15 - (well - plane)) ** 2)) < mesh.mean_spring_length
    # A cap 0.3 deep mirrored about the plane: an inverted cap whose centre,
    # at z = 1.3, is above the well, touching in a ring of radius 0.6.
    ring = rest + [0.0, 0.0, plane - 0.3 + R]
    below = ring[:, 2] < plane
    ring[below, 2] = 2 * plane - ring[below, 2]
    c = obs.contact(ring, mesh)
    assert c["is_ring"]
    np.testing.assert_allclose(c["centre_lift"], 0.3, atol=0.02)
    assert not c["mask"][np.linalg.norm(ring[:, :2], axis=1) < 0.3].any()


def test_effective_thickness_at_the_papers_critical_point(mesh):
    # The paper: C_b = 6.1, C_s = 210 give h/R = 0.064 with L0 ~ 0.1, R = 0.75.
    h = obs.effective_thickness(210.0, 6.1, mesh.mean_spring_length)
    np.testing.assert_allclose(h, np.sqrt(8 * 6.1 * mesh.mean_spring_length ** 2 / 210.0))
    assert abs(h / 0.75 - 0.064) < 0.001


def test_regular_polygon_harmonic_is_between_circle_and_star():
    values = [obs._regular_polygon_harmonic(k) for k in range(3, 9)]
    assert all(0 < v < 1 for v in values)
    assert values == sorted(values, reverse=True)  # more sides: closer to a circle


def test_bead_energies_match_reference_and_sum_to_the_terms(small_mesh, rng):
    import reference

    x = np.asarray(small_mesh.rest_positions) * 1.02 + rng.normal(0, 0.02, (small_mesh.n_beads, 3))
    x[:, 2] += 1.2 - x[:, 2].min()
    p = a.Params.create(C_s=130.0, C_b=3.5, eps=1.3, sigma=0.9)
    got = {k: np.asarray(v) for k, v in obs.bead_energies(jnp.asarray(x), p, small_mesh).items()}
    ref = reference.bead_energies(x, small_mesh, 130.0, 3.5, 1.3, 0.9)
    totals = reference.energies(x, small_mesh, 130.0, 3.5, 1.3, 0.9)
    for name in ("E_s", "E_b", "W"):
        assert got[name].shape == (small_mesh.n_beads,)
        np.testing.assert_allclose(got[name], ref[name], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(got[name].sum(), totals[name], rtol=1e-12)
    # shares of sums of squares are never negative
    assert np.all(got["E_s"] >= 0) and np.all(got["E_b"] >= 0)


def test_observe_takes_a_batch_and_warns_when_not_converged(small_mesh):
    params = a.Params.create([150.0, 150.0], [9.0, 3.0])
    batch = a.relax(params, small_mesh, max_iterations=3000)
    rows = a.observe(batch, small_mesh)
    assert isinstance(rows, list) and len(rows) == 2
    for i in range(2):
        one = a.observe(batch[i], small_mesh)
        assert rows[i]["C_b"] == [9.0, 3.0][i]
        for k in ("E_tot", "Delta", "H_over_R", "shape_class", "converged", "iterations"):
            assert rows[i][k] == one[k], k
    grid = a.relax(a.Params.create([[150.0], [300.0]], [[9.0, 3.0]]), small_mesh,
                   max_iterations=3)
    with pytest.warns(RuntimeWarning, match="4 of 4 members of the batch did not converge"):
        nested = a.observe(grid, small_mesh)
    assert [len(row) for row in nested] == [2, 2]
    assert nested[1][0]["C_s"] == 300.0 and nested[1][0]["C_b"] == 9.0
    assert not nested[1][0]["converged"]
    with pytest.warns(RuntimeWarning, match=r"did not converge \(iteration limit reached\)"):
        a.observe(grid[0, 1], small_mesh)
