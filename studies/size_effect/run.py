"""How does the buckling transition move with the number of beads N, at the
paper's spring length?

    python studies/size_effect/run.py [nu ...]   # writes report.md, size_effect.json and .png

Run time: about 46 minutes for the five meshes (wall times below).

Meshes nu = 4, 6, 9, 12, 16 (N = 162, 362, 812, 1442, 2562) at the paper's
*mean spring length* L0 = 0.1001 sigma, so the radius grows with N: R = 0.75
sigma * L0(nu=9) / L0(nu) per unit radius (R = 0.34 ... 1.33 sigma). C_s, C_b
and eps are the same for every N, so the 2D Young's modulus C_s/L0^2, the
bending rigidity C_b and the adhesion energy per area eps N / (4 pi R^2) are
the same too (docs/model.md); what changes is the size: R/sigma, and with it
the Foppl-von Karman number Y R^2 / kappa ~ N C_s / C_b and the adhesion
number w R^2 / kappa ~ N / C_b. For a shell much larger than sigma and L0
those two numbers alone would fix the shape, so the bending constant at which
it buckles would grow like N at a fixed C_s (the "scaled" columns divide C_b
by N/812 to test that).

Protocol (per N, C_s rows 40, 57, 80, 160, 320, 640: a factor 2 apart, and
57 = 40 sqrt 2 inside the bracket the rows 40 ... 320 gave at every N up to
1442, 640 above the last continuous row of N = 2562):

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
   * on down below the snap, to (1 - PAST) C_b_snap = 0.8 C_b_snap: the
     state the disc snaps into can be a shallow ring that unbuckles one step
     above the snap, while a deeper ring, reached a little below, lives on to
     well above it (``sweep``'s docstring, C_s = 300 on the paper's mesh:
     shallow ring to 4.5, deep ring to 5.7, snap at 4.0); the transition is
     where the disc meets the lowest buckled state, so the up branch starts
     from the deep one, as ``sweep``'s "up" protocol starts at the bottom of
     its axis.
   * up: from the lowest state of the down branch, and from a fresh
     relaxation (perturbed sphere) at the same C_b, each continued upward in
     the same steps until it is no longer buckled (at most MAX_UP steps above
     the snap); at each C_b the up branch is
     the buckled one of the two, the lower in E_tot if both are (the rule of
     ``sweep``'s "up" protocol). The largest C_b at which it is buckled is the
     end of the buckled branch C_b_end. A chain that is no longer buckled but
     still differs from the disc (H/R more than 1e-3 deeper: a flat-bottomed
     class-b state) is followed FOLLOW_FLAT (3) steps further, to see whether
     it rejoins the disc; it often does not (N = 362, C_s = 80; N = 812,
     C_s = 160, 320): the ring flattens into a deeper class-b state, which on
     those rows has a five-fold bead of the icosphere at the centre of its
     contact (the "5-fold offset" column; the disc's nearest one is 3-5 L0
     away), a lattice-defect minimum rather than a shape of the continuum
     shell.
   * disc: the disc branch above C_b_hi, continued upward from the coarse disc
     on the same steps, so both branches are known on one axis from C_b_snap
     to the end of the buckled branch.
   ``transition.branch_transition`` on that axis gives coexistence, C_b* and
   the jumps; ``transition.critical_point`` over the rows gives the bracket
   (largest continuous row below the first discontinuous one, first
   discontinuous row) and, where at least two rows have a located C_b*, the
   mean-field fit.

Two readings of the branches: *by class* (the package's definition, disc
class a/b against buckled class c/d) and *by H/R* (``by_class=False``: any
two converged states more than 1e-3 apart in H/R). They differ where the
down branch turns into a shallow ring or polygon continuously and a deeper
ring, reached from below or from a fresh start, coexists with it (N = 1442,
C_s = 320); the report gives both, with the bound on C_b* where the crossing
is off the grid. The "H/R jump at the snap" column compares the down branch's
change at the snap with the disc's own change over the step above it: about
equal (ratio ~1) where the shape changes continuously.

Why this fine stage (the first version, in git history, did both branches of
``phase_diagrams`` on 16 equal steps from C_b_s - 0.5 to 1.5 C_b_s + 0.5 with
C_b_s from an unscaled coarse axis, and its cache was lost): its C_b* was
located in 3 of 20 rows and its brackets were not monotonic in N ((80, 160),
(40, 80), (160, 320), below 40). Its window was fixed relative to the snap,
so where the buckled branch outlives 1.5 C_b_s the crossing was outside it;
its steps were 13 % of C_b on the small meshes and its coarse axis stopped
at C_b = 20, below the snap of every row at N = 2562 (the extra axis then
had steps of 5-10). Here the axis is scaled with N and runs from below the
snap to wherever the buckled branch ends, found by following it.

Wall times (2 shared cores, one thread, runs resumed from the cache as rows
were added): N = 162 ... 1442 about 21 minutes together, N = 2562 about 25
(14 for the rows 40-320, 470 s of it the coarse stage; 11 for 57 and 640).

Chunks and points are cached in ``studies/.cache/size_effect`` (git-ignored)
so an interrupted run resumes, and the report is rewritten after every N.
"""

