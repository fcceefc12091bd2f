"""How far apart two dataset runs settle the same poses: per set, over the poses ok in both caches, the mean
per-vertex distance (mm), its p95 and max over poses, and how much higher the garment's lowest point sits (cm).
For runs of one config and seed with other settle settings (the GPU job's `c2f` stage: the defaults against
coarse-to-fine), where a full sweep against the equilibrium reference does not fit the device time.

    python3 scripts/compare_caches.py BASE OTHER [OTHER ...]

Each argument is a dataset folder (its dataset.h5, else dataset.h5.partial) or a cache file; a stopped run's
.partial compares on the poses it finished."""

from __future__ import annotations

import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from pipeline.caches.hdf5 import CacheReader  # noqa: E402
from pipeline.errors import UserError  # noqa: E402


def cache_file(path: str) -> str:
    """The cache of a dataset folder (finished, else the .partial), or `path` itself."""
    if os.path.isdir(path):
        for name in ("dataset.h5", "dataset.h5.partial"):
            if os.path.isfile(os.path.join(path, name)):
                return os.path.join(path, name)
        raise UserError(f"{path}: holds no dataset.h5 or dataset.h5.partial")
    return path


def compare(base: str, other: str) -> list[dict]:
    """One row per set the two caches share: the poses ok in both, and how far apart they settled."""
    rows = []
    with CacheReader(cache_file(base)) as a, CacheReader(cache_file(other)) as b:
        for name in sorted(set(a.set_names) & set(b.set_names)):
            qa, qb = a.rotations(name), b.rotations(name)
            if qa.shape != qb.shape or not np.allclose(qa, qb):
                raise UserError(f"{other}: set {name!r} holds other poses than {base} (another seed or pose count)")
            sa, sb = a.status(name), b.status(name)
            both = np.flatnonzero(sa["done"] & sa["ok"] & sb["done"] & sb["ok"])
            row = dict.fromkeys(("mean_mm", "p95_mm", "max_mm", "lowest_up_cm", "frames_base", "frames_other",
                                 "coarse_frames_other"), np.nan)
            row.update(set=name, poses=len(both))
            if len(both):
                row.update(frames_base=float(sa["frames"][both].mean()), frames_other=float(sb["frames"][both].mean()),
                           coarse_frames_other=float(sb["coarse_frames"][both].mean()))
                apart, lowest = [], []
                for i0 in range(0, len(both), 64):  # a slice at a time: a 5000-pose set is 400 MB
                    part = both[i0:i0 + 64]
                    va, vb = a.vertices(name, part), b.vertices(name, part)
                    apart.append(10.0 * np.linalg.norm(va - vb, axis=2).mean(axis=1))
                    lowest.append(vb[..., 1].min(axis=1) - va[..., 1].min(axis=1))
                apart, lowest = np.concatenate(apart), np.concatenate(lowest)
                row.update(mean_mm=float(apart.mean()), p95_mm=float(np.percentile(apart, 95)),
                           max_mm=float(apart.max()), lowest_up_cm=float(lowest.mean()))
            rows.append(row)
    return rows


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__)
        return 2
    base = argv[0]
    print(f"against {base}")
    print("| run | set | poses ok in both | mean mm | p95 mm | max mm | lowest point higher, cm | frames base / run "
          "(+ coarse) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    try:
        for other in argv[1:]:
            for r in compare(base, other):
                print(f"| {other} | {r['set']} | {r['poses']} | {r['mean_mm']:.2f} | {r['p95_mm']:.2f} | "
                      f"{r['max_mm']:.2f} | {r['lowest_up_cm']:+.2f} | {r['frames_base']:.1f} / "
                      f"{r['frames_other']:.1f} (+ {r['coarse_frames_other']:.1f}) |")
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
