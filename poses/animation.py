"""Animation input: AMASS/SMPL .npz, the project's own pose-set .npz, and BVH (via bvhio) with a joint-name map.

Every loader returns local joint rotations in the mannequin's convention (SMPL joint order, zero = T-pose, Y-up,
facing +Z). The character's heading (yaw about the vertical) is removed by default: it does not change how cloth
settles, and the garment starts facing +Z. Tilt relative to gravity is kept. Bad files raise AnimationError with the
file name and the problem, never a partial load.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from . import rotations as rot
from .poseset import PoseSetError, load_pose_set
from .joint_map import CMU, MIXAMO, UNREAL
from .skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS

# keys found in AMASS SMPL-H / SMPL-X files; the ones we do not use are reported, unknown keys are an error
AMASS_USED = {"poses", "trans", "mocap_framerate", "mocap_frame_rate"}
AMASS_IGNORED = {"betas", "gender", "dmpls", "num_betas", "surface_model_type", "root_orient", "pose_body",
                 "pose_hand", "pose_jaw", "pose_eye", "markers_latent", "latent_labels", "markers_latent_vids",
                 "mocap_time_length"}
AMASS_JOINTS = {72: 24, 156: 52, 165: 55}  # SMPL, SMPL+H, SMPL-X pose widths -> joints

# Default BVH joint maps (BVH name -> SMPL joint): poses/joint_map.py's. Mixamo files often prefix names with
# "mixamorig:".
MIXAMO_MAP, CMU_MAP = MIXAMO, CMU
# Limb directions in SMPL's T-pose (Y-up, facing +Z, left is +X): joint -> (child joint, direction). A BVH whose
# rest pose (its offsets) points a limb elsewhere (arms down, an A-pose) is compensated joint by joint. (Collars
# and the spine are left alone: their rest direction differs from skeleton to skeleton even in a T-pose.)
TPOSE_BONES = {
    "left_shoulder": ("left_elbow", (1.0, 0.0, 0.0)), "right_shoulder": ("right_elbow", (-1.0, 0.0, 0.0)),
    "left_elbow": ("left_wrist", (1.0, 0.0, 0.0)), "right_elbow": ("right_wrist", (-1.0, 0.0, 0.0)),
    "left_hip": ("left_knee", (0.0, -1.0, 0.0)), "right_hip": ("right_knee", (0.0, -1.0, 0.0)),
    "left_knee": ("left_ankle", (0.0, -1.0, 0.0)), "right_knee": ("right_ankle", (0.0, -1.0, 0.0)),
}
REST_TOLERANCE_DEG = 5.0  # a rest bone this close to the T-pose direction is taken as it is
# the body needs these to be posed meaningfully; the rest may stay at the T-pose
REQUIRED_BVH = ("pelvis", "spine1", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_hip",
                "right_hip")


class AnimationError(ValueError):
    """Bad animation file; the message names the file and the problem."""


@dataclass
class Animation:
    rotations: np.ndarray  # (T, 24, 4) local rotations
    fps: float
    source: str
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.rotations)


def _z_up_to_y_up() -> np.ndarray:
    return rot.from_rotvec(np.array([-np.pi / 2, 0.0, 0.0]))


def remove_heading(root: np.ndarray) -> np.ndarray:
    """Turn each root rotation about the vertical (Y) so the body faces +Z; tilt is kept."""
    fwd = rot.rotate(root, np.array([0.0, 0.0, 1.0]))
    yaw = np.arctan2(fwd[..., 0], fwd[..., 2])
    undo = rot.from_rotvec(np.stack([np.zeros_like(yaw), -yaw, np.zeros_like(yaw)], axis=-1))
    return rot.canonical(rot.multiply(undo, root))


UPRIGHT_DEG = 30.0  # a body whose pelvis-to-head axis is further off vertical in most frames is lying down


def tilt_deg(root: np.ndarray) -> np.ndarray:
    """(T,) degrees between each frame's pelvis-to-head axis (the root's +Y, as in the SMPL T-pose) and +Y."""
    up = rot.rotate(root, np.array([0.0, 1.0, 0.0]))
    return np.degrees(np.arccos(np.clip(up[..., 1] / np.maximum(np.linalg.norm(up, axis=-1), 1e-12), -1.0, 1.0)))


def _to_y_up(q: np.ndarray, path: str, up_axis: str) -> np.ndarray:
    q = np.array(q, copy=True)
    if up_axis == "Z":
        q[:, 0] = rot.multiply(_z_up_to_y_up(), q[:, 0])
    elif up_axis != "Y":
        raise AnimationError(f"{path}: unknown up axis {up_axis!r} (use auto, Y or Z)")
    return q


def _finish(q: np.ndarray, path: str, up_axis: str, keep_heading: bool, auto: str = "",
            notes: list[str] | None = None, up_key: str = "") -> np.ndarray:
    """Y-up, heading removed unless kept. The body must stand: with `auto` (the format's default up axis, the
    request being "auto") the other axis is taken when only it stands the body upright in most frames (a note
    says so); a body lying with the axis asked for, or with both, is an error naming `up_key` (the config key)."""
    axes = [auto, "Y" if auto == "Z" else "Z"] if auto else [up_axis]
    tried = {}
    for axis in axes:
        y_up = _to_y_up(q, path, axis)
        tried[axis] = float(np.median(tilt_deg(y_up[:, 0])))
        if tried[axis] <= UPRIGHT_DEG:
            if axis != axes[0] and notes is not None:
                notes.append(f"up axis {axis} detected from the data: with {axes[0]} up the body would lie "
                             f"{tried[axes[0]]:.0f} deg off upright (median over frames)")
            break
    else:
        key = f" ({up_key})" if up_key else ""
        said = ", ".join(f"{tried[a]:.0f} deg with {a} up" for a in tried)
        other = "Y" if axes[0] == "Z" else "Z"
        fix = (f"set its up axis{key} to {other}" if len(axes) == 1 else f"check its root rotations and up axis{key}")
        raise AnimationError(f"{path}: the body is not upright: its pelvis-to-head axis is off vertical by {said} "
                             f"(median over frames; a standing body: at most {UPRIGHT_DEG:g} deg): {fix}")
    if not keep_heading:
        y_up[:, 0] = remove_heading(y_up[:, 0])
    return rot.canonical(y_up)


def load_amass(path: str, up_axis: str = "auto", keep_heading: bool = False, up_key: str = "") -> Animation:
    """AMASS / SMPL layout: `poses` (T, 72|156|165) axis-angle in SMPL joint order, `trans`, a frame rate."""
    with _open_npz(path) as data:
        return _amass_from(data, path, up_axis, keep_heading, up_key)


def _amass_from(data, path: str, up_axis: str, keep_heading: bool, up_key: str = "") -> Animation:
    keys = set(data.files)
    unknown = keys - AMASS_USED - AMASS_IGNORED
    if unknown:
        raise AnimationError(f"{path}: unknown keys {sorted(unknown)} for an AMASS/SMPL file")
    poses = np.asarray(data["poses"], dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] not in AMASS_JOINTS:
        raise AnimationError(f"{path}: 'poses' must have shape (T, 72), (T, 156) or (T, 165), got {poses.shape}")
    if len(poses) == 0:
        raise AnimationError(f"{path}: the animation has zero frames")
    if not np.all(np.isfinite(poses)):
        bad = int((~np.isfinite(poses)).any(axis=1).sum())
        raise AnimationError(f"{path}: 'poses' has NaN or infinite values in {bad} frames")
    if "trans" in keys:
        trans = np.asarray(data["trans"])
        if trans.shape != (len(poses), 3):
            raise AnimationError(f"{path}: 'trans' must have shape ({len(poses)}, 3), got {trans.shape}")
    rate_key = "mocap_framerate" if "mocap_framerate" in keys else "mocap_frame_rate"
    if rate_key not in keys:
        raise AnimationError(f"{path}: no frame rate ('mocap_framerate' or 'mocap_frame_rate')")
    fps = float(np.asarray(data[rate_key]))
    if not np.isfinite(fps) or fps <= 0:
        raise AnimationError(f"{path}: frame rate must be positive, got {fps}")
    n_src = AMASS_JOINTS[poses.shape[1]]
    aa = poses.reshape(len(poses), n_src, 3)
    used = 24 if n_src == 24 else 22  # SMPL+H / SMPL-X: body joints only; the SMPL hand joints stay at rest
    q = rot.identity((len(poses), NUM_JOINTS))
    q[:, :used] = rot.from_rotvec(aa[:, :used])
    notes = []
    ignored = sorted(keys & AMASS_IGNORED)
    if ignored:
        notes.append(f"ignored {', '.join(ignored)} (the mannequin's own body shape is used)")
    if used == 22:
        notes.append(f"{n_src}-joint file: body joints used, fingers ignored")
    up = "Z" if up_axis == "auto" else up_axis.upper()
    q = _finish(q, path, up, keep_heading, "Z" if up_axis == "auto" else "", notes, up_key)
    return Animation(q, fps, path, notes)


def load_bvh(path: str, joint_map: dict[str, str] | None = None, up_axis: str = "auto",
             keep_heading: bool = False, up_key: str = "") -> Animation:
    """BVH facing +Z: SMPL world rotations are the BVH joints' world rotations, corrected per bone where the file's
    rest pose (its offsets) is not a T-pose (arms down, an A-pose: `_rest_corrections`).

    `joint_map` (BVH name -> SMPL name) extends the default map picked for the file (Mixamo, CMU or Unreal naming).
    """
    import bvhio

    _check_bvh_text(path)
    try:
        bvh = bvhio.readAsBvh(path)
    except Exception as exc:  # bvhio raises SyntaxError, ValueError, IndexError on malformed files
        raise AnimationError(f"{path}: not a readable BVH file ({exc})") from exc
    if bvh.FrameCount <= 0:
        raise AnimationError(f"{path}: the animation has zero frames")
    joints = [j for j, _, _ in bvh.Root.layout()]
    names = [j.Name.split(":")[-1] for j in joints]
    base = max((MIXAMO_MAP, CMU_MAP, UNREAL), key=lambda m: (sum(n in m for n in names),
                                                             m is CMU_MAP and "LowerBack" in names))
    mapping = {**base, **(joint_map or {})}
    for bvh_name, smpl in mapping.items():
        if smpl not in JOINT_INDEX:
            raise AnimationError(f"{path}: joint map sends {bvh_name!r} to unknown joint {smpl!r}")
    smpl_of = {i: mapping[n] for i, n in enumerate(names) if n in mapping}
    missing = [j for j in REQUIRED_BVH if j not in smpl_of.values()]
    if missing:
        raise AnimationError(f"{path}: cannot map joints {missing} (BVH joints: {', '.join(names)}); "
                             f"add them to knn.bvh_joint_map")
    parent_index = {}
    for i, j in enumerate(joints):
        for c in j.Children:
            parent_index[joints.index(c)] = i
    t = bvh.FrameCount
    local = np.zeros((len(joints), t, 4))
    for i, j in enumerate(joints):
        if len(j.Keyframes) != t:
            raise AnimationError(f"{path}: joint {j.Name} has {len(j.Keyframes)} frames, expected {t}")
        local[i] = [[k.Rotation.x, k.Rotation.y, k.Rotation.z, k.Rotation.w] for k in j.Keyframes]
    if not np.all(np.isfinite(local)):
        raise AnimationError(f"{path}: NaN or infinite rotations")
    world = np.zeros_like(local)
    for i in range(len(joints)):  # layout() is depth first: parents come before children
        p = parent_index.get(i)
        world[i] = local[i] if p is None else rot.multiply(world[p], local[i])
    correction, rest_notes = _rest_corrections(joints, parent_index, smpl_of)
    smpl_world = rot.identity((t, NUM_JOINTS))
    have = np.zeros(NUM_JOINTS, dtype=bool)
    for i, name in smpl_of.items():
        smpl_world[:, JOINT_INDEX[name]] = rot.multiply(world[i], correction[JOINT_INDEX[name]])
        have[JOINT_INDEX[name]] = True
    for j, p in enumerate(PARENTS):  # unmapped joints follow their parent
        if not have[j] and p >= 0:
            smpl_world[:, j] = smpl_world[:, p]
    q = rot.identity((t, NUM_JOINTS))
    q[:, 0] = smpl_world[:, 0]
    for j, p in enumerate(PARENTS):
        if p >= 0:
            q[:, j] = rot.multiply(rot.conjugate(smpl_world[:, p]), smpl_world[:, j])
    fps = 1.0 / bvh.FrameTime if bvh.FrameTime > 0 else 30.0
    unmapped = [JOINT_NAMES[j] for j in range(NUM_JOINTS) if not have[j]]
    notes = [f"unmapped joints kept at the T-pose relative to their parent: {', '.join(unmapped)}"] if unmapped else []
    notes += rest_notes
    up = "Y" if up_axis == "auto" else up_axis.upper()
    return Animation(_finish(q, path, up, keep_heading, "Y" if up_axis == "auto" else "", notes, up_key), fps, path,
                     notes)


def limb_corrections(rest: np.ndarray, present: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Per SMPL joint, the world rotation from its T-pose bone to a rest pose's: `rest` (24, 3) joint positions of
    the rest pose, `present` (24,) which of them the source has. The TPOSE_BONES limbs are measured (a bone within
    REST_TOLERANCE_DEG of the T-pose direction is taken as straight); every other joint, and a limb whose child is
    missing, takes its parent's (a hand follows its forearm). Returns (rotations (24, 4), "bone degrees" moved)."""
    corr = rot.identity((NUM_JOINTS,))
    moved = []
    for j, name in enumerate(JOINT_NAMES):
        if PARENTS[j] >= 0:
            corr[j] = corr[PARENTS[j]]
        if name not in TPOSE_BONES or not present[j] or not present[JOINT_INDEX[TPOSE_BONES[name][0]]]:
            continue
        d = rest[JOINT_INDEX[TPOSE_BONES[name][0]]] - rest[j]
        if np.linalg.norm(d) <= 1e-9:
            continue
        want = np.asarray(TPOSE_BONES[name][1], dtype=np.float64)
        angle = np.degrees(np.arccos(np.clip(np.dot(d, want) / np.linalg.norm(d), -1.0, 1.0)))
        corr[j] = rot.between(want, d) if angle > REST_TOLERANCE_DEG else rot.identity(())
        if angle > REST_TOLERANCE_DEG:
            moved.append(f"{name} {angle:.0f}")
    return corr, moved


