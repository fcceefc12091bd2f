"""Bring-your-own character (issue 16): glTF / UsdSkel reading, joint-name maps, fitted colliders, bad inputs."""

import os

import numpy as np
import pytest

from pipeline.caches.character_export import mannequin_asset, write_character
from pipeline.config import load_config, validate
from pipeline.errors import UserError
from poses.skeleton import JOINT_INDEX, JOINT_NAMES
from sim.character import Character
from sim.character_file import CharacterFileError, SkinnedAsset, SkinnedMesh, read_character
from sim.collider_fit import fit_colliders
from sim.imported_character import collapse_weights, import_character
from poses.joint_map import MIXAMO, JointMapError, resolve_joint_map
from sim.skinning import SkinWeights


@pytest.fixture(scope="module")
def mannequin():
    ch = Character()
    rng = np.random.default_rng(0)
    gv = rng.normal(size=(30, 3)) * 5 + [0, 120, 0]  # a stand-in garment: weights are what is checked
    gf = np.array([[i, i + 1, i + 2] for i in range(28)])
    idx = rng.integers(0, 20, size=(30, 4))
    w = rng.random((30, 4))
    w /= w.sum(axis=1, keepdims=True)
    return ch, mannequin_asset(ch, gv, gf, SkinWeights(idx.astype(np.int32), w), names="unreal")


@pytest.mark.parametrize("suffix", [".glb", ".gltf", ".usda"])
def test_mannequin_round_trips_through_the_file(mannequin, tmp_path, suffix):
    ch, asset = mannequin
    path = str(tmp_path / f"mannequin{suffix}")
    write_character(asset, path)
    back = read_character(path)
    order = [asset.joint_names.index(n) for n in back.joint_names]
    assert np.abs(back.joint_positions - asset.joint_positions[order]).max() < 1e-4
    mapping, preset = resolve_joint_map(back.joint_names)
    assert preset == "unreal" and mapping["upperarm_l"] == "left_shoulder" and len(mapping) == 22
    imp = import_character(back, back.mesh("", "body", "garment"), mapping)
    assert len(imp.character.proxies) == len(ch.proxies) and not imp.fits  # the file's colliders, in T-pose space
    for got, true in zip(imp.character.proxies, ch.proxies):
        assert got.bone == true.bone and abs(got.radius - true.radius) < 1e-4
        assert np.abs(np.subtract(got.a, true.a)).max() < 1e-3 and np.abs(np.subtract(got.b, true.b)).max() < 1e-3
    assert imp.missing == ("left_hand", "right_hand")  # the export keeps their SMPL names: no Unreal entry
    present = [j for j, n in enumerate(JOINT_NAMES) if n not in imp.missing]
    assert np.abs(imp.character.tpose_joints[present] - ch.tpose_joints[present]).max() < 1e-4
    assert np.abs(imp.character.bind_rotations - ch.bind_rotations).max() < 1e-6
    any_note = " ".join(imp.notes)
    assert "left_shoulder 50" in any_note  # the A-pose was recognised and straightened into the T-pose
    g = back.mesh("garment", "garment")
    assert len(g.vertices) == 30 and np.abs(g.vertices - asset.meshes["garment"].vertices).max() < 1e-4
    idx, w = imp.collapse_weights(g)
    dense = lambda i, ww: np.stack([np.bincount(i[v], ww[v], minlength=24) for v in range(len(i))])
    ref = asset.meshes["garment"]
    assert np.abs(dense(idx, w) - dense(ref.joints, ref.weights)).max() < 1e-6


def test_limb_capsules_fit_the_limb(mannequin):
    """The mannequin's body is its capsules: a fit on a limb gets that capsule back."""
    ch, asset = mannequin
    mapping, _ = resolve_joint_map(asset.joint_names)
    imp = import_character(asset, asset.mesh("body", "body"), mapping, colliders="fit")
    fits = {f.bone: f for f in imp.fits}
    for bone, proxy in (("left_elbow", "forearm_l"), ("left_knee", "shin_l"), ("right_elbow", "forearm_r")):
        true = next(c for c in ch.proxies if c.name == proxy)
        got = fits[bone]
        assert len(got.capsules) == 1 and abs(got.capsules[0].radius - true.radius) < 0.08 * true.radius, bone  # the mesh's chords lie inside
        assert got.max_gap_cm < 0.6 and not got.poor, got.describe()


