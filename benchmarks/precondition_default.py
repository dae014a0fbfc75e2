"""Plain L-BFGS against the preconditioned default, point by point: the
measurement behind ``precondition="auto"``.

    python benchmarks/precondition_default.py grid
    python benchmarks/precondition_default.py reproduce PLAIN_DIR PRE_DIR ["NOTE"]

1. **grid**: the 64-point grid (8 x 8, C_s = 100 ... 900, C_b = 2 ... 12,
   N = 812, tol 1e-6, the documented start of seed 0). Each point relaxed
   with ``precondition="none"`` and with the default (``"auto"``: the
   springs' Laplacian at degree 6), interleaved point by point after one
   compiling call of each, in this one process; then each state's minimum
   check (:func:`~adhesive_shell.stability.check_minima`, cold start, the
   sweeps' settings) gives its index. Per point: E_tot of each, which is
   lower where they differ by more than 1e-8 relative, iterations, wall.
2. **reproduce**: the branch states of two ``adhesive-shell reproduce`` runs
   (every state checked and pushed off saddles), one with
   ``--precondition none`` and one with the default: E_tot state by state,
   which is lower where they differ, and each run's wall time (summary.json's
   ``timings``). The two runs are separate processes at different times, so
   their wall-time ratio is indicative; the grid section's is side by side.
   NOTE (optional) says where PLAIN_DIR came from.

Writes benchmarks/results/RESULTS.md, section "Preconditioner as the default"
(each part its own subsection, replaced by a rerun of that part).
"""

import json
import os
import platform
import sys
import time

import _report  # noqa: F401  (float64, package on sys.path)
import jax
import jax.numpy as jnp
import numpy as np

import adhesive_shell as a
from adhesive_shell import stability
from adhesive_shell.solve import initial_positions

TITLE = "Preconditioner as the default"
SAME = 1e-8
SETTINGS = (("plain", "none"), ("default", "auto"))


def machine():
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return (f"{platform.machine()}, {os.cpu_count()} CPU cores (shared), jax {jax.__version__} "
            f"({jax.default_backend()}); run at {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
            f"load average {load}")


def compare(e_plain, e_pre, ok_plain, ok_pre):
    """'same', 'default lower', 'plain lower', or which did not converge."""
    if not (ok_plain and ok_pre):
        return ("neither converged" if not (ok_plain or ok_pre) else
                "only default converged" if ok_pre else "only plain converged")
    if abs(e_pre - e_plain) <= SAME * max(abs(e_plain), 1.0):
        return "same"
    return "default lower" if e_pre < e_plain else "plain lower"


def tally(outcomes):
    keys = ["same", "default lower", "plain lower", "only default converged",
            "only plain converged", "neither converged"]
    return ", ".join(f"{k}: {outcomes.count(k)}" for k in keys if outcomes.count(k))


def grid_lines(side=8):
    mesh = a.icosphere(9, 0.75)
    x0 = initial_positions(mesh)
    cs, cb = np.linspace(100.0, 900.0, side), np.linspace(2.0, 12.0, side)
    points = [(float(s), float(b)) for s in cs for b in cb]

    def run(point, pre):
        t = time.perf_counter()
        r = a.relax(a.Params.create(*point), mesh, x0=x0, precondition=pre)
        jax.block_until_ready(r.E_tot)
        return r, time.perf_counter() - t

    for _, pre in SETTINGS:          # compile each
        run(points[0], pre)
    rows = []
    for point in points:
        rows.append({name: run(point, pre) for name, pre in SETTINGS})
    # Minimum check of every state, batched per setting.
    params = a.Params.create(np.array([p[0] for p in points]), np.array([p[1] for p in points]))
    index = {}
    check = stability.MinimumCheck()
    for name, _ in SETTINGS:
        x = jnp.asarray(np.stack([np.asarray(r[name][0].positions) for r in rows]))
        start = stability.random_start(jax.random.PRNGKey(0), len(points), mesh, check.block)
        res = stability.check_minima(params, x, start, mesh, check=check,
                                     iterations=np.full(len(points), check.cold_iterations))
        theta = np.asarray(res.eigenvalues)[:, 0]
        index[name] = np.where(np.asarray(res.decided), (theta < -check.negative).astype(int), -1)
    lines = ["### The 64-point grid", "",
             "Command: `python benchmarks/precondition_default.py grid`. Machine: " + machine()
             + ". Each point relaxed plain and with the default, interleaved, one run each "
             "after compiling; index: negative eigenvalues found by the sweeps' minimum check "
             "(-1: undecided). 'same': E_tot within 1e-8 relative.", "",
             "| C_s | C_b | E_tot plain | E_tot default | outcome | index plain, default | "
             "iterations plain, default | wall s plain, default |",
             "|---|---|---|---|---|---|---|---|"]
    outcomes, walls = [], {name: [] for name, _ in SETTINGS}
    for i, (point, row) in enumerate(zip(points, rows)):
        (rp, tp), (rd, td) = row["plain"], row["default"]
        out = compare(float(rp.E_tot), float(rd.E_tot), bool(rp.converged), bool(rd.converged))
        outcomes.append(out)
        walls["plain"].append(tp)
        walls["default"].append(td)
        lines.append(f"| {point[0]:g} | {point[1]:.4g} | {float(rp.E_tot):.10f} | "
                     f"{float(rd.E_tot):.10f} | {out} | {index['plain'][i]}, "
                     f"{index['default'][i]} | {int(rp.iterations)}, {int(rd.iterations)} | "
                     f"{tp:.3f}, {td:.3f} |")
    total = {k: sum(v) for k, v in walls.items()}
    med = {k: float(np.median(v)) for k, v in walls.items()}
    lines += ["", f"Outcomes over {len(points)} points: {tally(outcomes)}. Minima (index 0): "
              f"plain {int(np.sum(index['plain'] == 0))}/{len(points)}, default "
              f"{int(np.sum(index['default'] == 0))}/{len(points)}. Summed wall: plain "
              f"{total['plain']:.1f} s, default {total['default']:.1f} s (plain / default = "
              f"{total['plain'] / total['default']:.2f}); median per point {med['plain']:.3f} s "
              f"against {med['default']:.3f} s."]
    return lines, dict(outcomes=outcomes, total=total)


