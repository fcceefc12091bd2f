"""A skinned character made by Blender, not by us (issue 16): run with Blender's Python module (`bpy`, in
.venv-clients) by `make test-clients`; writes a GLB through Blender's own glTF exporter for
tests/test_character_import.py::test_a_character_exported_by_blender (the main environment reads it).

    python blender_character.py SPEC.json OUT.glb

SPEC (pipeline.caches.character_export.mannequin_spec) gives bones and capsules as numbers; Blender builds the
armature (Mixamo names, A-pose; Blender: Z-up, metres, facing -Y), the body (the capsules as Blender primitives,
voxel-remeshed into one skin), its skin weights (Blender's automatic bone-heat weights) and the file (Blender's glTF
exporter). The garment is the project's default shirt, which fits the mannequin's proportions."""

import json
import sys

import bpy
from mathutils import Vector

def to_blender(p):
    """The spec's cm, Y-up, facing +Z -> Blender's metres, Z-up, facing -Y."""
    x, y, z = p
    return Vector((x, -z, y)) / 100.0


def main(spec_path, out):
    with open(spec_path) as fh:
        spec = json.load(fh)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = bpy.data.armatures.new("Armature")
    rig = bpy.data.objects.new("Armature", arm)
    bpy.context.scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    for bone in spec["bones"]:
        b = arm.edit_bones.new(bone["name"])
        b.head, b.tail = to_blender(bone["head"]), to_blender(bone["tail"])
        b.head_radius = b.tail_radius = 0.04
        b.envelope_distance = 0.06
        if bone["parent"]:
            b.parent = arm.edit_bones[bone["parent"]]
    bpy.ops.object.mode_set(mode="OBJECT")
    parts = []
    for cap in spec["capsules"]:  # the body: the spec's capsules, as Blender primitives
        h, t, r = to_blender(cap["a"]), to_blender(cap["b"]), cap["radius"] / 100.0
        if (t - h).length > 1e-4:
            bpy.ops.mesh.primitive_cylinder_add(vertices=32, radius=r, depth=(t - h).length, location=(h + t) / 2)
            cyl = bpy.context.object
            cyl.rotation_mode = "QUATERNION"
            cyl.rotation_quaternion = Vector((0, 0, 1)).rotation_difference(t - h)
            parts.append(cyl)
        for end in (h, t):
            bpy.ops.mesh.primitive_uv_sphere_add(segments=32, ring_count=16, radius=r, location=end)
            parts.append(bpy.context.object)
    bpy.ops.object.select_all(action="DESELECT")
    for p in parts:
        p.select_set(True)
    bpy.context.view_layer.objects.active = parts[0]
    bpy.ops.object.join()
    body = bpy.context.object
    body.name = "Body"
    bpy.ops.object.transform_apply(location=True, rotation=True, scale=True)
    remesh = body.modifiers.new("skin", "REMESH")  # one closed skin instead of overlapping parts
    remesh.mode, remesh.voxel_size = "VOXEL", 0.015
    bpy.ops.object.modifier_apply(modifier=remesh.name)
    body.select_set(True)
    rig.select_set(True)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.parent_set(type="ARMATURE_AUTO")  # Blender's bone-heat weights
    bpy.ops.object.select_all(action="DESELECT")
    bpy.ops.export_scene.gltf(filepath=out, export_format="GLB", export_skins=True, export_yup=True,
                              export_animations=False, export_apply=False)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
