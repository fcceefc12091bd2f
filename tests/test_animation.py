import numpy as np
import pytest

from poses import rotations as rot
from poses.animation import AnimationError, load_animation, remove_heading, save_amass
from poses.keyframes import pick_keyframes, rotation_features, standardise
from poses.skeleton import JOINT_INDEX
from poses.walk import walk_cycle

JOINTS = ["spine1", "spine2", "spine3", "neck", "left_collar", "right_collar", "left_shoulder", "right_shoulder",
          "left_elbow", "right_elbow"]


def _random_rotations(n, rng, scale=0.4):
    aa = rng.normal(0, scale, (n, 24, 3))
    aa[:, 0] *= 0.5  # the root tilts as a standing body's does (loading stops on a body lying down)
    q = rot.from_rotvec(aa)
    q[:, 0] = remove_heading(q[:, 0])  # what loading gives back
    return rot.canonical(q)


def test_amass_round_trip(tmp_path, rng):
    q = _random_rotations(30, rng)
    path = str(tmp_path / "a.npz")
    save_amass(path, q, 60.0)
    anim = load_animation(path)
    assert anim.fps == 60.0 and anim.rotations.shape == (30, 24, 4)
    assert np.allclose(np.abs(np.sum(anim.rotations * q, axis=-1)), 1.0, atol=1e-9)
    assert any("betas" in n for n in anim.notes)


def test_amass_smplh_width_uses_body_joints(tmp_path, rng):
    aa = rng.normal(0, 0.3, (5, 156))
    np.savez(tmp_path / "h.npz", poses=aa, trans=np.zeros((5, 3)), mocap_frame_rate=np.float64(120))
    anim = load_animation(str(tmp_path / "h.npz"), up_axis="Y", keep_heading=True)
    want = rot.from_rotvec(aa[:, 3 * JOINT_INDEX["left_elbow"]:3 * JOINT_INDEX["left_elbow"] + 3])
    assert np.allclose(np.abs(np.sum(anim.rotations[:, JOINT_INDEX["left_elbow"]] * want, -1)), 1.0)
    assert np.allclose(np.abs(anim.rotations[:, 22:, 3]), 1.0)  # SMPL hand joints at rest


@pytest.mark.parametrize("case, message", [
    ("unknown_key", "unknown keys \\['foo'\\]"),
    ("shape", "'poses' must have shape"),
    ("nan", "'poses' has NaN or infinite values in 1 frames"),
    ("zero", "(the animation has zero frames|'poses' must have)"),
    ("no_rate", "no frame rate"),
    ("trans", "'trans' must have shape"),
])
def test_bad_amass_files(tmp_path, case, message):
    poses = np.zeros((4, 72))
    kw = dict(poses=poses, trans=np.zeros((4, 3)), mocap_framerate=np.float64(30))
    if case == "unknown_key":
        kw["foo"] = np.zeros(2)
    elif case == "shape":
        kw["poses"] = np.zeros((4, 70))
    elif case == "nan":
        poses[2, 5] = np.nan
    elif case == "zero":
        kw["poses"], kw["trans"] = np.zeros((0, 72)), np.zeros((0, 3))
    elif case == "no_rate":
        kw.pop("mocap_framerate")
    elif case == "trans":
        kw["trans"] = np.zeros((3, 3))
    path = tmp_path / f"{case}.npz"
    np.savez(path, **kw)
    with pytest.raises(AnimationError, match=f"{case}.npz: {message}"):
        load_animation(str(path))


