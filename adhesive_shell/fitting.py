"""Fit the elastic constants (C_s, C_b) to a measured shape, by gradients
through the minimizer.

Contract
--------
``fit(target, mesh, ...)`` returns a :class:`FitResult`: the fitted C_s and
C_b (in units of eps) with standard errors, the loss, the loss history,
whether the fit converged, and the result of every start. ``target`` is
a height map or a silhouette (below, "Shapes seen in part"), or

* a point cloud: an (M, 3) array of measured surface points in sigma units,
  z measured from the substrate, with any M, any translation in x and y, any
  rotation about z, and noise; or
* a dict of observables, any subset of ``H_over_R``, ``Delta`` and
  ``contact_radius`` (each a value, or a ``(value, uncertainty)`` pair).

Method. The model shape for log-parameters theta = (log C_s, log C_b) is the
relaxed shell :func:`~adhesive_shell.implicit.equilibrium`; each trial step
relaxes from the previous accepted minimum (the same branch) and, since a
buckled shell has several minima, also from the seeded fresh start, which may
reach the target's; the better fit is kept. Once the accepted state fits a
measured shape to its noise (:func:`model_fits`), the fresh relaxation is
skipped: no other minimum can fit the data better than their noise; so it is
where the accepted state is the seeded start's own at nearby constants
(:data:`SEEDED_MOVE`). The loss is a
sum of squared residuals, minimised by Levenberg-Marquardt (damped
Gauss-Newton) in theta: two parameters and a least-squares loss make
Gauss-Newton steps far cheaper in relaxations than a first-order optax loop
(each relaxation is the cost), and its curvature J^T J gives the
uncertainties. The Jacobian J comes from implicit differentiation
(:func:`~adhesive_shell.implicit.sensitivity`: two Hessian solves per
iteration), never from back-propagating through the solver.

* Point cloud residuals: the signed distance of each measured point to the
  plane of its nearest model triangle (point-to-plane, as in ICP; nearest by
  point-to-triangle distance), over sqrt(M), after moving the points by a
  pose: a rotation phi about z and a translation (tx, ty). The pose is
  fitted together with the constants (q = (log C_s, log C_b, phi, tx, ty)),
  starting from the best of 72 angles with matched x/y centroids, each
  refined by Gauss-Newton in the pose alone (:func:`_start_pose`), and
  searched so again at the end of a start whose shape has changed since
  (:data:`POSE_SEARCHES`); nearest triangles are recomputed at every
  iteration. Only measured-to-model
  distances enter, so a cloud that covers part of the shell (a confocal
  stack without its contact region) is fitted as it is. The substrate is
  z = 0 in both, so there is no z translation.
* Observable residuals: (model - target) / uncertainty; default uncertainty
  1e-3 for H/R, 1e-2 Delta (relative) and 1e-2 sigma for the contact radius.

Uncertainties: the covariance of (log C_s, log C_b) is s^2 (J_c^T (1 - P)
J_c)^-1 at the optimum, J_c the constants' columns of J and P the projection
onto the span of the pose's columns: the constants' block of s^2 (J^T J)^-1
(the pose marginalised, so the constants' errors account for it), and defined
also where the pose is not (a silhouette of an axisymmetric shell does not
fix its viewing angle). s^2 is the residual variance per degree of freedom
for a measured shape (point cloud, height map, silhouette), 1 for observables
with given uncertainties; C_std = C * std(log C). Where that block is
singular (fewer informative observables than parameters) the standard errors
are infinite and the result says so.

Shapes seen in part (:mod:`~adhesive_shell.measurement`): a
:class:`~adhesive_shell.measurement.HeightMap` (AFM: the upper surface on a
grid; vertical residuals of its pixels against the model's topmost triangles)
and a :class:`~adhesive_shell.measurement.Silhouette` (a side view: outline
points against the model's projected contour edges, pose the viewing angle
and the image offset) are targets too; a confocal stack without the contact
region is a point cloud, whose residuals are measured-to-model already.

Starts: the loss is not convex across the buckling transition, so the fit
starts from one point in each shape class (Figure 2's four points by
default) and reports the best, with every start's final loss.

When a start stops: once a Gauss-Newton step from its accepted point would
move each constant by under :data:`STD_TOL` (1%) of its standard error, or
once the loss and the step stop changing (``rtol``).

The race between the starts (``race=True``, the default): the starts
advance in rounds, to :data:`RACE_ROUNDS` Levenberg-Marquardt iterations and
then to their end; after each round, once some start has converged on a
state whose model fits the data (residuals uncorrelated,
:func:`model_fits`), the unfinished starts over :data:`RACE_FACTOR` times its
loss stop there (``retired: True`` in ``starts``), except a start whose last
step was clipped at the step limit (a factor e in a constant: it is still
travelling across the plane) while it is within :data:`RACE_TRAVEL_FACTOR`
(1000) times that loss; the others go on from where they stopped,
exactly as if they had not (the iteration carries its damping). Where no
start has converged on a fit, all go on. Why these conditions: a start far
behind early can still end best. On a side view of a disc (100, 4)
(``python studies/partial_views/run.py 6``, the fits from the default
starts) the start from (1000, 1000) had 70 times the loss of the best after
one iteration and ended 21% below it, at (97.5, 4.31) (before the starts
were relaxed at their constants exactly; now three starts end at (101.1,
3.80), level); a race against the
best start so far, whether or not it had converged, stopped it, and the fit
reported C_s = 106.5 with a 95% interval, (100.5, 112.3), that excludes the
truth (the check that the model fits, whose limit is 5/sqrt(M) for
M < 278 points, 0.46 for its 120, did not tell the two minima apart). That
start was clipped at the step limit in each of its first five steps, and
the start it lost to had not converged; with this race it runs to its end
and the fit is the one without the race (the study's last table). A
stopped start can still have ended level with the best or a little below
it, within the stopping tolerance (tests/test_fit.py's race test: 0.001
standard errors); ``race=False`` runs every start to its end. With several
workers a start's next round starts as soon as its round before has
finished, on whichever worker is free, without waiting for the decision on
that round (which waits for the slowest start); the rounds so computed
beyond a decision that stops the start are dropped, so the result is that of
rounds run one after the other (:func:`_race`). Such a round runs in pieces
of :data:`RACE_PIECE` iterations, so that a start stopped by the decision
costs at most one piece beyond it.

Buckled targets: a buckled shell has many minima close together, and near a
buckled target the relaxations from the seeded start reach the target's
state only within a few percent of its constants (at (195, 1.67), 30% from a
ring at (150, 2), five of six seeds reach a 6-ridge polygon:
studies/fit_basins). A start farther away converges on another minimum,
whose residuals are correlated over the surface (:data:`MISFIT_CORRELATION`).
With starts given (``starts=``) of which none converged on a fit of the data,
the fit first *falls back* on the default starts not among them
(``fallback=True``, the default; they race as the given starts do): Figure
2's four points, one per shape class, set the fit in each class's basin,
which a start 30% off a buckled target may lie outside (studies/fit_recovery:
the default starts recover the buckled targets its starts 30% off miss).
Where the best fit still misses the data, the fit *hops* (at most ``hops``
times): the model shell is pulled onto the data, minimising E(x) + k/2
sum_i d_i^2 (:data:`TETHER_STIFFNESS` k per measured point, d_i the residuals
as distances, correspondences renewed :data:`TETHER_ROUNDS` times), so that
it takes the measured shape with the beads where the elastic energy puts
them; that shape is released (relaxed
without the tether) at the fit's constants times 1/1.2, 1 and 1.2 in each
(:data:`HOP_FACTORS`), and from the best fitting candidate of each shape
class (up to :data:`HOP_STARTS`) a fit starts again, warm. Each class, not
the lowest loss alone: the right state fits best only within a few percent
of the true constants (ring at (150, 2): loss 1.0e-6 at the truth, 2.1e-4 at
(150, 2.2), against 4.5e-5 for the polygon the fit had converged on:
studies/fit_hop). The runs of the hops are in ``starts`` (``hop: True``).
Chosen over the linear least-squares estimate of (C_s, C_b) from the
equilibrium condition at the tethered shape, which was tried first: on the
ring of the paper's mesh its estimates drifted away from the truth (C_s/C_b
from 119 to 278 in eight rounds, for 75: studies/fit_hop) because the
tangential placement of the beads and the data's noise enter its forces;
and over a coarse scan of the plane, which needs a grid point within a few
percent of the truth.

Honest uncertainty: the Gauss-Newton errors assume the loss is quadratic in
log C over the error bar, which fails where the data barely depend on a
constant (a stiff, nearly spherical shell hardly feels C_b): there J^T J is
small but not singular, and its error bar can be tight and wrong. So each
constant also gets a profile of the loss: log C_k is stepped away from the
fit on each side (first step 1.96 Gauss-Newton standard errors, clipped to
[0.01, 0.5], doubling after), the loss re-minimised over the other constant
and the pose at each step (Levenberg-Marquardt, warm-started along the
scan), until the loss has risen by

    delta_loss = PROFILE_DCHI2 * s^2,    PROFILE_DCHI2 = 3.84 (95%, one parameter),

s^2 the residual variance per degree of freedom (loss / (M - 5) for a cloud
of M points: the noise level the fit itself estimates; 1 for observables
with given uncertainties), or until it is a factor ``PROFILE_RANGE`` = 100
away (that side then open: a one-sided bound). The crossing is interpolated
linearly in sqrt(rise) between the last two points (exact for a quadratic
loss), except where a step rises by more than PROFILE_JUMP times the
larger of delta_loss and the Gauss-Newton prediction: that step is halved,
at most PROFILE_BISECTIONS times, and a last step that still jumps puts the
bound at its end (a refit that far off may have followed another state).
Where a scan meets a loss below the best's by more than delta_loss, the fit
goes on from that point and is profiled again (PROFILE_RESTARTS). The
interval is widened to every other start that ended within delta_loss of
the best loss. A constant is *identified* when its interval is
bounded and within a factor ``PROFILE_IDENTIFIED`` = 2 of the fit on both
sides, and no such start lies outside; the Gauss-Newton standard error is
reported only where the constant is identified and the profile's two sides
are each within a factor 2 of 1.96 standard errors, ``inf`` elsewhere.
What it does not cover: a model that cannot represent the data (a mesh
coarser than the measured shell, whose faceting misfit is correlated over
the surface while the threshold treats residuals as independent) biases the
fit beyond the interval (docs/guide/fitting.md has the measured cases).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import inspect
import json
import os
import pickle
import types
import zipfile

import jax
import jax.numpy as jnp
import numpy as np

from . import checks, measurement, parallel
from .energy import PAPER_SCENE, WELL_HEIGHT, Params, Scene
from .implicit import equilibrium, sensitivity
from .measurement import HeightMap, Silhouette
from .mesh import Mesh, icosphere
from .observables import asphericity, classify, indentation
from .optim import SolverConfig, Status, levenberg_marquardt, marginal_covariance, minimise
from .paper import FIGURE2_POINTS
from .progress import resolve_progress

__all__ = ["FitResult", "fit", "fit_many", "PopulationFit", "check_target", "contact_radius", "OBSERVABLES",
           "MISFIT_CORRELATION", "MISFIT_FLOOR", "misfit_correlation",
           "PROFILE_LEVEL", "PROFILE_DCHI2", "PROFILE_RANGE", "PROFILE_IDENTIFIED",
           "DEFAULT_UNCERTAINTY", "observable_values", "sample_cloud", "loss_landscape"]

OBSERVABLES = ("H_over_R", "Delta", "contact_radius")
#: Default uncertainty of each observable target: absolute for H/R and the
#: contact radius (sigma), relative for Delta.
DEFAULT_UNCERTAINTY = {"H_over_R": 1e-3, "Delta": 1e-2, "contact_radius": 1e-2}
_RANGES = {"H_over_R": (0.0, 2.0), "Delta": (0.0, 1.0), "contact_radius": (0.0, np.inf)}
_CONTACT_WIDTH = 0.01  # sigma: softness of "in the well" for the contact radius
_CONTACT_POWER = 16.0


def contact_radius(x, sigma=1.0):
    """Differentiable contact radius (sigma): a power mean (p = 16) of the
    beads' distances from the vertical axis through the centroid, weighted by
    how far each bead is inside the well (sigmoid((2^(2/9) sigma - z) / 0.01
    sigma)). Close to the largest distance of a bead in contact (the
    ``radius`` of :func:`~adhesive_shell.observables.contact`), but smooth."""
    x = jnp.asarray(x)
    rho = jnp.sqrt(jnp.sum((x[:, :2] - jnp.mean(x[:, :2], axis=0)) ** 2, axis=1) + 1e-30)
    w = jax.nn.sigmoid((WELL_HEIGHT * sigma - x[:, 2]) / (_CONTACT_WIDTH * sigma))
    return (jnp.sum(w * rho ** _CONTACT_POWER) / (jnp.sum(w) + 1e-30)) ** (1 / _CONTACT_POWER)


def observable_values(x, mesh: Mesh, sigma=1.0) -> dict:
    """The fit's observables of a shape (N, 3): H/R, Delta, contact radius."""
    R = float(np.asarray(mesh.radius))
    return {"H_over_R": indentation(x, R, mesh.rest_height), "Delta": asphericity(x),
            "contact_radius": contact_radius(x, sigma)}


