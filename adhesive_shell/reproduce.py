"""Everything the paper reports that the package computes, in one run.

Contract
--------
``reproduce(out_dir)`` computes Figure 2 and one :func:`~adhesive_shell.figures.branch_study`
over the union of the rows of Figures 3 and 5 and the rows near the critical
point, draws Figures 2-5 from them, and writes into ``out_dir``:

* ``figure2.png`` ... ``figure5.png``, ``figure2.json``;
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

from .figures import (CRITICAL_CS, DEFAULT_CB, FIGURE2_CLASSES, FIGURE3_CS, FIGURE5_CS,
                      branch_study, draw_figure2, draw_figure3, draw_figure4, draw_figure5,
                      figure2)
from . import checks
from .mesh import icosphere
from .optim import SolverConfig
from .solve import resolve_dtype, solver_config
from .observables import effective_thickness

__all__ = ["PAPER", "REPRODUCE_CS", "reproduce", "summarize", "markdown_table"]

#: The paper's numbers (Tamura, Komura, Kato), as printed in its text.
PAPER = dict(cb_star_cs300=5.0, critical_C_b=6.1, critical_H_over_R=0.18, critical_C_s=210.0,
             h_over_R_critical=0.064, H_over_h_critical=2.8,
             figure2_classes={"(a)": "a", "(b)": "b", "(c)": "c", "(d)": "d (4 ridges)"})

#: Every row ``reproduce`` computes by default.
REPRODUCE_CS = tuple(sorted(set(FIGURE3_CS) | set(FIGURE5_CS) | set(CRITICAL_CS)))


def _clean(value):
    """JSON-safe: numpy scalars to Python, NaN to None."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return None if not np.isfinite(value) else float(value)
    if isinstance(value, np.ndarray):
        return _clean(value.tolist())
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
                         reason=t["reason"], delta_min_C_b_down=float(study["C_b"][k])))
    crit = dict(study["critical"])
    crit_keys = ("C_b", "H_over_R", "C_s", "C_b_std", "H_over_R_std", "C_s_std", "rows",
                 "bracket", "n_fit", "reason")
    critical = {k: crit.get(k) for k in crit_keys}
    h_over_R = H_over_h = None
    if np.isfinite(crit["C_s"]) and crit["C_s"] > 0 and crit["C_b"] > 0:
        R = float(np.asarray(mesh.radius))
        h = float(effective_thickness(crit["C_s"], crit["C_b"], mesh.mean_spring_length))
        h_over_R, H_over_h = h / R, crit["H_over_R"] * R / h
    at300 = [r for r in rows if np.isclose(r["C_s"], 300.0)]
    converged = {p: (int(study[p]["converged"].sum()), int(study[p]["converged"].size))
                 for p in ("down", "up")}
    out = dict(cb_star_cs300=at300[0]["cb_star"] if at300 else None,
               transition_cs300=at300[0] if at300 else None,
               critical_point=critical, h_over_R_critical=h_over_R, H_over_h_critical=H_over_h,
               rows=rows, converged=converged, C_b_grid=study["C_b"],
               mesh=dict(N=mesh.n_beads, nu=mesh.nu, R=float(np.asarray(mesh.radius)),
                         L0=mesh.mean_spring_length))
    if panels is not None:
        out["figure2_classes"] = {
            p["label"]: p["shape_class"] + (f" ({p['ridges']} ridges)" if p["shape_class"] == "d"
                                            else "") for p in panels}
        out["figure2_converged"] = all(bool(p["converged"]) for p in panels)
    return _clean(out)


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
              **options) -> dict:
    """Figures 2-5, ``summary.json`` and ``table.md`` into ``out_dir`` (module
    docstring). Returns the summary. ``cs_values`` (S,) and ``cb_values`` (B,)
    (eps units) are the grid of the branch study; ``nu``, ``radius`` (sigma),
    ``orientation``, ``seed`` the mesh and start; ``rows_per_chunk`` and
    ``progress`` as :func:`~adhesive_shell.sweep.phase_diagrams`; ``options``
    go to the solver (tol in eps/sigma, dtype...).

    ``max_iterations`` defaults to 50000, not 20000: the continuation step
    where the disc snaps into the ring takes up to ~25000 iterations
    (C_s = 320-340, C_b = 3.5), and stopping it short would leave those points
    flagged unconverged."""
    options["max_iterations"] = max_iterations
    # Everything cheap is checked before the first relaxation (minutes of work).
    out_dir = checks.writable_directory(out_dir, "out_dir")
    from .sweep import _grid_axes

    _grid_axes(cs_values, cb_values, 1.0, 1.0)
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
    import matplotlib.pyplot as plt

    from .sweep import save_phase

    cs = np.asarray(sorted(set(np.asarray(cs_values, float).tolist())))
    missing = [v for v in (300.0,) + FIGURE3_CS + FIGURE5_CS if not np.isclose(cs, v).any()]
    drawn3 = [v for v in FIGURE3_CS if v not in missing]
    drawn5 = [v for v in FIGURE5_CS if v not in missing]
    os.makedirs(out_dir, exist_ok=True)
    timings = {}
    t0 = time.perf_counter()
    panels, meshes = figure2(nu, radius, seed, orientation, **options)
    timings["figure2_s"] = time.perf_counter() - t0
    fig = draw_figure2(panels, meshes)
    fig.savefig(os.path.join(out_dir, "figure2.png"), dpi=130)
    plt.close(fig)
    with open(os.path.join(out_dir, "figure2.json"), "w") as f:
        json.dump(_clean([{k: v for k, v in p.items() if k not in ("positions", "contact_mask")}
                          | {"paper_class": FIGURE2_CLASSES.get(p["label"].replace("'", ""))}
                          for p in panels]), f, indent=1)

    t0 = time.perf_counter()
    study = branch_study(cs, cb_values, icosphere(nu, radius, orientation), out_dir=out_dir, seed=seed,
                         rows_per_chunk=rows_per_chunk, progress=progress, **options)
    timings["branches_s"] = time.perf_counter() - t0
    for protocol in ("down", "up"):
        save_phase(os.path.join(out_dir, f"{protocol}.npz"), study[protocol], seed=seed, nu=nu,
                   radius=radius, orientation=orientation)
    figures = {"figure3": lambda: draw_figure3(study, drawn3),
               "figure5": lambda: draw_figure5(study, drawn5)}
    if 300.0 not in missing:
        figures["figure4"] = lambda: draw_figure4(study, 300.0)
    for name, draw in figures.items():
        fig = draw()
        fig.savefig(os.path.join(out_dir, f"{name}.png"), dpi=130)
        plt.close(fig)
    summary = summarize(study, panels)
    summary["timings"] = _clean(timings)
    summary["settings"] = _clean(dict(C_s=cs, nu=nu, radius=radius, orientation=orientation,
                                      seed=seed,
                                      rows_per_chunk=rows_per_chunk, missing_rows=missing,
                                      **{k: str(v) for k, v in options.items()}))
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    with open(os.path.join(out_dir, "table.md"), "w") as f:
        f.write(markdown_table(summary))
    return summary
