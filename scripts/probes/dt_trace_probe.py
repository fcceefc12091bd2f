"""When does the time step part two settles of the same poses (issue 39, item 6)? The benchmark poses settled from
one rest drape at two substep counts, frame by frame on the same clock (a frame is 1/fps s at any substep count):
the mean per-vertex distance between the two runs after every frame, through the transition and the hold.

    python3 scripts/probes/dt_trace_probe.py --edge-cm 0 --poses 8,0,0 --device cuda [--substeps 5,20] [--every 5]
        [--settle KEY=VALUE ...]
"""

from __future__ import annotations

import ast
import dataclasses

import numpy as np

from pipeline.bench.probe import load_probe, probe_parser


def main() -> None:
    from pipeline.dataset.run import rest_drape
    from sim.character import Character
    from sim.settle import BatchSettler
    from sim.skinning import compute_skin_weights

    ap = probe_parser(__doc__, edge_cm=0.0, poses="8,0,0")
    ap.add_argument("--substeps", default="5,20")
    ap.add_argument("--every", type=int, default=5, help="print every N-th frame")
    ap.add_argument("--settle", action="append", default=[], help="a [settle] edit of both runs, KEY=VALUE")
    args = ap.parse_args()
    edits = {k: ast.literal_eval(v) for k, v in (e.split("=", 1) for e in args.settle)}
    cfg, g, poses, _ = load_probe(args, **edits)
    ch = Character()
    rest, _ = rest_drape(cfg, g, ch, args.device)
    traces, frames = {}, {}
    skin = compute_skin_weights(rest, g.faces, ch)  # as a dataset skins it: on the rest drape
    for n in map(int, args.substeps.split(",")):
        s = dataclasses.replace(cfg.settle, substeps=n)
        settler = BatchSettler(g.vertices, g.faces, ch, len(poses), cfg.material, cfg.contact, s, args.device,
                               skin=skin)
        trace: list[np.ndarray] = []

        def record(_frame: int, _done: int, settler: BatchSettler = settler, trace: list = trace) -> None:
            trace.append(settler._gather(np.arange(len(poses)))[0].astype(np.float32))

        settler.run_stream(rest, poses, on_frame=record)
        traces[n], frames[n] = np.stack(trace), len(trace)
    lo, hi = traces
    move = int(np.ceil(cfg.settle.transition_s * cfg.settle.fps))
    print(f"transition {cfg.settle.transition_s} s ({move} frames); {len(poses)} poses, {lo} vs {hi} substeps")
    print(f"| frame | mean apart (mm) | p90 over poses (mm) | {hi}-substep run from its end (mm) |")
    print("| --- | --- | --- | --- |")
    end = traces[hi][-1]
    for f in range(args.every - 1, max(frames.values()), args.every):
        a = traces[lo][min(f, frames[lo] - 1)]
        b = traces[hi][min(f, frames[hi] - 1)]
        apart = 10.0 * np.linalg.norm(a - b, axis=-1).mean(axis=-1)
        to_end = 10.0 * np.linalg.norm(b - end, axis=-1).mean()
        print(f"| {f + 1} | {apart.mean():.2f} | {np.percentile(apart, 90):.2f} | {to_end:.2f} |", flush=True)


if __name__ == "__main__":
    main()
