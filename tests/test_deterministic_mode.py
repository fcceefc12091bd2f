"""settle.deterministic: Newton's gather of the body-contact forces (one thread a particle of the colour, no
atomics) replaces its scatter, the frame's modules compile in Warp's deterministic mode, and a settle on it ends
where the default one does, to the bit (CPU)."""

import numpy as np
import pytest

from sim.scene import ClothMaterial, ContactSettings
from sim.settle import BatchSettler, SettleSettings

pytestmark = pytest.mark.integration

BUSY = dict(substeps=10, iterations=3, max_frames=100, transition_s=0.25, tolerance_cm=1e-9)  # no world finishes


def test_the_deterministic_mode_gathers_the_contact_forces_and_ends_where_the_default_does(character, tiny,
                                                                                           monkeypatch):
    """Three worlds six frames into three poses, the cloth on the body, with Newton's contacts and the capsule
    kernel's: with the mode on, the solver gathers the contact forces per particle and never scatters them (the
    launch record), the settle's modules are in Warp's deterministic mode while it runs (and back after a default
    settler is built), and the positions end on the default's to the bit (the CPU sums each particle's contacts
    in the same order either way). Fails if the setting never reaches the solver or the modules, or if the gather
    drops or doubles a contact. (Newton's colour loop: the fused sweep, which sums a particle's contacts in one
    order itself, is off.)"""
    import warp as wp

    import sim.kernels
    from pipeline.bench.scaling import run_frames
    from sim.newton_compat import soft_contact_module
    from tests.test_capsule_contacts import _three_poses, launched_kernels

    ends, launched, modes = {}, {}, {}
    for det, capsule in ((False, False), (True, False), (True, True)):
        settler = BatchSettler(tiny.vertices, tiny.faces, character, 3, ClothMaterial(),
                               ContactSettings(capsule_kernel=capsule),
                               SettleSettings(deterministic=det, fused_sweep=False, **BUSY), "cpu")
        keys = launched_kernels(monkeypatch, lambda s=settler: run_frames(s, tiny.rest, _three_poses(character), 6))
        assert settler.check_contact_capacity() > 50  # the cloth is on the body: the contacts matter
        ends[det, capsule], launched[det, capsule] = settler.state_in.particle_q.numpy(), keys
        modes[det, capsule] = [wp.get_module_options(m)["deterministic"] for m in (sim.kernels, soft_contact_module)]
    gather, scatter = "gather_particle_body_contact_force_and_hessian", "scatter_particle_body_contact_force_and_hessian"
    for key in ((True, False), (True, True)):
        assert gather in launched[key] and scatter not in launched[key]
        assert modes[key] == [wp.DeterministicMode.RUN_TO_RUN] * 2
        assert np.array_equal(ends[key], ends[False, False])
    assert scatter in launched[False, False] and gather not in launched[False, False]
    assert modes[False, False] == [wp.DeterministicMode.NOT_GUARANTEED] * 2
    BatchSettler(tiny.vertices, tiny.faces, character, 1, ClothMaterial(), ContactSettings(), SettleSettings(**BUSY),
                 "cpu")
    assert wp.get_module_options(sim.kernels)["deterministic"] == wp.DeterministicMode.NOT_GUARANTEED
