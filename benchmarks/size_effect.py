"""Size effect: the buckling transition against the number of beads N (issue 7).

    python benchmarks/size_effect.py [nu ...]   # writes benchmarks/size_effect.{md,json,png}

Protocol (lean, for a 2-core CPU). Meshes nu = 4, 6, 9, 12, 16 (N = 162, 362,
812, 1442, 2562) at the paper's *mean spring length* L0 = 0.1001 sigma, so the
radius grows with N: R = 0.75 sigma * L0(nu=9) / L0(nu) per unit radius (R =
0.33 ... 1.33 sigma). C_s, C_b and eps are the same for every N, so the 2D
Young's modulus C_s/L0^2, the bending rigidity C_b and the adhesion energy per
area eps N / (4 pi R^2) are the same too (SPEC section 4); only the ratio of the
shell's size to the range of the attraction, R/sigma, changes.

For each N, C_s rows 40, 80, 160, 320 (a factor 2 apart), in two stages so
that the C_b steps are fine only where the transition is:

1. coarse: the "down" continuation on C_b = 0.5 ... 20 (CB_COARSE). The
   *snap* C_b_s is the largest C_b at which it is buckled (class c or d).
   A row with no buckled state there is reported as not buckling on this grid.
   A row still buckled at the top of the coarse axis gets a second coarse down
   branch on CB_EXTRA = 25 ... 60 (from a fresh sphere at 60), and the snap is
   taken over both.
2. fine: both branches ("down" and "up", sweep.py) on 16 equal steps from
   C_b_s - 0.5 to 1.5 C_b_s + 0.5: on the paper's mesh at C_s = 300 the disc
   snaps at 4.0, the branches cross at 4.97 and the buckled branch ends at
   5.7, inside that window.

Per row ``transition.branch_transition`` on the fine grid;
``transition.critical_point`` gives the mean-field estimate of C_s,c and the
model-free bracket (largest continuous row, smallest discontinuous row).
"Buckles" says whether any converged state of either stage is buckled.

Why two stages: a first version with one grid of steps of 1 (C_b 1 ... 20)
found no E_tot crossing on the paper's mesh at all (the coexistence range
there is narrower than a step) and flagged C_s = 40 as discontinuous where
the fine grids of the reproduction find it continuous (bracket (50, 75)),
i.e. coarse continuation jumps between minima. Chunks are written to
``benchmarks/.cache/size_effect`` (git-ignored) so an interrupted run resumes,
and the report is rewritten after every N, so the big meshes can run in the
background and what finished is never lost.
"""

import json
import os
import sys
import time

import _report
import numpy as np

import adhesive_shell as a
from adhesive_shell.sweep import phase_diagrams
from adhesive_shell.transition import branch_transition, critical_point

NUS = (4, 6, 9, 12, 16)
CS = (40.0, 80.0, 160.0, 320.0)
CB_COARSE = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0, 15.0, 20.0)
CB_EXTRA = (25.0, 30.0, 40.0, 50.0, 60.0)
FINE_POINTS = 16
MAX_ITERATIONS = 30000
CACHE = os.path.join(_report.HERE, ".cache", "size_effect")
JSON = os.path.join(_report.HERE, "size_effect.json")


def paper_spacing_mesh(nu):
    """The frequency-nu icosphere whose mean spring length is the paper's (nu = 9, R = 0.75)."""
    target = a.icosphere(9, 0.75).mean_spring_length
    radius = target / a.icosphere(nu, 1.0).mean_spring_length
    return a.icosphere(nu, radius)


def run_one(nu):
    mesh = paper_spacing_mesh(nu)
    t0 = time.perf_counter()
    coarse = phase_diagrams(CS, CB_COARSE, ("down",), mesh=mesh, max_iterations=MAX_ITERATIONS,
                            out_dir=CACHE)["down"]
    top = [cs for i, cs in enumerate(CS) if coarse["shape_class"][i, -1] in ("c", "d")]
    extra = None
    if top:
        extra = phase_diagrams(top, CB_EXTRA, ("down",), mesh=mesh, max_iterations=MAX_ITERATIONS,
                               out_dir=CACHE)["down"]
    rows, transitions = [], []
    for i, cs in enumerate(CS):
        buckled = np.isin(coarse["shape_class"][i], ["c", "d"]) & coarse["converged"][i]
        axis = np.asarray(CB_COARSE)
        if cs in top:
            k = top.index(cs)
            buckled = np.concatenate([buckled, np.isin(extra["shape_class"][k], ["c", "d"])
                                      & extra["converged"][k]])
            axis = np.concatenate([axis, CB_EXTRA])
        row = dict(C_s=cs, discontinuous=False, coexistence=None, cb_star=None, jump_H=None,
                   snap=None, fine=None, buckles=bool(buckled.any()),
                   H_coarse_min_cb=float(coarse["H_over_R"][i, 0]),
                   converged=int(coarse["converged"][i].sum()),
                   points=int(coarse["converged"][i].size))
        t = dict(discontinuous=False, cb_star=None, jumps=None)
        if buckled.any():
            snap = float(axis[buckled].max())
            fine = np.round(np.linspace(max(snap - 0.5, 0.1), 1.5 * snap + 0.5, FINE_POINTS), 4)
            runs = phase_diagrams([cs], fine, ("down", "up"), mesh=mesh,
                                  max_iterations=MAX_ITERATIONS, out_dir=CACHE)
            d = {k: v[0] for k, v in runs["down"].data.items()}
            u = {k: v[0] for k, v in runs["up"].data.items()}
            t = branch_transition(fine, d, u)
            row.update(snap=snap, fine=(float(fine[0]), float(fine[-1])),
                       discontinuous=t["discontinuous"], coexistence=t["coexistence"],
                       cb_star=t["cb_star"],
                       jump_H=None if t["jumps"] is None else t["jumps"]["H_over_R"],
                       buckles=bool(row["buckles"] or np.any(
                           np.isin(u["shape_class"], ["c", "d"]) & u["converged"])),
                       converged=row["converged"] + int(d["converged"].sum() + u["converged"].sum()),
                       points=row["points"] + 2 * len(fine))
        rows.append(row)
        transitions.append(t)
    crit = critical_point(np.asarray(CS), transitions)
    return dict(nu=nu, N=mesh.n_beads, R=float(mesh.radius), L0=mesh.mean_spring_length,
                rows=rows, critical=crit, seconds=time.perf_counter() - t0)