@dataclasses.dataclass
class FitResult:
    """C_s, C_b (eps units) and their standard errors; ``loss`` (sum of squared
    residuals) and ``history`` (loss per accepted iteration) of the best start;
    ``converged``; ``message``; ``status``: a
    :class:`~adhesive_shell.optim.Status` code (CONVERGED, MAX_ITERATIONS, or
    SUBSOLVE_FAILED: a relaxation or Hessian solve failed); ``starts``: per
    start its initial and final constants, loss, convergence and status,
    ``hop``: whether a hop started it (the hop's starting constants are
    its initial ones; module docstring, "Buckled targets"), ``profile``:
    whether it went on from a point of the profile below the best fit
    (:data:`PROFILE_RESTARTS`; its initial constants are that point's), and
    ``retired``: whether the race stopped it (its message says after how
    many iterations and why), ``iterations`` (Levenberg-Marquardt
    iterations), ``history`` (its loss per accepted iteration, the start's
    first) and ``clipped`` (per accepted iteration, whether its step was
    clipped at the step limit, a factor e in a constant), ``pose_searches``
    (how often it went on from a pose searched again at its end,
    :data:`POSE_SEARCHES`);
    ``positions``: the fitted shape (N, 3),
    sigma; ``cov_log``: the (2, 2) covariance of (log C_s, log C_b), pose
    marginalised (None where J^T J is singular); ``pose``: for a point cloud,
    (phi, tx, ty) (radians, sigma) that moves the measured points onto the
    model (:func:`loss_landscape` takes it), else an empty array.

    ``C_s_interval``, ``C_b_interval``: (low, high) of each constant from the
    profile of the loss at the 95% level (module docstring, "Honest
    uncertainty"); ``high`` is ``inf`` or ``low`` 0 where the loss does not
    rise enough on that side within a factor ``PROFILE_RANGE`` (a one-sided
    bound: "C_b > 5"). ``C_s_identified``, ``C_b_identified``: the interval
    is bounded on both sides and no start ended outside it with a loss the
    noise allows. ``C_s_std``/``C_b_std`` are the Gauss-Newton standard
    errors where they agree with the profile interval, ``inf`` where they do
    not (``cov_log`` keeps the Gauss-Newton covariance as computed).
    ``profile``: the scan, per constant a list of (value, loss) pairs, with
    the threshold ``delta_loss`` (loss units), whether each side was
    bounded (``C_s_bounded``: low, high) and where a side's refit failed
    (``C_s_failed``: the value, or None; that side is then open and the
    message says so); None where no profile was computed.

    ``misfit_correlation``: the correlation of each measured point's residual
    with its nearest measured neighbour's (None for observables): near 0
    (within a few 1/sqrt(M)) where the residuals are the measurement's noise,
    towards 1 where the model misses the data by a smooth misfit (another
    minimum of the energy, or a mesh coarser than the measured shape).
    ``model_fits``: it is at most ``MISFIT_CORRELATION`` (or 5/sqrt(M), five
    spreads of noise, for fewer than 278 points), or the RMS residual is
    below ``MISFIT_FLOOR`` (noise-free data fitted exactly); where not, the
    intervals, which count noise only, are too narrow, so no constant is
    reported identified, the standard errors are ``inf`` (``cov_log`` keeps
    the noise-only covariance) and the message says so."""

    C_s: float
    C_b: float
    C_s_std: float
    C_b_std: float
    loss: float
    converged: bool
    message: str
    status: int
    history: list
    starts: list
    positions: np.ndarray | None = None
    cov_log: np.ndarray | None = None
    pose: np.ndarray | None = None
    C_s_interval: tuple = (0.0, float("inf"))
    C_b_interval: tuple = (0.0, float("inf"))
    C_s_identified: bool = False
    C_b_identified: bool = False
    profile: dict | None = None
    misfit_correlation: float | None = None
    model_fits: bool = True

    def as_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out.pop("positions")
        return out

    @classmethod
    def from_dict(cls, record: dict, positions=None) -> "FitResult":
        """The result :meth:`as_dict` describes (after a JSON round trip:
        lists back to arrays and pairs), with ``positions`` (N, 3) if given."""
        record = dict(record)
        for name in ("cov_log", "pose"):
            if record.get(name) is not None:
                record[name] = np.asarray(record[name], dtype=float)
        for name in ("C_s_interval", "C_b_interval"):
            record[name] = tuple(float(v) for v in record[name])
        return cls(**record, positions=None if positions is None else np.asarray(positions))


def check_target(target):
    """Validate a fit target (:func:`fit`'s ``target``) before anything is
    compiled: returns ("cloud", (M, 3) float64 array, sigma) or
    ("observables", dict name -> (value, uncertainty)); raises ValueError
    naming what is wrong."""
    if isinstance(target, (HeightMap, Silhouette)):
        # Checked when constructed.
        return ("height_map" if isinstance(target, HeightMap) else "silhouette"), target
    if isinstance(target, dict):
        if not target:
            raise ValueError("observable target is empty; give any of " + ", ".join(OBSERVABLES))
        parsed = {}
        for name, value in target.items():
            if name not in OBSERVABLES:
                raise ValueError(f"unknown observable {name!r}; known: {', '.join(OBSERVABLES)}")
            if isinstance(value, (tuple, list)):
                if len(value) != 2:
                    raise ValueError(f"{name} must be a value or a (value, uncertainty) pair, "
                                     f"got {name}={value!r}")
                val, unc = value
            else:
                val, unc = value, None
            val = checks.real(val, name)
            lo, hi = _RANGES[name]
            if not lo <= val <= hi:
                raise ValueError(f"{name}={val!r} is outside its possible range [{lo}, {hi}]")
            if unc is None:
                unc = DEFAULT_UNCERTAINTY[name] * (max(val, 1e-6) if name == "Delta" else 1.0)
            unc = checks.real(unc, f"uncertainty of {name}", minimum=0)
            parsed[name] = (val, unc)
        return "observables", parsed
    cloud = checks.real_array(target, "point-cloud target", finite=False)
    if cloud.ndim != 2 or cloud.shape[1] != 3 or cloud.shape[0] < 3:
        raise ValueError(f"a point-cloud target must have shape (M, 3) with M >= 3, "
                         f"got {cloud.shape}")
    if not np.isfinite(cloud).all():
        i = int(np.argmax(~np.isfinite(cloud).all(axis=1)))
        raise ValueError(f"point-cloud target has a non-finite point: row {i} = {cloud[i].tolist()}")
    if np.any(cloud[:, 2] < 0):
        i = int(np.argmax(cloud[:, 2] < 0))
        raise ValueError(f"point-cloud target has a point below the substrate (z is measured "
                         f"from it): row {i} = {cloud[i].tolist()}")
    return "cloud", cloud


def sample_cloud(x, faces, rng, m: int = 400, noise: float = 1e-3, move: bool = True):
    """A synthetic measurement of a shape: ``m`` points uniform on its triangles
    (not at the beads), rotated by a random angle about z and shifted by
    N(0, 2 sigma) in x and y (unless ``move`` is False), plus Gaussian noise of
    standard deviation ``noise`` (sigma) on every coordinate.

    Args:
      x: (N, 3) bead positions (sigma); faces: (F, 3) triangles.
      rng: a ``numpy.random.Generator``.

    Returns:
      (m, 3) float64 array of points, sigma units, z from the substrate.
    """
    x = np.asarray(x, dtype=np.float64)
    faces = np.asarray(faces)
    tri = x[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    pick = rng.choice(len(faces), size=m, p=area / area.sum())
    u, v = rng.random(m), rng.random(m)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[pick]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    if not move:
        return pts + rng.normal(0, noise, pts.shape)
    angle = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0],
                    [0, 0, 1]])
    pts = pts @ rot.T + np.array([rng.normal(0, 2), rng.normal(0, 2), 0.0])
    return pts + rng.normal(0, noise, pts.shape)


def loss_landscape(target, mesh: Mesh, cs_values, cb_values, *, pose=None,
                   optimise_pose: bool = True, tol: float = 1e-8, progress=None,
                   **options) -> dict:
    """The point-cloud loss of :func:`fit` on a (C_s, C_b) grid.

    Every grid point is relaxed from the seeded start (``phase_diagram``
    "fresh", one vmapped call per C_s row) and compared with the measured
    points: ``loss`` is the mean squared point-to-plane distance (sigma^2) to
    the nearest model triangles, the quantity ``fit`` minimises, minimised
    over the pose (rotation about z, x/y translation) at each grid point by
    Gauss-Newton steps. Minimising over the pose, not holding it fixed, is
    what makes the landscape a function of the constants alone: relaxed
    shapes are free to turn about z and slide (zero modes), and two grid
    points' shapes differ by such a motion as well as by the constants.

    Args:
      target: (M, 3) measured points, sigma units.
      mesh: the model shell.
      cs_values: (S,), cb_values: (B,) constants, eps units.
      pose: start of the pose search, (phi, tx, ty) in radians and sigma,
        e.g. ``FitResult.pose``; default: at every grid point the start pose
        search of ``fit`` (72 angles with matched centroids, refined).
      optimise_pose: False holds the pose at ``pose`` (which must then be
        given): for a cloud whose pose is known, with the caveat above.
      tol, progress, **options: as :func:`~adhesive_shell.sweep.phase_diagrams`
        (``precondition`` defaults to "none", the fit's own relaxations).

    Returns:
      dict: ``C_s`` (S,), ``C_b`` (B,), ``loss`` (S, B) (NaN where the
      relaxation did not converge), ``converged`` (S, B), ``shape_class`` (S, B).
    """
    from .sweep import phase_diagram

    kind, cloud = check_target(target)
    if kind != "cloud":
        raise ValueError("loss_landscape needs a point-cloud target, (M, 3)")
    if not optimise_pose and pose is None:
        raise ValueError("optimise_pose=False needs the pose: pass pose=(phi, tx, ty)")
    if pose is not None:
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (3,) or not np.isfinite(pose).all():
            raise ValueError(f"pose must be three finite numbers (phi, tx, ty), got {pose!r}")
    problem = _Cloud(cloud, mesh)
    # Fresh relaxations, as the fit's from the seeded start: plain L-BFGS
    # unless asked (fit's relax_at).
    options.setdefault("precondition", "none")
    pd = phase_diagram(cs_values, cb_values, "fresh", mesh=mesh, keep_positions=True, tol=tol,
                       progress=progress, **options)
    res = jax.jit(problem.residuals)
    pose_jac = jax.jit(jax.jacfwd(problem.residuals, argnums=1))
    loss = np.full(pd["converged"].shape, np.nan)
    for i, j in np.argwhere(pd["converged"]):
        y = jnp.asarray(pd.positions[i, j])
        if pose is None:
            loss[i, j] = _best_pose(problem, res, pose_jac, y,
                                    _start_pose(problem, res, pose_jac, y), 20)[1]
        else:
            loss[i, j] = _best_pose(problem, res, pose_jac, y, pose,
                                    20 if optimise_pose else 0)[1]
    return dict(C_s=pd.C_s, C_b=pd.C_b, loss=loss, converged=pd["converged"],
                shape_class=pd["shape_class"])


def _best_pose(problem, res, pose_jac, x, pose, iterations: int = 20):
    """Gauss-Newton in the pose alone (shape x fixed), correspondences renewed
    at every step; a step is kept only if it lowers the loss. Returns
    ``(pose, loss)``."""
    pose = np.asarray(pose, dtype=np.float64)
    corr = problem.correspond(x, pose)
    r = np.asarray(res(x, jnp.asarray(pose), corr))
    loss = float(r @ r)
    for _ in range(iterations):
        J = np.asarray(pose_jac(x, jnp.asarray(pose), corr))
        step = -np.linalg.lstsq(J, r, rcond=None)[0]
        trial = pose + step
        corr_t = problem.correspond(x, trial)
        r_t = np.asarray(res(x, jnp.asarray(trial), corr_t))
        if float(r_t @ r_t) >= loss * (1 - 1e-12):
            break
        pose, corr, r, loss = trial, corr_t, r_t, float(r_t @ r_t)
    return pose, loss


class _Problem:
    """A least-squares problem in q = (log C_s, log C_b, *pose).

    ``residuals(x, pose, corr)``: the residual vector for shape x (N, 3);
    ``correspond(x, pose)``: the correspondences held fixed for one step;
    ``pose_candidates(x)``: poses to start the pose search from
    (:func:`_start_pose`); ``n_pose``: the pose's length."""

    n_pose = 0
    #: The measured points, one per residual (None: residuals without
    #: neighbours, as observables).
    measured = None

    def pose_candidates(self, x):
        return [np.zeros(0)]

    def correspond(self, x, pose):
        return None


class _Observables(_Problem):
    def __init__(self, data, mesh, sigma):
        self.names = sorted(data)
        self.values = jnp.asarray([data[n][0] for n in self.names])
        self.scales = jnp.asarray([data[n][1] for n in self.names])
        self.mesh, self.sigma = mesh, sigma

    def residuals(self, x, pose, corr):
        obs = observable_values(x, self.mesh, self.sigma)
        return (jnp.stack([obs[n] for n in self.names]) - self.values) / self.scales


