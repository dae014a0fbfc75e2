"""Independent plain-NumPy reference for the paper's three energies.

Written from the equations of docs/model.md (Tamura, Komura, Kato eqs. 1-3),
not from the package: nothing here calls ``adhesive_shell.geometry`` or uses the
mesh's derived tables (``edges``, ``rest_lengths``, ``hinges``,
``face_neighbours``, incidence slots). The only mesh data used are the triangle
list ``faces`` and the undeformed positions ``rest_positions``; springs, their
natural lengths and the hinges (pairs of triangles sharing an edge) are rebuilt
here from those, so a wrong table in the mesh shows up as a mismatch.
"""

from __future__ import annotations

import math

import numpy as np

#: 2^(8/3)/3, the prefactor of eq. (3), written out independently.
ADHESION_PREFACTOR = 2.0 ** (8.0 / 3.0) / 3.0


def edge_triangle_map(faces) -> dict[tuple[int, int], list[int]]:
    """{(i, j) with i < j: [triangles containing edge i-j]}, by a plain loop."""
    faces = np.asarray(faces)
    table: dict[tuple[int, int], list[int]] = {}
    for t, (a, b, c) in enumerate(faces.tolist()):
        for u, v in ((a, b), (b, c), (c, a)):
            key = (u, v) if u < v else (v, u)
            table.setdefault(key, []).append(t)
    return table


def springs(faces) -> np.ndarray:
    """(E, 2) sorted springs (i < j), rebuilt from the triangles."""
    return np.asarray(sorted(edge_triangle_map(faces)), dtype=np.int64)


def hinge_pairs(faces) -> np.ndarray:
    """(E, 2) pairs of triangles sharing an edge; raises if an edge is not shared by two."""
    pairs = []
    for key, tris in sorted(edge_triangle_map(faces).items()):
        if len(tris) != 2:
            raise AssertionError(f"edge {key} lies in {len(tris)} triangles, not 2")
        pairs.append(sorted(tris))
    return np.asarray(pairs, dtype=np.int64)


def triangle_normals(x, faces) -> np.ndarray:
    """(F, 3) unit normals n = (b - a) x (c - a) / |...| of counter-clockwise triangles."""
    x = np.asarray(x, dtype=np.float64)
    faces = np.asarray(faces)
    a, b, c = x[faces[:, 0]], x[faces[:, 1]], x[faces[:, 2]]
    u, v = b - a, c - a
    cross = np.stack([u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1],
                      u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
                      u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]], axis=1)
    norm = np.sqrt(np.sum(cross * cross, axis=1))[:, None]
    # A zero-area triangle has no normal; the package's convention is n = 0.
    return np.where(norm > 0, cross / np.where(norm > 0, norm, 1.0), 0.0)


def stretching_energy(x, C_s, faces, rest_positions) -> float:
    """Eq. (1): sum_n (1/2) C_s ((L_n - L0_n) / L0_n)^2, L0_n from the undeformed sphere."""
    x = np.asarray(x, dtype=np.float64)
    x0 = np.asarray(rest_positions, dtype=np.float64)
    total = 0.0
    for i, j in springs(faces).tolist():
        length = math.sqrt(sum((x[j, k] - x[i, k]) ** 2 for k in range(3)))
        rest = math.sqrt(sum((x0[j, k] - x0[i, k]) ** 2 for k in range(3)))
        total += 0.5 * C_s * ((length - rest) / rest) ** 2
    return total


def bending_energy(x, C_b, faces) -> float:
    """Eq. (2): sum over triangle pairs sharing an edge of (1/2) C_b |n_a - n_b|^2."""
    n = triangle_normals(x, faces)
    pairs = hinge_pairs(faces)
    diff = n[pairs[:, 0]] - n[pairs[:, 1]]
    return float(0.5 * C_b * np.sum(diff * diff))


def adhesion_energy(x, eps, sigma) -> float:
    """Eq. (3): sum_i (2^(8/3)/3) eps [(sigma/z_i)^12 - (sigma/z_i)^3]."""
    z = np.asarray(x, dtype=np.float64)[:, 2]
    s = sigma / z
    return float(np.sum(ADHESION_PREFACTOR * eps * (s ** 12 - s ** 3)))


