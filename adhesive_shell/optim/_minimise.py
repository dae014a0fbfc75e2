"""Jitted, vmappable minimizers: L-BFGS and nonlinear conjugate gradients.

Contract
--------
``minimise(fn, x0, args, config=...)`` minimizes a function of a flat vector
``x0`` (n,) given ``fn(x, args) -> (f, g)`` (value and gradient), and returns
an :class:`OptimiseResult` with the minimizer, the value, a status code (see
:data:`STATUS_MESSAGES`), iterations, gradient evaluations and the final
``max |g|``. It is pure JAX (``lax.while_loop``), so it runs inside ``jax.jit``
and under ``jax.vmap``; a batched member that has converged is frozen while the
others go on. Batched and unbatched runs reach the same minimum where it is
unique (E_tot to ~1e-10), but their iterates are not bitwise equal (XLA's
arithmetic differs in the last bit with and without a batch axis), so where
several minima lie close together they can end in different ones.

Why our own loop rather than optax / optimistix / jaxopt: measured in
``benchmarks/results/solvers.md``. Two properties matter here. (1) The line search
works on the directional derivative ``phi'(a) = g(x + a p) . p``: the stiff
springs make the energy decrease per step fall below the round-off of E near a
minimum, where a line search that tests E alone stalls (the Hager-Zhang
"approximate Wolfe" conditions: accept ``phi(a) <= phi(0) + eps_f`` together
with ``(2 c1 - 1) phi'(0) >= phi'(a)``, ``eps_f`` a few hundred ulps of
``|phi(0)|``). (2) Infeasible trial points, where ``fn`` returns a
non-finite value (by convention: beads at or below the substrate), are never
accepted: the step shrinks instead.

Line search (both solvers): start at ``a0`` (1 for L-BFGS; the previous step
scaled by the slope ratio for CG), capped so that no coordinate moves more than
``max_step``; expand by 4 while the slope stays steep, otherwise bracket and
take safeguarded secant steps on ``phi'``. Accept under the strong Wolfe
curvature condition ``|phi'(a)| <= c2 |phi'(0)|`` with Armijo or approximate
Armijo. If no point is accepted within ``max_linesearch`` evaluations, the best
bracketed point with a sufficient decrease is taken; if there is none, L-BFGS
drops its memory and CG restarts along -g, and a second failure in a row stops
with status ``LINESEARCH_FAILED``, or ``INFEASIBLE_STEPS`` when no trial point
of that search had a finite energy (the start sits at the edge of the
feasible set, or the energy overflows at every step). Accepted iterates are
always feasible and finite: an infeasible trial point never enters ``lo``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .. import checks
from ..precondition import DEFAULT_DEGREE, DEFAULT_SHIFT
from ._status import STATUS_MESSAGES, Status

#: The minimisers :class:`SolverConfig` knows.
SOLVERS = ("lbfgs", "cg")
#: The preconditioners :class:`SolverConfig` knows ("laplacian": L-BFGS only).
PRECONDITIONERS = ("auto", "none", "laplacian")


@dataclasses.dataclass(frozen=True)
class SolverConfig:
    """Static solver settings (Python scalars; part of the jit cache key).

    Attributes:
      solver: "lbfgs" or "cg" (Polak-Ribiere+ nonlinear conjugate gradients).
      tol: convergence when max_i |g_i| <= tol (absolute; eps/sigma units).
      max_iterations: iteration limit (one line search per iteration).
      history: L-BFGS memory length m (5: benchmarks/results/solvers.md).
      max_step: largest move of any coordinate in the first trial step of a line
        search (sigma units); the search may expand past it (by 4x per trial)
        while the slope stays steep, and never accepts an infeasible point.
      max_linesearch: evaluations allowed in one line search.
      c1, c2: Armijo and curvature constants (c2 defaults: 0.9 L-BFGS, 0.1 CG).
      stall_iterations: stop (status STALLED) when for this many iterations
        neither the smallest max |g| seen nor the lowest value seen (by more
        than its round-off) has improved, or at once when a step leaves x
        unchanged: the round-off floor of the dtype then lies above tol.
        Default: 1000 in float32, 5000 in float64 (where a stiff shell can
        creep along a soft mode for a thousand iterations before converging).
      precondition: "auto" (default), "laplacian" or "none": L-BFGS's
        initial inverse Hessian is the shell's fixed spring-network
        preconditioner (:mod:`~adhesive_shell.precondition`; the relaxation
        entry points build it from the mesh and pass it to :func:`minimise`)
        or the identity. "auto": the preconditioner where the solver is
        L-BFGS and the mesh resolves it (at ``precondition_degree`` or the
        highest degree below it the mesh resolves), else none;
        :func:`minimise` given no operator runs plain. "laplacian" is
        L-BFGS only and raises where the mesh does not resolve the degree.
      precondition_degree, precondition_shift: its spherical-harmonic degree
        and relative shift (:func:`~adhesive_shell.precondition.laplacian_preconditioner`).
    """

    solver: str = "lbfgs"
    tol: float = 1e-6
    max_iterations: int = 20000
    history: int = 5
    max_step: float = 0.05
    max_linesearch: int = 30
    c1: float = 1e-4
    c2: float | None = None
    stall_iterations: int | None = None
    precondition: str = "auto"
    precondition_degree: int = DEFAULT_DEGREE
    precondition_shift: float = DEFAULT_SHIFT

    def __post_init__(self):
        checks.choice(self.solver, SOLVERS, "solver")
        checks.choice(self.precondition, PRECONDITIONERS, "precondition")
        if self.precondition == "laplacian" and self.solver != "lbfgs":
            raise ValueError(f"precondition={self.precondition!r} needs solver='lbfgs', got "
                             f"solver={self.solver!r}")
        checks.integer(self.precondition_degree, "precondition_degree", minimum=1, maximum=30)
        checks.real(self.precondition_shift, "precondition_shift", minimum=0)
        checks.real(self.tol, "tol", minimum=0)
        checks.real(self.max_step, "max_step", minimum=0)
        checks.integer(self.max_iterations, "max_iterations", minimum=1)
        checks.integer(self.history, "history", minimum=1)
        checks.integer(self.max_linesearch, "max_linesearch", minimum=2)
        if self.stall_iterations is not None:
            checks.integer(self.stall_iterations, "stall_iterations", minimum=1)
        checks.real(self.c1, "c1", minimum=0, maximum=0.5)
        if self.c2 is not None:
            checks.real(self.c2, "c2", minimum=self.c1, maximum=1)

    @property
    def curvature(self) -> float:
        if self.c2 is not None:
            return self.c2
        return 0.9 if self.solver == "lbfgs" else 0.1


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class OptimiseResult:
    """What :func:`minimise` returns (a pytree: it crosses jit and vmap, and a
    batched run gains a leading axis on every field).

    Attributes:
      x: (n,) the last accepted iterate (the minimizer when converged).
      value: () f there; grad: (n,) its gradient.
      status: () int, a :class:`Status` code; ``converged`` and ``message``
        are read from it.
      iterations: () int, line searches; n_evals: () int, calls of ``fn``.
      max_grad: () max |grad| at x (inf where the start was refused).
    """

    x: Any
    value: Any
    grad: Any
    status: Any
    iterations: Any
    n_evals: Any
    max_grad: Any

    @property
    def converged(self):
        """() bool: ``status == Status.CONVERGED`` (max |g| <= config.tol)."""
        return self.status == int(Status.CONVERGED)

    @property
    def message(self):
        """Readable status (a string, or an array of strings for a batch)."""
        codes = np.asarray(self.status)
        text = np.vectorize(lambda c: STATUS_MESSAGES[Status(int(c))], otypes=[object])(codes)
        return str(text) if codes.ndim == 0 else text


class _LineSearch(NamedTuple):
    k: Any
    a: Any
    lo: Any
    f_lo: Any
    d_lo: Any
    x_lo: Any
    g_lo: Any
    hi: Any
    d_hi: Any
    done: Any
    seen_feasible: Any


def _line_search(fg, x, f0, g0, p, a0, d0, cfg: SolverConfig):
    """Find a step along ``p`` (a descent direction), ``d0 = g0 . p``.
    Returns (ok, x_new, f_new, g_new, step, evaluations, any_feasible), the
    last saying whether any trial point had a finite energy and gradient."""
    dtype = x.dtype
    c2 = cfg.curvature
    eps_f = 200 * jnp.finfo(dtype).eps * (jnp.abs(f0) + 1)
    inf = jnp.array(jnp.inf, dtype)

    def cond(s: _LineSearch):
        return (~s.done) & (s.k < cfg.max_linesearch)

    def body(s: _LineSearch):
        x_a = x + s.a * p
        f_a, g_a = fg(x_a)
        feasible = jnp.isfinite(f_a) & jnp.all(jnp.isfinite(g_a))
        d_a = jnp.where(feasible, jnp.vdot(g_a, p), inf)
        armijo = f_a <= f0 + cfg.c1 * s.a * d0
        approx_armijo = (f_a <= f0 + eps_f) & (d_a <= (2 * cfg.c1 - 1) * d0)
        decrease = feasible & (armijo | approx_armijo)
        accept = decrease & (jnp.abs(d_a) <= c2 * jnp.abs(d0))
        # Still descending steeply with a sufficient decrease: the minimum is
        # further on. Otherwise it lies before a.
        go_on = decrease & (d_a < 0)
        take = go_on | accept
        lo = jnp.where(take, s.a, s.lo)
        hi = jnp.where(go_on, s.hi, s.a)
        d_hi = jnp.where(go_on, s.d_hi, d_a)
        f_lo = jnp.where(take, f_a, s.f_lo)
        d_lo = jnp.where(take, d_a, s.d_lo)
        x_lo = jnp.where(take, x_a, s.x_lo)
        g_lo = jnp.where(take, g_a, s.g_lo)
        bracketed = jnp.isfinite(hi)
        width = hi - lo
        secant = lo - d_lo * width / (d_hi - d_lo)
        secant_ok = jnp.isfinite(d_hi) & (d_hi > d_lo)
        secant = jnp.clip(jnp.where(secant_ok, secant, lo + 0.5 * width),
                          lo + 0.1 * width, hi - 0.1 * width)
        # A non-finite trial point says little about where the minimum is:
        # fall back hard towards the last good point.
        shrink = lo + 0.2 * width
        a_next = jnp.where(bracketed, jnp.where(feasible, secant, shrink), 4 * s.a)
        return _LineSearch(s.k + 1, a_next, lo, f_lo, d_lo, x_lo, g_lo, hi, d_hi,
                           accept, s.seen_feasible | feasible)

    zero = jnp.zeros((), dtype)
    init = _LineSearch(jnp.int32(0), a0, zero, f0, d0, x, g0, inf, inf,
                       jnp.array(False), jnp.array(False))
    # The first trial step is taken outside the loop: it is accepted in ~97%
    # of the iterations of a relaxation, and a trip through a while_loop costs
    # far more on XLA:CPU than the few scalar updates it carries
    # (benchmarks/results/overhead.md). The loop then only runs when the search
    # backtracks or expands. Same arithmetic, so the same iterates bit for bit.
    s = lax.while_loop(cond, body, body(init))
    # A point kept in `lo` has passed the sufficient-decrease test even when the
    # curvature condition never did; it is still progress.
    ok = s.lo > 0
    return ok, s.x_lo, s.f_lo, s.g_lo, s.lo, s.k, s.seen_feasible


class _State(NamedTuple):
    x: Any
    f: Any
    g: Any
    direction: Any
    step: Any
    slope: Any
    S: Any
    Y: Any
    rho: Any
    stored: Any
    sy_last: Any
    yy_last: Any
    failed_once: Any
    best_grad: Any
    best_f: Any
    since_best: Any
    iterations: Any
    n_evals: Any
    status: Any


def _lbfgs_direction(g, S, Y, rho, stored, sy_last, yy_last, history, precondition=None):
    """Two-loop recursion over a rolling memory: row m-1 is the newest pair and
    the last ``min(stored, m)`` rows are in use. The loops are unrolled (m is
    static), which lets XLA fuse them. ``sy_last``, ``yy_last``: s.y and y.y
    of the newest pair, kept from the iteration that stored it (the same
    arithmetic as recomputing them here, two reductions fewer). Initial
    inverse Hessian: gamma I, or gamma P with ``precondition`` P (gamma =
    s.y / y.P y, newest pair).

    (A ring buffer written in place, instead of the memory rolled by a copy,
    was tried and dropped: the same iterates, but XLA:CPU's slices at a
    traced row index made an iteration slower than the copy.)"""
    alphas = [None] * history
    q = g
    for j in range(history - 1, -1, -1):
        use = (history - j) <= stored
        alphas[j] = jnp.where(use, rho[j] * jnp.vdot(S[j], q), 0)
        q = q - alphas[j] * Y[j]
    sy = sy_last
    if precondition is None:
        yy = yy_last
    else:
        # One batched application to both vectors (the shell's preconditioner:
        # 60 against 108 us for two calls on XLA:CPU at N = 812,
        # benchmarks/results/precondition.md, section 4).
        q, py = jax.vmap(precondition)(jnp.stack([q, Y[-1]]))
        yy = jnp.vdot(Y[-1], py)
    r = jnp.where(stored > 0, sy / jnp.where(yy > 0, yy, 1), 1) * q
    for j in range(history):
        use = (history - j) <= stored
        b = rho[j] * jnp.vdot(Y[j], r)
        r = r + jnp.where(use, alphas[j] - b, 0) * S[j]
    return -r


def minimise(fn: Callable, x0, args=None, *, config: SolverConfig = SolverConfig(),
             precondition: Callable | None = None) -> OptimiseResult:
    """Minimize ``f`` from ``x0`` (n,) with L-BFGS or nonlinear CG.

    Args:
      fn: ``fn(x, args) -> (f, g)``, the value () and gradient (n,) at x (n,);
        returning a non-finite ``f`` marks ``x`` as infeasible (it is then
        never accepted).
      x0: (n,) float array, the start.
      args: any pytree passed to ``fn`` and ``precondition`` unchanged
        (constants; traced under jit).
      config: a :class:`SolverConfig` (static; keyword only).
      precondition: optional ``precondition(v, args) -> (n,)``, a linear
        operator on v (n,), symmetric positive definite: L-BFGS's initial
        inverse Hessian, up to the scale the solver sets. Required when
        ``config.precondition == "laplacian"``, used when it is "auto",
        refused when it is "none" (what it is: the caller's business, e.g.
        the shell's Laplacian).

    Returns:
      :class:`OptimiseResult`; ``status == 0`` (``converged``) means
      ``max |g| <= config.tol``.

    Example:
      >>> out = minimise(lambda x, c: (jnp.sum((x - c) ** 2), 2 * (x - c)),  # doctest: +SKIP
      ...                jnp.zeros(3), 1.0)
      >>> bool(out.converged)  # doctest: +SKIP
      True
    """
    _validate(fn, x0, args, config, precondition)
    x0 = jnp.asarray(x0)
    body = _body(fn, args, config, precondition, x0.dtype, x0.shape[0])
    state = lax.while_loop(lambda s: s.status < 0, body, _initial(fn, x0, args, config))
    return _result(state)


def minimise_start(fn: Callable, x0, args=None, *, config: SolverConfig = SolverConfig(),
                   precondition: Callable | None = None):
    """The state :func:`minimise` starts from (the value and gradient at
    ``x0``, an empty memory), for running it in segments
    (:func:`minimise_segment`).

    Args:
      fn, x0, args, config, precondition: as :func:`minimise` (``x0`` (n,)).

    Returns:
      the solver's state: a pytree of arrays (``x`` (n,), the memory (m, n),
      counters ()), which crosses jit and vmap, so that a batch of states can
      be packed and unpacked member by member between segments.
    """
    _validate(fn, x0, args, config, precondition)
    return _initial(fn, jnp.asarray(x0), args, config)


def minimise_segment(fn: Callable, state, args=None, *, config: SolverConfig = SolverConfig(),
                     precondition: Callable | None = None, iterations: int = 100):
    """Go on from a state for at most ``iterations`` more iterations, or
    until the run stops. The iterates are those of one :func:`minimise` run
    (the same loop body; only where the loop pauses differs).

    Args:
      fn, args, config, precondition: as :func:`minimise`, the same as for
        the state's start.
      state: :func:`minimise_start`'s state, or a previous segment's
        (``x`` (n,)).
      iterations: the most iterations this segment runs (static).

    Returns:
      ``(state, result)``: the state to go on from and the
      :class:`OptimiseResult` so far, its status -1 while the run has not
      stopped.
    """
    _validate(fn, state.x, args, config, precondition)
    body = _body(fn, args, config, precondition, state.x.dtype, state.x.shape[0])
    stop = state.iterations + iterations
    state = lax.while_loop(lambda s: (s.status < 0) & (s.iterations < stop), body, state)
    return state, _result(state)


def _result(s) -> OptimiseResult:
    # XLA's max reduction need not propagate NaN (on CPU it can return the
    # largest finite entry), so a non-finite gradient (only possible at a
    # refused start) is reported as inf explicitly.
    max_grad = jnp.where(jnp.all(jnp.isfinite(s.g)), jnp.max(jnp.abs(s.g)), jnp.inf)
    return OptimiseResult(x=s.x, value=s.f, grad=s.g, status=s.status,
                          iterations=s.iterations, n_evals=s.n_evals,
                          max_grad=max_grad.astype(s.x.dtype))


def _validate(fn, x0, args, config, precondition):
    if not callable(fn):
        raise ValueError(f"fn must be callable, got {fn!r}")
    if isinstance(args, SolverConfig):
        raise ValueError("config is keyword-only: minimise(fn, x0, args, config=...), got a "
                         "SolverConfig as args")
    checks.instance(config, SolverConfig, "config")
    if ((precondition is None and config.precondition == "laplacian")
            or (precondition is not None and config.precondition == "none")
            or (precondition is not None and config.solver != "lbfgs")):
        raise ValueError(f"config.precondition={config.precondition!r} needs a precondition "
                         "operator, and an operator needs config.precondition != 'none' and "
                         f"solver='lbfgs'; got precondition={precondition!r}, "
                         f"solver={config.solver!r}")
    if precondition is not None and not callable(precondition):
        raise ValueError(f"precondition must be callable, got {precondition!r}")
    shape = np.shape(x0)
    dtype = x0.dtype if hasattr(x0, "dtype") else np.asarray(x0).dtype
    if len(shape) != 1 or shape[0] < 1 or not np.issubdtype(dtype, np.floating):
        raise ValueError(f"x0 must be a non-empty 1-d float array, got shape {shape}, "
                         f"dtype {dtype}")



def _initial(fn, x0, args, cfg: SolverConfig) -> _State:
    """The state at the start ``x0`` (n,): one evaluation, an empty memory."""
    dtype = x0.dtype
    m = cfg.history if cfg.solver == "lbfgs" else 1
    n = x0.shape[0]
    f0, g0 = fn(x0, args)
    start_ok = jnp.isfinite(f0) & jnp.all(jnp.isfinite(g0))
    status0 = jnp.where(start_ok, -1, int(Status.NONFINITE))
    status0 = jnp.where(start_ok & (jnp.max(jnp.abs(g0)) <= cfg.tol),
                        int(Status.CONVERGED), status0)
    return _State(
        x=x0, f=f0, g=g0, direction=-g0, step=jnp.zeros((), dtype),
        slope=jnp.zeros((), dtype),
        S=jnp.zeros((m, n), dtype), Y=jnp.zeros((m, n), dtype),
        rho=jnp.zeros((m,), dtype), stored=jnp.int32(0),
        sy_last=jnp.zeros((), dtype), yy_last=jnp.zeros((), dtype),
        failed_once=jnp.array(False), best_grad=jnp.max(jnp.abs(g0)), best_f=f0,
        since_best=jnp.int32(0), iterations=jnp.int32(0), n_evals=jnp.int32(1),
        status=jnp.int32(status0))


def _body(fn, args, cfg: SolverConfig, precondition, dtype, n):
    """One iteration of the solver, ``state -> state`` (the loop body of
    :func:`minimise` and :func:`minimise_segment`)."""

    def value_and_grad(x):
        return fn(x, args)

    def apply_precondition(v):
        return precondition(v, args)

    m = cfg.history if cfg.solver == "lbfgs" else 1
    stall = cfg.stall_iterations or (1000 if dtype == jnp.float32 else 5000)

    def body(s: _State):
        if cfg.solver == "lbfgs":
            p = _lbfgs_direction(s.g, s.S, s.Y, s.rho, s.stored, s.sy_last, s.yy_last, m,
                                 None if precondition is None else apply_precondition)
        else:
            p = s.direction
        slope = jnp.vdot(s.g, p)
        descent = slope < 0
        p = jnp.where(descent, p, -s.g)
        slope = jnp.where(descent, slope, -jnp.vdot(s.g, s.g))
        # max |p| of the direction taken: where it is not a descent direction
        # the first a0 below is replaced, so one reduction serves all three.
        p_max = jnp.max(jnp.abs(p))
        if cfg.solver == "lbfgs":
            a0 = jnp.where(s.stored > 0, 1.0, 1.0 / p_max * cfg.max_step)
        else:
            # Nocedal & Wright's initial step: the previous step times the ratio
            # of the previous and current slopes.
            a0 = jnp.where(s.iterations > 0, s.step * s.slope / slope, 0)
        a0 = jnp.where(descent & jnp.isfinite(a0) & (a0 > 0), a0, cfg.max_step / p_max)
        a0 = jnp.minimum(a0, cfg.max_step / p_max).astype(dtype)

        ok, x_new, f_new, g_new, step, evals, any_feasible = _line_search(
            value_and_grad, s.x, s.f, s.g, p, a0, slope, cfg)

        sk, yk = x_new - s.x, g_new - s.g
        sy = jnp.vdot(sk, yk)
        sy_last, yy_last = s.sy_last, s.yy_last
        if cfg.solver == "lbfgs":
            # Keep a pair only with clearly positive curvature along s (a
            # scale-free test: s.y against |s| |y|).
            yy = jnp.vdot(yk, yk)
            sy_floor = 100 * jnp.finfo(dtype).eps * jnp.sqrt(jnp.vdot(sk, sk) * yy)
            store = ok & (sy > sy_floor)
            roll = lambda buf, new: jnp.where(store, jnp.concatenate([buf[1:], new[None]]), buf)
            S, Y = roll(s.S, sk), roll(s.Y, yk)
            rho = roll(s.rho, 1 / jnp.where(store, sy, 1))
            sy_last = jnp.where(store, sy, s.sy_last)
            yy_last = jnp.where(store, yy, s.yy_last)
            stored = jnp.where(ok, jnp.minimum(s.stored + store.astype(jnp.int32), m), 0)
            # (a failed line search drops the memory)
            direction = s.direction
        else:
            S, Y, rho = s.S, s.Y, s.rho
            stored = s.stored
            # Polak-Ribiere+; a failed line search restarts along -g.
            beta = jnp.maximum(jnp.vdot(g_new, g_new - s.g) / jnp.vdot(s.g, s.g), 0)
            beta = jnp.where(ok & ((s.iterations + 1) % n != 0), beta, 0)
            direction = -g_new + beta * p

        max_grad = jnp.max(jnp.abs(g_new))
        iterations = s.iterations + 1
        roundoff = 200 * jnp.finfo(dtype).eps * (jnp.abs(s.best_f) + 1)
        improved = (max_grad < s.best_grad) | (f_new < s.best_f - roundoff)
        since_best = jnp.where(improved, 0, s.since_best + 1)
        stalled = (since_best >= stall) | (ok & jnp.all(x_new == s.x))
        status = jnp.where(
            ok & (max_grad <= cfg.tol), int(Status.CONVERGED),
            jnp.where(~ok & s.failed_once,
                      jnp.where(any_feasible, int(Status.LINESEARCH_FAILED),
                                int(Status.INFEASIBLE_STEPS)),
                      jnp.where(stalled, int(Status.STALLED),
                                jnp.where(iterations >= cfg.max_iterations,
                                          int(Status.MAX_ITERATIONS), -1))))
        return _State(
            x=x_new, f=f_new, g=g_new, direction=direction, step=step, slope=slope,
            S=S, Y=Y, rho=rho, stored=jnp.int32(stored), sy_last=sy_last, yy_last=yy_last,
            failed_once=~ok,
            best_grad=jnp.minimum(s.best_grad, max_grad),
            best_f=jnp.where(f_new < s.best_f - roundoff, f_new, s.best_f),
            since_best=jnp.int32(since_best),
            iterations=iterations, n_evals=s.n_evals + evals,
            status=jnp.int32(status))

    return body
