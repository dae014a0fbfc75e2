#!/usr/bin/env python
"""Speed against accuracy, measured; SciPy and LAMMPS baselines.

    make bench                                   # = python benchmarks/speed_accuracy.py
    python benchmarks/speed_accuracy.py --quick  # smoke run, a few minutes
    python benchmarks/speed_accuracy.py --only mesh,baselines

Writes, section by section as each finishes (a killed run keeps what it had):
benchmarks/results/RESULTS.md (sections "Speed against accuracy", "Mesh resolution",
"Baselines", "Where the time goes"), the raw rows in
benchmarks/results/speed_accuracy.json and the Pareto plot benchmarks/results/pareto.png.

Sections:

1. **Knobs at N = 812** (``accuracy``): at one point of each shape class, the
   paper's Figure 2 points (a) (1000, 1000), (b) (150, 9), (c) (150, 2),
   (d) (100, 1.1), every combination of dtype (float64, float32), solver
   (L-BFGS m = 5, the same with ``precondition="laplacian"`` (solver column
   "lbfgs+laplacian", adhesive_shell/precondition.py), nonlinear CG) and
   tolerance on max |grad E| (1e-3 ... 1e-8 for float64 L-BFGS, 1e-3 ... 1e-6 for float64 CG; 1e-3 and 1e-6 in
   float32, which stalls at its round-off floor at every tol <= 1e-3),
   same start (``initial_positions(mesh, 0)``), max_iterations 20000 (the
   default). Error in H/R, Delta (absolute) and E_tot (relative) against a
   float64 L-BFGS reference of the same point at tol = 1e-9 (its status is
   reported). Wall time: median of 3 calls after the first (1 call when the
   first took over 2 s); compile: the first call minus that median.
2. **Mesh resolution** (``mesh``): nu = 4, 8, 9, 16, 32 (N = 162, 642, 812,
   2562, 10242), R = 0.75 sigma fixed, with the continuum quantities of the
   model (docs/model.md) held at their N = 812 values: 2D Young's modulus ~ C_s / L0^2, so
   C_s(N) = C_s * (L0(N) / L0(812))^2; bending rigidity ~ C_b, unchanged;
   adhesion energy per area ~ eps N / (4 pi R^2), so eps(N) = 812 / N. The
   force on a bead then scales like its area, so the tolerance is scaled the
   same way, tol(N) = 1e-7 * 812 / N, which asks every mesh for the same
   accuracy of the continuum force density. Points (b) and (c) (the classes
   that deform; (a) barely does, (d)'s ridge count is itself
   resolution-dependent). Reported per N: H/R, Delta, E_tot and their
   differences from N = 10242; wall time; XLA compile time (``lower().compile()``
   of the single relaxation, like batch.py); throughput of a batched 2 x 2 grid
   (C_s in {150, 300}, C_b in {6, 9}, scaled the same way) in one vmapped call
   (N <= 812 only);
   peak memory as the peak resident set size (``ru_maxrss``) of a fresh Python
   subprocess that compiles and runs one relaxation at that N, minus its RSS
   after importing jax and building the mesh (XLA's buffers are allocated
   outside Python, so tracemalloc would not see them).
3. **Baselines at N = 812** (``baselines``): the plain-NumPy model
   (tests/numpy_model.py) through scipy.optimize.minimize L-BFGS-B (m = 5) and CG,
   and LAMMPS (tests/lammps_model.py, skipped with a message where it does not load),
   min_style cg with the forcezero and the quadratic line search. Before any
   timing: their energies (and the NumPy gradient) against the package's on 3
   random configurations, required to 1e-10 relative. Then one relaxation at
   (150, 9) from the same start to the same tolerance (max |grad E| <= 1e-6,
   recomputed for every result with the package's gradient), and a 16-point
   grid (4 x 4 over the ranges of batch.py's 8 x 8 grid, C_s in [100, 900],
   C_b in [2, 12]; the 64-point grid's vmapped call alone took 1598 s of a
   4035 s run): package batched (one vmapped call, after compiling it), package
   loop (plain, and with precondition="laplacian"), LAMMPS loop, SciPy L-BFGS-B loop, all on the same 16 points. Same minimum: E_tot to 1e-8 relative
   against the package. ``--only baselines --grid-side 8 --no-vmapped-grid``:
   the original 64-point grid, loops only, into a section of its own
   ("Baselines on the 64-point grid"; ~10 min).
4. **Where the time goes** (``profile``): energy+gradient alone against the
   cost per evaluation inside relax, evaluations per iteration, the idle share
   of a vmapped grid (members waiting for the slowest), the SciPy run split
   into our energy and L-BFGS-B's own code, LAMMPS per iteration.

Threads: every engine runs on one thread, so that the comparison is one core
against one core. XLA is started with ``--xla_cpu_multi_thread_eigen=false
intra_op_parallelism_threads=1`` (before jax loads; ``--xla-default-threads``
leaves XLA's pool alone); LAMMPS runs serially (one MPI rank, no OpenMP);
SciPy's OpenBLAS is pinned as below. On this 2-core machine, shared with other
jobs, XLA's default pool was sometimes faster and sometimes several times
slower (28 s against 0.24 s for one relaxation, once, under nice); the profile section
measures both in fresh subprocesses.

SciPy note: OpenBLAS is pinned to one thread (``OPENBLAS_NUM_THREADS=1``, set
before numpy loads). With its default threads on this 2-core machine, shared
with JAX's thread pool, L-BFGS-B's own routine took 4 ms per call and the
relaxation 10.4 s instead of 2.0 s: pinning it is the fair baseline.
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
if "--xla-default-threads" not in sys.argv:
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + SINGLE_THREAD_XLA).strip()

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402

import _report  # noqa: E402  (float64, package on sys.path)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import adhesive_shell as a  # noqa: E402
from adhesive_shell.paper import FIGURE2_POINTS  # noqa: E402
from adhesive_shell.observables import asphericity, indentation  # noqa: E402
from adhesive_shell.solve import relax_batch, solver_config  # noqa: E402

RESULTS = "RESULTS.md"
RAW = os.path.join(_report.RESULTS_DIR, "speed_accuracy.json")
PAPER_NU, RADIUS = 9, 0.75
TOLS = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
REF_TOL = 1e-9
MESH_TOL = 1e-7
NUS = (4, 8, 9, 16, 32)
BATCH_MAX_NU = 16
#: The batched 2 x 2 grid of the mesh section runs up to this nu only (at
#: N = 2562 it took 149 s, twice the four single relaxations, and said
#: nothing the smaller meshes do not).
GRID2X2_MAX_NU = 9
#: float32 stops at its round-off floor (max |grad E| ~ 5e-3 - 1e-2) at every
#: tol <= 1e-3, with identical rows for 1e-4 ... 1e-8 in the recorded run;
#: two tolerances show it.
FLOAT32_TOLS = (1e-3, 1e-6)
#: Nonlinear CG in float64 down to 1e-6 only: in the recorded run its 1e-7 and
#: 1e-8 rows repeated 1e-6's verdict (MAX_ITERATIONS at (a), the other
#: minimum at (d)) at 10% of the whole run's time.
CG_TOLS = (1e-3, 1e-4, 1e-5, 1e-6)
#: Side of the grid of the baselines section (the original 64-point grid took
#: 1598 s batched, 40% of the whole run; 16 points keep the ratios).
GRID_SIDE = 4
BASE_TOL = 1e-6
#: Set from the command line: the baselines' grid side (None: GRID_SIDE) and
#: whether the vmapped call runs (``--grid-side 8 --no-vmapped-grid`` is the
#: issue's 64-point grid, loops only, in a section of its own).
GRID = {"side": None, "vmapped": True}
#: The solver column's name for L-BFGS with precondition="laplacian".
PRE = "lbfgs+laplacian"


# --------------------------------------------------------------------------- helpers

def timed(fn, repeats=3, slow=2.0):
    """(first call s, median s of the calls after it, last output). The first
    call compiles; when it took over ``slow`` s only one call follows it."""
    t = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t
    if first > slow:
        repeats = 1
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return first, statistics.median(times), out


def relax_blocked(*args, **kw):
    """relax, blocked until done; plain L-BFGS unless ``precondition`` is
    given (the rows of this script that say "plain" or name no
    preconditioner are plain L-BFGS, as when they were recorded)."""
    kw.setdefault("precondition", "none")
    r = a.relax(*args, **kw)
    jax.block_until_ready(r.positions)
    return r


def shape_numbers(x, mesh):
    """(H/R, Delta) of one (N, 3) shape, in float64."""
    x = np.asarray(x, dtype=np.float64)
    return (float(indentation(x, float(np.asarray(mesh.radius)), mesh.rest_height)),
            float(asphericity(x)))


def scaled_params(mesh, C_s, C_b, ref_mesh):
    """Params with the continuum quantities of (C_s, C_b, eps = 1) at ref_mesh (docs/model.md)."""
    s = (mesh.mean_spring_length / ref_mesh.mean_spring_length) ** 2
    return a.Params.create(np.asarray(C_s) * s, C_b, eps=np.full(np.shape(C_s), ref_mesh.n_beads / mesh.n_beads))


def check_max_grad(x, p, mesh):
    """max |grad E| of a float64 configuration with the package's gradient."""
    _, g = a.PAPER_SCENE.value_and_grad(jnp.asarray(x, jnp.float64), p, mesh)
    return float(jnp.max(jnp.abs(g)))


