"""Shapes seen in part, as labs measure them: an AFM height map and a
side-view silhouette, as targets of :func:`~adhesive_shell.fitting.fit`
(a confocal stack, points on the surface with or without the contact region,
is a point cloud and needs no type of its own).

Contract
--------
:class:`HeightMap` and :class:`Silhouette` hold a measurement; ``fit``
compares it with a model shape *data to model*: a residual per measured
point, against the part of the model that the measurement would have seen, so
that what was not measured (the lower surface under an AFM, the far side and
the interior in a side view) neither enters nor biases the fit.

* Height map (AFM): heights z[j, i] of the upper surface above the substrate
  at grid points (x[i], y[j]), NaN where not measured. Pixels at or below
  ``floor`` (default half the adhesion well's height: every bead of an
  adhered shell lies higher) are the substrate and are left out. The residual
  of a pixel is vertical, the noise of a height map being in z:

      r_i = h(x_i, y_i) - z_i,

  with h the height of the model's topmost triangle over the (moved) pixel,
  linear on the triangle. A pixel beyond the model's outline (none of its
  triangles lies over it) is measured by the point-to-plane distance to the
  nearest triangle instead (so that the outline can move towards it).
  The pose is a rotation phi about z and a shift (t_x, t_y) of the pixels.

* Silhouette (side view): points (u_k, z_k) on the outline of the shell as
  seen from the side, u horizontal in the image plane (any offset), z above
  the substrate. The model's outline seen along the horizontal direction
  v = (-sin phi, cos phi, 0) is made of its contour edges (an edge whose two
  triangles face opposite ways along v), projected to u = x cos phi +
  y sin phi; the residual of a point is its distance to the nearest projected
  contour edge, a segment, signed by the side of the edge it lies on (not the
  distance to the edge's line: a triangulated outline
  zig-zags, and the line of an edge that crosses the outline passes near
  points far from it). The pose is the viewing angle phi and the
  image's horizontal offset t (the points are moved by u -> u + t). For a
  shell that is symmetric about its axis phi changes nothing; the fit's
  covariance projects the pose out (it needs no inverse of the pose block).

Correspondences (topmost or nearest triangle; nearest contour edge) are found
in NumPy and held fixed for one step, as the point cloud's nearest triangles.
:func:`height_map` and :func:`silhouette` make synthetic measurements of a
shape (for tests, and to try a fit before measuring).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import checks
from .energy import WELL_HEIGHT

__all__ = ["HeightMap", "Silhouette", "height_map", "silhouette"]


@dataclasses.dataclass(frozen=True, eq=False)
class HeightMap:
    """An AFM height map of the upper surface.

    Args:
      x: (nx,) pixel x coordinates, sigma, increasing.
      y: (ny,) pixel y coordinates, sigma, increasing.
      z: (ny, nx) height above the substrate, sigma; NaN where not measured.
      floor: heights at or below it are the substrate (left out of the fit);
        default ``WELL_HEIGHT / 2`` sigma (0.58 sigma for sigma = 1).

    ``points`` is the (M, 3) array of measured shell pixels (x, y, z).
    Construction checks shapes and values and raises ValueError naming them.

    Example:
      >>> m = HeightMap(np.linspace(-1, 1, 41), np.linspace(-1, 1, 41), z)
      >>> result = adhesive_shell.fit(m, mesh)
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    floor: float | None = None

    def __post_init__(self):
        x = checks.real_array(self.x, "height map x")
        y = checks.real_array(self.y, "height map y")
        z = checks.real_array(self.z, "height map z", finite=False)
        for name, v in (("x", x), ("y", y)):
            if v.ndim != 1 or v.size < 2:
                raise ValueError(f"height map {name} must be a 1-D array of at least 2 pixel "
                                 f"coordinates, got shape {v.shape}")
            if np.any(np.diff(v) <= 0):
                raise ValueError(f"height map {name} must be increasing, got {v.tolist()[:6]}...")
        if z.shape != (y.size, x.size):
            raise ValueError(f"height map z must have shape (len(y), len(x)) = "
                             f"({y.size}, {x.size}), got {z.shape}")
        if np.isinf(z).any():
            raise ValueError("height map z has an infinite value; mark unmeasured pixels NaN")
        floor = 0.5 * WELL_HEIGHT if self.floor is None else checks.real(self.floor, "floor")
        measured = z[np.isfinite(z)]
        if measured.size and measured.min() < -1.0:
            raise ValueError(f"height map z has {measured.min()!r}, more than 1 sigma below the "
                             "substrate (z is the height above it)")
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "z", z)
        object.__setattr__(self, "floor", float(floor))
        if len(self.points) < 3:
            raise ValueError(f"height map has {len(self.points)} pixels above floor="
                             f"{self.floor:g}; the shell needs at least 3")

    @property
    def points(self) -> np.ndarray:
        """(M, 3) the measured pixels above the floor: (x, y, z)."""
        X, Y = np.meshgrid(self.x, self.y)
        keep = np.isfinite(self.z) & (np.nan_to_num(self.z, nan=-np.inf) > self.floor)
        return np.stack([X[keep], Y[keep], self.z[keep]], axis=1)