def _turned(xp, c, s, p, pose):
    """Points p (M, 3) turned about z (cosine c, sine s) and shifted by
    (pose[1], pose[2]) in x and y, with the array module xp (jnp or np)."""
    return xp.stack([c * p[:, 0] - s * p[:, 1] + pose[1], s * p[:, 0] + c * p[:, 1] + pose[2],
                     p[:, 2]], axis=1)


class _Cloud(_Problem):
    """Point-to-plane distances of the measured points, moved by a pose
    (rotation phi about z, translation tx, ty), to the model's triangles."""

    n_pose = 3

    def __init__(self, cloud, mesh):
        self.cloud = jnp.asarray(cloud)
        self.measured = np.asarray(cloud)
        self.faces = np.asarray(mesh.faces)
        self.scale = 1.0 / np.sqrt(len(cloud))

    def moved(self, pose):
        return _turned(jnp, jnp.cos(pose[0]), jnp.sin(pose[0]), self.cloud, pose)

    def residuals(self, x, pose, corr):
        tri = x[jnp.asarray(self.faces)[corr]]
        normal = jnp.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        normal = normal / jnp.sqrt(jnp.sum(normal ** 2, axis=1, keepdims=True) + 1e-300)
        return jnp.sum(normal * (self.moved(pose) - jnp.mean(tri, axis=1)), axis=1) * self.scale

    def correspond(self, x, pose):
        """The nearest triangle of each moved point, by point-to-triangle
        distance. (Not the triangle with the nearest centre: near a
        triangle's edge it picks the neighbour, whose plane there is off by
        the chord sag, ~0.01 sigma on icosphere(5), ten times a 1e-3 noise.)"""
        return measurement.nearest_triangle(np.asarray(x), self.faces, self.moved_now(pose))

    def moved_now(self, pose):
        """:meth:`moved` in NumPy, the same numbers (JAX's cosine and sine, the
        same products and sums): run op by op, the JAX version costs ~7 ms
        of dispatch per call, and the correspondences are renewed hundreds
        of times a fit."""
        pose = jnp.asarray(pose)
        return _turned(np, float(jnp.cos(pose[0])), float(jnp.sin(pose[0])), self.measured,
                       np.asarray(pose, dtype=np.float64))

    def pose_candidates(self, x):
        """72 angles about z, each with the x/y centroids matched."""
        centre = np.asarray(jnp.mean(x[self.faces], axis=1))[:, :2].mean(axis=0)
        cloud = np.asarray(self.cloud)[:, :2]
        out = []
        for phi in np.linspace(0, 2 * np.pi, 72, endpoint=False):
            c, s = np.cos(phi), np.sin(phi)
            t = centre - (cloud @ np.array([[c, s], [-s, c]])).mean(axis=0)
            out.append(np.array([phi, t[0], t[1]]))
        return out


class _HeightMap(_Cloud):
    """Vertical residuals of a height map's pixels
    (:mod:`~adhesive_shell.measurement`): the height of the topmost model
    triangle over each moved pixel minus the pixel's height; a pixel beyond
    the model's outline gets its point-to-plane distance to the nearest
    triangle. The pose and its start are the point cloud's, the pixels being
    the cloud."""

    def __init__(self, data, mesh):
        super().__init__(data.points, mesh)

    def residuals(self, x, pose, corr):
        face, over = corr
        tri = x[jnp.asarray(self.faces)[face]]
        p = self.moved(pose)
        a = tri[:, 0]
        ab, ac, ap = tri[:, 1] - a, tri[:, 2] - a, p - a
        d = jnp.where(over, ab[:, 0] * ac[:, 1] - ac[:, 0] * ab[:, 1], 1.0)
        l1 = (ap[:, 0] * ac[:, 1] - ap[:, 1] * ac[:, 0]) / d
        l2 = (ap[:, 1] * ab[:, 0] - ap[:, 0] * ab[:, 1]) / d
        vertical = a[:, 2] + l1 * ab[:, 2] + l2 * ac[:, 2] - p[:, 2]
        return jnp.where(over, vertical * self.scale, super().residuals(x, pose, face))

    def correspond(self, x, pose):
        """The topmost triangle over each moved pixel, else (beyond the
        outline) the nearest triangle, found for those pixels alone."""
        x, moved = np.asarray(x), self.moved_now(pose)
        top, _ = measurement.top_surface(x, self.faces, *moved[:, :2].T)
        over = top >= 0
        if not over.all():
            top[~over] = measurement.nearest_triangle(x, self.faces, moved[~over])
        return top, over


class _Silhouette(_Problem):
    """Signed distances of the outline points, shifted by t, to the model's
    nearest contour edge (a segment) seen at the angle phi, projected to the
    image plane (:mod:`~adhesive_shell.measurement`). Pose (phi, t)."""

    n_pose = 2

    def __init__(self, data, mesh):
        self.points = jnp.asarray(data.points)
        self.measured = np.asarray(data.points)
        self.edges, self.edge_faces = measurement.edges(mesh.faces)
        self.faces = np.asarray(mesh.faces)
        self.scale = 1.0 / np.sqrt(len(data.points))

    def residuals(self, x, pose, corr):
        u = x[:, 0] * jnp.cos(pose[0]) + x[:, 1] * jnp.sin(pose[0])
        q = jnp.stack([u, x[:, 2]], axis=1)
        e = jnp.asarray(self.edges)[corr]
        a, b = q[e[:, 0]], q[e[:, 1]]
        ab = b - a
        p = self.points + jnp.stack([pose[1], jnp.zeros_like(pose[1])])
        # Point-to-segment, not point-to-line: a triangulated outline zig-zags,
        # and the line of an edge across the outline passes near points that
        # are far from the outline.
        t = jnp.clip(jnp.sum((p - a) * ab, axis=1) / (jnp.sum(ab ** 2, axis=1) + 1e-300),
                     0.0, 1.0)
        d = p - (a + t[:, None] * ab)
        # Signed by the side of the edge's line the point is on (outside the
        # outline or in), so that residuals of noise average to zero.
        side = jnp.sign(ab[:, 0] * (p[:, 1] - a[:, 1]) - ab[:, 1] * (p[:, 0] - a[:, 0]))
        return side * jnp.sqrt(jnp.sum(d ** 2, axis=1) + 1e-30) * self.scale

    def _outline(self, x, phi):
        return measurement.contour(np.asarray(x, dtype=np.float64), self.faces, self.edges,
                                   self.edge_faces, phi)

    def correspond(self, x, pose):
        contour, seg = self._outline(x, float(pose[0]))
        pts = np.asarray(self.points) + np.array([float(pose[1]), 0.0])
        return contour[measurement.nearest_segment(seg, pts)[0]]

    def pose_candidates(self, x):
        """72 viewing angles, each with the offset that centres the points' u
        range on the outline's."""
        pts = np.asarray(self.points)
        out = []
        for phi in np.linspace(0, 2 * np.pi, 72, endpoint=False):
            _, seg = self._outline(x, phi)
            t = float(seg[:, :, 0].min() + seg[:, :, 0].max()
                      - pts[:, 0].min() - pts[:, 0].max()) / 2
            out.append(np.array([phi, t]))
        return out


def _start_pose(problem, res, pose_jac, x, keep: int = 4, coarse: int = 2, fine: int = 20):
    """The pose a fit starts from, for shape x: from each of
    ``problem.pose_candidates(x)`` a few Gauss-Newton steps in the pose alone
    (``coarse``), then the ``keep`` lowest refined (``fine`` steps); the lowest
    loss wins. Several refined, not the best-scoring candidate alone: on a
    faceted, nearly axisymmetric shell the loss in the angle has a basin a
    few degrees wide at the measured pose (and its copies under the mesh's
    symmetry) and plateaus elsewhere (measured on a class (b) disc of
    icosphere(5): 1.0e-6 sigma^2 in the basin, the noise, against 5e-6 on
    the plateaus; a start 15 degrees off stays on a plateau)."""
    if not problem.n_pose:
        return np.zeros(0)
    x = jnp.asarray(x)
    tried = sorted((_best_pose(problem, res, pose_jac, x, p, coarse)[::-1]
                    for p in problem.pose_candidates(x)), key=lambda t: t[0])
    refined = [_best_pose(problem, res, pose_jac, x, p, fine) for _, p in tried[:keep]]
    return min(refined, key=lambda t: t[1])[0]


def _best_candidate(candidates, pose, problem, res):
    """Of relaxed candidates [(x, ok), ...] at one pose, the converged one
    that fits best: ``(x, corr, r, loss)``, or None if none converged."""
    best = None
    for x_try, ok_try in candidates:
        if ok_try:
            corr_try = problem.correspond(x_try, pose)
            r_try = np.asarray(res(x_try, jnp.asarray(pose), corr_try))
            if best is None or float(r_try @ r_try) < best[3]:
                best = (x_try, corr_try, r_try, float(r_try @ r_try))
    return best


#: The largest correlation of neighbouring residuals for which the model is
#: taken to fit the data at the level of their noise (with fewer than 278
#: measured points, 5/sqrt(M) instead: five spreads). For independent noise
#: the statistic is 0 with a spread of about 1/sqrt(M) (0.05 for 400
#: points); measured (400 points): 0.007 for a ring measured on the fit's own
#: mesh, 0.66-0.70 for a disc, a ring and a stiff sphere measured on
#: icosphere(7) and fitted on icosphere(5) (studies/fit_independent), 0.73 and
#: 0.89 for paper-mesh fits that ended on another minimum
#: (studies/fit_recovery; docs/guide/fitting.md).
MISFIT_CORRELATION = 0.3
#: RMS residual (sigma) below which the model is taken to fit the data
#: whatever their correlation: no measurement resolves a shell to a millionth
#: of sigma, and residuals that small (a noise-free synthetic shape fitted to
#: it, loss ~1e-18 sigma^2) are the relaxations' tolerance, smooth over the
#: surface, not a misfit of the model.
MISFIT_FLOOR = 1e-6


def misfit_correlation(points, r) -> float:
    """sum_i r_i r_nn(i) / sum_i r_i^2, nn(i) the measured point nearest to
    point i (points (M, d), residuals r (M,)): the lag-one correlation of the
    residuals over the measured surface."""
    return _lag_one(_nearest_other(np.asarray(points, dtype=np.float64)), r)


def _nearest_other(points):
    """(M,) index of each point's nearest other point."""
    nn = np.empty(len(points), dtype=int)
    for s in range(0, len(points), 1024):  # (block, M) distances at a time
        d2 = np.sum((points[s:s + 1024, None] - points[None]) ** 2, axis=-1)
        d2[np.arange(len(d2)), np.arange(s, s + len(d2))] = np.inf
        nn[s:s + 1024] = np.argmin(d2, axis=1)
    return nn


def _lag_one(nn, r):
    r = np.asarray(r, dtype=np.float64)
    total = float(r @ r)
    return float(r @ r[nn]) / total if total > 0 else 0.0


def _run_fits(problem, run):
    """:func:`_model_fits` of a run's residuals, computed once per run (the
    race, the hops and the result all ask)."""
    if "model_fits" not in run:
        run["model_fits"] = _model_fits(problem, run["r"])
    return run["model_fits"]


def _model_fits(problem, r):
    """(misfit_correlation, whether the model fits the data to their noise,
    the limit used) for residuals r of a measured shape."""
    if getattr(problem, "_neighbours", None) is None:  # the measured points' own, once
        problem._neighbours = _nearest_other(np.asarray(problem.measured, dtype=np.float64))
    r = np.asarray(r, dtype=np.float64)   # over sqrt(M): r @ r is the mean square
    rho = _lag_one(problem._neighbours, r)
    limit = max(MISFIT_CORRELATION, 5.0 / np.sqrt(len(problem.measured)))
    return rho, bool(rho <= limit or float(r @ r) < MISFIT_FLOOR ** 2), limit


def _fit_start(q0, problem, res, pose_jac, relax_at, jacobian, max_iterations, rtol, x0=None,
               start=None):
    """One start of the fit: relax at q0 = (log C_s, log C_b), add the initial
    pose, then Levenberg-Marquardt in q = (log C_s, log C_b, *pose)
    (:func:`~adhesive_shell.optim.levenberg_marquardt`, :func:`_run_lm`);
    ``res`` is the jitted ``problem.residuals``, ``jacobian(q, x, corr)`` the
    Jacobian or None. ``x0``: a shape already relaxed at q0, which then holds
    the pose too (the start of a hop, :func:`_hop`). ``start``: the (C_s,
    C_b) that q0 is the log of, relaxed at as given. Returns a dict."""
    q = np.asarray(q0, float)
    x, ok = (x0, True) if x0 is not None else relax_at(q[:2], None, None, constants=start)[0]
    if not ok:
        return dict(q=q, x=x, loss=np.inf, history=[], converged=False, n_res=0,
                    status=int(Status.SUBSOLVE_FAILED), iterations=0,
                    message="the relaxation at the start did not converge")
    if problem.n_pose and q.size == 2:
        q = np.concatenate([q, _start_pose(problem, res, pose_jac, x)])
    x, corr, r, _ = _best_candidate([(x, ok)], q[2:], problem, res)
    # A start relaxed here from the seeded start is that start's state at q0
    # (SEEDED_MOVE); a given shape (a hop's, the profile's) is not.
    run = dict(q=q, x=x, corr=corr, r=np.asarray(r), lam=LM_DAMPING, history=[],
               iterations=0, posed_at=q[:2].copy(),
               seeded_at=None if x0 is not None else q[:2].copy())
    return _run_lm(run, problem, res, relax_at, jacobian, max_iterations, rtol, pose_jac)


