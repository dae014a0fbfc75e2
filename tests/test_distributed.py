"""A phase diagram as one job of several JAX processes (jax.distributed on
the loopback address, CPU collectives by gloo): the rows divided between the
processes, the result identical to one process's, and a job killed mid-run
finished by a rerun that computes only what was lost."""

import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell import cli, parallel

CS, CB = [100.0, 200.0, 300.0, 400.0, 500.0, 600.0], [3.0, 9.0]
ARGS = ["phase-diagram", "--cs", ",".join(f"{v:g}" for v in CS),
        "--cb", ",".join(f"{v:g}" for v in CB), "--protocol", "up", "--nu", "2", "--no-progress"]


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(n, out):
    """n processes of one job, each `adhesive-shell phase-diagram ... --process-id i`."""
    port = _free_port()
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return [subprocess.Popen([sys.executable, "-m", "adhesive_shell.cli", *ARGS, "--out", str(out),
                              "--coordinator", f"127.0.0.1:{port}", "--num-processes", str(n),
                              "--process-id", str(i)],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True)
            for i in range(n)]


def _finish(procs, timeout=300):
    outputs = []
    for p in procs:
        out, _ = p.communicate(timeout=timeout)
        outputs.append(out)
    for p, out in zip(procs, outputs):
        assert p.returncode == 0, out[-3000:]
    return outputs


@pytest.fixture(scope="module")
def one_process():
    """The same grid in this one process (the Python API, the CLI's settings)."""
    return a.phase_diagram(CS, CB, "up", mesh=a.icosphere(2, 0.75), progress=False)


def _same(path, reference):
    with np.load(path) as f:
        assert f["C_s"].tolist() == CS
        for name in ("E_tot", "E_s", "E_b", "W", "H_over_R", "max_grad"):
            np.testing.assert_allclose(f[name], reference[name], rtol=0, atol=1e-12, err_msg=name)
        for name in ("converged", "index", "pushes", "shape_class", "start", "minima_found"):
            np.testing.assert_array_equal(f[name], reference[name], err_msg=name)


def test_a_killed_job_of_three_is_finished_by_a_rerun_of_two(tmp_path, one_process):
    """Three processes; process 1 (rows 1 and 4) is killed as soon as its first
    chunk file exists, and the others with it (they would wait for it). A job
    of two processes then divides the chunks that are missing between its
    two processes: the chunk files that survived are not rewritten, and the
    result is one process's."""
    procs = _start(3, tmp_path)
    chunks = tmp_path / "chunks"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        if chunks.is_dir() and any(n.endswith("-0001.npz") for n in os.listdir(chunks)):
            break
        assert procs[1].poll() is None, procs[1].communicate()[0][-3000:]
        time.sleep(0.02)
    else:
        pytest.fail("process 1 wrote no chunk")
    for p in (procs[1], procs[0], procs[2]):
        p.send_signal(signal.SIGKILL)
    for p in procs:
        p.communicate()
    assert not (tmp_path / "phase.npz").exists()
    before = {n: os.stat(chunks / n).st_mtime_ns for n in os.listdir(chunks)
              if n.endswith(".npz")}
    assert any(n.endswith("-0001.npz") for n in before) and len(before) < len(CS)
    outputs = _finish(_start(2, tmp_path))
    _same(tmp_path / "phase.npz", one_process)
    after = {n: os.stat(chunks / n).st_mtime_ns for n in os.listdir(chunks)}
    assert len(after) == len(CS)
    assert all(after[n] == t for n, t in before.items())   # loaded, not recomputed
    # Process 0 wrote the outputs, process 1 said it left them to process 0.
    assert "wrote" in outputs[0] and "process 0 writes" in outputs[1]


@pytest.mark.parametrize("argv, match", [
    (["--coordinator", "127.0.0.1:1"], "go together"),
    (["--num-processes", "2", "--process-id", "0"], "go together"),
    (["--coordinator", "localhost", "--num-processes", "2", "--process-id", "0"], "host:port"),
    (["--coordinator", "127.0.0.1:1", "--num-processes", "2", "--process-id", "2"],
     "process_id"),
])
def test_a_half_given_job_layout_is_bad_input(tmp_path, capsys, argv, match):
    assert cli.main([*ARGS, "--out", str(tmp_path), *argv]) == cli.EXIT_BAD_INPUT
    assert match in capsys.readouterr().err


def test_initialize_checks_its_arguments_before_joining():
    with pytest.raises(ValueError, match="together"):
        parallel.initialize("127.0.0.1:1")
    with pytest.raises(ValueError, match="num_processes"):
        parallel.initialize("127.0.0.1:1", 0, 0)


def test_alone_a_process_is_the_main_one_of_one():
    assert parallel.process_group() == (0, 1) and parallel.is_main_process()
    assert parallel.agree([3, 1, 2]) == [3, 1, 2]
