"""The paper's figures, computed: Figure 2 (the four shape classes) and
Figure 4 (the energies across the buckling transition at C_s = 300).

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

__all__ = ["FIGURE2_POINTS", "FIGURE2_CLASSES", "figure2", "draw_figure2", "branches",
           "figure4", "draw_figure4"]

#: (label, C_s, C_b) of the paper's Figure 2.
FIGURE2_POINTS = (("(a)", 1000.0, 1000.0), ("(b)", 150.0, 9.0), ("(c)", 150.0, 2.0),
                  ("(d)", 100.0, 1.1))
#: The classes the paper shows for them (d: a polygon with four ridges).
FIGURE2_CLASSES = {"(a)": "a", "(b)": "b", "(c)": "c", "(d)": "d"}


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
    from .transition import branch_transition

    cb = np.sort(np.asarray(cb_values, dtype=float))
    runs = phase_diagrams(cs_values, cb, ("down", "up"), mesh=mesh, out_dir=out_dir, **options)
    down, up = runs["down"], runs["up"]
    transitions = [branch_transition(cb, {k: v[i] for k, v in down.data.items()},
                                     {k: v[i] for k, v in up.data.items()})
                   for i in range(len(down.C_s))]
    return down, up, transitions


def figure4(cs: float = 300.0, cb_values=None, mesh=None, out_dir=None, **options):
    """E_s, E_b, W and E_tot against C_b at one C_s on both branches (the
    paper's Figure 4: C_s = 300, transition near C_b* = 5)."""
    cb = np.arange(2.0, 10.001, 0.5) if cb_values is None else np.asarray(cb_values, float)
    mesh = icosphere(9, 0.75) if mesh is None else mesh
    down, up, transitions = branches([cs], cb, mesh, out_dir=out_dir, **options)
    return dict(C_s=float(cs), down=down, up=up, transition=transitions[0])


def draw_figure4(result):
    """Matplotlib Figure: each energy on both branches, C_b* dotted."""
    import matplotlib.pyplot as plt

    down, up, t = result["down"], result["up"], result["transition"]
    fig, axes = plt.subplots(2, 2, figsize=(8, 6), sharex=True)
    for ax, name in zip(axes.ravel(), ("E_s", "E_b", "W", "E_tot")):
        for diagram, style, label in ((down, "o-", "down (from the sphere)"),
                                      (up, "s--", "up (from the buckled state)")):
            ok = diagram["converged"][0]
            ax.plot(diagram.C_b[ok], diagram[name][0][ok], style, ms=3, label=label)
            if not ok.all():
                ax.plot(diagram.C_b[~ok], diagram[name][0][~ok], "rx", label="not converged")
        if t["cb_star"] is not None:
            ax.axvline(t["cb_star"], color="k", ls=":", lw=1)
        ax.set_ylabel(name)
    for ax in axes[1]:
        ax.set_xlabel("$C_b/\\epsilon$")
    star = "none found" if t["cb_star"] is None else f"{t['cb_star']:.2f}"
    fig.suptitle(f"$C_s$ = {result['C_s']:g}: transition $C_b^*$ = {star} (dotted)", fontsize=10)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    return fig
