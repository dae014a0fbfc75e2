"""The spring-network preconditioner of L-BFGS, measured.

    python benchmarks/precondition.py          # writes benchmarks/results/precondition.md

1. **Spectrum** at Figure 2's points (b) (150, 9) and (a) (1000, 1000), N =
   812, at the relaxed minimum (tol 1e-8): the non-zero eigenvalues of the
   dense Hessian H of E_tot (3 zero modes dropped), and of P^1/2 H P^1/2 for
   P = the exact inverse of L + c (dense, c = 0.01 lambda_(2)) and the
   package's low-rank form at degrees 4, 6, 8, shift 0.01 (precondition.py):
   smallest, largest, their ratio kappa.
2. **Knobs** at N = 812, the four Figure 2 points, same start, tol 1e-6:
   plain L-BFGS against precondition="laplacian" at degree 2 ... 10 (shift
   0.01) and shift 0.001, 0.1, 1 (degree 6). Iterations, evaluations, wall (median
   of 3 after compiling, all settings interleaved per repeat), E_tot against
   plain (same minimum: 1e-8 relative).
3. **Mesh size**: N = 162, 642, 2562, 10242 (nu = 4, 8, 16, 32) at points
   (b) and (c) with the continuum constants of N = 812 (as
   speed_accuracy.py's mesh section: C_s ~ L0^2, eps ~ 812 / N, tol 1e-7 *
   812 / N); N = 10242 at (b) only. Plain against the default preconditioner
   (degree 6, shift 0.01) and shift 0.1 (not at N = 10242). Wall: the second
   of two identical calls (the first compiles).

4. **Cost** (``cost``): us per application of P (low rank at degrees 4 and 6,
   and the dense exact (L + c)^-1) against one energy+gradient, N = 812; and
   P on the two vectors of an L-BFGS iteration as two calls against one
   vmapped call (what the solver does).

``python benchmarks/precondition.py SECTION ...`` runs the sections named and
replaces them in precondition.md, keeping the others. One XLA thread (set
before jax loads), the shared 2-core CPU.
"""

import os
import sys

os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                           " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import _report  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import adhesive_shell as a  # noqa: E402
from adhesive_shell.paper import FIGURE2_POINTS  # noqa: E402
from adhesive_shell.precondition import graph_laplacian, laplacian_modes  # noqa: E402

OUT = "precondition.md"
KNOBS = [("plain", {})] + [
    (f"degree {d}, shift 0.01", dict(precondition="laplacian", precondition_degree=d,
                                     precondition_shift=0.01))
    for d in (2, 4, 6, 8, 10)] + [
    (f"degree 6, shift {s:g}", dict(precondition="laplacian", precondition_shift=s))
    for s in (0.001, 0.1, 1.0)]


def blocked(*args, **kw):
    """relax, blocked until done; plain L-BFGS unless ``precondition`` is
    given (the rows of this script that say "plain" or name no
    preconditioner are plain L-BFGS, as when they were recorded)."""
    kw.setdefault("precondition", "none")
    r = a.relax(*args, **kw)
    jax.block_until_ready(r.positions)
    return r


def spectrum_lines(mesh):
    n = mesh.n_beads
    lap = graph_laplacian(mesh)
    lines = ["## 1. Spectrum of the Hessian at the minimum (N = 812)", "",
             "| point | operator | smallest | largest | kappa |", "|---|---|---|---|---|"]
    for label, cs, cb in [q for q in FIGURE2_POINTS if q[0] in ("(a)", "(b)")]:
        p = a.Params.create(cs, cb)
        r = blocked(p, mesh, tol=1e-8)

        def grad(y, p=p):
            return a.PAPER_SCENE.value_and_grad(y.reshape(n, 3), p, mesh)[1].reshape(-1)

        h = np.asarray(jax.jacfwd(grad)(jnp.asarray(r.positions).reshape(-1)))
        h = 0.5 * (h + h.T)
        ops = [("none", None)]
        _, lam_all = laplacian_modes(mesh, 6)
        c = 0.01 * lam_all[1]
        ops.append(("exact (L + c)^-1, dense", np.linalg.inv(lap + c * np.eye(n))))
        for d in (4, 6, 8):
            u, lam = laplacian_modes(mesh, d)
            cd = 0.01 * lam[1]
            tail = 1.0 / (lam[-1] + cd)
            ops.append((f"low rank, degree {d} (k = {(d + 1) ** 2})",
                        tail * np.eye(n) + u.T @ np.diag(1.0 / (lam + cd) - tail) @ u))
        for name, pn in ops:
            if pn is None:
                w = np.linalg.eigvalsh(h)
            else:
                c3 = np.linalg.cholesky(np.kron(pn, np.eye(3)))
                w = np.linalg.eigvalsh(c3.T @ h @ c3)
            w = np.sort(np.abs(w))[3:]
            lines.append(f"| {label} ({cs:g}, {cb:g}) | {name} | {w[0]:.3g} | {w[-1]:.3g} | "
                         f"{w[-1] / w[0]:.3g} |")
            print(lines[-1], flush=True)
    return lines + [""]


