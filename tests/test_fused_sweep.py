"""settle.fused_sweep: each colour's body contacts and truncation inside the world-minor sweep give the default's
positions to the bit on the CPU, with one launch a colour where Newton's loop has three, and each particle's
contact list holds exactly its own records. settle.lean_bending: the bending term for its own vertex only is
Newton's to the bit."""

import logging

import numpy as np
import pytest
from test_capsule_contacts import launched_kernels
from test_shared_topology import BUSY, _three_poses

from sim.fused_sweep import make_fused_kernel
from sim.newton_compat import vbd_kernels as vbd
from sim.scene import ClothMaterial, ContactSettings
from sim.settle import BatchSettler, SettleSettings

pytestmark = pytest.mark.integration


def _settler(character, tiny, fused: bool, contact: ContactSettings | None = None, worlds: int = 6,
             lean: bool = False):
    s = SettleSettings(**BUSY, interleave_worlds=True, world_minor_sweep=True, fused_sweep=fused, lean_bending=lean)
    return BatchSettler(tiny.vertices, tiny.faces, character, worlds, ClothMaterial(), contact or ContactSettings(),
                        s, "cpu")


def test_the_fused_sweep_settles_to_the_defaults_bits(character, tiny, monkeypatch):
    """Six worlds (three poses twice) eight frames in, the cloth on the body with particles touching two capsules:
    the same positions to the bit as Newton's colour loop. Fails when a particle's contacts are dropped or counted
    twice, when the first colour's truncation over every particle is skipped (the blend's positions keep their
    form), when the mirror is refreshed with another colour's particles, or when the position write is not
    Newton's truncation. (Two contacts sum to the same bits in either order; no particle here touches three.)
    The launch record: the fused kernel once a colour, no contact scatter, Newton's truncation once an iteration
    (its first colour) and once a step (its guess). With settle.lean_bending the same bits again."""
    from pipeline.bench.scaling import run_frames

    poses = np.tile(_three_poses(character), (2, 1, 1))
    ends, keys = {}, {}
    for fused in (False, True):
        s = _settler(character, tiny, fused)
        keys[fused] = launched_kernels(monkeypatch, lambda s=s: run_frames(s, tiny.rest, poses, 8))
        ends[fused] = s.state_in.particle_q.numpy()
    lean = _settler(character, tiny, True, lean=True)  # settle.lean_bending: the same bits again
    run_frames(lean, tiny.rest, poses, 8)
    assert np.array_equal(ends[False], lean.state_in.particle_q.numpy())
    per_particle = s.collider.particle_contact_n.numpy()
    assert per_particle.max() >= 2  # the sum order of a particle's contacts is tested
    fused_key = make_fused_kernel(1, 1).key
    colours = len(s.model.particle_color_groups)
    sweeps = keys[True].count(fused_key)
    iterations = sweeps // colours
    assert sweeps > 0 and sweeps % colours == 0 and fused_key not in keys[False]
    assert vbd.scatter_particle_body_contact_force_and_hessian.key not in keys[True]
    assert keys[False].count(vbd.scatter_particle_body_contact_force_and_hessian.key) == sweeps
    truncations = keys[True].count(vbd.apply_truncation_ts.key)
    assert truncations < keys[False].count(vbd.apply_truncation_ts.key)
    assert iterations <= truncations <= 2 * iterations  # the first colour's (and any the step's guess runs)
    moved = np.abs(ends[True] - ends[False][:1]).max()
    assert moved > 1e-3  # the worlds are elsewhere: the equality is not of copies of the start
    assert np.array_equal(ends[False], ends[True])


def test_each_particle_lists_its_own_contact_records_in_order(character, tiny):
    """After a few frames on the body: every particle's list holds the indices of exactly the records whose
    particle it is, in record order, and the lists cover every record once. Fails when a list is not cleared
    between collides, a record goes to another particle's list, or a frozen particle keeps old contacts."""
    from pipeline.bench.scaling import run_frames

    s = _settler(character, tiny, True, worlds=3)
    run_frames(s, tiny.rest, _three_poses(character), 6)
    c = s.contacts
    count = int(c.soft_contact_count.numpy()[0])
    owner = c.soft_contact_particle.numpy()[:count]
    n = s.collider.particle_contact_n.numpy()
    ids = s.collider.particle_contact_ids.numpy().reshape(-1, s.collider.slots)
    assert count > 0 and n.sum() == count
    for p in np.flatnonzero(n):
        assert np.array_equal(ids[p, :n[p]], np.flatnonzero(owner == p))


def test_the_fused_sweep_falls_back_without_the_capsule_kernel(character, tiny, caplog):
    """With Newton's contact generation there are no per-particle lists: the settle says so and runs Newton's
    colour loop (no fused sweep installed) rather than settling without body contacts."""
    with caplog.at_level(logging.WARNING):
        s = _settler(character, tiny, True, contact=ContactSettings(capsule_kernel=False), worlds=2)
    assert s.solver.fused_sweep is None
    assert "fused_sweep" in caplog.text


