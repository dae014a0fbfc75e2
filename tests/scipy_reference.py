"""An independent relaxation of the paper's model: the plain-NumPy energy and
hand-written gradient of tests/numpy_model.py minimised by SciPy, polished by
Newton steps, so that it stops at the package's own convergence test
max_i |dE/dx_i| <= tol.

Why a polish: SciPy's L-BFGS-B line search works on E, and on the paper's
mesh it stalls ("RELATIVE REDUCTION OF F <= FACTR*EPSMCH") once the decrease
of E reaches float64 round-off of E itself (|E| ~ 300-7000 eps, so about
1e-13 eps): measured at Figure 2's points it stopped at max |grad E| =
4e-4 (a), 9e-6 (b), 5e-5 (c), and restarting it does not help. Newton steps
need only the gradient: H d = -g is solved by MINRES (which accepts the three
zero modes of the Hessian, translations in x, y and the rotation about z: the
gradient has no component along them) with Hessian-vector products from
central differences of the analytic gradient; the solve is loose at the
first step and tightened at each further one. Measured: 2 steps at
Figure 2's (c), 3 at (a) (the stiff sphere, whose near-zero modes need the
tight solves: with a fixed relative residual of 1e-4 the steps stalled
near 1e-5 there). Nothing here calls the
package's solver, energy or Hessian; the mesh is read only through
numpy_model.NumpyShell (its index tables).

Threads: SciPy and NumPy's OpenBLAS run on one thread while :func:`relax`
works (:func:`single_threaded_blas`). In a process that has also run JAX
(a pytest session), OpenBLAS's default threads fight XLA's pool on a 2-core
machine: L-BFGS-B at Figure 2's point (c) took 66 s with them and 9.6 s
with one thread (the same 6150 evaluations; benchmarks/speed_accuracy.py
pins OPENBLAS_NUM_THREADS=1 for the same reason, but that variable acts only
before NumPy loads).
"""

from __future__ import annotations

import contextlib
import ctypes

import numpy as np

from numpy_model import NumpyShell, minimize


_SET = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
        "openblas_set_num_threads64_", "openblas_set_num_threads")
_GET = ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
        "openblas_get_num_threads64_", "openblas_get_num_threads")


def _openblas_libraries():
    """(set, get) function pairs of every OpenBLAS loaded in this process
    (NumPy and SciPy each bundle one), found in /proc/self/maps; empty where
    that file does not exist."""
    try:
        with open("/proc/self/maps") as f:
            paths = sorted({line.split()[-1] for line in f
                            if "openblas" in line.split()[-1].lower() and ".so" in line})
    except OSError:
        return []
    found = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        setter = next((getattr(lib, n) for n in _SET if hasattr(lib, n)), None)
        getter = next((getattr(lib, n) for n in _GET if hasattr(lib, n)), None)
        if setter is not None and getter is not None:
            setter.argtypes, getter.restype = [ctypes.c_int], ctypes.c_int
            found.append((setter, getter))
    return found


@contextlib.contextmanager
def single_threaded_blas():
    """Run the block with every loaded OpenBLAS on one thread, then restore."""
    import scipy.optimize  # noqa: F401  (load SciPy's OpenBLAS before looking for it)
    import scipy.sparse.linalg  # noqa: F401

    libs = _openblas_libraries()
    before = [get() for _, get in libs]
    for set_, _ in libs:
        set_(1)
    try:
        yield len(libs)
    finally:
        for (set_, _), n in zip(libs, before):
            set_(n)


def _grad(shell: NumpyShell, x):
    return shell.value_and_grad(x)[1]


def newton_polish(shell: NumpyShell, x, tol: float = 1e-6, max_steps: int = 20,
                  fd_step: float = 1e-6):
    """Newton steps from ``x`` (N, 3) until max |grad E| <= tol.

    Each step solves H d = -g by MINRES (relative residual 1e-4 at the first
    step, 100 times smaller at each further one, down to 1e-10), with
    H v = (g(x + s v) - g(x - s v)) / 2s,
    s = ``fd_step`` / max|v| (sigma); a step is kept only if it lowers
    max |grad E| (it is halved otherwise, up to 8 times). Returns
    (x (N, 3), max |grad E|, steps taken).
    """
    from scipy.sparse.linalg import LinearOperator, minres

    flat = np.asarray(x, dtype=np.float64).reshape(-1).copy()
    g = _grad(shell, flat)
    worst = float(np.max(np.abs(g)))
    steps = 0
    while worst > tol and steps < max_steps:
        def hessp(v, at=flat):
            v = np.asarray(v, dtype=np.float64).reshape(-1)
            size = float(np.max(np.abs(v)))
            if size == 0:
                return np.zeros_like(v)
            s = fd_step / size
            return (_grad(shell, at + s * v) - _grad(shell, at - s * v)) / (2 * s)

        op = LinearOperator((flat.size, flat.size), matvec=hessp, dtype=np.float64)
        # Loose first (one step is usually enough), tighter when a step did not
        # do: near-zero modes need an accurate solve.
        d, _ = minres(op, -g, rtol=max(1e-4 * 1e-2 ** steps, 1e-10), maxiter=3000)
        scale, accepted = 1.0, False
        for _ in range(8):
            trial = flat + scale * d
            g_trial = _grad(shell, trial)
            w_trial = float(np.max(np.abs(g_trial)))
            if np.all(trial.reshape(-1, 3)[:, 2] > 0) and w_trial < worst:
                flat, g, worst, accepted = trial, g_trial, w_trial, True
                break
            scale /= 2
        steps += 1
        if not accepted:
            break
    return flat.reshape(-1, 3), worst, steps


def relax(mesh, C_s, C_b, x0, eps: float = 1.0, sigma: float = 1.0, tol: float = 1e-6,
          max_iterations: int = 50000) -> dict:
    """Relax the paper's shell with SciPy from ``x0`` (N, 3): L-BFGS-B
    (numpy_model.minimize, history 5, gtol = tol), then :func:`newton_polish`
    to max |grad E| <= tol.

    Returns a dict: x (N, 3), E_tot, components (E_s, E_b, W), grad (N, 3),
    max_grad, converged (max_grad <= tol), lbfgs_max_grad, lbfgs_iterations,
    newton_steps, message (L-BFGS-B's).
    """
    shell = NumpyShell(mesh, C_s, C_b, eps, sigma)
    with single_threaded_blas():
        first = minimize(shell, x0, tol=tol, max_iterations=max_iterations)
        x, worst, steps = newton_polish(shell, first["x"], tol=tol)
    e, g = shell.value_and_grad(x.reshape(-1))
    return dict(x=x, E_tot=float(e), components=shell.components(x), grad=g.reshape(-1, 3),
                max_grad=float(np.max(np.abs(g))), converged=bool(worst <= tol),
                lbfgs_max_grad=first["max_grad"], lbfgs_iterations=first["iterations"],
                newton_steps=steps, message=first["message"])
