"""sim.capsule_contacts: body contacts one thread a particle over its world's capsules are Newton's contacts, and a
settle on them ends where Newton's does, to the bit (CPU)."""

import numpy as np
import pytest

from sim.capsule_contacts import CapsuleContacts, capsule_soft_contacts, unsupported
from sim.scene import ClothMaterial, ContactSettings
from sim.settle import BatchSettler, SettleSettings

pytestmark = pytest.mark.integration

BUSY = dict(substeps=10, iterations=3, max_frames=100, transition_s=0.25, tolerance_cm=1e-9)  # no world finishes
FIELDS = ("soft_contact_shape", "soft_contact_body_pos", "soft_contact_body_vel", "soft_contact_normal",
          "soft_contact_indices", "soft_contact_barycentric")


def _three_poses(character) -> np.ndarray:
    from poses import rotations as rot
    from poses.skeleton import JOINT_INDEX

    q = np.tile(character.bind_rotations, (3, 1, 1))
    q[1, JOINT_INDEX["left_shoulder"]] = rot.from_rotvec([0.0, 0.0, -0.6])
    q[2, JOINT_INDEX["spine2"]] = rot.from_rotvec([0.4, 0.0, 0.0])
    return q


def launched_kernels(monkeypatch, run) -> list[str]:
    """The keys of the kernels `run()` launches, in order (wp.launch spied on for the call)."""
    import warp as wp

    real_launch, keys = wp.launch, []

    def spy(*args, **kwargs):
        keys.append((kwargs.get("kernel") or args[0]).key)
        return real_launch(*args, **kwargs)

    monkeypatch.setattr(wp, "launch", spy)
    try:
        run()
    finally:
        monkeypatch.setattr(wp, "launch", real_launch)
    return keys


def _records(contacts) -> dict[str, np.ndarray]:
    n = int(contacts.soft_contact_count.numpy()[0])
    out = {k: getattr(contacts, k).numpy()[:n] for k in FIELDS}
    out["particle"] = contacts.soft_contact_particle.numpy()[:n]
    return out


def test_the_capsule_kernel_finds_newtons_contacts(character, tiny):
    """Three worlds a few frames into three poses (the cloth on the body, a world frozen): the same number of
    contacts, the same records (particle, capsule, body point, normal, ...) to the bit, and each particle's
    contacts in the same order. Fails on a skipped world or capsule, a capsule of another world, a frozen particle
    given contacts, a wrong margin, or a record field left unwritten."""
    from pipeline.bench.scaling import run_frames

    settler = BatchSettler(tiny.vertices, tiny.faces, character, 3, ClothMaterial(),
                           ContactSettings(capsule_kernel=False), SettleSettings(**BUSY), "cpu")
    assert unsupported(settler.model) == "" and settler.collider is settler.pipeline  # Newton's, as asked
    assert isinstance(BatchSettler(tiny.vertices, tiny.faces, character, 1, ClothMaterial(), ContactSettings(),
                                   SettleSettings(**BUSY), "cpu").collider, CapsuleContacts)  # the default
    run_frames(settler, tiny.rest, _three_poses(character), 4)
    nv = settler.scene.particles_per_world
    settler._set_flags(np.array([True, False, True]))  # world 1 frozen
    newton_contacts, ours = settler.pipeline.contacts(), settler.pipeline.contacts()
    settler.pipeline.collide(settler.state_in, newton_contacts)
    generation = int(ours.contact_generation.numpy()[0])
    CapsuleContacts(settler.model, settler.pipeline).collide(settler.state_in, ours)
    assert int(ours.contact_generation.numpy()[0]) == generation + 1
    a, b = _records(newton_contacts), _records(ours)
    assert len(a["particle"]) == len(b["particle"]) > 50
    assert not ((a["particle"] >= nv) & (a["particle"] < 2 * nv)).any()  # the frozen world has none
    assert len(np.unique(a["particle"] // nv)) == 2 and len(np.unique(a["soft_contact_shape"])) > 3
    order_a = np.lexsort((a["soft_contact_shape"], a["particle"]))
    order_b = np.lexsort((b["soft_contact_shape"], b["particle"]))
    for k in a:
        assert np.array_equal(a[k][order_a], b[k][order_b]), k
    # a particle's contacts come in the same order in both buffers (VBD sums them in buffer order on the CPU)
    for p in np.unique(a["particle"]):
        assert np.array_equal(a["soft_contact_shape"][a["particle"] == p], b["soft_contact_shape"][b["particle"] == p])


def test_a_settle_on_the_capsule_kernel_ends_where_newtons_does(character, tiny, monkeypatch):
    """`contact.capsule_kernel` through the settle (every substep's contacts and the residual's): three worlds
    six frames in end on Newton's positions to the bit, with the same peak contact count; the kernel ran every
    collide and Newton's contact kernel none (the launch record)."""
    from pipeline.bench.scaling import run_frames

    ends, peaks, launched = {}, {}, {}
    for on in (False, True):
        settler = BatchSettler(tiny.vertices, tiny.faces, character, 3, ClothMaterial(),
                               ContactSettings(capsule_kernel=on), SettleSettings(**BUSY), "cpu")
        keys = launched_kernels(monkeypatch, lambda s=settler: run_frames(s, tiny.rest, _three_poses(character), 6))
        ends[on], peaks[on], launched[on] = (settler.state_in.particle_q.numpy(), settler.check_contact_capacity(),
                                             keys)
    ours = capsule_soft_contacts.key
    assert launched[True].count(ours) == 6 * (BUSY["substeps"] + 1) and "create_soft_contacts" not in launched[True]
    assert ours not in launched[False] and "create_soft_contacts" in launched[False]
    assert peaks[True] == peaks[False] > 0
    assert np.array_equal(ends[False], ends[True])


def test_a_body_with_a_mesh_collider_keeps_newtons_contacts():
    """The kernel knows capsules only: a model with a mesh shape touching the cloth is refused by name."""
    import newton

    b = newton.ModelBuilder()
    body = b.add_body()
    b.add_shape_capsule(body, radius=1.0, half_height=2.0)
    mesh = newton.Mesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32), np.array([0, 1, 2], np.int32))
    b.add_shape_mesh(body, mesh=mesh)
    b.add_particle((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0)
    model = b.finalize(device="cpu")
    assert "other than a capsule" in unsupported(model)
    with pytest.raises(ValueError, match="capsule_kernel"):
        CapsuleContacts(model, newton.CollisionPipeline(model))
