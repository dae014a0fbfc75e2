"""Host-side (NumPy) iterations on dense linear algebra: a chord Newton
corrector and subspace iteration for the eigenvalues closest to zero."""

from __future__ import annotations

from typing import Callable

import numpy as np


def chord_newton(fn: Callable, v0, args=None, *, solve: Callable, tol: float,
                 max_iterations: int, admissible: Callable | None = None):
    """Chord Newton for fn(v) = 0: ``v <- v - J^-1 fn(v)`` with one fixed
    linearisation J (factorised once by the caller).

    Args:
      fn: ``fn(v, args) -> (n,)`` residual at v (n,), NumPy.
      v0: (n,) start.
      args: passed to ``fn``, ``solve`` and ``admissible`` unchanged.
      solve: ``solve(b, args) -> J^-1 b`` for b (n,).
      tol: converged when max |fn(v)| <= tol.
      max_iterations: residual evaluations at most.
      admissible: optional ``admissible(v, args) -> bool``: stop (not
        converged) at a point outside the domain, before evaluating fn there.

    Returns:
      ``(v, converged, iterations)``: the last point, whether it converged,
      and the number of corrections applied before it. Also stops, not
      converged, when a correction leaves v non-finite.
    """
    v = np.array(v0, dtype=float)
    it = 0
    for it in range(max_iterations):
        if admissible is not None and not admissible(v, args):
            return v, False, it
        f = fn(v, args)
        if np.max(np.abs(f)) <= tol:
            return v, True, it
        v = v - solve(f, args)
        if not np.all(np.isfinite(v)):
            return v, False, it
    return v, False, it


def subspace_iteration(solve: Callable, matrix, basis, args=None, *, k: int,
                       iterations: int = 12):
    """The k eigenvalues of a symmetric ``matrix`` (n, n) closest to zero:
    subspace (inverse) iteration on ``basis`` (n, p), p >= k, then Rayleigh-Ritz.

    Args:
      solve: ``solve(V, args) -> matrix^-1 V`` for V (n, p) (e.g. LU factors
        at hand).
      matrix: (n, n) dense symmetric matrix.
      basis: (n, p) start (warm: the previous call's returned basis).
      args: passed to ``solve`` unchanged.
      k: how many eigenvalues; iterations: inverse-iteration steps.

    Returns:
      ``(eigenvalues (k,) ascending, basis (n, p))``: the Ritz values closest
      to zero and the Ritz vectors, the warm start of the next call.
    """
    V = basis
    for _ in range(iterations):
        V, _ = np.linalg.qr(solve(V, args))
    w, S = np.linalg.eigh(V.T @ matrix @ V)
    order = np.argsort(np.abs(w))
    return np.sort(w[order[:k]]), V @ S
