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

    Returns (rest positions (N, V, 3), condition number of each blended matrix (N, V)); a large condition number
    means the blend of rotations is nearly singular and the delta there is unreliable.
    """
    a = blend_transforms(skin, np.asarray(skin_matrices).reshape(-1, *skin_matrices.shape[-3:]))
    rhs = np.asarray(posed, dtype=np.float64).reshape(a.shape[0], -1, 3) - a[..., 3]
    x = np.linalg.solve(a[..., :3], rhs[..., None])[..., 0]
    cond = np.linalg.cond(a[..., :3])
    return x, cond
