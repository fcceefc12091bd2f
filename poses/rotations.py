"""Quaternion helpers (numpy, batched). Convention: (x, y, z, w), scalar last, as Warp and scipy use.

Thin wrappers over scipy's Rotation where it already does the job, plus the few operations it lacks
(swing-twist decomposition, sign-consistent quaternions, 6D features, pseudo-vector mirroring).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def from_rotvec(rv: np.ndarray) -> np.ndarray:
    rv = np.asarray(rv, dtype=np.float64)
    return Rotation.from_rotvec(rv.reshape(-1, 3)).as_quat().reshape(rv.shape[:-1] + (4,))


def to_rotvec(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return Rotation.from_quat(q.reshape(-1, 4)).as_rotvec().reshape(q.shape[:-1] + (3,))


def to_matrix(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))


def from_matrix(m: np.ndarray) -> np.ndarray:
    m = np.asarray(m, dtype=np.float64)
    return Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat().reshape(m.shape[:-2] + (4,))


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a*b (apply b first, then a), broadcasting over leading axes."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def conjugate(q: np.ndarray) -> np.ndarray:
    q = np.array(q, dtype=np.float64, copy=True)
    q[..., :3] *= -1.0
    return q


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v by unit quaternions q (broadcasting)."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    u = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def identity(shape: tuple[int, ...] = ()) -> np.ndarray:
    q = np.zeros(shape + (4,))
    q[..., 3] = 1.0
    return q


def canonical(q: np.ndarray) -> np.ndarray:
    """Sign-consistent quaternion (w >= 0): q and -q are the same rotation."""
    q = np.asarray(q, dtype=np.float64)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def slerp(a: np.ndarray, b: np.ndarray, t: float | np.ndarray) -> np.ndarray:
    """Shortest-path spherical interpolation between quaternions a and b."""
    a = normalize(a)
    b = normalize(b)
    d = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(d < 0.0, -b, b)
    d = np.abs(d)
    t = np.asarray(t, dtype=np.float64)[..., None] if np.ndim(t) else t
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    s = np.sin(theta)
    small = s < 1e-8
    wa = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / np.where(small, 1.0, s))
    wb = np.where(small, t, np.sin(t * theta) / np.where(small, 1.0, s))
    return normalize(wa * a + wb * b)


def swing_twist(q: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Decompose q = swing * twist, twist about `axis` (unit), swing about an axis perpendicular to it.

    Returns (swing rotation vector, twist angle in radians, in [-pi, pi]).
    """
    q = canonical(q)
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    proj = np.sum(q[..., :3] * axis, axis=-1, keepdims=True) * axis
    tw = np.concatenate([proj, q[..., 3:4]], axis=-1)
    n = np.linalg.norm(tw, axis=-1, keepdims=True)
    tw = np.where(n < 1e-12, identity(q.shape[:-1]), tw / np.where(n < 1e-12, 1.0, n))
    twist_angle = 2.0 * np.arctan2(np.sum(tw[..., :3] * axis, axis=-1), tw[..., 3])
    twist_angle = (twist_angle + np.pi) % (2.0 * np.pi) - np.pi
    sw = multiply(q, conjugate(tw))
    return to_rotvec(sw), twist_angle


def mirror_rotvec(rv: np.ndarray) -> np.ndarray:
    """Mirror a rotation (as rotation vector or axis, a pseudo-vector) across the body's YZ plane: (x, -y, -z)."""
    rv = np.array(rv, dtype=np.float64, copy=True)
    rv[..., 1:] *= -1.0
    return rv


def to_6d(q: np.ndarray) -> np.ndarray:
    """Continuous 6D rotation representation (first two matrix columns), Zhou et al. 2019."""
    m = to_matrix(q)
    return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The shortest rotation taking direction a (3,) to direction b (3,)."""
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-12:
        if c > 0:
            return identity()
        other = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        axis, s = np.cross(a, other), 1.0
        axis /= np.linalg.norm(axis)
        return from_rotvec(axis * np.pi)
    return from_rotvec(axis / s * np.arctan2(s, c))

