"""Size effect: the buckling transition against the number of beads N (issue 7).

    python benchmarks/size_effect.py [nu ...]   # writes benchmarks/size_effect.{md,json,png}

Meshes nu = 4, 6, 9, 12, 16 (N = 162, 362, 812, 1442, 2562) at the paper's
*mean spring length* L0 = 0.1001 sigma, so the radius grows with N: R = 0.75
sigma * L0(nu=9) / L0(nu) per unit radius (R = 0.34 ... 1.33 sigma). C_s, C_b
and eps are the same for every N, so the 2D Young's modulus C_s/L0^2, the
bending rigidity C_b and the adhesion energy per area eps N / (4 pi R^2) are
the same too (SPEC section 4); what changes is the size: R/sigma, and with it
the Foppl-von Karman number Y R^2 / kappa ~ N C_s / C_b and the adhesion
number w R^2 / kappa ~ N / C_b. For a shell much larger than sigma and L0
those two numbers alone would fix the shape, so the bending constant at which
it buckles would grow like N at a fixed C_s (the "scaled" columns divide C_b
by N/812 to test that).

Protocol (per N, C_s rows 40, 80, 160, 320, a factor 2 apart):

1. coarse: the "down" continuation (``sweep.phase_diagrams``, from the
   perturbed sphere at the top) on C_b = CB_COARSE * N/812 (0.5 ... 20 on the
   paper's mesh; scaled with N because the snap moves about like N, so every
   mesh gets the same relative resolution). The coarse *snap* C_b_s is the
   largest C_b at which it is buckled (class c or d, converged); a row with no
   buckled state is reported as not buckling on this grid. A row still
   buckled at the top gets a second coarse down branch on CB_EXTRA * N/812
   from a fresh sphere at its top.
2. fine, by continuation from the coarse states (every point one ``relax``
   call, float64 L-BFGS, tol 1e-6; at fixed L0 the force per bead does not
   depend on N, so one tolerance asks the same of every mesh):
   * down: from the coarse disc at C_b_hi (the coarse value above the snap) in
     steps delta = (C_b_hi - C_b_s)/n, n = max(4, ceil((C_b_hi - C_b_s) /
     (FINE_REL C_b_hi))), i.e. steps of at most 5 % of C_b, until it buckles:
     the refined snap C_b_snap.
   * up: from the state it buckles into, and from a fresh relaxation (perturbed
     sphere) at C_b_snap, each continued upward in the same steps until it is
     no longer buckled (at most MAX_UP steps); at each C_b the up branch is
     the buckled one of the two, the lower in E_tot if both are (the rule of
     ``sweep``'s "up" protocol). The largest C_b at which it is buckled is the
     end of the buckled branch C_b_end.
   * disc: the disc branch above C_b_hi, continued upward from the coarse disc
     on the same steps, so both branches are known on one axis from C_b_snap
     to the end of the buckled branch.
   ``transition.branch_transition`` on that axis gives coexistence, C_b* and
   the jumps; ``transition.critical_point`` over the rows gives the bracket
   (largest continuous row below the first discontinuous one, first
   discontinuous row) and, where at least two rows have a located C_b*, the
   mean-field fit.

Why this fine stage (the first version, kept in git history, did both
branches of ``phase_diagrams`` on 16 equal steps from C_b_s - 0.5 to 1.5 C_b_s
+ 0.5 with C_b_s from an unscaled coarse axis): its C_b* was located in 3 of
20 rows and its brackets were not monotonic in N ((80, 160), (40, 80),
(160, 320), below 40). Its window was fixed relative to the snap, so where the
buckled branch outlives 1.5 C_b_s the crossing was outside it; its up branch
started at the window's bottom, below the snap, where the down branch can
already be in a deeper buckled minimum than the one the disc snaps into; and
its steps were 13 % of C_b on the small meshes. Here the axis runs from the
snap to wherever the buckled branch ends, found by following it.

Chunks and points are cached in ``benchmarks/.cache/size_effect`` (git-ignored)
so an interrupted run resumes, and the report is rewritten after every N.
"""

import json
import math
import os
import sys
import time

import _report
import numpy as np

