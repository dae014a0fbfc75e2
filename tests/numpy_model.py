"""The paper's energy in plain NumPy with hand-written gradients: the baseline a
user would otherwise write, minimized by scipy.optimize.minimize (the SciPy
baseline of benchmarks/speed_accuracy.py).

Equations (docs/model.md; Tamura, Komura, Kato eqs. 1-3), lengths in sigma,
energies in eps:

* E_s = sum_n (1/2) C_s ((L_n - L0_n) / L0_n)^2 over springs;
* E_b = sum_(a,b) (1/2) C_b |n_a - n_b|^2 over triangle pairs sharing an edge;
* W = sum_i (2^(8/3)/3) eps [(sigma/z_i)^12 - (sigma/z_i)^3].

The mesh tables (springs, rest lengths, triangles, hinges) are read from an
``adhesive_shell.Mesh`` once, as plain NumPy arrays; the energy and gradient
use nothing else from the package. Gradients are accumulated with
``np.bincount`` (faster than ``np.add.at``). tests/test_baselines.py checks
energy and gradient against the package (1e-10 relative) and the gradient
against central finite differences.

SciPy's stopping tests and ours: ``relax`` stops when max_i |dE/dx_i| <= tol.
L-BFGS-B's ``gtol`` is exactly that test (its projected gradient equals the
gradient with no bounds), so ``gtol = tol``. CG's ``gtol`` is on
``norm(g, ord=inf)`` as well (SciPy's default ``norm=inf``), so also
``gtol = tol``. Both are further stopped by their own tests (L-BFGS-B's
``ftol`` on the relative decrease of f, which we set to 0 so that only gtol
and the line search end a run; CG stops when its line search fails), which
is why :func:`minimize` reports the final max |grad E| recomputed here rather
than SciPy's success flag.
"""

from __future__ import annotations

import numpy as np

ADHESION_PREFACTOR = 2.0 ** (8.0 / 3.0) / 3.0


