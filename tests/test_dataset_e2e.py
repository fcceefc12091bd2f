"""End to end on CPU: config -> poses -> rest drape -> settle -> HDF5 + USD, resumable and deterministic."""

import os

import h5py
import numpy as np
import pytest
from pxr import Usd, UsdGeom

import pipeline.dataset.run as dataset
from pipeline.caches import hdf5
from pipeline.caches.hdf5 import CacheReader
from pipeline.errors import UserError
from sim.character import Character
from sim.skinning import SkinWeights, lbs

from conftest import fast_dataset_config

pytestmark = pytest.mark.integration


def _cfg(tmp_path, name="dataset", extra=()):
    return fast_dataset_config(tmp_path, name, extra)


def _fake_settle(job, batches, workers, continuous, on_done, sink, calls=None):
    """A stand-in for settle_poses (no physics): each pose's vertices are the rest drape moved by one number made
    of its rotations, so a pose written to another pose's row shows; chunks of 3 poses, as a stream hands them on."""
    from sim.pose_settler import SettledPoses

    if calls is not None:
        calls.append([len(b[1]) for b in batches])
    idx = np.concatenate([b[1] for b in batches])
    rots = np.concatenate([b[2] for b in batches])
    mark = rots[:, 1].sum(axis=-1)
    for i0 in range(0, len(idx), 3):
        s = slice(i0, i0 + 3)
        n = len(idx[s])
        verts = job.drape[None] + mark[s, None, None]
        status = {"ok": np.ones(n, dtype=bool), "converged": np.ones(n, dtype=bool)}
        on_done(n)
        sink(SettledPoses(0, idx[s], verts, verts - job.drape[None], status, [""] * n, ["base"] * n))


def test_outputs_and_schema(preview_run):
    tmp, summary = preview_run
    h5, usd = tmp / "dataset.h5", tmp / "dataset.usdc"
    assert h5.exists() and usd.exists()
    assert not list(tmp.glob("*.partial*"))
    from pipeline.caches.validate import validate_cache

    assert validate_cache(str(h5)) == []  # schema, counts, status, failed poses without deltas, USD = HDF5
    s = summary["sets"]["random"]
    assert s["poses"] == 4 and s["converged"] == 4  # every pose of the preview comes to equilibrium
    # the solver work: every vertex, every step, 3 VBD iterations; no coarse stage, no retries here
    with CacheReader(str(h5)) as c:
        steps, v = c.status("random")["solver_steps"], len(c.static().rest_vertices)
    assert s["work_per_pose"] == {"full resolution": pytest.approx(steps.mean() * 3 * v), "coarse stage": 0.0,
                                  "retries": 0.0}
    # the frame counters: two fixed batches of 2 worlds, each runs until its slower pose ends, and a world is busy
    # for exactly its own pose's frames (a count of every world every frame would make the occupancy 1)
    with CacheReader(str(h5)) as c:
        frames = c.status("random")["frames"]
    stream = summary["stream"]
    assert stream["frames"] == frames[:2].max() + frames[2:].max()
    assert stream["world_frames"] == 2 * stream["frames"] and stream["busy_world_frames"] == frames.sum()
    assert stream["gpu_s"] == 0.0 and stream["wall_s"] > 0
    assert stream["launch_s"] > 0 and stream["refill_s"] > 0  # the phases reach the cache and the summary
    with CacheReader(str(h5)) as c:
        st = c.static()
        status = c.status("random")
        assert status["done"].all() and status["converged"].all() and s["ok"] >= 1
        # the cheap test settings (10 substeps, 5 cm edges, 0.2 s transition) may push a vertex past the 0.5 cm
        # penetration limit; nothing else may fail
        assert all(r.startswith("penetration") for r, ok in zip(status["reason"], status["ok"]) if not ok)
        assert c.attrs()["seed"] == 0 and "warp-lang" in c.attrs()["versions"]
        # deltas live in rest space: LBS(rest + delta) reproduces the settled mesh
        ch = Character()
        rots = c.rotations("random")
        skin = SkinWeights(st.skin_indices, st.skin_weights)
        posed = lbs(st.rest_vertices[None] + c.deltas("random", slice(None)), skin, ch.skinning_matrices(rots))
        ok = status["ok"].astype(bool)
        assert np.abs(posed[ok] - c.vertices("random", slice(None))[ok]).max() < 2e-3
        assert not c.deltas("random", slice(None))[~ok].any()  # a failed pose holds no training data
    stage = Usd.Stage.Open(str(usd))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Root/Garment"))
    assert mesh.GetPointsAttr().GetTimeSamples() == [0.0, 1.0, 2.0, 3.0]
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
    assert UsdGeom.GetStageUpAxis(stage) == "Y"
    assert len(stage.GetPrimAtPath("/Root/Body").GetChildren()) > 10


