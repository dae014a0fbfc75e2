"""Do the fit's 95% intervals contain the truth 95% of the time?

    python studies/interval_coverage/run.py --nu 5 --draws 100    # ~20 min
    python studies/interval_coverage/run.py --nu 9 --draws 30     # ~25 min
    python studies/interval_coverage/run.py --report              # the report from the cache

Run time: the report records each case's median fit time; the whole run is
about draws x cases x that. Each case's fits go to
studies/.cache/interval_coverage/ as they finish (a killed run keeps them;
run it again to go on), and the report is written from that cache.

Method: for each case (mesh nu, true (C_s, C_b)), relax the shape at the true
constants (plain L-BFGS to 1e-9 from the seeded start, as
studies/fit_recovery), then for draws d = 0 .. D-1 sample a cloud of M = 400
points on its triangles with 1e-3 sigma noise, a random rotation about z and
an x/y shift (``fitting.sample_cloud``, rng seed 1000 + d: a new draw of
everything, the points, the pose and the noise), and fit it with the
defaults (the profile on) from one start at the truth itself. The start is
the truth on purpose: the question is whether the reported uncertainty is
right where the fit found the target's minimum, not whether it finds it
(studies/fit_recovery asks that). Reported per case and constant: the share
of draws whose 95% profile interval contains the truth, with its binomial
95% range, and the same for the Gauss-Newton interval fit +- 1.96 std (in log
C, as ``cov_log``); the mean and spread of the Gauss-Newton errors in
standard errors, z = (log C_fit - log C_true) / sqrt(cov_log), which are
N(0, 1) where the error bars are right; and the share of draws whose joint
chi^2 = dlog^T cov_log^-1 dlog is below 5.99 (the 95% point of chi^2 with 2
degrees of freedom).
"""

import argparse
import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np

import adhesive_shell as a
from adhesive_shell.fitting import _agrees_with_profile, fit, sample_cloud
from adhesive_shell.implicit import equilibrium

HERE = os.path.dirname(os.path.abspath(__file__))
CACHE = os.path.join(common.CACHE_DIR, "interval_coverage")
#: (nu, C_s, C_b): a disc and a ring on the coarse mesh (studies/fit_recovery's
#: classes b and c there), and on the paper's mesh (Figure 2's (b) and (c));
#: on both, a stiff, nearly spherical shell (class a), whose constants the
#: shape pins only loosely (on the coarse mesh the fit reports them not
#: identified: docs/guide/fitting.md).
CASES = {5: [(100.0, 4.0), (50.0, 2.0), (1000.0, 1000.0)],
         9: [(150.0, 9.0), (150.0, 2.0), (1000.0, 1000.0)]}
SEED0 = 1000


def case_path(nu, cs, cb):
    return os.path.join(CACHE, f"nu{nu}_cs{cs:g}_cb{cb:g}.json")


def load(path):
    if not os.path.exists(path):
        return {}
    with open(path) as f:
        return {int(k): v for k, v in json.load(f).items()}


def save(path, records):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump({str(k): v for k, v in sorted(records.items())}, f, indent=1)
    os.replace(tmp, path)


def run_case(nu, cs, cb, draws):
    """Fit the draws not yet in the cache; returns every cached draw."""
    path = case_path(nu, cs, cb)
    records = load(path)
    todo = [d for d in range(draws) if d not in records]
    if not todo:
        return records
    mesh = a.icosphere(nu, 0.75)
    x, ok = equilibrium(a.Params.create(cs, cb), mesh, tol=1e-9, precondition="none")
    assert bool(ok), f"the target ({cs}, {cb}) on nu = {nu} did not relax"
    x = np.asarray(x)
    faces = np.asarray(mesh.faces)
    for d in todo:
        cloud = sample_cloud(x, faces, np.random.default_rng(SEED0 + d))
        t = time.perf_counter()
        r = fit(cloud, mesh, starts=[(cs, cb)], progress=False)
        wall = time.perf_counter() - t
        records[d] = dict(
            C_s=r.C_s, C_b=r.C_b, C_s_interval=list(r.C_s_interval),
            C_b_interval=list(r.C_b_interval), C_s_identified=bool(r.C_s_identified),
            C_b_identified=bool(r.C_b_identified),
            cov_log=None if r.cov_log is None else np.asarray(r.cov_log).tolist(),
            loss=float(r.loss), converged=bool(r.converged), model_fits=bool(r.model_fits),
            misfit_correlation=float(r.misfit_correlation), wall=wall)
        save(path, records)
        print(f"nu={nu} ({cs:g}, {cb:g}) draw {d}: C_s {r.C_s:.5g} {r.C_s_interval}, "
              f"C_b {r.C_b:.5g} {r.C_b_interval}, {wall:.1f} s", flush=True)
    return records


def binomial_range(k, n):
    """The 95% Wilson score range of a share k / n."""
    z = 1.96
    p = k / n
    mid = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return mid - half, mid + half


def share(flags):
    k, n = int(sum(flags)), len(flags)
    lo, hi = binomial_range(k, n)
    return f"{k}/{n} ({100 * lo:.0f}-{100 * hi:.0f}%)"


def _agrees(r, k):
    """Whether the Gauss-Newton half-width 1.96 std of constant k agrees with
    both sides of its profile interval (fitting's own rule)."""
    name = ("C_s", "C_b")[k]
    lo, hi = r[f"{name}_interval"]
    if r["cov_log"] is None or not lo > 0 or hi in (None, np.inf):
        return False
    c = np.log(r[name])
    return _agrees_with_profile((c - np.log(lo), np.log(hi) - c),
                                1.96 * np.sqrt(r["cov_log"][k][k]))


