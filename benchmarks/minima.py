"""What the sweeps' minimum check costs: one row of both continuation
branches with ``check_minima=False`` and ``True``, side by side.

    python benchmarks/minima.py            # writes the "Minimum check" section of
                                           # benchmarks/results/RESULTS.md (~5 min)
    python benchmarks/minima.py --repeats 1 --cb 2:8:0.5   # quicker

The row: C_s = 300 on C_b = 2:8:0.25 (``--cb``), the paper's mesh (N = 812,
float64, tol 1e-6, at most 50000 iterations), ``phase_diagrams(...,
("down", "up"))``, which runs three continuations (down, up from down's end,
up from a fresh start). One unmeasured run of each compiles; then the two are
interleaved ``--repeats`` times (off, on, off, on, ...) in one process, so
each gets the same machine, and the medians of wall and process CPU time are
reported with their ratio. Also: how many states the check pushed off a
saddle, how many it left saddles, how many it could not decide.

Then the cost of one block iteration of the check (LOBPCG, block 4, run to a
fixed 100 iterations with ``decide=False``) at one relaxed state, (300, 5):
one state called directly (what the sweeps do for a chunk of one row), one
state under vmap, two states under vmap (per state), and the four
Hessian-vector products of an iteration alone; medians of 5 of the process
CPU time and of the wall time, after compiling.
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
from adhesive_shell import stability  # noqa: E402
from adhesive_shell.sweep import parse_values  # noqa: E402


def run(cs, cb, mesh, check):
    t0, c0 = time.perf_counter(), time.process_time()
    runs = a.phase_diagrams([cs], cb, ("down", "up"), mesh=mesh, max_iterations=50000,
                            check_minima=check, progress=False)
    return time.perf_counter() - t0, time.process_time() - c0, runs


def _median_seconds(fn, repeats=5):
    """Medians of (process CPU time, wall time) of ``fn()``, after one call."""
    jax.block_until_ready(fn())
    out = []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        jax.block_until_ready(fn())
        out.append((time.process_time() - c0, time.perf_counter() - t0))
    return np.median(np.asarray(out), axis=0)


def iteration_lines(mesh, iterations=100):
    """us per state and block iteration of the check: batch 1 against 2."""
    r = a.relax(a.Params.create(300.0, 5.0), mesh)
    check = stability.MinimumCheck(decide=False)
    m = mesh.astype(jnp.float64)
    rows = []
    for b, vmapped, name in ((1, False, "one state, called directly (the default)"),
                             (1, True, "one state under vmap"),
                             (2, True, "two states under vmap, per state")):
        params = jax.tree_util.tree_map(lambda v: jnp.full((b,), v), r.params)
        x = jnp.broadcast_to(jnp.asarray(r.positions), (b,) + r.positions.shape)
        start = stability.random_start(jax.random.PRNGKey(0), b, mesh, check.block)
        caps = jnp.full(b, iterations, jnp.int32)
        sec = _median_seconds(lambda: stability._check(
            params, x, start, caps, m, a.PAPER_SCENE, check.negative, False,
            vmapped).eigenvalues)
        rows.append((name, 1e6 * sec / iterations / b))
    x = jnp.asarray(r.positions)

    def grad(y):
        return a.PAPER_SCENE.value_and_grad(y, r.params, m)[1]

    hvp = jax.jit(jax.vmap(lambda v: jax.jvp(grad, (x,), (v,))[1]))
    v = jnp.ones((check.block,) + x.shape)
    sec = _median_seconds(lambda: [hvp(v) for _ in range(iterations)][-1])
    lines = ["", f"One block iteration of the check at (300, 5) (block {check.block}, "
             f"{iterations} iterations, decide=False; medians of 5; XLA's default threads, "
             "so the CPU time can exceed the wall time):", "",
             "| | us per state and iteration: process CPU | wall |", "|---|---|---|"]
    lines += [f"| {name} | {us[0]:.0f} | {us[1]:.0f} |" for name, us in rows]
    us = 1e6 * sec / iterations
    lines.append(f"| the {check.block} Hessian-vector products alone | "
                 f"{us[0]:.0f} | {us[1]:.0f} |")
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cs", type=float, default=300.0)
    ap.add_argument("--cb", default="2:8:0.25")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    mesh = a.icosphere(9, 0.75)
    cb = parse_values(args.cb, "--cb")
    for check in (False, True):   # compile
        run(args.cs, cb, mesh, check)
    times = {False: [], True: []}
    last = {}
    for _ in range(args.repeats):
        for check in (False, True):
            wall, cpu, runs = run(args.cs, cb, mesh, check)
            times[check].append((wall, cpu))
            last[check] = runs
    med = {k: np.median(np.asarray(v), axis=0) for k, v in times.items()}
    on = last[True]
    lines = ["## Minimum check", "",
             f"Command: `python benchmarks/minima.py --cb {args.cb} --repeats {args.repeats}` "
             f"({platform.machine()}, {os.cpu_count()} cores, shared). One row, C_s = "
             f"{args.cs:g} on C_b = {args.cb} ({len(cb)} values), both branches (three "
             "continuations, N = 812, float64), interleaved off/on in one process after one "
             "compiling run of each; medians.", "",
             "| check_minima | wall s | process CPU s |", "|---|---|---|",
             f"| False | {med[False][0]:.1f} | {med[False][1]:.1f} |",
             f"| True | {med[True][0]:.1f} | {med[True][1]:.1f} |",
             f"| ratio True / False | {med[True][0] / med[False][0]:.2f} | "
             f"{med[True][1] / med[False][1]:.2f} |", ""]
    for p in ("down", "up"):
        d = on[p]
        lines.append(f"- `{p}` with the check: {int(d['converged'].sum())}/{d['converged'].size} "
                     f"verified minima, {int((d['pushes'] > 0).sum())} pushed off a saddle, "
                     f"{int((d['index'] > 0).sum())} left saddles, "
                     f"{int((d['converged'] & ~d['eigen_decided']).sum())} undecided; lowest "
                     f"eigenvalue {np.nanmin(d['lowest_eigenvalue']):.3g} to "
                     f"{np.nanmax(d['lowest_eigenvalue']):.3g} eps/sigma^2.")
    plain = last[False]
    for p in ("down", "up"):
        moved = np.abs(plain[p]["H_over_R"] - on[p]["H_over_R"]) > 1e-3
        lines.append(f"- `{p}`: H/R differs by more than 1e-3 from the unchecked branch at C_b = "
                     + (", ".join(f"{v:g}" for v in cb[moved[0]]) or "none") + ".")
    lines += iteration_lines(mesh)
    _report.write_section("RESULTS.md", "Minimum check", lines)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