def test_fitted_colliders_hold_a_garment_authored_on_the_body(tmp_path):
    """The shirt sits 1-3 cm off the mannequin's skin: capsules fitted to that skin (least squares, overshoot
    penalised against the whole body) must not cut it (a capsule that grew through the skin elsewhere did)."""
    from pipeline.dataset.inputs import load_authored_garment
    from pipeline.dataset.run import plan_run

    ch = Character()
    shirt = load_authored_garment(load_config(None))
    path = str(tmp_path / "mannequin.glb")
    asset = mannequin_asset(ch, shirt.vertices, shirt.faces, None, names="unreal")
    asset.colliders = []  # nothing stored: fitted
    write_character(asset, path)
    cfg = load_config(None, [("character.path", path), ("character.garment", "garment"), ("run.device", "cpu"),
                             ("output.dir", str(tmp_path / "out"))])
    plan = plan_run(cfg)  # raises when the garment starts inside the body
    fits = {f.bone: f for f in plan.character.imported.fits}
    assert not fits["spine3"].poor and not fits["left_collar"].poor and not fits["pelvis"].poor
    gap = plan.character.character.proxy_sdf(plan.authored.vertices)
    assert np.percentile(gap, 1) > -0.3 and np.median(gap) < 3.0, (np.percentile(gap, 1), np.median(gap))


def test_fitted_tube_has_its_radius_and_a_poor_fit_is_reported():
    ch = Character()
    t = np.linspace(0, 1, 40)
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    tt, aa = np.meshgrid(t, ang, indexing="ij")
    a, b = np.array([45.5, 136.5, -5.0]), np.array([70.5, 136.5, -5.0])  # T-pose forearm, bound with the arm down
    m = ch.fk(ch.bind_rotations).matrix[JOINT_INDEX["left_elbow"]]
    a, b = m[:, :3] @ a + m[:, 3], m[:, :3] @ b + m[:, 3]
    axis = (b - a) / np.linalg.norm(b - a)
    u = np.cross(axis, [0, 0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    pts = (a + np.outer(tt.ravel(), b - a) + 3.0 * (np.cos(aa.ravel())[:, None] * u + np.sin(aa.ravel())[:, None] * v))
    idx = np.full((len(pts), 4), JOINT_INDEX["left_elbow"])
    w = np.tile([1.0, 0, 0, 0], (len(pts), 1))
    (fit,) = fit_colliders(pts, np.zeros((0, 3), int), idx, w, ch)
    assert abs(fit.capsules[0].radius - 3.0) < 0.05 and fit.max_gap_cm < 0.1 and not fit.poor
    bumpy = pts + np.outer(np.where(np.arange(len(pts)) % 3 == 0, 2.5, 0.0), np.ones(3)) * u  # ridges
    (bad,) = fit_colliders(bumpy, np.zeros((0, 3), int), idx, w, ch, capsules_per_bone=1)
    assert bad.poor and "poor fit" in bad.describe()


def test_every_bone_that_moves_the_skin_gets_a_collider_or_is_listed():
    """A coarse skin leaves small bones few vertices of their own (a glTF sample had 6 bones under MIN_VERTICES:
    no collider, and the run said nothing). A collar whose vertices are mostly shared gets a capsule fitted on
    the shared ones; a forearm down to 6 vertices gets one along the bone, as thick as its skin; a hand of 4
    vertices (a leaf: no child joint to run a capsule to) is listed as uncovered. Fails when small bones are skipped
    silently again."""
    from sim.collider_fit import uncovered_bones

    ch = Character()
    asset = mannequin_asset(ch, np.zeros((3, 3)), np.array([[0, 1, 2]]), None)
    body = asset.meshes["body"]
    idx, w = body.joints.copy(), body.weights.copy()
    own = lambda name: np.flatnonzero(idx[:, 0] == JOINT_INDEX[name])
    collar, elbow, wrist = own("left_collar"), own("left_elbow"), own("left_wrist")
    assert len(collar) > 20 and len(elbow) > 20 and len(wrist) > 20
    idx[collar[5:], :2] = [JOINT_INDEX["spine3"], JOINT_INDEX["left_collar"]]
    w[collar[5:], :2] = [0.7, 0.3]
    idx[elbow[6:], 0] = JOINT_INDEX["left_shoulder"]
    idx[wrist[:4], 0] = JOINT_INDEX["left_hand"]  # the mannequin's hand capsule hangs on the wrist
    fits = {f.bone: f for f in fit_colliders(body.vertices, body.faces, idx, w, ch, refine=False)}
    assert fits["left_collar"].source == "shared" and fits["left_collar"].vertices == len(collar)
    assert fits["left_elbow"].source == "bone" and "along the bone" in fits["left_elbow"].describe()
    (cap,) = fits["left_elbow"].capsules
    true = next(c for c in ch.proxies if c.name == "forearm_l")
    assert abs(cap.radius - true.radius) < 0.3 * true.radius, (cap.radius, true.radius)
    assert "left_hand" not in fits
    bones = {c.bone for f in fits.values() for c in f.capsules}
    assert uncovered_bones(idx, w, bones) == [("left_hand", 4)]


def test_weights_collapse_onto_the_followed_joint():
    follows = np.array([0, 3, 3, 9])  # user joints 1 and 2 both follow pose-space joint 3
    idx, w = collapse_weights(np.array([[1, 2, 3, 0]]), np.array([[0.4, 0.3, 0.2, 0.1]]), follows)
    assert idx[0, 0] == 3 and w[0, 0] == pytest.approx(0.7) and set(idx[0, :3]) == {3, 9, 0}


def test_mixamo_names_are_recognised_and_a_config_map_overrides():
    names = ["mixamorig:" + n for n in MIXAMO]
    mapping, preset = resolve_joint_map(names)
    assert preset == "mixamo" and mapping["mixamorig:LeftForeArm"] == "left_elbow"
    mapping, _ = resolve_joint_map(names, extra={"mixamorig:LeftForeArm": ""})
    assert "mixamorig:LeftForeArm" not in mapping
    with pytest.raises(JointMapError, match="both map to 'left_elbow'"):
        resolve_joint_map(names, extra={"mixamorig:LeftHand": "left_elbow"})
    with pytest.raises(JointMapError, match="not a pose-space joint"):
        resolve_joint_map(names, extra={"mixamorig:LeftHand": "left_paw"})
    with pytest.raises(JointMapError, match="pelvis"):
        resolve_joint_map(["a", "b"])


def test_a_skeleton_with_no_known_names_is_mapped_by_its_shape(mannequin):
    """COLLADA-converted rigs (Khronos' CesiumMan, RiggedFigure) name their joints joint_0 ...: the map comes from
    the skeleton's shape, in any frame and facing. The mannequin renamed must map back to SMPL joint for joint,
    turned to face +X (as CesiumMan does) and laid Z-up too; a rig without toes cannot tell left from right and
    stops naming character.joint_map. Fails when a limb's joints are miscounted (collar taken for shoulder), the
    sides swap, or the spine is taken for a leg."""
    from poses.joint_map import structural_joint_map

    _, asset = mannequin
    names = [f"joint_{j}" for j in range(len(asset.joint_names))]
    expected = {f"joint_{j}": JOINT_NAMES[j] for j in range(len(names))}  # the mannequin is in SMPL's order
    mapping, preset = resolve_joint_map(names, parents=asset.parents, positions=asset.joint_positions)
    assert preset == "structure" and mapping == expected
    yaw = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])  # +Z -> +X: the character faces +X
    z_up = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    for turn in (yaw, z_up @ yaw):
        assert structural_joint_map(names, asset.parents, asset.joint_positions @ turn.T) == expected
    no_toes = [j for j, n in enumerate(asset.joint_names) if n.startswith("ball_")]
    keep = [j for j in range(len(names)) if j not in no_toes]
    remap = {old: new for new, old in enumerate(keep)}
    parents = np.array([remap.get(int(asset.parents[j]), -1) for j in keep])
    with pytest.raises(JointMapError, match="no toe joint.*character.joint_map"):
        structural_joint_map([names[j] for j in keep], parents, asset.joint_positions[keep])


