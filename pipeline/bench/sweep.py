"""The sweep: 32 benchmark poses settled with very tight settings as the equilibrium reference (checked by
tightening further), then each configuration of `sweep_rows` against it: time and solver steps per pose, deviation
from the reference (mm), equilibrium residual, penetration, strain, failures. Resumable: the reference and the rows
measured are kept in the results folder."""

from __future__ import annotations

import dataclasses
import json
import os
import time

import numpy as np

from poses.atomic import save_npz_atomic
from sim.character import Character
from sim.content_cache import content_key
from sim.garment import remesh_isotropic
from sim.settle import SettleSettings

from pipeline.bench.common import benchmark_poses, device_name, make_setup, measure, settle_all
from pipeline.config import Config
from pipeline.dataset.inputs import load_authored_garment


# The equilibrium reference: small steps, many iterations, the polish on, judged by its force residual (reported)
# and checked against a tighter one. The stages are the defaults': the path is part of the answer.
# (chebyshev_rho 0: the plain iterations, the reference of every row before)
REFERENCE = dict(substeps=40, iterations=10, tolerance_cm=0.001, consecutive_frames=10, balanced_frames=10,
                 equilibrium_tol=0.05, max_frames=600, chebyshev_rho=0.0)


REFERENCE_CHECK = dict(substeps=60, iterations=12, tolerance_cm=0.0007, consecutive_frames=10, balanced_frames=10,
                       equilibrium_tol=0.04, max_frames=600, chebyshev_rho=0.0)


# what sweep_reference.npz keeps of the reference run
REFERENCE_ARRAYS = ("positions", "converged", "frames", "steps", "non_finite", "force_residual", "force_residual_p99")


# Unreal's Chaos Cloth Generator: reset, a fixed 200 frames at 1/30 s, no convergence test
CHAOS = dict(fps=30.0, substeps=20, max_frames=200, tolerance_cm=1e-9, consecutive_frames=10**6, polish=False,
             stages=1, unbiased_from="still")


# GarmentCodeData's policy: 60 fps x 10 substeps, stop when the cloth is static (no equilibrium polish)
GARMENTCODE = dict(fps=60.0, substeps=10, polish=False, stages=1, unbiased_from="still")


