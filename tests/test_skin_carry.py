"""settle.skin_carry: the skin carries the cloth through the transition (sim.kernels.carry_with_skin)."""

import dataclasses

import numpy as np
import pytest

from tests.meshes import grid_mesh


def _patch_settle(ch, skin_carry: bool, start_rot, target_rot, frames: int):
    """A patch above the head and 12 cm in front of the root's axis (the turn moves it under the 10 cm-a-frame
    explosion verdict), every vertex skinned to the root joint alone, settled for `frames` frames of a 0.1 s
    transition from `start_rot` to `target_rot` at 5 substeps (odd: with no bodies in the model, the odd-substep
    buffer swap once crashed); returns (start, end) vertices."""
    from sim.scene import ClothMaterial, ContactSettings
    from sim.settle import BatchSettler, SettleSettings
    from sim.skinning import SkinWeights

    v, f = grid_mesh(4, (-3.0, 3.0), (215.0, 221.0), z=12.0)
    skin = SkinWeights(np.zeros((len(v), 4), np.int32), np.tile([1.0, 0.0, 0.0, 0.0], (len(v), 1)))
    s = dataclasses.replace(SettleSettings(), substeps=5, transition_s=0.1, max_frames=frames,
                            skin_carry=skin_carry)
    settler = BatchSettler(v, f, ch, 1, ClothMaterial(), ContactSettings(), s, "cpu", np.array([], np.int64),
                           skin=skin)
    r = settler.run(v.astype(np.float32), target_rot[None], start_rotations=start_rot[None])
    return v, r.positions[0]


def test_the_skin_carries_the_cloth_with_its_bone_and_only_then():
    """The root turns 90 degrees about the vertical in the transition: a patch skinned to it alone turns with it
    under skin_carry (it falls only a few cm meanwhile) and does not turn without it. Fails if the carry kernel
    does not run, maps the increment the wrong way round, or runs without the setting."""
    from poses import rotations as rot
    from sim.character import Character

    ch = Character()
    start = ch.bind_rotations.copy()
    target = start.copy()
    target[0] = rot.multiply(rot.from_rotvec(np.array([0.0, np.pi / 2, 0.0])), start[0])  # 90 degrees about +Y
    root = np.asarray(ch.offsets[0])  # the root joint's position: the turn's axis (the drive's chain starts there)

    def heading(p):  # the centroid's angle about the root's vertical axis, degrees
        c = p.mean(axis=0) - root
        return np.degrees(np.arctan2(c[0], c[2]))

    v, carried = _patch_settle(ch, True, start, target, frames=6)
    _, dragged = _patch_settle(ch, False, start, target, frames=6)
    turned = heading(carried) - heading(v)
    assert turned == pytest.approx(90.0, abs=3.0)
    assert abs(heading(dragged) - heading(v)) < 1.0
    # the carried patch keeps its shape: a rigid turn, not a stretch
    assert np.ptp(carried[:, 1]) == pytest.approx(np.ptp(v[:, 1]), abs=0.5)


def test_a_held_pose_is_the_same_with_and_without_the_carry_bit_for_bit():
    """On a held pose nothing moves: the carry must leave every vertex and the contacts exactly as they are (no
    round-off drift of an identity transform, no body-motion change), here on the 5 cm shirt on the body."""
    from sim.character import Character
    from sim.garment import load_garment
    from sim.scene import ClothMaterial, ContactSettings
    from sim.settle import BatchSettler, SettleSettings
    from sim.skinning import compute_skin_weights
    from tests.conftest import TEST_GARMENT

    ch = Character()
    g = load_garment(TEST_GARMENT)
    skin = compute_skin_weights(g.vertices, g.faces, ch)
    bind = ch.bind_rotations[None]
    out = []
    for carry in (False, True):
        s = dataclasses.replace(SettleSettings(), substeps=5, max_frames=4, start="skinned", skin_carry=carry)
        settler = BatchSettler(g.vertices, g.faces, ch, 1, ClothMaterial(), ContactSettings(), s, "cpu", skin=skin)
        out.append(settler.run(g.vertices.astype(np.float32), bind, start_rotations=bind).positions[0])
    assert np.array_equal(out[0], out[1])
    assert not np.array_equal(out[0], g.vertices.astype(np.float32))  # it did settle: the frames ran


def test_skin_carry_needs_skin_weights():
    from sim.character import Character
    from sim.scene import ClothMaterial, ContactSettings
    from sim.settle import BatchSettler, SettleSettings

    v, f = grid_mesh(3)
    with pytest.raises(ValueError, match="skin_carry"):
        BatchSettler(v, f, Character(), 1, ClothMaterial(), ContactSettings(),
                     dataclasses.replace(SettleSettings(), skin_carry=True), "cpu")