def _rest_corrections(joints: list, parent_index: dict[int, int],
                      smpl_of: dict[int, str]) -> tuple[np.ndarray, list[str]]:
    """Per SMPL joint, the rotation from its T-pose bone to the BVH's rest bone (from the file's offsets): a BVH
    world rotation W (relative to the BVH rest) is the SMPL world rotation W * C. Joints whose bone is not in
    TPOSE_BONES take their parent's correction (a hand follows its forearm)."""
    n = len(joints)
    rest = np.zeros((n, 3))
    for i, j in enumerate(joints):  # depth first: parents before children; zero rotations at rest
        off = np.array([j.Offset.x, j.Offset.y, j.Offset.z], dtype=np.float64)
        rest[i] = off if i not in parent_index else rest[parent_index[i]] + off
    bvh_of = {name: i for i, name in smpl_of.items()}
    present = np.array([name in bvh_of for name in JOINT_NAMES])
    smpl_rest = np.array([rest[bvh_of[name]] if name in bvh_of else np.zeros(3) for name in JOINT_NAMES])
    corr, moved = limb_corrections(smpl_rest, present)
    notes = [f"rest pose is not a T-pose (bones off by degrees: {', '.join(moved)}); compensated from the file's "
             f"offsets"] if moved else []
    return corr, notes


