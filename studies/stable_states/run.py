"""Near the critical point, where do verified minima coexist and cross, and
where is their critical point? (Continuations in C_b that verify every state
is a minimum.)

    python studies/stable_states/run.py [--cs 100 125 150] [--step 0.05]
    # writes report.md, stable_states.json, stable_states.png and critical_point.png
    python studies/stable_states/run.py --cs 100 112.5 125 150 --step 0.05   # the committed report

Run time: the continuations' wall times in report.md add up to about 87
minutes (622-1907 s per C_s, 2 shared cores); ``--only none`` rewrites the
report from the cache.

Why: the sweeps' continuations keep the symmetry of their start and converge
to symmetric saddles past the symmetric branches' bifurcations
(studies/saddle_check/report.md, studies/transition_check/report.md), so at small C_s their coexistence and C_b* compare saddles. Here
each continuation step is ``stability.relax_to_minimum`` from the previous
state: relax (L-BFGS with the Laplacian preconditioner, tol 1e-8), then the
two lowest Hessian eigenvalues (Lanczos, 1000 steps); a saddle is pushed off
along its negative mode, both ways, and the lower minimum kept.

Protocol, per C_s, on the paper's mesh (N = 812, float64), from the cached
traces of ``studies/spinodal_lines/run.py`` (run it first for that C_s):

* **down**: from the disc trace's point nearest C_b = max(disc limit, ring
  limit) + margin (``--margin``, default 1), a minimum (where the trace has
  no point within two steps of it, from the default perturbed sphere relaxed
  there), down in steps of ``--step`` to min(...) - 0.3;
* **up**: from the ring trace's point nearest min(...) - 0.2, up to
  max(...) + margin (the ring's limit: where its symmetric trace changes
  index, or where it joins the disc).

At every C_b on both, the two states are compared by a distance blind to
bead labels and to rigid motions (``common.distance``: sorted heights and sorted
distances from the axis): the same minimum where it is below 1e-3 sigma. Where they differ, two minima coexist; where
the energies of the two cross, is the transition between minima (linear
interpolation of E_down - E_up). Each point is appended to a cache in
studies/.cache/branches/ (git-ignored) as soon as it is done, so a killed run
loses one point.
"""

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np
from common import BRANCHES as DATA  # noqa: E402
from common import MINIMA_SOLVE as SOLVE  # noqa: E402
from common import PAPER_MESH as MESH  # noqa: E402
from common import cb_grid, distance, junction, limit, load_study, newest  # noqa: E402

import adhesive_shell as a
from adhesive_shell.stability import relax_to_minimum

SAME = 1e-3  # sigma (``common.distance``): the same minimum
HERE = os.path.dirname(os.path.abspath(__file__))


def _trace(cs, kind):
    path = os.path.join(DATA, f"spin_{kind}_cs{cs:g}.npz")
    if not os.path.exists(path):
        raise SystemExit(f"no cached {kind} trace at C_s = {cs:g}: run "
                         f"python studies/spinodal_lines/run.py --cs {cs:g} first")
    return dict(np.load(path))


def limits(cs):
    """(disc trace, ring trace, the disc's limit C_b, the ring's): where the
    ring trace ran into the disc's bifurcation, that junction is its limit."""
    disc, ring = _trace(cs, "disc"), _trace(cs, "ring")
    dl, rl = limit(disc)[0], limit(ring)[0]
    joined = junction(ring, disc)
    if dl is None or (rl is None and joined is None):
        raise SystemExit(f"C_s = {cs:g}: a trace has no stability limit")
    return disc, ring, dl["value"], (rl["value"] if joined is None else joined)


