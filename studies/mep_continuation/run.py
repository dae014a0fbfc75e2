"""What is the disc <-> deep ring barrier across the coexistence region at
C_s = 300, by continuing the band in C_b?

    python studies/mep_continuation/run.py     # writes report.md and mep_continuation.png

Run time: the bands' own wall times in report.md add up to 806 s (about 13
minutes; 37-155 s each, 2 shared cores); 12 s when every band is cached.

A band from the straight line between the disc and the deep ring converges
at C_b = 5.1 and 4.7 but not at the transition itself, C_b* = 4.97
(studies/mep/report.md, studies/mep_cbstar/report.md: the straight line starts far from the
MEP, with two spurious interior minima). Here the band is continued instead:
the first band, at ``--start`` (5.1), starts from the straight line; every
next one, at the next C_b of ``--cb`` (downwards, then upwards from the
start), starts through the interior images of the last converged band
(``minimum_energy_path(via=(K, N, 3))``), with the ends of its own C_b (the
sweeps' disc and deep ring, relaxed to max|grad E| <= 1e-9). Settings as
the mep study's disc <-> deep ring bands (24 images, energy-weighted springs 1-10,
tol 3e-3, climbing image on below 1e-2), at most ``--max-iterations`` FIRE
steps, and FIRE along the preconditioned force (``--precondition laplacian``,
the default here; ``none`` is the mep study's plain FIRE).

Measured before this default was set (the same script, plain FIRE): the
straight-line band at 5.1 converged in 6218 steps (101 s), and the bands
continued from it to 5.0 and 4.97 did not converge in 15000 steps (max force
0.14-3.4, climbing never on). With the preconditioner the band at 5.1 took
2340 steps (47 s) and the one at 4.97 converged. The band at 4.7 checks the continuation: it must give the barrier of
the independent straight-line band of studies/mep/report.md (0.6595 / 1.7788 eps).

Every band is cached in studies/.cache/mep/cont_*.npz (not in git; keyed by
the settings and the C_b it was continued from) and the markdown is
rewritten after each, so a killed run loses nothing it finished.
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np
from common import MEP_CACHE as CACHE  # noqa: E402
from common import MEP_CS as CS  # noqa: E402
from common import MEP_DEEP as DEEP  # noqa: E402
from common import MEP_SWEEP_CB as SWEEP_CB  # noqa: E402
from common import draw_transition_states, hr, relaxed  # noqa: E402
from common import run_continued as run  # noqa: E402

import adhesive_shell as a
from adhesive_shell.sweep import phase_diagrams

DEFAULT_CB = (5.0, 4.97, 4.9, 4.8, 4.7, 4.6, 4.5, 4.4, 4.3, 4.2, 5.15)
FRESH_4_7 = (0.6595, 1.7788)   # studies/mep/report.md, the straight-line band at 4.7
HERE = os.path.dirname(os.path.abspath(__file__))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--start", type=float, default=5.1)
    ap.add_argument("--cb", type=float, nargs="+", default=DEFAULT_CB,
                    help="C_b values in the order they are continued (each from the last "
                         "converged band)")
    ap.add_argument("--images", type=int, default=24)
    ap.add_argument("--max-iterations", type=int, default=DEEP["max_iterations"])
    ap.add_argument("--precondition", default="laplacian", choices=("none", "laplacian"),
                    help="FIRE along the preconditioned force (neb.minimum_energy_path)")
    ap.add_argument("--out", default=None,
                    help="name of the .md and .png (default: report.md and mep_continuation.png)")
    args = ap.parse_args()
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = lambda s: print(s, flush=True)  # noqa: E731
    t_start = time.perf_counter()
    mesh = a.icosphere(9, 0.75)
    grid = np.unique(np.round(np.concatenate([SWEEP_CB, [args.start], args.cb]), 6))
    sweeps = phase_diagrams([CS], grid, ("down", "up"), mesh=mesh, keep_positions=True,
                            out_dir=os.path.join(CACHE, "sweep"), progress=False)
    settings = dict(DEEP, n_images=args.images, max_iterations=args.max_iterations)
    if args.precondition != "none":
        settings["precondition"] = args.precondition
    head = ["# The disc <-> deep ring barrier by continuation in C_b", "",
            "Question: what is the disc <-> deep ring barrier across the coexistence region at "
            "C_s = 300, by continuing the band in C_b?", "",
            f"Command: `python studies/mep_continuation/run.py --start {args.start:g} --cb "
            f"{' '.join(f'{c:g}' for c in args.cb)} --images {args.images} --max-iterations "
            f"{args.max_iterations} --precondition {args.precondition}"
            f"{' --out ' + args.out if args.out else ''}` (method in its docstring). C_s = 300, N = 812, float64; "
            "ends: the sweeps' disc (down) and deep ring (up) at each C_b, relaxed to "
            "max|grad E| <= 1e-9. Barriers in eps, from the climbing image (the highest "
            "image where the band did not converge). 'ts eigenvalues': the two lowest of the "
            "Hessian at the climbing image without zero modes (eps/sigma^2; a first-order saddle "
            "has exactly one negative). 'from': the band whose interior images started this one. "
            "Wall: this band alone, on the shared 2-core CPU.", "",
            "| C_b | from | H/R disc, ring | E_ring - E_disc | forward | backward | H/R ts | "
            "ts eigenvalues | converged | steps | wall |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    rows, bands = [], {}

    def ends(cb):
        j = int(np.argmin(np.abs(grid - cb)))
        xd, ed = relaxed(cb, mesh, np.asarray(sweeps["down"].positions[0, j]))
        xr, er = relaxed(cb, mesh, np.asarray(sweeps["up"].positions[0, j]))
        return xd, ed, xr, er

    def write(extra=()):
        common.write_markdown(os.path.join(HERE, (args.out or "report") + ".md"), head + rows + [""] + list(extra) + [
            "", f"Total wall time of this run: {time.perf_counter() - t_start:.0f} s (cached "
            "bands count 0)."])

    order = [args.start] + [c for c in args.cb if c < args.start] + \
        [c for c in args.cb if c > args.start]
    last = None
    for cb in order:
        if cb > args.start and (last is None or last["cb"] < args.start):
            last = bands.get(args.start)          # upwards: from the start again
        xd, ed, xr, er = ends(cb)
        via = None if last is None else last["images"][1:-1]
        source = "straight line" if last is None else f"{last['cb']:g}"
        log(f"C_b={cb:g} from {source}: disc H/R {hr(xd, mesh):.4f}, ring H/R {hr(xr, mesh):.4f}")
        b, cached = run(cb, mesh, xd, xr, via, source, settings, log)
        bands[cb] = b
        e = b["energies"]
        top = b["climbing"] if b["climbing"] >= 0 else int(np.argmax(e[1:-1]) + 1)
        w = b["saddle_eigenvalues"]
        minima = [int(m) for m in b["local_minima"]]
        rows.append(f"| {cb:g} | {source} | {hr(xd, mesh):.4f}, {hr(xr, mesh):.4f} | "
                    f"{er - ed:.4f} | {e[top] - e[0]:.4f} | {e[top] - e[-1]:.4f} | "
                    f"{b['hr_ts']:.4f} | {w[0]:.3g}, {w[1]:.3g} | "
                    f"{'yes' if b['converged'] else 'NO'}"
                    f"{'; interior minima at ' + str(minima) if minima else ''} | "
                    f"{b['iterations']} | {b['wall']:.0f} s{' (cached)' if cached else ''} |")
        if b["converged"]:
            last = b
        write()

    ok = {cb: b for cb, b in bands.items() if b["converged"]}
    extra = []
    if 4.7 in ok:
        e = ok[4.7]["energies"]
        extra.append(f"Check: at C_b = 4.7 the continued band gives {e[ok[4.7]['climbing']] - e[0]:.4f}"
                     f" / {e[ok[4.7]['climbing']] - e[-1]:.4f} eps; the independent straight-line "
                     f"band of studies/mep/report.md gave {FRESH_4_7[0]} / {FRESH_4_7[1]}.")
    for cb in sorted(ok):
        w = ok[cb]["saddle_eigenvalues"]
        if not (w[0] < 0 < w[1]):
            extra.append(f"At C_b = {cb:g} the climbing image is not a clean first-order saddle "
                         f"(lowest eigenvalues {w[0]:.3g}, {w[1]:.3g}).")
    write(extra)

    fig = plt.figure(figsize=(13, 9))
    ax1 = fig.add_subplot(2, 2, 1)
    for cb in sorted(bands):
        b = bands[cb]
        s = b["path_length"] / b["path_length"][-1]
        ax1.plot(s, b["energies"] - b["energies"][0], "-" if b["converged"] else ":",
                 marker=".", label=f"$C_b$={cb:g}" + ("" if b["converged"] else " (not conv.)"))
    ax1.set_xlabel("path length (normalised)")
    ax1.set_ylabel("$E - E_{disc}$ / eps")
    ax1.set_title("Disc -> deep ring, continued bands", fontsize=9)
    ax1.legend(fontsize=6)
    ax2 = fig.add_subplot(2, 2, 2)
    cbs = np.array(sorted(ok))
    if len(cbs):
        fw = [ok[c]["energies"][ok[c]["climbing"]] - ok[c]["energies"][0] for c in cbs]
        bw = [ok[c]["energies"][ok[c]["climbing"]] - ok[c]["energies"][-1] for c in cbs]
        ax2.plot(cbs, fw, "o-", label="disc -> deep ring")
        ax2.plot(cbs, bw, "s-", label="deep ring -> disc")
        # Open markers: the climbing image is not a first-order saddle (two
        # negative eigenvalues), so that barrier is an upper bound.
        first = np.array([ok[c]["saddle_eigenvalues"][0] < 0 < ok[c]["saddle_eigenvalues"][1]
                          for c in cbs])
        ax2.plot(cbs[~first], np.asarray(fw)[~first], "wo", ms=4,
                 label="open: ts has 2 negative eigenvalues")
        ax2.plot(cbs[~first], np.asarray(bw)[~first], "ws", ms=4)
        ax2.axvline(4.97, color="k", lw=0.5, ls="--", label="$C_b^*$ = 4.97 (sweeps)")
    ax2.set_xlabel("$C_b$ / eps")
    ax2.set_ylabel("barrier / eps")
    ax2.set_title("Barriers at $C_s$ = 300 (converged bands)", fontsize=9)
    ax2.legend(fontsize=7)
    shown = [c for c in (4.97, min(ok, default=None), max(ok, default=None)) if c in ok]
    draw_transition_states(fig, mesh, [(f"transition state, $C_b$={cb:g}", ok[cb])
                                       for cb in dict.fromkeys(shown)])
    fig.tight_layout()
    fig.savefig(os.path.join(HERE, (args.out or "mep_continuation") + ".png"), dpi=110)
    if 4.97 in ok:
        w = ok[4.97]["saddle_eigenvalues"]
        log(f"C_b*=4.97: lowest eigenvalues at ts {w}")


if __name__ == "__main__":
    main()
