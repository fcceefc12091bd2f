"""CPU integration: the batched Newton settle on a coarse shirt converges, stays finite and outside the body."""

import numpy as np
import pytest

from poses import rotations as rot
from poses.skeleton import JOINT_INDEX
from sim.quality import edge_strain, unique_edges
from sim.scene import ClothMaterial, ContactSettings
from sim.settle import BatchSettler, SettleSettings

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def poses(character):
    q = np.tile(character.bind_rotations, (3, 1, 1))
    q[1, JOINT_INDEX["left_shoulder"]] = rot.from_rotvec([0.0, 0.0, -0.5])  # left arm raised towards horizontal
    q[1, JOINT_INDEX["right_elbow"]] = rot.from_rotvec([0.0, 1.2, 0.0])
    q[2, JOINT_INDEX["spine2"]] = rot.from_rotvec([0.3, 0.0, 0.0])  # bend forward
    q[2, JOINT_INDEX["neck"]] = rot.from_rotvec([0.0, 0.4, 0.0])
    return q


@pytest.fixture(scope="module")
def settled(character, coarse_shirt, poses):
    settings = SettleSettings(max_frames=120, transition_s=0.3)
    s = BatchSettler(coarse_shirt.vertices, coarse_shirt.faces, character, 3, ClothMaterial(), ContactSettings(),
                     settings, "cpu")
    return s.run(coarse_shirt.vertices, poses)


def test_settle_converges_finite_and_outside(settled, character, coarse_shirt, poses):
    assert settled.converged.all(), settled.frames
    assert not settled.non_finite.any()
    assert np.isfinite(settled.positions).all()
    for i in range(len(poses)):
        sdf = character.proxy_sdf(settled.positions[i], poses[i])
        assert sdf.min() > -0.3, f"pose {i}: vertex {sdf.argmin()} is {-sdf.min():.2f} cm inside the body"
    strain = edge_strain(settled.positions, coarse_shirt.vertices, unique_edges(coarse_shirt.faces))
    assert np.abs(strain).max() < 0.3


def test_garment_follows_the_pose(settled, coarse_shirt):
    """The raised left arm lifts the left sleeve; the right sleeve stays near its rest height."""
    v = coarse_shirt.vertices
    left = v[:, 0] > 24.0
    right = v[:, 0] < -24.0
    rest_pose = settled.positions[0]
    raised = settled.positions[1]
    assert raised[left, 1].mean() - rest_pose[left, 1].mean() > 3.0
    assert abs(raised[right, 1].mean() - rest_pose[right, 1].mean()) < 3.0


def test_batch_worlds_are_independent(character, coarse_shirt, poses, settled):
    """Worlds do not touch each other: a world settled alone matches it inside the batch to well under a millimetre
    (not bitwise: the batch changes the order in which contacts are gathered)."""
    settings = SettleSettings(max_frames=120, transition_s=0.3)
    one = BatchSettler(coarse_shirt.vertices, coarse_shirt.faces, character, 1, ClothMaterial(), ContactSettings(),
                       settings, "cpu").run(coarse_shirt.vertices, poses[2:3])
    assert np.abs(one.positions[0] - settled.positions[2]).max() < 0.05


def test_cpu_settle_is_deterministic(character, coarse_shirt, poses, settled):
    settings = SettleSettings(max_frames=120, transition_s=0.3)
    again = BatchSettler(coarse_shirt.vertices, coarse_shirt.faces, character, 3, ClothMaterial(), ContactSettings(),
                         settings, "cpu").run(coarse_shirt.vertices, poses)
    assert np.array_equal(again.positions, settled.positions)
    assert np.array_equal(again.frames, settled.frames)
