"""Where does a measured shape pin down C_s and C_b, and where does it not?

    python studies/identifiability/run.py   # writes report.md and identifiability.png

Run time: not recorded (four 15 x 15 loss landscapes on N = 252).

For one target in each shape class on a coarse mesh (nu = 5, N = 252): the
point cloud (M = 400 points on the triangles, noise 1e-3 sigma, not moved, so
the pose is known and held fixed) is compared with the relaxed shell at every
point of a 15 x 15 grid in (log C_s, log C_b) spanning a factor 3 each way
(fresh relaxations from the seeded start, one vmapped call per target), and
the point-to-plane loss of ``fit`` is drawn as a landscape. At the true
constants the Gauss-Newton curvature J^T J (from implicit differentiation)
gives the standard errors of log C_s and log C_b, their correlation, and the
condition number: large where one combination of the constants is not seen.
"""

import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import jax
import jax.numpy as jnp
import numpy as np

import adhesive_shell as a
from adhesive_shell.fitting import _Cloud, loss_landscape, sample_cloud
from adhesive_shell.implicit import equilibrium, sensitivity

TARGETS = [("a", 1000.0, 300.0), ("b", 100.0, 4.0), ("c", 50.0, 2.0), ("d", 150.0, 0.6)]
NOISE = 1e-3


def main():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mesh = a.icosphere(5, 0.75)
    faces = np.asarray(mesh.faces)
    fig, axes = plt.subplots(1, len(TARGETS), figsize=(4.2 * len(TARGETS), 4))
    lines = ["# Identifiability of (C_s, C_b) from a point cloud", "",
             "Question: where does a measured shape pin down C_s and C_b, and where does it not?",
             "", "Command: `python studies/identifiability/run.py`. nu = 5 (N = 252), M = 400, noise "
             f"{NOISE:g} sigma, pose known and held fixed. Standard errors from "
             "s^2 (J^T J)^-1 at the truth with s^2 = noise^2 / M (the residuals carry "
             "1/sqrt(M)); J from implicit differentiation.", "",
             "| class | true (C_s, C_b) | std log C_s | std log C_b | correlation | cond(J^T J) | "
             "loss range on the grid |", "|---|---|---|---|---|---|---|"]
    for ax, (cls, cs, cb) in zip(axes, TARGETS):
        x, ok = equilibrium(a.Params.create(cs, cb), mesh, tol=1e-9)
        found = a.observables.classify(np.asarray(x), mesh)[0]
        rng = np.random.default_rng(7)
        cloud = sample_cloud(np.asarray(x), faces, rng, noise=NOISE, move=False)
        problem = _Cloud(cloud, mesh)
        pose = jnp.zeros(3)
        # Gauss-Newton curvature at the truth
        corr = problem.correspond(x, np.zeros(3))
        tangents, solves = sensitivity(a.Params.create(cs, cb), mesh, x)
        J = np.stack([np.asarray(jax.jvp(lambda y: problem.residuals(y, pose, corr), (x,),
                                         (tg,))[1]) * c for tg, c in zip(tangents, (cs, cb))], 1)
        JTJ = J.T @ J
        s2 = NOISE ** 2 / len(cloud)
        cov = s2 * np.linalg.inv(JTJ)
        std = np.sqrt(np.diag(cov))
        corr_coef = cov[0, 1] / (std[0] * std[1])
        # landscape
        ls = np.log(cs) + np.linspace(-np.log(3), np.log(3), 15)
        lb = np.log(cb) + np.linspace(-np.log(3), np.log(3), 15)
        loss = loss_landscape(cloud, mesh, np.exp(ls), np.exp(lb), pose=np.zeros(3),
                              optimise_pose=False, tol=1e-8, progress=False)["loss"]
        im = ax.contourf(lb / np.log(10), ls / np.log(10), np.log10(loss), 20, cmap="viridis")
        fig.colorbar(im, ax=ax, label="log10 loss")
        ax.plot(np.log10(cb), np.log10(cs), "r*", ms=12)
        ax.set_xlabel("log10 C_b")
        ax.set_ylabel("log10 C_s")
        ax.set_title(f"target class {found} at ({cs:g}, {cb:g})\nstd log: C_s {std[0]:.1e}, "
                     f"C_b {std[1]:.1e}, corr {corr_coef:+.2f}", fontsize=8)
        lines.append(f"| {found} | ({cs:g}, {cb:g}) | {std[0]:.2e} | {std[1]:.2e} | "
                     f"{corr_coef:+.3f} | {np.linalg.cond(JTJ):.2e} | "
                     f"{np.nanmin(loss):.2e} .. {np.nanmax(loss):.2e} |")
        print(lines[-1], flush=True)
    fig.tight_layout()
    fig.savefig(os.path.join(os.path.dirname(os.path.abspath(__file__)), "identifiability.png"),
                dpi=110)
    common.write_markdown(os.path.join(os.path.dirname(os.path.abspath(__file__)), "report.md"),
                          lines)


if __name__ == "__main__":
    main()
