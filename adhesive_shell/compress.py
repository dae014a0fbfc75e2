"""The ping-pong ball: a shell pressed between a repulsive floor and a plate.

Contract
--------
``compress(C_s, C_b, mesh=None, ...)`` returns a :class:`Compression`: the
shell between a non-adhesive :class:`~adhesive_shell.energy.Floor` at z = 0
and a :class:`~adhesive_shell.energy.Plate` lowered step by step
(displacement control), each step relaxed from the previous one's minimum
(continuation: one jitted ``lax.scan`` over plate heights). Arrays are (K,),
one entry per step:

* ``plate_height``: h_k (sigma); ``travel = h_0 - h_k`` the plate's travel
  from first touch (h_0 = top bead + the wall's reach, so force(h_0) = 0).
* ``force``: force on the plate (eps/sigma, ``Plate.force``), > 0.
* ``indentation``: ``H = rest_height - (z_max - z_min)`` (sigma), the height
  the shell itself lost; it excludes the beads' penetration of the soft
  walls, so it is the indentation the continuum laws talk about.
* ``Delta``, ``top_lift``, ``bottom_lift``: asphericity, and how far the bead
  on the vertical axis at the plate (floor) lies below (above) the highest
  (lowest) bead: > L0/10 means an inverted cap there, a ring contact.
* ``converged``, ``max_grad``, ``iterations``.

Stepping in displacement (not force) lets the curve pass through the snap:
under force control the buckled branch would be reached by a jump; here the
force *drops*. Two events are located. ``inversion``: the first step where a
cap at a wall is inverted (``top_lift`` or ``bottom_lift`` > RING_LIFT L0, the
ring criterion of observables.contact): the flat contact has become a ring,
the shape change of the experiment. ``buckling``: the first step where the
force falls by more than BUCKLING_DROP (F_{k+1} < F_k (1 - BUCKLING_DROP)).
Each gives the step, H there and H / h. On the paper's mesh the two caps
invert together (the face-down mesh is up-down symmetric up to the start's
perturbation), and the force drops later, when the rings lose axisymmetry.

Comparison with the ping-pong-ball experiment (Pauchard and Rica, ref. [15]
of the paper: buckling when a half-ball pressed on a plate is indented by
H = 2.4 h). Our shell has two contacts, floor and plate, each indented by
about H/2 before one of them buckles, so the number to compare with 2.4 is
``H_per_contact / h`` with H_per_contact = H/2 (both are reported).

Small indentations (Reissner, point-like load on a thin spherical shell:
``F = 8 sqrt(kappa Y) d / R`` for one contact indented by d; E. Reissner,
J. Math. Phys. 25, 80 (1946) writes it as
``F = 4 E h^2 d / (sqrt(3 (1 - nu^2)) R)``, the same with kappa = E h^3 /
(12 (1 - nu^2)) and Y = E h). Between two plates the total H = 2 d, so
``F = 4 sqrt(kappa Y) H / R``. With the paper's mapping Y = C_s / L0^2,
kappa = C_b, ``sqrt(kappa Y) = sqrt(C_s C_b) / L0`` (the same for the
triangular-network mapping Y = 2 C_s / (sqrt(3) L0^2), kappa = sqrt(3) C_b
/ 2: the product does not depend on which one), so the predicted stiffness is
``k_R = 4 sqrt(C_s C_b) / (L0 R) = sqrt(2) Y h / R`` with the paper's Y and
h = sqrt(8 C_b L0^2 / C_s). ``linear_stiffness`` fits a line F = k H + c
over the steps with H < 2 h (per contact d < h: Reissner's regime is d
below the thickness) and reports k / k_R.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .energy import WELL_HEIGHT, Bending, Floor, Params, Plate, Scene, Stretching
from .mesh import Mesh, icosphere
from .observables import RING_LIFT, asphericity, effective_thickness, indentation
from .solve import (DEFAULT_PERTURBATION, initial_positions, relax_one, resolve_dtype,
                    solver_config)

__all__ = ["Compression", "compress", "compression_scene", "reissner_stiffness",
           "BUCKLING_DROP"]

#: The force must fall by this fraction of its previous value for a step to
#: count as the buckling snap (a relative threshold, above solver noise).
BUCKLING_DROP = 1e-3


def compression_scene(wall_eps: float = 1.0, wall_sigma: float = 0.1) -> Scene:
    """Stretching + bending + repulsive floor + plate (no adhesion)."""
    return Scene((Stretching(), Bending(), Floor(eps=wall_eps, sigma=wall_sigma),
                  Plate(eps=wall_eps, sigma=wall_sigma)))


def reissner_stiffness(C_s, C_b, mean_spring_length, radius):
    """Reissner's k_R = 4 sqrt(C_s C_b) / (L0 R) (eps/sigma^2) for a thin sphere
    between two flat plates, F = k_R H (module docstring)."""
    return 4 * np.sqrt(C_s * C_b) / (mean_spring_length * radius)


@dataclasses.dataclass
class Compression:
    """A force-indentation curve (module docstring for every field)."""

    C_s: float
    C_b: float
    radius: float
    mean_spring_length: float
    thickness_h: float
    plate_height: np.ndarray
    travel: np.ndarray
    force: np.ndarray
    indentation: np.ndarray
    Delta: np.ndarray
    top_lift: np.ndarray
    bottom_lift: np.ndarray
    converged: np.ndarray
    max_grad: np.ndarray
    iterations: np.ndarray
    positions: Any = None

    @property
    def buckling(self) -> dict | None:
        """The first force drop: step k (the last before the drop), H, H/h,
        H/(2h), force there; None if the force never falls."""
        F = self.force
        ok = self.converged
        for k in range(len(F) - 1):
            if ok[k] and ok[k + 1] and F[k + 1] < F[k] * (1 - BUCKLING_DROP):
                H = float(self.indentation[k])
                return dict(step=k, H=H, H_over_R=H / self.radius, H_over_h=H / self.thickness_h,
                            H_per_contact_over_h=0.5 * H / self.thickness_h,
                            force=float(F[k]), force_after=float(F[k + 1]),
                            H_after=float(self.indentation[k + 1]))
        return None

    @property
    def inversion(self) -> dict | None:
        """The first converged step with an inverted cap (lift > RING_LIFT L0):
        step k, H, H/h, H/(2h); None if no cap inverts in this range."""
        lift = np.maximum(self.top_lift, self.bottom_lift)
        hit = np.flatnonzero(self.converged & (lift > RING_LIFT * self.mean_spring_length))
        if not len(hit):
            return None
        k = int(hit[0])
        H = float(self.indentation[k])
        return dict(step=k, H=H, H_over_R=H / self.radius, H_over_h=H / self.thickness_h,
                    H_per_contact_over_h=0.5 * H / self.thickness_h, force=float(self.force[k]),
                    top_lift=float(self.top_lift[k]), bottom_lift=float(self.bottom_lift[k]))

    @property
    def linear_stiffness(self) -> dict:
        """Least-squares line F = k H + c over the converged steps with
        H < 2 h (each contact indented by less than h), and k / k_R (Reissner,
        two plates). The intercept absorbs the start's perturbation, which
        makes H nonzero before the plate pushes (a few hundredths of h)."""
        sel = self.converged & (self.indentation < 2 * self.thickness_h)
        k_R = float(reissner_stiffness(self.C_s, self.C_b, self.mean_spring_length, self.radius))
        if sel.sum() < 4:  # polyfit needs two more points than coefficients for cov
            return dict(k=float("nan"), k_reissner=k_R, ratio=float("nan"), points=int(sel.sum()))
        H, F = self.indentation[sel], self.force[sel]
        (k, c), cov = np.polyfit(H, F, 1, cov=True)
        return dict(k=float(k), k_std=float(np.sqrt(cov[0, 0])), intercept=float(c),
                    k_reissner=k_R, ratio=float(k) / k_R, points=int(sel.sum()))

    def to_dict(self) -> dict:
        """Plain-Python summary and the curve, for JSON."""
        curve = {k: np.asarray(getattr(self, k)).tolist() for k in (
            "plate_height", "travel", "force", "indentation", "Delta", "top_lift",
            "bottom_lift", "converged", "max_grad", "iterations")}
        return dict(C_s=self.C_s, C_b=self.C_b, radius=self.radius,
                    mean_spring_length=self.mean_spring_length, thickness_h=self.thickness_h,
                    buckling=self.buckling, inversion=self.inversion,
                    linear_stiffness=self.linear_stiffness, curve=curve)


@functools.partial(jax.jit, static_argnames=("mesh", "scene", "config"))
def _scan_heights(p: Params, heights, x_start, mesh: Mesh, scene: Scene, config):
    """Continuation: relax at each plate height in turn from the previous minimum."""

    def step(x, h):
        r = relax_one(p.with_extra(plate_height=h), x, mesh, scene, config)
        plate = scene.terms[-1]
        return r.positions, (r, plate.force(r.positions, r.params))

    return jax.lax.scan(step, x_start, heights)[1]


def _axis_lift(x, L0, top: bool):
    z = x[:, 2] if top else -x[:, 2]
    rxy = np.linalg.norm(x[:, :2] - x[:, :2].mean(axis=0), axis=1)
    near = rxy <= L0
    return float(z.max() - (z[near].max() if near.any() else z.max()))


def compress(C_s, C_b, mesh: Mesh | None = None, *, max_indentation: float = 0.6,
             steps: int = 60, wall_eps: float = 1.0, wall_sigma: float = 0.1, seed: int = 0,
             perturbation: float = DEFAULT_PERTURBATION, tol: float | None = None,
             max_iterations: int = 20000, dtype=None, keep_positions: bool = False) -> Compression:
    """Press the shell between floor and plate, ``steps`` equal steps of plate
    travel up to ``max_indentation * R``.

    Args:
      C_s, C_b: elastic constants (> 0), eps units.
      mesh: default the paper's ``icosphere(9, 0.75)``.
      max_indentation: final plate travel over R (> 0, < 2).
      steps: number of plate heights (>= 2).
      wall_eps, wall_sigma: the walls' stiffness and range (``Floor``).
      seed, perturbation: the start's perturbation (``initial_positions``),
        which breaks the up-down and rotational symmetry so the shell can buckle
        non-axisymmetrically.
      tol, max_iterations, dtype: as :func:`~adhesive_shell.solve.relax`.
      keep_positions: also keep the (K, N, 3) shapes.

    Returns:
      :class:`Compression`.
    """
    params = Params.create(C_s=C_s, C_b=C_b)
    for name, v, ok in (("max_indentation", max_indentation, 0 < max_indentation < 2),
                        ("wall_eps", wall_eps, wall_eps > 0), ("wall_sigma", wall_sigma,
                                                               wall_sigma > 0)):
        if not (np.isfinite(v) and ok):
            raise ValueError(f"{name} out of range, got {name}={v!r}")
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 2:
        raise ValueError(f"steps must be an integer >= 2, got steps={steps!r}")
    dt = resolve_dtype(dtype)
    mesh = icosphere(9, 0.75) if mesh is None else mesh
    if not isinstance(mesh, Mesh):
        raise ValueError(f"mesh must be an adhesive_shell.Mesh, got {type(mesh).__name__}")
    config = solver_config(dt, "lbfgs", tol, max_iterations)
    scene = compression_scene(wall_eps, wall_sigma)
    R, L0 = float(np.asarray(mesh.radius)), mesh.mean_spring_length
    reach = WELL_HEIGHT * wall_sigma
    x0 = initial_positions(mesh, seed, perturbation)
    x0[:, 2] += reach - x0[:, 2].min()           # lowest bead just touching the floor
    h0 = float(x0[:, 2].max() + reach)           # plate just touching the top bead
    travel = max_indentation * R * np.arange(1, steps + 1) / steps
    heights = h0 - travel
    if np.any(heights <= 2 * reach):
        raise ValueError(f"max_indentation={max_indentation!r} would close the gap between "
                         f"the walls below their reach")
    p = params.astype(dt)
    r, force = _scan_heights(p, jnp.asarray(heights, dt), jnp.asarray(x0, dt), mesh.astype(dt),
                             scene, config)
    x = np.asarray(r.positions, dtype=np.float64)
    H = np.asarray(indentation(x, R, mesh.rest_height)) * R
    h = float(effective_thickness(C_s, C_b, L0))
    return Compression(
        C_s=float(C_s), C_b=float(C_b), radius=R, mean_spring_length=L0, thickness_h=h,
        plate_height=heights, travel=travel, force=np.asarray(force, dtype=np.float64),
        indentation=H, Delta=np.asarray(asphericity(x)),
        top_lift=np.array([_axis_lift(xi, L0, True) for xi in x]),
        bottom_lift=np.array([_axis_lift(xi, L0, False) for xi in x]),
        converged=np.asarray(r.converged), max_grad=np.asarray(r.max_grad),
        iterations=np.asarray(r.iterations), positions=x if keep_positions else None)
