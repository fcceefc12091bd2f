"""settle.frames_ahead: each frame is launched before the last one's verdicts are read, so a GPU runs on while the
host judges, harvests and refills. Every decision then acts a frame later: a finished world runs one more frame
and its result is the state after it, and the reads of a refilled world's first frame after the refill (the old
pose's) are skipped. The CPU runs the same bookkeeping (its launches are synchronous), so it is tested here."""

import dataclasses

import numpy as np
import pytest
from test_shared_topology import _three_poses
from test_stability import FAST

from sim.scene import ClothMaterial, ContactSettings
from sim.settle import BatchSettler

pytestmark = pytest.mark.integration


def _stream(character, tiny, poses, ahead: bool):
    s = BatchSettler(tiny.vertices, tiny.faces, character, 3, ClothMaterial(), ContactSettings(),
                     dataclasses.replace(FAST, frames_ahead="on" if ahead else "off"), "cpu")
    seen = []
    res = s.run_stream(tiny.rest, poses, on_frame=lambda frame, done: seen.append((frame, done)))
    return res, s.take_stats(), seen


def test_frames_ahead_settles_each_pose_as_the_plain_loop_does_one_frame_later(character, tiny):
    """Five poses through three worlds (two refills): every pose converges and balances with frames ahead too,
    one frame later (its extra frame), within a fraction of a mm of the plain loop's shape, and a second run gives
    the same bits. Fails when a refilled world is judged on its old pose's reads (it would finish on its first
    frame, unsettled), when a result is gathered from another world or before the frame it waited for, when the
    extra frame is not counted, or when the frames-ahead loop reads a frame twice or skips one (its frame count)."""
    poses = np.tile(_three_poses(character), (2, 1, 1))[:5]
    plain, plain_stats, _ = _stream(character, tiny, poses, ahead=False)
    ahead, ahead_stats, seen = _stream(character, tiny, poses, ahead=True)
    again, _, _ = _stream(character, tiny, poses, ahead=True)
    assert [r.index for r in ahead] == list(range(5))
    assert all(r.converged and r.failure == "" for r in plain + ahead)
    assert all(r.force_residual < FAST.equilibrium_tol for r in ahead)
    extra = [a.frames - p.frames for a, p in zip(ahead, plain, strict=True)]
    assert set(extra) <= {1, 2} and 1 in extra, extra  # the extra frame (and at most one more for a late polish)
    apart = [np.linalg.norm(a.positions - p.positions, axis=1).mean() for a, p in zip(ahead, plain, strict=True)]
    assert max(apart) < 0.05, apart  # cm; another pose's shape is centimetres away
    assert all(np.array_equal(a.positions, b.positions) for a, b in zip(ahead, again, strict=True))
    # the stream ran each frame once: the longest world's frames plus the refilled poses' first-wave wait
    assert plain_stats.frames < ahead_stats.frames <= plain_stats.frames + 3
    # a world-frame that held a pose is one of that pose's frames, its extra frame included (the stream line's
    # "world-frames held a pose" and the poses' own frame counts agree)
    assert ahead_stats.busy_world_frames == sum(r.frames for r in ahead)
    assert [f for f, _ in seen] == list(range(1, len(seen) + 1)) and seen[-1][1] == 5


def test_a_refilled_world_skips_the_reads_of_the_frame_that_ran_its_old_pose(character, tiny, monkeypatch):
    """The frame after a refill is queued before the refill, so it ran the old pose: its reads are not the new
    pose's and must not count (an old pose's breakage would fail the new one on its first frame; its stillness
    would count toward the new one's). Fails when the skip is dropped or lasts longer than that one frame."""
    events = []
    judge, load = BatchSettler._judge, BatchSettler._load

    def spy_judge(self, slots, busy, reads):
        events.append(("judge", busy.copy()))
        return judge(self, slots, busy, reads)

    def spy_load(self, feed, slots, which):
        load(self, feed, slots, which)
        events.append(("load", which[slots.pose[which] >= 0].copy()))

    monkeypatch.setattr(BatchSettler, "_judge", spy_judge)
    monkeypatch.setattr(BatchSettler, "_load", spy_load)
    _stream(character, tiny, np.tile(_three_poses(character), (2, 1, 1))[:5], ahead=True)
    refills = [i for i, (kind, which) in enumerate(events) if kind == "load" and i > 0 and len(which)]
    assert len(refills) == 2, events  # the first wave, then two refills
    for i in refills:
        which = events[i][1]
        first, second = events[i + 1][1], events[i + 2][1]
        assert not first[which].any() and second[which].all()


def test_a_frames_read_backs_outlive_the_next_copy_into_their_buffer():
    """The state machine keeps some read-backs (the kinetic energy it compares the next frame's with), so read()
    hands out copies; views() are for data used at once. Fails when read() returns the pinned buffer itself:
    the next frame's copy would rewrite what the state machine kept (seen: 1 of 3 poses ok on the CPU probe)."""
    import warp as wp

    from sim.settle import _PinnedCopy

    src = wp.array(np.arange(4, dtype=np.float32), device="cpu")
    copy = _PinnedCopy("cpu", [src])
    copy.take()
    kept, view = copy.read()[0], copy.views()[0]
    src.assign(np.full(4, 7.0, dtype=np.float32))
    copy.take()
    assert np.array_equal(kept, [0, 1, 2, 3]) and np.array_equal(view, [7, 7, 7, 7])


def test_the_default_runs_frames_ahead_on_cuda_only():
    """auto: a CUDA device overlaps the host's work with the next frame; the CPU's launches are synchronous, so
    it keeps the plain loop (one frame fewer a pose, and the CPU caches of the plain loop). Fails when auto turns
    it on for the CPU (every CPU cache would move a frame) or off for CUDA (the measured 1.08x lost), or when on /
    off do not force it."""
    from sim.settings import SettleSettings

    auto = SettleSettings()
    assert auto.frames_ahead == "auto" and auto.frames_ahead_on(cuda=True) and not auto.frames_ahead_on(cuda=False)
    on, off = SettleSettings(frames_ahead="on"), SettleSettings(frames_ahead="off")
    assert on.frames_ahead_on(cuda=False) and not off.frames_ahead_on(cuda=True)
