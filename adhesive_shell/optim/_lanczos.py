"""Lanczos with full reorthogonalisation."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp


def lanczos(matvec: Callable, v0, args=None, *, key, iterations: int, project=None):
    """Lanczos with full reorthogonalisation for a symmetric operator.

    Args:
      matvec: ``matvec(v, args) -> A v`` for v (n,).
      v0: (n,) start (normalised here).
      args: any pytree passed to ``matvec`` and ``project`` unchanged.
      key: a ``jax.random`` key, for the restarts.
      iterations: m, the Krylov steps (static).
      project: optional ``project(v, args) -> v``, an orthogonal projector
        applied after each reorthogonalisation (e.g. removing zero modes).

    Returns:
      ``(basis (m, n), alpha (m,), beta (m,))``, beta[j] the coupling of basis
      j and j + 1: the tridiagonal matrix has ``alpha`` on its diagonal and
      ``beta[:-1]`` beside it. When the Krylov space closes (an invariant
      subspace: degenerate eigenvalues are found once per start), it restarts
      from a fresh random vector orthogonal to the basis with beta[j] = 0, so
      the remaining directions are still explored. Pure JAX (jit, vmap).
    """
    if project is None:
        def project(v, args):
            return v
    n = v0.shape[0]
    m = iterations
    basis = jnp.zeros((m + 1, n), v0.dtype).at[0].set(v0 / jnp.linalg.norm(v0))

    def orthogonalise(w, basis, mask):
        b = basis * mask
        for _ in range(2):  # twice is enough (Kahan-Parlett)
            w = project(w - b.T @ (b @ w), args)
        return w

    def step(j, state):
        basis, alpha, beta, scale = state
        v = basis[j]
        w = matvec(v, args)
        a = jnp.dot(v, w)
        w = w - a * v - jnp.where(j > 0, beta[j - 1], 0.0) * basis[jnp.maximum(j - 1, 0)]
        mask = (jnp.arange(m + 1) <= j).astype(v0.dtype)[:, None]
        w = orthogonalise(w, basis, mask)
        b = jnp.linalg.norm(w)
        scale = jnp.maximum(scale, jnp.abs(a) + b)
        closed = b <= 1e-10 * scale
        fresh = orthogonalise(project(jax.random.normal(jax.random.fold_in(key, j), (n,),
                                                        v0.dtype), args), basis, mask)
        nxt = jnp.where(closed, fresh / jnp.linalg.norm(fresh), w / jnp.where(closed, 1.0, b))
        basis = basis.at[j + 1].set(nxt)
        return basis, alpha.at[j].set(a), beta.at[j].set(jnp.where(closed, 0.0, b)), scale

    alpha = jnp.zeros(m, v0.dtype)
    beta = jnp.zeros(m, v0.dtype)
    init = (basis, alpha, beta, jnp.zeros((), v0.dtype))
    basis, alpha, beta, _ = jax.lax.fori_loop(0, m, step, init)
    return basis[:m], alpha, beta
