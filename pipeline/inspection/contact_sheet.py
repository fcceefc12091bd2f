"""`clothgen render`: a PNG contact sheet of poses (front view, same colour metrics as the viewer), no browser or
GPU needed; for reports and CI artifacts."""

from __future__ import annotations


import numpy as np

from poses.atomic import atomic_path

from pipeline.render import draw_mesh, frame_axes
from pipeline.inspection.view_data import METRICS, CacheView, pose_verdict

TILE_INCHES = (3.0, 4.0)
DPI = 100


def render_contact_sheet(view: CacheView, set_name: str, poses: list[int], out: str, metric: str = "none",
                         vmax: float | None = None, cols: int = 4) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if set_name not in view.sets:
        raise ValueError(f"no pose set {set_name!r} in the cache (sets: {', '.join(view.sets)})")
    n = view.count(set_name)
    bad = [p for p in poses if p < 0 or p >= n]
    if bad:
        raise ValueError(f"poses {bad} out of range: set {set_name!r} has {n} poses")
    if metric not in METRICS:
        raise ValueError(f"unknown colour metric {metric!r} (use {', '.join(METRICS)})")
    if metric == "error" and view.model is None:
        raise ValueError("colour metric 'error' needs a model (--model)")
    vmax = METRICS[metric][2] if vmax is None else vmax
    cols = max(1, min(cols, len(poses)))
    rows = -(-len(poses) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(TILE_INCHES[0] * cols, TILE_INCHES[1] * rows), squeeze=False)
    faces = view.static.faces
    pc = None
    for ax in axes.flat:
        ax.axis("off")
    for ax, i in zip(axes.flat, poses):
        pv = view.pose(set_name, i)
        values = view.metric(set_name, pv, metric)
        draw_mesh(ax, pv.body_vertices, pv.body_faces, "front", color=(0.8, 0.75, 0.7), zorder=1)
        shown = pv.predicted if metric == "error" else pv.settled
        pc = draw_mesh(ax, shown, faces, "front", values=values, cmap="viridis", vmin=0.0, vmax=vmax,
                       color=(0.43, 0.67, 0.92), zorder=2)
        frame_axes(ax, np.concatenate([pv.settled, pv.body_vertices[pv.body_vertices[:, 1] > pv.settled[:, 1].min()
                                                                     - 5.0]]), "front")
        st = pv.status
        verdict = pose_verdict(st)
        ax.set_title(f"{set_name} {i}: {verdict}", fontsize=8)
    if values is not None and pc is not None:
        label, unit, _ = METRICS[metric]
        fig.colorbar(pc, ax=axes, shrink=0.6, label=f"{label} ({unit})" if unit else label)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=DPI)
    plt.close(fig)
    return out
