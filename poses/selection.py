"""Which poses to simulate, beside uniform random poses within the limits:

- `most_different`: a greedy farthest-point pick from a larger random pool, on the 6D rotation features of the
  garment's joints: every new pose is the pool's pose farthest from all picked so far. It shrinks the covering
  radius (no pool pose far from a picked one) and spreads the set (on 800 poses, 40 picked: closest pair 1.7x
  farther apart than a random 40), but in 60 dimensions it favours poses near the limits, so whether it trains a
  better model is for the eval-set error to say (docs/benchmarks/fidelity.md, when run).
- `remix`: Unreal's Training Data Processor idea: poses recombined from the frames of the user's animations, each
  bone group (torso, each arm, legs) taking its rotations from its own random frame, with a seed: new poses that
  stay in the range the user's motion actually uses.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from . import rotations as rot
from .skeleton import JOINT_INDEX, JOINT_NAMES

BONE_GROUPS = {
    "torso": ["pelvis", "spine1", "spine2", "spine3", "neck", "head"],
    "left arm": ["left_collar", "left_shoulder", "left_elbow", "left_wrist", "left_hand"],
    "right arm": ["right_collar", "right_shoulder", "right_elbow", "right_wrist", "right_hand"],
    "legs": ["left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_foot",
             "right_foot"],
}


def most_different(features: np.ndarray, count: int, seed: int) -> np.ndarray:
    """Indices of `count` rows of `features` (n, d) picked greedily, each farthest from those already picked (the
    first one at random with `seed`). Deterministic."""
    n = len(features)
    if count > n:
        raise ValueError(f"cannot pick {count} poses from a pool of {n}")
    first = int(np.random.default_rng(seed).integers(n))
    picked = [first]
    nearest = np.linalg.norm(features - features[first], axis=1)
    for _ in range(count - 1):
        i = int(np.argmax(nearest))
        picked.append(i)
        nearest = np.minimum(nearest, np.linalg.norm(features - features[i], axis=1))
    return np.asarray(picked, dtype=np.int64)


def remix(frames: np.ndarray, count: int, seed: int, groups: dict[str, list[str]] | None = None,
          reject: Callable[[np.ndarray], np.ndarray] | None = None, max_draw_factor: int = 50) -> tuple[np.ndarray, int]:
    """(count, J, 4) poses from animation frames (T, J, 4), each bone group's local rotations from its own random
    frame; `reject` drops self-intersecting bodies. Returns the poses and how many draws were rejected."""
    groups = groups or BONE_GROUPS
    if len(frames) == 0:
        raise ValueError("remix needs at least one animation frame")
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    drawn = rejected = 0
    chunk = max(16, int(count * 1.25))
    joints_of = {g: [JOINT_INDEX[j] for j in names if j in JOINT_INDEX] for g, names in groups.items()}
    while sum(len(x) for x in out) < count:
        if drawn >= max_draw_factor * count:
            raise ValueError(f"only {sum(len(x) for x in out)} of {drawn} remixed poses passed the "
                             f"self-intersection test")
        base = frames[rng.integers(len(frames), size=chunk)].copy()
        for idx in joints_of.values():
            pick = frames[rng.integers(len(frames), size=chunk)]
            base[:, idx] = pick[:, idx]
        base = rot.canonical(base)
        keep = np.ones(chunk, dtype=bool) if reject is None else ~np.asarray(reject(base), dtype=bool)
        drawn += chunk
        rejected += int((~keep).sum())
        out.append(base[keep])
    return np.concatenate(out)[:count], rejected


__all__ = ["BONE_GROUPS", "JOINT_NAMES", "most_different", "remix"]
