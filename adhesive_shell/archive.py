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

Reading files
-------------
Every reader here (:func:`load_shell`, :func:`load_phase`, :func:`load_points`)
loads with ``allow_pickle=False``: a file can hold numbers and strings, never
Python objects, so opening a file from elsewhere runs no code. A missing,
truncated or malformed file, a pickled object array or an array of the wrong
shape raises :class:`~adhesive_shell.checks.BadInput` (a ValueError) with one
line naming the file and what is wrong; the command line prints it and exits
with status 2.

Writing files
-------------
:func:`write_npz_atomic` writes to a temporary file beside the target and
renames it into place, so a reader (or a rerun after a kill) never sees a
partial file. The file gets the permissions any new file gets
(``0o666`` less the umask), like the JSON and PNG files written beside it.
"""

from __future__ import annotations

import hashlib
import os
import zipfile

import numpy as np

from . import checks
from .checks import BadInput

__all__ = ["FORMAT_VERSION", "save_shell", "load_shell", "load_phase", "load_points",
           "load_height_map",
           "read_result", "mesh_of", "export_result", "write_npz_atomic"]

FORMAT_VERSION = 1

# What np.load raises on a file it cannot read: a truncated zip (BadZipFile), a
# pickled object array with allow_pickle=False (ValueError), a short header
# (EOFError, ValueError), an unreadable file (OSError).
_READ_ERRORS = (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError, AttributeError)


def _reason(err) -> str:
    """One line saying what went wrong reading a file."""
    text = " ".join(str(err).split())
    if isinstance(err, zipfile.BadZipFile) or "zip" in text.lower():
        return f"not a complete .npz (zip) file ({text or type(err).__name__})"
    if "pickle" in text:
        return "it holds Python objects (a pickled object array), which are not loaded"
    return text or type(err).__name__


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


def settings_key(**settings) -> str:
    """A 16-hex-digit digest of everything that determines a stored result
    (arrays as lists), for a file to say what it was computed for: a rerun
    loads the file only where its key matches."""
    text = repr(sorted((k, np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)
                       for k, v in settings.items()))
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def write_npz_atomic(path, **arrays) -> None:
    """``np.savez`` to a temporary file beside ``path``, then rename it into
    place: a reader (or a rerun after a kill) never sees a partial file. The
    file's permissions are those of any new file (``0o666`` less the umask)."""
    if not isinstance(path, (str, os.PathLike)) or os.path.isdir(path):
        raise ValueError(f"path must be a file path, got path={path!r}")
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    # Not tempfile.mkstemp: it creates the file 0o600 whatever the umask.
    base = os.path.join(directory, f".{os.path.basename(path)}.{os.getpid()}")
    for attempt in range(100):
        tmp = f"{base}.{attempt}.tmp"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            break
        except FileExistsError:
            continue
    else:
        raise OSError(f"cannot create a temporary file beside {path!r}")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()})
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _read_npz(path, what: str) -> dict:
    """Every array of an .npz file, loaded without pickle; BadInput otherwise."""
    path = _readable(path, what)
    try:
        data = np.load(path, allow_pickle=False)
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise BadInput(f"cannot read {path!r} as {what}: it is a single .npy array, "
                           "not an .npz archive")
        with data:
            return {k: data[k] for k in data.files}
    except BadInput:
        raise
    except _READ_ERRORS as err:
        raise BadInput(f"cannot read {path!r} as {what}: {_reason(err)}") from None


def _readable(path, what: str) -> str:
    try:
        return checks.readable_file(path, what)
    except BadInput:
        raise
    except ValueError as err:
        raise BadInput(str(err)) from None


def _check_key(out, path, what, key, ndim=None, kinds=None, shape=None):
    if key not in out:
        raise BadInput(f"cannot read {path!r} as {what}: no {key!r} array "
                       f"(it has {', '.join(sorted(out)) or 'none'})")
    v = out[key]
    if kinds is not None and v.dtype.kind not in kinds:
        raise BadInput(f"cannot read {path!r} as {what}: {key!r} has dtype {v.dtype}")
    if ndim is not None and v.ndim != ndim:
        raise BadInput(f"cannot read {path!r} as {what}: {key!r} must be {ndim}-d, "
                       f"got shape {v.shape}")
    if shape is not None and (len(v.shape) != len(shape) or any(
            want is not None and got != want for got, want in zip(v.shape, shape))):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise BadInput(f"cannot read {path!r} as {what}: {key!r} must have shape {want}, "
                       f"got {v.shape}")
    return v


