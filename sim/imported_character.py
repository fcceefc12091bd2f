"""A user's skinned character as a `Character`: its skeleton mapped onto the pose space, colliders fitted to its
body, and what it takes to send poses back to its own skeleton (`Retarget`).

The pose space stays SMPL's (zero rotation = T-pose), so limits, the sampler and animations keep their meaning.
From the user's bind pose this builds a T-pose (limbs turned to SMPL's T-pose directions, bone lengths kept) and
the bind rotations that lead back to it, as `poses/animation.py` does for a BVH's rest pose: an A-posed character
then samples the same arm angles as the built-in one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from poses import rotations as rot
from poses.animation import limb_corrections
from poses.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS

from .character import Character
from .character_file import SkinnedAsset, SkinnedMesh
from .collider_fit import ColliderFit, fit_colliders, mesh_colliders, uncovered_bones
from .proxies import Capsule, capsule_from_bind
from poses.joint_map import JointMapError


@dataclass(frozen=True)
class Retarget:
    """The user's skeleton next to the pose space: enough to write a pose set as the user's own animation."""

    joint_names: tuple[str, ...]
    parents: np.ndarray  # (U,)
    bind_world: np.ndarray  # (U, 4, 4) project frame (cm, Y-up), column vectors
    smpl_index: np.ndarray  # (U,) pose-space joint each user joint is, -1 if held
    follows: np.ndarray  # (U,) pose-space joint whose motion each user joint follows (itself, or its mapped ancestor)
    file_frame: np.ndarray  # (4, 4) file coordinates -> project frame


@dataclass(frozen=True)
class ImportedCharacter:
    character: Character
    retarget: Retarget
    body: SkinnedMesh  # the body mesh, weights on the user's joints
    fits: tuple[ColliderFit, ...]
    missing: tuple[str, ...]  # pose-space joints no user joint maps to (held at the bind pose)
    held: tuple[str, ...]  # user joints with no map (held, following their mapped ancestor)
    notes: list[str] = field(default_factory=list)
    uncovered: tuple[tuple[str, int], ...] = ()  # (bone, skin vertices it moves): bones with no capsule

    def collapse_weights(self, mesh: SkinnedMesh) -> tuple[np.ndarray, np.ndarray]:
        """The mesh's weights on the user's joints as weights on pose-space joints: (indices (V, 4), weights)."""
        return collapse_weights(mesh.joints, mesh.weights, self.retarget.follows)


def collapse_weights(joints: np.ndarray, weights: np.ndarray, follows: np.ndarray,
                     influences: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Sum each vertex's weights per pose-space joint (a held user joint moves rigidly with the joint it follows,
    so this is exact) and keep the `influences` largest, renormalised."""
    v = len(joints)
    dense = np.zeros((v, NUM_JOINTS))
    np.add.at(dense, (np.repeat(np.arange(v), joints.shape[1]), follows[joints].ravel()), weights.ravel())
    idx = np.argsort(-dense, axis=1)[:, :influences]
    w = np.take_along_axis(dense, idx, axis=1)
    w /= np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
    return idx.astype(np.int32), w


def _follows(asset: SkinnedAsset, smpl_index: np.ndarray) -> np.ndarray:
    out = np.empty(len(smpl_index), dtype=np.int64)
    for u, p in enumerate(asset.parents):  # parents first
        out[u] = smpl_index[u] if smpl_index[u] >= 0 else (out[p] if p >= 0 else 0)  # an unmapped root: pelvis
    return out


def _check_hierarchy(asset: SkinnedAsset, smpl_index: np.ndarray) -> None:
    """A mapped joint's nearest mapped ancestor must be a pose-space ancestor of its own pose-space joint."""
    for u, s in enumerate(smpl_index):
        if s < 0 or s == 0:
            continue
        a = asset.parents[u]
        while a >= 0 and smpl_index[a] < 0:
            a = asset.parents[a]
        want = smpl_index[a] if a >= 0 else -1
        chain, p = [], PARENTS[s]
        while p >= 0:
            chain.append(p)
            p = PARENTS[p]
        if want not in chain:
            got = JOINT_NAMES[want] if want >= 0 else "no mapped joint"
            raise JointMapError(f"{asset.path}: joint {asset.joint_names[u]!r} maps to {JOINT_NAMES[s]!r}, but above "
                                f"it in the skeleton is {got} ({JOINT_NAMES[s]!r} hangs below "
                                f"{JOINT_NAMES[PARENTS[s]]!r}); fix character.joint_map")


