"""Command line: ``adhesive-shell relax``, ``figure2`` ... ``figure5``,
``phase-diagram``, ``reproduce``, ``fit``, ``compress`` and ``export``.

This module only parses arguments and calls the library: every picture is
drawn by :mod:`adhesive_shell.plot` or :mod:`adhesive_shell.paper`, every file
read by :mod:`adhesive_shell.archive`, every shape exported by
:func:`adhesive_shell.export`. ``adhesive-shell COMMAND --help`` shows each
option's default and lists the files the command writes.

Long commands (figure3-5, phase-diagram, fit, reproduce) draw a progress bar
on stderr, one step per chunk of C_s rows or per fit start; ``--no-progress``
turns it off.

Exit status:

* 0: done, and every relaxation (or the fit) converged;
* 1: done, outputs written, but something did not converge (the output says
  what);
* 2: bad input, refused before anything is computed: a value out of range, an
  unknown option, a missing or malformed input file, an output directory
  that cannot be written, a missing optional package. One line on stderr,
  ``adhesive-shell: error: ...``, naming the value or the file; no traceback.
  A file that cannot be read or written later on (disk full...) is reported
  the same way;
* 3: an internal error (a bug in adhesive_shell, not in the input): Python's
  traceback on stderr, then ``adhesive-shell: internal error (TYPE: message);
  this is a bug in adhesive_shell, not in the input``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import traceback

import numpy as np

from . import checks
from .checks import BadInput

__all__ = ["main", "run"]

EXIT_OK, EXIT_NOT_CONVERGED, EXIT_BAD_INPUT, EXIT_INTERNAL = 0, 1, 2, 3


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors ("adhesive-shell: error: ..."), exit 2."""

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"adhesive-shell: error: {message}\n")


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the epilog's line breaks and appends "(default: X)" to every
    option that has a default worth showing (not None, not a flag)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("%(default)" in text or action.default in (None, argparse.SUPPRESS)
                or isinstance(action.default, bool) or action.required
                or not action.option_strings):
            return text
        return text + " (default: %(default)s)"


@contextlib.contextmanager
def _validating():
    """Checks of the input: a ValueError raised here is bad input (exit 2).
    Outside this block a ValueError is a bug and keeps its traceback."""
    try:
        yield
    except BadInput:
        raise
    except ValueError as err:
        raise BadInput(str(err)) from err


def _finite_float(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    return value


def _command(sub, name, help, epilog, description=None):
    return sub.add_parser(name, help=help, description=description or help,
                          epilog="writes:\n" + epilog, formatter_class=_Formatter)


def _add_model_options(p, relax_point=True):
    if relax_point:
        p.add_argument("--cs", type=_finite_float, required=True, help="C_s/eps, stretching constant")
        p.add_argument("--cb", type=_finite_float, required=True, help="C_b/eps, bending constant")
        p.add_argument("--eps", type=_finite_float, default=1.0, help="adhesion well depth")
        p.add_argument("--sigma", type=_finite_float, default=1.0, help="adhesion length")
    p.add_argument("--nu", type=int, default=9, help="geodesic frequency (N = 10 nu^2 + 2 beads; "
                   "9: the paper's N=812)")
    p.add_argument("--radius", type=_finite_float, default=0.75, help="R/sigma")
    p.add_argument("--orientation", default="face", choices=("face", "vertex", "edge"),
                   help="what points down at the start")
    p.add_argument("--seed", type=int, default=0, help="seed of the start's perturbation")
    p.add_argument("--dtype", default="float64", choices=("float64", "float32"),
                   help="floating-point precision of the computation")
    p.add_argument("--solver", default="lbfgs", choices=("lbfgs", "cg"),
                   help="minimiser: L-BFGS or nonlinear conjugate gradients")
    p.add_argument("--precondition", default="auto", choices=("auto", "laplacian", "none"),
                   help="L-BFGS's initial inverse Hessian: the springs' Laplacian "
                        "preconditioner where the mesh resolves it (auto, the default), "
                        "always (laplacian), or the identity (none)")
    p.add_argument("--tol", type=_finite_float, default=None,
                   help="tolerance on max |grad E|, eps/sigma (default: 1e-6 for float64, "
                        "1e-2 for float32)")
    p.add_argument("--max-iterations", type=int, default=20000, help="solver iterations")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output directory (created if missing)")


def _add_progress(p):
    p.add_argument("--no-progress", dest="progress", action="store_false",
                   help="do not draw the progress bar on stderr")


def _add_chunks(p, workers_default=1):
    p.add_argument("--rows-per-chunk", type=int, default=1,
                   help="C_s rows per saved chunk (DIR/chunks/; a rerun with the same "
                        "arguments resumes from the finished chunks)")
    p.add_argument("--workers", type=int, default=workers_default,
                   help="processes computing rows at once (default: "
                        + ("every available core, at most one per row; reproduce measured 1.39x "
                           "faster with 2 than 1 on 2 cores" if workers_default is None else
                           "1; measured 1.15x faster with 2 on 2 cores for 4 rows")
                        + ", benchmarks/results/RESULTS.md)")
    p.add_argument("--no-check-minima", dest="check_minima", action="store_false",
                   help="do not check that every state is a minimum (the lowest Hessian "
                        "eigenvalues; saddles pushed off): faster, but a converged state "
                        "may then be a saddle")
    p.add_argument("--distributed", action="store_true",
                   help="run as one process of a job of several (jax.distributed: the rows "
                        "divided between the processes, the outputs written by process 0); "
                        "the job's layout detected from the cluster (SLURM, Open MPI) unless "
                        "--coordinator, --num-processes and --process-id give it")
    p.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="address of the job's process 0 (implies --distributed)")
    p.add_argument("--num-processes", type=int, default=None, help="processes in the job")
    p.add_argument("--process-id", type=int, default=None, help="this process's index, 0 first")


