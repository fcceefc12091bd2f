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


def write_skel_animation(path: str, rotations: np.ndarray, tpose_joints: np.ndarray, offsets: np.ndarray,
                         fps: float = 30.0) -> str:
    """rotations (N, J, 4) local (x, y, z, w); tpose_joints (J, 3) world T-pose positions (cm); offsets (J, 3)
    from each parent in the T-pose. Written atomically."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

    rotations = np.asarray(rotations, dtype=np.float64)
    n, j = rotations.shape[:2]
    joints = joint_paths()
    with atomic_path(path) as tmp:
        layer = Sdf.Layer.CreateNew(tmp)
        stage = Usd.Stage.Open(layer)
        UsdGeom.SetStageMetersPerUnit(stage, 0.01)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        stage.SetStartTimeCode(0)
        stage.SetEndTimeCode(max(0, n - 1))
        stage.SetTimeCodesPerSecond(fps)
        root = UsdSkel.Root.Define(stage, "/Root")
        stage.SetDefaultPrim(root.GetPrim())
        skel = UsdSkel.Skeleton.Define(stage, "/Root/Skeleton")
        skel.CreateJointsAttr(Vt.TokenArray(joints))
        skel.CreateJointNamesAttr(Vt.TokenArray(list(JOINT_NAMES)))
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
