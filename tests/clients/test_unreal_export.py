"""The FBX animation and Alembic geometry cache of `clothgen export-unreal` (issue 42), read back by readers that
did not write them: Blender's importers here, and the Alembic project's own `abcecho` and assimp when they are
installed (the Makefile installs Debian's). Run by `make test-clients` on the cache it makes
(CLOTHGEN_CLIENT_CACHE) with CLOTHGEN_UNREAL_DIR: the folder export-unreal wrote, with frames.npz beside the files
(--keep-frames: the joint matrices and garment the exporters were given)."""

import glob
import os
import re
import shutil
import subprocess

import h5py
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

CACHE = os.environ.get("CLOTHGEN_CLIENT_CACHE", "")
FOLDER = os.environ.get("CLOTHGEN_UNREAL_DIR", "")
pytestmark = pytest.mark.skipif(not (os.path.isfile(CACHE) and os.path.isdir(FOLDER)),
                                reason="CLOTHGEN_CLIENT_CACHE / CLOTHGEN_UNREAL_DIR name no export")
TOLERANCE_CM = 0.01
Z_UP = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # the project frame (Y-up) -> Blender's (Z-up)


def _files() -> tuple[str, str]:
    (fbx,) = glob.glob(os.path.join(FOLDER, "*_anim.fbx"))
    (abc,) = glob.glob(os.path.join(FOLDER, "*_garment_cache.abc"))
    return fbx, abc


def _hdf5_vertices() -> np.ndarray:
    with h5py.File(CACHE) as f:
        v = f["sets/random/vertices"][...]
        index = f["garment/source_index"][...] if "garment/source_index" in f else None
    return v if index is None else v[:, index]


def _frames_checked(n: int) -> list[int]:
    return sorted({0, n // 2, n - 1})


def test_the_alembic_cache_holds_every_pose_in_centimetres_frame_i_pose_i():
    _, abc = _files()
    verts = _hdf5_vertices()
    n = len(verts)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.wm.alembic_import(filepath=abc, set_frame_range=True) == {"FINISHED"}
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end) == (0, n - 1)  # starts at frame 0, one frame per pose
    (obj,) = [o for o in bpy.data.objects if o.type == "MESH"]
    with h5py.File(CACHE) as f:
        assert obj.name == f["garment"].attrs["name"]  # the mesh is named as the garment
    for frame in _frames_checked(n):
        scene.frame_set(frame)
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mesh = ev.to_mesh()
        co = np.empty(len(mesh.vertices) * 3)
        mesh.vertices.foreach_get("co", co)
        ev.to_mesh_clear()
        m = np.array(obj.matrix_world)
        got = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
        assert got.shape == verts[frame].shape  # vertex count and order
        assert np.abs(got - verts[frame] @ Z_UP.T).max() < TOLERANCE_CM, frame


def test_the_fbx_animation_moves_every_joint_as_the_pose_set_does():
    """Joint positions (cm) at the first, middle and last frame, and each joint's rotation from its bind pose,
    as Blender's FBX importer reads them back, against the joint matrices the export was given."""
    fbx, _ = _files()
    d = np.load(os.path.join(FOLDER, "frames.npz"))
    names, world, bind = [str(x) for x in d["joint_names"]], d["world"], d["bind_world"]
    n = len(world)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    # the file's own times: Blender's importer shifts an animation by anim_offset (default 1 frame)
    assert bpy.ops.import_scene.fbx(filepath=fbx, anim_offset=0.0) == {"FINISHED"}
    (arm,) = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert sorted(b.name for b in arm.data.bones) == sorted(names)
    action = arm.animation_data.action
    assert tuple(round(x) for x in action.frame_range) == (0, n - 1)
    scene = bpy.context.scene
    scale = 1.0 / bpy.context.scene.unit_settings.scale_length / 0.01  # the scene's units -> cm
    rest = {}
    for frame in [None, *_frames_checked(n)]:
        if frame is None:  # the bind pose: the armature at rest
            arm.data.pose_position = "REST"
        else:
            arm.data.pose_position = "POSE"
            scene.frame_set(frame)
        bpy.context.view_layer.update()
        for j, name in enumerate(names):
            m = np.array(arm.matrix_world @ arm.pose.bones[name].matrix)
            pos = m[:3, 3] * scale
            r = m[:3, :3] / np.linalg.norm(m[:3, :3], axis=0, keepdims=True)
            want = (bind if frame is None else world[frame])[j]
            assert np.abs(pos - Z_UP @ want[:3, 3]).max() < TOLERANCE_CM, (frame, name)
            if frame is None:
                rest[name] = r
                continue
            turn_got = r @ rest[name].T  # the joint's rotation from its bind pose, whatever the bone axes
            turn_want = Z_UP @ want[:3, :3] @ np.linalg.inv(bind[j][:3, :3]) @ Z_UP.T
            assert np.abs(turn_got - turn_want).max() < 1e-4, (frame, name)


@pytest.mark.skipif(shutil.which("abcecho") is None, reason="the Alembic project's tools (abcecho) are not installed: "
                                                             "Debian 12's `alembic` package is SQLAlchemy's")
def test_the_alembic_project_reads_the_cache():
    _, abc = _files()
    n = len(_hdf5_vertices())
    out = subprocess.run(["abcecho", abc], capture_output=True, text=True, check=True).stdout
    samples = [int(x) for x in re.findall(r"(\d+) samples", out)]
    assert samples and max(samples) == n, out[-2000:]


@pytest.mark.skipif(shutil.which("assimp") is None, reason="assimp (Debian's assimp-utils) is not installed")
def test_assimp_reads_the_pose_sets_rotations_frame_i_at_time_i(tmp_path):
    """assimp's FBX reader (not Blender's): one animation, a key per pose at times 0 .. n-1, and every joint's
    local rotation key the pose set's own rotation of that joint (the mannequin's joint frames are the T-pose's
    axes, so local rotation = the pose's), at the first, middle and last pose."""
    fbx, _ = _files()
    with h5py.File(CACHE) as f:
        rotations = f["sets/random/rotations"][...]  # (N, 24, 4) x, y, z, w
        names = [n.decode() if isinstance(n, bytes) else str(n) for n in f["skeleton/joint_names"][...]]
        parents = f["skeleton/parents"][...]
    if [str(x) for x in np.load(os.path.join(FOLDER, "frames.npz"))["joint_names"]] != names:
        pytest.skip("a cache made on an imported character: the FBX has the character's own joints and frames")
    xml = tmp_path / "dump.xml"
    subprocess.run(["assimp", "dump", fbx, str(xml)], capture_output=True, text=True, check=True)
    text = xml.read_text()
    assert len(re.findall(r"<Animation name=", text)) == 1
    n = len(rotations)
    for j, name in enumerate(names):
        if parents[j] < 0:
            continue  # the root hangs under the armature's axis conversion
        block = re.search(rf'<NodeAnim node="{name}">(.*?)</NodeAnim>', text, re.DOTALL).group(1)
        keys = re.search(r"<RotationKeyList num=\"(\d+)\">(.*?)</RotationKeyList>", block, re.DOTALL)
        assert int(keys.group(1)) == n, name
        found = re.findall(r'<RotationKey time="([^"]+)">\s*([^<]+)</RotationKey>', keys.group(2))
        assert [round(float(t)) for t, _ in found] == list(range(n)), name
        for frame in _frames_checked(n):
            got = np.array(found[frame][1].split(), dtype=float)
            want = rotations[frame, j]
            assert min(np.abs(got - want).max(), np.abs(got + want).max()) < 1e-4, (name, frame, got, want)
