"""sim.shared_topology: VBD's elasticity sweep reading world 0's garment for every world gives Newton's results to
the bit. On the CPU the plain kernel, alone and installed in a settle (the tiled one needs CUDA's warp shuffles:
scripts/probes/shared_topology_kernel.py checks it on a GPU)."""

import numpy as np
import pytest
import warp as wp
from test_capsule_contacts import launched_kernels

from sim.newton_compat import _solver_vbd_module
from sim.newton_compat import vbd_kernels as vbd
from sim.scene import ClothMaterial, ContactSettings
from sim.settle import BatchSettler, SettleSettings
from sim.shared_topology import check_shared_layout, install, make_plain_kernel, sweep_inputs

pytestmark = pytest.mark.integration


def _displacements(settler, kernel) -> np.ndarray:
    """One elasticity sweep over every colour from the settler's current state (no update between colours)."""
    m = settler.model
    out = wp.zeros(m.particle_count, dtype=wp.vec3, device=m.device)
    args = sweep_inputs(settler.solver, settler.state_in.particle_q)
    dt = 1.0 / (settler.settings.fps * settler.settings.substeps)
    for g in m.particle_color_groups:
        wp.launch(kernel, dim=int(g.shape[0]), inputs=[dt, g, *args], outputs=[out], device=m.device)
    return out.numpy()


def _three_poses(character) -> np.ndarray:
    from poses import rotations as rot
    from poses.skeleton import JOINT_INDEX

    q = np.tile(character.bind_rotations, (3, 1, 1))
    q[1, JOINT_INDEX["left_shoulder"]] = rot.from_rotvec([0.0, 0.0, -0.6])
    q[2, JOINT_INDEX["spine2"]] = rot.from_rotvec([0.4, 0.0, 0.0])
    return q


BUSY = dict(substeps=10, iterations=3, max_frames=100, transition_s=0.25, tolerance_cm=1e-9)  # no world finishes


def _run_spied(settler, rest, poses, frames: int, monkeypatch) -> tuple[np.ndarray, list[str]]:
    """Run `frames` frames of `poses` and return the end positions and the key of every kernel launched, in order."""
    from pipeline.bench.scaling import run_frames

    keys = launched_kernels(monkeypatch, lambda: run_frames(settler, rest, poses, frames))
    return settler.state_in.particle_q.numpy(), keys


def test_the_plain_kernel_on_shared_topology_is_newtons_to_the_bit(character, tiny):
    """Three worlds a few frames into three different poses (each world's cloth elsewhere, contacts on): every
    vertex's displacement equals Newton's `solve_elasticity`. Fails when a world reads another world's positions
    or the wrong triangles (an offset off by a world, the adjacency of the wrong vertex), or when the math drifts
    from Newton's."""
    from pipeline.bench.scaling import run_frames

    q = _three_poses(character)
    s = SettleSettings(**BUSY, shared_topology=False)
    settler = BatchSettler(tiny.vertices, tiny.faces, character, 3, ClothMaterial(), ContactSettings(), s, "cpu")
    run_frames(settler, tiny.rest, q, 6)  # stopped mid-transition: every world still busy
    newton = _displacements(settler, vbd.solve_elasticity)
    shared = _displacements(settler, make_plain_kernel(settler.scene.particles_per_world))
    nv = settler.scene.particles_per_world
    per_world = np.abs(newton).reshape(3, nv, 3).max(axis=(1, 2))
    assert (per_world > 1e-6).all() and not np.allclose(newton[:nv], newton[nv:2 * nv])  # three real, other states
    assert np.array_equal(newton, shared)


def test_the_shared_layout_check_refuses_topology_that_reaches_another_world(character, tiny):
    """The kernels' premise is checked: world 0's triangles hold world 0's vertices. A model whose first triangle
    is moved into world 1 is refused, and so is a tiled-kernel swap on a solver without one (the CPU)."""
    s = SettleSettings(substeps=10, iterations=3, max_frames=2)
    settler = BatchSettler(tiny.vertices, tiny.faces, character, 2, ClothMaterial(), ContactSettings(), s, "cpu")
    nv = settler.scene.particles_per_world
    check_shared_layout(settler.model, settler.solver.particle_adjacency, nv)  # the real layout passes
    tri = settler.model.tri_indices.numpy()
    tri[0] += nv
    settler.model.tri_indices.assign(tri)
    with pytest.raises(RuntimeError, match="reach other worlds"):
        check_shared_layout(settler.model, settler.solver.particle_adjacency, nv)
    with pytest.raises(RuntimeError, match="reach other worlds"):
        install(settler.solver, nv)  # the swap checks it too
    assert settler.solver.plain_elasticity_kernel is not None  # the default settle (shared) had installed its own


def test_a_settle_on_shared_topology_launches_it_and_ends_where_newtons_does(character, tiny, monkeypatch):
    """`settle.shared_topology` through the solver (the install and SolverVBD's own sweep launching the shared
    kernel): three worlds six frames in end on the same positions to the bit as with Newton's kernel. Fails when
    the hook launches nothing or Newton's kernel (the launch record), when it leaves Newton's module global
    swapped, or when the installed kernel drifts from Newton's in any world."""
    q = _three_poses(character)
    ends, launched = {}, {}
    for shared in (False, True):
        s = SettleSettings(**BUSY, shared_topology=shared, world_minor_sweep=False)  # the plain shared kernel
        settler = BatchSettler(tiny.vertices, tiny.faces, character, 3, ClothMaterial(), ContactSettings(), s, "cpu")
        ends[shared], keys = _run_spied(settler, tiny.rest, q, 6, monkeypatch)
        launched[shared] = set(keys)
    shared_key = make_plain_kernel(1).key
    assert vbd.solve_elasticity.key in launched[False] and shared_key not in launched[False]
    assert shared_key in launched[True] and vbd.solve_elasticity.key not in launched[True]
    assert _solver_vbd_module.solve_elasticity is vbd.solve_elasticity  # Newton's global back in place
    nv = settler.scene.particles_per_world
    moved = np.abs(ends[False].reshape(3, nv, 3) - ends[False].reshape(3, nv, 3)[:1]).max()
    assert moved > 1e-3  # the worlds are in different places: the equality below is not of three copies
    assert np.array_equal(ends[False], ends[True])