def test_interrupted_run_resumes_to_the_same_cache(preview_run, tmp_path, monkeypatch):
    ref_dir, _ = preview_run
    real = dataset.settle_poses
    calls = []

    def interrupt_after_first(job, batches, workers, continuous, on_done, sink):
        def sink_then_stop(out):
            calls.append(out.batch_id)
            sink(out)
            raise KeyboardInterrupt

        real(job, batches, workers, continuous, on_done, sink_then_stop)

    monkeypatch.setattr(dataset, "settle_poses", interrupt_after_first)
    with pytest.raises(KeyboardInterrupt):
        dataset.run_dataset(_cfg(tmp_path), show_progress=False)
    assert (tmp_path / "dataset.h5.partial").exists() and not (tmp_path / "dataset.h5").exists()
    with h5py.File(tmp_path / "dataset.h5.partial", "r") as f:
        # the first pose of batch 0 was committed as it finished; its batch-mate was still in flight
        assert int(f["sets/random/status/done"][...].sum()) == 1
    seen = []

    def record(job, batches, workers, continuous, on_done, sink):
        seen.extend(b for b, _, _ in batches)
        real(job, batches, workers, continuous, on_done, sink)

    monkeypatch.setattr(dataset, "settle_poses", record)
    dataset.run_dataset(_cfg(tmp_path), show_progress=False)
    assert calls == [0] and seen == [0, 1]  # batch 0 (one pose lost in flight) and batch 1
    with CacheReader(str(tmp_path / "dataset.h5")) as a, CacheReader(str(ref_dir / "dataset.h5")) as b:
        assert np.array_equal(a.vertices("random", slice(None)), b.vertices("random", slice(None)))
        assert np.array_equal(a.deltas("random", slice(None)), b.deltas("random", slice(None)))
        assert np.array_equal(a.static().rest_vertices, b.static().rest_vertices)


def test_repeat_set_settles_the_same_poses_again_in_other_worlds(tmp_path):
    """poses.preview_repeat_count: random poses again, in reverse order (so in other world slots), paired back by
    `random_index`; train measures the path noise from the pairs."""
    from pipeline.training.train import repeat_scatter_mm

    cfg = _cfg(tmp_path, "rep", ["poses.preview_count=2", "poses.preview_repeat_count=2", "output.usd=false"])
    summary = dataset.run_dataset(cfg, show_progress=False)
    assert summary["sets"]["repeat"]["poses"] == 2
    with CacheReader(str(tmp_path / "rep.h5")) as c:
        idx = c.per_pose("repeat", "random_index")
        assert idx.tolist() == [1, 0]
        assert np.array_equal(c.rotations("repeat"), c.rotations("random")[idx])
        assert c.status("repeat")["done"].all()
        r = repeat_scatter_mm(c)
        ok = c.status("random")["ok"].astype(bool)[idx] & c.status("repeat")["ok"].astype(bool)
        assert r["pairs"] == int(ok.sum())
        if r["pairs"]:
            # the same pose settled twice lands within the path noise (a few mm), far closer than two different
            # poses: a pairing gone wrong would compare pose 0 with pose 1
            other = 10.0 * np.linalg.norm(c.vertices("random", [0]) - c.vertices("random", [1]), axis=-1).mean()
            assert r["max_mm"] < 20.0 < other


