"""The compacted batch (adhesive_shell.batching) against a loop of single
relaxations and against one vmapped call, on the 64-point grid.

    python benchmarks/compacted.py       # writes the "Compacted batch" section of
                                         # benchmarks/results/RESULTS.md (~6 min)
    python benchmarks/compacted.py --side 4 --slots 4,8   # quicker

The grid: side x side points, C_s 100-900 by C_b 2-12 (the 8 x 8 of the
issue's measurements), fresh starts from the default perturbed sphere, the
paper's mesh (N = 812), float64, tol 1e-6, the default solver (L-BFGS
preconditioned by the springs' Laplacian), no minimum check (the solver path
alone). Compared in one run, interleaved (loop, compacted at each slot count,
..., repeated), each after its programs were compiled once (a first call on
the same grid, not timed; the compacted path compiles one program per ladder
size):

* loop: ``relax_batch`` on one shell at a time (the CPU default of
  ``phase_diagram(..., "fresh")``);
* compacted: ``relax_compacted`` with ``slots`` slots, segments of
  ``--segment`` iterations;
* vmapped (``--vmapped``, off by default: 1598 s for this grid when it was
  measured): the whole grid in one ``relax_batch`` call.

Reported per path: the wall time (median), the share of member-iterations
that are work, and the largest |E_tot| difference from the loop with the
number of points where the two reached different minima (|dE| > 1e-8).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _report  # noqa: E402  (float64, the package on sys.path)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import adhesive_shell as a  # noqa: E402
from adhesive_shell import parallel  # noqa: E402
from adhesive_shell.batching import relax_compacted  # noqa: E402
from adhesive_shell.energy import PAPER_SCENE  # noqa: E402
from adhesive_shell.solve import initial_positions, relax_batch, solver_config  # noqa: E402


def grid(side):
    cs, cb = np.linspace(100, 900, side), np.linspace(2, 12, side)
    C_s, C_b = np.repeat(cs, side), np.tile(cb, side)
    n = side * side
    return a.Params(C_s=C_s, C_b=C_b, eps=np.ones(n), sigma=np.ones(n))


def loop(p, x0, mesh, config):
    out = []
    for i in range(x0.shape[0]):
        one = jax.tree_util.tree_map(lambda v: v[i:i + 1], p)
        r = relax_batch(one, x0[i:i + 1], mesh, PAPER_SCENE, config)
        out.append((float(r.E_tot[0]), int(r.iterations[0])))
    e, its = np.array(out).T
    return e, int(its.sum()), None


def compacted(p, x0, mesh, config, slots, segment):
    r, stats = relax_compacted(p, x0, mesh, PAPER_SCENE, config, slots=slots, segment=segment)
    return np.asarray(r.E_tot), stats.work, stats


def vmapped(p, x0, mesh, config):
    r = relax_batch(p, x0, mesh, PAPER_SCENE, config)
    its = np.asarray(r.iterations)
    return np.asarray(r.E_tot), int(its.sum()), its


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--side", type=int, default=8)
    ap.add_argument("--slots", default="8,16,32")
    ap.add_argument("--segment", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--vmapped", action="store_true")
    args = ap.parse_args(argv)
    mesh = a.icosphere(9, 0.75)
    p = grid(args.side)
    n = args.side ** 2
    x0 = jnp.broadcast_to(jnp.asarray(initial_positions(mesh, 0, 1e-3, 1.0)),
                          (n, mesh.n_beads, 3))
    config = solver_config(np.dtype("float64"), "lbfgs", None, 20000)
    paths = {"loop": lambda: loop(p, x0, mesh, config)}
    for k in (int(v) for v in args.slots.split(",")):
        paths[f"compacted, {k} slots"] = (
            lambda k=k: compacted(p, x0, mesh, config, k, args.segment))
    if args.vmapped:
        paths["vmapped, one call"] = lambda: vmapped(p, x0, mesh, config)
    for fn in paths.values():   # compile every program once
        fn()
    times = {name: [] for name in paths}
    last = {}
    for _ in range(args.repeats):
        for name, fn in paths.items():
            t0 = time.perf_counter()
            last[name] = fn()
            times[name].append(time.perf_counter() - t0)
    e_loop, work_loop, _ = last["loop"]
    lines = ["## Compacted batch", "",
             f"Command: `python benchmarks/compacted.py --side {args.side} --slots {args.slots} "
             f"--segment {args.segment} --repeats {args.repeats}"
             f"{' --vmapped' if args.vmapped else ''}` ({platform.machine()}, "
             f"{parallel.available_cores()} cores, shared, jax {jax.__version__}, backend "
             f"{jax.default_backend()}). {n} fresh starts on C_s 100-900 by C_b 2-12, N = 812, "
             "float64, tol 1e-6, the default solver, no minimum check; interleaved, each path "
             "compiled before it was timed. Work share: member-iterations that advanced a "
             "running relaxation over slot-iterations spent.", "",
             "| path | wall s (median) | x loop | work share | max abs dE_tot vs loop | "
             "other minimum |", "|---|---|---|---|---|---|"]
    t_loop = float(np.median(times["loop"]))
    for name, (e, work, extra) in last.items():
        t = float(np.median(times[name]))
        if name == "loop":
            share = "1 (one shell a call)"
        elif extra is not None and hasattr(extra, "work_share"):
            share = f"{extra.work_share:.3f}"
        else:
            share = f"{work / (len(extra) * int(np.max(extra))):.3f}"
        d = np.abs(e - e_loop)
        lines.append(f"| {name} | {t:.1f} | {t / t_loop:.2f} | {share} | "
                     f"{float(np.max(d)):.2g} | {int(np.sum(d > 1e-8))} |")
    lines += ["", f"- The loop's relaxations took {work_loop} iterations in all "
              f"({work_loop / n:.0f} a point)."]
    _report.write_section("RESULTS.md", "Compacted batch", lines)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
