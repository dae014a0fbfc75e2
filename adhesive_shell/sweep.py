"""Phase diagrams: relax a whole (C_s, C_b) grid in one jitted call.

Contract
--------
``phase_diagram(cs_values, cb_values, protocol=...)`` returns a
:class:`PhaseDiagram` whose arrays are laid out on the grid, shape
``(len(cs_values), len(cb_values))``, with the axes in the order given. Three
protocols, each jitted over a chunk of C_s rows (``rows_per_chunk``):

* ``"fresh"``: every point relaxed from the same perturbed sphere (the seed's
  start): a compacted batch over the chunk on an accelerator
  (:mod:`adhesive_shell.batching`), one relaxation per point in a Python
  loop on a CPU (``batched``; on a 2-core CPU the loop measured 1.23x faster
  than the compacted batch and 17x faster than one vmapped call, which runs
  until its slowest member has converged: docs/guide/speed-accuracy.md).
* ``"down"``: continuation in decreasing C_b. The largest C_b starts from the
  perturbed sphere; each smaller C_b starts from the previous one's minimum
  (``lax.scan`` over C_b, ``vmap`` over C_s). Follows the spherical/disc branch.
* ``"up"``: continuation in increasing C_b from a buckled state at the
  smallest C_b, done twice: from the state the "down" continuation reached
  there, and from a fresh relaxation there; at each C_b the branch is the
  lower in E_tot of the two that are still buckled (class c or d; if
  neither is, the lower of the two).
  Computing "up" therefore runs "down" first. ``data["start"]`` (S, B) says
  which continuation each point came from ("down" or "fresh"); the other
  one's state is kept as ``other_*`` fields, with ``minima_found`` (how many
  distinct minima the two reached) and ``distance_to_other``.

Why two: buckled shells have several minima, and which one a continuation
follows depends on where it starts. At C_s = 300 the disc of the "down"
branch snaps at C_b = 4.0 into a shallow ring (H/R = 0.14, E_tot = -355.54);
a deep ring (H/R = 0.20, E_tot = -359.41) exists at the same C_b, is reached
by continuing "down" to C_b <= 3.8 or by a fresh start at 4.0, and survives up
to C_b = 5.7, while the shallow ring disappears at 4.5. An "up" branch in the
shallow ring crosses the disc at C_b* = 4.46, one in the deep ring at 4.97.
Neither start alone is always the deep one (a fresh start at C_b = 2 can land
in a polygon that unfolds into the shallow ring; "down" can end in the
shallow ring when the grid stops just below the snap), and at C_s = 700 and
900 "down" stays a sphere down to C_b = 2, so only a fresh start is buckled
at all. The transition is where the disc meets the lowest buckled state, so
"up" takes the lower buckled one at every C_b (tested: the grids 4.0:6.0:0.25
and 3.5:6.5:0.5 give the same C_b* at C_s = 300).

The start's perturbation is the same at every grid point. A point that did not
converge keeps ``converged = False`` in the result; no observable is hidden or
interpolated.

Every state is checked to be a minimum (``check_minima=True``, the default):
after each relaxation the lowest Hessian eigenvalues
(:func:`~adhesive_shell.stability.check_minima`, warm-started along a
continuation from the previous state's soft modes), a saddle pushed off along
its negative mode both ways and relaxed again, the lower kept
(:func:`~adhesive_shell.stability.verify_batch`). The continuations are then a
Python loop over C_b (each step jitted), so that each step starts from a
minimum; without the check, one ``lax.scan``. A state still a saddle after the
pushes is reported with ``converged = False`` and status
WRONG_STATIONARY_POINT. ``refine`` bisects the steps where a branch jumps,
and :func:`branch_study` then also searches beyond a window of two minima whose
energies do not cross at a grid point (:func:`_refine_crossings`).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os

import jax
import jax.numpy as jnp
import numpy as np

from . import checks, parallel
from .archive import settings_key, write_npz_atomic
from .batching import default_slots, relax_compacted
from .energy import PAPER_SCENE, Params, Scene
from .mesh import Mesh, icosphere
from .observables import asphericity, classify, indentation, shape_distance, tilt
from .optim import STATUS_MESSAGES, Status
from .progress import resolve_progress
from .solve import (DEFAULT_PERTURBATION, initial_positions, relax_batch, resolve_dtype,
                    solver_config)
from .stability import MinimumCheck, random_start, select, verify_batch
from .transition import (OBSERVABLES, SAME_SHAPE, branch_transition,
                         coexistence_windows, critical_point)

__all__ = ["PROTOCOLS", "DEFAULT_CB", "PhaseDiagram", "phase_diagram", "phase_diagrams",
           "branch_study", "branches", "row_transitions", "study_from_branches", "grid_axes",
           "parse_values", "save_phase"]

PROTOCOLS = ("fresh", "down", "up")
#: The C_b axis of Figures 3-5 (the default of :func:`branch_study`): C_b* is
#: located by interpolating the branches' E_tot, which are smooth, so 0.25 gives
#: the same C_b* at C_s = 300 as 0.1.
DEFAULT_CB = tuple(np.round(np.arange(2.0, 12.0001, 0.25), 6))
#: Bumped whenever what a chunk holds or how it is computed changes, so that
#: chunks written by another version are recomputed, never mixed in.
CHUNK_FORMAT = 4
FIELDS = ("E_s", "E_b", "W", "E_tot", "Delta", "H_over_R", "tilt", "converged", "status",
          "iterations", "n_evals", "max_grad", "index", "lowest_eigenvalue",
          "eigen_residual", "eigen_decided", "pushes", "checked", "jump_from", "jump_to")


@dataclasses.dataclass
class PhaseDiagram:
    """Observables on a (C_s, C_b) grid for one protocol.

    Attributes:
      C_s: (S,) stretching constants (grid axis 0), C_b: (B,) bending (axis 1).
      protocol: "fresh", "down" or "up".
      data: name -> (S, B) array: E_s, E_b, W, E_tot, Delta, H_over_R, tilt,
        converged, status, iterations, n_evals, max_grad, shape_class (str),
        ridges; the minimum check's index (negative eigenvalues found, -1
        unchecked or unconverged), lowest_eigenvalue (eps/sigma^2, NaN
        unchecked), eigen_residual, eigen_decided, pushes, checked; jump_from,
        jump_to (a refined jump's C_b bracket, NaN elsewhere); "up" also has
        start, minima_found (distinct minima its two continuations reached:
        0-2), distance_to_other (sigma, between the two), other_<name> for
        the continuation not chosen (:data:`OTHER_FIELDS`), with
        other_distance_to_down when "down" was computed too, and, from
        :func:`branches`, distance_to_down (sigma).
      positions: (S, B, N, 3) relaxed positions when asked for, else None.
      settings: what :func:`phase_diagrams` ran with (mesh, scene, eps,
        sigma, dtype, the solver's config, the minimum check, seed), for
        follow-up computations on the same footing; None for a diagram read
        back from a file.

    ``converged``, ``status`` and ``message`` read the grid's own
    (``data["converged"]``, ``data["status"]``).
    """

    C_s: np.ndarray
    C_b: np.ndarray
    protocol: str
    data: dict
    positions: np.ndarray | None = None
    settings: dict | None = dataclasses.field(default=None, repr=False, compare=False)

    def __getitem__(self, name):
        return self.data[name]

    @property
    def converged(self) -> np.ndarray:
        """(S, B) bool: each point's relaxation converged (``data["converged"]``)."""
        return self.data["converged"]

    @property
    def status(self) -> np.ndarray:
        """(S, B) int: each point's :class:`~adhesive_shell.optim.Status` code."""
        return self.data["status"]

    @property
    def message(self) -> np.ndarray:
        """(S, B) readable status of each point (strings)."""
        return np.vectorize(lambda c: STATUS_MESSAGES[Status(int(c))],
                            otypes=[object])(np.asarray(self.status))


def parse_values(text: str, name: str) -> np.ndarray:
    """Parse "1,2,3" or "start:stop:step" (inclusive) into a float array."""
    text = str(text).strip()
    try:
        if ":" in text:
            parts = [float(p) for p in text.split(":")]
            if len(parts) != 3:
                raise ValueError
            start, stop, step = parts
            if not step > 0 or not np.isfinite([start, stop, step]).all() or stop < start:
                raise ValueError
            n = int(np.floor((stop - start) / step + 1e-9)) + 1
            values = start + step * np.arange(n)
        else:
            values = np.array([float(p) for p in text.split(",") if p.strip()])
    except ValueError:
        raise ValueError(f"{name} must be a comma list or start:stop:step with step > 0 "
                         f"and stop >= start, got {name}={text!r}") from None
    if values.size == 0:
        raise ValueError(f"{name} is empty: {text!r}")
    return values


def grid_axes(cs_values, cb_values, eps, sigma):
    """The grid axes as 1-d float arrays, validated together with eps and sigma
    by :meth:`Params.create` (one rule for every constant, one error message).

    Each axis must be a non-empty 1-d sequence of distinct real values; any
    order is accepted (the continuation protocols sort C_b themselves), but a
    repeated value is refused: it is a typo or a wasted row, and it would
    make a C_b axis non-monotonic once sorted, which the transition analysis
    cannot interpolate on."""
    axes = []
    for name, values in (("C_s", cs_values), ("C_b", cb_values)):
        axis = checks.real_array(values, f"{name} grid", finite=False)
        if axis.ndim > 1:
            raise ValueError(f"the {name} grid must be 1-d, got shape {axis.shape}")
        axis = axis.reshape(-1)
        if axis.size == 0:
            raise ValueError(f"the {name} grid must not be empty")
        values_sorted = np.sort(axis)
        repeated = values_sorted[1:][np.diff(values_sorted) == 0]
        if repeated.size:
            raise ValueError(f"the {name} grid has a repeated value {name}={repeated[0].item()!r}; "
                             "grid values must be distinct")
        axes.append(axis)
    cs, cb = axes
    Params.create(C_s=cs[:, None], C_b=cb[None, :], eps=eps, sigma=sigma)
    return cs, cb


@functools.partial(jax.jit, static_argnames=("mesh", "scene", "config"))
def _continuation(cs, cb_order, x_start, eps, sigma, mesh, scene, config):
    """lax.scan over C_b (in the given order), vmap over C_s. Returns the
    relaxations stacked (B, S, ...) in scan order. "down" and "up" are the
    same computation (one compilation) in opposite orders."""

    def step(x, cb):
        p = Params(C_s=cs, C_b=jnp.full_like(cs, cb), eps=jnp.full_like(cs, eps),
                   sigma=jnp.full_like(cs, sigma))
        r = relax_batch(p, x, mesh, scene, config)
        return r.positions, r

    return jax.lax.scan(step, x_start, cb_order)[1]


def _shard_batch(tree, size):
    """Pad the leading (batch) axis of every leaf to a multiple of the device
    count and shard it across the devices (a no-op on one device).

    Padding repeats the last member; callers slice the result back to ``size``.
    This process's devices only (``jax.local_devices()``): in a job of several
    processes each computes its own chunks (:mod:`adhesive_shell.parallel`).
    """
    devices = jax.local_devices()
    if len(devices) == 1:
        return tree
    pad = (-size) % len(devices)
    mesh = jax.sharding.Mesh(np.asarray(devices), ("batch",))
    spec = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))

    def place(a):
        a = jnp.asarray(a)
        if pad:
            a = jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)])
        return jax.device_put(a, spec)

    return jax.tree_util.tree_map(place, tree)


