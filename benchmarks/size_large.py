"""Does the shell buckle at all for R/sigma >> 1? (issue 7, item 5, large N)

    python benchmarks/size_large.py [nu ...]   # writes benchmarks/size_large.{md,json}

The paper: "When this ratio [R/sigma] is much larger than unity, the buckling
does not occur." ``size_effect.py`` runs N = 162 ... 2562 (R/sigma <= 1.33),
where the snap C_b of the disc branch grows about like N. This script goes
beyond: nu = 24 (N = 5762, R/sigma = 2.0) and, if asked, nu = 32 (N = 10242,
R/sigma = 2.66), at the paper's mean spring length (the mesh of
``size_effect.paper_spacing_mesh``), so C_s/L0^2, C_b and the adhesion energy
per area are the same as on the paper's mesh and only R/sigma grows.

Protocol: for each C_s row (ROWS), a "down" continuation on the geometric
ladder C_b = 320, 160, ..., 1 (LADDER), the top from the perturbed sphere
(seed 0, as every sweep), each lower rung from the previous rung's minimum.
A row stops two rungs after its first buckled rung (class c or d, converged or
STALLED), since below that it only buckles deeper; a row with no buckled rung
runs the whole ladder. Each rung is one ``relax`` call (float64 L-BFGS, tol
TOL on max |grad E|, at most MAX_ITERATIONS), written to
``benchmarks/.cache/size_large/`` as soon as it is done, so an interrupted run
resumes at the rung in flight, and the report is rewritten after every rung.
A rung that stops on its iteration limit or STALLED is still counted (for the
stop and the snap) when max |grad E| <= ACCEPT_GRAD (1e-4): the stiff top
rungs creep (C_b = 320 at N = 5762: max |grad E| = 9e-6 after 60000
iterations); the table gives every rung's status and max |grad E|.

Tolerance: at fixed L0 every bead carries the same area, spring, hinge and
adhesion constants at every N, so the force per bead is N-independent and the
tolerance of ``size_effect.py`` (1e-6 eps/sigma) asks the same of every mesh
(``speed_accuracy.py`` scales tol with 1/N because it keeps R fixed, where
the area per bead shrinks).

Per rung the report gives the shape class, H/R, the contact (disc or ring,
radius), E_s, E_b, W, E_tot, status, iterations and wall time.
"""

import json
import os
import sys
import time

import _report
import numpy as np

from adhesive_shell.energy import Params
from adhesive_shell.observables import classify, indentation
from adhesive_shell.optim import Status
from adhesive_shell.solve import relax

from size_effect import paper_spacing_mesh

NUS = (24,)
ROWS = (40.0, 320.0)
LADDER = (320.0, 160.0, 80.0, 40.0, 20.0, 10.0, 5.0, 2.5, 1.0)
TOL = 1e-6
MAX_ITERATIONS = 60000
AFTER_BUCKLED = 2
ACCEPT_GRAD = 1e-4
CACHE = os.path.join(_report.HERE, ".cache", "size_large")
JSON = os.path.join(_report.HERE, "size_large.json")


def _rung_path(nu, cs, cb):
    return os.path.join(CACHE, f"nu{nu}-cs{cs:g}-cb{cb:g}-tol{TOL:g}-it{MAX_ITERATIONS}.npz")


def run_rung(mesh, nu, cs, cb, x0):
    """One rung (cached): returns (positions, record)."""
    path = _rung_path(nu, cs, cb)
    if os.path.exists(path):
        with np.load(path) as f:
            return f["positions"], json.loads(str(f["record"]))
    t0 = time.perf_counter()
    r = relax(Params.create(C_s=cs, C_b=cb), mesh, x0=x0, tol=TOL,
              max_iterations=MAX_ITERATIONS)
    x = np.asarray(r.positions, dtype=np.float64)
    wall = time.perf_counter() - t0
    letter, ridges, det = classify(x, mesh, 1.0)
    c = det["contact"]
    rec = dict(C_s=cs, C_b=cb, shape_class=letter, ridges=int(ridges),
               H_over_R=float(indentation(x, float(np.asarray(mesh.radius)), mesh.rest_height)),
               contact="ring" if c["is_ring"] else "disc", n_contact=int(c["n_contact"]),
               contact_radius=float(c["radius"]),
               **{k: float(v) for k, v in r.energies.items()}, E_tot=float(r.E_tot),
               status=Status(int(r.status)).name, converged=bool(r.converged),
               iterations=int(r.iterations), max_grad=float(r.max_grad), seconds=wall)
    os.makedirs(CACHE, exist_ok=True)
    tmp = path + ".tmp.npz"
    np.savez(tmp, positions=x, record=json.dumps(rec))
    os.replace(tmp, path)
    return x, rec


