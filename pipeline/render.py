"""Software rendering of garments and bodies to images (matplotlib, no GPU or display): orthographic views drawn
with the painter's algorithm, flat-shaded, coloured by a per-vertex value. Used by reports and contact sheets."""

from __future__ import annotations

import numpy as np

VIEWS = {  # screen x axis, screen y axis, towards-camera axis (in world Y-up coordinates)
    "front": (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])),
    "back": (np.array([-1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, -1.0])),
    "side": (np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])),
}


def draw_mesh(ax, vertices: np.ndarray, faces: np.ndarray, view: str = "front", values: np.ndarray | None = None,
              cmap="viridis", vmin: float | None = None, vmax: float | None = None,
              color=(0.75, 0.72, 0.68), alpha: float = 1.0, zorder: float = 1.0, edgecolor="none"):
    """Draw a triangle mesh on a matplotlib Axes; returns the PolyCollection (usable for a colorbar)."""
    import matplotlib
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import Normalize

    sx, sy, sz = VIEWS[view]
    v = np.asarray(vertices, dtype=np.float64)
    p2 = np.stack([v @ sx, v @ sy], axis=1)
    depth = v @ sz
    tri = np.asarray(faces)
    order = np.argsort(depth[tri].mean(axis=1), kind="stable")  # far first
    tri = tri[order]
    e1 = v[tri[:, 1]] - v[tri[:, 0]]
    e2 = v[tri[:, 2]] - v[tri[:, 0]]
    n = np.cross(e1, e2)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    shade = 0.35 + 0.65 * np.abs(n @ sz)  # two-sided: garments are thin shells
    if values is not None:
        norm = Normalize(vmin=np.min(values) if vmin is None else vmin, vmax=np.max(values) if vmax is None else vmax)
        rgba = matplotlib.colormaps[cmap](norm(np.asarray(values)[tri].mean(axis=1)))
    else:
        norm = None
        rgba = np.tile(np.array([*color, 1.0]), (len(tri), 1))
    rgba[:, :3] *= shade[:, None]
    rgba[:, 3] = alpha
    pc = PolyCollection(p2[tri], facecolors=rgba, edgecolors=edgecolor, linewidths=0.0, zorder=zorder)
    ax.add_collection(pc)
    if norm is not None:
        pc.set_norm(norm)
        pc.set_cmap(cmap)
        pc.set_array(np.asarray(values)[tri].mean(axis=1))
        pc.set_facecolors(rgba)
    return pc


def frame_axes(ax, points: np.ndarray, view: str = "front", pad: float = 3.0) -> None:
    sx, sy, _ = VIEWS[view]
    x, y = points @ sx, points @ sy
    ax.set_xlim(x.min() - pad, x.max() + pad)
    ax.set_ylim(y.min() - pad, y.max() + pad)
    ax.set_aspect("equal")
    ax.axis("off")