@dataclasses.dataclass(frozen=True, eq=False)
class Silhouette:
    """A side view: points on the shell's outline in the image plane.

    Args:
      points: (K, 2) outline points (u, z), sigma: u horizontal in the image
        (any offset), z the height above the substrate.

    Example:
      >>> result = adhesive_shell.fit(Silhouette(outline), mesh)
    """

    points: np.ndarray

    def __post_init__(self):
        p = checks.real_array(self.points, "silhouette points")
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3:
            raise ValueError(f"silhouette points must have shape (K, 2) with K >= 3: (u, z) in "
                             f"the image plane, got {p.shape}")
        if np.any(p[:, 1] < 0):
            i = int(np.argmax(p[:, 1] < 0))
            raise ValueError(f"silhouette point below the substrate (z is the height above it): "
                             f"row {i} = {p[i].tolist()}")
        object.__setattr__(self, "points", p)


# ---------------------------------------------------------------- synthetic data


def top_surface(x, faces, px, py):
    """For points (px, py): the index of the topmost triangle of shape x over
    each point (-1 where none) and its height there.

    Each point is tested against the triangles whose xy bounding box may hold
    it, found in a grid of squares of side the largest box's (a triangle is
    filed under the square of its box's lower corner, and a point looks in
    its square and the three below and to the left of it), not against every
    triangle: the same answer, ties included (the lowest index among equal
    heights), several times faster on the paper's mesh for a height map's
    pixels, whose correspondences a fit renews hundreds of times."""
    tri = np.asarray(x, dtype=np.float64)[np.asarray(faces)]
    px, py = np.asarray(px, dtype=np.float64), np.asarray(py, dtype=np.float64)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    d = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    ok = np.abs(d) > 1e-14
    d = np.where(ok, d, 1.0)
    m = len(px)
    if m == 0 or not len(tri):
        return np.full(m, -1), np.full(m, -np.inf)
    cand = _box_candidates(tri[:, :, :2], px, py)  # (m, w), -1 padded
    i = np.maximum(cand, 0)
    t, dt = tri[i], d[i]  # (m, w, 3, 3), (m, w)
    ta, ab, ac = t[..., 0, :], t[..., 1, :] - t[..., 0, :], t[..., 2, :] - t[..., 0, :]
    qx, qy = px[:, None] - ta[..., 0], py[:, None] - ta[..., 1]
    l1 = (qx * ac[..., 1] - qy * ac[..., 0]) / dt
    l2 = (qy * ab[..., 0] - qx * ab[..., 1]) / dt
    inside = (cand >= 0) & ok[i] & (l1 >= 0) & (l2 >= 0) & (l1 + l2 <= 1)
    h = np.where(inside, ta[..., 2] + l1 * ab[..., 2] + l2 * ac[..., 2], -np.inf)
    height = h.max(axis=1)
    # The lowest index among equal heights, as argmax over every triangle.
    top = np.where(h == height[:, None], cand, np.iinfo(np.int64).max).min(axis=1)
    return np.where(np.isfinite(height), top, -1), height


