"""Where can a fit to a buckled target restart from? The measured shape, by
the equilibrium condition or by a tethered release.

    python studies/fit_hop/run.py      # writes studies/fit_hop/report.md

Run time: about 2 minutes on 2 cores (report.md records each part's).

Targets on the paper's mesh (N = 812), relaxed from the seeded start at their
constants (plain L-BFGS, tol 1e-9, as studies/fit_recovery), measured as 400
points with 1e-3 sigma noise (fitting.sample_cloud, the seed of
studies/fit_recovery): the ring (150, 2) and the 3-ridge polygon (100, 1.1).
The model starts where a fit from (1.3 C_s, C_b / 1.2) starts: relaxed
there from the seeded start, its pose found (fitting._start_pose).

1. The equilibrium condition (the ring): the model is tethered to the data
   (fitting._tethered, k = 1e3 per point here) at the current constants, and
   (C_s, C_b) are re-estimated by linear least squares from
   C_s grad e_s + C_b grad e_b + grad W = 0 at the tethered shape (e_s, e_b
   the energies at unit constants), eight times.
2. The tethered release (both targets): the model tethered at the start's
   constants (fitting.TETHER_STIFFNESS), then relaxed without the tether at
   constants around the truth; for each, the shape class, the loss after
   fitting the pose alone, and E_tot at the true constants.
"""

import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import jax
import jax.numpy as jnp
import numpy as np

import adhesive_shell as a
from adhesive_shell import fitting
from adhesive_shell.energy import PAPER_SCENE
from adhesive_shell.implicit import equilibrium


def setup(mesh, cs, cb, k):
    rng = np.random.default_rng(int(cs * cb))
    x, ok = equilibrium(a.Params.create(cs, cb), mesh, tol=1e-9, precondition="none")
    cloud = fitting.sample_cloud(np.asarray(x), np.asarray(mesh.faces), rng)
    problem = fitting._Cloud(cloud, mesh)
    res = jax.jit(problem.residuals)
    pose_jac = jax.jit(jax.jacfwd(problem.residuals, argnums=1))
    tether = fitting._tether_minimiser(problem, mesh, PAPER_SCENE, k)
    return np.asarray(x), problem, res, pose_jac, tether


def loss_at(x, problem, res, pose_jac, pose):
    return fitting._best_pose(problem, res, pose_jac, jnp.asarray(x), pose, 20)[1]


def cls(x, mesh):
    c = a.observables.classify(np.asarray(x), mesh)
    return c[0] + ("" if c[0] != "d" else f" k={c[1]}")


def main():
    mesh = common.PAPER_MESH
    here = os.path.dirname(os.path.abspath(__file__))
    lines = ["# Restarting a fit from the measured shape", "",
             "Question: from the measured shape, can a fit that ended on another minimum find "
             "the target's constants (the equilibrium condition) or its state (a tethered "
             "release)?", "",
             "Command: `python studies/fit_hop/run.py` (run.py's docstring has the method).", ""]

    # 1. The equilibrium condition, the ring.
    t0 = time.perf_counter()
    cs, cb = 150.0, 2.0
    x_true, problem, res, pose_jac, tether = setup(mesh, cs, cb, 1e3)
    C = np.array([cs * 1.3, cb / 1.2])
    xm, _ = equilibrium(a.Params.create(*C), mesh, tol=1e-8, precondition="none")
    pose = fitting._start_pose(problem, res, pose_jac, xm)
    unit = a.Params.create(1.0, 1.0)
    grads = jax.jit(lambda y: [jax.grad(lambda z, n=n: PAPER_SCENE.components(z, unit, mesh)[n])(y)
                               for n in ("E_s", "E_b", "W")])
    lines += ["## 1. Linear least squares on the equilibrium condition (ring (150, 2))", "",
              "| iteration | constants tethered at | estimate (C_s, C_b) | C_s / C_b | "
              "relative residual |", "|---|---|---|---|---|"]
    xt = jnp.asarray(xm)
    for it in range(8):
        xt = fitting._tethered(problem, xt, pose, a.Params.create(*C), tether)
        gs, gb, gw = (np.asarray(g).reshape(-1) for g in grads(xt))
        A = np.stack([gs, gb], 1)
        sol = np.linalg.lstsq(A, -gw, rcond=None)[0]
        resid = np.linalg.norm(A @ sol + gw) / np.linalg.norm(gw)
        lines.append(f"| {it} | ({C[0]:.4g}, {C[1]:.4g}) | ({sol[0]:.4g}, {sol[1]:.4g}) | "
                     f"{sol[0] / sol[1]:.1f} | {resid:.3f} |")
        print(lines[-1], flush=True)
        C = np.clip(sol, [1e-2, 1e-3], None)
    lines += ["", f"Truth: (150, 2), C_s / C_b = 75. Wall time {time.perf_counter() - t0:.0f} s.",
              ""]
    common.write_markdown(os.path.join(here, "report.md"), lines)

    # 2. The tethered release.
    lines += ["## 2. Tethered at the start's constants, released around the truth", "",
              "| target | released at | class | loss, sigma^2 | E_tot at the true constants |",
              "|---|---|---|---|---|"]
    t0 = time.perf_counter()
    for cs, cb in ((150.0, 2.0), (100.0, 1.1)):
        x_true, problem, res, pose_jac, tether = setup(mesh, cs, cb, fitting.TETHER_STIFFNESS)
        p_true = a.Params.create(cs, cb)
        pose_t = fitting._start_pose(problem, res, pose_jac, x_true)
        lines.append(f"| ({cs:g}, {cb:g}) | the target itself | {cls(x_true, mesh)} | "
                     f"{loss_at(x_true, problem, res, pose_jac, pose_t):.3g} | "
                     f"{float(PAPER_SCENE.energy(jnp.asarray(x_true), p_true, mesh)):.4f} |")
        start = (cs * 1.3, cb / 1.2)
        xm, _ = equilibrium(a.Params.create(*start), mesh, tol=1e-8, precondition="none")
        pose = fitting._start_pose(problem, res, pose_jac, xm)
        lines.append(f"| ({cs:g}, {cb:g}) | (no tether) the start ({start[0]:.4g}, "
                     f"{start[1]:.4g}) | {cls(xm, mesh)} | "
                     f"{loss_at(xm, problem, res, pose_jac, pose):.3g} | |")
        xt = fitting._tethered(problem, xm, pose, a.Params.create(*start), tether)
        for f_s, f_b in ((1.0, 1.0), (1.1, 1.0), (1.0, 1.1), (1 / 1.1, 1 / 1.1),
                         (1.3, 1 / 1.2)):
            c = (cs * f_s, cb * f_b)
            xf, ok = equilibrium(a.Params.create(*c), mesh, x0=xt, tol=1e-8,
                                 precondition="none")
            lines.append(f"| ({cs:g}, {cb:g}) | ({c[0]:.4g}, {c[1]:.4g}) | {cls(xf, mesh)} | "
                         f"{loss_at(xf, problem, res, pose_jac, pose):.3g} | "
                         + (f"{float(PAPER_SCENE.energy(xf, p_true, mesh)):.4f} |"
                            if (f_s, f_b) == (1.0, 1.0) else " |"))
            print(lines[-1], flush=True)
    lines += ["", f"Wall time {time.perf_counter() - t0:.0f} s.", ""]
    common.write_markdown(os.path.join(here, "report.md"), lines)


if __name__ == "__main__":
    main()
