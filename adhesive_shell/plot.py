"""Pictures of shells and of phase diagrams, shared by the notebooks and the CLI.

Views of a shell are matplotlib polygons sorted back to front (painter's
algorithm), shaded by the angle between each triangle's normal and the
viewer, or coloured by a per-bead quantity (each triangle takes the mean of
its three beads). Only matplotlib is needed.

Every drawing function returns the matplotlib ``Figure`` it drew on (its
axes are ``fig.axes``); one that is given an ``ax=`` draws there and returns
``ax.figure``. One line each:

* ``shell_views(r, mesh, color="E_b")``: side view over bottom view, coloured by
  a per-bead quantity, with a colour bar; ``r`` is a
  :class:`~adhesive_shell.solve.Relaxation` or an (N, 3) array.
* ``single_view(r, mesh, "side")``: one view, with a colour bar when coloured.
* ``view3d(r, mesh, color="E_s")``: a perspective view.
* ``relax_figures(r, mesh, observables)``: the three pictures
  ``adhesive-shell relax`` writes (side, bottom, view3d), titled with the
  observables; ``save_figure(fig, path)`` writes and closes one.
* ``gallery(batch, mesh, labels)``: side over bottom for each member of a batch.
* ``phase_map(diagram, "shape_class")``: a :class:`~adhesive_shell.sweep.PhaseDiagram`
  as a coloured (C_s, C_b) grid. Figures 3-5 (branches, coexistence, critical
  point) are :func:`adhesive_shell.paper.draw_figure3` ... ``draw_figure5``.
* ``compression_figure(c)``: the force-indentation curve of
  :func:`adhesive_shell.compress.compress`.

Colour names (``color=``): ``"E_s"``, ``"E_b"``, ``"W"``, ``"E_tot"`` (each
bead's share of the energy, eps units, from
:func:`~adhesive_shell.observables.bead_energies`; needs the constants, which a
Relaxation carries) and ``"z"`` (height, sigma); or any (N,) array.
"""

from __future__ import annotations

import numpy as np

from . import checks

__all__ = ["draw_view", "side_and_bottom", "shell_views", "single_view", "view3d",
           "relax_figures", "observables_title", "save_figure", "gallery", "phase_map",
           "compression_figure", "bead_values", "COLOR_NAMES"]

_VIEWS = {
    # view: (horizontal axis, vertical axis, towards-viewer axis, sign)
    "side": (0, 2, 1, -1.0),    # looking along +y, z up
    "bottom": (0, 1, 2, -1.0),  # looking up from below the substrate
}
#: Per-bead quantities ``color=`` accepts by name, and their labels (units).
COLOR_NAMES = {"E_s": "stretching energy per bead ($\\epsilon$)",
               "E_b": "bending energy per bead ($\\epsilon$)",
               "W": "adhesion energy per bead ($\\epsilon$)",
               "E_tot": "total energy per bead ($\\epsilon$)",
               "z": "height z ($\\sigma$)"}


def _shape(shell):
    """(positions (N, 3) float64, params or None) of a Relaxation or an array."""
    if hasattr(shell, "positions"):
        return np.asarray(shell.positions, dtype=np.float64), getattr(shell, "params", None)
    return np.asarray(shell, dtype=np.float64), None


def bead_values(shell, mesh, color, params=None):
    """The (N,) per-bead quantity ``color`` names for a shape, and its label.

    Args:
      shell: a :class:`~adhesive_shell.solve.Relaxation` (unbatched) or (N, 3)
        positions, sigma units.
      mesh: its mesh.
      color: a name of :data:`COLOR_NAMES`, or an (N,) array (label "").
      params: the constants, when ``shell`` is an array and ``color`` an energy.

    Returns:
      ``(values (N,) float64, label)``.
    """
    x, own = _shape(shell)
    if not isinstance(color, str):
        values = np.asarray(color, dtype=np.float64)
        if values.shape != (len(x),):
            raise ValueError(f"color must be a name in {sorted(COLOR_NAMES)} or an array of "
                             f"shape ({len(x)},), got shape {values.shape}")
        return values, ""
    if color not in COLOR_NAMES:
        raise ValueError(f"color must be one of {sorted(COLOR_NAMES)} or an (N,) array, "
                         f"got color={color!r}")
    if color == "z":
        return x[:, 2], COLOR_NAMES[color]
    params = own if params is None else params
    if params is None:
        raise ValueError(f"color={color!r} needs the constants: pass a Relaxation or params=")
    from .observables import bead_energies

    parts = {k: np.asarray(v, dtype=np.float64) for k, v in
             bead_energies(x, params, mesh).items()}
    values = sum(parts.values()) if color == "E_tot" else parts[color]
    return values, COLOR_NAMES[color]


