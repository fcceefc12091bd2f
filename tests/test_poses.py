import numpy as np
import pytest

from poses import rotations as rot
from poses.limits import default_limits, limit_rotation, limit_violation
from poses.poseset import PoseSetError, load_pose_set
from poses.sampler import sample_poses
from poses.skeleton import JOINT_INDEX, JOINT_NAMES

JOINTS = ["spine1", "spine2", "spine3", "neck", "left_collar", "right_collar", "left_shoulder", "right_shoulder",
          "left_elbow", "right_elbow"]


@pytest.mark.parametrize("distribution", ["uniform", "gaussian"])
def test_sampler_stays_within_limits(character, distribution):
    ps, _ = sample_poses(300, 7, JOINTS, character.bind_rotations, distribution)
    limits = default_limits()
    for name in JOINTS:
        v = limit_violation(limits[name], ps.rotations[:, JOINT_INDEX[name]])
        assert v.max() < 1e-6, name


def test_sampler_is_deterministic_and_seeded(character):
    a, _ = sample_poses(50, 3, JOINTS, character.bind_rotations)
    b, _ = sample_poses(50, 3, JOINTS, character.bind_rotations)
    c, _ = sample_poses(50, 4, JOINTS, character.bind_rotations)
    assert np.array_equal(a.rotations, b.rotations)
    assert not np.allclose(a.rotations, c.rotations)


def test_sampler_only_moves_listed_joints(character):
    ps, _ = sample_poses(40, 0, ["left_elbow"], character.bind_rotations)
    moved = ~np.all(np.isclose(np.abs(np.sum(ps.rotations * character.bind_rotations, axis=-1)), 1.0), axis=0)
    assert [JOINT_NAMES[j] for j in np.flatnonzero(moved)] == ["left_elbow"]


def test_sampler_covers_the_range(character):
    """Uniform sampling reaches near both ends of a hinge, so the limits are really used."""
    ps, _ = sample_poses(400, 0, ["left_elbow"], character.bind_rotations)
    lim = default_limits()["left_elbow"]
    angle = rot.to_rotvec(ps.rotations[:, JOINT_INDEX["left_elbow"]]) @ lim.twist_axis
    lo, hi = lim.twist_range
    assert angle.min() < lo + 0.05 * (hi - lo) and angle.max() > hi - 0.05 * (hi - lo)


def test_limit_violation_detects_outside(character):
    lim = default_limits()["left_elbow"]
    inside = limit_rotation(lim, np.zeros(1), np.zeros(1), np.zeros(1))
    outside = rot.from_rotvec(lim.twist_axis * np.radians(170.0))[None]
    hyper = rot.from_rotvec(lim.twist_axis * np.radians(-30.0))[None]
    assert limit_violation(lim, inside)[0] == 0.0
    assert limit_violation(lim, outside)[0] > 0.0
    assert limit_violation(lim, hyper)[0] > 0.0


def test_mirrored_limits_are_symmetric(character):
    """A left pose mirrored across the body's YZ plane is a valid right pose."""
    limits = default_limits()
    ps, _ = sample_poses(100, 1, ["left_shoulder"], character.bind_rotations)
    rv = rot.to_rotvec(ps.rotations[:, JOINT_INDEX["left_shoulder"]])
    mirrored = rot.from_rotvec(rot.mirror_rotvec(rv))
    assert limit_violation(limits["right_shoulder"], mirrored).max() < 1e-6


def test_rejects_self_intersecting_poses(character):
    pairs = character.proxy_pairs_to_check()
    q = np.tile(character.bind_rotations, (2, 1, 1))
    # left upper arm pushed down and inwards, through the torso
    q[1, JOINT_INDEX["left_shoulder"]] = rot.from_rotvec([0.0, 0.0, -1.92])
    pen = character.self_penetration(q, pairs)
    assert pen[0] == 0.0
    assert pen[1] > 2.0
    ps, report = sample_poses(200, 0, JOINTS, character.bind_rotations,
                              reject=lambda qq: character.self_penetration(qq, pairs) > 1.0)
    assert report.rejected > 0 and len(ps) == 200
    assert np.all(character.self_penetration(ps.rotations, pairs) <= 1.0)


def test_bad_sampler_arguments(character):
    with pytest.raises(ValueError, match="count"):
        sample_poses(-1, 0, JOINTS, character.bind_rotations)
    with pytest.raises(ValueError, match="unknown joint 'left_elbw'"):
        sample_poses(5, 0, ["left_elbw"], character.bind_rotations)
    with pytest.raises(ValueError, match="distribution"):
        sample_poses(5, 0, JOINTS, character.bind_rotations, "poisson")


def test_pose_set_round_trip(tmp_path, character):
    ps, _ = sample_poses(10, 5, JOINTS, character.bind_rotations)
    ps.per_pose["frame_index"] = np.arange(10)
    path = tmp_path / "p.npz"
    ps.save(str(path))
    back = load_pose_set(str(path))
    assert np.allclose(back.rotations, ps.rotations)
    assert back.seed == 5 and back.source == "random"
    assert back.meta["joints"] == JOINTS
    assert np.array_equal(back.per_pose["frame_index"], np.arange(10))


