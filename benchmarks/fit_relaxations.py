#!/usr/bin/env python
"""Does the preconditioner speed up a fit's warm relaxations? A fit's trial
step relaxes from the accepted minimum at constants a few percent away (and
while the model misses the data, also from the seeded start). The one from
the seeded start is plain L-BFGS (``precondition="none"``), because from
there the preconditioned run can reach another branch; this measures the
warm one both ways, the measurement behind ``fitting.WARM_PRECONDITION``
(the warm relaxations preconditioned).

    python benchmarks/fit_relaxations.py        # ~2 min on 2 cores

For states a fit passes through on the paper's mesh (N = 812): relax at
(C_s, C_b) plainly to 1e-9, then from there at (f C_s, C_b / f) to the fit's
tolerance 1e-8, plain and preconditioned, ``--repeats`` times each (the
first call of each compiles and is left out). Reported: the median wall
time of each, their ratio, whether both converged, and the largest
difference of the two relaxed shapes (sigma): the same minimum where it is
of the order of the tolerance.

Writes the section "Fit's warm relaxations" of benchmarks/results/RESULTS.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _report  # noqa: E402  (float64, the package on sys.path)
import numpy as np  # noqa: E402

import adhesive_shell as a  # noqa: E402
from adhesive_shell.implicit import equilibrium  # noqa: E402

#: (C_s, C_b, f): a disc, a ring, the 3-ridge polygon of Figure 2 and the
#: state the disc fit's start from (100, 1.1) runs off to
#: (benchmarks/fit_time.py).
STATES = [(120.0, 5.0, 1.02), (150.0, 2.0, 1.02), (100.0, 1.1, 1.02), (921.7, 0.2175, 1.05)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    mesh = a.icosphere(9, 0.75)
    rows = []
    for cs, cb, f in STATES:
        x, ok = equilibrium(a.Params.create(cs, cb), mesh, tol=1e-9, precondition="none")
        p = a.Params.create(cs * f, cb / f)
        got = {}
        for pre in ("none", "auto"):
            times = []
            for k in range(args.repeats + 1):
                t = time.perf_counter()
                y, ok = equilibrium(p, mesh, x0=x, tol=1e-8, precondition=pre)
                y = np.asarray(y)
                if k:
                    times.append(time.perf_counter() - t)
            got[pre] = (float(np.median(times)), bool(ok), y)
        diff = float(np.abs(got["none"][2] - got["auto"][2]).max())
        rows.append((cs, cb, f, got["none"][:2], got["auto"][:2], diff))
        print(rows[-1], flush=True)
    lines = ["## Fit's warm relaxations", "",
             f"Command: `python benchmarks/fit_relaxations.py --repeats {args.repeats}`. "
             f"{_report.machine_line()}", "",
             "From the relaxed shape at (C_s, C_b) to the minimum at (f C_s, C_b / f), "
             "tolerance 1e-8, the paper's mesh (N = 812); median wall time of "
             f"{args.repeats} calls after the compiling one.", "",
             "| from (C_s, C_b) | f | plain s | preconditioned s | preconditioned / plain | "
             "both converged | max difference of the shapes (sigma) |",
             "|---|---|---|---|---|---|---|"]
    for cs, cb, f, plain, pre, diff in rows:
        lines.append(f"| ({cs:g}, {cb:g}) | {f:g} | {plain[0]:.3f} | {pre[0]:.3f} | "
                     f"{pre[0] / plain[0]:.2f} | {'yes' if plain[1] and pre[1] else 'no'} | "
                     f"{diff:.1e} |")
    _report.write_section("RESULTS.md", "Fit's warm relaxations", lines)


if __name__ == "__main__":
    main()
