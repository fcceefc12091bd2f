"""Averages of learners on a PCA export (scripts/export_pca.py), on a CPU box: does a blend of the default kernel
ridge and MLPs beat each alone? (issue 15; docs/benchmarks/fidelity.md.)

    python3 scripts/probes/blend_learners.py EXPORT_DIR [K] [morph]

Fits kernel ridge as `train` does (body_matrix features, joint relevance by CV), the old default MLP (local 6D),
and two MLPs on the body_matrix features scaled by kernel ridge's joint weights; then prints every pair's average
and the average of all members. With `morph` the members are kernel ridge and the neural morph (`clothgen train`'s
network, K targets) at two seeds: does an ensemble beat the default learner? RMS vertex error in mm, floor
included, as compare_learners.py measures it."""

from __future__ import annotations

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))  # the repository
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # scripts/: its tools
from compare_learners import (JointRelevanceKernelRidge, NeuralMorph, mlp, rms_error_mm,  # noqa: E402
                               standardized_features)
from pipeline.training.learners import FEATURE_WIDTH  # noqa: E402

SETS = ("test", "eval", "keyframes")


def main(folder: str, k: int, members: str = "mlp") -> None:
    d = np.load(os.path.join(folder, "pca_data.npz"))
    joints = [str(j) for j in d["joints"]]
    rms = lambda s, pred: rms_error_mm(d, s, pred, k)  # noqa: E731

    y = d["train_coeffs"][:, :k]
    scale = float(np.sqrt(np.mean(y[:, 0] ** 2))) or 1.0
    body, local = (standardized_features(d, joints, kind, SETS) for kind in ("body_matrix", "local_6d"))
    preds: dict[str, dict] = {}

    def run(name: str, tag: str, model, data: tuple[np.ndarray, dict], weights: np.ndarray | float = 1.0) -> None:
        t0 = time.perf_counter()
        model.fit(data[0] * weights, y / scale)
        preds[tag] = {s: model.predict(data[1][s] * weights) * scale for s in SETS}
        name = f"{tag}: {name}"
        print(f"{name:60s} " + " ".join(f"{rms(s, preds[tag][s]):8.2f}" for s in SETS)
              + f" {time.perf_counter() - t0:8.1f}", flush=True)

    print(f"{len(y)} training poses, K = {k}; RMS vertex error mm, floor included")
    print(f"{'learner':60s} " + " ".join(f"{s:>8s}" for s in SETS) + "    fit s")
    kr = JointRelevanceKernelRidge(FEATURE_WIDTH["body_matrix"])
    run("kernel ridge, body_matrix + relevance", "KR", kr, body)
    if members == "morph":  # the neural morph on the features scaled by kernel ridge's joint weights, as train does
        v = len(d["mean"]) // 3
        for seed in (0, 1):
            run(f"neural morph, seed {seed}", f"NM{seed}", NeuralMorph(scale, 3 * v, targets=k, seed=seed), body,
                kr.per_feature)
    else:
        run("MLP 256x256 tanh, local 6D (old default)", "MLP", mlp(), local)
        run("MLP 256x256 tanh, body_matrix x KR weights", "MLP-body", mlp(), body, kr.per_feature)
        run("MLP 512x512x512 relu a1e-2, body x KR weights", "deep-relu",
            mlp(hidden_layer_sizes=(512, 512, 512), activation="relu", alpha=1e-2), body, kr.per_feature)
    names = list(preds)
    blends = [(f"average: {a} + {b}", (a, b)) for i, a in enumerate(names) for b in names[i + 1:]]
    for label, group in blends + [(f"average of all {len(names)}", tuple(names))]:
        print(f"{label:60s} " + " ".join(f"{rms(s, np.mean([preds[m][s] for m in group], 0)):8.2f}"
                                          for s in SETS))
    print(f"{'PCA floor':60s} " + " ".join(f"{rms(s, d[f'{s}_coeffs'][:, :k]):8.2f}" for s in SETS))


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 64, sys.argv[3] if len(sys.argv) > 3 else "mlp")
