"""Where a garment sits on the character in the bind pose: which body parts it cuts and how deep, and the smallest
translation (or, failing that, the uniform scale) that clears the body. Placing a user garment should not be trial
and error: the fit check reports this and `garment.offset = "auto"` applies the translation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from poses.skeleton import JOINT_INDEX

from .character import Character
from .proxies import capsule_sdf

CLEAR_CM = 0.3  # what "clears the body" means: every vertex at least this far outside the capsules


@dataclass
class Fit:
    median_gap_cm: float  # median distance of the garment's vertices from the body (negative: inside)
    inside_fraction: float  # share of vertices inside a capsule
    max_depth_cm: float  # the deepest vertex inside (0 when none is)
    cuts: list[tuple[str, int, float]]  # (capsule, vertices inside it, deepest cm), worst first

    def describe(self, top: int = 3) -> str:
        parts = ", ".join(f"{name} ({n} vertices, up to {d:.1f} cm deep)" for name, n, d in self.cuts[:top])
        more = f" and {len(self.cuts) - top} more" if len(self.cuts) > top else ""
        return parts + more


def garment_fit(character: Character, vertices: np.ndarray) -> Fit:
    pa, pb, r = character.posed_proxies(character.bind_rotations)
    d = capsule_sdf(np.asarray(vertices, dtype=np.float64), pa[0], pb[0], r)  # (V, C)
    nearest = d.min(axis=1)
    cuts = []
    for c in range(d.shape[1]):
        inside = d[:, c] < 0.0
        if inside.any():
            cuts.append((character.proxies[c].name, int(inside.sum()), float(-d[inside, c].min())))
    cuts.sort(key=lambda x: (-x[2], -x[1]))
    return Fit(float(np.median(nearest)), float(np.mean(nearest < 0.0)), float(max(0.0, -nearest.min())), cuts)


def _penetration_cost(character: Character, vertices: np.ndarray, margin: float) -> float:
    short = np.maximum(margin - character.proxy_sdf(vertices), 0.0)
    return float(np.mean(short ** 2) + short.max() ** 2)  # the mean moves the bulk, the max the last vertex


def _on_body(fit: Fit) -> bool:
    return fit.median_gap_cm <= 15.0


def clearing_offset(character: Character, vertices: np.ndarray, margin: float = CLEAR_CM,
                    sample: int = 1500) -> tuple[np.ndarray, Fit]:
    """The smallest translation (cm) after which no vertex is within `margin` of the body, found by minimising
    the squared penetration plus a small pull towards no move (Powell on a fixed sample of the vertices, from no
    move and, for a garment placed far away, from its centre on the torso); with the fit it gives (all vertices)."""
    from scipy.optimize import minimize

    v = np.asarray(vertices, dtype=np.float64)
    fit0 = garment_fit(character, v)
    if fit0.max_depth_cm == 0.0 and _on_body(fit0):
        return np.zeros(3), fit0
    pick = np.random.default_rng(0).permutation(len(v))[:sample]
    vs = v[pick]
    starts = [np.zeros(3)]
    if not _on_body(fit0):
        spine = [JOINT_INDEX[j] for j in ("spine1", "spine2", "spine3")]
        joints = character.fk(character.bind_rotations).position.reshape(-1, len(character.joint_names), 3)[0]
        starts.append(joints[spine].mean(axis=0) - 0.5 * (v.min(axis=0) + v.max(axis=0)))
    best = None
    for t0 in starts:
        res = minimize(lambda t: _penetration_cost(character, vs + t, margin) + 1e-4 * float(t @ t), t0,
                       method="Powell", options={"xtol": 1e-2, "ftol": 1e-9, "maxfev": 600})
        fit = garment_fit(character, v + res.x)
        key = (not _on_body(fit), fit.max_depth_cm, float(np.linalg.norm(res.x)))
        if best is None or key < best[0]:
            best = (key, np.asarray(res.x), fit)
    return best[1], best[2]


def clearing_scale(character: Character, vertices: np.ndarray, max_scale: float = 1.3,
                   step: float = 0.02) -> tuple[float, Fit] | None:
    """The smallest uniform scale about the garment's bounding-box centre (in `step`s up to `max_scale`) that clears
    the body after the best translation, for a garment too small to clear by moving it; None if none does (the
    search goes up step by step: a much bigger garment can cut the arms again as its sleeves move outwards)."""
    v = np.asarray(vertices, dtype=np.float64)
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    for s in np.arange(1.0 + step, max_scale + 1e-9, step):
        fit = clearing_offset(character, centre + (v - centre) * s)[1]
        if fit.max_depth_cm == 0.0:
            return round(float(s), 2), fit
    return None
