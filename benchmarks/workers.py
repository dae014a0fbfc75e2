"""One worker process against several on the same rows of a phase diagram.

    python benchmarks/workers.py                  # writes the "Workers" section of
                                                  # benchmarks/results/RESULTS.md (~6 min)
    python benchmarks/workers.py --cs 200,300 --cb 3:7:0.5   # quicker

Both continuation branches (``phase_diagrams(..., ("down", "up"))``, every
state checked to be a minimum) on the paper's mesh (N = 812, float64, tol
1e-6, at most 50000 iterations), one chunk per C_s row, with
``workers=1`` (this process, XLA's default threads) and ``workers=K`` (K
spawned processes, XLA's default threads). Interleaved (1, K, 1, K, ...) in one
run so both get the same machine; wall-clock medians, the ratio, and the
largest |E_tot| difference between the two (they must agree to round-off).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _report  # noqa: E402  (float64, the package on sys.path)
import numpy as np  # noqa: E402

import adhesive_shell as a  # noqa: E402
from adhesive_shell import parallel  # noqa: E402
from adhesive_shell.sweep import parse_values  # noqa: E402


def run(cs, cb, mesh, workers):
    t0 = time.perf_counter()
    runs = a.phase_diagrams(cs, cb, ("down", "up"), mesh=mesh, max_iterations=50000,
                            workers=workers, progress=False)
    return time.perf_counter() - t0, runs


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cs", default="100,200,300,500")
    ap.add_argument("--cb", default="2:12:0.25")
    ap.add_argument("--workers", type=int, default=parallel.available_cores())
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args(argv)
    mesh = a.icosphere(9, 0.75)
    cs, cb = parse_values(args.cs, "--cs"), parse_values(args.cb, "--cb")
    run(cs[:1], cb[:2], mesh, 1)   # compile this process's programs
    times = {1: [], args.workers: []}
    last = {}
    for _ in range(args.repeats):
        for k in (1, args.workers):
            wall, runs = run(cs, cb, mesh, k)
            times[k].append(wall)
            last[k] = runs
    med = {k: float(np.median(v)) for k, v in times.items()}
    diff = max(float(np.nanmax(np.abs(last[1][p]["E_tot"] - last[args.workers][p]["E_tot"])))
               for p in ("down", "up"))
    same = all(np.array_equal(last[1][p]["shape_class"], last[args.workers][p]["shape_class"])
               for p in ("down", "up"))
    speedup = med[1] / med[args.workers]
    lines = ["## Workers", "",
             f"Command: `python benchmarks/workers.py --cs {args.cs} --cb {args.cb} --workers "
             f"{args.workers} --repeats {args.repeats}` ({platform.machine()}, "
             f"{parallel.available_cores()} cores, shared). Both branches of {len(cs)} C_s rows "
             f"on C_b = {args.cb} ({len(cb)} values), every state checked, one chunk per row; "
             "the K-worker runs include starting the processes and their compilations.", "",
             "| workers | wall s (median) |", "|---|---|",
             f"| 1 | {med[1]:.1f} |", f"| {args.workers} | {med[args.workers]:.1f} |",
             f"| speed-up | {speedup:.2f} |", "",
             f"- Largest |E_tot| difference between the two: {diff:.2g} eps; shape classes "
             f"{'identical' if same else 'DIFFER'}.",
             f"- Parallel efficiency {speedup / args.workers:.0%} on {args.workers} workers "
             "(speed-up / workers). The K-worker time includes starting K interpreters and "
             "compiling in each; the workers keep XLA's default threads (identical numbers), "
             "so on K cores K workers share them with those threads."]
    _report.write_section("RESULTS.md", "Workers", lines)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
