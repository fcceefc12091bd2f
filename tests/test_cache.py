import h5py
import numpy as np
import pytest

from pipeline.caches import hdf5
from pipeline.caches.hdf5 import STATUS_FIELDS, CacheError, CacheReader, CacheWriteError, CacheWriter, StaticData


def _static(v=30, j=24, c=5):
    rng = np.random.default_rng(0)
    return StaticData(
        garment_name="g", garment_source="src", rest_vertices=rng.normal(size=(v, 3)),
        authored_vertices=rng.normal(size=(v, 3)), faces=rng.integers(0, v, (40, 3)),
        skin_indices=rng.integers(0, j, (v, 4)), skin_weights=np.full((v, 4), 0.25),
        joint_names=tuple(f"j{i}" for i in range(j)), parents=np.arange(-1, j - 1), tpose_joints=rng.normal(size=(j, 3)),
        bind_rotations=np.tile([0, 0, 0, 1.0], (j, 1)), bind_matrices=np.zeros((j, 3, 4)),
        proxy_names=tuple(f"p{i}" for i in range(c)), proxy_bone=np.arange(c), proxy_a=np.zeros((c, 3)),
        proxy_b=np.ones((c, 3)), proxy_radius=np.ones(c), proxy_used=np.ones(c, bool), drape_status={"converged": True},
    )


def _status(n):
    return {k: np.ones(n, dtype=t) for k, t in STATUS_FIELDS.items() if k != "done"}



def test_round_trip(tmp_path):
    path = str(tmp_path / "c.h5")
    st = _static()
    w = CacheWriter(path, "fp1", {"config": {"a": 1}, "seed": 3}, st)
    rots = np.tile([0, 0, 0, 1.0], (6, 24, 1))
    w.create_set("random", rots, {"source": "random"}, {"frame_index": np.arange(6)})
    verts = np.random.default_rng(1).normal(size=(2, 30, 3))
    w.write_poses("random", np.array([1, 4]), verts, verts * 0.5, _status(2), ["", "not converged in 9 frames"])
    assert not (tmp_path / "c.h5").exists()  # only the .partial exists until finish
    with pytest.raises(CacheWriteError, match=r"does not read back \(set 'random': 4 of 6 poses not simulated\)"):
        w.finish()  # an incomplete cache is never given its final name
    assert (tmp_path / "c.h5.partial").exists() and not (tmp_path / "c.h5").exists()
    w = CacheWriter(path, "fp1", {"config": {"a": 1}, "seed": 3}, st)
    assert w.resumed
    rest = np.array([0, 2, 3, 5])
    w.write_poses("random", rest, np.ones((4, 30, 3)), np.ones((4, 30, 3)), _status(4), [""] * 4)
    w.finish()
    with CacheReader(path) as r:
        s2 = r.static()
        assert np.allclose(s2.rest_vertices, st.rest_vertices, atol=1e-6)
        assert s2.joint_names == st.joint_names and s2.proxy_names == st.proxy_names
        assert r.set_names == ["random"]
        status = r.status("random")
        assert status["done"].all()
        assert status["reason"][4] == "not converged in 9 frames"
        assert np.allclose(r.vertices("random", 4), verts[1], atol=1e-6)
        assert np.allclose(r.deltas("random", 1), verts[0] * 0.5, atol=1e-6)
        assert r.attrs()["seed"] == 3
        assert "frame_index" in r.file["sets/random"]
        assert r.file["sets/random/vertices"].compression == "gzip"