def test_a_body_read_in_the_wrong_units_names_the_key(mannequin, tmp_path):
    """A character far from a person's size (a rig in CMU's BVH units read as metres was 28 m across) stops in
    the reader, naming character.units, instead of the run blaming the garment. Fails without the size check."""
    _, asset = mannequin
    path = _write_bad(tmp_path, asset, "mannequin.glb")
    with pytest.raises(CharacterFileError, match=r"cm across read with character.units = mm.*character.units = m"):
        read_character(path, units="mm")
    read_character(path)  # the file's own metres: a person


def test_a_map_against_the_hierarchy_is_refused(mannequin):
    _, asset = mannequin
    mapping, _ = resolve_joint_map(asset.joint_names)
    swapped = {**mapping, "lowerarm_l": "left_shoulder", "upperarm_l": "left_elbow"}
    with pytest.raises(JointMapError, match="fix character.joint_map"):
        import_character(asset, asset.mesh("body", "body"), swapped)


def test_a_character_facing_away_is_turned_round(mannequin):
    ch, asset = mannequin
    turn = np.diag([-1.0, 1.0, -1.0])  # 180 degrees about +Y: faces -Z
    bw = asset.bind_world.copy()
    bw[:, :3, :3] = turn @ bw[:, :3, :3]
    bw[:, :3, 3] = bw[:, :3, 3] @ turn.T
    body = asset.meshes["body"]
    away = SkinnedAsset("away", list(asset.joint_names), asset.parents, bw,
                        {"body": SkinnedMesh("body", body.vertices @ turn.T, body.faces, body.joints, body.weights)})
    mapping, _ = resolve_joint_map(away.joint_names)
    imp = import_character(away, away.meshes["body"], mapping)
    present = [j for j, n in enumerate(JOINT_NAMES) if n not in imp.missing]
    assert np.abs(imp.character.tpose_joints[present] - ch.tpose_joints[present]).max() < 1e-6
    assert any("turned" in n for n in imp.notes)


