"""scripts/: the tools the GPU job and its follow-up use, each run as a user runs it on tiny data, and the probes
(scripts/probes/, one-off measurements whose numbers are in docs/benchmarks), each imported so that a refactor which
removes something one imports is seen (compare_regions.py imported a removed `features` for two sessions)."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys

import h5py
import numpy as np
import pytest

from test_train import make_cache

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = os.path.join(ROOT, "scripts")
PROBES = sorted(f[:-3] for f in os.listdir(os.path.join(SCRIPTS, "probes")) if f.endswith(".py"))


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT),
                          capture_output=True, text=True, timeout=600)


def _row(text: str, name: str) -> list[float]:
    """The numbers of compare_learners' table row `name`."""
    line = next(ln for ln in text.splitlines() if ln.startswith(name))
    return [float(x) for x in line[36:].split()]


def test_export_pca_then_compare_learners(tmp_path):
    """export_pca.py (GPU job) writes the PCA form of a cache; compare_learners.py (on a CPU box) ranks learners
    on it. The synthetic cache's deltas are exactly rank 3 plus a constant: a K = 3 export reconstructs its random
    poses (floor ~0), and a fitted learner beats predicting the mean delta. Fails when the export's split, basis or
    coefficients are wrong, or when the learners no longer run on an export."""
    make_cache(tmp_path / "c.h5", n_random=150, n_keys=6, n_eval=10, n_repeat=4)
    r = _run("scripts/export_pca.py", str(tmp_path / "c.h5"), str(tmp_path / "pca"), "3")
    assert r.returncode == 0, r.stderr
    d = np.load(tmp_path / "pca" / "pca_data.npz")
    basis = np.load(tmp_path / "pca" / "pca_basis.npy")
    v = len(d["rest"])
    assert basis.shape == (3, 3 * v) and d["train_coeffs"].shape == (len(d["train_idx"]), 3)
    assert len(d["train_idx"]) + len(d["test_idx"]) == 150 and not set(d["train_idx"]) & set(d["test_idx"])
    assert d["test_floor_mm"].max() < 0.05 and d["keyframes_floor_mm"].mean() > 1.0  # keyframes carry noise
    r = _run("scripts/compare_learners.py", str(tmp_path / "pca"), "3", "local_6d", "64,64")  # a narrow net: CI time
    assert r.returncode == 0, r.stderr
    floor, mean = _row(r.stdout, "PCA floor"), _row(r.stdout, "mean delta")
    kr = _row(r.stdout, "kernel ridge, CV + joint relevance")
    assert floor[0] < 0.05 and kr[0] < 0.3 * mean[0], r.stdout  # [0]: the held-out random poses
    assert _row(r.stdout, "neural morph")[0] < 0.3 * mean[0], r.stdout
    # export_curve.py: the learning curve on the same export (the first n training poses), and the pose count
    # for a target. Fails when every size fits on all the poses (a flat curve), when the sizes mix up the rows,
    # or when the targets table no longer follows
    r = _run("scripts/export_curve.py", str(tmp_path / "pca"), "--sizes", "20,60,150", "--k", "3",
             "--learners", "kr,nm", "--features", "local_6d", "--nm-hidden", "64,64")
    assert r.returncode == 0, r.stderr
    kr = {int(c[3]): float(c[4]) for c in (ln.split("|") for ln in r.stdout.splitlines())
          if len(c) > 5 and c[1].strip().startswith("kernel ridge") and c[3].strip().isdigit()}
    n_train = len(d["train_idx"])
    assert sorted(kr) == [20, 60, n_train] and kr[n_train] < kr[20], r.stdout  # 150 asks for more than there are
    assert "| 5 mm |" in r.stdout and "| 3 mm |" in r.stdout, r.stdout
    # then the floor by K (rank-3 deltas: nothing left at K = 3) and the repeat set's path noise, which the export
    # carries (3 of the 4 repeats settled, each 3 mm off its pose)
    floor_row = next(ln for ln in r.stdout.splitlines() if ln.startswith("| 3 | "))
    assert float(floor_row.split("|")[2]) < 0.05, r.stdout
    assert "lands 3.00 mm apart (mean per vertex, 3 pairs)" in r.stdout, r.stdout


def test_compare_caches_measures_how_far_two_runs_settled(tmp_path):
    """compare_caches.py (the GPU job's side-by-side stages): a copy of a cache with every random pose moved 3 mm is
    3.00 mm away and its lowest point 0.3 cm higher; a cache of other poses is refused with one line."""
    make_cache(tmp_path / "a.h5", n_random=12, n_keys=2)
    make_cache(tmp_path / "b.h5", n_random=12, n_keys=2)
    with h5py.File(tmp_path / "b.h5", "a") as f:
        f["sets/random/vertices"][...] = f["sets/random/vertices"][...] + np.array([0.0, 0.3, 0.0])
    r = _run("scripts/compare_caches.py", str(tmp_path / "a.h5"), str(tmp_path / "b.h5"))
    assert r.returncode == 0, r.stderr
    rows = {line.split("|")[2].strip(): line.split("|") for line in r.stdout.splitlines() if "b.h5" in line}
    assert rows["random"][3].strip() == "12" and rows["random"][4].strip() == "3.00", r.stdout
    assert rows["random"][7].strip() == "+0.30" and rows["keyframes"][4].strip() == "0.00", r.stdout
    make_cache(tmp_path / "other.h5", n_random=12, n_keys=2, seed=5)
    r = _run("scripts/compare_caches.py", str(tmp_path / "a.h5"), str(tmp_path / "other.h5"))
    assert r.returncode != 0 and "holds other poses" in r.stderr


