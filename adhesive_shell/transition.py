"""The buckling transition from two continuation branches (docs/guide/phase-diagrams.md).

Contract
--------
``branch_transition(cb, down, up)`` takes one C_s row of the "down" and "up"
protocols (dicts of (B,) arrays on the same C_b axis) and returns the
coexistence range, the transition C_b* and the jumps there.
``critical_point(rows)`` estimates where the jump vanishes from several rows.

Definitions:

* The two branches *coexist* at a C_b when both converged there, one is
  unbuckled (class a or b: a stiff shell's flattened bottom can be shallower
  than the sphere/disc threshold) and the other buckled (class c or d), and
  their H/R differ by
  more than ``DIFFER_H`` (1e-3). The class condition is what makes this the
  *buckling* transition the paper describes (between shapes b and c): two
  discs can also differ, e.g. when a shell that rolled while buckled
  unbuckles with its contact on a five-fold defect instead of six-fold lattice
  (seen at C_s = 300 on the "up" branch), and that is not buckling. The
  coexistence range is [min, max] of the C_b where they coexist.
  ``branch_transition(..., by_class=False)`` drops the class condition (both
  converged, H/R differing by more than ``DIFFER_H``): for branches each
  followed by continuation, where a ring can flatten into a deeper class-b
  state before it rejoins the disc, or a shallow ring continuous with the
  disc can coexist with a deeper one (``studies/size_effect/run.py``).
* The transition C_b* is where E_tot(down) - E_tot(up) changes sign inside the
  coexistence range, by linear interpolation between the neighbouring grid
  points (the crossing of the two free-energy branches). Where they cross more
  than once (several minima), the crossing with the largest H/R gap is taken.
* Jumps at C_b*: each observable of the up branch minus the down branch, both
  linearly interpolated to C_b*.
* The transition is discontinuous in a row when the branches differ somewhere;
  continuous otherwise.
* Critical point: mean-field scaling, jump(H/R)^2 linear in C_s near the
  critical point, fitted by least squares over the ``n_fit`` (default 3)
  rows of smallest C_s that have a located transition; C_s,c is where the fit
  reaches zero, with its standard error propagated from the fit covariance.
  C_b,c and (H/R)_c come from straight-line fits of C_b* and of the mean H/R
  at C_b* over the same rows, evaluated at C_s,c. Only the rows nearest the
  onset are fitted because the scaling is a near-critical law: on the paper's
  mesh the jump saturates and then varies non-monotonically above C_s ~ 300
  (different buckled minima), which a fit over every row would mistake for
  curvature of the law. ``bracket`` is model-free: the largest C_s below the
  fitted rows whose branches do not differ (continuous) and the smallest C_s
  whose branches do.
"""

from __future__ import annotations

import numpy as np

from . import checks

__all__ = ["DIFFER_H", "SAME_SHAPE", "SYMMETRY_TILT", "branch_transition",
           "coexistence_windows", "critical_point"]

DIFFER_H = 1e-3
#: Two states are one minimum when ``observables.shape_distance`` is below
#: this (sigma): continuations of one minimum agree to 1e-5 sigma or better
#: at tol 1e-6, distinct minima near the critical point differ by 0.01.
SAME_SHAPE = 1e-3
#: A window is a symmetry breaking when the two minima's ``observables.tilt``
#: differ by more than this. On the paper's shell at C_s = 300 the
#: axisymmetric discs and rings have tilt below 1e-6, the three-ridge
#: polygons 3e-5 to 4e-5, the lopsided rings the up branch is pushed into
#: 3e-4.
SYMMETRY_TILT = 1e-4
OBSERVABLES = ("H_over_R", "Delta", "E_s", "E_b", "W", "E_tot")


def _interp(cb, values, x, j):
    """Linear interpolation of values between grid points j and j + 1 at x."""
    t = (x - cb[j]) / (cb[j + 1] - cb[j])
    return float(values[j] + t * (values[j + 1] - values[j]))