def sweep_rows() -> list[tuple[str, dict, str, str]]:
    """(name, settle overrides, resolution, scene variant), most informative first: a time budget cuts the tail."""
    return [
        ("default (20 substeps x 3 it)", {}, "full", "planned"),
        ("Chaos policy: reset, 200 frames at 1/30 s", CHAOS, "full", "planned"),
        ("GarmentCodeData policy: 60 fps x 10 substeps, until static", GARMENTCODE, "full", "planned"),
        ("no polish, one stage (the old default)", {"polish": False, "stages": 1, "unbiased_from": "still"}, "full",
         "planned"),
        # the polish ended on the frame cap (60) before it stopped once the residual stalls (2026-12-16)
        ("polish to its frame cap (no stall test, the previous default)", {"polish_stall_frames": 0}, "full",
         "planned"),
        ("coarse-to-fine: each pose first on the preview mesh (2.6 cm)", {"coarse_edge_cm": 2.6}, "full", "planned"),
        # the fine stage starts next to its equilibrium: fewer, longer steps are stable there (CPU: 3-5x fewer
        # iterations, docs/benchmarks/settle_cost_cpu.md)
        ("coarse-to-fine, fine stage 5 substeps x 2 it", {"coarse_edge_cm": 2.6, "fine_substeps": 5,
                                                         "fine_iterations": 2}, "full", "planned"),
        ("coarse-to-fine, fine stage 10 substeps x 1 it", {"coarse_edge_cm": 2.6, "fine_substeps": 10,
                                                          "fine_iterations": 1}, "full", "planned"),
        ("10 substeps x 3 it", {"substeps": 10}, "full", "planned"),
        ("40 substeps x 3 it", {"substeps": 40}, "full", "planned"),
        ("5 substeps x 3 it", {"substeps": 5}, "full", "planned"),
        # the default takes the unbiased guess from a pose's first step; before 2026-12-15 only once still (the
        # path then sagged by a dt-dependent amount that friction partly kept)
        ("unbiased only once still (the previous default)", {"unbiased_from": "still"}, "full", "planned"),
        ("10 substeps, unbiased only once still", {"substeps": 10, "unbiased_from": "still"}, "full", "planned"),
        ("4 stages (quasi-static path)", {"stages": 4, "max_frames": 960, "stage_max_frames": 240}, "full",
         "planned"),
        ("10 substeps, 4 stages", {"substeps": 10, "stages": 4, "max_frames": 960, "stage_max_frames": 240}, "full",
         "planned"),
        ("transition 1.5 s (slower path)", {"transition_s": 1.5, "max_frames": 400}, "full", "planned"),
        ("10 substeps, transition 1.5 s", {"substeps": 10, "transition_s": 1.5, "max_frames": 400}, "full",
         "planned"),
        ("30 substeps x 2 it", {"substeps": 30, "iterations": 2}, "full", "planned"),
        ("20 substeps x 2 it", {"iterations": 2}, "full", "planned"),
        ("tolerance 0.02 cm", {"tolerance_cm": 0.02}, "full", "planned"),
        ("start: skinned (warm start)", {"start": "skinned"}, "full", "planned"),
        ("transition 0.3 s", {"transition_s": 0.3}, "full", "planned"),
        ("collide every 2 substeps", {"collide_every": 2}, "full", "planned"),
        ("collide every 4 substeps", {"collide_every": 4}, "full", "planned"),
        ("10 x 3, collide every 2, tol 0.02", {"substeps": 10, "collide_every": 2, "tolerance_cm": 0.02}, "full",
         "planned"),
        # the three knobs the H200 sweep found free of accuracy cost, together (not measured in combination yet)
        ("tol 0.02, transition 0.3 s, collide every 4", {"tolerance_cm": 0.02, "transition_s": 0.3,
                                                        "collide_every": 4}, "full", "planned"),
        ("preview mesh (2.6 cm)", {}, "preview", "planned"),
        ("ablation: all 27 capsules (no planner)", {}, "full", "all"),
        ("ablation: no CUDA graph", {"use_cuda_graph": False}, "full", "planned"),
        ("ablation: self-contact on", {"self_contact": True}, "full", "planned"),
        ("ablation: tile solve off", {"tile_solve": False}, "full", "planned"),
        ("20 substeps x 5 it", {"iterations": 5}, "full", "planned"),
        ("10 substeps x 6 it", {"substeps": 10, "iterations": 6}, "full", "planned"),
        ("tolerance 0.005 cm", {"tolerance_cm": 0.005}, "full", "planned"),
        ("preview mesh, 10 x 3", {"substeps": 10}, "preview", "planned"),
    ]


def _reference_key(cfg: Config, poses: np.ndarray, vertices: np.ndarray, *settings: SettleSettings,
                   device: str) -> str:
    from pipeline.versions import package_versions

    d = cfg.to_dict()
    meta = json.dumps([d["material"], d["contact"], d["drape"], [dataclasses.asdict(x) for x in settings],
                       device_name(device), package_versions()], sort_keys=True, default=str)
    return content_key([np.asarray(poses, np.float64), np.asarray(vertices, np.float64)], meta)[:24]


