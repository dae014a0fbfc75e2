"""Does the shell buckle at all for R/sigma >> 1 (N = 5762 and 10242)?

    python studies/size_large/run.py [nu[:C_s,C_s...] ...]   # writes report.md and size_large.json
    python studies/size_large/run.py 24 32:40   # what the committed report ran

Run time: the rungs' wall times in report.md add up to 1713 s (about 29
minutes, 2 shared cores).

The paper: "When this ratio [R/sigma] is much larger than unity, the buckling
does not occur." The size_effect study (``studies/size_effect/run.py``) runs N = 162 ... 2562 (R/sigma <= 1.33),
where the snap C_b of the disc branch grows about like N. This script goes
beyond: nu = 24 (N = 5762, R/sigma = 2.0) and, if asked, nu = 32 (N = 10242,
R/sigma = 2.66), at the paper's mean spring length (the mesh of
``common.paper_spacing_mesh``), so C_s/L0^2, C_b and the adhesion energy
per area are the same as on the paper's mesh and only R/sigma grows.

Protocol: for each C_s row (ROWS), a "down" continuation on the geometric
ladder C_b = 320, 160, ..., 1 (LADDER), the top from the perturbed sphere
(seed 0, as every sweep), each lower rung from the previous rung's minimum.
A row stops two rungs after its first buckled rung (class c or d), since
below that it only buckles deeper (at N = 10242 at the first buckled rung:
AFTER_BUCKLED_AT); a row with no buckled rung runs the whole ladder. Each rung is one ``relax`` call (float64 L-BFGS, tol
TOL on max |grad E|, at most MAX_ITERATIONS), written to
``studies/.cache/size_large/`` as soon as it is done, so an interrupted run
resumes at the rung in flight, and the report is rewritten after every rung.
A rung that stops on its iteration limit or STALLED is still counted (for the
stop and the snap) when max |grad E| <= ACCEPT_GRAD (1e-4): the stiff top
rungs creep (C_b = 320 at N = 5762: max |grad E| = 9e-6 after 60000
iterations); the table gives every rung's status and max |grad E|.

Tolerance: at fixed L0 every bead carries the same area, spring, hinge and
adhesion constants at every N, so the force per bead is N-independent and the
tolerance of the size_effect study (1e-6 eps/sigma) asks the same of every mesh
(``speed_accuracy.py`` scales tol with 1/N because it keeps R fixed, where
the area per bead shrinks).

Per rung the report gives the shape class, H/R, the contact (disc or ring,
radius), E_s, E_b, W, the share of W carried by beads not in contact
(``common.far_share``), E_tot, status, iterations and wall time.
"""

import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
from common import far_share, paper_spacing_mesh, relax_cached  # noqa: E402

NUS = (24,)
ROWS = (40.0, 320.0)
LADDER = (320.0, 160.0, 80.0, 40.0, 20.0, 10.0, 5.0, 2.5, 1.0)
TOL = 1e-6
MAX_ITERATIONS = 60000
AFTER_BUCKLED = 2
#: nu -> rungs after the first buckled one, where not AFTER_BUCKLED: at
#: N = 10242 a rung takes 7-9 minutes here, so that row stops at its first.
AFTER_BUCKLED_AT = {32: 0}
ACCEPT_GRAD = 1e-4
HERE = os.path.dirname(os.path.abspath(__file__))
CACHE = os.path.join(common.CACHE_DIR, "size_large")
JSON = os.path.join(HERE, "size_large.json")


def _rung_path(nu, cs, cb):
    return os.path.join(CACHE, f"nu{nu}-cs{cs:g}-cb{cb:g}-tol{TOL:g}-it{MAX_ITERATIONS}.npz")


def run_rung(mesh, nu, cs, cb, x0):
    """One rung (cached): returns (positions, record)."""
    x, rec = relax_cached(_rung_path(nu, cs, cb), mesh, cs, cb, x0, TOL, MAX_ITERATIONS)
    return x, dict(rec, W_far=far_share(x))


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
        if buckled_at is not None and k - buckled_at >= AFTER_BUCKLED_AT.get(nu, AFTER_BUCKLED):
            break
    return rungs