def continuation(cs, kind, step, margin=1.0):
    """The cached or computed minima continuation 'down' or 'up' at C_s; a
    cached 'up' is extended to a larger ``margin``."""
    disc, ring, dl, rl = limits(cs)
    lo, hi = min(dl, rl), max(dl, rl)
    src, (a0, a1) = ((disc, (hi + margin, lo - 0.3)) if kind == "down"
                     else (ring, (lo - 0.2, hi + margin)))
    i = int(np.argmin(np.abs(np.asarray(src["values"]) - a0)))
    x = np.asarray(src["positions"][i])
    first = float(np.round(src["values"][i] / step) * step)
    if kind == "down" and abs(float(src["values"][i]) - a0) > 2 * step:
        # The disc trace starts below max + margin (C_s = 150's is the
        # S-curve's, from C_b = 6): start from the default perturbed sphere
        # there instead, which is a disc above the coexistence interval.
        first, x = float(np.round(a0 / step) * step), None
    grid = cb_grid(first, a1, step)
    path = os.path.join(DATA, f"stable_{kind}_cs{cs:g}_step{step:g}_from{first:g}.npz")
    out = dict(np.load(path)) if os.path.exists(path) else {
        "C_b": np.zeros(0), "positions": np.zeros((0, MESH.n_beads, 3)), "E_tot": np.zeros(0),
        "H_over_R": np.zeros(0), "eigenvalues": np.zeros((0, 2)), "pushes": np.zeros(0, int),
        "minimum": np.zeros(0, bool), "wall": np.zeros(0),
        "start": np.array([first if x is None else float(src["values"][i])])}
    if len(out["C_b"]):
        x = out["positions"][-1]
    for cb in grid[len(out["C_b"]):]:
        t0 = time.perf_counter()
        m = relax_to_minimum(a.Params.create(cs, float(cb)), MESH, x0=x, **SOLVE)
        r = m.relaxation
        x = np.asarray(r.positions)
        row = dict(C_b=float(cb), positions=x, E_tot=float(r.E_tot),
                   H_over_R=float(a.observables.indentation(x, MESH.radius, MESH.rest_height)),
                   eigenvalues=m.eigenvalues[:2], pushes=m.pushes, minimum=m.minimum,
                   wall=time.perf_counter() - t0)
        out = {k: (np.concatenate([out[k], np.asarray(row[k])[None]]) if k in row else out[k])
               for k in out}
        tmp = path.replace(".npz", ".tmp.npz")
        np.savez(tmp, **out)
        os.replace(tmp, path)
        print(f"  {kind} C_s={cs:g} C_b={cb:.3f} E={row['E_tot']:.5f} H/R={row['H_over_R']:.4f} "
              f"lowest={m.eigenvalues[0]:.3g} pushes={m.pushes} {row['wall']:.0f} s "
              f"({m.message})", flush=True)
        if not m.minimum:
            print(f"  {kind} C_s={cs:g}: stopped, C_b={cb:.3f} is not a verified minimum",
                  flush=True)
            break
    return out, (dl, rl)


def compare(down, up):
    """Per common C_b: (C_b, E_down - E_up, RMS distance)."""
    rows = []
    for j, cb in enumerate(up["C_b"]):
        i = np.flatnonzero(np.abs(down["C_b"] - cb) < 1e-9)
        if i.size and down["minimum"][i[0]] and up["minimum"][j]:
            i = int(i[0])
            rows.append((float(cb), float(down["E_tot"][i] - up["E_tot"][j]),
                         distance(up["positions"][j], down["positions"][i])))
    return sorted(rows)


def summary(rows):
    """(coexistence [first, last] C_b with two distinct minima, or None;
    C_b where E_down - E_up changes sign among them, or None)."""
    two = [(cb, dE) for cb, dE, d in rows if d > SAME]
    if not two:
        return None, None
    star = None
    for (c0, e0), (c1, e1) in zip(two, two[1:]):
        if e0 * e1 < 0:
            star = c0 + (c1 - c0) * e0 / (e0 - e1)
    return (two[0][0], two[-1][0]), star


def _h_at(down, up, star):
    """H/R of (down, up) at C_b = star, linear between grid points; None
    without a star."""
    if star is None:
        return None
    return tuple(float(np.interp(star, *(np.asarray(d[k])[np.argsort(d["C_b"])]
                                          for k in ("C_b", "H_over_R")))) for d in (down, up))


def critical(found):
    """``transition.critical_point`` (the study's mean-field fit: the H/R jump
    squared linear in C_s over the three smallest C_s with a located
    transition) on the transitions between verified minima."""
    from adhesive_shell.transition import critical_point
    rows = []
    for d in found:
        h = d["H_over_R_at_star"]
        rows.append(dict(discontinuous=d["coexistence"] is not None, cb_star=d["cb_star"],
                         jumps=None if h is None else {"H_over_R": h[1] - h[0]},
                         H_at_transition=None if h is None else 0.5 * (h[0] + h[1])))
    return critical_point([d["C_s"] for d in found], rows)


