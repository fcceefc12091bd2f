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
from scripts.compare_caches import cache_file  # noqa: E402


def _phase_rows(f: h5py.File, seeds: int) -> dict[str, np.ndarray]:
    done = f["sets/random/status/done"][...].astype(bool)
    rows = np.arange(len(done))
    return {"seed": rows[(rows < seeds) & done], "predicted": rows[(rows >= seeds) & done]}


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
                apart = "-"
                if g is not None:
                    gok = g["sets/random/status/ok"][...].astype(bool) & g["sets/random/status/done"][...].astype(bool)
                    both = rows[ok[rows] & gok[rows]]
                    if len(both):
                        d = [np.linalg.norm(f["sets/random/vertices"][i] - g["sets/random/vertices"][i], axis=1).mean()
                             for i in both]
                        apart = f"{10 * np.mean(d):.2f} ({len(both)} poses)"
                res = st["force_residual"][rows][ok[rows]]
                lines.append(f"| {phase} | {len(rows)} | {ok[rows].sum()} | {first.sum()} | "
                             f"{st['frames'][rows].mean():.1f} | {work.mean():.3g} | "
                             f"{np.median(res) if len(res) else float('nan'):.3f} | {apart} |")
        finally:
            if g is not None:
                g.close()
        if "sets/repeat" in f:
            r = f["sets/repeat"]
            idx = r["random_index"][...] if "random_index" in r else None
            rok = r["status/ok"][...].astype(bool) & r["status/done"][...].astype(bool)
            if idx is not None:
                pairs = [k for k in np.flatnonzero(rok) if ok[idx[k]]]
                if pairs:
                    noise = np.mean([np.linalg.norm(r["vertices"][k] - f["sets/random/vertices"][idx[k]], axis=1).mean()
                                     for k in pairs])
                    lines.append(f"\nrepeat noise: {10 * noise:.2f} mm mean per vertex over {len(pairs)} pairs "
                                 f"(random rows {idx.min()}-{idx.max()})")
    return lines


def main() -> None:
    if len(sys.argv) not in (3, 4):
        sys.exit(__doc__)
    print("\n".join(phase_table(sys.argv[1], int(sys.argv[2]), sys.argv[3] if len(sys.argv) == 4 else None)))


if __name__ == "__main__":
    main()
