"""Command line: ``adhesive-shell relax``, ``figure2`` ... ``figure5``,
``phase-diagram``, ``reproduce``, ``fit`` and ``compress``.

Long commands (figure3-5, phase-diagram, fit, reproduce) draw a progress bar
on stderr, one step per chunk of C_s rows or per fit start; ``--no-progress``
turns it off. ``relax --color E_b`` colours the views by each bead's share of
an energy (:mod:`adhesive_shell.plot`).

Bad input (a negative constant, nu < 1, an unknown solver, a missing or
malformed file, an output directory that cannot be written...) ends the
program with a one-line message ``adhesive-shell: error: ...`` naming the
value on stderr and exit status 2, before anything is compiled; never a
traceback. That includes argparse's own errors (an unknown option, a
non-integer --nu), which argparse would print as a usage block.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from . import checks

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors ("adhesive-shell: error: ..."), exit 2."""

    def error(self, message):
        self.exit(2, f"adhesive-shell: error: {message}\n")


def _finite_float(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    return value


def _add_model_options(p, relax_point=True):
    if relax_point:
        p.add_argument("--cs", type=_finite_float, required=True, help="C_s/eps, stretching constant")
        p.add_argument("--cb", type=_finite_float, required=True, help="C_b/eps, bending constant")
        p.add_argument("--eps", type=_finite_float, default=1.0, help="well depth (default 1)")
        p.add_argument("--sigma", type=_finite_float, default=1.0, help="adhesion length (default 1)")
    p.add_argument("--nu", type=int, default=9, help="geodesic frequency (default 9: N=812)")
    p.add_argument("--radius", type=_finite_float, default=0.75, help="R/sigma (default 0.75)")
    p.add_argument("--orientation", default="face", choices=("face", "vertex", "edge"),
                   help="what points down at the start (default face)")
    p.add_argument("--seed", type=int, default=0, help="seed of the start's perturbation")
    p.add_argument("--dtype", default="float64", choices=("float64", "float32"))
    p.add_argument("--solver", default="lbfgs", choices=("lbfgs", "cg"))
    p.add_argument("--tol", type=_finite_float, default=None,
                   help="tolerance on max |grad E| (default 1e-6 float64, 1e-2 float32)")
    p.add_argument("--max-iterations", type=int, default=20000)
    p.add_argument("--out", required=True, help="output directory")


def _add_progress(p):
    p.add_argument("--no-progress", dest="progress", action="store_false",
                   help="do not draw the progress bar on stderr")


def _parser():
    parser = _Parser(
        prog="adhesive-shell",
        description="Adhesion-induced buckling of spherical shells (Tamura, Komura, Kato).")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("relax", help="relax one shell; writes shell.npz and side/bottom/3D views")
    _add_model_options(p)
    p.add_argument("--color", default="none", choices=("none", "E_s", "E_b", "W", "E_tot", "z"),
                   help="colour the views by each bead's share of an energy, or by height "
                        "(default none: grey shading)")
    p = sub.add_parser("figure2", help="the paper's Figure 2: the four shape classes")
    _add_model_options(p, relax_point=False)
    for name, cs_default, what in (
            ("figure3", "260:380:20", "Delta against C_b, both branches"),
            ("figure4", "300", "energies across the transition, both branches"),
            ("figure5", "100:900:200", "H/R against C_b, coexistence, critical point")):
        p = sub.add_parser(name, help=f"the paper's {name.title()[:-1]} {name[-1]}: {what}")
        p.add_argument("--cs", default=cs_default, help=f"C_s rows (default {cs_default})")
        p.add_argument("--cb", default="2:12:0.25", help="C_b values (default 2:12:0.25)")
        p.add_argument("--rows-per-chunk", type=int, default=1,
                       help="C_s rows per saved chunk (a rerun resumes from finished chunks)")
        _add_model_options(p, relax_point=False)
        _add_progress(p)
    p = sub.add_parser("fit", help="fit C_s and C_b to a measured shape or to observables")
    p.add_argument("shape", nargs="?", default=None,
                   help="an .npy (or .txt/.csv) file with an (M, 3) array of surface points, "
                        "sigma units, z from the substrate")
    p.add_argument("--observables", default=None,
                   help="fit observables instead: e.g. H_R=0.2,Delta=0.01,contact_radius=0.3 "
                        "(value or value+-uncertainty)")
    p.add_argument("--json", default=None, help="write the fit record (C_s, C_b, C_s_std, "
                   "C_b_std, converged, loss, ...) to this path")
    p.add_argument("--nu", type=int, default=9, help="model mesh frequency (default 9: N=812)")
    p.add_argument("--radius", type=_finite_float, default=0.75)
    p.add_argument("--eps", type=_finite_float, default=1.0)
    p.add_argument("--sigma", type=_finite_float, default=1.0)
    p.add_argument("--max-iterations", type=int, default=30,
                   help="Levenberg-Marquardt iterations per start (default 30)")
    _add_progress(p)
    p = sub.add_parser("reproduce", help="Figures 2-5, summary.json and table.md (paper vs ours)")
    p.add_argument("--cs", default=None, help="C_s rows (default: those of Figures 3 and 5 "
                   "plus 50, 75, 150, 200 near the critical point)")
    p.add_argument("--cb", default="2:12:0.25", help="C_b values (default 2:12:0.25)")
    p.add_argument("--rows-per-chunk", type=int, default=1,
                   help="C_s rows per saved chunk (default 1: fastest on CPU, see benchmarks)")
    _add_model_options(p, relax_point=False)
    _add_progress(p)
    p.set_defaults(max_iterations=50000)  # snap steps need up to ~25000 (reproduce.py)
    p = sub.add_parser("phase-diagram", help="observables on a (C_s, C_b) grid -> DIR/phase.npz")
    p.add_argument("--cs", required=True, help="C_s values: a,b,c or start:stop:step (inclusive)")
    p.add_argument("--cb", required=True, help="C_b values: a,b,c or start:stop:step (inclusive)")
    p.add_argument("--protocol", default="down", choices=("fresh", "down", "up"))
    p.add_argument("--eps", type=_finite_float, default=1.0)
    p.add_argument("--sigma", type=_finite_float, default=1.0)
    p.add_argument("--rows-per-chunk", type=int, default=1,
                   help="C_s rows per saved chunk (a rerun resumes from finished chunks)")
    p.add_argument("--positions", action="store_true", help="also store relaxed positions")
    _add_model_options(p, relax_point=False)
    _add_progress(p)
    p = sub.add_parser("compress", help="ping-pong ball: press the shell between a repulsive "
                       "floor and a plate; writes curve.csv, compress.json, compress.png")
    p.add_argument("--cs", type=_finite_float, required=True, help="C_s/eps")
    p.add_argument("--cb", type=_finite_float, required=True, help="C_b/eps")
    p.add_argument("--max-indentation", type=_finite_float, default=0.6,
                   help="final plate travel / R (default 0.6)")
    p.add_argument("--steps", type=int, default=60, help="plate heights (default 60)")
    p.add_argument("--wall-sigma", type=_finite_float, default=0.1,
                   help="range of the repulsive walls, sigma (default 0.1)")
    p.add_argument("--wall-eps", type=_finite_float, default=1.0,
                   help="stiffness scale of the walls, eps (default 1)")
    _add_model_options(p, relax_point=False)
    return parser


def _setup(args):
    """Validate everything cheap, then configure JAX. Returns (mesh, config kwargs)."""
    import jax

    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    from .mesh import icosphere
    from .optim import SolverConfig
    from .solve import default_tol, resolve_dtype

    if args.max_iterations < 1:
        raise ValueError(f"--max-iterations must be >= 1, got {args.max_iterations}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    if getattr(args, "rows_per_chunk", 1) < 1:
        raise ValueError(f"--rows-per-chunk must be >= 1, got {args.rows_per_chunk}")
    dt = resolve_dtype(args.dtype)
    tol = default_tol(dt) if args.tol is None else args.tol
    SolverConfig(solver=args.solver, tol=tol, max_iterations=args.max_iterations)
    mesh = icosphere(args.nu, args.radius, args.orientation)
    checks.writable_directory(args.out, "--out")  # last: it creates the directory
    options = dict(solver=args.solver, tol=tol, max_iterations=args.max_iterations,
                   dtype=args.dtype)
    return mesh, options


def _summary(obs):
    shape = obs["shape_class"] + (f" (k={obs['ridges']})" if obs["shape_class"] == "d" else "")
    conv = "converged" if obs["converged"] else f"NOT CONVERGED ({obs['message']})"
    return (f"C_s={obs['C_s']:g} C_b={obs['C_b']:g}: class {shape}, Delta={obs['Delta']:.5f}, "
            f"H/R={obs['H_over_R']:.4f}, E_tot={obs['E_tot']:.6f} "
            f"[E_s={obs['E_s']:.4f} E_b={obs['E_b']:.4f} W={obs['W']:.4f}]; {conv} after "
            f"{obs['iterations']} iterations, {obs['n_evals']} evaluations, "
            f"max|grad E|={obs['max_grad']:.2e}")


def _jsonable(obs):
    return {k: v for k, v in obs.items() if k not in ("positions", "contact_mask")}


def _cmd_relax(args):
    from .energy import Params

    params = Params.create(args.cs, args.cb, args.eps, args.sigma)
    mesh, options = _setup(args)

    import matplotlib

    matplotlib.use("Agg")
    from .archive import save_shell
    from .observables import observe
    from .plot import bead_values, draw_view, view3d
    from .solve import DEFAULT_PERTURBATION, relax

    r = relax(params, mesh, seed=args.seed, **options)
    obs = observe(r, mesh)
    save_shell(os.path.join(args.out, "shell.npz"), r, mesh, obs, tol=options["tol"],
               nu=args.nu, radius=args.radius, orientation=args.orientation, seed=args.seed,
               perturbation=DEFAULT_PERTURBATION, solver=args.solver, dtype=args.dtype)
    with open(os.path.join(args.out, "observables.json"), "w") as f:
        json.dump(_jsonable(obs), f, indent=1)
    import matplotlib.pyplot as plt

    color = None if args.color == "none" else args.color
    values, label = (None, "") if color is None else bead_values(r, mesh, color)
    norm = None if values is None else matplotlib.colors.Normalize(values.min(), values.max())
    for view in ("side", "bottom"):
        fig, ax = plt.subplots(figsize=(4, 4))
        draw_view(ax, r.positions, mesh.faces, view, values=values, norm=norm,
                  title=f"{view}: {_summary(obs)[:40]}" + (f"\ncolour: {label}" if label else ""))
        fig.savefig(os.path.join(args.out, f"{view}.png"), dpi=120)
        plt.close(fig)
    ax = view3d(r, mesh, color=color)
    ax.figure.savefig(os.path.join(args.out, "view3d.png"), dpi=120)
    plt.close(ax.figure)
    print(_summary(obs))
    print(f"wrote {args.out}/shell.npz, side.png, bottom.png, view3d.png, observables.json")
    return 0 if obs["converged"] else 1


def _cmd_figure2(args):
    _, options = _setup(args)
    import matplotlib

    matplotlib.use("Agg")
    from .figures import FIGURE2_CLASSES, draw_figure2, figure2

    os.makedirs(args.out, exist_ok=True)
    panels, meshes = figure2(args.nu, args.radius, args.seed, args.orientation, **options)
    fig = draw_figure2(panels, meshes)
    fig.savefig(os.path.join(args.out, "figure2.png"), dpi=130)
    record = []
    for p in panels:
        print(f"{p['label']} {p['orientation']}-down  {_summary(p)}")
        rec = _jsonable(p)
        rec["paper_class"] = FIGURE2_CLASSES.get(p["label"].replace("'", ""))
        record.append(rec)
    with open(os.path.join(args.out, "figure2.json"), "w") as f:
        json.dump(record, f, indent=1)
    print(f"wrote {args.out}/figure2.png, figure2.json")
    return 0 if all(p["converged"] for p in panels) else 1


def _branch_record(study, i):
    """JSON-ready row i of a study: both branches' observables and the transition."""
    from .reproduce import _clean

    record = {"C_s": float(study["C_s"][i]), "C_b": study["C_b"].tolist(),
              "transition": study["transitions"][i]}
    for p in ("down", "up"):
        for k in ("E_s", "E_b", "W", "E_tot", "H_over_R", "Delta", "converged", "shape_class"):
            record[f"{p}_{k}"] = study[p][k][i].tolist()
    return _clean(record)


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
    from .sweep import _grid_axes, parse_values

    cs = parse_values(args.cs, "--cs")
    cb = parse_values(args.cb, "--cb")
    _grid_axes(cs, cb, getattr(args, "eps", 1.0), getattr(args, "sigma", 1.0))
    mesh, options = _setup(args)
    import matplotlib

    matplotlib.use("Agg")
    from . import figures

    study = figures.branch_study(cs, cb, mesh, out_dir=args.out, seed=args.seed,
                                 rows_per_chunk=args.rows_per_chunk, progress=args.progress,
                                 **options)
    n = args.command[-1]
    draw = getattr(figures, f"draw_figure{n}")
    fig = draw(study, float(cs[0])) if n == "4" else draw(study, [float(v) for v in cs])
    fig.savefig(os.path.join(args.out, f"figure{n}.png"), dpi=130)
    record = {"rows": [_branch_record(study, i) for i in range(len(cs))]}
    from .reproduce import _clean

    record["critical_point"] = _clean(study["critical"])
    with open(os.path.join(args.out, f"figure{n}.json"), "w") as f:
        json.dump(record if n != "4" else record["rows"][0], f, indent=1)
    _print_transitions(study)
    print(f"wrote {args.out}/figure{n}.png, figure{n}.json")
    return 0 if all(study[p]["converged"].all() for p in ("down", "up")) else 1


_OBS_ALIASES = {"H_R": "H_over_R", "H/R": "H_over_R", "H_over_R": "H_over_R", "Delta": "Delta",
                "contact_radius": "contact_radius", "r_c": "contact_radius"}


def _parse_observables(text):
    """"H_R=0.2,Delta=0.01+-0.001" -> {"H_over_R": 0.2, "Delta": (0.01, 0.001)}."""
    out = {}
    for item in (t.strip() for t in text.split(",") if t.strip()):
        name, sep, value = item.partition("=")
        if not sep or name.strip() not in _OBS_ALIASES:
            raise ValueError(f"--observables: expected NAME=VALUE with NAME one of "
                             f"{', '.join(sorted(_OBS_ALIASES))}, got {item!r}")
        val, _, unc = value.partition("+-")
        try:
            out[_OBS_ALIASES[name.strip()]] = ((float(val), float(unc)) if unc else float(val))
        except ValueError:
            raise ValueError(f"--observables: not a number in {item!r}") from None
    if not out:
        raise ValueError("--observables is empty")
    return out


def _load_cloud(path):
    checks.readable_file(path, "shape file")
    try:
        if path.endswith(".npy"):
            data = np.load(path, allow_pickle=False)
        else:
            data = np.loadtxt(path, delimiter="," if path.endswith(".csv") else None)
    except (ValueError, OSError, EOFError) as err:
        reason = " ".join(str(err).split()) or type(err).__name__
        raise ValueError(f"cannot read {path!r} as an (M, 3) array: {reason}") from None
    if not isinstance(data, np.ndarray):
        raise ValueError(f"cannot read {path!r} as an (M, 3) array: it holds "
                         f"{type(data).__name__}")
    return data


def _cmd_fit(args):
    if (args.shape is None) == (args.observables is None):
        raise ValueError("give either a shape file or --observables (not both)")
    target = (_parse_observables(args.observables) if args.observables is not None
              else _load_cloud(args.shape))
    if args.max_iterations < 1:
        raise ValueError(f"--max-iterations must be >= 1, got {args.max_iterations}")
    if args.json:
        checks.writable_directory(os.path.dirname(os.path.abspath(args.json)), "--json directory")
        if os.path.isdir(args.json):
            raise ValueError(f"--json is a directory: {args.json!r}")
    from .energy import Params
    from .fit import _check_target
    from .mesh import icosphere

    _check_target(target)  # every check before anything is compiled
    icosphere(args.nu, args.radius)
    Params.create(1.0, 1.0, args.eps, args.sigma)
    import jax

    jax.config.update("jax_enable_x64", True)
    from .fit import fit
    from .mesh import icosphere

    mesh = icosphere(args.nu, args.radius)
    result = fit(target, mesh, eps=args.eps, sigma=args.sigma,
                 max_iterations=args.max_iterations, progress=args.progress)
    print(f"C_s = {result.C_s:.6g} +- {result.C_s_std:.2g}, C_b = {result.C_b:.6g} +- "
          f"{result.C_b_std:.2g} (eps units); loss {result.loss:.3g}; "
          f"{'converged' if result.converged else 'NOT CONVERGED'}: {result.message}")
    for s in result.starts:
        print(f"  start ({s['start_C_s']:g}, {s['start_C_b']:g}) -> ({s['C_s']:.4g}, "
              f"{s['C_b']:.4g}), loss {s['loss']:.3g}{'' if s['converged'] else ' (not converged)'}")
    if args.json:
        from .reproduce import _clean

        with open(args.json, "w") as f:
            json.dump(_clean(result.as_dict()), f, indent=1)
        print(f"wrote {args.json}")
    return 0 if result.converged else 1


def _cmd_reproduce(args):
    from .figures import DEFAULT_CB
    from .reproduce import REPRODUCE_CS, reproduce
    from .sweep import _grid_axes, parse_values

    cs = REPRODUCE_CS if args.cs is None else parse_values(args.cs, "--cs")
    cb = DEFAULT_CB if args.cb is None else parse_values(args.cb, "--cb")
    _grid_axes(cs, cb, 1.0, 1.0)
    _, options = _setup(args)
    summary = reproduce(args.out, cs, cb, nu=args.nu, radius=args.radius,
                        orientation=args.orientation, seed=args.seed,
                        rows_per_chunk=args.rows_per_chunk, progress=args.progress, **options)
    with open(os.path.join(args.out, "table.md")) as f:
        print(f.read())
    print(f"wrote {args.out}/figure2.png ... figure5.png, summary.json, table.md "
          f"({summary['timings']['figure2_s'] + summary['timings']['branches_s']:.0f} s)")
    ok = summary["figure2_converged"] and all(a == b for a, b in summary["converged"].values())
    return 0 if ok else 1


def _cmd_phase_diagram(args):
    from .sweep import _grid_axes, parse_values, phase_diagram, save_phase

    cs = parse_values(args.cs, "--cs")
    cb = parse_values(args.cb, "--cb")
    _grid_axes(cs, cb, getattr(args, "eps", 1.0), getattr(args, "sigma", 1.0))
    mesh, options = _setup(args)
    diagram = phase_diagram(cs, cb, args.protocol, mesh=mesh, eps=args.eps, sigma=args.sigma,
                            seed=args.seed, keep_positions=args.positions, out_dir=args.out,
                            rows_per_chunk=args.rows_per_chunk, progress=args.progress,
                            **options)
    path = os.path.join(args.out, "phase.npz")
    save_phase(path, diagram, eps=args.eps, sigma=args.sigma, seed=args.seed, nu=args.nu,
               radius=args.radius, orientation=args.orientation, **options)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plot import phase_map

    for quantity, name in (("shape_class", "phase.png"), ("H_over_R", "phase_H_over_R.png")):
        ax = phase_map(diagram, quantity)
        ax.figure.savefig(os.path.join(args.out, name), dpi=120)
        plt.close(ax.figure)
    conv = diagram["converged"]
    print(f"{args.protocol}: {conv.sum()}/{conv.size} grid points converged; wrote {path}, "
          f"phase.png, phase_H_over_R.png")
    if not conv.all():
        bad = np.argwhere(~conv)
        print("not converged at (C_s, C_b): " + ", ".join(
            f"({cs[i]:g}, {cb[j]:g})" for i, j in bad[:20]) + (" ..." if len(bad) > 20 else ""))
    return 0 if conv.all() else 1


def _cmd_compress(args):
    mesh, options = _setup(args)
    if args.solver != "lbfgs":
        raise ValueError(f"compress uses L-BFGS, got --solver={args.solver}")
    from .compress import compress

    c = compress(args.cs, args.cb, mesh, max_indentation=args.max_indentation, steps=args.steps,
                 wall_eps=args.wall_eps, wall_sigma=args.wall_sigma, seed=args.seed,
                 tol=options["tol"], max_iterations=options["max_iterations"],
                 dtype=options["dtype"])
    os.makedirs(args.out, exist_ok=True)
    names = ("plate_height", "travel", "indentation", "force", "Delta", "top_lift",
             "bottom_lift", "converged", "max_grad", "iterations")
    table = np.column_stack([np.asarray(getattr(c, n), dtype=float) for n in names])
    np.savetxt(os.path.join(args.out, "curve.csv"), table, delimiter=",",
               header=",".join(names), comments="", fmt="%.10g")
    with open(os.path.join(args.out, "compress.json"), "w") as f:
        json.dump(dict(c.to_dict(), nu=args.nu, radius_arg=args.radius, seed=args.seed,
                       wall_sigma=args.wall_sigma, wall_eps=args.wall_eps, **options), f, indent=1)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4))
    ax.plot(c.indentation / c.thickness_h, c.force, "o-", ms=3, label="relaxed (continuation)")
    lin = c.linear_stiffness
    H = np.linspace(0, float(c.indentation.max()), 50)
    ax.plot(H / c.thickness_h, lin["k_reissner"] * H, "k--", lw=1,
            label="Reissner F = 4 sqrt(C_s C_b) H / (L0 R)")
    b = c.buckling
    if b is not None:
        ax.axvline(b["H_over_h"], color="r", lw=1, label=f"force drop H/h = {b['H_over_h']:.2f}")
    if c.inversion is not None:
        ax.axvline(c.inversion["H_over_h"], color="g", lw=1,
                   label=f"cap inversion H/h = {c.inversion['H_over_h']:.2f}")
    bad = ~c.converged
    ax.plot(c.indentation[bad] / c.thickness_h, c.force[bad], "rx", label="not converged")
    ax.set(xlabel="H / h", ylabel="force on the plate (eps/sigma)",
           title=f"C_s={args.cs:g}, C_b={args.cb:g}, N={mesh.n_beads}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "compress.png"), dpi=120)
    plt.close(fig)
    inv = c.inversion
    print(f"{int(c.converged.sum())}/{len(c.force)} steps converged; "
          f"Reissner k/k_R = {lin['ratio']:.3f} over {lin['points']} steps; " +
          ("no cap inverts; " if inv is None else
           f"cap inversion at H = {inv['H']:.4f} (H/h = {inv['H_over_h']:.2f}, per contact "
           f"{inv['H_per_contact_over_h']:.2f}); ") +
          ("no force drop (no buckling) in this range" if b is None else
           f"buckling at H = {b['H']:.4f} (H/h = {b['H_over_h']:.2f}, per contact "
           f"{b['H_per_contact_over_h']:.2f}), force {b['force']:.4g} -> {b['force_after']:.4g}"))
    print(f"wrote {args.out}/curve.csv, compress.json, compress.png")
    return 0 if c.converged.all() else 1


def main(argv=None) -> int:
    """Run ``adhesive-shell`` with ``argv`` (default ``sys.argv[1:]``); returns
    the exit status: 0 done (and converged), 1 done but not converged, 2 bad
    input (one line on stderr)."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as stop:  # --help (0) or a usage error (2), already printed
        return int(stop.code or 0)
    commands = {"relax": _cmd_relax, "figure2": _cmd_figure2, "figure3": _cmd_figure,
                "figure4": _cmd_figure, "figure5": _cmd_figure,
                "phase-diagram": _cmd_phase_diagram, "reproduce": _cmd_reproduce,
                "fit": _cmd_fit, "compress": _cmd_compress}
    try:
        return commands[args.command](args)
    except (ValueError, OSError) as err:
        # One line, whatever the message: a caller greps stderr for the reason.
        text = " ".join(str(err).split()) or type(err).__name__
        print(f"adhesive-shell: error: {text}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
