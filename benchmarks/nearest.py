"""A fit's correspondences: ``measurement.nearest_triangle`` with its
candidates looked up in a grid of cubes (the package's) against the same
function with the candidates among every triangle (how it was before),
side by side, and one pose search (``fitting._start_pose``) each way.

    python benchmarks/nearest.py             # writes the "Nearest triangles" section
                                             # of benchmarks/results/RESULTS.md (~1 min)
    python benchmarks/nearest.py --repeats 3

Case: the disc (150, 9) relaxed on the paper's mesh (N = 812, 1620
triangles), a cloud of 400 points on it (``fitting.sample_cloud``, seed 0,
as benchmarks/fit_time.py), moved by each of the pose search's 72 starting
poses (``pose_candidates``: 72 angles about z, centroids matched), as a
fit's search renews them. Reported: whether both ways give the same
triangle for every point at every pose, the median time per call
(interleaved, ``--repeats`` rounds of the 72 poses each way), and the
median wall time of one pose search at the shape each way; this
process's CPU time beside it.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _report  # noqa: E402  (float64, the package on sys.path)
import numpy as np  # noqa: E402

import adhesive_shell as a  # noqa: E402
from adhesive_shell import fitting, measurement  # noqa: E402
from adhesive_shell.implicit import equilibrium  # noqa: E402


def every_centre(centres, tri, pts, k):
    """The k nearest centres among every triangle (the candidates before the
    grid), sorted by index."""
    d2 = measurement._centre_distance2(pts, centres)
    return np.sort(np.argpartition(d2, k - 1, axis=1)[:, :k], axis=1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    mesh = a.icosphere(9, 0.75)
    faces = np.asarray(mesh.faces)
    x, ok = equilibrium(a.Params.create(150.0, 9.0), mesh, tol=1e-9, precondition="none")
    x = np.asarray(x)
    cloud = fitting.sample_cloud(x, faces, np.random.default_rng(0))
    kind, data = fitting.check_target(cloud)
    ctx = fitting._setup(kind, data, mesh, 1.0, 1.0, a.PAPER_SCENE, 1e-8, 0, 0)
    problem = ctx.problem
    moved = [problem.moved_now(p) for p in problem.pose_candidates(x)]
    grid = measurement._nearest_centres
    ways = {"grid": grid, "every triangle": every_centre}

    def use(way):
        measurement._nearest_centres = ways[way]

    same = True
    for pts in moved:
        use("grid")
        g = measurement.nearest_triangle(x, faces, pts)
        use("every triangle")
        same &= bool((measurement.nearest_triangle(x, faces, pts) == g).all())
    calls = {w: [] for w in ways}
    searches = {w: [] for w in ways}
    poses = {}
    try:
        for _ in range(args.repeats):
            for way in ways:
                use(way)
                t, c = time.perf_counter(), time.process_time()
                for pts in moved:
                    measurement.nearest_triangle(x, faces, pts)
                calls[way].append(((time.perf_counter() - t) / len(moved),
                                   (time.process_time() - c) / len(moved)))
        for _ in range(max(1, args.repeats // 2)):
            for way in ways:
                use(way)
                t, c = time.perf_counter(), time.process_time()
                poses[way] = fitting._start_pose(problem, ctx.res, ctx.pose_jac, x)
                searches[way].append((time.perf_counter() - t, time.process_time() - c))
    finally:
        measurement._nearest_centres = grid
    med = {w: np.median(np.asarray(calls[w]), axis=0) for w in ways}
    ms = {w: np.median(np.asarray(searches[w]), axis=0) for w in ways}
    lines = ["## Nearest triangles", "",
             f"Command: `python benchmarks/nearest.py --repeats {args.repeats}`. "
             f"{_report.machine_line()}", "",
             "`measurement.nearest_triangle` (the exact nearest triangle of each point among "
             "the 8 with the nearest centres) for 400 points of a cloud of the disc (150, 9) on "
             "the paper's mesh (1620 triangles), at each of the pose search's 72 starting "
             "poses: the candidates looked up in a grid of cubes (the package's) against among "
             "every triangle (before); interleaved, medians of "
             f"{args.repeats} rounds. Then one pose search (`fitting._start_pose`: 72 angles, "
             "a few Gauss-Newton steps each, the best 4 refined) at that shape each way, "
             f"median of {max(1, args.repeats // 2)}.", "",
             "| | grid | every triangle | every triangle / grid |", "|---|---|---|---|",
             f"| one call, wall ms | {1e3 * med['grid'][0]:.2f} | "
             f"{1e3 * med['every triangle'][0]:.2f} | "
             f"{med['every triangle'][0] / med['grid'][0]:.2f} |",
             f"| one call, CPU ms | {1e3 * med['grid'][1]:.2f} | "
             f"{1e3 * med['every triangle'][1]:.2f} | "
             f"{med['every triangle'][1] / med['grid'][1]:.2f} |",
             f"| one pose search, wall s | {ms['grid'][0]:.2f} | {ms['every triangle'][0]:.2f} | "
             f"{ms['every triangle'][0] / ms['grid'][0]:.2f} |",
             f"| one pose search, CPU s | {ms['grid'][1]:.2f} | {ms['every triangle'][1]:.2f} | "
             f"{ms['every triangle'][1] / ms['grid'][1]:.2f} |", "",
             f"The same triangle for every point at every pose: {'yes' if same else 'no'}; "
             "the same pose found by both searches: "
             f"{'yes' if np.array_equal(poses['grid'], poses['every triangle']) else 'no'}."]
    _report.write_section("RESULTS.md", "Nearest triangles", lines)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
