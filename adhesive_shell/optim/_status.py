"""Status codes shared by every iterative method in :mod:`adhesive_shell.optim`."""

from __future__ import annotations

import enum


class Status(enum.IntEnum):
    """Why an iterative method stopped (``Relaxation.status``, ``Band.status``,
    ...); readable text for minimisations in :data:`STATUS_MESSAGES`. Only
    ``CONVERGED`` means the method's own criterion was met (for a
    minimisation: max |grad E| <= tol)."""

    CONVERGED = 0
    MAX_ITERATIONS = 1
    LINESEARCH_FAILED = 2
    NONFINITE = 3
    STALLED = 4
    INFEASIBLE_STEPS = 5
    NEGATIVE_CURVATURE = 6
    SUBSOLVE_FAILED = 7
    WRONG_STATIONARY_POINT = 8


STATUS_MESSAGES = {
    Status.CONVERGED: "converged: max |grad E| <= tol",
    Status.MAX_ITERATIONS: "not converged: iteration limit reached",
    Status.LINESEARCH_FAILED: ("not converged: line search found no decrease (round-off "
                               "floor of this dtype above tol, or an energy made non-smooth "
                               "by a nearly degenerate triangle?)"),
    Status.NONFINITE: ("not converged: energy or gradient not finite at the start "
                       "(beads at or below the substrate, or overflow)"),
    Status.STALLED: ("not converged: max |grad E| stopped improving (round-off "
                     "floor of this dtype above tol?)"),
    Status.INFEASIBLE_STEPS: ("not converged: every trial step of the line search had a "
                              "non-finite energy or put beads at or below the substrate"),
    Status.NEGATIVE_CURVATURE: ("not converged: the linear solve met non-positive curvature "
                                "(the Hessian is not positive definite there: not a minimum)"),
    Status.SUBSOLVE_FAILED: ("not converged: an inner solve (a relaxation, a Hessian solve "
                             "or a Newton corrector) did not converge"),
    Status.WRONG_STATIONARY_POINT: ("not converged: came to rest at a stationary point that "
                                    "is not the one sought"),
}
"""Readable reason for each :class:`Status`. Codes are stable: new reasons get
new numbers, existing numbers never change meaning. Results that carry more
detail (a band, a branch, a fit) write their own ``message``."""


def message_reason(message) -> str:
    """The reason in a status ``message`` (a str, dimensionless text): the
    message without its leading "converged:"/"not converged:" (every
    :data:`STATUS_MESSAGES` entry starts with one), for text that says
    converged or not itself."""
    text = str(message).strip()
    for prefix in ("not converged:", "converged:"):
        if text.lower().startswith(prefix):
            return text[len(prefix):].strip()
    return text
