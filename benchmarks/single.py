"""One shell per call: ``relax_batch`` on a batch of one, called directly
(the default) against the same program under ``jax.vmap`` (``vmapped=True``,
the path every single relaxation took before), side by side.

    python benchmarks/single.py              # writes the "One shell per call" section
                                             # of benchmarks/results/RESULTS.md (~30 s)
    python benchmarks/single.py --repeats 3  # quicker

Cases, the paper's mesh (N = 812, float64, the default solver: L-BFGS m = 5
preconditioned, tol 1e-6): Figure 2's four points from the default start, and
one continuation step (C_s = 300, from the relaxed state at C_b = 5 to 5.25).
Both ways compiled before timing; then interleaved (direct, vmapped, direct,
...) ``--repeats`` times; medians of this process's CPU time and of the wall
time. Reported: iterations both ways, the largest |x_direct - x_vmapped| and
|E_tot difference| (the iterates are the same), and the ratios vmapped /
direct.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _report  # noqa: E402  (float64, the package on sys.path)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import adhesive_shell as a  # noqa: E402
from adhesive_shell.paper import FIGURE2_POINTS  # noqa: E402
from adhesive_shell.solve import initial_positions, relax_batch, solver_config  # noqa: E402


def cases(mesh):
    x0 = initial_positions(mesh)
    out = [(f"Figure 2 {name} ({cs:g}, {cb:g}), fresh", cs, cb, x0)
           for name, cs, cb in FIGURE2_POINTS]
    prev = a.relax(a.Params.create(300.0, 5.0), mesh)
    out.append(("continuation step (300, 5) -> (300, 5.25)", 300.0, 5.25,
                np.asarray(prev.positions)))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    mesh = a.icosphere(9, 0.75)
    m = mesh.astype(jnp.float64)
    config = solver_config(np.float64, tol=1e-6)
    rows = []
    for name, cs, cb, x0 in cases(mesh):
        p = a.Params.create(jnp.array([cs]), jnp.array([cb])).astype(jnp.float64)
        x = jnp.asarray(x0, jnp.float64)[None]
        runs = {}
        for vmapped in (False, True):   # compile, and keep one result of each
            runs[vmapped] = jax.block_until_ready(
                relax_batch(p, x, m, a.PAPER_SCENE, config, vmapped=vmapped))
        times = {False: [], True: []}
        for _ in range(args.repeats):
            for vmapped in (False, True):
                t, c = time.perf_counter(), time.process_time()
                jax.block_until_ready(relax_batch(p, x, m, a.PAPER_SCENE, config,
                                                  vmapped=vmapped).E_tot)
                times[vmapped].append((time.process_time() - c, time.perf_counter() - t))
        d, v = runs[False], runs[True]
        med = {k: np.median(np.asarray(t), axis=0) for k, t in times.items()}
        rows.append((name, int(d.iterations[0]), int(v.iterations[0]), med[False], med[True],
                     float(jnp.max(jnp.abs(d.positions - v.positions))),
                     float(jnp.abs(d.E_tot - v.E_tot)[0])))
        print(rows[-1], flush=True)
    ratios = [r[4][0] / r[3][0] for r in rows]
    wall_ratios = [r[4][1] / r[3][1] for r in rows]
    lines = ["## One shell per call", "",
             f"Command: `python benchmarks/single.py --repeats {args.repeats}`. "
             f"{_report.machine_line()}", "",
             "`relax_batch` on a batch of one shell: called directly (the default now) against "
             "the same relaxation under `jax.vmap` (`vmapped=True`, how every single "
             "relaxation ran before: `relax`, each continuation step of a row, each push off a "
             "saddle). N = 812, float64, the default solver, tol 1e-6; interleaved, medians of "
             f"{args.repeats} of the process's CPU time and of the wall time.", "",
             "| case | iterations direct, vmapped | CPU s direct, vmapped | CPU vmapped / direct "
             "| wall s direct, vmapped | wall vmapped / direct | max abs dx | abs dE_tot |",
             "|---|---|---|---|---|---|---|---|"]
    for (name, itd, itv, td, tv, dx, de), ratio, wr in zip(rows, ratios, wall_ratios):
        lines.append(f"| {name} | {itd}, {itv} | {td[0]:.3f}, {tv[0]:.3f} | {ratio:.2f} | "
                     f"{td[1]:.3f}, {tv[1]:.3f} | {wr:.2f} | {dx:.1e} | {de:.1e} |")
    lines += ["", f"Median ratio vmapped / direct: CPU time {np.median(ratios):.2f} (range "
              f"{min(ratios):.2f}-{max(ratios):.2f}), wall time {np.median(wall_ratios):.2f} "
              f"(range {min(wall_ratios):.2f}-{max(wall_ratios):.2f}). The vmapped program "
              "keeps the second core partly busy for about the same wall time; where every "
              "core has its own work (the sweeps' workers), the CPU time is what a relaxation "
              "costs."]
    _report.write_section("RESULTS.md", "One shell per call", lines)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
