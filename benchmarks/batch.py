"""A batched phase-diagram grid against a Python loop of single relaxations.

    python benchmarks/batch.py            # writes benchmarks/results/RESULTS.md (section "Batched grid")

Same machine, same run, same solver (L-BFGS m = 5) and tolerance (1e-6, float64),
N = 812. Grids of 16, 64 and 256 points (4x4, 8x8, 16x16) spanning C_s in
[100, 900] and C_b in [2, 12], the region of the paper's Figure 5:

* loop: ``relax`` called once per grid point (compiled once, then reused);
* fresh: ``phase_diagram(..., "fresh")``, the whole grid vmapped in one call;
* down+up: ``phase_diagrams(..., ("down", "up"))``, both continuation branches
  in one call (lax.scan over C_b, vmap over C_s): what Figures 3-5 use.

Times include one compilation of each batched program (jit caches by shape);
its length, measured ahead of time with ``lower().compile()``, is reported
beside them, and the single relaxation is compiled before the loop is timed. The 16-point timings are medians of 3 runs;
the 64- and 256-point ones single runs (each takes minutes).
"""

import os
import platform
import statistics
import time

import _report
import jax
import numpy as np

import adhesive_shell as a
from adhesive_shell.sweep import phase_diagram, phase_diagrams


def timed(fn, repeats):
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def compile_times(mesh, side):
    """XLA compile time of the two batched programs for a side x side grid,
    measured ahead of time (lower + compile); the timed calls below compile
    again, so their times include one compilation each, this long."""
    import jax.numpy as jnp

    from adhesive_shell.optim import SolverConfig
    from adhesive_shell.solve import relax_batch
    from adhesive_shell.sweep import _continuation

    config = SolverConfig(solver="lbfgs", tol=1e-6, max_iterations=20000)
    n = side * side
    grid = a.Params.create(C_s=np.full(n, 300.0), C_b=np.full(n, 5.0)).astype(np.float64)
    x = jnp.zeros((n, mesh.n_beads, 3))
    t = time.perf_counter()
    relax_batch.lower(grid, x, mesh=mesh, scene=a.PAPER_SCENE, config=config).compile()
    fresh = time.perf_counter() - t
    t = time.perf_counter()
    _continuation.lower(jnp.zeros(side), jnp.zeros(side), jnp.zeros((side, mesh.n_beads, 3)),
                        1.0, 1.0, mesh=mesh, scene=a.PAPER_SCENE, config=config).compile()
    return fresh, time.perf_counter() - t


def main():
    mesh = a.icosphere(9, 0.75)
    rows = []
    for side in (4, 8, 16):
        cs = np.linspace(100.0, 900.0, side)
        cb = np.linspace(2.0, 12.0, side)
        repeats = 3 if side == 4 else 1
        pts = [(c, b) for c in cs for b in cb]

        def loop():
            out = [a.relax(a.Params.create(c, b), mesh) for c, b in pts]
            return np.array([bool(r.converged) for r in out]), sum(int(r.iterations) for r in out)

        t = time.perf_counter()
        a.relax(a.Params.create(cs[0], cb[0]), mesh)  # compile (and run) the single relaxation
        first_single = time.perf_counter() - t
        t_loop, (ok_loop, it_loop) = timed(loop, repeats)

        compile_fresh, compile_branches = compile_times(mesh, side)
        t_fresh, fresh = timed(lambda: phase_diagram(cs, cb, "fresh", mesh=mesh), repeats)
        t_br, br = timed(lambda: phase_diagrams(cs, cb, ("down", "up"), mesh=mesh), repeats)
        row = dict(points=side * side, t_loop=t_loop, t_fresh=t_fresh, t_branches=t_br,
                   ok_loop=int(ok_loop.sum()), ok_fresh=int(fresh["converged"].sum()),
                   ok_br=int(br["down"]["converged"].sum() + br["up"]["converged"].sum()),
                   it_loop=it_loop, it_fresh_max=int(fresh["iterations"].max()),
                   it_fresh_sum=int(fresh["iterations"].sum()),
                   compile=(first_single, compile_fresh, compile_branches), repeats=repeats)
        rows.append(row)
        print(row, flush=True)

    lines = ["## Batched grid against a loop of single relaxations", "",
             f"Command: `python benchmarks/batch.py`. Machine: {platform.machine()}, "
             f"{os.cpu_count()} CPU cores, jax {jax.__version__}, backend "
             f"{jax.default_backend()}, float64, N = 812, L-BFGS m = 5, tol = 1e-6. Grid: "
             "C_s in [100, 900] x C_b in [2, 12], square. 16 points: medians of 3 runs, so "
             "after compilation. 64 and 256 points: one run each, which includes one "
             "compilation of each batched program (the compile column: XLA compile time of "
             "that program alone, measured ahead of time). The loop is always timed after "
             "its compilation (the first single call, compile + run, is in the compile "
             "column; cached after the first row).", "",
             "| points | loop s | fresh (vmap) s | loop / fresh | down+up (scan+vmap) s | "
             "s per point: loop / fresh / down+up | converged loop, fresh, down+up | "
             "iterations: loop total, fresh total, fresh max | compile s: first single call, "
             "fresh, scan |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        n = r["points"]
        lines.append(
            f"| {n} | {r['t_loop']:.1f} | {r['t_fresh']:.1f} | {r['t_loop'] / r['t_fresh']:.2f} | "
            f"{r['t_branches']:.1f} | {r['t_loop'] / n:.2f} / {r['t_fresh'] / n:.2f} / "
            f"{r['t_branches'] / (2 * n):.2f} | {r['ok_loop']}/{n}, {r['ok_fresh']}/{n}, "
            f"{r['ok_br']}/{2 * n} | {r['it_loop']}, {r['it_fresh_sum']}, {r['it_fresh_max']} | "
            + ", ".join(f"{c:.1f}" for c in r["compile"]) + " |")
    growth = [f"{rows[k + 1]['t_fresh'] / rows[k]['t_fresh']:.2f}" for k in range(len(rows) - 1)]
    lines += ["", f"Fresh-batch time grows by {' and '.join(growth)} per 4x more points "
              "(16 -> 64 -> 256). A vmapped while_loop runs until its slowest member "
              "converges, and each of its iterations costs every member, converged or "
              "not; the loop pays each point's own iterations only. down+up counts two "
              "relaxations per grid point (both branches)."]
    _report.write_section("RESULTS.md", "Batched grid", lines)


if __name__ == "__main__":
    main()
