"""Speed of one relaxation and of one energy+gradient evaluation.

    python benchmarks/speed.py            # writes benchmarks/results/speed.md

Measures, on this machine, after compilation, median of repeats:
* one N = 812 float64 relaxation of (C_s, C_b) = (150, 9) to the default tolerance
  (and the other Figure 2 points), with iterations and evaluations;
* the time per energy+gradient evaluation: the hand-written gather-only gradient
  against jax.value_and_grad of the plain energy, mesh as compile-time constants
  and as traced arguments.
"""

import os
import platform
import statistics
import time

import _report  # noqa: F401  (float64, package on sys.path)
import jax


import adhesive_shell as a
from adhesive_shell.paper import FIGURE2_POINTS


def median_time(fn, repeats=5):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main():
    mesh = a.icosphere(9, 0.75)
    lines = ["# Speed of one relaxation", "",
             f"Command: `python benchmarks/speed.py`. Machine: {platform.machine()}, "
             f"{os.cpu_count()} CPU cores, jax {jax.__version__}, float64, "
             "N = 812, L-BFGS m = 5, tol = 1e-6. Median of 5 runs after compilation.", "",
             "| point (C_s, C_b) | converged | iterations | evaluations | wall s | us / evaluation | compile s |",
             "|---|---|---|---|---|---|---|"]
    for label, cs, cb in FIGURE2_POINTS:
        p = a.Params.create(cs, cb)
        t = time.perf_counter()
        r = a.relax(p, mesh)
        jax.block_until_ready(r.positions)
        first = time.perf_counter() - t
        wall = median_time(lambda: a.relax(p, mesh).positions)
        compile_s = max(first - wall, 0.0)
        lines.append(f"| {label} ({cs:g}, {cb:g}) | {bool(r.converged)} | {int(r.iterations)} | "
                     f"{int(r.n_evals)} | {wall:.3f} | {wall / int(r.n_evals) * 1e6:.0f} | {compile_s:.1f} |")
        print(lines[-1], flush=True)

    p = a.Params.create(150.0, 9.0)
    x = jax.numpy.asarray(a.initial_positions(mesh, 0))
    scene = a.PAPER_SCENE
    variants = {
        "hand-written gradient, mesh constant": jax.jit(lambda x: scene.value_and_grad(x, p, mesh)),
        "autodiff gradient, mesh constant": jax.jit(lambda x: jax.value_and_grad(scene.energy)(x, p, mesh)),
        "hand-written gradient, mesh traced": jax.jit(lambda x, m: scene.value_and_grad(x, p, m)),
        "autodiff gradient, mesh traced": jax.jit(lambda x, m: jax.value_and_grad(scene.energy)(x, p, m)),
    }
    lines += ["", "| energy + gradient, N = 812 | us per evaluation |", "|---|---|"]
    for name, fn in variants.items():
        args = (x, mesh) if "traced" in name else (x,)
        jax.block_until_ready(fn(*args))
        reps = 300

        def loop():
            out = None
            for _ in range(reps):
                out = fn(*args)
            return out

        per = median_time(loop, repeats=7) / reps
        lines.append(f"| {name} | {per * 1e6:.0f} |")
        print(lines[-1], flush=True)
    # float32: where does round-off put a floor under max |grad E|?
    pts = a.Params.create(C_s=[q[1] for q in FIGURE2_POINTS], C_b=[q[2] for q in FIGURE2_POINTS])
    ref = a.relax(pts, mesh)
    r32 = a.relax(pts, mesh, dtype="float32", tol=1e-4)
    lines += ["", "float32, batched, tol = 1e-4 (below the floor: each run stops STALLED where "
              "max |grad E| stops improving); errors against the float64 run of the same point:", "",
              "| point | status | iterations | final max abs grad | rel. error E_tot | abs. error H/R | abs. error Delta |",
              "|---|---|---|---|---|---|---|"]
    for i, (label, cs, cb) in enumerate(FIGURE2_POINTS):
        o, o_ref = a.observe(r32[i], mesh), a.observe(ref[i], mesh)
        lines.append(f"| {label} ({cs:g}, {cb:g}) | {a.optim.Status(o['status']).name} | {o['iterations']} | "
                     f"{o['max_grad']:.1e} | {abs(o['E_tot'] / o_ref['E_tot'] - 1):.1e} | "
                     f"{abs(o['H_over_R'] - o_ref['H_over_R']):.1e} | {abs(o['Delta'] - o_ref['Delta']):.1e} |")
        print(lines[-1], flush=True)
    _report.write_markdown("speed.md", lines)


if __name__ == "__main__":
    main()
