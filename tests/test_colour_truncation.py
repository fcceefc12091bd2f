"""settle.colour_truncation: Newton's truncation after an iteration's first colour runs over that colour's
particles only, and the world-minor mirror copies only the particles that moved. Only the work may change: the same
positions to the bit as Newton's truncation over every particle after every colour."""

import numpy as np
import pytest
from test_shared_topology import BUSY, _run_spied, _three_poses

from sim.scene import ClothMaterial, ContactSettings
from sim.settle import BatchSettler, SettleSettings

pytestmark = pytest.mark.integration


@pytest.mark.parametrize("world_minor", [False, True])
def test_the_colour_truncation_settles_to_newtons_bits(character, tiny, world_minor, monkeypatch):
    """Six worlds six frames into three poses (the Chebyshev blend on, as by default). Fails when the restricted
    launch skips a particle that moves (a colour's own, or every particle in an iteration's first colour, where the
    blend's positions are carried into Newton's form), when it runs the math differently, when the mirror misses
    a moved particle, or when the launches are not intercepted at all (the launch counts)."""
    import warp as wp

    from sim.newton_compat import _solver_vbd_module, vbd_kernels

    poses = np.tile(_three_poses(character), (2, 1, 1))
    ends, keys = {}, {}
    for on in (False, True):
        s = BatchSettler(tiny.vertices, tiny.faces, character, 6, ClothMaterial(), ContactSettings(),
                         SettleSettings(**BUSY, interleave_worlds=True, world_minor_sweep=world_minor,
                                        colour_truncation=on, fused_sweep=False), "cpu")  # Newton's loop
        assert s.settings.chebyshev_rho > 0  # the blend is what makes an iteration's first colour special
        ends[on], keys[on] = _run_spied(s, tiny.rest, poses, 6, monkeypatch)
    assert _solver_vbd_module.wp is wp
    newton_key = vbd_kernels.apply_truncation_ts.key
    colours = len(s.model.particle_color_groups)
    steps = keys[True].count("advance_time")
    iterations = steps * BUSY["iterations"]
    # Newton also truncates once a step after its initial guess, outside the iterations: that one stays its own
    assert keys[False].count(newton_key) == iterations * colours + steps and "_truncate_colour" not in keys[False]
    assert keys[True].count(newton_key) == iterations + steps  # and the first colour of each iteration
    assert keys[True].count("_truncate_colour") == iterations * (colours - 1)
    if world_minor:  # every colour after an iteration's second copies only the previous colour's particles
        assert keys[True].count("_to_world_minor_ids") == iterations * (colours - 2)
    nv = s.scene.particles_per_world
    moved = np.abs(ends[False].reshape(6, nv, 3) - ends[False].reshape(6, nv, 3)[:1]).max()
    assert moved > 1e-3  # the worlds are in different places: the equality below is not of copies
    assert np.array_equal(ends[False], ends[True])


def test_the_truncation_runs_over_the_colour_sorted_by_particle():
    """The launch gets the colour's own particles in ascending order (interleaved, consecutive threads were a world
    apart: 1.05x slower a frame on an H200), and ids it was not built for as they come. Fails when the sort or the
    lookup by the colour array's address is dropped, or when the sorted copy holds another set."""
    import warp as wp

    from sim.scene import interleaved_ids
    from sim.shared_topology import ColourTruncation

    nv = 7  # three worlds of seven vertices
    colour = np.array([2, 5, 0 + nv, 3 + nv, 6 + nv, 1 + 2 * nv, 4 + 2 * nv], dtype=np.int32)
    group = wp.array(interleaved_ids(colour, nv), dtype=wp.int32, device="cpu")
    assert not np.all(np.diff(group.numpy()) > 0)  # the launch order is not already sorted
    truncation = ColourTruncation([group])
    seen = []
    truncation(lambda kernel, dim, inputs, device: seen.append((dim, inputs[0].numpy())), group, [], [], "cpu")
    other = wp.array([9, 1], dtype=wp.int32, device="cpu")
    truncation(lambda kernel, dim, inputs, device: seen.append((dim, inputs[0].numpy())), other, [], [], "cpu")
    assert seen[0][0] == len(colour) and np.array_equal(seen[0][1], np.sort(colour))
    assert np.array_equal(seen[1][1], [9, 1])
