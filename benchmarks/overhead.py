"""Where one solver iteration's time goes, before and after the rework
of ``adhesive_shell/optim.py``, and why a vmapped grid is slow on a CPU.

    python benchmarks/overhead.py          # writes benchmarks/results/overhead.md (~5-10 min)
    python benchmarks/overhead.py --quick  # N = 812 only, fewer repeats

XLA runs on one thread (as in speed_accuracy.py). The machine is shared, so
every comparison is interleaved in one process (before, after, before, ...)
and reported as the median of the repeats of *CPU time of this process*
(``time.process_time``, which a neighbour's load inflates far less than wall
time; the wall median is given next to it). Sections:

1. **Per iteration** at N = 812 and 2562, point (150, 9), from the same start,
   a fixed number of iterations (tol = 1e-300, so no run stops early): one
   energy+gradient alone (a ``fori_loop`` of evaluations), and one iteration of
   ``minimise`` with (a) the solver before (``benchmarks/optim_before.py``,
   commit 207790c), (b) the same with the line search's first trial step
   taken outside its ``while_loop`` (the package at commit eef6079, read with
   ``git show``), (c) the solver now: (b) with the newest pair's s.y and y.y
   kept from the iteration that stored them instead of recomputed in the
   recursion, and max |p| and g.p computed once per iteration instead of
   twice (the same arithmetic, so the same iterates bit for bit), (d) a tried and
   dropped variant, (b) plus a Gram-matrix form of the two-loop recursion
   (commit c72a05e). Also the kernels XLA emits per trip of the outer loop
   and of the line search's loop.
2. **Pieces** at N = 812: the L-BFGS direction (m = 5), two-loop and Gram form, one
   ``vdot`` against one (m, n) matrix-vector product, a ``max |x|``.
3. **Batched** at N = 812: 16 members vmapped, a fixed number of iterations
   (no member converges, so none waits): cost per member-iteration against a
   single relaxation's iteration, for the energy+gradient alone and for the
   whole solver.
4. **Same minima**: Figure 2's four points at N = 812, tol = 1e-6, before,
   now and the Gram variant: iterations, evaluations, E_tot.
5. **A 16-point grid** (4 x 4, C_s in [100, 900] x C_b in [2, 12], same start,
   tol 1e-6): ``phase_diagram(..., "fresh")`` vmapped (``batched=True``) against
   one call per point (``batched=False``, now the CPU default), one run each
   after compiling; iterations of the slowest and the median member.
"""

from __future__ import annotations

import argparse
import collections
import importlib.util
import os
import re
import subprocess
import sys
import time

SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + SINGLE_THREAD_XLA).strip()
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _report  # noqa: E402  (float64, package on sys.path)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import adhesive_shell as a  # noqa: E402
import optim_before  # noqa: E402
from adhesive_shell import optim  # noqa: E402
from adhesive_shell.optim import _minimise  # noqa: E402
from adhesive_shell.paper import FIGURE2_POINTS  # noqa: E402
from adhesive_shell.solve import _flat_value_and_grad, initial_positions  # noqa: E402


GRAM_COMMIT = "c72a05e"
#: The solver before the reductions kept across iterations (with the first
#: trial step outside the line search's loop, which stays): the package at
#: this commit.
PREVIOUS_COMMIT = "eef6079"


def _module_from_git(commit, path, name, replacements):
    """A module made from ``path`` at ``commit`` (read with git show), its
    relative imports replaced; None without git."""
    try:
        src = subprocess.run(["git", "show", f"{commit}:{path}"],
                             capture_output=True, text=True, check=True,
                             cwd=os.path.dirname(os.path.abspath(__file__))).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    for old, new in replacements:
        src = src.replace(old, new)
    spec = importlib.util.spec_from_loader(name, loader=None)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses look their module up there
    exec(compile(src, name, "exec"), mod.__dict__)
    mod.SolverConfig = optim.SolverConfig  # its type check must accept the package's configs
    return mod