_EXPORT_HELP = ("also write the relaxed shape for a viewer to this file: .vtu, .ply or .obj "
                "(format from the suffix; per-bead energies and displacement as point data; "
                "needs pip install 'adhesive_shell[export]')")


def _parser():
    from . import __version__

    parser = _Parser(
        prog="adhesive-shell", formatter_class=_Formatter,
        description="Adhesion-induced buckling of spherical shells (Tamura, Komura, Kato).",
        epilog="exit status: 0 done and converged, 1 done but not converged,\n"
               "  2 bad input (one line on stderr), 3 internal error (traceback).\n"
               "adhesive-shell COMMAND --help lists a command's options (with their\n"
               "defaults) and the files it writes.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = _command(sub, "relax", "relax one shell from the documented start", (
        "  DIR/shell.npz         the relaxed shell (positions, mesh, energies, observables,\n"
        "                        solver status; format in adhesive_shell.archive)\n"
        "  DIR/observables.json  the observables (Delta, H/R, shape class, contact ...)\n"
        "  DIR/side.png, DIR/bottom.png, DIR/view3d.png  pictures (coloured with --color)\n"
        "  FILE                  with --export FILE: the shape as .vtu/.ply/.obj"))
    _add_model_options(p)
    p.add_argument("--color", default="none", choices=("none", "E_s", "E_b", "W", "E_tot", "z"),
                   help="colour the pictures by each bead's share of an energy, or by height "
                        "(none: grey shading)")
    p.add_argument("--export", default=None, metavar="FILE", help=_EXPORT_HELP)

    p = _command(sub, "figure2", "the paper's Figure 2: the four shape classes", (
        "  DIR/figure2.png   the four relaxed shapes, side and bottom views\n"
        "  DIR/figure2.json  each panel's observables and the paper's class\n"
        "  DIR/figure2.md    the same as a Markdown table"))
    _add_model_options(p, relax_point=False)
    for name, cs_default, what in (
            ("figure3", "260:380:20", "Delta against C_b, both branches"),
            ("figure4", "300", "energies across the transition, both branches"),
            ("figure5", "100:900:200", "H/R against C_b, coexistence, critical point")):
        p = _command(sub, name, f"the paper's Figure {name[-1]}: {what}", (
            f"  DIR/{name}.png   the figure\n"
            f"  DIR/{name}.json  both branches' observables per C_s row, the transition"
            + (" and\n                   the critical point" if name != "figure4" else "") + "\n"
            "  DIR/chunks/       finished chunks of rows (a rerun resumes from them)"))
        p.add_argument("--cs", default=cs_default,
                       help="C_s rows: a,b,c or start:stop:step (inclusive)")
        p.add_argument("--cb", default="2:12:0.25", help="C_b values: a,b,c or start:stop:step")
        _add_chunks(p)
        _add_model_options(p, relax_point=False)
        _add_progress(p)

    p = _command(sub, "fit", "fit C_s and C_b to a measured shape or to observables", (
        "  standard output: C_s, C_b with standard errors, the loss, each start\n"
        "  FILE               with --json FILE: the fit record (several shapes: the\n"
        "                     population's, each shape's record in its results)\n"
        "  DIR/fits/          with --out DIR (several shapes): each shape's fit"),
        description="Fit C_s and C_b (eps units) to a measured shape or to measured "
                    "observables. Give one target: a SHAPE file (a point cloud, e.g. a "
                    "confocal stack, which may miss the contact region), --height-map (AFM), "
                    "--silhouette (a side view) or --observables; or several measured shapes (a "
                    "population: each fitted, and the spread between them).")
    p.add_argument("shape", nargs="*", default=[],
                   help="an .npy, .npz (one array, or one named 'points'), .txt or .csv file "
                        "with an (M, 3) array of surface points, sigma units, z from the "
                        "substrate; several files (and height maps, silhouettes): a "
                        "population, each shape fitted and the spread between them")
    p.add_argument("--height-map", default=None, metavar="FILE", action="append",
                   help="fit an AFM height map instead: an .npz with x (nx,), y (ny,) and z "
                        "(ny, nx), the upper surface's height above the substrate (sigma, NaN "
                        "where not measured), optionally a scalar floor (heights at or below "
                        "it are the substrate; default half the well height); repeat for several")
    p.add_argument("--silhouette", default=None, metavar="FILE", action="append",
                   help="fit a side view instead: a file as SHAPE with a (K, 2) array of "
                        "outline points (u, z), u horizontal in the image (any offset), z "
                        "above the substrate; repeat for several")
    p.add_argument("--observables", default=None,
                   help="fit observables instead: NAME=VALUE[+-UNCERTAINTY],... with NAME "
                        "one of H_R, Delta, contact_radius, e.g. H_R=0.2,Delta=0.01+-0.001")
    p.add_argument("--json", default=None, metavar="FILE",
                   help="write the fit record (C_s, C_b, C_s_std, C_b_std, converged, loss, "
                        "...) to this file; for several shapes the population's record")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="with several shapes: keep each shape's fit in DIR/fits/ as it "
                        "finishes, and load those of an earlier run with the same shapes "
                        "and options instead of fitting them again")
    p.add_argument("--nu", type=int, default=9, help="model mesh frequency (9: N=812)")
    p.add_argument("--radius", type=_finite_float, default=0.75, help="R/sigma")
    p.add_argument("--eps", type=_finite_float, default=1.0, help="adhesion well depth")
    p.add_argument("--sigma", type=_finite_float, default=1.0, help="adhesion length")
    p.add_argument("--max-iterations", type=int, default=30,
                   help="Levenberg-Marquardt iterations per start")
    p.add_argument("--start", action="append", default=None, metavar="C_S,C_B",
                   help="a start of the fit (repeat for several); default Figure 2's four "
                        "points, one per shape class")
    p.add_argument("--workers", type=int, default=None,
                   help="processes running the starts at once, or for several shapes the "
                        "shapes at once (default: every available core, at most one per "
                        "start or shape; 1: in this process)")
    p.add_argument("--no-profile", dest="profile", action="store_false",
                   help="skip the profile intervals of the constants (faster; the standard "
                        "errors are then the Gauss-Newton ones, unchecked)")
    p.add_argument("--no-race", dest="race", action="store_false",
                   help="run every start to its end; by default, after 2, 4, 7, 10, 15, 20 "
                        "and 25 iterations the starts over 10 times the loss of a start that "
                        "converged on a fit of the data stop, unless still travelling at the "
                        "step limit and within 1000 times that loss")
    p.add_argument("--no-fallback", dest="fallback", action="store_false",
                   help="with --start: fit from those starts alone; by default, where none of "
                        "them converges on a fit of the data, the default starts are fitted "
                        "too")
    _add_progress(p)

    p = _command(sub, "reproduce", "Figures 2-5, summary.json and table.md (paper vs ours)", (
        "  DIR/figure2.png, figure2.json, figure2.md, figure3.png, figure4.png, figure5.png\n"
        "  DIR/down.npz, DIR/up.npz  both branches (phase.npz format)\n"
        "  DIR/summary.json   every number compared with the paper\n"
        "  DIR/table.md       the paper-vs-ours table (also printed)\n"
        "  DIR/chunks/        finished chunks of rows (a rerun resumes from them)"))
    p.add_argument("--cs", default=None, help="C_s rows (default: those of Figures 3 and 5 "
                   "plus 50, 75, 112.5, 125, 150, 200 near the critical point)")
    p.add_argument("--cb", default="2:12:0.25", help="C_b values")
    p.add_argument("--refine", type=int, default=2,
                   help="bisections of a continuation step where a branch jumps (0: none)")
    _add_chunks(p, workers_default=None)
    _add_model_options(p, relax_point=False)
    _add_progress(p)
    p.set_defaults(max_iterations=50000)  # snap steps need up to ~25000 (paper.py)

    p = _command(sub, "phase-diagram", "observables on a (C_s, C_b) grid", (
        "  DIR/phase.npz           (S, B) observables per grid point (+ positions with\n"
        "                          --positions); read it with adhesive_shell.archive.load_phase\n"
        "  DIR/phase.png           the shape classes on the grid\n"
        "  DIR/phase_H_over_R.png  H/R on the grid\n"
        "  DIR/chunks/             finished chunks of rows (a rerun resumes from them)\n"
        "  STEM_CsX_CbY.SUFFIX     with --export STEM.SUFFIX: one shape file per grid point"))
    p.add_argument("--cs", required=True, help="C_s values: a,b,c or start:stop:step (inclusive)")
    p.add_argument("--cb", required=True, help="C_b values: a,b,c or start:stop:step (inclusive)")
    p.add_argument("--protocol", default="down", choices=("fresh", "down", "up"),
                   help="fresh: every point from the sphere; down/up: continuation in C_b")
    p.add_argument("--eps", type=_finite_float, default=1.0, help="adhesion well depth")
    p.add_argument("--sigma", type=_finite_float, default=1.0, help="adhesion length")
    _add_chunks(p)
    p.add_argument("--positions", action="store_true", help="also store relaxed positions")
    p.add_argument("--export", default=None, metavar="FILE",
                   help="also write every grid point's shape, FILE's stem + _CsX_CbY + its "
                        "suffix (.vtu, .ply or .obj; implies --positions)")
    _add_model_options(p, relax_point=False)
    _add_progress(p)

    p = _command(sub, "compress", "ping-pong ball: press the shell between a repulsive floor "
                 "and a plate", (
                     "  DIR/curve.csv      plate height, indentation, force ... per step\n"
                     "  DIR/compress.json  the curve, buckling, cap inversion, stiffness\n"
                     "  DIR/compress.png   force against indentation"))
    p.add_argument("--cs", type=_finite_float, required=True, help="C_s/eps")
    p.add_argument("--cb", type=_finite_float, required=True, help="C_b/eps")
    p.add_argument("--max-indentation", type=_finite_float, default=0.6,
                   help="final plate travel / R")
    p.add_argument("--steps", type=int, default=60, help="plate heights")
    p.add_argument("--wall-sigma", type=_finite_float, default=0.1,
                   help="range of the repulsive walls, sigma")
    p.add_argument("--wall-eps", type=_finite_float, default=1.0,
                   help="stiffness scale of the walls, eps")
    _add_model_options(p, relax_point=False)

    p = _command(sub, "export", "convert a shell.npz or phase.npz to .vtu/.ply/.obj", (
        "  OUTPUT                 for a shell.npz (adhesive-shell relax)\n"
        "  STEM_CsX_CbY.SUFFIX    for a phase.npz with positions: one file per grid point"),
        description="Write the shape(s) in a shell.npz (relax) or a phase.npz with positions "
                    "(phase-diagram --positions) for a viewer, with per-bead energies and the "
                    "displacement as point data. Needs pip install 'adhesive_shell[export]'.")
    p.add_argument("input", help="a shell.npz or phase.npz")
    p.add_argument("output", help="the file to write: .vtu, .ply or .obj (format from suffix)")
    return parser


