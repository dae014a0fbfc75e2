"""The paper's figures and everything it reports, computed in one place.

Figures: Figure 2 (the four shape classes), Figure 3 (Delta against C_b for
C_s = 260 ... 380), Figure 4 (the energies across the buckling transition at
C_s = 300), Figure 5 (H/R against C_b for C_s = 100 ... 900, coexistence
shaded, critical point marked).

Figures 3-5 are drawn from one :func:`~adhesive_shell.sweep.branch_study`: the
"down" and "up" continuation branches on a (C_s, C_b) grid, the transition
analysis of every row and the critical point estimated from all of them.
:func:`reproduce` computes one study over the union of the figures' rows (plus
rows near the critical point) and draws all three from it.

``figure2(...)`` relaxes the paper's four points in one batched call and
returns their observables; ``draw_figure2`` lays them out as the paper does
(side view over bottom view, one column per point), each panel labelled with
its computed class, Delta and H/R.

An extra column, (d'), relaxes point (d) on the same mesh turned edge-down:
which polygon the soft shell folds into is selected by the lattice symmetry at
the contact point (three ridges face-down, four edge-down, five vertex-down;
see docs/paper.md), so both are shown rather than one picked.

Reproduce
---------
``reproduce(out_dir)`` computes Figure 2 and one branch study over the union
of the rows of Figures 3 and 5 and the rows near the critical point, draws
Figures 2-5 from them, and writes into ``out_dir``:

* ``figure2.png`` ... ``figure5.png``, ``figure2.json``, ``figure2.md``;
* ``down.npz`` and ``up.npz``: the two branches in the ``phase.npz`` format;
* ``summary.json``: ``cb_star_cs300``, ``critical_point`` (``C_b``, ``H_over_R``,
  ``C_s`` and their ``*_std``), ``h_over_R_critical``, ``H_over_h_critical``,
  ``figure2_classes``, the per-row transitions, convergence counts, timings;
* ``table.md``: paper against ours for every number in :data:`PAPER`.

The sweep writes its chunks under ``out_dir/chunks`` as they finish, so a
killed ``reproduce`` rerun with the same arguments resumes.

Nothing here is tuned toward the paper: the paper's values appear only in the
table's "paper" column.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from . import checks, parallel
from .energy import Params
from .mesh import icosphere
from .observables import SHAPE_CLASSES, effective_thickness, observe
from .optim import SolverConfig
from .solve import relax, resolve_dtype, solver_config
from .sweep import DEFAULT_CB, branch_study, grid_axes, save_phase

__all__ = ["FIGURE2_POINTS", "FIGURE2_CLASSES", "FIGURE3_CS", "FIGURE5_CS", "CRITICAL_CS",
           "DEFAULT_CB", "PAPER", "REPRODUCE_CS", "figure2", "draw_figure2", "figure2_records",
           "figure2_table", "write_figure2", "figure4",
           "draw_figure3", "draw_figure4", "draw_figure5", "draw_lines", "draw_plane", "reproduce",
           "summarize", "markdown_table", "json_safe"]

#: (label, C_s, C_b) of the paper's Figure 2.
FIGURE2_POINTS = (("(a)", 1000.0, 1000.0), ("(b)", 150.0, 9.0), ("(c)", 150.0, 2.0),
                  ("(d)", 100.0, 1.1))
#: The classes the paper shows for them (d: a polygon with four ridges).
FIGURE2_CLASSES = {"(a)": "a", "(b)": "b", "(c)": "c", "(d)": "d"}
#: C_s rows of Figure 3 (the paper: "ranging from 260 to 380") and Figure 5.
FIGURE3_CS = (260.0, 280.0, 300.0, 320.0, 340.0, 360.0, 380.0)
FIGURE5_CS = (100.0, 300.0, 500.0, 700.0, 900.0)
#: Extra rows between Figure 5's that locate the critical point: 112.5 and
#: 125 resolve the onset of the minima's disc-to-ring jump, which lies
#: between C_s = 100 (continuous) and 150 on the coarser rows.
CRITICAL_CS = (50.0, 75.0, 112.5, 125.0, 150.0, 200.0)


def figure2(nu: int = 9, radius: float = 0.75, seed: int = 0, orientation: str = "face",
            extra_orientation: str | None = "edge", **relax_options):
    """Relax the Figure 2 points. Returns a list of panel dicts (observables plus
    ``label``, ``positions``, ``orientation``) and the meshes used, keyed by
    orientation."""
    meshes = {orientation: icosphere(nu, radius, orientation)}
    labels = [p[0] for p in FIGURE2_POINTS]
    params = Params.create(C_s=[p[1] for p in FIGURE2_POINTS],
                           C_b=[p[2] for p in FIGURE2_POINTS])
    runs = [(labels, params, orientation)]
    if extra_orientation is not None and extra_orientation != orientation:
        meshes[extra_orientation] = icosphere(nu, radius, extra_orientation)
        label, cs, cb = FIGURE2_POINTS[-1]
        runs.append(([label.replace(")", "')")], Params.create(C_s=[cs], C_b=[cb]),
                     extra_orientation))
    panels = []
    for names, p, orient in runs:
        mesh = meshes[orient]
        r = relax(p, mesh, seed=seed, **relax_options)
        for i, name in enumerate(names):
            obs = observe(r[i], mesh)
            obs.update(label=name, positions=np.asarray(r.positions[i]), orientation=orient,
                       seed=seed)
            panels.append(obs)
    return panels, meshes


def figure2_records(panels) -> list:
    """The JSON records of :func:`figure2`'s panels, as ``figure2.json`` holds them: each
    panel's observables without the arrays (``positions``, ``contact_mask``), plus
    ``paper_class``, the class the paper shows for that point."""
    return json_safe([{k: v for k, v in p.items() if k not in ("positions", "contact_mask")}
                      | {"paper_class": FIGURE2_CLASSES.get(p["label"].replace("'", ""))}
                      for p in panels])


def figure2_table(records) -> str:
    """The Markdown table of Figure 2 (``figure2.md``) from :func:`figure2_records` (or the
    records read back from ``figure2.json``): one row per panel with the paper's class and
    ours, the ridge count, Delta, H/R, E_tot (eps), iterations and convergence."""
    lines = ["| panel | $(C_s, C_b)$ | start | paper | ours | ridges | $\\Delta$ | $H/R$ | "
             "$E_\\text{tot}$ | iterations | converged |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        paper = r["paper_class"]
        paper = f"({paper}) {SHAPE_CLASSES[paper]}" + (", 4 ridges" if paper == "d" else "")
        ours = f"({r['shape_class']}) {SHAPE_CLASSES.get(r['shape_class'], r['shape_class'])}"
        ridges = str(r["ridges"]) if r["shape_class"] == "d" else "-"
        lines.append(f"| {r['label']} | ({r['C_s']:g}, {r['C_b']:g}) | {r['orientation']}-down | "
                     f"{paper} | {ours} | {ridges} | {r['Delta']:.5f} | {r['H_over_R']:.4f} | "
                     f"{r['E_tot']:.4f} | {r['iterations']} | {r['converged']} |")
    return "\n".join(lines) + "\n"


def write_figure2(out_dir, panels, meshes) -> list:
    """Write ``figure2.png`` (:func:`draw_figure2`), ``figure2.json``
    (:func:`figure2_records`) and ``figure2.md`` (:func:`figure2_table`) into ``out_dir``;
    returns the records. The one writer behind ``adhesive-shell figure2`` and
    :func:`reproduce`."""
    from .plot import save_figure

    os.makedirs(out_dir, exist_ok=True)
    save_figure(draw_figure2(panels, meshes), os.path.join(out_dir, "figure2.png"), dpi=130)
    records = figure2_records(panels)
    with open(os.path.join(out_dir, "figure2.json"), "w") as f:
        json.dump(records, f, indent=1)
    with open(os.path.join(out_dir, "figure2.md"), "w") as f:
        f.write(figure2_table(records))
    return records


def draw_figure2(panels, meshes):
    """Matplotlib Figure in the paper's layout: side view over bottom view."""
    import matplotlib.pyplot as plt

    from .plot import draw_view

    fig, axes = plt.subplots(2, len(panels), figsize=(2.5 * len(panels), 5.2))
    axes = np.asarray(axes).reshape(2, len(panels))
    for col, p in enumerate(panels):
        faces = np.asarray(meshes[p["orientation"]].faces)
        shape = p["shape_class"] + (f", k={p['ridges']}" if p["shape_class"] == "d" else "")
        flag = "" if p["converged"] else "\nNOT CONVERGED"
        title = (f"{p['label']} ({p['C_s']:g}, {p['C_b']:g}) {p['orientation']}-down\n"
                 f"class {shape}  $\\Delta$={p['Delta']:.4f}  H/R={p['H_over_R']:.3f}{flag}")
        draw_view(axes[0, col], p["positions"], faces, "side", title=title)
        draw_view(axes[1, col], p["positions"], faces, "bottom")
    axes[0, 0].set_ylabel("side view")
    axes[1, 0].set_ylabel("bottom view")
    fig.tight_layout()
    return fig


