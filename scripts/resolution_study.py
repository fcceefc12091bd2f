"""The resolution study of issue 39: the same poses settled on simulation meshes of several particle distances
(garment.sim_edge_cm; 0 = the authored mesh itself), every row delivered on the authored mesh, judged where a user
feels it.

    python3 scripts/resolution_study.py --out DIR [--device cuda] [--edges 0,0.8,1.0,1.2,1.6,2.0] [--poses 256]
        [--eval 64] [--repeat 16] [--common KEY=VALUE ...] [--set KEY=VALUE ...] [--tag NAME]

`--common` edits every run; `--set` only the rows (a speed lever, e.g. `--set settle.substeps=5`), never the common
eval set nor the reference (authored direct, the defaults), which `--tag NAME` runs then share: the rows of a tag
go to DIR/edge_E_NAME and its tables to DIR/resolution_NAME.{json,md}.

Per row: settle rate (poses/s of the settle, the card's), solver work (vertex-iterations per pose), balance (the
p90-vertex force residual; the share of poses under settle.equilibrium_tol), (a) mean per-vertex distance on the
authored mesh from the authored-direct row's settle of the same poses, beside the row's own repeat noise (its
`repeat` set), (b) the mean held-out error of a model trained (train defaults) on the row's poses, scored on one
common eval set of other poses settled the authored-direct way, (c) the lowest point (cm, median over poses) and
the penetration and strain percentiles. Writes DIR/resolution.json and DIR/resolution.md after every row, so a
machine taken back keeps the rows done; a row whose cache is finished is read, not settled again.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

EVAL_SEED = 1000  # the common eval set's poses: another draw than any row's training poses (seed 0)


def _config(out_dir: str, edits: list[str]):
    from pipeline.config import load_config

    return load_config(None, [f"output.dir='{out_dir}'", "output.usd=false", *edits])


def _ok_rows(f, name: str) -> np.ndarray:
    st = f[f"sets/{name}/status"]
    return np.flatnonzero(st["ok"][...].astype(bool) & st["done"][...].astype(bool))


def _row_stats(h5: str, summary: dict, tol: float) -> dict:
    import h5py

    with h5py.File(h5, "r") as f:
        st = {k: f[f"sets/random/status/{k}"][...] for k in ("ok", "converged", "force_residual", "max_penetration_cm",
                                                               "max_strain", "projected_vertices",
                                                               "projected_depth_cm")}
        ok = st["ok"].astype(bool)
        v = f["sets/random/vertices"]
        lowest = np.array([float(v[i][:, 1].min()) for i in np.flatnonzero(ok)])
        n_sim = len(f["garment/simulation/authored_vertices"]) if "garment/simulation" in f else len(
            f["garment/authored_vertices"])
    s = summary["sets"]["random"]
    rate = s["poses"] / s["settle_wall_s"] if s["settle_wall_s"] > 0 else float("nan")
    pct = lambda a, p: float(np.percentile(a, p)) if len(a) else float("nan")  # noqa: E731
    return {"sim_vertices": int(n_sim), "poses": int(len(ok)), "ok": int(ok.sum()),
            "converged": int(st["converged"].sum()),
            "balanced": int((ok & (st["force_residual"] <= tol)).sum()), "poses_per_s": rate,
            "vertex_iterations": float(sum(s["work_per_pose"].values())),
            "residual_p90_median": pct(st["force_residual"][ok], 50),
            "lowest_cm": pct(lowest, 50), "penetration_p95_cm": pct(st["max_penetration_cm"][ok], 95),
            "penetration_max_cm": pct(st["max_penetration_cm"][ok], 100),
            "strain_p95": pct(st["max_strain"][ok], 95),
            "projected_median": pct(st["projected_vertices"][ok], 50),
            "projected_depth_max_cm": pct(st["projected_depth_cm"][ok], 100),
            # the main settle's frames: ms a frame, the GPU's part, and how full the worlds were (the JSON only)
            **_stream_stats(summary.get("stream"))}


def _stream_stats(stream: dict | None) -> dict:
    if not stream or not stream["frames"]:
        return {}
    f = stream["frames"]
    return {"frame_ms": 1e3 * stream["wall_s"] / f, "gpu_frame_ms": 1e3 * stream["gpu_s"] / f,
            "occupancy": stream["busy_world_frames"] / stream["world_frames"]}


def _distance_mm(h5: str, ref_h5: str) -> float:
    """Mean per-vertex distance (mm) between two caches' settles of the same random poses (ok in both)."""
    import h5py

    with h5py.File(h5, "r") as a, h5py.File(ref_h5, "r") as b:
        both = np.intersect1d(_ok_rows(a, "random"), _ok_rows(b, "random"))
        if len(both) == 0:
            return float("nan")
        d = np.linalg.norm(a["sets/random/vertices"][both] - b["sets/random/vertices"][both], axis=2)
    return 10.0 * float(d.mean())


