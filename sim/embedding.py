"""A fine garment mesh embedded in a coarse one (coarse-to-fine settling, issue 12; the delivered authored mesh on
its simulation mesh, issue 39): each fine vertex is tied to its nearest coarse triangle in the rest shape, by
barycentric weights and an offset in a frame at that point (along the triangle's first edge, across it, and along
the normal interpolated from the vertex normals), so a settled coarse garment gives the fine garment's shape on the
same pose, and the rest shape comes back exactly.
Both meshes are the same garment (the coarse one a remesh of the fine), so the offsets are the chord sag of the
remesh (millimetres) and, where the remesh's border runs inside the fine one's, the distance to that border."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(..., F, 3) unit normals of triangles of (..., V, 3) vertices (a degenerate one: zero)."""
    a, b, c = (vertices[..., faces[:, k], :] for k in range(3))
    n = np.cross(b - a, c - a)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    return np.where(length > 0, n / np.where(length > 0, length, 1.0), 0.0)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(..., V, 3) unit area-weighted vertex normals of (..., V, 3) vertices (a vertex of no area: zero)."""
    from scipy.sparse import csr_matrix

    a, b, c = (vertices[..., faces[:, k], :] for k in range(3))
    fn = np.cross(b - a, c - a)  # (..., F, 3), length = twice the area
    n_v, n_f = vertices.shape[-2], len(faces)
    incidence = csr_matrix((np.ones(3 * n_f), (faces.T.ravel(), np.tile(np.arange(n_f), 3))), shape=(n_v, n_f))
    lead = fn.shape[:-2]
    flat = np.moveaxis(fn, -2, 0).reshape(n_f, -1)  # (F, prod(lead) * 3)
    vn = np.moveaxis(np.asarray(incidence @ flat).reshape(n_v, *lead, 3), 0, -2)
    length = np.linalg.norm(vn, axis=-1, keepdims=True)
    return np.where(length > 0, vn / np.where(length > 0, length, 1.0), 0.0)


def point_frames(vertices: np.ndarray, faces: np.ndarray, tri: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(..., P, 3, 3) orthonormal frames at points on triangles `tri` (P,) with barycentric `weights` (P, 3):
    rows along the triangle's first edge (in the tangent plane), across it, and the normal interpolated from the
    vertex normals, so that a normal offset moves continuously across the triangles' shared edges (face normals
    would tear a fine mesh open along every crease of the coarse one)."""
    corners = faces[tri]  # (P, 3)
    vn = vertex_normals(vertices, faces)
    n = np.einsum("...ijk,ij->...ik", vn[..., corners, :], weights)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(length > 0, n / np.where(length > 0, length, 1.0), 0.0)
    e = vertices[..., corners[:, 1], :] - vertices[..., corners[:, 0], :]
    e = e - np.einsum("...k,...k->...", e, n)[..., None] * n
    length = np.linalg.norm(e, axis=-1, keepdims=True)
    t1 = np.where(length > 0, e / np.where(length > 0, length, 1.0), 0.0)
    return np.stack([t1, np.cross(n, t1), n], axis=-2)


@dataclass(frozen=True)
class SurfaceEmbedding:
    faces: np.ndarray  # (Vf,) the coarse triangle each fine vertex hangs on
    weights: np.ndarray  # (Vf, 3) barycentric weights on its corners
    offsets: np.ndarray  # (Vf, 3) cm in the frame at its point (point_frames); (Vf,): along the face normal (older)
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
        frames = point_frames(coarse, coarse_faces, tri, w)  # (Vf, 3, 3)
        offsets = np.einsum("ijk,ik->ij", frames, fine - closest)
        return SurfaceEmbedding(tri, w, offsets, coarse_faces)

    def apply(self, coarse_positions: np.ndarray) -> np.ndarray:
        """Fine positions (..., Vf, 3) on deformed coarse positions (..., Vc, 3)."""
        corners = coarse_positions[..., self.coarse_faces[self.faces], :]  # (..., Vf, 3, 3)
        on_surface = np.einsum("...ijk,ij->...ik", corners, self.weights)
        if self.offsets.ndim == 1:
            normals = face_normals(coarse_positions, self.coarse_faces)[..., self.faces, :]
            return on_surface + self.offsets[:, None] * normals
        frames = point_frames(coarse_positions, self.coarse_faces, self.faces, self.weights)  # (..., Vf, 3, 3)
        return on_surface + np.einsum("...ijk,ij->...ik", frames, self.offsets)