def test_a_zeroed_block_inside_a_dataset_fails_its_checksum(tmp_path):
    """Every numeric dataset carries HDF5's Fletcher32 checksum: bytes zeroed on disk inside the rest drape (plausible
    numbers: without the checksum `validate` found nothing) fail on read, and verify_complete / validate name the
    dataset. Fails when a dataset is written without the checksum."""
    from pipeline.caches.validate import validate_cache

    path = str(tmp_path / "c.h5")
    w = CacheWriter(path, "fp1", {}, _static())
    w.create_set("random", np.tile([0, 0, 0, 1.0], (2, 24, 1)), {}, {"frame_index": np.arange(2)})
    status = {**_status(2), "non_finite": np.zeros(2, dtype=bool)}
    w.write_poses("random", np.arange(2), np.ones((2, 30, 3)), np.ones((2, 30, 3)), status, ["", ""])
    w.finish()
    with h5py.File(path, "r") as f:
        unchecked = []
        f.visititems(lambda n, o: unchecked.append(n) if isinstance(o, h5py.Dataset) and o.dtype.kind != "O"
                     and o.size and not o.fletcher32 else None)
        info = f["garment/rest_vertices"].id.get_chunk_info(0)
    assert not unchecked, unchecked
    assert validate_cache(path, usd=False) == []
    with open(path, "r+b") as fh:  # half the chunk's bytes (not its stored checksum: all-zero data and sum agree)
        fh.seek(info.byte_offset)
        fh.write(bytes(info.size // 2))
    problems = validate_cache(path, usd=False)
    assert problems and all("/garment/rest_vertices" in p for p in problems), problems
    assert hdf5.verify_complete(path)[0].startswith("unreadable: /garment/rest_vertices")


def test_resume_keeps_finished_poses_and_never_drops_another_runs_partial_unasked(tmp_path):
    path = str(tmp_path / "c.h5")
    rots = np.tile([0, 0, 0, 1.0], (4, 24, 1))
    w = CacheWriter(path, "fp1", {}, _static())
    w.create_set("random", rots, {})
    w.write_poses("random", np.array([0, 1]), np.ones((2, 30, 3)), np.ones((2, 30, 3)), _status(2), ["", ""])
    w.close()  # a crash / Ctrl-C after two poses
    w2 = CacheWriter(path, "fp1", {}, _static())
    assert w2.resumed
    w2.create_set("random", rots, {})
    assert list(w2.done_mask("random")) == [True, True, False, False]
    w2.close()
    import os

    with pytest.raises(CacheError, match=r"c\.h5\.partial: an unfinished cache of another run \(2 poses settled"):
        CacheWriter(path, "fp2", {}, _static())  # other config: the two settled poses are not thrown away
    assert os.path.exists(path + ".partial")
    w3 = CacheWriter(path, "fp2", {}, _static(), restart=True)  # asked for: start over
    assert not w3.resumed
    w3.create_set("random", rots, {})
    assert not w3.done_mask("random").any()
    w3.close()
    CacheWriter(path, "fp3", {}, _static()).close()  # nothing settled in it: replaced without asking


def test_a_done_pose_that_does_not_read_back_is_settled_again(tmp_path):
    """A .partial an older clothgen wrote on a full disk: poses marked done whose vertices never reached the file
    (all zero) or whose chunk fails its checksum. Resumed, they are no longer done, so the run settles them again
    instead of failing at its end on every rerun. Fails when resume trusts the done flags."""
    path = str(tmp_path / "c.h5")
    w = CacheWriter(path, "fp1", {}, _static())
    w.create_set("random", np.tile([0, 0, 0, 1.0], (4, 24, 1)), {})
    w.write_poses("random", np.arange(3), np.ones((3, 30, 3)), np.ones((3, 30, 3)), _status(3), ["", "", ""])
    w.close()
    with h5py.File(path + ".partial", "a") as f:
        f["sets/random/vertices"][1] = 0.0  # the lost write
        info = f["sets/random/deltas"].id.get_chunk_info(2)
    with open(path + ".partial", "r+b") as fh:  # a damaged chunk
        fh.seek(info.byte_offset)
        fh.write(bytes(info.size // 2))
    w2 = CacheWriter(path, "fp1", {}, _static())
    assert w2.resumed and w2.redone == 2
    assert list(w2.done_mask("random")) == [True, False, False, False]
    w2.close()


def test_a_batch_that_may_not_fit_on_the_disk_is_not_written(tmp_path, monkeypatch):
    """Before a batch is written, the free space is checked: a write cut short by a full disk can leave HDF5's own
    bookkeeping half written. Fails when the check is dropped (the batch would be written here)."""
    import os

    path = str(tmp_path / "c.h5")
    w = CacheWriter(path, "fp1", {}, _static())
    w.create_set("random", np.tile([0, 0, 0, 1.0], (2, 24, 1)), {})
    real = os.statvfs

    class Full:
        f_bavail, f_frsize = 10, 4096

    monkeypatch.setattr(os, "statvfs", lambda p: Full() if os.path.samefile(p, tmp_path) else real(p))
    with pytest.raises(CacheWriteError, match=r"c\.h5\.partial: the disk is full \(0\.04 MB free; the next 2 poses "):
        w.write_poses("random", np.arange(2), np.ones((2, 30, 3)), np.ones((2, 30, 3)), _status(2), ["", ""])
    assert not w.done_mask("random").any() and not np.any(w.file["sets/random/vertices"][...])
    w.close()


def test_an_unreadable_partial_is_moved_aside_not_deleted(tmp_path):
    path = str(tmp_path / "c.h5")
    with open(path + ".partial", "wb") as f:
        f.write(b"not hdf5: a crash mid-write")
    w = CacheWriter(path, "fp1", {}, _static())
    assert not w.resumed and w.set_aside == path + ".partial.unreadable"
    w.close()
    with open(path + ".partial.unreadable", "rb") as f:
        assert f.read().startswith(b"not hdf5")


def test_reader_rejects_other_files(tmp_path):
    with pytest.raises(CacheError, match="not found"):
        CacheReader(str(tmp_path / "none.h5"))
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["schema"] = "something.else"
    with pytest.raises(CacheError, match="other.h5: not a clothgen cache"):
        CacheReader(str(other))
    old = tmp_path / "old.h5"
    with h5py.File(old, "w") as f:
        f.attrs["schema"] = "clothgen.cache"
        f.attrs["schema_version"] = 99
    with pytest.raises(CacheError, match="schema version 99"):
        CacheReader(str(old))
    (tmp_path / "text.h5").write_text("not hdf5")
    with pytest.raises(CacheError, match="not a readable HDF5"):
        CacheReader(str(tmp_path / "text.h5"))


def test_older_caches_read_with_their_newer_status_columns_zero(tmp_path):
    """Schema 4 added `coarse_frames`, 5 the solver-work columns: a cache written before reads (those columns
    zero) and validates, while a cache of the version that has a column but lacks it is reported as damaged."""
    from pipeline.caches.validate import validate_cache
    from pipeline.dataset.summary import format_summary, summarize_status

    path = str(tmp_path / "c.h5")
    w = CacheWriter(path, "fp1", {}, _static())
    w.create_set("random", np.tile([0, 0, 0, 1.0], (2, 24, 1)), {})
    st = _status(2)
    st["coarse_frames"] = np.array([7, 9], dtype=np.int32)
    w.write_poses("random", np.arange(2), np.ones((2, 30, 3)), np.ones((2, 30, 3)), st, ["", ""])
    w.finish()
    with CacheReader(path) as r:
        assert list(r.status("random")["coarse_frames"]) == [7, 9]
    assert "after 8.0 on the coarse mesh" in format_summary(summarize_status(path))  # the frames a pose cost
    with h5py.File(path, "a") as f:
        del f["sets/random/status/coarse_frames"]
    assert any("status lacks coarse_frames" in p for p in validate_cache(path, usd=False))
    with h5py.File(path, "a") as f:
        f.attrs["schema_version"] = 3
    with CacheReader(path) as r:
        status = r.status("random")
        assert list(status["coarse_frames"]) == [0, 0] and status["frames"].dtype == np.int32
        assert list(status["frames"]) == [1, 1]
    assert not any("status lacks" in p for p in validate_cache(path, usd=False))
    assert "coarse mesh" not in format_summary(summarize_status(path))
    # schema 5 added the solver-work columns: a version 4 cache without them reads them as zero
    with h5py.File(path, "a") as f:
        f.attrs["schema_version"] = 4
        for k in ("vertex_iterations", "coarse_vertex_iterations", "retry_vertex_iterations"):
            del f[f"sets/random/status/{k}"]
    with h5py.File(path, "a") as f:  # (version 4 has coarse_frames: put it back)
        f["sets/random/status/coarse_frames"] = np.array([7, 9], dtype=np.int32)
    with CacheReader(path) as r:
        status = r.status("random")
        assert list(status["vertex_iterations"]) == [0.0, 0.0] and list(status["coarse_frames"]) == [7, 9]
    assert not any("status lacks" in p for p in validate_cache(path, usd=False))


def test_compare_caches_measures_two_runs_on_the_poses_ok_in_both(tmp_path):
    """scripts/compare_caches.py (the GPU job's coarse-to-fine check): the distance between two runs' settled
    poses, over the poses ok in both; poses of another seed are refused."""
    import importlib.util

    from pipeline.errors import UserError

    spec = importlib.util.spec_from_file_location("compare_caches", "scripts/compare_caches.py")
    cc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cc)
    rots = np.tile([0, 0, 0, 1.0], (3, 24, 1))
    verts = np.random.default_rng(2).normal(size=(3, 30, 3))

    def cache(name, shift, ok, rotations=rots):
        w = CacheWriter(str(tmp_path / name / "dataset.h5"), "fp", {}, _static())
        w.create_set("random", rotations, {})
        st = _status(3)
        st["ok"] = np.array(ok)
        w.write_poses("random", np.arange(3), verts + shift, verts, st, ["", "", ""])
        w.finish()
        return str(tmp_path / name)

    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir(), (tmp_path / "c").mkdir()
    a = cache("a", 0.0, [True, True, True])
    b = cache("b", np.array([0.1, 0.05, 0.0]), [True, False, True])  # every vertex moved 1.1 mm, 0.5 mm up
    (row,) = cc.compare(a, b)
    assert row["poses"] == 2  # pose 1 failed in b
    assert row["mean_mm"] == pytest.approx(10.0 * np.linalg.norm([0.1, 0.05, 0.0]), rel=1e-5)
    assert row["lowest_up_cm"] == pytest.approx(0.05, abs=1e-6)
    other = rots.copy()
    other[0, 3] = [0.0, 0.0, 0.38268343, 0.92387953]
    c = cache("c", 0.0, [True, True, True], other)
    with pytest.raises(UserError, match="other poses"):
        cc.compare(a, c)


def test_the_summary_rate_counts_only_poses_whose_time_was_recorded(tmp_path):
    """A run cut short writes its poses but not its time: after the resume the rate was all poses over the last
    run's seconds (too fast), a cache without a time printed `nan poses/s`, and retries' seconds summed over
    worker processes could exceed the settle time. Fails when the rate divides poses the time does not cover."""
    from pipeline.dataset.summary import format_summary, summarize_status

    path = str(tmp_path / "c.h5")
    w = CacheWriter(path, "fp1", {}, _static())
    w.create_set("random", np.tile([0, 0, 0, 1.0], (4, 24, 1)), {})
    st = {**_status(4), "retry_vertex_iterations": np.full(4, 1.0), "vertex_iterations": np.full(4, 3.0),
          "coarse_vertex_iterations": np.zeros(4), "non_finite": np.zeros(4, dtype=bool)}
    w.write_poses("random", np.arange(4), np.ones((4, 30, 3)), np.ones((4, 30, 3)), st, [""] * 4)
    w.finish()
    text = format_summary(summarize_status(path))
    assert "settle time not recorded" in text and "nan" not in text
    assert "retries 25 % of it" in text  # of the solver work: a share that cannot pass the whole
    with h5py.File(path, "a") as f:  # the resumed run settled 2 poses in 10 s; the first run was cut short
        f["sets/random"].attrs.update({"settle_wall_s": 10.0, "settle_poses": 2, "retry_wall_s": 30.0})
    text = format_summary(summarize_status(path))
    assert "settle 10.0 s = 0.20 poses/s (2 of 4 poses: the runs that recorded their time)" in text, text


def test_the_summary_says_where_the_frames_went(tmp_path):
    """The stream line: frames, the share of world-frames that held a pose, ms a frame and the GPU's part, from
    the counters the run recorded; a cache without them (written before) prints no line, rather than zeros."""
    from pipeline.dataset.summary import format_summary, summarize_status
    from sim.stream_stats import StreamStats

    path = str(tmp_path / "c.h5")
    w = CacheWriter(path, "fp1", {}, _static())
    w.create_set("random", np.tile([0, 0, 0, 1.0], (2, 24, 1)), {})
    w.write_poses("random", np.arange(2), np.ones((2, 30, 3)), np.ones((2, 30, 3)), _status(2), [""] * 2)
    w.finish()
    assert "main settle" not in format_summary(summarize_status(path))
    with h5py.File(path, "a") as f:  # 200 frames of 256 worlds, 38400 of them busy, 70 s of which 60 s on the GPU
        f.attrs.update(StreamStats(200, 51200, 38400, 70.0, 60.0).as_attrs())
    text = format_summary(summarize_status(path))
    assert ("main settle: 200 frames over 256 worlds, 75.0 % of world-frames held a pose; 350.0 ms a frame (GPU "
            "300.0 ms, host and read-backs 50.0 ms)") in text, text
    # since session 55: the GPU's idle time between frames, and the part of it before the host woke
    with h5py.File(path, "a") as f:
        f.attrs.update(StreamStats(200, 51200, 38400, 70.0, 60.0, between_s=8.0, wake_s=5.0).as_attrs())
    text = format_summary(summarize_status(path))
    assert ("350.0 ms a frame (GPU 300.0 ms, host and read-backs 50.0 ms, of which 40.0 ms on the GPU's clock "
            "between frames, 25.0 ms of them before the host had the frame's read-back)") in text, text
    # frames ahead (settle.frames_ahead) time no wake-up: the gap alone, no "0.0 ms before the read-back"
    with h5py.File(path, "a") as f:
        f.attrs.update(StreamStats(200, 51200, 38400, 70.0, 60.0, between_s=8.0).as_attrs())
    text = format_summary(summarize_status(path))
    assert "of which 40.0 ms on the GPU's clock between frames)" in text, text
    assert "built in" not in text  # a cache written before the build was timed says nothing of it
    # the settler's build (the batched model, its buffers, the solver), once per settler
    with h5py.File(path, "a") as f:
        f.attrs.update(StreamStats(200, 51200, 38400, 70.0, 60.0, build_s=9.3).as_attrs())
    assert "host and read-backs 50.0 ms); the settler built in 9.3 s" in format_summary(summarize_status(path))


def test_the_summary_counts_the_poses_balanced_by_the_residual_test(tmp_path):
    """Issue 39 asks for the share of ok poses that ended balanced (force residual under the run's
    settle.equilibrium_tol, read from the cache's config) rather than on the polish's cap. Fails if failed poses
    are counted, the tolerance is not the run's, or the line is missing."""
    from pipeline.dataset.summary import format_summary, summarize_status

    path = str(tmp_path / "c.h5")
    w = CacheWriter(path, "fp1", {"config": {"settle": {"equilibrium_tol": 0.2}}}, _static())
    w.create_set("random", np.tile([0, 0, 0, 1.0], (5, 24, 1)), {})
    st = {**_status(5), "ok": np.array([1, 1, 1, 1, 0], bool),
          "force_residual": np.array([0.05, 0.3, 0.15, 0.25, 0.01], np.float32)}
    w.write_poses("random", np.arange(5), np.ones((5, 30, 3)), np.ones((5, 30, 3)), st, [""] * 4 + ["penetration: x"])
    w.finish()
    s = summarize_status(path)
    assert s["sets"]["random"]["balanced"] == 2
    assert "balanced by the residual test (under 0.2): 2 of 4 ok poses" in format_summary(s)