def test_keyframe_set_is_a_second_group_settled_in_one_stream_with_the_random_poses(tmp_path):
    """A keyframe set (knn-poses) beside the random set: its own group with provenance and USD file, and the real
    continuous stream (not a stub) through both sets: every pose of both settled on the body (the verdicts of these
    fast test settings are not the point: a pose may fail the penetration check)."""
    from pipeline.keyframe_poses import run_keyframe_poses
    from poses.walk import write_walk

    write_walk(str(tmp_path / "walk.npz"), seconds=4.0)
    cfg = _cfg(tmp_path, "kf", ["poses.preview_count=1", f"knn.out='{tmp_path}/knn.npz'", "knn.k=2",
                                "run.continuous='on'"])
    run_keyframe_poses(cfg, [str(tmp_path / "walk.npz")])
    summary = dataset.run_dataset(cfg, knn_file=str(tmp_path / "knn.npz"), show_progress=False)
    assert set(summary["sets"]) == {"random", "keyframes"}
    assert summary["sets"]["keyframes"]["poses"] == 2 and summary["sets"]["random"]["poses"] == 1
    assert (tmp_path / "kf_keyframes.usdc").exists()
    with CacheReader(str(tmp_path / "kf.h5")) as c:
        assert c.num_poses("keyframes") == 2 and c.num_poses("random") == 1
        g = c.file["sets/keyframes"]
        assert g.attrs["source"] == "keyframes:kmeans"
        assert "walk.npz" in g.attrs["source_files"]
        assert g["frame_index"].shape == (2,) and (g["cluster_size"][...] > 0).all()
        frames = []
        for name in ("keyframes", "random"):
            st = c.status(name)
            assert st["done"].all() and st["converged"].all() and not st["non_finite"].any(), (name, st["reason"])
            lowest = c.vertices(name, slice(None))[:, :, 1].min(axis=1)
            assert (lowest > 80.0).all(), (name, lowest)  # on the body, not at its feet
            frames += st["frames"].tolist()
        # the 2 worlds took 3 poses: each pose keeps its own frame count (one refilled world's count would be the
        # sum of two poses', a world's count for all its poses the same number)
        assert len(set(frames)) > 1, frames


def test_continuous_batching_streams_all_sets_at_once(tmp_path, monkeypatch):
    """Continuous batching settles every set in one stream (the small sets first), so the GPU's worlds do not
    drain between sets; every settled pose lands in its own set's row, also when one chunk spans two sets."""
    from pipeline.keyframe_poses import run_keyframe_poses
    from poses.walk import write_walk

    write_walk(str(tmp_path / "walk.npz"), seconds=4.0)
    cfg = _cfg(tmp_path, "mix", ["poses.preview_count=3", f"knn.out='{tmp_path}/knn.npz'", "knn.k=2",
                                 "run.continuous='on'"])
    run_keyframe_poses(cfg, [str(tmp_path / "walk.npz")])
    calls = []
    monkeypatch.setattr(dataset, "settle_poses", lambda *a: _fake_settle(*a, calls=calls))
    dataset.run_dataset(cfg, knn_file=str(tmp_path / "knn.npz"), show_progress=False)
    assert calls == [[5]]  # one stream of 2 keyframes + 3 random poses
    with CacheReader(str(tmp_path / "mix.h5")) as c:
        rest = c.static().rest_vertices
        for name in ("keyframes", "random"):
            got = c.vertices(name, slice(None)) - rest[None]
            want = c.rotations(name)[:, 1].sum(axis=-1)
            assert np.allclose(got, want[:, None, None], atol=1e-5), name
            assert c.status(name)["done"].all()
            assert c.set_attrs(name)["settle_wall_s"] > 0


def test_a_finished_cache_is_never_overwritten_unasked(tmp_path, monkeypatch, capsys):
    """The same run again finds its cache finished and settles nothing; a run with other settings stops before
    writing, naming the file and --restart, and leaves the cache as it was; --restart replaces it. (A run with
    other settings used to replace a finished dataset.h5 without a word.)"""
    calls = []
    monkeypatch.setattr(dataset, "settle_poses", lambda *a: _fake_settle(*a, calls=calls))
    cfg = _cfg(tmp_path, extra=["poses.preview_count=2"])
    dataset.run_dataset(cfg, show_progress=False)
    h5, usd = tmp_path / "dataset.h5", tmp_path / "dataset.usdc"
    first, usd_written = h5.read_bytes(), usd.stat().st_mtime_ns
    summary = dataset.run_dataset(cfg, show_progress=False)
    assert len(calls) == 1 and "is finished with these settings: nothing to settle" in capsys.readouterr().out
    assert summary["sets"]["random"]["poses"] == 2 and h5.read_bytes() == first
    assert usd.stat().st_mtime_ns == usd_written and str(usd) in summary["outputs"]  # not written again
    usd.unlink()
    dataset.run_dataset(cfg, show_progress=False)
    assert usd.is_file() and len(calls) == 1  # a missing USD is written again, from the cache: no settle
    other = _cfg(tmp_path, extra=["poses.preview_count=2", "poses.seed=5"])
    with pytest.raises(UserError, match=r"dataset.h5: a finished cache of another run is there .* --restart"):
        dataset.run_dataset(other, show_progress=False)
    assert len(calls) == 1 and h5.read_bytes() == first and not (tmp_path / "dataset.h5.partial").exists()
    dataset.run_dataset(other, show_progress=False, restart=True)
    assert len(calls) == 2
    with CacheReader(str(h5)) as c:
        assert c.attrs()["seed"] == 5


