"""Does the start's orientation matter? Figure 2 points for each mesh orientation.

    python studies/orientation/run.py      # writes studies/orientation/report.md

Run time: 1-3 minutes.

For each orientation (what points down at the start) the four Figure 2 points
are relaxed in one batched call (float64, L-BFGS, tol 1e-6, up to 60000
iterations). Equal E_tot across orientations means the shell ends in the same
state; the lowest bead's coordination tells where on the lattice it rests.
"""

import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np

import adhesive_shell as a
from adhesive_shell.paper import FIGURE2_POINTS


def main():
    lines = ["# Figure 2 points against the start's orientation", "",
             "Question: does the start's orientation (what points down) matter for the Figure 2 "
             "points?", "",
             "Command: `python studies/orientation/run.py`. float64, L-BFGS m = 5, tol 1e-6, "
             "seed 0, up to 60000 iterations.", "",
             "| orientation | point | class | ridges | E_tot | iterations | converged | lowest bead's neighbours |",
             "|---|---|---|---|---|---|---|---|"]
    params = a.Params.create(C_s=[p[1] for p in FIGURE2_POINTS], C_b=[p[2] for p in FIGURE2_POINTS])
    for orientation in ("face", "edge", "vertex"):
        mesh = a.icosphere(9, 0.75, orientation)
        degree = np.bincount(np.asarray(mesh.edges).ravel())
        r = a.relax(params, mesh, max_iterations=60000)
        for i, (label, cs, cb) in enumerate(FIGURE2_POINTS):
            letter, k, _ = a.observables.classify(r.positions[i], mesh)
            lowest = int(np.argmin(np.asarray(r.positions[i])[:, 2]))
            lines.append(f"| {orientation} | {label} ({cs:g}, {cb:g}) | {letter} | {k or '-'} | "
                         f"{float(r.E_tot[i]):.4f} | {int(r.iterations[i])} | {bool(r.converged[i])} | "
                         f"{degree[lowest]} |")
            print(lines[-1], flush=True)
    common.write_markdown(os.path.join(os.path.dirname(os.path.abspath(__file__)), "report.md"),
                          lines)


if __name__ == "__main__":
    main()