def run_row(mesh, nu, cs, on_rung):
    x = None
    rungs, buckled_at = [], None
    for k, cb in enumerate(LADDER):
        x, rec = run_rung(mesh, nu, cs, cb, x)
        rungs.append(rec)
        on_rung(rungs)
        accepted = _accepted(rec)
        if buckled_at is None and rec["shape_class"] in ("c", "d") and accepted:
            buckled_at = k
        if buckled_at is not None and k - buckled_at >= AFTER_BUCKLED:
            break
    return rungs


def _accepted(rec):
    """Converged, or stopped (STALLED or MAX_ITERATIONS) within ACCEPT_GRAD."""
    return rec["converged"] or rec["max_grad"] <= ACCEPT_GRAD


def _g(v):
    return f"{v:.4g}"


def report(results):
    lines = ["# Large N: does the shell buckle for R/sigma >> 1? (issue 7)", "",
             "Command: `python benchmarks/size_large.py` (protocol in its docstring): "
             "paper's mean spring length L0 = 0.1001 sigma; per C_s row a down "
             f"continuation on C_b = {', '.join(f'{c:g}' for c in LADDER)} from the "
             "perturbed sphere at the top, stopping "
             f"{AFTER_BUCKLED} rungs after the first buckled one; float64 L-BFGS, "
             f"tol {TOL:g}, at most {MAX_ITERATIONS} iterations per rung.", ""]
    for r in results:
        lines += [f"## N = {r['N']} (nu = {r['nu']}), R/sigma = {r['R']:.3f}", "",
                  "| C_s | C_b | class | H/R | contact | contact radius | E_s | E_b | W | "
                  "E_tot | status | max abs grad | iterations | wall s |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for cs, rungs in r["rows"].items():
            for x in rungs:
                cls = x["shape_class"] + (f" (k={x['ridges']})" if x["ridges"] else "")
                lines.append(
                    f"| {x['C_s']:g} | {x['C_b']:g} | {cls} | {x['H_over_R']:.4f} | "
                    f"{x['contact']} ({x['n_contact']} beads) | {x['contact_radius']:.3f} | "
                    f"{_g(x['E_s'])} | {_g(x['E_b'])} | {_g(x['W'])} | {_g(x['E_tot'])} | "
                    f"{x['status']} | {x['max_grad']:.2g} | {x['iterations']} | "
                    f"{x['seconds']:.0f} |")
        lines.append("")
        lines.append("Snap (largest C_b of the ladder at which the row is buckled): " + ", ".join(
            f"C_s = {cs}: {_snap(rungs)}" for cs, rungs in r["rows"].items()) + ".")
        lines.append("")
    _report.write_markdown("size_large.md", lines)


def _snap(rungs):
    b = [x["C_b"] for x in rungs if x["shape_class"] in ("c", "d") and _accepted(x)]
    return f"{max(b):g}" if b else "none on the ladder"


def main(nus):
    results = []
    if os.path.exists(JSON):
        with open(JSON) as f:
            results = [r for r in json.load(f) if r["nu"] not in nus]
    for nu in nus:
        mesh = paper_spacing_mesh(nu)
        entry = dict(nu=nu, N=mesh.n_beads, R=float(mesh.radius), rows={})
        results.append(entry)
        results.sort(key=lambda r: r["N"])

        def save(rungs, cs):
            entry["rows"][f"{cs:g}"] = list(rungs)
            with open(JSON, "w") as f:
                json.dump(results, f, indent=1)
            report(results)

        for cs in ROWS:
            print(f"nu={nu} N={mesh.n_beads} C_s={cs:g} ...", flush=True)
            run_row(mesh, nu, cs, lambda rungs, cs=cs: (save(rungs, cs), print(
                "  ", {k: rungs[-1][k] for k in ("C_b", "shape_class", "H_over_R", "status",
                                                 "iterations", "seconds")}, flush=True)))


if __name__ == "__main__":
    main(tuple(int(v) for v in sys.argv[1:]) or NUS)