class NumpyShell:
    """E_tot and dE_tot/dx of one shell, in float64 NumPy.

    Args:
      mesh: an ``adhesive_shell.Mesh`` (only its index tables and rest lengths
        are read).
      C_s, C_b, eps, sigma: the constants of eqs. (1)-(3) (floats).
    """

    def __init__(self, mesh, C_s, C_b, eps=1.0, sigma=1.0):
        self.edges = np.asarray(mesh.edges, dtype=np.int64)
        self.rest = np.asarray(mesh.rest_lengths, dtype=np.float64)
        self.faces = np.asarray(mesh.faces, dtype=np.int64)
        self.hinges = np.asarray(mesh.hinges, dtype=np.int64)
        self.n = int(mesh.n_beads)
        self.C_s, self.C_b, self.eps, self.sigma = map(float, (C_s, C_b, eps, sigma))
        self.evaluations = 0

    def components(self, x):
        """{"E_s", "E_b", "W"} of an (N, 3) configuration."""
        x = np.asarray(x, dtype=np.float64).reshape(self.n, 3)
        d = x[self.edges[:, 1]] - x[self.edges[:, 0]]
        strain = np.sqrt(np.einsum("ij,ij->i", d, d)) / self.rest - 1
        n, _ = self._normals(x)
        dn = n[self.hinges[:, 0]] - n[self.hinges[:, 1]]
        s3 = (self.sigma / x[:, 2]) ** 3
        return {"E_s": 0.5 * self.C_s * float(strain @ strain),
                "E_b": 0.5 * self.C_b * float(np.einsum("ij,ij->", dn, dn)),
                "W": ADHESION_PREFACTOR * self.eps * float(np.sum(s3 ** 4 - s3))}

    def _normals(self, x):
        p0, p1, p2 = (x[self.faces[:, k]] for k in range(3))
        c = np.cross(p1 - p0, p2 - p0)
        norm = np.sqrt(np.einsum("ij,ij->i", c, c))
        return c / norm[:, None], norm

    def _scatter(self, index, values):
        """(N, 3): sum of ``values`` rows onto beads ``index``."""
        return np.stack([np.bincount(index, values[:, k], minlength=self.n)
                         for k in range(3)], axis=1)

    def value_and_grad(self, flat):
        """(E_tot, dE_tot/dx) for a flat (3N,) configuration; E = +inf (and a
        zero gradient) where some z <= 0, so a line search backs off."""
        self.evaluations += 1
        x = np.asarray(flat, dtype=np.float64).reshape(self.n, 3)
        z = x[:, 2]
        if np.any(z <= 0):
            return np.inf, np.zeros(3 * self.n)
        i, j = self.edges[:, 0], self.edges[:, 1]
        # Stretching: dE/dx_j = C_s strain / L0 * d / L = -dE/dx_i.
        d = x[j] - x[i]
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        strain = length / self.rest - 1
        e_s = 0.5 * self.C_s * float(strain @ strain)
        f = (self.C_s * strain / (self.rest * length))[:, None] * d
        grad = self._scatter(np.concatenate([j, i]), np.concatenate([f, -f]))
        # Bending: dE/dn_a = C_b (n_a - n_b) summed over the hinges of a, then
        # through n = c/|c|: dE/dc = (I - n n^T) dE/dn / |c|, and
        # c = (p1 - p0) x (p2 - p0) gives d(c.v)/dp_k = v x (p_{k+2} - p_{k+1}).
        p = [x[self.faces[:, k]] for k in range(3)]
        c = np.cross(p[1] - p[0], p[2] - p[0])
        c_norm = np.sqrt(np.einsum("ij,ij->i", c, c))
        n = c / c_norm[:, None]
        a, b = self.hinges[:, 0], self.hinges[:, 1]
        dn = n[a] - n[b]
        e_b = 0.5 * self.C_b * float(np.einsum("ij,ij->", dn, dn))
        nf = len(self.faces)
        g_n = self.C_b * np.stack([np.bincount(a, dn[:, k], minlength=nf)
                                   - np.bincount(b, dn[:, k], minlength=nf)
                                   for k in range(3)], axis=1)
        g_c = (g_n - n * np.einsum("ij,ij->i", n, g_n)[:, None]) / c_norm[:, None]
        corners = np.concatenate([np.cross(g_c, p[(k + 2) % 3] - p[(k + 1) % 3])
                                  for k in range(3)])
        grad += self._scatter(self.faces.T.reshape(-1), corners)
        # Adhesion: dW/dz = A eps (3 s^3 - 12 s^12) / z.
        s3 = (self.sigma / z) ** 3
        s12 = s3 ** 4
        amp = ADHESION_PREFACTOR * self.eps
        w = amp * float(np.sum(s12 - s3))
        grad[:, 2] += amp * (3 * s3 - 12 * s12) / z
        return e_s + e_b + w, grad.reshape(-1)


def minimize(shell: NumpyShell, x0, method="L-BFGS-B", tol=1e-6, max_iterations=20000,
             history=5):
    """Relax ``shell`` from ``x0`` ((N, 3)) with scipy.optimize.minimize.

    ``method`` is "L-BFGS-B" (history ``history``, the package's default m = 5)
    or "CG". Stops at max |grad E| <= ``tol`` (see the module docstring for how
    SciPy's gtol maps onto it) or after ``max_iterations`` iterations.

    Returns a dict: x (N, 3), E_tot, max_grad (recomputed here), converged
    (max_grad <= tol and all z > 0), iterations, evaluations, message.
    """
    from scipy.optimize import minimize as sp_minimize

    shell.evaluations = 0
    if method == "L-BFGS-B":
        options = dict(gtol=tol, ftol=0.0, maxiter=max_iterations, maxcor=history,
                       maxfun=10 * max_iterations)
    elif method == "CG":
        options = dict(gtol=tol, maxiter=max_iterations, norm=np.inf)
    else:
        raise ValueError(f"method must be 'L-BFGS-B' or 'CG', got method={method!r}")
    res = sp_minimize(shell.value_and_grad, np.asarray(x0, dtype=np.float64).reshape(-1),
                      jac=True, method=method, options=options)
    evaluations = shell.evaluations
    e, g = shell.value_and_grad(res.x)
    max_grad = float(np.max(np.abs(g)))
    x = res.x.reshape(shell.n, 3)
    return dict(x=x, E_tot=float(e), max_grad=max_grad,
                converged=bool(max_grad <= tol and np.all(x[:, 2] > 0)),
                iterations=int(res.nit), evaluations=evaluations, message=str(res.message))