def _repeat_mm(h5: str) -> float:
    from pipeline.caches.hdf5 import CacheReader
    from pipeline.training.train import repeat_scatter_mm

    with CacheReader(h5) as c:
        r = repeat_scatter_mm(c)
    return float("nan") if not r or not r.get("pairs") else r["mean_mm"]


def _model_error_mm(h5: str, eval_h5: str) -> dict:
    """Train the defaults on every ok pose of `h5` (the train split's fit, no hold-out: the common eval set is the
    test) and score on the ok poses of `eval_h5`: mean and p95 per-vertex error, mm."""
    from pipeline.caches.hdf5 import CacheReader
    from pipeline.config import load_config
    from pipeline.training.model import GarmentModel, SkinningData
    from pipeline.training.train import EvalSet, make_estimator, prepare, resolve_components, vertex_errors_mm

    cfg = load_config(None, [f"train.data='{h5}'", "train.test_fraction=0.1"])
    with CacheReader(h5) as cache:
        data = prepare(cfg, cache)
        idx = np.sort(np.concatenate([data.train_idx, data.test_idx]))
        k = min(resolve_components(cfg.train.n_components, len(idx)), len(idx) - 1)
        est = make_estimator(cfg, k, len(idx), data)
        t0 = time.perf_counter()
        est.fit(cache.rotations("random")[idx], lambda i0, i1: cache.deltas("random", idx[i0:i1]).astype(np.float64))
        fit_s = time.perf_counter() - t0
        st = cache.static()
        model = GarmentModel(est, SkinningData(st.rest_vertices, st.skin_indices, st.skin_weights, st.tpose_joints,
                                               st.bind_rotations, st.faces))
    with CacheReader(eval_h5) as ev_cache:
        import h5py

        with h5py.File(eval_h5, "r") as f:
            rows = _ok_rows(f, "random")
        ev = EvalSet("common eval", ev_cache.rotations("random")[rows],
                     ev_cache.vertices("random", rows).astype(np.float64),
                     ev_cache.deltas("random", rows).astype(np.float64))
    errs = vertex_errors_mm(model, ev)  # (n, Va) mm per method
    key = "PCA + learner"  # the learner alone: the data's smoothness, no keyframes in these sets
    return {"train_poses": int(len(idx)), "eval_poses": int(len(rows)), "fit_s": fit_s, "method": key,
            "mean_mm": float(errs[key].mean()), "p95_mm": float(np.percentile(errs[key], 95)),
            "lbs_mean_mm": float(errs["LBS only"].mean())}


def _settle(out_dir: str, edits: list[str]) -> tuple[str, dict]:
    from pipeline.dataset.run import run_dataset
    from pipeline.dataset.summary import summarize_status

    h5 = os.path.join(out_dir, "dataset.h5")
    t0 = time.perf_counter()
    if os.path.isfile(h5):  # a finished row: read, not settled again
        return h5, summarize_status(h5)
    summary = run_dataset(_config(out_dir, edits), None, show_progress=False)
    summary["wall_s"] = time.perf_counter() - t0
    return h5, summary


