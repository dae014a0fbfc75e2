"""Write relaxed shells as VTU, PLY or OBJ files for ParaView, Blender, MeshLab ...

One function, :func:`export` (also ``adhesive_shell.export`` at the top level),
and :func:`require_meshio`, which the CLI calls to fail before computing. It needs the optional package meshio::

    pip install "adhesive_shell[export]"

What a file holds
-----------------
* points: the N bead positions, sigma units, z from the substrate;
* cells: the F triangles of the mesh (one ``triangle`` cell block, counter-
  clockwise seen from outside);
* point data, one value per bead, written when the format can hold it:

  ==============  =======  ====================================================
  name            shape    meaning
  ==============  =======  ====================================================
  E_s, E_b, W     (N,)     each bead's share of the stretching, bending and
                           adhesion energy, eps units
                           (:func:`~adhesive_shell.observables.bead_energies`;
                           each sums over the beads to the term's energy)
  E_tot           (N,)     E_s + E_b + W
  displacement    (N, 3)   x - x_ref, sigma: x_ref is the undeformed sphere
                           resting with its lowest bead in the adhesion well
                           (the documented start without its perturbation,
                           :func:`~adhesive_shell.solve.initial_positions`),
                           moved horizontally onto the shape's centroid
  ==============  =======  ====================================================

  The energies need the constants: they are written when ``shape`` is a
  Relaxation (which carries them) or ``params`` is given. ``point_data``
  adds your own (N,) or (N, k) arrays.

Formats, chosen by the suffix of ``path``:

* ``.vtu`` (VTK XML unstructured grid): everything above, in float64.
* ``.ply``: points, triangles and the scalar point data; a vector such as
  ``displacement`` becomes three scalars ``displacement_x``, ``_y``, ``_z``.
* ``.obj``: points and triangles only (OBJ has no per-vertex data); giving
  ``point_data`` for an ``.obj`` file is refused.

Batches and sweeps
------------------
A batched Relaxation, a (..., N, 3) array, or a
:class:`~adhesive_shell.sweep.PhaseDiagram` that kept its positions
(``keep_positions=True``; ``adhesive-shell phase-diagram --positions``) write
one file per member: ``path``'s stem gets the member's index (``shape_3.vtu``,
``shape_1_2.vtu`` for a 2-d batch) or, for a phase diagram, its constants
(``shape_Cs150_Cb9.vtu``).
"""

from __future__ import annotations

import os

import numpy as np

from . import checks

__all__ = ["export", "FORMATS", "check_path", "require_meshio"]

#: Suffix -> meshio file format.
FORMATS = {".vtu": "vtu", ".ply": "ply", ".obj": "obj"}


def check_path(path, name: str = "path") -> str:
    """``path`` as a str if it can name an export file: a path ending in one of
    :data:`FORMATS`' suffixes and not a directory; ValueError naming ``name``
    otherwise. Returns the path."""
    if not isinstance(path, (str, os.PathLike)):
        raise ValueError(f"{name} must be a file path, got {name}={path!r}")
    path = os.fspath(path)
    if os.path.splitext(path)[1].lower() not in FORMATS:
        raise ValueError(f"{name} must end in one of {', '.join(FORMATS)}, got {path!r}")
    if os.path.isdir(path):
        raise ValueError(f"{name} is a directory: {path!r}")
    return path


def require_meshio():
    """Return the meshio module, or raise an ImportError naming the extra to install."""
    try:
        import meshio
    except ImportError:
        raise ImportError("adhesive_shell.export needs meshio: pip install "
                          "'adhesive_shell[export]' (or pip install meshio)") from None
    return meshio


