"""Which minimum does a relaxation reach near a buckled target's constants
(the basin of the target state, in the constants)?

    python studies/fit_basins/run.py 150 2     # prints; its findings are in report.md

Run time: not recorded (13 relaxations of the paper's shell and their pose fits).

Relaxes the paper's shell at the true (C_s, C_b) and at (1.3 C_s, C_b / 1.2)
from six seeded starts, and prints each state's class and its point-to-plane
loss against the target's cloud after fitting the pose (rotation about z,
x/y shift) alone (scipy least_squares, correspondences recomputed 3 times).
"""

import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402, F401  (float64, the package on sys.path)
import jax.numpy as jnp
import numpy as np
from scipy.optimize import least_squares

import adhesive_shell as a

F = sys.modules["adhesive_shell.fitting"]


def main():
    cs, cb = map(float, sys.argv[1:3])
    mesh = a.icosphere(9, 0.75)
    x, _ = F.equilibrium(a.Params.create(cs, cb), mesh, tol=1e-9)
    cloud = F.sample_cloud(np.asarray(x), np.asarray(mesh.faces),
                           np.random.default_rng(int(cs * cb)))
    problem = F._Cloud(cloud, mesh)

    def loss(y):
        pose = problem.pose0(np.asarray(y))
        for _ in range(3):
            corr = problem.correspond(y, pose)
            pose = least_squares(lambda p: np.asarray(problem.residuals(y, jnp.asarray(p), corr)),
                                 pose).x
        r = np.asarray(problem.residuals(y, jnp.asarray(pose), problem.correspond(y, pose)))
        return float(r @ r)

    c = a.observables.classify(np.asarray(x), mesh)
    print(f"target ({cs:g}, {cb:g}): class {c[0]} {c[1]}, loss of its own cloud {loss(x):.3g}")
    for fs, fb in ((1.0, 1.0), (1.3, 1 / 1.2)):
        for seed in range(6):
            r = a.relax(a.Params.create(cs * fs, cb * fb), mesh, seed=seed, tol=1e-8,
                        max_iterations=50000)
            c = a.observables.classify(np.asarray(r.positions), mesh)
            print(f"({cs * fs:g}, {cb * fb:.4g}) seed {seed}: class {c[0]} {c[1]}, "
                  f"E_tot {float(r.E_tot):.4f}, converged {bool(r.converged)}, "
                  f"loss {loss(r.positions):.3g}", flush=True)


if __name__ == "__main__":
    main()