import adhesive_shell as a
from adhesive_shell.energy import Params
from adhesive_shell.observables import asphericity, classify, indentation
from adhesive_shell.optim import Status
from adhesive_shell.solve import relax
from adhesive_shell.sweep import phase_diagrams
from adhesive_shell.transition import branch_transition, critical_point

NUS = (4, 6, 9, 12, 16)
CS = (40.0, 80.0, 160.0, 320.0)
CB_COARSE = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0, 15.0, 20.0)
CB_EXTRA = (25.0, 30.0, 40.0, 50.0, 60.0)
N_REF = 812
FINE_REL = 0.05
MIN_FINE = 4
MAX_UP = 24
TOL = 1e-6
MAX_ITERATIONS = 30000
FINE_VERSION = 1
CACHE = os.path.join(_report.HERE, ".cache", "size_effect")
JSON = os.path.join(_report.HERE, "size_effect.json")
FIELDS = ("H_over_R", "Delta", "E_s", "E_b", "W", "E_tot")


def paper_spacing_mesh(nu):
    """The frequency-nu icosphere whose mean spring length is the paper's (nu = 9, R = 0.75)."""
    target = a.icosphere(9, 0.75).mean_spring_length
    radius = target / a.icosphere(nu, 1.0).mean_spring_length
    return a.icosphere(nu, radius)


def scaled_axis(values, n):
    """C_b values scaled by N / N_REF (rounded to 4 significant digits)."""
    return tuple(float(f"{v * n / N_REF:.4g}") for v in values)


def _buckled(rec):
    return rec["converged"] and rec["shape_class"] in ("c", "d")


def relax_point(mesh, nu, cs, chain, cb, x0):
    """One fine point (cached by mesh, row, chain and C_b): (positions, record)."""
    path = os.path.join(CACHE, "fine", f"v{FINE_VERSION}-nu{nu}-cs{cs:g}-{chain}-cb{cb:.6g}.npz")
    if os.path.exists(path):
        with np.load(path) as f:
            return f["positions"], json.loads(str(f["record"]))
    t0 = time.perf_counter()
    r = relax(Params.create(C_s=cs, C_b=cb), mesh, x0=x0, tol=TOL, max_iterations=MAX_ITERATIONS)
    x = np.asarray(r.positions, dtype=np.float64)
    letter, ridges, det = classify(x, mesh, 1.0)
    rec = dict(C_b=cb, shape_class=letter, ridges=int(ridges),
               H_over_R=float(indentation(x, float(np.asarray(mesh.radius)), mesh.rest_height)),
               Delta=float(asphericity(x)), **{k: float(v) for k, v in r.energies.items()},
               E_tot=float(r.E_tot), converged=bool(r.converged),
               status=Status(int(r.status)).name, max_grad=float(r.max_grad),
               iterations=int(r.iterations), seconds=time.perf_counter() - t0)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + ".tmp.npz"
    np.savez(tmp, positions=x, record=json.dumps(rec))
    os.replace(tmp, path)
    return x, rec


def _envelope(recs):
    """The up branch at one C_b from its chains' records: a buckled one first,
    then a converged one, then the lower E_tot (``sweep._buckled_envelope``)."""
    def rank(r):
        return (2 * _buckled(r) + r["converged"], -r["E_tot"])
    name = max(recs, key=lambda k: rank(recs[k]))
    return dict(recs[name], start=name)