#: A start (and each point of the profile) has converged once a Gauss-Newton
#: step would move each constant by under this fraction of its standard
#: error (``levenberg_marquardt(std_tol=)``), besides the loss and the step
#: no longer changing (``rtol``): the constants are then as well placed as
#: the data can tell, and further iterations move mostly the pose. Measured
#: on a disc (150, 9) of the paper's mesh (``python benchmarks/fit_time.py``):
#: the start at (150, 9) ran 10 iterations without it, the constants within
#: 0.014 of a standard error of their end after the first.
STD_TOL = 0.01


def _residual_variance(problem):
    """s^2 for STD_TOL: 1 for observables (residuals in units of their
    uncertainties), else None (the estimate loss / (m - p))."""
    return 1.0 if problem.measured is None else None


#: A trial step skips the relaxation from the seeded start where the
#: accepted state is that start's own state at constants within this of the
#: trial's (in log C, each: ``seeded_at``, set where the seeded relaxation
#: won or reached the same shape, :data:`SEEDED_SAME`): nearby, the seeded
#: start reaches that same state, which the warm relaxation follows. Further
#: away (a buckling threshold may lie between), the seeded relaxation is
#: tried again. Measured (a scratch trace of the start from (100, 1.1) of
#: ``studies/fit_recovery/run.py --default-starts``' 6-ridge polygon
#: (350, 2) seen as a cloud): after the seeded relaxation won the first step,
#: the two candidates of each of the next 29 trial steps were the same
#: shape to 5e-6 sigma, over constants from (205, 3.07) to (346, 2.06); the
#: seeded relaxations, 0.93 s each against 0.21 s for the warm one, were 29 s
#: of the start's 53 s (one worker, the profile included); with this rule, 11
#: seeded relaxations instead of 31, and 40 s, to the same minimum.
SEEDED_MOVE = float(np.log(1.25))
#: Two relaxed candidates are the same state where no bead differs by more
#: than this (sigma): the relaxation's own spread is ~1e-6 there, another
#: state differs by ~0.1.
SEEDED_SAME = 1e-3


#: Levenberg-Marquardt's initial damping in a fit: its own default.
LM_DAMPING = inspect.signature(levenberg_marquardt).parameters["lam0"].default


#: A run that converges searches its pose again (:func:`_start_pose`, at its
#: final shape) and, where that finds a pose that fits better by more than
#: one unit of chi^2 (s^2), goes on from there; at most this many times.
#: Measured on a disc (150, 9) of the paper's mesh (benchmarks/fit_time.py's
#: cloud): the start from (1000, 1000), whose first pose was chosen on a
#: nearly spherical shape, converged at loss 1.80e-6 on the disc at a pose
#: 75 degrees off; at the pose searched again on its final shape, 1.04e-6.
POSE_SEARCHES = 2
#: ... unless its constants have moved by under this (in log C, each) since
#: its pose was last searched: its shape is then nearly the one the pose was
#: chosen for (a start at the target's constants, a run that went on from a
#: pose searched again).
POSE_SEARCH_MOVE = float(np.log(1.1))


def _run_lm(run, problem, res, relax_at, jacobian, max_iterations, rtol, pose_jac=None):
    """Levenberg-Marquardt from a run's state (q, x, corr, r, lam: a start's,
    or a run stopped at an iteration limit) for at most ``max_iterations``
    more iterations. The state is all the iteration carries, so a run
    continued from where it stopped is the uninterrupted run (the race of
    :func:`fit`). Returns the run's dict, its history and iterations
    accumulated.

    Each trial step relaxes from the accepted shape and, while the model at
    the accepted state misses a measured shape (:func:`model_fits`), also
    from the seeded fresh start (module docstring): once the accepted state
    fits the data to their noise, no other minimum can fit them better than
    the noise, so the fresh relaxation, the dearest of the two, is skipped.

    ``pose_jac`` (a measured shape with a pose): once the run converges, its
    pose is searched again at its final shape (:data:`POSE_SEARCHES`)."""

    def fits(r):
        """:func:`_model_fits` of r, None for observables."""
        return None if problem.measured is None else _model_fits(problem, r)

    def residuals(y, args):
        """The best fitting candidate at q, warm-started from the accepted
        shape: ``((r, (x, corr, fits, seeded_at)) or None, failed
        relaxations)``; seeded_at: the constants where the accepted state was
        the seeded start's own (:data:`SEEDED_MOVE`), or None."""
        q, (x_prev, _, fitted, seeded_at) = y
        near = (seeded_at is not None
                and float(np.max(np.abs(q[:2] - seeded_at))) < SEEDED_MOVE)
        candidates = relax_at(q[:2], x_prev, q[2:],
                              fresh=not (fitted and fitted[1]) and not near)
        best = _best_candidate(candidates, q[2:], problem, res)
        failed = sum(not ok_try for _, ok_try in candidates)
        if best is None:
            return None, failed
        if len(candidates) == 2:  # the warm one and the seeded one
            (x_warm, ok_warm), (x_seeded, ok_seeded) = candidates
            same = ok_warm and float(jnp.max(jnp.abs(x_warm - x_seeded))) < SEEDED_SAME
            seeded_at = q[:2].copy() if ok_seeded and (best[0] is x_seeded or same) else None
        return (best[2], (best[0], best[1], fits(best[2]), seeded_at)), failed

    def jacobian_at(y, args):
        q, (x, corr, *_) = y
        return jacobian(q, x, corr)

    start_fits = run["model_fits"] if "model_fits" in run else fits(run["r"])
    out = levenberg_marquardt(residuals, jacobian_at, run["q"],
                              (run["x"], run["corr"], start_fits, run.get("seeded_at")),
                              run["r"], max_iterations=max_iterations, rtol=rtol,
                              max_step=1.0, n_bounded=2, step_tol=1e-5, lam0=run["lam"],
                              std_tol=STD_TOL, residual_variance=_residual_variance(problem))
    x, corr, model_fits, seeded_at = out.aux
    history = run["history"] + out.history[1:] if run["history"] else out.history
    out = dict(q=out.q, x=x, loss=out.loss, history=history, converged=out.converged,
               status=out.status, message=out.message, n_res=len(out.residuals), corr=corr,
               r=np.asarray(out.residuals), lam=out.lam,
               iterations=run["iterations"] + out.iterations,
               clipped=run.get("clipped", []) + out.clipped, J=out.jacobian,
               seeded_at=seeded_at)
    if model_fits is not None:
        out["model_fits"] = model_fits  # of r: what _run_fits would compute
    out["pose_searches"] = run.get("pose_searches", 0)
    out["posed_at"] = run.get("posed_at")
    moved = (np.inf if out["posed_at"] is None
             else float(np.max(np.abs(out["q"][:2] - out["posed_at"]))))
    if (out["converged"] and problem.n_pose and pose_jac is not None
            and out["pose_searches"] < POSE_SEARCHES and moved > POSE_SEARCH_MOVE):
        # The pose a start began with was chosen for its first shape; a shape
        # that has changed since (a sphere become a disc) may fit the data
        # better at a pose in another basin of the angle, which the iteration,
        # local in the pose, cannot reach. Search the pose again at the end,
        # and go on from a better one.
        pose = _start_pose(problem, res, pose_jac, x)
        found = _best_candidate([(x, True)], pose, problem, res)
        r_end = out["r"]
        s2 = float(r_end @ r_end) / max(len(r_end) - len(out["q"]), 1)
        if found is not None and found[3] < float(r_end @ r_end) - s2:
            again = dict(out, q=np.concatenate([out["q"][:2], pose]), corr=found[1],
                         r=np.asarray(found[2]), lam=LM_DAMPING,
                         pose_searches=out["pose_searches"] + 1, posed_at=out["q"][:2].copy())
            again.pop("model_fits", None)
            used = out["iterations"] - run["iterations"]
            return _run_lm(again, problem, res, relax_at, jacobian,
                           max(max_iterations - used, 1), rtol, pose_jac)
    return out


#: Stiffness of the tether that pulls the model shell onto the measured
#: points in a hop (:func:`_tethered`), eps/sigma^2 per point: stiff enough
#: that the tethered shell takes the measured shape, soft enough for L-BFGS
#: (chosen by trial on the paper's ring and polygon; studies/fit_hop
#: releases shapes tethered with it).
TETHER_STIFFNESS = 1e4
#: Correspondences renewed this many times while tethering.
TETHER_ROUNDS = 4
#: max |grad| of the tethered minimisation, eps/sigma (a start for the
#: relaxations that follow, which converge to the fit's own tol).
TETHER_TOL = 1e-6
#: Iterations of each tethered minimisation at most.
TETHER_ITERATIONS = 5000
#: A hop relaxes the tethered shell at the fit's constants times each
#: combination of these factors.
HOP_FACTORS = (1 / 1.2, 1.0, 1.2)
#: Hops at most per fit (default of ``fit(hops=)``), each only while the
#: model misses the data. One: in studies/fit_recovery a second hop never
#: found what the first had missed (the paper's (100, 1.1) polygon, a ring's
#: height map), and each costs one to three minutes there.
MAX_HOPS = 1
#: Fits started per hop at most (the best candidate of each shape class).
HOP_STARTS = 2


def _tethered(problem, x, pose, params, tether):
    """The model shell pulled onto the measured points: E(x) + k/2 sum_i d_i^2
    minimised from x (``tether``, jitted per fit), d_i the residuals of
    ``problem`` (distances in sigma), correspondences renewed
    TETHER_ROUNDS times. Returns the tethered shape, or None where it is not
    finite. The shape is only a start for the relaxations of a hop, so a
    minimisation that stopped at its iteration limit still serves (a height
    map's vertical residuals, steep over the outline's near-vertical
    triangles, condition the tethered problem badly: measured, max |grad|
    1.3 eps/sigma after 20000 iterations on the paper's ring)."""
    x = jnp.asarray(x)
    for _ in range(TETHER_ROUNDS):
        corr = problem.correspond(x, pose)
        out = tether(x.reshape(-1), params, corr, jnp.asarray(pose))
        if int(out.status) == int(Status.NONFINITE) or not bool(jnp.all(jnp.isfinite(out.x))):
            return None
        x = out.x.reshape(x.shape)
    return x


def _hop(best, problem, res, pose_jac, relax_at, params_at, tether, mesh):
    """Starts for a fit whose model misses the data (module docstring,
    "Buckled targets"): the best fit's shape tethered to the data, released
    at the best constants times HOP_FACTORS in each, each candidate's pose
    refined. Near a buckled target the loss of the right state is the lowest
    only within a few percent of the true constants, so the candidates are
    not ranked by loss alone: the best of each shape class (class and ridge
    count, the best fit's own class included: a ring next to another ring)
    is a start. Returns up to HOP_STARTS ``(q, x, loss)``, q = (log C,
    *pose), lowest loss first."""
    q = np.asarray(best["q"], float)
    pose = q[2:]
    x_data = _tethered(problem, best["x"], pose, params_at(q[:2]), tether)
    if x_data is None:
        return []
    found = {}
    for fs in HOP_FACTORS:
        for fb in HOP_FACTORS:
            theta = q[:2] + np.log([fs, fb])
            x, ok = relax_at(theta, x_data, pose, fresh=False, release=True)[0]
            if not ok:
                continue
            p, loss = _best_pose(problem, res, pose_jac, x, pose, 20)
            cls = classify(np.asarray(x), mesh)[:2]
            if cls in found and found[cls][2] <= loss:
                continue
            found[cls] = (np.concatenate([theta, p]), x, loss)
    return sorted(found.values(), key=lambda t: t[2])[:HOP_STARTS]


