"""What the quality checks of a settled pose cost on the host (sim.pose_settler.assess), per pose, on the full shirt.

    python3 scripts/probes/postprocess_cost.py [POSES]

A GPU stream hands its finished poses to one helper thread, which must keep up with the settle: at the issue-39
goal of 42 poses/s that is 24 ms a pose. The settled shapes here are the rest shirt skinned into random poses (the
checks' cost does not depend on the shape). Prints ms per pose for the two checks that dominated, each next to the
plain computation it replaced (same numbers: the last column), and for the whole of `assess`, by chunk size."""

from __future__ import annotations

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
from poses.sampler import sample_poses  # noqa: E402
from sim.character import Character  # noqa: E402
from sim.garment import load_garment  # noqa: E402
from sim.pose_settler import assess  # noqa: E402
from sim.proxies import capsule_sdf, point_segment_distance  # noqa: E402
from sim.quality import unique_edges  # noqa: E402
from sim.settings import QualityThresholds  # noqa: E402
from sim.settle import PoseResult  # noqa: E402
from sim.skinning import blend_transforms, compute_skin_weights, lbs, worst_condition  # noqa: E402


def per_pose_ms(fn, n: int) -> float:
    t = time.perf_counter()
    fn()
    return 1e3 * (time.perf_counter() - t) / n


def main(n: int) -> None:
    ch, g = Character(), load_garment()
    skin = compute_skin_weights(g.vertices, g.faces, ch)
    rot = sample_poses(n, 0, ch.joint_names, ch.bind_rotations)[0].rotations
    mats = ch.skinning_matrices(rot)
    pos = lbs(g.vertices, skin, mats)
    pa, pb, r = ch.posed_proxies(rot)
    blend = blend_transforms(skin, mats)[..., :3]
    print(f"{n} poses of the full shirt ({len(g.vertices)} vertices, {len(r)} capsules), one thread")
    print("| check | before (ms / pose) | now (ms / pose) | speed-up | largest difference |")
    print("| --- | --- | --- | --- | --- |")
    old_sdf = [point_segment_distance(x[:, None], pa[i][None], pb[i][None]) - r for i, x in enumerate(pos)]
    new_sdf = [capsule_sdf(x, pa[i], pb[i], r) for i, x in enumerate(pos)]
    t_old = per_pose_ms(lambda: [point_segment_distance(x[:, None], pa[i][None], pb[i][None]) - r
                                 for i, x in enumerate(pos)], n)
    t_new = per_pose_ms(lambda: [capsule_sdf(x, pa[i], pb[i], r) for i, x in enumerate(pos)], n)
    diff = max(np.abs(a - b).max() for a, b in zip(old_sdf, new_sdf))
    print(f"| capsule distances (penetration) | {t_old:.1f} | {t_new:.1f} | {t_old / t_new:.1f}x | {diff:.1e} cm |")
    want, got = np.linalg.cond(blend).max(axis=1), worst_condition(blend)
    t_old = per_pose_ms(lambda: np.linalg.cond(blend).max(axis=1), n)
    t_new = per_pose_ms(lambda: worst_condition(blend), n)
    rel = float(np.abs(got / want - 1).max())
    print(f"| condition of the skin blend (inverse LBS) | {t_old:.1f} | {t_new:.1f} | {t_old / t_new:.1f}x | "
          f"{rel:.1e} relative |")
    edges = unique_edges(g.faces)
    proxies = np.arange(len(r))
    print("\n| chunk | assess (ms / pose) | poses/s on one thread |\n| --- | --- | --- |")
    for chunk in (1, 16, 64):
        if chunk > n:
            continue
        results = [PoseResult(i, pos[i], True, 70, 0.01, 0.02, False, 1400, 1.0, "", 0.05, 0.1, 0.2)
                   for i in range(chunk)]
        reps = max(1, n // chunk)
        ms = per_pose_ms(lambda: [assess(results, rot[:chunk], ch, g.vertices, edges, skin, g.vertices, proxies,
                                         QualityThresholds()) for _ in range(reps)], reps * chunk)
        print(f"| {chunk} | {ms:.1f} | {1e3 / ms:.0f} |")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 64)
