"""Is the force residual's floor float32 round-off? (issue 39: the full shirt never gets under equilibrium_tol.)

For each simulation origin (settle.origin: "world", the character's origin, and "garment", the garment's
bounding-box centre) it settles the same poses from the same rest drape and reports, per pose:
- the residual percentiles of the settled state (net force / weight);
- the meter's estimate of the float32 floor (sim.equilibrium: the vertex's stiffness times its position's rounding);
- the residual again after every coordinate was moved by up to +-1 ulp (of the frame the solver works in): if
  that barely changes it, the settle is not at the floor; if it doubles it, the floor is what is left;
- frames, whether balanced (under equilibrium_tol), and how far apart the two origins' results are (mm).

    python scripts/probes/residual_floor_probe.py --edge-cm 2.6 --poses 1,1,0    # the preview (minutes)
    python scripts/probes/residual_floor_probe.py --edge-cm 0 --poses 1,0,0      # the full shirt (CPU: ~30 min)
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.bench.probe import load_probe, probe_parser


def _residual_at(settler, q_sim: np.ndarray, n: int, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """(residual, floor) per vertex of the first n worlds with positions q_sim (solver frame, (n*V, 3))."""
    import warp as wp

    settler.state_in.particle_q.assign(q_sim.astype(np.float32))
    settler._set_flags(np.ones(settler.num_worlds, bool))
    settler._collide()
    settler.meter.evaluate(settler.state_in.particle_q, settler.state_in.body_q, settler.world_active, tol)
    wp.synchronize_device(settler.device)
    v = settler.scene.particles_per_world
    # copies: on the CPU .numpy() is a view of the buffer the next evaluation overwrites
    return (settler.meter.residual.numpy()[: n * v].reshape(n, v).copy(),
            settler.meter.floor.numpy()[: n * v].reshape(n, v).copy())


def main() -> None:
    from pipeline.dataset.run import rest_drape
    from sim.character import Character
    from sim.settle import BatchSettler

    ap = probe_parser(__doc__, edge_cm=2.6, poses="1,1,0")
    ap.add_argument("--origins", default="world,garment")
    args = ap.parse_args()
    cfg, g, poses, labels = load_probe(args)
    ch = Character()
    rest, status = rest_drape(cfg, g, ch, args.device)
    print(f"rest drape: {status['frames']} frames, residual p90 {status['force_residual']:.3f}", flush=True)
    n = len(poses)
    tol = cfg.settle.equilibrium_tol
    pct = cfg.settle.equilibrium_percentile
    rng = np.random.default_rng(0)
    out = {}
    print("\n| origin | pose | frames | balanced | residual p50 / p90 / p99 | floor estimate p90 | "
          "residual p90 after +-1 ulp |\n| --- | --- | --- | --- | --- | --- | --- |")
    for origin in args.origins.split(","):
        s = dataclasses.replace(cfg.settle, origin=origin)
        settler = BatchSettler(g.vertices, g.faces, ch, n, cfg.material, cfg.contact, s, args.device)
        res = settler.run(rest, poses)
        q_sim = res.positions.reshape(-1, 3) - settler.origin
        r, floor = _residual_at(settler, q_sim, n, tol)
        q32 = q_sim.astype(np.float32)
        ulp = np.spacing(np.abs(q32)).astype(np.float64)
        r1, _ = _residual_at(settler, q32.astype(np.float64) + rng.uniform(-1.0, 1.0, q32.shape) * ulp, n, tol)
        out[origin] = res.positions
        for i in range(n):
            p = np.percentile(r[i], [50, pct, 99])
            print(f"| {origin} | {labels[i]} | {res.frames[i]} | {bool(p[1] <= tol)} | {p[0]:.3f} / {p[1]:.3f} / "
                  f"{p[2]:.3f} | {np.percentile(floor[i], pct):.3f} | {np.percentile(r1[i], pct):.3f} |",
                  flush=True)
    names = list(out)
    if len(names) == 2:
        d = 10.0 * np.linalg.norm(out[names[0]] - out[names[1]], axis=-1).mean(axis=-1)
        print(f"\n{names[0]} vs {names[1]}: mean per-vertex distance per pose (mm): "
              + ", ".join(f"{x:.2f}" for x in d))


if __name__ == "__main__":
    main()
