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

Parameters are a :class:`Params` pytree of arrays (``C_s, C_b, eps, sigma``), so
a grid of parameters is the same pytree with a leading axis and ``jax.vmap``
needs no special code. Units: lengths in sigma, energies in eps (SPEC section 1).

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

from . import geometry
from .mesh import Mesh

__all__ = ["Params", "Stretching", "Bending", "Adhesion", "Scene", "PAPER_SCENE",
           "ADHESION_PREFACTOR", "WELL_HEIGHT", "adhesion_potential"]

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

    @classmethod
    def create(cls, C_s, C_b, eps=1.0, sigma=1.0, dtype=None) -> "Params":
        """Validated parameters as arrays of one common shape and ``dtype``.

        Raises ValueError naming the value when a constant is negative,
        non-finite, or of the wrong kind, before anything is compiled.
        """
        values = {"C_s": C_s, "C_b": C_b, "eps": eps, "sigma": sigma}
        arrays = {}
        for name, value in values.items():
            try:
                arr = np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a real number or array of them, "
                                 f"got {value!r}") from None
            arrays[name] = arr
        try:
            shape = np.broadcast_shapes(*(a.shape for a in arrays.values()))
        except ValueError:
            raise ValueError("C_s, C_b, eps, sigma have shapes that do not broadcast: "
                             + ", ".join(f"{k}{a.shape}" for k, a in arrays.items())) from None
        out = cls(**{k: np.broadcast_to(a, shape) for k, a in arrays.items()})
        out.validate()
        if dtype is not None:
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

    def astype(self, dtype) -> "Params":
        return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype=dtype), self)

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
        """Whether a term puts a substrate at z = 0 (beads must stay above it)."""
        return any(getattr(t, "requires_positive_z", False) for t in self.terms)

    def feasible(self, x):
        """() bool: the configuration respects the scene's hard constraints."""
        if self.needs_positive_z:
            return jnp.all(x[:, 2] > 0)
        return jnp.array(True)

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
