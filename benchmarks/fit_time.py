#!/usr/bin/env python
"""The wall time of a fit on the paper's mesh, as a user runs it: the
command line with its defaults, the starts in 1 and in K worker processes,
with the race between the starts (the default) and without it
(``--no-race``).

    python benchmarks/fit_time.py                    # ~9 min on 2 cores
    python benchmarks/fit_time.py --runs 2:on,2:on:warm,2:off --targets '150,9;120,5'
    python benchmarks/fit_time.py --runs 2:on --targets 150,9 --repeats 2 --baseline 43ecb2b

For each target (C_s, C_b) (default the disc (150, 9), which is one of the
fit's default starts, and (120, 5), which is none): relax it on the
paper's mesh (N = 812, plain L-BFGS to 1e-9, as studies/fit_recovery), sample
400 points on the triangles with 1e-3 sigma noise, a random rotation about z
and shift (``fitting.sample_cloud``, seed 0), save them, and time
``adhesive-shell fit CLOUD.npy --json OUT --workers K [--no-race]`` in a
fresh subprocess from start to exit (its defaults: Figure 2's four starts,
the profile, the hops where the model misses the data), for each
run K:on|off[:warm] of ``--runs``, one after the other. Each run gets an
empty compilation cache (``ADHESIVE_SHELL_CACHE``, a fresh directory: what
a first run sees), except a run marked ``warm``, which gets the cache of the
target's run before it (what every later run sees). Reported: wall s, the
starts the race stopped, the fitted constants, their 95% profile intervals
and whether they contain the truth; and whether every run gave the same
constants.

``--baseline COMMIT``: each run also with the package at COMMIT (a git
worktree of it first on PYTHONPATH; both as ``python -m
adhesive_shell.cli``), right after the one with this package, so that the
two see the same load; ``--repeats R`` does all of it R times. The ratio of
the medians is reported, and whether the two gave the same constants.

Writes the section "Fit wall time" of benchmarks/results/RESULTS.md, and
every run's record (each start with its loss history) to
benchmarks/results/fit_time.json.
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

import adhesive_shell as a  # noqa: E402
from adhesive_shell import parallel  # noqa: E402
from adhesive_shell.fitting import sample_cloud  # noqa: E402
from adhesive_shell.implicit import equilibrium  # noqa: E402


def interval(v):
    """A JSON interval [low, high] (high None where open) as text."""
    if not v:
        return "-"
    return f"({v[0]:.4g}, {'inf' if v[1] is None else f'{v[1]:.4g}'})"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    k = parallel.available_cores()
    ap.add_argument("--runs", default=f"{k}:on,{k}:on:warm,{k}:off",
                    help="WORKERS:on|off[:warm][,...]: worker processes, the race on or off, "
                         "and warm: the compilation cache of the run before")
    ap.add_argument("--targets", default="150,9;120,5",
                    help="C_S,C_B[;C_S,C_B...] (default: a disc at one of the default starts, "
                         "and one between them)")
    ap.add_argument("--baseline", metavar="COMMIT",
                    help="also run each fit with the package at this commit, interleaved")
    ap.add_argument("--repeats", type=int, default=1, help="times to do every run")
    args = ap.parse_args(argv)
    runs = [(int(r.split(":")[0]), r.split(":")[1] == "on", r.split(":")[2:] == ["warm"])
            for r in args.runs.split(",")]
    packages = [("this package", None)]
    if args.baseline:
        base = tempfile.mkdtemp(prefix="fit-time-baseline-")
        subprocess.run(["git", "worktree", "add", "--detach", base, args.baseline],
                       cwd=_report.ROOT, check=True, capture_output=True)
        packages.append((args.baseline, base))
    targets = [tuple(float(v) for v in t.split(",")) for t in args.targets.split(";")]
    mesh = a.icosphere(9, 0.75)
    cmd0 = _report.cli_command()
    tmp = tempfile.mkdtemp(prefix="fit-time-")
    rows = []
    for cs, cb in targets:
        x, ok = equilibrium(a.Params.create(cs, cb), mesh, tol=1e-9, precondition="none")
        cloud = sample_cloud(np.asarray(x), np.asarray(mesh.faces), np.random.default_rng(0))
        path = os.path.join(tmp, f"cloud_{cs:g}_{cb:g}.npy")
        np.save(path, cloud)
        cache = {}
        for n, (k, race, warm), (package, where) in (
                (n, run, p) for _ in range(args.repeats) for n, run in enumerate(runs)
                for p in packages):
            out = os.path.join(tmp, f"fit_{cs:g}_{cb:g}_{n}.json")
            if not (warm and cache.get(package)):
                cache[package] = tempfile.mkdtemp(prefix="cache-", dir=tmp)
            env = _report.cache_env(cache[package])
            cmd = cmd0
            if args.baseline:
                cmd = [sys.executable, "-m", "adhesive_shell.cli"]
                env["PYTHONPATH"] = where or _report.ROOT
            t = time.perf_counter()
            if where is not None and n == 0:  # the baseline's package is the one imported
                found = subprocess.run(cmd[:1] + ["-c", "import adhesive_shell; "
                                                  "print(adhesive_shell.__file__)"],
                                       capture_output=True, text=True, env=env, cwd=tmp)
                assert found.stdout.startswith(where), (found.stdout, found.stderr)
            proc = subprocess.run(cmd + ["fit", path, "--json", out, "--workers", str(k),
                                         "--no-progress"] + ([] if race else ["--no-race"]),
                                  capture_output=True, text=True, env=env, cwd=tmp)
            wall = time.perf_counter() - t
            rec = json.load(open(out)) if os.path.exists(out) else {}
            if os.path.exists(out):
                os.remove(out)
            rows.append(dict(target=(cs, cb), workers=k, race=race, warm=warm, wall=wall,
                             package=package, rc=proc.returncode,
                             retired=sum(bool(v.get("retired")) for v in rec.get("starts", [])),
                             starts=rec.get("starts", []),
                             C_s=rec.get("C_s"), C_b=rec.get("C_b"),
                             C_s_interval=rec.get("C_s_interval"),
                             C_b_interval=rec.get("C_b_interval"),
                             model_fits=rec.get("model_fits")))
            print(rows[-1], flush=True)
    shutil.rmtree(tmp, ignore_errors=True)
    if args.baseline:
        subprocess.run(["git", "worktree", "remove", "--force", base], cwd=_report.ROOT,
                       capture_output=True)
    if args.baseline or args.repeats > 1:
        return _compare(args, targets, runs, packages, rows)
    _write(args, targets, rows, _report.machine_line())


def _write(args, targets, rows, machine):
    """The section "Fit wall time" and benchmarks/results/fit_time.json."""
    lines = ["## Fit wall time", "",
             f"Command: `python benchmarks/fit_time.py --runs {args.runs} --targets "
             f"'{args.targets}'`. {machine}", "",
             "`adhesive-shell fit CLOUD.npy --json OUT --workers K` with its defaults (Figure 2's "
             "four starts with the race between them, the profile, hops where needed; race off: "
             "`--no-race`, every start run to its end), 400 points with 1e-3 sigma noise on "
             "the paper's mesh (N = 812); wall time of the whole command, a fresh process "
             "(imports and compilations included). Compilation cache: cold, an empty cache "
             "directory (a first run); warm, the one the run before filled (every later run).",
             "",
             "| target (C_s, C_b) | workers | race | compilation cache | starts stopped by the "
             "race | wall s | C_s, 95% interval | C_b, 95% interval | intervals contain the truth "
             "| exit |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        cs, cb = r["target"]
        inside = (r["C_s_interval"] is not None and
                  r["C_s_interval"][0] <= cs <= (r["C_s_interval"][1] or np.inf) and
                  r["C_b_interval"][0] <= cb <= (r["C_b_interval"][1] or np.inf))
        lines.append(f"| ({cs:g}, {cb:g}) | {r['workers']} | {'on' if r['race'] else 'off'} | "
                     f"{'warm' if r['warm'] else 'cold'} | {r['retired']} | {r['wall']:.1f} | "
                     f"{r['C_s']:.4g}, {interval(r['C_s_interval'])} | "
                     f"{r['C_b']:.4g}, {interval(r['C_b_interval'])} | "
                     f"{'yes' if inside else 'no'} | {r['rc']} |")
    lines += ["", "Each start of each run: where it ended, its loss, and whether the race stopped it "
              "(`starts` of the JSON record; the hops' runs marked).", "",
              "| target | workers | race | compilation cache | start -> end (C_s, C_b), loss |",
              "|---|---|---|---|---|"]
    for r in rows:
        cells = [f"({v['start_C_s']:g}, {v['start_C_b']:g}) -> ({v['C_s']:.4g}, {v['C_b']:.4g}), "
                 f"{v['loss']:.3g}{', stopped by the race' if v.get('retired') else ''}"
                 f"{', hop' if v.get('hop') else ''}" for v in r["starts"]]
        lines.append(f"| ({r['target'][0]:g}, {r['target'][1]:g}) | {r['workers']} | "
                     f"{'on' if r['race'] else 'off'} | {'warm' if r['warm'] else 'cold'} | "
                     f"{'; '.join(cells)} |")
    for cs, cb in targets:
        sel = [r for r in rows if r["target"] == (cs, cb)]
        same = all((r["C_s"], r["C_b"]) == (sel[0]["C_s"], sel[0]["C_b"]) for r in sel)
        lines.append("")
        lines.append(f"({cs:g}, {cb:g}): every run gave the same constants: "
                     f"{'yes' if same else 'no'}; wall against the first run: " + ", ".join(
                         f"{r['workers']} workers, race {'on' if r['race'] else 'off'}, "
                         f"cache {'warm' if r['warm'] else 'cold'}: "
                         f"{r['wall'] / sel[0]['wall']:.2f}" for r in sel[1:]) + ".")
    _report.write_section("RESULTS.md", "Fit wall time", lines)
    # Every run's starts with their loss histories, for a look at the race's rule.
    with open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                           "fit_time.json"), "w") as f:
        json.dump([dict(r, target=list(r["target"])) for r in rows], f, indent=1)


def _compare(args, targets, runs, packages, rows):
    """The section "Fit time against commit COMMIT" (one per baseline):
    medians of the repeats, this package against the baseline's, run by
    run."""
    cmd = (f"python benchmarks/fit_time.py --runs {args.runs} --targets '{args.targets}' "
           f"--repeats {args.repeats}" + (f" --baseline {args.baseline}" if args.baseline else ""))
    title = f"Fit time against commit {args.baseline}" if args.baseline else "Fit time, repeated"
    lines = [f"## {title}", "",
             f"Command: `{cmd}`. {_report.machine_line()}", "",
             "`python -m adhesive_shell.cli fit CLOUD.npy --json OUT --workers K` (the clouds of "
             "the section \"Fit wall time\"), this package and the one at the baseline commit "
             "(a git worktree first on PYTHONPATH) one right after the other, each with its own "
             "compilation cache (cold: empty; warm: the one its run before filled); medians of "
             f"{args.repeats} repeats.", "",
             "| target (C_s, C_b) | workers | race | compilation cache | "
             + " | ".join(f"{p} wall s" for p, _ in packages)
             + (" | this / baseline | same constants |" if len(packages) > 1 else " |"),
             "|" + "---|" * (4 + len(packages) + (2 if len(packages) > 1 else 0))]
    for cs, cb in targets:
        for k, race, warm in runs:
            sel = {p: [r for r in rows if r["target"] == (cs, cb) and r["package"] == p
                       and (r["workers"], r["race"], r["warm"]) == (k, race, warm)]
                   for p, _ in packages}
            med = {p: float(np.median([r["wall"] for r in v])) for p, v in sel.items()}
            cells = [f"{med[p]:.1f}" for p, _ in packages]
            if len(packages) > 1:
                this, base = packages[0][0], packages[1][0]
                same = all((r["C_s"], r["C_b"]) == (sel[this][0]["C_s"], sel[this][0]["C_b"])
                           for v in sel.values() for r in v)
                cells += [f"{med[this] / med[base]:.2f}", "yes" if same else "no"]
            lines.append(f"| ({cs:g}, {cb:g}) | {k} | {'on' if race else 'off'} | "
                         f"{'warm' if warm else 'cold'} | " + " | ".join(cells) + " |")
    _report.write_section("RESULTS.md", title, lines)


if __name__ == "__main__":
    main()