def _export_target(path, option):
    """Check an output path for :func:`adhesive_shell.export` before computing."""
    from .exporting import check_path, require_meshio

    check_path(path, option)
    checks.writable_directory(os.path.dirname(os.path.abspath(path)), f"{option} directory")
    try:
        require_meshio()
    except ImportError as err:
        raise BadInput(f"{option}: {err}") from None
    return path


def _setup(args):
    """Validate everything cheap, then configure JAX. Returns (mesh, config kwargs)."""
    import jax

    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    _join_job(args)
    from .mesh import icosphere
    from .optim import SolverConfig
    from .solve import default_tol, resolve_dtype

    if args.max_iterations < 1:
        raise BadInput(f"--max-iterations must be >= 1, got {args.max_iterations}")
    if args.seed < 0:
        raise BadInput(f"--seed must be >= 0, got {args.seed}")
    if getattr(args, "rows_per_chunk", 1) < 1:
        raise BadInput(f"--rows-per-chunk must be >= 1, got {args.rows_per_chunk}")
    if getattr(args, "workers", None) is not None and args.workers < 1:
        raise BadInput(f"--workers must be >= 1, got {args.workers}")
    dt = resolve_dtype(args.dtype)
    tol = default_tol(dt) if args.tol is None else args.tol
    try:
        SolverConfig(solver=args.solver, tol=tol, max_iterations=args.max_iterations,
                     precondition=args.precondition)
    except ValueError as e:
        raise BadInput(f"--precondition={args.precondition} with --solver={args.solver}: "
                       f"{e}") from None
    mesh = icosphere(args.nu, args.radius, args.orientation)
    if getattr(args, "export", None):
        _export_target(args.export, "--export")
    checks.writable_directory(args.out, "--out")  # last: it creates the directory
    options = dict(solver=args.solver, tol=tol, max_iterations=args.max_iterations,
                   dtype=args.dtype, precondition=args.precondition)
    return mesh, options


