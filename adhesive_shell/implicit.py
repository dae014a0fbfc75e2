"""Relaxed shapes differentiable in the parameters, by implicit differentiation.

Contract
--------
``equilibrium(params, mesh, ...)`` relaxes one shell like
:func:`~adhesive_shell.solve.relax` and returns ``(positions, converged)``;
``positions`` (N, 3) is differentiable with respect to ``params`` (C_s, C_b,
eps, sigma) by ``jax.grad`` / ``jax.vjp`` / ``jax.jacrev``, and so is every
observable computed from it with JAX (``asphericity``, ``indentation``, the
energies). ``jax.vmap`` over a batch of params works too.

The derivative is not obtained by back-propagating through the solver's
iterations. At a minimum x*(theta) the gradient vanishes,
grad_x E(x*, theta) = 0, so

    H dx*/dtheta = -d/dtheta grad_x E(x*, theta),     H = hess_x E(x*, theta).

Reverse mode needs one linear solve per cotangent xbar: H w = xbar, then
thetabar = -(d/dtheta grad_x E)^T w. H is never formed: conjugate gradients on
Hessian-vector products (forward-over-gradient, ``jax.jvp`` of the
hand-written gradient), stopped at a relative residual ``linear_tol``.

Zero modes (docs/model.md): E is invariant under translation in x and y and
rotation about z, so H has three zero eigenvalues with eigenvectors
t_x, t_y and r_z (the rotation about the vertical axis through the centre of
mass). The relaxed shape is only defined up to those motions, so its
derivative is too: the linear solve runs on the orthogonal complement of the
three modes (P H P w = P xbar with P the orthogonal projector), i.e. the
returned derivative is the one orthogonal to rigid x/y translation and z
rotation. Observables invariant under those motions (H/R, Delta, the
energies, contact radius) have cotangents in that complement already, so
their derivatives are exact; for raw positions this is the gauge choice
"no rigid motion".

Failure: if the relaxation did not converge, or the linear solve did not
reach ``linear_tol`` within ``linear_max_iterations`` (or met negative
curvature: the point is not a minimum), the parameter cotangent is NaN, so a
gradient built on it is NaN rather than silently wrong; check ``converged``.

Across a first-order transition the relaxed shape jumps from one branch to
the other: x*(theta) is discontinuous there and its derivative is the
derivative of whichever branch the relaxation is on (finite on each branch);
the jump itself is not in any derivative. Approaching a branch's end (a
spinodal) the smallest eigenvalue of P H P goes to zero and dx*/dtheta
diverges, which shows up as many more linear-solve iterations.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import checks
from .energy import PAPER_SCENE, WELL_HEIGHT, Params, Scene
from .mesh import Mesh, icosphere
from .optim import SolverConfig, linear_cg
from .solve import (DEFAULT_PERTURBATION, initial_positions, relax_one, resolve_dtype, shape_at,
                    solver_config)

__all__ = ["equilibrium", "sensitivity", "zero_modes", "gradient_and_hvp"]


def zero_modes(x):
    """(3, N, 3) orthonormal basis of x/y translation and z rotation at x (N, 3)."""
    if np.ndim(x) != 2 or np.shape(x)[1] != 3 or np.shape(x)[0] < 2:
        raise ValueError(f"x must have shape (N, 3) with N >= 2, got shape {np.shape(x)}")
    x = jnp.asarray(x)
    n = x.shape[0]
    tx = jnp.zeros_like(x).at[:, 0].set(1.0)
    ty = jnp.zeros_like(x).at[:, 1].set(1.0)
    c = x - jnp.mean(x, axis=0)
    rz = jnp.stack([-c[:, 1], c[:, 0], jnp.zeros(n, x.dtype)], axis=1)
    # tx, ty and the centred rz are mutually orthogonal already.
    modes = jnp.stack([tx, ty, rz])
    return modes / jnp.sqrt(jnp.sum(modes ** 2, axis=(1, 2)))[:, None, None]


def gradient_and_hvp(scene: Scene, mesh: Mesh):
    """The scene's gradient and Hessian-vector product, as pure JAX functions.

    Args:
      scene: the energy terms; mesh: the shell.

    Returns:
      ``(grad_x, hvp)``: ``grad_x(x, params)`` -> grad_x E (N, 3) at x (N, 3)
      (eps/sigma), and ``hvp(v, (x, params))`` -> H v (N, 3), the Hessian at x
      applied to v (N, 3) (forward mode over the hand-written gradient; the
      :mod:`~adhesive_shell.optim` callback form, the point in ``args``).
    """

    def grad_x(x, p):
        return scene.value_and_grad(x, p, mesh)[1]

    def hvp(v, at):
        x, p = at
        return jax.jvp(lambda y: grad_x(y, p), (x,), (v,))[1]

    return grad_x, hvp


@functools.lru_cache(maxsize=32)
def _solution(mesh: Mesh, scene: Scene, config: SolverConfig, linear_tol: float,
              linear_max_iterations: int):
    """The custom-VJP relaxation for one (mesh, scene, solver, linear solve)."""
    grad_x, hvp = gradient_and_hvp(scene, mesh)

    @jax.custom_vjp
    def solution(params, x0):
        r = relax_one(params, x0, mesh, scene, config)
        return r.positions, r.converged

    def fwd(params, x0):
        r = relax_one(params, x0, mesh, scene, config)
        return (r.positions, r.converged), (params, r.positions, r.converged)

    def bwd(res, cotangents):
        params, x, converged = res
        xbar = cotangents[0]
        lin = linear_cg(hvp, xbar, (x, params), tol=linear_tol,
                        max_iterations=linear_max_iterations, modes=zero_modes(x))
        _, vjp = jax.vjp(lambda p: grad_x(x, p), params)
        (pbar,) = vjp(-lin.solution)
        usable = converged & lin.converged
        pbar = jax.tree_util.tree_map(lambda a: jnp.where(usable, a, jnp.nan), pbar)
        return pbar, jnp.zeros_like(x)

    solution.defvjp(fwd, bwd)
    # Jitted here, once per (mesh, scene, solver, linear solve): called outside
    # jit, the solver's while_loop would be traced and compiled on every call.
    return jax.jit(solution)


def equilibrium(params: Params, mesh: Mesh | None = None, *, scene: Scene = PAPER_SCENE,
                x0=None, seed: int = 0, perturbation: float = DEFAULT_PERTURBATION,
                solver: str = "lbfgs", tol: float | None = None, max_iterations: int = 20000,
                dtype=None, linear_tol: float = 1e-10, linear_max_iterations: int = 50000,
                **solver_options):
    """Relax one shell; the result is differentiable in ``params`` (module docstring).

    Args:
      params: :class:`Params` with scalar leaves (vmap for a batch).
      x0: (N, 3) start; default :func:`~adhesive_shell.solve.initial_positions`
        of ``seed`` at the well height of ``params.sigma``.
      linear_tol: relative residual of the Hessian solve in the backward pass.
      linear_max_iterations: its iteration limit.
      scene, seed, perturbation, solver, tol, max_iterations, dtype: as
        :func:`~adhesive_shell.solve.relax` (tol in eps/sigma). The derivative is
        only as good as the minimum: use a tight ``tol`` (1e-9 in float64 gives
        1e-6-relative derivatives in the tests).

    Returns:
      (positions (N, 3), converged (bool array)).

    Example:
      >>> p = Params.create(C_s=150.0, C_b=9.0)
      >>> dH = jax.grad(lambda p: indentation(equilibrium(p, mesh)[0], R, h0))(p)  # doctest: +SKIP
      >>> dH.C_b  # d(H/R)/dC_b  # doctest: +SKIP
    """
    checks.single_params(params, "equilibrium")
    linear_tol, linear_max_iterations = _check_linear(linear_tol, linear_max_iterations)
    dt = resolve_dtype(dtype)
    mesh = checks.instance(icosphere(9, 0.75) if mesh is None else mesh, Mesh, "mesh")
    checks.instance(scene, Scene, "scene")
    config = solver_config(dt, solver, tol, max_iterations, **solver_options)
    if x0 is None:
        start = jnp.asarray(initial_positions(mesh, seed, perturbation, sigma=1.0), dt)
        sigma = jnp.asarray(params.sigma, dt)
        start = start.at[:, 2].add(jax.lax.stop_gradient(WELL_HEIGHT * (sigma - 1.0)))
    else:
        start = jnp.asarray(checks.positions(x0, mesh, scene), dt)
        if start.shape != (mesh.n_beads, 3):
            raise ValueError(f"x0 must have shape ({mesh.n_beads}, 3), got {start.shape}")
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dt), params)
    solution = _solution(mesh.astype(dt), scene, config, linear_tol, linear_max_iterations)
    return solution(p, start)


def _check_linear(linear_tol, linear_max_iterations):
    """The backward/forward Hessian solve's settings: 0 < linear_tol < 1, an
    integer linear_max_iterations >= 1."""
    return (checks.real(linear_tol, "linear_tol", minimum=0, maximum=1),
            checks.integer(linear_max_iterations, "linear_max_iterations", minimum=1))


def sensitivity(params: Params, mesh: Mesh, positions, names=("C_s", "C_b"), *,
                scene: Scene = PAPER_SCENE, linear_tol: float = 1e-10,
                linear_max_iterations: int = 50000):
    """Forward mode: dx*/dtheta for each parameter in ``names`` at a relaxed
    shape ``positions`` (N, 3) of ``params`` (scalar leaves), one Hessian solve
    each (H dx = -d/dtheta grad_x E, on the complement of the zero modes).

    ``mesh`` and ``scene`` as for the relaxation; ``linear_tol`` (relative
    residual) and ``linear_max_iterations`` bound each conjugate-gradient solve.

    Returns ``(tangents, solves)``: tangents (len(names), N, 3) and the
    :class:`~adhesive_shell.optim.LinearSolveResult` of each solve (check
    ``converged``). Cheaper than ``jax.jacrev`` of :func:`equilibrium` when an
    observable has more components than there are parameters (Gauss-Newton on
    a point cloud).
    """
    if isinstance(names, str):
        names = (names,)
    bad = [n for n in names if n not in ("C_s", "C_b", "eps", "sigma")]
    if bad or not names:
        raise ValueError(f"names must be Params fields (C_s, C_b, eps, sigma), got {names!r}")
    checks.single_params(params, "sensitivity")
    checks.instance(mesh, Mesh, "mesh")
    checks.instance(scene, Scene, "scene")
    linear_tol, linear_max_iterations = _check_linear(linear_tol, linear_max_iterations)
    x = shape_at(positions, mesh, scene)
    dt = x.dtype
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dt), params)
    solve = _sensitivity(mesh.astype(dt), scene, linear_tol, linear_max_iterations)
    zero = jax.tree_util.tree_map(jnp.zeros_like, p)
    # One solve per name, by one program whose direction is an argument: a fit
    # asks for (C_s, C_b) and, along its profile, each alone, and compiles it
    # once instead of once per set of names.
    solves = [solve(p, x, dataclasses.replace(zero, **{name: jnp.ones((), dt)}))
              for name in names]
    return jnp.stack([s.solution for s in solves]), solves


@functools.lru_cache(maxsize=32)
def _sensitivity(mesh: Mesh, scene: Scene, linear_tol: float, linear_max_iterations: int):
    """Jitted forward-mode tangent for :func:`sensitivity`: the solve of
    H dx = -(d/dt grad_x E) along one direction of the parameters."""
    grad_x, hvp = gradient_and_hvp(scene, mesh)

    @jax.jit
    def run(p, x, direction):
        mixed = jax.jvp(lambda q: grad_x(x, q), (p,), (direction,))[1]
        return linear_cg(hvp, -mixed, (x, p), tol=linear_tol,
                         max_iterations=linear_max_iterations, modes=zero_modes(x))

    return run
