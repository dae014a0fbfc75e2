"""How well does ``fit`` recover known constants from a measured point cloud,
and from shapes seen in part on the paper's mesh?

    python studies/fit_recovery/run.py      # writes studies/fit_recovery/report.md
    python studies/fit_recovery/run.py --default-starts   # its last section alone

Run time: the six fits' wall times are in report.md (2 cores), plus the
target relaxations. Each fit computes the profile intervals (fit's default).

For one point in each of the classes (b), (c), (d), on a coarse mesh (nu = 5,
N = 252, where the classes sit at other constants) and on the paper's mesh
(nu = 9, N = 812, Figure 2's points), and on the paper's mesh a stiff, nearly
spherical shell (1000, 1000) of class (a), whose C_b the shape hardly
shows: relax at known (C_s, C_b), sample M = 400
points uniformly on the triangles, rotate them about z by a random angle,
shift them in x and y, add Gaussian noise (1e-3 sigma), and fit from a start
off by factors (1.3, 1/1.2). Reports the fitted constants, their standard
errors, the errors in units of those, the 95% profile intervals (and whether
each constant is identified, and whether both contain the truth), the loss,
the correlation of neighbouring residuals (fitting.misfit_correlation:
whether the model fits the data to their noise), how many fits the hops
started and how many default starts the fit fell back on (fit's docstring,
"Buckled targets") and the wall time. Then the
shapes seen in part (PARTIAL) on the paper's mesh: a disc as a height map, a
side view and a confocal stack without its contact region, and a ring as a
height map. Last (``--default-starts``, which rewrites that section of
report.md alone): buckled targets fitted as ``adhesive-shell fit`` does,
from the default starts (Figure 2's four points, the race, every core):
those the start 30% off misses, and buckled shapes at constants that are
none of the starts.
"""

import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np

import adhesive_shell as a
from adhesive_shell.fitting import fit, sample_cloud
from adhesive_shell.implicit import equilibrium

CASES = {5: [(100.0, 4.0), (50.0, 2.0), (150.0, 0.6)],
         9: [(150.0, 9.0), (150.0, 2.0), (100.0, 1.1), (1000.0, 1000.0)]}
#: Shapes seen in part on the paper's mesh: (kind, C_s, C_b). The settings of
#: each kind are studies/partial_views's (pixels 0.08 sigma and z noise
#: 2e-3 sigma; 60 heights of a side view, noise 2e-3 sigma; 500 points of
#: noise 1e-3 sigma above z = 1.6 sigma).
PARTIAL = [("height map", 150.0, 9.0), ("side view", 150.0, 9.0),
           ("confocal without contact", 150.0, 9.0), ("height map", 150.0, 2.0)]


#: Fitted from the default starts: (kind, C_s, C_b), "cloud" as CASES.
DEFAULT_STARTS = [("cloud", 150.0, 2.0), ("cloud", 100.0, 1.1), ("height map", 150.0, 2.0),
                  ("cloud", 350.0, 2.0), ("height map", 350.0, 2.0)]
DEFAULT_TITLE = "## From the default starts"


def measure(kind, x, faces, rng):
    return common.measure_partial(kind, x, faces, rng)


def fitted_row(label, kind, mesh, cs, cb, **options):
    """Relax the target at (cs, cb) on ``mesh`` (plain L-BFGS, as the fit's
    own relaxations and tests/test_fit.py: from the seeded start it reaches
    the polygon at (150, 0.6) on nu = 5), measure it as ``kind`` ("cloud":
    sample_cloud; else measure), fit it with ``options`` and return the
    report's row, printed."""
    x, ok = equilibrium(a.Params.create(cs, cb), mesh, tol=1e-9, precondition="none")
    cls = a.observables.classify(np.asarray(x), mesh)
    rng = np.random.default_rng(int(cs * cb) + (0 if kind == "cloud" else 7))
    faces = np.asarray(mesh.faces)
    data = (sample_cloud(np.asarray(x), faces, rng) if kind == "cloud"
            else measure(kind, np.asarray(x), faces, rng))
    t = time.perf_counter()
    r = fit(data, mesh, **options)
    wall = time.perf_counter() - t
    line = row(label, f"{cls[0]}{'' if cls[0] != 'd' else f' k={cls[1]}'}", cs, cb, r, wall)
    print(line, flush=True)
    return line