def gram_solver():
    """The tried and dropped variant: optim.py at commit c72a05e (the first
    trial outside the loop plus a Gram-matrix two-loop recursion, S g and Y g
    as (m, n) matrix-vector products), read from git; None without git."""
    return _module_from_git(GRAM_COMMIT, "adhesive_shell/optim.py", "optim_gram",
                            [("from . import checks", "from adhesive_shell import checks")])


def previous_solver():
    """The solver at PREVIOUS_COMMIT (adhesive_shell/optim/_minimise.py there):
    the newest pair's s.y and y.y recomputed in the recursion, max |p| and
    g.p computed twice per iteration."""
    return _module_from_git(PREVIOUS_COMMIT, "adhesive_shell/optim/_minimise.py", "optim_previous",
                            [("from .. import checks", "from adhesive_shell import checks"),
                             ("from ..precondition", "from adhesive_shell.precondition"),
                             ("from ._status", "from adhesive_shell.optim._status")])


PREVIOUS = previous_solver()
PREVIOUS_NAME = f"first trial outside the loop ({PREVIOUS_COMMIT})"
SOLVERS = {"before": optim_before}
if PREVIOUS is not None:
    SOLVERS[PREVIOUS_NAME] = PREVIOUS
SOLVERS["now"] = optim
GRAM = gram_solver()
if GRAM is not None:
    SOLVERS["Gram recursion (tried)"] = GRAM


def minimise(mod, vg, x, cfg):
    """``mod.minimise`` in its own calling form: the package's (and its copy
    at PREVIOUS_COMMIT) takes ``fn(x, args)`` and a keyword ``config``, the
    frozen copies ``vg(x)``."""
    if mod is optim or mod is PREVIOUS:
        return mod.minimise(lambda y, _: vg(y), x, config=cfg)
    return mod.minimise(vg, x, cfg)


def flat_value_and_grad(p, mesh):
    """The shell's flat (E, grad E) at params p, as a function of x alone."""
    fn = _flat_value_and_grad(mesh, a.PAPER_SCENE)
    return lambda x: fn(x, p)


def shell(nu, cs=150.0, cb=9.0):
    mesh = a.icosphere(nu, 0.75)
    vg = flat_value_and_grad(a.Params.create(C_s=cs, C_b=cb), mesh)
    x0 = jnp.asarray(initial_positions(mesh, 0)).reshape(-1)
    return mesh, vg, x0


def interleaved(fns, repeats):
    """{name: (median cpu s, median wall s, last output)}; fns run in turn."""
    for f in fns.values():
        jax.block_until_ready(f())
    cpu = collections.defaultdict(list)
    wall = collections.defaultdict(list)
    out = {}
    for _ in range(repeats):
        for k, f in fns.items():
            c, w = time.process_time(), time.perf_counter()
            out[k] = jax.block_until_ready(f())
            cpu[k].append(time.process_time() - c)
            wall[k].append(time.perf_counter() - w)
    return {k: (float(np.median(cpu[k])), float(np.median(wall[k])), out[k]) for k in fns}


def kernels_per_trip(compiled_text):
    """Kernels (fusions, dots, copies, custom calls) in each while body, largest first."""
    comps = {}
    for block in re.split(r"\n(?=\S)", compiled_text):
        m = re.match(r"%?([\w.\-]+)\s", block)
        if m:
            comps[m.group(1)] = block
    counts = []
    for body in re.findall(r"while\(.*?body=%?([\w.\-]+)", compiled_text):
        ops = collections.Counter(re.findall(r"=\s*\S+\s+(fusion|dot|copy|custom-call)\(",
                                             comps.get(body, "")))
        counts.append(ops)
    return sorted(counts, key=lambda c: -sum(c.values()))


def fmt_ops(c):
    return f"{sum(c.values())} ({', '.join(f'{v} {k}' for k, v in sorted(c.items()))})"


def stamp():
    load = os.getloadavg()
    return (f"Run at {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC, load average "
            f"{load[0]:.1f}, {load[1]:.1f}, {load[2]:.1f}.")


