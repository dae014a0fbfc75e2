"""Are the down sweep's shallow-ring states below the shallow ring's
symmetry-breaking point minima? (issue 8; the S-curve of s_curve.py puts them
on an index-2 piece.)

    python benchmarks/saddle_check.py      # writes benchmarks/saddle_check.md

C_s = 300, the paper's mesh, the down continuation on C_b = 3 ... 6.5 (step
0.1, as in s_curve.py); at C_b = 3.6, 3.8, 4.0 the 3 lowest Hessian
eigenvalues of the swept state (``stability.lowest_modes``, 1000 Lanczos steps).
"""

import _report
import numpy as np

import adhesive_shell as a
from adhesive_shell.stability import lowest_modes
from adhesive_shell.sweep import phase_diagrams


def main():
    mesh = a.icosphere(9, 0.75)
    cb = np.round(np.arange(3.0, 6.501, 0.1), 6)
    d = phase_diagrams([300.0], cb, ("down",), mesh=mesh, keep_positions=True,
                       progress=False)["down"]
    lines = ["# Saddles among the down sweep's converged states (issue 8)", "",
             "Command: `python benchmarks/saddle_check.py`. C_s = 300, N = 812, down sweep on "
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
    _report.write_markdown("saddle_check.md", lines)


if __name__ == "__main__":
    main()