def _states(path):
    out = {}
    for protocol in ("down", "up"):
        d = np.load(os.path.join(path, f"{protocol}.npz"))
        out[protocol] = {k: np.asarray(d[k]) for k in ("C_s", "C_b", "E_tot", "converged",
                                                        "index")}
    return out


def reproduce_lines(plain_dir, pre_dir, note=""):
    plain, pre = _states(plain_dir), _states(pre_dir)
    timings = {}
    for name, path in (("plain", plain_dir), ("default", pre_dir)):
        with open(os.path.join(path, "summary.json")) as f:
            timings[name] = json.load(f).get("timings", {})
    lines = ["### The reproduce grid", "",
             f"Command: `python benchmarks/precondition_default.py reproduce PLAIN PRE`, PLAIN "
             "from `adhesive-shell reproduce --precondition none --out PLAIN`, PRE from "
             "`adhesive-shell reproduce --out PRE` (the default)" + (f"; {note}" if note else "")
             + ". Machine: " + machine() + ".",
             "", "| branch | states | outcomes | minima plain, default |", "|---|---|---|---|"]
    everything = []
    for protocol in ("down", "up"):
        p, d = plain[protocol], pre[protocol]
        if p["E_tot"].shape != d["E_tot"].shape or not (
                np.array_equal(p["C_s"], d["C_s"]) and np.array_equal(p["C_b"], d["C_b"])):
            raise SystemExit(f"{protocol}: the two runs have different grids")
        outcomes = [compare(float(ep), float(ed), bool(cp), bool(cd)) for ep, ed, cp, cd in
                    zip(p["E_tot"].ravel(), d["E_tot"].ravel(), p["converged"].ravel(),
                        d["converged"].ravel())]
        everything += outcomes
        lines.append(f"| {protocol} | {len(outcomes)} | {tally(outcomes)} | "
                     f"{int(np.sum(p['converged'] & (p['index'] == 0)))}, "
                     f"{int(np.sum(d['converged'] & (d['index'] == 0)))} |")
        diff = [(float(cs), float(cb), float(ep), float(ed)) for cs, cb, ep, ed, o in zip(
            np.broadcast_to(p["C_s"][:, None], p["E_tot"].shape).ravel(),
            np.broadcast_to(p["C_b"][None, :], p["E_tot"].shape).ravel(),
            p["E_tot"].ravel(), d["E_tot"].ravel(), outcomes) if o.endswith("lower")]
        if diff:
            worst = max(diff, key=lambda t: abs(t[3] - t[2]))
            lines.append(f"| {protocol}: largest difference | | (C_s, C_b) = ({worst[0]:g}, "
                         f"{worst[1]:g}): plain {worst[2]:.6f}, default {worst[3]:.6f} | |")
    lines += ["", f"Both branches: {tally(everything)}.", "",
              "Wall time (summary.json): " + "; ".join(
                  f"{name}: " + ", ".join(f"{k} {v:.0f} s" for k, v in t.items()
                                          if isinstance(v, (int, float)))
                  for name, t in timings.items()) + "."]
    return lines


def write(sub, lines):
    path = os.path.join(_report.RESULTS_DIR, "RESULTS.md")
    text = open(path).read() if os.path.exists(path) else ""
    start = text.find(f"## {TITLE}")
    section = text[start:] if start >= 0 else ""
    if start >= 0:
        nxt = section.find("\n## ", 3)
        section = section if nxt < 0 else section[:nxt]
    parts = {}
    for chunk in section.split("\n### ")[1:]:
        parts[chunk.splitlines()[0]] = "### " + chunk.strip("\n")
    parts[lines[0][4:]] = "\n".join(lines)
    order = ["The 64-point grid", "The reproduce grid"]
    body = [f"## {TITLE}", "", "Plain L-BFGS (`precondition=\"none\"`) against the default "
            "(`\"auto\"`: the springs' Laplacian preconditioner, degree 6 at N = 812), state by "
            "state. Method in `benchmarks/precondition_default.py`."]
    for name in order:
        if name in parts:
            body += ["", parts[name]]
    _report.write_section("RESULTS.md", TITLE, body)


def main():
    if not sys.argv[1:] or sys.argv[1] not in ("grid", "reproduce"):
        raise SystemExit(__doc__)
    if sys.argv[1] == "grid":
        lines, _ = grid_lines()
    else:
        if len(sys.argv) not in (4, 5):
            raise SystemExit('usage: precondition_default.py reproduce PLAIN_DIR PRE_DIR ["NOTE"]')
        lines = reproduce_lines(sys.argv[2], sys.argv[3], *sys.argv[4:])
    print("\n".join(lines))
    write(lines[0][4:], lines)


if __name__ == "__main__":
    main()