@pytest.mark.integration
def test_contact_capacity_bench_runs_on_the_cpu():
    """contact_capacity_bench.py (the GPU job's first stage) on a coarse shirt, 2 worlds, 2 timed frames: one row
    per capacity, the sized one with fewer slots than Newton's default and its peak inside them."""
    r = _run("scripts/contact_capacity_bench.py", "--worlds", "2", "--frames", "2", "--edge-cm", "8", "--poses",
             "1,0,1")
    assert r.returncode == 0, r.stderr
    rows = [line.split("|") for line in r.stdout.splitlines() if line.startswith("| 0") or line.startswith("| 2")]
    assert len(rows) == 2, r.stdout
    (default_slots, sized_slots) = (float(row[2]) for row in rows)
    assert sized_slots < default_slots and 0 < float(rows[1][6]) <= 2.0, r.stdout


def test_gpu_job_parses_and_names_only_scripts_that_exist():
    """scripts/gpu_job.sh runs on the GPU machine only: here, bash must parse it and every script it calls must be
    there (a probe moved to scripts/probes/ while the job still called it would only fail on the GPU)."""
    path = os.path.join(SCRIPTS, "gpu_job.sh")
    assert subprocess.run(["bash", "-n", path], capture_output=True).returncode == 0
    named = set(re.findall(r"scripts/[\w/]+\.(?:py|sh)", open(path).read()))
    assert "scripts/export_pca.py" in named and "scripts/contact_capacity_bench.py" in named
    missing = [n for n in named if not os.path.isfile(os.path.join(ROOT, n))]
    assert not missing, missing


@pytest.mark.parametrize("name", PROBES)
def test_probe_imports(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(ROOT)
    monkeypatch.setattr(sys, "argv", [name])
    spec = importlib.util.spec_from_file_location(f"_probe_{name}", os.path.join(SCRIPTS, "probes", f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert callable(getattr(module, "main", None)), f"scripts/probes/{name}.py has no main()"


def test_resolution_study_tables_from_finished_rows(tmp_path):
    """resolution_study.py (GPU job, issue 39) reads a row whose cache is finished instead of settling it, so three
    synthetic caches stand in for the settles: the common eval set, the authored-direct row and a row "settled" 0.3
    cm to the side with noisy deltas. Its table must put the direct row 0 mm from itself and the other 3 mm away
    (a), and give the noisy row's model the larger error (b). Fails when a column reads the wrong cache, the
    distance or the model fit is wrong, or the tables are not written."""
    import json

    out = tmp_path / "study"
    for folder in ("eval", "edge_0", "edge_4"):
        (out / folder).mkdir(parents=True)
        make_cache(out / folder / "dataset.h5", n_random=60, n_keys=2, n_repeat=4)
    with h5py.File(out / "edge_4" / "dataset.h5", "r+") as f:
        v, d = f["sets/random/vertices"], f["sets/random/deltas"]
        v[...] = v[...] + np.array([0.3, 0.0, 0.0], dtype=np.float32)
        d[...] = d[...] + np.random.default_rng(0).normal(0, 0.5, d.shape).astype(np.float32)
    r = _run("scripts/resolution_study.py", "--out", str(out), "--device", "cpu", "--edges", "0,4", "--poses", "60",
             "--eval", "60", "--repeat", "4")
    assert r.returncode == 0, r.stderr[-3000:]
    rows = json.loads((out / "resolution.json").read_text())["rows"]
    assert [row["edge_cm"] for row in rows] == [0.0, 4.0]
    assert rows[0]["from_direct_mm"] == 0.0 and abs(rows[1]["from_direct_mm"] - 3.0) < 0.01
    direct, noisy = rows[0]["model"], rows[1]["model"]
    assert "error" not in direct and "error" not in noisy, (direct, noisy)
    assert direct["mean_mm"] < noisy["mean_mm"], (direct, noisy)
    table = (out / "resolution.md").read_text()
    assert "| authored |" in table and "| 4 |" in table


def test_third_party_characters_reports_each_file(tmp_path):
    """third_party_characters.py (issue 40; the Khronos samples need the network, so here the exported mannequin
    and a mesh without a skin stand in): one row per file, `ok (planned)` with the character's header lines for a
    good one, the one line the run stops with for a bad one. Fails when a file is skipped or a stop escapes as a
    traceback."""
    import trimesh

    chars = tmp_path / "chars"
    chars.mkdir()
    r = _run("-m", "pipeline", "export-character", "--out", str(chars / "mannequin.glb"), "--names", "mixamo",
             "--no-garment")
    assert r.returncode == 0, r.stderr
    trimesh.creation.box().export(chars / "box.glb")
    r = _run("scripts/third_party_characters.py", "--dir", str(chars), "--out", str(tmp_path / "out"))
    assert r.returncode == 0, r.stderr[-2000:]
    rows = {line.split("|")[1].strip(): line.split("|")[3].strip() for line in r.stdout.splitlines()
            if line.startswith("| ") and line.split("|")[1].strip().endswith(".glb")}
    assert rows["mannequin.glb"] == "ok (planned)", r.stdout
    assert rows["box.glb"].startswith("stopped:") and "no skin" in rows["box.glb"], r.stdout
    assert "names mapped by 'mixamo'" in r.stdout