def figure4(cs: float = 300.0, cb_values=None, mesh=None, out_dir=None, **options):
    """E_s, E_b, W and E_tot against C_b at one C_s on both branches (the
    paper's Figure 4: C_s = 300, transition near C_b* = 5): a one-row study."""
    cb = np.arange(2.0, 10.001, 0.5) if cb_values is None else np.asarray(cb_values, float)
    return branch_study([cs], cb, mesh, out_dir=out_dir, **options)


def _row(study, cs):
    """Index of the row C_s = cs in a study (ValueError if it has none)."""
    hits = np.flatnonzero(np.isclose(study["C_s"], cs))
    if hits.size == 0:
        raise ValueError(f"the study has no row C_s={cs:g} (rows: {study['C_s'].tolist()})")
    return int(hits[0])


_BRANCH_STYLE = (("down", "-", "down: continued from the sphere"),
                 ("up", "--", "up: continued from the buckled state"))


def _plot_branches(ax, study, i, name, color=None, label_prefix=""):
    """One observable of row i on both branches; unconverged points as red x."""
    for protocol, ls, label in _BRANCH_STYLE:
        d = study[protocol]
        ok = d["converged"][i]
        y = np.where(ok, d[name][i], np.nan)
        line, = ax.plot(d.C_b, y, ls, color=color, lw=1.2, marker="o" if ls == "-" else None,
                        ms=2, label=f"{label_prefix}{label}")
        color = line.get_color()
        if not ok.all():
            ax.plot(d.C_b[~ok], d[name][i][~ok], "rx", ms=5)
    return color


