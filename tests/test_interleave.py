"""settle.interleave_worlds: each colour's particles ordered by vertex, then world, while every world holds a pose,
so that a GPU warp runs one vertex in many worlds; Newton's order again once worlds idle. Only the launch order may
change: the same particles in each colour, and the same positions to the bit, with Newton's scattered contacts and
with the deterministic mode's per-colour gather."""

import numpy as np
import pytest
from test_shared_topology import BUSY, _run_spied, _three_poses
from test_stability import FAST

from sim.scene import ClothMaterial, ContactSettings
from sim.settle import BatchSettler, SettleSettings

pytestmark = pytest.mark.integration


def _settler(character, tiny, settings, worlds: int = 6):
    # six worlds: replicate hands each world's five colour classes to the launches in its own order, so only past
    # five worlds must some launch hold one class in two worlds
    return BatchSettler(tiny.vertices, tiny.faces, character, worlds, ClothMaterial(), ContactSettings(), settings,
                        "cpu")


@pytest.mark.parametrize("deterministic", [False, True])
def test_interleaved_colours_hold_the_same_particles_and_settle_to_the_same_bits(character, tiny, deterministic):
    """Six worlds six frames into three poses, every world busy. Fails when the reorder drops, repeats or moves a
    particle to another colour (that particle's update goes missing or runs twice), when it leaves Newton's
    world-by-world order in place, or when a colour's launch depends on its order."""
    from pipeline.bench.scaling import run_frames

    runs = []
    for mixed in (False, True):
        s = _settler(character, tiny, SettleSettings(**BUSY, deterministic=deterministic, interleave_worlds=mixed))
        run_frames(s, tiny.rest, np.tile(_three_poses(character), (2, 1, 1)), 6)
        runs.append(s)
    plain, mixed = runs
    assert plain.colour_order is None and mixed.colour_order.current == "interleaved"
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
        mixed.configure(SettleSettings(**BUSY, deterministic=deterministic, interleave_worlds=False))


def test_a_stream_interleaves_while_every_world_is_busy_and_ends_in_newtons_order(character, tiny):
    """Five poses through three worlds: interleaved until the third pose finishes (the first two finished worlds get
    the last two poses; the third has none left and idles), Newton's order from then on, in place (the arrays the
    solver launches over stay the same objects), and every pose ends where a stream in Newton's order puts it, to
    the bit. Fails when the switch never happens (frozen worlds' threads idling in busy warps), happens while all
    worlds are busy, or swaps in new arrays a captured graph would not see."""
    poses = np.tile(_three_poses(character), (2, 1, 1))[:5]
    ends = {}
    for mixed in (False, True):
        s = _settler(character, tiny, SettleSettings(**{**vars(FAST), "interleave_worlds": mixed}), worlds=3)
        arrays = list(s.model.particle_color_groups)
        seen = []
        res = s.run_stream(tiny.rest, poses, on_frame=lambda f, done, s=s, seen=seen: seen.append(
            (done, s.colour_order.current if s.colour_order else None)))
        assert all(a is b for a, b in zip(arrays, s.model.particle_color_groups, strict=True))
        ends[mixed] = np.stack([r.positions for r in res])
    orders = {o for done, o in seen if done < 3}, {o for done, o in seen if done >= 3}  # the interleaved run's
    assert orders == ({"interleaved"}, {"newton"}), seen
    assert np.array_equal(ends[False], ends[True])


def test_the_world_minor_sweep_reads_its_mirror_and_settles_to_the_same_bits(character, tiny, monkeypatch):
    """`settle.world_minor_sweep`: the elasticity sweep launches the world-minor kernel on the mirror (the iterate
    refreshed before every colour, the step's start once a step), and the settle ends on the default's positions to
    the bit (interleaved as on a GPU). Fails when the mirror is refreshed less often (the sweep reads positions a
    colour or a step old), when its
    layout or strides are wrong (another vertex's or world's position), or when the launch is not intercepted
    (Newton's kernel, or solver_vbd's `wp` left swapped)."""
    import warp as wp

    from sim.newton_compat import _solver_vbd_module
    from sim.shared_topology import make_world_minor_kernel

    poses = np.tile(_three_poses(character), (2, 1, 1))
    ends, keys = {}, {}
    for minor in (False, True):
        s = _settler(character, tiny, SettleSettings(**BUSY, interleave_worlds=True, world_minor_sweep=minor,
                                                         fused_sweep=False))  # Newton's colour loop
        ends[minor], keys[minor] = _run_spied(s, tiny.rest, poses, 6, monkeypatch)
    minor_key = make_world_minor_kernel(1).key
    colours = len(s.model.particle_color_groups)
    sweeps = keys[True].count(minor_key)
    assert minor_key not in keys[False] and sweeps > 0
    # the iterate before every colour's launch, the step's start positions once a step
    assert keys[True].count("_to_world_minor") == sweeps + keys[True].count("advance_time")
    assert sweeps % colours == 0
    assert _solver_vbd_module.wp is wp  # Newton's module sees Warp itself again
    assert np.array_equal(ends[False], ends[True])
    # on Newton's own kernel (a topology copy per world) the mirror does not apply: the settle keeps Newton's sweep
    newton = _settler(character, tiny, SettleSettings(**BUSY, shared_topology=False, world_minor_sweep=True))
    assert newton.solver.elasticity_mirror is None and newton.solver.plain_elasticity_kernel is None