def test_the_lean_bending_term_is_newtons_for_every_vertex_of_an_edge(character, tiny):
    """Every bending edge of three worlds a few frames into three poses, each of its four vertices, with and without
    damping: sim.lean_bending's force and Hessian equal Newton's to the bit. Fails when a vertex order takes
    another vertex's normal derivatives (or misses one of the two an edge end has), when a skew's sign is flipped,
    or when the damping term drifts from Newton's."""
    import warp as wp

    from pipeline.bench.scaling import run_frames
    from sim.lean_bending import bending_force_hessian

    @wp.kernel(enable_backward=False)
    def both(pos: wp.array[wp.vec3], prev: wp.array[wp.vec3], edges: wp.array2d[wp.int32],
             rest_angle: wp.array[float], rest_length: wp.array[float], ke: float, kd: float, dt: float,
             out: wp.array2d[float]):
        e, order = wp.tid()
        f0, h0 = vbd.evaluate_dihedral_angle_based_bending_force_hessian(e, order, pos, prev, edges, rest_angle,
                                                                         rest_length, ke, kd, dt)
        f1, h1 = bending_force_hessian(e, order, pos, prev, edges, rest_angle, rest_length, ke, kd, dt)
        row = e * 4 + order
        for k in range(3):
            out[row, k] = f0[k]
            out[row, 12 + k] = f1[k]
            for j in range(3):
                out[row, 3 + 3 * k + j] = h0[k, j]
                out[row, 15 + 3 * k + j] = h1[k, j]

    s = _settler(character, tiny, True, worlds=3)
    run_frames(s, tiny.rest, _three_poses(character), 6)
    m = s.model
    prev = wp.array(s.state_in.particle_q.numpy() - 0.01, dtype=wp.vec3)  # a step's start a little elsewhere
    for kd in (0.0, 0.5):
        out = wp.zeros((m.edge_count * 4, 24), dtype=float)
        wp.launch(both, dim=(m.edge_count, 4), inputs=[s.state_in.particle_q, prev, m.edge_indices,
                                                       m.edge_rest_angle, m.edge_rest_length, 50.0, kd, 1e-3,
                                                       out])
        o = out.numpy()
        assert (np.abs(o[:, :3]).max(axis=1) > 0).mean() > 0.9  # real bent edges, not the early exits
        assert np.array_equal(o[:, :12], o[:, 12:])


def _kernel_registers():
    import importlib.util
    import os

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts", "probes",
                        "kernel_registers.py")
    spec = importlib.util.spec_from_file_location("_kernel_registers", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_launch_settings_reach_the_sweep_and_its_cubin(character, tiny):
    """settle.sweep_block_dim, sweep_max_registers, sweep_min_blocks and sweep_shared_spill reach the fused sweep:
    its launch's threads a block, and its sm_90 cubin (NVRTC compiles it here, no GPU needed): a cap of 64
    registers is kept with a local spill, launch bounds of 3 blocks of 256 spill to shared memory and nothing to
    local memory, and the kernel without either takes more registers and spills nothing. Fails when a setting
    is lost on the way to the launch or the kernel, or when the probe's cubin reader reads another attribute.
    The occupancy arithmetic is checked against the CUDA occupancy calculator's counts for sm_90 (65 536
    registers, 256 a warp at a time, 228 KB of shared memory)."""
    kr = _kernel_registers()

    def sweep(**launch):
        s = SettleSettings(**BUSY, interleave_worlds=True, world_minor_sweep=True, fused_sweep=True,
                           lean_bending=True, **launch)
        b = BatchSettler(tiny.vertices, tiny.faces, character, 2, ClothMaterial(), ContactSettings(), s, "cpu")
        return b.solver.fused_sweep

    capped = sweep(sweep_block_dim=64, sweep_max_registers=64)
    assert capped is not None and capped.block_dim == 64
    regs, stack, shared = kr.kernel_usage(capped.kernel)
    free = sweep()
    assert free.block_dim == SettleSettings().sweep_block_dim
    free_regs, free_stack, free_shared = kr.kernel_usage(free.kernel)
    assert regs <= 64 < free_regs and stack > 0 == free_stack and shared == free_shared
    bounded = sweep(sweep_block_dim=256, sweep_min_blocks=3, sweep_shared_spill=True)
    b_regs, b_stack, b_shared = kr.kernel_usage(bounded.kernel)
    assert b_regs <= 65536 // (3 * 256) and b_stack == 0 and b_shared > free_shared
    assert [kr.resident_warps(r, b) for r, b in ((128, 256), (95, 256), (95, 128), (80, 256), (64, 256))] == [
        16, 16, 20, 24, 32]
    assert kr.resident_warps(80, 256, 100 * 1024) == 16  # shared memory, not registers, holds it to 2 blocks
