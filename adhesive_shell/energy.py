"""Energies of the shell and the scene that composes them.

Contract
--------
A *term* is a frozen (hashable, hence jit-static) dataclass with

* ``name``: the key of its energy in results (``"E_s"``, ``"E_b"``, ``"W"``);
* ``energy(x, params, mesh) -> ()``: a pure JAX function, differentiable in
  ``x`` (N, 3) and in ``params`` to any order (used for Hessians and implicit
  differentiation);
* ``value_and_grad(x, params, mesh) -> ((), (N, 3))``: the same energy and its
  gradient in ``x``. The built-in terms implement it by hand with gathers only
  (no scatter-adds), which is several times faster on CPUs than autodiff of
  ``energy``; the two are tested against each other and against finite
  differences. Terms that do not define it get ``jax.value_and_grad(energy)``.

A :class:`Scene` is a tuple of terms. Its energy is the sum of its terms, and a
term that is not in the scene is not evaluated at all: it never enters the
traced computation (no zero weights). The paper's scene is
``PAPER_SCENE = Scene((Stretching(), Bending(), Adhesion()))``.

Optional terms for scenes beyond the paper: :class:`Floor` (repulsive, not
adhesive), :class:`Plate` (from above, at a prescribed height, with its force
read out), :class:`PointForce`, :class:`Pressure` and :class:`SelfAvoidance`
(bead-bead, neighbour list rebuilt by ``relax``). Their array parameters
(plate height, force, pressure) live in ``Params.extra`` (see the comment
above :func:`wall_potential` for why); a term may define ``feasible(x, params,
mesh)`` (a hard constraint for the line search) and ``check_start``.

Parameters are a :class:`Params` pytree of arrays (``C_s, C_b, eps, sigma``), so
a grid of parameters is the same pytree with a leading axis and ``jax.vmap``
needs no special code. Units: lengths in sigma, energies in eps (docs/model.md).

Equations (Tamura, Komura, Kato):

* (1) ``E_s = sum_n (1/2) C_s ((L_n - L0_n) / L0_n)^2``
* (2) ``E_b = sum_(a,b) (1/2) C_b |n_a - n_b|^2`` over triangles sharing an edge
* (3) ``W = sum_i (2^(8/3)/3) eps [(sigma/z_i)^12 - (sigma/z_i)^3]``, a well of
  depth ``eps`` at ``z = 2^(2/9) sigma``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import checks, geometry
from .mesh import Mesh

__all__ = ["Params", "Stretching", "Bending", "Adhesion", "Scene", "PAPER_SCENE",
           "ADHESION_PREFACTOR", "WELL_HEIGHT", "adhesion_potential", "Floor", "Plate",
           "PointForce", "Pressure", "SelfAvoidance", "wall_potential", "enclosed_volume"]

#: Prefactor 2^(8/3)/3 of equation (3), which makes the well depth exactly eps.
ADHESION_PREFACTOR = 2.0 ** (8.0 / 3.0) / 3.0
#: Height of the adhesion well's minimum, in units of sigma: 2^(2/9).
WELL_HEIGHT = 2.0 ** (2.0 / 9.0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Params:
    """Physical constants of the paper's model, each an array (a pytree leaf).

    Attributes:
      C_s: stretching constant, eq. (1), energy units (> 0).
      C_b: bending constant, eq. (2), energy units (> 0).
      eps: adhesion well depth, eq. (3) (>= 0; 0 switches adhesion off).
      sigma: adhesion length, eq. (3) (> 0).

    All four broadcast together: scalars describe one shell, arrays with a
    leading axis a batch (see :meth:`grid`).

    Example:
      >>> p = Params.create(C_s=150.0, C_b=9.0)
      >>> batch = Params.create(C_s=[100.0, 300.0], C_b=[2.0, 2.0])
    """

    C_s: Any
    C_b: Any
    eps: Any = 1.0
    sigma: Any = 1.0
    extra: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def create(cls, C_s, C_b, eps=1.0, sigma=1.0, dtype=None, **extra) -> "Params":
        """Validated parameters as arrays of one common shape and ``dtype``.

        ``extra``: the array parameters of optional scene terms, by name
        (``plate_height``, ``point_force``, ``pressure``; see each term), one
        real number per shell, broadcast together with the four constants.
        They live in ``Params.extra`` so that they can be vmapped over (a
        batch) and differentiated like the others; a term states which names
        it reads, and the scene checks they are there before compiling.

        Raises ValueError naming the value when a constant is negative,
        non-finite, or of the wrong kind, before anything is compiled.

        Inside ``jax.jit``, ``jax.vmap`` or ``jax.grad`` a constant may be a
        tracer: it is kept as a JAX array (float or integer dtype; its range
        cannot be checked there), the concrete ones are checked as usual.
        """
        values = {"C_s": C_s, "C_b": C_b, "eps": eps, "sigma": sigma, **extra}
        arrays = {}
        for name, value in values.items():
            if isinstance(value, jax.core.Tracer):
                if not (jnp.issubdtype(value.dtype, jnp.floating)
                        or jnp.issubdtype(value.dtype, jnp.integer)):
                    raise ValueError(f"{name} must be real, got a traced {value.dtype} value")
                arrays[name] = value
                continue
            # Refuses complex (whose imaginary part a float cast would drop),
            # bool and str before casting; ranges are checked by validate().
            arrays[name] = checks.real_array(value, name, finite=False)
        try:
            shape = np.broadcast_shapes(*(np.shape(a) for a in arrays.values()))
        except ValueError:
            raise ValueError("C_s, C_b, eps, sigma have shapes that do not broadcast: "
                             + ", ".join(f"{k}{np.shape(a)}" for k, a in arrays.items())) from None

        def full(a):
            return (jnp.broadcast_to(a, shape) if isinstance(a, jax.core.Tracer)
                    else np.broadcast_to(a, shape))
        out = cls(**{k: full(arrays[k]) for k in ("C_s", "C_b", "eps", "sigma")},
                  extra={k: full(arrays[k]) for k in extra})
        out.validate()
        if dtype is not None:
            try:
                ok = np.dtype(dtype) in (np.float32, np.float64)
            except TypeError:
                ok = False
            if not ok:
                raise ValueError(f"dtype must be 'float32' or 'float64', got dtype={dtype!r}")
            out = out.astype(dtype)
        return out

    def validate(self) -> None:
        """Raise ValueError if a concrete constant is out of its range.

        Tracers (values inside a transformation) are not checked here.
        """
        for name, positive in (("C_s", True), ("C_b", True), ("eps", False),
                               ("sigma", True)):
            value = getattr(self, name)
            if isinstance(value, jax.core.Tracer):
                continue
            arr = np.asarray(value)
            if not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
                raise ValueError(f"{name} must be real, got {value!r}")
            bad = ~np.isfinite(arr) | ((arr <= 0) if positive else (arr < 0))
            if np.any(bad):
                first = arr.reshape(-1)[np.argmax(bad.reshape(-1))].item()
                rule = "finite and > 0" if positive else "finite and >= 0"
                raise ValueError(f"{name} must be {rule}, got {name}={first!r}")
        for name, value in self.extra.items():
            if isinstance(value, jax.core.Tracer):
                continue
            arr = np.asarray(value)
            if not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
                raise ValueError(f"{name} must be real, got {value!r}")
            if not np.all(np.isfinite(arr)):
                first = arr.reshape(-1)[np.argmax(~np.isfinite(arr).reshape(-1))].item()
                raise ValueError(f"{name} must be finite, got {name}={first!r}")

    def astype(self, dtype) -> "Params":
        """The same parameters with every float leaf cast to ``dtype`` (integer
        leaves, such as a neighbour list in ``extra``, keep their type)."""
        def cast(a):
            a = jnp.asarray(a)
            return a if jnp.issubdtype(a.dtype, jnp.integer) else a.astype(dtype)
        return jax.tree_util.tree_map(cast, self)

    def with_extra(self, **arrays) -> "Params":
        """A copy with ``extra`` updated by ``arrays`` (not validated: for
        package-internal arrays such as neighbour lists)."""
        return dataclasses.replace(self, extra={**self.extra, **arrays})

    @property
    def shape(self) -> tuple:
        return np.shape(self.C_s)

    def __getitem__(self, index) -> "Params":
        return jax.tree_util.tree_map(lambda a: a[index], self)


def adhesion_potential(z, eps=1.0, sigma=1.0):
    """Per-bead adhesion energy of eq. (3), eps units, at height ``z`` (sigma;
    any shape, returned in the same shape) for well depth ``eps`` and length
    ``sigma``: minimum -eps at z = 2^(2/9) sigma."""
    s3 = (sigma / z) ** 3
    return ADHESION_PREFACTOR * eps * (s3 ** 4 - s3)


def _gather_sum(values, slots, mask):
    """(N, 3): for each bead, the sum of ``values[slots]`` over its real slots.

    One gather per slot column, summed: XLA:CPU runs this several times faster
    than a (N, 6, 3) gather reduced over its middle axis, or a scatter-add.
    """
    weights = mask.astype(values.dtype)
    return sum(values[slots[:, k]] * weights[:, k, None] for k in range(slots.shape[1]))


@dataclasses.dataclass(frozen=True)
class Stretching:
    """Spring stretching, eq. (1), with per-spring natural lengths L0_n."""

    name: str = "E_s"

    def energy(self, x, params: Params, mesh: Mesh):
        strain = geometry.edge_lengths(x, mesh.edges) / mesh.rest_lengths - 1
        return 0.5 * params.C_s * jnp.sum(strain * strain)

    def value_and_grad(self, x, params: Params, mesh: Mesh):
        d = geometry.edge_vectors(x, mesh.edges)
        unit, length = geometry.safe_normalize(d)
        strain = length / mesh.rest_lengths - 1
        energy = 0.5 * params.C_s * jnp.sum(strain * strain)
        force = (params.C_s * strain / mesh.rest_lengths)[:, None] * unit  # dE/dd
        half_edges = jnp.concatenate([-force, force])
        return energy, _gather_sum(half_edges, mesh.vertex_edge_slots,
                                   mesh.vertex_edge_mask)


@dataclasses.dataclass(frozen=True)
class Bending:
    """Normal-normal bending, eq. (2), over pairs of triangles sharing an edge."""

    name: str = "E_b"

    def energy(self, x, params: Params, mesh: Mesh):
        n = geometry.face_normals(x, mesh.faces)
        diff = n[mesh.hinges[:, 0]] - n[mesh.hinges[:, 1]]
        return 0.5 * params.C_b * jnp.sum(geometry.dot3(diff, diff))

    def value_and_grad(self, x, params: Params, mesh: Mesh):
        faces = mesh.faces
        p = [x[faces[:, k]] for k in range(3)]
        n, c_norm = geometry.safe_normalize(jnp.cross(p[1] - p[0], p[2] - p[0]))
        diff = n[mesh.hinges[:, 0]] - n[mesh.hinges[:, 1]]
        energy = 0.5 * params.C_b * jnp.sum(geometry.dot3(diff, diff))
        # Each triangle of a closed mesh has exactly three hinges, so
        # dE/dn_t = C_b sum_nbr (n_t - n_nbr) = C_b (3 n_t - sum_nbr n_nbr).
        nbr = mesh.face_neighbours
        g_n = params.C_b * (3 * n - n[nbr[:, 0]] - n[nbr[:, 1]] - n[nbr[:, 2]])
        # n = c/|c|: dE/dc = (I - n n^T) dE/dn / |c| (zero for a degenerate face).
        inv = jnp.where(c_norm > 0, 1 / jnp.where(c_norm > 0, c_norm, 1), 0)
        g_c = (g_n - n * geometry.dot3(n, g_n)[:, None]) * inv[:, None]
        # c = (p1 - p0) x (p2 - p0): d(c.v)/dp_k = v x (p_{k+2} - p_{k+1}).
        corners = jnp.concatenate([jnp.cross(g_c, p[(k + 2) % 3] - p[(k + 1) % 3])
                                   for k in range(3)])
        return energy, _gather_sum(corners, mesh.vertex_corner_slots,
                                   mesh.vertex_corner_mask)


@dataclasses.dataclass(frozen=True)
class Adhesion:
    """12-3 van der Waals attraction of every bead to the substrate z = 0, eq. (3)."""

    name: str = "W"
    #: The substrate is impenetrable: configurations with any z <= 0 are infeasible.
    requires_positive_z = True

    def energy(self, x, params: Params, mesh: Mesh):
        return jnp.sum(adhesion_potential(x[:, 2], params.eps, params.sigma))

    def value_and_grad(self, x, params: Params, mesh: Mesh):
        # Multiply by 1/z rather than divide by z: XLA rewrites a division by a
        # vector differently with and without a batch axis, and the last-bit
        # difference would make vmapped and single relaxations part ways.
        inv_z = 1 / x[:, 2]
        s = params.sigma * inv_z
        s3 = s * s * s
        s12 = (s3 * s3) * (s3 * s3)
        a = ADHESION_PREFACTOR * params.eps
        dz = a * inv_z * (3 * s3 - 12 * s12)
        zero = jnp.zeros_like(dz)
        grad = jnp.stack([zero, zero, dz], axis=1)
        return a * jnp.sum(s12 - s3), grad


# ---------------------------------------------------------------------------
# Optional terms of scenes beyond the paper (docs/guide/scenes.md).
#
# How their parameters travel (decision): what a user may want to vmap over or
# differentiate (a plate height, a force, a pressure) is an array in
# ``Params.extra`` under a documented name, read at call time, so a
# continuation in plate height is one compiled scan and a batch of pressures is
# one vmapped call. What fixes the *form* of a term (which beads are pushed,
# the range and stiffness of a wall, the self-avoidance cutoff) is a static
# float or tuple field of the frozen term: it is part of the compiled scene.
# Each term lists the ``extra`` names it reads in ``extra_names``; the scene
# checks them before anything is compiled.


def wall_potential(s, eps, sigma):
    """Purely repulsive wall energy of a bead at distance ``s`` > 0 from a wall.

    The repulsive core of eq. (3): the 12-3 potential cut at its minimum
    ``s = 2^(2/9) sigma`` and shifted up by its depth ``eps``, so that the
    energy and the force go to zero continuously there and vanish beyond
    (``U = A eps [(sigma/s)^12 - (sigma/s)^3] + eps`` for ``s < 2^(2/9) sigma``,
    else 0). Diverges at s -> 0: the wall is impenetrable.
    """
    reach = WELL_HEIGHT * sigma
    inside = s < reach
    safe = jnp.where(inside, s, reach)
    return jnp.where(inside, adhesion_potential(safe, eps, sigma) + eps, 0.0)


def _require(params: Params, names) -> None:
    missing = [n for n in names if n not in params.extra]
    if missing:
        raise ValueError(f"the scene needs Params extra {missing}: pass them to "
                         f"Params.create(..., {missing[0]}=...)")


@dataclasses.dataclass(frozen=True)
class Floor:
    """A rigid, non-adhesive, purely repulsive floor at z = 0.

    Energy ``sum_i wall_potential(z_i, eps, sigma)`` with the term's own
    static ``eps`` (stiffness scale, energy units) and ``sigma`` (range: the
    wall acts below ``z = 2^(2/9) sigma``). Default sigma = 0.1, about one
    spring length of the paper's mesh, so the contact is local; the adhesion
    of eq. (3) with its sigma = 1 would reach the whole shell.
    """

    name: str = "E_floor"
    eps: float = 1.0
    sigma: float = 0.1
    #: Impenetrable: configurations with any z <= 0 are infeasible.
    requires_positive_z = True
    extra_names = ()

    def energy(self, x, params: Params, mesh: Mesh):
        return jnp.sum(wall_potential(x[:, 2], self.eps, self.sigma))


@dataclasses.dataclass(frozen=True)
class Plate:
    """A rigid, purely repulsive plate at height ``params.extra["plate_height"]``
    (sigma) pressing from above: displacement control.

    Energy ``sum_i wall_potential(h - z_i, eps, sigma)`` (see :class:`Floor`
    for ``eps``, ``sigma``). Beads at or above the plate are infeasible. The
    force the shell exerts on the plate (upwards, eps/sigma) is
    ``-dE/dh = -sum_i U'(h - z_i)``, read out by :meth:`force`.
    """

    name: str = "E_plate"
    eps: float = 1.0
    sigma: float = 0.1
    requires_positive_z = False
    extra_names = ("plate_height",)

    def energy(self, x, params: Params, mesh: Mesh):
        gap = params.extra["plate_height"] - x[:, 2]
        return jnp.sum(wall_potential(gap, self.eps, self.sigma))

    def feasible(self, x, params: Params, mesh: Mesh):
        return jnp.all(x[:, 2] < params.extra["plate_height"])

    def check_start(self, x, params: Params) -> None:
        h = np.asarray(params.extra["plate_height"])
        z = np.asarray(x)[..., 2].max(axis=-1)
        if np.any(z >= h):
            raise ValueError(f"a bead of the start is at or above the plate: z_max={z.max()!r} "
                             f">= plate_height={np.min(h)!r}")

    def force(self, x, params: Params, mesh: Mesh | None = None):
        """() force on the plate, eps/sigma, > 0 when the shell pushes it up."""
        def e(h):
            return jnp.sum(wall_potential(h - x[:, 2], self.eps, self.sigma))
        return -jax.grad(e)(jnp.asarray(params.extra["plate_height"], x.dtype))


@dataclasses.dataclass(frozen=True)
class PointForce:
    """A constant force ``params.extra["point_force"] * direction`` (eps/sigma)
    on each of the beads ``beads``: energy ``-F sum_i d . x_i``.

    ``beads``: a tuple of bead indices (static); ``direction``: a unit vector
    (normalised here), default straight down. On its own a point force
    accelerates the shell forever (no minimum): use it against a floor or an
    adhesive substrate.
    """

    beads: tuple = (0,)
    direction: tuple = (0.0, 0.0, -1.0)
    name: str = "E_force"
    requires_positive_z = False
    extra_names = ("point_force",)

    def __post_init__(self):
        beads = tuple(int(b) for b in np.atleast_1d(self.beads))
        if not beads or min(beads) < 0:
            raise ValueError(f"beads must be non-negative bead indices, got beads={self.beads!r}")
        d = np.asarray(self.direction, dtype=np.float64)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) == 0:
            raise ValueError(f"direction must be a non-zero 3-vector, got {self.direction!r}")
        object.__setattr__(self, "beads", beads)
        object.__setattr__(self, "direction", tuple((d / np.linalg.norm(d)).tolist()))

    def energy(self, x, params: Params, mesh: Mesh):
        if max(self.beads) >= x.shape[0]:
            raise ValueError(f"bead {max(self.beads)} does not exist: the mesh has "
                             f"{x.shape[0]} beads")
        d = jnp.asarray(self.direction, x.dtype)
        return -params.extra["point_force"] * jnp.sum(x[jnp.asarray(self.beads)] @ d)


def enclosed_volume(x, faces):
    """() volume enclosed by the closed, outward-oriented triangulation
    (divergence theorem: sum over triangles of a . (b x c) / 6), sigma^3."""
    a, b, c = x[faces[:, 0]], x[faces[:, 1]], x[faces[:, 2]]
    return jnp.sum(geometry.dot3(a, jnp.cross(b, c))) / 6


@dataclasses.dataclass(frozen=True)
class Pressure:
    """Internal pressure ``P = params.extra["pressure"]`` (eps/sigma^3; P < 0
    is a suction): energy ``-P V`` with V the enclosed volume.

    Decision: a pressure (the work term of a gas at fixed P), not a fixed
    volume. A fixed volume is the Lagrange form of the same thing (P is the
    multiplier); a user who wants V fixed solves for the P that gives it, and
    the pressure at a relaxed state is then a result, not a penalty constant
    to tune.
    """

    name: str = "E_pressure"
    requires_positive_z = False
    extra_names = ("pressure",)

    def energy(self, x, params: Params, mesh: Mesh):
        return -params.extra["pressure"] * enclosed_volume(x, mesh.faces)


@dataclasses.dataclass(frozen=True)
class SelfAvoidance:
    """Bead-bead repulsion between beads not joined by a spring.

    Energy ``sum_pairs (1/2) strength C_s ((r_c - r) / L0)^2`` for pairs
    closer than ``r_c = cutoff * L0`` (L0 = the mesh's mean spring length):
    a pair of beads pressed together resists as a spring of the shell
    compressed from length r_c would. Default cutoff 1: one spring length,
    which a bead must come closer than to pass through a triangle (at most
    L0 / sqrt(3) from its corners), and less than the rest distance of any
    two beads that are not springs (sqrt(3) L0 or more), so the undeformed
    shell stores no self-avoidance energy.

    Neighbour list (decision): a fixed-capacity list of candidate pairs,
    built outside jit in NumPy with a cell grid (``selfcontact.neighbour_list``)
    for pairs closer than ``(cutoff + skin) L0``, springs excluded; capacity
    rounded up to a power of two so rebuilds rarely recompile. It travels in
    ``params.extra["sa_pairs"]`` (P, 2) int32 (padding: pairs (0, 0), masked),
    with the positions it was built at in ``params.extra["sa_reference"]``
    (N, 3). Exactness: the scene's feasible set excludes configurations where
    a bead moved ``skin L0 / 2`` or more from its reference, so within it no
    pair outside the list can come closer than the cutoff. ``relax`` builds
    the list, relaxes, and rebuilds from the reached positions while a
    member is stopped at that boundary (not converged, having moved), so the
    result is a minimum of the complete energy.
    """

    name: str = "E_sa"
    cutoff: float = 1.0
    skin: float = 0.5
    strength: float = 1.0
    requires_positive_z = False
    extra_names = ("sa_pairs", "sa_reference")
    internal_extra = True

    def _spacing(self, mesh):
        return jnp.mean(mesh.rest_lengths)

    def energy(self, x, params: Params, mesh: Mesh):
        pairs = params.extra["sa_pairs"]
        L0 = self._spacing(mesh)
        r = geometry.safe_norm(x[pairs[:, 1]] - x[pairs[:, 0]])
        overlap = jnp.maximum(self.cutoff * L0 - r, 0) / L0
        real = (pairs[:, 0] != pairs[:, 1]).astype(x.dtype)
        return 0.5 * self.strength * params.C_s * jnp.sum(real * overlap * overlap)

    def feasible(self, x, params: Params, mesh: Mesh):
        d = x - params.extra["sa_reference"]
        limit = 0.5 * self.skin * self._spacing(mesh)
        return jnp.max(geometry.dot3(d, d)) < limit * limit

    def build(self, x, mesh: Mesh, capacity: int = 0):
        """(pairs (P, 2) int32, capacity) for positions ``x`` (N, 3), NumPy."""
        from .selfcontact import neighbour_list
        L0 = mesh.mean_spring_length
        pairs = neighbour_list(x, mesh, (self.cutoff + self.skin) * L0).astype(np.int32)
        need = max(len(pairs), 1)
        cap = max(capacity, 1 << int(np.ceil(np.log2(need))))
        padded = np.zeros((cap, 2), dtype=np.int32)
        padded[:len(pairs)] = pairs
        return padded, cap


@dataclasses.dataclass(frozen=True)
class Scene:
    """The terms acting on the shell; the total energy is their sum (eps units)
    of the terms' energies of positions x (N, 3), sigma units.

    A scene is hashable and passed to jitted functions as a static argument, so
    the compiled computation contains exactly the terms listed.
    """

    terms: tuple = (Stretching(), Bending(), Adhesion())

    def __post_init__(self):
        names = [t.name for t in self.terms]
        if len(set(names)) != len(names):
            raise ValueError(f"scene terms must have distinct names, got {names}")
        if not self.terms:
            raise ValueError("a scene needs at least one term")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.terms)

    @property
    def needs_positive_z(self) -> bool:
        """Whether a term puts an impenetrable plane at z = 0 (the adhesive
        substrate, a floor): beads must then stay above it. A plate from above,
        a point force, a pressure and self-avoidance do not."""
        return any(getattr(t, "requires_positive_z", False) for t in self.terms)

    @property
    def extra_names(self) -> tuple:
        """The ``Params.extra`` names the scene's terms read."""
        return tuple(n for t in self.terms for n in getattr(t, "extra_names", ()))

    @property
    def rebuilds(self) -> tuple:
        """Terms with a neighbour list that ``relax`` builds and refreshes."""
        return tuple(t for t in self.terms if hasattr(t, "build"))

    def validate(self, params: Params) -> None:
        """Raise ValueError (before compiling) when ``params.extra`` lacks a name a
        term reads, or holds one that no term reads (a misspelt keyword)."""
        unused = [n for n in params.extra if n not in self.extra_names]
        if unused:
            raise ValueError(f"Params extra {unused} is read by no term of the scene "
                             f"{list(self.names)}")
        internal = {n for t in self.rebuilds for n in t.extra_names}
        _require(params, [n for n in self.extra_names if n not in internal])

    def check_start(self, x, params: Params) -> None:
        """Raise ValueError if a start (NumPy, (..., N, 3)) violates a term's
        hard constraint that the default checks do not cover (a plate)."""
        for t in self.terms:
            if hasattr(t, "check_start"):
                t.check_start(x, params)

    def feasible(self, x, params: Params | None = None, mesh: Mesh | None = None):
        """() bool: the configuration respects the scene's hard constraints
        (z > 0 for a substrate or floor; each term's own, e.g. below the plate)."""
        ok = jnp.all(x[:, 2] > 0) if self.needs_positive_z else jnp.array(True)
        for t in self.terms:
            if hasattr(t, "feasible"):
                ok = ok & t.feasible(x, params, mesh)
        return ok

    def components(self, x, params: Params, mesh: Mesh) -> dict:
        """Each term's energy, keyed by its name."""
        return {t.name: t.energy(x, params, mesh) for t in self.terms}

    def energy(self, x, params: Params, mesh: Mesh):
        """E_tot: the sum of the scene's terms. Differentiable to any order."""
        return sum(t.energy(x, params, mesh) for t in self.terms)

    def value_and_grad(self, x, params: Params, mesh: Mesh):
        """(E_tot, dE_tot/dx) with each term's fastest gradient."""
        total, grad = 0.0, jnp.zeros_like(x)
        for t in self.terms:
            vg = getattr(t, "value_and_grad", None)
            e, g = vg(x, params, mesh) if vg else jax.value_and_grad(t.energy)(x, params, mesh)
            total, grad = total + e, grad + g
        return total, grad


PAPER_SCENE = Scene()