def test_the_node_transform_above_the_skeleton_stands_the_character_up(mannequin, tmp_path):
    """CesiumMan's layout (Khronos glTF samples): skeleton and mesh authored Z-up, inverse bind matrices relative
    to a root node `Z_UP` whose matrix turns the scene Y-up, as a viewer shows it. The reader applies what the
    nodes put above the bind space (it took the inverse bind matrices alone: the body lay on its back and the run
    blamed the garment's units). Fails when the node transform is ignored."""
    import json

    _, asset = mannequin
    z_up = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # Y-up -> Z-up: (x, y, z) -> (x, -z, y)
    bw = asset.bind_world.copy()
    bw[:, :3, :3] = z_up @ bw[:, :3, :3]
    bw[:, :3, 3] = bw[:, :3, 3] @ z_up.T
    meshes = {k: SkinnedMesh(k, m.vertices @ z_up.T, m.faces, m.joints, m.weights) for k, m in asset.meshes.items()}
    lying = SkinnedAsset("z", list(asset.joint_names), asset.parents, bw, meshes)
    lying.colliders = [(n, a @ z_up.T, b @ z_up.T, r) for n, a, b, r in asset.colliders]
    path = tmp_path / "zup.gltf"
    write_character(lying, str(path))
    doc = json.loads(path.read_text())
    root = doc["scenes"][0]["nodes"][0]
    turn = np.eye(4)
    turn[:3, :3] = z_up.T  # Z-up -> Y-up
    doc["nodes"].append({"name": "Z_UP", "children": [root], "matrix": turn.T.ravel().tolist()})
    doc["scenes"][0]["nodes"][0] = len(doc["nodes"]) - 1
    path.write_text(json.dumps(doc))
    back = read_character(str(path))
    order = [asset.joint_names.index(n) for n in back.joint_names]
    assert np.abs(back.joint_positions - asset.joint_positions[order]).max() < 1e-3
    assert np.abs(back.meshes["body"].vertices - asset.meshes["body"].vertices).max() < 1e-3
    assert np.abs(back.colliders[0][1] - asset.colliders[0][1]).max() < 1e-3


def test_a_character_lying_down_stops_with_the_key_to_set(mannequin, tmp_path):
    """A Z-up file read as Y-up (glTF's own axis): one line naming character.up_axis, not a garment error later."""
    from pipeline.dataset.character import load_character

    _, asset = mannequin
    z_up = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    bw = asset.bind_world.copy()
    bw[:, :3, :3] = z_up @ bw[:, :3, :3]
    bw[:, :3, 3] = bw[:, :3, 3] @ z_up.T
    meshes = {k: SkinnedMesh(k, m.vertices @ z_up.T, m.faces, m.joints, m.weights) for k, m in asset.meshes.items()}
    path = str(tmp_path / "lying.glb")
    lying = SkinnedAsset("z", list(asset.joint_names), asset.parents, bw, meshes)
    lying.colliders = [(n, a @ z_up.T, b @ z_up.T, r) for n, a, b, r in asset.colliders]  # stored: no fit to wait for
    write_character(lying, path)
    cfg = lambda up: load_config(None, [("character.path", path), ("character.body", "body"),
                                        ("character.up_axis", up)])
    with pytest.raises(UserError, match=r"lying.glb: the body is not upright in its bind pose: pelvis-to-head 9\d deg "
                                        r"off \+Y with Y up .*; set character.up_axis = Z"):
        load_character(cfg("Y"))
    run = load_character(cfg("auto"))  # auto: the axis that stands it up, said in the header
    assert any("up axis Z detected" in line for line in run.describe())
    assert np.abs(run.character.tpose_joints - load_character(cfg("Z")).character.tpose_joints).max() < 1e-6


def _write_bad(tmp_path, asset, name):
    path = str(tmp_path / name)
    write_character(asset, path)
    return path


