"""Which polygon does Figure 2(d) fold into, and why (ridge count against the start)?

    python studies/ridges/run.py          # writes studies/ridges/report.md

Run time: about 1-2 minutes.

Relaxes (C_s, C_b) = (100, 1.1) from 6 seeds x 2 perturbation amplitudes for each
mesh orientation (what points down at the start: an icosahedron face centre, a
five-fold vertex, an edge midpoint), one batched call per orientation and
amplitude, and tabulates the shape class, ridge count k and E_tot of each run.
"""

import collections
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np

import adhesive_shell as a

CS, CB = 100.0, 1.1
SEEDS = range(6)
AMPLITUDES = (1e-3, 1e-2)


def main():
    lines = ["# Figure 2(d): ridge count against the start", "",
             "Question: which polygon does Figure 2(d) fold into, and why?", "",
             f"Command: `python studies/ridges/run.py`. (C_s, C_b) = ({CS:g}, {CB:g}), N = 812, "
             "float64, L-BFGS, tol 1e-6. Each cell: class and ridge count, E_tot; `!` marks a run "
             "that did not converge.", "",
             "| orientation | perturbation | " + " | ".join(f"seed {s}" for s in SEEDS) + " |",
             "|---|---|" + "---|" * len(SEEDS)]
    lowest = {}
    counts = collections.Counter()
    for orientation in ("face", "vertex", "edge"):
        mesh = a.icosphere(9, 0.75, orientation)
        for amp in AMPLITUDES:
            x0 = np.stack([a.initial_positions(mesh, s, amp) for s in SEEDS])
            p = a.Params.create([CS] * len(x0), [CB] * len(x0))
            r = a.relax(p, mesh, x0=x0)
            cells = []
            for i in range(len(x0)):
                letter, k, _ = a.observables.classify(r.positions[i], mesh)
                e = float(r.E_tot[i])
                flag = "" if bool(r.converged[i]) else "!"
                cells.append(f"{letter}{k or ''}: {e:.3f}{flag}")
                counts[(orientation, letter, k)] += 1
                if bool(r.converged[i]):
                    key = (letter, k)
                    lowest[key] = min(lowest.get(key, np.inf), e)
            lines.append(f"| {orientation} | {amp:g} | " + " | ".join(cells) + " |")
            print(lines[-1], flush=True)
    lines += ["", "Lowest E_tot found for each (class, ridges):", "",
              "| class | ridges | lowest E_tot |", "|---|---|---|"]
    for (letter, k), e in sorted(lowest.items(), key=lambda kv: kv[1]):
        lines.append(f"| {letter} | {k} | {e:.4f} |")
    lines += ["", "Runs per orientation, class and ridges: " +
              ", ".join(f"{o}/{l}{k or ''}: {n}" for (o, l, k), n in sorted(counts.items()))]
    common.write_markdown(os.path.join(os.path.dirname(os.path.abspath(__file__)), "report.md"),
                          lines)


if __name__ == "__main__":
    main()
