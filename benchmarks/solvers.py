#!/usr/bin/env python
"""Which minimizer backend relaxes the shell model fastest and most reliably?

    PYTHONPATH=. python benchmarks/solvers.py           # 4 Figure-2 points + batched (~10 min, 2 cores)
    PYTHONPATH=. python benchmarks/solvers.py --quick   # (C_s, C_b) = (150, 9) only (~1-2 min)

Problem: the paper's shell, ``icosphere(9, 0.75)`` (N = 812 beads, 3N = 2436
coordinates), float64, started from ``initial_positions(mesh, seed=0)``, at the
paper's Figure 2 points (C_s, C_b) = (150, 9), (1000, 1000), (150, 2), (100, 1.1).
Every backend gets the same target, max_i |dE/dx_i| <= 1e-6 (absolute), and at
most 20000 iterations. Whatever a backend's own stopping test, the table's
``converged`` is recomputed here from the final positions with the hand-written
gradient (``PAPER_SCENE.value_and_grad``) and also requires every z > 0.

Backends:

* ours: ``adhesive_shell.relax`` with L-BFGS (history m = 3, 5, 10, 20) and
  nonlinear CG.
* optax: ``optax.lbfgs()`` (zoom line search, memory 10 by default) and
  ``optax.lbfgs(memory_size=5)``, driven as in optax's docs (a jitted
  ``lax.while_loop`` around ``value_and_grad_from_state`` + ``update``), stopped
  on max |g| <= 1e-6. One extra row uses ``jax.grad`` of the pure energy, as the
  docs would, instead of the hand-written gradient.
* optimistix 0.1.0: ``optx.LBFGS`` (history 10) and ``optx.NonlinearCG``
  through ``optx.minimise(..., throw=False)``. Their stopping test is Cauchy
  (small step in y *and* small change in f, not the gradient); rtol = atol =
  1e-12 makes it fire only when the search has stalled.
* jaxopt 0.8.5: ``jaxopt.LBFGS(value_and_grad=True, tol=1e-6)`` (history 10);
  its tol is on the l2 norm of the gradient, stricter than max |g|.

All third-party backends get the hand-written gradient through a
``jax.custom_jvp`` wrapper (works with reverse mode and with ``jax.linearize``,
which optimistix uses), and see E = +inf at infeasible points (some z <= 0). The
mesh is a closure constant inside jit; the parameters are traced, so one
compilation serves every point.

Times are wall-clock seconds after a warm-up call, median of 3 (of 5 when under
0.5 s); ``compile`` is the first call's time minus that median (first point of
each backend only). The batched section runs the 4 points in one vmapped call,
for the backends in ``BATCHED`` (CG and the short-memory variants are left out:
they only add minutes).
"""

from __future__ import annotations

import argparse
import functools
import os
import platform
import statistics
import subprocess
import sys
import time
from importlib import metadata

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import jaxopt  # noqa: E402
import optax  # noqa: E402
import optax.tree_utils as otu  # noqa: E402
import optimistix as optx  # noqa: E402

import adhesive_shell as a  # noqa: E402

TOL = 1e-6
MAX_ITERATIONS = 20000
REPEATS = 3
POINTS = [(150.0, 9.0), (1000.0, 1000.0), (150.0, 2.0), (100.0, 1.1)]
OPTX_TOL = 1e-12

MESH = a.icosphere(9, 0.75)
N = MESH.n_beads
SCENE = a.PAPER_SCENE
X0 = jnp.asarray(a.initial_positions(MESH, seed=0).reshape(-1))


# --------------------------------------------------------------------------- problem

def fg_flat(xf, p):
    """(E, dE/dx) of a flat (3N,) configuration; E = +inf where infeasible."""
    x = xf.reshape(N, 3)
    e, g = SCENE.value_and_grad(x, p, MESH)
    ok = jnp.isfinite(e) & jnp.all(x[:, 2] > 0)
    return jnp.where(ok, e, jnp.inf), g.reshape(-1)


@jax.custom_jvp
def energy_fast(xf, p):
    """E with the hand-written gradient as its derivative (in x only)."""
    return fg_flat(xf, p)[0]


@energy_fast.defjvp
def _energy_fast_jvp(primals, tangents):
    e, g = fg_flat(*primals)
    return e, jnp.vdot(g, tangents[0])


def energy_autodiff(xf, p):
    """E as a pure function, differentiated by JAX (what optax's docs would do)."""
    x = xf.reshape(N, 3)
    e = SCENE.energy(x, p, MESH)
    ok = jnp.isfinite(e) & jnp.all(x[:, 2] > 0)
    return jnp.where(ok, e, jnp.inf)


