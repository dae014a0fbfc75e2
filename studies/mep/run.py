"""How high are the barriers between the disc and the rings at C_s = 300, by
the climbing-image nudged elastic band, and do they agree with the arclength
saddles?

    python studies/mep/run.py          # writes report.md and mep.png

Run time: the bands' own wall times in report.md add up to about 20 minutes
(54-226 s each, 2 shared cores); 31 s when every band is cached.

On the paper's shell (N = 812, float64):

1. Check against the arclength S-curve (studies/s_curve/run.py, cached in
   studies/.cache/branches/branch_cs300.npz): at three index-1 points of its
   middle piece, the disc and the shallow ring are relaxed at the same C_b (from the nearest points of the
   outer pieces) and the NEB between them must find that saddle: barrier and
   shape (RMS distance per bead after aligning about z).
2. The disc and the deep ring of the phase-diagram sweeps (``phase_diagrams``
   down and up), at C_b across the coexistence region: barrier forward and
   backward, the transition state's H/R and energy, the lowest Hessian
   eigenvalues at both ends and at the climbing image. Where the band shows an
   intermediate minimum, that image is relaxed and the two halves are run as
   bands of their own: two barriers.

Every finished band is cached in studies/.cache/mep/ (not in git) and
report.md is rewritten after each one, so a killed run loses nothing finished.
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np

import adhesive_shell as a
from adhesive_shell.arclength import barriers
from adhesive_shell.neb import align_about_z
from adhesive_shell.stability import lowest_modes
from adhesive_shell.sweep import phase_diagrams

from common import MEP_CACHE as CACHE  # noqa: E402
from common import MEP_CS as CS  # noqa: E402
from common import MEP_DEEP as DEEP  # noqa: E402
from common import MEP_DEEP_CB as DEEP_CB  # noqa: E402
from common import MEP_SWEEP_CB as SWEEP_CB  # noqa: E402
from common import as_branch, draw_transition_states, fmt_band, hr, relaxed, run_band  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
BRANCH = [os.path.join(common.BRANCHES, "branch_cs300.npz")]
ARCLENGTH_CB = (4.1992, 4.3468, 4.4944)   # nearest middle-piece points are used


def _branch():
    for path in BRANCH:
        if os.path.exists(path):
            return dict(np.load(path)), path
    raise SystemExit("no cached S-curve: run python studies/s_curve/run.py --cs 300 first")


def _pieces(d):
    """(disc piece, middle piece, ring piece) index arrays of the cached branch,
    cut at its first two folds (sign changes of dlam_ds)."""
    s = np.sign(d["dlam_ds"])
    turns = [i + 1 for i in range(len(s) - 1) if s[i] != s[i + 1]]
    i1, i2 = turns[0], turns[1]
    return np.arange(0, i1), np.arange(i1, i2), np.arange(i2, turns[2] if len(turns) > 2
                                                           else len(s))


def _rms(x, y):
    return float(np.sqrt(np.mean(np.sum((align_about_z(x, y) - y) ** 2, axis=1))))


def _eig(cb, mesh, x):
    """The two lowest Hessian eigenvalues at x, cached by C_b and a digest of x."""
    import hashlib
    path = os.path.join(CACHE, "eig", f"{cb:g}-{hashlib.sha1(x.tobytes()).hexdigest()[:16]}.npy")
    if os.path.exists(path):
        return np.load(path)
    w = np.asarray(lowest_modes(a.Params.create(CS, cb), mesh, x, k=2).eigenvalues)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    np.save(path, w)
    return w


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=24, help="images of a disc-deep ring band")
    ap.add_argument("--images-short", type=int, default=24,
                    help="images of a disc-shallow ring band (and of each half)")
    ap.add_argument("--tol", type=float, default=1e-3, help="tol of the disc-shallow ring bands")
    ap.add_argument("--only-cached", action="store_true",
                    help="report (and draw) the cached bands only; compute no new band")
    args = ap.parse_args()
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_start = time.perf_counter()
    log = lambda s: print(s, flush=True)  # noqa: E731
    mesh = a.icosphere(9, 0.75)
    d, branch_path = _branch()
    disc_i, mid_i, ring_i = _pieces(d)
    short = dict(n_images=args.images_short, tol=args.tol, spring=1.0)
    long_ = dict(DEEP, n_images=args.images)
    head = ["# Minimum energy paths between the disc and the rings", "",
            "Question: how high are the barriers between the disc and the rings at C_s = 300, "
            "by the climbing-image nudged elastic band, and do they agree with the arclength "
            "saddles?", "",
            "Command: `python studies/mep/run.py` (defaults: --images 24 --images-short 24 "
            f"--tol {args.tol:g}). C_s = 300, the paper's shell (N = 812, `icosphere(9, 0.75)`), "
            "float64. `neb.minimum_energy_path`: climbing-image NEB, improved tangent, FIRE, "
            f"spring 1 eps/sigma^2, converged when every perpendicular force component and the "
            f"climbing image's force are <= tol = {args.tol:g} eps/sigma (climbing switched on "
            "below 10 tol); ends relaxed to max|grad E| <= 1e-9 first. Eigenvalues: the two "
            "lowest of the Hessian without zero modes (`lowest_modes`, 1000 Lanczos steps), "
            "eps/sigma^2. Wall times on a shared 2-core CPU, one thread "
            "(`XLA_FLAGS=\"--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1\"`), "
            "including compilation where it happened. Bands cached in studies/.cache/mep/.", ""]
    sec_a, sec_b, profiles = [], [], []
    walls = {}

    def write():
        lines = head + sec_a + sec_b + ["",
            f"Total wall time of this run: {time.perf_counter() - t_start:.0f} s "
            "(cached bands count 0; their own wall times are in the tables)."]
        common.write_markdown(os.path.join(HERE, "report.md"), lines)

    # ---- 1. against the arclength saddles (disc <-> shallow ring)
    sec_a += ["## 1. Disc <-> shallow ring, against the arclength saddles", "",
              f"S-curve: `{common.rel(branch_path)}` "
              "(studies/s_curve/run.py). At the middle-piece point nearest each C_b, the disc "
              "and the shallow ring relaxed at that C_b from the nearest points of the outer "
              f"pieces; NEB with {args.images_short} images from the straight line. "
              "E_saddle(arc) is the continuation's Newton-converged point; 'RMS' the distance "
              "per bead between it and the climbing image (sigma), after aligning about z.", "",
              "| C_b | forward NEB | forward arc | backward NEB | backward arc | "
              "E_ts NEB - arc | RMS | climbing-image eigenvalues | converged | wall |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for c in ARCLENGTH_CB:
        k = mid_i[np.argmin(np.abs(d["values"][mid_i] - c))]
        cb = float(d["values"][k])
        xd, ed = relaxed(cb, mesh, d["positions"][disc_i[np.argmin(np.abs(d["values"][disc_i] - cb))]])
        xr, er = relaxed(cb, mesh, d["positions"][ring_i[np.argmin(np.abs(d["values"][ring_i] - cb))]])
        log(f"C_b={cb:.4f}: disc H/R {hr(xd, mesh):.4f}, shallow ring H/R {hr(xr, mesh):.4f}")
        b, cached = run_band(f"shallow_{cb:.4f}", cb, mesh, xd, xr, short, log)
        e_ts = b["energies"][b["climbing"]]
        e_arc = float(d["E_tot"][k])
        w = b["saddle_eigenvalues"]
        sec_a.append(f"| {cb:.4f} | {b['barrier_forward']:.5f} | {e_arc - ed:.5f} | "
                     f"{b['barrier_backward']:.5f} | {e_arc - er:.5f} | {e_ts - e_arc:.1e} | "
                     f"{_rms(d['positions'][k], b['images'][b['climbing']]):.1e} | "
                     f"{w[0]:.3g}, {w[1]:.3g} | {'yes' if b['converged'] else 'NO'} "
                     f"({b['iterations']} steps) | {b['wall']:.0f} s |")
        profiles.append((f"shallow ring, $C_b$={cb:.3f}", b, "--"))
        walls[f"shallow_{cb:.4f}"] = b["wall"]
        if c == ARCLENGTH_CB[0]:
            # The same band with half the images: the saddle then lies within
            # about half a spacing of the disc (see the note below the table).
            coarse, _ = run_band(f"shallow_{cb:.4f}_12images", cb, mesh, xd, xr,
                                 dict(short, n_images=12, max_iterations=10000), log)
        write()
    sec_a += ["", f"With 12 images instead at C_b = {float(coarse['cb']):.4f}: "
              f"{'converged' if coarse['converged'] else 'NOT converged'} after "
              f"{coarse['iterations']} steps (max force {coarse['max_force']:.2g} eps/sigma, "
              f"{coarse['wall']:.0f} s), climbing image {coarse['climbing']} at "
              f"E - E_disc = {coarse['energies'][coarse['climbing']] - coarse['energies'][0]:.5f}. "
              "Near the disc's fold the saddle lies ~0.07 sigma from the disc along the path "
              "(two spacings of the 24-image band), about one spacing of the 12-image band "
              f"(first spacing {coarse['path_length'][1]:.3f} sigma at the end), so the "
              "climbing image is image 1, next to the fixed disc, and its tangent comes from "
              "the disc and image 2 across a sharply curved stretch of the path; it did not "
              "settle (why exactly is not verified). The band must resolve the barrier: 24 "
              "images (spacing ~0.036 sigma) converge.", ""]

    # ---- 2. disc <-> deep ring, from the sweeps
    t0 = time.perf_counter()
    sweeps = phase_diagrams([CS], SWEEP_CB, ("down", "up"), mesh=mesh, keep_positions=True,
                            out_dir=os.path.join(CACHE, "sweep"), progress=False)
    t_sweep = time.perf_counter() - t0
    down, up = sweeps["down"], sweeps["up"]
    sec_b += ["## 2. Disc <-> deep ring", "",
              "Ends: the `phase_diagrams([300], C_b, ('down', 'up'), keep_positions=True)` "
              f"states on C_b = {', '.join(f'{v:g}' for v in SWEEP_CB)} (down: the disc; up: "
              f"the deep ring), each relaxed further to max|grad E| <= 1e-9 ({t_sweep:.0f} s for "
              f"the sweep, cached). NEB with {args.images} images from the straight line, "
              f"springs {DEEP['spring']} eps/sigma^2 (energy-weighted), tol {DEEP['tol']:g} eps/sigma, "
              f"climbing image on below {DEEP['climb_tol']:g}, "
              f"at most {DEEP['max_iterations']} steps. Barriers in eps; 'ts' the climbing image. "
              "The ends' stability is not recomputed here (time): studies/spinodal/report.md has the "
              "lowest eigenvalues of both sweep branches (the disc 0.069-0.071 down to 4.2, the "
              "deep ring positive below C_b = 5.16).", "",
              "| C_b | H/R disc, ring | E_ring - E_disc | "
              "forward | backward | H/R ts | ts eigenvalues | converged | wall |",
              "|---|---|---|---|---|---|---|---|---|"]
    halves = []
    results = []
    for cb in DEEP_CB:
        if args.only_cached and not os.path.exists(os.path.join(CACHE, f"deep_{cb:g}.npz")):
            continue
        j = int(np.argmin(np.abs(SWEEP_CB - cb)))
        xd, ed = relaxed(cb, mesh, np.asarray(down.positions[0, j]))
        xr, er = relaxed(cb, mesh, np.asarray(up.positions[0, j]))
        log(f"C_b={cb}: disc H/R {hr(xd, mesh):.4f}, deep ring H/R {hr(xr, mesh):.4f}")
        b, cached = run_band(f"deep_{cb:g}", cb, mesh, xd, xr, long_, log)
        results.append((cb, b))
        sec_b.append(f"| {cb:g} | {hr(xd, mesh):.4f}, {hr(xr, mesh):.4f} | {er - ed:.4f} | "
                     + fmt_band(b) + " |")
        profiles.append((f"deep ring, $C_b$={cb:g}", b, "-"))
        walls[f"deep_{cb:g}"] = b["wall"]
        if len(b["local_minima"]):
            m = int(b["local_minima"][0])
            xm, em = relaxed(cb, mesh, b["images"][m])
            wm = _eig(cb, mesh, xm)[0]
            distinct = min(_rms(xm, xd), _rms(xm, xr)) > 1e-3
            halves.append([cb, m, xm, em, wm, distinct])
            done = all(os.path.exists(os.path.join(CACHE, f"deep_{cb:g}_{h}.npz"))
                       for h in ("first", "second"))
            if distinct and (done or not args.only_cached):
                half = dict(DEEP, n_images=args.images_short)
                h1, _ = run_band(f"deep_{cb:g}_first", cb, mesh, xd, xm, half, log)
                h2, _ = run_band(f"deep_{cb:g}_second", cb, mesh, xm, xr, half, log)
                halves[-1] += [h1, h2]
        write()
    sec_b.append("")
    if halves:
        sec_b += ["Intermediate minima (an interior image of the band lower than both "
                  "neighbours), relaxed, and the two halves as bands of their own "
                  f"({args.images_short} images, the same springs and tol):", "",
                  "| C_b | image | H/R | E - E_disc | lowest eigenvalue | disc -> it: forward, "
                  "backward | it -> deep ring: forward, backward | converged |",
                  "|---|---|---|---|---|---|---|---|"]
        for h in halves:
            cb, m, xm, em, wm, distinct = h[:6]
            ed = results[[r[0] for r in results].index(cb)][1]["energies"][0]
            row = f"| {cb:g} | {m} | {hr(xm, mesh):.4f} | {em - ed:.4f} | {wm:.3g} | "
            if len(h) > 6:
                h1, h2 = h[6], h[7]
                row += (f"{h1['barrier_forward']:.4f}, {h1['barrier_backward']:.4f} | "
                        f"{h2['barrier_forward']:.4f}, {h2['barrier_backward']:.4f} | "
                        f"{'yes' if h1['converged'] and h2['converged'] else 'NO'} |")
            else:
                row += ("relaxes onto an end | | |" if not distinct else "not run (time) | | |")
            sec_b.append(row)
        sec_b.append("")
    sec_b += ["Earlier runs of this script with climbing switched on at the default "
              "10 tol = 0.03 eps/sigma (the same springs and tol): at C_b = 4.97 the band did "
              "not relax in 15000 steps (max force 0.10, climbing never on; energies along it "
              "up to 1.30 eps above the disc with two interior minima, the first of which "
              "relaxes back onto an end), and at C_b = 4.7 the climbing image, switched on at "
              "a perpendicular force of 0.026, drove the band unstable (max force 1e4 after "
              "10000 steps). With climb_tol = 0.01 the band is closer to the MEP before it "
              "climbs.", ""]
    write()

    # ---- figure: profiles, barriers against C_b, transition states
    fig = plt.figure(figsize=(13, 9))
    ax1 = fig.add_subplot(2, 2, 1)
    for label, b, ls in profiles:
        s = b["path_length"] / b["path_length"][-1]
        ax1.plot(s, b["energies"] - b["energies"][0], ls, marker=".", label=label)
        ax1.plot(s[b["climbing"]], b["energies"][b["climbing"]] - b["energies"][0], "k*")
    ax1.set_xlabel("path length (normalised)")
    ax1.set_ylabel("$E - E_{disc}$ / eps")
    ax1.set_title("Energy along the band (* climbing image)", fontsize=9)
    ax1.legend(fontsize=6)
    ax2 = fig.add_subplot(2, 2, 2)
    results.sort(key=lambda r: r[0])
    cbs = np.array([r[0] for r in results])
    tops = [np.max(r[1]["energies"][1:-1]) for r in results]
    ax2.plot(cbs, [t - r[1]["energies"][0] for t, r in zip(tops, results)], "o-",
             label="disc -> deep ring (highest image; open: not converged)")
    ax2.plot(cbs, [t - r[1]["energies"][-1] for t, r in zip(tops, results)], "s-",
             label="deep ring -> disc")
    bad = [k for k, r in enumerate(results) if not (r[1]["converged"] and r[1]["climbing"]
                                                   == int(np.argmax(r[1]["energies"][1:-1]) + 1))]
    ax2.plot(cbs[bad], [tops[k] - results[k][1]["energies"][0] for k in bad], "wo", ms=4)
    sh = [p for p in profiles if p[0].startswith("shallow")]
    ax2.plot([p[1]["cb"] for p in sh], [p[1]["barrier_forward"] for p in sh], "^",
             label="disc -> shallow ring (NEB)")
    ax2.plot([p[1]["cb"] for p in sh], [p[1]["barrier_backward"] for p in sh], "v",
             label="shallow ring -> disc (NEB)")
    lo, hi = sorted(f for f in _folds(d)[:2])
    fine = np.linspace(lo, hi, 41)[1:-1]
    fb = barriers(dict_branch(d), fine)
    ax2.plot(fine, fb["forward"], "k:", lw=1, label="arclength (s_curve.py)")
    ax2.plot(fine, fb["backward"], "k:", lw=1)
    ax2.set_xlabel("$C_b$ / eps")
    ax2.set_ylabel("barrier / eps")
    ax2.set_yscale("log")
    ax2.set_title("Barriers at $C_s$ = 300", fontsize=9)
    ax2.legend(fontsize=6)
    shown = [(f"ts, shallow, $C_b$={sh[1][1]['cb']:.3f}", sh[1][1]) if len(sh) > 1 else None,
             (f"ts, deep, $C_b$={results[0][0]:g}", results[0][1]),
             (f"ts, deep, $C_b$={results[-1][0]:g}", results[-1][1])]
    draw_transition_states(fig, mesh, [s for s in shown if s is not None])
    fig.tight_layout()
    fig.savefig(os.path.join(HERE, "mep.png"), dpi=110)
    write()


def dict_branch(d):
    return as_branch(d)


def _folds(d):
    return [f["value"] for f in dict_branch(d).folds]


if __name__ == "__main__":
    main()