def _f(v, digits=3):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.{digits}g}" if isinstance(v, float) else str(v)


def report(results):
    lines = ["# Size effect: the buckling transition against N (issue 7)", "",
             "Command: `python benchmarks/size_effect.py` (protocol in its docstring). "
             "Mean spring length fixed at the paper's L0 = 0.1001 sigma, so R grows with N; "
             f"C_s rows {', '.join(f'{c:g}' for c in CS)}; coarse C_b = "
             f"{', '.join(f'{c:g}' for c in CB_COARSE)} (down), then {FINE_POINTS} fine steps "
             "around the snap (down and up); float64, L-BFGS, tol 1e-6, at most "
             f"{MAX_ITERATIONS} iterations.", "",
             "| N | R/sigma | buckles (rows) | discontinuous rows (C_s) | C_b* per row | "
             "C_s,c bracket | C_s,c fit | C_b,c fit | converged | wall s (this run; cached chunks load at once) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        c = r["critical"]
        buck = [f"{x['C_s']:g}" for x in r["rows"] if x["buckles"]]
        disc = [f"{x['C_s']:g}" for x in r["rows"] if x["discontinuous"]]
        stars = ", ".join(f"{x['C_s']:g}:{_f(x['cb_star'])}" for x in r["rows"])
        br = "-" if c["bracket"] is None else f"({_f(c['bracket'][0])}, {_f(c['bracket'][1])})"
        fit = "-" if not np.isfinite(c["C_s"]) else f"{c['C_s']:.0f} ± {_f(c['C_s_std'], 2)}"
        cbf = "-" if not np.isfinite(c["C_b"]) else f"{c['C_b']:.2f} ± {_f(c['C_b_std'], 2)}"
        conv = sum(x["converged"] for x in r["rows"]), sum(x["points"] for x in r["rows"])
        lines.append(f"| {r['N']} | {r['R']:.3f} | {', '.join(buck) or 'none'} | "
                     f"{', '.join(disc) or 'none'} | {stars} | {br} | {fit} | {cbf} | "
                     f"{conv[0]}/{conv[1]} | {r['seconds']:.0f} |")
    lines += ["", "\"buckles\": C_s rows with a converged buckled state (class c or d) on either "
              "branch; C_b* per row: where the branches' E_tot cross (`-`: no crossing on this "
              "grid). Bracket: (largest continuous row below the first discontinuous one, "
              "first discontinuous row). Fit: `transition.critical_point` (mean-field "
              "jump(H/R)^2 linear in C_s over the three smallest located rows).", "",
              f"Per row: snap C_b_s (coarse down branch) / H/R at C_b = {CB_COARSE[0]:g} "
              "(coarse down branch) / jump of H/R at C_b* (up minus down):", "",
              "| N | " + " | ".join(f"C_s={c:g}" for c in CS) + " |",
              "|---|" + "---|" * len(CS)]
    for r in results:
        lines.append(f"| {r['N']} | " + " | ".join(
            f"{_f(x['snap'])} / {x['H_coarse_min_cb']:.3f} / {_f(x['jump_H'])}"
            for x in r["rows"]) + " |")
    lines += ["", "![size effect](size_effect.png)"]
    _report.write_markdown("size_effect.md", lines)


def plot(results):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for r in results:
        snap = [(x["C_s"], x["snap"]) for x in r["rows"] if x["snap"] is not None]
        line, = axes[0].plot(*zip(*snap), "o-", label=f"N={r['N']} (R={r['R']:.2f})")
        star = [(x["C_s"], x["cb_star"]) for x in r["rows"] if x["cb_star"] is not None]
        if star:
            axes[0].plot(*zip(*star), "*", ms=12, color=line.get_color(), mec="k")
        axes[1].plot([x["C_s"] for x in r["rows"]], [x["H_coarse_min_cb"] for x in r["rows"]],
                     "o-", label=f"N={r['N']}")
    axes[0].set(xscale="log", yscale="log", xlabel="C_s / eps",
                ylabel="C_b where the disc branch buckles (snap)",
                title="snap of the down branch (o); C_b* where located (*)")
    axes[1].set(xscale="log", xlabel="C_s / eps", ylabel=f"H/R at C_b = {CB_COARSE[0]:g} (down)",
                title="indentation of the softest shell")
    for ax in axes:
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = os.path.join(_report.HERE, "size_effect.png")
    fig.savefig(path, dpi=120)
    print("wrote", path)


def main(nus):
    results = []
    if os.path.exists(JSON):
        with open(JSON) as f:
            results = [r for r in json.load(f) if r["nu"] not in nus]
    for nu in nus:
        print(f"nu={nu} ...", flush=True)
        results.append(run_one(nu))
        results.sort(key=lambda r: r["N"])
        with open(JSON, "w") as f:
            json.dump(results, f, indent=1, default=float)
        report(results)
        plot(results)


if __name__ == "__main__":
    main(tuple(int(v) for v in sys.argv[1:]) or NUS)
