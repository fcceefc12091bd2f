"""A pose set as a BVH animation, one pose per frame (frame i = pose i), for tools that read only BVH. The
skeleton is the mannequin's: SMPL joint names, its T-pose as the rest pose (zero rotations), offsets in cm,
Y-up; each joint has ZXY Euler channels (R = Rz Rx Ry), the root also its position."""

from __future__ import annotations

import numpy as np

from poses.atomic import write_text_atomic

from .skeleton import JOINT_NAMES, PARENTS


def _euler_zxy_deg(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (x, y, z, w) -> (..., 3) intrinsic Z, X, Y angles in degrees."""
    from scipy.spatial.transform import Rotation

    flat = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    return Rotation.from_quat(flat).as_euler("ZXY", degrees=True).reshape(*np.shape(q)[:-1], 3)


def write_bvh(path: str, rotations: np.ndarray, offsets: np.ndarray, fps: float = 30.0,
              end_site_cm: float = 5.0) -> str:
    """rotations (N, J, 4) local, SMPL joint order; offsets (J, 3) cm, each joint from its parent in the T-pose
    (the root: its position). Written atomically."""
    rotations = np.asarray(rotations, dtype=np.float64)
    n, j = rotations.shape[:2]
    if j != len(JOINT_NAMES) or offsets.shape != (j, 3):
        raise ValueError(f"write_bvh: expected {len(JOINT_NAMES)} joints, got rotations {rotations.shape}, "
                         f"offsets {offsets.shape}")
    children: dict[int, list[int]] = {}
    for c, p in enumerate(PARENTS):
        children.setdefault(p, []).append(c)
    lines = ["HIERARCHY"]
    order: list[int] = []

    def emit(k: int, depth: int) -> None:
        pad = "  " * depth
        o = offsets[k]
        lines.append(f"{pad}{'ROOT' if PARENTS[k] < 0 else 'JOINT'} {JOINT_NAMES[k]}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {o[0]:.6f} {o[1]:.6f} {o[2]:.6f}")
        lines.append(f"{pad}  CHANNELS " + ("6 Xposition Yposition Zposition " if PARENTS[k] < 0 else "3 ")
                     + "Zrotation Xrotation Yrotation")
        order.append(k)
        for c in children.get(k, []):
            emit(c, depth + 1)
        if not children.get(k):
            lines.extend([f"{pad}  End Site", pad + "  {", f"{pad}    OFFSET 0.000000 {end_site_cm:.6f} 0.000000",
                          pad + "  }"])
        lines.append(pad + "}")

    emit(children[-1][0], 0)
    euler = _euler_zxy_deg(rotations)  # (N, J, 3)
    root = offsets[children[-1][0]]
    lines += ["MOTION", f"Frames: {n}", f"Frame Time: {1.0 / fps:.7f}"]
    for i in range(n):
        vals = [*root] + [a for k in order for a in euler[i, k]]
        lines.append(" ".join(f"{v:.6f}" for v in vals))
    return write_text_atomic(path, "\n".join(lines) + "\n")
