"""`clothgen bench` (`make bench`): the speed / accuracy trade, the scene ablation, and GPU scaling.

Stages (each writes JSON; `--report` merges them into docs/benchmarks/):
- sweep: 32 benchmark poses (random, walk keyframes, poses at the joint limits) settled with very tight settings as
  the reference (checked by tightening further), then each configuration: solver steps and iterations, tolerance,
  resolution, start strategy, collision frequency, Unreal's Chaos Cloth Generator policy, and the ablation of scene
  features. Per row: time per pose, solver steps per pose, deviation from the reference (mm), penetration, strain,
  failures.
- scaling: frame time against the number of worlds, with and without a CUDA graph, memory per world, and continuous
  against fixed batching.
Times are wall-clock on the machine that ran the stage; compare rows of one stage on one machine only.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time

import numpy as np
import warp as wp

from poses import rotations as rot
from poses.keyframes import pick_keyframes, rotation_features, standardise
from poses.limits import default_limits, limit_rotation
from poses.sampler import sample_poses
from poses.skeleton import JOINT_INDEX
from poses.walk import walk_cycle
from poses.poseset import save_npz_atomic
from sim.character import Character
from sim.content_cache import content_key
from sim.garment import remesh_isotropic
from sim.planner import plan_scene
from sim.pose_settler import assess
from sim.quality import failure_kind, unique_edges
from sim.settle import BatchSettler, SettleSettings
from sim.skinning import SkinWeights, compute_skin_weights

from .config import Config
from .dataset import load_authored_garment, rest_drape

@wp.kernel
def _closest_distance(mesh: wp.uint64, points: wp.array[wp.vec3], max_dist: float, out: wp.array[float]):
    i = wp.tid()
    q = wp.mesh_query_point_no_sign(mesh, points[i], max_dist)
    if q.result:
        out[i] = wp.length(points[i] - wp.mesh_eval_position(mesh, q.face, q.u, q.v))
    else:
        out[i] = max_dist


# The equilibrium reference: small steps, many iterations, the polish on, judged by its force residual (reported)
# and checked against a tighter one. The stages are the defaults': the path is part of the answer.
REFERENCE = dict(substeps=40, iterations=10, tolerance_cm=0.001, consecutive_frames=10, equilibrium_tol=0.05,
                 max_frames=600)
REFERENCE_CHECK = dict(substeps=60, iterations=12, tolerance_cm=0.0007, consecutive_frames=10, equilibrium_tol=0.04,
                       max_frames=600)
# what sweep_reference.npz keeps of the reference run
REFERENCE_ARRAYS = ("positions", "converged", "frames", "steps", "non_finite", "force_residual", "force_residual_p99")
# Unreal's Chaos Cloth Generator: reset, a fixed 200 frames at 1/30 s, no convergence test
CHAOS = dict(fps=30.0, substeps=20, max_frames=200, tolerance_cm=1e-9, consecutive_frames=10**6, polish=False,
             stages=1)
# GarmentCodeData's policy: 60 fps x 10 substeps, stop when the cloth is static (no equilibrium polish)
GARMENTCODE = dict(fps=60.0, substeps=10, polish=False, stages=1)


def benchmark_poses(cfg: Config, character: Character, n_random: int = 12, n_keys: int = 10, n_limits: int = 10,
                    seed: int = 100) -> tuple[np.ndarray, list[str]]:
    """Random poses, keyframes of the walk, and poses on the boundary of the joint limits."""
    joints = list(cfg.poses.joints)
    pairs = character.proxy_pairs_to_check()
    reject = lambda q: character.self_penetration(q, pairs) > cfg.poses.self_intersection_tol_cm
    rand, _ = sample_poses(n_random, seed, joints, character.bind_rotations, reject=reject)
    walk, _ = walk_cycle(20.0, 30.0)
    walk[:, 0] = rot.identity((len(walk),))  # upright: the heading is removed when animations are loaded
    pick = pick_keyframes(standardise(rotation_features(walk, joints)), n_keys, seed=seed)
    keys = walk[pick.frames]
    limits = default_limits()
    rng = np.random.default_rng(seed + 1)
    lim = []
    while len(lim) < n_limits:
        q = np.array(character.bind_rotations, copy=True)
        for j in joints:
            phi = rng.random() * 2 * np.pi
            t = rng.choice([-1.0, 1.0])
            q[JOINT_INDEX[j]] = limit_rotation(limits[j], np.array([np.cos(phi)]), np.array([np.sin(phi)]),
                                               np.array([t]))[0]
        if not reject(q[None])[0]:
            lim.append(rot.canonical(q))
    q = np.concatenate([rand.rotations, keys, np.stack(lim)])
    labels = ["random"] * n_random + ["keyframe"] * n_keys + ["limits"] * n_limits
    return q, labels


@dataclasses.dataclass
class Setup:
    """A garment resolution with its rest drape, ready to settle the benchmark poses."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    rest: np.ndarray
    edges: np.ndarray
    skin: SkinWeights
    proxies: np.ndarray
    all_proxies: np.ndarray


