"""SMPL 24-joint hierarchy: the pose space every pose set and animation is expressed in.

Rotations are local (relative to the parent), zero rotation means SMPL's T-pose, the body is Y-up and faces +Z,
and the character's left side is +X. Using SMPL's convention lets AMASS/SMPL animations drive the mannequin directly.
"""

from __future__ import annotations

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hand", "right_hand",
)  # fmt: skip

PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)

NUM_JOINTS = len(JOINT_NAMES)
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}


def joint_indices(names: list[str] | tuple[str, ...], where: str = "joints") -> list[int]:
    """Indices of `names`; raises ValueError naming the first unknown joint."""
    out = []
    for n in names:
        if n not in JOINT_INDEX:
            raise ValueError(f"{where}: unknown joint {n!r} (known: {', '.join(JOINT_NAMES)})")
        out.append(JOINT_INDEX[n])
    return out


def mirror_name(name: str) -> str:
    """left_x <-> right_x; other names unchanged."""
    if name.startswith("left_"):
        return "right_" + name[5:]
    if name.startswith("right_"):
        return "left_" + name[6:]
    return name
