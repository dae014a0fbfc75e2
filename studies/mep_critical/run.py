"""Does the barrier between the two minima vanish as the critical point is
approached (C_s = 112.5, 125, 150)?

    python studies/mep_critical/run.py [--cs 112.5 125 150]   # writes report.md, mep_critical.png

Run time: the bands of report.md's first table took 22-54 s each (193 s
together, 2 shared cores); the bands to the up continuation's copies and the
buckled continuations are not timed.

For each C_s of the stable_states study (``studies/stable_states/run.py``, run it first) with two distinct minima,
at the grid point C_b nearest their transition C_b*: a climbing-image nudged
elastic band (``neb.minimum_energy_path``: 24 images, energy-weighted springs
1-10, FIRE along the preconditioned force, tol 1e-3 eps/sigma, climbing on
below 1e-2, at most 15000 steps, the two lowest Hessian eigenvalues at the
climbing image) between the down continuation's state (the disc) and the
buckled minimum there, the latter reached from the disc's end so that its
beads are labelled as the disc's (``buckled_on_the_disc_labels``; the up
continuation's copy of it sits on the lattice with other beads at the
bottom, and a band to it rolls the shell: a first version of this script
gave 0.29 eps over an index-2 point at C_s = 112.5 that way). As the critical point is
approached the two minima merge and the barrier between them must vanish.
A band whose climbing image has two negative eigenvalues (an index-2 point:
its barrier is an upper bound) is pushed off along the second mode both ways
and relaxed again (``_broken``). Bands are cached in studies/.cache/mep/
(git-ignored) as they finish.
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np
from common import BRANCHES as DATA  # noqa: E402
from common import MINIMA_SOLVE as SOLVE  # noqa: E402
from common import PAPER_MESH as MESH  # noqa: E402
from common import cb_grid, distance, hr, newest, run_band  # noqa: E402

from adhesive_shell.neb import align_about_z, match_labels

HERE = os.path.dirname(os.path.abspath(__file__))
SETTINGS = dict(n_images=24, spring=(1.0, 10.0), tol=1e-3, climb_tol=1e-2,
                max_iterations=15000, precondition="laplacian")


def _newest(kind, cs):
    d = newest(kind, cs)
    if d is None:
        raise SystemExit(f"no stable_states continuation at C_s = {cs:g}: run "
                         f"studies/stable_states/run.py first")
    return d


def ends(cs):
    """(C_b, disc, buckled, E_buckled - E_disc) at the common grid point with
    two distinct minima where |E_down - E_up| is smallest."""
    down, up = _newest("down", cs), _newest("up", cs)
    best = None
    for j, cb in enumerate(up["C_b"]):
        i = np.flatnonzero(np.abs(down["C_b"] - cb) < 1e-9)
        if not (i.size and down["minimum"][i[0]] and up["minimum"][j]):
            continue
        i = int(i[0])
        if distance(down["positions"][i], up["positions"][j]) < 1e-3:
            continue
        dE = float(up["E_tot"][j] - down["E_tot"][i])
        if best is None or abs(dE) < abs(best[3]):
            best = (float(cb), down["positions"][i], up["positions"][j], dE)
    if best is None:
        raise SystemExit(f"C_s = {cs:g}: no C_b with two distinct minima")
    return best


AMP = 0.15  # sigma, norm of the push over all 3N coordinates


def _broken(cs, cb, xd, xb, band, lines):
    """A band whose climbing image has two negative eigenvalues crosses an
    index-2 point: a lower path breaks its symmetry along the negative mode
    that is not the reaction coordinate (the eigenvector of the two lowest
    least aligned with the band's tangent there). Push the interior images
    AMP sigma along it (weighted by sin(pi s), s the normalised path length)
    both ways and relax the band again; return the converged band of lowest
    barrier whose climbing image is a first-order saddle, else the original
    (the row then says its barrier is an upper bound)."""
    import adhesive_shell as a
    from adhesive_shell.stability import lowest_modes
    images, ci = np.asarray(band["images"]), int(band["climbing"])
    m = lowest_modes(a.Params.create(cs, cb), MESH, images[ci], k=2)
    t = (images[ci + 1] - images[ci - 1]).ravel()
    t /= np.linalg.norm(t)
    vs = [np.asarray(v).ravel() / np.linalg.norm(v) for v in m.eigenvectors]
    v = min(vs, key=lambda u: abs(u @ t)).reshape(images.shape[1:])
    s = np.asarray(band["path_length"]) / band["path_length"][-1]
    w = np.sin(np.pi * s[1:-1])[:, None, None]
    w0 = band["saddle_eigenvalues"]
    lines.append(f"| {cs:g} | {cb:g} | (first band: index 2) | {band['barrier_forward']:.4f} | "
                 f"{band['barrier_backward']:.4f} | {band['hr_ts']:.4f} (ts) | "
                 f"{w0[0]:.3g}, {w0[1]:.3g} | {'yes' if band['converged'] else 'NO'} "
                 f"({band['iterations']} steps) | {band['wall']:.0f} |")
    best = None
    for sign in (1.0, -1.0):
        via = images[1:-1] + sign * AMP * w * v
        name = f"critical_labels_cs{cs:g}_cb{cb:g}_push{sign:+g}"
        b, _ = run_band(name, cb, MESH, xd, xb, SETTINGS, lambda m: print(m, flush=True),
                        via=via, source=f"index-2 band pushed {sign:+g} x {AMP} sigma", cs=cs)
        ok = b["converged"] and b["saddle_eigenvalues"][1] > -1e-4
        lines.append(f"| {cs:g} | {cb:g} | (pushed {sign:+g}) | {b['barrier_forward']:.4f} | "
                     f"{b['barrier_backward']:.4f} | {b['hr_ts']:.4f} (ts) | "
                     f"{b['saddle_eigenvalues'][0]:.3g}, {b['saddle_eigenvalues'][1]:.3g} | "
                     f"{'yes' if b['converged'] else 'NO'} ({b['iterations']} steps) | "
                     f"{b['wall']:.0f} |")
        if ok and (best is None or b["barrier_forward"] < best["barrier_forward"]):
            best = b
    if best is None:
        lines.append(f"| {cs:g} | {cb:g} | neither push gave a first-order saddle: the barrier "
                     "below is an upper bound (index-2 climbing image) | | | | | | |")
        return band
    return best


def buckled_on_the_disc_labels(cs, cb, xb):
    """The buckled minimum at (cs, cb) with the disc's bead labels: the down
    continuation's first state past the disc's end (it fell from the disc onto
    the buckled branch, so its beads sit as the disc's do), continued up in
    C_b with ``relax_to_minimum`` to ``cb``. It must be the up continuation's
    state ``xb`` up to relabelling (checked: ``common.distance`` < 1e-3 sigma), else
    SystemExit. Cached in studies/.cache/branches/."""
    import adhesive_shell as a
    from adhesive_shell.stability import relax_to_minimum
    path = os.path.join(DATA, f"critical_buckled_cs{cs:g}_cb{cb:g}.npz")
    if os.path.exists(path):
        return np.load(path)["x"]
    down = _newest("down", cs)
    j = int(np.flatnonzero(down["pushes"] > 0)[0])
    x = down["positions"][j]
    for c in cb_grid(float(down["C_b"][j]), cb, 0.05)[1:]:
        m = relax_to_minimum(a.Params.create(cs, float(c)), MESH, x0=x, **SOLVE)
        if not m.minimum:
            raise SystemExit(f"C_s = {cs:g}: the buckled state continued from the disc's end is "
                             f"not a minimum at C_b = {c:g}: {m.message}")
        x = np.asarray(m.relaxation.positions)
        print(f"  buckled on the disc's labels, C_s={cs:g} C_b={c:.2f}: {m.message}", flush=True)
    d = distance(x, xb)
    if d >= 1e-3:
        raise SystemExit(f"C_s = {cs:g}, C_b = {cb:g}: the buckled state continued from the "
                         f"disc's end is {d:.3g} sigma from the up continuation's: another minimum")
    np.savez(path, x=x, distance=d)
    return x


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cs", type=float, nargs="+", default=[112.5, 125.0, 150.0])
    args = ap.parse_args()
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = ["# The barrier between the two minima near the critical point", "",
             "Question: does the barrier between the two minima vanish as the critical point "
             "is approached?", "",
             "Command: `python studies/mep_critical/run.py --cs "
             + " ".join(f"{c:g}" for c in args.cs) + "` (protocol in its docstring). N = 812, "
             f"float64; {SETTINGS}.", "",
             "| C_s | C_b | E_buckled - E_disc | barrier disc -> buckled | barrier buckled -> "
             "disc | H/R disc, ts, buckled | lowest two eigenvalues at ts | converged | wall s "
             "| ends' RMS (sigma) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    rolled = ["", "Why the buckled end is taken from the disc's end: the up continuation's own "
              "copy of that minimum, against the disc (bead-by-bead RMS after the best rotation "
              "about z, after `neb.match_labels`, and the label-blind `common.distance`), and the band "
              "to that copy without relabelling (`relabel=False`, as this script's first "
              "version ran it):", "",
              "| C_s | C_b | RMS aligned | RMS relabelled | label-blind distance | barrier "
              "disc -> copy | lowest two eigenvalues at ts | converged |",
              "|---|---|---|---|---|---|---|---|"]
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for cs in args.cs:
        cb, xd, xb, dE = ends(cs)
        rms = [np.sqrt(np.mean(np.sum((y - xd) ** 2, axis=1)))
               for y in (align_about_z(xb, xd), match_labels(xb, xd, MESH))]
        r, _ = run_band(f"critical_cs{cs:g}_cb{cb:g}", cb, MESH, xd, xb,
                        dict(SETTINGS, relabel=False), lambda m: print(m, flush=True),
                        source="stable_states.py, up continuation's copy", cs=cs)
        rolled.append(f"| {cs:g} | {cb:g} | {rms[0]:.3f} | {rms[1]:.3f} | "
                      f"{distance(xd, xb):.4f} | {r['barrier_forward']:.4f} | "
                      f"{r['saddle_eigenvalues'][0]:.3g}, {r['saddle_eigenvalues'][1]:.3g} | "
                      f"{'yes' if r['converged'] else 'NO'} ({r['iterations']} steps) |")
        # The up continuation's buckled state has other beads at the bottom
        # than the disc (bead-by-bead RMS 0.2-0.7 sigma for shapes 0.01-0.02
        # sigma apart): a band between them would roll the shell. The same
        # minimum reached from the disc's end has the disc's labels.
        xb = buckled_on_the_disc_labels(cs, cb, xb)
        t0 = time.perf_counter()
        b, cached = run_band(f"critical_labels_cs{cs:g}_cb{cb:g}", cb, MESH, xd, xb, SETTINGS,
                             lambda m: print(m, flush=True), source="stable_states.py", cs=cs)
        w = b["saddle_eigenvalues"]
        if b["converged"] and w[1] < -1e-4:
            b = _broken(cs, cb, xd, xb, b, lines)
            w = b["saddle_eigenvalues"]
        e = np.asarray(b["energies"])
        lines.append(
            f"| {cs:g} | {cb:g} | {dE:+.4f} | {b['barrier_forward']:.4f} | "
            f"{b['barrier_backward']:.4f} | {hr(xd, MESH):.4f}, {b['hr_ts']:.4f}, "
            f"{hr(xb, MESH):.4f} | {w[0]:.3g}, {w[1]:.3g} | "
            f"{'yes' if b['converged'] else 'NO'} ({b['iterations']} steps, max force "
            f"{b['max_force']:.1e}) | {b['wall']:.0f} | "
            f"{np.sqrt(np.mean(np.sum((b['images'][-1] - b['images'][0]) ** 2, axis=1))):.3f} |")
        print(lines[-1], f"({'cached' if cached else f'{time.perf_counter() - t0:.0f} s'})",
              flush=True)
        s = np.asarray(b["path_length"])
        ax.plot(s / s[-1], e - e[0], "o-", ms=3, label=f"$C_s$ = {cs:g}, $C_b$ = {cb:g}")
        common.write_markdown(os.path.join(HERE, "report.md"),
                               lines + rolled + ["", "![bands](mep_critical.png)"])
        ax.set_xlabel("reaction coordinate (path length, normalised)")
        ax.set_ylabel("$E - E_{disc}$ ($\\epsilon$)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(os.path.join(HERE, "mep_critical.png"), dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