def test_bad_character_files_get_one_clear_error_each(mannequin, tmp_path):
    import trimesh

    _, asset = mannequin
    plain = str(tmp_path / "plain.glb")
    trimesh.creation.box().export(plain)
    with pytest.raises(CharacterFileError, match="no skin"):
        read_character(plain)
    with pytest.raises(CharacterFileError, match="not found"):
        read_character(str(tmp_path / "none.glb"))
    (tmp_path / "junk.glb").write_bytes(b"glTF not really")
    with pytest.raises(CharacterFileError, match="junk.glb"):
        read_character(str(tmp_path / "junk.glb"))
    body = asset.meshes["body"]
    # weights that do not sum to one (Khronos' CesiumMan and RiggedFigure) are renormalised and reported, as
    # viewers do; a vertex bound to no joint, or a negative weight, is an error
    light = body.weights.copy()
    light[::3] *= 0.5
    heavy = SkinnedAsset("x", list(asset.joint_names), asset.parents, asset.bind_world,
                         {"body": SkinnedMesh("body", body.vertices, body.faces, body.joints, light)})
    read = read_character(_write_bad(tmp_path, heavy, "heavy.glb"))
    np.testing.assert_allclose(read.meshes["body"].weights.sum(axis=1), 1.0, atol=1e-5)
    assert any(f"{len(light[::3])} of {len(light)} vertices did not sum to one" in n for n in read.notes), read.notes
    unbound = light.copy()
    unbound[7] = 0.0
    with pytest.raises(CharacterFileError, match="1 vertices have no skin weight"):
        read_character(_write_bad(tmp_path, SkinnedAsset("x", list(asset.joint_names), asset.parents,
                                                         asset.bind_world, {"body": SkinnedMesh(
                                                             "body", body.vertices, body.faces, body.joints,
                                                             unbound)}), "unbound.glb"))
    bw = asset.bind_world.copy()
    bw[JOINT_INDEX["spine2"], :3, :3] = bw[JOINT_INDEX["spine2"], :3, :3] @ np.diag([1.0, 2.0, 1.0])
    stretched = SkinnedAsset("x", list(asset.joint_names), asset.parents, bw, {"body": body})
    with pytest.raises(CharacterFileError, match="non-uniform scale"):
        read_character(_write_bad(tmp_path, stretched, "stretched.usda"))
    # a glTF 1.0-style skin (`jointNames`, no `joints`): one line, not an IndexError deep in the reader
    import json

    _write_bad(tmp_path, asset, "old.gltf")
    doc = json.loads((tmp_path / "old.gltf").read_text())
    doc["skins"][0]["jointNames"] = [doc["nodes"][n].get("name", "") for n in doc["skins"][0].pop("joints")]
    (tmp_path / "old.gltf").write_text(json.dumps(doc))
    with pytest.raises(CharacterFileError, match=r"old.gltf: its skin lists no joints .*re-export it as glTF 2.0"):
        read_character(str(tmp_path / "old.gltf"))
    # skin weights that name a joint the skin does not have
    names = doc["skins"][0].pop("jointNames")
    doc["skins"][0]["joints"] = [n for n, node in enumerate(doc["nodes"]) if node.get("name") in names][:3]
    (tmp_path / "short.gltf").write_text(json.dumps(doc))
    with pytest.raises(CharacterFileError, match=r"short.gltf: mesh '\w+': its skin weights name joint \d+, but the "
                                                 r"skin has 3 joints"):
        read_character(str(tmp_path / "short.gltf"))


def test_config_errors_name_the_key_and_the_joint(mannequin, tmp_path):
    from pipeline.dataset.character import load_character

    _, asset = mannequin
    path = _write_bad(tmp_path, asset, "m.glb")
    with pytest.raises(UserError, match="character.garment"):
        validate(load_config(None, [("character.garment", "shirt")]))
    with pytest.raises(UserError, match="character.joint_names"):
        validate(load_config(None, [("character.joint_names", "maya")]))
    cfg = load_config(None, [("character.path", path), ("character.body", "body"),
                             ("poses.joints", ["spine1", "left_hand"])])
    with pytest.raises(UserError, match="poses.joints needs left_hand"):
        load_character(cfg)


