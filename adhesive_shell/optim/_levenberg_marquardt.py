"""Levenberg-Marquardt (damped Gauss-Newton) for small least-squares problems
whose residuals are expensive (each evaluation may relax a shell)."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import numpy as np

from ._status import Status


@dataclasses.dataclass
class LeastSquaresResult:
    """What :func:`levenberg_marquardt` returns.

    Attributes:
      q: (p,) the last accepted parameters; aux: the auxiliary state that came
        with them (whatever ``fn`` returns beside the residuals).
      residuals: (m,) there; loss: sum of their squares.
      history: loss per accepted iteration, the start's first.
      iterations: Jacobians evaluated.
      converged: a local minimum of the loss was reached; status: a
        :class:`~adhesive_shell.optim.Status` code (CONVERGED, MAX_ITERATIONS,
        or SUBSOLVE_FAILED: a Jacobian or trial evaluation failed);
        message: why it stopped.
      lam: the damping the next iteration would start from: passed back as
        ``lam0`` with (q, aux, residuals), a run stopped at its iteration
        limit goes on exactly as if it had not stopped.
      clipped: per accepted step (``history[1:]``), whether it was clipped
        to ``max_step`` in a bounded component (the iterate travelling at
        the step limit).
      jacobian: the (m, p) Jacobian at q where the last iteration evaluated
        it there (a run that stopped before any trial, or found no lower
        loss), else None: a caller that needs it at the optimum need not
        evaluate it again.
    """

    q: np.ndarray
    aux: Any
    residuals: np.ndarray
    loss: float
    history: list
    iterations: int
    converged: bool
    status: int
    message: str
    lam: float = 1e-3
    clipped: list = dataclasses.field(default_factory=list)
    jacobian: np.ndarray | None = None


def marginal_covariance(J, n: int, s2: float, cond_max: float = 1e12):
    """The (n, n) covariance of the first n parameters with the others
    marginalised: s^2 (J_a^T (1 - P) J_a)^-1 for J = [J_a | J_b] (m, p), P the
    projection onto the span of J_b's columns. That is the first block of
    s^2 (J^T J)^-1 where J^T J is invertible, and it is still defined where
    only the other parameters are not determined (a zero mode among them).
    None where the block is singular (condition number beyond ``cond_max``)
    or J not finite.

    Example: for a straight-line fit r = a t + b - y, ``marginal_covariance(
    np.stack([t, np.ones_like(t)], 1), 1, s2)`` is the variance of the slope."""
    J = np.asarray(J, float)
    Ja, Jb = J[:, :n], J[:, n:]
    if not np.isfinite(J).all():
        return None
    if Jb.shape[1]:
        Ja = Ja - Jb @ np.linalg.lstsq(Jb, Ja, rcond=1e-10)[0]
    A = Ja.T @ Ja
    if np.linalg.cond(A) >= cond_max:
        return None
    return s2 * np.linalg.inv(A)


def _within_error(J, r, loss, nb, std_tol, residual_variance):
    """Whether the Gauss-Newton step from here, -J^+ r, moves each of the
    first nb parameters by less than ``std_tol`` of its standard error (the
    others marginalised, :func:`marginal_covariance`; s^2 the
    ``residual_variance`` if given, else loss / (m - p))."""
    m, p = J.shape
    s2 = residual_variance if residual_variance is not None else loss / max(m - p, 1)
    cov = marginal_covariance(J, nb, s2)
    if cov is None or not np.isfinite(r).all():
        return False
    gn = -np.linalg.lstsq(J, r, rcond=1e-10)[0][:nb]
    return bool(np.all(np.abs(gn) < std_tol * np.sqrt(np.diag(cov))))


def levenberg_marquardt(fn: Callable, jacobian: Callable, q0, aux0, residuals0, args=None, *,
                        max_iterations: int = 30, rtol: float = 1e-6,
                        max_step: float = np.inf, n_bounded: int | None = None,
                        step_tol: float = 1e-5, lam0: float = 1e-3,
                        max_tries: int = 12, std_tol: float | None = None,
                        residual_variance: float | None = None) -> LeastSquaresResult:
    """Minimise |r(q)|^2 by Levenberg-Marquardt with Marquardt's diagonal scaling.

    The iterate is a pair ``y = (q, aux)``: the parameters q (p,) that the
    steps move, and an auxiliary state that ``fn`` may use as a warm start
    and return renewed (for the fit: the relaxed shape and the
    correspondences). Every callback takes ``(y, args)``.

    Args:
      fn: ``fn((q, aux), args) -> (candidate, n_failed)``: the residuals at q,
        warm-started from ``aux`` (the last accepted state); ``candidate`` is
        ``(residuals (m,), aux_new)`` or None when no usable evaluation was
        found, ``n_failed`` the number of failed attempts (e.g. relaxations
        that did not converge).
      jacobian: ``jacobian((q, aux), args) -> (m, p)`` at an accepted point,
        or None when it cannot be computed.
      q0: (p,) start; aux0, residuals0: the state and (m,) residuals there.
      args: passed to ``fn`` and ``jacobian`` unchanged.
      max_iterations: Jacobians at most.
      rtol, step_tol: converged when an accepted step lowers the loss by
        less than ``rtol`` of it and moves each bounded component less than
        ``step_tol``; also when the loss falls below 1e-24.
      max_step, n_bounded: the first ``n_bounded`` components of each step
        (all when None) are clipped to +-max_step (e.g. log-parameters: at
        most a factor e per step), and only they enter ``step_tol``.
      lam0: initial damping (a previous result's ``lam`` to go on from
        it); max_tries: damped steps tried per iteration, the
        damping growing tenfold each (no decrease after all of them: a local
        minimum, converged unless trial evaluations failed).
      std_tol: also converged, before any trial of an iteration, when the
        Gauss-Newton step from the accepted point would move each bounded
        component by less than ``std_tol`` of its standard error, the
        square root of the diagonal of s^2 (J^T J)^-1 with the other
        components marginalised (:func:`marginal_covariance`): the
        parameters are then as well placed as the data can tell. None: off.
      residual_variance: s^2 for ``std_tol``, where the residuals' scale is
        known (residuals divided by their uncertainties: 1); None: the
        estimate loss / (m - p).

    Returns:
      :class:`LeastSquaresResult`.
    """
    q = np.asarray(q0, float)
    nb = q.size if n_bounded is None else int(n_bounded)
    aux, r = aux0, np.asarray(residuals0)
    loss = float(r @ r)
    history, lam = [loss], lam0
    converged, status, message = False, Status.MAX_ITERATIONS, "iteration limit reached"
    iterations, clipped, J_here = 0, [], None
    for _ in range(max_iterations):
        J = J_here = jacobian((q, aux), args)
        iterations += 1
        if J is None:
            status = Status.SUBSOLVE_FAILED
            message = "a Hessian solve for the Jacobian did not converge"
            break
        if std_tol is not None and _within_error(J, r, loss, nb, std_tol, residual_variance):
            converged, status = True, Status.CONVERGED
            message = (f"converged: a Gauss-Newton step would move the parameters by under "
                       f"{std_tol:g} of their standard errors")
            break
        JTJ, g = J.T @ J, J.T @ r
        improved, failed = False, 0
        for _ in range(max_tries):
            step = -np.linalg.solve(JTJ + lam * np.diag(np.diag(JTJ) + 1e-12), g)
            clip = bool(np.any(np.abs(step[:nb]) > max_step))
            step[:nb] = np.clip(step[:nb], -max_step, max_step)
            q_new = q + step
            candidate, n_failed = fn((q_new, aux), args)
            failed += n_failed
            if candidate is not None:
                r_new, aux_new = candidate
                r_new = np.asarray(r_new)
                loss_new = float(r_new @ r_new)
                if loss_new < loss:
                    improved = True
                    break
            lam *= 10.0
        if not improved:
            # No damped step, down to 1e-11 of a Gauss-Newton step, lowers the
            # loss: a local minimum, unless the trial evaluations failed.
            converged = failed == 0
            status = Status.CONVERGED if converged else Status.SUBSOLVE_FAILED
            message = ("converged: no step lowers the loss" if converged else
                       f"{failed} trial relaxations did not converge")
            break
        rel = (loss - loss_new) / max(loss, 1e-300)
        q, aux, r, loss, J_here = q_new, aux_new, r_new, loss_new, None
        history.append(loss)
        clipped.append(clip)
        lam = max(lam / 10.0, 1e-9)
        if loss < 1e-24 or (rel < rtol and np.max(np.abs(step[:nb])) < step_tol):
            converged, status = True, Status.CONVERGED
            message = "converged: loss and step stopped changing"
            break
    return LeastSquaresResult(q=q, aux=aux, residuals=r, loss=loss, history=history,
                              iterations=iterations, converged=converged, status=int(status),
                              message=message, lam=float(lam), clipped=clipped,
                              jacobian=J_here)
