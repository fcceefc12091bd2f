"""Is the settled garment a smooth function of the pose? (issues 12 and 15: what a learner can reach)

Settles each benchmark pose and copies of it with every joint turned by a small random rotation of a few degrees,
all in one batch, and compares the rest-space deltas (what `train` learns) of each copy with its pose's. A smooth
map changes the deltas in proportion to the angle; a map that jumps between fold patterns (several equilibria,
docs/benchmarks/equilibrium_cpu.md) changes them by about the same amount whatever the angle: label noise that
no learner can fit. The last row settles the same poses again in a smaller batch: same pose, same
settings; only the batch differs (which can change the graph colouring, so the Gauss-Seidel order, and the order
in which contact forces are summed). Printed beside it: how far LBS alone moves the garment for the same change.

    python scripts/probes/label_smoothness_probe.py --angles 0.5,2 --edge-cm 2.6 --poses 2,1,1   # CPU preview
"""

from __future__ import annotations

import time

import numpy as np

from pipeline.bench.equilibrium import mean_mm, settle_variant
from pipeline.bench.probe import load_probe, probe_parser
from poses import rotations as rot
from sim.character import Character
from sim.skinning import compute_skin_weights, inverse_lbs, lbs


def main() -> None:
    ap = probe_parser(__doc__)
    ap.add_argument("--angles", default="0.5,2", help="comma list of joint perturbations, degrees")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cfg, g, poses, labels = load_probe(args)
    ch = Character()
    angles = [float(a) for a in args.angles.split(",")]
    rng = np.random.default_rng(args.seed)
    n, j = poses.shape[:2]
    batch = [poses]
    for a in angles:  # a random axis per joint, every joint turned by `a` degrees (the root too)
        axis = rng.normal(size=(n, j, 3))
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        batch.append(rot.normalize(rot.multiply(poses, rot.from_rotvec(axis * np.radians(a)))))
    allp = np.concatenate(batch)
    print(f"angles {angles} deg")
    t0 = time.perf_counter()
    r = settle_variant(cfg, g, allp, args.device, {})
    skin = compute_skin_weights(r["rest"], g.faces, ch)  # as the dataset does: on the rest drape
    mats = ch.skinning_matrices(allp)
    rest_pos, _ = inverse_lbs(r["positions"], skin, mats)
    deltas = (rest_pos - r["rest"][None]).reshape(len(batch), n, -1, 3)
    skinned = lbs(r["rest"], skin, mats).reshape(len(batch), n, -1, 3)
    print(f"settled in {time.perf_counter() - t0:.0f} s; frames {r['frames'].tolist()}; "
          f"residual p90 {np.round(r['force_residual'], 3).tolist()}")
    print("| angle deg | deltas change, mm (per pose) | mean | LBS moves the garment, mm (per pose) |")
    print("| --- | --- | --- | --- |")
    for k, a in enumerate(angles, 1):
        d = mean_mm(deltas[k], deltas[0])
        m = mean_mm(skinned[k], skinned[0])
        print(f"| {a} | {np.round(d, 1).tolist()} | {d.mean():.1f} | {np.round(m, 1).tolist()} |")
    alone = settle_variant(cfg, g, poses, args.device, {})  # the same poses in a batch of their own
    rest_alone, _ = inverse_lbs(alone["positions"], skin, mats[:n])
    d = mean_mm(rest_alone - r["rest"][None], deltas[0])
    print(f"| 0 (the same poses, settled in a batch of {n}, not {len(allp)}) | {np.round(d, 1).tolist()} | "
          f"{d.mean():.1f} | 0 |")
    size = 10.0 * np.linalg.norm(deltas[0], axis=-1).mean(axis=-1)
    print(f"size of the deltas themselves, mean mm: {np.round(size, 1).tolist()}")


if __name__ == "__main__":
    main()