#: Confidence level of the profile intervals, and its Delta chi^2 for one
#: parameter (the 95% point of chi^2 with one degree of freedom).
PROFILE_LEVEL = 0.95
PROFILE_DCHI2 = 3.841458820694124
#: The profile scans each constant at most this factor away from the fit on
#: either side; a side where the loss has not risen by the threshold there is
#: open (one-sided bound).
PROFILE_RANGE = 100.0
#: A constant is identified when its 95% profile interval is bounded and lies
#: within this factor of the fitted value on both sides (a constant known only
#: to within a factor of 2 or worse is reported as not determined, with its
#: interval).
PROFILE_IDENTIFIED = 2.0
#: Gauss-Newton and profile agree when each side of the profile interval is
#: within this factor of the Gauss-Newton half-width (1.96 std in log C).
PROFILE_AGREEMENT = 2.0
#: A profile step where the loss rises by more than this factor times the
#: larger of the threshold and the rise the Gauss-Newton curvature predicts
#: there has jumped (the refit may have followed another state); it is
#: halved, at most PROFILE_BISECTIONS times (:func:`_profile_side`). Where
#: the loss is quadratic, as the Gauss-Newton curvature says, no step jumps
#: (the rise at a doubled step is under 4 times the one before it).
#: Measured (a scratch run of ``studies/fit_recovery/run.py
#: --default-starts``' 6-ridge polygon (350, 2) seen from above, fitted at
#: (323.5, 2.26)): the first step of C_b down, to 1.944, rose 75 times the
#: threshold and bounded C_b at 2.22, while the fit from the truth itself
#: ends at (332.9, 2.18) and its loss at (350, 2), 4.31e-6, is within the
#: threshold (6.0e-8) of the fit's 4.29e-6.
PROFILE_JUMP = 4.0
PROFILE_BISECTIONS = 3
#: Where a profile scan meets a point whose loss is below the fit's by more
#: than the profile's threshold, the fit was no minimum: it goes on from
#: that point (Levenberg-Marquardt, as a start; ``starts[i]["profile"]``
#: True) and the profile is computed again, at most this many times.
#: Measured (a scratch run of ``studies/fit_recovery/run.py
#: --default-starts``' 6-ridge polygon (350, 2) seen from above): every
#: start stopped at its iteration limit, the best at (204.8, 2.80), loss
#: 4.85e-6, and the profile of C_s met 4.29e-6 at (323.5, 2.26), with the
#: threshold 6.8e-8; the fit reported (204.8, 2.80) and intervals that
#: excluded the truth.
PROFILE_RESTARTS = 2


def _refit(q, k, aux, problem, res, relax_at, jacobian, max_iterations, rtol):
    """The loss minimised over every parameter but q[k] (log C_k, held),
    warm-started from ``aux`` = (shape, correspondences) at nearby constants:
    one point of a profile. Returns (q, aux, loss) or None where a
    relaxation or Hessian solve failed."""
    free = np.array([i for i in range(len(q)) if i != k])
    held = np.asarray(q, float)

    def full(qr):
        out = held.copy()
        out[free] = qr
        return out

    def evaluate(q_try, x_prev):
        best = _best_candidate(relax_at(q_try[:2], x_prev, q_try[2:], fresh=False),
                               q_try[2:], problem, res)
        return None if best is None else (best[2], (best[0], best[1]))

    def residuals(y, args):
        qr, (x_prev, _) = y
        out = evaluate(full(qr), x_prev)
        return out, int(out is None)

    def jacobian_at(y, args):
        qr, (x, corr) = y
        return jacobian(full(qr), x, corr, skip=k)

    first = evaluate(held, aux[0])
    if first is None:
        return None
    r, aux = first
    out = levenberg_marquardt(residuals, jacobian_at, held[free], aux, r,
                              max_iterations=max_iterations, rtol=rtol, max_step=1.0,
                              n_bounded=1, step_tol=1e-5, std_tol=STD_TOL,
                              residual_variance=_residual_variance(problem))
    if out.status == int(Status.SUBSOLVE_FAILED) and not out.history[1:]:
        return None
    return full(out.q), out.aux, out.loss


def _profile_side(k, sign, best, problem, res, relax_at, jacobian, threshold, step0,
                  max_iterations, rtol, gn=np.inf):
    """Walk log C_k away from the fit in direction ``sign`` (steps step0,
    2 step0, 4 step0, ... up to log PROFILE_RANGE), re-fitting the rest at
    each, warm-started from the point before; return (distance in log C_k
    where the loss has risen by ``threshold``, or inf; the (log C_k, loss)
    points; the lowest point met, (loss, q, shape), or None where none is
    below the fit's loss; the C_k at which
    a refit failed (a relaxation or Hessian solve: the state followed is no
    minimum there), which leaves that side open, else None).

    A step where the loss rises by more than PROFILE_JUMP times the larger
    of the threshold and the rise the Gauss-Newton half-width ``gn`` (1.96
    std in log C_k) predicts there is halved, from the point before, up to
    PROFILE_BISECTIONS times: a refit that far off may have followed
    another state (a buckled shell's states lie close together). Where the
    last step still jumps, the bound is put at its end."""
    q0, loss0 = np.asarray(best["q"], float), float(best["loss"])
    aux = (best["x"], best["corr"])
    points, lowest = [], None
    t_prev, d_prev = 0.0, 0.0
    t, limit = step0, float(np.log(PROFILE_RANGE))
    far, bisections = None, 0  # far: (t, rise) of a step that jumped

    def jumped(t, rise):
        predicted = threshold * (t / gn) ** 2 if np.isfinite(gn) and gn > 0 else 0.0
        return rise > PROFILE_JUMP * max(predicted, threshold)

    def crossing(t0, d0, t1, d1):
        # Linear in sqrt(rise) between the two points, exact where the loss
        # is quadratic in log C_k; at the far one where the loss jumped there.
        if jumped(t1, d1):
            return t1
        a, b = np.sqrt(d0), np.sqrt(d1)
        return t0 + (t1 - t0) * (np.sqrt(threshold) - a) / (b - a)

    while t_prev < limit:
        t = min(t, limit)
        q = q0.copy()
        q[k] = q0[k] + sign * t
        out = _refit(q, k, aux, problem, res, relax_at, jacobian, max_iterations, rtol)
        if out is None:
            return np.inf, points, lowest, float(np.exp(q[k]))
        q, aux_t, loss = out
        points.append((float(q[k]), float(loss)))
        if loss < (loss0 if lowest is None else lowest[0]):
            lowest = (float(loss), q, aux_t[0])
        rise = max(loss - loss0, 0.0)
        if rise >= threshold:
            if jumped(t, rise) and bisections < PROFILE_BISECTIONS:
                bisections += 1
                far = (t, rise)
                t = 0.5 * (t_prev + t)
                continue
            return crossing(t_prev, d_prev, t, rise), points, lowest, None
        t_prev, d_prev, aux = t, rise, aux_t
        if far is not None:  # inside a bracket: halve it again, or close it
            if bisections < PROFILE_BISECTIONS:
                bisections += 1
                t = 0.5 * (t + far[0])
                continue
            return crossing(t_prev, d_prev, *far), points, lowest, None
        t = 2.0 * t
    return np.inf, points, lowest, None


def _agrees_with_profile(sides, gn) -> bool:
    """Whether a Gauss-Newton half-width ``gn`` (1.96 std, in log C) agrees
    with both ``sides`` of a profile interval (their distances from the fit,
    in log C) to within PROFILE_AGREEMENT."""
    return bool(np.isfinite(gn)) and all(
        1.0 / PROFILE_AGREEMENT <= side / gn <= PROFILE_AGREEMENT for side in sides)


def _profile(best, runs, problem, res, relax_at, jacobian, threshold, std_log, max_iterations,
             rtol, run_sides=None):
    """Profile intervals of both constants (module docstring, "Honest
    uncertainty"). Returns (intervals, identified, agree, record, lower):
    ``lower`` the lowest point the scans met, as :func:`_profile_side`
    gives it, where its loss is below the fit's by more than ``threshold``
    (the fit is then no minimum: :data:`PROFILE_RESTARTS`), else None.

    ``run_sides(sides)``, given [(k, sign, step0, gn), ...], returns
    :func:`_profile_side`'s result for each; default here, one after the
    other (``fit`` with workers hands the four sides to its workers)."""
    q0 = np.asarray(best["q"], float)
    gns = [1.96 * std_log[k] if np.isfinite(std_log[k]) else np.inf for k in (0, 1)]
    todo = [(k, sign, float(np.clip(gns[k] if np.isfinite(gns[k]) else 0.05, 0.01, 0.5)),
             gns[k]) for k in (0, 1) for sign in (-1.0, 1.0)]
    if run_sides is None:
        done = [_profile_side(k, sign, best, problem, res, relax_at, jacobian, threshold,
                              step0, max_iterations, rtol, gn) for k, sign, step0, gn in todo]
    else:
        done = run_sides(todo)
    intervals, identified, agree, record = [], [], [], {}
    for k, name in enumerate(("C_s", "C_b")):
        gn = gns[k]
        sides, pts, bounded, failed = [], [], [], []
        for d, p, lowest, fail in done[2 * k:2 * k + 2]:
            sides.append(d)
            pts += p
            bounded.append(bool(np.isfinite(d)))
            failed.append(None if fail is None else float(fail))
        lo = float(np.exp(q0[k] - sides[0])) if bounded[0] else 0.0
        hi = float(np.exp(q0[k] + sides[1])) if bounded[1] else float("inf")
        ok = all(bounded) and max(sides) <= np.log(PROFILE_IDENTIFIED)
        # Another start that ended within the noise of the best loss, outside
        # the interval: the data do not tell the two apart.
        for o in runs:
            if o is best or not np.isfinite(o["loss"]) or o["loss"] > best["loss"] + threshold:
                continue
            c = float(np.exp(o["q"][k]))
            if not lo <= c <= hi:
                lo, hi, ok = min(lo, c), max(hi, c), False
        intervals.append((lo, hi))
        identified.append(ok)
        agree.append(ok and _agrees_with_profile(sides, gn))
        pts.append((float(q0[k]), float(best["loss"])))
        record[name] = sorted((float(np.exp(v)), loss) for v, loss in pts)
        record[f"{name}_bounded"] = {"low": bounded[0], "high": bounded[1]}
        record[f"{name}_failed"] = {"low": failed[0], "high": failed[1]}
    record["delta_loss"] = float(threshold)
    record["level"] = PROFILE_LEVEL
    met = [side[2] for side in done if side[2] is not None]
    lower = min(met, key=lambda m: m[0]) if met else None
    if lower is not None and not lower[0] < float(best["loss"]) - threshold:
        lower = None
    return intervals, identified, agree, record, lower


#: The preconditioner of a fit's warm relaxations, those from the previous
#: minimum to the one at the trial constants a few percent away (the
#: relaxations from the seeded start and a hop's releases are plain L-BFGS:
#: :func:`_setup`). Measured (``python benchmarks/fit_relaxations.py``): from
#: a disc, a ring and the state a disc fit's runaway start reaches, the
#: preconditioned run takes 0.36-0.44 of plain L-BFGS's time, to the same
#: minimum within 1e-8 sigma; at the 3-ridge polygon (100, 1.1), 0.96, the two
#: minima 1.2e-5 sigma apart.
WARM_PRECONDITION = "laplacian"
#: Fresh relaxations a fit keeps, by their constants, to answer the same
#: relaxation asked for again (``_setup``'s ``relax_at``); 19 kB each at N = 812.
MEMO_FRESH = 256


