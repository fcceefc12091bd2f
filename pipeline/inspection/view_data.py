"""What the viewer and the contact sheet show of one pose, read lazily from the cache (one pose at a time).

Meshes: the settled garment, the garment skinned without deltas (LBS of the rest drape), the model's prediction, the
body (the posed capsules, meshed). Per-vertex colour metrics, with their units and default colour ranges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.proxies import capsule_sdf
from sim.quality import unique_edges
from sim.skinning import SkinWeights, lbs

from pipeline.caches.hdf5 import CacheReader, character_of

# metric -> (label, unit, default colour range max)
METRICS = {
    "none": ("none", "", 1.0),
    "delta": ("|rest-space delta|", "cm", 10.0),
    "error": ("prediction error", "mm", 20.0),
    "penetration": ("penetration", "cm", 0.5),
    "strain": ("edge strain", "", 0.2),
}
STATUS_METRICS = ("max_penetration_cm", "max_strain", "residual_cm", "frames", "mean_strain")


@dataclass
class PoseView:
    index: int
    settled: np.ndarray  # (V, 3) cm
    skinned: np.ndarray  # (V, 3) LBS of the rest drape, no delta
    predicted: np.ndarray | None  # (V, 3) model prediction
    body_vertices: np.ndarray
    body_faces: np.ndarray
    status: dict


class CacheView:
    """Lazy per-pose access to a cache (and optionally a model) for display."""

    def __init__(self, cache_path: str, model_path: str | None = None):
        self.cache = CacheReader(cache_path)
        self.static = self.cache.static()
        self.character = character_of(self.static)
        self.skin = SkinWeights(self.static.skin_indices, self.static.skin_weights)
        self.edges = unique_edges(self.static.faces)
        self.used = np.asarray(self.static.proxy_used, dtype=bool)
        self.model = None
        if model_path:
            from pipeline.training.model import load_model

            self.model = load_model(model_path)
            if self.model.skinning.rest_vertices.shape != self.static.rest_vertices.shape:
                from pipeline.training.model import ModelError

                raise ModelError(f"{model_path}: the model is for a garment of {len(self.model.skinning.rest_vertices)}"
                                 f" vertices, the cache has {len(self.static.rest_vertices)}")
        self._status = {name: self.cache.status(name) for name in self.cache.set_names}
        self._rotations = {name: self.cache.rotations(name) for name in self.cache.set_names}
        self._error_cache: dict[str, np.ndarray] = {}

    def close(self) -> None:
        self.cache.file.close()

    @property
    def sets(self) -> list[str]:
        """The random set first, then the others."""
        return sorted(self.cache.set_names, key=lambda n: (n != "random", n))

    def count(self, set_name: str) -> int:
        return len(self._rotations[set_name])

    def status(self, set_name: str, i: int) -> dict:
        st = self._status[set_name]
        return {k: (v[i].item() if hasattr(v[i], "item") else v[i]) for k, v in st.items()}

    def status_column(self, set_name: str, key: str) -> np.ndarray:
        return np.asarray(self._status[set_name][key])

    def pose(self, set_name: str, i: int, with_body: bool = True) -> PoseView:
        q = self._rotations[set_name][i:i + 1]
        settled = self.cache.vertices(set_name, i).astype(np.float64)
        m = self.character.skinning_matrices(q)
        skinned = lbs(self.static.rest_vertices, self.skin, m)[0]
        predicted = self.model.predict(q)[0] if self.model is not None else None
        if with_body:
            bv, bf = self.character.body_mesh(q[0], sections=12)
        else:
            bv, bf = np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
        return PoseView(i, settled, skinned, predicted, bv, bf, self.status(set_name, i))

    def metric(self, set_name: str, view: PoseView, name: str) -> np.ndarray | None:
        """Per-vertex values of a colour metric (units in METRICS), or None."""
        if name == "none":
            return None
        if name == "delta":
            return np.linalg.norm(self.cache.deltas(set_name, view.index), axis=1)
        if name == "error":
            if view.predicted is None:
                return None
            return 10.0 * np.linalg.norm(view.predicted - view.settled, axis=1)
        if name == "penetration":
            pa, pb, r = self.character.posed_proxies(self._rotations[set_name][view.index])
            sdf = capsule_sdf(view.settled, pa[0][self.used], pb[0][self.used], r[self.used]).min(axis=1)
            return np.maximum(-sdf, 0.0)
        if name == "strain":
            rest = self.static.authored_vertices
            e = self.edges
            s = np.abs(np.linalg.norm(view.settled[e[:, 0]] - view.settled[e[:, 1]], axis=1)
                       / np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1) - 1.0)
            acc = np.zeros(len(rest))
            cnt = np.zeros(len(rest))
            for k in (0, 1):
                np.add.at(acc, e[:, k], s)
                np.add.at(cnt, e[:, k], 1.0)
            return acc / np.maximum(cnt, 1.0)
        raise ValueError(f"unknown colour metric {name!r} (use {', '.join(METRICS)})")

    def prediction_errors(self, set_name: str, chunk: int = 64) -> np.ndarray:
        """Mean prediction error (mm) of every pose of a set; computed once, on demand."""
        if self.model is None:
            raise ValueError("no model loaded")
        if set_name not in self._error_cache:
            n = self.count(set_name)
            out = np.zeros(n)
            for i0 in range(0, n, chunk):
                i1 = min(n, i0 + chunk)
                pred = self.model.predict(self._rotations[set_name][i0:i1])
                out[i0:i1] = 10.0 * np.linalg.norm(pred - self.cache.vertices(set_name, slice(i0, i1)), axis=2).mean(1)
            self._error_cache[set_name] = out
        return self._error_cache[set_name]


def colorize(values: np.ndarray, vmax: float, cmap: str = "viridis") -> np.ndarray:
    """(V, 4) uint8 colours of values on [0, vmax]."""
    import matplotlib

    rgba = matplotlib.colormaps[cmap](np.clip(np.asarray(values) / max(vmax, 1e-12), 0.0, 1.0))
    return (255 * rgba).astype(np.uint8)


def legend_html(metric: str, vmax: float, cmap: str = "viridis", steps: int = 9) -> str:
    """A colour bar with its range and unit, as HTML for the viewer's panel."""
    import matplotlib

    label, unit, _ = METRICS[metric]
    if metric == "none":
        return "<div style='font-size:0.8em'>colour: none</div>"
    cols = [matplotlib.colors.to_hex(matplotlib.colormaps[cmap](t)) for t in np.linspace(0, 1, steps)]
    u = f" {unit}" if unit else ""
    return (f"<div style='font-size:0.8em'>{label}{' (' + unit + ')' if unit else ''}"
            f"<div style='height:12px;background:linear-gradient(to right,{','.join(cols)})'></div>"
            f"<div style='display:flex;justify-content:space-between'><span>0{u}</span>"
            f"<span>{vmax:g}{u}</span></div></div>")


def pose_verdict(status: dict) -> str:
    """'ok', 'not simulated' (a pose a .partial cache has not reached yet) or the failure reason."""
    if not status.get("done", True):
        return "not simulated"
    return "ok" if status.get("ok") else (status.get("reason") or "failed")