def _join_job(args):
    """--distributed / --coordinator: join the job before any JAX computation."""
    layout = (getattr(args, "coordinator", None), getattr(args, "num_processes", None),
              getattr(args, "process_id", None))
    if not (getattr(args, "distributed", False) or any(v is not None for v in layout)):
        return
    from . import parallel

    if any(v is not None for v in layout) and not all(v is not None for v in layout):
        raise BadInput(f"--coordinator, --num-processes and --process-id go together (or none "
                       f"of them, with --distributed, for the cluster's auto-detection), got "
                       f"--coordinator={layout[0]} --num-processes={layout[1]} "
                       f"--process-id={layout[2]}")
    try:
        parallel.initialize(*layout)
    except ValueError as err:
        raise BadInput(f"--coordinator/--num-processes/--process-id: {err}") from None


def _main_process() -> bool:
    from .parallel import is_main_process

    return is_main_process()


def _verdict(converged, message) -> str:
    """'converged (reason)' or 'NOT CONVERGED (reason)', the reason without the
    "converged:"/"not converged:" its message may already start with."""
    from .optim import message_reason

    reason = message_reason(message)
    return ("converged" if converged else "NOT CONVERGED") + (f" ({reason})" if reason else "")


def _summary(obs):
    shape = obs["shape_class"] + (f" (k={obs['ridges']})" if obs["shape_class"] == "d" else "")
    return (f"C_s={obs['C_s']:g} C_b={obs['C_b']:g}: class {shape}, Delta={obs['Delta']:.5f}, "
            f"H/R={obs['H_over_R']:.4f}, E_tot={obs['E_tot']:.6f} "
            f"[E_s={obs['E_s']:.4f} E_b={obs['E_b']:.4f} W={obs['W']:.4f}]; "
            f"{_verdict(obs['converged'], obs['message'])} after "
            f"{obs['iterations']} iterations, {obs['n_evals']} evaluations, "
            f"max|grad E|={obs['max_grad']:.2e}")


def _jsonable(obs):
    return {k: v for k, v in obs.items() if k not in ("positions", "contact_mask")}


def _write_json(path, record):
    with open(path, "w") as f:
        json.dump(record, f, indent=1)


def _agg():
    import matplotlib

    matplotlib.use("Agg")


