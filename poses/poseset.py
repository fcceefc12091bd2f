"""Pose-set files (.npz): local joint rotations of N poses with their provenance.

Keys: joint_names (J,) str, rotations (N, J, 4) float64 quaternions (x, y, z, w), seed () int64 (-1 when none),
source () str, meta_json () str (JSON dict); optional per-pose arrays frame_index (N,) int64,
source_file_index (N,) int64, cluster_size (N,) int64, and source_files (S,) str.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from .atomic import save_npz_atomic

from .skeleton import JOINT_NAMES

OPTIONAL_PER_POSE = ("frame_index", "source_file_index", "cluster_size")
KNOWN_KEYS = {"joint_names", "rotations", "seed", "source", "meta_json", "source_files", *OPTIONAL_PER_POSE}


class PoseSetError(ValueError):
    """Bad pose-set file; the message names the file and the problem."""


@dataclass
class PoseSet:
    rotations: np.ndarray  # (N, J, 4)
    joint_names: tuple[str, ...] = JOINT_NAMES
    seed: int | None = None
    source: str = "random"
    meta: dict = field(default_factory=dict)
    per_pose: dict[str, np.ndarray] = field(default_factory=dict)
    source_files: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.rotations)

    def save(self, path: str) -> None:
        """Atomic write: a crash leaves either the old file or the new one, never half of one."""
        arrays = {
            "joint_names": np.asarray(self.joint_names, dtype=str),
            "rotations": np.asarray(self.rotations, dtype=np.float64),
            "seed": np.int64(-1 if self.seed is None else self.seed),
            "source": np.asarray(self.source),
            "meta_json": np.asarray(json.dumps(self.meta, sort_keys=True)),
            "source_files": np.asarray(self.source_files, dtype=str),
        }
        for k, v in self.per_pose.items():
            arrays[k] = np.asarray(v)
        save_npz_atomic(path, arrays)


def load_pose_set(path: str) -> PoseSet:
    """Read and validate a pose-set file written by `PoseSet.save`."""
    if not os.path.isfile(path):
        raise PoseSetError(f"{path}: pose-set file not found")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise PoseSetError(f"{path}: not a readable .npz file ({exc})") from exc
    with data:
        keys = set(data.files)
        for k in ("joint_names", "rotations"):
            if k not in keys:
                raise PoseSetError(f"{path}: missing key {k!r} (a pose set needs joint_names and rotations)")
        unknown = keys - KNOWN_KEYS
        if unknown:
            raise PoseSetError(f"{path}: unknown keys {sorted(unknown)}")
        names = tuple(str(n) for n in data["joint_names"])
        rots = np.asarray(data["rotations"], dtype=np.float64)
        if rots.ndim != 3 or rots.shape[1:] != (len(names), 4):
            raise PoseSetError(f"{path}: rotations must have shape (N, {len(names)}, 4), got {rots.shape}")
        if len(rots) == 0:
            raise PoseSetError(f"{path}: the pose set is empty")
        if not np.all(np.isfinite(rots)):
            raise PoseSetError(f"{path}: rotations contain NaN or infinite values")
        norms = np.linalg.norm(rots, axis=-1)
        if np.any(np.abs(norms - 1.0) > 1e-3):
            raise PoseSetError(f"{path}: rotations are not unit quaternions (norms {norms.min():.3g}..{norms.max():.3g})")
        if names != JOINT_NAMES:
            unknown_j = [n for n in names if n not in JOINT_NAMES]
            if unknown_j:
                raise PoseSetError(f"{path}: unknown joints {unknown_j}")
            full = np.zeros((len(rots), len(JOINT_NAMES), 4))
            full[..., 3] = 1.0
            for i, n in enumerate(names):
                full[:, JOINT_NAMES.index(n)] = rots[:, i]
            rots = full
            names = JOINT_NAMES
        seed = int(data["seed"]) if "seed" in keys else -1
        per_pose = {}
        for k in OPTIONAL_PER_POSE:
            if k in keys:
                arr = np.asarray(data[k])
                if arr.shape != (len(rots),):
                    raise PoseSetError(f"{path}: {k} must have shape ({len(rots)},), got {arr.shape}")
                per_pose[k] = arr
        meta = json.loads(str(data["meta_json"])) if "meta_json" in keys else {}
        return PoseSet(
            rotations=rots / norms[..., None] if names == JOINT_NAMES else rots,
            joint_names=names,
            seed=None if seed < 0 else seed,
            source=str(data["source"]) if "source" in keys else "file",
            meta=meta,
            per_pose=per_pose,
            source_files=tuple(str(s) for s in data["source_files"]) if "source_files" in keys else (),
        )