def _unpack(out, checked=None):
    """Relaxations laid out on the grid -> dict of numpy arrays. ``checked``:
    ``(CheckResult, pushes, negative)`` of the minimum check, same layout, or
    None (not checked: index -1, lowest_eigenvalue NaN).

    With a check, ``converged`` is the relaxation's and the check's verdict
    together: a state still a saddle after the pushes is reported as not
    converged, with status WRONG_STATIONARY_POINT."""
    data = {name: np.asarray(v) for name, v in out.energies.items()}
    data["E_tot"] = np.asarray(out.E_tot)
    for name in ("converged", "status", "iterations", "n_evals", "max_grad"):
        data[name] = np.asarray(getattr(out, name))
    data["positions"] = np.asarray(out.positions, dtype=np.float64)
    shape = data["E_tot"].shape
    relaxed = data["converged"].astype(bool)
    if checked is None:
        data["index"] = np.full(shape, -1, np.int32)
        data["lowest_eigenvalue"] = np.full(shape, np.nan)
        data["eigen_residual"] = np.full(shape, np.nan)
        data["eigen_decided"] = np.zeros(shape, bool)
        data["pushes"] = np.zeros(shape, np.int32)
        data["checked"] = np.zeros(shape, bool)
        return data
    result, pushes, negative = checked
    theta = np.asarray(result.eigenvalues)
    data["index"] = np.where(relaxed, np.sum(theta < -negative, axis=-1), -1).astype(np.int32)
    data["lowest_eigenvalue"] = np.where(relaxed, theta[..., 0], np.nan)
    data["eigen_residual"] = np.where(relaxed, np.asarray(result.residuals)[..., 0], np.nan)
    data["eigen_decided"] = relaxed & np.asarray(result.decided, bool)
    data["pushes"] = np.asarray(pushes, np.int32)
    data["checked"] = np.ones(shape, bool)
    saddle = relaxed & (data["index"] > 0)
    data["converged"] = relaxed & ~saddle
    data["status"] = np.where(saddle, int(Status.WRONG_STATIONARY_POINT), data["status"])
    return data


