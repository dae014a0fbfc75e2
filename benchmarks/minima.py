"""What the sweeps' minimum check costs: one row of both continuation
branches with ``check_minima=False`` and ``True``, side by side.

    python benchmarks/minima.py            # writes the "Minimum check" section of
                                           # benchmarks/results/RESULTS.md (~5 min)
    python benchmarks/minima.py --repeats 1 --cb 2:8:0.5   # quicker

The row: C_s = 300 on C_b = 2:8:0.25 (``--cb``), the paper's mesh (N = 812,
float64, tol 1e-6, at most 50000 iterations), ``phase_diagrams(...,
("down", "up"))``, which runs three continuations (down, up from down's end,
up from a fresh start). One unmeasured run of each compiles; then the two are
interleaved ``--repeats`` times (off, on, off, on, ...) in one process, so
each gets the same machine, and the medians of wall and process CPU time are
reported with their ratio. Also: how many states the check pushed off a
saddle, how many it left saddles, how many it could not decide.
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
from adhesive_shell.sweep import parse_values  # noqa: E402


def run(cs, cb, mesh, check):
    t0, c0 = time.perf_counter(), time.process_time()
    runs = a.phase_diagrams([cs], cb, ("down", "up"), mesh=mesh, max_iterations=50000,
                            check_minima=check, progress=False)
    return time.perf_counter() - t0, time.process_time() - c0, runs


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cs", type=float, default=300.0)
    ap.add_argument("--cb", default="2:8:0.25")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    mesh = a.icosphere(9, 0.75)
    cb = parse_values(args.cb, "--cb")
    for check in (False, True):   # compile
        run(args.cs, cb, mesh, check)
    times = {False: [], True: []}
    last = {}
    for _ in range(args.repeats):
        for check in (False, True):
            wall, cpu, runs = run(args.cs, cb, mesh, check)
            times[check].append((wall, cpu))
            last[check] = runs
    med = {k: np.median(np.asarray(v), axis=0) for k, v in times.items()}
    on = last[True]
    lines = ["## Minimum check", "",
             f"Command: `python benchmarks/minima.py --cb {args.cb} --repeats {args.repeats}` "
             f"({platform.machine()}, {os.cpu_count()} cores, shared). One row, C_s = "
             f"{args.cs:g} on C_b = {args.cb} ({len(cb)} values), both branches (three "
             "continuations, N = 812, float64), interleaved off/on in one process after one "
             "compiling run of each; medians.", "",
             "| check_minima | wall s | process CPU s |", "|---|---|---|",
             f"| False | {med[False][0]:.1f} | {med[False][1]:.1f} |",
             f"| True | {med[True][0]:.1f} | {med[True][1]:.1f} |",
             f"| ratio True / False | {med[True][0] / med[False][0]:.2f} | "
             f"{med[True][1] / med[False][1]:.2f} |", ""]
    for p in ("down", "up"):
        d = on[p]
        lines.append(f"- `{p}` with the check: {int(d['converged'].sum())}/{d['converged'].size} "
                     f"verified minima, {int((d['pushes'] > 0).sum())} pushed off a saddle, "
                     f"{int((d['index'] > 0).sum())} left saddles, "
                     f"{int((d['converged'] & ~d['eigen_decided']).sum())} undecided; lowest "
                     f"eigenvalue {np.nanmin(d['lowest_eigenvalue']):.3g} to "
                     f"{np.nanmax(d['lowest_eigenvalue']):.3g} eps/sigma^2.")
    plain = last[False]
    for p in ("down", "up"):
        moved = np.abs(plain[p]["H_over_R"] - on[p]["H_over_R"]) > 1e-3
        lines.append(f"- `{p}`: H/R differs by more than 1e-3 from the unchecked branch at C_b = "
                     + (", ".join(f"{v:g}" for v in cb[moved[0]]) or "none") + ".")
    _report.write_section("RESULTS.md", "Minimum check", lines)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