def _check_bvh_text(path: str) -> None:
    """Structural checks before bvhio parses the file: its parser loops forever on a truncated file."""
    if not os.path.isfile(path):
        raise AnimationError(f"{path}: animation file not found")
    try:
        with open(path, encoding="utf-8", errors="strict") as fh:
            text = fh.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise AnimationError(f"{path}: not a readable BVH file ({exc})") from exc
    head, sep, motion = text.partition("MOTION")
    if not head.lstrip().startswith("HIERARCHY") or not sep:
        raise AnimationError(f"{path}: not a readable BVH file (needs a HIERARCHY and a MOTION section)")
    if head.count("{") != head.count("}") or head.count("{") == 0:
        raise AnimationError(f"{path}: not a readable BVH file (unbalanced braces in the hierarchy)")
    lines = [ln.split() for ln in motion.strip().splitlines() if ln.strip()]
    if len(lines) < 2 or lines[0][:1] != ["Frames:"] or lines[1][:2] != ["Frame", "Time:"]:
        raise AnimationError(f"{path}: not a readable BVH file (MOTION needs 'Frames:' and 'Frame Time:')")
    try:
        n = int(lines[0][1])
    except (IndexError, ValueError) as exc:
        raise AnimationError(f"{path}: not a readable BVH file (bad frame count)") from exc
    if n <= 0:
        raise AnimationError(f"{path}: the animation has zero frames")
    if len(lines) - 2 < n:
        raise AnimationError(f"{path}: not a readable BVH file ({n} frames declared, {len(lines) - 2} present)")
    channels = sum(int(ln.split()[1]) for ln in head.splitlines() if ln.split()[:1] == ["CHANNELS"])
    if any(len(ln) != channels for ln in lines[2:2 + n]):
        raise AnimationError(f"{path}: not a readable BVH file (a frame does not have {channels} values)")


