"""Does the time step move the settled shape more than the path noise does (issue 39, item 6)? The same poses
settled at a small and a large substep count, per settle path (the default transition; the quasi-static
`settle.stages` continuation; the warm start from the skinned rest drape pushed out of the body, no transition;
`carry`, the transition with the skin carrying the cloth, settle.skin_carry),
against the same poses settled again in other world slots (the `repeat` set).

    python3 scripts/probes/dt_agreement_probe.py OUT [--garment PATH] [--poses 4] [--substeps 5,20]
        [--paths transition,stages4,skinned,carry] [--set KEY=VALUE ...]

Prints one row per path: mean per-vertex distance (mm) between the substep counts, the repeat noise at each, how
far apart the two runs' rest drapes are (0 since the drape has its own time step, drape.substeps) and frames per
pose. Numbers: docs/benchmarks/dt_agreement_cpu.md.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "scripts"))


def settle(out: str, edits: list[str]) -> str:
    from pipeline.config import load_config
    from pipeline.dataset.run import run_dataset

    if not os.path.isfile(os.path.join(out, "dataset.h5")):
        run_dataset(load_config(None, [f"output.dir='{out}'", "output.usd=false", *edits]), None,
                    show_progress=False, out=open(os.devnull, "w"))
    return os.path.join(out, "dataset.h5")


def main(argv: list[str] | None = None) -> int:
    from compare_caches import compare

    from pipeline.caches.hdf5 import CacheReader
    from pipeline.training.train import repeat_scatter_mm

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--garment", default=os.path.join(ROOT, "tests", "data", "shirt_5cm.obj"))
    ap.add_argument("--poses", type=int, default=4)
    ap.add_argument("--substeps", default="5,20")
    ap.add_argument("--paths", default="transition,stages4,skinned")
    ap.add_argument("--set", action="append", default=[])
    a = ap.parse_args(argv)
    base = ["run.device='cpu'", "run.mode='production'", f"garment.path='{a.garment}'", f"poses.count={a.poses}",
            f"poses.repeat_count={a.poses}", "stability.retries=0", "run.workers=2", f"run.batch_size={a.poses}",
            *a.set]
    lo, hi = (int(s) for s in a.substeps.split(","))
    print("| path | substeps | mean apart (mm) | repeat noise at each (mm) | rest drapes apart (mm) | frames per pose "
          "| ok |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    paths = {"transition": [], "skinned": ["settle.start='skinned'"], "carry": ["settle.skin_carry=true"]}
    for name in a.paths.split(","):
        edits = paths[name] if name in paths else [f"settle.stages={int(name.removeprefix('stages'))}"]
        caches = {n: settle(os.path.join(a.out, f"{name}_sub{n}"), base + [f"settle.substeps={n}", *edits])
                  for n in (lo, hi)}
        apart = [r for r in compare(caches[lo], caches[hi]) if r["set"] == "random"][0]
        noise, frames, ok, drapes = [], [], [], []
        for n in (lo, hi):
            with CacheReader(caches[n]) as c:
                drapes.append(c.static().rest_vertices)
                rep = repeat_scatter_mm(c)
                noise.append(rep["mean_mm"] if rep and rep.get("pairs") else float("nan"))
                st = c.status("random")
                frames.append(float(st["frames"].mean()))
                ok.append(f"{int(st['ok'].sum())}/{len(st['ok'])}")
        drapes_mm = 10.0 * np.linalg.norm(drapes[0] - drapes[1], axis=1).mean()
        print(f"| {name} | {lo} vs {hi} | {apart['mean_mm']:.2f} ({apart['poses']} poses) | {noise[0]:.2f}, "
              f"{noise[1]:.2f} | {drapes_mm:.2f} | {frames[0]:.0f}, {frames[1]:.0f} | {', '.join(ok)} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
