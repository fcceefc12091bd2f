"""What every bench stage shares: the benchmark poses on the character, a garment resolution with its rest drape
and scene plan (Setup), settling all poses in one model, and measuring a run against the reference."""

from __future__ import annotations

import dataclasses
import os
import platform
import time

import numpy as np
import warp as wp

from poses.benchmark import benchmark_poses as _poses
from sim import kernels
from sim.character import Character
from sim.planner import plan_scene
from sim.pose_settler import assess
from sim.quality import failure_kind, unique_edges
from sim.settle import BatchSettler, SettleSettings
from sim.skinning import SkinWeights, compute_skin_weights

from pipeline.config import Config
from pipeline.dataset.run import rest_drape


def benchmark_poses(cfg: Config, character: Character, n_random: int = 12, n_keys: int = 10, n_limits: int = 10,
                    seed: int = 100) -> tuple[np.ndarray, list[str]]:
    """poses.benchmark's set for the config's joints, without body self-intersections."""
    pairs = character.proxy_pairs_to_check()
    reject = lambda q: character.self_penetration(q, pairs) > cfg.poses.self_intersection_tol_cm
    return _poses(cfg.poses.joints, character.bind_rotations, reject, n_random, n_keys, n_limits, seed)


@dataclasses.dataclass
class Setup:
    """A garment resolution with its rest drape, ready to settle the benchmark poses."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    drape: np.ndarray  # (V, 3) the rest drape: where every pose starts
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
    """Settle every benchmark pose once (all in one model), returning positions and measurements. With
    `settings.coarse_edge_cm` each pose settles on that remesh first and finishes on `setup`'s mesh (the time and
    the solver steps are both stages')."""
    w = worlds or len(poses)
    if settings.coarse_edge_cm > 0:
        return _settle_coarse_to_fine(cfg, character, setup, settings, poses, device, settler, proxies, w)
    if settler is None:
        settler = BatchSettler(setup.vertices, setup.faces, character, w, cfg.material, cfg.contact, settings, device,
                               setup.proxies if proxies is None else proxies, setup.skin)
    else:
        settler.configure(settings)
    t0 = time.perf_counter()
    res = settler.run_stream(setup.drape, poses)
    return _measured(res, time.perf_counter() - t0), settler


def _measured(res: list, wall_s: float) -> dict:
    """settle_all's measurements of its PoseResults."""
    return {"positions": np.stack([r.positions for r in res]), "converged": np.array([r.converged for r in res]),
            "force_residual": np.array([r.force_residual for r in res]),
            "force_residual_p99": np.array([r.force_residual_p99 for r in res]),
            "frames": np.array([r.frames for r in res]), "steps": np.array([r.solver_steps for r in res]),
            "non_finite": np.array([r.non_finite for r in res]), "wall_s": wall_s, "results": res}


_COARSE_SETUPS: dict = {}  # (edge, vertices' bytes) -> (Setup, SurfaceEmbedding): one rest drape per remesh


def _settle_coarse_to_fine(cfg: Config, character: Character, setup: Setup, settings: SettleSettings,
                           poses: np.ndarray, device: str, settler: BatchSettler | None, proxies: np.ndarray | None,
                           worlds: int) -> tuple[dict, BatchSettler]:
    """settle_all's coarse-to-fine path (sim.pose_settler.CoarseStage, as a dataset run settles)."""
    from sim.embedding import SurfaceEmbedding
    from sim.garment import Garment, remesh_isotropic

    key = (settings.coarse_edge_cm, setup.vertices.tobytes())
    if key not in _COARSE_SETUPS:
        coarse_g = remesh_isotropic(Garment(setup.name, setup.vertices, setup.faces, setup.name),
                                    settings.coarse_edge_cm)
        _COARSE_SETUPS[key] = (make_setup(cfg, character, f"{setup.name} coarse", coarse_g, poses, device),
                               SurfaceEmbedding.fit(setup.vertices, coarse_g.vertices, coarse_g.faces))
    coarse, embedding = _COARSE_SETUPS[key]
    plain = dataclasses.replace(settings, coarse_edge_cm=0.0)
    t0 = time.perf_counter()
    first, _ = settle_all(cfg, character, coarse, plain, poses, device, worlds=worlds)
    starts = embedding.apply(first["positions"]).astype(np.float32)
    fine_settings = settings.fine_stage()
    if settler is None:
        settler = BatchSettler(setup.vertices, setup.faces, character, worlds, cfg.material, cfg.contact,
                               fine_settings, device, setup.proxies if proxies is None else proxies, setup.skin)
    else:
        settler.configure(fine_settings)
    res = settler.run_stream(starts, poses, poses)
    out = _measured(res, time.perf_counter() - t0)
    out.update(steps=out["steps"] + first["steps"], coarse_frames=first["frames"])  # both stages' solver steps
    return out, settler


def surface_deviation_mm(points: np.ndarray, ref_vertices: np.ndarray, ref_faces: np.ndarray) -> np.ndarray:
    """Distance (mm) from each point to the reference surface, for meshes of another resolution (Warp BVH query)."""
    with wp.ScopedDevice("cpu"):
        mesh = wp.Mesh(points=wp.array(ref_vertices.astype(np.float32), dtype=wp.vec3),
                       indices=wp.array(np.asarray(ref_faces, dtype=np.int32).ravel(), dtype=int))
        pts = wp.array(points.astype(np.float32), dtype=wp.vec3)
        out = wp.zeros(len(points), dtype=float)
        wp.launch(kernels.closest_distance, dim=len(points), inputs=[mesh.id, pts, 1.0e4], outputs=[out])
        return 10.0 * out.numpy().astype(np.float64)


def measure(cfg: Config, character: Character, setup: Setup, run: dict, poses: np.ndarray, ref: dict,
            ref_setup: Setup, fixed_frames: bool = False, polished: bool = True) -> dict:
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
    _, _, status, reasons = assess(results, poses, character, setup.vertices, setup.edges, setup.skin, setup.drape,
                                   setup.proxies, cfg.quality, polished)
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


def device_name(device: str) -> str:
    if device.startswith("cuda"):
        return wp.get_device(device).name
    return f"CPU ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"
