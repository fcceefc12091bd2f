"""The bad-input matrix: every case gives exit code 2, exactly one `error:` line naming the file or key and the
problem, no traceback, and nothing left in the output folder. In-process (`pipeline.cli.main`), before any settle.
(A full disk mid-run is in test_dataset_e2e; a killed parent in test_crash_safety.)"""

import os
import re

import h5py
import numpy as np
import pytest

from pipeline.cli import main

from test_cli_errors import _nan_obj
from test_train import make_cache


def _obj(path, v, f):
    with open(path, "w") as fh:
        for p in v:
            fh.write("v {} {} {}\n".format(*p))
        for t in np.asarray(f) + 1:
            fh.write("f {} {} {}\n".format(*t))


def _setup(case: str, tmp) -> tuple[list[str], str | tuple[str, ...]]:
    """(command line, expected text of the error line: one string, or several that must all be there) for one case;
    files it needs are made under tmp."""
    out = str(tmp / "out")
    ds = ["dataset", "--out", out, "--no-progress", "--device", "cpu"]
    s = lambda kv: ["--set", kv]
    if case == "missing garment":
        return ds + s(f"garment.path='{tmp}/nope.obj'"), "nope.obj: garment file not found"
    if case == "empty garment":
        (tmp / "empty.obj").write_text("")
        return ds + s(f"garment.path='{tmp}/empty.obj'"), "empty.obj: no triangle mesh found"
    if case == "binary garment":
        (tmp / "bin.obj").write_bytes(np.random.default_rng(0).bytes(4000))
        return ds + s(f"garment.path='{tmp}/bin.obj'"), "bin.obj: no triangle mesh found"
    if case == "coarse-to-fine mesh not coarser":  # the CPU preview's edges are 2.6 cm
        return ds + s("settle.coarse_edge_cm=3.0") + s("poses.preview_count=2"), "settle.coarse_edge_cm = 3 is not"
    if case == "unsupported garment format":
        (tmp / "g.xyz").write_text("1 2 3\n")
        return ds + s(f"garment.path='{tmp}/g.xyz'"), "g.xyz: unsupported garment format"
    if case == "NaN mesh":
        _nan_obj(tmp / "nan.obj")
        return ds + s(f"garment.path='{tmp}/nan.obj'"), "nan.obj: 1 vertices have NaN"
    if case == "metres read as cm":
        v = np.array([[0, 0, 0], [0.5, 0, 0], [0, 0.6, 0], [0.5, 0.6, 0.1]])
        _obj(tmp / "small.obj", v, [[0, 1, 2], [1, 3, 2]])
        return ds + s(f"garment.path='{tmp}/small.obj'") + s("garment.units='cm'"), "small.obj: the garment is"
    if case == "unknown units":
        return ds + s("garment.units='furlong'"), "garment.units must be auto or one of"
    if case == "unknown key":
        return ds + s("settle.iteratons=3"), "unknown key settle.iteratons"
    if case == "unknown section":
        return ds + s("physics.gravity=1"), "unknown section [physics]"
    if case == "moved key":
        return ds + s("settle.batch_size=8"), "settle.batch_size is now run.batch_size"
    if case == "bad TOML":
        (tmp / "bad.toml").write_text("[settle\nsubsteps = 3\n")
        return ["dataset", "--config", str(tmp / "bad.toml"), "--out", out], "bad.toml: not valid TOML"
    if case == "missing config":
        return ["dataset", "--config", str(tmp / "none.toml"), "--out", out], "none.toml: config file not found"
    if case == "wrong type":
        return ds + s("settle.substeps='ten'"), "settle.substeps: expected an integer"
    if case == "negative seed":  # numpy's own "expected non-negative integer" named no key
        return ds + ["--seed", "-1"], "poses.seed (--seed) must be >= 0, got -1"
    if case == "negative count":
        return ds + ["--poses", "-4"], "--poses must be positive"
    if case == "zero count":
        return ds + s("poses.count=0"), "poses.count must be positive"
    if case == "zero substeps":
        return ds + s("settle.substeps=0"), "settle.substeps must be >= 1"
    if case == "unknown solver":
        return ds + s("run.solver='magic'"), "unknown solver 'magic'"
    if case == "unknown preset":
        return ds + ["--preset", "warp-speed"], "unknown preset 'warp-speed'"
    if case == "unknown device":
        return ds[:-1] + ["tpu"], "unknown device 'tpu'"
    if case == "missing pose file":
        return ds + ["--pose-file", str(tmp / "none.npz")], "none.npz: pose-set file not found"
    if case == "garbage pose file":
        (tmp / "p.npz").write_bytes(b"garbage")
        return ds + ["--pose-file", str(tmp / "p.npz")], "p.npz: not a readable .npz"
    if case == "out under a file":
        (tmp / "afile").write_text("x")
        return ["dataset", "--out", str(tmp / "afile" / "sub"), "--device", "cpu"], "afile is a file, not a folder"
    if case == "out is a file":
        (tmp / "afile").write_text("x")
        return ["dataset", "--out", str(tmp / "afile"), "--device", "cpu"], "afile: the output folder"
    if case == "out not writable":
        return ["dataset", "--out", "/sys/clothgen-test", "--device", "cpu"], "/sys is not writable"
    if case == "h5 path is a directory":
        os.makedirs(tmp / "out" / "dataset.h5")
        return ds, "dataset.h5: the HDF5 cache would replace a directory"
    if case == "missing animation":
        return ["knn-poses", str(tmp / "none.npz"), "--out", f"{out}/k.npz"], "none.npz: animation file not found"
    if case == "garbage animation":
        (tmp / "a.npz").write_bytes(b"not an npz")
        return ["knn-poses", str(tmp / "a.npz"), "--out", f"{out}/k.npz"], "a.npz: not a readable .npz file"
    if case == "animation of one pose":  # KMeans returned copies of one frame and the command exited 0
        q = np.full((40, 72), 1e6)
        q[:, :3] = [np.pi / 2, 0.0, 0.0]  # the root upright (Z-up, as AMASS): else "not upright" comes first
        np.savez(tmp / "still.npz", poses=q, trans=np.zeros((40, 3)), mocap_framerate=30.0)
        return (["knn-poses", str(tmp / "still.npz"), "--k", "4", "--out", f"{out}/k.npz"],
                "still.npz: every frame is the same pose among the 40 frames, fewer than knn.k = 4")
    if case == "broken BVH":
        (tmp / "b.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
        return ["knn-poses", str(tmp / "b.bvh"), "--out", f"{out}/k.npz"], "b.bvh: not a readable BVH"
    if case == "Y-up AMASS read as Z-up":  # issue 40 item 2: lying bodies passed every check
        q = np.random.default_rng(0).normal(0, 0.1, (40, 72))
        q[:, :3] = 0.0  # a zero root: upright only with Y up
        np.savez(tmp / "yup.npz", poses=q, trans=np.tile([0.0, 0.9, 0.0], (40, 1)), mocap_framerate=30.0)
        return (["knn-poses", str(tmp / "yup.npz"), "--k", "4", "--set", "knn.up_axis='Z'", "--out", f"{out}/k.npz"],
                "yup.npz: the body is not upright: its pelvis-to-head axis is off vertical by 90 deg with Z up")
    if case == "K zero":
        from poses.walk import write_walk

        write_walk(str(tmp / "walk.npz"), seconds=2.0)
        return ["knn-poses", str(tmp / "walk.npz"), "--k", "0", "--out", f"{out}/k.npz"], "knn.k must be positive"
    if case == "K above the frame count":
        from poses.walk import write_walk

        write_walk(str(tmp / "walk.npz"), seconds=1.0)
        return ["knn-poses", str(tmp / "walk.npz"), "--k", "500", "--out", f"{out}/k.npz"], "more than the"
    if case == "missing cache":
        return ["train", "--data", str(tmp / "none.h5"), "--out", f"{out}/m.npz"], "none.h5: cache file not found"
    if case == "truncated cache":
        make_cache(tmp / "c.h5", n_random=12, n_keys=2)
        data = (tmp / "c.h5").read_bytes()
        (tmp / "c.h5").write_bytes(data[: len(data) // 3])
        return ["train", "--data", str(tmp / "c.h5"), "--out", f"{out}/m.npz"], "c.h5: not a readable HDF5 file"
    if case in ("corrupted cache", "render a cache with damaged data"):
        make_cache(tmp / "c.h5", n_random=12, n_keys=2)
        data = bytearray((tmp / "c.h5").read_bytes())
        mid = len(data) // 2  # inside the pose data: the structure opens, a read fails
        data[mid: mid + 4096] = np.random.default_rng(1).bytes(min(4096, len(data) - mid))
        (tmp / "c.h5").write_bytes(bytes(data))
        damaged = ("c.h5: cannot read the ", "the cache is damaged or incomplete")  # which array: where it hit
        if case == "corrupted cache":
            return ["train", "--data", str(tmp / "c.h5"), "--out", f"{out}/m.npz"], damaged
        return ["render", "--cache", str(tmp / "c.h5"), "--out", f"{out}/s.png", "--poses", "0,5,11"], damaged
    if case == "not a clothgen cache":
        with h5py.File(tmp / "other.h5", "w") as f:
            f["x"] = np.zeros(3)
        return ["train", "--data", str(tmp / "other.h5"), "--out", f"{out}/m.npz"], "other.h5: not a clothgen cache"
    if case == "render a corrupted cache":
        (tmp / "c.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)
        return ["render", "--cache", str(tmp / "c.h5"), "--out", f"{out}/s.png"], "c.h5: not a readable HDF5 file"
    if case == "render out is a directory":
        make_cache(tmp / "c.h5", n_random=6, n_keys=2)
        os.makedirs(tmp / "out" / "s.png")
        return ["render", "--cache", str(tmp / "c.h5"), "--out", f"{out}/s.png"], "s.png: the contact sheet would"
    if case == "view a missing cache":
        return ["view", "--cache", str(tmp / "none.h5")], "none.h5: cache file not found"
    if case in ("character lying down", "pre-2.0 glTF skin"):
        import json

        from pipeline.caches.character_export import mannequin_asset, write_character
        from sim.character import Character

        asset = mannequin_asset(Character(), sections=6, max_edge_cm=8.0)
        if case == "character lying down":  # a Z-up body in a file read as Y-up (glTF's axis)
            z_up = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
            asset.bind_world[:, :3, :3] = z_up @ asset.bind_world[:, :3, :3]
            asset.bind_world[:, :3, 3] = asset.bind_world[:, :3, 3] @ z_up.T
            asset.meshes["body"].vertices = asset.meshes["body"].vertices @ z_up.T
            asset.colliders = [(n, a @ z_up.T, b @ z_up.T, r) for n, a, b, r in asset.colliders]
            write_character(asset, str(tmp / "lying.glb"))
            return (ds + s(f"character.path='{tmp}/lying.glb'") + s("character.up_axis='Y'"),
                    ("lying.glb: the body is not upright in its bind pose", "set character.up_axis = Z"))
        write_character(asset, str(tmp / "old.gltf"))
        doc = json.loads((tmp / "old.gltf").read_text())
        doc["skins"][0]["jointNames"] = [doc["nodes"][n].get("name", "") for n in doc["skins"][0].pop("joints")]
        (tmp / "old.gltf").write_text(json.dumps(doc))
        return ds + s(f"character.path='{tmp}/old.gltf'"), "old.gltf: its skin lists no joints"
    if case == "tube top inside the body":  # tighter than the chest at chest height: the hint must place it
        ang = np.linspace(0, 2 * np.pi, 32, endpoint=False)
        ring = np.stack([13.6 * np.cos(ang), np.zeros_like(ang), -5 + 11.6 * np.sin(ang)], axis=1)
        v = np.concatenate([ring + [0.0, y, 0.0] for y in np.linspace(122.0, 134.0, 4)])
        f = [[r * 32 + a, r * 32 + (a + 1) % 32, (r + 1) * 32 + a] for r in range(3) for a in range(32)]
        _obj(tmp / "tube.obj", v, f)
        return (ds + s(f"garment.path='{tmp}/tube.obj'") + s("garment.units='cm'"),
                ("tube.obj: the garment starts inside the body", "garment.max_inside_fraction", "garment.scale = "))
    raise AssertionError(case)


CASES = ["missing garment", "empty garment", "binary garment", "unsupported garment format", "NaN mesh",
         "metres read as cm", "unknown units", "unknown key", "unknown section", "moved key", "bad TOML",
         "missing config", "wrong type", "negative seed", "negative count", "zero count", "zero substeps",
         "unknown solver", "unknown preset", "unknown device", "missing pose file", "garbage pose file",
         "out under a file", "out is a file", "out not writable", "h5 path is a directory", "missing animation",
         "garbage animation", "animation of one pose", "Y-up AMASS read as Z-up", "broken BVH", "K zero", "K above the frame count",
         "missing cache", "truncated cache", "corrupted cache", "not a clothgen cache", "render a corrupted cache", "render a cache with damaged data",
         "render out is a directory", "view a missing cache", "coarse-to-fine mesh not coarser",
         "character lying down", "pre-2.0 glTF skin", "tube top inside the body"]


@pytest.mark.parametrize("case", CASES)
def test_bad_input_gives_one_clear_line(case, tmp_path, capsys):
    args, expect = _setup(case, tmp_path)
    before = set(os.listdir(tmp_path / "out")) if (tmp_path / "out").is_dir() else set()
    rc = main(args)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert rc == 2, err
    # the file or key and the problem, each named once (a "c.h5: c.h5: ..." prefix repeated it)
    assert len(lines) == 1 and all(e in lines[0] for e in ((expect,) if isinstance(expect, str) else expect)), err
    assert not re.search(r"(\S+): \1:", lines[0]), lines[0]
    assert "Traceback" not in err
    after = set(os.listdir(tmp_path / "out")) if (tmp_path / "out").is_dir() else set()
    assert after <= before, f"left behind: {after - before}"


def test_validate_exit_codes(tmp_path, capsys):
    make_cache(tmp_path / "c.h5", n_random=8, n_keys=2)
    assert main(["validate", str(tmp_path / "c.h5")]) == 0
    with h5py.File(tmp_path / "c.h5", "a") as f:
        f["sets/random/deltas"][2] = np.nan
    assert main(["validate", str(tmp_path / "c.h5")]) == 1
    assert "deltas not finite" in capsys.readouterr().err
    (tmp_path / "t.h5").write_bytes((tmp_path / "c.h5").read_bytes()[:5000])
    assert main(["validate", str(tmp_path / "t.h5")]) == 1
