"""LOBPCG: the lowest eigenpairs of a symmetric operator, preconditioned and
warm-startable (Knyazev 2001)."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Eigenpairs:
    """What :func:`lobpcg` found (a pytree: it crosses jit and vmap).

    Attributes:
      eigenvalues: (k,) ascending Ritz values.
      eigenvectors: (k, n) orthonormal Ritz vectors.
      residuals: (k,) |A v - theta v| of each pair: how far each Ritz value
        can be trusted (an eigenvalue of A lies within it).
      iterations: block iterations taken (each costs k products with A).
      converged: every residual <= ``tol``.
    """

    eigenvalues: Any
    eigenvectors: Any
    residuals: Any
    iterations: Any
    converged: Any


def _identity(v, args):
    return v


def lobpcg(matvec: Callable, x0, args=None, *, tol: float = 1e-3, max_iterations=50,
           precondition: Callable | None = None, project: Callable | None = None,
           done: Callable | None = None) -> Eigenpairs:
    """The k lowest eigenpairs of a symmetric operator A by the locally
    optimal block preconditioned conjugate gradient method.

    Each iteration minimises the Rayleigh quotient over span[X, T R, P]
    (Rayleigh-Ritz on 3k vectors): X the current block, R = A X - X Theta its
    residuals, T the preconditioner, P the previous step. Ritz values
    decrease monotonically towards the eigenvalues from above, so a Ritz
    value below zero proves that A has a negative eigenvalue; a good start
    (the eigenvectors of a neighbouring problem) converges in a few
    iterations. Pure JAX (jit, vmap over a batch of problems).

    Args:
      matvec: ``matvec(v, args) -> A v`` for v (n,).
      x0: (k, n) start block, full rank (orthonormalised here).
      args: any pytree passed to ``matvec``, ``precondition``, ``project``.
      tol: stop when every residual |A v - theta v| <= tol.
      max_iterations: at most this many iterations (may be traced: one
        compilation serves a cold start's cap and a warm start's).
      precondition: ``T(r, args) -> r'``, symmetric positive definite, an
        approximate inverse of A (default: none).
      project: ``project(v, args) -> v``, an orthogonal projector onto the
        subspace searched (e.g. removing zero modes); default none.
      done: ``done(theta, residuals, args) -> bool``, an earlier stop (e.g.
        once the sign of the lowest eigenvalue is decided); checked with the
        tolerance, which still stops the iteration when reached.

    Returns:
      :class:`Eigenpairs`.
    """
    precondition = _identity if precondition is None else precondition
    project = _identity if project is None else project
    k = x0.shape[0]
    dt = x0.dtype
    apply = jax.vmap(lambda v: matvec(v, args))
    proj = jax.vmap(lambda v: project(v, args))
    prec = jax.vmap(lambda v: precondition(v, args))
    big = jnp.asarray(jnp.finfo(dt).max ** 0.25, dt)

    def orthonormal(s):
        """T with T s orthonormal rows (dependent directions zeroed) and the
        mask of the kept ones: from the Gram matrix's eigenvectors, twice
        (the second pass restores the orthonormality the first loses to
        nearly dependent directions)."""
        s_norm = jnp.linalg.norm(s, axis=1)
        scale = jnp.where(s_norm > 0, 1.0 / jnp.where(s_norm > 0, s_norm, 1.0), 0.0)
        t = jnp.diag(scale)
        for _ in range(2):
            q = t @ s
            g = q @ q.T
            w, u = jnp.linalg.eigh(0.5 * (g + g.T))
            keep = w > 1e-8 * jnp.max(w)
            inv = jnp.where(keep, 1.0 / jnp.sqrt(jnp.where(keep, w, 1.0)), 0.0)
            t = (inv[:, None] * u.T) @ t
        # Rows zeroed by the first pass have a zero Gram eigenvalue in the
        # second, so ``keep`` of the last pass marks every kept direction.
        return t, keep

    def ritz(s, hs, size):
        t, keep = orthonormal(s)
        a = t @ (s @ hs.T) @ t.T
        a = 0.5 * (a + a.T) + jnp.diag(jnp.where(keep, 0.0, big))
        theta, c = jnp.linalg.eigh(a)
        coef = c[:, :size].T @ t          # (size, rows of s)
        return theta[:size], coef

    x = proj(x0)
    hx = apply(x)
    theta, coef = ritz(x, hx, k)
    x, hx = coef @ x, coef @ hx
    p = jnp.zeros_like(x)
    hp = jnp.zeros_like(x)

    def residuals(x, hx, theta):
        r = proj(hx - theta[:, None] * x)
        return r, jnp.linalg.norm(r, axis=1)

    def cond(state):
        it, x, hx, p, hp, theta = state
        res = residuals(x, hx, theta)[1]
        stop = jnp.max(res) <= tol
        if done is not None:
            stop = stop | done(theta, res, args)
        return (it < max_iterations) & ~stop

    def body(state):
        it, x, hx, p, hp, theta = state
        r, _ = residuals(x, hx, theta)
        w = proj(prec(r))
        w = proj(w - (w @ x.T) @ x)
        hw = apply(w)
        s = jnp.concatenate([x, w, p])
        hs = jnp.concatenate([hx, hw, hp])
        theta, coef = ritz(s, hs, k)
        x_new, hx_new = coef @ s, coef @ hs
        p_new, hp_new = coef[:, k:] @ s[k:], coef[:, k:] @ hs[k:]
        return it + 1, x_new, hx_new, p_new, hp_new, theta

    it, x, hx, p, hp, theta = jax.lax.while_loop(
        cond, body, (jnp.zeros((), jnp.int32), x, hx, p, hp, theta))
    norms = jnp.linalg.norm(x, axis=1)
    x = x / norms[:, None]
    hx = hx / norms[:, None]
    res = residuals(x, hx, theta)[1]
    return Eigenpairs(theta, x, res, it, jnp.all(res <= tol))
