"""The benchmark pose set of `clothgen bench`: what a dataset meets (random poses, walk keyframes) and what stresses
the solver (poses at the joint limits), from a fixed seed, so every stage and machine settles the same poses."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from . import rotations as rot
from .keyframes import pick_keyframes, rotation_features, standardise
from .limits import default_limits, limit_rotation
from .sampler import sample_poses
from .skeleton import JOINT_INDEX
from .walk import walk_cycle


def benchmark_poses(joints: list[str], bind_rotations: np.ndarray, reject: Callable[[np.ndarray], np.ndarray],
                    n_random: int = 12, n_keys: int = 10, n_limits: int = 10,
                    seed: int = 100) -> tuple[np.ndarray, list[str]]:
    """(poses (n, J, 4), a label per pose): random poses, KMeans keyframes of the procedural walk, and poses on the
    boundary of the joint limits. `reject(q)` -> bool per pose: the body's self-intersection test."""
    joints = list(joints)
    rand, _ = sample_poses(n_random, seed, joints, bind_rotations, reject=reject)
    walk, _ = walk_cycle(20.0, 30.0)
    walk[:, 0] = rot.identity((len(walk),))  # upright: the heading is removed when animations are loaded
    keys = np.zeros((0, *walk.shape[1:]))
    if n_keys > 0:
        keys = walk[pick_keyframes(standardise(rotation_features(walk, joints)), n_keys, seed=seed).frames]
    limits = default_limits()
    rng = np.random.default_rng(seed + 1)
    lim = []
    while len(lim) < n_limits:
        q = np.array(bind_rotations, copy=True)
        for j in joints:
            phi = rng.random() * 2 * np.pi
            t = rng.choice([-1.0, 1.0])
            q[JOINT_INDEX[j]] = limit_rotation(limits[j], np.array([np.cos(phi)]), np.array([np.sin(phi)]),
                                               np.array([t]))[0]
        if not reject(q[None])[0]:
            lim.append(rot.canonical(q))
    q = np.concatenate([rand.rotations, keys, np.array(lim).reshape(-1, *bind_rotations.shape)])
    labels = ["random"] * n_random + ["keyframe"] * n_keys + ["limits"] * n_limits
    return q, labels