def energies(x, mesh, C_s, C_b, eps=1.0, sigma=1.0) -> dict[str, float]:
    """{"E_s", "E_b", "W"} for configuration ``x`` of ``mesh`` (faces + rest_positions only)."""
    faces = np.asarray(mesh.faces)
    return {
        "E_s": stretching_energy(x, C_s, faces, mesh.rest_positions),
        "E_b": bending_energy(x, C_b, faces),
        "W": adhesion_energy(x, eps, sigma),
    }


# --- Terms of scenes beyond the paper (docs/guide/scenes.md), from their docstrings' formulas.

def wall_energy(s, eps, sigma) -> float:
    """Repulsive wall: A eps [(sigma/s)^12 - (sigma/s)^3] + eps for s < 2^(2/9) sigma, else 0."""
    total = 0.0
    for v in np.asarray(s, dtype=np.float64).reshape(-1).tolist():
        if v < 2.0 ** (2.0 / 9.0) * sigma:
            total += ADHESION_PREFACTOR * eps * ((sigma / v) ** 12 - (sigma / v) ** 3) + eps
    return total


def enclosed_volume(x, faces) -> float:
    """Volume of a closed outward-oriented triangulation as signed tetrahedra
    from the centroid of the points (a different apex than the package's origin)."""
    x = np.asarray(x, dtype=np.float64)
    c0 = x.mean(axis=0)
    total = 0.0
    for a, b, c in np.asarray(faces).tolist():
        total += np.linalg.det(np.stack([x[a] - c0, x[b] - c0, x[c] - c0])) / 6.0
    return float(total)


def mean_spring_length(faces, rest_positions) -> float:
    x0 = np.asarray(rest_positions, dtype=np.float64)
    s = springs(faces)
    return float(np.mean(np.linalg.norm(x0[s[:, 1]] - x0[s[:, 0]], axis=1)))


def self_avoidance_energy(x, faces, rest_positions, C_s, cutoff=1.0, strength=1.0) -> float:
    """All pairs i < j that are not springs: (1/2) strength C_s ((r_c - r)/L0)^2 for r < r_c."""
    x = np.asarray(x, dtype=np.float64)
    L0 = mean_spring_length(faces, rest_positions)
    rc = cutoff * L0
    bonded = set(map(tuple, springs(faces).tolist()))
    total = 0.0
    n = len(x)
    for i in range(n):
        d = np.linalg.norm(x[i + 1:] - x[i], axis=1)
        for k in np.flatnonzero(d < rc).tolist():
            j = i + 1 + k
            if (i, j) not in bonded:
                total += 0.5 * strength * C_s * ((rc - d[k]) / L0) ** 2
    return total


def bead_energies(x, mesh, C_s, C_b, eps=1.0, sigma=1.0) -> dict[str, np.ndarray]:
    """Per-bead shares, by plain loops over springs and triangle pairs: half of
    each spring's eq. (1) energy to each of its ends; a quarter of each pair's
    eq. (2) energy to each of the four beads of the two triangles; each bead's
    own eq. (3) term."""
    x = np.asarray(x, dtype=np.float64)
    x0 = np.asarray(mesh.rest_positions, dtype=np.float64)
    faces = np.asarray(mesh.faces)
    n = len(x)
    e_s, e_b = np.zeros(n), np.zeros(n)
    for i, j in springs(faces).tolist():
        strain = np.linalg.norm(x[j] - x[i]) / np.linalg.norm(x0[j] - x0[i]) - 1
        for k in (i, j):
            e_s[k] += 0.25 * C_s * strain ** 2
    normals = triangle_normals(x, faces)
    for ta, tb in hinge_pairs(faces).tolist():
        d = normals[ta] - normals[tb]
        beads = set(faces[ta].tolist()) | set(faces[tb].tolist())
        assert len(beads) == 4
        for k in beads:
            e_b[k] += 0.25 * 0.5 * C_b * float(d @ d)
    s = sigma / x[:, 2]
    return {"E_s": e_s, "E_b": e_b, "W": ADHESION_PREFACTOR * eps * (s ** 12 - s ** 3)}
