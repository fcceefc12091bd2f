"""Body-contact capacity side by side (issue 12): frame time, memory per world and the peak contact count of the
settle with Newton's default capacity (a slot per particle-proxy pair) against `contact.max_per_particle` values,
in one process on one device, the worlds busy with benchmark poses.

    python scripts/contact_capacity_bench.py --device cuda --worlds 256 --edge-cm 0      # the full shirt, GPU
    python scripts/contact_capacity_bench.py --worlds 4 --frames 3                       # a CPU smoke run
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from pipeline.bench.probe import load_probe, probe_parser  # noqa: E402


def main() -> None:
    ap = probe_parser(__doc__, edge_cm=2.6, poses="12,10,10")
    ap.add_argument("--worlds", type=int, default=256)
    ap.add_argument("--frames", type=int, default=20, help="frames timed per capacity, after 2 of warm-up")
    ap.add_argument("--capacities", default="0,2", help="contact.max_per_particle values (0: Newton's default)")
    args = ap.parse_args()
    import warp as wp

    from sim.character import Character
    from sim.settle import BatchSettler

    from pipeline.bench.common import make_setup
    from pipeline.bench.scaling import time_frames

    cfg, g, poses, _labels = load_probe(args)
    ch = Character()
    setup = make_setup(cfg, ch, "full", g, poses, args.device)
    cuda = args.device.startswith("cuda")
    q = poses[np.arange(args.worlds) % len(poses)]
    rows = []
    for mpp in (float(c) for c in args.capacities.split(",")):
        contact = dataclasses.replace(cfg.contact, max_per_particle=mpp)
        mem0 = wp.get_mempool_used_mem_current(args.device) if cuda else 0
        tb = time.perf_counter()
        s = BatchSettler(setup.vertices, setup.faces, ch, args.worlds, cfg.material, contact,
                         dataclasses.replace(cfg.settle, max_frames=10**6, tolerance_cm=1e-9), args.device,
                         setup.proxies)
        build_s = time.perf_counter() - tb
        mem = (wp.get_mempool_used_mem_current(args.device) - mem0) / args.worlds / 2**20 if cuda else float("nan")
        ms = time_frames(s, setup.drape, q, args.frames)
        peak = s.check_contact_capacity()
        rows.append((mpp, s.pipeline.soft_contact_max / args.worlds, mem, ms, peak / s.model.particle_count, build_s))
        print(f"  max_per_particle {mpp:g}: {ms:.1f} ms/frame", flush=True)
        del s
    base = rows[0][3]
    print(f"\n{args.worlds} worlds, {len(g.vertices)} vertices, {len(setup.proxies)} capsules, device {args.device}")
    print("| max_per_particle | slots per world | MiB per world | ms per frame | vs first | peak contacts / particle |")
    print("| --- | --- | --- | --- | --- | --- |")
    for mpp, slots, mem, ms, peak, _b in rows:
        print(f"| {mpp:g} {'(Newton default)' if mpp == 0 else ''} | {slots:.0f} | {mem:.1f} | {ms:.1f} | "
              f"{ms / base:.2f} | {peak:.3f} |")


if __name__ == "__main__":
    main()