def knob_lines(mesh, repeats=3):
    x0 = a.initial_positions(mesh, 0)
    lines = ["## 2. Knobs at N = 812 (tol 1e-6, same start)", "",
             "| point | setting | status | iterations | evals | wall s | wall / plain | "
             "rel diff E_tot vs plain | same minimum |", "|---|---|---|---|---|---|---|---|---|"]
    totals = {name: 0.0 for name, _ in KNOBS}
    same_all = {name: 0 for name, _ in KNOBS}
    for label, cs, cb in FIGURE2_POINTS:
        p = a.Params.create(cs, cb)
        results = {name: blocked(p, mesh, x0=x0, tol=1e-6, **kw) for name, kw in KNOBS}
        walls = {name: [] for name, _ in KNOBS}
        for _ in range(repeats):
            for name, kw in KNOBS:
                t = time.perf_counter()
                blocked(p, mesh, x0=x0, tol=1e-6, **kw)
                walls[name].append(time.perf_counter() - t)
        e0 = float(results["plain"].E_tot)
        w0 = statistics.median(walls["plain"])
        for name, _ in KNOBS:
            r = results[name]
            w = statistics.median(walls[name])
            diff = abs(float(r.E_tot) / e0 - 1)
            same = diff <= 1e-8
            totals[name] += w
            same_all[name] += same
            lines.append(f"| {label} ({cs:g}, {cb:g}) | {name} | {a.optim.Status(int(r.status)).name} | "
                         f"{int(r.iterations)} | {int(r.n_evals)} | {w:.3f} | {w / w0:.2f} | "
                         f"{diff:.1e} | {'yes' if same else 'no'} |")
            print(lines[-1], flush=True)
    lines += ["", "Over the four points: summed wall per setting, and how many ended in plain "
              "L-BFGS's minimum:", "", "| setting | summed wall s | / plain | same minimum |",
              "|---|---|---|---|"]
    for name, _ in KNOBS:
        lines.append(f"| {name} | {totals[name]:.3f} | {totals[name] / totals['plain']:.2f} | "
                     f"{same_all[name]}/4 |")
    return lines + [""]


def cost_lines(mesh, calls=200, repeats=5):
    """us per application of P (low rank, degrees 4 and 6; the dense exact
    (L + c)^-1) against one energy+gradient, each in a fori_loop of ``calls``
    dependent calls (so none is optimised away), median of ``repeats``."""
    from adhesive_shell.precondition import DEFAULT_SHIFT, laplacian_preconditioner
    n = mesh.n_beads
    p = a.Params.create(150.0, 9.0)
    x0 = jnp.asarray(a.initial_positions(mesh, 0))
    _, lam = laplacian_modes(mesh, 6)
    dense = jnp.asarray(np.linalg.inv(graph_laplacian(mesh) + DEFAULT_SHIFT * lam[1] * np.eye(n)))
    ops = [(f"P, low rank, degree {d} (k = {(d + 1) ** 2})",
            laplacian_preconditioner(mesh, d)) for d in (4, 6)]
    ops.append(("exact (L + c)^-1, dense N x N", lambda q: (dense @ q.reshape(n, 3)).reshape(-1)))

    def timed(loop, v0):
        f = jax.jit(lambda v: jax.lax.fori_loop(0, calls, loop, v))
        jax.block_until_ready(f(v0))
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            jax.block_until_ready(f(v0))
            ts.append(time.perf_counter() - t)
        return statistics.median(ts) / calls * 1e6

    q0 = x0.reshape(-1)
    rows = [(name, timed(lambda i, v, op=op: v + 1e-3 * op(v), q0)) for name, op in ops]
    # What one L-BFGS iteration applies: P to two vectors (the direction's q
    # and the newest y), as two calls or as one vmapped call (the solver's).
    pre6 = ops[1][1]
    rows.append(("P (degree 6) on two vectors, two calls", timed(
        lambda i, v: v + 1e-3 * (pre6(v) + pre6(1.1 * v)), q0)))
    rows.append(("P (degree 6) on two vectors, one vmapped call (the solver's)", timed(
        lambda i, v: v + 1e-3 * jnp.sum(jax.vmap(pre6)(jnp.stack([v, 1.1 * v])), axis=0), q0)))
    rows.append(("energy + gradient at (150, 9)", timed(
        lambda i, y: y + 1e-12 * a.PAPER_SCENE.value_and_grad(y, p, mesh)[1], x0)))
    lines = [f"## 4. Cost of one application (N = {n})", "",
             f"us per call, median of {repeats} runs of {calls} dependent calls in a jitted "
             "fori_loop, one XLA thread; run at "
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average "
             f"{', '.join(f'{v:.1f}' for v in os.getloadavg())}.", "",
             "| operation | us per call |", "|---|---|"]
    lines += [f"| {name} | {us:.0f} |" for name, us in rows]
    print("\n".join(lines), flush=True)
    return lines + [""]