def make_setup(cfg: Config, character: Character, name: str, garment, poses: np.ndarray, device: str) -> Setup:
    rest, _ = rest_drape(cfg, garment, character, device)
    skin = compute_skin_weights(rest, garment.faces, character)
    plan = plan_scene(character, rest, garment.faces, skin, poses, cfg.scene.reach_cm, False,
                      cfg.material.particle_radius)
    return Setup(name, garment.vertices, garment.faces, rest, unique_edges(garment.faces), skin, plan.proxy_indices,
                 np.arange(len(character.proxies)))


def settle_all(cfg: Config, character: Character, setup: Setup, settings: SettleSettings, poses: np.ndarray,
               device: str, settler: BatchSettler | None = None, proxies: np.ndarray | None = None,
               worlds: int | None = None) -> tuple[dict, BatchSettler]:
    """Settle every benchmark pose once (all in one model), returning positions and measurements."""
    w = worlds or len(poses)
    if settler is None:
        settler = BatchSettler(setup.vertices, setup.faces, character, w, cfg.material, cfg.contact, settings, device,
                               setup.proxies if proxies is None else proxies)
    else:
        settler.configure(settings)
    t0 = time.perf_counter()
    res = settler.run_stream(setup.rest, poses)
    wall = time.perf_counter() - t0
    pos = np.stack([r.positions for r in res])
    return {"positions": pos, "converged": np.array([r.converged for r in res]),
            "force_residual": np.array([r.force_residual for r in res]),
            "force_residual_p99": np.array([r.force_residual_p99 for r in res]),
            "frames": np.array([r.frames for r in res]), "steps": np.array([r.solver_steps for r in res]),
            "non_finite": np.array([r.non_finite for r in res]), "wall_s": wall, "results": res}, settler


def surface_deviation_mm(points: np.ndarray, ref_vertices: np.ndarray, ref_faces: np.ndarray) -> np.ndarray:
    """Distance (mm) from each point to the reference surface, for meshes of another resolution (Warp BVH query)."""
    with wp.ScopedDevice("cpu"):
        mesh = wp.Mesh(points=wp.array(ref_vertices.astype(np.float32), dtype=wp.vec3),
                       indices=wp.array(np.asarray(ref_faces, dtype=np.int32).ravel(), dtype=int))
        pts = wp.array(points.astype(np.float32), dtype=wp.vec3)
        out = wp.zeros(len(points), dtype=float)
        wp.launch(_closest_distance, dim=len(points), inputs=[mesh.id, pts, 1.0e4], outputs=[out])
        return 10.0 * out.numpy().astype(np.float64)


def measure(cfg: Config, character: Character, setup: Setup, run: dict, poses: np.ndarray, ref: dict,
            ref_setup: Setup, fixed_frames: bool = False) -> dict:
    pos = run["positions"]
    if setup.name == ref_setup.name:
        dev = 10.0 * np.linalg.norm(pos - ref["positions"], axis=2)
    else:
        dev = np.stack([surface_deviation_mm(pos[i], ref["positions"][i], ref_setup.faces) for i in range(len(pos))])
    results = run["results"]
    if fixed_frames:  # a fixed-frame policy (Chaos) has no convergence test: count only the other checks
        results = [dataclasses.replace(r, converged=not r.non_finite,
                                       failure="" if r.failure.startswith("not converged") else r.failure)
                   for r in results]
    _, _, status, reasons = assess(results, poses, character, setup.vertices, setup.edges, setup.skin, setup.rest,
                                   setup.proxies, cfg.quality)
    ok, converged = status["ok"], status["converged"]
    strain, pen = status["max_strain"], status["max_penetration_cm"]
    n = len(pos)
    return {"time_per_pose_s": run["wall_s"] / n, "steps_per_pose": float(run["steps"].mean()),
            "force_residual_median": float(np.median(run["force_residual"])),
            "force_residual_p99_median": float(np.median(run["force_residual_p99"])),
            "frames_per_pose": float(run["frames"].mean()), "dev_mean_mm": float(dev.mean()),
            "dev_p95_mm": float(np.percentile(dev, 95)), "dev_max_mm": float(dev.max()),
            "penetration_p95_cm": float(np.percentile(pen, 95)), "strain_max": float(strain.max()),
            "failed": int((~ok).sum()), "not_converged": int((~converged).sum()),
            "failures": sorted({failure_kind(r) for r in reasons if r})}