def write_tables(out: str, rows: list[dict], meta: dict) -> str:
    """resolution[_TAG].json and .md in `out`; returns the .md's path."""
    stem = os.path.join(out, "resolution" + (f"_{meta['tag']}" if meta.get("tag") else ""))
    with open(stem + ".json.part", "w") as fh:
        json.dump({"meta": meta, "rows": rows}, fh, indent=1)
    os.replace(stem + ".json.part", stem + ".json")
    head = ("| sim edge (cm) | sim vertices | poses/s | vertex-it./pose | ok | balanced | residual p90 | "
            "(a) from direct (mm) | repeat noise (mm) | (b) model error mean / p95 (mm) | lowest (cm) | "
            "penetration p95 / max (cm) | strain p95 | projected (median, deepest cm) |")
    lines = [f"device: {meta['device']} ({meta.get('card', '')}); {meta['poses']} poses a row (+ {meta['repeat']} "
             f"repeats), common eval set {meta['eval']} poses settled authored-direct; every run: "
             f"{' '.join(meta['common']) or 'defaults'}; the rows: {' '.join(meta['edits']) or 'no other edit'}", "",
             head,
             "|" + " --- |" * (head.count("|") - 1)]
    for r in rows:
        m = r.get("model", {})
        lines.append(
            f"| {'authored' if r['edge_cm'] == 0 else format(r['edge_cm'], 'g')} | {r['sim_vertices']} | "
            f"{r['poses_per_s']:.2f} | {r['vertex_iterations']:.3g} | {r['ok']}/{r['poses']} | "
            f"{r['balanced']}/{r['ok']} | {r['residual_p90_median']:.3f} | {r['from_direct_mm']:.2f} | "
            f"{r['repeat_mm']:.2f} | {m.get('mean_mm', float('nan')):.2f} / {m.get('p95_mm', float('nan')):.2f} | "
            f"{r['lowest_cm']:.2f} | {r['penetration_p95_cm']:.3f} / {r['penetration_max_cm']:.3f} | "
            f"{r['strain_p95']:.3f} | {r['projected_median']:.0f}, {r['projected_depth_max_cm']:.2f} |")
    with open(stem + ".md.part", "w") as fh:
        fh.write("\n".join(lines) + "\n")
    os.replace(stem + ".md.part", stem + ".md")
    return stem + ".md"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--edges", default="0,0.8,1.0,1.2,1.6,2.0", help="sim edge lengths, cm (0: the authored mesh)")
    ap.add_argument("--poses", type=int, default=256)
    ap.add_argument("--eval", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=16)
    ap.add_argument("--common", action="append", default=[], help="a config edit KEY=VALUE for every run (TOML)")
    ap.add_argument("--set", action="append", default=[], help="a config edit KEY=VALUE for the rows only (TOML)")
    ap.add_argument("--tag", default="", help="name of this set of rows (their folders and tables)")
    a = ap.parse_args(argv)
    edges = [float(e) for e in a.edges.split(",")]
    if a.set and not a.tag:
        ap.error("--set (edits of the rows only) needs --tag NAME: the rows' folders must not be the reference's")
    os.makedirs(a.out, exist_ok=True)
    common = [f"run.device='{a.device}'", "run.mode='production'", *a.common]
    meta = {"device": a.device, "poses": a.poses, "eval": a.eval, "repeat": a.repeat, "common": a.common,
            "edits": a.set, "tag": a.tag}
    try:
        import subprocess

        meta["card"] = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
                                      capture_output=True, text=True).stdout.strip()
    except OSError:
        meta["card"] = "cpu"
    tol = _config(a.out, common).settle.equilibrium_tol
    print(f"resolution study: common eval set ({a.eval} poses, authored direct)", flush=True)
    eval_h5, _ = _settle(os.path.join(a.out, "eval"), common + ["garment.sim_edge_cm=0", f"poses.count={a.eval}",
                                                                 f"poses.seed={EVAL_SEED}", "poses.repeat_count=0"])
    sizes = [f"poses.count={a.poses}", f"poses.repeat_count={a.repeat}"]
    ref_h5, _ = _settle(os.path.join(a.out, "edge_0"), common + ["garment.sim_edge_cm=0", *sizes])
    rows: list[dict] = []
    md = ""
    for edge in edges:
        t0 = time.perf_counter()
        folder = os.path.join(a.out, f"edge_{edge:g}" + (f"_{a.tag}" if a.tag else ""))  # edge_0: the reference
        h5, summary = _settle(folder, common + [f"garment.sim_edge_cm={edge}", *sizes, *a.set])
        row = {"edge_cm": edge, **_row_stats(h5, summary, tol), "from_direct_mm": _distance_mm(h5, ref_h5),
               "repeat_mm": _repeat_mm(h5)}
        try:
            row["model"] = _model_error_mm(h5, eval_h5)
        except Exception as exc:  # too few ok poses to train: the row stays, without (b)
            row["model"] = {"error": f"{type(exc).__name__}: {exc}"}
        row["row_wall_s"] = time.perf_counter() - t0
        rows.append(row)
        md = write_tables(a.out, rows, meta)
        print(f"  edge {edge:g}: {json.dumps(row)}", flush=True)
    print(open(md).read())
    return 0


if __name__ == "__main__":
    sys.exit(main())
