"""Are the several equilibria separate states or one flat valley? (issue 12, the 1 mm agreement)

Settles the benchmark poses at two substep counts (A, B: balanced, some mm apart), then settles again, body at the
pose, from their midpoint M = (A + B) / 2. If the midpoint result stays near M, the whole segment between A and B
is (close to) balanced: a valley of equilibria along which the residual test cannot choose, and the settle's path
picks a point. If it falls to A or to B, they are separate basins. Run with friction 0.3 (the default) and 0, since
static friction alone can hold a continuum of states.

    python scripts/probes/midpoint_probe.py --substeps 10,20 --frictions 0.3,0 --edge-cm 2.6 --poses 2,1,1   # CPU preview
"""

from __future__ import annotations

import time

import numpy as np

from pipeline.bench.equilibrium import mean_mm, settle_variant
from pipeline.bench.probe import load_probe, probe_parser


def main() -> None:
    ap = probe_parser(__doc__)
    ap.add_argument("--substeps", default="10,20", help="the two substep counts A and B")
    ap.add_argument("--frictions", default="0.3,0", help="comma list of contact frictions")
    args = ap.parse_args()
    cfg, g, poses, labels = load_probe(args)
    lo, hi = (int(n) for n in args.substeps.split(","))
    print("| friction | A-B mm | M from A | result from M | result from A | result from B | residual A / B / M |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for mu in (float(f) for f in args.frictions.split(",")):
        t0 = time.perf_counter()
        over = {"friction": mu}
        a = settle_variant(cfg, g, poses, args.device, {"substeps": lo}, over)
        b = settle_variant(cfg, g, poses, args.device, {"substeps": hi}, over)
        mid = 0.5 * (a["positions"] + b["positions"])
        m = settle_variant(cfg, g, poses, args.device, {"substeps": hi}, over, starts=mid)
        r = lambda d: np.round(d, 1).tolist()
        res = [np.round(x["force_residual"], 3).tolist() for x in (a, b, m)]
        print(f"| {mu} | {r(mean_mm(a['positions'], b['positions']))} | {r(mean_mm(mid, a['positions']))} | "
              f"{r(mean_mm(m['positions'], mid))} | {r(mean_mm(m['positions'], a['positions']))} | "
              f"{r(mean_mm(m['positions'], b['positions']))} | {res} |", flush=True)
        print(f"  ({time.perf_counter() - t0:.0f} s; frames A {a['frames'].tolist()}, B {b['frames'].tolist()}, "
              f"M {m['frames'].tolist()})", flush=True)


if __name__ == "__main__":
    main()