def draw_figure3(study, cs_values=FIGURE3_CS):
    """Delta against C_b for the rows cs_values (the paper's Figure 3)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for cs in cs_values:
        i = _row(study, cs)
        color = _plot_branches(ax, study, i, "Delta", label_prefix=f"$C_s$={cs:g} ")
        t = study["transitions"][i]
        if t["cb_star"] is not None:
            ax.axvline(t["cb_star"], color=color, ls=":", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("$C_b/\\epsilon$")
    ax.set_ylabel("$\\Delta$")
    ax.set_title("Asphericity; solid: down branch (from the sphere), dashed: up branch "
                 "(from the buckled state);\nred x: not converged; dotted: $C_b^*$", fontsize=8)
    handles, labels = ax.get_legend_handles_labels()
    ax.legend(handles[::2], [lab.split(" down")[0] for lab in labels[::2]], fontsize=7)
    fig.tight_layout()
    return fig


def draw_figure4(study, cs: float = 300.0):
    """Matplotlib Figure: each energy on both branches, C_b* dotted."""
    import matplotlib.pyplot as plt

    i = _row(study, cs)
    t = study["transitions"][i]
    fig, axes = plt.subplots(2, 2, figsize=(8, 6), sharex=True)
    for ax, name in zip(axes.ravel(), ("E_s", "E_b", "W", "E_tot")):
        _plot_branches(ax, study, i, name, color="C0")
        if t["cb_star"] is not None:
            ax.axvline(t["cb_star"], color="k", ls=":", lw=1)
        ax.set_ylabel(name)
    for ax in axes[1]:
        ax.set_xlabel("$C_b/\\epsilon$")
    star = "none found" if t["cb_star"] is None else f"{t['cb_star']:.2f}"
    fig.suptitle(f"$C_s$ = {cs:g}: transition $C_b^*$ = {star} (dotted); red x: not converged",
                 fontsize=10)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def draw_figure5(study, cs_values=FIGURE5_CS, spinodals=None):
    """H/R against C_b for the rows cs_values, coexistence shaded, the critical
    point (from every row of the study) marked with its uncertainty.

    ``spinodals``: optional list of dicts, one per C_s row, with ``C_s`` and
    ``disc`` and ``ring``: the C_b where each branch stops being a minimum
    (``arclength.stability_changes`` of a traced branch; None where not
    found), and optionally ``junction``: the C_b where the ring branch joins
    the disc at the disc's bifurcation (no coexistence on that row), and
    ``other_buckled``: the end of a buckled branch that is not the ring the
    sweeps follow (drawn, not joined to the ring's line), ``minima``: the
    C_b interval where continuations that verify every state find two
    distinct minima, and ``minima_cb_star``: their transition; then a
    second panel shows the (C_b, C_s) plane: each row's coexistence interval
    from the sweeps, C_b*, the two stability-limit lines, the junctions and
    the critical point. Without ``spinodals``, where the study's rows carry
    windows of distinct minima (``transitions[i]["windows"]``), the second
    panel draws them in the plane by kind (:func:`draw_lines`)."""
    import matplotlib.pyplot as plt

    has_windows = any(t.get("windows") for t in study.get("transitions", ()))
    if spinodals:
        fig, (ax, plane) = plt.subplots(1, 2, figsize=(11, 4.5))
        draw_plane(plane, study, spinodals)
    elif has_windows:
        fig, (ax, plane) = plt.subplots(1, 2, figsize=(11, 4.5))
        draw_lines(plane, study)
    else:
        fig, ax = plt.subplots(figsize=(6, 4.5))
    for cs in cs_values:
        i = _row(study, cs)
        color = _plot_branches(ax, study, i, "H_over_R", label_prefix=f"$C_s$={cs:g} ")
        t = study["transitions"][i]
        if t["coexistence"] is not None:
            lo, hi = t["coexistence"]
            cb = study["C_b"]
            inside = (cb >= lo) & (cb <= hi)
            ax.fill_between(cb[inside], study["down"]["H_over_R"][i][inside],
                            study["up"]["H_over_R"][i][inside], color=color, alpha=0.2, lw=0)
    c = study["critical"]
    if np.isfinite(c["C_s"]):
        ax.errorbar([c["C_b"]], [c["H_over_R"]], xerr=[np.nan_to_num(c["C_b_std"])],
                    yerr=[np.nan_to_num(c["H_over_R_std"])], fmt="ko", ms=6, capsize=3,
                    label=f"critical point, $C_s$ = {c['C_s']:.0f} ± {c['C_s_std']:.0f}")
    ax.set_xlabel("$C_b/\\epsilon$")
    ax.set_ylabel("$H/R$")
    ax.set_title("Indentation; solid: down branch (from the sphere), dashed: up branch "
                 "(from the buckled state);\nshaded: coexistence (branches differ); red x: "
                 "not converged", fontsize=8)
    handles, labels = ax.get_legend_handles_labels()
    keep = [k for k, lab in enumerate(labels) if " up:" not in lab]
    ax.legend([handles[k] for k in keep], [labels[k].split(" down")[0] for k in keep], fontsize=7)
    fig.tight_layout()
    return fig


#: Colours of the kinds of window in :func:`draw_lines`.
_KIND_COLORS = {"ring formation": "C3", "symmetry breaking": "C0", "other": "0.6"}


def draw_lines(ax, study):
    """Figure 5's right panel without spinodals, on the Matplotlib Axes
    ``ax``: the (C_b, C_s) plane with every window of coexisting minima of
    every row (:func:`~adhesive_shell.transition.coexistence_windows`), a
    bar over its C_b range coloured by its kind (ring formation, symmetry
    breaking, other), its C_b* as a tick where located, and the critical
    point of the ring-formation line with its standard errors."""
    cs = np.asarray(study["C_s"])
    seen = set()
    for i, t in enumerate(study["transitions"]):
        for w in t.get("windows") or []:
            kind = w.get("kind", "other")
            lo, hi = w["C_b"]
            color = _KIND_COLORS.get(kind, "0.6")
            label = None if kind in seen else kind
            seen.add(kind)
            if hi > lo:
                ax.plot([lo, hi], [cs[i]] * 2, color=color, lw=4, solid_capstyle="butt",
                        label=label)
            else:
                ax.plot([lo], [cs[i]], "s", color=color, ms=5, label=label)
            if w.get("cb_star") is not None:
                ax.plot(w["cb_star"], cs[i], "k|", ms=9)
    _finish_plane(ax, study, "critical point (ring formation, fit)",
                  "windows of coexisting minima per row, by what changes across them;\n"
                  "|: $C_b^*$ of the window")


def _finish_plane(ax, study, critical_label, title):
    """The (C_b, C_s) panels' critical point (with its standard errors), axes,
    title and legend."""
    c = study["critical"]
    if np.isfinite(c["C_s"]):
        ax.errorbar([c["C_b"]], [c["C_s"]], xerr=[np.nan_to_num(c["C_b_std"])],
                    yerr=[np.nan_to_num(c["C_s_std"])], fmt="ko", ms=5, capsize=3,
                    label=critical_label)
    ax.set_xlabel("$C_b/\\epsilon$")
    ax.set_ylabel("$C_s/\\epsilon$")
    ax.set_title(title, fontsize=8)
    ax.legend(fontsize=7)


def draw_plane(ax, study, spinodals):
    """Figure 5's right panel on the Matplotlib Axes ``ax``: the (C_b, C_s)
    plane with each row's coexistence interval and C_b* from the sweeps of
    ``study`` (:func:`~adhesive_shell.sweep.branch_study`), the stability-limit
    lines and junctions of ``spinodals`` (as :func:`draw_figure5`) and the
    critical point."""
    cs = np.asarray(study["C_s"])
    label = "coexistence (sweeps)"
    for i, t in enumerate(study["transitions"]):
        if t["coexistence"] is not None:
            ax.plot(t["coexistence"], [cs[i]] * 2, color="0.6", lw=4, solid_capstyle="butt",
                    label=label)
            label = None
        if t["cb_star"] is not None:
            ax.plot(t["cb_star"], cs[i], "k|", ms=8)
    rows = sorted(spinodals, key=lambda d: d["C_s"])
    for key, color, marker in (("disc", "C3", "v"), ("ring", "C2", "^")):
        pts = [(d[key], d["C_s"]) for d in rows if d.get(key) is not None]
        if pts:
            ax.plot(*zip(*pts), marker + "-", color=color,
                    label=f"spinodal: {key} stops being a minimum")
    label = "two distinct minima (verified)"
    for d in rows:
        if d.get("minima") is not None:
            ax.plot(d["minima"], [d["C_s"]] * 2, color="C0", lw=2, solid_capstyle="butt",
                    label=label)
            label = None
    stars = [(d["minima_cb_star"], d["C_s"]) for d in rows if d.get("minima_cb_star") is not None]
    if stars:
        ax.plot(*zip(*stars), "D", color="C0", ms=5, ls="none",
                label="$C_b^*$ between minima")
    other = [(d["other_buckled"], d["C_s"]) for d in rows if d.get("other_buckled") is not None]
    if other:
        ax.plot(*zip(*other), "^", color="C2", mfc="none", ls="none",
                label="end of another buckled branch")
    joins = [(d["junction"], d["C_s"]) for d in rows if d.get("junction") is not None]
    if joins:
        ax.plot(*zip(*joins), "k*", ms=10, label="ring joins the disc (no coexistence)")
    _finish_plane(ax, study, "critical point of the sweeps (fit)",
                  "grey: coexistence in the sweeps, |: $C_b^*$;\nlines: where each branch "
                  "stops being a minimum (Hessian index)")


#: The paper's numbers (Tamura, Komura, Kato), as printed in its text.
PAPER = dict(cb_star_cs300=5.0, critical_C_b=6.1, critical_H_over_R=0.18, critical_C_s=210.0,
             h_over_R_critical=0.064, H_over_h_critical=2.8,
             figure2_classes={"(a)": "a", "(b)": "b", "(c)": "c", "(d)": "d (4 ridges)"})

#: Every row ``reproduce`` computes by default.
REPRODUCE_CS = tuple(sorted(set(FIGURE3_CS) | set(FIGURE5_CS) | set(CRITICAL_CS)))


def json_safe(value):
    """``value`` made JSON-safe, recursively through dicts, lists and tuples:
    NumPy scalars and arrays to Python numbers and lists, NaN and inf to None."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return None if not np.isfinite(value) else float(value)
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    return value


def summarize(study, panels=None) -> dict:
    """The numbers of :data:`PAPER` (and the per-row transitions) from a study
    and, optionally, the Figure 2 panels."""
    mesh = study["mesh"]
    cs = study["C_s"]
    rows = []
    for i, t in enumerate(study["transitions"]):
        down = study["down"]
        k = int(np.argmin(np.where(down["converged"][i], down["Delta"][i], np.inf)))
        rows.append(dict(C_s=float(cs[i]), discontinuous=t["discontinuous"],
                         coexistence=t["coexistence"], cb_star=t["cb_star"],
                         jumps=t["jumps"], H_at_transition=t["H_at_transition"],
                         reason=t["reason"], delta_min_C_b_down=float(study["C_b"][k]),
                         crossing=t.get("crossing"), windows=t.get("windows"),
                         other_windows=t.get("other_windows")))
    refined = {}
    for p in ("down", "up"):
        d = study[p].data
        if "jump_from" in d:
            for i in np.flatnonzero(np.any(np.isfinite(np.asarray(d["jump_from"], float)), axis=1)):
                j = np.flatnonzero(np.isfinite(np.asarray(d["jump_from"][i], float)))
                refined.setdefault(float(cs[i]), {})[p] = [
                    (float(d["jump_from"][i][m]), float(d["jump_to"][i][m])) for m in j]
    lines = {}
    for r in rows:
        for w in r["windows"] or ():
            lines.setdefault(w["kind"], []).append(dict(C_s=r["C_s"], C_b=w["C_b"],
                                                        bracket=w["bracket"],
                                                        cb_star=w["cb_star"]))
    crit = dict(study["critical"])
    crit_keys = ("C_b", "H_over_R", "C_s", "C_b_std", "H_over_R_std", "C_s_std", "rows",
                 "bracket", "n_fit", "reason")
    critical = {k: crit.get(k) for k in crit_keys}
    critical["line"] = ("ring formation: the rows' disc-to-ring transitions (one branch class "
                        "a/b, the other c/d), fitted by transition.critical_point (the H/R jump "
                        "squared linear in C_s over the three rows of smallest C_s with a "
                        "located C_b*) with the model-free bracket of the continuous and "
                        "discontinuous rows")
    h_over_R = H_over_h = None
    if np.isfinite(crit["C_s"]) and crit["C_s"] > 0 and crit["C_b"] > 0:
        R = float(np.asarray(mesh.radius))
        h = float(effective_thickness(crit["C_s"], crit["C_b"], mesh.mean_spring_length))
        h_over_R, H_over_h = h / R, crit["H_over_R"] * R / h
    at300 = [r for r in rows if np.isclose(r["C_s"], 300.0)]
    converged = {p: (int(study[p]["converged"].sum()), int(study[p]["converged"].size))
                 for p in ("down", "up")}
    minima = {}
    for p in ("down", "up"):
        d = study[p].data
        checked = bool(np.all(d.get("checked", False)))
        minima[p] = dict(checked=checked,
                         minima=int(np.sum(d["converged"] & (d["index"] == 0))) if checked else None,
                         pushed_off_a_saddle=int(np.sum(d["pushes"] > 0)) if checked else None,
                         still_saddles=int(np.sum(d["index"] > 0)) if checked else None,
                         undecided=int(np.sum(d["converged"] & ~d["eigen_decided"]))
                         if checked else None)
        if "minima_found" in d:
            minima[p]["two_distinct_minima"] = int(np.sum(d["minima_found"] == 2))
    out = dict(cb_star_cs300=at300[0]["cb_star"] if at300 else None,
               transition_cs300=at300[0] if at300 else None,
               critical_point=critical, h_over_R_critical=h_over_R, H_over_h_critical=H_over_h,
               rows=rows, converged=converged, minima=minima, lines=lines,
               refined_rows=[dict(C_s=k, jumps=v) for k, v in sorted(refined.items())],
               C_b_grid=study["C_b"],
               mesh=dict(N=mesh.n_beads, nu=mesh.nu, R=float(np.asarray(mesh.radius)),
                         L0=mesh.mean_spring_length))
    if panels is not None:
        out["figure2_classes"] = {
            p["label"]: p["shape_class"] + (f" ({p['ridges']} ridges)" if p["shape_class"] == "d"
                                            else "") for p in panels}
        out["figure2_converged"] = all(bool(p["converged"]) for p in panels)
    return json_safe(out)


def _fmt(value, std=None, digits=3):
    if value is None:
        return "not found"
    text = f"{value:.{digits}g}"
    return text if std is None else f"{text} ± {std:.2g}"


def markdown_table(summary) -> str:
    """Paper against ours, one line per number, with the difference."""
    c = summary["critical_point"]
    lines = ["| quantity | paper | ours | ours - paper |", "|---|---|---|---|"]

    def row(name, paper, ours, std=None):
        diff = "" if ours is None else f"{ours - paper:+.3g} ({(ours - paper) / paper:+.0%})"
        lines.append(f"| {name} | {paper:g} | {_fmt(ours, std)} | {diff} |")

    row("C_b* at C_s = 300", PAPER["cb_star_cs300"], summary["cb_star_cs300"])
    row("critical point C_b", PAPER["critical_C_b"], c["C_b"], c["C_b_std"])
    row("critical point H/R", PAPER["critical_H_over_R"], c["H_over_R"], c["H_over_R_std"])
    row("critical point C_s", PAPER["critical_C_s"], c["C_s"], c["C_s_std"])
    row("h/R at the critical point", PAPER["h_over_R_critical"], summary["h_over_R_critical"])
    row("H/h at the critical point", PAPER["H_over_h_critical"], summary["H_over_h_critical"])
    for label, paper in PAPER["figure2_classes"].items():
        ours = summary.get("figure2_classes", {}).get(label, "not computed")
        verdict = ("same" if ours == paper else "same class, other ridge count"
                   if ours.split()[0] == paper.split()[0] else "differs")
        lines.append(f"| Figure 2{label} class | {paper} | {ours} | {verdict} |")
    m = summary.get("minima")
    if m:
        if all(v["checked"] for v in m.values()):
            text = "; ".join(f"{p}: {v['minima']} minima, {v['pushed_off_a_saddle']} pushed off a "
                             f"saddle, {v['still_saddles']} left saddles" for p, v in m.items())
            lines.append(f"| branch states verified minima | | {text} | |")
        else:
            lines.append("| branch states verified minima | | not checked (saddles possible) | |")
    if c.get("bracket"):
        lo, hi = c["bracket"]
        lines.append(f"| critical C_s bracket (continuous, discontinuous rows) | 210 | "
                     f"({'none computed' if lo is None else f'{lo:g}'}, {hi:g}) | |")
    if c.get("reason"):
        lines.append(f"\nCritical point: {c['reason']}.")
    return "\n".join(lines) + "\n"


def reproduce(out_dir, cs_values=REPRODUCE_CS, cb_values=DEFAULT_CB, nu: int = 9,
              radius: float = 0.75, orientation: str = "face", seed: int = 0,
              rows_per_chunk: int = 1, progress=None, max_iterations: int = 50000,
              refine: int = 2, **options) -> dict:
    """Figures 2-5, ``summary.json`` and ``table.md`` into ``out_dir`` (module
    docstring). Returns the summary. ``cs_values`` (S,) and ``cb_values`` (B,)
    (eps units) are the grid of the branch study; ``nu``, ``radius`` (sigma),
    ``orientation``, ``seed`` the mesh and start; ``rows_per_chunk`` and
    ``progress`` as :func:`~adhesive_shell.sweep.phase_diagrams`; ``options``
    go to the solver (tol in eps/sigma, dtype...).

    ``max_iterations`` defaults to 50000, not 20000: the continuation step
    where the disc snaps into the ring takes up to ~25000 iterations
    (C_s = 320-340, C_b = 3.5), and stopping it short would leave those points
    flagged unconverged.

    Every state of the branches is a verified minimum (``check_minima``, on
    unless ``options`` say ``check_minima=False``), and each continuation
    step where a branch jumps is bisected ``refine`` times (default 2: a
    0.25 grid locates each jump to 0.0625); ``summary.json`` says which rows
    were refined, how many states were pushed off saddles, and which line
    the critical point belongs to.

    In a job of several JAX processes (:func:`adhesive_shell.parallel.initialize`)
    every process calls this with the same arguments and ``out_dir`` (shared
    between hosts, for the chunk files to resume from); the rows are divided
    between them, process 0 computes Figure 2 and writes every output, and
    the others return the summary without Figure 2."""
    options["max_iterations"] = max_iterations
    check_minima = options.pop("check_minima", True)
    workers = options.pop("workers", 1)
    # Everything cheap is checked before the first relaxation (minutes of work).
    out_dir = checks.writable_directory(out_dir, "out_dir")
    grid_axes(cs_values, cb_values, 1.0, 1.0)
    rows_per_chunk = checks.integer(rows_per_chunk, "rows_per_chunk", minimum=1)
    checks.integer(seed, "seed", minimum=0)
    icosphere(nu, radius, orientation)
    solver_config(resolve_dtype(options.get("dtype")), options.get("solver", "lbfgs"),
                  options.get("tol"), max_iterations,
                  **{k: v for k, v in options.items()
                     if k in SolverConfig.__dataclass_fields__
                     and k not in ("solver", "tol", "max_iterations")})
    import matplotlib

    matplotlib.use("Agg")
    from .plot import save_figure

    cs = np.asarray(sorted(set(np.asarray(cs_values, float).tolist())))
    missing = [v for v in (300.0,) + FIGURE3_CS + FIGURE5_CS if not np.isclose(cs, v).any()]
    drawn3 = [v for v in FIGURE3_CS if v not in missing]
    drawn5 = [v for v in FIGURE5_CS if v not in missing]
    os.makedirs(out_dir, exist_ok=True)
    timings = {}
    # In a job of several processes (parallel.initialize) the rows are
    # divided between them and process 0 alone computes Figure 2 and writes.
    main = parallel.is_main_process()
    t0 = time.perf_counter()
    panels = None
    if main:
        panels, meshes = figure2(nu, radius, seed, orientation, **options)
        write_figure2(out_dir, panels, meshes)
    timings["figure2_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    study = branch_study(cs, cb_values, icosphere(nu, radius, orientation), out_dir=out_dir, seed=seed,
                         rows_per_chunk=rows_per_chunk, progress=progress,
                         check_minima=check_minima, refine=refine if check_minima else 0,
                         workers=workers, **options)
    timings["branches_s"] = time.perf_counter() - t0
    if not main:
        summary = summarize(study)
        summary["timings"] = json_safe(timings)
        return summary
    for protocol in ("down", "up"):
        save_phase(os.path.join(out_dir, f"{protocol}.npz"), study[protocol], seed=seed, nu=nu,
                   radius=radius, orientation=orientation)
    figures = {"figure3": lambda: draw_figure3(study, drawn3),
               "figure5": lambda: draw_figure5(study, drawn5)}
    if 300.0 not in missing:
        figures["figure4"] = lambda: draw_figure4(study, 300.0)
    for name, draw in figures.items():
        save_figure(draw(), os.path.join(out_dir, f"{name}.png"), dpi=130)
    summary = summarize(study, panels)
    summary["timings"] = json_safe(timings)
    summary["settings"] = json_safe(dict(C_s=cs, nu=nu, radius=radius, orientation=orientation,
                                      seed=seed,
                                      rows_per_chunk=rows_per_chunk, missing_rows=missing,
                                      check_minima=bool(check_minima),
                                      refine=refine if check_minima else 0,
                                      workers=parallel.resolve_workers(workers, len(cs)),
                                      **{k: str(v) for k, v in
                                         {"precondition": SolverConfig.precondition,
                                          **options}.items()}))
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    with open(os.path.join(out_dir, "table.md"), "w") as f:
        f.write(markdown_table(summary))
    return summary
