"""Self-contact of a shell: close bead pairs and self-intersecting triangles.

Contract
--------
Plain NumPy, run outside jit, once per shape (or per neighbour-list rebuild):

* ``close_pairs(points, cutoff)`` -> (P, 2) int, every pair i < j with
  ``|p_i - p_j| < cutoff``, found with a uniform cell grid (cell side = cutoff,
  27 neighbouring cells), O(N) for a shell.
* ``neighbour_list(x, mesh, cutoff)`` -> the close bead pairs that are *not*
  springs of the mesh: the candidates of bead-bead self-avoidance
  (:class:`~adhesive_shell.energy.SelfAvoidance`).
* ``self_intersections(x, faces)`` -> (K, 2) int, the pairs of triangles that
  share no bead and intersect. Reported in ``observables.observe``.

Triangle-triangle test: two non-coplanar triangles intersect exactly when an
edge of one crosses the other (their intersection is a segment whose ends lie
on edges), so each candidate pair is six vectorised segment-triangle tests
(Moeller-Trumbore, closed segment, closed triangle). Coplanar overlaps have
measure zero for a relaxed shape and are not detected. Pairs of triangles that
share a bead are excluded: they touch by construction, and a fold through a
shared bead is not a pass-through of the surface. Candidates are pruned first
by a grid on the triangle centroids (cell side = twice the largest
centroid-to-corner distance, so any two triangles that can touch are in
neighbouring cells) and then by axis-aligned bounding boxes.
"""

from __future__ import annotations

import numpy as np

__all__ = ["close_pairs", "neighbour_list", "self_intersections", "mesh_pairs"]

_OFFSETS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)])


def close_pairs(points, cutoff: float) -> np.ndarray:
    """(P, 2) int64 pairs i < j of ``points`` (M, 3) closer than ``cutoff`` (> 0)."""
    p = np.asarray(points, dtype=np.float64)
    if not (np.isfinite(cutoff) and cutoff > 0):
        raise ValueError(f"cutoff must be finite and > 0, got cutoff={cutoff!r}")
    if len(p) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    cell = np.floor((p - p.min(axis=0)) / cutoff).astype(np.int64)
    dims = cell.max(axis=0) + 3  # one empty layer each side for the offsets
    cell += 1

    def key(c):
        return (c[..., 0] * dims[1] + c[..., 1]) * dims[2] + c[..., 2]

    keys = key(cell)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    firsts, seconds = [], []
    for off in _OFFSETS:
        k = key(cell + off)
        lo = np.searchsorted(sorted_keys, k, side="left")
        hi = np.searchsorted(sorted_keys, k, side="right")
        count = hi - lo
        if not count.any():
            continue
        i = np.repeat(np.arange(len(p)), count)
        begin = np.cumsum(count) - count  # where each point's run starts in the expansion
        j = order[np.repeat(lo, count) + np.arange(count.sum()) - np.repeat(begin, count)]
        keep = i < j
        firsts.append(i[keep])
        seconds.append(j[keep])
    if not firsts:
        return np.zeros((0, 2), dtype=np.int64)
    i, j = np.concatenate(firsts), np.concatenate(seconds)
    d = p[i] - p[j]
    close = np.einsum("ij,ij->i", d, d) < cutoff * cutoff
    pairs = np.stack([i[close], j[close]], axis=1)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def mesh_pairs(mesh) -> set:
    """The springs of ``mesh`` as a set of (i, j) with i < j."""
    e = np.asarray(mesh.edges)
    return set(map(tuple, np.sort(e, axis=1).tolist()))


def neighbour_list(x, mesh, cutoff: float) -> np.ndarray:
    """(P, 2) int64 bead pairs closer than ``cutoff`` that are not springs."""
    pairs = close_pairs(x, cutoff)
    if len(pairs) == 0:
        return pairs
    n = int(np.asarray(x).shape[0])
    e = np.sort(np.asarray(mesh.edges, dtype=np.int64), axis=1)
    spring = np.isin(pairs[:, 0] * n + pairs[:, 1], e[:, 0] * n + e[:, 1])
    return pairs[~spring]


def _segment_hits_triangle(p, q, a, b, c, tol=1e-12):
    """(K,) bool: closed segment p-q meets closed triangle a-b-c (Moeller-Trumbore)."""
    d = q - p
    e1, e2 = b - a, c - a
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(det) > tol * (np.linalg.norm(d, axis=1) * np.linalg.norm(e1, axis=1)
                              * np.linalg.norm(e2, axis=1) + 1e-300)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p - a
    u = inv * np.einsum("ij,ij->i", s, h)
    qv = np.cross(s, e1)
    v = inv * np.einsum("ij,ij->i", d, qv)
    t = inv * np.einsum("ij,ij->i", e2, qv)
    return ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1)


def self_intersections(x, faces) -> np.ndarray:
    """(K, 2) int64 pairs of triangles (sharing no bead) that intersect.

    Args:
      x: (N, 3) bead positions.
      faces: (F, 3) int triangles.
    """
    x = np.asarray(x, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = x[f]                                     # (F, 3, 3)
    centroid = tri.mean(axis=1)
    reach = float(np.max(np.linalg.norm(tri - centroid[:, None], axis=2)))
    cand = close_pairs(centroid, 2 * reach * (1 + 1e-9) + 1e-300)
    if len(cand) == 0:
        return cand
    i, j = cand[:, 0], cand[:, 1]
    shared = (f[i][:, :, None] == f[j][:, None, :]).any(axis=(1, 2))
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    overlap = np.all((lo[i] <= hi[j]) & (lo[j] <= hi[i]), axis=1)
    keep = ~shared & overlap
    i, j = i[keep], j[keep]
    hit = np.zeros(len(i), dtype=bool)
    for s, t in ((i, j), (j, i)):
        A, B = tri[s], tri[t]
        for k in range(3):
            hit |= _segment_hits_triangle(A[:, k], A[:, (k + 1) % 3], B[:, 0], B[:, 1], B[:, 2])
    return np.stack([i[hit], j[hit]], axis=1)