def load_raw():
    if os.path.exists(RAW):
        with open(RAW) as f:
            return json.load(f)
    return {}


def save_raw(raw):
    with open(RAW, "w") as f:
        json.dump(raw, f, indent=1)


def header(quick):
    return (f"Command: `python benchmarks/speed_accuracy.py{' --quick' if quick else ''}` "
            f"(`make bench`). Machine: {platform.machine()}, {os.cpu_count()} CPU cores "
            f"(shared), jax {jax.__version__} ({jax.default_backend()}); run at "
            f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average "
            f"{', '.join(f'{v:.1f}' for v in os.getloadavg())}.")


def fmt(v, spec=".1e"):
    return "" if v is None else format(v, spec)


# --------------------------------------------------------------------------- 1. knobs

def accuracy(quick, raw):
    mesh = a.icosphere(PAPER_NU, RADIUS)
    points = [q for q in FIGURE2_POINTS if q[0] == "(b)"] if quick else FIGURE2_POINTS
    tols = (1e-3, 1e-6) if quick else TOLS
    rows = []
    lines = ["## Speed against accuracy at N = 812", "", header(quick), "",
             f"Reference per point: float64 L-BFGS at tol = {REF_TOL:g}. Errors: |H/R - ref|, "
             "|Delta - ref|, |E_tot / ref - 1|. Wall: median of 3 calls after the first "
             "(1 call when the first took over 2 s); compile = first call - wall. 'status' is the solver's.", ""]
    for label, cs, cb in points:
        p = a.Params.create(cs, cb)
        ref = relax_blocked(p, mesh, tol=REF_TOL, max_iterations=200000)
        ref_o = a.observe(ref, mesh)
        ref_h, ref_d, ref_e = ref_o["H_over_R"], ref_o["Delta"], ref_o["E_tot"]
        lines += [f"**{label} ({cs:g}, {cb:g})**: reference {a.optim.Status(ref_o['status']).name}, "
                  f"max |grad E| = {ref_o['max_grad']:.1e}, {ref_o['iterations']} iterations, "
                  f"class {ref_o['shape_class']}, H/R = {ref_h:.6f}, Delta = {ref_d:.6f}, "
                  f"E_tot = {ref_e:.8f}.", "",
                  "| dtype | solver | tol | status | iterations | evals | max abs grad | wall s | compile s | err H/R | err Delta | rel err E_tot |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for dtype in ("float64", "float32"):
            for solver in ("lbfgs", PRE, "cg"):
                keep = (FLOAT32_TOLS if dtype == "float32" else
                        CG_TOLS if solver == "cg" else tols)
                options = (dict(solver="lbfgs", precondition="laplacian") if solver == PRE
                           else dict(solver=solver))
                for tol in [t for t in tols if t in keep]:
                    first, wall, r = timed(lambda: relax_blocked(p, mesh, tol=tol, dtype=dtype,
                                                                 **options))
                    h, d = shape_numbers(r.positions, mesh)
                    row = dict(point=label, C_s=cs, C_b=cb, dtype=dtype, solver=solver, tol=tol,
                               status=a.optim.Status(int(r.status)).name, iterations=int(r.iterations),
                               evals=int(r.n_evals), max_grad=float(r.max_grad), wall=wall,
                               compile=max(first - wall, 0.0), err_H=abs(h - ref_h),
                               err_Delta=abs(d - ref_d),
                               err_E=abs(float(r.E_tot) / ref_e - 1))
                    rows.append(row)
                    lines.append(f"| {dtype} | {solver} | {tol:g} | {row['status']} | "
                                 f"{row['iterations']} | {row['evals']} | {row['max_grad']:.1e} | "
                                 f"{wall:.3f} | {row['compile']:.1f} | {row['err_H']:.1e} | "
                                 f"{row['err_Delta']:.1e} | {row['err_E']:.1e} |")
                    print(label, lines[-1], flush=True)
        lines.append("")
        raw["accuracy"] = rows
        save_raw(raw)
        _report.write_section(RESULTS, "Speed against accuracy", lines + summary(rows))
        pareto(raw)
    return rows


def summary(rows):
    """Per (dtype, solver, tol): summed wall over the points, worst errors."""
    out = ["Summary over the points (wall: sum over the points; errors: the largest; "
           "converged: points that reached tol):", "",
           "| dtype | solver | tol | converged | total wall s | max err H/R | max err Delta | max rel err E_tot |",
           "|---|---|---|---|---|---|---|---|"]
    keys = []
    for r in rows:
        k = (r["dtype"], r["solver"], r["tol"])
        if k not in keys:
            keys.append(k)
    for k in keys:
        sel = [r for r in rows if (r["dtype"], r["solver"], r["tol"]) == k]
        conv = sum(r["status"] == "CONVERGED" for r in sel)
        out.append(f"| {k[0]} | {k[1]} | {k[2]:g} | {conv}/{len(sel)} | "
                   f"{sum(r['wall'] for r in sel):.2f} | {max(r['err_H'] for r in sel):.1e} | "
                   f"{max(r['err_Delta'] for r in sel):.1e} | {max(r['err_E'] for r in sel):.1e} |")
    return out + [""]


# --------------------------------------------------------------------------- 2. mesh

def _proc_status_mb(field):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    return float("nan")


def memory_probe(nu):
    """Run in a subprocess: print JSON {baseline_mb, peak_mb} for one relaxation.

    baseline: resident set (VmRSS) after importing jax and building the mesh;
    then the kernel's peak counter (VmHWM) is reset through /proc/self/clear_refs
    and one relaxation compiled and run (200 iterations: buffers do not grow
    with iterations); peak: VmHWM after it."""
    mesh = a.icosphere(nu, RADIUS)
    ref = a.icosphere(PAPER_NU, RADIUS)
    p = scaled_params(mesh, 150.0, 9.0, ref)
    jax.block_until_ready(jnp.ones(3) + 1)
    base = _proc_status_mb("VmRSS")
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass
    relax_blocked(p, mesh, tol=MESH_TOL * ref.n_beads / mesh.n_beads, max_iterations=200)
    print(json.dumps(dict(baseline_mb=base, peak_mb=_proc_status_mb("VmHWM"))))


def measure_memory(nu):
    out = subprocess.run([sys.executable, os.path.abspath(__file__), "--probe-memory", str(nu)],
                         capture_output=True, text=True, timeout=900)
    try:
        return json.loads(out.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        print("memory probe failed:", out.stderr[-2000:], flush=True)
        return None


def compile_seconds(mesh, config, batch):
    grid = a.Params.create(C_s=np.full(batch, 150.0), C_b=np.full(batch, 9.0))
    x = jnp.zeros((batch, mesh.n_beads, 3))
    t = time.perf_counter()
    relax_batch.lower(grid, x, mesh=mesh, scene=a.PAPER_SCENE, config=config).compile()
    return time.perf_counter() - t


def mesh_study(quick, raw):
    ref_mesh = a.icosphere(PAPER_NU, RADIUS)
    nus = (4, 8, 9) if quick else NUS
    points = [q for q in FIGURE2_POINTS if q[0] in ("(b)", "(c)")]
    rows = []
    for nu in nus:
        mesh = a.icosphere(nu, RADIUS)
        n = mesh.n_beads
        tol = MESH_TOL * ref_mesh.n_beads / n
        config = solver_config(np.float64, "lbfgs", tol, 200000, precondition="none")
        comp = compile_seconds(mesh, config, 1)
        row = dict(nu=nu, N=n, tol=tol, compile=comp, points={})
        # N = 10242: point (b) only and no batched grid (minutes each on 2 cores).
        for label, cs, cb in (points if nu <= BATCH_MAX_NU else points[:1]):
            p = scaled_params(mesh, cs, cb, ref_mesh)
            if nu > BATCH_MAX_NU:
                # Minutes per call: one call, less the compile time measured above.
                t = time.perf_counter()
                r = relax_blocked(p, mesh, tol=tol, max_iterations=200000)
                wall = time.perf_counter() - t - comp
            else:
                _, wall, r = timed(lambda: relax_blocked(p, mesh, tol=tol, max_iterations=200000),
                                   repeats=3, slow=2.0)
            h, d = shape_numbers(r.positions, mesh)
            row["points"][label] = dict(C_s=float(p.C_s), eps=float(p.eps), H=h, Delta=d,
                                        E=float(r.E_tot), wall=wall,
                                        status=a.optim.Status(int(r.status)).name,
                                        iterations=int(r.iterations), evals=int(r.n_evals),
                                        max_grad=float(r.max_grad))
            print(nu, n, label, row["points"][label], flush=True)
        if nu <= GRID2X2_MAX_NU:
            gs = scaled_params(mesh, np.array([150.0, 150.0, 300.0, 300.0]),
                               np.array([6.0, 9.0, 6.0, 9.0]), ref_mesh)
            relax_blocked(gs, mesh, tol=tol, max_iterations=1)  # compile the batched program
            t = time.perf_counter()
            rb = relax_blocked(gs, mesh, tol=tol, max_iterations=200000)
            row["batch_wall"] = time.perf_counter() - t
            row["batch_converged"] = int(np.sum(np.asarray(rb.converged)))
            row["batch_iterations"] = np.asarray(rb.iterations).tolist()
        row["memory"] = measure_memory(nu)
        rows.append(row)
        raw["mesh"] = rows
        save_raw(raw)
        _report.write_section(RESULTS, "Mesh resolution", mesh_lines(rows, points, quick))
        pareto(raw)
    return rows


def finest_of(rows, label):
    """The row of the finest mesh that ran point ``label``."""
    return [r for r in rows if label in r["points"]][-1]


def mesh_lines(rows, points, quick):
    finest = rows[-1]
    lines = ["## Mesh resolution at fixed continuum constants", "", header(quick), "",
             "R = 0.75 sigma; C_s(N) = C_s (L0(N)/L0(812))^2, C_b fixed, eps(N) = 812/N "
             "(docs/model.md); float64 L-BFGS, tol(N) = "
             f"{MESH_TOL:g} * 812/N, max_iterations 200000. Differences are against the finest "
             f"mesh that ran the point (N = {finest['N']} for (b)). Wall: median of 3 calls after "
             "compiling (1 when the first call took over 2 s); at N = 10242 one call, less the "
             "compile time.", "",
             "| N | point | C_s(N) | status | iterations | H/R | Delta | E_tot | dH/R vs finest | dDelta vs finest | rel dE_tot vs finest | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        for label in r["points"]:
            q, f = r["points"][label], finest_of(rows, label)["points"][label]
            lines.append(f"| {r['N']} | {label} | {q['C_s']:.2f} | {q['status']} | {q['iterations']} | "
                         f"{q['H']:.5f} | {q['Delta']:.5f} | {q['E']:.4f} | {abs(q['H'] - f['H']):.1e} | "
                         f"{abs(q['Delta'] - f['Delta']):.1e} | {abs(q['E'] / f['E'] - 1):.1e} | "
                         f"{q['wall']:.2f} |")
    lines += ["", "Cost against N (batched: a 2 x 2 grid, C_s in {150, 300} x C_b in {6, 9}, "
              "scaled, in one vmapped call after compiling it; memory: peak RSS of a fresh "
              "subprocess running one relaxation, minus its RSS before compiling):", "",
              "| N | compile s | wall s (b) | wall s (c) | us per evaluation (b) | batched 2x2 s | relaxations/s batched | batch converged | peak RSS MB | RSS above baseline MB |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        b, c = r["points"]["(b)"], r["points"].get("(c)")
        m = r.get("memory") or {}
        bw = r.get("batch_wall")
        lines.append(f"| {r['N']} | {r['compile']:.1f} | {b['wall']:.2f} | "
                     f"{fmt(c and c['wall'], '.2f')} | "
                     f"{b['wall'] / b['evals'] * 1e6:.0f} | {fmt(bw, '.2f')} | "
                     f"{fmt(bw and 4 / bw, '.2f')} | "
                     f"{str(r['batch_converged']) + '/4' if bw else 'not run'} | "
                     f"{fmt(m.get('peak_mb'), '.0f')} | "
                     f"{fmt(m.get('peak_mb', 0) - m.get('baseline_mb', 0) if m else None, '.0f')} |")
    if len(rows) >= 3:
        lines += ["", "Growth exponents (least-squares slope of log(quantity) against log N "
                  "over the rows above):"]
        logn = np.log([r["N"] for r in rows])
        for name, vals in (("wall (b)", [r["points"]["(b)"]["wall"] for r in rows]),
                           ("us per evaluation (b)",
                            [r["points"]["(b)"]["wall"] / r["points"]["(b)"]["evals"] for r in rows]),
                           ("iterations (b)", [r["points"]["(b)"]["iterations"] for r in rows]),
                           ("compile", [r["compile"] for r in rows]),
                           ("peak RSS above baseline", [(r.get("memory") or {}).get("peak_mb", np.nan)
                                                        - (r.get("memory") or {}).get("baseline_mb", 0)
                                                        for r in rows])):
            ok = np.isfinite(vals) & (np.asarray(vals) > 0)
            if ok.sum() < 2:
                continue
            slope = np.polyfit(logn[ok], np.log(np.asarray(vals)[ok]), 1)[0]
            lines.append(f"- {name}: ~ N^{slope:.2f}")
        convergence = []
        for label, _, _ in points:
            f = finest_of(rows, label)
            for r in rows:
                if r is not f and label in r["points"]:
                    convergence.append(f"{label} N={r['N']}: dH/R {abs(r['points'][label]['H'] - f['points'][label]['H']):.1e}, "
                                       f"dDelta {abs(r['points'][label]['Delta'] - f['points'][label]['Delta']):.1e}")
        lines += ["", "Convergence in N (differences from the finest mesh of each point): "
                  + "; ".join(convergence) + "."]
        needs = []
        for label, _, _ in points:
            f = finest_of(rows, label)
            coarser = [r for r in rows if r is not f and label in r["points"]]
            for key, name in (("H", "H/R"), ("Delta", "Delta")):
                for acc in (1e-2, 1e-3):
                    ok = [abs(r["points"][label][key] - f["points"][label][key]) <= acc for r in coarser]
                    # smallest N from which every finer mesh is within acc
                    first = next((coarser[i]["N"] for i in range(len(ok)) if all(ok[i:])), None)
                    needs.append(f"{label} {name} to {acc:g}: "
                                 + (f"N >= {first}" if first else f"more than N = {coarser[-1]['N'] if coarser else '?'}"))
        lines += ["", "Resolution needed (every mesh from this N up agrees with the finest to the "
                  "accuracy given): " + "; ".join(needs) + "."]
    return lines + [""]


# --------------------------------------------------------------------------- 3. baselines

def baselines(quick, raw):
    import lammps_model
    from numpy_model import NumpyShell, minimize

    mesh = a.icosphere(PAPER_NU, RADIUS)
    x0 = a.initial_positions(mesh, 0)
    big = GRID["side"] is not None
    title = ("Baselines on the 64-point grid" if big else "Baselines: SciPy and LAMMPS")
    tag = "_grid64" if big else ""
    lines = [("## Baselines on the 64-point grid: loops only "
              "(`--only baselines --grid-side 8 --no-vmapped-grid`)" if big else
              "## Baselines: SciPy and LAMMPS against the package"), "",
             header(quick), ""]
    ok, why = lammps_model.available()
    if not ok:
        lines += [f"LAMMPS skipped: {why}.", ""]
        print("LAMMPS skipped:", why, flush=True)
    # Same energy before any timing.
    rng = np.random.default_rng(5)
    p = a.Params.create(150.0, 9.0)
    shell = NumpyShell(mesh, 150.0, 9.0)
    lmp = lammps_model.LammpsShell(mesh, 150.0, 9.0) if ok else None
    worst = {"numpy E": 0.0, "numpy grad": 0.0, "LAMMPS E": 0.0}
    for _ in range(3):
        x = x0 + 0.02 * rng.standard_normal(x0.shape)
        e, g = a.PAPER_SCENE.value_and_grad(jnp.asarray(x), p, mesh)
        e_np, g_np = shell.value_and_grad(x.reshape(-1))
        worst["numpy E"] = max(worst["numpy E"], abs(e_np / float(e) - 1))
        worst["numpy grad"] = max(worst["numpy grad"], float(np.max(np.abs(g_np - np.asarray(g).reshape(-1)))
                                                             / np.max(np.abs(g))))
        if lmp:
            comp = a.PAPER_SCENE.components(jnp.asarray(x), p, mesh)
            el = lmp.energies(x)
            worst["LAMMPS E"] = max([worst["LAMMPS E"]] + [abs(el[k] / float(v) - 1) for k, v in comp.items()])
    if max(worst.values()) > 1e-10:
        raise SystemExit(f"baseline energies differ from the package's: {worst}")
    lines += ["Energies on 3 random configurations (start + 0.02 sigma noise), largest relative "
              "difference from the package: " + ", ".join(f"{k} {v:.1e}" for k, v in worst.items())
              + (" (LAMMPS: per term E_s, E_b, W)" if lmp else "") + ".", ""]

    # One relaxation at (150, 9).
    single = []
    _, wall, r = timed(lambda: relax_blocked(p, mesh, tol=BASE_TOL))
    e_ours = float(r.E_tot)
    single.append(dict(name="adhesive_shell relax (L-BFGS m=5, float64)", wall=wall, E=e_ours,
                       grad=float(r.max_grad), iterations=int(r.iterations), evals=int(r.n_evals)))
    _, wall, r = timed(lambda: relax_blocked(p, mesh, tol=BASE_TOL, precondition="laplacian"))
    single.append(dict(name="adhesive_shell relax, precondition='laplacian'", wall=wall,
                       E=float(r.E_tot), grad=float(r.max_grad), iterations=int(r.iterations),
                       evals=int(r.n_evals)))
    for method in ("L-BFGS-B", "CG"):
        t = time.perf_counter()
        s = minimize(shell, x0, method, tol=BASE_TOL)
        single.append(dict(name=f"SciPy {method} + NumPy", wall=time.perf_counter() - t, E=s["E_tot"],
                           grad=s["max_grad"], iterations=s["iterations"], evals=s["evaluations"],
                           note=s["message"]))
        print(single[-1], flush=True)
    if lmp:
        for line in ("forcezero", "quadratic"):
            lmp.line = line
            _, wall, s = timed(lambda: lmp.minimize(x0, tol=BASE_TOL), repeats=3)
            single.append(dict(name=f"LAMMPS min cg, line {line}", wall=wall, E=s["E_tot"],
                               grad=check_max_grad(s["x"], p, mesh), iterations=s["iterations"],
                               evals=None))
            print(single[-1], flush=True)
        lmp.line = "forcezero"
    lines += [f"One relaxation at (150, 9), N = 812, same start, target max |grad E| <= {BASE_TOL:g} "
              "(recomputed with the package's gradient); package wall: median of 3 after "
              "compiling, LAMMPS median of 3, SciPy one run:", "",
              "| solver | wall s | time / package | iterations | evals | final max abs grad | E_tot | rel diff E_tot vs package |",
              "|---|---|---|---|---|---|---|---|"]
    for s in single:
        lines.append(f"| {s['name']} | {s['wall']:.3f} | {s['wall'] / single[0]['wall']:.1f} | "
                     f"{s['iterations']} | {s['evals'] if s['evals'] is not None else 'n/a'} | "
                     f"{s['grad']:.1e} | {s['E']:.9f} | {abs(s['E'] / e_ours - 1):.1e} |")
    notes = [f"{s['name']}: {s['note'].rstrip('.')}" for s in single if s.get("note")]
    lines += ["", "SciPy's own stop messages: " + "; ".join(notes) + ".", ""]
    raw["baselines_single" + tag] = single
    save_raw(raw)
    _report.write_section(RESULTS, title, lines)

    # The grid.
    side = 2 if quick else (GRID["side"] or GRID_SIDE)
    cs, cb = np.linspace(100.0, 900.0, side), np.linspace(2.0, 12.0, side)
    pts = [(c, b) for c in cs for b in cb]
    grid = a.Params.create(C_s=[q[0] for q in pts], C_b=[q[1] for q in pts])
    results = []
    compile_batched, batched, rb = float("nan"), None, None
    if GRID["vmapped"]:
        t = time.perf_counter()
        relax_blocked(grid, mesh, tol=BASE_TOL, max_iterations=1)  # compile the batched program
        compile_batched = time.perf_counter() - t
        t = time.perf_counter()
        rb = relax_blocked(grid, mesh, tol=BASE_TOL)
        batched = time.perf_counter() - t
        results.append(dict(name="package, batched (one vmapped call)", wall=batched,
                            E=np.asarray(rb.E_tot).tolist(),
                            converged=int(np.sum(np.asarray(rb.converged)))))
    t = time.perf_counter()
    loop = [relax_blocked(a.Params.create(c, b), mesh, tol=BASE_TOL) for c, b in pts]
    loop_wall = time.perf_counter() - t
    e_ref = np.array([float(r.E_tot) for r in loop])
    results.append(dict(name="package, loop of relax", wall=loop_wall, E=e_ref.tolist(),
                        converged=sum(bool(r.converged) for r in loop)))
    # The package's grid: the vmapped call where it ran, else the loop (what
    # phase_diagram does on a CPU, batched=None).
    package = batched if batched is not None else loop_wall
    relax_blocked(a.Params.create(*pts[0]), mesh, tol=BASE_TOL, precondition="laplacian")
    t = time.perf_counter()
    loop_pre = [relax_blocked(a.Params.create(c, b), mesh, tol=BASE_TOL, precondition="laplacian")
                for c, b in pts]
    pre_wall = time.perf_counter() - t
    results.append(dict(name="package, loop of relax, precondition='laplacian'", wall=pre_wall,
                        E=[float(r.E_tot) for r in loop_pre],
                        converged=sum(bool(r.converged) for r in loop_pre)))
    print([r["wall"] for r in results], flush=True)
    if lmp:
        t = time.perf_counter()
        out = []
        for c, b in pts:
            lmp.set_params(c, b)
            s = lmp.minimize(x0, tol=BASE_TOL)
            out.append((s["E_tot"], check_max_grad(s["x"], a.Params.create(c, b), mesh)))
        results.append(dict(name="LAMMPS loop (min cg, forcezero)", wall=time.perf_counter() - t,
                            E=[o[0] for o in out], converged=sum(o[1] <= BASE_TOL for o in out)))
        print(results[-1]["wall"], flush=True)
    t = time.perf_counter()
    out = []
    split = {"energy": 0.0}
    for c, b in pts:
        sh = NumpyShell(mesh, c, b)
        fg = sh.value_and_grad

        def counted(flat, fg=fg):
            t0 = time.perf_counter()
            v = fg(flat)
            split["energy"] += time.perf_counter() - t0
            return v

        sh.value_and_grad = counted
        s = minimize(sh, x0, "L-BFGS-B", tol=BASE_TOL)
        out.append((s["E_tot"], s["converged"], s["evaluations"]))
    scipy_wall = time.perf_counter() - t
    results.append(dict(name="SciPy L-BFGS-B loop", wall=scipy_wall, E=[o[0] for o in out],
                        converged=sum(o[1] for o in out), energy_share=split["energy"] / scipy_wall,
                        evals=sum(o[2] for o in out)))
    print(results[-1]["wall"], flush=True)
    n = len(pts)
    lines += [f"Grid of {n} points ({side} x {side}, C_s in [100, 900] x C_b in [2, 12]), "
              f"tol {BASE_TOL:g}, same start. "
              + (f"Package batched: one run after compiling it ({compile_batched:.1f} s, not "
                 "counted); " if batched is not None else
                 "No vmapped call (on this CPU it is the slowest path: see the 16-point grid "
                 "above); ")
              + "loops: one run each, package loops after compiling. 'same minimum': points "
              "whose E_tot is within 1e-8 relative of the package loop's.", "",
              "| solver | wall s | relaxations / s | converged | same minimum | package "
              + ("batched" if batched is not None else "loop") + " throughput / this |",
              "|---|---|---|---|---|---|"]
    for res in results:
        same = int(np.sum(np.abs(np.asarray(res["E"]) / e_ref - 1) <= 1e-8))
        res["same_minimum"] = same
        lines.append(f"| {res['name']} | {res['wall']:.1f} | {n / res['wall']:.2f} | "
                     f"{res['converged']}/{n} | {same}/{n} | {res['wall'] / package:.2f} |")
    loop_best = min(results, key=lambda r: r["wall"])
    lmp_wall = next((r["wall"] for r in results if r["name"].startswith("LAMMPS")), float("nan"))
    lines += ["", "Targets of the issue: package grid >= 20x LAMMPS loop and >= 50x SciPy "
              "loop throughput. Package "
              + ("batched" if batched is not None else "grid (the loop, the CPU default)")
              + f" / LAMMPS loop = {lmp_wall / package:.2f}x; "
              f"/ SciPy loop = {scipy_wall / package:.2f}x. Package loop / SciPy loop = "
              f"{scipy_wall / loop_wall:.2f}x, / LAMMPS loop = {lmp_wall / loop_wall:.2f}x; "
              f"preconditioned loop / SciPy loop = {scipy_wall / pre_wall:.2f}x, / LAMMPS loop "
              f"= {lmp_wall / pre_wall:.2f}x. Fastest: {loop_best['name']}. (On a CPU "
              "`phase_diagram(s)` runs a fresh grid as the loop: `batched=None`.)", ""]
    raw["baselines_grid" + tag] = dict(
                                 points=n, compile_batched=compile_batched, results=results,
                                 batched_iterations=(np.asarray(rb.iterations).tolist()
                                                     if rb is not None else None),
                                 loop_iterations=[int(r.iterations) for r in loop],
                                 preconditioned_iterations=[int(r.iterations) for r in loop_pre],
                                 loop_evals=[int(r.n_evals) for r in loop])
    save_raw(raw)
    _report.write_section(RESULTS, title, lines)
    pareto(raw)
    if lmp:
        lmp.close()


# --------------------------------------------------------------------------- 4. profile

def thread_probe():
    """Run in a subprocess: print JSON {wall} of one (150, 9) relaxation (median of 5)."""
    mesh = a.icosphere(PAPER_NU, RADIUS)
    p = a.Params.create(150.0, 9.0)
    _, wall, _ = timed(lambda: relax_blocked(p, mesh), repeats=5)
    print(json.dumps(dict(wall=wall, xla_flags=os.environ.get("XLA_FLAGS", ""))))


def measure_threads():
    """{single, default}: relaxation wall s with one XLA thread and with XLA's default pool."""
    out = {}
    for name, extra in (("single", []), ("default", ["--xla-default-threads"])):
        env = dict(os.environ)
        env["XLA_FLAGS"] = env.get("XLA_FLAGS", "").replace(SINGLE_THREAD_XLA, "").strip()
        res = subprocess.run([sys.executable, os.path.abspath(__file__), "--probe-threads"] + extra,
                             capture_output=True, text=True, timeout=600, env=env)
        try:
            out[name] = json.loads(res.stdout.strip().splitlines()[-1])["wall"]
        except (IndexError, json.JSONDecodeError, KeyError):
            print("thread probe failed:", res.stderr[-2000:], flush=True)
            out[name] = None
    return out

def profile(quick, raw):
    mesh = a.icosphere(PAPER_NU, RADIUS)
    p = a.Params.create(150.0, 9.0)
    x = jnp.asarray(a.initial_positions(mesh, 0))
    lines = ["## Where the time goes", "", header(quick), ""]
    rows = []
    for dtype in ("float64", "float32"):
        pd, md, xd = p.astype(dtype), mesh.astype(dtype), x.astype(dtype)
        fg = jax.jit(lambda y: a.PAPER_SCENE.value_and_grad(y, pd, md))
        jax.block_until_ready(fg(xd))
        reps = 300

        def loop():
            out = None
            for _ in range(reps):
                out = fg(xd)
            return jax.block_until_ready(out)

        per = timed(loop, repeats=5)[1] / reps
        _, wall, r = timed(lambda: relax_blocked(p, mesh, tol=1e-6 if dtype == "float64" else 1e-2,
                                                 dtype=dtype))
        rows.append((dtype, per, wall, int(r.iterations), int(r.n_evals)))
    lines += ["Energy + gradient alone (jitted, hand-written gradient, mesh constant, median of "
              "5 x 300 calls) against the cost per evaluation inside one relaxation at (150, 9) "
              "(default tol of the dtype):", "",
              "| dtype | us per fg alone | relax wall s | iterations | evals | evals / iteration | us per eval in relax | share of relax in fg |",
              "|---|---|---|---|---|---|---|---|"]
    for dtype, per, wall, it, ev in rows:
        lines.append(f"| {dtype} | {per * 1e6:.0f} | {wall:.3f} | {it} | {ev} | {ev / it:.2f} | "
                     f"{wall / ev * 1e6:.0f} | {per * ev / wall:.0%} |")
    g = raw.get("baselines_grid")
    if g:
        its = np.asarray(g["batched_iterations"])
        lines += ["", f"vmapped grid of {g['points']} points: iterations per member min / median / "
                  f"max = {its.min()} / {int(np.median(its))} / {its.max()}; the loop runs "
                  f"max x B = {its.max() * its.size} member-iterations of which "
                  f"{its.sum() / (its.max() * its.size):.0%} are work, the rest members frozen "
                  "after converging, waiting for the slowest."]
        for res in g["results"]:
            if "energy_share" in res:
                lines.append(f"SciPy L-BFGS-B loop: {res['energy_share']:.0%} of its time in the NumPy "
                             f"energy+gradient ({res['evals']} evaluations, "
                             f"{res['wall'] * res['energy_share'] / res['evals'] * 1e6:.0f} us each), "
                             "the rest in L-BFGS-B's own code and SciPy's wrapper.")
    single = raw.get("baselines_single") or []
    for s in single:
        if s["name"].startswith("LAMMPS") and s["iterations"]:
            lines.append(f"{s['name']}: {s['wall'] / s['iterations'] * 1e6:.0f} us per iteration "
                         f"({s['iterations']} iterations).")
    th = measure_threads()
    if th["single"] and th["default"]:
        lines += ["", f"XLA threads: one relaxation at (150, 9), median of 5, in fresh subprocesses: "
                  f"{th['single']:.3f} s on one XLA thread, {th['default']:.3f} s with XLA's default "
                  f"thread pool ({th['default'] / th['single']:.1f}x) on this shared 2-core machine."]
    raw["threads"] = th
    save_raw(raw)
    _report.write_section(RESULTS, "Where the time goes", lines + [""])


# --------------------------------------------------------------------------- plot

def pareto(raw):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    floor = 1e-16
    rows = raw.get("accuracy", [])
    styles = {("float64", "lbfgs"): ("C0", "o"), ("float64", "cg"): ("C1", "s"),
              ("float32", "lbfgs"): ("C2", "^"), ("float32", "cg"): ("C3", "v"),
              ("float64", PRE): ("C4", "P"), ("float32", PRE): ("C5", "X")}
    for ax, key, label in zip(axes, ("err_H", "err_Delta", "err_E"),
                              ("|H/R - reference|", "|Delta - reference|", "|E_tot / reference - 1|")):
        for (dt, sv), (color, marker) in styles.items():
            sel = [r for r in rows if r["dtype"] == dt and r["solver"] == sv]
            if sel:
                ax.scatter([r["wall"] for r in sel], [max(r[key], floor) for r in sel],
                           c=color, marker=marker, s=[14 + 6 * -math.log10(r["tol"]) for r in sel],
                           alpha=0.75, label=f"{dt} {sv} (N=812; larger = tighter tol)")
        mesh = raw.get("mesh", [])
        if len(mesh) > 1:
            pk = {"err_H": "H", "err_Delta": "Delta", "err_E": "E"}[key]
            for r in mesh:
                for lab in r["points"]:
                    f = finest_of(mesh, lab)
                    if f is r:
                        continue
                    q, f = r["points"][lab], f["points"][lab]
                    err = abs(q[pk] / f[pk] - 1) if key == "err_E" else abs(q[pk] - f[pk])
                    ax.scatter(q["wall"], max(err, floor), c="k", marker="D", s=18)
                    ax.annotate(f"N={r['N']}", (q["wall"], max(err, floor)), fontsize=6)
            refs = ", ".join(sorted({f"{lab}: N={finest_of(mesh, lab)['N']}"
                                     for r in mesh for lab in r["points"]}))
            ax.scatter([], [], c="k", marker="D", s=18,
                       label=f"mesh N vs the finest that ran the point ({refs})")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("wall time per relaxation [s]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower left")
    fig.suptitle("Speed against accuracy (benchmarks/speed_accuracy.py); errors against a "
                 f"float64 tol={REF_TOL:g} reference, floored at {floor:g}", fontsize=10)
    fig.tight_layout()
    path = os.path.join(_report.RESULTS_DIR, "pareto.png")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print("wrote", path, flush=True)


# --------------------------------------------------------------------------- main

SECTIONS = {"accuracy": accuracy, "mesh": mesh_study, "baselines": baselines, "profile": profile}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: fewer points, tolerances, meshes")
    ap.add_argument("--only", default=",".join(SECTIONS),
                    help=f"comma-separated sections to run, of {','.join(SECTIONS)}")
    ap.add_argument("--xla-default-threads", action="store_true",
                    help="leave XLA's CPU thread pool at its default (multi-threaded)")
    ap.add_argument("--grid-side", type=int, default=None,
                    help=f"side of the baselines' grid (default {GRID_SIDE}); with another "
                         "side its results go to a section of their own")
    ap.add_argument("--no-vmapped-grid", action="store_true",
                    help="skip the vmapped call on the baselines' grid")
    ap.add_argument("--probe-memory", type=int, metavar="NU", help=argparse.SUPPRESS)
    ap.add_argument("--probe-threads", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.probe_memory is not None:
        memory_probe(args.probe_memory)
        return
    if args.probe_threads:
        thread_probe()
        return
    GRID["side"] = args.grid_side if args.grid_side not in (None, GRID_SIDE) else None
    GRID["vmapped"] = not args.no_vmapped_grid
    only = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = [s for s in only if s not in SECTIONS]
    if unknown:
        raise SystemExit(f"unknown section(s) {unknown}; choose from {list(SECTIONS)}")
    raw = load_raw()
    t0 = time.perf_counter()
    for name in only:
        t = time.perf_counter()
        SECTIONS[name](args.quick, raw)
        print(f"section {name}: {time.perf_counter() - t:.0f} s", flush=True)
    print(f"total {time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