import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np
from common import far_share, paper_spacing_mesh, relax_cached  # noqa: E402

from adhesive_shell.observables import classify
from adhesive_shell.sweep import phase_diagrams
from adhesive_shell.transition import DIFFER_H, branch_transition, critical_point

NUS = (4, 6, 9, 12, 16)
#: C_s rows, in groups: one coarse sweep each (its cache key holds the group).
CS_GROUPS = ((40.0, 80.0, 160.0, 320.0), (57.0, 640.0))
CS = tuple(sorted(c for g in CS_GROUPS for c in g))
CB_COARSE = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0, 15.0, 20.0)
CB_EXTRA = (25.0, 30.0, 40.0, 50.0, 60.0)
N_REF = 812
FINE_REL = 0.05
MIN_FINE = 4
MAX_UP = 24
FOLLOW_FLAT = 3
PAST = 0.2
TOL = 1e-6
MAX_ITERATIONS = 30000
FINE_VERSION = 1
HERE = os.path.dirname(os.path.abspath(__file__))
CACHE = os.path.join(common.CACHE_DIR, "size_effect")
JSON = os.path.join(HERE, "size_effect.json")
FIELDS = ("H_over_R", "Delta", "E_s", "E_b", "W", "E_tot")


def scaled_axis(values, n):
    """C_b values scaled by N / N_REF (rounded to 4 significant digits)."""
    return tuple(float(f"{v * n / N_REF:.4g}") for v in values)


def _buckled(rec):
    return rec["converged"] and rec["shape_class"] in ("c", "d")


def defect_offset(x, mesh):
    """Distance (in L0) from the contact's axis (the mean xy of the beads in
    contact) to the nearest five-fold bead: 0 when a disclination of the
    icosphere sits at the centre of the contact."""
    x = np.asarray(x, dtype=np.float64)
    degree = np.bincount(np.asarray(mesh.edges).ravel(), minlength=len(x))
    contact = classify(x, mesh, 1.0)[2]["contact"]["mask"]
    if not contact.any():
        return None
    rxy = np.linalg.norm(x[:, :2] - x[contact, :2].mean(axis=0), axis=1)
    return float(rxy[degree == 5].min() / mesh.mean_spring_length)


def relax_point(mesh, nu, cs, chain, cb, x0):
    """One fine point, cached by mesh, row, chain and C_b: (positions, record)."""
    return relax_cached(os.path.join(
        CACHE, "fine", f"v{FINE_VERSION}-nu{nu}-cs{cs:g}-{chain}-cb{cb:.6g}.npz"), mesh, cs, cb, x0,
        TOL, MAX_ITERATIONS)


