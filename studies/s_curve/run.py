"""What is the whole branch of equilibria through the transition: its folds
(spinodals), its stability and the barrier, by pseudo-arclength continuation?

    python studies/s_curve/run.py [--cs 300 ...]   # writes report.md and s_curve.png
    python studies/s_curve/run.py --cs 150 300 500   # the committed report (branches: a first run + one --extend)

Run time: 665 s (C_s = 150), 2206 s (300), 60 s (500) to trace the branches
(report.md, 2 shared cores); a rerun with the branches cached only redoes the
sweeps.

For each C_s: relax the paper's shell (N = 812, float64) from the seeded start
at C_b = 6 (a disc), then ``arclength.follow`` it in C_b downwards, through
every fold, within 3 <= C_b <= 6.5, with the 4 Hessian eigenvalues closest
to zero at every point. For comparison, the two continuation sweeps of the
phase diagram (``sweep.phase_diagrams``, step 0.1) on the same row. A traced
branch is cached in studies/.cache/branches/ (not in git) as soon as it is
done, so a rerun only redoes the sweeps; ``--extend`` continues a branch that
stopped at n_steps by another n_steps points (the committed result: one
extension).
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np
from common import BRANCHES as DATA  # noqa: E402
from common import as_branch  # noqa: E402

import adhesive_shell as a
from adhesive_shell.arclength import barriers, follow
from adhesive_shell.sweep import phase_diagrams

HERE = os.path.dirname(os.path.abspath(__file__))
SETTINGS = dict(direction=-1, bounds=(3.0, 6.5), ds=0.05, ds_max=0.3, n_steps=150)
CB_START = 6.0


def _trace(params, mesh, x0, direction, t0, cs):
    b = follow(params, mesh, x0, progress=lambda i, v: print(
        f"  C_s={cs:g} point {i} C_b={v:.4f} {time.perf_counter() - t0:.0f} s", flush=True),
        **dict(SETTINGS, direction=direction))
    return dict(values=b.values, positions=b.positions, E_tot=b.E_tot, H_over_R=b.H_over_R,
                Delta=b.Delta, dlam_ds=b.dlam_ds, index=b.index, eigenvalues=b.eigenvalues,
                max_grad=b.max_grad, message=b.message)


def traced(cs, mesh, extend=False):
    """The branch at C_s, from the cache if there; with ``extend``, a branch
    cut off by n_steps is continued from its last point (same direction) and
    the pieces joined."""
    path = os.path.join(DATA, f"branch_cs{cs:g}.npz")
    t0 = time.perf_counter()
    if os.path.exists(path):
        out = dict(np.load(path))
        if not (extend and str(out["message"]).startswith("stopped after n_steps")):
            return out, True
        last = -1
        more = _trace(a.Params.create(cs, float(out["values"][last])), mesh,
                      out["positions"][last], int(np.sign(out["dlam_ds"][last])), t0, cs)
        joined = {k: np.concatenate([out[k], more[k][1:]]) for k in more if k != "message"}
        joined.update(message=more["message"], wall=float(out["wall"]) + time.perf_counter() - t0)
        out = joined
    else:
        r = a.relax(a.Params.create(cs, CB_START), mesh, tol=1e-9, max_iterations=50000)
        out = _trace(r.params, mesh, r.positions, SETTINGS["direction"], t0, cs)
        out["wall"] = time.perf_counter() - t0
    os.makedirs(DATA, exist_ok=True)
    np.savez(path, **out)
    return out, False


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cs", type=float, nargs="+", default=[300.0])
    ap.add_argument("--extend", action="store_true",
                    help="continue a cached branch that stopped at n_steps by another n_steps")
    args = ap.parse_args()
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mesh = a.icosphere(9, 0.75)
    cb_grid = np.round(np.arange(3.0, 6.501, 0.1), 6)
    lines = ["# The S-curve: pseudo-arclength continuation through the transition", "",
             "Question: what is the whole branch of equilibria through the transition: its "
             "folds (spinodals), its stability and the barrier?", "",
             "Command: `python studies/s_curve/run.py --cs " + " ".join(f"{c:g}" for c in args.cs)
             + "` (the cached branch: a first run plus one `--extend`). N = 812, float64, every point Newton-converged to max|grad E| <= 1e-8; "
             "stability from the 4 Hessian eigenvalues closest to zero (zero modes removed). "
             "Sweeps: `phase_diagrams` down/up on C_b = 3 ... 6.5 step 0.1.", ""]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for cs in args.cs:
        d, cached = traced(cs, mesh, args.extend)
        b = as_branch(d)
        sweeps = phase_diagrams([cs], cb_grid, ("down", "up"), mesh=mesh)
        idx = b.index
        changes = [i for i in range(len(idx) - 1) if idx[i] != idx[i + 1]]
        fold_pairs = {f["between"] for f in b.folds}
        lines += [f"## C_s = {cs:g}", "",
                  f"{len(b.values)} points ({'cached; ' if cached else ''}"
                  f"{float(d['wall']):.0f} s when traced); stopped: {b.message}.", ""]
        if b.folds:
            lines += ["Folds (the branch turns in C_b: spinodals):", "",
                      "| C_b | H/R | E_tot |", "|---|---|---|"]
            lines += [f"| {f['value']:.4f} | {f['H_over_R']:.4f} | {f['E_tot']:.4f} |"
                      for f in b.folds]
            lines.append("")
        else:
            lines += ["No fold: C_b decreases monotonically along the branch.", ""]
        lines += ["Changes of the stability index (number of negative eigenvalues) along the "
                  "branch; 'fold' where it coincides with a turn in C_b, else a bifurcation "
                  "that breaks a symmetry (the branch goes on as a saddle):", "",
                  "| between C_b | index | at a fold |", "|---|---|---|"]
        for i in changes:
            at_fold = any(abs(i - j) <= 1 for pair in fold_pairs for j in pair)
            lines.append(f"| {b.values[i]:.4f} -> {b.values[i + 1]:.4f} | {idx[i]} -> "
                         f"{idx[i + 1]} | {'yes' if at_fold else 'no'} |")
        lines.append("")
        for name in ("down", "up"):
            s = sweeps[name]
            ok = s["converged"][0]
            lines.append(f"Sweep {name}: classes along C_b = 3 ... 6.5: "
                         + "".join(str(c) for c in s["shape_class"][0]) + f"; converged "
                         f"{int(ok.sum())}/{ok.size}.")
        lines.append("")
        if len(b.folds) >= 2:
            lo, hi = sorted(f["value"] for f in b.folds[:2])
            cbs = np.round(np.linspace(lo, hi, 7)[1:-1], 4)
            bar = barriers(b, cbs)
            lines += ["Barriers between the folds (eps): from the first piece (the disc) over "
                      "the middle piece (its transition states) and back from the second:", "",
                      "| C_b | E(first) | E(saddle) | E(second) | forward | backward |",
                      "|---|---|---|---|---|---|"]
            lines += [f"| {c:g} | {bar['first'][k]:.4f} | {bar['saddle'][k]:.4f} | "
                      f"{bar['second'][k]:.4f} | {bar['forward'][k]:.4f} | "
                      f"{bar['backward'][k]:.4f} |" for k, c in enumerate(cbs)]
            # Near a fold (saddle-node) a barrier vanishes as |C_b - C_b,fold|^(3/2).
            lines.append("")
            f1, f2 = b.folds[0]["value"], b.folds[1]["value"]
            fine = np.linspace(lo, hi, 41)[1:-1]
            fb = barriers(b, fine)
            for name, fold, vals in (("forward", f1, fb["forward"]), ("backward", f2, fb["backward"])):
                near = np.argsort(np.abs(fine - fold))[:8]
                slope, _ = np.polyfit(np.log(np.abs(fine[near] - fold)), np.log(vals[near]), 1)
                lines.append(f"{name} barrier vanishes at its fold C_b = {fold:.4f} as "
                             f"|C_b - fold|^{slope:.2f} (log-log fit over the 8 of 39 "
                             f"evenly spaced C_b nearest it; a saddle-node gives 3/2).")
            lines.append("")
            axes[1].plot(cbs, bar["forward"], "o-", label=f"$C_s$={cs:g} disc -> ring")
            axes[1].plot(cbs, bar["backward"], "s--", label=f"$C_s$={cs:g} ring -> disc")
        stable = idx == 0
        cuts = [0] + [k + 1 for k in range(len(idx) - 1) if stable[k] != stable[k + 1]] + [len(idx)]
        for lo_, hi_ in zip(cuts[:-1], cuts[1:]):
            seg = slice(lo_, min(hi_ + 1, len(idx)))  # overlap one point: no gaps
            axes[0].plot(b.values[seg], b.H_over_R[seg], "-" if stable[lo_] else "--",
                         color="C0" if stable[lo_] else "C3", lw=1.5,
                         label=None if lo_ else f"$C_s$={cs:g} traced (red dashed: unstable)")
        for name, mk in (("down", "v"), ("up", "^")):
            s = sweeps[name]
            axes[0].plot(cb_grid, np.where(s["converged"][0], s["H_over_R"][0], np.nan), mk,
                         ms=3, mfc="none", label=f"sweep {name}")
        for f in b.folds:
            axes[0].plot(f["value"], f["H_over_R"], "k*", ms=9)
        print("\n".join(lines[-30:]), flush=True)
    axes[0].set_xlabel("$C_b/\\epsilon$")
    axes[0].set_ylabel("$H/R$")
    axes[0].set_title("Branch of equilibria: solid stable, dashed unstable; * folds", fontsize=9)
    axes[0].legend(fontsize=7)
    axes[1].set_xlabel("$C_b/\\epsilon$")
    axes[1].set_ylabel("barrier $/\\epsilon$")
    axes[1].set_title("Barrier from the transition states of the middle piece", fontsize=9)
    if axes[1].lines:
        axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(HERE, "s_curve.png"), dpi=120)
    common.write_markdown(os.path.join(HERE, "report.md"), lines)


if __name__ == "__main__":
    main()
