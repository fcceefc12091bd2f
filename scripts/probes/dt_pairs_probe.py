"""Where the time step moves the settled shape (issue 39, item 6): the same poses settled under several named
settings, then every pair compared (mean per-vertex distance, mm), beside each run's repeat noise (the same poses
again in other world slots). Splits the substep count's effect into the solver's work per frame (iterations)
and the path's speed (transition_s), which the fixed-path dt_agreement_probe.py does not.

    python3 scripts/probes/dt_pairs_probe.py OUT [--garment PATH] [--poses 8] [--set KEY=VALUE ...]
        NAME:EDIT[;EDIT...] NAME:EDIT ...

e.g. `s20:settle.substeps=20 s5_i12:settle.substeps=5;settle.iterations=12`. Each run settles into OUT/NAME
(kept: a second call reuses it). The penetration gate is relaxed (3 cm) so that the 5 cm test shirt's
penetration failures, a property of its long edges, do not thin the poses compared. Numbers:
docs/benchmarks/dt_agreement_cpu.md.
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "scripts"))
sys.path.insert(0, os.path.join(ROOT, "scripts", "probes"))


def main(argv: list[str] | None = None) -> int:
    from compare_caches import compare
    from dt_agreement_probe import settle

    from pipeline.caches.hdf5 import CacheReader
    from pipeline.training.train import repeat_scatter_mm

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("runs", nargs="+", help="NAME:EDIT[;EDIT...]")
    ap.add_argument("--garment", default=os.path.join(ROOT, "tests", "data", "shirt_5cm.obj"))
    ap.add_argument("--poses", type=int, default=8)
    ap.add_argument("--set", action="append", default=[])
    a = ap.parse_args(argv)
    runs = dict(r.split(":", 1) for r in a.runs)
    base = ["run.device='cpu'", "run.mode='production'", f"garment.path='{a.garment}'", f"poses.count={a.poses}",
            f"poses.repeat_count={a.poses}", "stability.retries=0", "run.workers=2", f"run.batch_size={a.poses}",
            "quality.max_penetration_cm=3.0", *a.set]
    caches = {}
    print("| run | settings | ok | frames per pose | repeat noise (mm) |\n| --- | --- | --- | --- | --- |")
    for name, edits in runs.items():
        caches[name] = settle(os.path.join(a.out, name), base + [e for e in edits.split(";") if e])
        with CacheReader(caches[name]) as c:
            rep, st = repeat_scatter_mm(c), c.status("random")
            noise = rep["mean_mm"] if rep and rep.get("pairs") else float("nan")
            print(f"| {name} | `{edits}` | {int(st['ok'].sum())}/{len(st['ok'])} | {st['frames'].mean():.0f} "
                  f"| {noise:.2f} |", flush=True)
    print("\n| pair | mean apart (mm) | poses ok in both |\n| --- | --- | --- |")
    for x, y in itertools.combinations(runs, 2):
        r = next(r for r in compare(caches[x], caches[y]) if r["set"] == "random")
        print(f"| {x} vs {y} | {r['mean_mm']:.2f} | {r['poses']} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