def _open_npz(path: str):
    if not os.path.isfile(path):
        raise AnimationError(f"{path}: animation file not found")
    try:
        return np.load(path, allow_pickle=False)
    except Exception as exc:
        raise AnimationError(f"{path}: not a readable .npz file ({exc})") from exc


def load_animation(path: str, up_axis: str = "auto", keep_heading: bool = False,
                   bvh_joint_map: dict[str, str] | None = None, up_key: str = "") -> Animation:
    """Dispatch on the file: .bvh, AMASS .npz (has 'poses'), or a pose-set .npz (has 'rotations'). A body that does
    not stand upright with the up axis asked for stops with an error naming `up_key` (the caller's config key);
    asked for "auto", the other axis is taken when only it stands the body up."""
    ext = os.path.splitext(path)[1].lower()
    if ext == ".bvh":
        return load_bvh(path, bvh_joint_map, up_axis, keep_heading, up_key)
    if ext != ".npz":
        raise AnimationError(f"{path}: unsupported animation format {ext!r} (use .npz or .bvh)")
    with _open_npz(path) as data:
        keys = set(data.files)
    if "poses" in keys:
        return load_amass(path, up_axis, keep_heading, up_key)
    if "rotations" in keys:
        try:
            ps = load_pose_set(path)
        except PoseSetError as exc:
            raise AnimationError(str(exc)) from exc
        return Animation(ps.rotations, float(ps.meta.get("fps", 30.0)), path, [])
    raise AnimationError(f"{path}: neither an AMASS/SMPL file (key 'poses') nor a pose set (key 'rotations'); "
                         f"keys: {sorted(keys)}")


def save_amass(path: str, rotations: np.ndarray, fps: float, trans: np.ndarray | None = None,
               up_axis: str = "Z") -> None:
    """Write local rotations (T, 24, 4) in the AMASS/SMPL layout (Z-up root, as AMASS files are)."""
    q = np.array(rotations, dtype=np.float64, copy=True)
    if up_axis == "Z":
        q[:, 0] = rot.multiply(rot.conjugate(_z_up_to_y_up()), q[:, 0])
    aa = rot.to_rotvec(q).reshape(len(q), -1)
    t = np.zeros((len(q), 3)) if trans is None else np.asarray(trans, dtype=np.float64)
    tmp = path + ".partial.npz"
    np.savez(tmp, poses=aa, trans=t, mocap_framerate=np.float64(fps), betas=np.zeros(10), gender=np.asarray("neutral"))
    os.replace(tmp, path)
