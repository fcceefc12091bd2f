"""export-unreal's own part (issue 42): the joint matrices and garment it hands to Blender's exporters. What Blender,
assimp and the Alembic importer read back from the files is tests/clients/test_unreal_export.py (make test-clients)."""

import numpy as np
import pytest
from test_train import make_cache

from pipeline.caches.unreal_export import cache_frames, joint_frames, unreal_paths
from pipeline.cli import main
from poses import rotations as rot
from poses.skeleton import PARENTS
from sim.character import Character


def test_the_mannequins_joint_frames_are_the_pose_sets():
    """Each joint's matrix sits at its FK position, and its rotation relative to its parent's is the pose's own
    local rotation (the mannequin's joint axes are the T-pose's): what an FBX reader finds as local rotation keys.
    Fails when the frames are the T-pose maps of FK (rotation | translation of the skin, not of the joint)."""
    ch = Character()
    q = rot.canonical(np.random.default_rng(0).normal(size=(3, 24, 4)))
    names, parents, bind, world = joint_frames(q, ch)
    assert len(names) == 24 and list(parents) == list(PARENTS) and world.shape == (3, 24, 4, 4)
    assert np.abs(world[..., :3, 3] - ch.fk(q).position).max() < 1e-9
    has = parents >= 0
    local = np.linalg.inv(world[:, parents[has]]) @ world[:, has]
    assert np.abs(local[..., :3, :3] - rot.to_matrix(q[:, has])).max() < 1e-9
    assert np.abs(bind[:, :3, 3] - ch.fk(ch.bind_rotations[None]).position[0]).max() < 1e-9


def test_cache_frames_are_the_garment_in_file_order(tmp_path):
    """The garment goes to the Alembic in the garment file's numbering (the skeletal mesh's), its name the cache's."""
    from meshes import grid_mesh

    index = np.arange(64)[::-1].copy()
    _, faces = grid_mesh(7)
    make_cache(tmp_path / "c.h5", n_random=6, n_keys=2, file_order=(index, faces))
    d = cache_frames(str(tmp_path / "c.h5"), "random", 30.0)
    import h5py

    with h5py.File(tmp_path / "c.h5") as f:
        v = f["sets/random/vertices"][...]
    assert np.array_equal(d["vertices"], v[:, index].astype(np.float32)) and float(d["fps"]) == 30.0
    assert d["world"].shape == (6, 24, 4, 4)
    fbx, abc = unreal_paths(str(tmp_path), "x")
    assert fbx != abc and fbx.endswith("x_anim.fbx") and abc.endswith("x_garment_cache.abc")


def test_without_bpy_the_command_says_what_to_install(tmp_path, monkeypatch, capsys):
    make_cache(tmp_path / "c.h5", n_random=4, n_keys=2)
    monkeypatch.setenv("CLOTHGEN_BPY_PYTHON", str(tmp_path / "no-python"))
    assert main(["export-unreal", str(tmp_path / "c.h5"), "--out", str(tmp_path / "ue")]) == 2
    err = capsys.readouterr().err
    assert "needs a Python with `bpy`" in err and "make clients-env" in err and "Traceback" not in err
    assert not (tmp_path / "ue").exists() or not any((tmp_path / "ue").iterdir())
    assert main(["export-unreal", str(tmp_path / "c.h5"), "--out", str(tmp_path / "ue"), "--set", "nope"]) == 2
    assert "no pose set 'nope'" in capsys.readouterr().err


@pytest.mark.parametrize("fps", ["0", "-3"])
def test_bad_fps(tmp_path, fps, capsys):
    assert main(["export-unreal", str(tmp_path / "c.h5"), "--out", str(tmp_path / "ue"), "--fps", fps]) == 2
    assert "--fps must be positive" in capsys.readouterr().err


def test_an_imported_characters_frames_are_on_its_own_skeleton():
    """A cache made on an imported character exports on the character's own joints (here the mannequin written
    with Unreal's names): names in the file's order, each mapped joint where FK puts its pose-space joint, and a
    held joint (no map: the mannequin's left_hand, kept under its SMPL name) keeping its bind offset from the joint it follows."""
    from pipeline.caches.character_export import mannequin_asset
    from poses.joint_map import resolve_joint_map
    from poses.skeleton import JOINT_INDEX
    from sim.imported_character import import_character

    asset = mannequin_asset(Character(), sections=6, max_edge_cm=8.0, names="unreal")
    mapping, _ = resolve_joint_map(asset.joint_names)
    imp = import_character(asset, asset.meshes["body"], mapping)
    q = rot.canonical(np.random.default_rng(1).normal(0, 0.3, size=(2, 24, 4)))
    names, parents, bind, world = joint_frames(q, imp.character, imp.retarget)
    assert names == list(asset.joint_names) and "upperarm_l" in names
    pos = imp.character.fk(q).position
    for user, smpl in mapping.items():
        assert np.abs(world[:, names.index(user), :3, 3] - pos[:, JOINT_INDEX[smpl]]).max() < 1e-6, user
    assert np.abs(bind[:, :3, 3] - asset.joint_positions).max() < 1e-6  # the file's own bind pose
    held = names.index("left_hand")
    assert "left_hand" in imp.held
    follows = parents[held]
    offset = np.linalg.inv(bind[follows]) @ bind[held]
    assert np.abs(np.linalg.inv(world[:, follows]) @ world[:, held] - offset).max() < 1e-6
