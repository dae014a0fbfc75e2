"""The ``shell.npz`` file format: one relaxed shell, readable by any NumPy.

Format version 1. Every key holds a NumPy array (scalars as 0-d arrays,
strings as 0-d unicode arrays):

=================  ==========  ==============================================
key                shape       meaning
=================  ==========  ==============================================
format_version     ()          1
positions          (N, 3)      relaxed bead positions, sigma units
rest_positions     (N, 3)      undeformed sphere, centred at the origin
faces              (F, 3)      triangles (int32, counter-clockwise from outside)
edges              (E, 2)      springs (int32)
rest_lengths       (E,)        natural spring lengths L0_n
C_s, C_b, eps,     ()          the constants (eps units; sigma in sigma units)
sigma
E_s, E_b, W, E_tot ()          energies of the relaxed shape, eps units
Delta              ()          asphericity, eq. (5)
H_over_R           ()          indentation H/R, H = 2R - (z_max - z_min)
shape_class        ()          "a" sphere, "b" disc, "c" ring, "d" polygon
ridges             ()          ridge count k for class d, else 0
contact            (N,)        bool, beads in contact
contact_area       ()          sigma^2
converged          ()          bool: max |grad E| <= tol
status, message    ()          solver status code and its text
iterations,        ()          solver iterations, energy+gradient evaluations
n_evals
max_grad           ()          final max |grad E|, eps/sigma
tol                ()          the convergence tolerance used
nu, radius         ()          mesh frequency and radius R/sigma
orientation        ()          mesh orientation ("face", "vertex", "edge")
seed, perturbation ()          the start's random perturbation
solver, dtype      ()          "lbfgs"/"cg", "float64"/"float32"
=================  ==========  ==============================================
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

from . import checks

__all__ = ["FORMAT_VERSION", "save_shell", "load_shell", "write_npz_atomic"]

FORMAT_VERSION = 1


def save_shell(path, relaxation, mesh, observables: dict, **meta) -> None:
    """Write one relaxed shell to ``path`` (atomically: a killed write leaves
    no partial file)."""
    from .mesh import Mesh
    from .solve import Relaxation

    r = checks.instance(relaxation, Relaxation, "relaxation")
    checks.instance(mesh, Mesh, "mesh")
    if not isinstance(observables, dict) or "contact_mask" not in observables:
        raise ValueError("observables must be the dict of adhesive_shell.observe, got "
                         f"{type(observables).__name__}")
    record = {
        "format_version": FORMAT_VERSION,
        "positions": np.asarray(r.positions, dtype=np.float64),
        "rest_positions": np.asarray(mesh.rest_positions, dtype=np.float64),
        "faces": np.asarray(mesh.faces), "edges": np.asarray(mesh.edges),
        "rest_lengths": np.asarray(mesh.rest_lengths, dtype=np.float64),
        "contact": np.asarray(observables["contact_mask"], dtype=bool),
    }
    for key in ("C_s", "C_b", "eps", "sigma", "E_tot", "Delta", "H_over_R",
                "shape_class", "ridges", "contact_area", "converged", "status",
                "message", "iterations", "n_evals", "max_grad"):
        record[key] = observables[key]
    for key, value in r.energies.items():
        record[key] = float(value)
    record.update(meta)
    write_npz_atomic(path, **record)


def write_npz_atomic(path, **arrays) -> None:
    """``np.savez`` to a temporary file beside ``path``, then rename it into
    place: a reader (or a rerun after a kill) never sees a partial file."""
    if not isinstance(path, (str, os.PathLike)) or os.path.isdir(path):
        raise ValueError(f"path must be a file path, got path={path!r}")
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".npz", dir=directory)
    os.close(fd)
    try:
        np.savez(tmp, **{k: np.asarray(v) for k, v in arrays.items()})
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def load_shell(path) -> dict:
    """Read a ``shell.npz`` into a dict of arrays (0-d arrays become Python values).

    A missing, unreadable or malformed file raises ValueError naming the path."""
    path = checks.readable_file(path, "shell file")
    try:
        with np.load(path, allow_pickle=False) as data:
            out = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, AttributeError) as err:
        raise ValueError(f"cannot read {path!r} as a shell.npz: {err}") from None
    version = int(out.get("format_version", -1))
    if version != FORMAT_VERSION:
        raise ValueError(f"{path}: unsupported shell.npz format_version={version}")
    return {k: (v.item() if v.ndim == 0 else v) for k, v in out.items()}