def _facing_turn(p: np.ndarray) -> np.ndarray:
    """A turn about +Y that makes the character's left (+X) and front (+Z) the project's."""
    left = p[JOINT_INDEX["left_hip"]] - p[JOINT_INDEX["right_hip"]]
    left[1] = 0.0
    if np.linalg.norm(left) < 1e-6:
        return np.eye(3)
    yaw = np.arctan2(left[2], left[0])  # angle of `left` from +X towards +Z
    return rot.to_matrix(rot.from_rotvec(np.array([0.0, yaw, 0.0])))  # turns `left` onto +X


def _tpose(bind_pos: np.ndarray, present: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(T-pose joint positions (24, 3), bind local rotations (24, 4), notes) from bind-pose positions."""
    world, moved = limb_corrections(bind_pos, present)
    local = rot.identity((NUM_JOINTS,))
    tpose = np.zeros((NUM_JOINTS, 3))
    for j in range(NUM_JOINTS):
        p = PARENTS[j]
        if p < 0:
            local[j] = world[j]
            tpose[j] = bind_pos[j]
        else:
            local[j] = rot.multiply(rot.conjugate(world[p]), world[j])
            tpose[j] = tpose[p] + rot.rotate(rot.conjugate(world[p]), bind_pos[j] - bind_pos[p])
    notes = [f"bind pose is not a T-pose (bones off by degrees: {', '.join(moved)}); the pose space's zero is the "
             f"T-pose these bones make straight"] if moved else []
    return tpose, rot.canonical(local), notes


def import_character(asset: SkinnedAsset, body: SkinnedMesh, joint_map: dict[str, str],
                     capsules_per_bone: int = 2, percentile: float = 30.0, colliders: str = "auto",
                     body_mesh: str = "none") -> ImportedCharacter:
    """Build the pose-space character; `joint_map` is resolve_joint_map's {user name: SMPL name}. `colliders`:
    auto (those stored in the file when it has some, else fitted), fit, or file. `body_mesh`: none, poor (the
    bones whose capsule fit is poor also collide with their own piece of the body surface) or all."""
    if body.joints is None:
        raise JointMapError(f"{asset.path}: mesh {body.name!r} has no skin weights; the body must be skinned")
    smpl_index = np.array([JOINT_INDEX[joint_map[n]] if n in joint_map else -1 for n in asset.joint_names])
    _check_hierarchy(asset, smpl_index)
    turn = _facing_turn_from(asset, smpl_index)
    notes = []
    if not np.allclose(turn, np.eye(3)):
        notes.append("turned about +Y to face +Z (left = +X), the pose space's facing")
        frame = np.eye(4)
        frame[:3, :3] = turn
        bw = asset.bind_world.copy()
        bw[:, :3, :3] = turn @ bw[:, :3, :3]
        bw[:, :3, 3] = bw[:, :3, 3] @ turn.T
        asset.bind_world = bw
        asset.file_frame = frame @ asset.file_frame
        for m in asset.meshes.values():
            m.vertices = m.vertices @ turn.T
        asset.colliders = [(n, a @ turn.T, b @ turn.T, r) for n, a, b, r in asset.colliders]
    present = np.zeros(NUM_JOINTS, dtype=bool)
    present[smpl_index[smpl_index >= 0]] = True
    bind_pos = np.zeros((NUM_JOINTS, 3))
    pos = asset.joint_positions
    for u, s in enumerate(smpl_index):
        if s >= 0:
            bind_pos[s] = pos[u]
    for j in range(NUM_JOINTS):  # a pose-space joint the skeleton lacks sits on its parent (zero-length bone)
        if not present[j]:
            bind_pos[j] = bind_pos[PARENTS[j]] if PARENTS[j] >= 0 else bind_pos[j]
    tpose, bind_rot, tnotes = _tpose(bind_pos, present)
    notes += tnotes
    follows = _follows(asset, smpl_index)
    base = Character(tpose_joints=tpose, bind_rotations=bind_rot, proxies=())
    if colliders == "file" and not asset.colliders:
        raise JointMapError(f"{asset.path}: character.colliders = file, but the file stores no colliders")
    stored = colliders != "fit" and bool(asset.colliders)
    idx, w = collapse_weights(body.joints, body.weights, follows)
    if stored:
        fits = []
        proxies = _stored_capsules(asset, follows, base)
    else:
        fits = fit_colliders(body.vertices, body.faces, idx, w, base, capsules_per_bone, percentile)
        proxies = tuple(c for f in fits for c in f.capsules)
    if body_mesh == "all":
        mesh_bones = sorted({JOINT_NAMES[c.bone] for c in proxies}, key=JOINT_NAMES.index)
    elif body_mesh == "poor":
        if not fits:
            raise JointMapError(f"{asset.path}: character.body_mesh = poor needs fitted capsules to judge "
                                f"(the file's stored colliders are used: set character.colliders = fit, or "
                                f"body_mesh = all)")
        mesh_bones = [f.bone for f in fits if f.poor]
    else:
        mesh_bones = []
    pieces = mesh_colliders(body.vertices, body.faces, idx, w, base, mesh_bones) if mesh_bones else ()
    if pieces:
        notes.append(f"body mesh as collider on {', '.join(p.name[:-5] for p in pieces)} "
                     f"({sum(len(p.faces) for p in pieces)} triangles)")
    character = Character(tpose_joints=tpose, bind_rotations=bind_rot, proxies=proxies, mesh_colliders=pieces)
    retarget = Retarget(tuple(asset.joint_names), asset.parents.copy(), asset.bind_world.copy(), smpl_index, follows,
                        asset.file_frame.copy())
    missing = tuple(JOINT_NAMES[j] for j in range(NUM_JOINTS) if not present[j])
    held = tuple(n for n, s in zip(asset.joint_names, smpl_index) if s < 0)
    uncovered = tuple(uncovered_bones(idx, w, {c.bone for c in proxies} | {p.bone for p in pieces}))
    return ImportedCharacter(character, retarget, body, tuple(fits), missing, held, notes, uncovered)


def _stored_capsules(asset: SkinnedAsset, follows: np.ndarray, base: Character) -> tuple[Capsule, ...]:
    """The file's colliders (bind pose, project frame) on the pose-space joints their joints follow, in T-pose
    coordinates as Character.proxies are."""
    index = {n: i for i, n in enumerate(asset.joint_names)}
    bind = base.fk(base.bind_rotations).matrix
    out = []
    for k, (joint, a, b, r) in enumerate(asset.colliders):
        if joint not in index:
            raise JointMapError(f"{asset.path}: stored collider {k} is on joint {joint!r}, not in the skeleton")
        j = int(follows[index[joint]])
        out.append(capsule_from_bind(f"{JOINT_NAMES[j]}_{k}", j, a, b, r, bind[j]))
    return tuple(out)


def bind_tilt_deg(asset: SkinnedAsset, joint_map: dict[str, str]) -> float | None:
    """Degrees between the bind pose's pelvis-to-head axis (neck or upper spine when the skeleton has no head)
    and +Y; None when the map names no pelvis or nothing above it."""
    where = {smpl: asset.joint_positions[asset.joint_names.index(user)] for user, smpl in joint_map.items()}
    top = next((where[k] for k in ("head", "neck", "spine3", "spine2") if k in where), None)
    if "pelvis" not in where or top is None:
        return None
    axis = top - where["pelvis"]
    norm = float(np.linalg.norm(axis))
    return None if norm < 1e-6 else float(np.degrees(np.arccos(np.clip(axis[1] / norm, -1.0, 1.0))))


def _facing_turn_from(asset: SkinnedAsset, smpl_index: np.ndarray) -> np.ndarray:
    pos = np.zeros((NUM_JOINTS, 3))
    for u, s in enumerate(smpl_index):
        if s >= 0:
            pos[s] = asset.joint_positions[u]
    if not {"left_hip", "right_hip"} <= {JOINT_NAMES[s] for s in smpl_index if s >= 0}:
        return np.eye(3)
    return _facing_turn(pos)
