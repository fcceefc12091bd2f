"""Issue 39: Newton's colour loop, the fused sweep (settle.fused_sweep) and the fused sweep with lean bending
(settle.lean_bending: the angle's derivative for the one vertex), and its launch shapes (settle.sweep_block_dim,
settle.sweep_max_registers), side by side in one process: one settler, the sweep swapped between timings.

    python3 scripts/probes/fused_sweep_probe.py [--device cuda] [--worlds 256] [--frames 10] [--rounds 2]
        [--variants newton,fused,lean,lean:b128,lean:r80,lean:r64]

A variant is `newton` (Newton's colour loop), `fused` (Newton's bending term) or `lean`, with `:bN` for N threads a
block (else the default's), `:rN` for a cap of N registers a thread, `:mN` for launch bounds of N blocks an SM and
`:s` for spills to shared memory (scripts/probes/kernel_registers.py: what each compiles to).
Each timing is a stream from the rest drape (every world busy): `--after` frames into the benchmark poses (the
cloth on the posed body), then `--frames` frames timed with the CUDA graph. The variants take turns (A B C A B C
..., `--rounds` times); it prints ms a frame for each and the ratio to the first. They give the same bits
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
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # scripts/probes: kernel_registers' variant names
from kernel_registers import parse_variant  # noqa: E402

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
    ap.add_argument("--variants", default="newton,fused,lean:b256,lean,lean:b256:m3:s,lean:m6:s")
    ap.add_argument("--best", default="", help="write the fastest fused variant's settings here (key=value ...)")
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
    options = wp.get_module_options(fused.kernel.module)
    variants = {name: parse_variant(name) for name in args.variants.split(",")}
    kernels = {}  # name -> kernel
    for name, (lean, launch) in variants.items():
        if lean is not None:
            kernels[name] = make_fused_kernel(nv, slots, lean, launch)
            wp.set_module_options(options, module=kernels[name].module)

    def use(name: str) -> None:
        lean, launch = variants[name]
        settler.solver.fused_sweep = None if lean is None else fused
        if lean is not None:
            fused.kernel, fused.block_dim = kernels[name], launch.block_dim
        settler._graph = None

    q = poses[np.arange(args.worlds) % len(poses)]

    ends: dict[str, np.ndarray] = {}  # the positions where a variant's last timing stopped

    def window_ms(name: str) -> float:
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
        ends[name] = settler.state_in.particle_q.numpy()
        return 1000.0 * (marks[args.after + args.frames] - marks[args.after]) / args.frames

    times: dict[str, list[float]] = {k: [] for k in variants}
    for name in variants:  # compile and capture each once
        use(name)
        run_frames(settler, setup.drape, q, 2)
    for _ in range(args.rounds):
        for name in variants:
            use(name)
            times[name].append(window_ms(name))
            print(f"{name}: {times[name][-1]:.2f} ms a frame ({args.worlds} worlds, frames {args.after}-"
                  f"{args.after + args.frames})", flush=True)
    first = next(iter(times))
    base = float(np.median(times[first]))
    print(f"| variant | ms a frame (median of {args.rounds}) | vs {first} |\n| --- | --- | --- |")
    for name, v in times.items():
        print(f"| {name} | {np.median(v):.2f} | {base / np.median(v):.3f}x |")
    # the fused variants sum in one order on any device: the same launches end on the same bits
    fused_names = [n for n in variants if variants[n][0] is not None]
    for name in fused_names[1:]:
        apart = float(np.abs(ends[name] - ends[fused_names[0]]).max())
        print(f"{name} against {fused_names[0]} where the last timing stopped: max {apart * 10:.4f} mm apart")
    if args.best and fused_names:
        best = min(fused_names, key=lambda n: np.median(times[n]))
        lean, launch = variants[best]
        with open(args.best, "w") as fh:
            fh.write(f"settle.fused_sweep=true settle.lean_bending={str(lean).lower()} "
                     f"settle.sweep_block_dim={launch.block_dim} settle.sweep_max_registers={launch.max_registers} "
                     f"settle.sweep_min_blocks={launch.min_blocks} "
                     f"settle.sweep_shared_spill={str(launch.shared_spill).lower()}\n")
        print(f"fastest fused variant: {best} (settings in {args.best})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
