"""Random poses within joint limits, with rejection of self-intersecting bodies.

Only the configured joints are posed; the others keep the base pose (the character's bind pose), so a T-shirt set
does not move the legs and a pants set does not move the arms.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import rotations as rot
from .limits import JointLimit, default_limits, limit_rotation
from .poseset import PoseSet
from .skeleton import JOINT_NAMES, joint_indices

DISTRIBUTIONS = ("uniform", "gaussian")


@dataclass(frozen=True)
class SampleReport:
    requested: int
    drawn: int
    rejected: int


def _normalised_coords(rng: np.random.Generator, n: int, distribution: str, sigma: float):
    """(u, v) in the unit disk and t in [-1, 1]."""
    if distribution == "uniform":
        r = np.sqrt(rng.random(n))
        phi = rng.random(n) * 2.0 * np.pi
        t = rng.random(n) * 2.0 - 1.0
        return r * np.cos(phi), r * np.sin(phi), t
    # truncated Gaussian around the neutral pose: redraw what falls outside
    u = rng.normal(0.0, sigma, n)
    v = rng.normal(0.0, sigma, n)
    t = rng.normal(0.0, sigma, n)
    for _ in range(100):
        out = (u * u + v * v > 1.0) | (np.abs(t) > 1.0)
        if not out.any():
            break
        k = int(out.sum())
        u[out], v[out], t[out] = rng.normal(0.0, sigma, k), rng.normal(0.0, sigma, k), rng.normal(0.0, sigma, k)
    out = (u * u + v * v > 1.0) | (np.abs(t) > 1.0)
    u[out], v[out], t[out] = 0.0, 0.0, 0.0
    return u, v, t


def sample_poses(count: int, seed: int, joints: list[str] | tuple[str, ...], base_rotations: np.ndarray,
                 distribution: str = "uniform", sigma: float = 0.4,
                 limits: dict[str, JointLimit] | None = None,
                 reject: Callable[[np.ndarray], np.ndarray] | None = None,
                 max_draw_factor: int = 50) -> tuple[PoseSet, SampleReport]:
    """Draw `count` poses; `reject(rotations (B, J, 4)) -> bool (B,)` drops unusable ones (e.g. body self-contact).

    Deterministic: the same arguments give the same poses.
    """
    if count <= 0:
        raise ValueError(f"poses.count must be positive, got {count}")
    if distribution not in DISTRIBUTIONS:
        raise ValueError(f"poses.distribution must be one of {DISTRIBUTIONS}, got {distribution!r}")
    if not 0.0 < sigma <= 2.0:
        raise ValueError(f"poses.sigma must be in (0, 2], got {sigma}")
    idx = joint_indices(joints, "poses.joints")
    limits = default_limits() if limits is None else limits
    rng = np.random.default_rng(seed)
    accepted: list[np.ndarray] = []
    masks: list[np.ndarray] = []
    n_acc = drawn = 0
    chunk = max(16, int(count * 1.25))
    while n_acc < count:
        if drawn >= max_draw_factor * count:
            raise ValueError(f"only {n_acc} of {drawn} drawn poses passed the self-intersection test; "
                             f"narrow the joint limits or list fewer joints")
        q = np.broadcast_to(np.asarray(base_rotations, dtype=np.float64), (chunk, len(JOINT_NAMES), 4)).copy()
        for j in idx:
            u, v, t = _normalised_coords(rng, chunk, distribution, sigma)
            q[:, j] = limit_rotation(limits[JOINT_NAMES[j]], u, v, t)
        q = rot.canonical(q)
        keep = np.ones(chunk, dtype=bool) if reject is None else ~np.asarray(reject(q), dtype=bool)
        drawn += chunk
        masks.append(keep)
        accepted.append(q[keep])
        n_acc += int(keep.sum())
    all_q = np.concatenate(accepted)[:count]
    # draws after the one that completed the set are not counted
    used = int(np.flatnonzero(np.concatenate(masks))[count - 1]) + 1
    report = SampleReport(count, used, used - count)
    ps = PoseSet(all_q, JOINT_NAMES, seed, "random",
                 {"distribution": distribution, "sigma": sigma, "joints": list(joints),
                  "drawn": report.drawn, "rejected": report.rejected})
    return ps, report
