"""settle.hold_damping_rate: the velocity damping once the body is at its pose (sim.kernels.damp_velocity_held)."""

import dataclasses

import numpy as np
import pytest
import warp as wp

from poses import rotations as rot
from poses.skeleton import JOINT_INDEX
from sim import kernels
from sim.scene import ClothMaterial, ContactSettings
from sim.settle import BatchSettler, SettleSettings


def test_each_world_damps_by_its_own_phase():
    """A world whose clock runs damps at the moving rate; one stopped at its stage's end, or any world of a start
    already on the pose, at the hold's."""
    world = np.repeat(np.arange(3, dtype=np.int32), 2)

    def damped(held_from_start: int) -> np.ndarray:
        with wp.ScopedDevice("cpu"):
            qd = wp.array(np.ones((6, 3), np.float32), dtype=wp.vec3)
            wp.launch(kernels.damp_velocity_held, dim=6,
                      inputs=[qd, wp.array(world, dtype=wp.int32), wp.array([0.1, 0.5, 0.49], dtype=float),
                              wp.array([0.5, 0.5, 0.5], dtype=float), 0.9, 0.5, held_from_start])
            return qd.numpy()[::2, 0]

    np.testing.assert_allclose(damped(0), [0.9, 0.5, 0.9])
    np.testing.assert_allclose(damped(1), [0.5, 0.5, 0.5])


@pytest.mark.integration
def test_the_hold_damping_leaves_the_transition_alone_and_ends_the_hold_sooner(character, tiny):
    """The same path to the bit while the body moves; after it the heavier damping brings the cloth to rest in
    fewer frames, balanced, next to where one rate throughout puts it."""
    poses = np.tile(character.bind_rotations, (2, 1, 1))
    poses[0, JOINT_INDEX["left_shoulder"]] = rot.from_rotvec([0.0, 0.0, -0.6])
    poses[1, JOINT_INDEX["spine2"]] = rot.from_rotvec([0.3, 0.0, 0.0])
    base = SettleSettings(substeps=10, iterations=3, max_frames=150, transition_s=0.25)
    moving = int(np.ceil(base.transition_s * base.fps)) - 1  # the last frame whose every step moves the body

    def settle(rate: float):
        settings = dataclasses.replace(base, hold_damping_rate=rate)
        settler = BatchSettler(tiny.vertices, tiny.faces, character, 2, ClothMaterial(), ContactSettings(),
                               settings, "cpu")
        seen = {}

        def record(frame: int, _done: int) -> None:
            if frame == moving:
                seen["q"] = settler._gather(np.arange(2))[0]

        res = settler.run_stream(tiny.rest, poses, on_frame=record)
        return res, seen["q"]

    one, one_q = settle(base.damping_rate)
    held, held_q = settle(4.0 * base.damping_rate)
    np.testing.assert_array_equal(one_q, held_q)
    assert all(r.converged and r.force_residual < base.equilibrium_tol for r in one + held)
    frames = np.array([[r.frames for r in one], [r.frames for r in held]])
    assert (frames[1] < frames[0]).all(), frames
    apart = np.linalg.norm(np.stack([r.positions for r in one]) - np.stack([r.positions for r in held]), axis=-1)
    assert apart.mean() < 0.1, apart.mean()  # cm: a fraction of the tiny shirt's 5 cm edges


def test_the_rest_drape_damps_at_one_rate_and_keeps_its_cache_key(shirt, character):
    """The drape falls from where the garment was authored onto a body that never moves: the hold's rate would
    change that fall (and every delta with it), so it keeps one rate, and the hold's rate picks no other drape."""
    from sim.drape import drape_cache_path, drape_settle_settings
    from sim.settings import DrapeSettings

    drape = DrapeSettings()
    a, b = SettleSettings(hold_damping_rate=24.0), SettleSettings(hold_damping_rate=96.0)
    assert drape_settle_settings(b, drape).hold_damping_rate == b.damping_rate

    def key(s: SettleSettings) -> str:
        return drape_cache_path(shirt, character, ClothMaterial(), ContactSettings(), s, drape, "cpu", {})

    assert key(a) == key(b)
    assert key(a) != key(dataclasses.replace(a, damping_rate=20.0))  # the rate the drape does read
