"""Observables of a relaxed shell (docs/model.md).

The array functions (``inertia_tensor``, ``asphericity``, ``indentation``) are
pure JAX and work on (..., N, 3) batches. The shape analysis (``contact``,
``classify``, ``observe``) is NumPy: it runs once per relaxed shape and returns
plain numbers.

Definitions (all lengths in sigma; ``L0`` is the mesh's mean spring length):

* Inertia tensor, eq. (4): ``I = 1/(2N^2) sum_ij (r_i - r_j)(r_i - r_j)^T``,
  which equals the covariance of the bead positions (computed in O(N)).
* Asphericity, eq. (5), from the eigenvalues l1 <= l2 <= l3 of I.
* Indentation ``H = 2R - (z_max - z_min)``, reported as H/R (our reading of
  the paper's inset: how much height the shell has lost). On a mesh without
  beads at both poles, 2R is replaced by the undeformed mesh's own height, so
  that the undeformed shell has H = 0 exactly.
* Contact: bead i is in contact when ``z_i < 2^(2/9) sigma``, the minimum of
  the adhesion well: below it the substrate pushes the bead up. Because the
  z^-3 attraction reaches the whole shell (R = 0.75 sigma), its pull presses
  the lowest beads deep into the repulsive core (to z ~ 1.0 sigma), so even a
  nearly undeformed stiff sphere has a sizeable patch of beads in contact.
  Contact area: the beads' shares (a third of each adjacent triangle).
* Ring or disc: the *centre* of the bottom is the lowest bead within one
  spring length of the vertical axis through the shell's centre of mass, and
  ``centre_lift = z_centre - z_min``. The contact is a ring when the centre is
  lifted above the lowest (contact) beads by more than ``RING_LIFT * L0``, a
  tenth of a spring: the inverted cap of a buckled shell rises inside the
  contact ring. This is geometry, not the contact threshold: the repulsive
  core is 1.6 springs deep, and a shallow inverted cap can have its centre
  lifted by a whole spring while still inside it (seen at C_s = 300,
  C_b = 4.8 on the "up" branch), so "the centre is not in contact" would call
  such a buckled shell a disc.
* Shape class: (a) "sphere" when ``H < SPHERE_H * L0`` (flattened by less
  than a quarter of a spring: no row of beads is flattened); otherwise (b)
  "disc" unless the contact is a ring; a ring is (c) "ring", or (d) "polygon"
  when its bending strip is polygonal (below).
* Ridges: the bending strip is located by the *excess* bending energy of each
  hinge over its value in the undeformed sphere, positive part, placed at the
  hinge (edge) midpoint. For each m = 2..8 we take the weighted angular
  harmonic ``a_m = |sum_h w_h r_h exp(i m theta_h)| / sum_h w_h r_h`` about the
  strip's weighted centre (r, theta: polar coordinates in the x-y plane). The
  dominant m >= 3 is the candidate ridge count k, and the strip counts as a
  polygon when ``a_k`` is at least half of the same harmonic for a uniform
  weight along the outline of a regular k-gon: the strip is then closer to a
  k-gon than to a circle. The threshold is that midpoint and nothing else.
* Effective thickness ``h = sqrt(8 C_b L0^2 / C_s)`` (paper's continuum mapping).
* Bending strip (``bending_strip``; the w and r of the paper's eq. 7): the
  same excess hinge bending energy as for the ridges, weights ``w_h``, at the
  hinge midpoints; ``rho_h`` their distance from the vertical axis through
  the weighted centre. The strip radius is the weighted mean
  ``r = sum w rho / sum w`` and its width ``w = sqrt(12 var_w(rho))``, the
  width of a uniform annulus with the same radial variance.
* Contact size ``d`` (eq. 6): ``d = sqrt(S / pi)`` from the contact area S,
  the radius of a disc of that area.
* Self-intersection (``observe``'s ``self_intersections``): the number of
  pairs of triangles sharing no bead that cross each other
  (``selfcontact.self_intersections``); ``self_intersecting`` is whether
  there is any. A scene without self-avoidance (the paper's) does not stop
  the surface passing through itself, so every observed shape says whether it
  did.
* Per-bead energies (``bead_energies``, for colouring pictures): each
  spring's energy split half to each end bead, each hinge's split in equal
  quarters over its four beads (the two on the shared edge and the two
  opposite it), each bead's adhesion its own. They sum to E_s, E_b and W.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import checks, geometry
from .energy import WELL_HEIGHT, Params, adhesion_potential
from .mesh import Mesh
from .selfcontact import self_intersections

__all__ = ["inertia_tensor", "asphericity", "indentation", "contact", "ridge_spectrum",
           "classify", "observe", "effective_thickness", "bending_strip", "bead_energies",
           "SHAPE_CLASSES", "shape_distance", "tilt",
           "SPHERE_H", "RING_LIFT", "POLYGON_FRACTION"]

SPHERE_H = 0.25
RING_LIFT = 0.1
POLYGON_FRACTION = 0.5
SHAPE_CLASSES = {"a": "sphere", "b": "disc", "c": "ring", "d": "polygon"}
_HARMONICS = tuple(range(2, 9))


def _array_shape(x, name="x"):
    """A (..., N, 3) array for the traceable observables: only the (static)
    shape is checked, so they still work on tracers inside jit/grad/vmap."""
    shape = np.shape(x)
    dtype = x.dtype if hasattr(x, "dtype") else np.asarray(x).dtype
    if len(shape) < 2 or shape[-1] != 3 or shape[-2] < 1:
        raise ValueError(f"{name} must have shape (..., N, 3), got shape {shape}")
    if not np.issubdtype(dtype, np.floating):
        raise ValueError(f"{name} must be a float array, got dtype {dtype}")
    return jnp.asarray(x)


def _one_shape(x, mesh, sigma=1.0):
    """(N, 3) float64 positions of one shape on ``mesh`` (NumPy analyses)."""
    checks.instance(mesh, Mesh, "mesh")
    checks.real(sigma, "sigma", minimum=0)
    x = checks.float_array(x, "x", (mesh.n_beads, 3))
    if x.ndim != 2:
        raise ValueError(f"x must be one shape ({mesh.n_beads}, 3), got shape {x.shape}")
    return x


def inertia_tensor(x):
    """(..., 3, 3) inertia tensor of eq. (4) (sigma^2) of positions ``x``
    (..., N, 3): the covariance of the positions."""
    x = _array_shape(x)
    c = x - jnp.mean(x, axis=-2, keepdims=True)
    return jnp.einsum("...ip,...iq->...pq", c, c) / x.shape[-2]


def asphericity(x):
    """(...) Delta of eq. (5) (dimensionless) of positions ``x`` (..., N, 3);
    0 for an isotropic shape, 1 for a rod."""
    lam = jnp.linalg.eigvalsh(inertia_tensor(x))
    l1, l2, l3 = lam[..., 0], lam[..., 1], lam[..., 2]
    # l1^2 + l2^2 + l3^2 - (l1 l2 + l2 l3 + l3 l1), written as a sum of squares
    # so that a nearly isotropic shape does not lose Delta to cancellation.
    num = 0.5 * ((l1 - l2) ** 2 + (l2 - l3) ** 2 + (l3 - l1) ** 2)
    return num / (l1 + l2 + l3) ** 2


def shape_distance(x, y):
    """(...) A distance (sigma) between shapes ``x`` and ``y`` (..., N, 3) that
    ignores which bead is which and the rigid motions the substrate allows
    (translations along it, rotations about its normal):

        d = sqrt(mean_i (z_(i)(x) - z_(i)(y))^2 + mean_i (r_(i)(x) - r_(i)(y))^2)

    with z_(i) the bead heights sorted and r_(i) the beads' sorted distances
    from the vertical axis through the centroid. Zero for a shape and its copy
    turned by a symmetry of the mesh (the beads relabelled), which a bead by
    bead RMS, even after the best rigid motion, calls different; the sweeps
    call two minima the same below ``transition.SAME_SHAPE``.

    Example:
      >>> shape_distance(x, x[::-1])   # 0.0: the same shape, beads reordered  # doctest: +SKIP
    """
    x, y = _array_shape(x), _array_shape(y, "y")

    def invariants(a):
        r = jnp.linalg.norm(a[..., :2] - jnp.mean(a[..., :2], axis=-2, keepdims=True), axis=-1)
        return jnp.sort(a[..., 2], axis=-1), jnp.sort(r, axis=-1)

    (zx, rx), (zy, ry) = invariants(x), invariants(y)
    return jnp.sqrt(jnp.mean((zx - zy) ** 2, axis=-1) + jnp.mean((rx - ry) ** 2, axis=-1))


def tilt(x):
    """(...) How lopsided a shape (..., N, 3) is about the vertical axis
    through its centroid: the height dipole

        |sum_i (z_i - zbar) (rho_i - rhobar)| / (N * Rg^2)

    (rho the horizontal position, Rg^2 the mean squared horizontal distance
    from the centroid; dimensionless). Zero for an axisymmetric shape up to
    the lattice's own asymmetry; it tells a lopsided ring from a symmetric
    one of the same class (the symmetry-breaking windows of
    :func:`~adhesive_shell.transition.coexistence_windows`)."""
    x = _array_shape(x)
    c = x - jnp.mean(x, axis=-2, keepdims=True)
    dipole = jnp.sum(c[..., 2:3] * c[..., :2], axis=-2)
    rg2 = jnp.mean(jnp.sum(c[..., :2] ** 2, axis=-1), axis=-1)
    return jnp.linalg.norm(dipole, axis=-1) / (x.shape[-2] * rg2)


def indentation(x, radius, rest_height=None):
    """(...) H/R (dimensionless) of positions ``x`` (..., N, 3), sigma units,
    with H = rest_height - (z_max - z_min) and R = ``radius`` (sigma).

    ``rest_height`` is the height of the undeformed mesh as oriented
    (``Mesh.rest_height``); it defaults to 2R, which it equals whenever beads
    sit at both poles (the paper's nu = 9 mesh, face- or vertex-down).
    """
    for name, value in (("radius", radius), ("rest_height", rest_height)):
        if value is not None and not isinstance(value, jax.core.Tracer):
            arr = checks.real_array(value, name)
            if np.any(arr <= 0):
                raise ValueError(f"{name} must be > 0, got {name}={value!r}")
    z = _array_shape(x)[..., 2]
    ref = 2 * radius if rest_height is None else rest_height
    return (ref - (jnp.max(z, axis=-1) - jnp.min(z, axis=-1))) / radius


@functools.lru_cache(maxsize=8)
def _hinge_beads(mesh):
    """(E, 4) int: for each hinge the two beads of its shared edge and the two
    opposite them (hinge n is the pair of triangles sharing spring n)."""
    faces = np.asarray(mesh.faces)
    edges = np.asarray(mesh.edges)
    hinges = np.asarray(mesh.hinges)
    edge_sum = edges.sum(axis=1)
    wings = [faces[hinges[:, k]].sum(axis=1) - edge_sum for k in (0, 1)]
    return np.stack([edges[:, 0], edges[:, 1], wings[0], wings[1]], axis=1).astype(np.int32)


def bead_energies(x, params: Params, mesh) -> dict:
    """Each bead's share of the paper's three energies, for one shape.

    Args:
      x: (N, 3) bead positions, sigma units.
      params: scalar :class:`~adhesive_shell.energy.Params`.
      mesh: the shell's :class:`~adhesive_shell.mesh.Mesh`.

    Returns:
      dict with ``"E_s"``, ``"E_b"``, ``"W"``, each an (N,) array in eps
      units: every spring's energy (eq. 1) split half to each end bead, every
      hinge's (eq. 2) in quarters over its four beads, every bead's adhesion
      (eq. 3) its own. Each sums over the beads to the term's energy. Divide
      by :func:`~adhesive_shell.geometry.bead_areas` for an energy per area
      (eps/sigma^2).
    """
    x = jnp.asarray(x)
    params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, x.dtype), params)
    return _bead_energies(x, params, mesh.astype(x.dtype))


@functools.partial(jax.jit, static_argnames=("mesh",))
def _bead_energies(x, params, mesh):
    # Jitted with the mesh static: one compilation instead of one per eager op.
    n = x.shape[0]
    edges = jnp.asarray(mesh.edges)
    strain = geometry.edge_lengths(x, edges) / jnp.asarray(mesh.rest_lengths, x.dtype) - 1
    spring = 0.5 * params.C_s * strain * strain
    e_s = jnp.zeros(n, x.dtype).at[edges.reshape(-1)].add(jnp.repeat(0.5 * spring, 2))
    normals = geometry.face_normals(x, jnp.asarray(mesh.faces))
    hinges = jnp.asarray(mesh.hinges)
    diff = normals[hinges[:, 0]] - normals[hinges[:, 1]]
    hinge = 0.5 * params.C_b * geometry.dot3(diff, diff)
    e_b = jnp.zeros(n, x.dtype).at[jnp.asarray(_hinge_beads(mesh)).reshape(-1)].add(
        jnp.repeat(0.25 * hinge, 4))
    return {"E_s": e_s, "E_b": e_b, "W": adhesion_potential(x[:, 2], params.eps, params.sigma)}


def effective_thickness(C_s, C_b, mean_spring_length):
    """Effective thickness h = (8 C_b L0^2 / C_s)^(1/2), sigma units, with L0 =
    ``mean_spring_length`` (sigma); C_s, C_b (eps) scalars or arrays."""
    Params.create(C_s, C_b)  # the constants' one rule
    checks.real(mean_spring_length, "mean_spring_length", minimum=0)
    return np.sqrt(8 * np.asarray(C_b) * mean_spring_length ** 2 / np.asarray(C_s))


def contact(x, mesh, sigma=1.0):
    """Contact analysis of one shape ``x`` (N, 3), sigma units, on ``mesh``;
    beads below 2^(2/9) ``sigma`` are in contact.

    Returns a dict: ``mask`` (N,) bool, ``n_contact``, ``area`` (sigma^2),
    ``radius`` (largest xy distance of a contact bead from the centre axis),
    ``centre_lift`` (sigma) and ``is_ring``.
    """
    x = _one_shape(x, mesh, sigma)
    L0 = float(np.mean(np.asarray(mesh.rest_lengths)))
    z = x[:, 2]
    well = WELL_HEIGHT * float(sigma)
    mask = z < well
    rxy = np.linalg.norm(x[:, :2] - x[:, :2].mean(axis=0), axis=1)
    on_axis = rxy <= L0
    z_centre = float(z[on_axis].min()) if on_axis.any() else float(z.min())
    lift = z_centre - float(z.min())
    areas = np.asarray(geometry.bead_areas(x, np.asarray(mesh.faces)))
    return dict(mask=mask, n_contact=int(mask.sum()), area=float(areas[mask].sum()),
                radius=float(rxy[mask].max()) if mask.any() else 0.0,
                centre_lift=lift, is_ring=bool(mask.any() and lift > RING_LIFT * L0))


@functools.lru_cache(maxsize=None)
def _regular_polygon_harmonic(k: int) -> float:
    """a_k for uniform weight along the outline of a regular k-gon."""
    t = np.linspace(0, 1, 4000, endpoint=False)
    corners = np.exp(2j * np.pi * np.arange(k + 1) / k)
    pts = np.concatenate([corners[i] + (corners[i + 1] - corners[i]) * t for i in range(k)])
    r, theta = np.abs(pts), np.angle(pts)
    return float(np.abs(np.sum(r * np.exp(1j * k * theta))) / np.sum(r))


@functools.lru_cache(maxsize=8)
def _rest_hinge_energy(mesh):
    # Meshes hash by content; a phase diagram classifies every grid point on one mesh.
    x = np.asarray(mesh.rest_positions, dtype=np.float64)
    return _hinge_energy(x, mesh)


def _hinge_energy(x, mesh):
    n = np.asarray(geometry.face_normals(x, np.asarray(mesh.faces)))
    h = np.asarray(mesh.hinges)
    d = n[h[:, 0]] - n[h[:, 1]]
    return 0.5 * np.sum(d * d, axis=1)  # per unit C_b


def ridge_spectrum(x, mesh):
    """Angular harmonics a_m (m = 2..8) of the excess bending energy. Returns
    ``(harmonics dict m -> a_m, k, polygon_score)`` where ``polygon_score`` is
    ``a_k`` divided by the regular k-gon's value (>= POLYGON_FRACTION: polygon)."""
    x = _one_shape(x, mesh)
    w = np.maximum(_hinge_energy(x, mesh) - _rest_hinge_energy(mesh), 0)
    e = np.asarray(mesh.edges)
    mid = 0.5 * (x[e[:, 0]] + x[e[:, 1]])
    if w.sum() <= 0:
        return {m: 0.0 for m in _HARMONICS}, 0, 0.0
    centre = (w[:, None] * mid[:, :2]).sum(axis=0) / w.sum()
    rel = mid[:, :2] - centre
    r, theta = np.hypot(rel[:, 0], rel[:, 1]), np.arctan2(rel[:, 1], rel[:, 0])
    norm = np.sum(w * r)
    harm = {m: float(np.abs(np.sum(w * r * np.exp(1j * m * theta))) / norm)
            for m in _HARMONICS}
    k = max((m for m in harm if m >= 3), key=lambda m: harm[m])
    return harm, k, harm[k] / _regular_polygon_harmonic(k)


def bending_strip(x, mesh):
    """Radius ``r`` and width ``w`` (sigma) of the bending strip (module docstring).

    Returns ``(r, w)``; ``(0.0, 0.0)`` when no hinge bends more than at rest.
    """
    x = np.asarray(x, dtype=np.float64)
    w = np.maximum(_hinge_energy(x, mesh) - _rest_hinge_energy(mesh), 0)
    if w.sum() <= 0:
        return 0.0, 0.0
    e = np.asarray(mesh.edges)
    mid = 0.5 * (x[e[:, 0]] + x[e[:, 1]])
    centre = (w[:, None] * mid[:, :2]).sum(axis=0) / w.sum()
    rho = np.linalg.norm(mid[:, :2] - centre, axis=1)
    r = float(np.sum(w * rho) / w.sum())
    var = float(np.sum(w * (rho - r) ** 2) / w.sum())
    return r, float(np.sqrt(12 * var))


def classify(x, mesh, sigma=1.0):
    """Shape class of one relaxed shape ``x`` (N, 3), sigma units, on ``mesh``
    (adhesion length ``sigma``). Returns ``(letter, ridges, details)``:
    letter in "abcd" (see SHAPE_CLASSES), ridges k for class d (else 0)."""
    x = _one_shape(x, mesh, sigma)
    L0 = float(np.mean(np.asarray(mesh.rest_lengths)))
    R = float(np.asarray(mesh.radius))
    H = float(indentation(x, R, mesh.rest_height)) * R
    c = contact(x, mesh, sigma)
    harm, k, score = ridge_spectrum(x, mesh)
    details = dict(contact=c, harmonics=harm, polygon_score=score, candidate_k=k)
    if H < SPHERE_H * L0:
        return "a", 0, details
    if not c["is_ring"]:
        return "b", 0, details
    if score >= POLYGON_FRACTION:
        return "d", k, details
    return "c", 0, details


def observe(relaxation, mesh):
    """All observables of a relaxed shell, as a dict of plain Python values:
    energies (eps), Delta and H/R (dimensionless), contact area (sigma^2) and
    radius (sigma), shape class, ridges, solver status; ``contact_mask`` (N,).

    Args:
      relaxation: a :class:`~adhesive_shell.solve.Relaxation`, unbatched or
        batched.
      mesh: the mesh it was relaxed on.

    Returns:
      for an unbatched relaxation, one dict; for a batch of shape (K,), a list
      of K dicts, member i's at ``[i]``; for a batch of shape (S, B), a list
      of S lists of B dicts (``out[i][j]`` is ``relaxation[i, j]``'s), and so
      on: nested lists with the batch's shape.

    A member that did not converge still gets its observables (of the shape
    where the solver stopped; its ``converged`` is False and ``message``
    says why), and a ``RuntimeWarning`` says how many did not converge.
    """
    from .solve import Relaxation

    r = checks.instance(relaxation, Relaxation, "relaxation")
    checks.instance(mesh, Mesh, "mesh")
    checks.float_array(r.positions, "relaxation.positions", (mesh.n_beads, 3))
    batch = np.shape(r.E_tot)
    converged = np.asarray(r.converged, bool)
    if not converged.all():
        import warnings

        what = ("the relaxation did not converge" if not batch else
                f"{int((~converged).sum())} of {converged.size} members of the batch did "
                "not converge")
        from .optim import message_reason

        message = message_reason(r.message) if not batch else ""
        reason = f" ({message})" if message else ""
        warnings.warn(f"observe: {what}{reason}; their observables describe the shape where "
                      "the solver stopped (see 'converged' and 'message')", RuntimeWarning,
                      stacklevel=2)
    if batch:
        def nested(index):
            if len(index) == len(batch):
                return _observe_one(_member(r, index, batch), mesh)
            return [nested((*index, i)) for i in range(batch[len(index)])]
        return nested(())
    return _observe_one(r, mesh)


def _member(r, index, batch):
    """Member ``index`` of a batched Relaxation whose params may have a
    smaller (broadcastable) shape than the batch, e.g. one Params for many starts."""
    import dataclasses

    params = r.params
    shape = tuple(np.shape(params.C_s))
    member = dataclasses.replace(r, params=None)[index]
    if shape:
        tail = index[len(batch) - len(shape):]
        params = params[tuple(0 if n == 1 else i for i, n in zip(tail, shape))]
    return dataclasses.replace(member, params=params)


def _observe_one(r, mesh):
    x = _one_shape(r.positions, mesh)
    p = r.params
    sigma = float(p.sigma)
    R = float(np.asarray(mesh.radius))
    L0 = float(np.mean(np.asarray(mesh.rest_lengths)))
    letter, ridges, det = classify(x, mesh, sigma)
    lam = np.linalg.eigvalsh(np.asarray(inertia_tensor(x)))
    c = det["contact"]
    h = float(effective_thickness(float(p.C_s), float(p.C_b), L0))
    crossings = self_intersections(x, mesh.faces)
    strip_r, strip_w = bending_strip(x, mesh)
    out = {
        "C_s": float(p.C_s), "C_b": float(p.C_b), "eps": float(p.eps), "sigma": sigma,
        **{k: float(v) for k, v in r.energies.items()}, "E_tot": float(r.E_tot),
        "Delta": float(asphericity(x)), "inertia_eigenvalues": lam.tolist(),
        "H_over_R": float(indentation(x, R, mesh.rest_height)), "n_contact": c["n_contact"],
        "contact_area": c["area"], "contact_radius": c["radius"],
        "centre_lift": c["centre_lift"], "contact_mask": c["mask"], "contact_shape": "ring" if c["is_ring"] else "disc",
        "shape_class": letter, "shape_name": SHAPE_CLASSES[letter], "ridges": ridges,
        "polygon_score": det["polygon_score"], "thickness_h": h, "h_over_R": h / R,
        "contact_size_d": float(np.sqrt(c["area"] / np.pi)),
        "strip_radius_r": strip_r, "strip_width_w": strip_w,
        "self_intersections": int(len(crossings)), "self_intersecting": bool(len(crossings)),
        "converged": bool(r.converged), "status": int(r.status), "message": r.message,
        "iterations": int(r.iterations), "n_evals": int(r.n_evals),
        "max_grad": float(r.max_grad),
    }
    return out
