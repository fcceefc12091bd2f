"""The simulation mesh and the delivered mesh (garment.sim_edge_cm, issue 39): the cloth is simulated on an isotropic
remesh of the authored garment at a chosen particle distance (as production cloth tools do: Marvelous Designer's
particle distance, Chaos Cloth's sim mesh), and every output is on the authored mesh, carried by the embedding
(sim.embedding: each authored vertex on its nearest simulated triangle). What the embedding's normal offsets put
inside the body is projected back out to the capsule surfaces, and the cache records how many vertices and how
deep, so the delivered mesh is judged, not assumed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .character import Character
from .embedding import SurfaceEmbedding
from .skinning import SkinWeights

# a projected vertex lands this far outside the capsule it was in (cm): on the surface, not a round-off inside it
PROJECTION_CLEARANCE_CM = 1.0e-3
PROJECTION_PASSES = 8  # capsules overlap at the joints: a vertex pushed out of one may sit in the next


@dataclass(frozen=True)
class DeliveredMesh:
    """The authored garment the outputs are on: its rest shape, triangles, rest drape and skin weights, and where
    it hangs on the simulation mesh."""

    embedding: SurfaceEmbedding  # authored vertices in the simulation mesh (rest space)
    authored: np.ndarray  # (Va, 3) cm, the garment as loaded: its edges' unstretched lengths
    faces: np.ndarray  # (Fa, 3)
    drape: np.ndarray  # (Va, 3) cm, the rest drape carried from the simulation mesh's: what deltas refer to
    skin: SkinWeights  # on the authored vertices

    def carry(self, sim_positions: np.ndarray, rotations: np.ndarray, character: Character,
              proxy_indices: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Authored positions (n, Va, 3) for settled simulation-mesh positions (n, Vs, 3) on the poses `rotations`
        (n, J, 4), projected out of the simulated capsules; with the number of authored vertices projected (n,)
        and how deep the deepest of them was (n,) cm, before the projection."""
        carried = self.embedding.apply(np.asarray(sim_positions, dtype=np.float64))
        return project_out_of_capsules(carried, rotations, character, proxy_indices)


def project_out_of_capsules(positions: np.ndarray, rotations: np.ndarray, character: Character,
                            proxy_indices: np.ndarray | None = None, clearance_cm: float = PROJECTION_CLEARANCE_CM
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(positions with every vertex closer to a capsule's surface than `clearance_cm` (inside it, with the default)
    moved out along the outward normals to that distance outside it, vertices moved per pose, deepest depth per
    pose before the move, cm; a start for the solver wants the cloth's contact thickness as clearance). Non-finite
    poses are left as they are (counted 0, depth 0: the cache's non_finite column tells them). The body-mesh pieces
    of an imported character are not projected (penetration still measures them)."""
    pa, pb, r = character.posed_proxies(rotations)
    if proxy_indices is not None:
        pa, pb, r = pa[:, proxy_indices], pb[:, proxy_indices], r[proxy_indices]
    out = np.array(positions, dtype=np.float64, copy=True)
    moved = np.zeros(len(out), dtype=np.int64)
    depth = np.zeros(len(out))
    if len(r) == 0:
        return out, moved, depth
    for i, x in enumerate(out):
        if not np.all(np.isfinite(x)):
            continue
        touched = np.zeros(len(x), dtype=bool)
        active = np.arange(len(x))  # only a vertex moved in the last pass can still be too close: the rest stay
        for p in range(PROJECTION_PASSES):
            axis, dist = _closest_axis_points(x[active], pa[i], pb[i])  # (P, C, 3), (P, C)
            deficit = clearance_cm - (dist - r[None])  # how far inside the clearance band of each capsule
            rows = np.flatnonzero(deficit.max(axis=1) > PROJECTION_CLEARANCE_CM)
            if p == 0 and len(rows):
                depth[i] = max(0.0, float((deficit[rows] - clearance_cm).max()))
            if len(rows) == 0:
                break
            bad, axis, dist, deficit = active[rows], axis[rows], dist[rows], deficit[rows]
            # out along the deficit-weighted sum of the outward normals of every capsule it is too close to: one
            # capsule puts it radially at the clearance; in the crease between two it leaves along the bisector
            away = x[bad, None] - axis  # (B, C, 3)
            length = np.maximum(dist, 1e-9)[..., None]
            w = np.clip(deficit, 0.0, None)[..., None]
            direction = (w * away / length).sum(axis=1)
            norm = np.linalg.norm(direction, axis=1, keepdims=True)
            direction = np.where(norm > 1e-9, direction / np.maximum(norm, 1e-9), np.array([0.0, 1.0, 0.0]))
            x[bad] = x[bad] + direction * deficit.max(axis=1, keepdims=True)
            touched[bad] = True
            active = bad
        moved[i] = int(touched.sum())
    return out, moved, depth


def _closest_axis_points(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The closest point (P, C, 3) on each capsule axis (C segments a-b) to each point (P, 3), and its distance."""
    ab = b - a
    t = np.einsum("pck,ck->pc", x[:, None] - a[None], ab) / np.maximum(np.einsum("ck,ck->c", ab, ab), 1e-12)
    closest = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return closest, np.linalg.norm(x[:, None] - closest, axis=2)


def carried_rest_drape(embedding: SurfaceEmbedding, sim_drape: np.ndarray, character: Character,
                       proxy_indices: np.ndarray | None = None) -> tuple[np.ndarray, int, float]:
    """The authored garment's rest drape (Va, 3), carried from the simulation mesh's rest drape `sim_drape` (bind
    pose) and projected out of the body like every pose; with how many of its vertices were projected and how deep
    the deepest was (cm)."""
    drape, moved, depth = project_out_of_capsules(embedding.apply(np.asarray(sim_drape, dtype=np.float64))[None],
                                                  np.asarray(character.bind_rotations)[None], character,
                                                  proxy_indices)
    return drape[0], int(moved[0]), float(depth[0])