def test_rest_drape_is_cached_by_content(tmp_path, monkeypatch, character):
    """The second drape of the same garment and settings is read back bit for bit; a changed setting misses."""
    import dataclasses

    from pipeline.config import load_config
    from pipeline.dataset.run import rest_drape
    from sim.garment import Garment
    from tests.meshes import grid_mesh

    monkeypatch.setenv("CLOTHGEN_CACHE_DIR", str(tmp_path))
    v, f = grid_mesh(5, x=(-20.0, 20.0), y=(120.0, 150.0), z=15.0)
    g = Garment("grid", v, f, "grid.obj")
    cfg = load_config(None)
    cfg = dataclasses.replace(cfg, drape=dataclasses.replace(cfg.drape, max_frames=3, substeps=2))
    first, status = rest_drape(cfg, g, character, "cpu")
    assert "cached" not in status and len(list((tmp_path / "rest_drape").glob("*.npz"))) == 1
    again, status2 = rest_drape(cfg, g, character, "cpu")
    assert status2["cached"] and np.array_equal(first, again) and status2["frames"] == status["frames"]
    stiffer = dataclasses.replace(cfg, material=dataclasses.replace(cfg.material, stretch_stiffness=2e5))
    _, status3 = rest_drape(stiffer, g, character, "cpu")
    assert "cached" not in status3 and len(list((tmp_path / "rest_drape").glob("*.npz"))) == 2
    # the drape always switches to the unbiased guess once still, so the poses' unbiased_from shares its drape
    start = dataclasses.replace(cfg, settle=dataclasses.replace(cfg.settle, unbiased_from="start"))
    assert rest_drape(start, g, character, "cpu")[1]["cached"]
    # the drape has a time step of its own: the poses' settle.substeps share one drape, drape.substeps does not
    assert rest_drape(dataclasses.replace(cfg, settle=dataclasses.replace(cfg.settle, substeps=5)), g, character,
                      "cpu")[1]["cached"]
    # the frames-ahead loop is the poses' own: the drape runs the plain loop either way
    assert rest_drape(dataclasses.replace(cfg, settle=dataclasses.replace(cfg.settle, frames_ahead="on")), g,
                      character, "cpu")[1]["cached"]
    # nor does the sweep's CUDA launch shape change a bit of it (a production run once settled its drape again)
    launch = dataclasses.replace(cfg.settle, sweep_block_dim=256, sweep_min_blocks=3, sweep_shared_spill=True)
    assert rest_drape(dataclasses.replace(cfg, settle=launch), g, character, "cpu")[1]["cached"]
    finer = dataclasses.replace(cfg, drape=dataclasses.replace(cfg.drape, substeps=3))
    assert "cached" not in rest_drape(finer, g, character, "cpu")[1]


