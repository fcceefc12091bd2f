"""Per-pose quality checks of settled garments: penetration into the proxies, edge strain, finiteness, and the
verdict (ok, or the reason it failed). Thresholds come from the config."""

from __future__ import annotations


import numpy as np
import trimesh

from .character import Character
from .proxies import capsule_sdf
from .settings import FAILURE_KINDS, QualityThresholds, failure_kind  # noqa: F401  (re-exported)


def unique_edges(faces: np.ndarray) -> np.ndarray:
    return trimesh.Trimesh(vertices=np.zeros((int(faces.max()) + 1, 3)), faces=faces, process=False).edges_unique


def body_tilt_deg(rotations: np.ndarray) -> np.ndarray:
    """(N,) degrees between each pose's pelvis-to-head axis (the root's +Y, as in the T-pose) and the vertical."""
    from poses.animation import tilt_deg

    return tilt_deg(np.asarray(rotations)[:, 0])


def penetration(positions: np.ndarray, rotations: np.ndarray, character: Character,
                proxy_indices: np.ndarray | None = None) -> np.ndarray:
    """Deepest vertex inside the (simulated) proxies or the body-mesh pieces per pose, cm, >= 0."""
    pa, pb, r = character.posed_proxies(rotations)
    if proxy_indices is not None:
        pa, pb, r = pa[:, proxy_indices], pb[:, proxy_indices], r[proxy_indices]
    out = np.zeros(len(positions))
    for i, x in enumerate(positions):
        if not np.all(np.isfinite(x)):
            out[i] = np.inf
            continue
        if len(r):
            out[i] = max(0.0, -float(capsule_sdf(x, pa[i], pb[i], r).min()))
    if character.mesh_colliders:
        out = np.maximum(out, mesh_piece_penetration(positions, rotations, character))
    return out


MESH_REACH_CM = 3.0  # a body-mesh piece is searched only for cloth vertices this close to its bounding box


def mesh_piece_penetration(positions: np.ndarray, rotations: np.ndarray, character: Character) -> np.ndarray:
    """Deepest vertex behind a body-mesh piece (Character.mesh_colliders, posed rigidly with its bone) per pose, cm.
    A vertex counts when its closest point lies inside a face and it sits behind that face (outward normals):
    the pieces are open where they were cut from the body, and near such a rim or a convex edge the side is
    ambiguous, so those vertices are left to the capsules."""
    m = character.fk(np.asarray(rotations).reshape(-1, len(character.offsets), 4)).matrix  # (N, J, 3, 4)
    out = np.zeros(len(positions))
    for piece in character.mesh_colliders:
        for i, x in enumerate(positions):
            if not np.all(np.isfinite(x)):
                continue  # penetration() calls it infinite
            verts = piece.vertices.astype(np.float64) @ m[i, piece.bone, :, :3].T + m[i, piece.bone, :, 3]
            near = np.flatnonzero(np.all((x > verts.min(0) - MESH_REACH_CM) & (x < verts.max(0) + MESH_REACH_CM),
                                         axis=1))
            if len(near) == 0:
                continue
            tri = verts[piece.faces]  # (F, 3, 3)
            normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
            for c0 in range(0, len(near), 64):  # (64, F, 3) temporaries
                p = x[near[c0:c0 + 64]]
                closest = closest_point_on_triangles(p, tri)  # (P, F, 3)
                dist = np.linalg.norm(p[:, None] - closest, axis=2)
                f = np.argmin(dist, axis=1)
                k = np.arange(len(p))
                d = dist[k, f]
                side = np.einsum("pk,pk->p", p - closest[k, f], normal[f])
                inside = (side < 0.0) & (-side > 0.9 * d)  # behind the face, along its normal
                if inside.any():
                    out[i] = max(out[i], float(d[inside].max()))
    return out