def load_shell(path) -> dict:
    """Read a ``shell.npz`` into a dict of arrays (0-d arrays become Python values).

    A missing, unreadable or malformed file (truncated, a pickled object
    array, a missing key, positions not (N, 3), faces not (F, 3) indices < N,
    another format_version) raises :class:`~adhesive_shell.checks.BadInput`
    naming the path."""
    what = "a shell.npz"
    out = _read_npz(path, what)
    path = os.fspath(path)
    if "format_version" not in out or out["format_version"].ndim != 0 \
            or out["format_version"].dtype.kind not in "iu":
        raise BadInput(f"cannot read {path!r} as {what}: no integer format_version")
    version = int(out["format_version"])
    if version != FORMAT_VERSION:
        raise BadInput(f"{path}: unsupported shell.npz format_version={version} "
                       f"(this version reads {FORMAT_VERSION})")
    x = _check_key(out, path, what, "positions", kinds="f", shape=(None, 3))
    _check_key(out, path, what, "rest_positions", kinds="f", shape=x.shape)
    faces = _check_key(out, path, what, "faces", kinds="iu", shape=(None, 3))
    if faces.size and (faces.min() < 0 or faces.max() >= len(x)):
        raise BadInput(f"cannot read {path!r} as {what}: 'faces' index beads outside "
                       f"0..{len(x) - 1}")
    if not np.all(np.isfinite(x)):
        raise BadInput(f"cannot read {path!r} as {what}: 'positions' has non-finite values")
    return {k: (v.item() if v.ndim == 0 else v) for k, v in out.items()}


def load_phase(path):
    """Read a ``phase.npz`` written by :func:`adhesive_shell.sweep.save_phase`
    (``adhesive-shell phase-diagram``).

    Returns:
      ``(diagram, meta)``: a :class:`~adhesive_shell.sweep.PhaseDiagram`
      (``C_s`` (S,), ``C_b`` (B,), ``protocol``, every (S, B) array as
      ``data``, ``positions`` (S, B, N, 3) when stored, else None) and a dict
      of everything else stored (0-d values as Python values: eps, sigma, nu,
      radius, orientation, seed, solver, tol ... as the writer gave them).

    A missing or malformed file raises :class:`~adhesive_shell.checks.BadInput`
    naming the path.
    """
    from .sweep import PhaseDiagram

    what = "a phase.npz"
    out = _read_npz(path, what)
    path = os.fspath(path)
    cs = _check_key(out, path, what, "C_s", ndim=1, kinds="fiu")
    cb = _check_key(out, path, what, "C_b", ndim=1, kinds="fiu")
    protocol = _check_key(out, path, what, "protocol", ndim=0, kinds="U")
    grid = (len(cs), len(cb))
    data, meta, positions = {}, {}, None
    for key, value in out.items():
        if key in ("C_s", "C_b", "protocol"):
            continue
        if key == "positions":
            positions = _check_key(out, path, what, key, kinds="f", shape=(*grid, None, 3))
        elif value.shape == grid:
            data[key] = value
        else:
            meta[key] = value.item() if value.ndim == 0 else value
    if "converged" not in data:
        raise BadInput(f"cannot read {path!r} as {what}: no (S, B) = {grid} 'converged' array")
    return (PhaseDiagram(C_s=cs.astype(np.float64), C_b=cb.astype(np.float64),
                         protocol=str(protocol), data=data, positions=positions), meta)


def load_points(path, columns: int = 3) -> np.ndarray:
    """A measured point cloud (M, 3) (or, with ``columns=2``, a silhouette's
    (K, 2) outline points (u, z)), float64, sigma units, z from the substrate.

    ``path``: an ``.npy`` file with one (M, columns) array, an ``.npz`` with
    one array (or an array named ``points``), or text (``.csv``: comma
    separated; anything else, e.g. ``.txt``: whitespace separated; ``#``
    comments). Loaded without pickle. A missing or malformed file, a pickled
    object array, another shape, or a non-finite value raises
    :class:`~adhesive_shell.checks.BadInput` naming the file."""
    path = _readable(path, "shape file")
    what = f"an (M, {columns}) array of points"
    lower = path.lower()
    try:
        if lower.endswith(".npy"):
            data = np.load(path, allow_pickle=False)
        elif lower.endswith(".npz"):
            arrays = _read_npz(path, what)
            if "points" in arrays:
                data = arrays["points"]
            elif len(arrays) == 1:
                data = next(iter(arrays.values()))
            else:
                raise BadInput(f"cannot read {path!r} as {what}: the .npz holds "
                               f"{len(arrays)} arrays ({', '.join(arrays) or 'none'}); "
                               "name the points 'points'")
        else:
            data = np.loadtxt(path, delimiter="," if lower.endswith(".csv") else None,
                              ndmin=2)
    except BadInput:
        raise
    except _READ_ERRORS as err:
        raise BadInput(f"cannot read {path!r} as {what}: {_reason(err)}") from None
    if not isinstance(data, np.ndarray):
        raise BadInput(f"cannot read {path!r} as {what}: it holds {type(data).__name__}")
    if data.dtype.kind not in "fiu":
        raise BadInput(f"cannot read {path!r} as {what}: dtype {data.dtype}, not numbers")
    if data.ndim != 2 or data.shape[1] != columns or data.shape[0] < 1:
        raise BadInput(f"cannot read {path!r} as {what}: got shape {data.shape}")
    data = data.astype(np.float64)
    bad = ~np.isfinite(data)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        raise BadInput(f"cannot read {path!r} as {what}: non-finite point: row {row}")
    return data