def run_sweep(cfg: Config, device: str, quick: bool = False, budget_s: float = 480.0, log=print,
              save=None, worlds: int | None = None, resume_dir: str | None = None) -> dict:
    """`save(result)` is called after every row, so a run cut short keeps what it measured. `worlds`: worlds per
    model for the rows (default one per pose; fewer stream the poses through, as a dataset run does).

    With `resume_dir`, the reference (the costly part) is kept there as sweep_reference.npz and rows already in its
    sweep.json for the same reference are not measured again: a sweep cut short goes on where it stopped."""
    t_start = time.perf_counter()
    ch = Character()
    poses, labels = benchmark_poses(cfg, ch, *((1, 1, 1) if quick else (12, 10, 10)))
    full = load_authored_garment(cfg)
    base = cfg.settle
    if quick:  # CI-sized: a coarse mesh stands in for the full one, short settles
        full = remesh_isotropic(full, 8.0)
        base = dataclasses.replace(base, substeps=10, max_frames=50, transition_s=0.2)
        cfg = dataclasses.replace(cfg, drape=dataclasses.replace(cfg.drape, max_frames=40))
    setups = {"full": make_setup(cfg, ch, "full", full, poses, device)}
    ref, d, key, ref_settings, check = _equilibrium_reference(cfg, ch, setups["full"], base, poses, device, quick,
                                                              resume_dir, log)
    done_rows = _resumable_rows(resume_dir, key)
    out = {"device": device_name(device), "date": time.strftime("%Y-%m-%d"), "poses": len(poses), "labels": labels,
           "worlds_per_model": int(worlds or len(poses)),
           "vertices": {"full": int(len(full.vertices))}, "reference": {
               "key": key,
               "settings": {k: getattr(ref_settings, k) for k in ("substeps", "iterations", "tolerance_cm",
                                                                  "max_frames")},
               "converged": int(ref["converged"].sum()), "frames_mean": float(ref["frames"].mean()),
               "force_residual_median": float(np.median(ref["force_residual"])),
               "force_residual_max": float(np.max(ref["force_residual"])),
               "force_residual_p99_median": float(np.median(ref["force_residual_p99"])),
               "wall_s": float(ref["wall_s"])}, "rows": [], "skipped": []}
    t_start = time.perf_counter()  # the budget is for the rows: the reference always runs
    out["reference"]["check"] = {"settings": {"substeps": check.substeps, "iterations": check.iterations,
                                              "tolerance_cm": check.tolerance_cm},
                                 "dev_mean_mm": float(d.mean()), "dev_p95_mm": float(np.percentile(d, 95)),
                                 "dev_max_mm": float(d.max())}
    log(f"reference check (tighter): mean {d.mean():.3f} mm, p95 {np.percentile(d, 95):.3f} mm, max {d.max():.2f} mm")
    settlers: dict = {}
    rows = sweep_rows()
    if quick:
        rows = [(n, {**o, **({"max_frames": 50} if "max_frames" not in o else {"max_frames": 50})}, r, sc)
                for n, o, r, sc in rows if n.startswith(("default", "Chaos", "preview mesh (", "ablation: all"))]
    for name, over, res, scene in rows:
        if name in done_rows:
            out["rows"].append(done_rows[name])
            if res != "full" and res in done_rows[name].get("vertices", {}):
                out["vertices"][res] = done_rows[name]["vertices"][res]
            continue
        if time.perf_counter() - t_start > budget_s:
            out["skipped"].append(name)
            continue
        if res not in setups:
            try:
                g = remesh_isotropic(full, 11.0 if quick else cfg.garment.preview_edge_cm)
            except ImportError as exc:  # pymeshlab missing and no cached remesh (e.g. on a bare GPU machine)
                out["rows"].append({"name": name, "error": f"no preview mesh: {exc}"})
                continue
            setups[res] = make_setup(cfg, ch, res, g, poses, device)
            out["vertices"][res] = int(len(g.vertices))
        s = setups[res]
        settings = dataclasses.replace(base, **over)
        key = (res, scene, settings.self_contact, settings.tile_solve)
        proxies = s.all_proxies if scene == "all" else s.proxies
        try:
            run, settlers[key] = settle_all(cfg, ch, s, settings, poses, device, settlers.get(key), proxies,
                                            worlds=worlds)
        except Exception as exc:  # a configuration the solver rejects is a result too
            out["rows"].append({"name": name, "error": f"{type(exc).__name__}: {exc}"})
            continue
        m = measure(cfg, ch, s, run, poses, ref, setups["full"], fixed_frames=settings.tolerance_cm < 1e-6,
                    polished=settings.polish)
        m.update(name=name, resolution=res, scene=scene, capsules=int(len(proxies)), overrides=over,
                 vertices={res: int(len(s.vertices))}, **{
            k: getattr(settings, k) for k in ("substeps", "iterations", "tolerance_cm", "fps", "collide_every",
                                              "start", "self_contact", "use_cuda_graph", "tile_solve")})
        if "coarse_frames" in run:  # coarse-to-fine: frames_per_pose are the fine stage's
            m["coarse_frames_per_pose"] = float(run["coarse_frames"].mean())
        out["rows"].append(m)
        if save:
            save(out)
        log(f"{name:<42} {m['time_per_pose_s'] * 1000:8.1f} ms/pose {m['steps_per_pose']:7.0f} steps "
            f"dev {m['dev_mean_mm']:6.2f} / {m['dev_max_mm']:6.1f} mm  failed {m['failed']}")
    out["wall_s"] = time.perf_counter() - t_start
    return out


