"""Is the hold bound by the velocity damping (issue 39, item 4)? After the transition the residual and the motion
fall by about the same factor a frame (polish_trace_probe.py, full shirt: the p99 vertex's motion 0.92x a frame,
the mean distance from the final shape 0.88x), near e^(-c/2 dt) for the damping rate c = settle.damping_rate =
12.06/s, the rate at which a damped oscillation loses amplitude whatever its frequency. A higher rate damps those
modes sooner; too high a rate slows the overdamped ones (decay ~ omega^2 / c). The equilibrium does not depend on
the damping, so only the hold's rate changes (settle.hold_damping_rate: once the body is at the pose). The
reference runs one rate throughout (hold_damping_rate = damping_rate, the settle before session 65); each row
differs from it only from the hand-over on. Per row: frames, balance, and the distance from the reference next to
the path noise (the same poses in other world slots).

    python3 scripts/probes/hold_damping_probe.py --edge-cm 0 --poses 4,0,0 [--rates 24,48,96] [--tolerance-cm 0.1]
        [--device cuda]
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.bench.equilibrium import mean_mm
from pipeline.bench.probe import apart_cells, balanced_count, load_probe, probe_parser


def main() -> None:
    from pipeline.dataset.run import rest_drape
    from sim.character import Character
    from sim.settle import BatchSettler

    ap = probe_parser(__doc__, edge_cm=0.0, poses="4,0,0")
    ap.add_argument("--rates", default="24,48,96", help="the hold's damping rates (1/s), a comma list")
    ap.add_argument("--no-repeat", action="store_true", help="skip the path-noise settle")
    ap.add_argument("--tolerance-cm", type=float, help="settle.tolerance_cm for every run (default: the config's)")
    args = ap.parse_args()
    cfg, g, poses, _ = load_probe(args, **({} if args.tolerance_cm is None else {"tolerance_cm": args.tolerance_cm}))
    ch = Character()
    rest, _ = rest_drape(cfg, g, ch, args.device)
    s = dataclasses.replace(cfg.settle, hold_damping_rate=cfg.settle.damping_rate)  # one rate: the reference
    after = int(np.ceil(s.transition_s * s.fps))
    n = len(poses)

    def settle(order: np.ndarray, rate: float | None):
        settings = s if rate is None else dataclasses.replace(s, hold_damping_rate=rate)
        settler = BatchSettler(g.vertices, g.faces, ch, n, cfg.material, cfg.contact, settings, args.device)
        res = settler.run_stream(rest, poses[order])
        back = np.argsort(order)
        return [res[i] for i in back], np.stack([r.positions for r in res])[back]

    ident = np.arange(n)
    ref, ref_q = settle(ident, None)
    noise = "-"
    if not args.no_repeat:
        noise = f"{mean_mm(ref_q, settle(ident[::-1], None)[1]).mean():.2f}"
    frames = np.array([r.frames for r in ref], dtype=float)
    print(f"{n} poses, {len(g.vertices)} vertices, hold from frame {after}; path noise {noise} mm")
    print("| hold damping (1/s) | frames / pose | hold frames vs reference | balanced | residual p90 "
          "(median) | from the reference (mm, mean / max) | lowest vs reference (mm) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    def spread(f: np.ndarray) -> str:
        """A pose's frames each (a few poses), or the 10th and 90th percentiles."""
        return ", ".join(f"{x:g}" for x in f) if len(f) <= 8 else f"p10 {np.percentile(f, 10):g}, p90 " \
            f"{np.percentile(f, 90):g}"

    print(f"| {s.damping_rate:g} (one rate, the reference) | {frames.mean():.1f} ({spread(frames)}) | 1.00x | "
          f"{balanced_count(ref, s.equilibrium_tol)}/{n} | {np.median([r.force_residual for r in ref]):.3f} | 0 | 0 |",
          flush=True)
    for rate in map(float, args.rates.split(",")):
        res, q = settle(ident, rate)
        f = np.array([r.frames for r in res], dtype=float)
        print(f"| {rate:g} | {f.mean():.1f} ({spread(f)}) | "
              f"{(f.mean() - after) / (frames.mean() - after):.2f}x | {balanced_count(res, s.equilibrium_tol)}/{n} | "
              f"{np.median([r.force_residual for r in res]):.3f} | {apart_cells(q, ref_q)} |", flush=True)


if __name__ == "__main__":
    main()
