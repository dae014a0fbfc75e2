#!/usr/bin/env python
"""What the command line's compilation cache saves: each command run with an
empty cache directory (a first run) and again with the one that run filled
(every later run).

    python benchmarks/compile_cache.py              # ~4 min on 2 cores
    python benchmarks/compile_cache.py --repeats 3

For each command (``relax`` at (150, 2) and ``figure2`` on the paper's mesh,
their defaults), ``--repeats`` times: a fresh cache directory
(``ADHESIVE_SHELL_CACHE``; JAX's own settings removed from the environment),
the command in a fresh subprocess (cold), then again (warm); wall time of
the whole command, from start to exit. Reported: the median of each, their
ratio, the cache's size, and whether the warm run wrote the same numbers
(``observables.json`` / ``figure2.json``, timings left out).

Writes the section "Compilation cache" of benchmarks/results/RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _report  # noqa: E402  (float64, the package on sys.path)
import numpy as np  # noqa: E402


COMMANDS = {"relax": (["relax", "--cs", "150", "--cb", "2"], "observables.json"),
            "figure2": (["figure2"], "figure2.json")}


def numbers(path):
    """The record without its timings (they differ from run to run)."""
    def strip(v):
        if isinstance(v, dict):
            return {k: strip(w) for k, w in v.items() if "time" not in k and "wall" not in k}
        if isinstance(v, list):
            return [strip(w) for w in v]
        return v
    with open(path) as f:
        return strip(json.load(f))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--commands", default=",".join(COMMANDS))
    args = ap.parse_args(argv)
    cmd0 = _report.cli_command()
    tmp = tempfile.mkdtemp(prefix="compile-cache-")
    rows = []
    for name in args.commands.split(","):
        argv_, record = COMMANDS[name]
        walls = {"cold": [], "warm": []}
        same, size = True, 0
        for rep in range(args.repeats):
            cache = os.path.join(tmp, f"cache-{name}-{rep}")
            got = {}
            for kind in ("cold", "warm"):
                out = os.path.join(tmp, f"{name}-{rep}-{kind}")
                t = time.perf_counter()
                proc = subprocess.run(cmd0 + argv_ + ["--out", out], capture_output=True,
                                      text=True, env=_report.cache_env(cache))
                walls[kind].append(time.perf_counter() - t)
                if proc.returncode != 0:
                    raise SystemExit(f"{name} failed ({proc.returncode}): {proc.stderr[-2000:]}")
                got[kind] = numbers(os.path.join(out, record))
                if kind == "cold":
                    size = sum(os.path.getsize(os.path.join(cache, f)) for f in os.listdir(cache))
            same = same and got["cold"] == got["warm"]
            print(name, rep, {k: round(v[-1], 1) for k, v in walls.items()}, flush=True)
        cold, warm = (float(np.median(walls[k])) for k in ("cold", "warm"))
        rows.append(dict(name=name, argv=" ".join(argv_), cold=cold, warm=warm, same=same,
                         size=size, walls=walls))
    shutil.rmtree(tmp, ignore_errors=True)
    lines = ["## Compilation cache", "",
             f"Command: `python benchmarks/compile_cache.py --repeats {args.repeats}`. "
             f"{_report.machine_line()}", "",
             "Each command in a fresh process with an empty cache directory (cold: a first run), "
             "then again with the directory that run filled (warm: every later run); wall time "
             f"of the whole command, median of {args.repeats}.", "",
             "| command | cold s | warm s | warm / cold | cache MB | same numbers |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| `adhesive-shell {r['argv']}` | {r['cold']:.1f} | {r['warm']:.1f} | "
                     f"{r['warm'] / r['cold']:.2f} | {r['size'] / 1e6:.1f} | "
                     f"{'yes' if r['same'] else 'no'} |")
    _report.write_section("RESULTS.md", "Compilation cache", lines)


if __name__ == "__main__":
    main()
