"""A batched phase-diagram grid against a Python loop of single relaxations (issue 3).

    python benchmarks/batch.py            # writes benchmarks/RESULTS.md (section "Batched grid")

Same machine, same run, same solver (L-BFGS m = 5) and tolerance (1e-6, float64),
N = 812. Grids of 16, 64 and 256 points (4x4, 8x8, 16x16) spanning C_s in
[100, 900] and C_b in [2, 12], the region of the paper's Figure 5:

* loop: ``relax`` called once per grid point (compiled once, then reused);
* fresh: ``phase_diagram(..., "fresh")``, the whole grid vmapped in one call;
* down+up: ``phase_diagrams(..., ("down", "up"))``, both continuation branches
  in one call (lax.scan over C_b, vmap over C_s): what Figures 3-5 use.

Times exclude compilation (each batch shape is compiled once beforehand and the
compile time reported separately). The 16-point timings are medians of 3 runs;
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
        a.relax(a.Params.create(cs[0], cb[0]), mesh)  # compile the single relaxation
        compile_single = time.perf_counter() - t
        t_loop, (ok_loop, it_loop) = timed(loop, repeats)

        # Compile each batched shape on a stiff grid of the same shape and
        # settings (the same executable; a stiff shell converges in a few
        # iterations), so that the timed runs exclude compilation.
        stiff = np.full(side, 1e4)
        t = time.perf_counter()
        phase_diagram(stiff, stiff, "fresh", mesh=mesh)
        compile_fresh = time.perf_counter() - t
        t_fresh, fresh = timed(lambda: phase_diagram(cs, cb, "fresh", mesh=mesh), repeats)

        t = time.perf_counter()
        phase_diagrams(stiff, stiff + np.arange(side), ("down", "up"), mesh=mesh)
        compile_branches = time.perf_counter() - t
        t_br, br = timed(lambda: phase_diagrams(cs, cb, ("down", "up"), mesh=mesh), repeats)

        row = dict(points=side * side, t_loop=t_loop, t_fresh=t_fresh, t_branches=t_br,
                   ok_loop=int(ok_loop.sum()), ok_fresh=int(fresh["converged"].sum()),
                   ok_br=int(br["down"]["converged"].sum() + br["up"]["converged"].sum()),
                   it_loop=it_loop, it_fresh_max=int(fresh["iterations"].max()),
                   it_fresh_sum=int(fresh["iterations"].sum()),
                   compile=(compile_single, compile_fresh, compile_branches), repeats=repeats)
        rows.append(row)
        print(row, flush=True)

    lines = ["## Batched grid against a loop of single relaxations (issue 3)", "",
             f"Command: `python benchmarks/batch.py`. Machine: {platform.machine()}, "
             f"{os.cpu_count()} CPU cores, jax {jax.__version__}, backend "
             f"{jax.default_backend()}, float64, N = 812, L-BFGS m = 5, tol = 1e-6. Grid: "
             "C_s in [100, 900] x C_b in [2, 12], square. Times after compilation; medians of "
             "3 runs for 16 points, one run for 64 and 256.", "",
             "| points | loop s | fresh (vmap) s | loop / fresh | down+up (scan+vmap) s | "
             "s per point: loop / fresh / down+up | converged loop, fresh, down+up | "
             "iterations: loop total, fresh total, fresh max | compile s: single, fresh, "
             "down+up |", "|---|---|---|---|---|---|---|---|---|"]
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