def per_iteration(nus, repeats, lines, raw):
    lines += ["## 1. One iteration of a single relaxation", "", stamp(), "",
              "Point (150, 9), same start, fixed iteration count (tol = 1e-300). us = "
              "median over the repeats of this process's CPU time (wall median in "
              "brackets) divided by the iterations (evaluations for the first row).", "",
              "| N | iterations | energy+gradient alone | " + " | ".join(SOLVERS) +
              " | now / before | now / " + (PREVIOUS_NAME if PREVIOUS else "-") +
              " | now: work beyond the energy+gradient / energy+gradient | evaluations (" +
              ", ".join(SOLVERS) + ") |",
              "|---|---|---|" + "---|" * len(SOLVERS) + "---|---|---|---|"]
    kernel_lines = []
    for nu in nus:
        mesh, vg, x0 = shell(nu)
        K = 400 if mesh.n_beads < 1000 else 150
        cfg = optim.SolverConfig(tol=1e-300, max_iterations=K, stall_iterations=10 ** 6)

        @jax.jit
        def evals(x):
            def body(i, c):
                x, acc = c
                f, g = vg(x)
                return x - 1e-9 * g, acc + f
            return jax.lax.fori_loop(0, K, body, (x, jnp.zeros((), x.dtype)))

        fns = {"eval": lambda: evals(x0)}
        jitted = {}
        for name, mod in SOLVERS.items():
            jitted[name] = jax.jit(lambda x, mod=mod: minimise(mod, vg, x, cfg))
            fns[name] = lambda f=jitted[name]: f(x0)
        res = interleaved(fns, repeats)
        us = {k: (1e6 * c / K, 1e6 * w / K) for k, (c, w, _) in res.items()}
        its = {k: int(res[k][2].iterations) for k in SOLVERS}
        assert all(v == K for v in its.values()), its
        ev = {k: int(res[k][2].n_evals) for k in SOLVERS}
        cell = lambda k: f"{us[k][0]:.0f} ({us[k][1]:.0f})" if k in us else "-"
        ratio = f"{us['now'][0] / us[PREVIOUS_NAME][0]:.2f}" if PREVIOUS else "-"
        lines.append(f"| {mesh.n_beads} | {K} | {cell('eval')} | "
                     + " | ".join(cell(k) for k in SOLVERS) + " | "
                     f"{us['now'][0] / us['before'][0]:.2f} | {ratio} | "
                     f"{(us['now'][0] - us['eval'][0]) / us['eval'][0]:.2f} | "
                     f"{', '.join(str(v) for v in ev.values())} |")
        raw[f"per_iteration_{mesh.n_beads}"] = dict(us=us, evals=ev)
        for name in SOLVERS:
            k = kernels_per_trip(jitted[name].lower(x0).compile().as_text())
            kernel_lines.append(f"| {mesh.n_beads} | {name} | {fmt_ops(k[0])} | "
                                f"{fmt_ops(k[1]) if len(k) > 1 else '-'} |")
        print(lines[-1], flush=True)
    lines += ["", "Kernels per trip (compiled HLO: the outer loop's body, which now also holds "
              "the first trial step, i.e. one energy+gradient; the line search's loop body, "
              "which runs only when a search backtracks or expands):", "",
              "| N | solver | outer loop body | line-search loop body |", "|---|---|---|---|"]
    lines += kernel_lines