def fine_row(mesh, nu, cs, axis, row, positions):
    """The fine stage of one C_s row (module docstring). ``axis`` (B,) increasing
    coarse C_b, ``row`` the coarse down branch's (B,) arrays, ``positions``
    (B, N, 3). Returns a dict for the report, with ``transition``."""
    buck = row["converged"] & np.isin(row["shape_class"], ["c", "d"])
    i_lo = int(np.flatnonzero(buck).max())
    out = dict(snap_coarse=float(axis[i_lo]), snap=None, end=None, delta=None, points=[],
               transition=dict(discontinuous=False, cb_star=None, jumps=None, coexistence=None,
                               reason="no fine stage"), note=None)
    if i_lo == len(axis) - 1:
        out["note"] = "buckled at the top of the coarse axis"
        return out
    lo, hi = float(axis[i_lo]), float(axis[i_lo + 1])
    n = max(MIN_FINE, math.ceil((hi - lo) / (FINE_REL * hi) - 1e-9))
    delta = (hi - lo) / n
    out["delta"] = delta

    def g(k):
        return float(f"{lo + k * delta:.6g}")

    down, x, k_snap = {}, positions[i_lo + 1], None
    for k in range(n - 1, -n - 1, -1):
        if g(k) <= 0:
            break
        x, rec = relax_point(mesh, nu, cs, "down", g(k), x)
        down[k] = rec
        if _buckled(rec):
            k_snap = k
            break
    if k_snap is None:
        out["note"] = "the fine down branch did not buckle down to C_b = " + f"{g(min(down)):g}"
        return out
    out["snap"] = g(k_snap)
    chains = {"ring": x}
    x_fresh, rec_fresh = relax_point(mesh, nu, cs, "fresh", g(k_snap), None)
    chains["fresh"] = x_fresh
    up = {k_snap: _envelope({"ring": down[k_snap], "fresh": rec_fresh})}
    alive = {"ring": True, "fresh": _buckled(rec_fresh)}
    x_disc, k_top = positions[i_lo + 1], k_snap
    for k in range(k_snap + 1, k_snap + 1 + MAX_UP):
        if not any(alive.values()):
            break
        recs = {}
        for name in [c for c in chains if alive[c]]:
            chains[name], recs[name] = relax_point(mesh, nu, cs, "up-" + name, g(k), chains[name])
            alive[name] = _buckled(recs[name])
        up[k] = _envelope(recs)
        if k >= n:
            x_disc, down[k] = relax_point(mesh, nu, cs, "disc", g(k), x_disc)
        k_top = k
    if any(alive.values()):
        out["note"] = f"the up branch is still buckled at C_b = {g(k_top):g} ({MAX_UP} steps)"
    ks = list(range(k_snap, k_top + 1))
    cb = np.array([g(k) for k in ks])
    branch = {}
    for name, recs in (("down", down), ("up", up)):
        branch[name] = {f: np.array([recs[k][f] for k in ks]) for f in FIELDS}
        branch[name]["converged"] = np.array([recs[k]["converged"] for k in ks])
        branch[name]["shape_class"] = np.array([recs[k]["shape_class"] for k in ks])
    t = branch_transition(cb, branch["down"], branch["up"]) if len(ks) > 1 else out["transition"]
    ends = [up[k]["C_b"] for k in ks if _buckled(up[k])]
    out.update(end=max(ends) if ends else None, transition=t, points=[
        dict(C_b=g(k), down={f: down[k][f] for f in ("shape_class", "ridges", "H_over_R", "E_tot",
                                                      "converged", "status")},
             up={f: up[k][f] for f in ("shape_class", "ridges", "H_over_R", "E_tot", "converged",
                                       "status", "start")}) for k in ks])
    out["buckled_class"] = down[k_snap]["shape_class"] + (
        f"{down[k_snap]['ridges']}" if down[k_snap]["ridges"] else "")
    return out


