"""Pictures of shells: side and bottom views.

Views are drawn with matplotlib polygons sorted back to front (painter's
algorithm), shaded by the angle between each triangle's normal and the viewer,
or coloured by a per-bead quantity. Only matplotlib is needed.
"""

from __future__ import annotations

import numpy as np

from . import checks

__all__ = ["draw_view", "side_and_bottom"]

_VIEWS = {
    # view: (horizontal axis, vertical axis, towards-viewer axis, sign)
    "side": (0, 2, 1, -1.0),    # looking along +y, z up
    "bottom": (0, 1, 2, -1.0),  # looking up from below the substrate
}


def draw_view(ax, positions, faces, view="side", values=None, cmap="viridis",
              substrate=True, title=None):
    """Draw one view of a shell on a matplotlib axis.

    Args:
      ax: matplotlib Axes.
      positions: (N, 3) bead positions (sigma units).
      faces: (F, 3) int triangles.
      view: "side" (x-z plane, seen from -y) or "bottom" (x-y plane, seen from below).
      values: optional (N,) per-bead quantity to colour by; default grey shading.
      substrate: in the side view, draw the substrate plane z = 0.
    """
    from matplotlib.collections import PolyCollection
    import matplotlib as mpl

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
    if values is None:
        shade = 0.25 + 0.7 * np.clip(np.abs(towards[order]), 0, 1)
        colors = np.stack([shade * 0.85, shade * 0.9, shade, np.ones_like(shade)], 1)
    else:
        vals = np.asarray(values, dtype=float)[f].mean(axis=1)[order]
        norm = mpl.colors.Normalize(vmin=np.nanmin(vals), vmax=np.nanmax(vals))
        colors = mpl.colormaps[cmap](norm(vals))
        colors[:, :3] *= (0.55 + 0.45 * np.clip(np.abs(towards[order]), 0, 1))[:, None]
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
    return ax


def side_and_bottom(positions, faces, values=None, suptitle=None):
    """A figure with the side view above the bottom view. Returns the Figure."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(3.2, 6.0))
    draw_view(axes[0], positions, faces, "side", values=values, title="side")
    draw_view(axes[1], positions, faces, "bottom", values=values, title="bottom")
    if suptitle:
        fig.suptitle(suptitle, fontsize=9)
    fig.tight_layout()
    return fig