@jax.jit
def check(xf, p):
    """Final (E, max |grad E|, all z > 0), recomputed with the hand-written gradient."""
    e, g = fg_flat(xf, p)
    return e, jnp.max(jnp.abs(g)), jnp.all(xf.reshape(N, 3)[:, 2] > 0)


check_batched = jax.jit(jax.vmap(check))


# --------------------------------------------------------------------------- solvers
# Each factory takes the iteration cap and returns a third-party solve
# (params, x0) -> (x, iterations, evaluations, stop code).
# Stop codes: 0 own test met, 1 iteration cap, 2 stopped for another reason.

def optax_solve(max_iterations, memory=10, fast_grad=True):
    def solve(p, x0):
        energy = energy_fast if fast_grad else energy_autodiff
        fun = lambda x: energy(x, p)  # noqa: E731
        opt = optax.lbfgs(memory_size=memory)
        value_and_grad = optax.value_and_grad_from_state(fun)

        def step(carry):
            x, state, evals = carry
            value, grad = value_and_grad(x, state=state)
            updates, state = opt.update(grad, state, x, value=value, grad=grad, value_fn=fun)
            evals = evals + otu.tree_get(state, "num_linesearch_steps")
            return optax.apply_updates(x, updates), state, evals

        def keep_going(carry):
            _, state, _ = carry
            k = otu.tree_get(state, "count")
            g = otu.tree_get(state, "grad")
            return (k == 0) | ((k < max_iterations) & (jnp.max(jnp.abs(g)) > TOL))

        state = opt.init(x0)
        evals0 = jnp.ones((), otu.tree_get(state, "num_linesearch_steps").dtype)
        x, state, evals = jax.lax.while_loop(keep_going, step, (x0, state, evals0))
        k = otu.tree_get(state, "count")
        return x, k, evals, jnp.where(k >= max_iterations, 1, 0)

    return solve


def optx_solve(max_iterations, kind="lbfgs"):
    def solve(p, x0):
        if kind == "lbfgs":
            solver = optx.LBFGS(rtol=OPTX_TOL, atol=OPTX_TOL)
        else:
            solver = optx.NonlinearCG(rtol=OPTX_TOL, atol=OPTX_TOL)
        sol = optx.minimise(lambda y, args: energy_fast(y, args), solver, x0, args=p,
                            max_steps=max_iterations, throw=False)
        steps = sol.stats["num_steps"]
        ok = sol.result == optx.RESULTS.successful
        # One fg call per step (jax.linearize of the custom_jvp), plus the first.
        return sol.value, steps, steps + 1, jnp.where(ok, 0, jnp.where(steps >= max_iterations, 1, 2))

    return solve


def jaxopt_solve(max_iterations, history=10):
    def solve(p, x0):
        solver = jaxopt.LBFGS(fun=fg_flat, value_and_grad=True, maxiter=max_iterations,
                              tol=TOL, history_size=history, implicit_diff=False)
        res = solver.run(x0, p)
        st = res.state
        evals = jnp.maximum(st.num_fun_eval, st.num_grad_eval)
        return res.params, st.iter_num, evals, jnp.where(st.iter_num >= max_iterations, 1, 0)

    return solve


class Backend:
    def __init__(self, name, factory=None, ours=None, stop="max\\|g\\| <= tol"):
        self.name = name
        if ours:  # relax's status codes
            self.stops = {int(k): k.name.lower().replace("_", " ") for k in a.optim.Status}
            self.stops[0] = stop
        else:
            self.stops = {0: stop, 1: "iteration cap", 2: "other"}
        self._ours = ours  # (solver, history) for adhesive_shell.relax
        self._factory = factory  # max_iterations -> solve(params, x0)
        self._jitted = {}

    def _fns(self, max_iterations):
        if max_iterations not in self._jitted:
            solve = self._factory(max_iterations)
            self._jitted[max_iterations] = (jax.jit(solve),
                                            jax.jit(jax.vmap(solve, in_axes=(0, None))))
        return self._jitted[max_iterations]

    def run(self, params, max_iterations=MAX_ITERATIONS):
        """-> (x (..., 3N), iterations, evals, stop code); blocks until done."""
        if self._ours is not None:
            solver, m = self._ours
            r = a.relax(params, MESH, solver=solver, tol=TOL, history=m,
                        max_iterations=max_iterations)
            x = r.positions.reshape(r.positions.shape[:-2] + (-1,))
            out = (x, r.iterations, r.n_evals, r.status)
        else:
            single, batched = self._fns(max_iterations)
            out = (single if np.ndim(params.C_s) == 0 else batched)(params, X0)
        return jax.block_until_ready(out)