def test_other_bad_files(tmp_path):
    with pytest.raises(AnimationError, match="not found"):
        load_animation(str(tmp_path / "none.npz"))
    np.savez(tmp_path / "x.npz", something=np.zeros(3))
    with pytest.raises(AnimationError, match="neither an AMASS"):
        load_animation(str(tmp_path / "x.npz"))
    (tmp_path / "a.fbx").write_text("x")
    with pytest.raises(AnimationError, match="unsupported animation format"):
        load_animation(str(tmp_path / "a.fbx"))
    (tmp_path / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    with pytest.raises(AnimationError, match="broken.bvh: not a readable BVH"):
        load_animation(str(tmp_path / "broken.bvh"))
    _write_bvh(str(tmp_path / "short.bvh"), {}, 3)
    text = (tmp_path / "short.bvh").read_text().rstrip("\n").rsplit("\n", 1)[0]  # drop the last frame
    (tmp_path / "short.bvh").write_text(text + "\n")
    with pytest.raises(AnimationError, match="3 frames declared, 2 present"):
        load_animation(str(tmp_path / "short.bvh"))


# a small Mixamo-style skeleton in a T-pose (Y-up, facing +Z, left arm along +X), offsets in cm
_BVH_JOINTS = [  # name, parent, offset
    ("Hips", None, (0, 94, 0)), ("Spine", "Hips", (0, 9, 0)), ("Spine1", "Spine", (0, 12, 0)),
    ("Spine2", "Spine1", (0, 9, 0)), ("Neck", "Spine2", (0, 22, 0)), ("Head", "Neck", (0, 10, 0)),
    ("LeftShoulder", "Spine2", (5, 18, 0)), ("LeftArm", "LeftShoulder", (12, 0, 0)),
    ("LeftForeArm", "LeftArm", (28, 0, 0)), ("LeftHand", "LeftForeArm", (25, 0, 0)),
    ("RightShoulder", "Spine2", (-5, 18, 0)), ("RightArm", "RightShoulder", (-12, 0, 0)),
    ("RightForeArm", "RightArm", (-28, 0, 0)), ("RightHand", "RightForeArm", (-25, 0, 0)),
    ("LeftUpLeg", "Hips", (8, -6, 0)), ("LeftLeg", "LeftUpLeg", (0, -40, 0)), ("LeftFoot", "LeftLeg", (0, -40, 0)),
    ("RightUpLeg", "Hips", (-8, -6, 0)), ("RightLeg", "RightUpLeg", (0, -40, 0)),
    ("RightFoot", "RightLeg", (0, -40, 0)),
]


def _write_bvh(path, frames: dict[str, np.ndarray], n: int, names=None):
    """frames: joint -> (n, 3) ZXY Euler degrees; the root also has 3 position channels."""
    names = names or {}
    original = {names.get(a, a): a for a, _, _ in _BVH_JOINTS}
    joints = [(names.get(a, a), names.get(b, b) if b else None, o) for a, b, o in _BVH_JOINTS]
    kids = {}
    for name, parent, _ in joints:
        kids.setdefault(parent, []).append(name)
    offs = {name: o for name, _, o in joints}
    order = []
    lines = ["HIERARCHY"]

    def emit(name, depth, root=False):
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if root else 'JOINT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {offs[name][0]} {offs[name][1]} {offs[name][2]}")
        ch = "6 Xposition Yposition Zposition Zrotation Xrotation Yrotation" if root else "3 Zrotation Xrotation Yrotation"
        lines.append(f"{pad}  CHANNELS {ch}")
        order.append(name)
        for c in kids.get(name, []):
            emit(c, depth + 1)
        if not kids.get(name):
            lines.append(f"{pad}  End Site")
            lines.append(pad + "  {")
            lines.append(f"{pad}    OFFSET 0 5 0")
            lines.append(pad + "  }")
        lines.append(pad + "}")

    emit(joints[0][0], 0, root=True)
    lines += ["MOTION", f"Frames: {n}", "Frame Time: 0.0333333"]
    for t in range(n):
        vals = []
        for name in order:
            if name == joints[0][0]:
                vals += [0.0, 94.0, 0.0]
            e = frames.get(original[name], np.zeros((n, 3)))[t]
            vals += list(e)
        lines.append(" ".join(f"{v:.6f}" for v in vals))
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def test_bvh_maps_to_smpl_local_rotations(tmp_path):
    n = 3
    # ZXY Euler degrees: bend the left forearm 90 degrees about Y, raise the right arm 30 degrees about Z
    frames = {"LeftForeArm": np.array([[0, 0, 0], [0, 0, 90], [0, 0, 45]], float),
              "RightArm": np.array([[0, 0, 0], [30, 0, 0], [0, 0, 0]], float),
              "Spine1": np.array([[0, 0, 0], [0, 20, 0], [0, 0, 0]], float)}
    path = str(tmp_path / "m.bvh")
    _write_bvh(path, frames, n, names={k: "mixamorig:" + k for k, _, _ in _BVH_JOINTS})
    anim = load_animation(path, keep_heading=True)
    assert anim.rotations.shape == (3, 24, 4) and abs(anim.fps - 30.0) < 0.01
    q = anim.rotations
    assert np.allclose(np.abs(q[0, :, 3]), 1.0)  # rest frame: T-pose
    expect_elbow = rot.from_rotvec([0.0, np.pi / 2, 0.0])
    assert abs(abs(np.dot(q[1, JOINT_INDEX["left_elbow"]], expect_elbow)) - 1.0) < 1e-6
    expect_shoulder = rot.from_rotvec([0.0, 0.0, np.radians(30)])
    assert abs(abs(np.dot(q[1, JOINT_INDEX["right_shoulder"]], expect_shoulder)) - 1.0) < 1e-6
    assert abs(abs(np.dot(q[1, JOINT_INDEX["spine2"]], rot.from_rotvec([np.radians(20), 0, 0]))) - 1.0) < 1e-6
    # joints below a rotated one are unchanged locally
    assert np.allclose(np.abs(q[1, JOINT_INDEX["left_wrist"], 3]), 1.0)


def test_bvh_with_unmappable_joints(tmp_path):
    path = str(tmp_path / "odd.bvh")
    _write_bvh(path, {}, 2, names={"LeftArm": "Bone7", "RightArm": "Bone9"})
    with pytest.raises(AnimationError, match=r"odd.bvh: cannot map joints \['left_shoulder', 'right_shoulder'\]"):
        load_animation(path)
    anim = load_animation(path, bvh_joint_map={"Bone7": "left_shoulder", "Bone9": "right_shoulder"})
    assert len(anim) == 2


def test_walk_has_realistic_ranges():
    q, trans = walk_cycle(20.0, 30.0)
    assert q.shape == (600, 24, 4)

    def angle(joint, axis):
        return np.degrees(rot.to_rotvec(q[:, JOINT_INDEX[joint]]) @ np.asarray(axis, float))

    hip = -angle("left_hip", [1, 0, 0])  # flexion positive
    assert 25 < hip.max() < 40 and -20 < hip.min() < -5
    knee = angle("left_knee", [1, 0, 0])
    assert 50 < knee.max() < 75 and knee.min() >= 0
    pelvis_yaw = angle("pelvis", [0, 1, 0])
    assert 3 < pelvis_yaw.max() < 8
    # arm swing: the left upper arm's forward angle varies by more than 20 degrees
    arm = rot.rotate(q[:, JOINT_INDEX["left_shoulder"]], np.array([1.0, 0.0, 0.0]))
    swing = np.degrees(np.arctan2(arm[:, 2], -arm[:, 1]))
    assert swing.max() - swing.min() > 20
    # legs alternate: left and right hips are in anti-phase
    hip_r = -angle("right_hip", [1, 0, 0])
    assert np.corrcoef(hip, hip_r)[0, 1] < -0.9


def test_picker_recovers_one_frame_per_cluster(rng):
    centres = _random_rotations(6, rng, scale=0.8)
    labels = np.repeat(np.arange(6), 40)
    rng.shuffle(labels)
    noise = rot.from_rotvec(rng.normal(0, 0.02, (len(labels), 24, 3)))
    frames = rot.canonical(rot.multiply(centres[labels], noise))
    feats = standardise(rotation_features(frames, JOINTS))
    pick = pick_keyframes(feats, 6, seed=0)
    assert sorted(labels[pick.frames]) == list(range(6))
    assert sorted(pick.cluster_size) == [40] * 6
    again = pick_keyframes(feats, 6, seed=0)
    assert np.array_equal(again.frames, pick.frames)


def test_picker_options(rng):
    q, _ = walk_cycle(10.0, 30.0)
    feats = standardise(rotation_features(q, JOINTS, {"left_shoulder": 2.0}))
    pick = pick_keyframes(feats, 12, seed=1, must_include=[0, 150], min_spacing=10)
    f = np.sort(pick.frames)
    assert 0 in f and 150 in f
    assert np.all(np.diff(f) >= 10)
    with pytest.raises(ValueError, match="more than the"):
        pick_keyframes(feats, 10_000)
    with pytest.raises(ValueError, match="must_include"):
        pick_keyframes(feats, 4, must_include=[99999])
    with pytest.raises(ValueError, match="not in the feature joints"):
        rotation_features(q, JOINTS, {"left_knee": 2.0})


def _rest_variant(joints, arm_down_deg: float):
    """The test skeleton with the arms lowered by `arm_down_deg` in its rest pose (offsets rotated about Z)."""
    out = []
    for name, parent, o in joints:
        side = 1 if name.startswith("Left") else -1
        if name in ("LeftForeArm", "LeftHand", "RightForeArm", "RightHand"):
            a = np.radians(arm_down_deg) * -side
            c, s = np.cos(a), np.sin(a)
            o = (c * o[0] - s * o[1], s * o[0] + c * o[1], o[2])
        out.append((name, parent, o))
    return out


@pytest.mark.parametrize("down", [45.0, 84.0])  # an A-pose, and arms down (MocapBank-style)
def test_bvh_rest_pose_other_than_t_pose_is_compensated(tmp_path, monkeypatch, down):
    """The same motion (the left forearm bent 60 degrees) from a T-pose file and from a file whose rest pose has the
    arms down gives the same SMPL rotations: the arms-down file's zero rotations are arms down, not a T-pose."""
    import test_animation as me

    n = 2
    t_frames = {"LeftArm": np.array([[0, 0, 0], [-down, 0, 0]], float),
                "RightArm": np.array([[0, 0, 0], [down, 0, 0]], float)}
    _write_bvh(str(tmp_path / "t.bvh"), t_frames, n)
    monkeypatch.setattr(me, "_BVH_JOINTS", _rest_variant(me._BVH_JOINTS, down))
    _write_bvh(str(tmp_path / "down.bvh"), {}, n)  # frame 1 = rest = arms down
    t = load_animation(str(tmp_path / "t.bvh"), keep_heading=True).rotations[1]
    anim = load_animation(str(tmp_path / "down.bvh"), keep_heading=True)
    assert any("rest pose is not a T-pose" in note and "left_shoulder" in note for note in anim.notes)
    d = anim.rotations[1]
    for j in ("left_shoulder", "right_shoulder", "left_elbow", "spine1"):
        i = JOINT_INDEX[j]
        angle = 2 * np.degrees(np.arccos(min(1.0, abs(float(np.dot(t[i], d[i]))))))
        assert angle < 1.0, (j, angle)
    # the T-pose file needs no correction and says nothing
    assert not any("rest pose" in note for note in load_animation(str(tmp_path / "t.bvh")).notes)


def test_pose_set_as_bvh_reads_back_the_same_rotations(tmp_path, capsys):
    """export-bvh writes the mannequin's skeleton and one pose per frame; the BVH reader gives the poses back."""
    from pipeline.cli import main
    from poses.animation import load_bvh
    from poses.sampler import sample_poses
    from poses.skeleton import JOINT_NAMES
    from sim.character import Character

    ch = Character()
    ps, _ = sample_poses(6, 2, ["spine1", "left_collar", "left_shoulder", "right_elbow", "neck"], ch.bind_rotations)
    ps.save(str(tmp_path / "p.npz"))
    assert main(["export-anim", str(tmp_path / "p.npz"), "--out", str(tmp_path / "p.bvh")]) == 0
    back = load_bvh(str(tmp_path / "p.bvh"), joint_map={n: n for n in JOINT_NAMES}, keep_heading=True)
    assert back.notes == [] and back.rotations.shape == (6, 24, 4)
    assert np.abs(np.abs(np.sum(back.rotations * rot.canonical(ps.rotations), axis=2)) - 1).max() < 1e-6
    assert main(["export-anim", str(tmp_path / "none.npz"), "--out", str(tmp_path / "x.bvh")]) == 2
    assert "none.npz: pose-set file not found" in capsys.readouterr().err


def test_pose_set_as_usd_skel_animation(tmp_path):
    """export-anim to .usda: a valid UsdSkel skeleton with one time code per pose holding the pose's rotations."""
    from pxr import Usd, UsdSkel

    from pipeline.cli import main
    from poses.sampler import sample_poses
    from sim.character import Character

    ch = Character()
    ps, _ = sample_poses(4, 5, ["spine2", "left_shoulder", "right_elbow"], ch.bind_rotations)
    ps.save(str(tmp_path / "p.npz"))
    assert main(["export-anim", str(tmp_path / "p.npz"), "--out", str(tmp_path / "p.usda"), "--fps", "24"]) == 0
    stage = Usd.Stage.Open(str(tmp_path / "p.usda"))
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Root/Skeleton"))
    joints = list(skel.GetJointsAttr().Get())
    assert len(joints) == 24 and joints[0] == "pelvis" and joints[-1].endswith("right_wrist/right_hand")
    valid, why = UsdSkel.Topology(joints).Validate()
    assert valid, why
    query = UsdSkel.Cache().GetSkelQuery(skel)
    assert query and query.GetAnimQuery() and query.HasBindPose()  # the animation is bound to the skeleton
    # USD poses the skeleton where the mannequin's own forward kinematics puts it
    for i in (1, 3):
        m = query.ComputeJointSkelTransforms(Usd.TimeCode(i))
        usd_joints = np.array([[m[k][3][0], m[k][3][1], m[k][3][2]] for k in range(len(m))])
        fk = ch.fk(ps.rotations[i]).position.reshape(-1, 24, 3)[0]
        assert np.abs(usd_joints - fk).max() < 1e-3
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/Root/Skeleton/Poses"))
    rot_attr = anim.GetRotationsAttr()
    assert rot_attr.GetTimeSamples() == [0.0, 1.0, 2.0, 3.0] and stage.GetTimeCodesPerSecond() == 24
    for i in range(4):
        got = np.array([[q.GetImaginary()[0], q.GetImaginary()[1], q.GetImaginary()[2], q.GetReal()]
                        for q in rot_attr.Get(float(i))])
        assert np.abs(np.abs(np.sum(got * ps.rotations[i], axis=1)) - 1).max() < 1e-6



def _amass(path, root_rotvec, trans, n=20, seed=0):
    aa = np.random.default_rng(seed).normal(0, 0.15, (n, 72))
    aa[:, :3] = root_rotvec
    np.savez(path, poses=aa, trans=np.tile(trans, (n, 1)), mocap_framerate=np.float64(30))
    return str(path)


def test_a_y_up_amass_file_is_read_upright_or_named(tmp_path):
    """Issue 40, item 2: an AMASS-layout file made Y-up (zero root orientation, the pelvis 0.9 m up in Y) read as
    AMASS's Z-up laid every body 90 degrees off. Asked for "auto", the data's own up axis stands it up, with a note;
    asked for Z, it stops with one line naming the key to set; a real Z-up file still loads as Z-up, no note; a
    body lying with either axis stops. Fails without the upright check (the lying bodies loaded silently)."""
    from poses.animation import tilt_deg

    y_up = _amass(tmp_path / "y.npz", [0.0, 0.0, 0.0], [0.0, 0.9, 0.0])
    anim = load_animation(y_up)
    assert np.median(tilt_deg(anim.rotations[:, 0])) < 15.0
    assert any("up axis Y detected" in n for n in anim.notes), anim.notes
    lying_z = r"not upright.*off vertical by 90 deg with Z up.*set its up axis \(knn.up_axis\) to Y"
    with pytest.raises(AnimationError, match=lying_z):
        load_animation(y_up, up_axis="Z", up_key="knn.up_axis")
    z_up = _amass(tmp_path / "z.npz", [np.pi / 2, 0.0, 0.0], [0.0, 0.0, 0.9])  # AMASS's own convention
    anim = load_animation(z_up)
    assert np.median(tilt_deg(anim.rotations[:, 0])) < 15.0 and not any("detected" in n for n in anim.notes)
    lying = _amass(tmp_path / "side.npz", [0.0, 0.0, np.pi / 2], [0.0, 0.2, 0.0])  # on its side either way
    with pytest.raises(AnimationError, match="not upright.*check its root rotations and up axis"):
        load_animation(lying)


def test_a_settled_pose_of_a_lying_body_is_never_ok():
    """The same check on every settled pose (sim.pose_settler.assess): a garment that settled perfectly on a body
    lying 90 degrees off vertical fails as `not upright`; the upright pose beside it passes. Fails when the verdict
    stops looking at the body (a lying eval animation came out "ok, converged, penetration 0.000")."""
    from sim.character import Character
    from sim.pose_settler import assess
    from sim.quality import QualityThresholds, unique_edges
    from sim.settle import PoseResult
    from sim.skinning import SkinWeights, compute_skin_weights
    from meshes import grid_mesh

    ch = Character()
    v, f = grid_mesh(5, (-8.0, 8.0), (105.0, 121.0), z=14.0)  # a patch in front of the chest, clear of the body
    skin = compute_skin_weights(v, f, ch)
    q = np.tile(ch.bind_rotations, (2, 1, 1))
    q[1, 0] = rot.from_rotvec([np.pi / 2, 0.0, 0.0])  # the whole body tipped over
    results = [PoseResult(i, v.copy(), True, 10, 0.0, 0.0, False, 100, 0.1, force_residual=0.01)
               for i in range(2)]
    _, _, status, reasons = assess(results, q, ch, v, unique_edges(f), SkinWeights(skin.indices, skin.weights), v,
                                   np.arange(len(ch.proxies)), QualityThresholds(max_slide_cm=1e9))
    assert status["ok"].tolist() == [True, False], reasons
    assert reasons[1].startswith("not upright: the body lies 90 deg"), reasons