def _setup(kind, data, mesh, eps, sigma, scene, tol, seed, hops):
    """What every start, hop and profile point of one fit uses: the problem,
    the relaxations at given constants, the jitted residuals, the Jacobian
    and the tether (None without hops, or for observables). Module level, so
    that a worker process builds the same for its start (:func:`_race_task`)."""
    problem = {"observables": lambda: _Observables(data, mesh, sigma),
               "cloud": lambda: _Cloud(data, mesh), "height_map": lambda: _HeightMap(data, mesh),
               "silhouette": lambda: _Silhouette(data, mesh)}[kind]()

    def params_at(theta):
        return Params.create(float(np.exp(theta[0])), float(np.exp(theta[1])), eps, sigma)

    def relax_at(theta, x_prev, pose, fresh=True, release=False, constants=None):
        """Candidate minima at theta; the LM keeps the one that fits best. A
        buckled shell has several minima, and the one a fit starts on need not
        be the target's, so besides the continuation from the previous
        minimum (same branch), a relaxation from the seeded start.
        (Starting from the measured shape itself, the model's beads moved onto
        it, was tried and made the class (d) fits worse: the best-fitting
        candidate at the start led the fit onto another branch.)
        ``release``: x_prev is not a minimum but a shape to release (a hop's
        tethered shell), relaxed as the fresh start is. ``constants``: (C_s,
        C_b) to relax at instead of exp(theta), exactly (a start as given:
        exp(log(100)) is 100.00000000000004, and a fresh relaxation near a
        buckling shape can end on another minimum for that last digit)."""
        p = (params_at(theta) if constants is None
             else Params.create(float(constants[0]), float(constants[1]), eps, sigma))
        starts = [None] if x_prev is None else [x_prev, None] if fresh else [x_prev]
        key = np.array([float(p.C_s), float(p.C_b)]).tobytes()
        if memo["from"] is not x_prev or release:
            memo.update({"from": None if release else x_prev, "warm": {}})
        out = []
        for x0 in starts:
            # The same relaxation asked for again is answered from memory:
            # a Levenberg-Marquardt step clipped at the step limit in both
            # constants gives the same constants for every damping it tries
            # (only the pose differs), and a fresh relaxation depends on the
            # constants alone. Same inputs, same (deterministic) result.
            kept = (memo["fresh"] if x0 is None else memo["warm"] if not release else {})
            if key in kept:
                out.append(kept[key])
                continue
            # From the seeded start (and a release), plain L-BFGS, not the
            # preconditioned default: from the seeded start it reaches the
            # polygons (class d) where the preconditioned run reaches a ring,
            # and a fit to a polygon needs that candidate (tests/test_fit.py's
            # (150, 0.6); docs/guide/fitting.md). From the previous minimum,
            # a few percent away, preconditioned: WARM_PRECONDITION.
            warm = x0 is not None and not release
            x, ok = equilibrium(p, mesh, scene=scene, x0=x0, seed=seed, tol=tol,
                                precondition=WARM_PRECONDITION if warm else "none")
            out.append((x, bool(ok)))
            if x0 is None:
                if len(memo["fresh"]) >= MEMO_FRESH:
                    memo["fresh"].pop(next(iter(memo["fresh"])))
                memo["fresh"][key] = out[-1]
            elif not release:
                memo["warm"][key] = out[-1]
        return out

    # Relaxations kept: fresh ones by their constants (the oldest dropped
    # beyond MEMO_FRESH), warm ones by their constants while they start from
    # the same shape (the accepted state of one iteration).
    memo = {"fresh": {}, "warm": {}, "from": None}

    # Jitted once per fit (every start and iteration reuses them): run eagerly,
    # the JVP and the pose Jacobian compile op by op on their first call.
    res = jax.jit(problem.residuals)
    res_jvp = jax.jit(lambda y, t, pose, corr: jax.jvp(
        lambda z: problem.residuals(z, pose, corr), (y,), (t,))[1])
    pose_jac = jax.jit(jax.jacfwd(problem.residuals, argnums=1))

    def jacobian(q, x, corr, skip=None):
        """(m, len(q)) Jacobian in q, without column ``skip`` if given (a
        profile holds that constant: one Hessian solve fewer)."""
        ks = [k for k in (0, 1) if k != skip]
        tangents, solves = sensitivity(params_at(q[:2]), mesh, x,
                                       tuple(("C_s", "C_b")[k] for k in ks), scene=scene)
        if not all(bool(s.converged) for s in solves):
            return None
        pose = jnp.asarray(q[2:])
        cols = [np.asarray(res_jvp(x, t, pose, corr)) * np.exp(q[k])
                for k, t in zip(ks, tangents)]  # d/dlog C = C d/dC
        J = np.stack(cols, axis=1)
        if problem.n_pose:
            J = np.concatenate([J, np.asarray(pose_jac(x, pose, corr))], axis=1)
        return J

    tether = (_tether_minimiser(problem, mesh, scene, TETHER_STIFFNESS)
              if problem.measured is not None and hops else None)
    return types.SimpleNamespace(problem=problem, params_at=params_at, relax_at=relax_at,
                                 res=res, pose_jac=pose_jac, jacobian=jacobian, tether=tether)


def _tether_minimiser(problem, mesh, scene, stiffness):
    """The jitted minimisation of E(x) + k/2 sum_i d_i^2 for :func:`_tethered`:
    ``tether(flat, params, corr, pose) -> OptimiseResult``, k = ``stiffness``
    eps/sigma^2 per measured point, d_i the residuals of ``problem`` as
    distances; infeasible shapes (beads below the substrate) are refused as
    in a relaxation."""
    config = SolverConfig(tol=TETHER_TOL, max_iterations=TETHER_ITERATIONS)
    weight = 0.5 * stiffness / problem.scale ** 2  # residuals are d_i * scale

    def tethered_value_and_grad(flat, args):
        p, corr, pose = args

        def total(y):
            y = y.reshape(-1, 3)
            r = problem.residuals(y, pose, corr)
            return scene.energy(y, p, mesh) + weight * jnp.sum(r * r)

        v, g = jax.value_and_grad(total)(flat)
        ok = jnp.isfinite(v) & scene.feasible(flat.reshape(-1, 3), p, mesh)
        return jnp.where(ok, v, jnp.inf), g

    return jax.jit(lambda flat, p, corr, pose: minimise(
        tethered_value_and_grad, flat, (p, corr, pose), config=config))


#: A worker process's :func:`_setup` of the fit it is computing tasks of
#: (key, namespace): the tasks of one fit share its jitted functions instead
#: of compiling their own.
_WORKER_SETUP = None


def _target_digest(target) -> str:
    """A digest of a fit's target (any of :func:`fit`'s kinds), by content."""
    return hashlib.sha256(pickle.dumps(target)).hexdigest()


def _worker_setup(target, mesh, settings, ctx=None):
    """:func:`_setup` for a task of the fit of ``target``, built once per fit
    and process (``ctx``: this one, for the calling process's own tasks)."""
    global _WORKER_SETUP
    key = (_target_digest(target), mesh, settings)
    if ctx is not None:
        _WORKER_SETUP = (key, ctx)
    elif _WORKER_SETUP is None or _WORKER_SETUP[0] != key:
        kind, data = check_target(target)
        _WORKER_SETUP = (key, _setup(kind, data, mesh, *settings))
    return _WORKER_SETUP[1]


@contextlib.contextmanager
def _serving(target, mesh, settings, ctx):
    """Within the block, this process's tasks of the fit of ``target`` use
    ``ctx``, the fit's own :func:`_setup`; after it, nothing of the fit is
    kept."""
    global _WORKER_SETUP
    _worker_setup(target, mesh, settings, ctx)
    try:
        yield
    finally:
        _WORKER_SETUP = None


def _profile_task(target, mesh, settings, best, k, sign, threshold, step0, max_iterations,
                  rtol, gn):
    """One side of a fit's profile (:func:`_profile_side`) in a worker."""
    ctx = _worker_setup(target, mesh, settings)
    return _as_numpy(_profile_side(k, sign, best, ctx.problem, ctx.res, ctx.relax_at,
                                   ctx.jacobian, threshold, step0, max_iterations, rtol, gn))


def _as_numpy(out):
    return jax.tree_util.tree_map(lambda v: np.asarray(v) if isinstance(v, jax.Array) else v,
                                  out)


#: The race between a fit's starts (``fit(race=True)``, the default; module
#: docstring): the starts advance in rounds, to these Levenberg-Marquardt
#: iteration counts and then to the end; after each round, once a start has
#: converged on a state whose model fits the data (residuals uncorrelated,
#: :func:`model_fits`), the unfinished starts over RACE_FACTOR times its loss
#: stop, except those whose last step was clipped at the step limit (still
#: travelling across the plane: the creeping starts that later plunged in
#: the recorded histories were) while within RACE_TRAVEL_FACTOR times it.
#: Where no start has converged on a fit, all
#: go on. Measured (``python benchmarks/fit_time.py``): on a disc (150, 9) of
#: the paper's mesh the starts from (150, 2) and (100, 1.1) ran off to
#: (2914, 5.2) and (1602, 1e-7) without the race, 30 slow iterations each
#: that set the fit's time (243 s against 72 s with the race), before the
#: starts were relaxed at their constants exactly; now both reach the best
#: minimum there, and the race stops them after 2 and 4 iterations (31 s
#: against 26 s). Rounds every 5 iterations after the 10th, because the best
#: start may converge only there: on a 6-ridge polygon (350, 2) (fit_time's
#: cloud) the starts from (150, 2) and (100, 1.1) converged after 13 and 17
#: iterations, and the starts from (1000, 1000) and (150, 9), 36 times behind
#: on another state, ran on to 30 and 25 iterations; with these rounds they
#: stop after 15, and the fit takes 67 s against 110 s, the same fit
#: (``--targets '350,2;100,1.1;150,9' --baseline da29567``, section "Fit time
#: against commit da29567" of benchmarks/results/RESULTS.md).
RACE_ROUNDS = (2, 4, 7, 10, 15, 20, 25)
RACE_FACTOR = 10.0
#: A start whose last step was clipped at the step limit (still travelling)
#: is spared by the race only while its loss is within this factor of the
#: converged fit's. The reference has converged on a fit of the data to its
#: noise (its neighbouring residuals uncorrelated), so its loss is within a
#: small factor of the noise floor, and no state lies far below it: a start
#: 1000 times behind has to fall three decades only to come level. The
#: recorded starts that ended best from far behind were 70 times behind (the
#: side view of the module docstring, before any start had converged) and
#: 4700 times (the start from (1000, 1000) at (120, 5) after its first step,
#: ``benchmarks/results/fit_time.json``, when no start had converged: the
#: race stops nothing then). Measured (a scratch timeline of
#: ``studies/fit_recovery/run.py --default-starts``' 3-ridge polygon
#: (100, 1.1), two workers): the starts from (1000, 1000) and (150, 9),
#: 3e4 times behind the converged start from (100, 1.1) at the decision on
#: round 2, travelled on to (1.8, 71) and (1.7, 77), where each relaxation is
#: slow, and stopped only after 10 and 7 iterations, 47 s later.
RACE_TRAVEL_FACTOR = 1000.0
#: Levenberg-Marquardt iterations per task of a round computed ahead of the
#: decision on the round before (with several workers: :func:`_race`). A
#: round that the decision then stops is dropped, and a task already running
#: cannot be: so the work run ahead goes in pieces this long, and a stopped
#: start wastes at most one. Measured (a scratch timeline of
#: ``studies/fit_recovery/run.py --default-starts``' polygon (100, 1.1), two
#: workers): the start from (1000, 1000), stopped after 10 iterations, had
#: its last round of 20 iterations at (1.8, 71) computed ahead in one task;
#: the fit waited 81 s for it, of its 155 s.
RACE_PIECE = 1


def _converged_fit(problem, run):
    """Whether ``run`` converged on a state whose model fits the data: the
    race's reference, and what given starts must reach before ``fit`` falls
    back on the default starts."""
    return (run["status"] == int(Status.CONVERGED) and bool(np.isfinite(run["loss"]))
            and _run_fits(problem, run)[1])


def _race_factor(run):
    """How many times the converged fit's loss ``run`` may be behind and go
    on: RACE_TRAVEL_FACTOR while its last step was clipped at the step limit
    (still travelling), else RACE_FACTOR."""
    return RACE_TRAVEL_FACTOR if run.get("clipped", [])[-1:] == [True] else RACE_FACTOR


def _race_losers(runs, problem, max_iterations):
    """Indices of the runs that stop after a round of the race (loss over
    RACE_FACTOR times that of the best run that converged on a fit of the
    data, last step not clipped; clipped, over RACE_TRAVEL_FACTOR times), and
    of those that go on (stopped at the round's iteration limit, iterations
    left, not stopped by an earlier round), and that best loss (None where no
    run converged on a fit)."""
    unfinished = [k for k, o in enumerate(runs)
                  if o["status"] == int(Status.MAX_ITERATIONS) and o["iterations"] < max_iterations
                  and not o.get("retired")]
    done = [o for o in runs if _converged_fit(problem, o)]
    if not done:
        return [], unfinished, None
    best = min(done, key=lambda o: o["loss"])["loss"]
    lose = [k for k in unfinished if not runs[k]["loss"] <= _race_factor(runs[k]) * best]
    return lose, [k for k in unfinished if k not in lose], best


def _race_task(target, mesh, settings, run, start, limit, rtol):
    """One round of one start of :func:`fit` (in this process or a worker):
    the start's first (``run`` None: :func:`_fit_start` from ``start``, to
    ``limit`` iterations) or a later one (:func:`_run_lm` from ``run``, at
    most ``limit`` more), with the arrays as NumPy."""
    ctx = _worker_setup(target, mesh, settings)
    if run is None:
        return _as_numpy(_fit_start(np.log(start), ctx.problem, ctx.res, ctx.pose_jac,
                                    ctx.relax_at, ctx.jacobian, limit, rtol, start=start))
    return _as_numpy(_run_lm(run, ctx.problem, ctx.res, ctx.relax_at, ctx.jacobian, limit,
                             rtol, ctx.pose_jac))