def closest_point_on_triangles(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(P, F, 3) closest point of each triangle (F, 3, 3) to each point (P, 3) (Ericson, Real-Time Collision
    Detection, 5.1.5, vectorised over points and triangles)."""
    a, b, c = (tri[None, :, k] for k in range(3))
    p = points[:, None]
    ab, ac, ap = b - a, c - a, p - a
    dot = lambda u, v: np.einsum("pfk,pfk->pf", *np.broadcast_arrays(u, v))  # noqa: E731
    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp, cp = p - b, p - c
    d3, d4, d5, d6 = dot(ab, bp), dot(ac, bp), dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    denom = np.where(np.abs(va + vb + vc) > 1e-30, va + vb + vc, 1e-30)
    v, w = vb / denom, vc / denom
    out = a + ab * v[..., None] + ac * w[..., None]  # inside the face
    safe = lambda x, y: x / np.where(np.abs(y) > 1e-30, y, 1e-30)  # noqa: E731
    # edges (checked in reverse of their priority, so the vertex regions below override them)
    t_bc = safe(d4 - d3, (d4 - d3) + (d5 - d6))
    on_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    out = np.where(on_bc[..., None], b + (c - b) * t_bc[..., None], out)
    t_ac = safe(d2, d2 - d6)
    on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    out = np.where(on_ac[..., None], a + ac * t_ac[..., None], out)
    t_ab = safe(d1, d1 - d3)
    on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out = np.where(on_ab[..., None], a + ab * t_ab[..., None], out)
    out = np.where(((d6 >= 0) & (d5 <= d6))[..., None], np.broadcast_to(c, out.shape), out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[..., None], np.broadcast_to(b, out.shape), out)
    out = np.where(((d1 <= 0) & (d2 <= 0))[..., None], np.broadcast_to(a, out.shape), out)
    return out


def edge_strain(positions: np.ndarray, authored: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(n, E) engineering strain l / l0 - 1 of each edge; l0 from the authored garment (the cloth's rest shape)."""
    l0 = np.linalg.norm(authored[edges[:, 0]] - authored[edges[:, 1]], axis=1)
    l = np.linalg.norm(positions[:, edges[:, 0]] - positions[:, edges[:, 1]], axis=2)
    return l / l0 - 1.0


def judge(converged: np.ndarray, frames: np.ndarray, non_finite: np.ndarray, max_penetration: np.ndarray,
          max_strain: np.ndarray, thresholds: QualityThresholds, failures: list[str] | None = None,
          slide_cm: np.ndarray | None = None,
          force_residual: np.ndarray | None = None,
          body_tilt: np.ndarray | None = None) -> tuple[np.ndarray, list[str]]:
    """ok flag and a reason per pose ('' when ok), `kind: detail`; the first failing check names the reason.

    `failures` are the settle loop's own verdicts (explosion, oscillation, ...), which take precedence.
    `slide_cm`: per pose, the median distance of the settled garment from the skinned rest drape (rest space).
    `force_residual`: per pose, the net force / weight at the equilibrium-percentile vertex (None: not checked).
    `body_tilt`: per pose, degrees the body's pelvis-to-head axis is off vertical (None: not checked).
    """
    ok = np.zeros(len(converged), dtype=bool)
    reasons = []
    for i in range(len(converged)):
        f = failures[i] if failures is not None else ""
        if non_finite[i]:
            r = "non-finite: NaN/inf positions"
        elif body_tilt is not None and body_tilt[i] > thresholds.max_body_tilt_deg:
            r = f"not upright: the body lies {body_tilt[i]:.0f} deg off vertical > {thresholds.max_body_tilt_deg:g}"
        elif f:
            r = f
        elif not np.isfinite(max_strain[i]) or max_strain[i] > thresholds.max_strain:
            r = f"edge strain: {max_strain[i]:.3g} > {thresholds.max_strain:g}"
        elif slide_cm is not None and not slide_cm[i] <= thresholds.max_slide_cm:
            r = f"slid off: median {slide_cm[i]:.3g} cm from the skinned drape > {thresholds.max_slide_cm:g} cm"
        elif not converged[i]:
            r = f"not converged: {int(frames[i])} frames"
        elif (force_residual is not None and thresholds.max_force_residual > 0
              and not force_residual[i] <= thresholds.max_force_residual):
            r = (f"unbalanced: net force {force_residual[i]:.3g} x weight at rest > "
                 f"{thresholds.max_force_residual:g}")
        elif max_penetration[i] > thresholds.max_penetration_cm:
            r = f"penetration: {max_penetration[i]:.3g} cm > {thresholds.max_penetration_cm:g} cm"
        else:
            r = ""
        ok[i] = r == ""
        reasons.append(r)
    return ok, reasons
