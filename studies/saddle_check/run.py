"""Are the down sweep's shallow-ring states below the shallow ring's
symmetry-breaking point minima? (The S-curve of studies/s_curve puts them
on an index-2 piece.)

    python studies/saddle_check/run.py      # writes studies/saddle_check/report.md

Run time: not recorded (one sweep of 36 C_b and 3 eigenvalue computations).

C_s = 300, the paper's mesh, the down continuation on C_b = 3 ... 6.5 (step
0.1, as in studies/s_curve/run.py); at C_b = 3.6, 3.8, 4.0 the 3 lowest Hessian
eigenvalues of the swept state (``stability.lowest_modes``, 1000 Lanczos steps).
"""

import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np

import adhesive_shell as a
from adhesive_shell.stability import lowest_modes
from adhesive_shell.sweep import phase_diagrams


def main():
    mesh = a.icosphere(9, 0.75)
    cb = np.round(np.arange(3.0, 6.501, 0.1), 6)
    d = phase_diagrams([300.0], cb, ("down",), mesh=mesh, keep_positions=True,
                       progress=False)["down"]
    lines = ["# Saddles among the down sweep's converged states", "",
             "Question: are the down sweep's shallow-ring states below the shallow ring's "
             "symmetry-breaking point minima?", "",
             "Command: `python studies/saddle_check/run.py`. C_s = 300, N = 812, down sweep on "
             "C_b = 3 ... 6.5 step 0.1 (tol 1e-6), 1000 Lanczos steps per state.", "",
             "| C_b | class | H/R | converged | 3 lowest eigenvalues | residuals |",
             "|---|---|---|---|---|---|"]
    for c in (3.6, 3.8, 4.0):
        j = int(np.argmin(abs(cb - c)))
        m = lowest_modes(a.Params.create(300.0, float(cb[j])), mesh, d.positions[0, j], k=3)
        lines.append(f"| {cb[j]:g} | {d['shape_class'][0, j]} | {d['H_over_R'][0, j]:.4f} | "
                     f"{bool(d['converged'][0, j])} | "
                     + ", ".join(f"{v:.4f}" for v in np.asarray(m.eigenvalues)) + " | "
                     + ", ".join(f"{v:.0e}" for v in np.asarray(m.residuals)) + " |")
        print(lines[-1], flush=True)
    common.write_markdown(os.path.join(os.path.dirname(os.path.abspath(__file__)), "report.md"),
                          lines)


if __name__ == "__main__":
    main()
