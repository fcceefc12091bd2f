"""What the settle probes (scripts/probes/, scripts/contact_capacity_bench.py) share: their common arguments and
the benchmark poses on the garment."""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from pipeline.config import Config


def probe_parser(doc: str, edge_cm: float = 2.6, poses: str = "2,1,1") -> argparse.ArgumentParser:
    """A parser with --config, --device, --edge-cm and --poses; the script adds its own arguments."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--config", default="configs/tshirt.toml")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--edge-cm", type=float, default=edge_cm, help="remesh edge (0: the full garment)")
    ap.add_argument("--poses", default=poses, help="random, keyframe, limit poses of the benchmark set")
    return ap


def load_probe(args: argparse.Namespace, **settle_over) -> tuple[Config, object, np.ndarray, list[str]]:
    """(config with `settle_over` applied, garment, benchmark poses, their labels); prints what was loaded."""
    from sim.character import Character

    from pipeline.bench.common import benchmark_poses
    from pipeline.config import load_config
    from pipeline.dataset.inputs import load_authored_garment

    cfg = load_config(args.config, [])
    if settle_over:
        cfg = dataclasses.replace(cfg, settle=dataclasses.replace(cfg.settle, **settle_over))
    g = load_authored_garment(cfg, args.edge_cm)
    poses, labels = benchmark_poses(cfg, Character(), *map(int, args.poses.split(",")))
    print(f"{len(poses)} poses ({', '.join(labels)}), {len(g.vertices)} vertices, device {args.device}", flush=True)
    return cfg, g, poses, labels


def apart_cells(q: np.ndarray, ref_q: np.ndarray) -> str:
    """Two table cells for shapes `q` against `ref_q` (n, V, 3) cm: the mean per-vertex distance (mean / max over
    the poses, mm) and how far the lowest point moved (mm, mean over the poses)."""
    apart = 10.0 * np.linalg.norm(q - ref_q, axis=-1).mean(axis=-1)
    lowest = 10.0 * (q[..., 1].min(axis=1) - ref_q[..., 1].min(axis=1)).mean()
    return f"{apart.mean():.2f} / {apart.max():.2f} | {lowest:+.2f}"


def balanced_count(results: list, tol: float) -> int:
    """How many settle results (sim.settle.PoseResult) converged with their force residual under `tol`."""
    return sum(r.converged and r.force_residual < tol for r in results)
