"""Do the fit's intervals and flags tell the truth on targets from another
forward model?

    python studies/fit_independent/run.py    # writes studies/fit_independent/report.md

Run time: about 2.5 minutes on 2 cores.

The targets of tests/test_fit_independent.py (whose helpers this imports):
shells relaxed by the plain-NumPy model with SciPy, on the fit's own mesh
(icosphere(5)) or a finer one (icosphere(7), at the same continuum
constants), measured as 400 points with noise 1e-3 sigma in random order,
turned and shifted, and fitted on icosphere(5) from (1.3 C_s, C_b / 1.2)
with the profile (the stiff sphere on icosphere(7) with 10 iterations, as
its test). Reports each constant's fit, 95% profile interval and whether it
is identified, and the correlation of neighbouring residuals with whether
the model fits the data to their noise.
"""

import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)

sys.path.insert(0, os.path.join(common.ROOT, "tests"))
import numpy as np  # noqa: E402

import adhesive_shell as a  # noqa: E402
import test_fit_independent as t  # noqa: E402


def main():
    fm, tm = a.icosphere(t.FIT_NU, 0.75), a.icosphere(t.TARGET_NU, 0.75)
    lines = ["# Fits to targets of another forward model", "",
             "Question: do the fit's intervals and flags tell the truth on targets relaxed by "
             "the NumPy model with SciPy, on the fit's mesh and on a finer one?", "",
             "Command: `python studies/fit_independent/run.py` (the targets and measurements of "
             "tests/test_fit_independent.py; fit on icosphere(5)).", "",
             "| target | mesh of the target | C_s: fit, 95% interval, identified | "
             "C_b: fit, 95% interval, identified | neighbour correlation | model fits | wall s |",
             "|---|---|---|---|---|---|---|"]

    def row(name, mesh_name, run):
        t0 = time.perf_counter()
        r = run()
        wall = time.perf_counter() - t0
        cells = [f"{getattr(r, k):.4g}, ({getattr(r, k + '_interval')[0]:.4g}, "
                 f"{getattr(r, k + '_interval')[1]:.4g}), "
                 f"{'yes' if getattr(r, k + '_identified') else 'no'}" for k in ("C_s", "C_b")]
        lines.append(f"| {name} | {mesh_name} | {cells[0]} | {cells[1]} | "
                     f"{r.misfit_correlation:.3f} | {'yes' if r.model_fits else 'no'} | "
                     f"{wall:.0f} |")
        print(lines[-1], flush=True)

    row("ring (50, 2)", "icosphere(5)", lambda: t._same_mesh_fit(50.0, 2.0, fm, seed=20240613))
    row("stiff sphere (1000, 1000)", "icosphere(5)", lambda: t._same_mesh_fit(*t.STIFF, fm, seed=1))

    def finer(cs, cb, seed, **kw):
        target = t.scipy_target(cs, cb, fm, tm)
        cloud = t.measure(target["x"], tm.faces, np.random.default_rng(seed))
        return a.fit(cloud, fm, starts=[(cs * 1.3, cb / 1.2)], progress=False, **kw)

    row("stiff sphere (1000, 1000)", "icosphere(7)", lambda: finer(*t.STIFF, 1, max_iterations=10))
    row("disc (100, 4)", "icosphere(7)", lambda: finer(100.0, 4.0, 20240613))
    row("ring (50, 2)", "icosphere(7)", lambda: finer(50.0, 2.0, 20240613))
    common.write_markdown(os.path.join(HERE, "report.md"), lines)


if __name__ == "__main__":
    main()
