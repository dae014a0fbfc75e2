"""Why are buckled classes (c)/(d) not recovered from a distant start? A trace
of one point-cloud fit on the paper's mesh: every relaxation the fit makes (its
constants, warm or fresh start, the shape class it reached) and every Jacobian.

    python studies/fit_trace/run.py 150 2        # true (C_s, C_b); start 1.3 C_s, C_b / 1.2

Prints the trace; its findings are in report.md. Run time: not recorded (one
fit on N = 812; the fit of fit_recovery at (150, 2) took 45 s).
"""

import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402, F401  (float64, the package on sys.path)
import numpy as np

import adhesive_shell as a

F = sys.modules["adhesive_shell.fitting"]  # the module itself, so its names can be traced


def main():
    cs, cb = map(float, sys.argv[1:3])
    mesh = a.icosphere(9, 0.75)
    x, ok = F.equilibrium(a.Params.create(cs, cb), mesh, tol=1e-9)
    cloud = F.sample_cloud(np.asarray(x), np.asarray(mesh.faces), rng=np.random.default_rng(int(cs * cb)))
    orig_eq, orig_lm = F.equilibrium, F._fit_start

    def traced_equilibrium(p, mesh, **kw):
        y, ok = orig_eq(p, mesh, **kw)
        c = a.observables.classify(np.asarray(y), mesh)
        print(f"  relax C_s={float(p.C_s):.3f} C_b={float(p.C_b):.4f} "
              f"{'warm' if kw.get('x0') is not None else 'fresh'}: class {c[0]} {c[1]}, "
              f"converged {bool(ok)}", flush=True)
        return y, ok

    def traced_lm(q0, problem, res, relax_at, jacobian, *args):
        def jac(q, x, corr):
            J = jacobian(q, x, corr)
            print("  jacobian", "ok" if J is not None else "FAILED (Hessian solve)", flush=True)
            return J
        return orig_lm(q0, problem, res, relax_at, jac, *args)

    F.equilibrium, F._fit_start = traced_equilibrium, traced_lm
    t = time.perf_counter()
    r = F.fit(cloud, mesh, starts=[(cs * 1.3, cb / 1.2)])
    print(f"fit: C_s {r.C_s:.4g} ± {r.C_s_std:.2g}, C_b {r.C_b:.4g} ± {r.C_b_std:.2g}, "
          f"loss {r.loss:.3g}, converged {r.converged} ({r.message}); "
          f"{time.perf_counter() - t:.0f} s")


if __name__ == "__main__":
    main()
