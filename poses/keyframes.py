"""KMeans keyframe picker: a small, diverse set of real frames for the nearest-neighbour part of the model.

Features per frame are the garment joints' local rotations in the continuous 6D representation, optionally weighted
per joint, standardised. KMeans (k-means++, several inits, fixed seed) groups the frames; each keyframe is the real
frame nearest its cluster's centroid. Coverage (every frame's distance to its nearest keyframe) is reported against K
evenly spaced and K random frames, so the user sees what clustering bought.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import rotations as rot
from .skeleton import JOINT_NAMES, joint_indices


@dataclass
class Frames:
    """Frames of one or more animations, concatenated."""

    rotations: np.ndarray  # (T, 24, 4)
    file_index: np.ndarray  # (T,) which source file
    frame_index: np.ndarray  # (T,) frame within that file
    files: tuple[str, ...]


@dataclass
class Pick:
    frames: np.ndarray  # (K,) indices into Frames
    cluster_size: np.ndarray  # (K,) frames whose nearest keyframe this is
    labels: np.ndarray  # (T,) KMeans cluster of every frame
    features: np.ndarray  # (T, D) standardised features


def rotation_features(rotations: np.ndarray, joints: list[str], weights: dict[str, float] | None = None
                      ) -> np.ndarray:
    """(T, 6 * len(joints)) 6D rotation features, each joint's block scaled by its weight."""
    idx = joint_indices(joints, "knn.joints")
    w = weights or {}
    unknown = set(w) - set(joints)
    if unknown:
        raise ValueError(f"knn.joint_weights: {sorted(unknown)} are not in the feature joints")
    blocks = [rot.to_6d(rotations[:, j]) * float(w.get(JOINT_NAMES[j], 1.0)) for j in idx]
    return np.concatenate(blocks, axis=1)


def standardise(features: np.ndarray) -> np.ndarray:
    """Zero mean; one global scale (per-column unit variance would inflate joints that barely move)."""
    f = features - features.mean(axis=0)
    scale = np.sqrt(np.mean(f * f))
    return f / scale if scale > 0 else f


def pick_keyframes(features: np.ndarray, k: int, seed: int = 0, n_init: int = 10,
                   must_include: list[int] | None = None, min_spacing: int = 0,
                   file_index: np.ndarray | None = None, frame_index: np.ndarray | None = None) -> Pick:
    """Choose k real frames: must_include first, then one per KMeans cluster (nearest to the centroid), skipping
    frames closer than min_spacing (same file) to one already chosen."""
    from sklearn.cluster import KMeans

    t = len(features)
    must = sorted(set(int(m) for m in (must_include or [])))
    if any(m < 0 or m >= t for m in must):
        raise ValueError(f"knn.must_include: frame indices must be in [0, {t})")
    if k <= 0:
        raise ValueError(f"knn.k must be positive, got {k}")
    if k > t:
        raise ValueError(f"knn.k = {k} is more than the {t} frames available")
    if len(must) > k:
        raise ValueError(f"knn.must_include lists {len(must)} frames, more than k = {k}")
    file_index = np.zeros(t, dtype=np.int64) if file_index is None else np.asarray(file_index)
    frame_index = np.arange(t) if frame_index is None else np.asarray(frame_index)
    km = KMeans(n_clusters=k, init="k-means++", n_init=n_init, random_state=seed).fit(features)
    chosen = list(must)
    taken = set(must)

    def spaced(i: int) -> bool:
        return all(file_index[c] != file_index[i] or abs(int(frame_index[c]) - int(frame_index[i])) >= min_spacing
                   for c in chosen)

    # clusters that already hold a must-include frame are represented by it
    covered = {int(km.labels_[m]) for m in must}
    order = np.argsort(-np.bincount(km.labels_, minlength=k))  # big clusters first
    for c in order:
        if len(chosen) >= k:
            break
        if int(c) in covered:
            continue
        members = np.flatnonzero(km.labels_ == c)
        d = np.linalg.norm(features[members] - km.cluster_centers_[c], axis=1)
        for i in members[np.argsort(d, kind="stable")]:
            if int(i) not in taken and spaced(int(i)):
                chosen.append(int(i))
                taken.add(int(i))
                break
    chosen_arr = np.asarray(chosen, dtype=np.int64)
    nearest = nearest_keyframe(features, chosen_arr)[0]
    sizes = np.bincount(nearest, minlength=len(chosen_arr))
    return Pick(chosen_arr, sizes, km.labels_, features)


def nearest_keyframe(features: np.ndarray, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For every frame: index into `keys` of its nearest keyframe and the distance."""
    d = np.linalg.norm(features[:, None, :] - features[keys][None, :, :], axis=2)
    j = d.argmin(axis=1)
    return j, d[np.arange(len(features)), j]


def max_joint_angle(rot_a: np.ndarray, rot_b: np.ndarray, joints: list[str]) -> np.ndarray:
    """Largest geodesic angle (degrees) over the joints between poses a (T, 24, 4) and b (T, 24, 4)."""
    idx = joint_indices(joints, "knn.joints")
    dots = np.abs(np.sum(rot_a[:, idx] * rot_b[:, idx], axis=-1)).clip(0.0, 1.0)
    return np.degrees(2.0 * np.arccos(dots)).max(axis=1)


def coverage(features: np.ndarray, rotations: np.ndarray, keys: np.ndarray, joints: list[str]) -> dict[str, float]:
    """How well keyframes cover all frames: feature distance and max joint angle to the nearest keyframe."""
    j, d = nearest_keyframe(features, keys)
    ang = max_joint_angle(rotations, rotations[keys[j]], joints)
    return {"mean_dist": float(d.mean()), "max_dist": float(d.max()), "mean_angle_deg": float(ang.mean()),
            "max_angle_deg": float(ang.max())}


def baselines(n_frames: int, k: int, seed: int) -> dict[str, np.ndarray]:
    """K evenly spaced frames and K random frames, for comparison."""
    even = np.unique(np.round(np.linspace(0, n_frames - 1, k)).astype(np.int64))
    rand = np.sort(np.random.default_rng(seed).choice(n_frames, size=k, replace=False))
    return {"evenly spaced": even, "random": rand}