@pytest.mark.integration
def test_dataset_on_the_exported_mannequin_matches_the_built_in_one(tmp_path, preview_run):
    """The mannequin and its shirt written as a glTF character (Unreal joint names, the capsules stored in the
    file, glTF's float32 metres) and settled on the same poses, with the same settings, as the built-in run (the
    shared CPU preview run, tests/conftest.py). What the cache stores of the character (skeleton, bind pose,
    colliders) matches to float32. The settled shirts do not match exactly: the float32 round trip moves the shirt
    by 1e-5 cm, the preview remesh turns that into up to 0.05 cm, and the drape and settle into a few mm mean
    (measured on the 2.6 cm preview: 0.35 cm mean, 4 cm at a fold; issue 12's path dependence). Stated tolerance:
    1 cm mean per pose. A wrong skeleton, bind pose or collider placement moves the shirt by centimetres to tens."""
    import h5py

    from conftest import TEST_GARMENT, fast_dataset_config
    from pipeline.caches.hdf5 import CacheReader, character_of
    from pipeline.dataset.run import run_dataset
    from sim.garment import load_garment

    ch = Character()
    shirt = load_garment(TEST_GARMENT)  # the built-in run's garment
    path = str(tmp_path / "mannequin.glb")
    # the shirt unskinned: both runs compute its weights on their rest drape (file weights: the tests above)
    write_character(mannequin_asset(ch, shirt.vertices, shirt.faces, None, names="unreal"), path)
    built_in = str(preview_run[0] / "dataset.h5")
    # the built-in run's first batch: 2 poses (the sampler draws the first 2 of 4 alike), in 2 worlds
    cfg = fast_dataset_config(tmp_path / "imported", extra=[f"character.path='{path}'", "character.garment='garment'",
                                                            "output.usd=false", "poses.preview_count=2"])
    summary = run_dataset(cfg, None, show_progress=False)
    imported = str(tmp_path / "imported" / "dataset.h5")
    with h5py.File(built_in) as a, h5py.File(imported) as b:
        assert np.array_equal(a["sets/random/rotations"][:2], b["sets/random/rotations"][...])
        ok = a["sets/random/status/ok"][:2] & b["sets/random/status/ok"][...]
        d = np.linalg.norm(a["sets/random/vertices"][:2] - b["sets/random/vertices"][...], axis=2)
    # on these fast settings a pose may fail the 0.5 cm penetration check: one at least must pass on both
    # characters, and the imported one's shirts must sit where the built-in's do
    assert summary["sets"]["random"]["converged"] == 2 and ok.sum() >= 1, summary
    assert d[ok].mean(axis=1).max() < 1.0, (d.mean(axis=1), d.max(axis=1))
    with CacheReader(imported) as c:
        got = character_of(c.static())
    assert [p.name for p in got.proxies] == [f"{JOINT_NAMES[c.bone]}_{k}" for k, c in enumerate(ch.proxies)]
    present = [j for j, n in enumerate(JOINT_NAMES) if n not in ("left_hand", "right_hand")]
    assert np.abs(got.tpose_joints[present] - ch.tpose_joints[present]).max() < 1e-3
    assert np.abs(got.bind_rotations - ch.bind_rotations).max() < 1e-5
    for a, b in zip(got.proxies, ch.proxies):
        assert a.bone == b.bone and abs(a.radius - b.radius) < 1e-4 and np.abs(np.subtract(a.a, b.a)).max() < 1e-3


def test_poses_written_on_the_users_skeleton_put_its_joints_where_the_simulation_had_them(mannequin, tmp_path):
    """export-anim for an imported character: a SkelAnimation with the user's joint names in the file's units;
    UsdSkel's own evaluation of it puts every mapped joint where the pose-space FK has it (metres, as the glTF)."""
    from pxr import Usd, UsdSkel

    from pipeline.caches.usd_skel import write_user_skel_animation
    from poses.sampler import sample_poses

    ch, asset = mannequin
    glb = _write_bad(tmp_path, asset, "m.glb")
    back = read_character(glb)
    mapping, _ = resolve_joint_map(back.joint_names)
    imp = import_character(back, back.mesh("body", "body"), mapping)
    ps, _ = sample_poses(3, 1, ["spine1", "left_shoulder", "left_elbow", "right_hip", "neck"],
                         imp.character.bind_rotations)
    out = write_user_skel_animation(str(tmp_path / "anim.usda"), ps.rotations, imp.character, imp.retarget)
    stage = Usd.Stage.Open(out)
    cache = UsdSkel.Cache()
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Root/Skeleton"))
    query = cache.GetSkelQuery(skel)
    names = [str(j).rsplit("/", 1)[-1] for j in query.GetJointOrder()]
    assert names == list(back.joint_names)
    fk = imp.character.fk(ps.rotations).position  # (3, 24, 3) cm
    for i in range(3):
        m = np.array([np.array(x) for x in query.ComputeJointSkelTransforms(float(i))])  # row vectors, metres
        for u, n in enumerate(names):
            if n in mapping:
                assert np.abs(m[u, 3, :3] * 100.0 - fk[i, JOINT_INDEX[mapping[n]]]).max() < 1e-3, (i, n)


