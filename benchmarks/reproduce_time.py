"""The wall time of ``adhesive-shell reproduce``, run against run.

    python benchmarks/reproduce_time.py DIR [DIR ...] [--note TEXT]

Each DIR is the output of one ``adhesive-shell reproduce --out DIR ...`` (its
summary.json records the timings and the settings: workers, preconditioner,
check, refinement). The first DIR is the reference: every other run's branch
states are compared with its, state by state (E_tot, shape class, index,
pushes), so a faster setting is shown to give the same results. The runs
are separate processes at different times on a shared machine: their ratios
are indicative (rerun to see the spread).

Writes benchmarks/results/RESULTS.md, section "reproduce wall time".
"""

import json
import os
import platform
import sys

import _report
import numpy as np


def _load(path):
    with open(os.path.join(path, "summary.json")) as f:
        summary = json.load(f)
    states = {p: np.load(os.path.join(path, f"{p}.npz")) for p in ("down", "up")}
    return summary, states


def _same(ref, other):
    """'identical', or the largest E_tot difference and what else differs."""
    worst, differs = 0.0, []
    for p in ("down", "up"):
        a, b = ref[p], other[p]
        if a["E_tot"].shape != b["E_tot"].shape:
            return "different grids"
        worst = max(worst, float(np.max(np.abs(a["E_tot"] - b["E_tot"]))))
        for name in ("shape_class", "index", "pushes"):
            if not np.array_equal(a[name], b[name]):
                differs.append(f"{p} {name}")
    if worst == 0.0 and not differs:
        return "identical (E_tot, classes, indices, pushes)"
    return f"max abs E_tot difference {worst:.2g}" + (f"; differ: {', '.join(differs)}"
                                                      if differs else "")


def main():
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+")
    ap.add_argument("--note", default="", help="a sentence on where the runs came from")
    args = ap.parse_args()
    dirs = args.dirs
    runs = [(d, *_load(d)) for d in dirs]
    ref = runs[0]
    lines = ["## reproduce wall time", "",
             "Command: `python benchmarks/reproduce_time.py " + " ".join(
                 os.path.basename(os.path.normpath(d)) for d in dirs) + "` on the outputs of "
             "`time adhesive-shell reproduce --out DIR [--workers K]` "
             f"({platform.machine()}, {os.cpu_count()} cores, shared; each run alone on the "
             "machine). Times from each summary.json.", "",
             "| run | workers | precondition | check, refine | Figure 2 s | rows s | total s | "
             "total / first | states against the first |",
             "|---|---|---|---|---|---|---|---|---|"]
    total0 = None
    for d, summary, states in runs:
        t, s = summary["timings"], summary["settings"]
        total = t["figure2_s"] + t["branches_s"]
        total0 = total if total0 is None else total0
        lines.append(
            f"| {os.path.basename(os.path.normpath(d))} | {s.get('workers', '1 (not recorded)')} | "
            f"{s.get('precondition', 'none (before it was recorded)')} | "
            f"{s.get('check_minima')}, {s.get('refine')} | {t['figure2_s']:.0f} | "
            f"{t['branches_s']:.0f} | {total:.0f} | {total / total0:.2f} | "
            + ("(reference)" if d == ref[0] else _same(ref[2], states)) + " |")
    if args.note:
        lines += ["", args.note]
    _report.write_section("RESULTS.md", "reproduce wall time", lines)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
