"""A procedural walk, written in the AMASS/SMPL layout, so `make knn-poses ANIM=walk.npz` works out of the box.

Gait curves follow the textbook sagittal-plane ranges (Winter, Biomechanics and Motor Control of Human Movement):
hip flexion +30 / extension -10 degrees, knee flexion about 15 degrees at loading and 60 in swing, ankle +-15,
arm swing +-10..30 degrees opposite to the legs, elbows 15-35 degrees, pelvis rotation +-5, obliquity +-4, tilt +-2,
with the spine counter-rotating. The stride period and arm swing drift slowly over the clip so that it is not one
cycle repeated.
"""

from __future__ import annotations

import numpy as np

from . import rotations as rot
from .skeleton import JOINT_INDEX, NUM_JOINTS


def _bump(phase: np.ndarray, centre: float, width: float) -> np.ndarray:
    """Periodic Gaussian bump over the gait cycle (phase in cycles)."""
    d = (phase - centre + 0.5) % 1.0 - 0.5
    return np.exp(-0.5 * (d / width) ** 2)


def _deg_rotvec(x=0.0, y=0.0, z=0.0) -> np.ndarray:
    return np.radians(np.stack(np.broadcast_arrays(x, y, z), axis=-1))


def walk_cycle(seconds: float = 20.0, fps: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations (T, 24, 4) in the mannequin's Y-up convention and root translation (T, 3) in metres."""
    t = np.arange(int(round(seconds * fps))) / fps
    period = 1.1 + 0.12 * np.sin(2 * np.pi * t / 9.0)  # 0.98 .. 1.22 s per stride
    phase = np.cumsum(1.0 / (period * fps))  # cycles, left heel strike at integer values
    arm_amp = 20.0 + 8.0 * np.sin(2 * np.pi * t / 13.0 + 1.0)
    stride = 1.0 + 0.15 * np.sin(2 * np.pi * t / 9.0)
    q = rot.identity((len(t), NUM_JOINTS))

    def put(name: str, rv_deg: np.ndarray) -> None:
        q[:, JOINT_INDEX[name]] = rot.from_rotvec(rv_deg)

    for side, offset, sign in (("left", 0.0, 1.0), ("right", 0.5, -1.0)):
        ph = (phase + offset) % 1.0
        c = np.cos(2 * np.pi * ph)
        hip_flex = stride * (10.0 + 20.0 * c)  # +30 at heel strike, -10 at push-off
        put(f"{side}_hip", _deg_rotvec(-hip_flex, 0.0, sign * (2.0 + 2.0 * np.sin(2 * np.pi * ph))))
        knee = 5.0 + 12.0 * _bump(ph, 0.12, 0.06) + 55.0 * stride * _bump(ph, 0.72, 0.1)
        put(f"{side}_knee", _deg_rotvec(knee))
        ankle = 12.0 * np.sin(2 * np.pi * (ph - 0.1)) - 15.0 * _bump(ph, 0.6, 0.05)
        put(f"{side}_ankle", _deg_rotvec(ankle))
        # the arm swings against the leg of its side: forward when that leg goes back
        swing = arm_amp * np.cos(2 * np.pi * (ph + 0.5))
        down = rot.from_rotvec(_deg_rotvec(0.0, 0.0, -sign * 78.0))
        fwd = rot.from_rotvec(_deg_rotvec(-swing, 0.0, 0.0))
        q[:, JOINT_INDEX[f"{side}_shoulder"]] = rot.multiply(fwd, down)
        elbow = 20.0 + 0.5 * swing + 3.0 * np.sin(4 * np.pi * ph)
        put(f"{side}_elbow", _deg_rotvec(0.0, -sign * elbow, 0.0))
        put(f"{side}_collar", _deg_rotvec(0.0, sign * 0.1 * swing, 0.0))
    g = 2 * np.pi * phase
    put("pelvis", _deg_rotvec(3.0 + 2.0 * np.cos(2 * g), 5.0 * np.sin(g), 4.0 * np.sin(g + np.pi / 2)))
    for name, share in (("spine1", 0.3), ("spine2", 0.35), ("spine3", 0.35)):
        put(name, _deg_rotvec(1.5 - 1.0 * np.cos(2 * g), -6.0 * share * np.sin(g), -3.0 * share * np.sin(g + 1.6)))
    put("neck", _deg_rotvec(-3.0 + 1.5 * np.cos(2 * g), 1.0 * np.sin(g), 0.0))
    put("head", _deg_rotvec(2.0, 0.5 * np.sin(g), 0.0))
    speed = 1.35 / period  # m/s
    trans = np.stack([np.zeros_like(t), np.cumsum(speed) / fps, 0.93 + 0.02 * np.cos(2 * g)], axis=1)  # Z-up
    return rot.canonical(q), trans


def write_walk(path: str, seconds: float = 20.0, fps: float = 30.0) -> int:
    from .animation import save_amass

    q, trans = walk_cycle(seconds, fps)
    save_amass(path, q, fps, trans)
    return len(q)