def test_a_garment_split_at_seams_is_simulated_welded_and_written_in_file_order(mannequin, tmp_path):
    """glTF splits vertices at UV seams: the duplicates are welded for the simulation, and every output keeps the
    file's numbering (file vertex i -> simulated vertex source_index[i]); file weights follow."""
    from pipeline.caches.hdf5 import StaticData, file_order
    from pipeline.dataset.character import character_garment, load_character
    from meshes import grid_mesh

    ch, asset = mannequin
    v, f = grid_mesh(6, x=(-15.0, 15.0), y=(105.0, 135.0), z=12.0)
    seam = np.flatnonzero(np.isclose(v[:, 0], v[:, 0].min() + (v[:, 0].max() - v[:, 0].min()) / 5 * 2))
    dup = np.arange(len(v), len(v) + len(seam))
    split_v = np.concatenate([v, v[seam]])
    right = v[f].mean(axis=1)[:, 0] > v[seam[0], 0]  # faces right of the seam use the copies
    copy_of = dict(zip(seam.tolist(), dup.tolist()))
    split_f = np.array([[copy_of.get(int(x), int(x)) for x in t] if r else t for t, r in zip(f, right)])
    rng = np.random.default_rng(3)
    w = rng.random((len(split_v), 4))
    j = rng.integers(0, 20, (len(split_v), 4))
    w[dup], j[dup] = w[seam], j[seam]
    w /= w.sum(axis=1, keepdims=True)
    garment = SkinnedMesh("garment", split_v, split_f, j, w)
    path = _write_bad(tmp_path, SkinnedAsset("x", list(asset.joint_names), asset.parents, asset.bind_world,
                                             {"body": asset.meshes["body"], "garment": garment},
                                             colliders=asset.colliders), "seams.glb")
    cfg = load_config(None, [("character.path", path), ("character.garment", "garment")])
    g, skin = character_garment(cfg, load_character(cfg))
    assert len(g.vertices) == len(v) and len(g.source_index) == len(split_v)
    assert np.abs(g.vertices[g.source_index] - split_v).max() < 1e-4  # every file vertex has its place
    assert np.array_equal(g.source_faces, split_f)
    assert {tuple(sorted(t)) for t in g.source_index[split_f]} == {tuple(sorted(t)) for t in g.faces}
    assert "file's" in " ".join(g.notes)
    mapped = load_character(cfg).imported.collapse_weights(read_character(path).meshes["garment"])
    dense = lambda i, ww: np.stack([np.bincount(i[r], ww[r], minlength=24) for r in range(len(i))])
    assert np.abs(dense(skin.indices, skin.weights)[g.source_index] - dense(*mapped)).max() < 1e-6
    st = StaticData("g", path, g.vertices, g.vertices, g.faces, skin.indices, skin.weights, (), np.zeros(0),
                    np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 3, 4)), (), np.zeros(0), np.zeros((0, 3)),
                    np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool), {}, g.source_index, g.source_faces)
    order = file_order(st)
    assert order.kind == "file" and order.vertices(np.stack([g.vertices] * 2)).shape == (2, len(split_v), 3)


def test_an_unskinned_garment_far_from_the_body_is_refused(mannequin, tmp_path):
    from pipeline.dataset.run import plan_run
    from meshes import grid_mesh

    _, asset = mannequin
    v, f = grid_mesh(6, x=(-15.0, 15.0), y=(300.0, 330.0), z=12.0)  # a metre above the head
    path = _write_bad(tmp_path, SkinnedAsset("x", list(asset.joint_names), asset.parents, asset.bind_world,
                                             {"body": asset.meshes["body"], "garment": SkinnedMesh("garment", v, f)},
                                             colliders=asset.colliders), "far.glb")
    cfg = load_config(None, [("character.path", path), ("character.garment", "garment"), ("run.device", "cpu"),
                             ("output.dir", str(tmp_path / "out"))])
    with pytest.raises(UserError, match="does not sit on the character"):
        plan_run(cfg)
    assert not (tmp_path / "out" / "dataset.h5").exists()


def test_usd_caches_are_written_in_the_garment_files_vertex_order(tmp_path):
    """A cache that records the garment file's numbering (source_index: file vertex -> simulated vertex) writes
    its USD caches in that order, with the file's triangles, and `clothgen validate` compares them so."""
    from pxr import Usd, UsdGeom

    from pipeline.caches.hdf5 import CacheReader
    from pipeline.caches.validate import validate_cache
    from pipeline.dataset.run import write_usd_caches
    from meshes import grid_mesh
    from tests.test_train import make_cache

    _, faces = grid_mesh(8, x=(-12.0, 12.0), y=(105.0, 135.0), z=6.5)
    v = 64
    source_index = np.concatenate([np.arange(v)[::-1], [0, 5, 9]])  # reversed, and three seam duplicates
    inverse = {int(s): i for i, s in enumerate(source_index[:v])}
    source_faces = np.array([[inverse[int(x)] for x in t] for t in faces])
    h5 = str(tmp_path / "c.h5")
    make_cache(h5, n_random=6, n_keys=2, file_order=(source_index, source_faces))
    write_usd_caches(h5, str(tmp_path / "c.usdc"), show_progress=False)
    stage = Usd.Stage.Open(str(tmp_path / "c.usdc"))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Root/Garment"))
    assert mesh.GetPrim().GetAttribute("clothgen:vertex_order").Get() == "file"
    with CacheReader(h5) as c:
        sim = c.vertices("random", 3)
    usd = np.asarray(mesh.GetPointsAttr().Get(3.0))
    assert usd.shape == (v + 3, 3) and np.abs(usd - sim[source_index]).max() < 1e-5
    assert np.array_equal(np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3), source_faces)
    assert validate_cache(h5) == []


BLENDER_CHARACTER = os.environ.get("CLOTHGEN_BLENDER_CHARACTER", "")


@pytest.mark.skipif(not os.path.isfile(BLENDER_CHARACTER), reason="CLOTHGEN_BLENDER_CHARACTER names no file "
                                                                  "(make test-clients writes one)")
