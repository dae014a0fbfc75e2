"""Stability of a relaxed shape: the lowest eigenvalues of the Hessian of E_tot.

Contract
--------
``lowest_modes(params, mesh, positions, k)`` returns a :class:`Modes`: the k
lowest eigenvalues of the Hessian H of E_tot at ``positions`` (eps/sigma^2),
on the complement of the three zero modes (x/y translation, rotation about
z), their eigenvectors (k, N, 3), and each Ritz pair's residual
|H v - lambda v|, which says how far an eigenvalue can be trusted. H is never
formed: Lanczos with full reorthogonalisation on Hessian-vector products
(``jax.jvp`` of the hand-written gradient), ``iterations`` steps from a
seeded random start orthogonal to the zero modes. The function is pure JAX
(``jax.vmap`` over a batch of params and positions works).

A state is a minimum when the lowest eigenvalue is positive; where it is
negative, the shape is a saddle and its eigenvector the direction that lowers
E. Ritz values converge from above; check the residuals. Measured on the
paper's mesh (3N - 3 = 2433 directions) at Figure 2's (b), (c), (d) points:
300 iterations leave residuals of 1e-3 to 1e2 (and miss one of the two
degenerate lowest modes of (b)); 1000 iterations (the default cap, ~10-14 s
on a 2-core CPU) converge the lowest four to residuals below 1e-4, with
lowest eigenvalues 0.034 (b), 0.29 (c), 2.33 (d): all three are minima.
With ``iterations >= 3N - 3`` the result is exact to round-off.

``check_minima(params, positions, start)`` is the sweeps' cheap, batched
form of the same question (vmapped over a batch): the lowest ``block``
eigenpairs by LOBPCG (:func:`~adhesive_shell.optim.lobpcg`) preconditioned
by the springs' Laplacian (:mod:`~adhesive_shell.precondition`), started
from the previous state's soft modes along a continuation, stopped as soon
as the sign of the lowest eigenvalue is decided (:class:`MinimumCheck`).
``verify_batch`` wraps a batch of relaxations in that check and pushes the
saddles off like ``relax_to_minimum`` does.

``relax_to_minimum(params, mesh, x0)`` relaxes and then checks: where the
equilibrium reached is a saddle (a continuation that keeps a symmetry stops on
symmetric saddles, whose descent directions carry no gradient), it pushes the
shape off along the most negative mode, both ways, relaxes both, keeps the
lower, and repeats until the state is a minimum or ``max_pushes`` is spent.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import checks, parallel
from .energy import PAPER_SCENE, Params, Scene
from .implicit import zero_modes
from .mesh import Mesh
from .optim import Status, lanczos, lobpcg
from .precondition import DEFAULT_DEGREE, laplacian_preconditioner, resolved_degree
from .solve import _map_batch, relax_batch, shape_at

__all__ = ["Minimum", "Modes", "lowest_modes", "relax_to_minimum", "screen", "MinimumCheck",
           "CheckResult", "check_minima", "verify_batch", "select"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Modes:
    """The lowest Hessian eigenpairs at a shape (a pytree: it crosses jit and
    vmap, and a batch gains a leading axis on every field).

    Attributes:
      eigenvalues: (k,) ascending, eps/sigma^2.
      eigenvectors: (k, N, 3), unit norm.
      residuals: (k,) |H v - lambda v| of each pair, eps/sigma^2: how far
        each eigenvalue can be trusted (Lanczos runs a fixed number of steps,
        so there is no converged flag; small residuals are the check).
    """

    eigenvalues: Any
    eigenvectors: Any
    residuals: Any


@functools.partial(jax.jit, static_argnames=("mesh", "scene", "k", "iterations"))
def _modes(params, positions, key, mesh, scene, k, iterations):
    x = positions
    n = x.size
    modes = zero_modes(x).reshape(3, n)

    def project(v, modes):
        return v - modes.T @ (modes @ v)

    def grad_flat(y):
        return scene.value_and_grad(y.reshape(x.shape), params, mesh)[1].reshape(-1)

    def matvec(v, modes):
        return project(jax.jvp(grad_flat, (x.reshape(-1),), (project(v, modes),))[1], modes)

    v0 = project(jax.random.normal(key, (n,), x.dtype), modes)
    basis, alpha, beta = lanczos(matvec, v0, modes, key=jax.random.fold_in(key, 1),
                                 iterations=iterations, project=project)
    T = jnp.diag(alpha) + jnp.diag(beta[:-1], 1) + jnp.diag(beta[:-1], -1)
    theta, S = jnp.linalg.eigh(T)
    vecs = (basis.T @ S[:, :k]).T
    vecs = vecs / jnp.linalg.norm(vecs, axis=1, keepdims=True)
    residuals = jnp.linalg.norm(jax.vmap(lambda v: matvec(v, modes))(vecs)
                                - theta[:k, None] * vecs, axis=1)
    return Modes(theta[:k], vecs.reshape((k,) + x.shape), residuals)


def lowest_modes(params: Params, mesh: Mesh, positions, k: int = 6, *,
                 scene: Scene = PAPER_SCENE, iterations: int | None = None,
                 seed: int = 0) -> Modes:
    """The k lowest Hessian eigenpairs at ``positions`` (module docstring).

    Args:
      params: :class:`Params` with scalar leaves (vmap for a batch).
      mesh: the shell; positions: (N, 3), normally a relaxed shape.
      k: how many; iterations: Lanczos steps (default min(3N - 3, 1000)).
      seed: of the random start vector.
      scene: the energy terms (default the paper's).

    Returns :class:`Modes`: eigenvalues (k,) in eps/sigma^2, eigenvectors
    (k, N, 3), residuals (k,).

    Example:
      >>> r = relax(Params.create(150.0, 9.0), mesh)               # doctest: +SKIP
      >>> lowest_modes(r.params, mesh, r.positions).eigenvalues[0] > 0  # a minimum
    """
    checks.single_params(params, "lowest_modes")
    checks.instance(mesh, Mesh, "mesh")
    checks.instance(scene, Scene, "scene")
    x = shape_at(positions, mesh, scene)
    free = 3 * mesh.n_beads - 3
    iterations = (min(free, 1000) if iterations is None else
                  checks.integer(iterations, "iterations", minimum=1, maximum=free))
    k = checks.integer(k, "k", minimum=1, maximum=iterations)
    seed = checks.integer(seed, "seed", minimum=0)
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, x.dtype), params)
    return _modes(p, x, jax.random.PRNGKey(seed), mesh.astype(x.dtype), scene, k, iterations)


def screen(diagram, mesh: Mesh, *, k: int = 2, eps: float = 1.0, sigma: float = 1.0,
           scene: Scene = PAPER_SCENE, iterations: int | None = None, seed: int = 0,
           chunk: int = 16, workers: int | None = 1) -> dict:
    """Stability of every converged state of a phase diagram, batched.

    A sweep's "converged" means max |grad E| <= tol: an equilibrium, which can
    be a saddle (a continuation that keeps a symmetry converges to symmetric
    saddles; docs/guide/stability.md). This runs :func:`lowest_modes` on every
    converged point of ``diagram`` (a :class:`~adhesive_shell.sweep.PhaseDiagram`
    computed with ``keep_positions=True``), vmapped over chunks of ``chunk``
    points, one compilation.

    Args:
      diagram: the phase diagram (S, B) with positions (S, B, N, 3).
      mesh: its shell; eps, sigma: the adhesion constants it was computed with.
      k, iterations, seed, scene: as for :func:`lowest_modes`.
      chunk: points per vmapped call.
      workers: processes computing chunks at once (default 1, in this
        process; None: every available core; :mod:`~adhesive_shell.parallel`),
        each chunk a task handed to whichever worker is free; the same
        numbers as one worker (the same program on the same chunks). More
        than one spawns processes, so a script needs the ``if __name__ ==
        "__main__":`` guard.

    Returns:
      dict of arrays over the grid: ``eigenvalues`` (S, B, k) and ``residuals``
      (S, B, k), NaN where the point did not converge; ``index`` (S, B) int,
      the number of negative eigenvalues among the k (-1 where not
      converged); ``minimum`` (S, B) bool, converged with all k eigenvalues > 0.
    """
    positions = getattr(diagram, "positions", None)
    if positions is None:
        raise ValueError("screen needs the relaxed positions: compute the diagram with "
                         "keep_positions=True")
    checks.instance(mesh, Mesh, "mesh")
    checks.instance(scene, Scene, "scene")
    chunk = checks.integer(chunk, "chunk", minimum=1)
    positions = np.asarray(positions, dtype=np.float64)
    S, B = len(diagram.C_s), len(diagram.C_b)
    if positions.shape != (S, B, mesh.n_beads, 3):
        raise ValueError(f"diagram positions have shape {positions.shape}, expected "
                         f"({S}, {B}, {mesh.n_beads}, 3) for this mesh")
    free = 3 * mesh.n_beads - 3
    iterations = (min(free, 1000) if iterations is None else
                  checks.integer(iterations, "iterations", minimum=1, maximum=free))
    k = checks.integer(k, "k", minimum=1, maximum=iterations)
    seed = checks.integer(seed, "seed", minimum=0)
    if workers is not None:
        workers = checks.integer(workers, "workers", minimum=1)
    cs, cb = np.meshgrid(diagram.C_s, diagram.C_b, indexing="ij")
    Params.create(cs, cb, eps, sigma)  # validates the constants
    done = np.asarray(diagram.data["converged"], dtype=bool)
    todo = np.argwhere(done)
    eig = np.full((S, B, k), np.nan)
    res = np.full((S, B, k), np.nan)
    parts, tasks = [], []
    for start in range(0, len(todo), chunk):
        part = todo[start:start + chunk]
        pad = np.concatenate([part, np.repeat(part[-1:], chunk - len(part), axis=0)])
        parts.append(part)
        tasks.append((cs[pad[:, 0], pad[:, 1]], cb[pad[:, 0], pad[:, 1]], float(eps),
                      float(sigma), positions[pad[:, 0], pad[:, 1]], seed, mesh, scene, k,
                      iterations))

    def done_chunk(i, out):
        part = parts[i]
        eig[part[:, 0], part[:, 1]] = out[0][:len(part)]
        res[part[:, 0], part[:, 1]] = out[1][:len(part)]

    parallel.run_chunks(_screen_chunk, tasks, parallel.resolve_workers(workers, len(tasks)),
                        done_chunk)
    index = np.where(done, np.sum(np.nan_to_num(eig, nan=1.0) < 0, axis=2), -1)
    return {"eigenvalues": eig, "residuals": res, "index": index,
            "minimum": done & (index == 0)}


def _screen_chunk(cs, cb, eps, sigma, x, seed, mesh, scene, k, iterations):
    """:func:`lowest_modes` of one chunk of :func:`screen`, vmapped (module
    level: a worker process runs it). Returns (eigenvalues, residuals) as
    NumPy, (chunk, k) each."""
    n = len(cs)
    p = Params(C_s=jnp.asarray(cs), C_b=jnp.asarray(cb), eps=jnp.full(n, eps),
               sigma=jnp.full(n, sigma))
    key = jax.random.PRNGKey(seed)
    m = mesh.astype(jnp.float64)
    out = jax.vmap(lambda q, y: _modes(q, y, key, m, scene, k, iterations))(p, jnp.asarray(x))
    return np.asarray(out.eigenvalues), np.asarray(out.residuals)


@dataclasses.dataclass(frozen=True)
class Minimum:
    """What :func:`relax_to_minimum` reached.

    Attributes:
      relaxation: the last :class:`~adhesive_shell.solve.Relaxation` (its
        positions (N, 3), energies, ``converged``).
      eigenvalues, residuals: (k,) there, eps/sigma^2 (NaN where the
        relaxation did not converge).
      index: how many of the k are below ``-negative`` (-1: not converged).
      pushes: how many saddles were pushed off on the way.
      minimum: converged with index 0.
      message: says which, and why not where it is not.
      status: a :class:`~adhesive_shell.optim.Status` code: CONVERGED (a
        minimum), the relaxation's own code where it did not converge,
        WRONG_STATIONARY_POINT where ``max_pushes`` left a saddle;
        ``converged`` is ``minimum``.
    """

    relaxation: object
    eigenvalues: np.ndarray
    residuals: np.ndarray
    index: int
    pushes: int
    minimum: bool
    message: str
    status: int

    @property
    def converged(self) -> bool:
        """A minimum was reached (the same as ``minimum``)."""
        return self.minimum


def relax_to_minimum(params: Params, mesh: Mesh, x0=None, *, k: int = 2, push: float = 0.5,
                     max_pushes: int = 4, negative: float = 1e-5, scene: Scene = PAPER_SCENE,
                     iterations: int | None = None, seed: int = 0,
                     **relax_options) -> Minimum:
    """Relax one shell to a state whose Hessian has no negative eigenvalue.

    relax -> :func:`lowest_modes`; while the lowest eigenvalue is below
    ``-negative`` (eps/sigma^2): relax again from x + push v and x - push v
    (v the unit eigenvector over all 3N coordinates, so ``push`` is the norm of
    the displacement in sigma; the default 0.5 moves a bead of the paper's mesh
    by ~0.02 sigma), keep the lower-energy result that converged, and check it.
    Decision: both ways and the lower kept, because the two sides of a saddle
    can lead to different minima and the physics asks for the lower one next
    to the start; a push never compares with states far from it.

    Args:
      params: scalar :class:`Params`; mesh; x0: start (default: relax's).
      k, iterations, seed: of :func:`lowest_modes` (k lowest modes checked).
      push: displacement norm in sigma (> 0); max_pushes: saddles pushed off at most.
      negative: an eigenvalue below -negative counts as negative.
      scene; **relax_options: as for :func:`~adhesive_shell.solve.relax`.

    Returns:
      :class:`Minimum`. Not a minimum (``minimum=False``) where a relaxation did
      not converge or ``max_pushes`` ran out; the message says which.

    Example:
      >>> m = relax_to_minimum(Params.create(100.0, 7.5), mesh, x0=sweep_state)  # doctest: +SKIP
      >>> m.minimum, m.pushes, m.eigenvalues[0]                                   # doctest: +SKIP
    """
    from .solve import relax

    checks.single_params(params, "relax_to_minimum")
    checks.instance(mesh, Mesh, "mesh")
    push = checks.real(push, "push", minimum=0.0)
    max_pushes = checks.integer(max_pushes, "max_pushes", minimum=0)
    negative = checks.real(negative, "negative", minimum=0.0, strict_minimum=False)
    checks.integer(k, "k", minimum=1)

    def check(r):
        m = lowest_modes(params, mesh, r.positions, k, scene=scene, iterations=iterations,
                         seed=seed)
        return np.asarray(m.eigenvalues), np.asarray(m.residuals), np.asarray(m.eigenvectors)

    r = relax(params, mesh, scene=scene, x0=x0, **relax_options)
    pushes = 0
    while True:
        if not bool(r.converged):
            return Minimum(r, np.full(k, np.nan), np.full(k, np.nan), -1, pushes, False,
                           f"relaxation did not converge (max |grad E| = {float(r.max_grad):.3g}) "
                           f"after {pushes} push(es)", int(r.status))
        w, res, v = check(r)
        index = int(np.sum(w < -negative))
        if index == 0:
            return Minimum(r, w, res, 0, pushes, True,
                           f"minimum (lowest eigenvalue {w[0]:.3g}) after {pushes} push(es)",
                           int(Status.CONVERGED))
        if pushes == max_pushes:
            return Minimum(r, w, res, index, pushes, False,
                           f"still a saddle of index >= {index} (lowest eigenvalue {w[0]:.3g}) "
                           f"after max_pushes = {max_pushes} push(es)",
                           int(Status.WRONG_STATIONARY_POINT))
        x = np.asarray(r.positions)
        d = v[0] / np.linalg.norm(v[0])
        tries = [relax(params, mesh, scene=scene, x0=x + s * push * d, **relax_options)
                 for s in (1.0, -1.0)]
        done = [t for t in tries if bool(t.converged)]
        r = min(done, key=lambda t: float(t.E_tot)) if done else tries[0]
        pushes += 1


@dataclasses.dataclass(frozen=True)
class MinimumCheck:
    """Settings of the minimum check inside the sweeps (hashable: a static
    argument of the jitted check).

    Attributes:
      block: Ritz pairs computed (the lowest decides, the others keep
        degenerate pairs and the next mode in the block and give the gap of
        the bound below); >= 2.
      cold_iterations: LOBPCG iterations at most from a random start (the
        first state of a continuation, a state just pushed off a saddle, a
        "fresh" point); each costs ``block`` Hessian-vector products.
      warm_iterations: at most, from the previous state's eigenvectors.
      negative: an eigenvalue below ``-negative`` (eps/sigma^2) is negative.
      push: displacement norm (sigma) of a push off a saddle along its mode.
      max_pushes: saddles pushed off at most per state.
      decide: stop as soon as the sign is decided (default); ``False`` runs
        every check to its cap (converged eigenvalues, not just their sign).

    The sign of the lowest eigenvalue lambda_1 is *decided* when the lowest
    Ritz value theta_1 < -negative (a Rayleigh quotient below zero proves a
    negative eigenvalue), or when the Kato-Temple bound
    lambda_1 >= theta_1 - r_1^2 / (theta_b - r_b - theta_1) is > -negative
    (r the residual norms, b the last pair of the block, whose
    theta_b - r_b bounds the next eigenvalue from below when the block holds
    the lowest ones), counted only once every residual of the block is below
    a tenth of theta_b - theta_1 (a block still far from converged can miss
    the lowest mode and give a false bound: tests/test_minima.py has such a
    case). Undecided after the cap: reported with ``decided = False``.
    """

    block: int = 4
    cold_iterations: int = 600
    warm_iterations: int = 200
    negative: float = 1e-5
    push: float = 0.5
    max_pushes: int = 4
    decide: bool = True

    def validated(self) -> "MinimumCheck":
        """Checked copy (clear errors naming the value)."""
        checks.integer(self.block, "MinimumCheck.block", minimum=2)
        checks.integer(self.cold_iterations, "MinimumCheck.cold_iterations", minimum=1)
        checks.integer(self.warm_iterations, "MinimumCheck.warm_iterations", minimum=1)
        checks.real(self.negative, "MinimumCheck.negative", minimum=0.0, strict_minimum=False)
        checks.real(self.push, "MinimumCheck.push", minimum=0.0)
        checks.integer(self.max_pushes, "MinimumCheck.max_pushes", minimum=0)
        return self


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CheckResult:
    """The minimum check of a batch of states (every field has the batch's
    leading axis).

    Attributes:
      eigenvalues: (..., block) lowest Ritz values, eps/sigma^2 (upper bounds
        of the lowest eigenvalues, equal to them when converged).
      eigenvectors: (..., block, N, 3), unit norm, orthogonal to the zero modes.
      residuals: (..., block) |H v - theta v|.
      lower_bound: (...) Kato-Temple lower bound of the lowest eigenvalue
        (-inf where the block gives no gap).
      decided: (...) bool, the sign of the lowest eigenvalue is decided.
      iterations: (...) LOBPCG iterations taken.
    """

    eigenvalues: Any
    eigenvectors: Any
    residuals: Any
    lower_bound: Any
    decided: Any
    iterations: Any


def _bound(theta, res):
    """Kato-Temple lower bound of the lowest eigenvalue from a block; -inf
    until every pair of the block has a residual below a tenth of the block's
    spread (before that, the last Ritz value need not bound the second
    eigenvalue from below: a block that has not yet found the lowest mode
    would give a false bound)."""
    spread = theta[-1] - theta[0]
    gap = theta[-1] - res[-1] - theta[0]
    ok = (gap > 0) & jnp.all(res <= 0.1 * spread)
    return jnp.where(ok, theta[0] - res[0] ** 2 / jnp.where(ok, gap, 1.0), -jnp.inf)


def _check_preconditioner(mesh: Mesh, dtype):
    """The Laplacian preconditioner of the relaxations (degree 6), or on a
    mesh too coarse for it the highest degree it resolves
    (:func:`~adhesive_shell.precondition.resolved_degree`)."""
    degree = resolved_degree(mesh, DEFAULT_DEGREE)
    if degree is None:
        return lambda v, args=None: v
    return laplacian_preconditioner(mesh, degree, dtype=dtype)


@functools.partial(jax.jit, static_argnames=("mesh", "scene", "negative", "decide", "vmapped"))
def _check(params, positions, start, cap, mesh, scene, negative, decide=True, vmapped=None):
    precondition = _check_preconditioner(mesh, positions.dtype)

    def one(p, x, v0, cap):
        n = x.size
        modes = zero_modes(x).reshape(3, n)

        def project(v, args=None):
            return v - modes.T @ (modes @ v)

        def grad_flat(y):
            return scene.value_and_grad(y.reshape(x.shape), p, mesh)[1].reshape(-1)

        def matvec(v, args):
            return project(jax.jvp(grad_flat, (x.reshape(-1),), (project(v),))[1])

        def decided(theta, res, args):
            return (theta[0] < -negative) | (_bound(theta, res) > -negative)

        out = lobpcg(matvec, v0.reshape(v0.shape[0], n), tol=0.0, max_iterations=cap,
                     precondition=lambda v, args: project(precondition(v)),
                     project=lambda v, args: project(v), done=decided if decide else None)
        theta, res = out.eigenvalues, out.residuals
        return CheckResult(theta, out.eigenvectors.reshape(v0.shape), res, _bound(theta, res),
                           decided(theta, res, None), out.iterations)

    # One state (a chunk of one row, a loop over points): called directly,
    # not under vmap, whose batched form of the preconditioned block
    # iteration is slower per iteration at N = 812 (``vmapped=True`` forces
    # it; benchmarks/results/RESULTS.md, "Minimum check").
    return _map_batch(one, params, positions, start, cap, vmapped=vmapped)


def random_start(key, batch: int, mesh: Mesh, block: int, dtype=jnp.float64):
    """(batch, block, N, 3) random start vectors for :func:`check_minima`."""
    return jax.random.normal(key, (batch, block, mesh.n_beads, 3), dtype)


def check_minima(params: Params, positions, start, mesh: Mesh, *, scene: Scene = PAPER_SCENE,
                 check: MinimumCheck = MinimumCheck(), iterations=None) -> CheckResult:
    """The lowest Hessian eigenpairs of a batch of states, cheaply (module
    docstring; no input checks: the sweeps' inner call).

    Args:
      params: :class:`Params` with leaves of shape (B,).
      positions: (B, N, 3) relaxed states; start: (B, block, N, 3) start
        vectors (the previous states' eigenvectors, or :func:`random_start`).
      mesh, scene: the shell and its terms; check: a :class:`MinimumCheck`.
      iterations: (B,) int caps (default ``check.warm_iterations`` each).

    Returns:
      :class:`CheckResult` with batch shape (B,).
    """
    positions = jnp.asarray(positions)
    b = positions.shape[0]
    cap = (jnp.full(b, check.warm_iterations, jnp.int32) if iterations is None
           else jnp.asarray(iterations, jnp.int32))
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, positions.dtype), params)
    return _check(p, positions, jnp.asarray(start, positions.dtype), cap,
                  mesh.astype(positions.dtype), scene, float(check.negative), bool(check.decide))


def select(mask, new, old):
    """Member by member of a batch, ``new`` where ``mask`` (B,) is true, else
    ``old``, over every leaf of two pytrees of the same structure (leaves of
    shape (B, ...)): how a batched check or refinement keeps only the members
    it redid."""
    mask = jnp.asarray(mask)
    return jax.tree_util.tree_map(
        lambda n, o: jnp.where(mask.reshape(mask.shape + (1,) * (n.ndim - mask.ndim)), n, o),
        new, old)


def verify_batch(params: Params, relaxation, start, cold, mesh: Mesh, scene: Scene, config,
                 check: MinimumCheck):
    """Check a batch of relaxations and push its saddles off to minima.

    ``relaxation``: a batched :class:`~adhesive_shell.solve.Relaxation` (B,)
    of ``params``; ``start`` (B, block, N, 3) start vectors of the check and
    ``cold`` (B,) bool, where they are random (the larger cap). A state whose
    lowest Ritz value is below ``-check.negative`` is relaxed again from
    x + push v and x - push v (v its unit eigenvector; all such states of the
    batch in one vmapped call), the lower converged result kept and checked
    again, until it is a minimum or ``check.max_pushes`` are spent
    (:func:`relax_to_minimum`'s rule).

    Returns ``(relaxation, result, pushes)``: the final relaxations (B,), their
    :class:`CheckResult` and (B,) int pushes, as JAX arrays.
    """
    b = relaxation.E_tot.shape[0]
    caps = np.where(np.asarray(cold), check.cold_iterations, check.warm_iterations)
    result = check_minima(params, relaxation.positions, start, mesh, scene=scene, check=check,
                          iterations=caps)
    undecided = ~np.asarray(result.decided) & ~np.asarray(cold)
    if undecided.any():
        # A warm start that did not decide: go on from where it stopped, up to
        # the cold cap.
        again = check_minima(params, relaxation.positions, result.eigenvectors, mesh,
                             scene=scene, check=check,
                             iterations=np.where(undecided, check.cold_iterations, 0))
        result = select(undecided, again, result)
    pushes = np.zeros(b, int)
    for _ in range(check.max_pushes):
        saddle = (np.asarray(relaxation.converged)
                  & (np.asarray(result.eigenvalues)[:, 0] < -check.negative))
        if not saddle.any():
            break
        x = relaxation.positions
        v = result.eigenvectors[:, 0]
        v = v / jnp.linalg.norm(v.reshape(b, -1), axis=1)[:, None, None]
        step = jnp.asarray(np.where(saddle, check.push, 0.0), x.dtype)[:, None, None] * v
        # Two calls of the batch's own shape (one compiled program, the
        # states not pushed start converged and stop at once).
        plus, minus = (relax_batch(params, x + sign * step, mesh, scene, config)
                       for sign in (1.0, -1.0))
        use_minus = (np.asarray(minus.converged)
                     & (~np.asarray(plus.converged)
                        | (np.asarray(minus.E_tot) < np.asarray(plus.E_tot))))
        relaxation = select(saddle, select(use_minus, minus, plus), relaxation)
        again = check_minima(params, relaxation.positions, result.eigenvectors, mesh,
                             scene=scene, check=check,
                             iterations=np.where(saddle, check.cold_iterations, 0))
        result = select(saddle, again, result)
        pushes += saddle
    return relaxation, result, pushes