def _cmd_relax(args):
    with _validating():
        from .energy import Params

        params = Params.create(args.cs, args.cb, args.eps, args.sigma)
        mesh, options = _setup(args)
    _agg()
    import warnings

    from . import plot
    from .archive import save_shell
    from .observables import observe
    from .solve import DEFAULT_PERTURBATION, relax

    r = relax(params, mesh, seed=args.seed, **options)
    with warnings.catch_warnings():  # the summary below says it
        warnings.simplefilter("ignore", RuntimeWarning)
        obs = observe(r, mesh)
    save_shell(os.path.join(args.out, "shell.npz"), r, mesh, obs, tol=options["tol"],
               nu=args.nu, radius=args.radius, orientation=args.orientation, seed=args.seed,
               perturbation=DEFAULT_PERTURBATION, solver=args.solver, dtype=args.dtype,
               precondition=args.precondition)
    _write_json(os.path.join(args.out, "observables.json"), _jsonable(obs))
    color = None if args.color == "none" else args.color
    names = []
    for name, fig in plot.relax_figures(r, mesh, obs, color=color).items():
        plot.save_figure(fig, os.path.join(args.out, f"{name}.png"), dpi=120)
        names.append(f"{name}.png")
    written = [f"{args.out}/shell.npz", *names, "observables.json"]
    if args.export:
        from .exporting import export

        written.append(export(args.export, r, mesh))
    print(_summary(obs))
    print("wrote " + ", ".join(written))
    return EXIT_OK if obs["converged"] else EXIT_NOT_CONVERGED


def _cmd_figure2(args):
    with _validating():
        _, options = _setup(args)
    _agg()
    from .paper import figure2, write_figure2

    panels, meshes = figure2(args.nu, args.radius, args.seed, args.orientation, **options)
    write_figure2(args.out, panels, meshes)
    for p in panels:
        print(f"{p['label']} {p['orientation']}-down  {_summary(p)}")
    print(f"wrote {args.out}/figure2.png, figure2.json, figure2.md")
    return EXIT_OK if all(p["converged"] for p in panels) else EXIT_NOT_CONVERGED


def _branch_record(study, i):
    """JSON-ready row i of a study: both branches' observables and the transition."""
    from .paper import json_safe

    record = {"C_s": float(study["C_s"][i]), "C_b": study["C_b"].tolist(),
              "transition": study["transitions"][i]}
    for p in ("down", "up"):
        for k in ("E_s", "E_b", "W", "E_tot", "H_over_R", "Delta", "converged", "shape_class",
                  "index", "lowest_eigenvalue", "pushes"):
            record[f"{p}_{k}"] = study[p][k][i].tolist()
    return json_safe(record)


def _print_transitions(study):
    for i, t in enumerate(study["transitions"]):
        cs = study["C_s"][i]
        if t["cb_star"] is None:
            print(f"C_s={cs:g}: no transition located ({t['reason']})")
        else:
            jumps = ", ".join(f"{k} {v:+.4g}" for k, v in t["jumps"].items())
            print(f"C_s={cs:g}: transition at C_b*={t['cb_star']:.3f}, coexistence "
                  f"{t['coexistence']}; jumps (up - down): {jumps}")


def _cmd_figure(args):
    with _validating():
        from .sweep import grid_axes, parse_values

        cs = parse_values(args.cs, "--cs")
        cb = parse_values(args.cb, "--cb")
        grid_axes(cs, cb, getattr(args, "eps", 1.0), getattr(args, "sigma", 1.0))
        mesh, options = _setup(args)
    _agg()
    from . import paper, plot, sweep
    from .paper import json_safe

    study = sweep.branch_study(cs, cb, mesh, out_dir=args.out, seed=args.seed,
                               rows_per_chunk=args.rows_per_chunk, progress=args.progress,
                               check_minima=args.check_minima, workers=args.workers,
                               **options)
    n = args.command[-1]
    ok = all(study[p]["converged"].all() for p in ("down", "up"))
    if not _main_process():
        print(f"figure{n}: this process's rows done; process 0 writes {args.out}")
        return EXIT_OK if ok else EXIT_NOT_CONVERGED
    draw = getattr(paper, f"draw_figure{n}")
    fig = draw(study, float(cs[0])) if n == "4" else draw(study, [float(v) for v in cs])
    plot.save_figure(fig, os.path.join(args.out, f"figure{n}.png"), dpi=130)
    record = {"rows": [_branch_record(study, i) for i in range(len(cs))]}
    record["critical_point"] = json_safe(study["critical"])
    _write_json(os.path.join(args.out, f"figure{n}.json"),
                record if n != "4" else record["rows"][0])
    _print_transitions(study)
    print(f"wrote {args.out}/figure{n}.png, figure{n}.json")
    return EXIT_OK if ok else EXIT_NOT_CONVERGED


_OBS_ALIASES = {"H_R": "H_over_R", "H/R": "H_over_R", "H_over_R": "H_over_R", "Delta": "Delta",
                "contact_radius": "contact_radius", "r_c": "contact_radius"}