def pieces(repeats, lines):
    n, m, K = 2436, 5, 2000
    rng = np.random.default_rng(0)
    S = jnp.asarray(rng.normal(size=(m, n)))
    Y = S + 0.1 * jnp.asarray(rng.normal(size=(m, n)))
    SY, YY, g = S @ Y.T, Y @ Y.T, jnp.asarray(rng.normal(size=n))
    rho = 1 / jnp.diag(SY)

    def loop(step):
        @jax.jit
        def f(g):
            return jax.lax.fori_loop(0, K, lambda i, g: g + 1e-3 * step(g), g)
        return lambda: f(g)

    fns = {
        "L-BFGS direction, two-loop (2m = 10 sequential vdot + axpy, and s.y, y.y; before)":
            loop(lambda g: optim_before._lbfgs_direction(g, S, Y, rho, m, m)),
        "L-BFGS direction, two-loop, the newest pair's s.y and y.y kept (now)":
            loop(lambda g: _minimise._lbfgs_direction(g, S, Y, rho, m, SY[-1, -1], YY[-1, -1],
                                                      m)),
        "L-BFGS direction, Gram form (S g, Y g, 5x5 recurrences, two vector-matrix products)":
            loop(lambda g: GRAM._lbfgs_direction(g, S, Y, SY, YY, rho, m, m)),
        "one vdot(g, g)": loop(lambda g: g * jnp.vdot(g, g) * 1e-9),
        "one (5, n) matrix-vector product S g": loop(lambda g: g * jnp.sum(S @ g) * 1e-9),
        "one max |g|": loop(lambda g: g * jnp.max(jnp.abs(g)) * 1e-9),
        "one axpy (the loop's own cost)": loop(lambda g: g * 0.999),
    }
    if GRAM is None:
        fns = {k: v for k, v in fns.items() if "Gram" not in k}
    res = interleaved(fns, repeats)
    d_old = optim_before._lbfgs_direction(g, S, Y, rho, m, m)
    rel = (float(jnp.max(jnp.abs(d_old - GRAM._lbfgs_direction(g, S, Y, SY, YY, rho, m, m)))
                 / jnp.max(jnp.abs(d_old))) if GRAM is not None else float("nan"))
    lines += ["## 2. Pieces (n = 2436, i.e. N = 812)", "", stamp(), "",
              "us per call inside a fori_loop, median CPU time. Each vdot or max over n "
              "entries is four kernels on XLA:CPU (a multiply, then a reduction split "
              "2436 -> 77 -> 3 -> 1); a matrix-vector product is one.", "",
              "| piece | us |", "|---|---|"]
    lines += [f"| {k} | {1e6 * c / K:.2f} |" for k, (c, _, _) in res.items()]
    lines += ["", f"The two forms of the direction differ by {rel:.1e} (max relative): round-off."]


def batched(repeats, lines, raw):
    mesh, vg, x0 = shell(9)
    B, K = 16, 150
    cs = jnp.linspace(100.0, 900.0, B)
    cb = jnp.linspace(2.0, 12.0, B)[::-1]
    cfg = optim.SolverConfig(tol=1e-300, max_iterations=K, stall_iterations=10 ** 6)
    n = mesh.n_beads

    def vg_of(c_s, c_b):
        p = a.Params(C_s=c_s, C_b=c_b, eps=jnp.ones_like(c_s), sigma=jnp.ones_like(c_s))
        return flat_value_and_grad(p, mesh)

    def evals_one(x, c_s, c_b):
        f_g = vg_of(c_s, c_b)

        def body(i, c):
            x, acc = c
            f, g = f_g(x)
            return x - 1e-9 * g, acc + f
        return jax.lax.fori_loop(0, K, body, (x, jnp.zeros((), x.dtype)))

    solve_one = lambda x, c_s, c_b: minimise(optim, vg_of(c_s, c_b), x, cfg)
    xs = jnp.broadcast_to(x0, (B,) + x0.shape)
    ev1, evB = jax.jit(evals_one), jax.jit(jax.vmap(evals_one))
    so1, soB = jax.jit(solve_one), jax.jit(jax.vmap(solve_one))
    fns = {"eval single": lambda: ev1(x0, cs[5], cb[5]), "eval vmapped": lambda: evB(xs, cs, cb),
           "solve single": lambda: so1(x0, cs[5], cb[5]), "solve vmapped": lambda: soB(xs, cs, cb)}
    res = interleaved(fns, repeats)
    us = {k: 1e6 * c / K / (B if "vmapped" in k else 1) for k, (c, _, _) in res.items()}
    raw["batched"] = us
    lines += [f"## 3. Batched: cost per member-iteration ({B} members vmapped, N = {n})", "",
              stamp(), "",
              f"{K} iterations, no member converges (tol = 1e-300), so no member waits for "
              "another: this is the pure cost of the batch axis. us per member and "
              "iteration (per evaluation for the energy rows), median CPU time.", "",
              "| | single | vmapped, per member | vmapped / single |", "|---|---|---|---|",
              f"| energy+gradient | {us['eval single']:.0f} | {us['eval vmapped']:.0f} | "
              f"{us['eval vmapped'] / us['eval single']:.2f} |",
              f"| solver iteration | {us['solve single']:.0f} | {us['solve vmapped']:.0f} | "
              f"{us['solve vmapped'] / us['solve single']:.2f} |",
              f"| solver minus energy+gradient | {us['solve single'] - us['eval single']:.0f} | "
              f"{us['solve vmapped'] - us['eval vmapped']:.0f} | "
              f"{(us['solve vmapped'] - us['eval vmapped']) / (us['solve single'] - us['eval single']):.2f} |"]
    print(lines[-3:], flush=True)


