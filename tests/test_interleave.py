"""settle.interleave_worlds: each colour's particles ordered by vertex, then world, so that a GPU warp runs one vertex
in many worlds. Only the launch order may change: the same particles in each colour, and a settle ending on the
same positions to the bit, with Newton's scattered contacts and with the deterministic mode's per-colour gather."""

import numpy as np
import pytest

from sim.scene import ClothMaterial, ContactSettings
from sim.settle import BatchSettler, SettleSettings

from test_shared_topology import BUSY, _three_poses

pytestmark = pytest.mark.integration


def _settle(character, tiny, **edits):
    from pipeline.bench.scaling import run_frames

    s = SettleSettings(**BUSY, **edits)
    # six worlds: replicate hands each world's five colour classes to the launches in its own order, so only past
    # five worlds must some launch hold one class in two worlds
    settler = BatchSettler(tiny.vertices, tiny.faces, character, 6, ClothMaterial(), ContactSettings(), s, "cpu")
    run_frames(settler, tiny.rest, np.tile(_three_poses(character), (2, 1, 1)), 6)
    return settler


@pytest.mark.parametrize("deterministic", [False, True])
def test_interleaved_colours_hold_the_same_particles_and_settle_to_the_same_bits(character, tiny, deterministic):
    """Six worlds six frames into three poses. Fails when the reorder drops, repeats or moves a particle to
    another colour (that particle's update goes missing or runs twice), when it leaves Newton's world-by-world
    order in place, or when a colour's launch depends on its order."""
    plain = _settle(character, tiny, deterministic=deterministic)
    mixed = _settle(character, tiny, deterministic=deterministic, interleave_worlds=True)
    nv = plain.scene.particles_per_world
    shared_class = False
    for a, b in zip(plain.model.particle_color_groups, mixed.model.particle_color_groups, strict=True):
        a, b = a.numpy(), b.numpy()
        assert sorted(a.tolist()) == sorted(b.tolist())
        assert np.all(np.diff(a // nv) >= 0) and not np.any(np.diff(a % nv) == 0)  # Newton's: world by world
        v, w = b % nv, b // nv
        assert np.all(np.diff(v) >= 0) and np.all(np.diff(w)[np.diff(v) == 0] > 0)  # vertex by vertex, then world
        shared_class |= bool(np.any(np.diff(v) == 0))  # a vertex of this colour in two worlds, side by side
    assert shared_class
    q0, q1 = plain.state_in.particle_q.numpy(), mixed.state_in.particle_q.numpy()
    moved = np.abs(q0.reshape(6, nv, 3) - q0.reshape(6, nv, 3)[:1]).max()
    assert moved > 1e-3  # the worlds are in different places: the equality below is not of three copies
    assert np.array_equal(q0, q1)
    with pytest.raises(ValueError, match="colour order"):
        mixed.configure(SettleSettings(**BUSY, deterministic=deterministic))
