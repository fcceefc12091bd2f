"""A pose set as a USD skeletal animation (UsdSkel): the mannequin's `Skeleton` (SMPL joint names, T-pose rest,
cm, Y-up) and a `SkelAnimation` bound to it with one time code per pose (time code i = pose i), the numbering of
the geometry cache. Unreal's ML Deformer can take it as the training animation next to the garment cache as the
target; Blender and usdview play it."""

from __future__ import annotations

import numpy as np

from poses.atomic import atomic_path
from poses.skeleton import JOINT_NAMES, PARENTS


def joint_paths() -> list[str]:
    """UsdSkel joint paths: each joint under its parent (`pelvis/spine1/spine2/...`)."""
    paths: list[str] = []
    for j, name in enumerate(JOINT_NAMES):
        p = PARENTS[j]
        paths.append(name if p < 0 else f"{paths[p]}/{name}")
    return paths


def _skeleton_stage(tmp: str, meters_per_unit: float, z_up: bool, frames: int, fps: float, paths: list[str],
                    names: list[str]):
    """A new stage holding /Root (SkelRoot) and /Root/Skeleton with `paths` / `names`, time codes 0..frames-1."""
    from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt

    layer = Sdf.Layer.CreateNew(tmp, args={"format": "usda"} if tmp.endswith(".usd") else {})
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if z_up else UsdGeom.Tokens.y)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(max(0, frames - 1))
    stage.SetTimeCodesPerSecond(fps)
    root = UsdSkel.Root.Define(stage, "/Root")
    stage.SetDefaultPrim(root.GetPrim())
    skel = UsdSkel.Skeleton.Define(stage, "/Root/Skeleton")
    skel.CreateJointsAttr(Vt.TokenArray(paths))
    skel.CreateJointNamesAttr(Vt.TokenArray(names))
    return layer, stage, skel


def write_skel_animation(path: str, rotations: np.ndarray, tpose_joints: np.ndarray, offsets: np.ndarray,
                         fps: float = 24.0) -> str:
    """rotations (N, J, 4) local (x, y, z, w); tpose_joints (J, 3) world T-pose positions (cm); offsets (J, 3)
    from each parent in the T-pose. Written atomically."""
    from pxr import Gf, UsdSkel, Vt

    rotations = np.asarray(rotations, dtype=np.float64)
    n, j = rotations.shape[:2]
    joints = joint_paths()
    with atomic_path(path) as tmp:
        layer, stage, skel = _skeleton_stage(tmp, 0.01, False, n, fps, joints, list(JOINT_NAMES))
        world = [Gf.Matrix4d(1.0).SetTranslate(Gf.Vec3d(*map(float, p))) for p in tpose_joints]
        local = [Gf.Matrix4d(1.0).SetTranslate(Gf.Vec3d(*map(float, o))) for o in offsets]
        skel.CreateBindTransformsAttr(Vt.Matrix4dArray(world))
        skel.CreateRestTransformsAttr(Vt.Matrix4dArray(local))
        anim = UsdSkel.Animation.Define(stage, "/Root/Skeleton/Poses")
        anim.CreateJointsAttr(Vt.TokenArray(joints))
        anim.CreateTranslationsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, o)) for o in offsets]))
        anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1.0, 1.0, 1.0)] * j))
        rot_attr = anim.CreateRotationsAttr()
        for i in range(n):
            rot_attr.Set(Vt.QuatfArray([Gf.Quatf(float(q[3]), float(q[0]), float(q[1]), float(q[2]))
                                        for q in rotations[i]]), float(i))
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
        layer.Save()
        del stage
    return path


def project_joint_matrices(rotations: np.ndarray, character, retarget) -> np.ndarray:
    """Per pose, each of the user's joints' joint-to-world matrix in the project frame (cm, Y-up) (N, U, 4, 4),
    column vectors: the pose-space skinning matrix of the joint it follows, applied to its bind matrix. A held
    joint keeps its bind offset from that joint, as it does in the simulation."""
    s = character.skinning_matrices(np.asarray(rotations, dtype=np.float64).reshape(-1, 24, 4))  # (N, 24, 3, 4)
    sk = np.tile(np.eye(4), (len(s), 24, 1, 1))
    sk[:, :, :3, :] = s
    return sk[:, retarget.follows] @ retarget.bind_world[None]


def user_joint_matrices(rotations: np.ndarray, character, retarget) -> np.ndarray:
    """project_joint_matrices in the character file's own coordinates and units (N, U, 4, 4)."""
    g = project_joint_matrices(rotations, character, retarget)
    frame = retarget.file_frame
    to_cm = np.cbrt(abs(np.linalg.det(frame[:3, :3])))
    joint_units = np.diag([to_cm, to_cm, to_cm, 1.0])  # bind_world keeps joint axes unit length
    return np.linalg.inv(frame)[None, None] @ g @ joint_units


def write_user_skel_animation(path: str, rotations: np.ndarray, character, retarget, fps: float = 24.0) -> str:
    """A pose set as a SkelAnimation on the user's own skeleton (its joint names, bind pose, units and up axis),
    frame i = pose i: what Unreal's ML Deformer takes as the training animation of an imported character."""
    from pxr import Gf, UsdSkel, Vt

    world = user_joint_matrices(rotations, character, retarget)
    n, u = world.shape[:2]
    par = retarget.parents
    local = world.copy()
    has = par >= 0
    local[:, has] = np.linalg.inv(world[:, par[has]]) @ world[:, has]
    frame = retarget.file_frame
    up = np.linalg.inv(frame[:3, :3]) @ np.array([0.0, 1.0, 0.0])
    to_cm = np.cbrt(abs(np.linalg.det(frame[:3, :3])))
    paths: list[str] = []
    for j, name in enumerate(retarget.joint_names):
        paths.append(name if par[j] < 0 else f"{paths[par[j]]}/{name}")
    gf = lambda m: Gf.Matrix4d(*np.asarray(m, dtype=np.float64).T.ravel().tolist())
    bind = user_joint_matrices(character.bind_rotations[None], character, retarget)[0]
    with atomic_path(path) as tmp:
        layer, stage, skel = _skeleton_stage(tmp, to_cm / 100.0, abs(up[2]) > 0.5, n, fps, paths,
                                             list(retarget.joint_names))
        skel.CreateBindTransformsAttr(Vt.Matrix4dArray([gf(m) for m in bind]))
        rest = bind.copy()
        rest[has] = np.linalg.inv(bind[par[has]]) @ bind[has]
        skel.CreateRestTransformsAttr(Vt.Matrix4dArray([gf(m) for m in rest]))
        anim = UsdSkel.Animation.Define(stage, "/Root/Skeleton/Poses")
        anim.CreateJointsAttr(Vt.TokenArray(paths))
        t_attr, r_attr, s_attr = anim.CreateTranslationsAttr(), anim.CreateRotationsAttr(), anim.CreateScalesAttr()
        for i in range(n):
            t, r, s = UsdSkel.DecomposeTransforms(Vt.Matrix4dArray([gf(m) for m in local[i]]))
            t_attr.Set(t, float(i))
            r_attr.Set(r, float(i))
            s_attr.Set(s, float(i))
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
        layer.Save()
        del stage
    return path