def backends():
    out = [Backend(f"ours lbfgs m={m}", ours=("lbfgs", m)) for m in (3, 5, 10, 20)]
    out.append(Backend("ours cg", ours=("cg", 5)))
    out += [
        Backend("optax.lbfgs (m=10)", functools.partial(optax_solve, memory=10)),
        Backend("optax.lbfgs m=5", functools.partial(optax_solve, memory=5)),
        Backend("optax.lbfgs (m=10), jax.grad of E",
                functools.partial(optax_solve, memory=10, fast_grad=False)),
        Backend("optx.LBFGS (m=10)", functools.partial(optx_solve, kind="lbfgs"),
                stop="Cauchy y/f test"),
        Backend("optx.NonlinearCG", functools.partial(optx_solve, kind="cg"),
                stop="Cauchy y/f test"),
        Backend("jaxopt.LBFGS (m=10)", functools.partial(jaxopt_solve, history=10),
                stop="l2 \\|g\\| <= tol"),
    ]
    return out


#: Batched runs are slow on 2 cores; run to convergence only these backends.
#: (jaxopt is left out: vmapped, one iteration costs ~100x a single one, so the
#: run takes minutes; the fixed-iteration probe below measures it.)
BATCHED = ("ours lbfgs m=5", "ours lbfgs m=10", "ours lbfgs m=20", "optax.lbfgs (m=10)",
           "optx.LBFGS (m=10)")
#: Fixed-iteration probe of the cost of vmapping: these backends, PROBE_ITERATIONS each
#: (no point converges that early, so every member does the same number of iterations).
PROBED = BATCHED + ("jaxopt.LBFGS (m=10)",)
PROBE_ITERATIONS = 100


# --------------------------------------------------------------------------- measuring

def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def measure(backend, params, max_iterations=MAX_ITERATIONS):
    run = lambda: backend.run(params, max_iterations)  # noqa: E731
    out, first = timed(run)
    times = [timed(run)[1] for _ in range(REPEATS)]
    if statistics.median(times) < 0.5:  # short runs are noisier on a shared machine
        times += [timed(run)[1] for _ in range(2)]
    return out, first, statistics.median(times)


def fmt_compile(seconds):
    """First call minus the median: negative when load noise exceeds the compile time."""
    return f"{seconds:.1f}" if seconds >= 0.05 else "~0 (noise)"