def branch_transition(cb, down: dict, up: dict, by_class: bool = True) -> dict:
    """Coexistence and transition along one C_s row.

    Args:
      cb: (B,) increasing C_b values.
      down, up: dicts with (B,) arrays "H_over_R", "Delta", "E_s", "E_b", "W",
        "E_tot", "converged", "shape_class" for the two protocols.
      by_class: True (default): the branches coexist only where one is
        unbuckled (class a/b) and the other buckled (c/d), the module's
        definition. False: wherever both converged and their H/R differ by
        more than ``DIFFER_H``, whatever their classes: for branches that are
        each one continuation, where a buckled branch can flatten into a deep
        class-b state (centre lift below the ring threshold) before it
        rejoins the disc, which the class test would cut off.

    Returns:
      dict with ``discontinuous`` (bool), ``coexistence`` ((lo, hi) or None),
      ``cb_star`` (float or None), ``jumps`` (observable -> up minus down at
      C_b*, or None), ``H_at_transition`` (mean of the branches at C_b*), and
      ``reason`` when C_b* could not be located.
    """
    cb = checks.real_array(cb, "cb")
    if cb.ndim != 1 or cb.size < 1 or np.any(np.diff(cb) <= 0):
        raise ValueError(f"cb must be a 1-d strictly increasing array, got cb={cb.tolist()!r}")
    for name, branch in (("down", down), ("up", up)):
        if not isinstance(branch, dict):
            raise ValueError(f"{name} must be a dict of (B,) arrays, got {type(branch).__name__}")
        missing = [k for k in ("converged", "shape_class", "H_over_R", "E_tot") + OBSERVABLES
                   if k not in branch]
        if missing:
            raise ValueError(f"the {name} branch lacks {sorted(set(missing))}")
        bad = [k for k in set(("converged", "shape_class", "H_over_R", "E_tot") + OBSERVABLES)
               if np.shape(branch[k]) != cb.shape]
        if bad:
            raise ValueError(f"the {name} branch's {sorted(bad)} must have shape {cb.shape} "
                             "like cb")
    ok = np.asarray(down["converged"], bool) & np.asarray(up["converged"], bool)
    disc_d = np.isin(np.asarray(down["shape_class"]), ["a", "b"])
    disc_u = np.isin(np.asarray(up["shape_class"]), ["a", "b"])
    buckled_d = np.isin(np.asarray(down["shape_class"]), ["c", "d"])
    buckled_u = np.isin(np.asarray(up["shape_class"]), ["c", "d"])
    differ = ok & ((disc_d & buckled_u) | (buckled_d & disc_u)) if by_class else ok.copy()
    differ &= np.abs(np.asarray(up["H_over_R"]) - np.asarray(down["H_over_R"])) > DIFFER_H
    out = dict(discontinuous=bool(differ.any()), coexistence=None, cb_star=None, jumps=None,
               H_at_transition=None, reason=None)
    if not differ.any():
        out["reason"] = ("no C_b where one branch is unbuckled and the other buckled: "
                         "no coexistence on this grid" if by_class else
                         "the branches' H/R do not differ anywhere: no coexistence on this grid")
        return out
    out["coexistence"] = (float(cb[differ].min()), float(cb[differ].max()))
    dE = np.asarray(down["E_tot"]) - np.asarray(up["E_tot"])
    h_gap = np.abs(np.asarray(up["H_over_R"]) - np.asarray(down["H_over_R"]))
    crossings = [j for j in range(len(cb) - 1)
                 if differ[j] and differ[j + 1] and np.sign(dE[j]) != np.sign(dE[j + 1])]
    # Several minima can make the branches cross more than once (e.g. between
    # polygon states at small C_b); the buckling transition is the crossing
    # with the largest gap in H/R.
    crossing = max(crossings, key=lambda j: h_gap[j] + h_gap[j + 1]) if crossings else None
    if crossing is None:
        out["reason"] = ("E_tot of the branches does not cross inside the coexistence range "
                         "on this grid (refine C_b or widen it)")
        return out
    j = crossing
    x = float(cb[j] - dE[j] * (cb[j + 1] - cb[j]) / (dE[j + 1] - dE[j]))
    out["cb_star"] = x
    out["jumps"] = {name: _interp(cb, up[name], x, j) - _interp(cb, down[name], x, j)
                    for name in OBSERVABLES}
    out["H_at_transition"] = 0.5 * (_interp(cb, up["H_over_R"], x, j)
                                    + _interp(cb, down["H_over_R"], x, j))
    return out