def sweep_rows() -> list[tuple[str, dict, str, str]]:
    """(name, settle overrides, resolution, scene variant), most informative first: a time budget cuts the tail."""
    return [
        ("default (20 substeps x 3 it)", {}, "full", "planned"),
        ("Chaos policy: reset, 200 frames at 1/30 s", CHAOS, "full", "planned"),
        ("GarmentCodeData policy: 60 fps x 10 substeps, until static", GARMENTCODE, "full", "planned"),
        ("no polish, one stage (the old default)", {"polish": False, "stages": 1}, "full", "planned"),
        ("10 substeps x 3 it", {"substeps": 10}, "full", "planned"),
        ("40 substeps x 3 it", {"substeps": 40}, "full", "planned"),
        ("5 substeps x 3 it", {"substeps": 5}, "full", "planned"),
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
    from .versions import package_versions

    d = cfg.to_dict()
    meta = json.dumps([d["material"], d["contact"], d["drape"], [dataclasses.asdict(x) for x in settings],
                       device_name(device), package_versions()], sort_keys=True, default=str)
    return content_key([np.asarray(poses, np.float64), np.asarray(vertices, np.float64)], meta)[:24]


def run_sweep(cfg: Config, device: str, quick: bool = False, budget_s: float = 480.0, log=print,
              save=None, worlds: list[int] | None = None, resume_dir: str | None = None) -> dict:
    """`save(result)` is called after every row, so a run cut short keeps what it measured.

    With `resume_dir`, the reference (the costly part) is kept there as sweep_reference.npz and rows already in its
    sweep.json for the same reference are not measured again: a sweep cut short goes on where it stopped."""
    t_start = time.perf_counter()
    ch = Character()
    poses, labels = benchmark_poses(cfg, ch, *((1, 1, 1) if quick else (12, 10, 10)))
    full = load_authored_garment(cfg)
    base = cfg.settle
    if quick:  # CI-sized: a coarse mesh stands in for the full one, short settles
        full = remesh_isotropic(full, 5.0)
        base = dataclasses.replace(base, substeps=10, max_frames=50, transition_s=0.2)
        cfg = dataclasses.replace(cfg, drape=dataclasses.replace(cfg.drape, max_frames=40))
    setups = {"full": make_setup(cfg, ch, "full", full, poses, device)}
    ref_settings = dataclasses.replace(base, **REFERENCE) if not quick else dataclasses.replace(
        base, substeps=15, iterations=4, tolerance_cm=0.005, max_frames=60)
    check = dataclasses.replace(base, **REFERENCE_CHECK) if not quick else dataclasses.replace(
        ref_settings, substeps=20, iterations=5)
    key = _reference_key(cfg, poses, full.vertices, ref_settings, check, device=device)
    ref_path = os.path.join(resume_dir, "sweep_reference.npz") if resume_dir else None
    ref, d = _load_reference(ref_path, key)
    if ref is None:
        log(f"reference: {len(poses)} poses, {ref_settings.substeps} substeps x {ref_settings.iterations} "
            f"iterations")
        ref, ref_settler = settle_all(cfg, ch, setups["full"], ref_settings, poses, device)
        chk, _ = settle_all(cfg, ch, setups["full"], check, poses, device, settler=ref_settler)
        del ref_settler
        d = 10.0 * np.linalg.norm(chk["positions"] - ref["positions"], axis=2)
        if ref_path:
            _save_reference(ref_path, key, ref, d)
    else:
        log(f"reference read from {ref_path}")
    done_rows = _resumable_rows(resume_dir, key)
    out = {"device": device_name(device), "date": time.strftime("%Y-%m-%d"), "poses": len(poses), "labels": labels,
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
                g = remesh_isotropic(full, 7.0 if quick else cfg.garment.preview_edge_cm)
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
            run, settlers[key] = settle_all(cfg, ch, s, settings, poses, device, settlers.get(key), proxies)
        except Exception as exc:  # a configuration the solver rejects is a result too
            out["rows"].append({"name": name, "error": f"{type(exc).__name__}: {exc}"})
            continue
        m = measure(cfg, ch, s, run, poses, ref, setups["full"], fixed_frames=settings.tolerance_cm < 1e-6)
        m.update(name=name, resolution=res, scene=scene, capsules=int(len(proxies)), overrides=over,
                 vertices={res: int(len(s.vertices))}, **{
            k: getattr(settings, k) for k in ("substeps", "iterations", "tolerance_cm", "fps", "collide_every",
                                              "start", "self_contact", "use_cuda_graph", "tile_solve")})
        out["rows"].append(m)
        if save:
            save(out)
        log(f"{name:<42} {m['time_per_pose_s'] * 1000:8.1f} ms/pose {m['steps_per_pose']:7.0f} steps "
            f"dev {m['dev_mean_mm']:6.2f} / {m['dev_max_mm']:6.1f} mm  failed {m['failed']}")
    out["wall_s"] = time.perf_counter() - t_start
    return out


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


def run_scaling(cfg: Config, device: str, quick: bool = False, budget_s: float = 480.0, log=print,
                save=None, worlds: list[int] | None = None) -> dict:
    """Frame time against worlds (graph on/off), memory per world, continuous vs fixed batches."""
    t_start = time.perf_counter()
    ch = Character()
    poses, _ = benchmark_poses(cfg, ch, *((1, 1, 1) if quick else (12, 10, 10)))
    g = load_authored_garment(cfg)
    if quick:
        g = remesh_isotropic(g, 5.0)
        cfg = dataclasses.replace(cfg, drape=dataclasses.replace(cfg.drape, max_frames=40),
                                  settle=dataclasses.replace(cfg.settle, substeps=10, max_frames=50,
                                                             transition_s=0.2))
    setup = make_setup(cfg, ch, "full", g, poses, device)
    t_start = time.perf_counter()  # the budget is for the measurements, not the rest drape and the compile
    cuda = device.startswith("cuda")
    sizes = list(worlds) if worlds else ([1, 2, 4] if quick else [1, 8, 64, 256, 512, 1024])
    frames = 3 if quick else 10
    rows = []
    out = {"device": device_name(device), "date": time.strftime("%Y-%m-%d"), "vertices": int(len(g.vertices)),
           "frames_timed": frames, "rows": rows, "skipped": []}
    for w in sizes:
        if time.perf_counter() - t_start > budget_s:
            out["skipped"].append(f"{w} worlds")
            continue
        mem0 = wp.get_mempool_used_mem_current(device) if cuda else 0
        tb = time.perf_counter()
        settler = BatchSettler(setup.vertices, setup.faces, ch, w, cfg.material, cfg.contact,
                               dataclasses.replace(cfg.settle, max_frames=10**6, tolerance_cm=1e-9), device,
                               setup.proxies)
        build_s = time.perf_counter() - tb
        mem = (wp.get_mempool_used_mem_current(device) - mem0) if cuda else 0
        q = poses[np.arange(w) % len(poses)]
        row = {"worlds": w, "build_s": build_s, "memory_per_world_mb": mem / w / 2**20 if cuda else None}
        for graph in ((True, False) if cuda and w in (1, 64, 256) else (cuda,)):
            settler.configure(dataclasses.replace(settler.settings, use_cuda_graph=graph))
            ms = time_frames(settler, setup.rest, q, frames)
            row["ms_per_frame_graph" if graph else "ms_per_frame_nograph"] = ms
        ms = row.get("ms_per_frame_graph", row.get("ms_per_frame_nograph"))
        vsub = w * len(g.vertices) * cfg.settle.substeps / (ms / 1000.0)
        row["vertex_substeps_per_s"] = vsub
        row["vertex_iterations_per_s"] = vsub * cfg.settle.iterations
        try:
            row["bytes_per_vertex_iteration"] = iteration_bytes_per_vertex(settler)
        except Exception as exc:  # Newton renamed an array: the estimate is optional
            row["bytes_per_vertex_iteration"] = None
            log(f"  (no byte estimate: {exc})")
        if cuda and "profile" not in out:
            out["profile"] = kernel_profile(settler, setup.rest, q, frames=2)
            log("  GPU time by kernel (one frame, no graph): " + ", ".join(
                f"{k['kernel']} {k['share']:.0%}" for k in out["profile"]["kernels"][:5]))
        rows.append(row)
        if save:
            save(out)
        log(f"{w:5d} worlds: {ms:8.2f} ms/frame, {vsub:.3g} vertex-substeps/s, build {build_s:.1f} s"
            + (f", {row['memory_per_world_mb']:.1f} MB/world" if cuda else ""))
        del settler
    # continuous against fixed batching: the same poses through the same number of worlds
    w = 2 if quick else 64
    n = 3 * w
    if time.perf_counter() - t_start < budget_s:
        settler = BatchSettler(setup.vertices, setup.faces, ch, w, cfg.material, cfg.contact, cfg.settle, device,
                               setup.proxies)
        q = poses[np.arange(n) % len(poses)]
        settler.run_stream(setup.rest, q[:w])  # warm up (compile, capture)
        t0 = time.perf_counter()
        fixed_frames = 0
        for i0 in range(0, n, w):
            res = settler.run_stream(setup.rest, q[i0:i0 + w])
            fixed_frames += max(r.frames for r in res)
        fixed = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = settler.run_stream(setup.rest, q)
        cont = time.perf_counter() - t0
        out["continuous"] = {"worlds": w, "poses": n, "fixed_s": fixed, "continuous_s": cont,
                             "speedup": fixed / cont, "mean_frames_per_pose": float(np.mean([r.frames for r in res]))}
        log(f"continuous batching: {n} poses through {w} worlds: fixed {fixed:.1f} s, continuous {cont:.1f} s "
            f"({fixed / cont:.2f}x)")
    out["wall_s"] = time.perf_counter() - t_start
    return out


def iteration_bytes_per_vertex(settler: BatchSettler) -> float:
    """Bytes a VBD iteration must touch per vertex if every array it reads or writes moved once (a lower bound on its
    memory traffic: neighbours re-read across colours come on top): the state, the solver's per-particle scratch,
    the triangle and bending-edge data and the vertex adjacency."""
    m, sv = settler.model, settler.solver
    adj = getattr(m, "soft_mesh_adjacency_device", None)
    arrays = [settler.state_in.particle_q, getattr(sv, "particle_q_prev", None), getattr(sv, "inertia", None),
              m.particle_mass, m.particle_flags, getattr(sv, "particle_forces", None),
              getattr(sv, "particle_hessians", None), getattr(sv, "particle_displacements", None),
              m.tri_indices, m.tri_poses, m.tri_materials, m.tri_areas, m.edge_indices, m.edge_rest_angle,
              m.edge_rest_length, getattr(m, "edge_bending_properties", None)]
    if adj is not None:
        arrays += [getattr(adj, k, None) for k in ("v_adj_tris", "v_adj_tris_offsets", "v_adj_edges",
                                                   "v_adj_edges_offsets")]
    total = sum(int(np.prod(a.shape)) * wp.types.type_size_in_bytes(a.dtype)
                for a in arrays if a is not None and hasattr(a, "shape"))
    return total / max(1, m.particle_count)


def run_frames(settler: BatchSettler, rest: np.ndarray, poses: np.ndarray, frames: int) -> float:
    """Run `frames` frames with every world busy (poses never finish in that time) and return the wall seconds."""
    t0 = time.perf_counter()
    try:
        settler.run_stream(rest, poses, on_frame=_stop_after(frames))
    except _Stop:
        pass
    wp.synchronize_device(settler.device)
    return time.perf_counter() - t0


def time_frames(settler: BatchSettler, rest: np.ndarray, poses: np.ndarray, frames: int) -> float:
    """Mean wall time (ms) of a frame with every world busy, after warm-up frames (compile and capture)."""
    run_frames(settler, rest, poses, 2)
    return 1000.0 * run_frames(settler, rest, poses, frames) / frames


def kernel_profile(settler: BatchSettler, rest: np.ndarray, poses: np.ndarray, frames: int = 2) -> dict:
    """Where a frame's GPU time goes: kernel times summed by name (CUDA events per launch, graph off), against the
    frame's wall time, so launch gaps and host work show as the difference."""
    settings = settler.settings
    settler.configure(dataclasses.replace(settings, use_cuda_graph=False))
    run_frames(settler, rest, poses, 1)  # warm up
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL | wp.TIMING_KERNEL_BUILTIN | wp.TIMING_MEMCPY | wp.TIMING_MEMSET)
    wall_ms = 1000.0 * run_frames(settler, rest, poses, frames) / frames
    results = wp.timing_end()
    settler.configure(settings)
    by_name: dict[str, list[float]] = {}
    for r in results:
        by_name.setdefault(r.name, []).append(r.elapsed)
    gpu_ms = sum(sum(v) for v in by_name.values()) / frames
    kernels = sorted(({"kernel": k, "ms_per_frame": sum(v) / frames, "launches_per_frame": len(v) / frames}
                      for k, v in by_name.items()), key=lambda d: -d["ms_per_frame"])
    for k in kernels:
        k["share"] = k["ms_per_frame"] / max(gpu_ms, 1e-9)
    return {"worlds": settler.num_worlds, "frames": frames, "wall_ms_per_frame": wall_ms,
            "gpu_ms_per_frame": gpu_ms, "launches_per_frame": len(results) / frames, "kernels": kernels[:20]}


class _Stop(Exception):
    pass


def _stop_after(frames: int):
    def cb(frame: int, _done: int) -> None:
        if frame >= frames:
            raise _Stop

    return cb


def device_name(device: str) -> str:
    if device.startswith("cuda"):
        return wp.get_device(device).name
    return f"CPU ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"


# -- report ------------------------------------------------------------------------------------------------------

def pareto_front(rows: list[dict]) -> list[int]:
    """Rows no other row beats on time per pose, mean deviation and failures at once (no worse on all three and
    better on one): a row that fails more poses is not hidden behind a faster one, nor dropped for one failure."""
    pts = [(i, r["time_per_pose_s"], r["dev_mean_mm"], r["failed"]) for i, r in enumerate(rows) if "error" not in r]
    front = []
    for i, t, d, f in pts:
        if not any(t2 <= t and d2 <= d and f2 <= f and (t2 < t or d2 < d or f2 < f) for _, t2, d2, f2 in pts):
            front.append(i)
    return sorted(front, key=lambda i: rows[i]["time_per_pose_s"])


def choose_presets(rows: list[dict], front: list[int], poses: int = 32) -> dict[str, int]:
    """From the full-resolution rows of the front that fail at most 10 % of the poses (the ladder retries those;
    beyond that the retries cost more than the row saves): accurate, the lowest mean deviation; fast, the fastest;
    balanced, the knee (nearest the ideal corner once log time and deviation are scaled to [0, 1] over them).
    Fixed millimetre limits would pick nothing when the solver's own floor lies above them."""
    fr = [i for i in front if rows[i].get("resolution") == "full" and rows[i]["failed"] <= 0.1 * poses]
    if not fr:
        return {}
    t = np.log([rows[i]["time_per_pose_s"] for i in fr])
    d = np.array([rows[i]["dev_mean_mm"] for i in fr])
    scale = lambda x: (x - x.min()) / (x.max() - x.min()) if x.max() > x.min() else np.zeros_like(x)
    knee = fr[int(np.argmin(np.hypot(scale(t), scale(d))))]
    return {"fast": min(fr, key=lambda i: rows[i]["time_per_pose_s"]), "balanced": knee,
            "accurate": min(fr, key=lambda i: rows[i]["dev_mean_mm"])}


def write_report(sweep: dict | None, scaling: dict | None, out_dir: str, presets_path: str | None,
                 scaling_cpu: dict | None = None) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    lines = ["# Benchmarks", ""]
    if sweep:
        rows = [r for r in sweep["rows"] if "error" not in r]
        front = pareto_front(rows)
        presets = choose_presets(rows, front, sweep["poses"])
        ref = sweep["reference"]
        kinds = ", ".join(f"{sweep['labels'].count(k)} {k}" for k in dict.fromkeys(sweep["labels"]))
        lines += [f"## Speed / accuracy ({sweep['device']}, {sweep['date']})", "",
                  f"{sweep['poses']} benchmark poses ({kinds}), "
                  f"full shirt {sweep['vertices']['full']} vertices; all poses of a row in one batch of "
                  f"{sweep['poses']} worlds, so times are per pose at that batch size (the GPU is far from full: see "
                  f"scaling for throughput). Reference: {ref['settings']}, {ref['converged']}/{sweep['poses']} "
                  f"converged; tightening it further ({ref['check']['settings']}) moves it by "
                  f"{ref['check']['dev_mean_mm']:.3f} mm on average (p95 {ref['check']['dev_p95_mm']:.3f}, max "
                  f"{ref['check']['dev_max_mm']:.2f} mm). The reference's equilibrium residual (net force / "
                  f"weight at the 90th-percentile vertex, sim.equilibrium): median "
                  f"{ref.get('force_residual_median', float('nan')):.3f} over the poses, worst "
                  f"{ref.get('force_residual_max', float('nan')):.3f}. Deviation is per vertex against the reference "
                  f"(the preview mesh: distance to the reference surface); residual = the row's median over poses "
                  f"of that p90 net force / weight (0 = static equilibrium).", "",
                  "| configuration | ms / pose | solver steps / pose | frames | dev mean mm | dev p95 mm | dev max mm "
                  "| residual | penetration p95 cm | max strain | failed | capsules |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for i, r in enumerate(rows):
            star = " *" if i in front else ""
            lines.append(f"| {r['name']}{star} | {1000 * r['time_per_pose_s']:.1f} | {r['steps_per_pose']:.0f} | "
                         f"{r['frames_per_pose']:.0f} | {r['dev_mean_mm']:.2f} | {r['dev_p95_mm']:.2f} | "
                         f"{r['dev_max_mm']:.1f} | {r.get('force_residual_median', float('nan')):.3f} | "
                         f"{r['penetration_p95_cm']:.3f} | {r['strain_max']:.3f} | {r['failed']} | {r['capsules']} |")
        for r in sweep["rows"]:
            if "error" in r:
                lines.append(f"| {r['name']} | failed to run: {r['error']} | | | | | | | | | | |")
        lines += ["", "`*` = on the Pareto front (no other row is at least as fast, as accurate and as reliable, and "
                      "better on one of the three).", ""]
        if sweep.get("skipped"):
            lines += [f"Not run (time budget): {', '.join(sweep['skipped'])}.", ""]
        for note in sweep.get("notes", []):  # added by hand after a run, e.g. a row fixed since
            lines += [f"Note: {note}", ""]
        chaos = next((r for r in rows if r["name"].startswith("Chaos")), None)
        default = next((r for r in rows if r["name"].startswith("default")), None)
        if chaos and default:
            lines += [f"Unreal's Chaos Cloth Generator policy (every pose from a reset, a fixed 200 frames of 1/30 s "
                      f"with our 20 substeps, no convergence test) takes {chaos['steps_per_pose']:.0f} solver steps "
                      f"per pose; our settle takes {default['steps_per_pose']:.0f} "
                      f"({chaos['steps_per_pose'] / default['steps_per_pose']:.1f}x fewer) at "
                      f"{default['dev_mean_mm']:.2f} mm mean deviation against its {chaos['dev_mean_mm']:.2f} mm.", ""]
        if presets:
            lines += ["Presets chosen from the front (`--preset NAME`, written to `configs/presets.toml`):", ""]
            for name, i in presets.items():
                lines.append(f"- `{name}`: {rows[i]['name']} ({1000 * rows[i]['time_per_pose_s']:.1f} ms/pose here, "
                             f"{rows[i]['dev_mean_mm']:.2f} mm mean deviation)")
            lines.append("")
            if presets_path:
                write_presets(presets_path, {k: rows[i] for k, i in presets.items()}, sweep)
        fig, ax = plt.subplots(figsize=(8, 5.5))
        for i, r in enumerate(rows):
            full_res = r.get("resolution", "full") == "full"
            ax.scatter(1000 * r["time_per_pose_s"], r["dev_mean_mm"], c="tab:red" if i in front else "tab:blue",
                       marker="o" if full_res else "s", s=25)
            ax.annotate(f"{r['name']} ({r['failed']} failed)" if r["failed"] else r["name"],
                        (1000 * r["time_per_pose_s"], r["dev_mean_mm"]), fontsize=5.5, xytext=(3, 2 - 6 * (i % 2)),
                        textcoords="offset points")
        # the line joins the rows presets are chosen from: full resolution, at most 10 % of poses failed
        usable = sorted((i for i in front if rows[i].get("resolution", "full") == "full"
                         and rows[i]["failed"] <= 0.1 * sweep["poses"]), key=lambda i: rows[i]["time_per_pose_s"])
        ax.plot([1000 * rows[i]["time_per_pose_s"] for i in usable], [rows[i]["dev_mean_mm"] for i in usable],
                "r--", lw=0.8, label="front (full mesh, <= 10 % failed)")
        ax.scatter([], [], c="tab:red", s=25, label="on the front (time, deviation, failures)")
        ax.scatter([], [], c="gray", marker="s", s=25, label="preview mesh (distance to the reference surface)")
        ax.legend(fontsize=7, loc="center right")
        ax.set_xlabel(f"time per pose (ms, {sweep['poses']} worlds, {sweep['device']})")
        ax.set_ylabel("mean deviation from the reference (mm)")
        ax.set_xscale("log")
        ax.grid(True, alpha=0.3)
        fig.tight_layout()
        fig.savefig(os.path.join(out_dir, "pareto.png"), dpi=110)
        plt.close(fig)
        lines += ["![Pareto front](pareto.png)", ""]
        with open(os.path.join(out_dir, "sweep.csv"), "w") as fh:
            keys = ["name", "time_per_pose_s", "steps_per_pose", "frames_per_pose", "dev_mean_mm", "dev_p95_mm",
                    "dev_max_mm", "penetration_p95_cm", "strain_max", "failed", "capsules", "resolution", "substeps",
                    "iterations", "tolerance_cm", "collide_every", "start", "self_contact", "use_cuda_graph"]
            fh.write(",".join(keys) + "\n")
            for r in rows:
                fh.write(",".join(str(r.get(k, "")) for k in keys) + "\n")
    if scaling:
        lines += [f"## Scaling ({scaling['device']}, {scaling['date']}, {scaling['vertices']} vertices, default "
                  f"settings, every world busy)", "",
                  "| worlds | ms / frame (graph) | ms / frame (no graph) | vertex-substeps / s | memory / world MB "
                  "| model build s | traffic GB/s (lower bound) |", "| --- | --- | --- | --- | --- | --- | --- |"]
        for r in sorted(scaling["rows"], key=lambda r: r["worlds"]):
            g = r.get("ms_per_frame_graph")
            ng = r.get("ms_per_frame_nograph")
            mem = r.get("memory_per_world_mb")
            lines.append(f"| {r['worlds']} | {g:.2f} |" if g is not None else f"| {r['worlds']} | - |")
            lines[-1] += (f" {ng:.2f} |" if ng is not None else " - |") + f" {r['vertex_substeps_per_s']:.3g} | " \
                         + (f"{mem:.1f}" if mem is not None else "-") + f" | {r['build_s']:.1f} |"
            b = r.get("bytes_per_vertex_iteration")
            lines[-1] += f" {b * r['vertex_iterations_per_s'] / 1e9:.0f} |" if b else " - |"
        best = max(scaling["rows"], key=lambda r: r["vertex_substeps_per_s"], default=None)
        if best and best.get("bytes_per_vertex_iteration"):
            b = best["bytes_per_vertex_iteration"]
            peak = peak_bandwidth_gbs(scaling["device"])
            lines += ["", f"Memory bound: a VBD iteration touches at least {b:.0f} bytes per vertex (state, solver "
                          f"scratch, triangle and bending data, adjacency, each moved once; neighbours re-read across "
                          f"colours come on top). At {best['worlds']} worlds that is "
                          f"{b * best['vertex_iterations_per_s'] / 1e9:.0f} GB/s"
                      + (f", {100 * b * best['vertex_iterations_per_s'] / 1e9 / peak:.0f} % of the card's "
                         f"{peak:.0f} GB/s" if peak else "") + "."]
        if scaling.get("continuous"):
            c = scaling["continuous"]
            lines += ["", f"Continuous batching: {c['poses']} poses through {c['worlds']} worlds took "
                          f"{c['continuous_s']:.1f} s against {c['fixed_s']:.1f} s in fixed batches "
                          f"({c['speedup']:.2f}x)."]
        cpu_rows = {r["worlds"]: r for r in (scaling_cpu or {}).get("rows", [])}
        pairs = [(w, r, cpu_rows[w]) for w, r in ((r["worlds"], r) for r in scaling["rows"]) if w in cpu_rows]
        if pairs:
            lines += ["", f"The same frames on the CPU ({scaling_cpu['device']}, {scaling_cpu['date']}, "
                          f"{scaling_cpu['vertices']} vertices, Warp's CPU backend runs a kernel on one thread):", "",
                      "| worlds | CPU ms / frame | GPU ms / frame | GPU / CPU speed-up |", "| --- | --- | --- | --- |"]
            for w, g, c in sorted(pairs, key=lambda x: x[0]):
                gms = g.get("ms_per_frame_graph", g.get("ms_per_frame_nograph"))
                cms = c.get("ms_per_frame_nograph", c.get("ms_per_frame_graph"))
                lines.append(f"| {w} | {cms:.0f} | {gms:.2f} | {cms / gms:.0f}x |")
            best_cpu = max(cpu_rows.values(), key=lambda r: r["vertex_substeps_per_s"])
            lines += ["", f"Throughput: GPU at its best {best['vertex_substeps_per_s']:.3g} vertex-substeps/s, CPU "
                          f"{best_cpu['vertex_substeps_per_s']:.3g} "
                          f"({best['vertex_substeps_per_s'] / best_cpu['vertex_substeps_per_s']:.0f}x)."]
        prof = scaling.get("profile")
        if prof:
            lines += ["", f"Where a frame goes at {prof['worlds']} worlds (graph off, CUDA events per launch): "
                          f"{prof['launches_per_frame']:.0f} launches, {prof['gpu_ms_per_frame']:.1f} ms of GPU time "
                          f"in a {prof['wall_ms_per_frame']:.1f} ms frame.", "",
                      "| kernel | ms / frame | launches / frame | share of GPU time |", "| --- | --- | --- | --- |"]
            for k in prof["kernels"][:10]:
                lines.append(f"| {k['kernel']} | {k['ms_per_frame']:.2f} | {k['launches_per_frame']:.0f} | "
                             f"{100 * k['share']:.0f} % |")
        if scaling.get("skipped"):
            lines += ["", f"Not run (time budget): {', '.join(scaling['skipped'])}."]
        lines.append("")
    path = os.path.join(out_dir, "README.md")
    with open(path, "w") as fh:
        fh.write("\n".join(lines))
    return path


def peak_bandwidth_gbs(device: str) -> float | None:
    """Datasheet HBM bandwidth of the lent cards (SXM parts), for the memory-bound comparison."""
    for name, gbs in (("H200", 4800.0), ("H100", 3350.0)):
        if name in device:
            return gbs
    return None


def write_presets(path: str, chosen: dict[str, dict], sweep: dict) -> None:
    """Each preset is exactly the [settle] overrides its sweep row ran with (rows of older results, which did not
    store them, are looked up by name)."""
    by_name = {n: o for n, o, _, _ in sweep_rows()}
    lines = [f"# Written by `clothgen bench --stage report` from the sweep on {sweep['device']}, {sweep['date']}.",
             "# Each preset is the set of [settle] overrides of its sweep row; use it with --preset NAME.", ""]
    for name, r in chosen.items():
        lines.append(f"[{name}]  # {r['name']}: {r['dev_mean_mm']:.2f} mm mean deviation, "
                     f"{r['steps_per_pose']:.0f} solver steps per pose")
        over = r.get("overrides", by_name.get(r["name"]))
        if over is None:
            raise ValueError(f"sweep row {r['name']!r} records no overrides and is not a known row")
        if not over:
            lines.append("# the default settings")
        for k, v in over.items():
            lines.append(f"{k} = {json.dumps(v)}")
        lines.append("")
    with open(path, "w") as fh:
        fh.write("\n".join(lines))
