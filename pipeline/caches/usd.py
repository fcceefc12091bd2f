"""USD geometry cache: the garment as one UsdGeom.Mesh with a time sample per pose, the body capsules posed at the
same time codes, so the file plays as an animation in usdview, Blender or Unreal. Centimetres, Y-up.

Written to `<name>.partial.usdc` and renamed when complete.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import numpy as np

from poses import rotations as rot
from sim.proxies import capsule_frame


def write_usd_cache(path: str, faces: np.ndarray, rest_vertices: np.ndarray, num_poses: int,
                    pose_vertices: Callable[[int, int], np.ndarray],
                    proxy_segments: Callable[[int, int], tuple[np.ndarray, np.ndarray]],
                    proxy_names: list[str], proxy_radius: np.ndarray, ok: np.ndarray,
                    chunk: int = 64, fps: float = 24.0, progress: Callable[[int], None] | None = None,
                    attributes: dict[str, str] | None = None) -> str:
    """Write the cache; `pose_vertices(i0, i1)` gives (n, V, 3) settled vertices, `proxy_segments(i0, i1)` gives
    capsule end points (n, C, 3) twice; both are read lazily in chunks so big sets never sit in memory whole."""
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    root_name, ext = os.path.splitext(path)
    partial = f"{root_name}.partial{ext or '.usdc'}"
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    if os.path.exists(partial):
        os.remove(partial)
    layer = Sdf.Layer.CreateNew(partial)
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(max(num_poses - 1, 0))
    stage.SetTimeCodesPerSecond(fps)
    root = UsdGeom.Xform.Define(stage, "/Root")
    stage.SetDefaultPrim(root.GetPrim())
    mesh = UsdGeom.Mesh.Define(stage, "/Root/Garment")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(faces)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(np.asarray(faces, dtype=np.int32).ravel().tolist()))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(True)
    UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("rest", Sdf.ValueTypeNames.Point3fArray,
                                            UsdGeom.Tokens.vertex).Set(
        Vt.Vec3fArray.FromNumpy(np.asarray(rest_vertices, dtype=np.float32)))
    points = mesh.CreatePointsAttr()
    extent = mesh.CreateExtentAttr()
    ok_attr = mesh.GetPrim().CreateAttribute("clothgen:ok", Sdf.ValueTypeNames.Bool)
    for key, value in (attributes or {}).items():  # e.g. clothgen:mode = preview (another vertex count)
        mesh.GetPrim().CreateAttribute(key, Sdf.ValueTypeNames.String).Set(value)
    UsdGeom.Scope.Define(stage, "/Root/Body")
    caps = []
    for name, r in zip(proxy_names, proxy_radius):
        c = UsdGeom.Capsule.Define(stage, f"/Root/Body/{name}")
        c.CreateAxisAttr(UsdGeom.Tokens.z)
        c.CreateRadiusAttr(float(r))
        caps.append((c, c.AddTransformOp(), c.CreateHeightAttr()))
    for i0 in range(0, num_poses, chunk):
        i1 = min(num_poses, i0 + chunk)
        verts = np.asarray(pose_vertices(i0, i1), dtype=np.float32)
        pa, pb = proxy_segments(i0, i1)
        for k in range(i1 - i0):
            t = Usd.TimeCode(i0 + k)
            v = verts[k]
            points.Set(Vt.Vec3fArray.FromNumpy(v), t)
            extent.Set(Vt.Vec3fArray([Gf.Vec3f(*v.min(0).tolist()), Gf.Vec3f(*v.max(0).tolist())]), t)
            ok_attr.Set(bool(ok[i0 + k]), t)
            for c_idx, (_, op, height) in enumerate(caps):
                a, b = pa[k, c_idx], pb[k, c_idx]
                op.Set(Gf.Matrix4d(*capsule_frame(a, b).ravel().tolist()), t)
                height.Set(float(np.linalg.norm(b - a)), t)
        if progress is not None:
            progress(i1 - i0)
    layer.Save()
    del stage
    os.replace(partial, path)
    return path


def proxy_segment_reader(character, bone_rotations: Callable[[int, int], np.ndarray]) -> Callable:
    """Adapter: pose rotations in chunks -> posed capsule end points."""
    def read(i0: int, i1: int) -> tuple[np.ndarray, np.ndarray]:
        pa, pb, _ = character.posed_proxies(rot.normalize(bone_rotations(i0, i1)))
        return pa, pb
    return read

