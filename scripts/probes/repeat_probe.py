"""The path noise of one garment on this device: the benchmark poses settled twice, the second time in reverse
order (each pose in another world slot), and the mean per-vertex distance between a pose's two results, in mm.
The dataset's `repeat` set measures the same at production scale; this is the quick look (docs/benchmarks/
equilibria_cpu.md).

    python scripts/probes/repeat_probe.py --edge-cm 0 --poses 1,1,0   # the full shirt, 2 poses, CPU
"""

from __future__ import annotations

import time

import numpy as np

from pipeline.bench.equilibrium import mean_mm, settle_variant
from pipeline.bench.probe import load_probe, probe_parser


def main() -> None:
    args = probe_parser(__doc__, edge_cm=0.0, poses="1,1,0").parse_args()
    cfg, g, poses, labels = load_probe(args)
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
