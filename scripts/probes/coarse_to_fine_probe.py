"""Coarse-to-fine settling (issue 12, item 4): settle a coarse remesh of the garment on each pose, embed the fine
mesh in it (sim.embedding), and finish at full resolution with the body already at the pose. Against the direct
settle of the fine mesh: frames at full resolution, the cost in vertex-frames, and how far the two results are apart
(mean mm per vertex; the direct settle's own path noise is the scale: docs/benchmarks/equilibria_cpu.md).

    python scripts/probes/coarse_to_fine_probe.py --edge-cm 0 --coarse-edge-cm 2.6 --poses 2,1,1     # the full shirt, CPU
    python scripts/probes/coarse_to_fine_probe.py --edge-cm 2.6 --coarse-edge-cm 5 --poses 2,1,1     # quick
    python scripts/probes/coarse_to_fine_probe.py --edge-cm 0 --poses 3,2,2 --fine 20x3,5x2,10x1 --no-direct

--fine: the fine stage's substeps x iterations (settle.fine_substeps / fine_iterations), each from the same coarse
results; the first is the one compared with the direct settle and the others are compared with it.
--finish SxI settles the first fine stage's results again at SxI (a long-step stage finished at shorter steps).
"""

from __future__ import annotations

import numpy as np

from pipeline.bench.equilibrium import mean_mm, settle_variant
from pipeline.bench.probe import load_probe, probe_parser
from pipeline.dataset.inputs import load_authored_garment
from sim.embedding import SurfaceEmbedding


HEADER = ("| run | vertices | frames (per pose) | converged | residual p90 | lowest point cm | wall s |\n"
          "| --- | --- | --- | --- | --- | --- | --- |")


def row(name: str, r: dict, verts: int) -> str:
    return (f"| {name} | {verts} | {r['frames'].tolist()} | {int(r['converged'].sum())}/{len(r['frames'])} | "
            f"{np.round(r['force_residual'], 3).tolist()} | {np.round(r['positions'][:, :, 1].min(axis=1), 2).tolist()}"
            f" | {r['wall_s']:.0f} |")


def steps(text: str, cfg) -> tuple[int, int]:
    """'SxI' as (substeps, iterations); a 0 is the config's own."""
    sub, it = map(int, text.split("x"))
    return sub or cfg.settle.substeps, it or cfg.settle.iterations


def fine_stage(cfg, fine_g, poses, device: str, sub: int, it: int, starts: np.ndarray) -> tuple[dict, int]:
    """A dataset run's fine stage (SettleSettings.fine_stage) from starts at sub x it, and its iteration-frames."""
    r = settle_variant(cfg, fine_g, poses, device, {"fine_substeps": sub, "fine_iterations": it}, starts=starts)
    return r, int(r["frames"].sum()) * sub * it