def _box_candidates(tri2, px, py):
    """For points (px, py), the triangles (F, 3, 2 in xy) whose bounding box
    may hold each: (M, W) indices, -1 padded. Squares of side h,
    1.001 times the largest box side (so a box spans at most two squares
    each way, with room for rounding); a triangle is filed under the square
    of its box's lower corner, and a point in square (i, j) may lie in the
    boxes filed under (i - 1 or i, j - 1 or j)."""
    lo, hi = tri2.min(axis=1), tri2.max(axis=1)
    h = 1.001 * max(float(np.max(hi - lo)), 1e-12)
    origin = lo.min(axis=0)
    cell = np.floor((lo - origin) / h).astype(np.int64)
    ny = int(cell[:, 1].max()) + 2
    n_cells = (int(cell[:, 0].max()) + 2) * ny
    order, first = _file_by_cell(cell[:, 0] * ny + cell[:, 1], n_cells)
    pi = np.floor((np.stack([px, py], axis=1) - origin) / h).astype(np.int64)
    keys, valid = [], []
    for di in (-1, 0):
        for dj in (-1, 0):
            ci, cj = pi[:, 0] + di, pi[:, 1] + dj
            inside = (ci >= 0) & (cj >= 0) & (ci * ny + cj < n_cells) & (cj < ny)
            keys.append(np.where(inside, ci * ny + cj, 0))
            valid.append(inside)
    return _cell_members(order, first, np.stack(keys, axis=1), np.stack(valid, axis=1))[0]


def _file_by_cell(key, n_cells):
    """Items filed by their cell's key (0 .. n_cells - 1): ``(order,
    first)``, the items of cell c being ``order[first[c]:first[c + 1]]``."""
    order = np.argsort(key, kind="stable")
    return order, np.searchsorted(key[order], np.arange(n_cells + 1))


def _cell_members(order, first, keys, valid=None):
    """For each row of cell keys (M, K) (those ``valid``, all where None),
    the items filed under them (:func:`_file_by_cell`), side by side in a
    row: ``(members (M, W) padded with -1, each row's count (M,))``."""
    count = first[keys + 1] - first[keys]
    if valid is not None:
        count = np.where(valid, count, 0)
    per_row = count.sum(axis=1)
    m = len(keys)
    out = np.full((m, max(int(per_row.max(initial=0)), 1)), -1, np.int64)
    flat = count.ravel()
    total = int(flat.sum())
    if total:
        within = np.arange(total) - np.repeat(np.cumsum(flat) - flat, flat)
        src = order[np.repeat(first[keys].ravel(), flat) + within]
        col = np.arange(total) - np.repeat(np.cumsum(per_row) - per_row, per_row)
        out[np.repeat(np.arange(m), per_row), col] = src
    return out, per_row


def height_map(x, faces, rng=None, *, spacing: float = 0.1, noise: float = 0.0,
               move: bool = True, margin: float = 0.3) -> HeightMap:
    """A synthetic AFM height map of shape ``x``: the topmost triangle's height
    at every pixel of a square grid of the given ``spacing`` (sigma) covering
    the shell and ``margin`` around it, 0 (the substrate) where no triangle
    lies over a pixel, plus N(0, noise) on every height. The shape is first
    turned by a random angle about z and shifted by N(0, 1) sigma in x and y
    (unless ``move`` is False). ``rng``: a ``numpy.random.Generator``."""
    x = np.asarray(x, dtype=np.float64)
    rng = np.random.default_rng(0) if rng is None else rng
    if move:
        phi = rng.uniform(0, 2 * np.pi)
        rot = np.array([[np.cos(phi), -np.sin(phi), 0], [np.sin(phi), np.cos(phi), 0],
                        [0, 0, 1]])
        x = x @ rot.T + np.array([rng.normal(0, 1), rng.normal(0, 1), 0.0])
    lo, hi = x[:, :2].min(axis=0) - margin, x[:, :2].max(axis=0) + margin
    gx = np.arange(lo[0], hi[0] + spacing / 2, spacing)
    gy = np.arange(lo[1], hi[1] + spacing / 2, spacing)
    X, Y = np.meshgrid(gx, gy)
    top, h = top_surface(x, faces, X.ravel(), Y.ravel())
    z = np.where(top >= 0, h, 0.0).reshape(X.shape)
    if noise:
        z = z + rng.normal(0, noise, z.shape)
    return HeightMap(gx, gy, z)


