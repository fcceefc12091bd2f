"""Numerical stability at the extremes (CPU, small meshes): poses at the joint limits, stiffness over decades,
large and small steps, coarse and fine garments, bad placement, pinched cloth, and the fallback ladder.

Every settle must end finite, with bounded strain, and either converge or fail with a reason its numbers back up."""

import dataclasses

import numpy as np
import pytest

from poses import rotations as rot
from poses.limits import default_limits, limit_rotation
from poses.skeleton import JOINT_INDEX
from sim.pose_settler import PoseSettler, RetryPolicy, SettleJob, ladder_settings
from sim.quality import FAILURE_KINDS, QualityThresholds, edge_strain, failure_kind, unique_edges
from sim.scene import ClothMaterial, ContactSettings
from sim.settle import SettleSettings
from sim.skinning import compute_skin_weights

pytestmark = pytest.mark.integration

JOINTS = ["spine1", "spine2", "spine3", "neck", "left_collar", "right_collar", "left_shoulder", "right_shoulder",
          "left_elbow", "right_elbow"]
FAST = SettleSettings(substeps=10, iterations=3, max_frames=150, transition_s=0.25)  # = conftest's tiny drape
KINDS = ("non-finite", "explosion", "not converged", "edge strain", "penetration", "slid off")


def _job(character, g, settings=FAST, material=ClothMaterial(), worlds=4, retries=0, ladder=()):
    start = getattr(g, "rest", g.vertices)
    skin = compute_skin_weights(start, g.faces, character)
    return SettleJob(g.vertices, g.faces, start, skin.indices, skin.weights, np.arange(len(character.proxies)),
                     material, ContactSettings(), settings, QualityThresholds(), "cpu", worlds,
                     RetryPolicy(retries, list(ladder), list(KINDS)))


def _check(out, rest, faces, thresholds=QualityThresholds(), stable=True):
    """The verdict agrees with the numbers: an ok pose is converged, within the strain and penetration limits; a
    failed one names a known kind that its numbers back up; no world ends non-finite (the NaN test poisons one on
    purpose and checks it apart). `stable`: no pose stops as an explosion either."""
    strain = edge_strain(out.vertices, rest, unique_edges(faces))
    assert not out.status["non_finite"].any(), out.reasons  # every settle ends finite
    if stable:
        blown = [r for r in out.reasons if failure_kind(r) == "explosion"]
        assert not blown, blown
    for i, (ok, reason) in enumerate(zip(out.status["ok"], out.reasons)):
        if ok:
            assert reason == "" and out.status["converged"][i]
            assert strain[i].max() <= thresholds.max_strain
            assert out.status["max_penetration_cm"][i] <= thresholds.max_penetration_cm
        else:
            kind = failure_kind(reason)
            assert kind in FAILURE_KINDS, reason
            if kind == "penetration":
                assert out.status["max_penetration_cm"][i] > thresholds.max_penetration_cm
            if kind == "edge strain":
                assert out.status["max_strain"][i] > thresholds.max_strain
            if kind == "not converged":
                assert not out.status["converged"][i]
        assert bool(out.status["non_finite"][i]) == (failure_kind(reason) == "non-finite"), reason
        if not reason.startswith(("explosion", "non-finite")):
            assert strain[i].max() < 1.0  # nothing blew up unnoticed


def _limit_poses(character):
    """Every posed joint alone at both ends of its range, then all of them together at each end."""
    limits = default_limits()
    poses = []

    def at(q, j, end):
        lim = limits[j]
        u = np.array([end])
        q[JOINT_INDEX[j]] = limit_rotation(lim, u, np.zeros(1), np.array([end]))[0]

    for j in JOINTS:
        for end in (-1.0, 1.0):
            q = np.array(character.bind_rotations, copy=True)
            at(q, j, end)
            poses.append(q)
    for end in (-1.0, 1.0):
        q = np.array(character.bind_rotations, copy=True)
        for j in JOINTS:
            at(q, j, end)
        poses.append(q)
    return rot.canonical(np.stack(poses))