def interval(bounds, identified):
    lo, hi = bounds
    return f"({lo:.4g}, {hi:.4g}){'' if identified else ' not identified'}"


def row(label, cls, cs, cb, r, wall):
    ok = all(lo <= t <= hi for (lo, hi), t in zip((r.C_s_interval, r.C_b_interval), (cs, cb)))
    hops = sum(s["hop"] for s in r.starts)
    fallback = sum(s["fallback"] for s in r.starts)
    return (f"| {label} | {cls} | ({cs:g}, {cb:g}) | {r.C_s:.4g} ± {r.C_s_std:.2g} | "
            f"{r.C_b:.4g} ± {r.C_b_std:.2g} | "
            f"{(r.C_s - cs) / r.C_s_std:+.2f}, {(r.C_b - cb) / r.C_b_std:+.2f} | "
            f"{interval(r.C_s_interval, r.C_s_identified)} | "
            f"{interval(r.C_b_interval, r.C_b_identified)} | {'yes' if ok else 'no'} | "
            f"{r.loss:.3g} | "
            f"{r.misfit_correlation:.2f}{'' if r.model_fits else ' (model misses data)'} | "
            f"{hops} | {fallback} | {r.converged} | {wall:.1f} |")


def default_starts(report):
    """The section DEFAULT_TITLE of ``report`` (replaced where present)."""
    mesh = a.icosphere(9, 0.75)
    lines = [DEFAULT_TITLE, "", "Command: `python studies/fit_recovery/run.py --default-starts`. "
             "Buckled targets on the paper's mesh (nu = 9, N = 812), measured as above (a cloud: "
             "M = 400, noise 1e-3 sigma; a height map: studies/partial_views's settings), fitted "
             "as `adhesive-shell fit` does: from the default starts (Figure 2's four points), the "
             "race between them, every core (`workers=None`), the profile. (350, 2) is none of "
             "the starts.", "", HEADER.replace("| mesh | class |", "| kind | class |"),
             HEADER_RULE]
    for kind, cs, cb in DEFAULT_STARTS:
        lines.append(fitted_row(kind, kind, mesh, cs, cb, workers=None, progress=False))
    text = open(report).read().split("\n") if os.path.exists(report) else []
    if DEFAULT_TITLE in text:
        text = text[:text.index(DEFAULT_TITLE)]
    while text and not text[-1]:
        text.pop()
    common.write_markdown(report, text + [""] + lines)


HEADER = ("| mesh | class | true (C_s, C_b) | fitted C_s | fitted C_b | error / std (C_s, C_b) "
          "| 95% profile C_s | 95% profile C_b | intervals contain the truth | loss | "
          "neighbour correlation | hop fits | default starts fitted | converged | wall s |")
HEADER_RULE = "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"


def main():
    report = os.path.join(os.path.dirname(os.path.abspath(__file__)), "report.md")
    if sys.argv[1:] == ["--default-starts"]:
        return default_starts(report)
    lines = ["# Fit recovery from a measured shape", "",
             "Question: how well does `fit` recover known constants from a measured point cloud, "
             "and from shapes seen in part on the paper's mesh?",
             "", "Command: `python studies/fit_recovery/run.py`. M = 400 points sampled on the "
             "triangles, random rotation about z and x/y shift, noise 1e-3 sigma; start at "
             "(1.3 C_s, C_b / 1.2); float64.", "",
             HEADER, HEADER_RULE]
    for nu, cases in CASES.items():
        mesh = a.icosphere(nu, 0.75)
        for cs, cb in cases:
            lines.append(fitted_row(f"nu={nu} N={mesh.n_beads}", "cloud", mesh, cs, cb,
                                    starts=[(cs * 1.3, cb / 1.2)]))
    lines += ["", "Shapes seen in part on the paper's mesh (nu = 9, N = 812), fitted from the "
              "same start (1.3 C_s, C_b / 1.2) with the profile; the settings of each kind are "
              "studies/partial_views's (run.py's PARTIAL).", "",
              lines[6].replace("| mesh | class |", "| kind | class |"), lines[7]]
    mesh = a.icosphere(9, 0.75)
    for kind, cs, cb in PARTIAL:
        lines.append(fitted_row(kind, kind, mesh, cs, cb, starts=[(cs * 1.3, cb / 1.2)],
                                progress=False))
        common.write_markdown(report, lines)
    default_starts(report)


if __name__ == "__main__":
    main()