def _differs(rec, disc):
    """Whether an up-chain state is still another state than the disc branch's
    at the same C_b: buckled (class c or d), or its H/R more than DIFFER_H
    from the disc's (a buckled branch can flatten into a deep class-b state,
    centre lift below the ring threshold, before it rejoins the disc)."""
    return rec["shape_class"] in ("c", "d") or (
        disc is not None and abs(rec["H_over_R"] - disc["H_over_R"]) > DIFFER_H)


def _envelope(recs, disc):
    """The up branch at one C_b from its chains' records: one that differs from
    the disc first (buckled, or deeper), then a converged one, then the lower
    E_tot (the rule of ``sweep._buckled_envelope``, with "differs" for
    "buckled")."""
    def rank(r):
        return (2 * _differs(r, disc) + r["converged"], -r["E_tot"])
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
    x_down = {}
    for k in range(n - 1, -n - 1, -1):
        if g(k) <= 0:
            break
        x, rec = relax_point(mesh, nu, cs, "down", g(k), x)
        down[k], x_down[k] = rec, x
        if _buckled(rec):
            k_snap = k
            break
    if k_snap is None:
        out["note"] = "the fine down branch did not buckle down to C_b = " + f"{g(min(down)):g}"
        return out
    out["snap"] = g(k_snap)
    # The jump of the down branch at the snap, against the disc's own change per
    # step just above it: a discontinuity that does not need the coexistence
    # range to be resolved.
    h_above = [down[k]["H_over_R"] if k in down else float(row["H_over_R"][i_lo + 1])
               for k in (k_snap + 1, k_snap + 2)]
    out["snap_jump_H"] = down[k_snap]["H_over_R"] - h_above[0]
    out["W_far"] = far_share(x_down.get(k_snap + 1, positions[i_lo + 1]))
    out["disc_step_H"] = h_above[0] - h_above[1] if k_snap + 2 <= n else None
    # On below the snap, to the buckled states the up branch starts from.
    k_bot = k_snap
    while g(k_bot - 1) >= (1 - PAST) * g(k_snap) and g(k_bot - 1) > 0:
        k_bot -= 1
        x, down[k_bot] = relax_point(mesh, nu, cs, "down", g(k_bot), x)
    x_fresh, rec_fresh = relax_point(mesh, nu, cs, "fresh", g(k_bot), None)
    chains = {"deep": x, "fresh": x_fresh}
    up = {k_bot: _envelope({"deep": down[k_bot], "fresh": rec_fresh}, None)}
    alive = {"deep": True, "fresh": _buckled(rec_fresh)}
    flat = {"deep": 0, "fresh": 0}  # steps each chain has been unbuckled but deeper
    x_disc, k_top = positions[i_lo + 1], k_bot
    for k in range(k_bot + 1, k_snap + 1 + MAX_UP):
        if not any(alive.values()):
            break
        if k >= n:
            x_disc, down[k] = relax_point(mesh, nu, cs, "disc", g(k), x_disc)
            x_down[k] = x_disc
        disc = down[k] if k > k_snap else None  # at and below the snap there is no disc
        recs = {}
        for name in [c for c in chains if alive[c]]:
            chains[name], recs[name] = relax_point(mesh, nu, cs, "up-" + name, g(k), chains[name])
            flat[name] = 0 if recs[name]["shape_class"] in ("c", "d") else flat[name] + 1
            alive[name] = _differs(recs[name], disc) and flat[name] <= FOLLOW_FLAT
        up[k] = _envelope(recs, disc)
        k_top = k
    if any(alive.values()) or max(flat.values()) > FOLLOW_FLAT:
        out["note"] = (f"the up branch still differs from the disc at C_b = {g(k_top):g} "
                       "(followed no further)")
    ks = list(range(k_bot, k_top + 1))
    cb = np.array([g(k) for k in ks])
    branch = {}
    for name, recs in (("down", down), ("up", up)):
        branch[name] = {f: np.array([recs[k][f] for k in ks]) for f in FIELDS}
        branch[name]["converged"] = np.array([recs[k]["converged"] for k in ks])
        branch[name]["shape_class"] = np.array([recs[k]["shape_class"] for k in ks])
    if len(ks) > 1:
        t = branch_transition(cb, branch["down"], branch["up"])
        # By H/R: below the snap too, where the down branch can be a shallow
        # ring or polygon continuous with the disc and the up branch a deeper
        # ring (N = 1442, C_s = 320: H/R 0.097 against 0.145 at C_b = 9.77).
        t_follow = branch_transition(cb, branch["down"], branch["up"], by_class=False)
    else:
        t = t_follow = out["transition"]
    ends = [up[k]["C_b"] for k in ks if _buckled(up[k])]
    ends_follow = [up[k]["C_b"] for k in ks if k > k_snap and _differs(up[k], down[k])]
    out["cb_star_bound"] = _cb_star_bound(t, cb, branch, out["snap"])
    k_end = max((k for k in ks if _buckled(up[k])), default=None)
    out["dE_end"] = (None if k_end is None or k_end <= k_snap else
                     down[k_end]["E_tot"] - up[k_end]["E_tot"])
    out.update(end=max(ends) if ends else None, transition=t, points=[
        dict(C_b=g(k), down={f: down[k][f] for f in ("shape_class", "ridges", "H_over_R", "E_tot",
                                                      "converged", "status")},
             up={f: up[k][f] for f in ("shape_class", "ridges", "H_over_R", "E_tot", "converged",
                                       "status", "start")}) for k in ks])
    out["follow"] = dict(end=max(ends_follow) if ends_follow else None, **{
        k: t_follow[k] for k in ("discontinuous", "coexistence", "cb_star", "reason")},
        jump_H=None if t_follow["jumps"] is None else t_follow["jumps"]["H_over_R"])
    out["transition_follow"] = t_follow
    out["defect_offset"] = dict(C_b=g(k_top), disc=defect_offset(x_down[k_top], mesh),
                                up=defect_offset(chains[up[k_top]["start"]], mesh)
                                if up[k_top]["start"] in chains else None)
    out["buckled_class"] = down[k_snap]["shape_class"] + (
        f"{down[k_snap]['ridges']}" if down[k_snap]["ridges"] else "")
    return out