def _race(starts, limits, problem, workers, report, max_iterations, task_args,
          task=_race_task):
    """The starts' runs, each in rounds to the iteration ``limits``, with
    :func:`_race_losers` deciding after each round which stop; returns each
    start's run (a stopped one as the round left it, ``retired`` True).

    A start's next round is handed to a free worker as soon as its round
    before has finished, even while the decision on that round still waits
    for slower starts (:func:`~adhesive_shell.parallel.run_dynamic`): if the
    decision then stops the start, the rounds computed beyond it are
    dropped. Each run depends on its own start alone and each decision on
    the runs as of its round, so the result is that of rounds run one after
    the other, whichever worker ran what when. A free worker takes a round
    that a decision has let go on before one it may not need (the run of
    lowest loss first among those), none for a start that the decision will
    stop whatever the slower starts report (it loses against a run already
    certain to count), and a round it may not need in pieces
    of :data:`RACE_PIECE` iterations, each a task, so that a decision that
    stops the start waits for at most one piece (a task once begun runs to
    its end); a run continued piece by piece is the uninterrupted run.
    ``task``: the function a worker runs, ``task(*task_args(run, start,
    limit))`` (:func:`_race_task`; a test's stand-in)."""
    n = len(starts)
    states = [[] for _ in range(n)]  # states[k][j]: start k's run after round j
    partial = [None] * n             # start k's run part way through its next round
    retired = [None] * n             # the round after which the race stopped start k
    decided = [0]                    # rounds whose decision is made
    busy, told = set(), set()

    def begun():
        return sum(bool(runs) for runs in states)

    def ended(o):
        return not (o["status"] == int(Status.MAX_ITERATIONS) and o["iterations"] < max_iterations)

    def as_of(k, j):
        """Start k's run as of round j (None while it is on its way there)."""
        if retired[k] is not None and retired[k] < j:
            return states[k][retired[k]]
        if len(states[k]) > j:
            return states[k][j]
        return states[k][-1] if states[k] and ended(states[k][-1]) else None

    def tell(k, j):
        """Report start k's round j, once it is certain to count."""
        if (k, j) in told:
            return
        told.add((k, j))
        o, (cs, cb) = states[k][j], starts[k]
        C = np.exp(o["q"][:2])
        report(begun(), n, f"start ({cs:g}, {cb:g}) {'went on ' if j else ''}-> "
                        f"({C[0]:.4g}, {C[1]:.4g}), loss {o['loss']:.3g}")

    def decide():
        while decided[0] < len(limits) - 1:
            j = decided[0]
            runs_j = [as_of(k, j) for k in range(n)]
            if any(o is None for o in runs_j):
                return
            losers, _, best_loss = _race_losers(runs_j, problem, max_iterations)
            for k in losers:
                retired[k] = j
                del states[k][j + 1:]
                partial[k] = None
                o = states[k][j]
                o["retired"] = True
                o["message"] = (f"stopped after {o['iterations']} iterations: its loss "
                                f"{o['loss']:.3g} is over {_race_factor(o):g} times that of a "
                                f"start that converged at {best_loss:.3g}, whose model fits the "
                                "data")
            decided[0] += 1
            for k in range(n):  # the rounds computed ahead that now count
                for i in range(1, len(states[k])):
                    if i <= decided[0] and retired[k] is None:
                        tell(k, i)

    def certain_loser(k, j):
        """Whether the decision on round j will stop start k whatever the
        slower starts report: k's run as of round j loses against a run that
        ended in a round whose decision is made (such a run counts in every
        later decision, and a decision's best loss only falls as more runs
        come in)."""
        final = [states[c][-1] for c in range(n) if c != k and states[c]
                 and ended(states[c][-1]) and len(states[c]) - 1 <= decided[0]]
        return 0 in _race_losers([states[k][j]] + final, problem, max_iterations)[0]

    def schedule():
        decide()
        options = []
        for k in range(n):
            if k in busy or retired[k] is not None:
                continue
            if not states[k]:
                options.append(((False, 0, float(k)), k, None, limits[0]))
                continue
            j, o = len(states[k]) - 1, states[k][-1]
            if j + 1 >= len(limits) or ended(o):
                continue
            needed = decided[0] > j
            if not needed and certain_loser(k, j):
                continue
            o = partial[k] or o
            left = limits[j + 1] - o["iterations"]
            # A round that may yet be dropped runs in pieces (RACE_PIECE).
            options.append(((not needed, j, float(k) if needed else float(o["loss"])), k, o,
                            left if needed else min(left, RACE_PIECE)))
        if not options:
            return None
        _, k, run, limit = min(options, key=lambda t: t[0])
        busy.add(k)
        if run is None and workers == 1:  # one start at a time: say which
            report(begun(), n, f"start ({starts[k][0]:g}, {starts[k][1]:g})")
        return (k, len(states[k]) - 1 if run is not None else -1), task_args(run, starts[k], limit)

    def done(key, out):
        k, j = key
        busy.discard(k)
        if retired[k] is not None and retired[k] <= j:
            return  # computed ahead of a decision that stopped the start
        out["start"] = (float(starts[k][0]), float(starts[k][1]))
        if j >= 0 and not ended(out) and out["iterations"] < limits[j + 1]:
            partial[k] = out  # a piece of round j + 1
            return
        partial[k] = None
        states[k].append(out)
        if j + 1 <= decided[0]:
            tell(k, j + 1)

    parallel.run_dynamic(task, schedule, workers, done)
    decide()
    return [states[k][retired[k]] if retired[k] is not None else states[k][-1]
            for k in range(n)]


def fit(target, mesh: Mesh | None = None, *, starts=None, eps: float = 1.0, sigma: float = 1.0,
        scene: Scene = PAPER_SCENE, tol: float = 1e-8, max_iterations: int = 30,
        rtol: float = 1e-6, seed: int = 0, progress=None, profile: bool = True,
        profile_iterations: int = 8, hops: int = MAX_HOPS,
        workers: int | None = 1, race: bool = True, fallback: bool = True) -> FitResult:
    """Fit (C_s, C_b) to a point cloud or to observables (module docstring).

    Args:
      target: (M, 3) points; a :class:`~adhesive_shell.measurement.HeightMap`
        or :class:`~adhesive_shell.measurement.Silhouette`; or a dict with any
        of "H_over_R", "Delta", "contact_radius" (value or (value,
        uncertainty)).
      mesh: the model shell; default ``icosphere(9, 0.75)``.
      starts: initial (C_s, C_b) pairs; default Figure 2's four points.
      eps, sigma: the adhesion constants, held fixed.
      scene: the energy terms (default the paper's).
      tol: max |grad E| of each relaxation, eps/sigma (tight: the Jacobian
        assumes a minimum).
      max_iterations: Levenberg-Marquardt iterations per start.
      rtol: stop when the loss falls by less than this fraction and the step
        in log C is below 1e-5.
      seed: of the fresh start each trial step also relaxes from.
      progress: ``True``/``False``/a callable ``progress(done, total, message)``;
        default: a bar on stderr, one step per start, when there are several
        starts (:mod:`adhesive_shell.progress`).
      profile: compute the profile intervals and identification flags
        (default; each profile point is a re-fit of the other constant and
        the pose, warm-started along the scan); ``False`` skips them (the
        intervals are then (0, inf), nothing identified, and the standard
        errors are the Gauss-Newton ones unchecked).
      profile_iterations: Levenberg-Marquardt iterations per profile point.
      hops: for a measured shape that the best start's model misses (its
        neighbouring residuals correlated, :data:`MISFIT_CORRELATION`), the
        searches from the model pulled onto the data at most (module
        docstring, "Buckled targets"); 0 for none.
      fallback: with ``starts`` given, where the best of their fits has not
        converged on a state whose model fits the measured shape, fit from
        the default starts not among them too, with the race between them,
        before any hop (module docstring, "Buckled targets"; their runs are
        in ``starts`` with ``fallback: True``); ``False``: the given starts
        (and their hops) alone.
      workers: processes the starts run in (default 1, in this process, as
        the package's other Python functions; None: every available core; at
        most one per start; :mod:`~adhesive_shell.parallel`), each start a
        task handed to whichever worker is free; the hops then run here,
        and the profile's four scans (each constant down and up) in the
        same workers. The result is the same as with one worker. More than
        one spawns processes, so a script needs the ``if __name__ ==
        "__main__":`` guard; each worker compiles its own programs (seconds),
        which pays where the starts take longer than that.
      race: with several starts, stop the starts that have fallen behind
        after the rounds of :data:`RACE_ROUNDS` iterations (over
        :data:`RACE_FACTOR` times the loss of a start that converged on a
        fit of a measured shape to its noise, and not still travelling at
        the step limit within :data:`RACE_TRAVEL_FACTOR` times that loss);
        their runs are in ``starts`` with ``retired:
        True``. The starts that go on are the uninterrupted runs, so the
        race changes nothing but which starts finish (module docstring,
        "The race"). ``False``: every start runs to its end.

    Returns:
      :class:`FitResult`. Units: C_s, C_b and their standard errors in eps;
      ``loss`` in sigma^2 for a point cloud (mean squared distance),
      dimensionless for observables.
    """
    kind, data = check_target(target)
    mesh = checks.instance(icosphere(9, 0.75) if mesh is None else mesh, Mesh, "mesh")
    checks.instance(scene, Scene, "scene")
    tol = checks.real(tol, "tol", minimum=0)
    max_iterations = checks.integer(max_iterations, "max_iterations", minimum=1)
    rtol = checks.real(rtol, "rtol", minimum=0)
    seed = checks.integer(seed, "seed", minimum=0)
    if not isinstance(profile, (bool, np.bool_)):
        raise ValueError(f"profile must be True or False, got profile={profile!r}")
    profile_iterations = checks.integer(profile_iterations, "profile_iterations", minimum=1)
    hops = checks.integer(hops, "hops", minimum=0)
    if not isinstance(race, (bool, np.bool_)):
        raise ValueError(f"race must be True or False, got race={race!r}")
    if not isinstance(fallback, (bool, np.bool_)):
        raise ValueError(f"fallback must be True or False, got fallback={fallback!r}")
    if workers is not None:
        workers = checks.integer(workers, "workers", minimum=1)
    defaults = [(p[1], p[2]) for p in FIGURE2_POINTS]
    extra = []  # the fallback starts
    if starts is None:
        starts = defaults
    else:
        starts = checks.real_array(starts, "starts", finite=False)
        if starts.ndim != 2 or starts.shape[1] != 2 or len(starts) == 0:
            raise ValueError("starts must be a non-empty sequence of (C_s, C_b) pairs, got "
                             f"shape {starts.shape}")
        starts = [tuple(float(v) for v in row) for row in starts]
        if fallback:
            extra = [d for d in defaults
                     if not any(np.allclose(d, t, rtol=1e-9, atol=0.0) for t in starts)]
    for cs, cb in starts:
        Params.create(cs, cb, eps, sigma)  # validates
    report = resolve_progress(progress, len(starts), "fit")
    ctx = _setup(kind, data, mesh, eps, sigma, scene, tol, seed, hops)
    problem, params_at, relax_at = ctx.problem, ctx.params_at, ctx.relax_at
    res, pose_jac, jacobian, tether = ctx.res, ctx.pose_jac, ctx.jacobian, ctx.tether

    workers = parallel.resolve_workers(workers, len(starts))
    settings = (eps, sigma, scene, tol, seed, 0)

    def limits_for(n):
        """The race's iteration limits for n starts (RACE_ROUNDS): each start
        runs in rounds to these; after each round _race_losers stops the starts
        fallen behind. Only a measured shape has a noise for a start to fit
        to: no race for observables."""
        rounds = ([k for k in RACE_ROUNDS if k < max_iterations]
                  if race and n > 1 and problem.measured is not None else [])
        return rounds + [max_iterations]

    def task_args(run, start, limit):
        return target, mesh, settings, run, start, limit, rtol

    # One set of spawned workers for the starts' rounds and the profile; this
    # process's own tasks use this fit's functions.
    with parallel.keep_workers(workers), _serving(target, mesh, settings, ctx):
        if workers > 1:
            report(0, len(starts), f"{len(starts)} starts, {workers} workers")
        runs = _race(starts, limits_for(len(starts)), problem, workers, report,
                     max_iterations, task_args)
        # Given starts that found no converged fit of a measured shape: the
        # default starts too, before any hop.
        best = min(runs, key=lambda o: o["loss"])
        if extra and problem.measured is not None and not _converged_fit(problem, best):
            C = np.exp(best["q"][:2])
            report(len(starts), len(starts), f"no converged fit of the data from the starts given "
                   f"(best at ({C[0]:.4g}, {C[1]:.4g}), loss {best['loss']:.3g}): the default "
                   f"starts too, {', '.join(f'({cs:g}, {cb:g})' for cs, cb in extra)}")
            more = _race(extra, limits_for(len(extra)), problem, workers, report,
                         max_iterations, task_args)
            for o in more:
                o["fallback"] = True
            runs += more
        # Buckled targets: while the best fit misses the data, hop from the model
        # pulled onto the data (_hop) and fit again from the best state found.
        for _ in range(hops if tether is not None else 0):
            best = min(runs, key=lambda o: o["loss"])
            if not np.isfinite(best["loss"]) or _run_fits(problem, best)[1]:
                break
            C = np.exp(best["q"][:2])
            report(len(starts), len(starts), f"the model misses the data at ({C[0]:.4g}, "
                   f"{C[1]:.4g}): a search from the shape pulled onto the data")
            found = _hop(best, problem, res, pose_jac, relax_at, params_at, tether, mesh)
            for q_h, x_h, _ in found:
                out = _fit_start(q_h, problem, res, pose_jac, relax_at, jacobian, max_iterations,
                                 rtol, x0=x_h)
                out["start"] = tuple(float(v) for v in np.exp(q_h[:2]))
                out["hop"] = True
                runs.append(out)
                C = np.exp(out["q"][:2])
                report(len(starts), len(starts), f"hop from ({out['start'][0]:.4g}, "
                       f"{out['start'][1]:.4g}) -> ({C[0]:.4g}, {C[1]:.4g}), loss "
                       f"{out['loss']:.3g}")
                if (np.isfinite(out["loss"]) and out["loss"] < best["loss"]
                        and _run_fits(problem, out)[1]):
                    break  # found a state the model fits: the other candidates need no fit
            if not found or min(o["loss"] for o in runs) >= best["loss"]:
                break
        for restart in range(PROFILE_RESTARTS + 1):
            best = min(runs, key=lambda o: o["loss"])
            C_s, C_b = (float(v) for v in np.exp(best["q"][:2]))
            std = (float("inf"), float("inf"))
            cov_log = None
            # Residual variance per degree of freedom: the noise level of a cloud.
            s2 = (best["loss"] / max(best["n_res"] - len(best["q"]), 1) if kind != "observables"
                  else 1.0)
            if np.isfinite(best["loss"]):
                J = best.get("J")  # the run's own where it ended at the point it evaluated it
                if J is None:
                    J = jacobian(best["q"], best["x"], best["corr"])  # at the optimum itself
                if J is not None:
                    cov_log = marginal_covariance(J, 2, s2)
                    if cov_log is not None:
                        std = (C_s * float(np.sqrt(cov_log[0, 0])),
                               C_b * float(np.sqrt(cov_log[1, 1])))
            message = best["message"]
            if not np.isfinite(std[0]):
                message += ("; C_s and C_b are not both determined by this target (J^T J "
                            "singular)")
            intervals = [(0.0, float("inf"))] * 2
            identified, record, lower = [False, False], None, None
            if profile and np.isfinite(best["loss"]):
                std_log = (np.sqrt(np.diag(cov_log)) if cov_log is not None
                           else np.array([np.inf, np.inf]))
                report(len(starts), len(starts), "profile of the loss")
                threshold = PROFILE_DCHI2 * s2
                if workers > 1:  # the four sides at once, in the fit's workers
                    lean = _as_numpy({k: best[k] for k in ("q", "x", "corr", "loss")})

                    def run_sides(todo):
                        done = [None] * len(todo)
                        parallel.run_chunks(
                            _profile_task, [(target, mesh, settings, lean, k, sign, threshold,
                                             step0, profile_iterations, rtol, gn)
                                            for k, sign, step0, gn in todo],
                            workers, done.__setitem__)
                        return done
                else:
                    run_sides = None
                intervals, identified, agree, record, lower = _profile(
                    best, runs, problem, res, relax_at, jacobian, threshold, std_log,
                    profile_iterations, rtol, run_sides)
                std = tuple(v if a_ else float("inf") for v, a_ in zip(std, agree))
                for name, ok, (lo, hi) in zip(("C_s", "C_b"), identified, intervals):
                    if not ok:
                        bound = (f"{name} > {lo:.3g}" if np.isinf(hi) and lo > 0 else
                                 f"{name} < {hi:.3g}" if lo == 0 and np.isfinite(hi) else
                                 f"{lo:.3g} <= {name} <= {hi:.3g}")
                        message += (f"; {name} is not determined by this target (95% profile: "
                                    f"{bound})")
                    for side, at in record[f"{name}_failed"].items():
                        if at is not None:
                            message += (f"; the profile of {name} stopped at {at:.3g}, where a "
                                        "relaxation or Hessian solve failed (the state followed "
                                        f"is no minimum there), so its {side} side is open")
            if lower is None or restart == PROFILE_RESTARTS:
                break
            # The profile met a clearly lower loss: the best run was no
            # minimum (PROFILE_RESTARTS). Go on from there, as from a hop's
            # shape (the profile's point holds its pose).
            loss_p, q_p, x_p = lower
            C = np.exp(q_p[:2])
            report(len(starts), len(starts), f"the profile met a lower loss, {loss_p:.3g}, "
                   f"at ({C[0]:.4g}, {C[1]:.4g}): the fit goes on from there")
            out = _fit_start(q_p, problem, res, pose_jac, relax_at, jacobian, max_iterations,
                             rtol, x0=x_p)
            out["start"] = (float(C[0]), float(C[1]))
            out["profile"] = True
            runs.append(out)
        minimum = lower is None
        if not minimum:
            C = np.exp(lower[1][:2])
            message += (f"; the profile met a lower loss, {lower[0]:.3g} at ({C[0]:.4g}, "
                        f"{C[1]:.4g}), after {PROFILE_RESTARTS} fits from such points: this "
                        "fit is no minimum of the loss")
    rho, fits = None, True
    if problem.measured is not None and np.isfinite(best["loss"]):
        rho, fits, limit = _run_fits(problem, best)
        if not fits:
            identified, std = [False, False], (float("inf"), float("inf"))
            message += (f"; the model misses the data by more than their noise (neighbouring "
                        f"residuals correlated, {rho:.2f} > {limit:.2f}: another "
                        "minimum, or a mesh coarser than the measured shape), so the intervals, "
                        "which count noise only, are too narrow and no constant is reported "
                        "identified")
    converged = bool(best["converged"]) and minimum
    if not converged and any(identified):
        # Intervals about a point that is no minimum of the loss are no
        # confidence intervals: nothing is reported identified.
        identified, std = [False, False], (float("inf"), float("inf"))
        message += ("; the fit has not converged, so its intervals are not confidence "
                    "intervals and no constant is reported identified")
    return FitResult(C_s=C_s, C_b=C_b, C_s_std=std[0], C_b_std=std[1], loss=best["loss"],
                     converged=converged, message=message,
                     status=int(best["status"]),
                     history=best["history"],
                     starts=[dict(start_C_s=o["start"][0], start_C_b=o["start"][1],
                                  C_s=float(np.exp(o["q"][0])), C_b=float(np.exp(o["q"][1])),
                                  loss=o["loss"], converged=bool(o["converged"]),
                                  status=int(o["status"]), message=o["message"],
                                  hop=bool(o.get("hop", False)),
                                  fallback=bool(o.get("fallback", False)),
                                  profile=bool(o.get("profile", False)),
                                  retired=bool(o.get("retired", False)),
                                  iterations=int(o.get("iterations", 0)),
                                  pose_searches=int(o.get("pose_searches", 0)),
                                  history=[float(v) for v in o["history"]],
                                  clipped=[bool(v) for v in o.get("clipped", [])])
                             for o in runs],
                     positions=np.asarray(best["x"]), cov_log=cov_log,
                     pose=np.asarray(best["q"][2:], dtype=float),
                     C_s_interval=tuple(intervals[0]), C_b_interval=tuple(intervals[1]),
                     C_s_identified=bool(identified[0]), C_b_identified=bool(identified[1]),
                     profile=record, misfit_correlation=rho, model_fits=bool(fits))


