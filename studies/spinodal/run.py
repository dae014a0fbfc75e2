"""Where does each sweep branch at C_s = 300 stop being a minimum, from the
lowest Hessian eigenvalue?

    python studies/spinodal/run.py        # writes studies/spinodal/report.md

Run time: 572 s (report.md, 2 shared cores).

C_s = 300, paper's mesh. Both continuation branches on C_b = 3.5 ... 6.5 (step
0.1); at every converged point of each branch, the lowest Hessian eigenvalue
(``stability.lowest_modes``, 1000 Lanczos steps, residuals reported). Where
it changes sign along a branch, the branch stops being a minimum there
(linear interpolation): the spinodal, to compare with where the sweep saw the
branch end. States past it that the solver still reported as converged are
saddle points (gradient below tol, a negative curvature direction).
"""

import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np

import adhesive_shell as a
from adhesive_shell.stability import lowest_modes
from adhesive_shell.sweep import phase_diagrams


def main():
    mesh = a.icosphere(9, 0.75)
    cb = np.round(np.arange(3.5, 6.501, 0.1), 6)
    t0 = time.perf_counter()
    runs = phase_diagrams([300.0], cb, ("down", "up"), mesh=mesh, keep_positions=True)
    lines = ["# Spinodals at C_s = 300 from the lowest Hessian eigenvalue", "",
             "Question: where does each sweep branch at C_s = 300 stop being a minimum, from "
             "the lowest Hessian eigenvalue?", "",
             "Command: `python studies/spinodal/run.py`. N = 812, float64, tol 1e-6, 1000 Lanczos "
             "steps per state.", ""]
    for name, want in (("down", ("a", "b")), ("up", ("c", "d"))):
        d = runs[name]
        on = [j for j in range(len(cb)) if d["converged"][0, j] and d["shape_class"][0, j] in want]
        lam, res = [], []
        for j in on:
            m = lowest_modes(a.Params.create(300.0, float(cb[j])), mesh, d.positions[0, j], k=1)
            lam.append(float(m.eigenvalues[0]))
            res.append(float(m.residuals[0]))
        lam, res = np.array(lam), np.array(res)
        cbs = cb[on]
        end = cbs.min() if name == "down" else cbs.max()
        flips = [i for i in range(len(lam) - 1) if np.sign(lam[i]) != np.sign(lam[i + 1])]
        found = []
        for i in flips:
            found.append(cbs[i] - lam[i] * (cbs[i + 1] - cbs[i]) / (lam[i + 1] - lam[i]))
        saddles = [f"{c:g}" for c, v in zip(cbs, lam) if v < 0]
        verdict = (f"the lowest eigenvalue changes sign at C_b = "
                   f"{', '.join(f'{v:.3f}' for v in found)}" if found else
                   f"the lowest eigenvalue stays positive (min {lam.min():.4f}) at every point")
        lines += [f"## {name} branch ({'/'.join(want)} states)", "",
                  f"The sweep's last {'/'.join(want)} point: C_b = {end:g}; {verdict}. "
                  f"Saddle points among the converged states (negative lowest eigenvalue): "
                  f"{', '.join(saddles) if saddles else 'none'}.", "",
                  "| C_b | lowest eigenvalue | residual |", "|---|---|---|"]
        lines += [f"| {c:g} | {v:.5f} | {r:.1e} |" for c, v, r in zip(cbs, lam, res)]
        lines.append("")
        print(name, end, found, saddles, flush=True)
    lines.append(f"Wall time {time.perf_counter() - t0:.0f} s.")
    common.write_markdown(os.path.join(os.path.dirname(os.path.abspath(__file__)), "report.md"),
                          lines)


if __name__ == "__main__":
    main()