def _parse_observables(text):
    """"H_R=0.2,Delta=0.01+-0.001" -> {"H_over_R": 0.2, "Delta": (0.01, 0.001)}."""
    out = {}
    for item in (t.strip() for t in text.split(",") if t.strip()):
        name, sep, value = item.partition("=")
        if not sep or name.strip() not in _OBS_ALIASES:
            raise BadInput(f"--observables: expected NAME=VALUE with NAME one of "
                           f"{', '.join(sorted(_OBS_ALIASES))}, got {item!r}")
        val, _, unc = value.partition("+-")
        try:
            out[_OBS_ALIASES[name.strip()]] = ((float(val), float(unc)) if unc else float(val))
        except ValueError:
            raise BadInput(f"--observables: not a number in {item!r}") from None
    if not out:
        raise BadInput("--observables is empty: give NAME=VALUE,... e.g. H_R=0.2,Delta=0.01")
    return out


def _parse_start(text):
    """--start C_S,C_B -> (C_s, C_b), both positive and finite."""
    parts = text.split(",")
    try:
        values = tuple(float(v) for v in parts)
    except ValueError:
        values = ()
    if len(values) != 2 or not all(np.isfinite(v) and v > 0 for v in values):
        raise BadInput(f"--start must be two positive numbers C_S,C_B, got {text!r}")
    return values


def _cmd_fit(args):
    with _validating():
        files = ([("a shape file", f) for f in args.shape]
                 + [("--height-map", f) for f in args.height_map or []]
                 + [("--silhouette", f) for f in args.silhouette or []])
        if not files and args.observables is None:
            raise BadInput("fit needs a target: give a shape file (an .npy/.npz/.txt/.csv of "
                           "(M, 3) surface points), --height-map FILE, --silhouette FILE or "
                           "--observables NAME=VALUE,... (e.g. --observables H_R=0.2,"
                           "Delta=0.01)")
        if files and args.observables is not None:
            raise BadInput(f"fit takes measured shapes or --observables, not both: got "
                           f"{files[0][0]} and --observables")
        if args.out is not None and len(files) < 2:
            raise BadInput("--out keeps the fits of several shapes; give two or more shape "
                           "files (for one, --json FILE writes its record)")
        from .archive import load_height_map, load_points
        from .measurement import Silhouette

        def load(kind, path):
            if kind == "--height-map":
                return load_height_map(path)
            if kind == "--silhouette":
                try:
                    return Silhouette(load_points(path, columns=2))
                except BadInput:
                    raise
                except ValueError as err:
                    raise BadInput(f"{path}: {err}") from None
            return load_points(path)

        targets = ([_parse_observables(args.observables)] if args.observables is not None
                   else [load(kind, path) for kind, path in files])
        if args.max_iterations < 1:
            raise BadInput(f"--max-iterations must be >= 1, got {args.max_iterations}")
        if args.workers is not None and args.workers < 1:
            raise BadInput(f"--workers must be >= 1, got {args.workers}")
        starts = None if args.start is None else [_parse_start(s) for s in args.start]
        if args.json:
            checks.writable_directory(os.path.dirname(os.path.abspath(args.json)),
                                      "--json directory")
            if os.path.isdir(args.json):
                raise BadInput(f"--json is a directory: {args.json!r}")
        if args.out is not None:
            checks.writable_directory(args.out, "--out")
        from .energy import Params
        from .fitting import check_target
        from .mesh import icosphere

        for k, target in enumerate(targets):   # every check before anything is compiled
            try:
                check_target(target)
            except ValueError as err:
                if len(targets) == 1:
                    raise
                raise BadInput(f"{files[k][1]}: {err}") from None
        icosphere(args.nu, args.radius)
        Params.create(1.0, 1.0, args.eps, args.sigma)
    import jax

    jax.config.update("jax_enable_x64", True)
    from .fitting import fit
    from .paper import json_safe

    mesh = icosphere(args.nu, args.radius)
    options = dict(starts=starts, eps=args.eps, sigma=args.sigma,
                   max_iterations=args.max_iterations, profile=args.profile, race=args.race,
                   fallback=args.fallback)
    if len(targets) > 1:
        return _fit_population(args, [path for _, path in files], targets, mesh, options)
    result = fit(targets[0], mesh, progress=args.progress, workers=args.workers, **options)
    _print_fit(result, args.profile, "")
    for s in result.starts:
        note = (" (stopped by the race)" if s["retired"] else
                "" if s["converged"] else " (not converged)")
        kind = ("hop from" if s["hop"] else "from the profile at" if s["profile"] else
                "default start" if s["fallback"] else "start")
        print(f"  {kind} ({s['start_C_s']:.4g}, {s['start_C_b']:.4g}) -> ({s['C_s']:.4g}, "
              f"{s['C_b']:.4g}), loss {s['loss']:.3g}{note}")
    if args.json:
        _write_json(args.json, json_safe(result.as_dict()))
        print(f"wrote {args.json}")
    return EXIT_OK if result.converged else EXIT_NOT_CONVERGED


def _print_fit(result, profile, indent):
    """One fit's lines: the constants, their intervals, the residuals' verdict."""
    print(f"{indent}C_s = {result.C_s:.6g} +- {result.C_s_std:.2g}, C_b = {result.C_b:.6g} +- "
          f"{result.C_b_std:.2g} (eps units); loss {result.loss:.3g}; "
          f"{_verdict(result.converged, result.message)}")
    if profile:
        for name in ("C_s", "C_b"):
            lo, hi = getattr(result, f"{name}_interval")
            ok = getattr(result, f"{name}_identified")
            print(f"{indent}  {name}: 95% profile interval [{lo:.4g}, {hi:.4g}], "
                  f"{'identified' if ok else 'NOT identified by this target'}")
    if result.misfit_correlation is not None:
        print(f"{indent}  residuals: neighbour correlation {result.misfit_correlation:.2f}, "
              f"{'the noise' if result.model_fits else 'the model misses the data'}")