@dataclasses.dataclass
class PopulationFit:
    """:func:`fit_many`'s result: ``results``, one :class:`FitResult` per
    shape, in order; ``C_s``, ``C_b``: (S,) the fitted constants; ``used``:
    (S,) bool, the shapes that enter the population's statistics (the model
    fits the data and both standard errors are finite).

    Over the used shapes, per constant (eps units): ``*_mean``, the mean;
    ``*_spread``, the sample standard deviation between shapes (ddof 1);
    ``*_intrinsic``, the spread with the measurement error taken out,
    sqrt(max(spread^2 - mean(std^2), 0)) (0 where the shapes differ by no
    more than their error bars); None where fewer than two shapes are used
    (none, for the mean)."""

    results: list
    C_s: np.ndarray
    C_b: np.ndarray
    used: np.ndarray
    C_s_mean: float | None
    C_b_mean: float | None
    C_s_spread: float | None
    C_b_spread: float | None
    C_s_intrinsic: float | None
    C_b_intrinsic: float | None

    def as_dict(self) -> dict:
        out = {k: v for k, v in dataclasses.asdict(self).items() if k != "results"}
        out["results"] = [r.as_dict() for r in self.results]
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in out.items()}


def _fit_one(target, mesh, options):
    """One shape of :func:`fit_many` (module level: a worker process runs it)."""
    return fit(target, mesh, progress=False, **options)


#: Bumped whenever what :func:`fit_many` stores per shape or how a fit is
#: computed changes, so that a rerun recomputes rather than mixes.
FIT_FORMAT = 3  # 2: the STD_TOL stop and the race; 3: the fallback on the default starts


def _shape_key(target, mesh: Mesh, options: dict) -> str:
    """A digest of everything that determines one shape's fit."""
    from .archive import settings_key

    return settings_key(format=FIT_FORMAT, target=_target_digest(target), mesh=mesh.digest,
                        options=sorted((k, repr(v)) for k, v in options.items()))


def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.bool_, np.integer, np.floating)):
        return value.item()
    raise TypeError(f"cannot store {type(value).__name__} in a fit record")


def _save_fit(path, key: str, result: FitResult) -> None:
    """One shape's result, atomically (JSON keeps inf and NaN as written)."""
    from .archive import write_npz_atomic

    write_npz_atomic(path, key=np.asarray(key),
                     record=np.asarray(json.dumps(result.as_dict(), default=_json_default)),
                     positions=np.asarray(result.positions, dtype=float))


def _load_fit(path, key: str) -> FitResult | None:
    """The stored result at ``path`` if it was computed for ``key``, else None
    (a missing, foreign or unreadable file is recomputed)."""
    try:
        with np.load(path, allow_pickle=False) as f:
            if str(f["key"]) != key:
                return None
            return FitResult.from_dict(json.loads(str(f["record"])), f["positions"])
    except (OSError, EOFError, KeyError, ValueError, TypeError, zipfile.BadZipFile):
        return None


def fit_many(targets, mesh: Mesh | None = None, *, workers=1, progress=None, out_dir=None,
             **options) -> PopulationFit:
    """Fit each of several measured shapes (a population of capsules) and the
    population's spread.

    Args:
      targets: a sequence of targets, each as :func:`fit` takes (point
        clouds, height maps, silhouettes, observables; kinds may be mixed).
      mesh: the model shell for all; default ``icosphere(9, 0.75)``.
      workers: processes (default 1, in this process, as the package's other
        Python functions; None: every available core; at most one per shape;
        :mod:`~adhesive_shell.parallel`); each shape is one task, handed to
        whichever worker is free. More than one spawns processes, so a script
        needs the ``if __name__ == "__main__":`` guard.
      progress: ``True``/``False``/a callable, one step per shape.
      out_dir: if given, each shape's result is written to
        ``out_dir/fits/`` as soon as it is done, and a rerun loads the
        results computed for the same shape, mesh and options instead of
        fitting again (a killed run loses only the fits in flight; shapes
        added to the list later are fitted, the others loaded).
      **options: :func:`fit`'s keyword arguments (``starts``, ``profile``,
        ``eps``, ...), the same for every shape.

    Returns:
      :class:`PopulationFit`. Each shape's result equals ``fit(target, mesh,
      **options)`` run on its own.

    Every target is checked before any fit starts, and a bad one is named by
    its index.
    """
    targets = list(targets)
    if not targets:
        raise ValueError("fit_many needs at least one target, got none")
    for k, target in enumerate(targets):
        try:
            check_target(target)
        except ValueError as err:
            raise type(err)(f"target {k}: {err}") from None
    mesh = checks.instance(icosphere(9, 0.75) if mesh is None else mesh, Mesh, "mesh")
    unknown = set(options) - (set(inspect.signature(fit).parameters) - {"target", "mesh",
                                                                        "progress"})
    if unknown:
        raise ValueError(f"fit_many got unknown fit options: {', '.join(sorted(unknown))}")
    if out_dir is not None:
        out_dir = checks.writable_directory(out_dir, "out_dir")
    keys = [_shape_key(t, mesh, options) for t in targets]
    paths = [None if out_dir is None else os.path.join(out_dir, "fits", f"{key}.npz")
             for key in keys]
    results = [None if path is None else _load_fit(path, key)
               for path, key in zip(paths, keys)]
    todo = [k for k, r in enumerate(results) if r is None]
    workers = parallel.resolve_workers(workers, max(len(todo), 1))
    report = resolve_progress(progress, len(targets), "fit_many")

    def done(i, result):
        k = todo[i]
        if paths[k] is not None:
            _save_fit(paths[k], keys[k], result)
        results[k] = result
        report(sum(r is not None for r in results), len(targets),
               f"shape {k}: C_s {result.C_s:.4g}, C_b {result.C_b:.4g}")

    loaded = len(targets) - len(todo)
    report(loaded, len(targets), f"{len(targets)} shapes, {workers} worker(s)"
           + (f", {loaded} loaded from {out_dir}" if loaded else ""))
    parallel.run_chunks(_fit_one, [(targets[k], mesh, options) for k in todo], workers, done)
    C_s = np.array([r.C_s for r in results])
    C_b = np.array([r.C_b for r in results])
    used = np.array([r.model_fits and np.isfinite(r.C_s_std) and np.isfinite(r.C_b_std)
                     for r in results])
    stats = {}
    for name, values in (("C_s", C_s), ("C_b", C_b)):
        v = values[used]
        err2 = np.array([getattr(r, f"{name}_std") ** 2 for r, u in zip(results, used) if u])
        mean = float(v.mean()) if len(v) else None
        spread = float(v.std(ddof=1)) if len(v) > 1 else None
        intrinsic = (float(np.sqrt(max(spread ** 2 - err2.mean(), 0.0))) if len(v) > 1
                     else None)
        stats.update({f"{name}_mean": mean, f"{name}_spread": spread,
                      f"{name}_intrinsic": intrinsic})
    return PopulationFit(results=results, C_s=C_s, C_b=C_b, used=used, **stats)
