"""Does the straight-line disc <-> deep ring band converge at the transition
itself, C_b* = 4.97 (C_s = 300)?

    python studies/mep_cbstar/run.py [--cb 4.97]   # writes studies/mep_cbstar/report.md

Run time: 150 s for the band and 31 s for the sweep (report.md, 2 shared cores).

The same ends, settings and cache as section 2 of studies/mep/run.py (the
sweeps' disc and deep ring relaxed to max|grad E| <= 1e-9; 24 images,
energy-weighted springs 1-10, tol 3e-3, climbing image on below 1e-2, at most
15000 FIRE steps), for one C_b only, so that the band at C_b* can be rerun
without the rest of the mep study (whose earlier 4.97 band was run with climbing
switched on at 0.03 and did not converge).
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np
from common import MEP_CACHE as CACHE  # noqa: E402
from common import MEP_CS as CS  # noqa: E402
from common import MEP_DEEP as DEEP  # noqa: E402
from common import MEP_SWEEP_CB as SWEEP_CB  # noqa: E402
from common import fmt_band, hr, relaxed, run_band  # noqa: E402

import adhesive_shell as a
from adhesive_shell.sweep import phase_diagrams


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cb", type=float, default=4.97)
    ap.add_argument("--images", type=int, default=24)
    ap.add_argument("--max-iterations", type=int, default=DEEP["max_iterations"])
    args = ap.parse_args()
    mesh = a.icosphere(9, 0.75)
    t0 = time.perf_counter()
    sweeps = phase_diagrams([CS], SWEEP_CB, ("down", "up"), mesh=mesh, keep_positions=True,
                            out_dir=os.path.join(CACHE, "sweep"), progress=False)
    t_sweep = time.perf_counter() - t0
    j = int(np.argmin(np.abs(SWEEP_CB - args.cb)))
    xd, ed = relaxed(args.cb, mesh, np.asarray(sweeps["down"].positions[0, j]))
    xr, er = relaxed(args.cb, mesh, np.asarray(sweeps["up"].positions[0, j]))
    b, cached = run_band(f"deep_{args.cb:g}", args.cb, mesh, xd, xr,
                         dict(DEEP, n_images=args.images, max_iterations=args.max_iterations),
                         lambda s: print(s, flush=True))
    lines = ["# The disc <-> deep ring band at C_b*", "",
             "Question: does the straight-line disc <-> deep ring band converge at the "
             "transition itself, C_b* = 4.97 (C_s = 300)?", "",
             f"Command: `python studies/mep_cbstar/run.py --cb {args.cb:g} --images {args.images} "
             f"--max-iterations {args.max_iterations}` "
             f"(settings in its docstring; sweep {t_sweep:.0f} s{', band cached' if cached else ''}). "
             "C_s = 300, N = 812, float64.", "",
             "| C_b | H/R disc, ring | E_ring - E_disc | forward | backward | H/R ts | "
             "ts eigenvalues | converged | wall |", "|---|---|---|---|---|---|---|---|---|",
             f"| {args.cb:g} | {hr(xd, mesh):.4f}, {hr(xr, mesh):.4f} | {er - ed:.4f} | "
             + fmt_band(b) + " |", "", f"Band: {b['message']}", ""]
    common.write_markdown(os.path.join(os.path.dirname(os.path.abspath(__file__)), "report.md"),
                          lines)


if __name__ == "__main__":
    main()