def mesh_lines():
    ref = a.icosphere(9, 0.75)
    l0 = ref.mean_spring_length
    lines = ["## 3. Mesh size (continuum constants of N = 812)", "",
             "| N | point | setting | status | iterations | wall s | wall / plain | "
             "rel diff E_tot vs plain |", "|---|---|---|---|---|---|---|---|"]
    for nu in (4, 8, 16, 32):
        mesh = a.icosphere(nu, 0.75)
        n = mesh.n_beads
        x0 = a.initial_positions(mesh, 0)
        for label, cs, cb in [q for q in FIGURE2_POINTS if q[0] in ("(b)", "(c)")]:
            if nu == 32 and label != "(b)":
                continue
            p = a.Params.create(cs * (mesh.mean_spring_length / l0) ** 2, cb, eps=812.0 / n)
            tol = 1e-7 * 812 / n
            out = {}
            settings = [("plain", {}), ("laplacian, degree 6, shift 0.01 (default)",
                                        dict(precondition="laplacian"))]
            if nu < 32:
                settings.append(("laplacian, degree 6, shift 0.1",
                                 dict(precondition="laplacian", precondition_shift=0.1)))
            for name, kw in settings:
                # The same call first: it compiles (every SolverConfig field is
                # static, so a shorter warm-up would compile another program).
                blocked(p, mesh, x0=x0, tol=tol, max_iterations=100000, **kw)
                t = time.perf_counter()
                r = blocked(p, mesh, x0=x0, tol=tol, max_iterations=100000, **kw)
                out[name] = (r, time.perf_counter() - t)
            r0, w0 = out["plain"]
            for name, (r, w) in out.items():
                lines.append(f"| {n} | {label} | {name} | {a.optim.Status(int(r.status)).name} | "
                             f"{int(r.iterations)} | {w:.2f} | {w / w0:.2f} | "
                             f"{abs(float(r.E_tot) / float(r0.E_tot) - 1):.1e} |")
                print(lines[-1], flush=True)
    return lines + [""]


def main():
    t0 = time.perf_counter()
    mesh = a.icosphere(9, 0.75)
    sections = sys.argv[1:] or ["spectrum", "knobs", "mesh", "cost"]
    command = " ".join(["python benchmarks/precondition.py"] + sys.argv[1:])
    head = ["# L-BFGS with the spring-network preconditioner", "",
            f"Command: `{command}`. Machine: {platform.machine()}, {os.cpu_count()} CPU cores "
            f"(shared), jax {jax.__version__} ({jax.default_backend()}), one XLA thread; run at "
            f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average "
            f"{', '.join(f'{v:.1f}' for v in os.getloadavg())}. Method in the script's "
            "docstring; the operator in adhesive_shell/precondition.py.", ""]
    body = []
    for name, fn in (("spectrum", lambda: spectrum_lines(mesh)),
                     ("knobs", lambda: knob_lines(mesh)), ("mesh", mesh_lines),
                     ("cost", lambda: cost_lines(mesh))):
        if name in sections:
            lines = fn()
            if sys.argv[1:]:
                # Some sections only: replace them in the report, keep the rest.
                _report.write_section(OUT, lines[0][3:], lines)
            else:
                body += lines
                _report.write_markdown(OUT, head + body)
    if not sys.argv[1:]:
        _report.write_markdown(OUT, head + body + [f"Total wall time: "
                                                   f"{time.perf_counter() - t0:.0f} s."])


if __name__ == "__main__":
    main()
