"""Are the error bars of fits to shapes seen in part right?

    python studies/partial_views/run.py [SEEDS]     # writes studies/partial_views/report.md

Run time: about 4 minutes on 2 cores with SEEDS = 6 (report.md records each
part's wall time).

One class (b) disc, relaxed at (C_s, C_b) = (100, 4) on icosphere(5) (the
mesh of tests/test_measurement.py), measured in three partial ways, each
SEEDS times with fresh noise, pose and sampling:

* an AFM height map (fitting.HeightMap; measurement.height_map, pixels
  0.08 sigma, z noise 2e-3 sigma);
* a side view (measurement.silhouette: 60 heights, the outline's two points
  at each, noise 2e-3 sigma on u and z);
* a confocal stack without its contact region (fitting.sample_cloud, 500
  points, noise 1e-3 sigma, only those above z = 1.6 sigma kept).

Each measurement is fitted from one start, (130, 3.3), without the profile;
the report gives each fit's error in units of its Gauss-Newton standard
error, and their root mean square per kind: near 1 where the error bars are
right, well above 1 where they are too tight. Then one measurement of each
kind is fitted as a user would, from the default starts with the profile,
and the report says whether each 95% interval contains the truth (with the
race between the starts, the default). Last, the side view is fitted so
again without the race (fit(race=False)), and each start's end is listed
with and without it.
"""

import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np

import adhesive_shell as a
from adhesive_shell.implicit import equilibrium

TRUTH = (100.0, 4.0)


def measure(kind, x, faces, rng):
    return common.measure_partial(kind, x, faces, rng)


def size(data):
    return len(data) if isinstance(data, np.ndarray) else len(data.points)


def main():
    seeds = int(sys.argv[1]) if len(sys.argv) > 1 else 6
    mesh = a.icosphere(5, 0.75)
    x, ok = equilibrium(a.Params.create(*TRUTH), mesh, tol=1e-9, precondition="none")
    assert bool(ok)
    x = np.asarray(x)
    faces = np.asarray(mesh.faces)
    kinds = ("height map", "side view", "confocal without contact")
    lines = ["# Error bars of fits to shapes seen in part", "",
             "Question: are the error bars of fits to a height map, a side view and a confocal "
             "stack without its contact region right?", "",
             f"Command: `python studies/partial_views/run.py {seeds}`. A class (b) disc at "
             f"(C_s, C_b) = {TRUTH} on icosphere(5), measured {seeds} times per kind (run.py's "
             "docstring has the settings); fitted from (130, 3.3) without the profile.", "",
             "| kind | points | seed | C_s | C_b | error / std (C_s, C_b) | loss |",
             "|---|---|---|---|---|---|---|"]
    rms = {}
    for kind in kinds:
        t0 = time.perf_counter()
        z = []
        for seed in range(seeds):
            data = measure(kind, x, faces, np.random.default_rng(100 + seed))
            r = a.fit(data, mesh, starts=[(130.0, 3.3)], progress=False, profile=False)
            e = ((r.C_s - TRUTH[0]) / r.C_s_std, (r.C_b - TRUTH[1]) / r.C_b_std)
            z.append(e)
            lines.append(f"| {kind} | {size(data)} | {seed} | {r.C_s:.2f} ± {r.C_s_std:.2f} | "
                         f"{r.C_b:.3f} ± {r.C_b_std:.3f} | {e[0]:+.2f}, {e[1]:+.2f} | "
                         f"{r.loss:.3g} |")
            print(lines[-1], flush=True)
        rms[kind] = (np.sqrt(np.mean(np.square(z), axis=0)), time.perf_counter() - t0)
    lines += ["", "| kind | rms error / std (C_s, C_b) | wall s |", "|---|---|---|"]
    lines += [f"| {k} | {v[0][0]:.2f}, {v[0][1]:.2f} | {v[1]:.0f} |" for k, v in rms.items()]
    lines += ["", "As a user would: the default starts (Figure 2's four points) and the profile, "
              "one measurement per kind (seed 0).", "",
              "| kind | C_s, 95% interval, identified | C_b, 95% interval, identified | "
              "contains the truth | neighbour correlation | converged | wall s |",
              "|---|---|---|---|---|---|---|"]
    for kind in kinds:
        data = measure(kind, x, faces, np.random.default_rng(100))
        t0 = time.perf_counter()
        r = a.fit(data, mesh, progress=False)
        wall = time.perf_counter() - t0
        inside = all(lo <= t <= hi for (lo, hi), t in zip((r.C_s_interval, r.C_b_interval), TRUTH))
        lines.append(f"| {kind} | {r.C_s:.2f}, ({r.C_s_interval[0]:.2f}, {r.C_s_interval[1]:.2f}),"
                     f" {'yes' if r.C_s_identified else 'no'} | {r.C_b:.3f}, "
                     f"({r.C_b_interval[0]:.3f}, {r.C_b_interval[1]:.3f}), "
                     f"{'yes' if r.C_b_identified else 'no'} | {'yes' if inside else 'no'} | "
                     f"{r.misfit_correlation:.3f} | {r.converged} | {wall:.0f} |")
        print(lines[-1], flush=True)
        if kind == "side view":
            side = (data, r)
    # The race on the side view: which starts it stopped, against every start run to its end.
    data, raced = side
    t0 = time.perf_counter()
    every = a.fit(data, mesh, progress=False, race=False)
    wall = time.perf_counter() - t0
    lines += ["", "The side view again, without the race between the starts (`fit(race=False)`): "
              "each start's end with the race (the default, above) and without it, and its loss "
              "without the race at the start and after each of its first iterations, * where that "
              "iteration's step was clipped at the step limit (a factor e in a constant: the "
              "start still travelling, which the race spares).", "",
              "| start | with the race: end (C_s, C_b), loss | without the race | loss history "
              "without the race |", "|---|---|---|---|"]
    for s0, s1 in zip(every.starts, raced.starts):
        lines.append(f"| ({s0['start_C_s']:g}, {s0['start_C_b']:g}) | ({s1['C_s']:.4g}, "
                     f"{s1['C_b']:.4g}), {s1['loss']:.4g}"
                     f"{': ' + s1['message'] if s1['retired'] else ''} | ({s0['C_s']:.4g}, "
                     f"{s0['C_b']:.4g}), {s0['loss']:.4g} | "
                     + ", ".join(f"{v:.3g}" + ("*" if k and s0["clipped"][k - 1] else "")
                                 for k, v in enumerate(s0["history"][:8])) + " |")
    inside = all(lo <= t <= hi for (lo, hi), t in
                 zip((every.C_s_interval, every.C_b_interval), TRUTH))
    same = (every.C_s, every.C_b) == (raced.C_s, raced.C_b)
    lines += ["", f"Without the race the fit reports C_s = {every.C_s:.2f}, 95% interval "
              f"({every.C_s_interval[0]:.2f}, {every.C_s_interval[1]:.2f}), "
              f"{'identified' if every.C_s_identified else 'not identified'}; C_b = "
              f"{every.C_b:.3f}, ({every.C_b_interval[0]:.3f}, {every.C_b_interval[1]:.3f}); "
              f"the intervals {'contain' if inside else 'do not contain'} the truth; "
              f"{wall:.0f} s; the same constants as with the race: {'yes' if same else 'no'}."]
    print(lines[-1], flush=True)
    common.write_markdown(os.path.join(os.path.dirname(os.path.abspath(__file__)), "report.md"),
                          lines)


if __name__ == "__main__":
    main()
