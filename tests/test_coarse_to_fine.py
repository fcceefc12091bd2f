"""Coarse-to-fine settling (settle.coarse_edge_cm) on the CPU, with the stability tests' coarse shirt and
settings (a module of its own so that pytest-xdist can run it beside them)."""

import dataclasses

import numpy as np
import pytest

from poses import rotations as rot
from poses.skeleton import JOINT_INDEX
from sim.pose_settler import PoseSettler, RetryPolicy
from sim.quality import QualityThresholds
from sim.scene import ClothMaterial, ContactSettings
from sim.settle import BatchSettler

from test_stability import FAST, _check, _job

pytestmark = pytest.mark.integration


def test_coarse_to_fine_settles_each_pose_from_its_coarse_result(character, shirt, tiny):
    """settle.coarse_edge_cm (sim.pose_settler.CoarseStage): each pose settles on a coarser remesh first, and the
    fine garment finishes from there, on the same pose. The stream path
    (blocks of 1 of 2 poses) gives each pose its own result, the same as the fixed batch does. Fails if the fine
    stage does not start on the coarse result (it would end where the direct settle does), if the embedding
    misplaces the garment, if a later block's results land on an earlier block's poses, or if a retry starts again
    from the coarse result instead of settling directly (a coarse start through the body stays through it)."""
    from sim.embedding import SurfaceEmbedding
    from sim.garment import remesh_isotropic
    from sim.pose_settler import CoarseStage

    q = np.tile(character.bind_rotations, (2, 1, 1))  # two poses that move the shirt (the bind pose would not)
    q[0, JOINT_INDEX["left_shoulder"]] = rot.from_rotvec([0.0, 0.0, -0.5])
    q[1, JOINT_INDEX["spine2"]] = rot.from_rotvec([0.3, 0.0, 0.0])
    q[1, JOINT_INDEX["right_shoulder"]] = rot.from_rotvec([0.0, 0.0, 0.6])
    coarse = remesh_isotropic(shirt, 9.0)
    assert len(coarse.vertices) < len(tiny.vertices) / 2
    drape = BatchSettler(coarse.vertices, coarse.faces, character, 1, ClothMaterial(), ContactSettings(),
                         dataclasses.replace(FAST, transition_s=0.0, max_frames=200), "cpu")
    stage = CoarseStage(coarse.vertices, coarse.faces, drape.run(coarse.vertices, character.bind_rotations[None])
                        .positions[0], SurfaceEmbedding.fit(tiny.vertices, coarse.vertices, coarse.faces), 2, block=1)
    direct = PoseSettler(_job(character, tiny, worlds=2)).run(0, np.arange(2), q, None)
    job = dataclasses.replace(_job(character, tiny, worlds=2), coarse=stage)
    settler = PoseSettler(job)
    fine_starts = []
    plain_run = settler.settler.run_stream
    settler.settler.run_stream = lambda starts, *a, **k: fine_starts.append(starts) or plain_run(starts, *a, **k)
    fixed = settler.run(0, np.arange(2), q, None)
    assert fixed.status["ok"].all(), fixed.reasons
    _check(fixed, tiny.vertices, tiny.faces)
    # the fine stage starts on the pose (no transition) from the coarse results, embedded
    assert settler.settler.settings.start == "skinned" and settler.coarse_frames > 0
    # the cache's coarse_frames: each pose's own coarse-stage frames (none for a direct settle)
    assert fixed.status["coarse_frames"].sum() == settler.coarse_frames and (fixed.status["coarse_frames"] > 0).all()
    assert (direct.status["coarse_frames"] == 0).all()
    np.testing.assert_allclose(fine_starts[0], PoseSettler(job)._coarse_starts(q)[0], atol=1e-5)
    assert np.linalg.norm(fine_starts[0] - tiny.rest, axis=2).mean() > 1.0  # a pose's shape, not the rest drape
    apart_cm = np.linalg.norm(fixed.vertices - direct.vertices, axis=2).mean(axis=1)
    assert apart_cm.max() < 1.5, apart_cm  # another path, the same pose: equilibria a few mm apart, not a misfit
    streamed = {}
    PoseSettler(job).stream(np.arange(2), q, lambda n: None,
                            lambda out: streamed.update({int(i): out.vertices[k] for k, i in enumerate(out.indices)}))
    assert sorted(streamed) == [0, 1]
    # each streamed pose is its own fixed-batch result (to a fraction of a mm: the batch's make-up moves results a
    # little, README), not another pose's (centimetres away)
    apart = np.array([[np.linalg.norm(streamed[i] - fixed.vertices[j], axis=1).mean() for j in range(2)]
                      for i in range(2)])
    assert (np.diag(apart) < 0.1).all() and (np.diag(apart) < 0.2 * (apart + 1e9 * np.eye(2)).min(axis=1)).all(), apart
    # settle.fine_substeps / fine_iterations: the fine stage alone takes fewer, longer steps (the coarse stage
    # keeps the base ones) and still ends on each pose's equilibrium, near the base fine stage's
    few = dataclasses.replace(job, settings=dataclasses.replace(FAST, fine_substeps=5, fine_iterations=2))
    light = PoseSettler(few)
    assert light.coarse_settler.settings.substeps == FAST.substeps
    cheap = light.run(0, np.arange(2), q, None)
    assert cheap.status["ok"].all(), cheap.reasons
    assert (cheap.status["solver_steps"] == 5 * cheap.status["frames"]).all()
    # its solver work: the fine stage at 5 x 2 on the fine mesh, the coarse stage at the base 10 x 3 on the coarse
    st = cheap.status
    np.testing.assert_array_equal(st["vertex_iterations"], st["solver_steps"] * 2 * len(tiny.vertices))
    np.testing.assert_array_equal(st["coarse_vertex_iterations"],
                                  st["coarse_frames"] * FAST.substeps * FAST.iterations * len(coarse.vertices))
    assert (cheap.status["coarse_frames"] > 0).all() and not cheap.status["retry_vertex_iterations"].any()
    moved_cm = np.linalg.norm(cheap.vertices - fixed.vertices, axis=2).mean(axis=1)
    # its own steps (1.3 mm apart when written), the same equilibria (the direct settle is 3-5 mm from the base)
    assert (moved_cm > 1e-3).all() and moved_cm.max() < 0.6, moved_cm
    # a retried pose settles again at full resolution all the way, at the base settings with the ladder's step: its
    # coarse start may be what failed (a net force limit no pose meets: every pose is retried once; the fixed batch
    # only: the stream's retries go through the same ladder, and a second stream run here cost CI 30 s)
    strict = dataclasses.replace(few, thresholds=QualityThresholds(max_force_residual=1e-6),
                                 retry=RetryPolicy(1, ["iterations"], ["unbalanced"]))
    again = PoseSettler(strict)
    retried = again.run(0, np.arange(2), q, None)
    assert (retried.status["attempts"] == 2).all() and retried.ladder == ["direct+iterations"] * 2, retried.ladder
    assert again.coarse_frames == light.coarse_frames  # the coarse stage ran once, for the first attempt
    assert (retried.status["coarse_frames"] == 0).all()  # the retry's own record: a direct settle
    # ... while the work columns count both attempts: the first (as `cheap`, the same settle) and the retry, direct
    # at twice the base iterations
    for k in ("vertex_iterations", "coarse_vertex_iterations"):
        np.testing.assert_array_equal(retried.status[k], cheap.status[k])
    np.testing.assert_array_equal(retried.status["retry_vertex_iterations"],
                                  retried.status["solver_steps"] * 2 * FAST.iterations * len(tiny.vertices))
    assert (retried.status["solver_steps"] == FAST.substeps * retried.status["frames"]).all()  # not the fine 5
    assert np.linalg.norm(retried.vertices - direct.vertices, axis=2).mean(axis=1).max() < 0.5  # where direct ends
    assert again.settler.settings == light.settler.settings  # the fine stage's settings back for the next poses