def _fit_population(args, paths, targets, mesh, options):
    """``fit`` of several shapes: :func:`~adhesive_shell.fitting.fit_many`."""
    from .fitting import fit_many
    from .paper import json_safe

    pop = fit_many(targets, mesh, workers=args.workers, progress=args.progress,
                   out_dir=args.out, **options)
    for path, result in zip(paths, pop.results):
        print(f"{path}:")
        _print_fit(result, args.profile, "  ")
    print(f"population: {len(targets)} shapes, {int(np.sum(pop.used))} used in its statistics "
          "(the model fits the data and both standard errors are finite)")
    for name in ("C_s", "C_b"):
        mean, spread, intrinsic = (getattr(pop, f"{name}_{k}")
                                   for k in ("mean", "spread", "intrinsic"))
        if mean is None:
            print(f"  {name}: no shape used")
        elif spread is None:
            print(f"  {name}: {mean:.6g} (one shape used: no spread)")
        else:
            print(f"  {name}: mean {mean:.6g}, spread {spread:.3g} between shapes, "
                  f"{intrinsic:.3g} with the measurement error taken out")
    if args.json:
        record = json_safe(pop.as_dict())
        record["files"] = list(paths)
        _write_json(args.json, record)
        print(f"wrote {args.json}")
    return EXIT_OK if all(r.converged for r in pop.results) else EXIT_NOT_CONVERGED


def _cmd_reproduce(args):
    with _validating():
        from .paper import REPRODUCE_CS, reproduce
        from .sweep import DEFAULT_CB, grid_axes, parse_values

        cs = REPRODUCE_CS if args.cs is None else parse_values(args.cs, "--cs")
        checks.integer(args.refine, "--refine", minimum=0, maximum=10)
        cb = DEFAULT_CB if args.cb is None else parse_values(args.cb, "--cb")
        grid_axes(cs, cb, 1.0, 1.0)
        _, options = _setup(args)
    summary = reproduce(args.out, cs, cb, nu=args.nu, radius=args.radius,
                        orientation=args.orientation, seed=args.seed,
                        rows_per_chunk=args.rows_per_chunk, progress=args.progress,
                        check_minima=args.check_minima,
                        workers=args.workers, refine=args.refine, **options)
    if not _main_process():
        print(f"reproduce: this process's rows done; process 0 writes {args.out}")
        return EXIT_OK if all(a == b for a, b in summary["converged"].values()) \
            else EXIT_NOT_CONVERGED
    with open(os.path.join(args.out, "table.md")) as f:
        print(f.read())
    print(f"wrote {args.out}/figure2.png ... figure5.png, summary.json, table.md "
          f"({summary['timings']['figure2_s'] + summary['timings']['branches_s']:.0f} s)")
    ok = summary["figure2_converged"] and all(a == b for a, b in summary["converged"].values())
    return EXIT_OK if ok else EXIT_NOT_CONVERGED


def _cmd_phase_diagram(args):
    with _validating():
        from .sweep import grid_axes, parse_values

        cs = parse_values(args.cs, "--cs")
        cb = parse_values(args.cb, "--cb")
        grid_axes(cs, cb, args.eps, args.sigma)
        mesh, options = _setup(args)
    _agg()
    from . import plot
    from .sweep import phase_diagram, save_phase

    keep = args.positions or bool(args.export)
    diagram = phase_diagram(cs, cb, args.protocol, mesh=mesh, eps=args.eps, sigma=args.sigma,
                            seed=args.seed, keep_positions=keep, out_dir=args.out,
                            rows_per_chunk=args.rows_per_chunk, progress=args.progress,
                            check_minima=args.check_minima, workers=args.workers,
                            **options)
    conv = diagram["converged"]
    if not _main_process():
        print(f"{args.protocol}: this process's rows done; process 0 writes {args.out}")
        return EXIT_OK if conv.all() else EXIT_NOT_CONVERGED
    path = os.path.join(args.out, "phase.npz")
    save_phase(path, diagram, eps=args.eps, sigma=args.sigma, seed=args.seed, nu=args.nu,
               radius=args.radius, orientation=args.orientation, **options)
    for quantity, name in (("shape_class", "phase.png"), ("H_over_R", "phase_H_over_R.png")):
        plot.save_figure(plot.phase_map(diagram, quantity), os.path.join(args.out, name),
                         dpi=120)
    exported = ""
    if args.export:
        from .exporting import export

        files = export(args.export, diagram, mesh, eps=args.eps, sigma=args.sigma)
        exported = f", {len(files)} shape files ({files[0]} ...)"
    minima = ""
    if args.check_minima:
        pushed = int(np.sum(diagram["pushes"] > 0))
        minima = (f" (each a verified minimum; {pushed} pushed off a saddle, "
                  f"{int(np.sum(diagram['index'] > 0))} left a saddle)")
    print(f"{args.protocol}: {conv.sum()}/{conv.size} grid points converged{minima}; wrote "
          f"{path}, phase.png, phase_H_over_R.png{exported}")
    if not conv.all():
        bad = np.argwhere(~conv)
        print("not converged at (C_s, C_b): " + ", ".join(
            f"({cs[i]:g}, {cb[j]:g})" for i, j in bad[:20]) + (" ..." if len(bad) > 20 else ""))
    return EXIT_OK if conv.all() else EXIT_NOT_CONVERGED


