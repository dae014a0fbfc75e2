"""The paper's figures, computed: Figure 2 (the four shape classes), Figure 3
(Delta against C_b for C_s = 260 ... 380), Figure 4 (the energies across the
buckling transition at C_s = 300), Figure 5 (H/R against C_b for C_s = 100 ...
900, coexistence shaded, critical point marked).

Figures 3-5 are drawn from one :func:`branch_study`: the "down" and "up"
continuation branches on a (C_s, C_b) grid, the transition analysis of every
row and the critical point estimated from all of them. ``reproduce`` computes
one study over the union of the figures' rows (plus rows near the critical
point) and draws all three from it.

``figure2(...)`` relaxes the paper's four points in one batched call and
returns their observables; ``draw_figure2`` lays them out as the paper does
(side view over bottom view, one column per point), each panel labelled with
its computed class, Delta and H/R.

An extra column, (d'), relaxes point (d) on the same mesh turned edge-down:
which polygon the soft shell folds into is selected by the lattice symmetry at
the contact point (three ridges face-down, four edge-down, five vertex-down;
see README, "Figure 2"), so both are shown rather than one picked.
"""

from __future__ import annotations

import numpy as np

from .energy import Params
from .mesh import icosphere
from .observables import observe
from .solve import relax

__all__ = ["FIGURE2_POINTS", "FIGURE2_CLASSES", "FIGURE3_CS", "FIGURE5_CS", "CRITICAL_CS",
           "DEFAULT_CB", "figure2", "draw_figure2", "branches", "branch_study", "figure4",
           "draw_figure3", "draw_figure4", "draw_figure5"]

#: (label, C_s, C_b) of the paper's Figure 2.
FIGURE2_POINTS = (("(a)", 1000.0, 1000.0), ("(b)", 150.0, 9.0), ("(c)", 150.0, 2.0),
                  ("(d)", 100.0, 1.1))
#: The classes the paper shows for them (d: a polygon with four ridges).
FIGURE2_CLASSES = {"(a)": "a", "(b)": "b", "(c)": "c", "(d)": "d"}
#: C_s rows of Figure 3 (the paper: "ranging from 260 to 380") and Figure 5.
FIGURE3_CS = (260.0, 280.0, 300.0, 320.0, 340.0, 360.0, 380.0)
FIGURE5_CS = (100.0, 300.0, 500.0, 700.0, 900.0)
#: Extra rows between Figure 5's that locate the critical point (near 210).
CRITICAL_CS = (50.0, 75.0, 150.0, 200.0)
#: The C_b axis of Figures 3-5: C_b* is located by interpolating the branches'
#: E_tot, which are smooth, so 0.25 gives the same C_b* at C_s = 300 as 0.1.
DEFAULT_CB = tuple(np.round(np.arange(2.0, 12.0001, 0.25), 6))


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


def branches(cs_values, cb_values, mesh, out_dir=None, **options):
    """The "down" and "up" continuation branches on one grid (one jitted call
    per chunk of C_s rows), with the transition analysis of every C_s row.
    Returns ``(down, up, transitions)``."""
    from .sweep import phase_diagrams

    cb = np.sort(np.asarray(cb_values, dtype=float))
    runs = phase_diagrams(cs_values, cb, ("down", "up"), mesh=mesh, out_dir=out_dir, **options)
    down, up = runs["down"], runs["up"]
    return down, up, row_transitions(down, up)


def row_transitions(down, up) -> list:
    """``transition.branch_transition`` of every C_s row of a down and an up
    :class:`~adhesive_shell.sweep.PhaseDiagram` on the same grid."""
    from .transition import branch_transition

    return [branch_transition(down.C_b, {k: v[i] for k, v in down.data.items()},
                              {k: v[i] for k, v in up.data.items()})
            for i in range(len(down.C_s))]


def study_from_branches(down, up, mesh=None, transitions=None) -> dict:
    """The study dict of :func:`branch_study` from its two branches, e.g. the
    ``down.npz`` and ``up.npz`` that ``reproduce`` writes (read back as
    :class:`~adhesive_shell.sweep.PhaseDiagram`); ``transitions`` if already
    computed (:func:`row_transitions`)."""
    from .transition import critical_point

    cs = np.asarray(down.C_s, dtype=float)
    transitions = row_transitions(down, up) if transitions is None else transitions
    return dict(C_s=cs, C_b=down.C_b, down=down, up=up, transitions=transitions,
                critical=critical_point(cs, transitions), mesh=mesh)


def branch_study(cs_values, cb_values=DEFAULT_CB, mesh=None, out_dir=None, **options):
    """Both continuation branches on a (C_s, C_b) grid, the transition of every
    row and the critical point from all rows (:mod:`adhesive_shell.transition`).

    ``cs_values`` (S,) and ``cb_values`` (B,) are the grid (eps units); ``mesh``
    defaults to the paper's; ``out_dir`` and ``options`` (``progress``,
    solver settings...) go to :func:`~adhesive_shell.sweep.phase_diagrams`.

    Returns a dict: ``C_s`` (S,), ``C_b`` (B,), ``down`` and ``up``
    (:class:`~adhesive_shell.sweep.PhaseDiagram`), ``transitions`` (S dicts),
    ``critical`` (dict), ``mesh``.
    """
    mesh = icosphere(9, 0.75) if mesh is None else mesh
    down, up, transitions = branches(cs_values, cb_values, mesh, out_dir=out_dir, **options)
    return study_from_branches(down, up, mesh, transitions)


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
    the critical point."""
    import matplotlib.pyplot as plt

    if spinodals:
        fig, (ax, plane) = plt.subplots(1, 2, figsize=(11, 4.5))
        _draw_plane(plane, study, spinodals)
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


def _draw_plane(ax, study, spinodals):
    """The (C_b, C_s) plane: sweep coexistence intervals, C_b*, spinodals."""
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
    c = study["critical"]
    if np.isfinite(c["C_s"]):
        ax.errorbar([c["C_b"]], [c["C_s"]], xerr=[np.nan_to_num(c["C_b_std"])],
                    yerr=[np.nan_to_num(c["C_s_std"])], fmt="ko", ms=5, capsize=3,
                    label="critical point of the sweeps (fit)")
    ax.set_xlabel("$C_b/\\epsilon$")
    ax.set_ylabel("$C_s/\\epsilon$")
    ax.set_title("grey: coexistence in the sweeps, |: $C_b^*$;\nlines: where each branch "
                 "stops being a minimum (Hessian index)", fontsize=8)
    ax.legend(fontsize=7)
