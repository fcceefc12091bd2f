"""Bad input: one clear line naming the file or key, exit code 2, and no output file left behind."""

import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_cli(*args, cwd=ROOT):
    env = dict(os.environ, PYTHONPATH=ROOT)
    return subprocess.run([sys.executable, "-m", "pipeline", *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=300)


def _nan_obj(path):
    v = np.array([[0, 0, 0], [30, 0, 0], [0, 30, 0], [30, 30, np.nan]], float)
    f = np.array([[0, 1, 2], [1, 3, 2]])
    with open(path, "w") as fh:
        for p in v:
            fh.write("v {} {} {}\n".format(*p))
        for t in f + 1:
            fh.write("f {} {} {}\n".format(*t))


@pytest.mark.parametrize("case", ["nan_mesh", "unknown_key"])
def test_bad_input(tmp_path, case):
    """The whole process, as a user runs it: exit status 2, one `error:` line, no traceback and no Warp start-up
    noise on stderr. One case that fails after the engines start (a garment with NaN) and one that fails in the
    config; the other bad inputs are checked in-process by tests/test_bad_inputs.py (the same `main`)."""
    out = tmp_path / "out"
    args = ["dataset", "--out", str(out), "--no-progress", "--device", "cpu"]
    if case == "nan_mesh":
        _nan_obj(tmp_path / "nan.obj")
        args += ["--set", f"garment.path='{tmp_path}/nan.obj'"]
        expect = "nan.obj: 1 vertices have NaN"
    else:
        args += ["--set", "settle.iteratons=3"]
        expect = "unknown key settle.iteratons"
    r = run_cli(*args)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and expect in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert "Warp CUDA warning" not in r.stderr and "Module " not in r.stderr  # no Warp start-up noise
    assert not out.exists() or not any(out.iterdir())


def test_help_lists_options():
    r = run_cli("dataset", "--help")
    assert r.returncode == 0
    for opt in ("--poses", "--device", "--set", "--knn", "--config"):
        assert opt in r.stdout


def test_poses_command_writes_a_deterministic_pose_set(tmp_path):
    from poses.poseset import load_pose_set

    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    for p in (a, b):
        r = run_cli("poses", "--count", "20", "--seed", "7", "--out", str(p))
        assert r.returncode == 0, r.stderr
        assert "20 poses" in r.stdout
    pa, pb = load_pose_set(str(a)), load_pose_set(str(b))
    assert len(pa) == 20 and pa.seed == 7 and pa.source == "random"
    assert np.array_equal(pa.rotations, pb.rotations)


def test_knn_poses_command(tmp_path):
    from poses.poseset import load_pose_set

    r = run_cli("walk", "--out", str(tmp_path / "walk.npz"), "--seconds", "6")
    assert r.returncode == 0, r.stderr
    r = run_cli("knn-poses", str(tmp_path / "walk.npz"), "--k", "8", "--out", str(tmp_path / "knn.npz"),
                "--must-include", "5", "--min-spacing", "3")
    assert r.returncode == 0, r.stderr
    for row in ("kmeans", "evenly spaced", "random", "max max-angle"):
        assert row in r.stdout
    ps = load_pose_set(str(tmp_path / "knn.npz"))
    assert len(ps) == 8 and 5 in ps.per_pose["frame_index"]
    assert ps.source_files[0].endswith("walk.npz")
    bad = run_cli("knn-poses", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "x.npz"))
    assert bad.returncode == 2 and "missing.npz: animation file not found" in bad.stderr
    assert not (tmp_path / "x.npz").exists()
