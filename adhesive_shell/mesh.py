"""The triangulated spherical shell: an icosahedral geodesic sphere.

Contract
--------
``icosphere(nu, radius)`` returns a :class:`Mesh`, a JAX pytree whose leaves are
arrays: float positions of the undeformed sphere and int32 topology. Because the
topology travels as array leaves (not static fields), a jitted function taking a
mesh is compiled once per mesh *size*, and ``jax.vmap`` over parameters simply
broadcasts it (``in_axes=None``).

Construction (docs/model.md): each face of an icosahedron is cut into ``nu**2``
triangles (every edge split in ``nu`` parts) and the new vertices are projected
radially onto the sphere of radius ``radius``. Then

    N = 10 nu^2 + 2 beads,  F = 20 nu^2 triangles,  E = 30 nu^2 springs,

12 beads have five neighbours and the rest six. For ``nu = 9, radius = 0.75``
(the paper's shell): 812 beads, 1620 triangles, 2430 springs, mean spring length
0.1001 sigma.

Orientation: by default the shell is turned so that the centre of one
icosahedron face points down (see ``icosphere``'s ``orientation``); the paper
does not say how its sphere was oriented, so this is our documented choice.

Triangles are ordered counter-clockwise seen from outside (outward normals).
Rest lengths are the spring lengths of the undeformed sphere, so the undeformed
shell stores no stretching energy.

Besides the paper's lists (edges, faces, hinges) the mesh carries incidence
tables (each bead's springs and triangles, each triangle's three neighbours)
padded to a fixed width. They let the energy gradient be assembled with gathers
only, no scatter-adds, which is what makes it fast on CPUs (see
``energy.py``).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
from typing import Any

import jax
import numpy as np

from . import checks

__all__ = ["Mesh", "icosphere", "MAX_NU", "symmetries"]

#: Largest geodesic frequency accepted (N = 10 nu^2 + 2 = 249 642 beads). The
#: limit keeps a mistyped nu (say 1000: N = 10^7) from starting a build that
#: runs for many minutes and exhausts memory: building is a Python loop over
#: the beads (nu = 158 took 24 s and 0.44 GB peak here, nu = 64 6.7 s;
#: docs/guide/extremes.md), and a batched relaxation holds several
#: 3N-vectors per shell on top.
MAX_NU = 158


def _icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """Unit icosahedron with five-fold vertices at the poles (0, 0, +-1)."""
    z = 1.0 / np.sqrt(5.0)
    r = 2.0 / np.sqrt(5.0)
    k = np.arange(5)
    upper = np.stack([r * np.cos(2 * np.pi * k / 5), r * np.sin(2 * np.pi * k / 5),
                      np.full(5, z)], axis=1)
    lower = np.stack([r * np.cos(2 * np.pi * k / 5 + np.pi / 5),
                      r * np.sin(2 * np.pi * k / 5 + np.pi / 5), np.full(5, -z)], axis=1)
    verts = np.concatenate([[[0.0, 0.0, 1.0]], upper, lower, [[0.0, 0.0, -1.0]]])
    faces = []
    for i in range(5):
        j = (i + 1) % 5
        faces += [(0, 1 + i, 1 + j), (1 + i, 6 + i, 1 + j),
                  (1 + j, 6 + i, 6 + j), (11, 6 + j, 6 + i)]
    return verts, np.asarray(faces, dtype=np.int64)


def _orient_outward(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    a, b, c = (points[faces[:, k]] for k in range(3))
    outward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a + b + c) > 0
    return np.where(outward[:, None], faces, faces[:, [0, 2, 1]])


def _geodesic(nu: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit-sphere points and triangles of the frequency-``nu`` geodesic sphere.

    A subdivision point is identified exactly by its integer barycentric weights
    on the icosahedron's vertices, so points on shared edges are merged without
    any floating-point tolerance.
    """
    verts, ico_faces = _icosahedron()
    index: dict[tuple, int] = {}
    points: list[np.ndarray] = []

    def point(face, i, j):
        weights = {}
        for v, w in zip(face, (nu - i - j, i, j)):
            if w:
                weights[int(v)] = w
        key = tuple(sorted(weights.items()))
        if key not in index:
            p = sum(w * verts[v] for v, w in key) / nu
            index[key] = len(points)
            points.append(p / np.linalg.norm(p))
        return index[key]

    tris = []
    for face in ico_faces:
        grid = {(i, j): point(face, i, j)
                for i in range(nu + 1) for j in range(nu + 1 - i)}
        for i in range(nu):
            for j in range(nu - i):
                tris.append((grid[i, j], grid[i + 1, j], grid[i, j + 1]))
                if i + j < nu - 1:
                    tris.append((grid[i + 1, j], grid[i + 1, j + 1], grid[i, j + 1]))
    pts = np.asarray(points)
    return pts, _orient_outward(pts, np.asarray(tris, dtype=np.int64))


