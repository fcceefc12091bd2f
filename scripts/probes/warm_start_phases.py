"""A predicted-start run (settle.start = "predicted") by phase: the seed poses (settled by the transition) and the
predicted ones, each with its poses, verdicts, first-try passes, frames, solver work and balance; the repeat set's
path noise; and, given the cache of the same poses settled another way, how far apart the two are per phase.

    python3 scripts/probes/warm_start_phases.py RUN SEEDS [BASE]

RUN and BASE are dataset folders (dataset.h5, else dataset.h5.partial) or cache files; SEEDS is the run's
settle.predict_from. A transition run as RUN prints the same rows split at SEEDS, so the two runs' tables compare."""

from __future__ import annotations

import os
import sys

import h5py
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
from pipeline.caches.hdf5 import CacheReader  # noqa: E402
from pipeline.training.train import repeat_scatter_mm  # noqa: E402
from scripts.compare_caches import cache_file  # noqa: E402


def _phase_rows(f: h5py.File, seeds: int) -> dict[str, np.ndarray]:
    done = f["sets/random/status/done"][...].astype(bool)
    rows = np.arange(len(done))
    return {"seed": rows[(rows < seeds) & done], "predicted": rows[(rows >= seeds) & done]}


def _apart_mm(f: h5py.File, g: h5py.File, rows: np.ndarray) -> str:
    """Mean per-vertex distance (mm) between two caches' settles of `rows` (increasing), ok in both."""
    ok = lambda h: h["sets/random/status/ok"][...].astype(bool) & h["sets/random/status/done"][...].astype(bool)  # noqa: E731
    both = rows[ok(f)[rows] & ok(g)[rows]]
    if len(both) == 0:
        return "-"
    d = np.linalg.norm(f["sets/random/vertices"][both] - g["sets/random/vertices"][both], axis=2)
    return f"{10 * d.mean():.2f} ({len(both)} poses)"


def phase_table(path: str, seeds: int, base: str | None = None) -> list[str]:
    header = ("| phase | poses | ok | ok at the first try | frames / pose | vertex-it. / pose (retries incl.) | "
              "residual p90 median | apart from the base (mm) |")
    lines = [header, "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    with h5py.File(cache_file(path), "r") as f:
        st = {k: f[f"sets/random/status/{k}"][...] for k in ("ok", "attempts", "frames", "vertex_iterations",
                                                               "retry_vertex_iterations", "force_residual")}
        ok = st["ok"].astype(bool)
        g = None if base is None else h5py.File(cache_file(base), "r")
        try:
            for phase, rows in _phase_rows(f, seeds).items():
                if len(rows) == 0:
                    continue
                first = ok[rows] & (st["attempts"][rows] == 1)
                work = st["vertex_iterations"][rows] + st["retry_vertex_iterations"][rows]
                res = st["force_residual"][rows][ok[rows]]
                lines.append(f"| {phase} | {len(rows)} | {ok[rows].sum()} | {first.sum()} | "
                             f"{st['frames'][rows].mean():.1f} | {work.mean():.3g} | "
                             f"{np.median(res) if len(res) else float('nan'):.3f} | "
                             f"{'-' if g is None else _apart_mm(f, g, rows)} |")
        finally:
            if g is not None:
                g.close()
    with CacheReader(cache_file(path)) as cache:
        scatter = repeat_scatter_mm(cache)
        if scatter and scatter.get("pairs"):
            idx = cache.per_pose("repeat", "random_index")
            lines.append(f"\nrepeat noise: {scatter['mean_mm']:.2f} mm mean per vertex over {scatter['pairs']} "
                         f"pairs (random rows {idx.min()}-{idx.max()})")
    return lines


def main() -> None:
    if len(sys.argv) not in (3, 4):
        sys.exit(__doc__)
    print("\n".join(phase_table(sys.argv[1], int(sys.argv[2]), sys.argv[3] if len(sys.argv) == 4 else None)))


if __name__ == "__main__":
    main()