def summarise(nu, cs, cb, records):
    rs = [records[d] for d in sorted(records)]
    truth = np.log([cs, cb])
    rows = []
    z_all, chi2 = [], []
    for r in rs:
        cov = np.asarray(r["cov_log"]) if r["cov_log"] is not None else None
        dlog = np.log([r["C_s"], r["C_b"]]) - truth
        if cov is None:
            z_all.append([np.nan, np.nan])
            chi2.append(np.inf)
            continue
        z_all.append(dlog / np.sqrt(np.diag(cov)))
        chi2.append(float(dlog @ np.linalg.solve(cov, dlog)))
    z_all = np.asarray(z_all)
    n_beads = a.icosphere(nu, 0.75).n_beads
    for k, (name, t) in enumerate((("C_s", cs), ("C_b", cb))):
        prof = [r[f"{name}_interval"][0] <= t <= (r[f"{name}_interval"][1] or np.inf)
                for r in rs]
        gn = [abs(z) <= 1.96 for z in z_all[:, k]]
        # The draws whose Gauss-Newton std the fit reports (finite): the
        # constant identified and each side of its profile interval within
        # PROFILE_AGREEMENT of 1.96 std (fitting._profile's rule).
        shown = [bool(r[f"{name}_identified"]) and _agrees(r, k) for r in rs]
        gn_shown = [g for g, sh in zip(gn, shown) if sh]
        z = z_all[:, k][np.isfinite(z_all[:, k])]
        ident = sum(r[f"{name}_identified"] for r in rs)
        widths = [(r[f"{name}_interval"][1] - r[f"{name}_interval"][0]) / t
                  for r in rs if r[f"{name}_interval"][1] not in (None, np.inf)]
        opened = len(rs) - len(widths)
        width = (f"{100 * np.median(widths):.3g}%" if widths else "-") + (
            f" ({opened} open)" if opened else "")
        rows.append(f"| nu={nu} N={n_beads} | ({cs:g}, {cb:g}) | {name} | "
                    f"{share(prof)} | {share(gn)} | "
                    f"{share(gn_shown) if gn_shown else '-'} | {np.mean(z):+.2f} | "
                    f"{np.std(z, ddof=1):.2f} | {width} | {ident}/{len(rs)} |")
    joint = share([c <= 5.99 for c in chi2])
    walls = np.median([r["wall"] for r in rs])
    fits = sum(r["model_fits"] for r in rs)
    conv = sum(r["converged"] for r in rs)
    tail = (f"| nu={nu} | ({cs:g}, {cb:g}) | {len(rs)} | {joint} | {conv}/{len(rs)} | "
            f"{fits}/{len(rs)} | {walls:.1f} | {sum(r['wall'] for r in rs):.0f} |")
    return rows, tail


def report():
    lines = ["# Coverage of the fit's intervals", "",
             "Question: do the fit's 95% intervals contain the truth 95% of the time?", "",
             "Command: `python studies/interval_coverage/run.py --nu 5 --draws 100` and "
             "`python studies/interval_coverage/run.py --nu 9 --draws 30` (this report: "
             "`--report`, from the cache). Each draw: M = 400 points on the triangles of the "
             "shape relaxed at the true constants, noise 1e-3 sigma, a random rotation about z "
             "and x/y shift (rng seed 1000 + draw); `fit` with its defaults (the profile on) "
             "from one start at the truth; float64, 2-core shared CPU.", "",
             "Per constant: the share of draws whose 95% profile interval contains the truth, "
             "and whose Gauss-Newton interval (fit +- 1.96 std in log C) does, each with its "
             "binomial 95% range (Wilson), and the latter among the draws where the fit "
             "reports that standard error (finite: the constant identified and the profile "
             "agreeing with it); the mean and standard deviation of the Gauss-Newton "
             "error in standard errors, z = (log C_fit - log C_true) / sqrt(cov_log) "
             "(0 and 1 where the error bars are right); the median width of the profile "
             "interval relative to the truth; how many draws report the constant identified.",
             "",
             "| mesh | true (C_s, C_b) | constant | profile interval contains the truth | "
             "Gauss-Newton interval contains it | where its std is reported | mean z | std z | "
             "median width | identified |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    tails = []
    for nu, cases in CASES.items():
        for cs, cb in cases:
            records = load(case_path(nu, cs, cb))
            if not records:
                continue
            rows, tail = summarise(nu, cs, cb, records)
            lines += rows
            tails.append(tail)
    lines += ["", "Per case: the share of draws whose joint chi^2 = dlog^T cov_log^-1 dlog "
              "(both constants' Gauss-Newton errors at once) is at most 5.99, the 95% point of "
              "chi^2 with 2 degrees of freedom; how many fits converged and found that the model "
              "fits the data (`model_fits`); the median wall time of one fit and the fits' "
              "total (the case's run time, less its one target relaxation).", "",
              "| mesh | true (C_s, C_b) | draws | joint chi^2 <= 5.99 | converged | model fits "
              "| median fit s | total s |", "|---|---|---|---|---|---|---|---|"] + tails
    common.write_markdown(os.path.join(HERE, "report.md"), lines)
    print("\n".join(lines))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nu", type=int, choices=sorted(CASES), action="append",
                    help="the mesh (repeatable; default both)")
    ap.add_argument("--draws", type=int, default=30, help="noise draws per case")
    ap.add_argument("--report", action="store_true", help="only write the report from the cache")
    args = ap.parse_args(argv)
    if not args.report:
        for nu in args.nu or sorted(CASES):
            for cs, cb in CASES[nu]:
                run_case(nu, cs, cb, args.draws)
    report()


if __name__ == "__main__":
    main()