def _padded_incidence(owner: np.ndarray, n_rows: int, width: int):
    """Row ``r`` lists the positions ``k`` with ``owner[k] == r``, padded with 0.

    Returns ``(table, mask)``, both ``(n_rows, width)``.
    """
    order = np.argsort(owner, kind="stable")
    counts = np.bincount(owner, minlength=n_rows)
    if counts.max() > width:
        raise AssertionError("incidence wider than its table")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    table = np.zeros((n_rows, width), dtype=np.int32)
    mask = np.zeros((n_rows, width), dtype=bool)
    for slot in range(width):
        has = counts > slot
        table[has, slot] = order[starts[has] + slot]
        mask[has, slot] = True
    return table, mask


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True, eq=False)
class Mesh:
    """Geodesic spherical shell. All fields are arrays (pytree leaves).

    Attributes:
      rest_positions: (N, 3) float64, the undeformed sphere centred at the origin.
      faces: (F, 3) int32, triangles, counter-clockwise seen from outside.
      edges: (E, 2) int32, springs, ``edges[:, 0] < edges[:, 1]``.
      rest_lengths: (E,) float64, natural length L0_n of each spring.
      hinges: (E, 2) int32, the two triangles sharing spring ``n``.
      face_neighbours: (F, 3) int32, the three triangles sharing an edge with each.
      vertex_edge_slots: (N, 6) int32, the spring ends at each bead, as slots
        into a (2E,) half-edge array: slot n is spring n's first end, E + n its
        second. ``vertex_edge_mask`` (N, 6) bool marks real entries (five-fold
        beads have one padding slot).
      vertex_corner_slots: (N, 6) int32, the triangle corners at each bead, as
        slots c * F + t into a (3F,) corner array; ``vertex_corner_mask`` as above.
      radius: () float64, radius of the undeformed sphere (sigma units).
    """

    rest_positions: Any
    faces: Any
    edges: Any
    rest_lengths: Any
    hinges: Any
    face_neighbours: Any
    vertex_edge_slots: Any
    vertex_edge_mask: Any
    vertex_corner_slots: Any
    vertex_corner_mask: Any
    radius: Any
    digest: str = dataclasses.field(default="", metadata=dict(static=True))

    # Hashable by content, so a mesh can be a *static* argument of jax.jit: its
    # topology then compiles in as constants, which XLA:CPU gathers from
    # markedly faster than from traced index arrays (benchmarks/results/solvers.md).
    def __hash__(self) -> int:
        return hash(self.digest)

    def __eq__(self, other) -> bool:
        return isinstance(other, Mesh) and self.digest == other.digest

    def astype(self, dtype) -> "Mesh":
        """The same mesh with its float arrays cast to ``dtype``."""
        dtype = np.dtype(dtype)
        if dtype == self.dtype:
            return self
        return _with_digest(dataclasses.replace(
            self,
            rest_positions=np.asarray(self.rest_positions, dtype=dtype),
            rest_lengths=np.asarray(self.rest_lengths, dtype=dtype),
            radius=np.asarray(self.radius, dtype=dtype),
        ))

    @property
    def dtype(self):
        return np.asarray(self.rest_positions).dtype

    @property
    def n_beads(self) -> int:
        return self.rest_positions.shape[0]

    @property
    def n_faces(self) -> int:
        return self.faces.shape[0]

    @property
    def n_edges(self) -> int:
        return self.edges.shape[0]

    @property
    def nu(self) -> int:
        return int(round(np.sqrt((self.n_beads - 2) / 10)))

    @property
    def mean_spring_length(self) -> float:
        return float(np.mean(np.asarray(self.rest_lengths)))

    @property
    def rest_height(self) -> float:
        """z_max - z_min of the undeformed sphere as oriented (2R when beads sit
        at both poles)."""
        z = np.asarray(self.rest_positions)[:, 2]
        return float(z.max() - z.min())

    @property
    def bottom_vertex(self) -> int:
        """Index of the lowest bead of the undeformed sphere."""
        return int(np.argmin(np.asarray(self.rest_positions)[:, 2]))


