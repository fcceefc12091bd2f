"""Frames ahead against the plain frame loop (`settle.frames_ahead`, issue 39): the same poses through one settler's
worlds, the two loops in turn (plain, ahead, plain, ahead, ...), so both share the compile, the card and its load.
Per run: wall time, frames, ms a frame, the GPU's ms a frame and its idle time between frames, frames a pose, ok and
balanced poses; then how far apart the two loops' results are (mean per vertex), next to two plain runs' distance
(the GPU's own run-to-run noise) when there is more than one round.

    python3 scripts/probes/frames_ahead_probe.py [--device cuda] [--worlds 256] [--poses 320] [--rounds 1] [--quick]
        [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)


def main(argv: list[str] | None = None) -> int:
    from pipeline.bench.common import benchmark_poses, make_setup
    from pipeline.bench.scaling import run_frames
    from pipeline.config import load_config
    from pipeline.dataset.inputs import load_authored_garment
    from sim.character import Character
    from sim.garment import remesh_isotropic
    from sim.settle import BatchSettler

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--worlds", type=int, default=256)
    ap.add_argument("--poses", type=int, default=320)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="the 5 cm remesh at fast settings (a CPU check)")
    ap.add_argument("--set", action="append", default=[])
    a = ap.parse_args(argv)
    cfg = load_config(None, a.set)
    ch = Character()
    poses, _ = benchmark_poses(cfg, ch, *((1, 1, 1) if a.quick else (12, 10, 10)))
    g = load_authored_garment(cfg)
    if a.quick:
        g = remesh_isotropic(g, 5.0)
        cfg = dataclasses.replace(cfg, drape=dataclasses.replace(cfg.drape, max_frames=40),
                                  settle=dataclasses.replace(cfg.settle, substeps=10, max_frames=80,
                                                             transition_s=0.2))
    setup = make_setup(cfg, ch, "full", g, poses, a.device)
    settler = BatchSettler(setup.vertices, setup.faces, ch, a.worlds, cfg.material, cfg.contact, cfg.settle,
                           a.device, setup.proxies, setup.skin)
    q = poses[np.arange(a.poses) % len(poses)]
    run_frames(settler, setup.drape, q[:a.worlds], 2)  # compile and capture
    settler.take_stats()
    print(f"{len(g.vertices)} vertices, {a.worlds} worlds, {a.poses} poses ({len(poses)} benchmark poses in turn), "
          f"device {a.device}")
    print("| run | loop | wall s | frames | ms a frame | GPU ms a frame | GPU idle between frames, ms | frames a pose "
          "| ok | balanced |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    ends = {}
    for r in range(a.rounds):
        for ahead in (False, True):
            settler.configure(dataclasses.replace(cfg.settle, frames_ahead="on" if ahead else "off"))
            t0 = time.perf_counter()
            res = settler.run_stream(setup.drape, q)
            wall = time.perf_counter() - t0
            st = settler.take_stats()
            ok = [x for x in res if x.converged]
            balanced = sum(x.force_residual < cfg.settle.equilibrium_tol for x in ok)
            print(f"| {r + 1} | {'ahead' if ahead else 'plain'} | {wall:.1f} | {st.frames} | "
                  f"{1e3 * st.wall_s / st.frames:.1f} | {1e3 * st.gpu_s / st.frames:.1f} | "
                  f"{1e3 * st.between_s / st.frames:.1f} | {np.mean([x.frames for x in res]):.1f} | "
                  f"{len(ok)}/{len(res)} | {balanced} |", flush=True)
            ends[r, ahead] = (np.stack([x.positions for x in res]), np.array([x.converged for x in res]))

    def apart(x, y) -> str:
        both = x[1] & y[1]
        d = np.linalg.norm(x[0][both] - y[0][both], axis=-1).mean(axis=1) * 10.0
        return f"{d.mean():.2f} mm mean (p95 {np.percentile(d, 95):.2f}) over {both.sum()} poses ok in both"

    print(f"plain against ahead (round 1): {apart(ends[0, False], ends[0, True])}")
    if a.rounds > 1:
        print(f"plain against plain (rounds 1, 2): {apart(ends[0, False], ends[1, False])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