#: A continuation step whose state moved farther than this from the previous
#: one (``observables.shape_distance``, sigma) jumped to another branch. On
#: the paper's shell at C_s = 300, 0.25 steps along one branch move it by
#: 1e-4 to 3e-4 sigma (disc) and 0.004 to 0.011 (rings, polygons); the snaps
#: between branches by 0.03 to 0.06. A continuous step that is flagged is
#: harmless: bisecting it halves its distance, and only a jump that does not
#: shrink is recorded.
JUMP = 0.02
#: :func:`_refine_crossings` bisects the step beyond a window without an
#: E_tot crossing ``refine`` + this many times (a 0.25 grid with refine = 2
#: to 0.25 / 16).
CROSSING_BISECTIONS = 2


def _checked_continuation(cs, cb_order, x_start, eps, sigma, mesh, scene, config, check, key,
                          refine=0):
    """The continuation of :func:`_continuation` with the minimum check after
    every step (:func:`~adhesive_shell.stability.verify_batch`): a Python loop
    over C_b, each step's check warm-started from the previous state's
    eigenvectors, each saddle pushed off before the next step starts from it.

    ``refine`` > 0: where a step jumps (its state farther than ``JUMP`` from
    the previous one), the step is bisected ``refine`` times, continuing from
    the last state before the jump; each midpoint's state is assigned to the
    side (before / after) it is nearer to, so the jump is located to within
    step / 2^refine, and recorded only if the two sides are still more than
    ``JUMP`` apart (a continuous change shrinks with the step, a jump does not); the grid point is then reached from the first state
    after it. Rows of the batch that do not jump stay where they are (their
    own converged state, which converges at once).

    Returns ``(relaxations, checks, pushes, jumps)``: the first three stacked
    (B, S, ...) in scan order, ``jumps`` (B, S, 2): the refined bracket
    (C_b before, C_b after) of a jump that landed on that grid point, NaN
    elsewhere."""
    S = x_start.shape[0]
    x = x_start
    vectors = random_start(key, S, mesh, check.block, x.dtype)
    cold = np.ones(S, bool)
    steps, jumps = [], np.full((len(cb_order), S, 2), np.nan)

    def at(values):
        return Params(C_s=cs, C_b=jnp.asarray(values, cs.dtype), eps=jnp.full_like(cs, eps),
                      sigma=jnp.full_like(cs, sigma))

    def step(values, x, vectors, cold):
        p = at(values)
        return verify_batch(p, relax_batch(p, x, mesh, scene, config), vectors, cold, mesh,
                            scene, config, check)

    def moved(r, x):
        return (np.asarray(r.converged)
                & (np.asarray(shape_distance(r.positions, x)) > JUMP))

    previous = None
    for j, cb in enumerate(np.asarray(cb_order)):
        r, result, pushes = step(np.full(S, cb), x, vectors, cold)
        jumped = moved(r, x) if refine and previous is not None else np.zeros(S, bool)
        if jumped.any():
            lo, hi = np.full(S, previous), np.full(S, float(cb))
            pre = (x, vectors)
            post = (r, result)
            for _ in range(refine):
                mid = np.where(jumped, 0.5 * (lo + hi), lo)
                rm, resm, _ = step(mid, pre[0], pre[1], np.zeros(S, bool))
                # The midpoint's state belongs to the side it is nearer to: a
                # branch that changes steeply near its end moves farther than
                # JUMP in a step without having jumped.
                d_pre = np.asarray(shape_distance(rm.positions, pre[0]))
                d_post = np.asarray(shape_distance(rm.positions, post[0].positions))
                beyond = jumped & np.asarray(rm.converged) & (d_post < d_pre)
                before = jumped & ~beyond
                hi = np.where(beyond, mid, hi)
                lo = np.where(before, mid, lo)
                post = (select(beyond, rm, post[0]), select(beyond, resm, post[1]))
                pre = (select(before, rm.positions, pre[0]),
                       select(before, resm.eigenvectors, pre[1]))
            # A jump is one that does not shrink with the step.
            real = jumped & moved(post[0], pre[0])
            jumps[j, real] = np.stack([lo, hi], axis=1)[real]
            again = jumped & (hi != cb)
            if again.any():
                r2, res2, p2 = step(np.full(S, cb), post[0].positions, post[1].eigenvectors,
                                    np.zeros(S, bool))
                r, result = select(again, r2, r), select(again, res2, result)
                pushes = np.where(again, pushes + p2, pushes)
        steps.append((r, result, pushes))
        x, vectors = r.positions, result.eigenvectors
        cold = ~np.asarray(r.converged)
        previous = float(cb)
    stack = [jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[s[i] for s in steps])
             for i in range(2)]
    return stack[0], stack[1], np.stack([s[2] for s in steps]), jumps


def _lowest_start(params, starts, mesh, scene, config):
    """The up branch's buckled start: the documented start relaxed at the
    smallest C_b, by the configured solver and, where that is preconditioned,
    by plain L-BFGS too, the lower converged result kept member by member.
    The two land in different minima where several lie close (at C_s = 700,
    900 and C_b = 2 the preconditioned run stays a disc and plain L-BFGS
    buckles, 14 eps lower: docs/guide/phase-diagrams.md); up is meant to start
    from the buckled side, which the lower of the two reaches."""
    r = relax_batch(params, starts, mesh, scene, config)
    if config.solver != "lbfgs" or config.precondition == "none":
        return r
    plain = relax_batch(params, starts, mesh, scene,
                        dataclasses.replace(config, precondition="none"))
    use = plain.converged & (~r.converged | (plain.E_tot < r.E_tot))
    return select(use, plain, r)