def test_poses_at_every_joint_limit(character, tiny):
    poses = _limit_poses(character)
    worker = PoseSettler(_job(character, tiny, worlds=len(poses)))
    out = worker.run(0, np.arange(len(poses)), poses, None)
    _check(out, tiny.vertices, tiny.faces)
    assert out.status["ok"].mean() > 0.6  # most single-joint extremes settle fine
    # the shoulders at their extremes push the arm into the torso or pinch the cloth: penetration, said so
    shoulders = [i for i in range(20) if JOINTS[i // 2].endswith("shoulder")]
    assert any(out.reasons[i].startswith("penetration") for i in shoulders)


@pytest.mark.parametrize("stretch, bending", [(1e2, 5.0), (1e3, 0.0), (1e5, 1e4), (1e7, 5.0), (1e7, 0.0)])
def test_material_over_five_decades(character, tiny, stretch, bending):
    mat = dataclasses.replace(ClothMaterial(), stretch_stiffness=stretch, area_stiffness=stretch,
                              bending_stiffness=bending)
    q = np.tile(character.bind_rotations, (2, 1, 1))
    q[1, JOINT_INDEX["left_shoulder"]] = rot.from_rotvec([0.0, 0.0, -0.4])
    out = PoseSettler(_job(character, tiny, material=mat, worlds=2)).run(0, np.arange(2), q, None)
    # at 1e2 dyn/cm the edges really do stretch past twice their length: the explosion check says so (a verdict on
    # the material, not a blow-up: it stays finite); every stiffer cloth must settle without one
    _check(out, tiny.vertices, tiny.faces, stable=stretch > 1e2)
    if stretch <= 1e2:
        assert not out.status["ok"].all()  # far too soft: the shirt stretches off the shoulders, and it says so
    if stretch >= 1e5:
        assert out.status["max_strain"].max() < 0.3


@pytest.mark.parametrize("substeps, iterations", [(1, 3), (2, 1), (40, 1), (10, 30)])
def test_time_steps_and_iterations(character, tiny, substeps, iterations):
    # the costly ones: the path only (12 frames of 300 iterations: most of the 0.25 s transition's 15)
    frames = 120 if substeps * iterations < 40 else 20 if substeps * iterations < 100 else 12
    s = dataclasses.replace(FAST, substeps=substeps, iterations=iterations, max_frames=frames)
    q = np.tile(character.bind_rotations, (2, 1, 1))
    q[1, JOINT_INDEX["spine2"]] = rot.from_rotvec([0.3, 0.0, 0.0])
    out = PoseSettler(_job(character, tiny, settings=s, worlds=2)).run(0, np.arange(2), q, None)
    _check(out, tiny.vertices, tiny.faces)


def test_very_coarse_and_full_resolution(character, shirt):
    from sim.garment import remesh_isotropic

    coarse = remesh_isotropic(shirt, 8.0)
    assert len(coarse.vertices) < 200
    q = character.bind_rotations[None]
    for g, frames in ((coarse, 150), (shirt, 12)):
        out = PoseSettler(_job(character, g, settings=dataclasses.replace(FAST, max_frames=frames, transition_s=0.0),
                           worlds=1)).run(0, np.arange(1), q, None)
        assert not out.status["non_finite"].any()
        assert out.status["max_strain"].max() < 0.5
        _check(out, g.vertices, g.faces)
    assert out.reasons[0].startswith("not converged")  # 12 frames cannot drape the full shirt: and it says so


def test_pinched_armpit(character, tiny):
    """The arm pressed against the torso closes a gap thinner than two layers of cloth."""
    q = np.array(character.bind_rotations, copy=True)[None]
    q[0, JOINT_INDEX["left_shoulder"]] = rot.from_rotvec([0.0, 0.0, -np.radians(86.0)])
    q[0, JOINT_INDEX["right_shoulder"]] = rot.from_rotvec([0.0, 0.0, np.radians(86.0)])
    out = PoseSettler(_job(character, tiny, worlds=1)).run(0, np.arange(1), q, None)
    _check(out, tiny.vertices, tiny.faces)


def test_fallback_ladder_recovers_a_failed_pose(character, tiny):
    # far too few frames: the first try cannot converge; the ladder's first step (half dt, 1.5x frames) can
    s = dataclasses.replace(FAST, max_frames=24, transition_s=0.2)
    q = np.array(character.bind_rotations, copy=True)[None]
    q[0, JOINT_INDEX["left_shoulder"]] = rot.from_rotvec([0.0, 0.0, -0.3])  # the arm goes up a little
    plain = PoseSettler(_job(character, tiny, settings=s, worlds=1)).run(0, np.arange(1), q, None)
    assert not plain.status["ok"][0] and plain.reasons[0].startswith("not converged")
    worker = PoseSettler(_job(character, tiny, settings=s, worlds=1, retries=3,
                          ladder=["substeps", "transition", "iterations"]))
    out = worker.run(0, np.arange(1), q, None)
    assert out.status["attempts"][0] >= 2 and out.ladder[0] != "base"
    assert out.status["ok"][0], out.reasons
    _check(out, tiny.vertices, tiny.faces)
    assert worker.settler.settings == s  # the base settings are back for the next batch
    # the retry ran on the main settler (CPU): its frames are not the first try's, nor left for the next batch's
    assert out.stream.frames == s.max_frames and worker.settler.stats.frames == 0
    settings, step = ladder_settings(s, ["substeps", "transition", "iterations", "self_contact"], 4)
    assert settings.substeps == 2 * s.substeps and settings.self_contact and step.count("+") == 3


def test_nan_in_one_world_is_caught_and_labelled(character, tiny):
    """A world whose cloth turns NaN mid-settle stops as non-finite, and the world beside it settles unharmed."""
    from sim.pose_settler import assess
    from sim.skinning import SkinWeights

    job = _job(character, tiny, worlds=2)
    settler = PoseSettler(job)
    v = len(tiny.vertices)

    def poison(frame, _done):
        if frame == 3:
            q = settler.settler.state_in.particle_q.numpy()
            q[v + 7] = np.nan  # one vertex of world 1
            settler.settler.state_in.particle_q.assign(q)

    poses = np.repeat(character.bind_rotations[None], 2, axis=0)
    res = settler.settler.run_stream(job.drape, poses, on_frame=poison)
    assert res[1].non_finite and failure_kind(res[1].failure) == "non-finite"
    assert not res[0].non_finite and res[0].converged and np.isfinite(res[0].positions).all()
    pos, deltas, status, reasons = assess(res, poses, character, tiny.vertices, unique_edges(tiny.faces),
                                     SkinWeights(job.skin_indices, job.skin_weights), job.drape, job.proxy_indices,
                                     QualityThresholds())
    assert reasons[1].startswith("non-finite") and not status["ok"][1] and status["ok"][0]
    # the cache never holds NaN (the NaN vertex is zeroed), and the failed pose holds no training deltas
    assert np.isfinite(pos[1]).all() and (deltas[1] == 0).all() and (deltas[0] != 0).any()
    # a pose that came to rest out of balance (net force 9x its weight) fails when the settle polished, and only then
    assert res[0].force_residual < QualityThresholds().max_force_residual
    off = [dataclasses.replace(res[0], force_residual=9.0)]
    args = (poses[:1], character, tiny.vertices, unique_edges(tiny.faces),
            SkinWeights(job.skin_indices, job.skin_weights), job.drape, job.proxy_indices, QualityThresholds())
    _, deltas, status, reasons = assess(off, *args)
    assert failure_kind(reasons[0]) == "unbalanced" and not status["ok"][0] and (deltas[0] == 0).all()
    assert assess(off, *args, polished=False)[2]["ok"][0]



def test_penetration_is_retried_with_a_stiffer_contact(character, tiny):
    """A converged pose that ends inside the body gets its own ladder: body contact 4x stiffer holds the cloth
    further out (the depth is force over stiffness), and the base contact is back for the next batch."""
    q = character.bind_rotations[None]
    s = dataclasses.replace(FAST, transition_s=0.0)
    strict = QualityThresholds(max_penetration_cm=0.0)  # any vertex centre inside a capsule fails
    base = dataclasses.replace(_job(character, tiny, settings=s, worlds=1), thresholds=strict)
    plain = PoseSettler(base).run(0, np.arange(1), q, None)
    assert plain.reasons[0].startswith("penetration"), plain.reasons
    worker = PoseSettler(dataclasses.replace(base, retry=RetryPolicy(1, ["substeps"], ["penetration"],
                                                                     {"penetration": ["contact"]})))
    out = worker.run(0, np.arange(1), q, None)
    assert out.ladder[0] == "contact" and out.status["attempts"][0] == 2
    assert out.status["max_penetration_cm"][0] < 0.5 * plain.status["max_penetration_cm"][0]
    assert worker.settler.settings == s and worker.settler.model.soft_contact_ke == ContactSettings().stiffness
    assert worker.settler.meter.ke == ContactSettings().stiffness
    assert np.allclose(worker.settler.model.shape_material_ke.numpy(), ContactSettings().stiffness)


def test_the_skin_carry_is_stable_at_the_shoulder_and_elbow_limits(character, tiny):
    """settle.skin_carry moves the cloth with its bones before each step: at the limits LBS folds and stretches the
    cloth at the armpit and elbow, and the solver must relax that without an explosion. The shoulders and elbows
    at both ends, then every joint at each end together."""
    poses = _limit_poses(character)[12:]
    carry = dataclasses.replace(FAST, skin_carry=True)
    out = PoseSettler(_job(character, tiny, settings=carry, worlds=len(poses))).run(0, np.arange(len(poses)),
                                                                                   poses, None)
    _check(out, tiny.vertices, tiny.faces)  # finite, no explosion, every verdict backed by its numbers
    # the elbows at both ends settle, as without the carry; the shoulder extremes and all-joints poses end inside
    # the body either way (penetration 1.4-3.4 cm here, 1.4-2.8 cm without the carry: the armpit pinch)
    assert out.status["ok"][4:8].all(), out.reasons


def test_a_stream_retries_all_its_failed_poses_in_one_settle(character, tiny, monkeypatch):
    """Continuous batching hands finished poses on in chunks; the poses that failed in different chunks go down the
    fallback ladder together once the stream is through (one settle a ladder step, not one a chunk), and every
    pose reaches the sink exactly once, with its final verdict. Fails if each chunk is retried on its own, or if
    a pose that passed is written again, or a failed one twice."""
    s = dataclasses.replace(FAST, max_frames=24, transition_s=0.2)  # too few frames: every first try fails
    q = np.repeat(np.array(character.bind_rotations, copy=True)[None], 3, axis=0)
    for k, angle in enumerate((-0.2, -0.3, -0.4)):
        q[k, JOINT_INDEX["left_shoulder"]] = rot.from_rotvec([0.0, 0.0, angle])
    worker = PoseSettler(_job(character, tiny, settings=s, worlds=2, retries=1, ladder=["substeps"]))
    retried, real_retry = [], PoseSettler.retry

    def spy(self, out, rotations):
        retried.append(list(out.indices))
        return real_retry(self, out, rotations)

    monkeypatch.setattr(PoseSettler, "retry", spy)
    sunk = []
    worker.stream(np.arange(3), q, lambda n: None, sunk.append, chunk=1)
    assert retried == [[0, 1, 2]]  # three chunks of one failed pose each, one retry
    written = [int(i) for out in sunk for i in out.indices]
    assert sorted(written) == [0, 1, 2]
    # each was written after its retry, with the retry's record
    assert [(out.ladder, list(out.status["attempts"])) for out in sunk] == [(["substeps"] * 3, [2, 2, 2])]


def test_an_interrupted_stream_still_says_where_its_frames_went(character, tiny):
    """Ctrl-C in a stream (here at the first finished pose) ends as an InterruptedStream, still a KeyboardInterrupt
    for the CLI, holding the frames it ran: the summary's stream line of a run cut short. Fails if the counters of
    the frames before the stop are lost, or left in the settler for the next stream."""
    from sim.stream_stats import InterruptedStream

    worker = PoseSettler(_job(character, tiny, worlds=2))
    q = np.repeat(np.array(character.bind_rotations, copy=True)[None], 3, axis=0)

    def stop(_n):
        raise KeyboardInterrupt

    with pytest.raises(InterruptedStream) as caught:
        worker.stream(np.arange(3), q, stop, lambda out: None)
    assert isinstance(caught.value, KeyboardInterrupt)
    stats = caught.value.stats
    assert stats.frames > 10 and stats.world_frames == 2 * stats.frames and stats.busy_world_frames == 2 * stats.frames
    assert worker.settler.stats.frames == 0


def test_on_frame_can_run_while_the_next_frame_computes(character, tiny):
    """`overlap_on_frame` (the stream's writes of finished poses): on_frame(k) comes once frame k + 1 is launched
    (the last one after the loop), with the same arguments in the same order, and the settle ends on the same
    positions. Fails if a call is dropped, doubled or made before the next launch."""
    from sim.settle import BatchSettler

    s = dataclasses.replace(FAST, max_frames=60)
    q = np.repeat(np.array(character.bind_rotations, copy=True)[None], 3, axis=0)
    q[1, JOINT_INDEX["left_shoulder"]] = rot.from_rotvec([0.0, 0.0, -0.3])
    runs = {}
    for overlap in (False, True):
        settler = BatchSettler(tiny.vertices, tiny.faces, character, 2, ClothMaterial(), ContactSettings(), s, "cpu")
        launched, calls, real_frame = [0], [], settler._frame

        def counting_frame(real_frame=real_frame, launched=launched):
            launched[0] += 1
            real_frame()

        settler._frame = counting_frame
        res = settler.run_stream(tiny.rest, q, on_frame=lambda f, d, calls=calls, launched=launched:
                                 calls.append((f, d, launched[0])), overlap_on_frame=overlap)
        runs[overlap] = (np.stack([r.positions for r in res]), calls)
    (plain_pos, plain_calls), (late_pos, late_calls) = runs[False], runs[True]
    assert np.array_equal(plain_pos, late_pos)
    assert [c[:2] for c in plain_calls] == [c[:2] for c in late_calls]
    assert all(launched == f for f, _d, launched in plain_calls)
    last = late_calls[-1][0]
    assert all(launched == min(f + 1, last) for f, _d, launched in late_calls)