def same_minima(lines, raw):
    mesh, _, x0 = shell(9)
    cfg = optim.SolverConfig(tol=1e-6)
    lines += ["## 4. Same minima: Figure 2's points, N = 812, tol = 1e-6", "", stamp(), "",
              "Solvers in the order " + ", ".join(SOLVERS) + "; differences against before.", "",
              "| point | (C_s, C_b) | iterations | evaluations | E_tot before | rel diff E_tot | "
              "max abs diff x | status | wall s |", "|---|---|---|---|---|---|---|---|---|"]
    rows = []
    for label, c_s, c_b in FIGURE2_POINTS:
        _, vg, _ = shell(9, c_s, c_b)
        out = {}
        for name, mod in SOLVERS.items():
            f = jax.jit(lambda x, mod=mod: minimise(mod, vg, x, cfg))
            jax.block_until_ready(f(x0))
            t = time.perf_counter()
            out[name] = (jax.block_until_ready(f(x0)), time.perf_counter() - t)
        ob = out["before"][0]
        others = [out[k][0] for k in SOLVERS if k != "before"]
        rel = [abs(float(o.value) / float(ob.value) - 1) for o in others]
        dx = [float(jnp.max(jnp.abs(o.x - ob.x))) for o in others]
        join = lambda vals: ", ".join(vals)
        rows.append(dict(point=label, rel=rel, dx=dx,
                         iterations=[int(o.iterations) for o, _ in out.values()]))
        lines.append(f"| {label} | ({c_s:g}, {c_b:g}) | "
                     f"{join(str(int(o.iterations)) for o, _ in out.values())} | "
                     f"{join(str(int(o.n_evals)) for o, _ in out.values())} | "
                     f"{float(ob.value):.10f} | {join(f'{v:.1e}' for v in rel)} | "
                     f"{join(f'{v:.1e}' for v in dx)} | "
                     f"{join(optim.Status(int(o.status)).name for o, _ in out.values())} | "
                     f"{join(f'{w:.2f}' for _, w in out.values())} |")
        print(lines[-1], flush=True)
    raw["same_minima"] = rows