def _compute_rows(cs, cb, protocols, mesh, scene, eps, sigma, x0, dt, config,
                  batched=True, check=None, seed=0, refine=0):
    """Solver outputs for the grid rows ``cs`` (S,) x ``cb`` (B,) for each of
    ``protocols``: {protocol: {name: (S, B, ...) array}}. "fresh" is one jitted
    call (``batched``) or one call per point; "down" and "up" together are
    another. The batch is sharded across the devices when there are several.
    ``check``: a :class:`~adhesive_shell.stability.MinimumCheck`, or None for
    none (the continuations are then one ``lax.scan`` each); ``refine``: the
    bisections of a continuation step that jumps (needs the check)."""
    m = mesh.astype(dt)
    S, B = len(cs), len(cb)
    key = jax.random.PRNGKey(seed)
    result = {}
    if "fresh" in protocols:
        grid = Params(C_s=np.repeat(cs, B), C_b=np.tile(cb, S), eps=np.full(S * B, eps),
                      sigma=np.full(S * B, sigma)).astype(dt)
        starts = jnp.broadcast_to(jnp.asarray(x0, dt), (S * B,) + x0.shape)

        def run(params, x, compacted=False):
            r = (relax_compacted(params, x, m, scene, config, slots=default_slots())[0]
                 if compacted else relax_batch(params, x, m, scene, config))
            if check is None:
                return r, None
            n = x.shape[0]
            r, res, pushes = verify_batch(params, r, random_start(key, n, m, check.block, dt),
                                          np.ones(n, bool), m, scene, config, check)
            return r, (res, pushes)

        if batched and len(jax.local_devices()) == 1:
            # Converged members leave, waiting ones take their slots
            # (adhesive_shell.batching).
            parts = [run(grid, starts, compacted=True)]
        elif batched:
            grid, starts = _shard_batch((grid, starts), S * B)
            parts = [run(grid, starts)]
        else:
            # One point per call: the program `relax` compiles for one shell,
            # so every point equals its single relaxation bit for bit.
            parts = [run(jax.tree_util.tree_map(lambda a: a[i:i + 1], grid), starts[i:i + 1])
                     for i in range(S * B)]
        out = jax.tree_util.tree_map(lambda *p: jnp.concatenate(p), *[p[0] for p in parts])
        grid_shape = lambda a: np.asarray(a)[:S * B].reshape((S, B) + np.shape(a)[1:])  # noqa: E731
        checked = None
        if check is not None:
            res = jax.tree_util.tree_map(lambda *p: jnp.concatenate(p), *[p[1][0] for p in parts])
            pushes = np.concatenate([p[1][1] for p in parts])
            checked = (jax.tree_util.tree_map(grid_shape, res), grid_shape(pushes),
                       check.negative)
        result["fresh"] = _unpack(jax.tree_util.tree_map(grid_shape, out), checked)
        result["fresh"]["jump_from"] = np.full((S, B), np.nan)
        result["fresh"]["jump_to"] = np.full((S, B), np.nan)
    if "down" in protocols or "up" in protocols:
        order = np.argsort(-cb, kind="stable")
        starts = jnp.broadcast_to(jnp.asarray(x0, dt), (S,) + x0.shape)
        cs_b, starts = _shard_batch((jnp.asarray(cs, dt), starts), S)
        eps_, sigma_ = jnp.asarray(eps, dt), jnp.asarray(sigma, dt)

        def follow(values, x_start, k):
            if check is None:
                return _continuation(cs_b, jnp.asarray(values, dt), x_start, eps_, sigma_, m,
                                     scene, config), None
            r, res, pushes, jumps = _checked_continuation(
                cs_b, values, x_start, eps_, sigma_, m, scene, config, check,
                jax.random.fold_in(key, k), refine)
            return r, (res, pushes, jumps)

        down = follow(cb[order], starts, 0)
        branches = [("down", down, order)]
        if "up" in protocols:
            increasing = cb[order[::-1]]
            end = jax.tree_util.tree_map(lambda a: a[-1], down[0])
            p_min = Params(C_s=cs_b, C_b=jnp.full_like(cs_b, cb[order[-1]]),
                           eps=jnp.full_like(cs_b, eps_), sigma=jnp.full_like(cs_b, sigma_))
            fresh_start = _lowest_start(p_min, starts, m, scene, config).positions
            from_down = follow(increasing, end.positions, 1)
            from_fresh = follow(increasing, fresh_start, 2)
            branches += [("up", from_down, order[::-1]), ("up~fresh", from_fresh, order[::-1])]
        for name, (stacked, checked), positions in branches:
            if name.split("~")[0] in protocols:
                inverse = np.argsort(positions)

                def grid_layout(a):
                    return np.swapaxes(np.asarray(a), 0, 1)[:S, inverse]

                jumps = None
                if checked is not None:
                    jumps = grid_layout(checked[2])
                    checked = (jax.tree_util.tree_map(grid_layout, checked[0]),
                               grid_layout(checked[1]), check.negative)
                result[name] = _unpack(jax.tree_util.tree_map(grid_layout, stacked), checked)
                shape = result[name]["E_tot"].shape
                result[name]["jump_from"] = (np.full(shape, np.nan) if jumps is None
                                             else jumps[..., 0])
                result[name]["jump_to"] = (np.full(shape, np.nan) if jumps is None
                                           else jumps[..., 1])
    return result


#: The fields of the "up" continuation that lost :func:`_buckled_envelope`
#: kept as ``other_<name>``: enough to tell a third minimum apart and place it.
OTHER_FIELDS = ("E_s", "E_b", "W", "E_tot", "H_over_R", "Delta", "tilt", "shape_class",
                "converged", "index")


def _buckled_envelope(a, b):
    """Point by point, the better of two observed "up" continuations: a
    converged buckled state (class c or d) over anything else, then a
    converged one over an unconverged one, then the lower E_tot. Buckled
    first, because once one continuation has unbuckled onto the disc its E_tot
    is the disc's and would hide the other's metastable buckled state.
    Adds ``start`` (S, B): "down" where ``a`` won, "fresh" where ``b`` did;
    the other continuation's :data:`OTHER_FIELDS` as ``other_<name>``, its
    ``other_positions`` (to be dropped by the caller), ``distance_to_other``
    (``observables.shape_distance`` between the two, sigma; NaN unless both
    converged) and ``minima_found``: how many distinct minima (farther apart
    than ``transition.SAME_SHAPE``) the two continuations reached there, 0 to 2
    (converged means a verified minimum when the check is on)."""
    def rank(d):
        buckled = np.isin(d["shape_class"], ["c", "d"]) & d["converged"]
        return 2 * buckled.astype(int) + d["converged"].astype(int)

    ra, rb = rank(a), rank(b)
    use_b = (rb > ra) | ((rb == ra) & (b["E_tot"] < a["E_tot"]))
    merged, other = {}, {}
    for name, va in a.items():
        vb = b[name]
        mask = use_b.reshape(use_b.shape + (1,) * (np.ndim(va) - use_b.ndim))
        merged[name] = np.where(mask, vb, va)
        other[name] = np.where(mask, va, vb)
    merged["start"] = np.where(use_b, "fresh", "down")
    for name in OTHER_FIELDS + ("positions",):
        if name in other:   # a scene without bending has no E_b
            merged["other_" + name] = other[name]
    both = np.asarray(a["converged"], bool) & np.asarray(b["converged"], bool)
    distance = np.where(both, np.asarray(shape_distance(a["positions"], b["positions"])), np.nan)
    merged["distance_to_other"] = distance
    merged["minima_found"] = (np.asarray(merged["converged"], bool).astype(np.int32)
                              + (both & (distance > SAME_SHAPE)).astype(np.int32))
    return merged


