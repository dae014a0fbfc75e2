"""Where in the (C_b, C_s) plane do the disc and the ring stop being minima
(the spinodal lines), row by row?

    python studies/spinodal_lines/run.py [--cs 100 200 ...]
    # writes report.md, spinodal_lines.json, spinodal_lines.png and figure5_spinodals.png

Run time: the traces' wall times in report.md add up to about 2.7 hours
(21-1787 s each, 2 shared cores); ``--only none`` rewrites the report from the
cache in seconds.

For each C_s row of the committed study (docs/results/summary.json gives its sweeps'
coexistence interval [lo, hi] and C_b*), on the paper's mesh (N = 812,
float64):

* **disc limit**: relax the seeded start at C_b = hi + 0.5 (a disc: the down
  sweep is still unbuckled there) and follow the branch downwards in C_b by
  pseudo-arclength continuation (``arclength.follow``) with the 4 Hessian
  eigenvalues closest to zero at every point, until the index first changes
  (``stop_at_instability``). ``arclength.stability_changes`` says whether
  that is a fold (the disc stops existing: a saddle-node) or a bifurcation
  (an eigenvalue through zero without a turn in C_b: the disc goes on as a
  saddle, a symmetry-breaking instability), and where.
* **ring limit**: the "up" sweep (``sweep.phase_diagrams``, both of its
  starts) on C_b = lo - 1 ... lo - 0.25, step 0.25, gives the buckled state
  just below the coexistence interval; it is followed upwards the same way
  until its index changes. A start that is not a minimum (index > 0) is
  reported as such and not followed.

Between the two limits both shapes are minima: that interval, not the sweeps'
(which overstate it where they converge to saddles, and understate it where a
continuation step leaves a basin early), is the coexistence region, and the
rows where it closes bound the critical point. Every trace is cached in
studies/.cache/branches/ (git-ignored) as soon as it is done, and the report
is rewritten after every trace, so a killed run loses only the trace in
flight. The disc traces of C_s = 150 and 300 are the cached S-curves of
``studies/s_curve/run.py`` (their first index change); C_s = 500's is re-traced here with a
lower bound.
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
from common import PAPER_MESH as MESH  # noqa: E402
from common import junction, limit, load_study  # noqa: E402

import adhesive_shell as a
from adhesive_shell.arclength import follow
from adhesive_shell.stability import lowest_modes
from adhesive_shell.sweep import phase_diagrams

#: In the order traced: the most informative rows first (C_s = 75, next to the
#: critical point, creeps: its disc branch bends slowly, ~0.002 in C_b per point).
DEFAULT_CS = (150.0, 300.0, 100.0, 200.0, 500.0, 260.0, 380.0, 700.0, 75.0)
#: Ring traces cost ~10 s per point and need 40-60 points: fewer rows, dense near the critical point.
RING_CS = (150.0, 300.0, 200.0, 100.0, 500.0, 75.0)
SETTINGS = dict(ds=0.1, ds_max=0.3, max_newton=30, stop_at_instability=True)
BOUNDS = (1.0, 10.0)
HERE = os.path.dirname(os.path.abspath(__file__))


def _rows():
    with open(os.path.join(common.DOCS_RESULTS, "summary.json")) as f:
        return {float(r["C_s"]): r for r in json.load(f)["rows"]}


#: The study's C_b grid step: an interpolated interval is widened to it.
GRID_STEP = 0.25


def interpolated_row(cs, rows):
    """A row for a C_s between two rows of the study that both have a
    coexistence interval: its ends interpolated linearly in C_s and rounded
    outwards to the study's C_b grid (the starts of the traces only need to be
    on the right side of the limits: the disc above, the ring below), with no
    C_b*. Decision: this, rather than a new pair of sweeps, because the traces
    find the limits themselves; the row is marked ``interpolated`` and the
    report says so. None if ``cs`` is not inside two such rows."""
    known = sorted(c for c, r in rows.items()
                   if r["coexistence"] is not None and not r.get("interpolated"))
    below = [c for c in known if c < cs]
    above = [c for c in known if c > cs]
    if not below or not above:
        return None
    c0, c1 = below[-1], above[0]
    t = (cs - c0) / (c1 - c0)
    lo, hi = ((1 - t) * rows[c0]["coexistence"][k] + t * rows[c1]["coexistence"][k]
              for k in (0, 1))
    return {"C_s": cs, "coexistence": [float(np.floor(lo / GRID_STEP) * GRID_STEP),
                                       float(np.ceil(hi / GRID_STEP) * GRID_STEP)],
            "cb_star": None, "interpolated": (c0, c1)}


def _add_interpolated(rows, cs_values):
    """Adds to ``rows`` an :func:`interpolated_row` for each C_s of
    ``cs_values`` that is not a row and lies between two."""
    for cs in cs_values:
        if cs not in rows:
            row = interpolated_row(cs, rows)
            if row is not None:
                rows[cs] = row


FIELDS = ("values", "positions", "E_tot", "H_over_R", "Delta", "dlam_ds", "index",
          "eigenvalues", "max_grad")
#: A trace is run in segments of this many points, each cached, so a killed run
#: loses at most one segment; it ends at the first index change, at a bound,
#: or after MAX_POINTS points (then the table says "none in [...]").
SEGMENT = 15
MAX_POINTS = 90


def _progress(cs, kind, t0):
    return lambda i, v: print(f"  {kind} C_s={cs:g} point {i} C_b={v:.4f} "
                              f"{time.perf_counter() - t0:.0f} s", flush=True)


def _segmented(path, cs, kind, start, x0, direction, meta):
    """follow() in cached segments from (start, x0); returns the joined trace."""
    part = path.replace(".npz", ".part.npz")
    t0 = time.perf_counter()
    if os.path.exists(part):
        out = dict(np.load(part))
    else:
        out = None
    while True:
        if out is not None:
            last = str(out["message"])
            if ("index changed" in last or "left the bounds" in last or "Newton failed" in last
                    or len(out["values"]) >= MAX_POINTS):
                break
            p = a.Params.create(cs, float(out["values"][-1]))
            x, d = out["positions"][-1], int(np.sign(out["dlam_ds"][-1]))
        else:
            p, x, d = start, x0, direction
        b = follow(p, MESH, x, direction=d, bounds=BOUNDS, n_steps=SEGMENT + 1,
                   progress=_progress(cs, kind, t0), **SETTINGS)
        piece = {f: getattr(b, f) for f in FIELDS}
        if out is None:
            out = dict(piece, wall=0.0, **meta)
        else:
            # The first point of a segment is the last of the one before; a
            # segment's index change is relative to its own start, which is
            # the trace's index so far (it has not changed yet).
            out.update({f: np.concatenate([out[f], piece[f][1:]]) for f in FIELDS})
        out["message"] = b.message
        out["wall"] = float(out["wall"]) + time.perf_counter() - t0
        t0 = time.perf_counter()
        np.savez(part, **out)
    np.savez(path, **out)
    os.remove(part)
    return dict(np.load(path))


def _finished(path):
    """A cached trace that is final: it ended at an index change or a bound,
    or it has MAX_POINTS points. One cut short at a smaller MAX_POINTS is
    moved back to its .part file, so that _segmented goes on from its end
    (``--max-points``)."""
    if not os.path.exists(path):
        return False
    d = dict(np.load(path))
    last = str(d["message"])
    if ("index changed" in last or "left the bounds" in last or "Newton failed" in last
            or "s_curve.py" in last or len(d["values"]) >= MAX_POINTS):
        return True
    np.savez(path.replace(".npz", ".part.npz"), **d)
    os.remove(path)
    return False


def disc_trace(cs, row):
    path = os.path.join(DATA, f"spin_disc_cs{cs:g}.npz")
    if _finished(path):
        return dict(np.load(path)), True
    if os.path.exists(path.replace(".npz", ".part.npz")):
        return _segmented(path, cs, "disc", None, None, -1, {}), False
    cached = os.path.join(DATA, f"branch_cs{cs:g}.npz")
    if os.path.exists(cached):
        d = dict(np.load(cached))
        idx = d["index"]
        change = [i for i in range(len(idx) - 1) if idx[i] != idx[i + 1]]
        if change:  # the S-curve already has the disc's first index change
            cut = change[0] + 2
            out = {f: d[f][:cut] for f in FIELDS}
            out.update(start_C_b=d["values"][0], wall=float(d["wall"]) * cut / len(idx),
                       message="s_curve.py branch, cut after its first index change",
                       source=f"s_curve.py {os.path.basename(cached)}")
            np.savez(path, **out)
            return out, False
        # No change inside the S-curve's bounds: go on from its last point.
        start = a.Params.create(cs, float(d["values"][-1]))
        x0, direction = d["positions"][-1], int(np.sign(d["dlam_ds"][-1]))
    else:
        cb0 = row["coexistence"][1] + 0.5
        r = a.relax(a.Params.create(cs, cb0), MESH, tol=1e-9, max_iterations=50000)
        if not bool(r.converged):
            raise RuntimeError(f"disc start at C_s={cs:g}, C_b={cb0:g} did not converge: "
                               f"{r.message}")
        start, x0, direction = r.params, r.positions, -1
    return _segmented(path, cs, "disc", start, x0, direction,
                      dict(start_C_b=float(start.C_b), source="this script")), False


def ring_trace(cs, row):
    """The up sweep's buckled state just below the coexistence interval; where
    it is a saddle (the sweeps converge to symmetric saddles), it is pushed
    along its most negative Hessian mode both ways and relaxed, and the lower
    of the two minima is followed."""
    path = os.path.join(DATA, f"spin_ring_cs{cs:g}.npz")
    if _finished(path):
        return dict(np.load(path)), True
    part = path.replace(".npz", ".part.npz")
    lo = row["coexistence"][0]
    cb0 = round(lo - 0.25, 6)
    start = a.Params.create(cs, cb0)
    meta = dict(start_C_b=cb0, source="this script")
    x0 = None
    if not os.path.exists(part):
        t0 = time.perf_counter()
        cb = np.round(np.arange(lo - 1.0, lo - 0.24, 0.25), 6)
        cb = cb[cb > 0.5]
        up = phase_diagrams([cs], cb, ("up",), mesh=MESH, keep_positions=True,
                            max_iterations=50000)["up"]
        if not bool(np.asarray(up["converged"][0])[-1]):
            raise RuntimeError(f"up sweep at C_s={cs:g} did not converge at C_b={cb[-1]:g}")
        x0 = np.asarray(up.positions[0, -1])
        modes = lowest_modes(start, MESH, x0, k=4)
        w = np.asarray(modes.eigenvalues)
        meta.update(start_class=str(up["shape_class"][0, -1]), sweep_lowest=float(w[0]))
        if w[0] < 0:
            v = np.asarray(modes.eigenvectors[0])
            v = v / np.linalg.norm(v)
            tries = [a.relax(start, MESH, x0=x0 + s * 0.5 * v, tol=1e-9, max_iterations=50000)
                     for s in (1.0, -1.0)]
            tries = [r for r in tries if bool(r.converged)]
            if not tries:
                raise RuntimeError(f"C_s={cs:g}: neither push off the saddle converged")
            best = min(tries, key=lambda r: float(r.E_tot))
            meta.update(pushed_E_drop=float(up["E_tot"][0, -1]) - float(best.E_tot))
            x0 = np.asarray(best.positions)
        meta["prep_wall"] = time.perf_counter() - t0
    return _segmented(path, cs, "ring", start, x0, 1, meta), False


def report(results, rows):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = ["# Spinodal lines: where the disc and the ring stop being minima", "",
             "Question: where in the (C_b, C_s) plane do the disc and the ring stop being "
             "minima (the spinodal lines)?", "",
             "Command: `python studies/spinodal_lines/run.py` (protocol in its docstring). "
             "N = 812, float64; pseudo-arclength continuation (`arclength.follow`, every point "
             "an equilibrium to max|grad E| <= 1e-8) with the 4 Hessian eigenvalues closest to "
             "zero; stopped at the first change of the index; "
             "`arclength.stability_changes` classifies it. Sweeps: the committed study "
             "(`docs/results/summary.json`, grid step 0.25).", "",
             "| C_s | disc limit C_b | kind | H/R there | ring start C_b (index) | ring limit C_b "
             "| kind | H/R there | both traced branches minima on | sweeps' coexistence | sweeps' C_b* "
             "| wall s (disc, ring) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    pts, junctions = [], {}
    for cs in sorted(results):
        r, row = results[cs], rows[cs]
        cells, walls = [f"{cs:g}"], []
        lim = {}
        for kind in ("disc", "ring"):
            d = r.get(kind)
            if d is None:
                cells += ["-"] * (3 if kind == "disc" else 4)
                walls.append("-")
                continue
            ch, i0, b = limit(d)
            walls.append(f"{float(d['wall']):.0f}")
            if kind == "ring":
                sweep = (f"; sweep state's lowest eigenvalue {float(d['sweep_lowest']):.3f}"
                         if "sweep_lowest" in d else "")
                cells.append(f"{float(d['start_C_b']):g} ({i0}{sweep})")
            if i0 != 0:
                cells += ["start not a minimum", "-", "-"]
            elif ch is None:
                cut = " (trace cut short)" if d.get("partial") else ""
                cells += [f"none in [{b.values.min():.3f}, {b.values.max():.3f}]{cut}", "-", "-"]
            else:
                lim[kind] = ch["value"]
                cells += [f"{ch['value']:.4f}", f"{ch['kind']} {ch['index'][0]}->{ch['index'][1]}",
                          f"{ch['H_over_R']:.4f}"]
        joined = junction(r.get("ring"), r.get("disc"))
        if joined is not None:
            junctions[cs] = joined
            # The ring trace ran into the disc's bifurcation and on along the
            # disc branch: its later index change is not the ring's end.
            cells[-3] += f" (past its junction with the disc at {joined:.3f})"
            lim.pop("ring", None)
            cells.append(f"none: the ring branch joins the disc at its bifurcation, "
                         f"C_b = {joined:.3f}")
        elif "disc" in lim and "ring" in lim:
            cells.append(f"[{lim['disc']:.3f}, {lim['ring']:.3f}]" if lim["ring"] > lim["disc"]
                         else "none on the traced branches (the ring's ends below the disc's limit)")
        else:
            cells.append("-")
        co = row.get("coexistence")
        if row.get("interpolated"):
            cells.append(f"not in the study (trace starts from [{co[0]:g}, {co[1]:g}], "
                         f"interpolated between C_s = {row['interpolated'][0]:g} and "
                         f"{row['interpolated'][1]:g})")
        else:
            cells.append("-" if co is None else f"[{co[0]:g}, {co[1]:g}]")
        cells.append("-" if row.get("cb_star") is None else f"{row['cb_star']:.3f}")
        cells.append(", ".join(walls))
        lines.append("| " + " | ".join(cells) + " |")
        ring = r.get("ring")
        # The ring line joins only the limits of traces that began on the up
        # sweep's own ring (class c, a minimum as it came): a trace pushed off
        # the sweep's saddle, or started on a polygon (class d), follows another
        # buckled branch, whose end is drawn but not joined to the line.
        own = ring is not None and "pushed_E_drop" not in ring and \
            str(ring.get("start_class", "c")) == "c"
        pts.append((cs, lim.get("disc"), lim.get("ring"), own))
    lines += ["", "Ring start: the up sweep's state at the C_b given, the index of the state "
              "followed in brackets; where the sweep state is a saddle (negative lowest "
              "eigenvalue) it was pushed off along that mode and relaxed first. A start that "
              "is not a minimum, or a limit outside the traced range ('none in [...]': "
              f"stopped after {MAX_POINTS} points or at a bound), is said so rather than "
              "guessed. A trace stops at its first index change; past a symmetry-breaking "
              "bifurcation a less symmetric minimum can go on, which a trace does not follow: "
              "near the critical point, `studies/stable_states/report.md` follows the minima "
              "themselves (there, two distinct minima coexist at C_s = 125, where the traced "
              "branches' stability intervals do not overlap).", ""]
    # What the ring trace turned into: its H/R along the way, against the
    # disc's at the disc limit (a ring branch that ends disc-like has not
    # ended as a ring).
    for cs in sorted(results):
        r = results[cs].get("ring")
        if r is None or len(r["values"]) < 2:
            continue
        v, h = np.asarray(r["values"]), np.asarray(r["H_over_R"])
        text = (f"Ring trace at C_s = {cs:g}: H/R {h[0]:.4f} at C_b = {v[0]:.3f}, {h[-1]:.4f} "
                f"at its end, C_b = {v[-1]:.3f}")
        d = results[cs].get("disc")
        dl = limit(d)[0] if d is not None else None
        if dl is not None and v.min() <= dl["value"] <= v.max():
            j = int(np.argmin(np.abs(v - dl["value"])))
            hd = float(np.asarray(d["H_over_R"])[np.argmin(np.abs(np.asarray(d["values"])
                                                               - dl["value"]))])
            w = np.asarray(r["eigenvalues"])[j][:2]
            text += (f"; at the disc limit C_b = {dl['value']:.3f} the ring trace (its point at "
                     f"C_b = {v[j]:.4f}) has H/R {h[j]:.4f}, the disc {hd:.4f}, and the ring "
                     f"trace's two lowest eigenvalues there are {w[0]:.2g}, {w[1]:.2g}")
        if d is not None and dl is None:
            # No disc limit: has the disc trace run onto the ring's branch?
            from adhesive_shell.neb import align_about_z
            y, cb = np.asarray(d["positions"][-1]), float(d["values"][-1])
            near = np.flatnonzero(np.abs(v - cb) < 0.05)
            if near.size:
                dist = {i: float(np.sqrt(np.mean(np.sum(
                    (align_about_z(np.asarray(r["positions"][i]), y) - y) ** 2, axis=1))))
                    for i in near}
                i = min(dist, key=dist.get)
                wd, wr = np.asarray(d["eigenvalues"])[-1][:2], np.asarray(r["eigenvalues"])[i][:2]
                text += (f"; the disc trace's last point (C_b = {cb:.4f}, H/R "
                         f"{float(d['H_over_R'][-1]):.4f}, two lowest eigenvalues {wd[0]:.2g}, "
                         f"{wd[1]:.2g}) lies {dist[i]:.3g} sigma RMS per bead from the ring-trace "
                         f"point at C_b = {v[i]:.4f} (H/R {h[i]:.4f}, {wr[0]:.2g}, {wr[1]:.2g})"
                         + (": one branch" if dist[i] < 0.02 else ""))
        lines.append(text + ".")
    spin = [dict(C_s=cs, disc=dl, ring=rl if own else None, junction=junctions.get(cs),
                 **({} if own or rl is None else {"other_buckled": rl}))
            for cs, dl, rl, own in pts]
    # The verified minima of the stable_states study, where it has run: their
    # coexistence and transition go into Figure 5's plane too.
    minima = os.path.join(common.STUDIES, "stable_states", "stable_states.json")
    if os.path.exists(minima):
        with open(minima) as f:
            found = {float(d["C_s"]): d for d in json.load(f)["rows"]}
        for d in spin:
            if d["C_s"] in found:
                d["minima"] = found[d["C_s"]]["coexistence"]
                d["minima_cb_star"] = found[d["C_s"]]["cb_star"]
    with open(os.path.join(HERE, "spinodal_lines.json"), "w") as f:
        json.dump(spin, f, indent=1)
    study = load_study()
    if study is not None:
        from adhesive_shell.paper import FIGURE5_CS, draw_figure5, draw_plane
        # The plane alone (Figure 5's right panel, paper.draw_plane).
        fig, ax = plt.subplots(figsize=(6, 4.5))
        draw_plane(ax, study, spin)
        fig.tight_layout()
        fig.savefig(os.path.join(HERE, "spinodal_lines.png"), dpi=120)
        plt.close(fig)
        lines += ["", "![spinodal lines](spinodal_lines.png)", ""]
        fig = draw_figure5(study, FIGURE5_CS, spinodals=spin)
        fig.savefig(os.path.join(HERE, "figure5_spinodals.png"), dpi=120)
        plt.close(fig)
        lines += ["Figure 5 of the committed study (`docs/results/down.npz`, `docs/results/up.npz`, "
                  "from `adhesive-shell reproduce --out docs/results`) with these limits in the "
                  "(C_b, C_s) plane:", "", "![figure 5 with spinodals](figure5_spinodals.png)",
                  ""]
    common.write_markdown(os.path.join(HERE, "report.md"), lines)


def main():
    global MAX_POINTS
    ap = argparse.ArgumentParser()
    ap.add_argument("--cs", type=float, nargs="+", default=list(DEFAULT_CS))
    ap.add_argument("--only", choices=("disc", "ring", "none"), default=None,
                    help="trace only this kind; 'none': rewrite the report from the cache")
    ap.add_argument("--max-points", type=int, default=MAX_POINTS,
                    help=f"points per trace at most (default {MAX_POINTS}); a cached trace cut "
                         "at fewer goes on from its end")
    args = ap.parse_args()
    MAX_POINTS = args.max_points
    rows = _rows()
    _add_interpolated(rows, args.cs)
    unknown = [c for c in args.cs if c not in rows or rows[c]["coexistence"] is None]
    if unknown:
        raise SystemExit(f"no coexistence interval in docs/results/summary.json for C_s = {unknown}, "
                         "nor two rows around it to interpolate one from")
    os.makedirs(DATA, exist_ok=True)
    results = {}
    for kind, trace in (("disc", disc_trace), ("ring", ring_trace)):
        if args.only not in (None, kind) or args.only == "none":
            continue
        for cs in args.cs:
            if kind == "ring" and args.cs == list(DEFAULT_CS) and cs not in RING_CS:
                continue
            try:
                d, _ = trace(cs, rows[cs])
            except RuntimeError as err:
                print(f"{kind} C_s={cs:g}: {err}", flush=True)
                continue
            results.setdefault(cs, {})[kind] = d
            report(results, rows)
    # Cached traces of rows not asked for this time stay in the report,
    # interpolated rows (traced by an earlier run) included.
    _add_interpolated(rows, [float(name.split("_cs")[1].split(".npz")[0].replace(".part", ""))
                             for name in sorted(os.listdir(DATA))
                             if name.startswith("spin_") and name.endswith(".npz")])
    # A trace cut short (killed) is shown up to its last cached segment.
    for cs in rows:
        for kind in ("disc", "ring"):
            path = os.path.join(DATA, f"spin_{kind}_cs{cs:g}.npz")
            part = path.replace(".npz", ".part.npz")
            if kind in results.get(cs, {}):
                continue
            if os.path.exists(path):
                results.setdefault(cs, {})[kind] = dict(np.load(path))
            elif os.path.exists(part):
                results.setdefault(cs, {})[kind] = dict(np.load(part), partial=True)
    report(results, rows)


if __name__ == "__main__":
    main()
