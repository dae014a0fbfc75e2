"""The geodesic sphere (docs/model.md, Mesh): counts, topology, geometry, orientation, bad input."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

import adhesive_shell as a

import reference as ref

NUS = (1, 2, 3, 5, 9, 16)
ORIENTATIONS = ("face", "vertex", "edge")

pytestmark = pytest.mark.usefixtures("strict_promotion")


def _valence(m) -> np.ndarray:
    edges = np.asarray(m.edges)
    return np.bincount(edges.reshape(-1), minlength=m.n_beads)


def _lowest(m, k):
    """Indices of the k lowest beads, lowest first, and all heights."""
    z = np.asarray(m.rest_positions)[:, 2]
    order = np.argsort(z, kind="stable")
    return order[:k], z


# --------------------------------------------------------------------------- counts


@pytest.mark.parametrize("nu", NUS)
def test_counts_and_euler_characteristic(nu):
    m = a.icosphere(nu, 0.75)
    n, f, e = 10 * nu ** 2 + 2, 20 * nu ** 2, 30 * nu ** 2
    assert (m.n_beads, m.n_faces, m.n_edges) == (n, f, e)
    assert np.shape(m.rest_positions) == (n, 3)
    assert np.shape(m.faces) == (f, 3)
    assert np.shape(m.edges) == (e, 2)
    assert np.shape(m.rest_lengths) == (e,)
    assert np.shape(m.hinges) == (e, 2)
    assert m.n_beads - m.n_edges + m.n_faces == 2
    # Every bead is used by some triangle, and the springs are exactly the
    # triangles' edges (rebuilt independently from the faces).
    assert np.array_equal(np.unique(np.asarray(m.faces)), np.arange(n))
    edges = np.asarray(m.edges)
    assert np.all(edges[:, 0] < edges[:, 1])
    assert len({tuple(r) for r in edges.tolist()}) == e  # no duplicate springs
    assert np.array_equal(np.asarray(sorted(map(tuple, edges.tolist()))), ref.springs(m.faces))


def test_paper_mesh_counts(mesh):
    assert (mesh.n_beads, mesh.n_faces, mesh.n_edges) == (812, 1620, 2430)
    assert mesh.nu == 9


@pytest.mark.parametrize("nu", NUS)
def test_twelve_five_fold_beads_rest_six_fold(nu):
    m = a.icosphere(nu, 0.75)
    valence = _valence(m)
    # Also count neighbours independently from the faces (not mesh.edges).
    own = np.bincount(ref.springs(m.faces).reshape(-1), minlength=m.n_beads)
    assert np.array_equal(valence, own)
    assert np.sum(valence == 5) == 12
    assert np.sum(valence == 6) == m.n_beads - 12
    # Each bead also lies in as many triangles as it has neighbours (closed surface).
    per_bead_faces = np.bincount(np.asarray(m.faces).reshape(-1), minlength=m.n_beads)
    assert np.array_equal(per_bead_faces, valence)


def test_mean_spring_length_paper_mesh(mesh):
    L = mesh.mean_spring_length
    assert abs(L - 0.1) <= 0.002
    assert round(L, 5) == 0.10010
    assert L == pytest.approx(float(np.mean(np.asarray(mesh.rest_lengths))), rel=1e-15)


# ----------------------------------------------------------------------- topology


@pytest.mark.parametrize("nu", NUS)
@pytest.mark.parametrize("orientation", ORIENTATIONS)
def test_triangles_face_outward(nu, orientation):
    m = a.icosphere(nu, 0.75, orientation=orientation)
    x = np.asarray(m.rest_positions)
    f = np.asarray(m.faces)
    p0, p1, p2 = x[f[:, 0]], x[f[:, 1]], x[f[:, 2]]
    normal = np.cross(p1 - p0, p2 - p0)
    centroid = (p0 + p1 + p2) / 3
    assert np.all(np.einsum("ij,ij->i", normal, centroid) > 0)
    # No degenerate triangle in the undeformed sphere.
    assert np.all(np.linalg.norm(normal, axis=1) > 0)


@pytest.mark.parametrize("nu", NUS)
def test_every_edge_in_exactly_two_triangles(nu):
    m = a.icosphere(nu, 0.75)
    table = ref.edge_triangle_map(m.faces)
    assert len(table) == m.n_edges
    assert all(len(tris) == 2 for tris in table.values())
    # Consistent orientation: the two triangles traverse their shared edge in
    # opposite directions (each directed edge occurs exactly once).
    f = np.asarray(m.faces)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    assert len({tuple(r) for r in directed.tolist()}) == 3 * m.n_faces


@pytest.mark.parametrize("nu", NUS)
def test_hinges_consistent_with_faces(nu):
    m = a.icosphere(nu, 0.75)
    faces = np.asarray(m.faces)
    edges = np.asarray(m.edges)
    hinges = np.asarray(m.hinges)
    assert np.all(hinges[:, 0] != hinges[:, 1])
    # Spring n's hinge is the two triangles that contain both of its ends.
    for k in range(2):
        tri = faces[hinges[:, k]]
        assert np.all(np.any(tri == edges[:, [0]], axis=1))
        assert np.all(np.any(tri == edges[:, [1]], axis=1))
    # And the set of hinges equals the one rebuilt from the faces.
    assert np.array_equal(np.asarray(sorted(map(tuple, np.sort(hinges, axis=1).tolist()))),
                          np.asarray(sorted(map(tuple, ref.hinge_pairs(faces).tolist()))))
    # Each triangle is in exactly three hinges.
    assert np.array_equal(np.bincount(hinges.reshape(-1), minlength=m.n_faces),
                          np.full(m.n_faces, 3))


@pytest.mark.parametrize("nu", (1, 3, 9))
def test_face_neighbours_are_the_edge_sharing_triangles(nu):
    # Bending's hand-written gradient relies on this table.
    m = a.icosphere(nu, 0.75)
    table = ref.edge_triangle_map(m.faces)
    expected = [[] for _ in range(m.n_faces)]
    for t0, t1 in table.values():
        expected[t0].append(t1)
        expected[t1].append(t0)
    got = np.sort(np.asarray(m.face_neighbours), axis=1)
    assert np.array_equal(got, np.sort(np.asarray(expected), axis=1))


# ----------------------------------------------------------------------- geometry


@pytest.mark.parametrize("nu, radius", [(1, 0.75), (3, 0.75), (9, 0.75), (16, 0.75),
                                        (4, 2.3), (9, 13.0)])
@pytest.mark.parametrize("orientation", ORIENTATIONS)
def test_beads_on_sphere(nu, radius, orientation):
    m = a.icosphere(nu, radius, orientation=orientation)
    x = np.asarray(m.rest_positions)
    assert np.allclose(np.linalg.norm(x, axis=1), radius, rtol=1e-13, atol=0)
    assert float(m.radius) == radius
    # Centred at the origin: the icosphere is symmetric under x -> -x.
    assert np.max(np.abs(x.mean(axis=0))) < 1e-13 * radius


@pytest.mark.parametrize("nu", NUS)
@pytest.mark.parametrize("orientation", ORIENTATIONS)
def test_rest_lengths_are_undeformed_lengths(nu, orientation):
    m = a.icosphere(nu, 0.75, orientation=orientation)
    x = np.asarray(m.rest_positions)
    edges = np.asarray(m.edges)
    lengths = np.sqrt(np.sum((x[edges[:, 1]] - x[edges[:, 0]]) ** 2, axis=1))
    np.testing.assert_allclose(np.asarray(m.rest_lengths), lengths, rtol=1e-14, atol=0)
    assert np.all(lengths > 0)


def test_orientations_are_rotations_of_one_another():
    meshes = [a.icosphere(9, 0.75, orientation=o) for o in ORIENTATIONS]
    lengths = [np.sort(np.asarray(m.rest_lengths)) for m in meshes]
    for other in lengths[1:]:
        np.testing.assert_allclose(other, lengths[0], rtol=1e-13, atol=0)
    # But they are different placements of the sphere.
    z = [np.sort(np.asarray(m.rest_positions)[:, 2]) for m in meshes]
    assert not np.allclose(z[0], z[1]) and not np.allclose(z[0], z[2])


def test_default_orientation_is_face(mesh):
    face = a.icosphere(9, 0.75, orientation="face")
    np.testing.assert_array_equal(np.asarray(mesh.rest_positions), np.asarray(face.rest_positions))
    np.testing.assert_array_equal(np.asarray(mesh.faces), np.asarray(face.faces))


# -------------------------------------------------------------------- orientation


def test_face_orientation_puts_six_fold_bead_lowest_for_nu_9():
    m = a.icosphere(9, 0.75, orientation="face")
    (low, second), z = _lowest(m, 2)
    assert _valence(m)[low] == 6
    assert z[low] == pytest.approx(-0.75, abs=1e-13)
    assert z[second] - z[low] > 1e-4  # a unique lowest bead
    assert m.bottom_vertex == low
    # The lowest bead is as far from the five-fold defects as a face centre is:
    # no five-fold bead within a third of an icosahedron edge (3 springs).
    five = np.flatnonzero(_valence(m) == 5)
    x = np.asarray(m.rest_positions)
    assert np.min(np.linalg.norm(x[five] - x[low], axis=1)) > 2.5 * m.mean_spring_length


@pytest.mark.parametrize("nu", (4, 5))
def test_face_orientation_nu_not_multiple_of_3_has_three_lowest_beads(nu):
    # The face centre is then the centre of a small triangle: three beads tie.
    m = a.icosphere(nu, 0.75, orientation="face")
    low, z = _lowest(m, 4)
    assert np.ptp(z[low[:3]]) < 1e-13
    assert z[low[3]] - z[low[0]] > 1e-4
    assert sorted(low[:3].tolist()) in [sorted(t) for t in np.asarray(m.faces).tolist()]
    assert np.all(_valence(m)[low[:3]] == 6)


@pytest.mark.parametrize("nu", (1, 2, 3, 9))
def test_vertex_orientation_puts_five_fold_bead_lowest(nu):
    m = a.icosphere(nu, 0.75, orientation="vertex")
    (low, second), z = _lowest(m, 2)
    assert _valence(m)[low] == 5
    assert z[low] == pytest.approx(-0.75, abs=1e-13)
    assert z[second] - z[low] > 1e-4
    x = np.asarray(m.rest_positions)
    assert np.max(np.abs(x[low, :2])) < 1e-13


def test_edge_orientation_puts_two_beads_lowest_at_equal_height():
    # nu = 9 is odd, so the icosahedron edge's midpoint is the midpoint of a spring.
    m = a.icosphere(9, 0.75, orientation="edge")
    low, z = _lowest(m, 3)
    assert abs(z[low[0]] - z[low[1]]) < 1e-13
    assert z[low[2]] - z[low[0]] > 1e-4
    pair = tuple(sorted(low[:2].tolist()))
    assert pair in {tuple(r) for r in np.asarray(m.edges).tolist()}
    x = np.asarray(m.rest_positions)
    midpoint = (x[low[0]] + x[low[1]]) / 2
    assert np.max(np.abs(midpoint[:2])) < 1e-13  # the spring straddles the bottom


# ---------------------------------------------------------------------- bad input

_NUMBER = re.compile(r"[-+]?(?:nan|inf|\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+)", re.IGNORECASE)


def mentions(message: str, value) -> bool:
    """Whether ``message`` states ``value`` (a number, bool or string)."""
    if isinstance(value, (bool, str)):
        return str(value) in message
    for token in _NUMBER.findall(message):
        t = float(token)
        if t == value or (math.isnan(t) and math.isnan(value)):
            return True
    return False


@pytest.mark.parametrize("kwargs, name, value", [
    (dict(nu=0), "nu", 0),
    (dict(nu=-1), "nu", -1),
    (dict(nu=2.5), "nu", 2.5),
    (dict(nu=True), "nu", True),
    (dict(nu=3, radius=0), "radius", 0),
    (dict(nu=3, radius=-1), "radius", -1),
    (dict(nu=3, radius=float("nan")), "radius", float("nan")),
    (dict(nu=3, orientation="bogus"), "orientation", "bogus"),
])
def test_bad_input_raises_value_error_naming_value(kwargs, name, value):
    with pytest.raises(ValueError) as info:
        a.icosphere(**kwargs)
    message = str(info.value)
    assert name in message
    # The value must be stated where the message names the parameter, not just
    # anywhere (e.g. a "> 0" in the rule does not count as naming radius=0).
    tail = message[message.index(name):]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        rule_free = re.sub(r"(>=|<=|>|<)\s*[-+]?\d+(\.\d*)?", "", tail)
        assert mentions(rule_free, value), message
    else:
        assert mentions(tail, value), message


def test_numpy_integer_nu_is_accepted():
    m = a.icosphere(np.int64(2), 0.75)
    assert m.n_beads == 42


def test_symmetries_are_the_60_rotations_and_keep_every_energy(rng):
    import jax.numpy as jnp

    from adhesive_shell.mesh import symmetries
    mesh = a.icosphere(2, 0.75)
    perms = symmetries(mesh)
    assert perms.shape == (60, mesh.n_beads) and perms.dtype == np.int32
    np.testing.assert_array_equal(perms[0], np.arange(mesh.n_beads))
    assert len({tuple(p) for p in perms.tolist()}) == 60
    edges = {tuple(e) for e in np.asarray(mesh.edges).tolist()}
    x = np.asarray(mesh.rest_positions) + rng.normal(0.0, 0.03, (mesh.n_beads, 3))
    x[:, 2] += 1.1
    p = a.Params.create(300.0, 5.0)
    e0 = float(a.PAPER_SCENE.value_and_grad(jnp.asarray(x), p, mesh)[0])
    for perm in perms[::5]:
        assert {tuple(sorted(e)) for e in perm[np.asarray(mesh.edges)].tolist()} == edges
        e = float(a.PAPER_SCENE.value_and_grad(jnp.asarray(x[perm]), p, mesh)[0])
        assert e == pytest.approx(e0, rel=1e-12)
    # A relabelling that is not a symmetry changes the energy.
    swap = np.arange(mesh.n_beads)
    swap[[0, 1]] = swap[[1, 0]]
    assert abs(float(a.PAPER_SCENE.value_and_grad(jnp.asarray(x[swap]), p, mesh)[0]) - e0) > 1e-3