def _observe_rows(data, mesh, sigma):
    """Shape observables from the stored positions. Computed on assembly, not
    stored in chunks, so resumed chunks always get the current definitions."""
    positions = data["positions"]
    S, B = positions.shape[:2]
    data["Delta"] = np.asarray(asphericity(positions))
    data["tilt"] = np.asarray(tilt(positions))
    data["H_over_R"] = np.asarray(indentation(positions, float(np.asarray(mesh.radius)),
                                              mesh.rest_height))
    letters = np.empty((S, B), dtype="<U1")
    ridges = np.zeros((S, B), dtype=np.int32)
    for i in range(S):
        for j in range(B):
            letters[i, j], ridges[i, j], _ = classify(positions[i, j], mesh, sigma)
    data["shape_class"], data["ridges"] = letters, ridges
    return data


def phase_diagram(cs_values, cb_values, protocol: str = "fresh", **options) -> PhaseDiagram:
    """The shape of the shell on a (C_s, C_b) grid, for one protocol.

    Args:
      cs_values: (S,) C_s/eps values (> 0).
      cb_values: (B,) C_b/eps values (> 0); "down" and "up" follow them in
        decreasing and increasing order whatever order they are given in.
      protocol: "fresh", "down" or "up" (module docstring). "up" computes the
        "down" continuation too, since it starts where "down" ends; use
        :func:`phase_diagrams` to keep both.
      **options: as :func:`phase_diagrams`.

    Returns:
      :class:`PhaseDiagram` with every array of shape (S, B).

    Example:
      >>> pd = phase_diagram([100.0, 300.0], [2.0, 5.0, 9.0], "down")  # doctest: +SKIP
      >>> pd["H_over_R"].shape
      (2, 3)
    """
    return phase_diagrams(cs_values, cb_values, (protocol,), **options)[protocol]


