"""A procedural reach-and-twist motion in the AMASS/SMPL layout: a second animation, unlike the walk, for an
evaluation set the model never saw in any form (not as random poses, not as keyframes).

The arms reach out, up and across (shoulder elevation from 55 degrees below to 60 above the horizontal, swung
forward up to 80 degrees, elbows 10-100 degrees), each on its own slow rhythm; the torso twists +-30 degrees and
bends sideways +-12 and forwards up to 15, spread over the three spine joints; the shoulders shrug; the legs shift
the weight. The rhythms are incommensurate so the clip does not repeat."""

from __future__ import annotations

import numpy as np

from . import rotations as rot
from .skeleton import JOINT_INDEX, NUM_JOINTS


def _rv(x=0.0, y=0.0, z=0.0) -> np.ndarray:
    return np.radians(np.stack(np.broadcast_arrays(x, y, z), axis=-1))


def reach_twist(seconds: float = 20.0, fps: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations (T, 24, 4) in the mannequin's Y-up convention and root translation (T, 3) in metres."""
    t = np.arange(int(round(seconds * fps))) / fps
    q = rot.identity((len(t), NUM_JOINTS))

    def put(name: str, rv_deg: np.ndarray) -> None:
        q[:, JOINT_INDEX[name]] = rot.from_rotvec(rv_deg)

    for side, sign, p_up, p_fwd, p_el, phase in (("left", 1.0, 4.3, 6.1, 3.1, 0.0),
                                                 ("right", -1.0, 5.2, 4.7, 3.7, 1.9)):
        up = 2.5 + 57.5 * np.sin(2 * np.pi * t / p_up + phase)  # -55 (down) .. +60 (above the shoulder)
        fwd = 40.0 + 40.0 * np.sin(2 * np.pi * t / p_fwd + 0.7 * phase)  # 0 .. 80, forward
        elbow = 55.0 + 45.0 * np.sin(2 * np.pi * t / p_el + 2.0 * phase)
        elevate = rot.from_rotvec(_rv(0.0, 0.0, sign * up))
        swing = rot.from_rotvec(_rv(0.0, -sign * fwd, 0.0))
        q[:, JOINT_INDEX[f"{side}_shoulder"]] = rot.multiply(swing, elevate)
        put(f"{side}_elbow", _rv(0.0, -sign * elbow, 0.0))
        put(f"{side}_collar", _rv(0.0, 0.0, sign * 8.0 * np.clip(np.sin(2 * np.pi * t / p_up + phase), 0, 1)))
        put(f"{side}_wrist", _rv(20.0 * np.sin(2 * np.pi * t / 2.3 + phase), 0.0, 0.0))
    twist = 30.0 * np.sin(2 * np.pi * t / 6.7)
    bend = 12.0 * np.sin(2 * np.pi * t / 7.9 + 0.4)
    lean = 7.5 - 7.5 * np.cos(2 * np.pi * t / 9.3)
    for name, share in (("spine1", 0.3), ("spine2", 0.35), ("spine3", 0.35)):
        put(name, _rv(share * lean, share * twist, share * bend))
    put("neck", _rv(-0.3 * lean, -0.3 * twist, -0.3 * bend))
    shift = np.sin(2 * np.pi * t / 5.3)
    put("pelvis", _rv(0.0, 0.0, 4.0 * shift))
    for side, sign in (("left", 1.0), ("right", -1.0)):
        put(f"{side}_hip", _rv(-6.0 - 4.0 * sign * shift, 0.0, sign * 3.0))  # feet a little apart
        put(f"{side}_knee", _rv(10.0 + 6.0 * sign * shift))
    trans = np.stack([0.05 * shift, np.zeros_like(t), 0.92 + 0.01 * np.cos(2 * np.pi * t / 5.3)], axis=1)  # Z-up
    return rot.canonical(q), trans


def write_reach(path: str, seconds: float = 20.0, fps: float = 30.0) -> int:
    from .animation import save_amass

    q, trans = reach_twist(seconds, fps)
    save_amass(path, q, fps, trans)
    return len(q)
