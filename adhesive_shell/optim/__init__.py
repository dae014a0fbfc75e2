"""The hand-written iterative methods, in one place.

Every method takes its callbacks in one form, ``fn(x, args)``: ``x`` the
iterate (or the vector an operator acts on) and ``args`` whatever the caller
passes through unchanged (constants, the point a Hessian is taken at). Every
result is a dataclass; those of a solve carry ``converged``, ``status`` (a
:class:`Status` code) and ``message``.

Minimisation (pure JAX: inside jit, under vmap)
  * ``minimise(fn, x0, args, config=SolverConfig(...))``: L-BFGS or nonlinear
    conjugate gradients with a line search on the directional derivative that
    never accepts an infeasible point; ``fn(x, args) -> (value, grad)``;
    returns an :class:`OptimiseResult`. ``SolverConfig`` holds the static
    settings, ``Status`` / ``STATUS_MESSAGES`` say why it stopped.
    ``minimise_start`` / ``minimise_segment`` run the same iterations in
    segments (a batch repacked between them: :mod:`adhesive_shell.batching`).

Linear algebra (pure JAX)
  * ``linear_cg(matvec, rhs, args, tol=..., max_iterations=..., modes=...)``:
    conjugate gradients on the complement of a few directions (the zero
    modes); a :class:`LinearSolveResult`.
  * ``lanczos(matvec, v0, args, key=..., iterations=..., project=...)``:
    Lanczos with full reorthogonalisation (the lowest Hessian eigenvalues).
  * ``lobpcg(matvec, x0, args, tol=..., max_iterations=..., precondition=...)``:
    the lowest eigenpairs by a preconditioned block method that a good start
    (a neighbouring state's soft modes) makes cheap; an :class:`Eigenpairs`.

Dynamics (pure JAX; the caller owns the loop)
  * ``fire_step`` / ``fire_refuse``: FIRE (Bitzek et al. 2006), the nudged
    elastic band's optimiser; constants ``FIRE_N_MIN`` ... ``FIRE_F_ALPHA``.

Host-side iterations (NumPy, dense)
  * ``levenberg_marquardt(fn, jacobian, q0, aux0, residuals0, args)``:
    damped Gauss-Newton for the fit; a :class:`LeastSquaresResult`.
    ``marginal_covariance(J, n, s2)``: the covariance of the first n
    parameters of a least-squares fit, the others marginalised.
  * ``chord_newton(fn, v0, args, solve=...)``: Newton with a fixed
    linearisation (the pseudo-arclength corrector).
  * ``subspace_iteration(solve, matrix, basis, args, k=...)``: the
    eigenvalues closest to zero by inverse subspace iteration.
"""

from ._fire import (FIRE_ALPHA0, FIRE_F_ALPHA, FIRE_F_DEC, FIRE_F_INC, FIRE_N_MIN, fire_refuse,
                    fire_step)
from ._lanczos import lanczos
from ._lobpcg import Eigenpairs, lobpcg
from ._levenberg_marquardt import LeastSquaresResult, levenberg_marquardt, marginal_covariance
from ._linear_cg import LinearSolveResult, linear_cg
from ._minimise import (PRECONDITIONERS, SOLVERS, OptimiseResult, SolverConfig, minimise,
                        minimise_segment, minimise_start)
from ._newton import chord_newton, subspace_iteration
from ._status import STATUS_MESSAGES, Status, message_reason

__all__ = ["Status", "STATUS_MESSAGES", "message_reason", "SolverConfig", "OptimiseResult", "minimise",
           "minimise_start", "minimise_segment",
           "SOLVERS", "PRECONDITIONERS", "LinearSolveResult", "linear_cg", "lanczos",
           "Eigenpairs", "lobpcg",
           "fire_step", "fire_refuse", "FIRE_N_MIN", "FIRE_F_INC", "FIRE_F_DEC", "FIRE_ALPHA0",
           "FIRE_F_ALPHA", "LeastSquaresResult", "levenberg_marquardt", "marginal_covariance", "chord_newton",
           "subspace_iteration"]