def edges(faces):
    """Interior edges of a closed triangulation: (E, 2) bead pairs and (E, 2)
    the two faces on each."""
    faces = np.asarray(faces)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    f = np.tile(np.arange(len(faces)), 3)
    key = np.sort(e, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, f = key[order], f[order]
    # In a closed manifold mesh every edge is met exactly twice.
    return key[0::2], np.stack([f[0::2], f[1::2]], axis=1)


def silhouette(x, faces, rng=None, *, levels: int = 60, noise: float = 0.0,
               angle: float | None = None, offset: float | None = None) -> Silhouette:
    """A synthetic side view of shape ``x``: seen along v = (-sin phi, cos phi,
    0), at each of ``levels`` heights between the shape's lowest and highest
    points the outline's two extreme u = x cos phi + y sin phi (over the
    intersections of the mesh's edges with that height), plus N(0, noise) on
    u and z; u shifted by ``offset``. phi (``angle``) and the offset are
    random unless given."""
    x = np.asarray(x, dtype=np.float64)
    rng = np.random.default_rng(0) if rng is None else rng
    phi = rng.uniform(0, 2 * np.pi) if angle is None else float(angle)
    t = rng.normal(0, 1) if offset is None else float(offset)
    u = x[:, 0] * np.cos(phi) + x[:, 1] * np.sin(phi)
    e, _ = edges(faces)
    za, zb = x[e[:, 0], 2], x[e[:, 1], 2]
    out = []
    span = x[:, 2].max() - x[:, 2].min()
    for z in np.linspace(x[:, 2].min() + 1e-3 * span, x[:, 2].max() - 1e-3 * span, levels):
        cross = (za - z) * (zb - z) <= 0
        s = (z - za[cross]) / np.where(zb[cross] == za[cross], 1.0, zb[cross] - za[cross])
        uc = u[e[cross, 0]] + s * (u[e[cross, 1]] - u[e[cross, 0]])
        out += [(uc.min(), z), (uc.max(), z)]
    p = np.asarray(out) + np.array([t, 0.0])
    if noise:
        p = p + rng.normal(0, noise, p.shape)
    p[:, 1] = np.maximum(p[:, 1], 0.0)
    return Silhouette(p)


def contour(x, faces, edge_list, edge_faces, phi):
    """The contour edges of shape x (N, 3) seen along v = (-sin phi, cos phi,
    0): the edges whose two triangles face opposite ways along v (their
    indices into ``edge_list``), and their end points projected to the image
    plane (u, z), u = x cos phi + y sin phi: (C, 2, 2)."""
    tri = x[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    facing = -n[:, 0] * np.sin(phi) + n[:, 1] * np.cos(phi)
    found = np.flatnonzero(np.sign(facing[edge_faces[:, 0]]) != np.sign(facing[edge_faces[:, 1]]))
    q = np.stack([x[:, 0] * np.cos(phi) + x[:, 1] * np.sin(phi), x[:, 2]], axis=1)
    return found, q[edge_list[found]]


def nearest_segment(seg, pts):
    """For points (K, 2), the nearest of the segments (C, 2, 2) by
    point-to-segment distance: (index (K,), squared distance (K,))."""
    d2 = _segment_distance2(pts[:, None], seg[None, :, 0], seg[None, :, 1])
    k = np.argmin(d2, axis=1)
    return k, d2[np.arange(len(pts)), k]


def _dot(u, v):
    """sum(u * v, -1) over a short last axis (2 or 3), component by
    component: the same sums in the same order as ``np.sum``, whose
    reduction over so short an axis costs several times the arithmetic."""
    out = u[..., 0] * v[..., 0]
    for i in range(1, u.shape[-1]):
        out = out + u[..., i] * v[..., i]
    return out


def _segment_distance2(p, a, b):
    """Squared distance of points p (..., d) to segments a-b (..., d)."""
    ab = b - a
    t = np.clip(_dot(p - a, ab) / np.maximum(_dot(ab, ab), 1e-300), 0.0, 1.0)
    d = p - (a + t[..., None] * ab)
    return _dot(d, d)


#: Points per block of :func:`nearest_triangle`.
_BLOCK = 4096


def _centre_distance2(pts, centres):
    """Squared distances (M, C) of points (M, 3) to centres (C, 3), one
    component at a time (faster than (M, C, 3) at once, the same sums)."""
    d2 = 0.0
    for i in range(3):
        d = pts[:, i, None] - centres[None, :, i]
        d2 = d2 + d * d
    return d2


def _nearest_centres(centres, tri, pts, k):
    """The k triangles with the nearest centres to each point (M, k), sorted
    by index: the k nearest among every centre, found in a grid of cubes of
    side h (1.5 mean edge lengths) over the centres. A point's candidates are
    the centres in its cube and the 26 around it, which hold every centre
    within h of it; where the k-th nearest of those is farther than h (a
    point far from the surface) the point is looked up among all centres."""
    m, n = len(pts), len(centres)
    if n <= k:
        return np.broadcast_to(np.arange(n), (m, n)).copy()
    cand = np.zeros((m, k), np.int64)
    exact = np.zeros(m, bool)
    if n > 4 * k and m:
        edge = np.sqrt(_dot(tri[:, 1] - tri[:, 0], tri[:, 1] - tri[:, 0])).mean()
        h = 1.5 * edge
        lo = centres.min(axis=0)
        dims = np.floor((centres.max(axis=0) - lo) / h).astype(np.int64) + 3  # a margin cube
        cell = np.floor((centres - lo) / h).astype(np.int64) + 1
        order, first = _file_by_cell((cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2],
                                     int(dims.prod()))
        pc = np.floor((pts - lo) / h).astype(np.int64) + 1
        inside = np.all((pc >= 1) & (pc <= dims - 2), axis=1)
        pc = np.clip(pc, 1, dims - 2)
        off = np.stack(np.meshgrid(*([np.arange(-1, 2)] * 3), indexing="ij"),
                       axis=-1).reshape(-1, 3)
        nb = pc[:, None, :] + off[None]  # (M, 27, 3)
        nkey = (nb[..., 0] * dims[1] + nb[..., 1]) * dims[2] + nb[..., 2]
        # Each point's centres from its 27 cubes, side by side in a row (padded).
        idx, per_point = _cell_members(order, first, nkey)
        if per_point.max() >= k:
            diff = pts[:, None, :] - centres[idx]
            d2 = np.where(idx >= 0, _dot(diff, diff), np.inf)
            part = np.argpartition(d2, k - 1, axis=1)[:, :k]
            rows = np.arange(m)[:, None]
            cand = idx[rows, part]
            exact = inside & (d2[rows, part].max(axis=1) <= h * h)
    if not exact.all():
        far = np.flatnonzero(~exact)
        cand[far] = np.argpartition(_centre_distance2(pts[far], centres), k - 1, axis=1)[:, :k]
    return np.sort(cand, axis=1)


def nearest_triangle(x, faces, pts, candidates: int = 8):
    """For points (M, 3), the index of the triangle of shape x (N, 3) nearest
    to each by exact point-to-triangle distance, among the ``candidates``
    triangles with the nearest centres (the nearest triangle is among them
    unless the triangles differ in size by far more than a mesh's do).

    The nearest centres are looked up in a grid of cubes over the centres
    (:func:`_nearest_centres`), not among every triangle: the same
    candidates, found several times faster (a fit renews its
    correspondences hundreds of times)."""
    tri = np.asarray(x, dtype=np.float64)[np.asarray(faces)]
    pts = np.asarray(pts, dtype=np.float64)
    if len(pts) > _BLOCK:  # bounded memory: (block, candidates) arrays
        return np.concatenate([nearest_triangle(x, faces, pts[i:i + _BLOCK], candidates)
                               for i in range(0, len(pts), _BLOCK)])
    centres = tri.mean(axis=1)
    k = min(candidates, len(tri))
    cand = _nearest_centres(centres, tri, pts, k)
    t = tri[cand]  # (M, k, 3, 3)
    a, b, c = t[..., 0, :], t[..., 1, :], t[..., 2, :]
    p = pts[:, None, :]
    n = np.cross(b - a, c - a)
    nn = np.maximum(_dot(n, n), 1e-300)
    # Barycentric coordinates of the projection of p onto each plane.
    w_b = _dot(np.cross(p - a, c - a), n) / nn
    w_c = _dot(np.cross(b - a, p - a), n) / nn
    inside = (w_b >= 0) & (w_c >= 0) & (w_b + w_c <= 1)
    plane2 = _dot(p - a, n) ** 2 / nn
    edge2 = np.minimum(np.minimum(_segment_distance2(p, a, b), _segment_distance2(p, b, c)),
                       _segment_distance2(p, c, a))
    dist2 = np.where(inside, plane2, edge2)
    return cand[np.arange(len(pts)), np.argmin(dist2, axis=1)]