def _plane(found, c):
    """critical_point.png: Figure 5's (C_b, C_s) plane (``paper.draw_plane``:
    the sweeps' coexistence and C_b*, the traced stability limits of
    spinodal_lines.json, with these continuations' intervals of two distinct
    minima and their C_b*) zoomed on the rows of ``found``, with the critical
    point of the minima. False where the committed study or the traces are
    missing."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from adhesive_shell.paper import draw_plane

    spin_path = os.path.join(common.STUDIES, "spinodal_lines", "spinodal_lines.json")
    study = load_study()
    if study is None or not os.path.exists(spin_path):
        return False
    with open(spin_path) as f:
        spin = json.load(f)
    now = {d["C_s"]: d for d in found}   # this run's minima, not the file's copy
    for d in spin:
        if d["C_s"] in now:
            d["minima"], d["minima_cb_star"] = now[d["C_s"]]["coexistence"], now[d["C_s"]]["cb_star"]
    top = max(now) + 30
    shown = [d for d in spin if d["C_s"] <= top]
    fig, ax = plt.subplots(figsize=(6, 4.5))
    draw_plane(ax, study, shown)
    if c["reason"] is None:
        ax.errorbar([c["C_b"]], [c["C_s"]], xerr=[c["C_b_std"]], yerr=[c["C_s_std"]],
                    fmt="s", color="C0", ms=5, capsize=3,
                    label="critical point of the minima (fit)")
    xs = [v for d in shown for k in ("disc", "ring", "junction", "other_buckled")
          if (v := d.get(k)) is not None]
    xs += [v for d in shown if d.get("minima") for v in d["minima"]]
    xs += [v for t, cs in zip(study["transitions"], study["C_s"])
           if cs <= top and t["coexistence"] for v in t["coexistence"]]
    ax.set_xlim(min(xs) - 0.2, max(xs) + 0.2)
    ax.set_ylim(min(d["C_s"] for d in shown) - 10, top)
    ax.set_title("Near the critical point (grey/black: committed sweeps; blue: verified minima)",
                 fontsize=8)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(os.path.join(HERE, "critical_point.png"), dpi=120)
    plt.close(fig)
    return True


def report(results, step):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = ["# Minima near the critical point: continuations that verify every state",
             "", "Question: near the critical point, where do verified minima coexist and "
             "cross, and where is their critical point?",
             "", f"Command: `python studies/stable_states/run.py --cs "
             f"{' '.join(f'{c:g}' for c in sorted(results))} --step {step:g}` (protocol in its "
             "docstring). N = 812, float64; every state `relax_to_minimum` "
             f"(tol {SOLVE['tol']:g}, lowest two Hessian eigenvalues by Lanczos, a saddle "
             f"pushed off along its negative mode); 'same' = within {SAME:g} sigma by a distance "
             "blind to bead labels and rigid motions (sorted heights and distances from the "
             "axis).", "",
             "| C_s | symmetric disc ends (C_b) | symmetric ring ends (C_b) | C_b with two distinct "
             "minima | E_down = E_up at C_b | H/R there (down, up) | saddles pushed off "
             "(down, up) | not verified | wall s |", "|---|---|---|---|---|---|---|---|---|"]
    fig, axes = plt.subplots(2, len(results), figsize=(4.2 * len(results), 6), squeeze=False)
    found, per_cb = [], {}
    for col, cs in enumerate(sorted(results)):
        (down, up), (dl, rl) = results[cs]
        rows = per_cb[cs] = compare(down, up)
        co, star = summary(rows)
        h = _h_at(down, up, star)
        found.append(dict(C_s=cs, coexistence=None if co is None else list(co), cb_star=star,
                          H_over_R_at_star=h, step=step))
        bad = int(np.sum(~down["minimum"]) + np.sum(~up["minimum"]))
        lines.append(
            f"| {cs:g} | {dl:.4f} | {rl:.4f} | "
            + ("none (the two continuations are one minimum at every common C_b)" if co is None
               else f"{co[0]:.3f} ... {co[1]:.3f}")
            + f" | {'-' if star is None else f'{star:.3f}'} | "
            f"{'-' if h is None else f'{h[0]:.4f}, {h[1]:.4f}'} | "
            f"{int(np.sum(down['pushes'] > 0))}, "
            f"{int(np.sum(up['pushes'] > 0))} | {bad} | "
            f"{float(np.sum(down['wall']) + np.sum(up['wall'])):.0f} |")
        ax, bx = axes[0, col], axes[1, col]
        for d, name, c in ((down, "down (from the disc)", "C3"), (up, "up (from the ring)", "C0")):
            ok = d["minimum"]
            ax.plot(d["C_b"][ok], d["H_over_R"][ok], ".-", color=c, label=name)
            pushed = ok & (d["pushes"] > 0)
            ax.plot(d["C_b"][pushed], d["H_over_R"][pushed], "o", mfc="none", color=c)
        for v, ls, name in ((dl, ":", "symmetric disc ends"), (rl, "--", "symmetric ring ends")):
            ax.axvline(v, color="0.5", ls=ls, lw=1, label=name)
            bx.axvline(v, color="0.5", ls=ls, lw=1)
        ax.set_title(f"$C_s$ = {cs:g} (open: pushed off a saddle)", fontsize=9)
        ax.set_ylabel("H/R")
        if rows:
            cb, dE, dist = map(np.asarray, zip(*rows))
            two = dist > SAME
            bx.plot(cb, dE, "k.-", lw=0.8)
            bx.plot(cb[two], dE[two], "ko", label="two distinct minima")
            bx.axhline(0, color="0.7", lw=0.8)
        bx.set_xlabel("$C_b/\\epsilon$")
        bx.set_ylabel("$E_{down} - E_{up}$ ($\\epsilon$)")
        if col == 0:
            ax.legend(fontsize=6)
            bx.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(os.path.join(HERE, "stable_states.png"), dpi=110)
    plt.close(fig)
    c = critical(found)
    lines += ["", f"C_b grid step {step:g}: a limit lies within one step outside the interval "
              "of two distinct minima.", ""]
    if c["reason"] is None:
        lines += [f"Critical point of the minima (`transition.critical_point`, the study's fit: "
                  f"H/R jump squared linear in C_s, rows {', '.join(f'{r:g}' for r in c['rows'])}): "
                  f"C_s = {c['C_s']:.1f} +- {c['C_s_std']:.1f}, C_b = {c['C_b']:.3f} +- "
                  f"{c['C_b_std']:.3f}, H/R = {c['H_over_R']:.4f} +- {c['H_over_R_std']:.4f}"
                  + ("" if c["bracket"] is None else
                     f"; bracketed by the rows: continuous at {c['bracket'][0]}, discontinuous "
                     f"at {c['bracket'][1]:g}") + ".", ""]
    else:
        lines += [f"Critical point of the minima: not estimated ({c['reason']}).", ""]
    lines += [
              "Per C_b (both states minima): E_down - E_up (eps), distance (sigma):", ""]
    for cs in sorted(results):
        lines.append(f"* C_s = {cs:g}: " + "; ".join(f"{cb:.2f}: {dE:+.4f}, {d:.3g}"
                                                     for cb, dE, d in per_cb[cs]))
    lines += ["", "![minima near the critical point](stable_states.png)", ""]
    if _plane(found, c):
        lines += ["The (C_b, C_s) plane near the critical point: the sweeps' coexistence and "
                  "C_b* (committed study), the traced branches' stability limits "
                  "(spinodal_lines.json), the intervals with two distinct verified minima, "
                  "their transition and the fitted critical point:", "",
                  "![critical point of the minima](critical_point.png)", ""]
    common.write_markdown(os.path.join(HERE, "report.md"), lines)
    # Read by studies/spinodal_lines/run.py, which draws these into the (C_b, C_s) plane.
    with open(os.path.join(HERE, "stable_states.json"), "w") as f:
        clean = {k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                 for k, v in c.items()}  # strict JSON has no NaN
        json.dump(dict(rows=found, critical=clean), f, indent=1, default=float)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cs", type=float, nargs="+", default=[100.0, 125.0, 150.0])
    ap.add_argument("--step", type=float, default=0.05)
    ap.add_argument("--margin", type=float, default=1.0,
                    help="how far past the outer limits the continuations go (a cached one is "
                         "extended)")
    ap.add_argument("--only", choices=("down", "up", "none"), default=None,
                    help="compute only this continuation; 'none': rewrite the report from the cache")
    args = ap.parse_args()
    if not args.step > 0 or not args.margin > 0:
        raise SystemExit(f"--step and --margin must be > 0, got {args.step}, {args.margin}")
    results = {}
    for cs in args.cs:
        got = {}
        for kind in ("down", "up"):
            if args.only in (None, kind):
                got[kind], _ = continuation(cs, kind, args.step, args.margin)
            elif (cached := newest(kind, cs, args.step)) is not None:
                got[kind] = cached
        if len(got) == 2:
            results[cs] = ((got["down"], got["up"]), limits(cs)[2:])
    if results:
        report(results, args.step)


if __name__ == "__main__":
    main()
