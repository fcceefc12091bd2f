"""Capsule collision proxies and their distance queries (numpy, float64).

A capsule is a segment (a, b) swept by a radius; a sphere is a capsule with a == b. Capsules keep every query exact
and cheap: vertex-to-proxy signed distance for fit and penetration checks, and capsule-capsule distance for
rejecting poses where the body intersects itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Capsule:
    """A capsule on one bone, given in T-pose world coordinates (cm)."""

    name: str
    bone: int
    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius: float


@dataclass(frozen=True, eq=False)
class MeshCollider:
    """A piece of the body's own surface, rigid on one bone, in T-pose world coordinates (cm): where capsules fit
    the body poorly (hands, a face, a skirt's hips), the surface itself collides (Newton mesh shape)."""

    name: str
    bone: int
    vertices: np.ndarray  # (n, 3) float32, T-pose coordinates
    faces: np.ndarray  # (m, 3) int32


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from points p (..., 3) to segments (a, b) (broadcasting)."""
    ab = b - a
    denom = np.maximum(np.sum(ab * ab, axis=-1, keepdims=True), 1e-12)
    t = np.clip(np.sum((p - a) * ab, axis=-1, keepdims=True) / denom, 0.0, 1.0)
    return np.linalg.norm(p - (a + t * ab), axis=-1)


def capsule_sdf(points: np.ndarray, a: np.ndarray, b: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Signed distance from points (P, 3) to capsules (C,): returns (P, C), negative inside.

    In dot products (two (P, 3) x (3, C) matrix products) rather than (P, C, 3) differences: 7x faster on the full
    shirt, the quality check of every settled pose. Coordinates are taken about the capsules' centre first, so the
    expanded square |p - a - t ab|^2 cancels little: within 1e-11 cm of point_segment_distance's, 1e-6 cm on a
    capsule's axis, where the distance is the square root of a cancelled difference (checked in
    tests/test_character.py)."""
    centre = 0.5 * (a.mean(axis=0) + b.mean(axis=0))
    p, a = np.asarray(points, dtype=np.float64) - centre, a - centre
    ab = b - centre - a
    ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    aab = np.einsum("ij,ij->i", a, ab)
    along = p @ ab.T - aab  # (p - a) . ab
    t = np.clip(along / ab2, 0.0, 1.0)
    d2 = np.einsum("ij,ij->i", p, p)[:, None] - 2.0 * (p @ a.T) + np.einsum("ij,ij->i", a, a) - 2.0 * t * along \
        + t * t * ab2
    return np.sqrt(np.maximum(d2, 0.0)) - radius[None]


def segment_segment_distance(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Closest distance between segments [p1,q1] and [p2,q2] (batched over leading axes).

    Ericson, Real-Time Collision Detection, 5.1.9, vectorised.
    """
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = np.sum(d1 * d1, -1)
    e = np.sum(d2 * d2, -1)
    f = np.sum(d2 * r, -1)
    c = np.sum(d1 * r, -1)
    b = np.sum(d1 * d2, -1)
    eps = 1e-12
    denom = a * e - b * b
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.where(denom > eps, denom, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / np.where(e > eps, e, 1.0)
    t = np.where(e > eps, t, 0.0)
    # clamp t, recompute s
    s = np.where(t < 0.0, np.clip(-c / np.where(a > eps, a, 1.0), 0.0, 1.0), s)
    s = np.where(t > 1.0, np.clip((b - c) / np.where(a > eps, a, 1.0), 0.0, 1.0), s)
    t = np.clip(t, 0.0, 1.0)
    s = np.where(a > eps, s, 0.0)
    c1 = p1 + d1 * s[..., None]
    c2 = p2 + d2 * t[..., None]
    return np.linalg.norm(c1 - c2, axis=-1)


def capsule_frame(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """4x4 row-vector matrix (rows x, y, z axes, then the origin) placing a Z-axis capsule centred between a and b:
    the frame USD capsules and meshed capsules share."""
    d = np.asarray(b, dtype=np.float64) - np.asarray(a, dtype=np.float64)
    length = np.linalg.norm(d)
    z = d / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
    tmp = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(tmp, z)
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = x, np.cross(z, x), z
    m[3, :3] = 0.5 * (np.asarray(a) + np.asarray(b))
    return m



def capsule_from_bind(name: str, bone: int, a: np.ndarray, b: np.ndarray, radius: float,
                      bind_matrix: np.ndarray) -> Capsule:
    """A capsule measured in the bind pose, stored as Capsules are (T-pose coordinates): `bind_matrix` (3, 4) is the
    bone's T-pose -> bind map."""
    to_t = lambda p: tuple(float(x) for x in bind_matrix[:, :3].T @ (np.asarray(p, dtype=np.float64)
                                                                  - bind_matrix[:, 3]))
    return Capsule(name, bone, to_t(a), to_t(b), float(radius))