def run_one(nu):
    mesh = paper_spacing_mesh(nu)
    n_beads = mesh.n_beads
    t0 = time.perf_counter()
    cb_coarse = scaled_axis(CB_COARSE, n_beads)
    coarse = phase_diagrams(CS, cb_coarse, ("down",), mesh=mesh, max_iterations=MAX_ITERATIONS,
                            tol=TOL, keep_positions=True, out_dir=CACHE)["down"]
    top = [cs for i, cs in enumerate(CS) if coarse["shape_class"][i, -1] in ("c", "d")]
    extra = None
    cb_extra = scaled_axis(CB_EXTRA, n_beads)
    if top:
        extra = phase_diagrams(top, cb_extra, ("down",), mesh=mesh,
                               max_iterations=MAX_ITERATIONS, tol=TOL, keep_positions=True,
                               out_dir=CACHE)["down"]
    rows, transitions = [], []
    for i, cs in enumerate(CS):
        axis = np.asarray(cb_coarse)
        data = {k: coarse[k][i] for k in ("converged", "shape_class", "H_over_R")}
        pos = coarse.positions[i]
        if cs in top:
            k = top.index(cs)
            axis = np.concatenate([axis, cb_extra])
            data = {f: np.concatenate([data[f], extra[f][k]]) for f in data}
            pos = np.concatenate([pos, extra.positions[k]])
        buckled = data["converged"] & np.isin(data["shape_class"], ["c", "d"])
        row = dict(C_s=cs, buckles=bool(buckled.any()), snap_coarse=None,
                   H_coarse_min_cb=float(data["H_over_R"][0]),
                   coarse_converged=int(data["converged"].sum()),
                   coarse_points=int(data["converged"].size))
        t = dict(discontinuous=False, cb_star=None, jumps=None, coexistence=None)
        if buckled.any():
            f = fine_row(mesh, nu, cs, axis, data, pos)
            t = f.pop("transition")
            row.update(f)
        row.update(discontinuous=t["discontinuous"], coexistence=t["coexistence"],
                   cb_star=t["cb_star"], reason=t.get("reason"),
                   jump_H=None if t["jumps"] is None else t["jumps"]["H_over_R"])
        rows.append(row)
        transitions.append(t)
        print(f"  C_s={cs:g}: snap {row.get('snap')} end {row.get('end')} "
              f"C_b* {row['cb_star']} disc {row['discontinuous']} {row.get('note') or ''}",
              flush=True)
    crit = critical_point(np.asarray(CS), transitions)
    return dict(nu=nu, N=n_beads, R=float(mesh.radius), L0=mesh.mean_spring_length,
                cb_coarse=list(cb_coarse), rows=rows, critical=crit,
                seconds=time.perf_counter() - t0)


def _f(v, digits=3):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.{digits}g}" if isinstance(v, float) else str(v)


def _strip(points, side):
    """One letter per fine point (class; lower case = converged, '?' = not)."""
    return "".join(p[side]["shape_class"] if p[side]["converged"] else "?" for p in points)


