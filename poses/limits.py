"""Anatomical joint limits in SMPL's local frames (zero = T-pose).

A ball joint's rotation is R = neutral * swing * twist: `twist` turns about the bone axis, `swing` about an axis
perpendicular to it; the swing vector's components on two axes (e1, e2) must lie inside a four-quadrant ellipse with
half-angles (lo, hi) per axis. A hinge is R = neutral * rotation(axis, angle), angle in [lo, hi].
Limits are written for the left side and the midline; right-side joints are mirrored.
Angles are given in degrees here and stored in radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import rotations as rot
from .skeleton import JOINT_NAMES, mirror_name


@dataclass(frozen=True)
class JointLimit:
    kind: str  # "ball" or "hinge"
    neutral: np.ndarray  # rotation vector (rad): centre of the range
    twist_axis: np.ndarray  # unit pseudo-vector, the bone axis (ball) or the hinge axis
    e1: np.ndarray  # ball: first swing axis
    e2: np.ndarray  # ball: second swing axis
    e1_range: tuple[float, float]  # (lo, hi) rad, lo <= 0 <= hi
    e2_range: tuple[float, float]
    twist_range: tuple[float, float]  # ball: twist (lo, hi); hinge: angle (lo, hi)

    def mirrored(self) -> "JointLimit":
        m = rot.mirror_rotvec
        return JointLimit(self.kind, m(self.neutral), m(self.twist_axis), m(self.e1), m(self.e2), self.e1_range,
                          self.e2_range, self.twist_range)


def _ball(axis, e1, e1_deg, e2, e2_deg, twist_deg, neutral_deg=(0.0, 0.0, 0.0)) -> JointLimit:
    r = np.radians
    return JointLimit("ball", r(np.asarray(neutral_deg, float)), np.asarray(axis, float), np.asarray(e1, float),
                      np.asarray(e2, float), tuple(r(e1_deg)), tuple(r(e2_deg)), tuple(r(twist_deg)))


def _hinge(axis, angle_deg) -> JointLimit:
    z = np.zeros(3)
    return JointLimit("hinge", z, np.asarray(axis, float), z, z, (0.0, 0.0), (0.0, 0.0),
                      tuple(np.radians(angle_deg)))


X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
NEG_Y = (0.0, -1.0, 0.0)

# Left side and midline. Axis signs: +X swing bends the spine forward; for the left arm +Z raises it and +Y swings it
# backwards; for the left leg +X swings it backwards and +Z out to the side.
_HALF_LIMITS: dict[str, JointLimit] = {
    "pelvis": _ball(Y, X, (-10, 15), Z, (-10, 10), (-10, 10)),
    "spine1": _ball(Y, X, (-12, 25), Z, (-12, 12), (-15, 15)),
    "spine2": _ball(Y, X, (-10, 20), Z, (-12, 12), (-15, 15)),
    "spine3": _ball(Y, X, (-8, 15), Z, (-10, 10), (-12, 12)),
    "neck": _ball(Y, X, (-30, 35), Z, (-30, 30), (-45, 45)),
    "head": _ball(Y, X, (-25, 25), Z, (-20, 20), (-30, 30)),
    "left_collar": _ball(X, Z, (-10, 30), Y, (-15, 15), (-10, 10)),
    # centred on a relaxed arm: 40 degrees below horizontal, 15 degrees forward
    "left_shoulder": _ball(X, Z, (-55, 125), Y, (-95, 45), (-60, 60), neutral_deg=(0.0, -15.0, -40.0)),
    "left_elbow": _hinge(NEG_Y, (0, 140)),
    "left_wrist": _ball(X, Y, (-60, 60), Z, (-30, 20), (-70, 70)),
    "left_hand": _ball(X, Y, (-10, 10), Z, (-10, 10), (-5, 5)),
    "left_hip": _ball(NEG_Y, X, (-110, 20), Z, (-25, 45), (-35, 35)),
    "left_knee": _hinge(X, (0, 140)),
    "left_ankle": _ball(NEG_Y, X, (-20, 40), Z, (-20, 20), (-15, 15)),
    "left_foot": _ball(NEG_Y, X, (-10, 30), Z, (-5, 5), (-5, 5)),
}


def default_limits() -> dict[str, JointLimit]:
    out: dict[str, JointLimit] = {}
    for name in JOINT_NAMES:
        if name in _HALF_LIMITS:
            out[name] = _HALF_LIMITS[name]
        else:
            out[name] = _HALF_LIMITS[mirror_name(name)].mirrored()
    return out


def _quadrant_norm(s: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Swing component divided by the half-angle on its side (0 when that side has zero range and s == 0)."""
    half = np.where(s >= 0.0, hi, -lo)
    return np.where(half > 0.0, s / np.where(half > 0.0, half, 1.0), np.where(np.abs(s) < 1e-9, 0.0, np.inf))


def limit_violation(limit: JointLimit, q: np.ndarray) -> np.ndarray:
    """How far local rotations q (..., 4) lie outside the limit: 0 inside, > 0 outside (normalised units)."""
    rel = rot.multiply(rot.conjugate(rot.from_rotvec(limit.neutral)), q)
    if limit.kind == "hinge":
        rv = rot.to_rotvec(rel)
        angle = rv @ limit.twist_axis
        off_axis = np.linalg.norm(rv - angle[..., None] * limit.twist_axis, axis=-1)
        lo, hi = limit.twist_range
        span = max(hi - lo, 1e-9)
        return np.maximum.reduce([(lo - angle) / span, (angle - hi) / span, off_axis / span, np.zeros_like(angle)])
    swing, twist = rot.swing_twist(rel, limit.twist_axis)
    u = _quadrant_norm(swing @ limit.e1, *limit.e1_range)
    v = _quadrant_norm(swing @ limit.e2, *limit.e2_range)
    ellipse = np.sqrt(u * u + v * v) - 1.0
    lo, hi = limit.twist_range
    span = max(hi - lo, 1e-9)
    tw = np.maximum((lo - twist) / span, (twist - hi) / span)
    return np.maximum.reduce([ellipse, tw, np.zeros_like(twist)])


def limit_rotation(limit: JointLimit, u: np.ndarray, v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Rotation from normalised coordinates: (u, v) in the unit disk for the swing, t in [-1, 1] for the twist.

    For a hinge only t is used: t = -1 gives the lower angle, +1 the upper.
    """
    lo, hi = limit.twist_range
    angle = lo + 0.5 * (t + 1.0) * (hi - lo)
    neutral = rot.from_rotvec(limit.neutral)
    if limit.kind == "hinge":
        return rot.multiply(neutral, rot.from_rotvec(angle[..., None] * limit.twist_axis))
    s1 = np.where(u >= 0.0, u * limit.e1_range[1], -u * limit.e1_range[0])
    s2 = np.where(v >= 0.0, v * limit.e2_range[1], -v * limit.e2_range[0])
    swing = rot.from_rotvec(s1[..., None] * limit.e1 + s2[..., None] * limit.e2)
    twist = rot.from_rotvec(angle[..., None] * limit.twist_axis)
    return rot.multiply(neutral, rot.multiply(swing, twist))
