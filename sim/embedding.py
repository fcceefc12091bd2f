"""A fine garment mesh embedded in a coarse one (coarse-to-fine settling, issue 12): each fine vertex is tied to its
nearest coarse triangle in the rest shape, by barycentric weights and an offset along the triangle's normal, so a
settled coarse garment gives the fine garment's start shape on the same pose. Both meshes are the same garment
(the coarse one a remesh of the fine), so the offsets are the chord sag of the remesh: millimetres."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(..., F, 3) unit normals of triangles of (..., V, 3) vertices (a degenerate one: zero)."""
    a, b, c = (vertices[..., faces[:, k], :] for k in range(3))
    n = np.cross(b - a, c - a)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    return np.where(length > 0, n / np.where(length > 0, length, 1.0), 0.0)


@dataclass(frozen=True)
class SurfaceEmbedding:
    faces: np.ndarray  # (Vf,) the coarse triangle each fine vertex hangs on
    weights: np.ndarray  # (Vf, 3) barycentric weights on its corners
    offsets: np.ndarray  # (Vf,) cm along the triangle's unit normal
    coarse_faces: np.ndarray  # (Fc, 3)

    @staticmethod
    def fit(fine_vertices: np.ndarray, coarse_vertices: np.ndarray, coarse_faces: np.ndarray) -> "SurfaceEmbedding":
        """Embed `fine_vertices` (Vf, 3) in the coarse mesh, both in the same (rest) space."""
        import warp as wp

        from . import kernels

        fine = np.asarray(fine_vertices, dtype=np.float64)
        coarse = np.asarray(coarse_vertices, dtype=np.float64)
        coarse_faces = np.asarray(coarse_faces, dtype=np.int64)
        with wp.ScopedDevice("cpu"):  # a BVH query (Warp), once per garment
            mesh = wp.Mesh(points=wp.array(coarse.astype(np.float32), dtype=wp.vec3),
                           indices=wp.array(coarse_faces.astype(np.int32).ravel(), dtype=int))
            face = wp.zeros(len(fine), dtype=wp.int32)
            uv = wp.zeros(len(fine), dtype=wp.vec2)
            wp.launch(kernels.closest_face_uv, dim=len(fine), inputs=[mesh.id, wp.array(fine.astype(np.float32),
                      dtype=wp.vec3), 1.0e6], outputs=[face, uv])
            tri, uv = face.numpy().astype(np.int64), uv.numpy().astype(np.float64)
        if (tri < 0).any():
            raise ValueError(f"{int((tri < 0).sum())} fine vertices found no coarse triangle")
        w = np.clip(np.stack([uv[:, 0], uv[:, 1], 1.0 - uv[:, 0] - uv[:, 1]], 1), 0.0, None)
        w /= np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
        closest = np.einsum("ijk,ij->ik", coarse[coarse_faces[tri]], w)
        normals = face_normals(coarse, coarse_faces)[tri]
        offsets = np.einsum("ij,ij->i", fine - closest, normals)
        return SurfaceEmbedding(tri, w, offsets, coarse_faces)

    def apply(self, coarse_positions: np.ndarray) -> np.ndarray:
        """Fine positions (..., Vf, 3) on deformed coarse positions (..., Vc, 3)."""
        corners = coarse_positions[..., self.coarse_faces[self.faces], :]  # (..., Vf, 3, 3)
        on_surface = np.einsum("...ijk,ij->...ik", corners, self.weights)
        normals = face_normals(coarse_positions, self.coarse_faces)[..., self.faces, :]
        return on_surface + self.offsets[:, None] * normals
