"""Worker processes (adhesive_shell.parallel) and the sweeps that use them:
the same numbers as one process, every chunk written, errors raised."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell import parallel


def _square(x):
    return x * x, os.getpid()


def _fail(x):
    raise RuntimeError(f"task {x} failed")


def _fail_one(x):
    if x == 7:
        raise RuntimeError(f"task {x} failed")
    return x


def _slow_square(x):
    time.sleep(0.5)
    return x * x, os.getpid()


def test_run_chunks_hands_every_result_back_once():
    got = {}
    parallel.run_chunks(_square, [(k,) for k in range(5)], 2,
                        lambda k, r: got.setdefault(k, r))
    assert sorted(got) == list(range(5))
    assert [got[k][0] for k in range(5)] == [k * k for k in range(5)]


def test_this_process_and_the_spawned_worker_share_the_tasks():
    """workers=2: one spawned process and this one (while the other starts,
    this one computes), every task once."""
    got = []
    parallel.run_chunks(_slow_square, [(k,) for k in range(12)], 2,
                        lambda k, r: got.append((k, r)))
    assert sorted(k for k, _ in got) == list(range(12))
    assert all(r[0] == k * k for k, r in got)
    pids = {r[1] for _, r in got}
    assert os.getpid() in pids and len(pids) == 2


def test_kept_workers_serve_every_call_in_the_block():
    """Within parallel.keep_workers(2), two run_chunks calls use the same
    spawned process (not one each); after the block a call spawns anew."""
    def spawned(results):
        return {r[1] for r in results} - {os.getpid()}

    first, second, after = [], [], []
    with parallel.keep_workers(2):
        parallel.run_chunks(_slow_square, [(k,) for k in range(8)], 2,
                            lambda k, r: first.append(r))
        parallel.run_chunks(_slow_square, [(k,) for k in range(8)], 2,
                            lambda k, r: second.append(r))
    parallel.run_chunks(_slow_square, [(k,) for k in range(8)], 2, lambda k, r: after.append(r))
    assert len(spawned(first)) == 1 and spawned(first) == spawned(second)
    assert len(spawned(after)) == 1 and spawned(after) != spawned(first)
    assert sorted(r[0] for r in second) == [k * k for k in range(8)]
    with pytest.raises(ValueError, match="workers"):
        with parallel.keep_workers(0):
            pass


def test_one_worker_runs_in_this_process_in_order():
    order = []
    parallel.run_chunks(_square, [(k,) for k in range(3)], 1, lambda k, r: order.append((k, r)))
    assert [k for k, _ in order] == [0, 1, 2] and {r[1] for _, r in order} == {os.getpid()}


def test_a_failing_task_raises_in_the_parent():
    # Both tasks fail; whichever finishes first is raised.
    with pytest.raises(RuntimeError, match="task [12] failed"):
        parallel.run_chunks(_fail, [(1,), (2,)], 2, lambda k, r: None)
    got = []
    with pytest.raises(RuntimeError, match="task 7 failed"):
        parallel.run_chunks(_fail_one, [(k,) for k in (3, 7)], 2, lambda k, r: got.append(r))


def test_run_dynamic_asks_for_each_task_when_a_worker_is_free():
    """run_dynamic: tasks chosen one at a time as a worker frees up, here
    chains whose next task exists only once the one before has finished
    (three chains of three); every task once, each chain in order, in both
    processes, never more running than workers; one worker: in order, here."""
    for workers in (2, 1):
        done, running, most, asked = [], set(), [0], []
        step = {c: 0 for c in range(3)}

        def schedule():
            free = [c for c in step if step[c] < 3 and c not in running]
            asked.append(len(running))
            if not free:
                return None
            c = free[0]
            running.add(c)
            most[0] = max(most[0], len(running))
            return (c, step[c]), (10 * c + step[c],)

        def on_done(key, result):
            c, i = key
            running.discard(c)
            step[c] += 1
            done.append((key, result))

        parallel.run_dynamic(_slow_square if workers == 2 else _square, schedule, workers,
                             on_done)
        assert sorted(k for k, _ in done) == [(c, i) for c in range(3) for i in range(3)]
        assert all(r[0] == (10 * c + i) ** 2 for (c, i), r in done)
        for c in range(3):
            assert [i for (cc, i), _ in done if cc == c] == [0, 1, 2]
        assert most[0] <= workers and max(asked) < workers
        pids = {r[1] for _, r in done}
        assert len(pids) == workers and os.getpid() in pids
    with pytest.raises(RuntimeError, match="task 7 failed"):
        tasks = iter([(0, (3,)), (1, (7,))])
        parallel.run_dynamic(_fail_one, lambda: next(tasks, None), 2, lambda k, r: None)


def test_resolve_workers():
    assert parallel.resolve_workers(None, 100) == parallel.available_cores()
    assert parallel.resolve_workers(8, 3) == 3 and parallel.resolve_workers(1, 3) == 1
    with pytest.raises(ValueError, match="workers"):
        parallel.resolve_workers(0, 3)
    with pytest.raises(ValueError, match="workers"):
        a.phase_diagram([100.0], [5.0], "down", mesh=a.icosphere(1, 0.75), workers=0)


def test_two_workers_give_the_grid_of_one(tmp_path):
    mesh = a.icosphere(2, 0.75)
    cs, cb = [100.0, 300.0, 500.0], [3.0, 6.0, 9.0]
    one = a.phase_diagrams(cs, cb, ("down", "up"), mesh=mesh, workers=1, progress=False)
    two = a.phase_diagrams(cs, cb, ("down", "up"), mesh=mesh, workers=2, out_dir=tmp_path,
                           progress=False)
    for p in ("down", "up"):
        assert two[p]["converged"].all()
        np.testing.assert_allclose(two[p]["E_tot"], one[p]["E_tot"], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(two[p]["index"], one[p]["index"])
        np.testing.assert_array_equal(two[p]["shape_class"], one[p]["shape_class"])
        np.testing.assert_array_equal(two[p]["pushes"], one[p]["pushes"])
    assert len(os.listdir(tmp_path / "chunks")) == 3
    # A rerun loads every chunk the workers wrote.
    again = a.phase_diagrams(cs, cb, ("down", "up"), mesh=mesh, workers=2, out_dir=tmp_path,
                             progress=False)
    np.testing.assert_array_equal(again["up"]["E_tot"], two["up"]["E_tot"])


_ORPHAN_PARENT = '''
import os, sys, time
from adhesive_shell import parallel

def work(path):
    with open(path, "w") as f:
        f.write(str(os.getpid()))
    time.sleep(120)

if __name__ == "__main__":
    tasks = iter([(k, (os.path.join(sys.argv[1], f"task{k}"),)) for k in range(2)])
    parallel.run_dynamic(work, lambda: next(tasks, None), 2, lambda k, r: None)
'''


def _running(pid):
    """Whether process pid runs (not ended, not a zombie), from /proc."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="reads /proc")
