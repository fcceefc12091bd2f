"""CPU integration: the batched Newton settle on a coarse shirt converges, stays finite and outside the body."""

import dataclasses

import numpy as np
import pytest

from poses import rotations as rot
from poses.skeleton import JOINT_INDEX
from sim.quality import edge_strain, unique_edges
from sim.scene import ClothMaterial, ContactSettings
from sim.settle import BatchSettler, SettleSettings

pytestmark = pytest.mark.integration

SETTINGS = SettleSettings(substeps=10, max_frames=120, transition_s=0.3)  # half the default's steps: CPU-sized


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
    settings = SETTINGS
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
    on average (not bitwise: the batch changes the order in which contacts are summed)."""
    settings = SETTINGS
    one = BatchSettler(coarse_shirt.vertices, coarse_shirt.faces, character, 1, ClothMaterial(), ContactSettings(),
                       settings, "cpu").run(coarse_shirt.vertices, poses[2:3])
    d = np.linalg.norm(one.positions[0] - settled.positions[2], axis=1)
    assert d.mean() < 0.05 and np.percentile(d, 95) < 0.1


def test_continuous_batching_refills_worlds(character, coarse_shirt, poses, settled):
    """Five poses through two worlds: every world is refilled as soon as its pose settles, and each pose comes out
    as it does in a plain batch. Not bitwise: a different world index changes the order contact forces are summed
    in, and a few hem vertices near a fold can then settle up to ~1 cm apart; the mean stays below half a mm."""
    settings = SETTINGS
    s = BatchSettler(coarse_shirt.vertices, coarse_shirt.faces, character, 2, ClothMaterial(), ContactSettings(),
                     settings, "cpu")
    order = [0, 1, 2, 1, 0]
    seen = []
    res = s.run_stream(coarse_shirt.vertices, poses[order], on_done=lambda r: seen.append(r.index))
    assert sorted(seen) == list(range(5)) and [r.index for r in res] == list(range(5))
    # the stream's counters: a world is busy for its poses' frames only, so with 5 poses in 2 worlds one world
    # idles at the end; the stream ran as long as its busier world
    stats = s.take_stats()
    assert stats.busy_world_frames == sum(r.frames for r in res) and stats.world_frames == 2 * stats.frames
    assert sum(r.frames for r in res) / 2 <= stats.frames < sum(r.frames for r in res) and stats.occupancy < 1
    # the wall time by phase of the loop: on the CPU the frame runs inside its launch; every pose was harvested and
    # its world refilled; the phases cover the loop (not the first load and the final sync) and never overlap
    phases = {k: getattr(stats, f"{k}_s") for k in stats.PHASES}
    assert phases["launch"] > 0.5 * stats.wall_s and phases["harvest"] > 0 and phases["refill"] > 0, phases
    assert 0.9 * stats.wall_s < sum(phases.values()) <= stats.wall_s, (phases, stats.wall_s)
    assert "by phase (ms a frame): launch" in stats.describe()
    assert s.take_stats().frames == 0  # handed on once
    for r, p in zip(res, order):
        assert r.converged and not r.non_finite
        d = np.linalg.norm(r.positions - settled.positions[p], axis=1)
        # the polish stops within equilibrium_tol, and in that slack a reordered sum drifts a few mm at p95
        # (measured 0.35 mm mean, 1.6 mm p95 with stillness at 0.01 cm and plain iterations; 0.71 / 3.4 mm with
        # the 0.02 cm and Chebyshev of 2026-12-23); a world that kept state from its previous pose would be
        # centimetres off
        assert d.mean() < 0.1 and np.percentile(d, 95) < 0.6, (p, d.mean(), np.percentile(d, 95))


def _two_layer_patch(gap_cm: float) -> tuple[np.ndarray, np.ndarray]:
    """Two horizontal 16 x 16 cm cloth layers `gap_cm` apart, just above the head (its crest is at y = 174)."""
    from tests.meshes import grid_mesh

    v, f = grid_mesh(7, x=(-8.0, 8.0), y=(-11.0, 5.0))
    lower = np.stack([v[:, 0], np.full(len(v), 175.0), v[:, 1]], 1)
    upper = lower + [0.0, gap_cm, 0.0]
    return np.concatenate([lower, upper]), np.concatenate([f, f + len(v)])


@pytest.mark.parametrize("self_contact", [True, False])
def test_self_contact_keeps_layers_apart(character, self_contact):
    """Two layers fall onto the head: with self-contact the upper one rests on the lower, without it the upper
    falls through onto the head (so the check can fail). Runs Newton's self-contact setup with our settings."""
    v, f = _two_layer_patch(1.0)
    settings = SettleSettings(max_frames=40, transition_s=0.0, substeps=10, self_contact=self_contact)
    r = BatchSettler(v, f, character, 1, ClothMaterial(), ContactSettings(), settings, "cpu").run(
        v, character.bind_rotations[None])
    assert np.isfinite(r.positions).all()
    n = len(v) // 2
    top = (np.abs(v[:n, 0]) < 3.0) & (np.abs(v[:n, 2] + 3.0) < 3.0)  # the vertices over the crest
    gap = r.positions[0, n:][top, 1] - r.positions[0, :n][top, 1]
    if self_contact:
        assert gap.min() > 0.1, gap
    else:
        assert np.median(gap) < 0.1, gap


def test_cpu_settle_is_deterministic_with_sized_contact_buffers(character, coarse_shirt, poses, settled):
    """The same batch settled with Newton's own contact sizing (a slot per particle-proxy pair,
    contact.max_per_particle = 0) is the default's, bit for bit: the default's 3 slots a particle shrink Newton's
    contact buffers (and the launches over them) far below that, and while the peak fits that changes no result.
    Fails on any nondeterminism or a capacity that drops contacts."""
    assert ContactSettings().max_per_particle > 0  # the default sizes the buffers
    s = BatchSettler(coarse_shirt.vertices, coarse_shirt.faces, character, 3, ClothMaterial(),
                     ContactSettings(max_per_particle=0.0), SETTINGS, "cpu")
    sized = BatchSettler(coarse_shirt.vertices, coarse_shirt.faces, character, 3, ClothMaterial(),
                         ContactSettings(), SETTINGS, "cpu")  # built only to read its sizes
    assert sized.pipeline.soft_contact_max < s.pipeline.soft_contact_max / 4
    full = s.run(coarse_shirt.vertices, poses)
    assert 0 < s.check_contact_capacity() <= sized.pipeline.soft_contact_max  # the default's slots would hold them
    np.testing.assert_array_equal(full.positions, settled.positions)
    np.testing.assert_array_equal(full.frames, settled.frames)


def test_contact_overflow_stops_the_settle(character, coarse_shirt, poses):
    """Too few contact slots: the settle stops with an error naming the setting instead of dropping contacts."""
    from sim.settle import ContactCapacityError

    settings = dataclasses.replace(SETTINGS, max_frames=5)
    s = BatchSettler(coarse_shirt.vertices, coarse_shirt.faces, character, 3, ClothMaterial(),
                     ContactSettings(max_per_particle=0.01), settings, "cpu")
    with pytest.raises(ContactCapacityError, match="contact.max_per_particle"):
        s.run(coarse_shirt.vertices, poses)
