"""Skinning weights for a garment, linear blend skinning, and its exact per-vertex inverse.

The rest-space delta of a settled garment is what LBS cannot explain: inverse_lbs(settled) - rest, so that
lbs(rest + delta) reproduces the settled mesh. The ML deformer learns these deltas.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .character import Character
from .proxies import capsule_sdf

INFLUENCES = 4


@dataclass(frozen=True)
class SkinWeights:
    indices: np.ndarray  # (V, 4) int32 joint indices
    weights: np.ndarray  # (V, 4) float64, rows sum to 1


def vertex_adjacency(num_vertices: int, faces: np.ndarray) -> sp.csr_matrix:
    """Row-normalised vertex adjacency (uniform Laplacian smoothing operator)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    a = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(num_vertices, num_vertices)).tocsr()
    a.data[:] = 1.0
    deg = np.asarray(a.sum(axis=1)).ravel()
    return sp.diags(1.0 / np.maximum(deg, 1.0)) @ a


def _top_k(dense: np.ndarray, k: int) -> SkinWeights:
    idx = np.argsort(-dense, axis=1)[:, :k]
    w = np.take_along_axis(dense, idx, axis=1)
    w = np.maximum(w, 0.0)
    s = w.sum(axis=1, keepdims=True)
    w = np.where(s > 0, w / np.where(s > 0, s, 1.0), 1.0 / k)
    return SkinWeights(idx.astype(np.int32), w)


def compute_skin_weights(vertices: np.ndarray, faces: np.ndarray, character: Character,
                         falloff_cm: float = 2.0, power: float = 4.0, smooth_iterations: int = 10,
                         smooth_strength: float = 0.5) -> SkinWeights:
    """Weights from the distance to each bone's proxies in the bind pose, top 4, smoothed over the surface.

    w_j = 1 / (d_j + falloff)^power with d_j the distance (>= 0) from the vertex to bone j's capsules; smoothing
    with the garment's own adjacency removes seams where the nearest bone switches.
    """
    v = np.asarray(vertices, dtype=np.float64)
    bone, *_ = character.proxy_arrays()
    pa, pb, r = character.posed_proxies(character.bind_rotations)
    d = np.maximum(capsule_sdf(v, pa[0], pb[0], r), 0.0)  # (V, C)
    dense = np.zeros((len(v), len(character.joint_names)))
    for j in np.unique(bone):
        dj = d[:, bone == j].min(axis=1)
        dense[:, j] = 1.0 / (dj + falloff_cm) ** power
    sw = _top_k(dense, INFLUENCES)
    dense = np.zeros_like(dense)
    np.put_along_axis(dense, sw.indices.astype(np.int64), sw.weights, axis=1)
    lap = vertex_adjacency(len(v), np.asarray(faces))
    for _ in range(smooth_iterations):
        dense = (1.0 - smooth_strength) * dense + smooth_strength * (lap @ dense)
    return _top_k(dense, INFLUENCES)


def blend_transforms(skin: SkinWeights, skin_matrices: np.ndarray) -> np.ndarray:
    """Per-vertex blended affine maps (N, V, 3, 4) from per-joint maps (N, J, 3, 4)."""
    m = skin_matrices[:, skin.indices]  # (N, V, 4, 3, 4)
    return np.einsum("vk,nvkab->nvab", skin.weights, m)


def lbs(rest: np.ndarray, skin: SkinWeights, skin_matrices: np.ndarray) -> np.ndarray:
    """Linear blend skinning of rest-space vertices (V, 3) or (N, V, 3) into each pose: (N, V, 3)."""
    a = blend_transforms(skin, np.asarray(skin_matrices).reshape(-1, *skin_matrices.shape[-3:]))
    rest = np.broadcast_to(rest, (a.shape[0],) + rest.shape[-2:])
    return np.einsum("nvab,nvb->nva", a[..., :3], rest) + a[..., 3]


def inverse_lbs(posed: np.ndarray, skin: SkinWeights, skin_matrices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rest-space positions whose LBS gives `posed` (N, V, 3), exactly, per vertex.

    Returns (rest positions (N, V, 3), the largest condition number of a vertex's blended matrix, per pose (N,)); a
    large condition number means the blend of rotations is nearly singular and the delta there is unreliable.
    """
    a = blend_transforms(skin, np.asarray(skin_matrices).reshape(-1, *skin_matrices.shape[-3:]))
    rhs = np.asarray(posed, dtype=np.float64).reshape(a.shape[0], -1, 3) - a[..., 3]
    x = np.linalg.solve(a[..., :3], rhs[..., None])[..., 0]
    return x, worst_condition(a[..., :3])


def worst_condition(m: np.ndarray, exact_above: float = 100.0) -> np.ndarray:
    """max over V of the 2-norm condition number of 3 x 3 matrices m (N, V, 3, 3), per row (N,), as
    np.linalg.cond(m).max(axis=1) gives it, without an SVD of every matrix (that SVD was 40 % of a settled pose's
    checks). sqrt(largest / smallest eigenvalue of m^T m), the eigenvalues in closed form (the trigonometric
    solution of the symmetric 3 x 3 case): the smallest carries a relative error of about eps x cond^2, so where
    that bound reaches 2e-12 (cond > `exact_above`, a nearly singular blend, rare) the SVD gives the value."""
    b = np.einsum("...ji,...jk->...ik", m, m)
    q = np.trace(b, axis1=-2, axis2=-1) / 3.0
    off = b[..., 0, 1] ** 2 + b[..., 0, 2] ** 2 + b[..., 1, 2] ** 2
    p = np.sqrt(((b[..., 0, 0] - q) ** 2 + (b[..., 1, 1] - q) ** 2 + (b[..., 2, 2] - q) ** 2 + 2.0 * off) / 6.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = (b - q[..., None, None] * np.eye(3)) / p[..., None, None]
        half_det = np.clip(np.linalg.det(c) / 2.0, -1.0, 1.0)
        phi = np.arccos(half_det) / 3.0
        top = q + 2.0 * p * np.cos(phi)
        bottom = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
        cond = np.sqrt(top / bottom)
    cond = np.where(p > 0.0, cond, 1.0)  # b = q I: every singular value equal
    out = np.empty(m.shape[0])
    for i in range(m.shape[0]):
        hard = ~(cond[i] <= exact_above)  # large, or nan / negative from a cancelled smallest eigenvalue
        easy = cond[i][~hard].max(initial=1.0)
        out[i] = max(easy, np.linalg.cond(m[i][hard]).max()) if hard.any() else easy
    return out