ORIENTATIONS = ("face", "vertex", "edge")


def _rotation_to_south(direction: np.ndarray) -> np.ndarray:
    """Rotation matrix taking the unit vector ``direction`` to (0, 0, -1)."""
    a = direction / np.linalg.norm(direction)
    b = np.array([0.0, 0.0, -1.0])
    v, c = np.cross(a, b), float(np.dot(a, b))
    if np.linalg.norm(v) < 1e-15:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


def icosphere(nu: int = 9, radius: float = 0.75, orientation: str = "face") -> Mesh:
    """Geodesic sphere of frequency ``nu`` and radius ``radius`` (sigma units).

    Args:
      nu: geodesic frequency, an integer 1 <= nu <= MAX_NU. The paper uses 9.
      radius: sphere radius R/sigma > 0. The paper uses 0.75.
      orientation: which way the shell faces the substrate (the paper does not
        say). "face" (default): the centre of an icosahedron face points down,
        so the lowest part of the shell is regular six-fold lattice, as far from
        the twelve five-fold defects as it can be (for nu divisible by 3 a
        six-fold bead is lowest). "vertex": a five-fold bead points down. We
        default to "face" because a stiff shell started vertex-down rolls
        slowly off its five-fold bead onto six-fold lattice (E_tot at
        (C_s, C_b) = (1000, 1000) falls from 6894.31 to 6890.84 after some 2e4
        L-BFGS iterations), a soft mode that makes convergence slow.

    Returns:
      A :class:`Mesh` with N = 10 nu^2 + 2 beads.

    Example:
      >>> m = icosphere(9, 0.75)
      >>> m.n_beads, m.n_faces, m.n_edges
      (812, 1620, 2430)
    """
    nu = checks.integer(nu, "nu", minimum=1, maximum=MAX_NU)
    radius_f = checks.real(radius, "radius", minimum=0)
    checks.choice(orientation, ORIENTATIONS, "orientation")
    unit, faces = _geodesic(int(nu))
    if orientation != "vertex":
        ico, ico_faces = _icosahedron()
        down = ico[ico_faces[0]].mean(axis=0) if orientation == "face" else \
            ico[ico_faces[0][:2]].mean(axis=0)
        unit = unit @ _rotation_to_south(down).T
    positions = unit * radius_f
    n, f = len(positions), len(faces)

    half_edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    half_face = np.tile(np.arange(f), 3)
    lo, hi = half_edges.min(axis=1), half_edges.max(axis=1)
    edge_keys, edge_of_half = np.unique(lo * n + hi, return_inverse=True)
    edges = np.stack([edge_keys // n, edge_keys % n], axis=1)
    e = len(edges)

    order = np.argsort(edge_of_half, kind="stable")
    hinges = half_face[order].reshape(e, 2)  # a closed surface: two faces per edge
    if not np.all(np.bincount(edge_of_half, minlength=e) == 2):
        raise AssertionError("mesh is not a closed 2-manifold")

    other = np.empty(2 * e, dtype=np.int64)
    other[0::2], other[1::2] = hinges[:, 1], hinges[:, 0]
    table, _ = _padded_incidence(hinges.reshape(-1), f, 3)
    face_neighbours = other[table].astype(np.int32)

    rest_lengths = np.linalg.norm(positions[edges[:, 1]] - positions[edges[:, 0]], axis=1)

    # Half-edge slot k < E is the first end of spring k, slot E + k its second end.
    vertex_edge_slots, vertex_edge_mask = _padded_incidence(
        np.concatenate([edges[:, 0], edges[:, 1]]), n, 6)
    # Corner slot c * F + t is corner c of triangle t.
    vertex_corner_slots, vertex_corner_mask = _padded_incidence(faces.T.reshape(-1), n, 6)

    return _with_digest(Mesh(
        rest_positions=positions,
        faces=faces.astype(np.int32),
        edges=edges.astype(np.int32),
        rest_lengths=rest_lengths,
        hinges=hinges.astype(np.int32),
        face_neighbours=face_neighbours,
        vertex_edge_slots=vertex_edge_slots,
        vertex_edge_mask=vertex_edge_mask,
        vertex_corner_slots=vertex_corner_slots,
        vertex_corner_mask=vertex_corner_mask,
        radius=np.asarray(radius_f),
    ))


def _with_digest(mesh: Mesh) -> Mesh:
    h = hashlib.sha1()
    for leaf in jax.tree_util.tree_leaves(mesh):
        arr = np.ascontiguousarray(leaf)
        h.update(str((arr.dtype, arr.shape)).encode())
        h.update(arr.tobytes())
    return dataclasses.replace(mesh, digest=h.hexdigest())


@functools.lru_cache(maxsize=8)
def symmetries(mesh: Mesh) -> np.ndarray:
    """The 60 rotations of the icosahedron as bead relabellings of ``mesh``.

    Returns (60, N) int32 ``perm``: rotation g takes rest bead i onto rest
    bead ``perm[g, i]``, and maps springs to springs and triangles to
    triangles with their orientation, so ``x[perm[g]]`` (bead i placed where
    bead perm[g, i] is) is the same shape as ``x`` with its beads relabelled:
    every energy of the package is unchanged. The first row is the identity.
    NumPy; cached per mesh. Found from the 12 five-fold beads: each rotation
    sends an ordered adjacent pair of them, and the five-fold bead next to
    both on the counter-clockwise side, onto another such triple.
    """
    rest = np.asarray(mesh.rest_positions, dtype=np.float64)
    rest = rest / np.linalg.norm(rest, axis=1, keepdims=True)
    degree = np.asarray(mesh.vertex_edge_mask).sum(axis=1)
    five = np.flatnonzero(degree == 5)
    if five.size != 12:
        raise ValueError(f"mesh has {five.size} five-fold beads, not the icosahedron's 12")
    cos = rest[five] @ rest[five].T
    near = np.isclose(cos, np.max(cos - 2 * np.eye(12), axis=1)[:, None], atol=1e-9)
    np.fill_diagonal(near, False)

    def triples():
        for a in range(12):
            for b in np.flatnonzero(near[a]):
                for c in np.flatnonzero(near[a] & near[b]):
                    # counter-clockwise seen from outside: (b - a) x (c - a) . a > 0
                    if np.cross(rest[five[b]] - rest[five[a]],
                                rest[five[c]] - rest[five[a]]) @ rest[five[a]] > 0:
                        yield rest[five[[a, b, c]]]

    ref = next(triples())
    faces = {tuple(np.roll(f, -int(np.argmin(f)))) for f in np.asarray(mesh.faces).tolist()}
    perms = []
    for t in triples():
        R = t.T @ np.linalg.inv(ref.T)          # R @ ref_k = t_k
        moved = rest @ R.T
        d = moved @ rest.T
        perm = np.argmax(d, axis=1)
        if np.max(np.abs(d[np.arange(len(rest)), perm] - 1.0)) > 1e-8:
            continue
        if len(set(perm.tolist())) != len(rest):
            continue
        mapped = perm[np.asarray(mesh.faces)]
        if all(tuple(np.roll(f, -int(np.argmin(f)))) in faces for f in mapped.tolist()):
            perms.append(perm.astype(np.int32))
    perms = np.unique(np.stack(perms), axis=0)
    ident = np.arange(len(rest), dtype=np.int32)
    perms = np.concatenate([ident[None], perms[~np.all(perms == ident, axis=1)]])
    if len(perms) != 60:
        raise ValueError(f"found {len(perms)} rotations of the mesh, expected 60")
    perms.flags.writeable = False  # cached: shared by every caller
    return perms
