"""One phase diagram as a job of 1, 2 and 3 JAX processes on this machine.

    python benchmarks/distributed.py        # writes the "Processes (jax.distributed)"
                                            # section of benchmarks/results/RESULTS.md (~6 min)
    python benchmarks/distributed.py --cs 100,200 --cb 3:6:1   # quicker

Each job is `adhesive-shell phase-diagram --protocol up` (both continuation
branches, every state checked) on the paper's mesh, one chunk per C_s row,
started as P processes with --coordinator 127.0.0.1:PORT --num-processes P
--process-id i (jax.distributed, CPU collectives by gloo), fresh
--out each time. Measured per P: the wall time of the whole job, from
starting the processes to the last one's exit, and the overhead: the same
job run again on its finished chunks (start, join, agree on the work, gather
nothing, write), so the time of starting and joining P interpreters. The
process counts are interleaved (1, 2, 3, 1, 2, 3, ...) so each gets the same
machine; medians. Every job's phase.npz is compared with the first
one-process job's (E_tot to 1e-12).
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import socket
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _report  # noqa: E402  (float64, the package on sys.path)
import numpy as np  # noqa: E402

from adhesive_shell import parallel  # noqa: E402


def _port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def job(n, out, cs, cb):
    """Wall seconds of one job of n processes writing into out."""
    port = _port()
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    argv = [sys.executable, "-m", "adhesive_shell.cli", "phase-diagram", "--cs", cs, "--cb", cb,
            "--protocol", "up", "--max-iterations", "50000", "--no-progress", "--out", out]
    if n > 1:
        argv += ["--coordinator", f"127.0.0.1:{port}", "--num-processes", str(n)]
    t0 = time.perf_counter()
    procs = [subprocess.Popen(argv + (["--process-id", str(i)] if n > 1 else []), env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for i in range(n)]
    outputs = [p.communicate()[0] for p in procs]
    wall = time.perf_counter() - t0
    for p, text in zip(procs, outputs):
        if p.returncode != 0:
            raise RuntimeError(f"a process of the {n}-process job failed:\n{text[-3000:]}")
    return wall


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cs", default="100,200,300,400,500,600")
    ap.add_argument("--cb", default="2:8:0.5")
    ap.add_argument("--processes", default="1,2,3")
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args(argv)
    counts = [int(v) for v in args.processes.split(",")]
    work = tempfile.mkdtemp(prefix="distributed-")
    walls = {n: [] for n in counts}
    overhead = {n: [] for n in counts}
    reference, diff = None, 0.0
    try:
        for r in range(args.repeats):
            for n in counts:
                out = os.path.join(work, f"p{n}-{r}")
                walls[n].append(job(n, out, args.cs, args.cb))
                overhead[n].append(job(n, out, args.cs, args.cb))   # every chunk finished
                with np.load(os.path.join(out, "phase.npz")) as f:
                    e = np.array(f["E_tot"])
                if reference is None:
                    reference = e
                diff = max(diff, float(np.nanmax(np.abs(e - reference))))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    med = {n: float(np.median(walls[n])) for n in counts}
    over = {n: float(np.median(overhead[n])) for n in counts}
    base = med[counts[0]]
    rows = len(args.cs.split(","))
    lines = ["## Processes (jax.distributed)", "",
             f"Command: `python benchmarks/distributed.py --cs {args.cs} --cb {args.cb} "
             f"--processes {args.processes} --repeats {args.repeats}` ({platform.machine()}, "
             f"{parallel.available_cores()} cores, shared). `adhesive-shell phase-diagram "
             f"--protocol up` (both branches, every state checked) for {rows} C_s rows on "
             f"C_b = {args.cb}, the paper's mesh, one chunk per row, as a job of P processes "
             "on the loopback address. Wall time from starting the processes to the last "
             "one's exit (each compiles its own programs); overhead: the same job rerun on "
             "its finished chunks (starting and joining P interpreters, agreeing on the work, "
             "writing the outputs).", "",
             "| processes | wall s (median) | speed-up | overhead s (median) |",
             "|---|---|---|---|"]
    for n in counts:
        lines.append(f"| {n} | {med[n]:.1f} | {base / med[n]:.2f} | {over[n]:.1f} |")
    lines += ["", f"- Largest |E_tot| difference from the first one-process job: {diff:.2g} eps.",
              f"- {rows} rows divided round-robin: with P processes each computes about "
              f"{rows}/P rows; more processes than cores share the cores."]
    _report.write_section("RESULTS.md", "Processes (jax.distributed)", lines)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
