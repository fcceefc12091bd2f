"""Does the hold need the transition's time step (issue 39, item 4)? The transition picks the pose's equilibrium
(dt_agreement_cpu.md: two time steps part within the transition, the hold takes part of it back), so the frames
after it may run at fewer substeps x iterations. The benchmark poses settle the default way (the reference), once
more in other world slots (the path noise), and from the reference's state at the hand-over frame (the body on
the pose, the cloth at rest) at each hold setting: frames, solver work, balance and the distance from the reference.

    python3 scripts/probes/hold_steps_probe.py --edge-cm 0 --poses 4,0,0 [--holds 20x3,10x2,5x2] [--after 30]
        [--device cuda]
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.bench.equilibrium import mean_mm
from pipeline.bench.probe import apart_cells, load_probe, probe_parser


def main() -> None:
    from pipeline.dataset.run import rest_drape
    from sim.character import Character
    from sim.settle import BatchSettler
    from sim.skinning import compute_skin_weights

    ap = probe_parser(__doc__, edge_cm=0.0, poses="4,0,0")
    ap.add_argument("--holds", default="20x3,10x2,5x2", help="the hold's substeps x iterations, a comma list")
    ap.add_argument("--after", type=int, default=0, help="the hand-over frame (0: the transition's last)")
    args = ap.parse_args()
    cfg, g, poses, _ = load_probe(args)
    ch = Character()
    rest, _ = rest_drape(cfg, g, ch, args.device)
    skin = compute_skin_weights(rest, g.faces, ch)
    s = cfg.settle
    after = args.after or int(np.ceil(s.transition_s * s.fps))
    n, v = len(poses), len(g.vertices)

    def settle(settings, starts, targets, start_rot=None, record_at=0):
        settler = BatchSettler(g.vertices, g.faces, ch, n, cfg.material, cfg.contact, settings, args.device,
                               skin=skin)
        seen = {}

        def record(frame: int, _done: int) -> None:
            if frame == record_at:
                seen["q"] = settler._gather(np.arange(n))[0]

        res = settler.run_stream(starts, targets, start_rotations=start_rot, on_frame=record if record_at else None)
        return res, seen.get("q")

    def balanced(res) -> int:
        return sum(r.force_residual < s.equilibrium_tol for r in res)

    ref, handover = settle(s, rest, poses, record_at=after)
    ref_q = np.stack([r.positions for r in ref])
    order = np.arange(n)[::-1]  # the same poses in other world slots: the path noise
    rep, _ = settle(s, rest, poses[order])
    rep_q = np.stack([r.positions for r in rep])[np.argsort(order)]
    noise = mean_mm(ref_q, rep_q)
    base_work = after * s.substeps * s.iterations * v
    ref_frames = np.array([r.frames for r in ref])
    print(f"{n} poses, {v} vertices, hand-over at frame {after}; the reference {s.substeps} x {s.iterations}: "
          f"{ref_frames.mean():.1f} frames a pose, repeat noise {noise.mean():.2f} mm (per pose "
          f"{', '.join(f'{x:.2f}' for x in noise)})")
    print(f"| hold | hold frames / pose | vertex-it. / pose | vs reference | converged | balanced (under "
          f"{s.equilibrium_tol:g}) | residual p90 (median) | from the reference (mm, mean / max) | lowest point vs "
          f"reference (mm) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    ref_work = float(np.mean([r.frames for r in ref])) * s.substeps * s.iterations * v
    print(f"| reference (no hand-over) | {ref_frames.mean() - after:.1f} | {ref_work:.3g} | 1.00x | "
          f"{sum(r.converged for r in ref)}/{n} | {balanced(ref)}/{n} | "
          f"{np.median([r.force_residual for r in ref]):.3f} | 0 | 0 |",
          flush=True)
    for spec in args.holds.split(","):
        sub, it = map(int, spec.split("x"))
        hs = dataclasses.replace(s, substeps=sub, iterations=it, start="skinned")
        res, _ = settle(hs, handover, poses, start_rot=poses)
        q = np.stack([r.positions for r in res])
        frames = np.array([r.frames for r in res], dtype=float)
        work = base_work + frames.mean() * sub * it * v
        print(f"| {sub} x {it} | {frames.mean():.1f} | {work:.3g} | {ref_work / work:.2f}x | "
              f"{sum(r.converged for r in res)}/{n} | {balanced(res)}/{n} | "
              f"{np.median([r.force_residual for r in res]):.3f} | {apart_cells(q, ref_q)} |", flush=True)


if __name__ == "__main__":
    main()
