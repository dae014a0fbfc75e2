"""Relax a shell: minimize the scene's total energy over all 3N bead coordinates.

Contract
--------
``relax(params, mesh, ...)`` returns a :class:`Relaxation`. ``params`` is a
:class:`~adhesive_shell.energy.Params` of any batch shape: a scalar pytree
relaxes one shell, a batch of shape ``B`` relaxes ``prod(B)`` shells in one
jitted, vmapped call, and every output gains the leading shape ``B``. Every
result says whether it converged (max |grad E| <= tol), after how many
iterations and gradient evaluations, and why not when it did not.

Bad input (constants out of range, a start of the wrong shape, beads at or
below the substrate, an unknown solver) raises ValueError naming the value
before anything is compiled.

Start (SPEC section 1): the undeformed sphere plus a seeded Gaussian
perturbation of every coordinate, standard deviation ``perturbation`` (default
1e-3 sigma, one hundredth of a spring), then shifted so that its lowest bead
sits at the well minimum ``z = 2^(2/9) sigma``. The same seed gives the same
start for every parameter point, so curves over a grid are smooth, not noisy.

Zero modes: E_tot is invariant under x/y translation and rotation about z; the
gradient has no component along them, so neither solver moves along them and
nothing needs pinning here (implicit differentiation handles them separately).

Defaults: L-BFGS (m = 5), ``tol = 1e-6`` eps/sigma in float64 and ``1e-2`` in
float32, where round-off puts a floor under max |grad E| (benchmarks/solvers.md).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .energy import PAPER_SCENE, WELL_HEIGHT, Params, Scene
from .mesh import Mesh, icosphere
from .optim import STATUS_MESSAGES, SolverConfig, Status, minimise

__all__ = ["Relaxation", "relax", "initial_positions", "default_tol", "resolve_dtype",
           "solver_config", "DEFAULT_PERTURBATION"]

DEFAULT_PERTURBATION = 1e-3
_DEFAULT_TOL = {"float64": 1e-6, "float32": 1e-2}


def resolve_dtype(dtype=None) -> np.dtype:
    """The float dtype to compute in: float64 when JAX allows it, unless asked."""
    x64 = bool(jax.config.read("jax_enable_x64"))
    if dtype is None:
        return np.dtype(np.float64 if x64 else np.float32)
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise ValueError(f"dtype must be 'float32' or 'float64', got dtype={dtype!r}") from None
    if dt not in (np.float32, np.float64):
        raise ValueError(f"dtype must be 'float32' or 'float64', got dtype={dtype!r}")
    if dt == np.float64 and not x64:
        raise ValueError("dtype='float64' needs 64-bit JAX: call "
                         "jax.config.update('jax_enable_x64', True) first, or pass "
                         "dtype='float32'")
    return dt


def default_tol(dtype) -> float:
    """Default convergence tolerance on max |grad E| (eps/sigma) for a dtype:
    1e-6 for float64, 1e-2 for float32 (its round-off floor)."""
    return _DEFAULT_TOL[np.dtype(dtype).name]


def solver_config(dtype, solver: str = "lbfgs", tol: float | None = None,
                  max_iterations: int = 20000, **solver_options) -> SolverConfig:
    """The validated :class:`SolverConfig` every relaxation entry point uses:
    ``tol`` defaults to :func:`default_tol` of ``dtype``."""
    return SolverConfig(solver=solver, tol=default_tol(dtype) if tol is None else float(tol),
                        max_iterations=int(max_iterations), **solver_options)


def initial_positions(mesh: Mesh, seed: int = 0, perturbation: float = DEFAULT_PERTURBATION,
                      sigma: float = 1.0) -> np.ndarray:
    """The documented start: perturbed sphere with its lowest bead at 2^(2/9) sigma.

    Args:
      mesh: the shell; its rest positions are the sphere.
      seed: of the Gaussian perturbation (the same seed, the same start).
      perturbation: its standard deviation per coordinate, sigma units.
      sigma: the adhesion length (sets the well height).

    Returns an (N, 3) float64 NumPy array, sigma units.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got seed={seed!r}")
    if not (np.isfinite(perturbation) and perturbation >= 0):
        raise ValueError(f"perturbation must be finite and >= 0, got {perturbation!r}")
    x = np.asarray(mesh.rest_positions, dtype=np.float64)
    x = x + perturbation * np.random.default_rng(seed).standard_normal(x.shape)
    x[:, 2] += WELL_HEIGHT * float(sigma) - x[:, 2].min()
    return x


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Relaxation:
    """A relaxed shell (or a batch of them: every field gains the batch shape).

    Attributes:
      positions: (..., N, 3) relaxed bead positions, sigma units.
      energies: dict term name -> (...) energy, eps units (paper scene: E_s, E_b, W).
      E_tot: (...) total energy.
      converged: (...) bool, max |grad E| <= tol.
      status: (...) int, an :class:`~adhesive_shell.optim.Status` code.
      iterations: (...) int, solver iterations (line searches).
      n_evals: (...) int, energy+gradient evaluations.
      max_grad: (...) final max_i |dE/dx_i|, eps/sigma units.
      params: the :class:`Params` that were relaxed.
    """

    positions: Any
    energies: dict
    E_tot: Any
    converged: Any
    status: Any
    iterations: Any
    n_evals: Any
    max_grad: Any
    params: Any

    def __getattr__(self, name):
        energies = self.__dict__.get("energies", {})
        if name in energies:
            return energies[name]
        raise AttributeError(name)

    @property
    def message(self):
        """Readable status (a string, or an array of strings for a batch)."""
        codes = np.asarray(self.status)
        text = np.vectorize(lambda c: STATUS_MESSAGES[Status(int(c))], otypes=[object])(codes)
        return str(text) if codes.ndim == 0 else text

    def __getitem__(self, index) -> "Relaxation":
        """One member (or a sub-batch) of a batched relaxation."""
        return jax.tree_util.tree_map(lambda a: a[index], self)