def test_a_character_exported_by_blender(tmp_path):
    """A character made elsewhere: Blender built the armature, the skin (voxel remesh) and its bone-heat weights,
    and wrote the GLB with its own exporter (tests/clients/blender_character.py). It must map (Mixamo names), be
    recognised as A-posed, get good colliders, and carry the default shirt through a settle."""
    from pipeline.dataset.run import run_dataset

    asset = read_character(BLENDER_CHARACTER)
    mapping, preset = resolve_joint_map(asset.joint_names)
    assert preset == "mixamo" and len(mapping) == 22
    imp = import_character(asset, asset.mesh("Body", "body"), mapping)
    assert any("left_shoulder 50" in n for n in imp.notes)
    ch = Character()
    present = [j for j, n in enumerate(JOINT_NAMES) if n not in imp.missing]
    assert np.abs(imp.character.tpose_joints[present] - ch.tpose_joints[present]).max() < 0.5  # cm, Blender's floats
    poor = [f.bone for f in imp.fits if f.poor]
    assert not poor, [f.describe() for f in imp.fits if f.poor]
    from conftest import fast_dataset_config

    cfg = fast_dataset_config(tmp_path, extra=[f"character.path='{BLENDER_CHARACTER}'", "character.body='Body'",
                                               "poses.preview_count=2", "output.usd=false"])
    summary = run_dataset(cfg, None, show_progress=False)
    s = summary["sets"]["random"]
    # the fast test settings may leave a vertex past the 0.5 cm penetration limit (as on the built-in mannequin);
    # every pose must still converge on the body, and one at least pass every check
    assert s["converged"] == 2 and s["ok"] >= 1, summary


def test_body_mesh_pieces_are_the_bones_own_skin():
    """character.body_mesh: poor adds the body surface on exactly the bones whose capsules fit poorly; each piece,
    carried from the T-pose to the bind pose by its bone, is the body's own surface there."""
    ch = Character()
    asset = mannequin_asset(ch, np.zeros((3, 3)), np.array([[0, 1, 2]]), None, names="unreal")
    mapping, _ = resolve_joint_map(asset.joint_names)
    body = asset.mesh("body", "body")
    imp = import_character(asset, body, mapping, colliders="fit", body_mesh="poor")
    poor = sorted(f.bone for f in imp.fits if f.poor)
    pieces = imp.character.mesh_colliders
    assert poor and sorted(JOINT_NAMES[p.bone] for p in pieces) == poor
    bind = imp.character.fk(imp.character.bind_rotations).matrix
    for p in pieces:
        m = bind[p.bone]
        posed = p.vertices.astype(np.float64) @ m[:, :3].T + m[:, 3]
        d = np.linalg.norm(posed[:, None] - body.vertices[None], axis=2).min(axis=1)
        assert d.max() < 1e-3, p.name  # every piece vertex is a body vertex
        assert len(p.faces) > 20 and p.faces.max() < len(p.vertices)
    every = import_character(asset, body, mapping, colliders="fit", body_mesh="all").character.mesh_colliders
    assert {p.bone for p in every} == {c.bone for c in imp.character.proxies}
    assert import_character(asset, body, mapping).character.mesh_colliders == ()  # body_mesh = none by default


@pytest.mark.integration
def test_cloth_rests_on_a_body_mesh_collider():
    """Newton's mesh shape on a kinematic bone holds the cloth: a plate of body surface on the head bone, high
    above the capsules, catches a falling square that falls through without it."""
    import dataclasses

    from sim.proxies import MeshCollider
    from sim.scene import ClothMaterial, ContactSettings
    from sim.settle import BatchSettler, SettleSettings
    from meshes import grid_mesh

    ch = Character()
    plate = MeshCollider("head_mesh", JOINT_INDEX["head"],
                         np.array([[-20, 250, -20], [20, 250, -20], [20, 250, 20], [-20, 250, 20]], np.float32),
                         np.array([[0, 2, 1], [0, 3, 2]], np.int32))  # facing up
    v, f = grid_mesh(6, (-10.0, 10.0), (-10.0, 10.0))
    v = np.stack([v[:, 0], np.full(len(v), 253.0), v[:, 1]], axis=1)  # a horizontal square 3 cm above
    s = dataclasses.replace(SettleSettings(), transition_s=0.0, max_frames=90, polish=False, unbiased_from="still")
    head = np.array([i for i, c in enumerate(ch.proxies) if c.name == "head"])
    ends = {}
    for name, character in (("plate", dataclasses.replace(ch, mesh_colliders=(plate,))), ("none", ch)):
        settler = BatchSettler(v, f, character, 1, ClothMaterial(), ContactSettings(), s, "cpu", head)
        ends[name] = settler.run(v, ch.bind_rotations[None]).positions[0]
    assert 249.9 < ends["plate"][:, 1].min() and ends["plate"][:, 1].max() < 251.5, ends["plate"][:, 1]
    assert ends["none"][:, 1].max() < 240.0  # no plate: nothing stops the fall