def test_a_write_the_file_system_refuses_stops_cleanly_and_resumes(tmp_path, preview_run):
    """A real failed write, not a mocked one: the run is a child process whose files may not grow past a size
    (RLIMIT_FSIZE: the kernel refuses the write with EFBIG, as a full disk refuses it with ENOSPC, at a byte the
    free-space check cannot see). The run ends with one line and exit 2 (it once marked the refused poses done
    with zero vertices, printed h5py tracebacks and crashed with a segfault), and the same command resumes to the
    uninterrupted run's bytes. Fails when a refused write is marked done or the error escapes as a traceback."""
    import resource
    import signal
    import subprocess
    import sys

    from conftest import FAST_DATASET

    ref_dir, _ = preview_run
    limit = os.path.getsize(ref_dir / "dataset.h5") - 6000  # the last batch's poses do not fit

    def small_files():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    args = [a for kv in FAST_DATASET + [f"output.dir='{tmp_path}'", "output.usd=false"] for a in ("--set", kv)]
    cmd = [sys.executable, "-m", "pipeline", "dataset", "--config", "configs/tshirt.toml", "--no-progress", *args]
    run = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=small_files, timeout=600, check=False)
    assert run.returncode == 2, run.stderr[-2000:]
    assert "Traceback" not in run.stderr and run.stderr.count("\n") == 1, run.stderr[-2000:]
    assert "dataset.h5.partial: writing" in run.stderr and "(File too large)" in run.stderr, run.stderr
    assert (tmp_path / "dataset.h5.partial").exists() and not (tmp_path / "dataset.h5").exists()
    settled = []
    dataset.run_dataset(_cfg(tmp_path, extra=["output.usd=false"]), show_progress=False, on_poses=settled.append)
    assert 0 < sum(settled) < 4  # the poses written before the refusal are kept (not all settled again)
    with CacheReader(str(tmp_path / "dataset.h5")) as a, CacheReader(str(ref_dir / "dataset.h5")) as b:
        assert np.array_equal(a.vertices("random", slice(None)), b.vertices("random", slice(None)))
        assert np.array_equal(a.deltas("random", slice(None)), b.deltas("random", slice(None)))


def test_a_cache_that_does_not_read_back_is_not_finished(tmp_path, monkeypatch):
    monkeypatch.setattr(dataset, "settle_poses", _fake_settle)  # what is settled does not matter here
    monkeypatch.setattr(hdf5, "verify_complete", lambda path: ["set 'random' pose 1: vertices all zero"])
    with pytest.raises(UserError, match="does not read back .set 'random' pose 1: vertices all zero"):
        dataset.run_dataset(_cfg(tmp_path, extra=["output.usd=false"]), show_progress=False)
    assert (tmp_path / "dataset.h5.partial").exists() and not (tmp_path / "dataset.h5").exists()


def test_verify_complete_finds_a_lost_write(tmp_path, preview_run):
    import shutil

    ref_dir, _ = preview_run
    path = tmp_path / "c.h5"
    shutil.copy(ref_dir / "dataset.h5", path)
    assert hdf5.verify_complete(str(path)) == []
    with h5py.File(path, "a") as f:
        ok = f["sets/random/status/ok"][...]
        i = int(np.flatnonzero(ok)[0])
        f["sets/random/vertices"][i] = 0.0
    assert hdf5.verify_complete(str(path)) == [f"set 'random' pose {i}: vertices all zero"]


def test_validate_names_what_is_wrong(preview_run, tmp_path):
    import shutil

    from pipeline.caches.validate import validate_cache

    ref_dir, _ = preview_run
    h5, usd = tmp_path / "dataset.h5", tmp_path / "dataset.usdc"
    shutil.copy(ref_dir / "dataset.h5", h5)
    shutil.copy(ref_dir / "dataset.usdc", usd)
    with h5py.File(h5, "a") as f:
        st = f["sets/random/status"]
        ok = st["ok"][...]
        i = int(np.flatnonzero(ok)[0])
        reason = st["reason"][...]
        reason[i] = b"penetration: made up"
        st["reason"][...] = reason
        f["sets/random/vertices"][3] = f["sets/random/vertices"][3] + 1.0
    problems = validate_cache(str(h5))
    assert any(f"pose {i}: ok with a failure reason" in p for p in problems)
    assert any("dataset.usdc: pose 3 differs from the HDF5 by 1 cm" in p for p in problems)
    # the USD beside it cut short, then gone: named, not a pxr traceback, and never "valid" (the run wrote one)
    usd.write_bytes(usd.read_bytes()[:2000])
    assert any("dataset.usdc: not a readable USD file" in p for p in validate_cache(str(h5)))
    usd.unlink()
    assert any("dataset.usdc: missing (the run that made dataset.h5 wrote it" in p for p in validate_cache(str(h5)))