def coexistence_windows(cb, down: dict, up: dict) -> list:
    """Every window of C_b where the two branches are two distinct states.

    Args:
      cb: (B,) increasing C_b.
      down, up: dicts of (B,) arrays with "converged", "shape_class",
        "H_over_R", "E_tot", "tilt", and in ``up`` "distance_to_down"
        (``observables.shape_distance`` between the two branches' states,
        sigma).

    Returns:
      one dict per maximal run of grid points where both converged and the
      distance exceeds ``SAME_SHAPE``: ``C_b`` (first, last), ``bracket``
      ((outside, first), (last, outside)): each end lies between the two,
      ``None`` outside the grid; where a branch's refined jump, ``jump_from``
      / ``jump_to``, lies inside an end's bracket, that end is the jump's
      narrower bracket and ``refined`` says so per end); ``kind``: "ring formation" where one branch
      is unbuckled (class a/b) and the other buckled (c/d) somewhere in the
      window, else "symmetry breaking" where their ``tilt`` differs by more
      than ``SYMMETRY_TILT``, else "other"; ``cb_star`` (E_tot crossing by
      linear interpolation, or None), ``max_H_gap`` and ``max_distance``.
      With the minimum check on, both branches' states are minima, so each
      window is one of coexisting minima.
    """
    cb = np.asarray(cb, dtype=float)
    if "distance_to_down" not in up:
        raise ValueError("coexistence_windows needs up['distance_to_down'] (a study computed "
                         "with positions: sweep.branches)")
    ok = np.asarray(down["converged"], bool) & np.asarray(up["converged"], bool)
    dist = np.asarray(up["distance_to_down"], float)
    differ = ok & (np.nan_to_num(dist, nan=0.0) > SAME_SHAPE)
    windows, j = [], 0
    while j < len(cb):
        if not differ[j]:
            j += 1
            continue
        k = j
        while k + 1 < len(cb) and differ[k + 1]:
            k += 1
        idx = np.arange(j, k + 1)
        cd, cu = np.asarray(down["shape_class"])[idx], np.asarray(up["shape_class"])[idx]
        ring = np.any((np.isin(cd, ["a", "b"]) & np.isin(cu, ["c", "d"]))
                      | (np.isin(cu, ["a", "b"]) & np.isin(cd, ["c", "d"])))
        dtilt = np.abs(np.asarray(up["tilt"])[idx] - np.asarray(down["tilt"])[idx])
        kind = ("ring formation" if ring else "symmetry breaking"
                if np.max(dtilt) > SYMMETRY_TILT else "other")
        dE = np.asarray(down["E_tot"])[idx] - np.asarray(up["E_tot"])[idx]
        star = None
        for m in range(len(idx) - 1):
            if np.sign(dE[m]) != np.sign(dE[m + 1]):
                c0, c1 = cb[idx[m]], cb[idx[m + 1]]
                star = float(c0 - dE[m] * (c1 - c0) / (dE[m + 1] - dE[m]))
        h_gap = np.abs(np.asarray(up["H_over_R"])[idx] - np.asarray(down["H_over_R"])[idx])
        ends = [[float(cb[j - 1]) if j > 0 else None, float(cb[j])],
                [float(cb[k]), float(cb[k + 1]) if k + 1 < len(cb) else None]]
        refined = [False, False]
        for end in range(2):
            lo, hi = ends[end]
            if lo is None or hi is None:
                continue
            for branch in (down, up):
                jumps = np.stack([np.asarray(branch.get("jump_from", np.full(len(cb), np.nan))),
                                  np.asarray(branch.get("jump_to", np.full(len(cb), np.nan)))], 1)
                for a, b in jumps[np.all(np.isfinite(jumps), axis=1)]:
                    a, b = sorted((float(a), float(b)))
                    if lo <= a and b <= hi and (b - a) < (ends[end][1] - ends[end][0]):
                        ends[end], refined[end] = [a, b], True
        windows.append(dict(
            C_b=(float(cb[j]), float(cb[k])),
            bracket=(tuple(ends[0]), tuple(ends[1])), refined=tuple(refined),
            kind=kind, cb_star=star, max_H_gap=float(h_gap.max()),
            max_distance=float(dist[idx].max())))
        j = k + 1
    return windows