def params_of(points):
    cs, cb = zip(*points)
    return a.Params.create(C_s=list(cs), C_b=list(cb))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="only (C_s, C_b) = (150, 9), no batch")
    args = ap.parse_args(argv)
    points = POINTS[:1] if args.quick else POINTS
    t_start = time.perf_counter()

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"# benchmarks/solvers.py{' --quick' if args.quick else ''}")
    print(f"machine: {cpu}, {os.cpu_count()} CPU cores, {platform.system()}; "
          f"python {platform.python_version()}, jax {jax.__version__} ({jax.default_backend()}), "
          + ", ".join(f"{m} {metadata.version(m)}" for m in ("optax", "optimistix", "jaxopt")))
    print(f"problem: icosphere(9, 0.75), N={N}, 3N={3 * N}, float64, seed-0 start; "
          f"target max|grad E| <= {TOL:g}, cap {MAX_ITERATIONS} iterations; "
          f"time = median of {REPEATS} (of 5 when under 0.5 s) after a warm-up call")
    try:
        rev = subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True,
                             text=True, cwd=os.path.dirname(os.path.abspath(__file__)),
                             check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        rev = "unknown"
    print(f"adhesive_shell: git {rev} (solver: adhesive_shell.optim)")
    print(f"load average at start (1, 5, 15 min): {', '.join(f'{v:.1f}' for v in os.getloadavg())}\n")

    rows = []  # (backend, point, conv, it, ev, maxg, E, t, compile, stop)
    singles = {}
    bks = backends()
    for b in bks:
        for i, (cs, cb) in enumerate(points):
            p = a.Params.create(C_s=cs, C_b=cb)
            (x, it, ev, stop), first, t = measure(b, p)
            e, maxg, feas = check(x, p)
            conv = bool(maxg <= TOL) and bool(feas)
            comp = first - t if i == 0 else None
            singles[b.name, (cs, cb)] = (t, float(e), int(it))
            rows.append((b.name, (cs, cb), conv, int(it), int(ev), float(maxg), float(e),
                         t, comp, b.stops[int(stop)] + ("" if feas else ", z<=0!")))
            print(f"  [{time.perf_counter() - t_start:6.1f}s] {b.name:34s} {cs:g},{cb:g}: "
                  f"conv={conv} it={int(it)} maxg={float(maxg):.2e} t={t:.3f}s",
                  file=sys.stderr, flush=True)

    print("| backend | (C_s, C_b) | converged | iterations | evals | final max\\|grad\\| "
          "| E_tot | time s | compile s | stopped by |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, (cs, cb), conv, it, ev, maxg, e, t, comp, stop in rows:
        comp_s = fmt_compile(comp) if comp is not None else ""
        print(f"| {name} | ({cs:g}, {cb:g}) | {'yes' if conv else '**no**'} | {it} | {ev} "
              f"| {maxg:.2e} | {e:.6f} | {t:.3f} | {comp_s} | {stop} |")

    if not args.quick:
        print("\nPer backend over the 4 points (time = sum of the single-point medians):\n")
        print("| backend | converged | total time s | total evals |")
        print("|---|---|---|---|")
        for b in bks:
            mine = [r for r in rows if r[0] == b.name]
            print(f"| {b.name} | {sum(r[2] for r in mine)}/{len(mine)} | "
                  f"{sum(r[7] for r in mine):.2f} | {sum(r[4] for r in mine)} |")

        print("\nBatched: the 4 points in one vmapped call (ours: relax with a batched "
              "Params; others: jax.vmap of the jitted solve):\n")
        print("| backend | batched time s | sum of singles s | batched/sum | converged "
              "| iterations (per point) | max \\|E_batch - E_single\\| | compile s |")
        print("|---|---|---|---|---|---|---|---|")
        P = params_of(points)
        for b in (b for b in bks if b.name in BATCHED):
            (x, it, ev, stop), first, t = measure(b, P)
            e, maxg, feas = check_batched(x, P)
            conv = np.asarray(maxg <= TOL) & np.asarray(feas)
            single_t = sum(singles[b.name, pt][0] for pt in points)
            de = max(abs(float(e[k]) - singles[b.name, pt][1]) for k, pt in enumerate(points))
            its = ", ".join(str(int(v)) for v in np.asarray(it))
            print(f"| {b.name} | {t:.3f} | {single_t:.3f} | {t / single_t:.2f} | "
                  f"{int(conv.sum())}/{len(points)} | {its} | {de:.1e} | {fmt_compile(first - t)} |",
                  flush=True)
            print(f"  [{time.perf_counter() - t_start:6.1f}s] batched {b.name}",
                  file=sys.stderr, flush=True)

        print(f"\nCost of vmapping at equal work: every backend run for {PROBE_ITERATIONS} iterations "
              "(no point converges that early), the 4 points one after another vs in one "
              "vmapped call; the first row is one energy+gradient evaluation (fg):\n")
        print("| backend | 4 singles s | batched s | batched/singles | ms per member-iteration, "
              "single -> batched |")
        print("|---|---|---|---|---|")
        fg1 = jax.jit(fg_flat)
        fgb = jax.jit(jax.vmap(fg_flat, in_axes=(None, 0)))
        singles_p = [a.Params.create(C_s=cs, C_b=cb) for cs, cb in points]

        def fg_singles():
            for q in singles_p:
                jax.block_until_ready(fg1(X0, q))

        fg_singles()
        jax.block_until_ready(fgb(X0, P))
        reps = 200
        t1 = statistics.median(timed(fg_singles)[1] for _ in range(reps))
        tb = statistics.median(timed(lambda: jax.block_until_ready(fgb(X0, P)))[1]
                               for _ in range(reps))
        print(f"| fg (one evaluation) | {t1:.2e} | {tb:.2e} | {tb / t1:.2f} | "
              f"{1e3 * t1 / len(points):.3f} -> {1e3 * tb / len(points):.3f} |")
        work = PROBE_ITERATIONS * len(points)
        for b in (b for b in bks if b.name in PROBED):
            t1 = sum(measure(b, q, PROBE_ITERATIONS)[2] for q in singles_p)
            tb = measure(b, P, PROBE_ITERATIONS)[2]
            print(f"| {b.name} | {t1:.3f} | {tb:.3f} | {tb / t1:.2f} | "
                  f"{1e3 * t1 / work:.3f} -> {1e3 * tb / work:.3f} |", flush=True)
            print(f"  [{time.perf_counter() - t_start:6.1f}s] probe {b.name}",
                  file=sys.stderr, flush=True)

    print(f"\nload average at end (1, 5, 15 min): {', '.join(f'{v:.1f}' for v in os.getloadavg())}")
    print(f"total benchmark wall time: {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