def _cb_star_bound(t, cb, branch, snap):
    """Where C_b* (by class) must lie when the E_tot crossing is not on the
    grid: (snap, first coexisting C_b) when the disc is already the lower
    there, (last coexisting C_b, None) when the buckled branch is still the
    lower where it ends; None otherwise."""
    if t["cb_star"] is not None or t["coexistence"] is None:
        return None
    dE = branch["down"]["E_tot"] - branch["up"]["E_tot"]
    lo, hi = t["coexistence"]
    if dE[cb == lo][0] < 0:
        return (snap, lo)
    if dE[cb == hi][0] > 0:
        return (hi, None)
    return None


def run_one(nu):
    mesh = paper_spacing_mesh(nu)
    n_beads = mesh.n_beads
    t0 = time.perf_counter()
    cb_coarse = scaled_axis(CB_COARSE, n_beads)
    cb_extra = scaled_axis(CB_EXTRA, n_beads)
    coarse_rows = {}
    for group in CS_GROUPS:  # one sweep per group, so that adding a group keeps the cache
        coarse = phase_diagrams(group, cb_coarse, ("down",), mesh=mesh,
                                max_iterations=MAX_ITERATIONS, tol=TOL, keep_positions=True,
                                out_dir=CACHE)["down"]
        top = [cs for i, cs in enumerate(group) if coarse["shape_class"][i, -1] in ("c", "d")]
        extra = None
        if top:
            extra = phase_diagrams(top, cb_extra, ("down",), mesh=mesh,
                                   max_iterations=MAX_ITERATIONS, tol=TOL, keep_positions=True,
                                   out_dir=CACHE)["down"]
        for i, cs in enumerate(group):
            axis = np.asarray(cb_coarse)
            data = {k: coarse[k][i] for k in ("converged", "shape_class", "H_over_R")}
            pos = coarse.positions[i]
            if cs in top:
                k = top.index(cs)
                axis = np.concatenate([axis, cb_extra])
                data = {f: np.concatenate([data[f], extra[f][k]]) for f in data}
                pos = np.concatenate([pos, extra.positions[k]])
            coarse_rows[cs] = axis, data, pos
    rows, transitions, follows = [], [], []
    for cs in CS:
        axis, data, pos = coarse_rows[cs]
        buckled = data["converged"] & np.isin(data["shape_class"], ["c", "d"])
        row = dict(C_s=cs, buckles=bool(buckled.any()), snap_coarse=None,
                   H_coarse_min_cb=float(data["H_over_R"][0]),
                   coarse_converged=int(data["converged"].sum()),
                   coarse_points=int(data["converged"].size))
        t = dict(discontinuous=False, cb_star=None, jumps=None, coexistence=None)
        t_follow = t
        if buckled.any():
            f = fine_row(mesh, nu, cs, axis, data, pos)
            t = f.pop("transition")
            t_follow = f.pop("transition_follow", t)
            row.update(f)
        row.update(discontinuous=t["discontinuous"], coexistence=t["coexistence"],
                   cb_star=t["cb_star"], reason=t.get("reason"),
                   jump_H=None if t["jumps"] is None else t["jumps"]["H_over_R"])
        rows.append(row)
        transitions.append(t)
        follows.append(t_follow)
        print(f"  C_s={cs:g}: snap {row.get('snap')} end {row.get('end')} "
              f"C_b* {row['cb_star']} disc {row['discontinuous']} follow {row.get('follow')} "
              f"{row.get('note') or ''}", flush=True)
    crit = critical_point(np.asarray(CS), transitions)
    crit_follow = critical_point(np.asarray(CS), follows)
    return dict(nu=nu, N=n_beads, R=float(mesh.radius), L0=mesh.mean_spring_length,
                cb_coarse=list(cb_coarse), rows=rows, critical=crit, critical_follow=crit_follow,
                seconds=time.perf_counter() - t0)