def draw_view(ax, positions, faces, view="side", values=None, cmap="viridis",
              substrate=True, title=None, norm=None):
    """Draw one view of a shell on a matplotlib axis.

    Args:
      ax: matplotlib Axes.
      positions: (N, 3) bead positions (sigma units).
      faces: (F, 3) int triangles.
      view: "side" (x-z plane, seen from -y) or "bottom" (x-y plane, seen from below).
      values: optional (N,) per-bead quantity to colour by; default grey shading.
      cmap: matplotlib colormap name for ``values``.
      substrate: in the side view, draw the substrate plane z = 0.
      title: optional axis title.
      norm: optional ``matplotlib.colors.Normalize`` for ``values`` (to share one
        colour scale between views); default: the range of ``values``.

    Returns:
      the Figure of ``ax`` (``ax.figure``).
    """
    from matplotlib.collections import PolyCollection

    checks.choice(view, tuple(_VIEWS), "view")
    x = checks.float_array(positions, "positions", (3,))
    f = checks.real_array(faces, "faces")
    if x.ndim != 2 or f.ndim != 2 or f.shape[1] != 3 or np.any(f != np.round(f)) or \
            f.size and (f.min() < 0 or f.max() >= len(x)):
        raise ValueError(f"need positions (N, 3) and faces (F, 3) of bead indices < N, got "
                         f"positions {x.shape}, faces {f.shape}")
    f = f.astype(np.int64)
    h, v, d, sign = _VIEWS[view]
    tri = x[f]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    towards = sign * normals[:, d]
    depth = sign * tri[:, :, d].mean(axis=1)
    order = np.argsort(depth)  # far first
    polys = tri[order][:, :, [h, v]]
    colors = _face_colors(values, f, towards, order, cmap, norm)
    ax.add_collection(PolyCollection(polys, facecolors=colors, edgecolors=(0, 0, 0, 0.25),
                                     linewidths=0.2))
    lo, hi = x.min(axis=0), x.max(axis=0)
    pad = 0.08 * (hi - lo).max()
    ax.set_xlim(lo[h] - pad, hi[h] + pad)
    if view == "side" and substrate:
        ax.axhline(0.0, color="0.3", lw=1.5)
        ax.set_ylim(-0.1, hi[v] + pad)
    else:
        ax.set_ylim(lo[v] - pad, hi[v] + pad)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=9)
    return ax.figure


def _face_colors(values, faces, towards, order, cmap, norm):
    """RGBA per face in ``order``: grey shading by the facing angle ``towards``,
    or the colormap of the faces' mean ``values``, darkened where they face away."""
    import matplotlib as mpl

    facing = np.clip(np.abs(towards[order]), 0, 1)
    if values is None:
        shade = 0.25 + 0.7 * facing
        return np.stack([shade * 0.85, shade * 0.9, shade, np.ones_like(shade)], 1)
    vals = np.asarray(values, dtype=float)[faces].mean(axis=1)[order]
    norm = _norm(values) if norm is None else norm
    colors = mpl.colormaps[cmap](norm(vals))
    colors[:, :3] *= (0.55 + 0.45 * facing)[:, None]
    return colors


def _norm(values):
    import matplotlib as mpl

    vals = np.asarray(values, dtype=float)
    return mpl.colors.Normalize(vmin=np.nanmin(vals), vmax=np.nanmax(vals))


def _colorbar(fig, axes, norm, cmap, label):
    import matplotlib as mpl

    sm = mpl.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=axes, shrink=0.8, label=label)


