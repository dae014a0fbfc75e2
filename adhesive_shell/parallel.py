"""Every core on one grid, and every host of a job: independent chunks of
work in worker processes, and divided between the processes of a
``jax.distributed`` job.

Contract
--------
``run_chunks(fn, tasks, workers, on_done)`` calls ``fn(*task)`` for every
task, in ``workers`` processes, handing each finished result to
``on_done(k, result)`` in the parent as soon as it arrives (so a sweep writes
each finished chunk at once, and a killed run keeps it). The pool hands out
one task at a time to whichever worker is free (dynamic load balancing: the
rows of a phase diagram differ several-fold in cost). ``workers == 1`` calls
``fn`` in this process, in order, with nothing spawned.
``run_dynamic(fn, schedule, workers, on_done)`` is the same pool for work
whose next tasks depend on the results so far: ``schedule()`` is asked for
a task each time a worker is free (fit's race between its starts).
A worker whose parent has died (killed outright, no clean-up run) ends
itself within :data:`ORPHAN_POLL` seconds instead of finishing its task.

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
chunk is computed in this process.

This process works too: ``workers`` = K spawns K - 1 processes, and this
process takes tasks from the same queue while they start, so that no core
waits for the spawned interpreters to import and compile, and this
process's own compiled programs serve. Its results are a worker's bit for
bit (the same programs and XLA flags). The measured speed-ups are in
benchmarks/results/RESULTS.md ("Workers", "Whole machine").

Jobs of several processes (docs/guide/distributed.md): after
:func:`initialize` (``jax.distributed.initialize`` with CPU collectives),
``run_chunks`` in process i of P computes the tasks i, i + P, ... and gathers
every process's results to every process; :func:`agree` gives all processes
process 0's list of the work left, and :func:`is_main_process` says which one
writes the outputs. Static round-robin, because JAX's public collectives
offer no shared queue; the local workers still balance dynamically.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import multiprocessing
import os
import pickle
import queue
import threading
import time

import numpy as np

from . import checks

__all__ = ["available_cores", "initialize", "is_main_process", "keep_workers",
           "process_group", "resolve_workers", "run_chunks", "run_dynamic"]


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


#: The spawned workers kept by :func:`keep_workers`: (pool, size), or None.
_KEPT = None


@contextlib.contextmanager
def keep_workers(workers: int):
    """Within the block, :func:`run_chunks` calls of at most ``workers``
    share one set of ``workers - 1`` spawned processes instead of spawning
    their own (for work in rounds, such as the race between
    :func:`~adhesive_shell.fitting.fit`'s starts: each spawn costs an
    interpreter's start and its compilations). Outside a block, or nested in
    one, it does nothing more."""
    global _KEPT
    workers = checks.integer(workers, "workers", minimum=1)
    if workers <= 1 or _KEPT is not None:
        yield
        return
    pool = _new_pool(workers - 1)
    _KEPT = (pool, workers - 1)
    try:
        yield
    finally:
        _KEPT = None
        pool.shutdown(wait=True, cancel_futures=True)


def _new_pool(helpers: int):
    """``helpers`` spawned worker processes with this process's float64
    setting, each watching that this process lives (:data:`ORPHAN_POLL`)."""
    import jax

    return concurrent.futures.ProcessPoolExecutor(
        max_workers=helpers, mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker, initargs=(bool(jax.config.jax_enable_x64), os.getpid()))


#: Seconds between a worker's checks that the process that spawned it still
#: runs. A parent killed outright (SIGKILL, or SIGTERM's default, which runs
#: no clean-up) cannot stop its workers, and a worker would otherwise finish
#: its task, a whole round of a fit's start or a row of a sweep, for nobody,
#: holding a core: so a worker whose parent has gone ends itself.
ORPHAN_POLL = 1.0


def _init_worker(x64: bool, parent: int):
    import jax

    jax.config.update("jax_enable_x64", bool(x64))
    threading.Thread(target=_end_with, args=(parent,), daemon=True,
                     name="adhesive_shell-parent").start()


def _end_with(parent: int):
    """End this worker once ``parent`` is no longer its parent (it has
    died, and the worker was handed to another)."""
    while os.getppid() == parent:
        time.sleep(ORPHAN_POLL)
    os._exit(1)


def initialize(coordinator_address: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, **options) -> tuple[int, int]:
    """Join a job of several JAX processes (this machine's or other hosts'):
    :func:`jax.distributed.initialize` with the same arguments, after
    choosing the CPU backend's collectives (gloo), which the gathering of the
    results needs on CPU hosts. With no arguments JAX detects the cluster
    (SLURM, Open MPI, ...); otherwise give all three (``coordinator_address``
    "host:port" of process 0). Call it once per process, before any JAX
    computation. Returns :func:`process_group`.

    Example (two processes on this machine, each running)::

        parallel.initialize("127.0.0.1:12345", num_processes=2, process_id=i)
        study = a.branch_study(cs, cb, out_dir="shared/dir")  # rows split, results on both
    """
    import jax

    given = [v is not None for v in (coordinator_address, num_processes, process_id)]
    if any(given) and not all(given):
        raise ValueError(f"give coordinator_address, num_processes and process_id together "
                         f"(or none, for the cluster's auto-detection), got "
                         f"coordinator_address={coordinator_address!r}, "
                         f"num_processes={num_processes!r}, process_id={process_id!r}")
    if all(given):
        num_processes = checks.integer(num_processes, "num_processes", minimum=1)
        process_id = checks.integer(process_id, "process_id", minimum=0,
                                    maximum=num_processes - 1)
        if not isinstance(coordinator_address, str) or ":" not in coordinator_address:
            raise ValueError(f"coordinator_address must be 'host:port', got "
                             f"coordinator_address={coordinator_address!r}")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address, num_processes, process_id, **options)
    return process_group()


def process_group() -> tuple[int, int]:
    """``(index, count)``: this process's place in its JAX job, ``(0, 1)`` for
    a process on its own (:func:`initialize` not called)."""
    import jax

    return int(jax.process_index()), int(jax.process_count())


def is_main_process() -> bool:
    """True in process 0 of the job (the one that writes a job's outputs),
    and in a process on its own."""
    return process_group()[0] == 0


def _allgather_bytes(payload: bytes) -> list:
    """Every process's ``payload``, in process order, on every process (two
    ``process_allgather`` calls: the lengths, then the padded bytes)."""
    from jax.experimental import multihost_utils

    sizes = np.asarray(multihost_utils.process_allgather(np.array([len(payload)], np.int32)))
    buffer = np.zeros(int(sizes.max()), np.uint8)
    buffer[:len(payload)] = np.frombuffer(payload, np.uint8)
    gathered = np.asarray(multihost_utils.process_allgather(buffer))
    return [gathered[i, :int(n)].tobytes() for i, n in enumerate(sizes.reshape(-1))]


def agree(values):
    """Process 0's ``values`` (a list of ints, e.g. the chunks still to
    compute) on every process of the job, so that all divide the same work
    (a process that looked at the chunk files later could see more of them
    finished). Returns ``values`` unchanged for a process on its own."""
    if process_group()[1] == 1:
        return list(values)
    payload = pickle.dumps([int(v) for v in values]) if is_main_process() else b""
    return pickle.loads(_allgather_bytes(payload)[0])


def run_chunks(fn, tasks, workers: int, on_done, on_gathered=None) -> None:
    """``on_done(k, fn(*tasks[k]))`` for every k, in ``workers`` processes
    (module docstring). ``fn`` and the tasks must be picklable (module-level
    functions, arrays, dataclasses). An exception in a task is raised here,
    after the pool has been shut down.

    In a job of several JAX processes (:func:`initialize`), every process
    calls this with the same tasks; process i computes the tasks
    k = i, i + P, i + 2P, ... (P processes; in ``workers`` local processes),
    ``on_done`` is called for those as they finish, and then every process's
    results are gathered to every process, ``on_gathered(k, result)`` (default
    ``on_done``) called for the others' tasks. A task that raised in any
    process is raised in all of them, after the gathering."""
    tasks = list(tasks)
    index, count = process_group()
    if count > 1:
        mine = list(range(index, len(tasks), count))
        results, error = {}, None

        def own(i, result):
            results[mine[i]] = result
            on_done(mine[i], result)

        try:
            _run_local(fn, [tasks[k] for k in mine], workers, own)
        except Exception as err:  # noqa: BLE001 - re-raised below, in every process
            error = err
        payload = pickle.dumps((results, None if error is None else
                                f"{type(error).__name__}: {error}"))
        others = [pickle.loads(b) for b in _allgather_bytes(payload)]
        if error is not None:
            raise error
        failed = [f"process {i}: {e}" for i, (_, e) in enumerate(others) if e is not None]
        if failed:
            raise RuntimeError("a task failed in another process of the job: "
                               + "; ".join(failed))
        for i, (part, _) in enumerate(others):
            if i != index:
                for k in sorted(part):
                    (on_gathered or on_done)(k, part[k])
        return
    _run_local(fn, tasks, workers, on_done)


def _pool(helpers: int):
    """``helpers`` spawned processes: :func:`keep_workers`' pool where it
    has as many (left running), else a new pool for the block."""
    if _KEPT is not None and _KEPT[1] >= helpers:
        return contextlib.nullcontext(_KEPT[0])
    return _new_pool(helpers)


def run_dynamic(fn, schedule, workers: int, on_done) -> None:
    """Tasks chosen when a worker is free, for work whose next tasks depend
    on the results so far: each time one of the ``workers`` is free,
    ``schedule()`` gives the next task, ``(key, args)``, or None where it
    has none to give now; ``on_done(key, fn(*args))`` is called here as each
    task finishes, and ``schedule`` is asked again. Ends when no task runs
    and ``schedule`` gives None. ``workers == 1``: in this process, one
    task after another; else this process (a thread of it) and
    ``workers - 1`` spawned ones (:func:`keep_workers`' where kept), each
    given one task at a time, so that a task is chosen only once a worker
    can start it. An exception in a task is raised here. In a job of several
    JAX processes each process runs all of its own tasks (nothing is divided
    between them).

    Used by the race between :func:`~adhesive_shell.fitting.fit`'s starts:
    a start's next round runs on a free worker before the round's decision
    (which waits for the slowest start), instead of that worker waiting."""
    if workers <= 1:
        while (task := schedule()) is not None:
            on_done(task[0], fn(*task[1]))
        return
    with _pool(workers - 1) as pool, concurrent.futures.ThreadPoolExecutor(
            1, thread_name_prefix="adhesive_shell-here") as here:
        # JAX releases the interpreter lock while a program runs, so the
        # thread computes while this one waits for the spawned workers.
        free = {here: 1, pool: workers - 1}
        running = {}

        def fill():
            for executor in (here, pool):
                while free[executor] and (task := schedule()) is not None:
                    running[executor.submit(fn, *task[1])] = (task[0], executor)
                    free[executor] -= 1

        try:
            fill()
            while running:
                done, _ = concurrent.futures.wait(
                    running, return_when=concurrent.futures.FIRST_COMPLETED)
                for future in done:
                    key, executor = running.pop(future)
                    free[executor] += 1
                    on_done(key, future.result())
                fill()
        except BaseException:
            for future in running:
                future.cancel()
            raise


def _run_local(fn, tasks, workers: int, on_done) -> None:
    """:func:`run_chunks` within this process and its own workers: this
    process is one of the ``workers`` (a thread of it takes tasks from the
    queue), beside ``workers - 1`` spawned ones (module docstring)."""
    if workers <= 1 or len(tasks) <= 1:
        for k, task in enumerate(tasks):
            on_done(k, fn(*task))
        return
    pending = list(range(len(tasks)))
    lock = threading.Lock()
    finished = queue.Queue()   # (k, result, error), from the thread and the workers

    def take():
        with lock:
            return pending.pop(0) if pending else None

    def here():
        # JAX releases the interpreter lock while a program runs, so this
        # thread computes while the main thread hands tasks to the workers.
        while (k := take()) is not None:
            try:
                finished.put((k, fn(*tasks[k]), None))
            except BaseException as err:  # noqa: BLE001 - raised in the main thread
                finished.put((k, None, err))
                return

    helpers = min(workers, len(tasks)) - 1
    with _pool(helpers) as pool:
        running = set()

        def submit():
            # Two tasks queued per spawned worker, so that none waits for
            # the next while the main thread is busy in on_done.
            while len(running) < 2 * helpers and (k := take()) is not None:
                future = pool.submit(fn, *tasks[k])
                running.add(future)
                future.add_done_callback(lambda f, k=k: finished.put(
                    (k, None, f.exception()) if f.exception() else (k, f.result(), None)))

        thread = threading.Thread(target=here, name="adhesive_shell-chunks", daemon=True)
        thread.start()
        try:
            submit()
            for _ in range(len(tasks)):
                k, result, error = finished.get()
                if error is not None:
                    raise error
                running = {f for f in running if not f.done()}
                on_done(k, result)
                submit()
        except BaseException:
            with lock:
                pending.clear()
            for future in running:
                future.cancel()
            raise
        finally:
            thread.join()
