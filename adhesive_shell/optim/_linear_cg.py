"""Linear conjugate gradients on the complement of a set of directions."""

from __future__ import annotations

import dataclasses
import string
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from .. import checks
from ._status import Status

_MESSAGES = {
    Status.CONVERGED: "converged: relative residual <= tol",
    Status.MAX_ITERATIONS: "not converged: iteration limit reached",
    Status.NEGATIVE_CURVATURE: ("not converged: non-positive curvature met (the operator is "
                                "not positive definite: not a minimum?)"),
}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LinearSolveResult:
    """What :func:`linear_cg` returns (a pytree: it crosses jit and vmap).

    Attributes:
      solution: the solution w, the shape of the right-hand side (e.g. (N, 3)).
      converged: () bool, residual <= tol * |rhs| reached with positive
        curvature throughout.
      iterations: () int, CG iterations; residual: () relative residual.
      status: () int, a :class:`~adhesive_shell.optim.Status` code: CONVERGED,
        MAX_ITERATIONS or NEGATIVE_CURVATURE; ``message`` reads it.
    """

    solution: Any
    converged: Any
    iterations: Any
    residual: Any
    status: Any

    @property
    def message(self):
        """Readable status (a string, or an array of strings for a batch)."""
        codes = np.asarray(self.status)
        text = np.vectorize(lambda c: _MESSAGES[Status(int(c))], otypes=[object])(codes)
        return str(text) if codes.ndim == 0 else text


def _projector(modes, ndim):
    """v -> v minus its components along the orthonormal ``modes`` (k, *shape)."""
    if modes is None:
        return lambda v: v
    idx = string.ascii_lowercase[8:8 + ndim]  # "ij" for (N, 3): "kij,ij->k"
    coefficients, combine = f"k{idx},{idx}->k", f"k,k{idx}->{idx}"

    def project(v):
        return v - jnp.einsum(combine, jnp.einsum(coefficients, modes, v), modes)

    return project


def linear_cg(matvec: Callable, rhs, args=None, *, tol: float, max_iterations: int,
              modes=None) -> LinearSolveResult:
    """Conjugate gradients for P A P w = P rhs, P the orthogonal projector on
    the complement of ``modes`` (the identity without them).

    Args:
      matvec: ``matvec(v, args) -> A v`` for v of the shape of ``rhs``; A
        symmetric, positive definite on the complement (e.g. a Hessian-vector
        product).
      rhs: the right-hand side, any shape (e.g. (N, 3)).
      args: any pytree passed to ``matvec`` unchanged.
      tol: relative residual to stop at (0 < tol <= 1); max_iterations: limit.
      modes: optional (k, *rhs.shape) orthonormal directions projected out
        (e.g. zero modes); the solution is orthogonal to them.

    Returns:
      :class:`LinearSolveResult`. Meeting non-positive curvature stops the
      iteration (status NEGATIVE_CURVATURE): A is then not positive definite.
    """
    if not callable(matvec):
        raise ValueError(f"matvec must be callable, got {matvec!r}")
    tol = checks.real(tol, "tol", minimum=0, maximum=1)
    max_iterations = checks.integer(max_iterations, "max_iterations", minimum=1)
    if modes is not None and (np.ndim(modes) != np.ndim(rhs) + 1
                              or np.shape(modes)[1:] != np.shape(rhs)):
        raise ValueError(f"modes must have shape (k, *rhs.shape), got {np.shape(modes)} "
                         f"for rhs {np.shape(rhs)}")
    project = _projector(modes, np.ndim(rhs))

    b = project(rhs)
    b_norm = jnp.sqrt(jnp.sum(b * b))
    target = tol * b_norm

    def cond(s):
        w, r, p, rr, it, ok = s
        return (jnp.sqrt(rr) > target) & (it < max_iterations) & ok

    def body(s):
        w, r, p, rr, it, ok = s
        Ap = project(matvec(p, args))
        curv = jnp.sum(p * Ap)
        ok = curv > 0
        alpha = jnp.where(ok, rr / jnp.where(ok, curv, 1.0), 0.0)
        w = w + alpha * p
        r = r - alpha * Ap
        rr_new = jnp.sum(r * r)
        p = r + (rr_new / jnp.where(rr > 0, rr, 1.0)) * p
        return w, r, p, rr_new, it + 1, ok

    zero = jnp.zeros_like(b)
    init = (zero, b, b, b_norm ** 2, jnp.asarray(0, jnp.int32), jnp.asarray(True))
    w, r, _, rr, it, ok = jax.lax.while_loop(cond, body, init)
    done = ok & (jnp.sqrt(rr) <= target)
    residual = jnp.sqrt(rr) / jnp.where(b_norm > 0, b_norm, 1.0)
    status = jnp.where(done, int(Status.CONVERGED),
                       jnp.where(ok, int(Status.MAX_ITERATIONS), int(Status.NEGATIVE_CURVATURE)))
    return LinearSolveResult(project(w), done, it, residual, jnp.int32(status))
