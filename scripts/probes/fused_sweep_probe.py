"""Issue 39: Newton's colour loop, the fused sweep (settle.fused_sweep) and the fused sweep with lean bending
(settle.lean_bending: the angle's derivative for the one vertex), side by side in one process: one settler, one
compile, the sweep swapped between timings.

    python3 scripts/probes/fused_sweep_probe.py [--device cuda] [--worlds 256] [--frames 10] [--rounds 2]

Each timing is a stream from the rest drape (every world busy): `--after` frames into the benchmark poses (the
cloth on the posed body), then `--frames` frames timed with the CUDA graph. The variants take turns (A B C A B C
..., `--rounds` times); it prints ms a frame for each and the ratio to Newton's loop. They give the same bits
(tests/test_fused_sweep.py). A probe: the defaults are not changed."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
from pipeline.bench.common import benchmark_poses, make_setup  # noqa: E402
from pipeline.bench.scaling import run_frames  # noqa: E402
from pipeline.config import load_config  # noqa: E402
from pipeline.dataset.inputs import load_authored_garment  # noqa: E402
from sim.character import Character  # noqa: E402
from sim.fused_sweep import make_fused_kernel  # noqa: E402
from sim.settle import BatchSettler  # noqa: E402


class _Stop(Exception):
    pass


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--worlds", type=int, default=256)
    ap.add_argument("--after", type=int, default=45, help="frames into the poses before the timings")
    ap.add_argument("--frames", type=int, default=10, help="frames a timing")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    cfg = load_config(None)
    ch = Character()
    poses, _ = benchmark_poses(cfg, ch, 12, 10, 10)
    setup = make_setup(cfg, ch, "full", load_authored_garment(cfg), poses, args.device)
    settings = dataclasses.replace(cfg.settle, max_frames=10**6, tolerance_cm=1e-9, fused_sweep=True)
    settler = BatchSettler(setup.vertices, setup.faces, ch, args.worlds, cfg.material, cfg.contact, settings,
                           args.device, setup.proxies, setup.skin)
    fused = settler.solver.fused_sweep
    if fused is None:
        print("the fused sweep does not apply to this settle: nothing to compare")
        return 1
    slots, nv = settler.collider.slots, settler.scene.particles_per_world
    newton_kernel = fused.kernel
    lean_kernel = make_fused_kernel(nv, slots, lean_bending=True)
    wp.set_module_options(wp.get_module_options(newton_kernel.module), module=lean_kernel.module)
    # name -> (the solver's fused sweep, its kernel): Newton's colour loop has none
    variants = {"Newton's colour loop": (None, None), "fused sweep": (fused, newton_kernel),
                "fused + lean bending": (fused, lean_kernel)}

    def use(name: str) -> None:
        sweep, kernel = variants[name]
        settler.solver.fused_sweep = sweep
        if sweep is not None:
            sweep.kernel = kernel
        settler._graph = None

    q = poses[np.arange(args.worlds) % len(poses)]

    def window_ms() -> float:
        """ms a frame over frames after .. after + frames of one stream from the rest drape."""
        marks = {}

        def cb(frame: int, _done: int) -> None:
            if frame in (args.after, args.after + args.frames):
                wp.synchronize_device(settler.device)
                marks[frame] = time.perf_counter()
            if frame >= args.after + args.frames:
                raise _Stop

        try:
            settler.run_stream(setup.drape, q, on_frame=cb)
        except _Stop:
            pass
        return 1000.0 * (marks[args.after + args.frames] - marks[args.after]) / args.frames

    times: dict[str, list[float]] = {k: [] for k in variants}
    for name in variants:  # compile and capture each once
        use(name)
        run_frames(settler, setup.drape, q, 2)
    for _ in range(args.rounds):
        for name in variants:
            use(name)
            times[name].append(window_ms())
            print(f"{name}: {times[name][-1]:.2f} ms a frame ({args.worlds} worlds, frames {args.after}-"
                  f"{args.after + args.frames})", flush=True)
    base = float(np.median(times["Newton's colour loop"]))
    print(f"| variant | ms a frame (median of {args.rounds}) | vs Newton's colour loop |\n| --- | --- | --- |")
    for name, v in times.items():
        print(f"| {name} | {np.median(v):.2f} | {base / np.median(v):.3f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
