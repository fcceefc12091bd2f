"""Scene planner: the minimal scene a garment and a pose set need.

- Body proxies: only capsules that come within `reach_cm` of the garment in the bind pose or in any pose of the
  set (the garment placed there by skinning). A T-shirt needs no shins or feet; pants need no forearms.
- Self-contact: only when the config asks for it or the garment is layered (parts of the surface lie on top of each
  other in the rest shape, which cloth-body contact cannot keep apart).
- Never a ground plane, never rigid dynamics (the bodies are kinematic), bodies only for bones with kept capsules.
Every decision is printed with its reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .character import Character
from .proxies import capsule_sdf
from .skinning import SkinWeights, lbs


@dataclass
class ScenePlan:
    proxy_indices: np.ndarray  # kept capsules
    self_contact: bool
    reasons: list[str] = field(default_factory=list)


def layered_fraction(vertices: np.ndarray, faces: np.ndarray, distance_cm: float, rings: int = 3) -> float:
    """Share of vertices with another vertex within distance_cm that is more than `rings` edges away on the surface:
    a sign of layers (pockets, collars folded over, double hems) that need self-contact."""
    from scipy.spatial import cKDTree

    from .skinning import vertex_adjacency

    tree = cKDTree(vertices)
    pairs = tree.query_pairs(distance_cm, output_type="ndarray")
    if len(pairs) == 0:
        return 0.0
    adj = vertex_adjacency(len(vertices), faces)
    adj.data[:] = 1.0
    near = adj.copy()
    reach = adj.copy()
    for _ in range(rings - 1):
        reach = reach @ adj
        near = near + reach
    near = near.tocsr()
    far = np.asarray(near[pairs[:, 0], pairs[:, 1]]).ravel() == 0
    layered = np.unique(pairs[far].ravel())
    return len(layered) / len(vertices)


def plan_scene(character: Character, rest_vertices: np.ndarray, faces: np.ndarray, skin: SkinWeights | None,
               pose_rotations: np.ndarray | None, reach_cm: float = 4.0, self_contact: bool = False,
               particle_radius: float = 0.3, max_poses: int = 400) -> ScenePlan:
    bone, *_ = character.proxy_arrays()
    names = [c.name for c in character.proxies]
    reasons = []
    pa, pb, r = character.posed_proxies(character.bind_rotations)
    near = capsule_sdf(rest_vertices, pa[0], pb[0], r).min(axis=0) < reach_cm
    if pose_rotations is not None and skin is not None and len(pose_rotations):
        q = np.asarray(pose_rotations)
        if len(q) > max_poses:  # an evenly spaced subset bounds the planning time
            q = q[np.linspace(0, len(q) - 1, max_poses).round().astype(int)]
        for i0 in range(0, len(q), 32):
            qq = q[i0:i0 + 32]
            posed = lbs(rest_vertices, skin, character.skinning_matrices(qq))
            pa, pb, _ = character.posed_proxies(qq)
            for k in range(len(qq)):
                near |= capsule_sdf(posed[k], pa[k], pb[k], r).min(axis=0) < reach_cm
    keep = np.flatnonzero(near)
    dropped = [names[i] for i in np.flatnonzero(~near)]
    reasons.append(f"{len(keep)} of {len(names)} body capsules come within {reach_cm:g} cm of the garment: "
                   f"{', '.join(names[i] for i in keep)}")
    if dropped:
        reasons.append(f"left out (never near the garment): {', '.join(dropped)}")
    bones = sorted({character.joint_names[bone[i]] for i in keep})
    reasons.append(f"{len(bones)} kinematic bodies (bones with kept capsules); no ground plane, no rigid dynamics")
    layered = layered_fraction(rest_vertices, faces, 2.5 * particle_radius)
    if self_contact:
        reasons.append("self-contact on: asked for by the config (settle.self_contact)")
    elif layered > 0.01:
        self_contact = True
        reasons.append(f"self-contact on: {100 * layered:.1f} % of the garment lies on another layer of itself")
    else:
        reasons.append(f"self-contact off: single-layer garment ({100 * layered:.2f} % of vertices near another "
                       f"layer) and settle.self_contact = false")
    return ScenePlan(keep, self_contact, reasons)