def export(path, shape, mesh, *, params=None, point_data=None, eps=1.0, sigma=1.0):
    """Write a relaxed shell (or one file per member of a batch) for a viewer.

    Args:
      path: the file to write; its suffix picks the format (``.vtu``, ``.ply``
        or ``.obj``, see the module docstring). Its directory is created.
      shape: an unbatched :class:`~adhesive_shell.solve.Relaxation`, (N, 3)
        positions (sigma), or a batch: a batched Relaxation, (..., N, 3)
        positions, or a :class:`~adhesive_shell.sweep.PhaseDiagram` with
        positions.
      mesh: the :class:`~adhesive_shell.mesh.Mesh` it was relaxed on.
      params: the constants (a :class:`~adhesive_shell.energy.Params` of the
        batch's shape, or a scalar one for every member), for the per-bead
        energies when ``shape`` is an array; a Relaxation's own are used
        otherwise. Without constants the energies are left out.
      point_data: more per-bead arrays, name -> (N,) or (N, k) (for a batch,
        (..., N) or (..., N, k) with the batch's shape).
      eps, sigma: the adhesion constants of a PhaseDiagram (which does not
        store them); ignored otherwise.

    Returns:
      the path written (a str), or for a batch the list of paths, in the
      batch's C order.

    Raises:
      ImportError: naming ``pip install adhesive_shell[export]`` when meshio is
        missing.
      ValueError: for an unknown suffix, shapes that do not match the mesh, or
        point data for an ``.obj`` file.
    """
    from .energy import Params
    from .mesh import Mesh
    from .solve import Relaxation
    from .sweep import PhaseDiagram

    checks.instance(mesh, Mesh, "mesh")
    path = check_path(path)
    root, suffix = os.path.splitext(path)
    fmt = FORMATS[suffix.lower()]
    if params is not None:
        checks.instance(params, Params, "params")
    extra = {} if point_data is None else dict(point_data)
    if extra and fmt == "obj":
        raise ValueError("an .obj file holds no per-vertex data: write .vtu or .ply "
                         f"for point_data {sorted(extra)}")
    n = mesh.n_beads

    labels = None
    if isinstance(shape, PhaseDiagram):
        if shape.positions is None:
            raise ValueError("this PhaseDiagram kept no positions: compute it with "
                             "keep_positions=True (adhesive-shell phase-diagram --positions)")
        x = checks.float_array(shape.positions, "PhaseDiagram.positions", (n, 3))
        cs, cb = np.asarray(shape.C_s, float), np.asarray(shape.C_b, float)
        if params is None:
            params = Params.create(C_s=cs[:, None], C_b=cb[None, :], eps=eps, sigma=sigma)
        labels = np.array([[f"Cs{a:g}_Cb{b:g}" for b in cb] for a in cs])
    elif isinstance(shape, Relaxation):
        x = checks.float_array(np.asarray(shape.positions), "positions", (n, 3))
        if params is None:
            params = shape.params
    else:
        x = checks.float_array(shape, "positions", (n, 3))
    batch = x.shape[:-2]
    params = None if params is None else _broadcast_params(params, batch)
    for name, value in extra.items():
        arr = np.asarray(value)
        if arr.shape[:len(batch) + 1] != (*batch, n) or arr.ndim > len(batch) + 2:
            raise ValueError(f"point_data[{name!r}] must have shape {(*batch, n)} or "
                             f"{(*batch, n, 'k')}, got {arr.shape}")
    meshio = require_meshio()
    if os.path.dirname(os.path.abspath(path)):
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    if not batch:
        return _write_one(meshio, path, fmt, x, mesh, params, extra)
    written = []
    for index in np.ndindex(*batch):
        label = labels[index] if labels is not None else "_".join(str(i) for i in index)
        member = None if params is None else (params if params.shape == () else params[index])
        written.append(_write_one(meshio, f"{root}_{label}{suffix}", fmt, x[index], mesh,
                                  member, {k: np.asarray(v)[index] for k, v in extra.items()}))
    return written


def _broadcast_params(params, batch):
    """``params`` for a batch: one per member (its shape is the batch's), or
    one for all (scalar)."""
    shape = tuple(np.shape(params.C_s))
    if shape not in ((), tuple(batch)):
        raise ValueError(f"params must be scalar or have the batch shape {tuple(batch)}, "
                         f"got shape {shape}")
    return params


def _displacement(x, mesh, sigma):
    from .solve import initial_positions

    ref = initial_positions(mesh, 0, 0.0, sigma)
    ref[:, :2] += x[:, :2].mean(axis=0) - ref[:, :2].mean(axis=0)
    return x - ref


def _write_one(meshio, path, fmt, x, mesh, params, extra):
    from .observables import bead_energies

    data = {}
    if fmt != "obj":
        if params is not None:
            parts = bead_energies(x, params, mesh)
            data.update({k: np.asarray(v, np.float64) for k, v in parts.items()})
            data["E_tot"] = data["E_s"] + data["E_b"] + data["W"]
        sigma = 1.0 if params is None else float(np.asarray(params.sigma))
        data["displacement"] = _displacement(x, mesh, sigma)
        data.update({k: np.asarray(v) for k, v in extra.items()})
        if fmt == "ply":  # meshio's PLY writer takes scalars only
            for name in [k for k, v in data.items() if v.ndim == 2]:
                v = data.pop(name)
                axes = "xyz" if v.shape[1] == 3 else [str(i) for i in range(v.shape[1])]
                data.update({f"{name}_{a}": v[:, i] for i, a in enumerate(axes)})
    faces = np.asarray(mesh.faces, dtype=np.int32)
    meshio.write(path, meshio.Mesh(np.asarray(x, np.float64), [("triangle", faces)],
                                   point_data=data), file_format=fmt)
    return path