def _equilibrium_reference(cfg: Config, ch: Character, setup, base: SettleSettings, poses: np.ndarray, device: str,
                           quick: bool, resume_dir: str | None, log) -> tuple:
    """(reference run, per-vertex deviation of the tighter check from it (mm), key, reference settings, check
    settings); read back from `resume_dir` when the same reference was settled before."""
    ref_settings = dataclasses.replace(base, **REFERENCE) if not quick else dataclasses.replace(
        base, substeps=12, iterations=4, tolerance_cm=0.005, max_frames=50)
    check = dataclasses.replace(base, **REFERENCE_CHECK) if not quick else dataclasses.replace(
        ref_settings, substeps=16, iterations=4)
    key = _reference_key(cfg, poses, setup.vertices, ref_settings, check, device=device)
    ref_path = os.path.join(resume_dir, "sweep_reference.npz") if resume_dir else None
    ref, d = _load_reference(ref_path, key)
    if ref is None:
        log(f"reference: {len(poses)} poses, {ref_settings.substeps} substeps x {ref_settings.iterations} "
            f"iterations")
        ref, ref_settler = settle_all(cfg, ch, setup, ref_settings, poses, device)
        chk, _ = settle_all(cfg, ch, setup, check, poses, device, settler=ref_settler)
        del ref_settler
        d = 10.0 * np.linalg.norm(chk["positions"] - ref["positions"], axis=2)
        if ref_path:
            _save_reference(ref_path, key, ref, d)
    else:
        log(f"reference read from {ref_path}")
    return ref, d, key, ref_settings, check


def _load_reference(path: str | None, key: str) -> tuple[dict | None, np.ndarray | None]:
    if not path or not os.path.isfile(path):
        return None, None
    with np.load(path) as f:
        if str(f["key"]) != key:
            return None, None
        ref = {k: f[k] for k in REFERENCE_ARRAYS}
        ref["wall_s"] = float(f["wall_s"])
        return ref, f["check_dev_mm"]


def _save_reference(path: str, key: str, ref: dict, check_dev_mm: np.ndarray) -> None:
    save_npz_atomic(path, {"key": np.array(key), "check_dev_mm": check_dev_mm,
                           **{k: np.asarray(ref[k]) for k in REFERENCE_ARRAYS + ("wall_s",)}})


def _resumable_rows(resume_dir: str | None, key: str) -> dict[str, dict]:
    """Rows of an earlier sweep.json measured against the same reference, by name."""
    path = os.path.join(resume_dir, "sweep.json") if resume_dir else None
    if not path or not os.path.isfile(path):
        return {}
    try:
        with open(path) as fh:
            old = json.load(fh)
    except (OSError, ValueError):
        return {}
    if old.get("reference", {}).get("key") != key:
        return {}
    return {r["name"]: r for r in old.get("rows", []) if "error" not in r}
