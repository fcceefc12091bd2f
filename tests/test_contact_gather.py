"""contact.gather_forces: SolverVBD gathers each particle's body-contact forces over the colour being solved
(Newton's deterministic path) instead of scattering them by atomics from every contact record, once per colour.
The same forces: on the CPU, where the scatter adds a particle's records in buffer order, the same bits."""

import numpy as np
import pytest
from test_shared_topology import BUSY, _run_spied, _three_poses

from sim.scene import ClothMaterial, ContactSettings
from sim.settle import BatchSettler, SettleSettings

pytestmark = pytest.mark.integration


def test_gathered_contact_forces_settle_to_the_scatters_bits(character, tiny, monkeypatch):
    """Six worlds six frames into three poses, the cloth on the body. Fails when the switch does not reach the
    solver (the scatter still runs once per colour), when the gather runs beside the scatter (forces twice), or
    when the gathered forces differ from the scattered ones."""
    poses = np.tile(_three_poses(character), (2, 1, 1))
    ends, keys, contacts = {}, {}, {}
    for gather in (False, True):
        s = BatchSettler(tiny.vertices, tiny.faces, character, 6, ClothMaterial(), ContactSettings(gather_forces=gather),
                         SettleSettings(**BUSY), "cpu")
        ends[gather], keys[gather] = _run_spied(s, tiny.rest, poses, 6, monkeypatch)
        contacts[gather] = int(s.contacts.soft_contact_count.numpy()[0])
    colours = len(s.model.particle_color_groups)
    scatter, gather = "scatter_particle_body_contact_force_and_hessian", "gather_particle_body_contact_force_and_hessian"
    steps = keys[False].count("advance_time")
    sweeps = steps * BUSY["iterations"] * colours
    assert keys[False].count(scatter) == sweeps and gather not in keys[False]
    assert keys[True].count(gather) == sweeps and scatter not in keys[True]
    assert contacts[False] == contacts[True] > 0  # the cloth touches the body: the forces were there to sum
    assert np.array_equal(ends[False], ends[True])