def _cmd_compress(args):
    with _validating():
        if args.solver != "lbfgs":
            raise BadInput(f"compress uses L-BFGS, got --solver={args.solver}")
        from .energy import Params

        Params.create(args.cs, args.cb)
        # compress() checks the same before computing; here they are bad input.
        checks.real(args.max_indentation, "--max-indentation", minimum=0, maximum=2)
        checks.integer(args.steps, "--steps", minimum=2)
        checks.real(args.wall_sigma, "--wall-sigma", minimum=0)
        checks.real(args.wall_eps, "--wall-eps", minimum=0)
        mesh, options = _setup(args)
    _agg()
    from . import plot
    from .compress import compress

    c = compress(args.cs, args.cb, mesh, max_indentation=args.max_indentation, steps=args.steps,
                 wall_eps=args.wall_eps, wall_sigma=args.wall_sigma, seed=args.seed,
                 tol=options["tol"], max_iterations=options["max_iterations"],
                 dtype=options["dtype"])
    names = ("plate_height", "travel", "indentation", "force", "Delta", "top_lift",
             "bottom_lift", "converged", "max_grad", "iterations")
    table = np.column_stack([np.asarray(getattr(c, n), dtype=float) for n in names])
    np.savetxt(os.path.join(args.out, "curve.csv"), table, delimiter=",",
               header=",".join(names), comments="", fmt="%.10g")
    _write_json(os.path.join(args.out, "compress.json"),
                dict(c.to_dict(), nu=args.nu, radius_arg=args.radius, seed=args.seed,
                     wall_sigma=args.wall_sigma, wall_eps=args.wall_eps, **options))
    plot.save_figure(plot.compression_figure(c), os.path.join(args.out, "compress.png"),
                     dpi=120)
    inv, b, lin = c.inversion, c.buckling, c.linear_stiffness
    print(f"{int(c.converged.sum())}/{len(c.force)} steps converged; "
          f"Reissner k/k_R = {lin['ratio']:.3f} over {lin['points']} steps; " +
          ("no cap inverts; " if inv is None else
           f"cap inversion at H = {inv['H']:.4f} (H/h = {inv['H_over_h']:.2f}, per contact "
           f"{inv['H_per_contact_over_h']:.2f}); ") +
          ("no force drop (no buckling) in this range" if b is None else
           f"buckling at H = {b['H']:.4f} (H/h = {b['H_over_h']:.2f}, per contact "
           f"{b['H_per_contact_over_h']:.2f}), force {b['force']:.4g} -> {b['force_after']:.4g}"))
    print(f"wrote {args.out}/curve.csv, compress.json, compress.png")
    return EXIT_OK if c.converged.all() else EXIT_NOT_CONVERGED


def _cmd_export(args):
    with _validating():
        from .archive import read_result

        kind, content = read_result(args.input)
        _export_target(args.output, "OUTPUT")
    import jax

    jax.config.update("jax_enable_x64", True)
    from .archive import export_result

    written = export_result(kind, content, args.output)
    files = [written] if isinstance(written, str) else written
    print(f"wrote {files[0]}" + (f" ... ({len(files)} files)" if len(files) > 1 else ""))
    return EXIT_OK


_COMMANDS = {"relax": _cmd_relax, "figure2": _cmd_figure2, "figure3": _cmd_figure,
             "figure4": _cmd_figure, "figure5": _cmd_figure,
             "phase-diagram": _cmd_phase_diagram, "reproduce": _cmd_reproduce,
             "fit": _cmd_fit, "compress": _cmd_compress, "export": _cmd_export}


def run(argv=None) -> int:
    """Parse ``argv`` and run the command; returns the exit status (0 or 1).

    Raises :class:`~adhesive_shell.checks.BadInput` for bad input, SystemExit
    for argparse's own exits (--help, --version, a usage error), and any
    other exception unchanged."""
    args = _parser().parse_args(argv)
    from .cache import enable_compilation_cache

    enable_compilation_cache()   # before anything compiles (adhesive_shell.cache)
    return _COMMANDS[args.command](args)


def main(argv=None) -> int:
    """Run ``adhesive-shell`` with ``argv`` (default ``sys.argv[1:]``); returns
    the exit status: 0 done (and converged), 1 done but not converged, 2 bad
    input or a file that cannot be read or written (one line on stderr), 3 an
    internal error (its traceback on stderr)."""
    try:
        return run(argv)
    except SystemExit as stop:  # --help, --version (0) or a usage error (2), already printed
        return int(stop.code or 0)
    except (BadInput, OSError) as err:
        # One line, whatever the message: a caller greps stderr for the reason.
        text = " ".join(str(err).split()) or type(err).__name__
        print(f"adhesive-shell: error: {text}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as err:  # a bug: keep Python's traceback, and say so
        traceback.print_exc()
        text = " ".join(str(err).split()) or type(err).__name__
        print(f"adhesive-shell: internal error ({type(err).__name__}: {text}); this is a bug "
              "in adhesive_shell, not in the input", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