def test_a_worker_ends_when_its_parent_is_killed(tmp_path):
    """A parent killed outright (SIGKILL: none of its clean-up runs) leaves
    no worker computing its task for nobody: the worker, in the middle of a
    two-minute task, sees its parent gone and ends (parallel.ORPHAN_POLL)."""
    script = tmp_path / "parent.py"
    script.write_text(_ORPHAN_PARENT)
    parent = subprocess.Popen([sys.executable, str(script), str(tmp_path)])
    try:
        files = [tmp_path / f"task{k}" for k in range(2)]
        deadline = time.monotonic() + 120
        while not all(f.exists() and f.read_text() for f in files):
            assert time.monotonic() < deadline and parent.poll() is None
            time.sleep(0.1)
        pids = {int(f.read_text()) for f in files}
        workers = pids - {parent.pid}
        assert len(workers) == 1 and parent.pid in pids  # one task here, one in the worker
        worker = workers.pop()
        assert _running(worker)
        parent.kill()
        parent.wait()
        deadline = time.monotonic() + 10 * parallel.ORPHAN_POLL + 5
        while _running(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _running(worker)
    finally:
        parent.kill()
        for f in tmp_path.glob("task*"):
            pid = int(f.read_text() or 0)
            if pid and pid != parent.pid and _running(pid):
                os.kill(pid, signal.SIGKILL)
