"""Where the frames of a settle go (issue 12, item 4): per frame of each pose, the force residual at the
equilibrium percentile (net force / weight) and the distance of the garment from where it finally settles. On the
full shirt the residual stalls above `equilibrium_tol` (the measure's float32 floor), so every pose polishes for
`polish_max_frames`: this shows how much those frames still move the garment.

    python scripts/probes/polish_trace_probe.py --edge-cm 0 --poses 1,1,0       # the full shirt, CPU (minutes a pose)
"""

from __future__ import annotations

import numpy as np

from pipeline.bench.probe import load_probe, probe_parser


def main() -> None:
    from sim.character import Character
    from sim.settle import BatchSettler

    from pipeline.dataset.run import rest_drape

    ap = probe_parser(__doc__, edge_cm=0.0, poses="1,1,0")
    ap.add_argument("--every", type=int, default=5, help="print every N-th frame")
    ap.add_argument("--hold-damping-rate", type=float, help="settle.hold_damping_rate (default: the config's)")
    args = ap.parse_args()
    over = {} if args.hold_damping_rate is None else {"hold_damping_rate": args.hold_damping_rate}
    cfg, g, poses, labels = load_probe(args, **over)
    ch = Character()
    rest, _ = rest_drape(cfg, g, ch, args.device)
    settler = BatchSettler(g.vertices, g.faces, ch, len(poses), cfg.material, cfg.contact, cfg.settle, args.device)
    s = cfg.settle
    trace_q, trace_r, trace_d, finished = [], [], [], {}

    def on_frame(frame: int, _done: int) -> None:
        q, d, r = settler._gather(np.arange(len(poses)))
        trace_q.append(q.astype(np.float32))
        trace_r.append(np.percentile(r, s.equilibrium_percentile, axis=1))
        trace_d.append(np.percentile(d, s.percentile, axis=1))

    res = settler.run_stream(rest, poses, on_done=lambda r: finished.setdefault(r.index, r.frames),
                             on_frame=on_frame)
    q = np.stack(trace_q)  # (frames, n, V, 3)
    r = np.stack(trace_r)  # (frames, n)
    disp = np.stack(trace_d)  # (frames, n) cm this frame, at the stillness percentile
    print(f"settle: transition {s.transition_s} s ({int(np.ceil(s.transition_s * s.fps))} frames), polish cap "
          f"{s.polish_max_frames}, equilibrium_tol {s.equilibrium_tol}")
    for i, p in enumerate(res):
        n = finished[i]
        final = q[n - 1, i]
        dist = 10.0 * np.linalg.norm(q[:n, i] - final, axis=-1).mean(axis=-1)
        print(f"\npose {i} ({labels[i]}): {n} frames, converged {p.converged}, final residual {p.force_residual:.3f}")
        print(f"| frame | residual p90 | mean mm from the final shape | moved this frame, p{s.percentile:g} (mm; "
              f"still under {10 * s.tolerance_cm:g}) |\n| --- | --- | --- | --- |")
        for f in list(range(args.every - 1, n, args.every)) + ([n - 1] if (n % args.every) else []):
            print(f"| {f + 1} | {r[f, i]:.3f} | {dist[f]:.2f} | {10 * disp[f, i]:.3f} |")


if __name__ == "__main__":
    main()
