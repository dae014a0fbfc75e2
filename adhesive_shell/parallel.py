"""Every core on one grid: independent chunks of work in worker processes.

Contract
--------
``run_chunks(fn, tasks, workers, on_done)`` calls ``fn(*task)`` for every
task, in ``workers`` processes, handing each finished result to
``on_done(k, result)`` in the parent as soon as it arrives (so a sweep writes
each finished chunk at once, and a killed run keeps it). The pool hands out
one task at a time to whichever worker is free (dynamic load balancing: the
rows of a phase diagram differ several-fold in cost). ``workers == 1`` calls
``fn`` in this process, in order, with nothing spawned.

Decision: processes, not threads or XLA host devices. A relaxation is a
``while_loop`` of small kernels whose run time is dispatch and one core's
arithmetic; XLA's CPU backend gives one program one stream of work, and a
process per core is the one mechanism that runs several such loops at once
without sharing an interpreter lock or a device queue. Each worker is started
with ``spawn`` (a forked JAX runtime is unsafe), imports the package and
keeps the parent's float64 setting and XLA flags. Decision: the workers keep
XLA's default threading rather than one thread each: with one thread the
linear algebra sums in another order, and the grid's E_tot then differ from
one process's by up to 1.4e-11 (measured on tests/test_parallel.py's grid),
where with the same flags they agree exactly. The price is that K workers
share the cores with XLA's threads: the speed-up measured with these
settings, 1.15 for 4 rows on 2 cores, is in benchmarks/results/RESULTS.md
("Workers"). Each
worker compiles its own programs once (seconds), which is why a single
chunk is computed in this process. The measured speed-up is in benchmarks/results/RESULTS.md
("Workers").
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os

from . import checks

__all__ = ["available_cores", "resolve_workers", "run_chunks"]


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS
    reports one, else ``os.cpu_count()``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def resolve_workers(workers, n_tasks: int) -> int:
    """How many processes to use: ``workers`` (>= 1), or by default (None)
    every available core, never more than there are tasks."""
    if workers is None:
        workers = available_cores()
    else:
        workers = checks.integer(workers, "workers", minimum=1)
    return max(1, min(workers, n_tasks))


def _init_worker(x64: bool):
    import jax

    jax.config.update("jax_enable_x64", bool(x64))


def run_chunks(fn, tasks, workers: int, on_done) -> None:
    """``on_done(k, fn(*tasks[k]))`` for every k, in ``workers`` processes
    (module docstring). ``fn`` and the tasks must be picklable (module-level
    functions, arrays, dataclasses). An exception in a task is raised here,
    after the pool has been shut down."""
    tasks = list(tasks)
    if workers <= 1 or len(tasks) <= 1:
        for k, task in enumerate(tasks):
            on_done(k, fn(*task))
        return
    import jax

    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(
            max_workers=workers, mp_context=context, initializer=_init_worker,
            initargs=(bool(jax.config.jax_enable_x64),)) as pool:
        futures = {pool.submit(fn, *task): k for k, task in enumerate(tasks)}
        try:
            for future in concurrent.futures.as_completed(futures):
                on_done(futures[future], future.result())
        except BaseException:
            for future in futures:
                future.cancel()
            raise
