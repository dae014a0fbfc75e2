"""Pseudo-arclength continuation of equilibria through folds: the full S-shaped
branch, its stability, the spinodals and the barrier.

Contract
--------
``follow(params, mesh, x0, ...)`` traces the curve of equilibria
``grad_x E(x; lam) = 0`` in the plane (x, lam), where lam is one constant
(``parameter``, C_b by default) and x the 3N bead coordinates, starting from
an equilibrium ``x0`` at the constant's value in ``params``. It returns a
:class:`Branch`: at every point the constant, the shape, the energies, H/R and
Delta, max |grad E| (every point is a Newton-converged equilibrium, stable or
not), ``dlam_ds`` (the constant's rate along the curve), and with
``stability=True`` the lowest Hessian eigenvalues and the index (the number
of negative ones). Folds, where ``dlam_ds`` changes sign, are where a branch
ends as a minimum: the spinodals. Between two folds lies the unstable
branch; at a given lam its index-1 states are the transition states between
the two stable shapes, so ``E_saddle - E_minimum`` read off one continuation
is the barrier across the whole coexistence region (:func:`barriers`).

Method (Keller's pseudo-arclength). Unknowns u = (x, lam). A predictor step
``u + ds t`` along the unit tangent t, then Newton on the bordered system

    [ H + c M M^T   d(grad E)/dlam ] [dx  ]     [ grad E            ]
    [ t_x^T         t_lam          ] [dlam] = - [ t . (u - u_pred)  ]

where H is the Hessian and M the three zero modes (x/y translation, rotation
about z; :func:`~adhesive_shell.implicit.zero_modes`), shifted to
c = 10 x (Gershgorin bound on |H|) so that they neither make the matrix
singular nor appear among the lowest eigenvalues. The gradient and
d(grad E)/dlam are orthogonal to M (exact invariances), so Newton never moves
along a zero mode. The bordered matrix stays regular at a fold, where H
itself is singular: that is why this follows the curve around it while a
continuation in lam (``sweep``) jumps. The corrector is a chord Newton: the
bordered matrix of the last converged point, factorised once per step. The
tangent solves the bordered matrix of the new point with right-hand side
(0, 1), oriented to keep going the same way. The step ds grows by 1.5 after a
corrector in <= max_newton / 3 iterations, shrinks by 0.7 after >= 2/3 of
them, and halves (the step is retried) when it fails to converge in
``max_newton`` iterations (default 15: a chord iteration costs a gradient and
a triangular solve, the Hessian each step needs costs ~3N gradients).
Stability: the k eigenvalues of the shifted Hessian closest to zero, by
subspace iteration with its inverse (the LU factors are at hand) warm-started
from the previous point and a Rayleigh-Ritz step; ``index`` counts the
negative ones among them (a negative eigenvalue farther from zero than the
k-th closest would be missed; with k = 4 none was on the branches we traced,
checked against full ``eigvalsh`` in the tests).

Decision: the Hessian is formed densely (forward-mode Jacobian of the
hand-written gradient, chunks of 3N directions) and factorised by LAPACK.
For the paper's mesh (3N = 2436) this costs ~1-3 s per point on 2 CPU cores
and is exact, which makes folds (singular H) unproblematic; a Krylov
(MINRES) variant would be needed beyond N ~ 3000, so ``follow`` refuses
larger meshes. Only a fold (a turning point in lam) is followed around; a
symmetry-breaking (pitchfork) instability, where an eigenvalue crosses zero
without a fold, is reported through ``index`` but its new branch is not
followed.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from .energy import PAPER_SCENE, Params, Scene
from .implicit import gradient_and_hvp, zero_modes
from .mesh import Mesh
from .observables import asphericity, indentation
from .optim import Status, chord_newton, subspace_iteration

__all__ = ["Branch", "follow", "find_folds", "stability_changes", "barriers", "MAX_BEADS",
           "PARAMETERS"]

#: The largest mesh the dense bordered solve accepts (see the module docstring).
MAX_BEADS = 3000
#: The constants a branch can be continued in.
PARAMETERS = ("C_b", "C_s", "eps")


@dataclasses.dataclass
class Branch:
    """A traced curve of equilibria (K points). Units: lengths sigma, energies eps.

    Attributes:
      parameter: the continued constant's name; values: (K,) its values.
      positions: (K, N, 3); E_tot: (K,); energies: term name -> (K,).
      H_over_R, Delta: (K,) observables.
      max_grad: (K,) max_i |dE/dx_i| of each point (<= tol: an equilibrium).
      dlam_ds: (K,) d(value)/d(arclength): its sign changes at a fold.
      eigenvalues: (K, k) lowest Hessian eigenvalues (zero modes excluded),
        eps/sigma^2, or None without ``stability``; index: (K,) number of
        negative ones (0: a minimum, 1: a transition state), or None.
      folds: per fold, a dict with the interpolated ``value`` and ``E_tot``,
        ``H_over_R``, and ``between`` (the two point indices).
      converged: the continuation reached its end (bound, step count) without a
        Newton failure at the smallest step; message: why it stopped; status:
        a :class:`~adhesive_shell.optim.Status` code, CONVERGED or
        SUBSOLVE_FAILED (the corrector failed at the smallest step).
    """

    parameter: str
    values: np.ndarray
    positions: np.ndarray
    E_tot: np.ndarray
    energies: dict
    H_over_R: np.ndarray
    Delta: np.ndarray
    max_grad: np.ndarray
    dlam_ds: np.ndarray
    eigenvalues: np.ndarray | None
    index: np.ndarray | None
    folds: list
    converged: bool
    message: str
    status: int

    @property
    def stable(self):
        """(K,) bool: a minimum (index 0), or None without stability."""
        return None if self.index is None else self.index == 0


@functools.lru_cache(maxsize=16)
def _kernels(mesh: Mesh, scene: Scene, parameter: str):
    """Jitted gradient, d(gradient)/dlam and dense Hessian for one mesh/scene."""

    grad_x, hvp = gradient_and_hvp(scene, mesh)

    def at(params, lam):
        return dataclasses.replace(params, **{parameter: lam})

    def grad(x, lam, params):
        return grad_x(x, at(params, lam))

    def energies(x, lam, params):
        return scene.components(x, at(params, lam), mesh)

    def dgrad_dlam(x, lam, params):
        return jax.jvp(lambda l: grad(x, l, params), (lam,), (jnp.ones_like(lam),))[1]

    def hessian(x, lam, params):
        point = (x, at(params, lam))
        columns = jax.lax.map(lambda v: hvp(v.reshape(x.shape), point).reshape(-1),
                              jnp.eye(x.size, dtype=x.dtype), batch_size=256)
        return columns  # symmetric: rows are columns

    return (jax.jit(grad), jax.jit(energies), jax.jit(dgrad_dlam), jax.jit(hessian))


def _shifted(H, x):
    """H + c M M^T with the zero modes M at x and c = 10 x the Gershgorin bound."""
    M = np.asarray(zero_modes(jnp.asarray(x))).reshape(3, -1)
    c = 10.0 * float(np.max(np.sum(np.abs(H), axis=1)))
    return H + c * (M.T @ M)


def _check(params: Params, mesh: Mesh, x0, parameter, bounds, ds, ds_max, n_steps):
    if not isinstance(params, Params):
        raise ValueError(f"params must be an adhesive_shell.Params, got {type(params).__name__}")
    params.validate()
    if params.shape != ():
        raise ValueError(f"follow traces one shell: params must be scalars, got shape {params.shape}")
    if not isinstance(mesh, Mesh):
        raise ValueError(f"mesh must be an adhesive_shell.Mesh, got {type(mesh).__name__}")
    if mesh.n_beads > MAX_BEADS:
        raise ValueError(f"follow forms the dense Hessian; mesh has {mesh.n_beads} beads, "
                         f"more than MAX_BEADS={MAX_BEADS}")
    if parameter not in PARAMETERS:
        raise ValueError(f"parameter must be one of {PARAMETERS}, got {parameter!r}")
    x = np.asarray(x0, dtype=np.float64)
    if x.shape != (mesh.n_beads, 3) or not np.all(np.isfinite(x)):
        raise ValueError(f"x0 must be a finite ({mesh.n_beads}, 3) array, got shape {x.shape}")
    lo, hi = (float(b) for b in bounds)
    lam0 = float(getattr(params, parameter))
    if not (lo < hi and lo <= lam0 <= hi and lo > 0):
        raise ValueError(f"bounds must satisfy 0 < lo <= {parameter}={lam0:g} <= hi, got {bounds!r}")
    if not (ds > 0 and ds_max >= ds and np.isfinite(ds_max)):
        raise ValueError(f"need 0 < ds <= ds_max, got ds={ds!r}, ds_max={ds_max!r}")
    if not (isinstance(n_steps, int) and n_steps >= 1):
        raise ValueError(f"n_steps must be a positive integer, got {n_steps!r}")
    return x, lam0, lo, hi


def follow(params: Params, mesh: Mesh, x0, *, parameter: str = "C_b", direction: int = -1,
           bounds=(1.0, 12.0), ds: float = 0.05, ds_max: float = 0.5, n_steps: int = 200,
           scene: Scene = PAPER_SCENE, tol: float = 1e-8, max_newton: int = 15,
           stability: bool = True, k: int = 4, max_folds: int | None = None,
           stop_at_instability: bool = False, progress=None) -> Branch:
    """Trace the branch of equilibria through ``x0`` in ``parameter`` (module docstring).

    Args:
      params: scalar :class:`Params`; the continued constant starts at its value.
      mesh: the shell (at most :data:`MAX_BEADS` beads); x0: (N, 3), an
        equilibrium at ``params`` (e.g. ``relax(...).positions``), polished by
        Newton first.
      parameter: "C_b" (default), "C_s" or "eps"; direction: +1 or -1, the
        initial sense of travel in it.
      bounds: (lo, hi): stop when the constant leaves them.
      ds, ds_max: initial and largest arclength step (the norm is the
        Euclidean one of (x / sigma, constant)).
      n_steps: most points; tol: max |grad E| of every point (eps/sigma).
      scene: the energy terms (default the paper's).
      max_newton: most chord-Newton corrector iterations per point (they also
        set the step control, module docstring).
      stability: compute the k lowest eigenvalues and the index at each point.
      max_folds: stop at the point after this many folds (e.g. 1 to locate one
        spinodal); None: no limit.
      stop_at_instability: stop at the first point whose index differs from
        the start's (needs ``stability``): the branch's stability limit,
        whether a fold or a symmetry-breaking bifurcation, is then
        ``stability_changes(branch)[0]``.
      progress: optional callable(i, value) called after each point.

    Returns:
      :class:`Branch`, points in the order traced.

    Example:
      >>> r = relax(Params.create(300.0, 6.0), mesh)                    # doctest: +SKIP
      >>> b = follow(r.params, mesh, r.positions, bounds=(3.5, 6.5))    # doctest: +SKIP
      >>> [f["value"] for f in b.folds]     # the two spinodals            # doctest: +SKIP
    """
    x, lam, lo, hi = _check(params, mesh, x0, parameter, bounds, ds, ds_max, n_steps)
    if direction not in (1, -1):
        raise ValueError(f"direction must be +1 or -1, got {direction!r}")
    if max_folds is not None and not (isinstance(max_folds, int) and max_folds >= 1):
        raise ValueError(f"max_folds must be a positive integer or None, got {max_folds!r}")
    if stop_at_instability and not stability:
        raise ValueError("stop_at_instability=True needs stability=True (the index)")
    p64 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), params)
    m64 = mesh.astype(jnp.float64)
    grad, energies, dgrad, hessian = _kernels(m64, scene, parameter)
    n = x.size

    def F(x, lam):
        return np.asarray(grad(jnp.asarray(x), jnp.float64(lam), p64)).reshape(-1)

    def linearise(x, lam):
        """(shifted Hessian, its LU factors, d(grad E)/dlam) at (x, lam)."""
        H = _shifted(np.asarray(hessian(jnp.asarray(x), jnp.float64(lam), p64)), x)
        G = np.asarray(dgrad(jnp.asarray(x), jnp.float64(lam), p64)).reshape(-1)
        return H, jax.scipy.linalg.lu_factor(jnp.asarray(H)), G

    def bordered_lu(H, G, t):
        J = np.empty((n + 1, n + 1))
        J[:n, :n], J[:n, n], J[n, :n], J[n, n] = H, G, t[:n], t[n]
        return jax.scipy.linalg.lu_factor(jnp.asarray(J))

    def solve(lu, b):
        return np.array(jax.scipy.linalg.lu_solve(lu, jnp.asarray(b)))

    def feasible(x):
        return not scene.needs_positive_z or bool(np.all(x[:, 2] > 0))

    # The k eigenvalues of the shifted Hessian closest to zero: subspace
    # iteration with its inverse (the LU factors Newton uses anyway), warm
    # started from the previous point's subspace.
    rng = np.random.default_rng(0)
    basis = [rng.standard_normal((n, max(2 * k, 8)))]

    def lu_solve(b, lu):
        return solve(lu, b)

    # Polish x0 at fixed lam (Newton on grad E = 0 with the shifted Hessian).
    for _ in range(max_newton):
        f = F(x, lam)
        if np.max(np.abs(f)) <= tol:
            break
        H, lu, _ = linearise(x, lam)
        x = x - solve(lu, f).reshape(x.shape)
    if not (np.max(np.abs(F(x, lam))) <= tol and feasible(x)):
        raise ValueError(f"x0 is not an equilibrium at {parameter}={lam:g}: Newton did not "
                         f"reach max|grad E| <= {tol:g}; relax it first")
    H, lu, G = linearise(x, lam)
    t = np.concatenate([-solve(lu, G), [1.0]])  # (dx/dlam, 1) along the branch
    t *= direction / np.linalg.norm(t)

    rows = []

    def record(x, lam, t, H, lu):
        e = {k_: float(v) for k_, v in energies(jnp.asarray(x), jnp.float64(lam), p64).items()}
        row = dict(value=lam, x=x.copy(), energies=e, E_tot=sum(e.values()),
                   H_over_R=float(indentation(x, float(mesh.radius), mesh.rest_height)),
                   Delta=float(asphericity(x)), max_grad=float(np.max(np.abs(F(x, lam)))),
                   dlam_ds=float(t[n]))
        if stability:
            w, basis[0] = subspace_iteration(lu_solve, H, basis[0], lu, k=k)
            row["eigenvalues"], row["index"] = w, int(np.sum(w < 0))
        rows.append(row)
        if progress is not None:
            progress(len(rows) - 1, lam)

    def corrector_residual(v, args):
        """(grad E, arclength condition) at v = (x, lam) for the predictor
        u_pred along the tangent t: args = (t, u_pred, J)."""
        t, u_pred, _ = args
        f = F(v[:n].reshape(x.shape), float(v[n]))
        return np.concatenate([f, [float(t @ (v - u_pred))]])

    def admissible(v, args):
        return float(v[n]) > 0 and feasible(v[:n].reshape(x.shape))

    def chord_solve(b, args):
        return solve(args[2], b)  # the bordered LU factors J

    record(x, lam, t, H, lu)
    converged, message = True, f"stopped after n_steps={n_steps} points"
    step = ds
    while len(rows) < n_steps:
        u = np.concatenate([x.reshape(-1), [lam]])
        # Chord Newton: the bordered matrix of the last point, factorised once per step.
        J = bordered_lu(H, G, t)
        ok = False
        while not ok:
            u_pred = u + step * t
            v, ok, it = chord_newton(corrector_residual, u_pred, (t, u_pred, J),
                                     solve=chord_solve, tol=tol, max_iterations=max_newton,
                                     admissible=admissible)
            if not ok:
                step /= 2
                if step < 1e-4 * ds:
                    converged = False
                    message = f"Newton failed at the smallest step near {parameter}={lam:g}"
                    break
        if not ok:
            break
        x, lam = v[:n].reshape(x.shape), float(v[n])
        H, lu, G = linearise(x, lam)
        t_new = solve(bordered_lu(H, G, t), np.concatenate([np.zeros(n), [1.0]]))
        t_new /= np.linalg.norm(t_new)
        t = t_new if t_new @ t > 0 else -t_new
        record(x, lam, t, H, lu)
        # Chord iterations are cheap next to the Hessian each step needs, so
        # the step only shrinks when the corrector is close to failing.
        grow, shrink = max_newton // 3, (2 * max_newton) // 3
        step = min(step * 1.5, ds_max) if it <= grow else (step * 0.7 if it >= shrink else step)
        if not lo <= lam <= hi:
            message = f"{parameter} left the bounds [{lo:g}, {hi:g}]"
            break
        turns = sum(np.sign(a_["dlam_ds"]) != np.sign(b_["dlam_ds"])
                    for a_, b_ in zip(rows[:-1], rows[1:]))
        if max_folds is not None and turns >= max_folds:
            message = f"stopped after max_folds={max_folds} fold(s)"
            break
        if stop_at_instability and rows[-1]["index"] != rows[0]["index"]:
            message = (f"stopped where the index changed ({rows[0]['index']} -> "
                       f"{rows[-1]['index']}) near {parameter}={lam:g}")
            break

    values = np.array([r["value"] for r in rows])
    dlam = np.array([r["dlam_ds"] for r in rows])
    E = np.array([r["E_tot"] for r in rows])
    hr = np.array([r["H_over_R"] for r in rows])
    folds = find_folds(values, dlam, E, hr)
    return Branch(parameter=parameter, values=values,
                  positions=np.stack([r["x"] for r in rows]), E_tot=E,
                  energies={name: np.array([r["energies"][name] for r in rows])
                            for name in rows[0]["energies"]},
                  H_over_R=hr, Delta=np.array([r["Delta"] for r in rows]),
                  max_grad=np.array([r["max_grad"] for r in rows]), dlam_ds=dlam,
                  eigenvalues=np.stack([r["eigenvalues"] for r in rows]) if stability else None,
                  index=np.array([r["index"] for r in rows]) if stability else None,
                  folds=folds, converged=converged, message=message,
                  status=int(Status.CONVERGED if converged else Status.SUBSOLVE_FAILED))


def find_folds(values, dlam_ds, E_tot, H_over_R) -> list:
    """The folds of a traced branch (arrays (K,) in the order traced): where
    ``dlam_ds`` changes sign, the constant, E_tot and H/R interpolated
    linearly to its zero, and ``between``, the two point indices."""
    folds = []
    for i in range(len(values) - 1):
        if np.sign(dlam_ds[i]) != np.sign(dlam_ds[i + 1]) and dlam_ds[i] != 0:
            w = dlam_ds[i] / (dlam_ds[i] - dlam_ds[i + 1])  # linear in the point index
            folds.append(dict(value=float(values[i] + w * (values[i + 1] - values[i])),
                              E_tot=float(E_tot[i] + w * (E_tot[i + 1] - E_tot[i])),
                              H_over_R=float(H_over_R[i] + w * (H_over_R[i + 1] - H_over_R[i])),
                              between=(i, i + 1)))
    return folds


def stability_changes(branch: Branch) -> list:
    """Where a traced branch changes stability: every change of its index.

    A change that coincides with a fold (a sign change of ``dlam_ds`` at the
    same or a neighbouring point pair) is a saddle-node: ``kind`` "fold" and
    ``value`` the fold's. Otherwise an eigenvalue crossed zero while the
    branch went on in the same direction, a bifurcation that breaks a
    symmetry: ``kind`` "bifurcation", and ``value`` the constant where the
    eigenvalue that changed sign is zero, interpolated linearly between the
    two points: the eigenvalue number min(a, b) in ascending order (counting
    from 0) when the index goes from a to b, the one whose sign differs.

    Returns a list of dicts: ``value``, ``kind``, ``index`` (before, after),
    ``between`` (the two point indices), ``E_tot`` and ``H_over_R``
    interpolated at ``value``.
    """
    if branch.index is None:
        raise ValueError("stability_changes needs a branch traced with stability=True")
    idx, w, v = branch.index, branch.eigenvalues, branch.values
    out = []
    for i in range(len(idx) - 1):
        a_, b_ = int(idx[i]), int(idx[i + 1])
        if a_ == b_:
            continue
        fold = next((f for f in branch.folds if abs(f["between"][0] - i) <= 1), None)
        change = dict(index=(a_, b_), between=(i, i + 1))
        if fold is not None:
            change.update(kind="fold", value=fold["value"], E_tot=fold["E_tot"],
                          H_over_R=fold["H_over_R"])
        else:
            j = min(a_, b_)  # the eigenvalue (in ascending order) whose sign differs
            w0, w1 = float(w[i, j]), float(w[i + 1, j])
            t = w0 / (w0 - w1) if w0 != w1 else 0.5

            def at(y):
                return float(y[i] + t * (y[i + 1] - y[i]))

            change.update(kind="bifurcation", value=at(v), E_tot=at(branch.E_tot),
                          H_over_R=at(branch.H_over_R))
        out.append(change)
    return out


def barriers(branch: Branch, values) -> dict:
    """Barrier heights across the coexistence region from one traced S-curve.

    Between two folds the branch is three-valued in the constant: the two
    outer pieces are the stable shapes, the middle one (index 1 where
    stability was computed) holds the transition states. At each of
    ``values`` inside the fold interval, E_tot on each piece is interpolated
    linearly between neighbouring points.

    Returns a dict of (len(values),) arrays: ``first`` (E_tot of the piece
    traced first, before the first fold), ``saddle``, ``second``, and the
    barriers ``forward = saddle - first`` and ``backward = saddle - second``
    (eps units); NaN where a value is outside the region.
    """
    if len(branch.folds) < 2:
        raise ValueError(f"barriers need a branch with two folds, this one has "
                         f"{len(branch.folds)}")
    i1 = branch.folds[0]["between"][1]
    i2 = branch.folds[1]["between"][1]
    pieces = {"first": slice(0, i1), "saddle": slice(i1 - 1, i2), "second": slice(i2 - 1, None)}
    values = np.atleast_1d(np.asarray(values, dtype=np.float64))
    out = {}
    for name, sl in pieces.items():
        v, e = branch.values[sl], branch.E_tot[sl]
        order = np.argsort(v)
        out[name] = np.interp(values, v[order], e[order], left=np.nan, right=np.nan)
    out["forward"] = out["saddle"] - out["first"]
    out["backward"] = out["saddle"] - out["second"]
    return out