def phase_diagrams(cs_values, cb_values, protocols=("down", "up"), *, mesh: Mesh | None = None,
                   scene: Scene = PAPER_SCENE, eps: float = 1.0, sigma: float = 1.0,
                   seed: int = 0, perturbation: float = DEFAULT_PERTURBATION,
                   keep_positions: bool = False, solver: str = "lbfgs",
                   tol: float | None = None, max_iterations: int = 20000, dtype=None,
                   out_dir=None, rows_per_chunk: int = 1, progress=None,
                   batched: bool | None = None, check_minima=True, refine: int = 0,
                   x0=None, workers: int | None = 1, **solver_options) -> dict:
    """Several protocols on one (C_s, C_b) grid, computed together: "down" and
    "up" share one jitted call (the up branch starts where down ends).

    Args:
      cs_values, cb_values: the grid axes, as :func:`phase_diagram`.
      protocols: a sequence of "fresh", "down", "up".
      mesh: default ``icosphere(9, 0.75)``.
      keep_positions: also return the relaxed positions, (S, B, N, 3).
      out_dir: if given, each chunk of ``rows_per_chunk`` C_s rows is written to
        ``out_dir/chunks/`` as soon as it is done, and a rerun with the same
        arguments loads the finished chunks instead of recomputing them; a
        killed sweep loses only the chunk in flight. Chunk files carry a digest
        of every setting, so a rerun with other arguments never mixes them in.
      scene, eps, sigma, seed, perturbation, solver, tol, max_iterations, dtype:
        as :func:`~adhesive_shell.solve.relax` (eps in eps units, sigma and
        perturbation in sigma, tol in eps/sigma).
      progress: ``True`` for a progress bar on stderr (one step per chunk),
        ``False`` for silence, or a callable ``progress(done, total, message)``;
        default (``None``): a bar when there is more than one chunk
        (:mod:`adhesive_shell.progress`).
      batched: how "fresh" runs a chunk: ``True``, all its points as one
        compacted batch (:func:`~adhesive_shell.batching.relax_compacted`:
        converged points leave, waiting ones take their slots; one vmapped
        call sharded across the devices where this process has several);
        ``False``, one call per point (each point is then
        bitwise its single :func:`~adhesive_shell.solve.relax`). Default
        (``None``): batched where ``jax.default_backend() != "cpu"``, a loop
        on a CPU, where it measured faster (docs/guide/speed-accuracy.md: 64 points at
        N = 812 on 2 cores, 11.2 s looped, 13.8 s compacted, 187.8 s in one
        vmapped call). "down" and
        "up" are vmapped over C_s either way.
      check_minima: ``True`` (default): every state is checked to be a
        minimum and saddles are pushed off
        (:func:`~adhesive_shell.stability.verify_batch` with the default
        :class:`~adhesive_shell.stability.MinimumCheck`, or pass one for other
        settings): each point then carries ``index`` (negative eigenvalues
        found), ``lowest_eigenvalue``, ``eigen_residual``, ``eigen_decided``
        and ``pushes``, and a state still a saddle after the pushes is
        reported as not converged (status WRONG_STATIONARY_POINT). ``False``:
        no check (index -1, lowest_eigenvalue NaN), the continuations one
        ``lax.scan`` each; cheaper (docs/guide/phase-diagrams.md gives the
        measured cost), but a converged state may be a saddle.
      refine: with the check, bisect a continuation step where the branch
        jumps this many times (the jump then located to within
        step / 2^refine, in ``data["jump_from"]`` and ``data["jump_to"]`` at
        the grid point it landed on, NaN elsewhere); 0 (default): no
        refinement. Each bisection is one more relaxation and check of the
        jumping rows.
      x0: (N, 3) start of every relaxation and continuation instead of the
        seed's perturbed sphere.
      workers: processes that compute the chunks of rows at once
        (:mod:`adhesive_shell.parallel`: one chunk at a time to whichever is
        free); ``None`` for every available core; default 1 (this process).
        Never more than there are chunks to compute. The results do not
        depend on it (each chunk is computed alone either way). Use
        ``rows_per_chunk=1`` (the default) so that there are chunks to share
        out. Workers are spawned, so a script that uses them needs the
        ``if __name__ == "__main__":`` guard. In a job of several JAX
        processes (:func:`adhesive_shell.parallel.initialize`, e.g. one per
        host), the chunks are divided between the processes, each writes its
        own chunk files, and every process returns the whole grid; the
        ``workers`` are then each process's own.
      **solver_options: further :class:`~adhesive_shell.optim.SolverConfig` fields.

    Returns:
      dict protocol -> :class:`PhaseDiagram`.
    """
    if isinstance(protocols, str):
        protocols = (protocols,)
    protocols = tuple(dict.fromkeys(protocols))
    bad = [p for p in protocols if p not in PROTOCOLS]
    if bad or not protocols:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, got protocol={bad or protocols!r}")
    cs, cb = grid_axes(cs_values, cb_values, eps, sigma)
    rows_per_chunk = checks.integer(rows_per_chunk, "rows_per_chunk", minimum=1)
    if batched is None:
        batched = jax.default_backend() != "cpu"
    elif not isinstance(batched, (bool, np.bool_)):
        raise ValueError(f"batched must be True, False or None, got batched={batched!r}")
    batched = bool(batched)
    dt = resolve_dtype(dtype)
    mesh = checks.instance(icosphere(9, 0.75) if mesh is None else mesh, Mesh, "mesh")
    checks.instance(scene, Scene, "scene")
    if scene.extra_names:
        raise ValueError(f"phase_diagrams sweeps C_s and C_b only, but the scene's terms read "
                         f"Params extra {list(scene.extra_names)}: relax a batch of Params "
                         "with them instead")
    config = solver_config(dt, solver, tol, max_iterations, **solver_options)
    if check_minima is True:
        check = MinimumCheck()
    elif check_minima is False or check_minima is None:
        check = None
    elif isinstance(check_minima, MinimumCheck):
        check = check_minima.validated()
    else:
        raise ValueError(f"check_minima must be True, False or a MinimumCheck, got "
                         f"check_minima={check_minima!r}")
    refine = checks.integer(refine, "refine", minimum=0, maximum=10)
    if workers is not None:
        checks.integer(workers, "workers", minimum=1)
    if refine and check is None:
        raise ValueError(f"refine={refine} needs the minimum check (check_minima=False)")
    if x0 is None:
        x0 = initial_positions(mesh, seed, perturbation, sigma)
    else:
        x0 = np.asarray(checks.positions(x0, mesh, scene, "x0"), np.float64)
        if x0.shape != (mesh.n_beads, 3):
            raise ValueError(f"x0 must have shape ({mesh.n_beads}, 3), got {x0.shape}")
    if out_dir is not None:
        checks.writable_directory(out_dir, "out_dir")
    chunks = [cs[i:i + rows_per_chunk] for i in range(0, len(cs), rows_per_chunk)]
    progress = resolve_progress(progress, len(chunks), "phase diagram")
    key = settings_key(chunk_format=CHUNK_FORMAT, protocols=sorted(protocols), cs=cs, cb=cb, eps=float(eps),
                   sigma=float(sigma), seed=seed, perturbation=float(perturbation),
                   mesh=mesh.digest, scene=repr(scene), config=repr(config), dtype=dt.name,
                   rows=rows_per_chunk, batched=batched, check=repr(check), refine=refine,
                   x0=hashlib.sha1(np.ascontiguousarray(x0).tobytes()).hexdigest())
    parts = [None] * len(chunks)
    paths = [None if out_dir is None else os.path.join(out_dir, "chunks", f"{key}-{k:04d}.npz")
             for k in range(len(chunks))]
    labels = ["C_s=" + ", ".join(f"{v:g}" for v in rows) for rows in chunks]
    done = [0]
    for k, path in enumerate(paths):
        if path is not None and os.path.exists(path):
            with np.load(path, allow_pickle=False) as f:
                if str(f["key"]) == key:
                    stored = {n.split(".", 1)[0] for n in f.files if "." in n}
                    parts[k] = {p: {n.split(".", 1)[1]: f[n] for n in f.files
                                    if n.startswith(p + ".")} for p in stored}
                    done[0] += 1
                    progress(done[0], len(chunks), f"{labels[k]} loaded from {path}")
    # In a job of several processes, all divide process 0's list.
    todo = parallel.agree([k for k in range(len(chunks)) if parts[k] is None])
    workers = parallel.resolve_workers(workers, len(todo))

    def finished(i, data, write=True):
        k = todo[i]
        if write and paths[k] is not None:
            flat = {f"{p}.{n}": v for p, d in data.items() for n, v in d.items()}
            write_npz_atomic(paths[k], key=np.asarray(key), C_s=chunks[k], C_b=cb, **flat)
        parts[k] = data
        done[0] += 1
        counts = ", ".join(f"{p} {int(np.sum(d['converged']))}/{d['converged'].size}"
                           for p, d in data.items() if p in protocols)
        progress(done[0], len(chunks), f"{labels[k]} done, converged: {counts}")

    if todo:
        progress(done[0], len(chunks), f"{labels[todo[0]]} computing"
                 + (f" ({workers} workers)" if workers > 1 else ""))
    parallel.run_chunks(_compute_rows, [(chunks[k], cb, protocols, mesh, scene, eps, sigma, x0,
                                         dt, config, batched, check, seed, refine)
                                        for k in todo], workers, finished,
                        lambda i, data: finished(i, data, write=False))

    settings = dict(mesh=mesh, scene=scene, eps=float(eps), sigma=float(sigma), dtype=dt,
                    config=config, check=check, seed=seed)
    result = {}
    down_positions = None
    # "down" before "up": up's other continuation is compared with it.
    for p in sorted(protocols, key=PROTOCOLS.index):
        data = _observe_rows(_concat(parts, p), mesh, sigma)
        if p == "up":
            data = _buckled_envelope(data, _observe_rows(_concat(parts, "up~fresh"), mesh, sigma))
            other = data.pop("other_positions")
            if down_positions is not None:
                both = (np.asarray(data["other_converged"], bool)
                        & np.asarray(result["down"]["converged"], bool))
                data["other_distance_to_down"] = np.where(
                    both, np.asarray(shape_distance(other, down_positions)), np.nan)
        positions = data.pop("positions")
        if p == "down":
            down_positions = positions
        result[p] = PhaseDiagram(C_s=cs, C_b=cb, protocol=p, data=data,
                                 positions=positions if keep_positions else None,
                                 settings=settings)
    return {p: result[p] for p in protocols}


