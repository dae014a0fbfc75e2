"""A batch of relaxations that keeps its slots busy: converged shells leave,
waiting ones take their place.

Contract
--------
``relax_compacted(params, x0, mesh, scene, config, slots=16, segment=32)``
relaxes B shells (``params`` of batch shape (B,), starts (B, N, 3)) and
returns the :class:`~adhesive_shell.solve.Relaxation` of each, batch shape
(B,), in the order given, plus :class:`BatchStats`. Each member's result is
that of its own relaxation from its start (the solver's iterates, run in
segments: :func:`~adhesive_shell.optim.minimise_segment`); a vmapped batch
reaches the same minima as single relaxations to round-off (E_tot to
~1e-10), not bit for bit (see :mod:`adhesive_shell.optim`).

Why: one vmapped ``while_loop`` runs until its slowest member has converged,
and every converged member is carried along (masked) until then: on a
64-point grid 37% of the member-iterations were work
(benchmarks/results/overhead.md), and relaxations differ ten-fold in length.
Here the vmapped solver runs ``segment`` iterations at a time on ``slots``
members; between segments a member that has stopped leaves (its result is
kept) and the next waiting start takes its slot (one evaluation to start it).
When no start is waiting, the running members are packed into the next
smaller size of the ladder ``slots, slots/2, ..., 1`` as soon as they fit:
one compiled program per size (a few, cached), never one per batch. The
share of member-iterations that are work is in ``BatchStats.work_share``.

It is the batched path of :func:`~adhesive_shell.sweep.phase_diagrams`
(``batched=True``, the default off a CPU); on a CPU a loop of single
relaxations measured faster (docs/guide/speed-accuracy.md).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import checks
from .energy import Params, Scene
from .mesh import Mesh
from .optim import SolverConfig, minimise_segment, minimise_start
from .solve import _problem, _relaxation

__all__ = ["BatchStats", "relax_compacted", "ladder", "default_slots", "SLOTS",
           "ACCELERATOR_SLOTS"]

#: Slots of a compacted batch by JAX backend: 8 on a CPU, measured the
#: fastest of 8, 16 and 32 on the 64-point grid, with the highest work share
#: (benchmarks/compacted.py: 12.1, 13.3, 16.4 s; 0.967, 0.944, 0.870), 256 on
#: an accelerator, which needs a large batch to fill it (not measured yet).
SLOTS = {"cpu": 8}
ACCELERATOR_SLOTS = 256


def default_slots() -> int:
    """:data:`SLOTS` for the default backend (:data:`ACCELERATOR_SLOTS` off a CPU)."""
    return SLOTS.get(jax.default_backend(), ACCELERATOR_SLOTS)


@dataclasses.dataclass(frozen=True)
class BatchStats:
    """How busy a :func:`relax_compacted` run kept its slots.

    Attributes:
      work: member-iterations that advanced a running relaxation.
      capacity: slot-iterations spent (every slot of every segment, for as many
        iterations as that segment ran, padding and stopped members included).
      work_share: work / capacity.
      segments: vmapped calls of the solver; sizes: the batch size of each.
    """

    work: int
    capacity: int
    segments: int
    sizes: tuple

    @property
    def work_share(self) -> float:
        return self.work / self.capacity if self.capacity else 1.0


def ladder(slots: int) -> tuple:
    """The batch sizes a run uses: ``slots`` and the powers of two below it,
    largest first (16 -> (16, 8, 4, 2, 1))."""
    sizes = [slots]
    k = 1 << (slots.bit_length() - 1)
    if k == slots:
        k //= 2
    while k >= 1:
        sizes.append(k)
        k //= 2
    return tuple(sizes)


@functools.partial(jax.jit, static_argnames=("mesh", "scene", "config"))
def _start(params, x, mesh, scene, config):
    fn, precondition = _problem(mesh, scene, config, x.dtype)
    return jax.vmap(lambda p, y: minimise_start(fn, y.reshape(-1), p, config=config,
                                                precondition=precondition))(params, x)


@functools.partial(jax.jit, static_argnames=("mesh", "scene", "config", "iterations"))
def _segment(params, state, mesh, scene, config, iterations):
    fn, precondition = _problem(mesh, scene, config, state.x.dtype)
    return jax.vmap(lambda p, s: minimise_segment(fn, s, p, config=config,
                                                  precondition=precondition,
                                                  iterations=iterations))(params, state)


@functools.partial(jax.jit, static_argnames=("mesh", "scene"))
def _finish(params, out, mesh, scene):
    return jax.vmap(lambda p, o: _relaxation(p, o, mesh, scene))(params, out)


@jax.jit
def _merge(mask, new, old):
    """Member by member, ``new`` where ``mask`` (K,), else ``old``."""
    return jax.tree_util.tree_map(
        lambda a, b: jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b), new, old)


def _take(tree, index):
    return jax.tree_util.tree_map(lambda a: a[jnp.asarray(index)], tree)


def relax_compacted(params: Params, x0, mesh: Mesh, scene: Scene, config: SolverConfig,
                    slots: int = 16, segment: int = 32):
    """Relax B shells in ``slots`` vmapped slots, refilled and compacted
    between segments of ``segment`` iterations (module docstring).

    Args:
      params: :class:`~adhesive_shell.energy.Params` of batch shape (B,).
      x0: (B, N, 3) starts, sigma, in the dtype to relax in.
      mesh, scene, config: the shell, its energy terms, a
        :class:`~adhesive_shell.optim.SolverConfig` (as
        :func:`~adhesive_shell.solve.relax_batch`; no checks here).
      slots: members relaxed at once (the largest compiled batch; >= 1).
      segment: solver iterations between two looks at the batch (>= 1).

    Returns:
      ``(relaxation, stats)``: a :class:`~adhesive_shell.solve.Relaxation` of
      batch shape (B,), in the order of ``params``, and :class:`BatchStats`.

    Example:
      >>> r, stats = relax_compacted(grid, starts, mesh, PAPER_SCENE, config)  # doctest: +SKIP
      >>> stats.work_share  # doctest: +SKIP
    """
    slots = checks.integer(slots, "slots", minimum=1)
    segment = checks.integer(segment, "segment", minimum=1)
    x0 = jnp.asarray(x0)
    total = x0.shape[0]
    if total == 0:
        raise ValueError("relax_compacted needs at least one shell, got x0 of shape "
                         f"{tuple(x0.shape)}")
    size = slots if total >= slots else min(k for k in ladder(slots) if k >= total)
    waiting = list(range(total))
    member = np.full(size, -1)

    def starts(indices):
        """Start states of ``indices`` padded to the batch size."""
        pad = list(indices) + [indices[-1]] * (size - len(indices))
        chosen = _take(params, pad)
        return chosen, _start(chosen, x0[jnp.asarray(pad)], mesh, scene, config)

    first = waiting[:size]
    del waiting[:size]
    p_batch, state = starts(first)
    member[:len(first)] = first
    finals = [None] * total
    work = capacity = segments = 0
    used = []
    while True:
        before = np.asarray(state.iterations)
        state, out = _segment(p_batch, state, mesh, scene, config, segment)
        segments += 1
        used.append(size)
        after = np.asarray(out.iterations)
        running = member >= 0
        work += int(np.sum((after - before)[running]))
        capacity += size * int(np.max(after - before, initial=0))
        stopped = running & (np.asarray(out.status) >= 0)
        for slot in np.flatnonzero(stopped):
            finals[member[slot]] = jax.tree_util.tree_map(lambda a: a[slot], out)
        member[stopped] = -1
        free = np.flatnonzero(member < 0)
        if waiting and len(free):
            new = waiting[:len(free)]
            del waiting[:len(free)]
            p_new, s_new = starts(new)
            mask = np.zeros(size, bool)
            slots_new = free[:len(new)]
            mask[slots_new] = True
            # Slot j takes the j-th new start.
            order = np.zeros(size, int)
            order[slots_new] = np.arange(len(new))
            p_new, s_new = _take(p_new, order), _take(s_new, order)
            p_batch = _merge(jnp.asarray(mask), p_new, p_batch)
            state = _merge(jnp.asarray(mask), s_new, state)
            member[slots_new] = new
        active = np.flatnonzero(member >= 0)
        if not len(active):
            break
        smaller = [k for k in ladder(slots) if k < size and k >= len(active)]
        if not waiting and smaller:
            size = min(smaller)
            index = list(active) + [active[0]] * (size - len(active))
            p_batch, state = _take(p_batch, index), _take(state, index)
            member = np.concatenate([member[active], np.full(size - len(active), -1)])
    out = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *finals)
    relaxation = _finish(params, out, mesh, scene)
    return relaxation, BatchStats(work=work, capacity=capacity, segments=segments,
                                  sizes=tuple(used))
