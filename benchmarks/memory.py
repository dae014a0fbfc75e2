#!/usr/bin/env python
"""Peak memory of a batch of relaxations: XLA's plan, the estimate relax uses,
and the resident memory a run takes.

    python benchmarks/memory.py                      # N = 812, float64 and float32
    python benchmarks/memory.py --sizes 1,16,256 --measured-max 16

For the paper's mesh (``icosphere(9, 0.75)``, N = 812), in float64 and
float32, at batch sizes 1, 16, 256, 1024, 4096 of the default solver
(L-BFGS m = 5, preconditioned), one vmapped call (``relax_batch``):

* **XLA plan**: ``relax_batch.lower(...).compile().memory_analysis()`` of that
  batch size (abstract arguments, nothing allocated): argument + output +
  temp - alias bytes, and the temp part alone.
* **Estimate**: ``solve.memory_estimate(...).peak(B)``, the line through the
  plans at B = 1 and 2 that ``relax`` uses to split a batch (its compile
  time in the header); the ratio estimate / plan.
* **Measured** (B <= ``--measured-max``): a fresh subprocess builds the batch
  (params and starts in NumPy), reads its resident set (VmRSS) after
  importing jax and building the mesh and the batch (the baseline), compiles
  the program ahead of time, puts the arguments on the device, reads VmRSS
  again, resets the kernel's peak counter (VmHWM, through
  /proc/self/clear_refs) and runs ``--iterations`` solver iterations (tol
  1e-30, so that no member stops early; buffers do not grow with
  iterations). Reported: the peak of the whole process above the baseline
  (compilation included: the larger of VmHWM after compiling and after the
  run, as ``ru_maxrss`` would say), and the run's own peak above the RSS
  just before it (its outputs and temporaries, to set against XLA's output
  + temp). XLA's buffers are allocated outside Python, so tracemalloc would
  not see them.

Writes the section "Memory" of benchmarks/results/RESULTS.md and prints the
table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

import _report  # noqa: F401  (float64, package on sys.path)
import jax
import jax.numpy as jnp
import numpy as np

import adhesive_shell as a
from adhesive_shell import memory, solve

RESULTS = "RESULTS.md"
NU, RADIUS = 9, 0.75
SIZES = (1, 16, 256, 1024, 4096)
DTYPES = ("float64", "float32")
#: Measured in a subprocess up to this batch size: on the shared 2-core CPU
#: 16 shells took 1.1 s for 20 iterations, so 256 take ~17 s and 1024 over a
#: minute per dtype; 256 keeps the whole run near 5 minutes.
MEASURED_MAX = 256
ITERATIONS = 20
MIB = 2.0 ** 20


def _status_kb(field):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    return None


def _reset_peak():
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def batch(mesh, size, dt):
    """A batch of ``size`` shells (C_s, C_b spread over the paper's ranges),
    each from the documented start: NumPy params and starts."""
    rng = np.random.default_rng(0)
    params = a.Params.create(C_s=rng.uniform(100, 900, size), C_b=rng.uniform(2, 12, size))
    starts = np.repeat(a.initial_positions(mesh)[None], size, axis=0)
    return params, starts


def config(dt, iterations=None):
    if iterations is None:
        return solve.solver_config(dt)
    return solve.solver_config(dt, tol=1e-30, max_iterations=iterations)


def plan_of(compiled):
    """XLA's plan of a compiled program: total (argument + output + temp -
    alias), temp and output bytes."""
    s = compiled.memory_analysis()
    total = (s.argument_size_in_bytes + s.output_size_in_bytes + s.temp_size_in_bytes
             - s.alias_size_in_bytes)
    return dict(total=int(total), temp=int(s.temp_size_in_bytes),
                output=int(s.output_size_in_bytes))


def planned(mesh, size, dt, cfg):
    """:func:`plan_of` relax_batch at ``size`` (abstract arguments)."""
    m = mesh.astype(dt)
    sds = jax.ShapeDtypeStruct
    p = jax.tree_util.tree_map(lambda _: sds((size,), dt), a.Params.create(1.0, 1.0))
    return plan_of(solve.relax_batch.lower(p, sds((size, mesh.n_beads, 3), dt), m,
                                           a.PAPER_SCENE, cfg).compile())


def probe(dtype, size, iterations):
    """Run in a subprocess: print JSON with the RSS readings (kB) of one run."""
    dt = np.dtype(dtype)
    mesh = a.icosphere(NU, RADIUS)
    params, starts = batch(mesh, size, dt)
    jax.block_until_ready(jnp.ones(3) + 1)
    base = _status_kb("VmRSS")
    cfg = config(dt, iterations)
    m = mesh.astype(dt)
    p = params.astype(dt)
    x = jnp.asarray(starts, dt)
    compiled = solve.relax_batch.lower(p, x, m, a.PAPER_SCENE, cfg).compile()
    jax.block_until_ready((p, x))
    compile_hwm = _status_kb("VmHWM")
    before = _status_kb("VmRSS")
    reset = _reset_peak()
    t = time.perf_counter()
    out = jax.block_until_ready(compiled(p, x))
    wall = time.perf_counter() - t
    run_hwm = _status_kb("VmHWM")
    assert int(np.max(np.asarray(out.iterations))) <= iterations
    print(json.dumps(dict(base_kb=base, compile_hwm_kb=compile_hwm, before_kb=before,
                          run_hwm_kb=run_hwm, reset=reset, wall_s=wall,
                          iterations=int(np.max(np.asarray(out.iterations))),
                          plan=plan_of(compiled))))


def measure(dtype, size, iterations):
    out = subprocess.run([sys.executable, os.path.abspath(__file__), "--probe", dtype,
                          str(size), str(iterations)], capture_output=True, text=True,
                         timeout=900)
    try:
        return json.loads(out.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        print("memory probe failed:", out.stderr[-2000:], flush=True)
        return None


def mib(n):
    return "" if n is None else f"{n / MIB:.1f}"


def header(argv, available, probe_s):
    cmd = " ".join(["python", "benchmarks/memory.py"] + argv)
    mem = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    return (f"Command: `{cmd}`. Machine: {platform.machine()}, {os.cpu_count()} CPU cores "
            f"(shared), {mem / 2**30:.0f} GiB RAM ({available / 2**30:.1f} GiB available at the "
            f"start, memory.available_bytes), jax {jax.__version__} ({jax.default_backend()}); "
            f"run at {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average "
            f"{', '.join(f'{v:.1f}' for v in os.getloadavg())}. The estimate's two "
            f"compilations (B = 1 and 2, once per mesh, scene, solver settings and dtype): "
            + ", ".join(f"{k} {v:.1f} s" for k, v in probe_s.items()) + ".")


def main(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)))
    ap.add_argument("--dtypes", default=",".join(DTYPES))
    ap.add_argument("--measured-max", type=int, default=MEASURED_MAX)
    ap.add_argument("--iterations", type=int, default=ITERATIONS)
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    mesh = a.icosphere(NU, RADIUS)
    available = memory.available_bytes()
    rows, probe_s = [], {}
    for dtype in args.dtypes.split(","):
        dt = np.dtype(dtype)
        cfg = config(dt)
        est = solve.memory_estimate(mesh=mesh, dtype=dtype)
        probe_s[dtype] = est.compile_s
        print(f"{dtype}: estimate {est.per_member / MIB:.3f} MiB per member + "
              f"{est.fixed / MIB:.3f} MiB ({est.compile_s:.1f} s)", flush=True)
        for size in sizes:
            # The measured run's own program is the plan (max_iterations and
            # tol do not change XLA's buffers); the others are compiled here.
            run = measure(dtype, size, args.iterations) if size <= args.measured_max else None
            plan = run["plan"] if run else planned(mesh, size, dt, cfg)
            row = dict(dtype=dtype, B=size, plan=plan, estimate=est.peak(size), run=run,
                       per_member=est.per_member, fixed=est.fixed)
            rows.append(row)
            print(json.dumps(row), flush=True)
    budget = memory.MEMORY_FRACTION * available
    lines = ["## Memory",
             header(argv, available, probe_s), "",
             f"N = {mesh.n_beads} (`icosphere({NU}, {RADIUS})`), the paper's scene, the default "
             "solver (L-BFGS m = 5, preconditioned), one vmapped call (`relax_batch`) of B "
             "shells. XLA plan: `relax_batch.lower(...).compile().memory_analysis()` at that B, "
             "argument + output + temp bytes (and temp alone). Estimate: the line through the "
             "plans at B = 1 and 2 (`solve.memory_estimate`), which `relax` compares with "
             f"MEMORY_FRACTION = {memory.MEMORY_FRACTION} of the available memory to split a "
             f"batch (of more than {memory.ESTIMATE_MIN_BATCH} shells). Measured (B <= "
             f"{args.measured_max}): a fresh subprocess, {args.iterations} iterations at "
             "tol 1e-30; 'peak above import': the process's peak resident set (compilation "
             "included) above its RSS after importing jax and building the mesh and the batch; "
             "'run above its start': the run's peak (VmHWM reset after compiling) above the RSS "
             "just before it, with the arguments already on the device, to set against XLA's "
             "output + temp.", "",
             "| dtype | B | XLA plan MiB | of which temp MiB | estimate MiB | estimate / plan "
             "| measured: peak above import MiB | measured: run above its start MiB "
             "| XLA output + temp MiB | run s | chunk relax would use here |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        plan, run = r["plan"], r["run"]
        est = memory.MemoryEstimate(fixed=r["fixed"], per_member=r["per_member"])
        chunk = memory.chunk_size(r["B"], est, available) if r["B"] > memory.ESTIMATE_MIN_BATCH \
            else r["B"]
        peak = above = wall = None
        if run:
            peak = (max(run["compile_hwm_kb"], run["run_hwm_kb"]) - run["base_kb"]) * 1024
            above = (run["run_hwm_kb"] - run["before_kb"]) * 1024 if run["reset"] else None
            wall = run["wall_s"]
        lines.append(
            f"| {r['dtype']} | {r['B']} | {mib(plan['total'])} | {mib(plan['temp'])} "
            f"| {mib(r['estimate'])} | {r['estimate'] / plan['total']:.3f} | {mib(peak)} "
            f"| {mib(above)} | {mib(plan['output'] + plan['temp'])} "
            f"| {'' if wall is None else f'{wall:.2f}'} | {chunk} |")
    per = {r["dtype"]: r["per_member"] for r in rows}
    lines += ["", "Per member (the estimate's slope): "
              + ", ".join(f"{k} {v / MIB:.3f} MiB" for k, v in per.items())
              + f". Budget here: {memory.MEMORY_FRACTION} x {available / 2**30:.1f} GiB = "
              f"{budget / 2**30:.1f} GiB; 'chunk': the batch size per call that `relax` "
              "would choose on this machine (the whole batch when it fits)."]
    _report.write_section(RESULTS, "Memory", lines)
    print("\n".join(lines))


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--probe":
        probe(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
    else:
        main(sys.argv[1:])