def grid(lines, raw):
    side = 4
    cs, cb = np.linspace(100.0, 900.0, side), np.linspace(2.0, 12.0, side)
    mesh = a.icosphere(9, 0.75)
    out, wall = {}, {}
    for batched_ in (False, True):
        # compile: the loop's program is a 1-point grid's; the vmapped one is
        # compiled (and run) by a first call on the full grid
        if batched_:
            a.phase_diagram(cs, cb, "fresh", mesh=mesh, batched=True, progress=False)
        else:
            a.phase_diagram(cs[:1], cb[:1], "fresh", mesh=mesh, batched=False, progress=False)
        t = time.perf_counter()
        out[batched_] = a.phase_diagram(cs, cb, "fresh", mesh=mesh, batched=batched_,
                                        progress=False)
        wall[batched_] = time.perf_counter() - t
        print("grid batched" if batched_ else "grid loop", wall[batched_], flush=True)
    its = np.asarray(out[True]["iterations"]).ravel()
    loop_its = np.asarray(out[False]["iterations"]).ravel()
    useful = its.sum() / (its.max() * its.size)
    same = int(np.sum(np.abs(out[True]["E_tot"] / out[False]["E_tot"] - 1) < 1e-8))
    per_loop = wall[False] / loop_its.sum()
    per_vmap = wall[True] / (its.max() * its.size)
    raw["grid16"] = dict(loop=wall[False], batched=wall[True], iterations=its.tolist())
    lines += [f"## 5. A {side * side}-point grid, N = 812, tol = 1e-6: vmapped against a loop", "",
              stamp(), "",
              "| fresh | wall s | s per point | converged | iterations: total, max, median | "
              "same minimum as the loop |", "|---|---|---|---|---|---|"]
    for b in (False, True):
        it = np.asarray(out[b]["iterations"]).ravel()
        lines.append(f"| {'vmapped (batched=True)' if b else 'loop (batched=False, CPU default)'} | "
                     f"{wall[b]:.1f} | {wall[b] / its.size:.2f} | {int(out[b]['converged'].sum())}/"
                     f"{its.size} | {it.sum()}, {it.max()}, {int(np.median(it))} | "
                     f"{same if b else its.size}/{its.size} |")
    lines += ["", f"Vmapped / loop = {wall[True] / wall[False]:.1f}x the time. Two factors: the "
              f"vmapped while_loop runs {its.max()} iterations for every member, so "
              f"{100 * useful:.0f}% of its {its.max() * its.size} member-iterations are work "
              "(a converged member is frozen, and still computed, until the slowest one "
              f"converges); and each member-iteration costs {1e3 * per_vmap:.2f} ms against "
              f"{1e3 * per_loop:.2f} ms per iteration in the loop ({per_vmap / per_loop:.1f}x; "
              "section 3 measures the part of it that is the batch axis itself)."]
    return lines


SECTIONS = ("iteration", "pieces", "batched", "minima", "grid")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="N = 812 only, fewer repeats, no grid")
    ap.add_argument("--only", default=",".join(SECTIONS),
                    help=f"comma-separated sections to (re)run, of {','.join(SECTIONS)}; "
                         "the others keep what overhead.md has")
    args = ap.parse_args()
    only = [x.strip() for x in args.only.split(",") if x.strip()]
    if set(only) - set(SECTIONS):
        raise SystemExit(f"unknown section(s) {sorted(set(only) - set(SECTIONS))}")
    repeats = 5 if args.quick else 9
    if set(only) == set(SECTIONS) or not os.path.exists(os.path.join(_report.RESULTS_DIR, "overhead.md")):
        _report.write_markdown("overhead.md", [
            "# Solver overhead", "",
            f"Command: `python benchmarks/overhead.py{' --quick' if args.quick else ''}` "
            "(a section rerun alone: `--only SECTION`). Machine: x86_64, "
            f"{os.cpu_count()} CPU cores (shared), jax {jax.__version__} "
            f"({jax.default_backend()}), XLA on one thread. Medians of {repeats} interleaved "
            "repeats (5 in section 3). The module docstring says what each number is."])
    raw = {}
    runs = {"iteration": ("1. One iteration", lambda lines: per_iteration(
                (9,) if args.quick else (9, 16), repeats, lines, raw)),
            "pieces": ("2. Pieces", lambda lines: pieces(repeats, lines)),
            "batched": ("3. Batched", lambda lines: batched(3 if args.quick else 5, lines, raw)),
            "minima": ("4. Same minima", lambda lines: same_minima(lines, raw)),
            "grid": ("5. A ", lambda lines: grid(lines, raw))}
    for name in SECTIONS:
        if name not in only or (args.quick and name == "grid"):
            continue
        lines = []
        runs[name][1](lines)
        _report.write_section("overhead.md", runs[name][0], lines)


if __name__ == "__main__":
    main()
