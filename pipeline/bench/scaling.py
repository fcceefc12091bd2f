"""Scaling: frame time against the number of worlds (CUDA graph on and off), memory per world, the bytes a VBD
iteration touches, where a frame's GPU time goes by kernel, and continuous against fixed batching."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import warp as wp

from sim.character import Character
from sim.garment import remesh_isotropic
from sim.settle import BatchSettler

from pipeline.bench.common import benchmark_poses, device_name, make_setup
from pipeline.config import Config
from pipeline.dataset.inputs import load_authored_garment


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
                               setup.proxies, setup.skin)
        build_s = time.perf_counter() - tb
        mem = (wp.get_mempool_used_mem_current(device) - mem0) if cuda else 0
        q = poses[np.arange(w) % len(poses)]
        row = {"worlds": w, "build_s": build_s, "memory_per_world_mb": mem / w / 2**20 if cuda else None}
        for graph in ((True, False) if cuda and w in (1, 64, 256) else (cuda,)):
            settler.configure(dataclasses.replace(settler.settings, use_cuda_graph=graph))
            ms = time_frames(settler, setup.drape, q, frames)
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
            out["profile"] = kernel_profile(settler, setup.drape, q, frames=2)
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
                               setup.proxies, setup.skin)
        q = poses[np.arange(n) % len(poses)]
        settler.run_stream(setup.drape, q[:w])  # warm up (compile, capture)
        t0 = time.perf_counter()
        fixed_frames = 0
        for i0 in range(0, n, w):
            res = settler.run_stream(setup.drape, q[i0:i0 + w])
            fixed_frames += max(r.frames for r in res)
        fixed = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = settler.run_stream(setup.drape, q)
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


def kernel_profile(settler: BatchSettler, rest: np.ndarray, poses: np.ndarray, frames: int = 2,
                   after: int | None = None) -> dict:
    """Where a frame's GPU time goes: kernel times summed by name (CUDA events per launch, graph off), against the
    frame's wall time, so launch gaps and host work show as the difference.

    The frames are taken `after` frames into the poses (default: 15 past the transition), with the cloth on the
    posed body: the contact kernels' cost grows with the contacts, and the first frames from the rest drape hold
    few (the 2026-12-13 profile was of those)."""
    settings = settler.settings
    settler.configure(dataclasses.replace(settings, use_cuda_graph=False))
    if after is None:
        after = int(np.ceil(settings.transition_s * settings.fps)) + 15
    marks: dict = {}

    def window(frame: int, _done: int) -> None:
        if frame == after:
            wp.synchronize_device(settler.device)
            wp.timing_begin(cuda_filter=wp.TIMING_KERNEL | wp.TIMING_KERNEL_BUILTIN | wp.TIMING_MEMCPY
                            | wp.TIMING_MEMSET)
            marks["t0"] = time.perf_counter()
        elif frame == after + frames:
            wp.synchronize_device(settler.device)
            marks["wall"] = time.perf_counter() - marks.pop("t0")
            marks["results"] = wp.timing_end()
            marks["contacts"] = int(settler.contacts.soft_contact_count.numpy()[0])
            raise _Stop

    try:
        settler.run_stream(rest, poses, on_frame=window)
    except _Stop:
        pass
    finally:
        if "t0" in marks:  # stopped inside the window: close the timing session
            wp.timing_end()
        settler.configure(settings)
    results = marks["results"]
    by_name: dict[str, list[float]] = {}
    for r in results:
        by_name.setdefault(r.name, []).append(r.elapsed)
    gpu_ms = sum(sum(v) for v in by_name.values()) / frames
    kernels = sorted(({"kernel": k, "ms_per_frame": sum(v) / frames, "launches_per_frame": len(v) / frames}
                      for k, v in by_name.items()), key=lambda d: -d["ms_per_frame"])
    for k in kernels:
        k["share"] = k["ms_per_frame"] / max(gpu_ms, 1e-9)
    return {"worlds": settler.num_worlds, "frames": frames, "after_frames": after,
            "wall_ms_per_frame": 1000.0 * marks["wall"] / frames, "gpu_ms_per_frame": gpu_ms,
            "launches_per_frame": len(results) / frames,
            "body_contacts_per_particle": marks["contacts"] / settler.model.particle_count, "kernels": kernels[:20]}


class _Stop(Exception):
    pass


def _stop_after(frames: int):
    def cb(frame: int, _done: int) -> None:
        if frame >= frames:
            raise _Stop

    return cb
