"""Does the paper's surface pass through itself at the smallest C_b?

    python studies/self_intersection/run.py     # writes studies/self_intersection/report.md

Run time: not recorded (10 relaxations, and the scaling grid from its cache:
412 s when it is recomputed).

The paper's scene has no self-avoidance, so a strongly buckled shell could pass
through itself unnoticed. Checked with ``selfcontact.self_intersections``
(pairs of triangles sharing no bead that cross; reported by ``observe``):

* fresh relaxations (the documented start) at C_b = 2, the paper's smallest
  C_b in Figures 3-5, and at C_b = 1.1 (Figure 2d), C_s = 100 ... 900;
* every converged state of the scaling study's grid (studies/scaling/run.py:
  down and fresh, C_s = 100 ... 1600, C_b = 1.5 ... 50), reloaded from its chunk cache
  (recomputed if the cache is absent).
"""

import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
from common import SCALING_CACHE, SCALING_CB, SCALING_CS  # noqa: E402

import adhesive_shell as a
from adhesive_shell.selfcontact import self_intersections
from adhesive_shell.sweep import phase_diagrams


def main():
    mesh = a.icosphere(9, 0.75)
    lines = ["# Self-intersection of relaxed shapes in the paper's scene", "",
             "Question: does the paper's surface pass through itself at the smallest C_b?", "",
             "Command: `python studies/self_intersection/run.py`. N = 812, float64, tol 1e-6, "
             "paper's scene (no self-avoidance).", "",
             "| C_s | C_b | start | class | ridges | H/R | converged | crossing triangle pairs |",
             "|---|---|---|---|---|---|---|---|"]
    for cb in (2.0, 1.1):
        for cs in (100.0, 300.0, 500.0, 700.0, 900.0):
            r = a.relax(a.Params.create(cs, cb), mesh)
            o = a.observe(r, mesh)
            lines.append(f"| {cs:g} | {cb:g} | fresh | {o['shape_class']} | {o['ridges']} | "
                         f"{o['H_over_R']:.3f} | {o['converged']} | {o['self_intersections']} |")
            print(lines[-1], flush=True)
    runs = phase_diagrams(SCALING_CS, SCALING_CB, ("down", "fresh"), mesh=mesh,
                          keep_positions=True, out_dir=SCALING_CACHE)
    total, crossing = 0, []
    for name, pd in runs.items():
        for i, cs in enumerate(SCALING_CS):
            for j, cb in enumerate(SCALING_CB):
                if pd["converged"][i, j]:
                    total += 1
                    k = len(self_intersections(pd.positions[i, j], mesh.faces))
                    if k:
                        crossing.append(f"({cs:g}, {cb:g}, {name}: {k})")
    lines += ["", f"Scaling grid (studies/scaling/run.py): {total} converged states checked, "
              f"{len(crossing)} self-intersecting" + (": " + ", ".join(crossing) if crossing
                                                      else "."), ""]
    common.write_markdown(os.path.join(os.path.dirname(os.path.abspath(__file__)), "report.md"),
                          lines)


if __name__ == "__main__":
    main()