def side_and_bottom(positions, faces, values=None, suptitle=None, cmap="viridis", label=""):
    """A figure with the side view above the bottom view, one colour scale
    (and a colour bar) when ``values`` (N,) is given. ``positions`` (N, 3) in
    sigma, ``faces`` (F, 3). Returns the Figure."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(3.6 if values is not None else 3.2, 6.0),
                             layout="constrained")
    norm = None if values is None else _norm(values)
    draw_view(axes[0], positions, faces, "side", values=values, title="side", cmap=cmap,
              norm=norm)
    draw_view(axes[1], positions, faces, "bottom", values=values, title="bottom", cmap=cmap,
              norm=norm)
    if values is not None:
        _colorbar(fig, axes, norm, cmap, label)
    if suptitle:
        fig.suptitle(suptitle, fontsize=9)
    return fig


def shell_views(shell, mesh, color=None, params=None, title=None, cmap="viridis"):
    """Side view over bottom view of one shell, coloured by ``color``.

    Args:
      shell: an unbatched :class:`~adhesive_shell.solve.Relaxation`, or (N, 3)
        positions (sigma).
      mesh: its mesh.
      color: None (grey shading), a name in :data:`COLOR_NAMES` (e.g. "E_b":
        each bead's share of the bending energy, eps), or an (N,) array.
      params: the constants for an energy colour when ``shell`` is an array.
      title: figure title; default for a Relaxation: its constants, and
        "NOT CONVERGED" when it did not converge.
      cmap: matplotlib colormap name.

    Returns:
      matplotlib Figure.
    """
    x, _ = _shape(shell)
    values, label = (None, "") if color is None else bead_values(shell, mesh, color, params)
    if title is None and hasattr(shell, "params"):
        title = _default_title(shell)
    return side_and_bottom(x, mesh.faces, values, suptitle=title, cmap=cmap, label=label)


def _default_title(r):
    p = r.params
    flag = "" if bool(np.asarray(r.converged)) else "  NOT CONVERGED"
    return f"$C_s$={float(p.C_s):g}, $C_b$={float(p.C_b):g}{flag}"


def view3d(shell, mesh, color=None, params=None, ax=None, elev=-25.0, azim=-60.0,
           cmap="viridis", title=None):
    """A perspective view of one shell (default from slightly below, so the
    contact region shows), coloured as :func:`shell_views`.

    Args:
      shell, mesh, color, params, cmap, title: as :func:`shell_views`.
      ax: an existing 3D Axes (``projection="3d"``); default: a new figure.
      elev, azim: view angles, degrees.

    Returns:
      the Figure (its 3D Axes is ``fig.axes[0]``; a colour bar, when coloured,
      ``fig.axes[1]``).
    """
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    x, _ = _shape(shell)
    faces = np.asarray(mesh.faces)
    values, label = (None, "") if color is None else bead_values(shell, mesh, color, params)
    if title is None and hasattr(shell, "params"):
        title = _default_title(shell)
    if ax is None:
        lines = 0 if not title else title.count("\n") + 1
        height = 4.0 + 0.17 * lines  # room above the axes for every line of the title
        fig = plt.figure(figsize=(4.6 if values is not None else 4.0, height))
        fig.subplots_adjust(bottom=0.02, top=1.0 - (0.17 * lines + 0.08) / height)
        ax = fig.add_subplot(projection="3d")
    tri = x[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    e, a = np.radians(elev), np.radians(azim)
    viewer = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    norm = None if values is None else _norm(values)
    colors = _face_colors(values, faces, normals @ viewer, np.arange(len(faces)), cmap, norm)
    ax.add_collection3d(Poly3DCollection(tri, facecolors=colors, edgecolors=(0, 0, 0, 0.15),
                                         linewidths=0.2))
    centre, half = (x.max(0) + x.min(0)) / 2, (x.max(0) - x.min(0)).max() / 2
    for k, setter in enumerate((ax.set_xlim, ax.set_ylim, ax.set_zlim)):
        setter(centre[k] - half, centre[k] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()
    if values is not None:
        _colorbar(ax.figure, ax, norm, cmap, label)
    if title:
        ax.set_title(title, fontsize=9)
    return ax.figure


def single_view(shell, mesh, view="side", color=None, params=None, title=None,
                cmap="viridis"):
    """One view ("side" or "bottom") of one shell, with a colour bar when
    coloured; arguments as :func:`shell_views`. Returns the Figure."""
    import matplotlib.pyplot as plt

    checks.choice(view, tuple(_VIEWS), "view")
    x, _ = _shape(shell)
    values, label = (None, "") if color is None else bead_values(shell, mesh, color, params)
    if title is None and hasattr(shell, "params"):
        title = _default_title(shell)
    fig, ax = plt.subplots(figsize=(4.8 if values is not None else 4.0, 4.4),
                           layout="constrained")
    norm = None if values is None else _norm(values)
    draw_view(ax, x, mesh.faces, view, values=values, norm=norm, cmap=cmap)
    if values is not None:
        _colorbar(fig, ax, norm, cmap, label)
    if title:
        ax.set_title(title, fontsize=8)
    return fig


def observables_title(obs: dict, width: int = 48) -> str:
    """A multi-line title for a relaxed shell from its
    :func:`~adhesive_shell.observables.observe` dict: constants, shape class,
    Delta, H/R, energies and whether it converged (with the solver's reason
    when not), wrapped at ``width`` characters."""
    import textwrap

    shape = obs["shape_class"] + (f" (k={obs['ridges']})" if obs["shape_class"] == "d" else "")
    from .optim import message_reason

    status = "converged" if obs["converged"] else "NOT CONVERGED: " + message_reason(obs["message"])
    parts = [f"C_s={obs['C_s']:g}, C_b={obs['C_b']:g}: class {shape},",
             f"Delta={obs['Delta']:.4f}, H/R={obs['H_over_R']:.3f},",
             f"E_tot={obs['E_tot']:.4f} (E_s={obs['E_s']:.3f}, E_b={obs['E_b']:.3f}, "
             f"W={obs['W']:.3f});", status]
    return "\n".join(textwrap.wrap(" ".join(parts), width))


def relax_figures(shell, mesh, observables=None, color=None, params=None,
                  cmap="viridis") -> dict:
    """The pictures ``adhesive-shell relax`` writes, as Figures.

    Args:
      shell: an unbatched :class:`~adhesive_shell.solve.Relaxation` or (N, 3)
        positions; mesh: its mesh.
      observables: its :func:`~adhesive_shell.observables.observe` dict, for
        the titles (:func:`observables_title`); default: the constants only.
      color, params, cmap: as :func:`shell_views`.

    Returns:
      ``{"side": Figure, "bottom": Figure, "view3d": Figure}``, each titled
      in full (view name, then the observables) and with a colour bar when
      coloured.
    """
    base = None if observables is None else observables_title(observables)
    if base is None and hasattr(shell, "params"):
        base = _default_title(shell)
    out = {}
    for view in ("side", "bottom"):
        title = f"{view} view" + ("" if not base else f"\n{base}")
        out[view] = single_view(shell, mesh, view, color, params, title, cmap)
    title = "3D view, from below" + ("" if not base else f"\n{base}")
    out["view3d"] = view3d(shell, mesh, color, params, title=title, cmap=cmap)
    return out


def save_figure(fig, path, dpi=120) -> str:
    """Write ``fig`` to ``path`` (format from the suffix) and close it.
    Returns ``path``."""
    import matplotlib.pyplot as plt

    try:
        fig.savefig(path, dpi=dpi)
    finally:
        plt.close(fig)
    return path


def compression_figure(c):
    """The force on the plate against the indentation of
    :func:`adhesive_shell.compress.compress` (a ``Compression``), with the
    linear (Reissner) force, the force drop (buckling) and the cap inversion
    marked, and unconverged steps crossed out. Returns the Figure."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4), layout="constrained")
    ax.plot(c.indentation / c.thickness_h, c.force, "o-", ms=3, label="relaxed (continuation)")
    lin = c.linear_stiffness
    H = np.linspace(0, float(np.max(c.indentation)), 50)
    ax.plot(H / c.thickness_h, lin["k_reissner"] * H, "k--", lw=1,
            label="Reissner F = 4 sqrt(C_s C_b) H / (L0 R)")
    b = c.buckling
    if b is not None:
        ax.axvline(b["H_over_h"], color="r", lw=1, label=f"force drop H/h = {b['H_over_h']:.2f}")
    if c.inversion is not None:
        ax.axvline(c.inversion["H_over_h"], color="g", lw=1,
                   label=f"cap inversion H/h = {c.inversion['H_over_h']:.2f}")
    bad = ~np.asarray(c.converged, bool)
    if bad.any():
        ax.plot(c.indentation[bad] / c.thickness_h, c.force[bad], "rx", label="not converged")
    ax.set(xlabel="H / h (h: effective thickness)", ylabel="force on the plate (eps/sigma)",
           title=f"shell pressed by a plate: C_s={c.C_s:g}, C_b={c.C_b:g}, R={c.radius:g}")
    ax.legend(fontsize=7)
    return fig


def gallery(batch, mesh, labels=None, color=None, params=None, cmap="viridis"):
    """Side view over bottom view for each shell of a batch, one column each.

    Args:
      batch: a batched :class:`~adhesive_shell.solve.Relaxation` with one batch
        axis (K,), or (K, N, 3) positions (sigma).
      mesh: their mesh.
      labels: K column titles; default for a Relaxation: each member's
        constants (and "NOT CONVERGED" where it did not converge).
      color, params, cmap: as :func:`shell_views` (each column has its own
        colour scale).

    Returns:
      matplotlib Figure.
    """
    import matplotlib.pyplot as plt

    x, _ = _shape(batch)
    if x.ndim != 3:
        raise ValueError(f"gallery needs a batch of shapes (K, N, 3), got shape {x.shape}")
    k = x.shape[0]
    members = [batch[i] if hasattr(batch, "positions") else x[i] for i in range(k)]
    if labels is None:
        labels = [_default_title(m) if hasattr(m, "params") else "" for m in members]
    fig, axes = plt.subplots(2, k, figsize=(2.5 * k, 5.2), squeeze=False, layout="constrained")
    for i, m in enumerate(members):
        values = None if color is None else bead_values(m, mesh, color, params)[0]
        norm = None if values is None else _norm(values)
        draw_view(axes[0, i], x[i], mesh.faces, "side", values=values, cmap=cmap, norm=norm,
                  title=labels[i])
        draw_view(axes[1, i], x[i], mesh.faces, "bottom", values=values, cmap=cmap, norm=norm)
    axes[0, 0].set_ylabel("side")
    axes[1, 0].set_ylabel("bottom")
    return fig


_CLASS_COLORS = {"a": "#4c72b0", "b": "#55a868", "c": "#dd8452", "d": "#c44e52"}


def phase_map(diagram, quantity="shape_class", ax=None, cmap="viridis"):
    """A phase diagram as a coloured (C_s, C_b) grid: C_b across, C_s up.

    Args:
      diagram: a :class:`~adhesive_shell.sweep.PhaseDiagram` (S, B).
      quantity: "shape_class" (one colour per class a-d, ridge counts written
        into class d cells) or any numeric field of ``diagram.data`` (e.g.
        "H_over_R", "Delta", "E_tot"), drawn with ``cmap``.
      ax: matplotlib Axes; default: a new figure.

    Grid points that did not converge are crossed out (red x).

    Returns:
      the Figure (of ``ax`` when given).
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from .observables import SHAPE_CLASSES

    if quantity not in diagram.data:
        raise ValueError(f"quantity must be one of {sorted(diagram.data)}, got {quantity!r}")
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 3.8), layout="constrained")
    cs, cb = np.asarray(diagram.C_s, float), np.asarray(diagram.C_b, float)
    S, B = len(cs), len(cb)
    # Cells are drawn on index coordinates, labelled by value: the axes need not be uniform.
    if quantity == "shape_class":
        letters = np.asarray(diagram["shape_class"])
        codes = np.vectorize("abcd".index)(letters)
        ax.imshow(codes, origin="lower", aspect="auto", vmin=-0.5, vmax=3.5,
                  cmap=ListedColormap([_CLASS_COLORS[c] for c in "abcd"]),
                  interpolation="nearest")
        for i, j in np.argwhere(letters == "d"):
            ax.text(j, i, str(int(diagram["ridges"][i, j])), ha="center", va="center",
                    fontsize=6, color="w")
        ax.legend(handles=[Patch(color=_CLASS_COLORS[c], label=f"({c}) {SHAPE_CLASSES[c]}")
                           for c in "abcd"], fontsize=7, loc="upper left",
                  bbox_to_anchor=(1.01, 1.0))
    else:
        im = ax.imshow(np.asarray(diagram[quantity], float), origin="lower", aspect="auto",
                       cmap=cmap, interpolation="nearest")
        ax.figure.colorbar(im, ax=ax, label=quantity)
    bad = np.argwhere(~np.asarray(diagram["converged"], bool))
    if bad.size:
        ax.plot(bad[:, 1], bad[:, 0], "rx", ms=6, label="not converged")
    step_b, step_s = max(1, B // 10), max(1, S // 10)
    ax.set_xticks(range(0, B, step_b), [f"{v:g}" for v in cb[::step_b]])
    ax.set_yticks(range(0, S, step_s), [f"{v:g}" for v in cs[::step_s]])
    ax.set_xlabel("$C_b/\\epsilon$")
    ax.set_ylabel("$C_s/\\epsilon$")
    ax.set_title(f"{quantity}, protocol \"{diagram.protocol}\"", fontsize=9)
    return ax.figure
