#!/usr/bin/env python
"""The whole machine against the whole machine: the package's phase diagram
against LAMMPS and SciPy, each given every core; and the wall time of
``adhesive-shell reproduce``.

    make bench                                  # = python benchmarks/machine.py
    python benchmarks/machine.py --no-reproduce # the grid alone (~6 min here)
    python benchmarks/machine.py --side 2 --no-reproduce --results /tmp/R.md  # smoke run
    python benchmarks/machine.py --compare-workers [--compilation-cache]     # one core
                                                # against every core, the package alone

The grid: ``side`` x ``side`` points (default 8 x 8), C_s 100-900 by C_b
2-12, the paper's mesh (N = 812), float64, the same start for everyone
(``initial_positions(mesh, 0)``, the package's default fresh start) and the
same tolerance, max |grad E| <= 1e-6 (``--tol``), recomputed for every
peer's result with the package's gradient.

* **package, its defaults**: ``phase_diagram(cs, cb, "fresh", tol=tol,
  workers=None)``: the defaults of the Python function (the preconditioned
  L-BFGS, the minimum check of every state) with every core
  (``workers=None``, the command line's default), rows handed out one at a
  time to K worker processes. The wall time includes starting the workers
  and their compilations, as a user's call does.
* **package, no check**: the same with ``check_minima=False``, the solver
  alone: the work the peers do.
* **LAMMPS**: ``min_style cg`` (line search forcezero) through the PyPI
  package ``lammps`` (tests/lammps_model.py), one serial LAMMPS instance per
  worker process, K processes, points handed out one at a time.
* **SciPy**: ``scipy.optimize.minimize`` L-BFGS-B (m = 5) on the plain-NumPy
  energy with hand-written gradients (tests/numpy_model.py), K processes
  likewise, BLAS on one thread each.

K = every core this process may run on (``--workers`` to change). Reported:
wall time and throughput of each, the ratios package / peer, and point by
point whether the package's E_tot is the same as the peer's (within 1e-8
relative) or lower ("same or lower" counts both). The project's targets on a
2-core machine: >= 20x LAMMPS, >= 30x SciPy, same or lower at >= 95% of the
points.

``reproduce`` (``--reproduce``, on by default): ``adhesive-shell reproduce
--out TMP`` with its defaults, in a subprocess, timed from start to exit,
with the Figure 2 and branch times of its summary.json; target: at most
2 minutes.

Writes the section "Whole machine" of benchmarks/results/RESULTS.md
(``--results`` for another file) and the raw rows to
benchmarks/results/machine.json, each part as it finishes.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import multiprocessing
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _report  # noqa: E402  (float64, the package and tests/ on sys.path)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import adhesive_shell as a  # noqa: E402
from adhesive_shell import cache, parallel  # noqa: E402

SAME = 1e-8   # relative E_tot difference counted as the same minimum

# ---------------------------------------------------------------- peer workers
# Module-level, so that spawned worker processes can run them.
_PEER = {}


def _peer_init(kind, mesh, line="forcezero"):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if kind == "lammps":
        import lammps_model
        _PEER["shell"] = lammps_model.LammpsShell(mesh, 150.0, 9.0, line=line)
    _PEER.update(kind=kind, mesh=mesh)


def _peer_relax(c, b, x0, tol):
    """One peer relaxation at (C_s, C_b) = (c, b): (E_tot, x, iterations)."""
    if _PEER["kind"] == "lammps":
        shell = _PEER["shell"]
        shell.set_params(c, b)
        s = shell.minimize(x0, tol=tol)
    else:
        from numpy_model import NumpyShell, minimize
        s = minimize(NumpyShell(_PEER["mesh"], c, b), x0, "L-BFGS-B", tol=tol)
    return float(s["E_tot"]), np.asarray(s["x"]), int(s["iterations"])


def peer_grid(kind, mesh, pts, x0, tol, workers):
    """Every point by ``kind`` in ``workers`` processes: (wall s, rows)."""
    env = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                          "MKL_NUM_THREADS")}
    for k in env:
        os.environ[k] = "1"    # inherited by the spawned workers: one BLAS thread each
    try:
        t = time.perf_counter()
        with concurrent.futures.ProcessPoolExecutor(
                max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                initializer=_peer_init, initargs=(kind, mesh)) as pool:
            futures = [pool.submit(_peer_relax, c, b, x0, tol) for c, b in pts]
            out = [f.result() for f in futures]
        wall = time.perf_counter() - t
    finally:
        for k, v in env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return wall, out


# ---------------------------------------------------------------- helpers

def max_grad(x, c, b, mesh):
    _, g = a.PAPER_SCENE.value_and_grad(jnp.asarray(x), a.Params.create(c, b), mesh)
    return float(jnp.max(jnp.abs(g)))


def compare(e_pkg, e_peer):
    """Point by point: 'same', 'package lower', 'peer lower'."""
    out = []
    for p, q in zip(e_pkg, e_peer):
        if not (np.isfinite(p) and np.isfinite(q)):
            out.append("package lower" if np.isfinite(p) else "peer lower")
        elif abs(p - q) <= SAME * abs(q):
            out.append("same")
        else:
            out.append("package lower" if p < q else "peer lower")
    return out


def header(workers):
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    return (f"Machine: {platform.machine()}, {parallel.available_cores()} CPU cores (shared), "
            f"jax {jax.__version__} ({jax.default_backend()}); every engine given {workers} "
            f"worker processes; run at {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
            f"load average {load}.")


def _write(results_dir, results_name, title, lines):
    os.makedirs(results_dir, exist_ok=True)
    old, _report.RESULTS_DIR = _report.RESULTS_DIR, results_dir
    try:
        _report.write_section(results_name, title, lines)
    finally:
        _report.RESULTS_DIR = old


def compare_workers(cs, cb, args, workers, write_section):
    """The package's fresh grid with workers=1 and workers=K, the check on and
    off, interleaved, ``args.repeats`` times; medians."""
    a.phase_diagram(cs[:1], cb[:1], "fresh", tol=args.tol, check_minima=True, workers=1,
                    progress=False)   # this process's compilations, not counted
    times = {}
    for _ in range(args.repeats):
        for check in (False, True):
            for k in (1, workers):
                t = time.perf_counter()
                pd = a.phase_diagram(cs, cb, "fresh", tol=args.tol, check_minima=check,
                                     workers=k, progress=False)
                times.setdefault((check, k), []).append(time.perf_counter() - t)
                e = np.asarray(pd["E_tot"], float)
                times.setdefault(("E", check, k), e)
                print(check, k, f"{times[(check, k)][-1]:.1f} s", flush=True)
    n = len(cs) * len(cb)
    cached = args.compilation_cache
    title = ("Whole machine, compiled programs kept: one core against all" if cached
             else "Whole machine: the package on one core and on all")
    flag = " --compilation-cache" if cached else ""
    lines = [f"## {title}", "",
             f"Command: `python benchmarks/machine.py --compare-workers{flag} --repeats "
             f"{args.repeats}`. " + header(workers), "",
             f"The package alone on the grid of {n} points of the section above, "
             f"`phase_diagram(cs, cb, \"fresh\", tol={args.tol:g}, workers=K)`, one process "
             f"(K = 1) against every core (K = {workers}: this process and {workers - 1} "
             "spawned, whose start and compilations are in the time), interleaved, medians of "
             f"{args.repeats}; this process compiled its programs before"
             + ((", into a compilation cache in a new directory "
                 "(`cache.enable_compilation_cache`, as the command line keeps one), from which "
                 "the spawned workers load them.") if cached else
                (", and the spawned workers compile theirs (no compilation cache: a script's "
                 "default).")), "",
             "| minimum check | K = 1 wall s | K = " + str(workers) + " wall s | speed-up | "
             "max abs dE_tot |", "|---|---|---|---|---|"]
    for check in (True, False):
        t1 = float(np.median(times[(check, 1)]))
        tk = float(np.median(times[(check, workers)]))
        de = float(np.max(np.abs(times[("E", check, 1)] - times[("E", check, workers)])))
        lines.append(f"| {'on (default)' if check else 'off'} | {t1:.1f} | {tk:.1f} | "
                     f"{t1 / tk:.2f} | {de:.1e} |")
    write_section(title, lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--side", type=int, default=8)
    ap.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument("--workers", type=int, default=None,
                    help="processes per engine (default: every core)")
    ap.add_argument("--peers", default="lammps,scipy")
    ap.add_argument("--reproduce", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--compare-workers", action="store_true",
                    help="instead: the package alone, one process against every core, "
                         "interleaved (section 'Whole machine: the package on one core and "
                         "on all')")
    ap.add_argument("--repeats", type=int, default=2, help="with --compare-workers")
    ap.add_argument("--compilation-cache", action="store_true",
                    help="with --compare-workers: keep compiled programs in a new, empty "
                         "directory (as the command line does), so that the spawned workers "
                         "load the programs this process compiled (its own section)")
    ap.add_argument("--results", default=os.path.join(_report.RESULTS_DIR, "RESULTS.md"))
    ap.add_argument("--json", default=None,
                    help="raw rows (default machine.json beside --results)")
    args = ap.parse_args(argv)
    if args.compilation_cache:
        cache.enable_compilation_cache(tempfile.mkdtemp(prefix="jax-cache-"))
    workers = args.workers or parallel.available_cores()
    results_dir, results_name = os.path.split(os.path.abspath(args.results))
    raw_path = args.json or os.path.join(results_dir, "machine.json")
    # A title no other section's heading contains: write_section replaces
    # every section whose heading contains it.
    title = "Whole machine: the package, LAMMPS and SciPy"
    raw = dict(side=args.side, tol=args.tol, workers=workers)

    def write(lines):
        _write(results_dir, results_name, title, lines)
        with open(raw_path, "w") as f:
            json.dump(raw, f, indent=1)

    mesh = a.icosphere(9, 0.75)
    x0 = np.asarray(a.initial_positions(mesh, 0))
    cs, cb = np.linspace(100.0, 900.0, args.side), np.linspace(2.0, 12.0, args.side)
    pts = [(float(c), float(b)) for c in cs for b in cb]
    n = len(pts)
    command = "python benchmarks/machine.py" + (f" --side {args.side}" if args.side != 8 else "")
    lines = [f"## {title} each given every core", "",
             f"Command: `{command}` (`make bench`). " + header(workers), "",
             f"Grid of {n} points ({args.side} x {args.side}, C_s in [100, 900] x C_b in "
             f"[2, 12]), N = 812, float64, the same start, max |grad E| <= {args.tol:g} "
             "(recomputed with the package's gradient for the peers). Method in "
             "`benchmarks/machine.py`.", ""]

    if args.compare_workers:
        return compare_workers(cs, cb, args, workers, write_section=lambda title, lines: (
            _write(results_dir, results_name, title, lines)))
    rows = []
    # The package, first its defaults, then the solver alone. One tiny call
    # first, so that this process's own import and compilation of the
    # observables are not counted (the workers compile theirs in the timing).
    a.phase_diagram(cs[:1], cb[:1], "fresh", tol=args.tol, check_minima=False, workers=1,
                    progress=False)
    for name, check in (("package, its defaults (minimum check on)", True),
                        ("package, no minimum check", False)):
        t = time.perf_counter()
        pd = a.phase_diagram(cs, cb, "fresh", tol=args.tol, check_minima=check, workers=None,
                             progress=False)
        wall = time.perf_counter() - t
        e = np.asarray(pd["E_tot"], float).reshape(-1)
        row = dict(name=name, wall=wall, E=e.tolist(),
                   converged=int(np.sum(np.asarray(pd.converged))),
                   minima=(int(np.sum(np.asarray(pd["index"]) == 0)) if check else None))
        rows.append(row)
        print(name, f"{wall:.1f} s", flush=True)
    e_pkg = np.asarray(rows[0]["E"])
    raw["rows"] = rows

    def table():
        out = ["| engine | wall s | relaxations / s | converged | verified minima | "
               "package (defaults) throughput / this | package E_tot vs this: same, lower, "
               "higher |", "|---|---|---|---|---|---|---|"]
        for r in rows:
            counts = compare(e_pkg, r["E"])
            r["outcomes"] = {k: counts.count(k) for k in ("same", "package lower", "peer lower")}
            out.append(f"| {r['name']} | {r['wall']:.1f} | {n / r['wall']:.2f} | "
                       f"{r['converged']}/{n} | "
                       f"{'' if r.get('minima') is None else str(r['minima']) + '/' + str(n)} | "
                       f"{r['wall'] / rows[0]['wall']:.2f} | "
                       + ", ".join(str(r['outcomes'][k]) for k in
                                   ("same", "package lower", "peer lower")) + " |")
        return out

    write(lines + table())
    for kind in [k.strip() for k in args.peers.split(",") if k.strip()]:
        if kind == "lammps":
            import lammps_model
            ok, why = lammps_model.available()
            if not ok:
                print("LAMMPS skipped:", why, flush=True)
                lines += [f"LAMMPS skipped: {why}.", ""]
                continue
        wall, out = peer_grid(kind, mesh, pts, x0, args.tol, workers)
        grads = [max_grad(x, c, b, mesh) for (c, b), (_, x, _) in zip(pts, out)]
        rows.append(dict(name=("LAMMPS min cg (forcezero)" if kind == "lammps"
                               else "SciPy L-BFGS-B + NumPy") + f", {workers} processes",
                         wall=wall, E=[o[0] for o in out],
                         converged=int(sum(g <= args.tol for g in grads)),
                         iterations=[o[2] for o in out], max_grad=grads))
        print(rows[-1]["name"], f"{wall:.1f} s", flush=True)
        write(lines + table())

    summary = []
    for r in rows[2:]:
        o = r["outcomes"]
        summary.append(f"- Against {r['name']}: throughput ratio {r['wall'] / rows[0]['wall']:.2f}x "
                       f"with the package's defaults, {r['wall'] / rows[1]['wall']:.2f}x without "
                       f"the minimum check; the package's E_tot is the same or lower at "
                       f"{o['same'] + o['package lower']}/{n} points "
                       f"({100 * (o['same'] + o['package lower']) / n:.0f}%).")
    lines += table() + [""] + summary + [""]
    write(lines)

    if args.reproduce:
        out_dir = tempfile.mkdtemp(prefix="reproduce-")
        exe = shutil.which("adhesive-shell", path=os.path.dirname(sys.executable))
        cmd = ([exe] if exe else [sys.executable, "-c",
                                  "from adhesive_shell.cli import main; main()"])
        cmd += ["reproduce", "--out", out_dir]
        t = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t
        summary_json = os.path.join(out_dir, "summary.json")
        info = json.load(open(summary_json)) if os.path.exists(summary_json) else {}
        times = {k: round(v, 1) for k, v in info.get("timings", {}).items()}
        raw["reproduce"] = dict(wall=wall, rc=proc.returncode,
                                figure2_s=times.get("figure2_s"), branches_s=times.get("branches_s"),
                                stderr_tail=proc.stderr[-2000:])
        lines += [f"`adhesive-shell reproduce` with its defaults (`--out DIR`, every core): "
                  f"{wall:.0f} s from start to exit (exit code {proc.returncode}; Figure 2 "
                  f"{times.get('figure2_s')} s, branches {times.get('branches_s')} s by its "
                  "summary.json); target: at most 120 s.", ""]
        write(lines)
        shutil.rmtree(out_dir, ignore_errors=True)
        print(f"reproduce {wall:.0f} s", flush=True)


if __name__ == "__main__":
    main()
