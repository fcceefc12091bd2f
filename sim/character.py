"""The built-in mannequin: SMPL-hierarchy skeleton, A-pose bind pose, capsule proxies, forward kinematics.

Adult proportions in centimetres, Y-up, facing +Z, left = +X (SMPL's frame). Joint rotations follow SMPL: zero is the
T-pose, so AMASS/SMPL animations drive it directly. The bind (rest) pose is an A-pose that matches Newton's
`unisex_shirt.usd`: upper arms 50 degrees below horizontal, the angle of the shirt's sleeve axis.

The capsules play the part of a game engine's physics asset. The torso is a pair of side-by-side vertical capsules
per spine segment, whose union has the rounded-rectangle section of a real torso (one round capsule would be
too crude). Sizes were fitted so that the default shirt lies outside every proxy at rest, 1-3 cm off the body.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from poses import rotations as rot
from poses.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS, mirror_name

from .proxies import Capsule, MeshCollider, capsule_frame, capsule_sdf, segment_segment_distance

# T-pose joint positions (cm) of the left side and the midline; the right side is mirrored (x -> -x).
_TPOSE_HALF = {
    "pelvis": (0.0, 94.0, -6.0),
    "left_hip": (8.5, 88.0, -6.0),
    "left_knee": (9.5, 48.0, -5.5),
    "left_ankle": (9.5, 8.0, -8.0),
    "left_foot": (10.0, 2.0, 4.0),
    "spine1": (0.0, 103.0, -6.5),
    "spine2": (0.0, 115.0, -6.5),
    "spine3": (0.0, 124.0, -6.5),
    "neck": (0.0, 146.5, -6.0),
    "head": (0.0, 157.0, -4.5),
    "left_collar": (5.0, 142.5, -6.0),
    "left_shoulder": (17.5, 136.5, -5.0),
    "left_elbow": (45.5, 136.5, -5.0),
    "left_wrist": (70.5, 136.5, -5.0),
    "left_hand": (79.0, 136.5, -5.0),
}

# A-pose: upper arms rotated down about +Z (left) / -Z (right), as the default shirt's sleeves are.
BIND_ARM_ANGLE_DEG = 50.0

# Capsules of the left side and midline: (name, bone, a, b, radius), T-pose coordinates (cm).
_PROXIES_HALF = (
    ("pelvis_l", "pelvis", (4.0, 92.0, -5.0), (4.0, 96.0, -5.0), 10.8),
    ("abdomen_l", "spine1", (2.0, 100.0, -5.25), (2.0, 107.0, -5.25), 11.4),
    ("waist_l", "spine2", (1.5, 111.0, -5.0), (1.5, 119.0, -5.0), 11.2),
    ("chest_l", "spine3", (3.5, 124.0, -5.0), (3.5, 128.0, -5.0), 10.7),
    ("upperchest", "spine3", (-7.0, 134.0, -6.25), (7.0, 134.0, -6.25), 9.5),
    ("neck", "neck", (0.0, 145.0, -5.0), (0.0, 155.0, -3.5), 4.2),
    ("head", "head", (0.0, 161.0, -3.0), (0.0, 165.0, -3.0), 9.0),
    ("collar_l", "left_collar", (3.0, 142.0, -6.0), (15.0, 138.5, -5.5), 5.5),
    ("deltoid_l", "left_shoulder", (17.5, 136.5, -5.0), (21.0, 136.5, -5.0), 5.2),
    ("upperarm_l", "left_shoulder", (17.5, 136.5, -5.0), (45.5, 136.5, -5.0), 4.3),
    ("forearm_l", "left_elbow", (45.5, 136.5, -5.0), (70.5, 136.5, -5.0), 3.4),
    ("hand_l", "left_wrist", (71.5, 136.5, -5.0), (80.0, 136.5, -5.0), 2.6),
    ("thigh_l", "left_hip", (8.5, 86.0, -6.0), (9.5, 50.0, -5.5), 7.0),
    ("shin_l", "left_knee", (9.5, 47.0, -5.5), (9.5, 9.0, -7.5), 5.0),
    ("foot_l", "left_ankle", (9.8, 4.0, -9.0), (10.0, 3.0, 8.0), 3.5),
)


def _mirror_point(p: tuple[float, float, float]) -> tuple[float, float, float]:
    return (-p[0], p[1], p[2])


def _mirror_proxy_name(name: str) -> str:
    return name[:-2] + "_r" if name.endswith("_l") else name


def _build_tpose() -> np.ndarray:
    j = np.zeros((NUM_JOINTS, 3))
    for name, p in _TPOSE_HALF.items():
        j[JOINT_INDEX[name]] = p
        if name.startswith("left_"):
            j[JOINT_INDEX[mirror_name(name)]] = _mirror_point(p)
    return j


def _build_proxies() -> tuple[Capsule, ...]:
    out = []
    for name, bone, a, b, r in _PROXIES_HALF:
        out.append(Capsule(name, JOINT_INDEX[bone], a, b, r))
        if name.endswith("_l"):
            out.append(Capsule(_mirror_proxy_name(name), JOINT_INDEX[mirror_name(bone)], _mirror_point(a),
                               _mirror_point(b), r))
    return tuple(out)


def _build_bind_pose() -> np.ndarray:
    q = rot.identity((NUM_JOINTS,))
    ang = np.radians(BIND_ARM_ANGLE_DEG)
    q[JOINT_INDEX["left_shoulder"]] = rot.from_rotvec(np.array([0.0, 0.0, -ang]))
    q[JOINT_INDEX["right_shoulder"]] = rot.from_rotvec(rot.mirror_rotvec(np.array([0.0, 0.0, -ang])))
    return q


@dataclass(frozen=True)
class Pose:
    """Forward kinematics of a batch of poses: per joint, the rigid transform from T-pose space to posed space."""

    position: np.ndarray  # (N, J, 3) world joint positions (cm)
    matrix: np.ndarray  # (N, J, 3, 4) T-pose -> posed affine maps (rotation | translation)


@dataclass(frozen=True)
class Character:
    """Skeleton + proxies. Immutable; every array is float64 in centimetres."""

    tpose_joints: np.ndarray = field(default_factory=_build_tpose)
    bind_rotations: np.ndarray = field(default_factory=_build_bind_pose)
    proxies: tuple[Capsule, ...] = field(default_factory=_build_proxies)
    # pieces of the body surface that collide too (imported characters, character.mesh_colliders); the capsules
    # stay inside the skin and serve the placement, planner and penetration checks
    mesh_colliders: tuple[MeshCollider, ...] = ()

    @property
    def joint_names(self) -> tuple[str, ...]:
        return JOINT_NAMES

    @property
    def parents(self) -> np.ndarray:
        return np.asarray(PARENTS)

    @property
    def offsets(self) -> np.ndarray:
        """(J, 3) T-pose offset of each joint from its parent (root: its position)."""
        off = self.tpose_joints.copy()
        par = self.parents
        off[1:] -= self.tpose_joints[par[1:]]
        return off

    def translated(self, shift: np.ndarray) -> Character:
        """The same character with every T-pose position moved by `shift` (cm): the simulation's own frame
        (sim.settle.simulation_origin), where float32 positions near the garment are finer."""
        d = np.asarray(shift, dtype=np.float64)
        return dataclasses.replace(
            self, tpose_joints=self.tpose_joints + d,
            proxies=tuple(dataclasses.replace(c, a=tuple(float(x) for x in np.add(c.a, d)),
                                              b=tuple(float(x) for x in np.add(c.b, d))) for c in self.proxies),
            mesh_colliders=tuple(dataclasses.replace(m, vertices=(m.vertices.astype(np.float64) + d).astype(
                m.vertices.dtype)) for m in self.mesh_colliders))

    def proxy_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(bone (C,), a (C,3), b (C,3), radius (C,)) in T-pose coordinates."""
        bone = np.array([c.bone for c in self.proxies])
        a = np.array([c.a for c in self.proxies], dtype=np.float64)
        b = np.array([c.b for c in self.proxies], dtype=np.float64)
        r = np.array([c.radius for c in self.proxies], dtype=np.float64)
        return bone, a, b, r

    def fk(self, local_rotations: np.ndarray) -> Pose:
        """Forward kinematics for local rotations (N, J, 4) or (J, 4)."""
        q = np.asarray(local_rotations, dtype=np.float64)
        single = q.ndim == 2
        if single:
            q = q[None]
        n = q.shape[0]
        local = rot.to_matrix(q)  # (N, J, 3, 3), one vectorised conversion
        wr = np.empty((n, NUM_JOINTS, 3, 3))
        wp = np.empty((n, NUM_JOINTS, 3))
        off = self.offsets
        for j, p in enumerate(PARENTS):  # parents come first
            if p < 0:
                wr[:, j] = local[:, j]
                wp[:, j] = off[j]
            else:
                wr[:, j] = wr[:, p] @ local[:, j]
                wp[:, j] = wp[:, p] + wr[:, p] @ off[j]
        t = wp - np.einsum("njab,jb->nja", wr, self.tpose_joints)
        m = np.concatenate([wr, t[..., None]], axis=-1)
        return Pose(wp[0], m[0]) if single else Pose(wp, m)

    @cached_property
    def _bind_inverse(self) -> tuple[np.ndarray, np.ndarray]:
        """(R^T, t) of the bind pose's T-pose -> bind maps, reused by every skinning call."""
        bind = self.fk(self.bind_rotations).matrix
        return np.swapaxes(bind[..., :3], -1, -2), bind[..., 3]

    def skinning_matrices(self, local_rotations: np.ndarray) -> np.ndarray:
        """(N, J, 3, 4) maps from bind-pose (rest) space to posed space: G(pose) G(bind)^-1."""
        pose = self.fk(local_rotations).matrix
        rb_t, tb = self._bind_inverse
        r = pose[..., :3] @ rb_t
        t = pose[..., 3] - np.einsum("...ab,...b->...a", r, tb)
        return np.concatenate([r, t[..., None]], axis=-1)

    def posed_proxies(self, local_rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Capsule end points in posed space: (a (N,C,3), b (N,C,3), radius (C,))."""
        bone, a, b, r = self.proxy_arrays()
        m = self.fk(np.asarray(local_rotations).reshape(-1, NUM_JOINTS, 4)).matrix[:, bone]  # (N, C, 3, 4)
        pa = np.einsum("ncab,cb->nca", m[..., :3], a) + m[..., 3]
        pb = np.einsum("ncab,cb->nca", m[..., :3], b) + m[..., 3]
        return pa, pb, r

    def proxy_sdf(self, points: np.ndarray, local_rotations: np.ndarray | None = None,
                  proxy_mask: np.ndarray | None = None) -> np.ndarray:
        """Signed distance (cm) from points (P, 3) to the union of proxies in one pose (bind pose by default)."""
        q = self.bind_rotations if local_rotations is None else local_rotations
        pa, pb, r = self.posed_proxies(q)
        pa, pb = pa[0], pb[0]
        if proxy_mask is not None:
            pa, pb, r = pa[proxy_mask], pb[proxy_mask], r[proxy_mask]
        return capsule_sdf(np.asarray(points, dtype=np.float64), pa, pb, r).min(axis=1)

    def proxy_pairs_to_check(self) -> np.ndarray:
        """Proxy pairs (K, 2) whose overlap means a self-intersecting pose.

        Pairs on the same bone or on a parent and child bone overlap by design at the joint; so do pairs already
        touching in the T-pose or the bind pose (e.g. the torso capsules). Those are left out.
        """
        bone, a, b, r = self.proxy_arrays()
        c = len(bone)
        ii, jj = np.triu_indices(c, k=1)
        par = self.parents
        adjacent = (bone[ii] == bone[jj]) | (par[bone[ii]] == bone[jj]) | (par[bone[jj]] == bone[ii])
        # siblings at the same joint (e.g. collars and neck under spine3) also meet there
        adjacent |= (par[bone[ii]] == par[bone[jj]]) & (par[bone[ii]] >= 0)
        keep = ~adjacent
        for q in (rot.identity((NUM_JOINTS,)), self.bind_rotations):
            pa, pb, _ = self.posed_proxies(q)
            d = segment_segment_distance(pa[0, ii], pb[0, ii], pa[0, jj], pb[0, jj]) - r[ii] - r[jj]
            keep &= d > 0.0
        return np.stack([ii[keep], jj[keep]], axis=1)

    def self_penetration(self, local_rotations: np.ndarray, pairs: np.ndarray | None = None) -> np.ndarray:
        """Deepest capsule-capsule overlap (cm, >= 0) per pose, over pairs that should never touch."""
        pairs = self.proxy_pairs_to_check() if pairs is None else pairs
        pa, pb, r = self.posed_proxies(local_rotations)
        i, j = pairs[:, 0], pairs[:, 1]
        d = segment_segment_distance(pa[:, i], pb[:, i], pa[:, j], pb[:, j]) - r[i] - r[j]
        return np.maximum(-d.min(axis=1), 0.0) if len(pairs) else np.zeros(pa.shape[0])

    def capsule_meshes(self, local_rotations: np.ndarray | None = None, sections: int = 16) -> list:
        """Every proxy meshed as a capsule, posed (bind pose by default): [(vertices (V,3), faces (F,3))], one per
        proxy, in proxy order."""
        import trimesh

        q = self.bind_rotations if local_rotations is None else local_rotations
        pa, pb, r = self.posed_proxies(q)
        out = []
        for k in range(len(r)):
            a, b = pa[0, k], pb[0, k]
            length = float(np.linalg.norm(b - a))
            cap = trimesh.creation.capsule(height=max(length, 1e-6), radius=float(r[k]), count=[sections, sections])
            # trimesh's capsule is centred on the origin along +Z, its sphere centres `height` apart
            m = capsule_frame(a, b)
            out.append((cap.vertices @ m[:3, :3] + m[3, :3], np.asarray(cap.faces)))
        return out

    def body_mesh(self, local_rotations: np.ndarray | None = None, sections: int = 16):
        """A visual body surface: every proxy meshed as a capsule, posed; returns (vertices (V,3), faces (F,3))."""
        verts, faces, base = [], [], 0
        for v, f in self.capsule_meshes(local_rotations, sections):
            verts.append(v)
            faces.append(f + base)
            base += len(v)
        return np.concatenate(verts), np.concatenate(faces)