def report(results):
    lines = ["# Size effect: the buckling transition against N (issue 7)", "",
             "Command: `python benchmarks/size_effect.py` (protocol in its docstring). "
             "Mean spring length fixed at the paper's L0 = 0.1001 sigma, so R grows with N; "
             f"C_s rows {', '.join(f'{c:g}' for c in CS)}; coarse down branch on C_b = "
             f"({', '.join(f'{c:g}' for c in CB_COARSE)}) x N/{N_REF}; fine down, up and disc "
             f"continuations in steps of at most {FINE_REL:.0%} of C_b from the snap to the end "
             f"of the buckled branch; float64 L-BFGS, tol {TOL:g}, at most {MAX_ITERATIONS} "
             "iterations per point.", "",
             "| N | R/sigma | buckles (rows) | discontinuous rows (C_s) | C_s,c bracket | "
             "C_s,c fit | C_b,c fit | coarse converged | wall s (this run; cached points load at once) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        c = r["critical"]
        buck = [f"{x['C_s']:g}" for x in r["rows"] if x["buckles"]]
        disc = [f"{x['C_s']:g}" for x in r["rows"] if x["discontinuous"]]
        if c["bracket"] is None:
            br = "none discontinuous" if buck else "-"
        else:
            br = f"({_f(c['bracket'][0])}, {_f(c['bracket'][1])})"
        fit = "-" if not np.isfinite(c["C_s"]) else f"{c['C_s']:.0f} ± {_f(c['C_s_std'], 2)}"
        cbf = "-" if not np.isfinite(c["C_b"]) else f"{c['C_b']:.2f} ± {_f(c['C_b_std'], 2)}"
        conv = (sum(x["coarse_converged"] for x in r["rows"]),
                sum(x["coarse_points"] for x in r["rows"]))
        lines.append(f"| {r['N']} | {r['R']:.3f} | {', '.join(buck) or 'none'} | "
                     f"{', '.join(disc) or 'none'} | {br} | {fit} | {cbf} | "
                     f"{conv[0]}/{conv[1]} | {r['seconds']:.0f} |")
    lines += ["", "\"buckles\": C_s rows with a converged buckled state (class c or d) on the "
              "coarse down branch. Bracket: (largest continuous row below the first "
              "discontinuous one, first discontinuous row); a row is discontinuous when, at "
              "some C_b, the disc branch (class a/b) and the up branch (class c/d) are both "
              "converged with H/R differing by more than 1e-3. Fit: "
              "`transition.critical_point` (mean-field jump(H/R)^2 linear in C_s over the "
              "three smallest located rows).", "",
              "Per row: coarse snap / refined snap C_b_snap (down branch, disc -> buckled) / "
              "end of the buckled (up) branch C_b_end / C_b* (E_tot crossing) / jump of H/R "
              "at C_b*; the class the disc snaps into (c ring, dk polygon with k ridges); "
              "fine step; \"scaled\" = C_b_snap x 812/N:", "",
              "| N | C_s | coarse snap | C_b_snap | C_b_end | coexistence | C_b* | jump H/R | "
              "snaps into | step | C_b_snap x 812/N | fine points: down / up (one letter per "
              "C_b from C_b_snap up; ? = not converged) | note |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        for x in r["rows"]:
            pts = x.get("points") or []
            co = x.get("coexistence")
            strip = f"{_strip(pts, 'down')} / {_strip(pts, 'up')}" if pts else "-"
            scaled = None if x.get("snap") is None else x["snap"] * N_REF / r["N"]
            lines.append(
                f"| {r['N']} | {x['C_s']:g} | {_f(x.get('snap_coarse'))} | {_f(x.get('snap'), 4)} | "
                f"{_f(x.get('end'), 4)} | "
                f"{'-' if co is None else f'[{co[0]:.4g}, {co[1]:.4g}]'} | "
                f"{_f(x['cb_star'], 4)} | {_f(x['jump_H'])} | {x.get('buckled_class') or '-'} | "
                f"{_f(x.get('delta'))} | {_f(scaled)} | {strip} | {x.get('note') or ''} |")
    lines += ["", f"H/R of the coarse down branch at its smallest C_b (0.5 x N/{N_REF}):", "",
              "| N | smallest C_b | " + " | ".join(f"C_s={c:g}" for c in CS) + " |",
              "|---|---|" + "---|" * len(CS)]
    for r in results:
        lines.append(f"| {r['N']} | {r['cb_coarse'][0]:g} | " + " | ".join(
            f"{x['H_coarse_min_cb']:.3f}" for x in r["rows"]) + " |")
    lines += ["", "![size effect](size_effect.png)"]
    _report.write_markdown("size_effect.md", lines)


def plot(results):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for r in results:
        s = N_REF / r["N"]
        snap = [(x["C_s"], x["snap"]) for x in r["rows"] if x.get("snap") is not None]
        if not snap:
            continue
        line, = axes[0].plot(*zip(*snap), "o-", label=f"N={r['N']} (R={r['R']:.2f})")
        col = line.get_color()
        end = [(x["C_s"], x["end"]) for x in r["rows"] if x.get("end") is not None]
        if end:
            axes[0].plot(*zip(*end), "v--", color=col, ms=5)
        star = [(x["C_s"], x["cb_star"]) for x in r["rows"] if x["cb_star"] is not None]
        if star:
            axes[0].plot(*zip(*star), "*", ms=12, color=col, mec="k")
        axes[1].plot([c for c, _ in snap], [v * s for _, v in snap], "o-", color=col,
                     label=f"N={r['N']}")
        for cs, v in star:
            axes[1].plot(cs, v * s, "*", ms=12, color=col, mec="k")
    axes[0].set(xscale="log", yscale="log", xlabel="C_s / eps", ylabel="C_b / eps",
                title="snap of the disc (o), end of buckled branch (v), C_b* (*)")
    axes[1].set(xscale="log", yscale="log", xlabel="C_s / eps",
                ylabel=f"C_b x {N_REF}/N", title="the same scaled by N: snap (o), C_b* (*)")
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
            results = [r for r in json.load(f) if r["nu"] not in nus and "cb_coarse" in r]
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