def _concat(parts, name):
    return {n: np.concatenate([part[name][n] for part in parts], axis=0) for n in parts[0][name]}


def save_phase(path, diagram: PhaseDiagram, **meta) -> None:
    """Write ``DIR/phase.npz``: axes ``C_s`` (S,), ``C_b`` (B,), ``protocol``, and one
    (S, B) array per field of ``diagram.data`` (the observables, the solver's
    status and the minimum check's fields: :class:`PhaseDiagram`), plus
    ``positions`` (S, B, N, 3) when the diagram kept them. Written atomically."""
    checks.instance(diagram, PhaseDiagram, "diagram")
    if not isinstance(path, (str, os.PathLike)) or os.path.isdir(path):
        raise ValueError(f"path must be a file path, got path={path!r}")
    arrays = dict(diagram.data)
    if diagram.positions is not None:
        arrays["positions"] = diagram.positions
    write_npz_atomic(path, C_s=diagram.C_s, C_b=diagram.C_b, protocol=np.asarray(diagram.protocol),
                 **arrays, **{k: np.asarray(v) for k, v in meta.items()})


def branches(cs_values, cb_values, mesh, out_dir=None, **options):
    """The "down" and "up" continuation branches on one grid (one jitted call
    per chunk of C_s rows), with the transition analysis of every C_s row.
    Returns ``(down, up, transitions)``."""
    cb = np.sort(np.asarray(cb_values, dtype=float))
    keep = bool(options.pop("keep_positions", False))
    runs = phase_diagrams(cs_values, cb, ("down", "up"), mesh=mesh, out_dir=out_dir,
                          keep_positions=True, **options)
    down, up = runs["down"], runs["up"]
    both = np.asarray(down["converged"], bool) & np.asarray(up["converged"], bool)
    up.data["distance_to_down"] = np.where(
        both, np.asarray(shape_distance(down.positions, up.positions)), np.nan)
    transitions = row_transitions(down, up)
    refine = options.get("refine", 0)
    if refine and down.settings["check"] is not None:
        _refine_crossings(down, up, transitions, refine + CROSSING_BISECTIONS)
    if not keep:
        down.positions = up.positions = None
    return down, up, transitions


def _states(settings, cs, cb, x):
    """Relax the (K, N, 3) starts ``x`` at (cs, cb) with the diagram's
    settings, check each is a minimum (pushing saddles off), and observe
    them: a dict of (K,) arrays (``transition.OBSERVABLES``, shape_class,
    converged, which includes the check's verdict; the observables of
    :func:`_observe_rows`) and ``positions``."""
    m, dt, check = settings["mesh"].astype(settings["dtype"]), settings["dtype"], settings["check"]
    k = x.shape[0]
    p = Params(C_s=np.full(k, cs), C_b=np.full(k, cb), eps=np.full(k, settings["eps"]),
               sigma=np.full(k, settings["sigma"])).astype(dt)
    r = relax_batch(p, jnp.asarray(x, dt), m, settings["scene"], settings["config"])
    key = jax.random.PRNGKey(settings["seed"])
    r, res, pushes = verify_batch(p, r, random_start(key, k, m, check.block, dt), np.ones(k, bool),
                                  m, settings["scene"], settings["config"], check)
    # The grid's own observables (one row of K points).
    data = _observe_rows({n: v[None] for n, v in _unpack(r, (res, pushes, check.negative)).items()},
                         settings["mesh"], settings["sigma"])
    return {n: v[0] for n, v in data.items()}


def _crossing_end(cb, d, u, j0, k0):
    """Which end of the window [j0, k0] of grid indices to search beyond for
    the E_tot crossing, and the neighbouring grid index: the end whose linear
    extrapolation of dE = E_down - E_up (slope from the window's two end
    points, or dE/dC_b = (E_b,down - E_b,up) / C_b, exact at minima, for a
    one-point window) crosses zero before the next grid point. None where
    neither does."""
    dE = d["E_tot"] - u["E_tot"]
    best = None
    for end, out, inner in ((k0, k0 + 1, k0 - 1), (j0, j0 - 1, j0 + 1)):
        if not 0 <= out < len(cb):
            continue
        if j0 < k0:
            slope = (dE[end] - dE[inner]) / (cb[end] - cb[inner])
        elif "E_b" in d and cb[end] > 0:
            slope = (d["E_b"][end] - u["E_b"][end]) / cb[end]
        else:
            return end, out
        step = -dE[end] / slope if slope != 0 else np.inf
        if 0 < step / (cb[out] - cb[end]) <= 1 and (best is None or abs(step) < best[2]):
            best = (end, out, abs(step))
    return None if best is None else best[:2]


#: The windows :func:`_refine_crossings` searches: the two lines of the
#: phase diagram. Windows of kind "other" (polygons of different ridge
#: counts, the lattice-registry disc pairs) keep their grid C_b*: searching
#: them too cost 80 s of reproduce's 522 (8 windows, 6 of them "other").
CROSSING_KINDS = ("ring formation", "symmetry breaking")