def _f(v, digits=3):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.{digits}g}" if isinstance(v, float) else str(v)


def _strip(points, side):
    """One letter per fine point (class; lower case = converged, '?' = not)."""
    return "".join(p[side]["shape_class"] if p[side]["converged"] else "?" for p in points)


def _star(x):
    """C_b* by class, or the interval it must lie in (``_cb_star_bound``)."""
    b = x.get("cb_star_bound")
    if x["cb_star"] is not None or not b:
        return _f(x["cb_star"], 4)
    return f"in ({b[0]:.4g}, {b[1]:.4g})" if b[1] is not None else f"> {b[0]:.4g}"


def _bracket(c, buckles):
    if c["bracket"] is None:
        return "none discontinuous" if buckles else "-"
    return f"({_f(c['bracket'][0])}, {_f(c['bracket'][1])})"


def report(results):
    lines = ["# Size effect: the buckling transition against N", "",
             "Question: how does the buckling transition move with the number of beads N, at "
             "the paper's spring length?", "",
             "Command: `python studies/size_effect/run.py` (protocol in its docstring). "
             "Mean spring length fixed at the paper's L0 = 0.1001 sigma, so R grows with N; "
             f"C_s rows {', '.join(f'{c:g}' for c in CS)}; coarse down branch on C_b = "
             f"({', '.join(f'{c:g}' for c in CB_COARSE)}) x N/{N_REF}; fine down, up and disc "
             f"continuations in steps of at most {FINE_REL:.0%} of C_b from the snap to where "
             f"the up branch rejoins the disc; float64 L-BFGS, tol {TOL:g}, at most "
             f"{MAX_ITERATIONS} iterations per point.", "",
             "Two readings of the same branches: *by class* (`branch_transition`, the "
             "package's definition: coexistence only where one branch is class a/b and the "
             "other c/d) and *by H/R* (`by_class=False`: wherever the down branch and the up "
             "branch, both converged, differ in H/R by more than 1e-3, whatever their "
             "classes; this also counts a shallow ring against a deeper one below the snap, "
             "and a disc against a disc with a five-fold bead at its centre).", "",
             "| N | R/sigma | buckles (rows) | discontinuous rows, by class / by H/R | "
             "C_s,c bracket by class | C_s,c bracket by H/R | C_s,c fit (by H/R) | "
             "C_b,c fit (by H/R) | coarse converged | wall s (this run; cached points load at once) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        c, cf = r["critical"], r["critical_follow"]
        buck = [f"{x['C_s']:g}" for x in r["rows"] if x["buckles"]]
        disc = [f"{x['C_s']:g}" for x in r["rows"] if x["discontinuous"]]
        discf = [f"{x['C_s']:g}" for x in r["rows"] if (x.get("follow") or {}).get("discontinuous")]
        fit = "-" if not np.isfinite(cf["C_s"]) else f"{cf['C_s']:.0f} ± {_f(cf['C_s_std'], 2)}"
        cbf = "-" if not np.isfinite(cf["C_b"]) else f"{cf['C_b']:.3g} ± {_f(cf['C_b_std'], 2)}"
        conv = (sum(x["coarse_converged"] for x in r["rows"]),
                sum(x["coarse_points"] for x in r["rows"]))
        lines.append(f"| {r['N']} | {r['R']:.3f} | {', '.join(buck) or 'none'} | "
                     f"{', '.join(disc) or 'none'} / {', '.join(discf) or 'none'} | "
                     f"{_bracket(c, buck)} | {_bracket(cf, buck)} | {fit} | {cbf} | "
                     f"{conv[0]}/{conv[1]} | {r['seconds']:.0f} |")
    lines += ["", "\"buckles\": C_s rows with a converged buckled state (class c or d) on the "
              "coarse down branch. Bracket: (largest continuous row below the first "
              "discontinuous one, first discontinuous row). Fit: `transition.critical_point` "
              "(mean-field jump(H/R)^2 linear in C_s over the three smallest located rows; "
              "with two rows no error).", "",
              "Per row: coarse snap and refined snap C_b_snap of the down branch (disc -> "
              "buckled), the class the disc snaps into (c ring, dk polygon with k ridges), "
              "the fine step, the jump of H/R of the down branch at the snap against the "
              "disc's own change over the step above it; end of the up branch (largest C_b where it is class c/d / where "
              "it still differs from the disc), coexistence and C_b* (E_tot crossing) and "
              "the H/R jump there, by class / by H/R; \"scaled\" = C_b_snap x 812/N; "
              "5-fold offset: distance in L0 from the contact's axis to the nearest five-fold "
              "bead (0: a disclination at the centre of the contact) for the disc and the up "
              "branch at the last C_b followed; the "
              "classes of the fine points, down / up, one letter per C_b from C_b_snap up "
              "(? = not converged); E_disc - E_up at C_b_end: > 0 means the buckled (class "
              "c/d) branch is still the lower one where it ends, so by class C_b* is not "
              "located (the branch goes on as a deeper class-b state); C_b* \"in (a, b)\": not "
              "on the grid, but the disc is already the lower at the first coexisting C_b b, "
              "so C_b* lies between the snap and b; \"> b\": the buckled branch is still the "
              "lower where it ends (b); W share off contact: the share of the adhesion energy "
              "W carried by beads above the well (not in contact), for the disc one step "
              "above the snap:", "",
              "| N | C_s | coarse snap | C_b_snap | snaps into | step | H/R jump at the snap / "
              "disc's change per step | C_b_end | "
              "coexistence (by H/R) | C_b* | jump H/R | C_b_snap x 812/N | "
              "5-fold offset, disc / up | classes down / up | E_disc - E_up at C_b_end | "
              "W share off contact | note |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        for x in r["rows"]:
            pts = x.get("points") or []
            fo = x.get("follow") or {}
            co = fo.get("coexistence")
            strip = f"{_strip(pts, 'down')} / {_strip(pts, 'up')}" if pts else "-"
            scaled = None if x.get("snap") is None else x["snap"] * N_REF / r["N"]
            d = x.get("defect_offset")
            off = "-" if not d else f"{_f(d['disc'], 2)} / {_f(d['up'], 2)} (C_b {d['C_b']:.4g})"
            lines.append(
                f"| {r['N']} | {x['C_s']:g} | {_f(x.get('snap_coarse'))} | {_f(x.get('snap'), 4)} | "
                f"{x.get('buckled_class') or '-'} | {_f(x.get('delta'))} | "
                f"{_f(x.get('snap_jump_H'), 2)} / {_f(x.get('disc_step_H'), 2)} | "
                f"{_f(x.get('end'), 4)} / {_f(fo.get('end'), 4)} | "
                f"{'-' if co is None else f'[{co[0]:.4g}, {co[1]:.4g}]'} | "
                f"{_star(x)} / {_f(fo.get('cb_star'), 4)} | "
                f"{_f(x['jump_H'])} / {_f(fo.get('jump_H'))} | {_f(scaled)} | {off} | {strip} | "
                f"{_f(x.get('dE_end'))} | {_f(x.get('W_far'), 2)} | {x.get('note') or ''} |")
    lines += ["", f"H/R of the coarse down branch at its smallest C_b (0.5 x N/{N_REF}):", "",
              "| N | smallest C_b | " + " | ".join(f"C_s={c:g}" for c in CS) + " |",
              "|---|---|" + "---|" * len(CS)]
    for r in results:
        lines.append(f"| {r['N']} | {r['cb_coarse'][0]:g} | " + " | ".join(
            f"{x['H_coarse_min_cb']:.3f}" for x in r["rows"]) + " |")
    lines += ["", "![size effect](size_effect.png)"]
    common.write_markdown(os.path.join(HERE, "report.md"), lines)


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
        end = [(x["C_s"], x["follow"]["end"]) for x in r["rows"]
               if (x.get("follow") or {}).get("end") is not None]
        if end:
            axes[0].plot(*zip(*end), "v--", color=col, ms=5)
        star = [(x["C_s"], x["follow"]["cb_star"]) for x in r["rows"]
                if (x.get("follow") or {}).get("cb_star") is not None]
        if star:
            axes[0].plot(*zip(*star), "*", ms=12, color=col, mec="k")
        axes[1].plot([c for c, _ in snap], [v * s for _, v in snap], "o-", color=col,
                     label=f"N={r['N']}")
        for cs, v in star:
            axes[1].plot(cs, v * s, "*", ms=12, color=col, mec="k")
    axes[0].set(xscale="log", yscale="log", xlabel="C_s / eps", ylabel="C_b / eps",
                title="snap of the disc (o), end of up branch (v), C_b* by H/R (*)")
    axes[1].set(xscale="log", yscale="log", xlabel="C_s / eps",
                ylabel=f"C_b x {N_REF}/N", title="the same scaled by N: snap (o), C_b* (*)")
    for ax in axes:
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = os.path.join(HERE, "size_effect.png")
    fig.savefig(path, dpi=120)
    print("wrote", path)


def main(nus):
    results = []
    if os.path.exists(JSON):
        with open(JSON) as f:
            results = [r for r in json.load(f) if r["nu"] not in nus and "critical_follow" in r]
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
