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
    centred: bool = True  # the garment's bounding-box centre lies inside the body's bounding box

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
    v = np.asarray(vertices, dtype=np.float64)
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    ends = np.concatenate([pa[0], pb[0]])
    rad = np.concatenate([r, r])[:, None]
    centred = bool(np.all(centre >= (ends - rad).min(axis=0)) and np.all(centre <= (ends + rad).max(axis=0)))
    return Fit(float(np.median(nearest)), float(np.mean(nearest < 0.0)), float(max(0.0, -nearest.min())), cuts,
               centred)


def _penetration_cost(character: Character, vertices: np.ndarray, margin: float) -> float:
    return float(_costs(character, vertices, np.zeros((1, 3)), margin)[0])


def on_body(fit: Fit) -> bool:
    """Near the body and around it: a garment moved clear of the body by sitting beside it (26 cm in front of a
    small figure, or above its head) once passed, and the rest drape then dropped it."""
    return fit.median_gap_cm <= 15.0 and fit.centred


SEARCH_HALF_CM = (8.0, 20.0, 8.0)  # how far the grid search reaches from where the garment was put (x, y, z)
GRID_CM = 2.0  # its spacing
POLISHED = 2  # the best grid points polished by a local search (as is where the garment was put)


@dataclass
class Placement:
    offset: np.ndarray  # (3,) cm
    fit: Fit  # with the offset applied (all vertices)
    tried: int  # translations evaluated

    @property
    def clear(self) -> bool:
        return self.fit.max_depth_cm == 0.0 and on_body(self.fit)

    def searched(self) -> str:
        x, y, z = SEARCH_HALF_CM
        return f"{self.tried} translations within +-{x:g} / {y:g} / {z:g} cm (x / y / z)"


def _costs(character: Character, vs: np.ndarray, offsets: np.ndarray, margin: float, chunk: int = 64) -> np.ndarray:
    """_penetration_cost of the sample at each of `offsets` (K, 3), many at a time."""
    out = np.empty(len(offsets))
    for k0 in range(0, len(offsets), chunk):
        t = offsets[k0:k0 + chunk]
        d = character.proxy_sdf((vs[None] + t[:, None]).reshape(-1, 3)).reshape(len(t), len(vs))
        short = np.maximum(margin - d, 0.0)
        # the mean moves the bulk, the max the last vertex
        out[k0:k0 + chunk] = np.mean(short ** 2, axis=1) + short.max(axis=1) ** 2
    return out


def search_offset(character: Character, vertices: np.ndarray, margin: float = CLEAR_CM, sample: int = 400,
                  grid_cm: float = GRID_CM) -> Placement:
    """The smallest translation (cm) after which no vertex is within `margin` of the body, or failing that the one
    that leaves the least inside: a grid over SEARCH_HALF_CM around where the garment is (and, for a garment far
    away, around the torso), then Powell from its best points. A local search alone stalled near no move: a tube
    top at its authored height cuts the chest, and the move that clears it (15 cm down, to the waist) is past a
    ridge of deeper cuts."""
    from scipy.optimize import minimize

    v = np.asarray(vertices, dtype=np.float64)
    fit0 = garment_fit(character, v)
    if fit0.max_depth_cm == 0.0 and on_body(fit0):
        return Placement(np.zeros(3), fit0, 1)
    vs = v[np.random.default_rng(0).permutation(len(v))[:sample]]
    centres = [np.zeros(3)]
    if not on_body(fit0):
        spine = [JOINT_INDEX[j] for j in ("spine1", "spine2", "spine3")]
        joints = character.fk(character.bind_rotations).position.reshape(-1, len(character.joint_names), 3)[0]
        centres.append(joints[spine].mean(axis=0) - 0.5 * (v.min(axis=0) + v.max(axis=0)))
    axes = [np.arange(-h, h + 1e-9, grid_cm) for h in SEARCH_HALF_CM]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    candidates = np.concatenate([c + grid for c in centres])
    cost = _costs(character, vs, candidates, margin) + 1e-4 * np.sum(candidates ** 2, axis=1)
    tried = len(candidates)
    best = None
    for t0 in [*centres, *candidates[np.argsort(cost)[:POLISHED]]]:
        res = minimize(lambda t: _penetration_cost(character, vs + t, margin) + 1e-4 * float(t @ t), t0,
                       method="Powell", options={"xtol": 1e-2, "ftol": 1e-9, "maxfev": 200})
        tried += int(res.nfev)
        fit = garment_fit(character, v + res.x)
        key = (not on_body(fit), fit.max_depth_cm > 0.0, fit.inside_fraction, fit.max_depth_cm,
               float(np.linalg.norm(res.x)))
        if best is None or key < best[0]:
            best = (key, np.asarray(res.x), fit)
    return Placement(best[1], best[2], tried)


def clearing_scale(character: Character, vertices: np.ndarray, max_scale: float = 1.3,
                   step: float = 0.02) -> tuple[float, Placement] | None:
    """The smallest uniform scale about the garment's bounding-box centre (in `step`s up to `max_scale`) that clears
    the body after the best translation, for a garment too small to clear by moving it; None if none does (the
    search goes up step by step: a much bigger garment can cut the arms again as its sleeves move outwards)."""
    v = np.asarray(vertices, dtype=np.float64)
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    for s in np.arange(1.0 + step, max_scale + 1e-9, step):
        found = search_offset(character, centre + (v - centre) * s, grid_cm=2 * GRID_CM)
        if found.clear:
            return round(float(s), 2), found
    return None
