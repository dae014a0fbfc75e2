"""Pure geometry of a triangulated shell: lengths, normals, areas.

Every function takes bead positions ``x`` of shape (N, 3) and integer topology
from :class:`~adhesive_shell.mesh.Mesh`, and is a pure JAX function. The
``safe_*`` helpers keep values *and gradients* finite at degenerate inputs (a
zero-length spring, a zero-area triangle), where the naive ``v / |v|`` would put
NaN into every gradient that touches it.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["dot3", "safe_norm", "safe_normalize", "edge_vectors", "edge_lengths",
           "face_cross", "face_normals", "face_areas", "bead_areas"]


def dot3(u, v):
    """Row-wise dot product of (..., 3) arrays, written out component by component.

    XLA:CPU hands a size-3 ``sum(axis=-1)`` to a generic reduction kernel that
    costs more than the rest of the energy; three multiply-adds fuse instead.
    """
    return u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1] + u[..., 2] * v[..., 2]


def safe_norm(v, axis=-1, keepdims=False):
    """Euclidean norm along ``axis`` whose gradient is 0, not NaN, at v = 0."""
    if axis in (-1, v.ndim - 1) and v.shape[-1] == 3:
        sq = dot3(v, v)
        sq = sq[..., None] if keepdims else sq
    else:
        sq = jnp.sum(v * v, axis=axis, keepdims=keepdims)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1)), 0)


def safe_normalize(v, axis=-1):
    """Return ``(v / |v|, |v|)``; a zero vector maps to the zero vector."""
    norm = safe_norm(v, axis=axis, keepdims=True)
    unit = v / jnp.where(norm > 0, norm, 1)
    return unit, jnp.squeeze(norm, axis)


def edge_vectors(x, edges):
    """(E, 3) vectors from each spring's first bead to its second."""
    return x[edges[:, 1]] - x[edges[:, 0]]


def edge_lengths(x, edges):
    """(E,) spring lengths of the springs ``edges`` (E, 2) at x (N, 3), sigma."""
    return safe_norm(edge_vectors(x, edges))


def face_cross(x, faces):
    """(F, 3) cross products (b - a) x (c - a): twice the area times the normal."""
    a, b, c = x[faces[:, 0]], x[faces[:, 1]], x[faces[:, 2]]
    return jnp.cross(b - a, c - a)


def face_normals(x, faces):
    """(F, 3) unit outward normals; zero for a degenerate (zero-area) triangle,
    with zero derivative there.

    A zero-area triangle has no normal; taking it to be 0 and holding it there
    is the convention of the hand-written bending gradient (energy.Bending),
    so autodiff of ``Bending.energy`` agrees with it on degenerate input too.
    (``safe_normalize`` alone would give the derivative of ``v / 1`` there, a
    unit-dependent artefact.) The outer ``where`` is here rather than in
    ``safe_normalize``: there it would change how XLA compiles the
    hand-written gradients, and with it the last bits of every relaxation.
    """
    unit, norm = safe_normalize(face_cross(x, faces))
    return jnp.where((norm > 0)[..., None], unit, 0)


def face_areas(x, faces):
    """(F,) areas of the triangles ``faces`` (F, 3) at x (N, 3), sigma^2."""
    return 0.5 * safe_norm(face_cross(x, faces))


def bead_areas(x, faces):
    """(N,) area attributed to each bead: a third of each adjacent triangle."""
    areas = face_areas(x, faces) / 3
    return jnp.zeros(x.shape[0], areas.dtype).at[faces.reshape(-1)].add(
        jnp.repeat(areas, 3))