def _refine_crossings(down, up, transitions, bisections, kinds=CROSSING_KINDS):
    """C_b* of the windows of two minima (``windows`` of
    :func:`row_transitions`) whose E_tot do not cross at a grid point, e.g.
    near the critical point, where the metastable branch ends less than a
    step beyond the last grid point of the window: beyond the end where dE
    extrapolates to zero within the next step (:func:`_crossing_end`), both
    states are continued by ``bisections`` bisections of that step, each
    midpoint relaxed from the last pair of distinct minima and checked.
    Where E_tot changes sign while the two are still distinct minima, C_b* is
    interpolated between the two bisection points that bracket it, and the
    window gets ``crossing`` (the bracket); where they stop being distinct
    first, ``crossing`` says where. A refined ring-formation window that is
    the row's coexistence gives the row's ``cb_star``, ``jumps`` and
    ``H_at_transition`` too. Updates ``transitions`` in place; needs the
    diagrams' positions and settings (:func:`branches`). ``kinds``: the
    window kinds searched (None: all)."""
    cb = np.asarray(down.C_b, float)
    index = {float(c): j for j, c in enumerate(cb)}
    for i, t in enumerate(transitions):
        d = {k: np.asarray(v[i]) for k, v in down.data.items()}
        u = {k: np.asarray(v[i]) for k, v in up.data.items()}
        names = [n for n in OBSERVABLES + ("shape_class", "converged") if n in d]
        for window in t.get("windows") or ():
            if window["cb_star"] is not None or (kinds is not None
                                                 and window["kind"] not in kinds):
                continue
            j0, k0 = index[window["C_b"][0]], index[window["C_b"][1]]
            chosen = _crossing_end(cb, d, u, j0, k0)
            if chosen is None:
                continue
            end, out = chosen
            sign = np.sign(d["E_tot"][end] - u["E_tot"][end])
            lo = (cb[end], {n: d[n][end:end + 1] for n in names},
                  {n: u[n][end:end + 1] for n in names})
            x = np.stack([down.positions[i, end], up.positions[i, end]])
            a, b, hi = cb[end], cb[out], None
            for _ in range(bisections):
                mid = 0.5 * (a + b)
                st = _states(down.settings, float(down.C_s[i]), mid, x)
                sd, su = ({n: v[k:k + 1] for n, v in st.items()} for k in (0, 1))
                apart = (bool(sd["converged"][0] and su["converged"][0])
                         and float(shape_distance(st["positions"][0], st["positions"][1]))
                         > SAME_SHAPE)
                if apart and np.sign(sd["E_tot"][0] - su["E_tot"][0]) == sign:
                    a, lo, x = mid, (mid, sd, su), st["positions"]
                    continue
                hi = (mid, sd, su) if apart else None
                b = mid
            searched = tuple(sorted((float(cb[end]), float(cb[out]))))
            if hi is None:
                window["crossing"] = dict(found=False, searched=searched,
                                          distinct_until=tuple(sorted((float(a), float(b)))))
                continue
            (ca, da, ua), (ch, dh, uh) = lo, hi
            ea = float(da["E_tot"][0] - ua["E_tot"][0])
            eh = float(dh["E_tot"][0] - uh["E_tot"][0])
            star = float(ca - ea * (ch - ca) / (eh - ea))
            w = (star - ca) / (ch - ca)

            def value(s0, s1, n):
                return float(s0[n][0] + w * (s1[n][0] - s0[n][0]))

            window["cb_star"] = star
            window["crossing"] = dict(found=True, searched=searched,
                                      bracket=tuple(sorted((float(ca), float(ch)))))
            if (window["kind"] == "ring formation" and t["coexistence"] is not None
                    and t["cb_star"] is None
                    and window["C_b"][0] <= t["coexistence"][1]
                    and t["coexistence"][0] <= window["C_b"][1]):
                t["cb_star"] = star
                t["jumps"] = {n: value(ua, uh, n) - value(da, dh, n) for n in OBSERVABLES
                              if n in names}
                t["H_at_transition"] = 0.5 * (value(ua, uh, "H_over_R")
                                              + value(da, dh, "H_over_R"))
                t["reason"] = None
                t["crossing"] = window["crossing"]


def row_transitions(down, up) -> list:
    """``transition.branch_transition`` of every C_s row of a down and an up
    :class:`PhaseDiagram` on the same grid, each with ``windows``: every
    window of distinct states, ``transition.coexistence_windows`` (None
    where ``up`` has no ``distance_to_down``, e.g. branches saved before it
    existed)."""
    out = []
    for i in range(len(down.C_s)):
        d = {k: v[i] for k, v in down.data.items()}
        u = {k: v[i] for k, v in up.data.items()}
        t = branch_transition(down.C_b, d, u)
        t["windows"] = (coexistence_windows(down.C_b, d, u)
                        if "distance_to_down" in u and "tilt" in d else None)
        t["other_windows"] = _other_windows(down.C_b, d, u)
        out.append(t)
    return out


def _other_windows(cb, down, up):
    """The windows where the "up" continuation not chosen is a third minimum:
    distinct (``transition.SAME_SHAPE``) from the down branch's state
    (``transition.coexistence_windows`` of down against it) and, somewhere in
    the window, from the chosen up state too. None where ``up`` lacks the
    other continuation's fields (diagrams read back from a file)."""
    if "other_distance_to_down" not in up or "tilt" not in down:
        return None
    other = {name[len("other_"):]: value for name, value in up.items()
             if name.startswith("other_")}
    apart = np.nan_to_num(np.asarray(up["distance_to_other"], float), nan=0.0) > SAME_SHAPE
    index = {float(c): j for j, c in enumerate(cb)}
    return [w for w in coexistence_windows(cb, down, other)
            if apart[index[w["C_b"][0]]:index[w["C_b"][1]] + 1].any()]


def study_from_branches(down, up, mesh=None, transitions=None) -> dict:
    """The study dict of :func:`branch_study` from its two branches, e.g. the
    ``down.npz`` and ``up.npz`` that :func:`~adhesive_shell.paper.reproduce` writes (read back as
    :class:`PhaseDiagram`); ``transitions`` if already
    computed (:func:`row_transitions`)."""
    cs = np.asarray(down.C_s, dtype=float)
    transitions = row_transitions(down, up) if transitions is None else transitions
    return dict(C_s=cs, C_b=down.C_b, down=down, up=up, transitions=transitions,
                critical=critical_point(cs, transitions), mesh=mesh)


def branch_study(cs_values, cb_values=DEFAULT_CB, mesh=None, out_dir=None, **options):
    """Both continuation branches on a (C_s, C_b) grid, the transition of every
    row and the critical point from all rows (:mod:`adhesive_shell.transition`).

    ``cs_values`` (S,) and ``cb_values`` (B,) are the grid (eps units); ``mesh``
    defaults to the paper's; ``out_dir`` and ``options`` (``progress``,
    solver settings...) go to :func:`phase_diagrams`. With ``refine`` > 0
    (and the minimum check), a window of two minima whose E_tot do not cross
    at a grid point is searched beyond its end for the crossing
    (:func:`_refine_crossings`: its ``crossing``, and the row's C_b* when it
    is the ring-formation window); each row also gets ``other_windows``, where
    the up continuation not chosen is a third minimum.

    Returns a dict: ``C_s`` (S,), ``C_b`` (B,), ``down`` and ``up``
    (:class:`PhaseDiagram`), ``transitions`` (S dicts),
    ``critical`` (dict), ``mesh``.
    """
    mesh = icosphere(9, 0.75) if mesh is None else mesh
    down, up, transitions = branches(cs_values, cb_values, mesh, out_dir=out_dir, **options)
    return study_from_branches(down, up, mesh, transitions)