def test_pose_set_bad_files(tmp_path):
    bad = tmp_path / "nan.npz"
    q = np.zeros((2, 24, 4))
    q[..., 3] = 1.0
    q[0, 3, 0] = np.nan
    np.savez(bad, joint_names=np.array(JOINT_NAMES), rotations=q)
    with pytest.raises(PoseSetError, match="nan.npz: rotations contain NaN"):
        load_pose_set(str(bad))
    shape = tmp_path / "shape.npz"
    np.savez(shape, joint_names=np.array(JOINT_NAMES), rotations=np.zeros((2, 23, 4)))
    with pytest.raises(PoseSetError, match="shape"):
        load_pose_set(str(shape))
    with pytest.raises(PoseSetError, match="not found"):
        load_pose_set(str(tmp_path / "missing.npz"))
    empty = tmp_path / "empty.npz"
    np.savez(empty, joint_names=np.array(JOINT_NAMES), rotations=np.zeros((0, 24, 4)))
    with pytest.raises(PoseSetError, match="empty"):
        load_pose_set(str(empty))


def test_swing_twist_recomposes():
    rng = np.random.default_rng(0)
    q = rot.normalize(rng.normal(size=(100, 4)))
    axis = np.array([0.0, 1.0, 0.0])
    sw, tw = rot.swing_twist(q, axis)
    assert np.allclose(sw @ axis, 0.0, atol=1e-9)
    back = rot.multiply(rot.from_rotvec(sw), rot.from_rotvec(tw[:, None] * axis))
    assert np.allclose(np.abs(np.sum(back * q, axis=-1)), 1.0, atol=1e-9)


def test_most_different_covers_the_pool_better_than_random(character):
    from poses.keyframes import rotation_features, standardise
    from poses.selection import most_different

    pool, _ = sample_poses(800, 4, JOINTS, character.bind_rotations)
    f = standardise(rotation_features(pool.rotations, JOINTS))
    pick = most_different(f, 40, seed=1)
    assert len(set(pick.tolist())) == 40 and np.array_equal(pick, most_different(f, 40, seed=1))
    rand = np.random.default_rng(1).choice(len(f), 40, replace=False)

    def coverage(idx):  # the covering radius: distance of the worst-covered pool pose to its nearest picked one
        return np.linalg.norm(f[:, None] - f[idx][None], axis=2).min(axis=1).max()

    def spread(idx):  # the closest two picked poses
        d = np.linalg.norm(f[idx][:, None] - f[idx][None], axis=2)
        return d[np.triu_indices(len(idx), 1)].min()

    assert coverage(pick) < coverage(rand) and spread(pick) > 1.5 * spread(rand)


def test_remix_takes_each_bone_group_from_a_frame(character):
    from poses.selection import BONE_GROUPS, remix
    from poses.walk import walk_cycle

    frames, _ = walk_cycle(6.0, 30.0)
    q, rejected = remix(frames, 50, seed=3)
    again, _ = remix(frames, 50, seed=3)
    assert q.shape == (50, 24, 4) and np.array_equal(q, again) and rejected == 0
    canon = rot.canonical(frames)
    for group in BONE_GROUPS.values():
        idx = [JOINT_INDEX[j] for j in group]
        for p in q[:10]:
            assert np.abs(canon[:, idx] - p[idx][None]).max(axis=(1, 2)).min() < 1e-12  # a real frame's rotations
    # the groups come from different frames: the remix is not just the frames again
    whole = np.abs(canon[None] - q[:, None]).max(axis=(2, 3)).min(axis=1)
    assert (whole > 1e-6).mean() > 0.9


def test_pose_sources_from_the_config(character, tmp_path):
    from pipeline.config import load_config
    from pipeline.dataset.inputs import describe_pose_set, sample_pose_set
    from poses.walk import write_walk

    write_walk(str(tmp_path / "w.npz"), seconds=4.0)
    far = sample_pose_set(load_config(None, ["poses.selection='most_different'", "poses.candidates=4"]), 30,
                          character)
    assert len(far) == 30 and far.meta["selection"] == "most_different" and far.meta["pool"] == 120
    mix = sample_pose_set(load_config(None, ["poses.distribution='remix'", f"poses.remix_files=['{tmp_path}/w.npz']"]),
                          20, character)
    assert len(mix) == 20 and mix.meta["distribution"] == "remix"
    assert np.all(character.self_penetration(mix.rotations, character.proxy_pairs_to_check()) <= 1.0)
    # the run header says which source it was, not just "random"
    assert describe_pose_set(far).startswith("30 poses from random (uniform; the 30 most different of 120)")
    assert describe_pose_set(mix).startswith("20 poses from random (remix of w.npz)")


def test_benchmark_poses_take_any_mix_including_none_of_a_kind():
    from poses.benchmark import benchmark_poses
    from sim.character import Character

    bind = Character().bind_rotations
    keep = lambda q: np.zeros(len(q), dtype=bool)  # noqa: E731 - reject nothing
    q, labels = benchmark_poses(["left_shoulder", "right_elbow"], bind, keep, 2, 0, 1)
    assert q.shape == (3, *bind.shape) and labels == ["random", "random", "limits"]
    q, labels = benchmark_poses(["left_shoulder", "right_elbow"], bind, keep, 1, 2, 0)
    assert q.shape == (3, *bind.shape) and labels == ["random", "keyframe", "keyframe"]
