"""Does the settled shape depend on dt once the unbiased guess also drives the path? (settle.unbiased_from)

Settles the bench's benchmark poses at several substep counts with `unbiased_from = "still"` (the guess only for
the polish) and `"start"` (from a pose's first step), and prints per mode: frames, residual, the lowest point of the
garment per substep count, and the mean per-vertex distance between every two substep counts. Numbers in
docs/benchmarks/unbiased_path.md.

    python scripts/probes/unbiased_path_probe.py --substeps 5,10,20 --edge-cm 2.6 --poses 2,1,1   # CPU preview
    python scripts/probes/unbiased_path_probe.py --edge-cm 0 --poses 1,1,1                         # the full shirt
"""

from __future__ import annotations

import itertools
import time

import numpy as np

from pipeline.bench.equilibrium import mean_mm, settle_variant
from pipeline.bench.probe import load_probe, probe_parser


def main() -> None:
    ap = probe_parser(__doc__)
    ap.add_argument("--substeps", default="5,20", help="comma list of substep counts")
    ap.add_argument("--modes", default="still,start", help="settle.unbiased_from values to compare")
    ap.add_argument("--max-frames", type=int, default=300)
    args = ap.parse_args()
    cfg, g, poses, labels = load_probe(args, max_frames=args.max_frames)
    subs = [int(n) for n in args.substeps.split(",")]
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
