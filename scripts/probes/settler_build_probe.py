"""How long building a settler takes, by worlds (issue 39: a run's start-up, and every retry settler's): the batched
model, the CollisionPipeline (with and without its list of every particle-shape pair, which the capsule kernel does
not need: sim.newton_compat.pipeline_without_particle_pairs) and the rest, one build after the other in turn.

    python3 scripts/probes/settler_build_probe.py [--worlds 64,256,512] [--rounds 1] [--device cuda]
"""

from __future__ import annotations

import argparse
import contextlib
import time


def main() -> None:
    import warp as wp

    import sim.newton_compat as compat
    import sim.settle as settle_module
    from pipeline.config import load_config
    from pipeline.dataset.inputs import load_authored_garment
    from sim.character import Character
    from sim.settle import BatchSettler

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/tshirt.toml")
    ap.add_argument("--worlds", default="64,256,512")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    cfg = load_config(args.config, [f"run.device='{args.device}'"])
    g = load_authored_garment(cfg, 0.0)
    ch = Character()
    real_scene, real_pipeline = settle_module.build_batched_scene, compat.pipeline_without_particle_pairs
    print(f"{len(g.vertices)} vertices, device {args.device}; seconds per build (scene = the batched model)")
    print("| worlds | pair list | build (s) | scene (s) | pipeline pairs | vs with the list |")
    print("| --- | --- | --- | --- | --- | --- |")
    for w in map(int, args.worlds.split(",")):
        for r in range(args.rounds):
            times = {}
            for with_list in (True, False):
                spent = {}

                def timed_scene(*a, spent=spent, **kw):
                    t = time.perf_counter()
                    out = real_scene(*a, **kw)
                    spent["scene"] = time.perf_counter() - t
                    return out

                settle_module.build_batched_scene = timed_scene
                compat.pipeline_without_particle_pairs = contextlib.nullcontext if with_list else real_pipeline
                try:
                    t = time.perf_counter()
                    s = BatchSettler(g.vertices, g.faces, ch, w, cfg.material, cfg.contact, cfg.settle, args.device)
                    wp.synchronize_device(args.device)
                    times[with_list] = time.perf_counter() - t
                finally:
                    settle_module.build_batched_scene = real_scene
                    compat.pipeline_without_particle_pairs = real_pipeline
                pairs = s.pipeline.soft_contact_pair_count
                del s
                ratio = "" if with_list else f"{times[True] / times[False]:.2f}x"
                print(f"| {w} | {'yes' if with_list else 'no'} | {times[with_list]:.2f} | {spent['scene']:.2f} | "
                      f"{pairs} | {ratio} |", flush=True)


if __name__ == "__main__":
    main()
