"""A fixed preconditioner for relaxing the shell: the smooth modes of the
spring network, each at its own stiffness.

Contract
--------
``laplacian_preconditioner(mesh, degree)`` returns a linear operator
``P: (3N,) -> (3N,)`` (a pure JAX function of flat positions-shaped vectors,
symmetric positive definite, the same for every shape of the shell), meant as
the initial inverse Hessian of L-BFGS (``SolverConfig(precondition=
"laplacian")``; :func:`~adhesive_shell.optim.minimise` scales it by
``s.y / y.P y`` each iteration, so its overall size does not matter).

Why: the Hessian of E_tot spans ~6 decades at the paper's points (stiff
springs against soft bending and adhesion): at (150, 9), N = 812 its non-zero
eigenvalues run from 0.034 to 1.1e5 eps/sigma^2, at (1000, 1000) from 0.09 to
4.8e6, and L-BFGS needs thousands of iterations (benchmarks/results/precondition.md).
The stiff part is the spring network, whose stiffness grows with the square of
a deformation's wavenumber like a graph Laplacian's: preconditioning with the
inverse of the mesh's Laplacian L (shifted) brings the spread at (150, 9)
from 3.2e6 to 3.8e4 (the dense inverse) or 1.6e5 (the low-rank form below),
and cuts the iterations 2-14x (benchmarks/results/precondition.md).

Formula. With L the graph Laplacian of the springs (N x N: degree on the
diagonal, -1 per spring) and u_1..u_k, lambda_1..lambda_k the Rayleigh-Ritz
pairs of L on the real spherical harmonics of degree <= ``degree`` (k =
(degree + 1)^2, evaluated at the beads' rest directions; the discrete
Laplacian's lowest eigenvectors are close to them), per Cartesian component

    P q = q / (lambda_tail + c) + sum_i u_i (1/(lambda_i + c) - 1/(lambda_tail + c)) (u_i . q)

with lambda_tail = lambda_k (the largest Ritz value) and c = ``shift`` *
lambda_(2) (the first non-zero Ritz value, so that the shift scales with N
like the smooth modes do). So the smooth modes are treated exactly as
(L + c)^-1 would, and the finer ones alike (their stiffness spread, ~ the
Laplacian's top over lambda_tail, is what is left). Cost per application:
two (k, N) x (N, 3) products (22 us at k = 25, 54 us at k = 49, N = 812, on
one thread here), against 48 us for an energy+gradient (benchmarks/results/
precondition.md, section 4). The exact inverse of L + c (dense N x N) cuts the
iterations further, but its product alone costs 235 us, ~5x an energy
evaluation at N = 812, and grows as N^2.

Why not position dependent (the shell's own stretching Hessian): it would
have to be rebuilt and factored as the shape changes; this one is built once
per mesh, in NumPy, at trace time (the mesh is a static argument).

It is the default of every relaxation (``precondition="auto"``: this
operator at ``DEFAULT_DEGREE``, or on a mesh too coarse for it the highest
degree :func:`resolved_degree` finds; none for CG), decided by measurement:
docs/guide/speed-accuracy.md, "Defaults, and why".

Example:
  >>> r = relax(Params.create(1000., 1000.), mesh)  # preconditioned  # doctest: +SKIP
  >>> r = relax(Params.create(1000., 1000.), mesh, precondition="none")  # plain  # doctest: +SKIP
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np

from . import checks
from .mesh import Mesh

__all__ = ["laplacian_modes", "laplacian_preconditioner", "resolved_degree", "DEFAULT_DEGREE",
           "DEFAULT_SHIFT"]

#: Spherical-harmonic degree of the exact part (k = 49 modes); measured in
#: benchmarks/results/precondition.md.
DEFAULT_DEGREE = 6
#: c / lambda_(2): at degree 6, shifts 0.001, 0.01, 0.1, 1 took 0.60, 0.40, 0.57,
#: 0.58x plain L-BFGS's summed time over Figure 2's four points
#: (benchmarks/results/precondition.md, section 2).
DEFAULT_SHIFT = 0.01


def graph_laplacian(mesh: Mesh) -> np.ndarray:
    """(N, N) float64 graph Laplacian of the springs (dense: for checks)."""
    return _laplacian_apply(mesh, np.eye(mesh.n_beads))


def _laplacian_apply(mesh: Mesh, v: np.ndarray) -> np.ndarray:
    """L v for v (N, k) without forming L (sparse: one term per spring)."""
    e = np.asarray(mesh.edges)
    d = v[e[:, 0]] - v[e[:, 1]]
    out = np.zeros_like(v)
    np.add.at(out, e[:, 0], d)
    np.add.at(out, e[:, 1], -d)
    return out


@functools.lru_cache(maxsize=32)
def laplacian_modes(mesh: Mesh, degree: int = DEFAULT_DEGREE):
    """Rayleigh-Ritz pairs of the springs' graph Laplacian on the spherical
    harmonics of degree <= ``degree``: (U (k, N) orthonormal rows, lam (k,)
    ascending), k = (degree + 1)^2, float64 NumPy. Lengths do not enter (the
    Laplacian counts springs), so it is the same for every radius."""
    degree = checks.integer(degree, "precondition_degree", minimum=1, maximum=30)
    x = np.asarray(mesh.rest_positions, np.float64)
    d = x - x.mean(axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # Monomials x^a y^b z^c, a + b + c <= degree, restricted to the sphere span
    # exactly the harmonics of degree <= degree: (degree + 1)^2 dimensions.
    cols = [d[:, 0] ** a * d[:, 1] ** b * d[:, 2] ** c
            for a in range(degree + 1) for b in range(degree + 1 - a)
            for c in range(degree + 1 - a - b)]
    q, s, _ = np.linalg.svd(np.stack(cols, axis=1), full_matrices=False)
    k = (degree + 1) ** 2
    if len(s) < k or s[k - 1] < 1e-8 * s[0]:
        raise ValueError(f"precondition_degree={degree} is too high for a mesh of "
                         f"{mesh.n_beads} beads (the harmonics are not resolved)")
    basis = q[:, :k]
    small = basis.T @ _laplacian_apply(mesh, basis)
    lam, w = np.linalg.eigh(0.5 * (small + small.T))
    return (basis @ w).T.copy(), np.maximum(lam, 0.0)


def resolved_degree(mesh: Mesh, degree: int = DEFAULT_DEGREE) -> int | None:
    """The highest spherical-harmonic degree <= ``degree`` whose
    (degree + 1)^2 modes the mesh resolves with at most half as many modes as
    beads (what ``precondition="auto"`` and the minimum check use), or None
    on a mesh too coarse for degree 1."""
    for d in range(int(degree), 0, -1):
        if (d + 1) ** 2 <= mesh.n_beads // 2:
            try:
                laplacian_modes(mesh, d)
            except ValueError:
                continue
            return d
    return None


def laplacian_preconditioner(mesh: Mesh, degree: int = DEFAULT_DEGREE,
                             shift: float = DEFAULT_SHIFT, dtype=jnp.float64,
                             normalise: bool = False):
    """The operator P of the module docstring, ``(3N,) -> (3N,)`` (or (N, 3)
    -> (N, 3)) in ``dtype``. ``normalise``: P (lambda_tail + c), which leaves
    the fine modes unchanged and amplifies the smooth ones (for a dynamics
    whose time step is set by the stiffest mode, e.g. the NEB's FIRE).
    The returned function ``apply(q, args=None)`` ignores ``args`` (the
    :mod:`~adhesive_shell.optim` callback form) and carries P's largest eigenvalue as
    ``largest_eigenvalue`` ((lambda_tail + c) / c when normalised)."""
    shift = checks.real(shift, "precondition_shift", minimum=0)
    u, lam = laplacian_modes(mesh, degree)
    c = shift * lam[1]
    tail = float(1.0 / (lam[-1] + c))
    weights = 1.0 / (lam + c) - tail
    if normalise:
        weights, tail = weights / tail, 1.0
    n = mesh.n_beads
    u_j = jnp.asarray(u, dtype)
    w_j = jnp.asarray(weights, dtype)[:, None]

    def apply(q, args=None):
        q3 = q.reshape(n, 3)
        return (tail * q3 + u_j.T @ (w_j * (u_j @ q3))).reshape(q.shape)

    apply.largest_eigenvalue = float(tail + np.max(weights))
    return apply
