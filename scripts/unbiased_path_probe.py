"""Does the settled shape depend on dt once the unbiased guess also drives the path? (settle.unbiased_from)

Settles the bench's benchmark poses at several substep counts with `unbiased_from = "still"` (the guess only for
the polish) and `"start"` (from a pose's first step), and prints per mode: frames, residual, the lowest point of the
garment per substep count, and the mean per-vertex distance between every two substep counts. Numbers in
docs/benchmarks/unbiased_path.md.

    python scripts/unbiased_path_probe.py --substeps 5,10,20 --edge-cm 2.6 --poses 2,1,1   # CPU preview
    python scripts/unbiased_path_probe.py --edge-cm 0 --poses 1,1,1                         # the full shirt
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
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
    ap.add_argument("--substeps", default="5,20", help="comma list of substep counts")
    ap.add_argument("--modes", default="still,start", help="settle.unbiased_from values to compare")
    ap.add_argument("--edge-cm", type=float, default=2.6, help="remesh edge (0: the full garment)")
    ap.add_argument("--poses", default="2,1,1", help="random, keyframe, limit poses of the benchmark set")
    ap.add_argument("--max-frames", type=int, default=300)
    args = ap.parse_args()
    cfg = load_config(args.config, [])
    cfg = dataclasses.replace(cfg, settle=dataclasses.replace(cfg.settle, max_frames=args.max_frames))
    g = load_authored_garment(cfg, args.edge_cm)
    poses, labels = benchmark_poses(cfg, Character(), *map(int, args.poses.split(",")))
    subs = [int(n) for n in args.substeps.split(",")]
    print(f"{len(poses)} poses ({', '.join(labels)}), {len(g.vertices)} vertices, device {args.device}")
    print("| unbiased_from | substeps | frames (per pose) | residual p90 | lowest point cm | wall s |")
    print("| --- | --- | --- | --- | --- | --- |")
    runs = {}
    for mode in args.modes.split(","):
        for n in subs:
            t0 = time.perf_counter()
            r = runs[mode, n] = settle_variant(cfg, g, poses, args.device, {"substeps": n, "unbiased_from": mode})
            print(f"| {mode} | {n} | {r['frames'].tolist()} | {np.round(r['force_residual'], 3).tolist()} | "
                  f"{np.round(r['positions'][:, :, 1].min(axis=1), 2).tolist()} | {time.perf_counter() - t0:.0f} |",
                  flush=True)
    print("\n| unbiased_from | substeps | mean mm apart (per pose) | mean |\n| --- | --- | --- | --- |")
    for mode in args.modes.split(","):
        for a, b in itertools.combinations(subs, 2):
            d = mean_mm(runs[mode, a]["positions"], runs[mode, b]["positions"])
            print(f"| {mode} | {a} vs {b} | {np.round(d, 1).tolist()} | {d.mean():.1f} |")


if __name__ == "__main__":
    main()