def main() -> None:
    ap = probe_parser(__doc__, edge_cm=0.0)
    ap.add_argument("--coarse-edge-cm", type=float, default=2.6)
    ap.add_argument("--fine", default="0x0", help="fine stages, substeps x iterations (0x0: the settle's own)")
    ap.add_argument("--no-direct", action="store_true", help="skip the direct settle of the fine mesh")
    ap.add_argument("--coarse", default="0x0", help="the coarse stage's substeps x iterations (0x0: the settle's own)")
    ap.add_argument("--save", help="write the first fine stage's results (positions, frames) to this .npz")
    ap.add_argument("--against", help="a --save file of another run on the same poses: how far this one ends from it")
    ap.add_argument("--finish", help="substeps x iterations: settle the first fine stage's results again at these "
                    "(a long-step fine stage finished at shorter steps)")
    args = ap.parse_args()
    cfg, fine_g, poses, _ = load_probe(args)
    other = np.load(args.against) if args.against else None
    coarse_g = load_authored_garment(cfg, args.coarse_edge_cm)
    vf, vc = len(fine_g.vertices), len(coarse_g.vertices)
    print(f"coarse mesh {vc} vertices ({args.coarse_edge_cm:g} cm)", flush=True)
    print(HEADER)
    csub, cit = steps(args.coarse, cfg)
    coarse = settle_variant(cfg, coarse_g, poses, args.device, {"substeps": csub, "iterations": cit})
    coarse_cost = vc * int(coarse["frames"].sum()) * csub * cit  # vertex-iterations
    print(row("coarse", coarse, vc), flush=True)
    emb = SurfaceEmbedding.fit(fine_g.vertices, coarse_g.vertices, coarse_g.faces)
    starts = emb.apply(coarse["positions"]).astype(np.float32)
    fines = {}
    for v in args.fine.split(","):
        sub, it = steps(v, cfg)
        fines[(sub, it)] = f, _ = fine_stage(cfg, fine_g, poses, args.device, sub, it, starts)
        print(row(f"fine {sub} x {it}, from the coarse result", f, vf), flush=True)
    print("\n| fine stage | iteration-frames | substep-frames | mm from the first fine stage (per pose) | mean |")
    print("| --- | --- | --- | --- | --- |")
    (sub0, it0), (first, fine_cost) = next(iter(fines.items()))
    for (sub, it), (f, cost) in fines.items():
        d = mean_mm(f["positions"], first["positions"])
        print(f"| {sub} x {it} | {cost} | {int(f['frames'].sum()) * sub} | "
              f"{np.round(d, 1).tolist()} | {d.mean():.2f} |")
    if args.finish:
        sub, it = steps(args.finish, cfg)
        fin, fin_cost = fine_stage(cfg, fine_g, poses, args.device, sub, it, first["positions"])
        print(f"\n{HEADER}\n{row(f'first fine stage finished at {sub} x {it}', fin, vf)}", flush=True)
        d = mean_mm(fin["positions"], first["positions"])
        print(f"the finish: {fin_cost} iteration-frames, moved the garment "
              f"{np.round(d, 1).tolist()} mm (mean {d.mean():.2f})")
        if other is not None:
            d = mean_mm(fin["positions"], other["positions"])
            print(f"finished vs {args.against}: mean mm per pose {np.round(d, 1).tolist()}, mean {d.mean():.1f}")
    print(f"\nembedding offsets: median {np.median(np.abs(emb.offsets)) * 10:.2f} mm, max "
          f"{np.abs(emb.offsets).max() * 10:.2f} mm")
    pairs = [("embedded start vs its fine result", starts, first["positions"])]
    if not args.no_direct:
        direct = settle_variant(cfg, fine_g, poses, args.device, {})
        print(row("fine, direct", direct, vf), flush=True)
        cost_c2f = vc * coarse["frames"].sum() + vf * first["frames"].sum()
        cost_direct = vf * direct["frames"].sum()
        print(f"vertex-frames ({sub0} x {it0}): coarse-to-fine {cost_c2f:.3g}, direct {cost_direct:.3g} "
              f"({cost_direct / cost_c2f:.2f}x)")
        pairs += [("coarse-to-fine vs direct", first["positions"], direct["positions"]),
                  ("embedded start vs direct", starts, direct["positions"])]
    if other is not None:
        pairs.append((f"coarse-to-fine vs {args.against}", first["positions"], other["positions"]))
        print(f"iteration-frames at full resolution, this run / {args.against}: "
              f"{fine_cost} / {int(other['fine_iteration_frames'])}; coarse vertex-iterations {coarse_cost:.3g} / "
              f"{float(other['coarse_vertex_iterations']):.3g}")
    for name, a, b in pairs:
        d = mean_mm(a, b)
        print(f"{name}: mean mm per pose {np.round(d, 1).tolist()}, mean {d.mean():.1f}")
    if args.save:
        np.savez(args.save, positions=first["positions"], frames=first["frames"], coarse_frames=coarse["frames"],
                 fine_iteration_frames=fine_cost, coarse_vertex_iterations=coarse_cost)


if __name__ == "__main__":
    main()
