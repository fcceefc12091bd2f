"""Run by Blender's Python (the `bpy` module, .venv-clients), not by clothgen: the pose set as an FBX skeletal
animation and the garment as an Alembic geometry cache, written by Blender's own exporters (issue 42).

    python unreal_bpy.py frames.npz out.fbx out.abc

frames.npz (pipeline/caches/unreal_export.py): joint_names, parents, bind_world (J, 4, 4) and world (F, J, 4, 4)
joint-to-world matrices, garment_name, faces, vertices (F, V, 3) and fps; cm, Y-up. Blender works Z-up: (x, y, z)
-> (x, -z, y), with 1 unit = 1 cm (unit scale 0.01), so FBX (apply_unit_scale) and Alembic carry centimetres. Frame
i = pose i, from frame 0 in both files. The garment's frames reach the Alembic exporter through a Mesh Cache
modifier reading a PC2 point cache (one float32 block per frame), not one shape key per frame.
"""

from __future__ import annotations

import os
import struct
import sys

import bpy
import numpy as np
from mathutils import Matrix

Y_UP_TO_Z_UP = np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])


def _blender(m: np.ndarray) -> np.ndarray:
    """Joint matrices (..., 4, 4) from the project frame (Y-up) into Blender's (Z-up): the axes turn with it."""
    return Y_UP_TO_Z_UP @ m


def _points(v: np.ndarray) -> np.ndarray:
    return np.stack([v[..., 0], -v[..., 2], v[..., 1]], axis=-1)


def _armature(names, parents, bind: np.ndarray):
    data = bpy.data.armatures.new("Armature")
    obj = bpy.data.objects.new("Armature", data)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    bones = []
    for j, name in enumerate(names):
        b = data.edit_bones.new(str(name))
        b.head = (0.0, 0.0, 0.0)
        b.tail = (0.0, 5.0, 0.0)  # 5 cm along the joint's own Y axis: the bone's axes are the joint's
        b.matrix = Matrix(bind[j].tolist())
        if parents[j] >= 0:
            b.parent = bones[parents[j]]
        b.use_connect = False
        bones.append(b)
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def _animate(obj, names, parents, bind: np.ndarray, world: np.ndarray) -> None:
    """Keys every bone's location and rotation at every frame: matrix_basis = rest_local^-1 @ pose_local, the pose
    relative to the bone's rest in its parent's space (Blender's pose = parent pose @ rest_local @ basis)."""
    n, j = world.shape[:2]
    par = np.asarray(parents)
    has = par >= 0
    rest_local, pose_local = bind.copy(), world.copy()
    rest_local[has] = np.linalg.inv(bind[par[has]]) @ bind[has]
    pose_local[:, has] = np.linalg.inv(world[:, par[has]]) @ world[:, has]
    basis = np.linalg.inv(rest_local)[None] @ pose_local  # (F, J, 4, 4)
    action = bpy.data.actions.new("poses")
    obj.animation_data_create().action = action
    # frame -1 holds the rest (the bind pose): the exporter writes the joints' default transforms from the current
    # frame, and FBX readers take those as the skeleton's rest; the animation is baked from frame 0 on
    ident = np.tile(np.eye(4), (1, j, 1, 1))
    basis = np.concatenate([ident, basis])
    frames = np.arange(-1, n, dtype=np.float64)
    n += 1
    for k, name in enumerate(names):
        pb = obj.pose.bones[str(name)]
        pb.rotation_mode = "QUATERNION"
        quats = np.array([Matrix(basis[i, k, :3, :3].tolist()).to_quaternion()[:] for i in range(n)])
        for i in range(1, n):  # the shorter way round: no flips between keys
            if np.dot(quats[i], quats[i - 1]) < 0:
                quats[i] = -quats[i]
        for path, values in (("location", basis[:, k, :3, 3]), ("rotation_quaternion", quats)):
            for c in range(values.shape[1]):
                fc = action.fcurves.new(f'pose.bones["{name}"].{path}', index=c, action_group=str(name))
                fc.keyframe_points.add(n)
                fc.keyframe_points.foreach_set("co", np.stack([frames, values[:, c]], axis=1).ravel().tolist())
                for kp in fc.keyframe_points:
                    kp.interpolation = "LINEAR"


def _write_pc2(path: str, points: np.ndarray) -> None:
    n, v = points.shape[:2]
    with open(path, "wb") as f:
        f.write(struct.pack("<12siiffi", b"POINTCACHE2\0", 1, v, 0.0, 1.0, n))
        f.write(np.ascontiguousarray(points, dtype="<f4").tobytes())


def _garment(name: str, faces: np.ndarray, vertices: np.ndarray, pc2: str):
    pts = _points(vertices)
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(pts[0].tolist(), [], np.asarray(faces).tolist())
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    _write_pc2(pc2, pts)
    mod = obj.modifiers.new("clothgen_frames", "MESH_CACHE")
    mod.cache_format = "PC2"
    mod.filepath = pc2
    mod.frame_start = 0.0
    mod.forward_axis, mod.up_axis = "POS_Y", "POS_Z"  # the points are Blender's already
    return obj


def main(src: str, fbx: str, abc: str) -> None:
    d = np.load(src, allow_pickle=False)
    names, parents = [str(x) for x in d["joint_names"]], d["parents"]
    bind, world = _blender(d["bind_world"]), _blender(d["world"])
    n = len(world)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.unit_settings.system = "METRIC"
    scene.unit_settings.scale_length = 0.01  # 1 unit = 1 cm
    scene.render.fps = round(float(d["fps"]))
    scene.frame_start, scene.frame_end = 0, n - 1
    bpy.context.preferences.edit.use_negative_frames = True
    arm = _armature(names, parents, bind)
    _animate(arm, names, parents, bind, world)
    scene.frame_set(-1)  # the bind pose: see _animate
    bpy.ops.object.select_all(action="DESELECT")
    arm.select_set(True)
    bpy.ops.export_scene.fbx(filepath=fbx, use_selection=True, object_types={"ARMATURE"}, add_leaf_bones=False,
                             bake_anim=True, bake_anim_use_all_actions=False, bake_anim_use_nla_strips=False,
                             bake_anim_force_startend_keying=True, bake_anim_simplify_factor=0.0,
                             apply_unit_scale=True, apply_scale_options="FBX_SCALE_NONE", primary_bone_axis="Y",
                             secondary_bone_axis="X", axis_forward="-Z", axis_up="Y")
    pc2 = abc + ".pc2"
    garment = _garment(str(d["garment_name"]), d["faces"], d["vertices"], pc2)
    bpy.ops.object.select_all(action="DESELECT")
    garment.select_set(True)
    bpy.context.view_layer.objects.active = garment
    bpy.ops.wm.alembic_export(filepath=abc, start=0, end=n - 1, selected=True, uvs=False, normals=False,
                              face_sets=False, global_scale=1.0, evaluation_mode="RENDER")
    os.remove(pc2)


if __name__ == "__main__":
    main(*sys.argv[1:4])
