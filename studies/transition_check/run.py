"""Is each row's transition C_b* a crossing of two minima?

    python studies/transition_check/run.py [--cs 100 150 200 300]   # writes report.md

Run time: not recorded (per C_s: a down and an up sweep of 41 C_b and 4
eigenvalue computations).

The committed study (``adhesive-shell reproduce --out docs/results``) locates C_b* per
row where the E_tot of its down (disc) and up (buckled) branches cross,
interpolated between grid points. The sweeps report saddle points as
converged (studies/saddle_check/report.md), and studies/spinodal_lines/report.md finds the
axisymmetric ring's stability limit below C_b* at some rows. So: recompute
the study's rows exactly as ``reproduce`` does (paper's mesh, grid
C_b = 2 ... 12 step 0.25, max_iterations 50000, seed 0), keeping the shapes;
check that they are the committed ones (E_tot equal to the study's
``docs/results/down.npz``, ``docs/results/up.npz``); and at the two grid points on either side
of C_b* give the 3 lowest Hessian eigenvalues of both branches' states
(``stability.lowest_modes``, 1000 Lanczos steps, zero modes removed).
"""

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np
from common import load_study  # noqa: E402

import adhesive_shell as a
from adhesive_shell.sweep import DEFAULT_CB
from adhesive_shell.stability import lowest_modes
from adhesive_shell.sweep import phase_diagrams


REPORT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "report.md")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cs", type=float, nargs="+", default=[100.0, 150.0, 200.0, 300.0])
    args = ap.parse_args()
    study = load_study()
    if study is None:
        raise SystemExit("docs/results/down.npz and docs/results/up.npz are needed "
                         "(adhesive-shell reproduce --out docs/results)")
    mesh = a.icosphere(9, 0.75)
    cb = np.asarray(DEFAULT_CB)
    lines = ["# Is the transition C_b* a crossing of two minima?", "",
             "Question: is each row's transition C_b* (the committed study's) a crossing of two "
             "minima?", "",
             "Command: `python studies/transition_check/run.py` (protocol in its docstring). "
             "Per row: the study's C_b*, and at the grid points on either side of it the "
             "shape class, E_tot and the 3 lowest Hessian eigenvalues (eps/sigma^2) of the "
             "down and up states; 'same as study': the recomputed row's E_tot equals "
             "docs/results/*.npz to 1e-10 relative at every converged point.", "",
             "| C_s | C_b* (study) | same as study | C_b | branch | class | E_tot | "
             "3 lowest eigenvalues | residual max | minimum? |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for cs in args.cs:
        i = int(np.argmin(abs(study["C_s"] - cs)))
        star = study["transitions"][i]["cb_star"]
        if star is None:
            lines.append(f"| {cs:g} | none | | | | | | | | |")
            continue
        runs = phase_diagrams([cs], cb, ("down", "up"), mesh=mesh, keep_positions=True,
                              max_iterations=50000, progress=False)
        same = all(
            np.allclose(runs[p]["E_tot"][0][ok], study[p]["E_tot"][i][ok], rtol=1e-10, atol=0)
            for p in ("down", "up")
            for ok in [np.asarray(runs[p]["converged"][0]) & np.asarray(study[p]["converged"][i])])
        j = int(np.searchsorted(cb, star))
        for jj in (j - 1, j):
            for p in ("down", "up"):
                d = runs[p]
                m = lowest_modes(a.Params.create(cs, float(cb[jj])), mesh, d.positions[0, jj],
                                 k=3)
                w = np.asarray(m.eigenvalues)
                lines.append(f"| {cs:g} | {star:.3f} | {same} | {cb[jj]:g} | {p} | "
                             f"{d['shape_class'][0, jj]} | {d['E_tot'][0, jj]:.4f} | "
                             + ", ".join(f"{v:.4f}" for v in w)
                             + f" | {float(np.max(np.asarray(m.residuals))):.0e} | "
                             f"{'yes' if w[0] > 0 else 'no: saddle'} |")
                print(lines[-1], flush=True)
        common.write_markdown(REPORT, merged(lines, args.cs))


def merged(lines, asked):
    """``lines`` with the table rows of C_s values not asked this time kept
    from the existing report.md, all rows in the order of C_s."""
    path = REPORT
    old = open(path).read().splitlines() if os.path.exists(path) else []

    def cs_of(line):
        try:
            return float(line.split("|")[1])
        except (IndexError, ValueError):
            return None

    keep = [ln for ln in old if cs_of(ln) is not None and cs_of(ln) not in asked]
    new = [ln for ln in lines if cs_of(ln) is not None]
    head = [ln for ln in lines if cs_of(ln) is None]
    rows = sorted(keep + new, key=cs_of)  # stable: each row's own order is kept
    return head + rows


if __name__ == "__main__":
    main()