def _accepted(rec):
    """Converged, or stopped (STALLED or MAX_ITERATIONS) within ACCEPT_GRAD."""
    return rec["converged"] or rec["max_grad"] <= ACCEPT_GRAD


def _g(v):
    return f"{v:.4g}"


def report(results):
    lines = ["# Large N: does the shell buckle for R/sigma >> 1?", "",
             "Question: does the shell buckle at all for R/sigma >> 1?", "",
             "Command: `python studies/size_large/run.py` (protocol in its docstring): "
             "paper's mean spring length L0 = 0.1001 sigma; per C_s row a down "
             f"continuation on C_b = {', '.join(f'{c:g}' for c in LADDER)} from the "
             "perturbed sphere at the top, stopping "
             f"{AFTER_BUCKLED} rungs after the first buckled one (N = 10242: at it); float64 L-BFGS, "
             f"tol {TOL:g}, at most {MAX_ITERATIONS} iterations per rung.", ""]
    for r in results:
        lines += [f"## N = {r['N']} (nu = {r['nu']}), R/sigma = {r['R']:.3f}", "",
                  "| C_s | C_b | class | H/R | contact | contact radius | E_s | E_b | W | "
                  "W share off contact | E_tot | status | max abs grad | iterations | wall s |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for cs, rungs in r["rows"].items():
            for x in rungs:
                cls = x["shape_class"] + (f" (k={x['ridges']})" if x["ridges"] else "")
                lines.append(
                    f"| {x['C_s']:g} | {x['C_b']:g} | {cls} | {x['H_over_R']:.4f} | "
                    f"{x['contact']} ({x['n_contact']} beads) | {x['contact_radius']:.3f} | "
                    f"{_g(x['E_s'])} | {_g(x['E_b'])} | {_g(x['W'])} | {x['W_far']:.2f} | "
                    f"{_g(x['E_tot'])} | "
                    f"{x['status']} | {x['max_grad']:.2g} | {x['iterations']} | "
                    f"{x['seconds']:.0f} |")
        lines.append("")
        lines.append("Snap (largest C_b of the ladder at which the row is buckled): " + ", ".join(
            f"C_s = {cs}: {_snap(rungs)}" for cs, rungs in r["rows"].items()) + ".")
        lines.append("")
    common.write_markdown(os.path.join(HERE, "report.md"), lines)


def _snap(rungs):
    b = [x["C_b"] for x in rungs if x["shape_class"] in ("c", "d") and _accepted(x)]
    return f"{max(b):g}" if b else "none on the ladder"


def main(jobs):
    results = []
    if os.path.exists(JSON):
        with open(JSON) as f:
            results = [r for r in json.load(f) if r["nu"] not in jobs]
    for nu, rows in jobs.items():
        mesh = paper_spacing_mesh(nu)
        entry = dict(nu=nu, N=mesh.n_beads, R=float(mesh.radius), rows={})
        results.append(entry)
        results.sort(key=lambda r: r["N"])

        def save(rungs, cs):
            entry["rows"][f"{cs:g}"] = list(rungs)
            with open(JSON, "w") as f:
                json.dump(results, f, indent=1)
            report(results)

        for cs in rows:
            print(f"nu={nu} N={mesh.n_beads} C_s={cs:g} ...", flush=True)
            run_row(mesh, nu, cs, lambda rungs, cs=cs: (save(rungs, cs), print(
                "  ", {k: rungs[-1][k] for k in ("C_b", "shape_class", "H_over_R", "status",
                                                 "iterations", "seconds")}, flush=True)))


if __name__ == "__main__":
    jobs = {}
    for arg in sys.argv[1:] or [str(nu) for nu in NUS]:
        nu, _, cs = arg.partition(":")
        jobs[int(nu)] = tuple(float(c) for c in cs.split(",")) if cs else ROWS
    main(jobs)