def test_two_shards_merge_to_the_single_run(preview_run, tmp_path, capsys):
    """--shard 0/2 and 1/2 settle alternate batches; `clothgen merge` gives the single run's cache, bit for bit
    (CPU), and refuses a missing shard, a repeated one, or a shard of another run (its merge key, which the writer
    derives from the run's fingerprint, differs: tests/test_config.py checks that other settings change that)."""
    import shutil

    from pipeline.cli import main

    ref_dir, _ = preview_run
    for i in (0, 1):
        dataset.run_dataset(_cfg(tmp_path, extra=[f"run.shard='{i}/2'"]), show_progress=False)
    shard = [str(tmp_path / f"dataset.shard-{i}-of-2.h5") for i in (0, 1)]
    with h5py.File(shard[0], "r") as f:
        assert f["sets/random/status/done"][...].tolist() == [True, True, False, False]  # batch 0 of 2
    assert main(["merge", "--out", str(tmp_path / "m.h5"), shard[0]]) == 2
    assert "shard(s) 1/2 missing" in capsys.readouterr().err
    assert main(["merge", "--out", str(tmp_path / "m.h5"), shard[0], shard[0]]) == 2
    assert "given twice" in capsys.readouterr().err
    other = str(tmp_path / "other.shard-1-of-2.h5")  # shard 1 of a run with other settings: another merge key
    shutil.copy(shard[1], other)
    with h5py.File(other, "a") as f:
        f.attrs["merge_key"] = "0" * 64
    assert main(["merge", "--out", str(tmp_path / "m.h5"), shard[0], other]) == 2
    assert "not a shard of the same run" in capsys.readouterr().err
    assert main(["merge", "--out", str(tmp_path / "m.h5"), shard[1], shard[0]]) == 0
    from pipeline.caches.validate import validate_cache

    assert validate_cache(str(tmp_path / "m.h5")) == []  # the USD written beside it matches too
    with CacheReader(str(tmp_path / "m.h5")) as a, CacheReader(str(ref_dir / "dataset.h5")) as b:
        for key in ("vertices", "deltas"):
            assert np.array_equal(getattr(a, key)("random", slice(None)), getattr(b, key)("random", slice(None)))
        sa, sb = a.status("random"), b.status("random")
        for k in sa:
            if k != "wall_s":
                assert np.array_equal(sa[k], sb[k]), k
        # the shards' frame counters add up to the single run's (the same batches, settled the same way)
        for k in ("stream_frames", "stream_world_frames", "stream_busy_world_frames"):
            assert a.attrs()[k] == b.attrs()[k], k


def test_ray_shards_with_one_killed_equal_one_process(tmp_path, monkeypatch, preview_run):
    """`--executor ray`, 2 shards on a local Ray (CPU), shard 1's worker killed after its first pose: Ray retries
    it, the retry resumes from its .partial, and the merged cache equals one process's, bit for bit."""
    pytest.importorskip("ray")  # in the test extras: CI installs it
    from pipeline.dataset.ray_executor import KILL_ENV, run_on_ray

    one, _ = preview_run
    monkeypatch.setenv(KILL_ENV, "1:1")
    summary = run_on_ray(_cfg(tmp_path / "ray", extra=["output.usd=false"]), shards=2, show_progress=False)
    assert (tmp_path / "ray" / ".killed-shard-1").exists()  # the fault really happened
    assert summary["sets"]["random"]["poses"] == 4
    with CacheReader(str(tmp_path / "ray" / "dataset.h5")) as a, CacheReader(str(one / "dataset.h5")) as b:
        for key in ("vertices", "deltas"):
            assert np.array_equal(getattr(a, key)("random", slice(None)), getattr(b, key)("random", slice(None)))
        assert np.array_equal(a.status("random")["ok"], b.status("random")["ok"])


def test_too_few_contact_slots_stop_the_run_with_one_clear_error(tmp_path):
    """More body contacts than contact.max_per_particle leaves room for: the run stops (no cloth sunk into the
    body through dropped contacts) with an error naming the setting and how to resume, and no finished cache."""
    with pytest.raises(UserError, match=r"raise contact.max_per_particle to at least [0-9.]+ .*resumes it"):
        dataset.run_dataset(_cfg(tmp_path, extra=["contact.max_per_particle=0.01", "output.usd=false"]),
                            show_progress=False)
    assert not (tmp_path / "dataset.h5").exists()