def _check_positions(x0, mesh: Mesh, scene: Scene) -> np.ndarray:
    try:
        arr = np.asarray(x0, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"x0 must be an array of shape (..., {mesh.n_beads}, 3), "
                         f"got {type(x0).__name__}") from None
    if arr.ndim < 2 or arr.shape[-2:] != (mesh.n_beads, 3):
        raise ValueError(f"x0 must have shape (..., {mesh.n_beads}, 3) for this mesh, "
                         f"got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        i = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"x0 has a non-finite coordinate at index {tuple(i)}: {arr[tuple(i)]}")
    if scene.needs_positive_z and np.any(arr[..., 2] <= 0):
        i = np.argwhere(arr[..., 2] <= 0)[0]
        raise ValueError(f"bead {tuple(i)} of x0 is at or below the substrate: "
                         f"z={arr[tuple(i) + (2,)]!r} (need z > 0)")
    return arr


def _relax_one(p: Params, x_start, mesh: Mesh, scene: Scene, config: SolverConfig):
    """One shell (scalar params, (N, 3) start), traceable: the body of every
    relaxation in the package (batched by vmap, differentiated in implicit.py)."""
    n = mesh.n_beads

    def value_and_grad(flat):
        x = flat.reshape(n, 3)
        e, g = scene.value_and_grad(x, p, mesh)
        ok = jnp.isfinite(e) & scene.feasible(x)
        return jnp.where(ok, e, jnp.inf), g.reshape(-1)

    out = minimise(value_and_grad, x_start.reshape(-1), config)
    x = out.x.reshape(n, 3)
    energies = scene.components(x, p, mesh)
    return Relaxation(positions=x, energies=energies, E_tot=sum(energies.values()),
                      converged=out.status == int(Status.CONVERGED),
                      status=out.status, iterations=out.iterations,
                      n_evals=out.n_evals, max_grad=out.max_grad, params=p)


@functools.partial(jax.jit, static_argnames=("mesh", "scene", "config"))
def _relax_flat(params: Params, x0, mesh: Mesh, scene: Scene, config: SolverConfig):
    """params: batch of shape (B,); x0: (B, N, 3)."""
    return jax.vmap(lambda p, x: _relax_one(p, x, mesh, scene, config))(params, x0)


def relax(params: Params, mesh: Mesh | None = None, *, scene: Scene = PAPER_SCENE,
          x0=None, seed: int = 0, perturbation: float = DEFAULT_PERTURBATION,
          solver: str = "lbfgs", tol: float | None = None, max_iterations: int = 20000,
          dtype=None, **solver_options) -> Relaxation:
    """Relax one shell, or a batch of them in one vmapped call.

    Args:
      params: :class:`Params` (scalars, or arrays of a common batch shape B).
      mesh: the shell; default ``icosphere(9, 0.75)``, the paper's.
      scene: the energy terms (default: the paper's, stretching + bending + adhesion).
      x0: start, (N, 3) or (*B, N, 3); default :func:`initial_positions` with ``seed``.
      seed, perturbation: the default start's random perturbation.
      solver: "lbfgs" (default) or "cg".
      tol: convergence tolerance on max |grad E| (eps/sigma); default
        :func:`default_tol` of the dtype.
      max_iterations: iteration limit.
      dtype: "float64" (default when x64 is on) or "float32".
      **solver_options: further :class:`~adhesive_shell.optim.SolverConfig` fields.

    Returns:
      :class:`Relaxation` with every field of batch shape B.

    Example:
      >>> import jax; jax.config.update("jax_enable_x64", True)
      >>> r = relax(Params.create(C_s=150.0, C_b=9.0))
      >>> bool(r.converged), float(r.E_tot)  # doctest: +SKIP
    """
    if not isinstance(params, Params):
        raise ValueError(f"params must be an adhesive_shell.Params, got {type(params).__name__}")
    params.validate()
    dt = resolve_dtype(dtype)
    mesh = icosphere(9, 0.75) if mesh is None else mesh
    if not isinstance(mesh, Mesh):
        raise ValueError(f"mesh must be an adhesive_shell.Mesh, got {type(mesh).__name__}")
    config = solver_config(dt, solver, tol, max_iterations, **solver_options)
    batch = np.shape(params.C_s)
    for leaf in (params.C_b, params.eps, params.sigma):
        if np.shape(leaf) != batch:
            raise ValueError("all Params leaves must have one shape; use Params.create, got "
                             f"{[np.shape(v) for v in (params.C_s, params.C_b, params.eps, params.sigma)]}")
    size = math.prod(batch)
    flat_params = jax.tree_util.tree_map(
        lambda a: jnp.asarray(a, dt).reshape(size), params)
    if x0 is None:
        sig = np.broadcast_to(np.asarray(params.sigma, dtype=np.float64), batch).reshape(-1)
        base = initial_positions(mesh, seed, perturbation, sigma=1.0)
        # Shift the same perturbed sphere to each member's well height.
        starts = np.repeat(base[None], size, axis=0)
        starts[..., 2] += (WELL_HEIGHT * (sig - 1.0))[:, None]
    else:
        arr = _check_positions(x0, mesh, scene)
        if arr.shape[:-2] not in ((), batch):
            raise ValueError(f"x0 batch shape {arr.shape[:-2]} does not match the "
                             f"params batch shape {batch}")
        starts = np.broadcast_to(arr, batch + arr.shape[-2:]).reshape(size, mesh.n_beads, 3)
    out = _relax_flat(flat_params, jnp.asarray(starts, dt), mesh.astype(dt), scene, config)
    return jax.tree_util.tree_map(lambda a: a.reshape(batch + a.shape[1:]), out)
