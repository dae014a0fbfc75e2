"""Where the time of ``adhesive-shell reproduce`` goes: the continuation
steps' relaxations, the minimum checks, and the relaxations from states pushed
off a saddle.

    python benchmarks/reproduce_parts.py         # writes the section "Where reproduce's
                                                 # time goes" of benchmarks/results/RESULTS.md
                                                 # (~13 min on one core)
    python benchmarks/reproduce_parts.py --cs 300 --cb 2:8:0.25   # one row (~1 min)

Runs ``paper.reproduce`` (its defaults, the paper's grid unless ``--cs``/``--cb``)
in this process with one worker, so that every call can be timed: the
sweeps' ``relax_batch`` (continuation steps, their bisections at jumps and
the steps that reach a grid point after one), ``stability.check_minima``
(warm and cold starts) and ``stability``'s ``relax_batch`` (the two
relaxations of each push off a saddle) are wrapped, each call's inputs made
ready before its clock starts and its outputs after it stops. So the parts
are each call's own wall time, without the overlap JAX's asynchronous
dispatch would give; the rest is Figure 2, compilations outside the wrapped
calls, the transition analysis and the figures. The outputs go to a
temporary directory, or to ``--out DIR``.

Then the expected scaling with K workers, from the same run: each chunk's
wall time (one C_s row, both branches: the time between the progress
reports of consecutive chunks, the first one's compilations included) and
the rest of the run (Figure 2, the analysis, the figures), which one process
does alone. With K workers the chunks go, in the grid's order, to whichever
worker is free (``parallel.run_chunks``), so the expected wall time is that
rest plus the makespan of this list schedule of the measured chunk times:
an estimate for K free cores, each worker's start and its loading of the
compiled programs not counted.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _report  # noqa: E402  (float64, the package on sys.path)
import jax  # noqa: E402
import numpy as np  # noqa: E402

from adhesive_shell import paper, stability, sweep  # noqa: E402
from adhesive_shell.sweep import DEFAULT_CB, parse_values  # noqa: E402

PARTS = collections.defaultdict(float)
COUNTS = collections.Counter()
#: (time, message) of every progress report of the branches' chunks.
REPORTS = []


def _record(done, total, message):
    REPORTS.append((time.perf_counter(), message))


def makespan(times, k):
    """Wall time of tasks of ``times`` handed in order to whichever of k
    workers is free first (a list schedule)."""
    free = [0.0] * k
    for t in times:
        i = min(range(k), key=free.__getitem__)
        free[i] += t
    return max(free)


def _timed_check(check_minima):
    def wrapped(*args, **kw):
        jax.block_until_ready(args[1])
        t = time.perf_counter()
        out = jax.block_until_ready(check_minima(*args, **kw))
        PARTS["check"] += time.perf_counter() - t
        it = np.asarray(out.iterations)
        cold = kw.get("iterations") is not None and np.max(kw["iterations"]) > \
            stability.MinimumCheck().warm_iterations
        key = "cold" if cold else "warm"
        COUNTS[f"check_{key}_calls"] += 1
        COUNTS[f"check_{key}_iterations"] += int(it.sum())
        return out
    return wrapped


def _timed_relax(relax_batch, part):
    def wrapped(params, x, *args, **kw):
        jax.block_until_ready(x)
        t = time.perf_counter()
        out = jax.block_until_ready(relax_batch(params, x, *args, **kw))
        PARTS[part] += time.perf_counter() - t
        COUNTS[f"{part}_calls"] += 1
        COUNTS[f"{part}_iterations"] += int(np.asarray(out.iterations).sum())
        return out
    return wrapped


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cs", default=None, help="C_s values (default: the paper's grid)")
    ap.add_argument("--cb", default=None, help="C_b grid (default 2:12:0.25)")
    ap.add_argument("--out", default=None, help="keep reproduce's outputs in this directory")
    args = ap.parse_args(argv)
    cs = paper.REPRODUCE_CS if args.cs is None else parse_values(args.cs, "--cs")
    cb = DEFAULT_CB if args.cb is None else parse_values(args.cb, "--cb")
    stability.check_minima = _timed_check(stability.check_minima)
    stability.relax_batch = _timed_relax(stability.relax_batch, "push")
    sweep.relax_batch = _timed_relax(sweep.relax_batch, "step")
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        summary = paper.reproduce(args.out or tmp, cs, cb, workers=1, progress=_record)
        wall = time.perf_counter() - t
    parts = dict(PARTS)
    rest = wall - sum(parts.values())
    command = "python benchmarks/reproduce_parts.py" + (
        f" --cs {args.cs}" if args.cs else "") + (f" --cb {args.cb}" if args.cb else "")
    n = len(cs) * len(cb)
    lines = ["## Where reproduce's time goes", "",
             f"Command: `{command}`. {_report.machine_line()}", "",
             f"`paper.reproduce` with its defaults on {len(cs)} C_s rows x {len(cb)} C_b values "
             f"({n} states a branch, both branches, every state checked, jumps refined), one "
             "worker, each wrapped call timed on its own (the script's docstring). Timings "
             f"from summary.json: Figure 2 {summary['timings']['figure2_s']:.0f} s, branches "
             f"{summary['timings']['branches_s']:.0f} s.", "",
             "| part | wall s | share | calls | iterations |", "|---|---|---|---|---|"]

    def counted(*keys):
        return (sum(COUNTS[f"{k}_calls"] for k in keys),
                sum(COUNTS[f"{k}_iterations"] for k in keys))

    rows = (("continuation steps (relaxations, refinement included)", parts.get("step", 0.0),
             counted("step")),
            ("minimum checks, warm starts", None, counted("check_warm")),
            ("minimum checks, cold starts", None, counted("check_cold")),
            ("pushes off a saddle (two relaxations each)", parts.get("push", 0.0),
             counted("push")),
            ("minimum checks, all", parts.get("check", 0.0), counted("check_warm", "check_cold")),
            ("the rest (Figure 2, compilations, analysis, figures)", rest, ("", "")),
            ("whole run", wall, ("", "")))
    for name, sec, (calls, iterations) in rows:
        timed = "|  |  |" if sec is None else f"| {sec:.0f} | {sec / wall:.0%} |"
        lines.append(f"| {name} {timed} {calls} | {iterations} |")
    stamps = [t for t, m in REPORTS if m.endswith("computing") or " done," in m]
    chunks = np.diff(stamps)
    if len(chunks) == len(cs):
        serial = wall - float(chunks.sum())
        lines += ["", f"Each chunk (one C_s row, both branches), s, in the grid's order (the first "
                  f"with the compilations): {', '.join(f'{v:.0f}' for v in chunks)}; the rest "
                  f"of the run, one process's alone: {serial:.0f} s. Expected with K workers "
                  "(the docstring's list schedule of these chunk times, K free cores):", "",
                  "| workers K | expected wall s | expected speed-up |", "|---|---|---|"]
        for k in sorted({1, 2, 4, 8, 16, len(cs)}):
            t_k = serial + makespan(chunks, k)
            lines.append(f"| {k} | {t_k:.0f} | {wall / t_k:.2f} |")
        lines += ["", f"From {len(cs)} workers on, the longest chunk, {chunks.max():.0f} s, "
                  f"sets the branches' time: at most {wall / (serial + chunks.max()):.1f}x."]
    _report.write_section("RESULTS.md", "Where reproduce's time goes", lines)
    print("\n".join(lines))
    print(json.dumps({"wall": wall, **parts, **COUNTS}))


if __name__ == "__main__":
    main()
