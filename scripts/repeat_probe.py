"""The path noise of one garment on this device: the benchmark poses settled twice, the second time in reverse
order (each pose in another world slot), and the mean per-vertex distance between a pose's two results, in mm.
The dataset's `repeat` set measures the same at production scale; this is the quick look (docs/benchmarks/
equilibria_cpu.md).

    python scripts/repeat_probe.py --edge-cm 0 --poses 1,1,0   # the full shirt, 2 poses, CPU
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pipeline.bench.common import benchmark_poses
from pipeline.bench.equilibrium import mean_mm, settle_variant
from pipeline.config import load_config
from pipeline.dataset.run import load_authored_garment
from sim.character import Character


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/tshirt.toml")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--edge-cm", type=float, default=0.0, help="remesh edge (0: the full garment)")
    ap.add_argument("--poses", default="1,1,0", help="random, keyframe, limit poses of the benchmark set")
    args = ap.parse_args()
    cfg = load_config(args.config, [])
    g = load_authored_garment(cfg, args.edge_cm)
    poses, labels = benchmark_poses(cfg, Character(), *map(int, args.poses.split(",")))
    print(f"{len(poses)} poses ({', '.join(labels)}), {len(g.vertices)} vertices, device {args.device}", flush=True)
    t0 = time.perf_counter()
    a = settle_variant(cfg, g, poses, args.device, {})
    b = settle_variant(cfg, g, poses[::-1].copy(), args.device, {})
    d = mean_mm(a["positions"], b["positions"][::-1])
    print(f"settled twice in {time.perf_counter() - t0:.0f} s; frames {a['frames'].tolist()} / "
          f"{b['frames'][::-1].tolist()}; residual p90 {np.round(a['force_residual'], 3).tolist()} / "
          f"{np.round(b['force_residual'][::-1], 3).tolist()}")
    print(f"path noise, mean mm per pose: {np.round(d, 2).tolist()} (mean {d.mean():.2f}; a model's floor about "
          f"{d.mean() / np.sqrt(2):.2f} mm)")


if __name__ == "__main__":
    main()