def load_height_map(path):
    """An AFM height map from an ``.npz`` with arrays ``x`` (nx,), ``y`` (ny,)
    and ``z`` (ny, nx) (sigma; NaN where not measured) and optionally a scalar
    ``floor``: a :class:`~adhesive_shell.measurement.HeightMap`. Loaded without
    pickle; what is missing or malformed raises
    :class:`~adhesive_shell.checks.BadInput` naming the file."""
    from .measurement import HeightMap

    what = "a height map (an .npz with x, y, z)"
    arrays = _read_npz(path, what)
    missing = [k for k in ("x", "y", "z") if k not in arrays]
    if missing:
        raise BadInput(f"cannot read {os.fspath(path)!r} as {what}: no {', '.join(missing)} "
                       f"(it holds {', '.join(arrays) or 'nothing'})")
    floor = arrays.get("floor")
    try:
        return HeightMap(arrays["x"], arrays["y"], arrays["z"],
                         None if floor is None else float(np.asarray(floor)))
    except (TypeError, ValueError) as err:
        raise BadInput(f"cannot read {os.fspath(path)!r} as {what}: {err}") from None


def read_result(path):
    """Read a ``shell.npz`` or a ``phase.npz``, whichever ``path`` is.

    Returns ``("shell", record)`` (:func:`load_shell`'s dict) or
    ``("phase", (diagram, meta))`` (:func:`load_phase`'s pair); a file that is
    neither raises :class:`~adhesive_shell.checks.BadInput`."""
    keys = _read_npz(path, "a shell.npz or phase.npz")
    if "format_version" in keys:
        return "shell", load_shell(path)
    if "C_s" in keys and "C_b" in keys and "protocol" in keys:
        return "phase", load_phase(path)
    raise BadInput(f"cannot read {os.fspath(path)!r}: neither a shell.npz (no format_version) "
                   "nor a phase.npz (no C_s, C_b, protocol)")


def mesh_of(meta: dict, path="the file"):
    """The :class:`~adhesive_shell.mesh.Mesh` a stored result was computed on,
    rebuilt from its ``nu``, ``radius`` and ``orientation`` (and checked
    against its ``faces``/``rest_positions`` when stored)."""
    from .mesh import icosphere

    missing = [k for k in ("nu", "radius") if k not in meta]
    if missing:
        raise BadInput(f"{path} does not say which mesh it used (no {', '.join(missing)}); "
                       "write it with nu=, radius=, orientation= (as adhesive-shell does)")
    try:
        mesh = icosphere(int(meta["nu"]), float(meta["radius"]),
                         str(meta.get("orientation", "face")))
    except (TypeError, ValueError) as err:
        raise BadInput(f"{path}: its mesh cannot be rebuilt: {err}") from None
    for key, ours in (("faces", mesh.faces), ("rest_positions", mesh.rest_positions)):
        if key in meta:
            stored = np.asarray(meta[key])
            if stored.shape != np.shape(ours) or not np.allclose(stored, ours, atol=1e-9):
                raise BadInput(f"{path}: its {key} differ from icosphere(nu={meta['nu']}, "
                               f"radius={meta['radius']}, orientation="
                               f"{meta.get('orientation', 'face')!r})")
    return mesh


def export_result(kind, content, output):
    """Export what :func:`read_result` returned with
    :func:`adhesive_shell.export` to ``output`` (.vtu, .ply, .obj): a shell
    to one file with its per-bead energies; a phase diagram's positions to one
    file per grid point. Returns the path(s) written."""
    from .energy import Params
    from .exporting import export

    if kind == "shell":
        record = content
        mesh = mesh_of(record, "the shell.npz")
        params = Params.create(record["C_s"], record["C_b"], record["eps"], record["sigma"])
        return export(output, record["positions"], mesh, params=params)
    if kind == "phase":
        diagram, meta = content
        if diagram.positions is None:
            raise BadInput("the phase.npz holds no positions: compute it with "
                           "adhesive-shell phase-diagram --positions (or --export)")
        mesh = mesh_of(meta, "the phase.npz")
        return export(output, diagram, mesh, eps=float(meta.get("eps", 1.0)),
                      sigma=float(meta.get("sigma", 1.0)))
    raise ValueError(f"kind must be 'shell' or 'phase', got kind={kind!r}")