def _line_fit(x, y):
    """Least-squares y = a x + b; returns (a, b, covariance 2x2)."""
    A = np.stack([x, np.ones_like(x)], axis=1)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    dof = max(len(x) - 2, 1)
    resid = y - A @ coef
    s2 = float(resid @ resid) / dof
    cov = s2 * np.linalg.inv(A.T @ A)
    return coef[0], coef[1], cov


def critical_point(cs, transitions, n_fit: int = 3) -> dict:
    """Estimate the critical point from per-row :func:`branch_transition` results.

    Args:
      cs: (S,) C_s values of the rows.
      transitions: list of S dicts from :func:`branch_transition`.
      n_fit: how many rows (those of smallest C_s with a located transition)
        the mean-field fit uses; at least 2.

    Returns:
      dict with ``C_s``, ``C_b``, ``H_over_R`` and their ``*_std``, ``rows``
      (the C_s fitted), ``bracket`` ((continuous C_s or None, discontinuous
      C_s) or None), and ``reason`` (and NaN values) when fewer than two rows
      have a located discontinuous transition. With exactly two rows the
      standard errors are not defined (NaN).
    """
    n_fit = checks.integer(n_fit, "n_fit", minimum=2)
    cs = checks.real_array(cs, "cs")
    if cs.ndim != 1 or len(transitions) != cs.size:
        raise ValueError(f"need one transition per C_s row: cs has shape {cs.shape}, "
                         f"transitions has {len(transitions)}")
    order = np.argsort(cs, kind="stable")
    located = [int(i) for i in order if transitions[i]["cb_star"] is not None
               and abs(transitions[i]["jumps"]["H_over_R"]) > 0]
    rows = located[:n_fit]
    nan = float("nan")
    out = dict(C_s=nan, C_b=nan, H_over_R=nan, C_s_std=nan, C_b_std=nan, H_over_R_std=nan,
               rows=[float(cs[i]) for i in rows], bracket=None, n_fit=n_fit, reason=None)
    discontinuous = [int(i) for i in order if transitions[i]["discontinuous"]]
    if discontinuous:
        first = cs[discontinuous[0]]
        below = [cs[i] for i in order if cs[i] < first and not transitions[i]["discontinuous"]]
        out["bracket"] = (float(max(below)) if below else None, float(first))
    if len(rows) < 2:
        out["reason"] = (f"need at least two C_s rows with a located discontinuous transition, "
                         f"have {len(rows)}")
        return out
    x = cs[rows]
    jump2 = np.array([transitions[i]["jumps"]["H_over_R"] ** 2 for i in rows])
    a, b, cov = _line_fit(x, jump2)
    if a <= 0:
        out["reason"] = "the H/R jump does not shrink as C_s decreases: no critical point below"
        return out
    cs_c = -b / a
    # d(cs_c) = [b / a^2, -1 / a] . d(a, b)
    grad = np.array([b / a ** 2, -1 / a])
    out["C_s"], out["C_s_std"] = float(cs_c), float(np.sqrt(grad @ cov @ grad))
    for key, values in (("C_b", [transitions[i]["cb_star"] for i in rows]),
                        ("H_over_R", [transitions[i]["H_at_transition"] for i in rows])):
        sa, sb, scov = _line_fit(x, np.asarray(values))
        out[key] = float(sa * cs_c + sb)
        g = np.array([cs_c, 1.0])
        var = g @ scov @ g + (sa * out["C_s_std"]) ** 2
        out[key + "_std"] = float(np.sqrt(var))
    if len(rows) == 2:
        for key in ("C_s_std", "C_b_std", "H_over_R_std"):
            out[key] = nan
    return out
