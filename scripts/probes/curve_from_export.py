"""A learning curve from a PCA export (scripts/export_pca.py), on a CPU box: the error of the default learner
(kernel ridge, body_matrix features, joint relevance by CV) and of the old default (MLP 256x256 tanh, local 6D) for
growing training sets and several PCA sizes, on the export's held-out, eval and keyframe sets. The fallback for
issue 15's curve when the GPU machine that made the cache is gone; `clothgen train --learning-curve` on the cache
itself is the full measure (mean per-vertex error, its own PCA per size).

    python3 scripts/probes/curve_from_export.py EXPORT_DIR [SIZES] [KS]      # e.g. 250,500,1000,2000,0 64,128,256

Sizes are the first N training poses (0: all); K truncates the export's basis (the export's own K at most). The
error is the RMS vertex error in mm, floor included (compare_learners.py says why it is exact)."""

from __future__ import annotations

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))  # the repository
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # scripts/: its tools
from compare_learners import JointRelevanceKernelRidge, mlp, rms_error_mm, standardized_features  # noqa: E402
from pipeline.training.learners import FEATURE_WIDTH  # noqa: E402

LEARNERS = {"kernel ridge + relevance, body_matrix (default)": ("body_matrix", lambda w: JointRelevanceKernelRidge(w)),
            "MLP 256x256 tanh, local 6D (old default)": ("local_6d", lambda w: mlp())}


def main(folder: str, sizes: list[int], ks: list[int]) -> None:
    d = np.load(os.path.join(folder, "pca_data.npz"))
    joints = [str(j) for j in d["joints"]]
    v = len(d["mean"]) // 3
    k_max = d["train_coeffs"].shape[1]
    n_all = len(d["train_coeffs"])
    sets = [s for s in ("test", "eval", "keyframes") if f"{s}_coeffs" in d]
    print(f"{n_all} training poses, {v} vertices, export K = {k_max}; RMS vertex error mm, floor included")
    print("| learner | poses | K | " + " | ".join(sets) + " | floor " + " / ".join(sets) + " | fit s |")
    print("| --- | --- | --- | " + " | ".join("---" for _ in sets) + " | --- | --- |")
    for k in (min(k, k_max) for k in ks):
        floor_txt = " / ".join(f"{rms_error_mm(d, s, d[f'{s}_coeffs'][:, :k], k):.2f}" for s in sets)
        for n in (min(n or n_all, n_all) for n in sizes):
            for name, (kind, make) in LEARNERS.items():
                x, x_sets = standardized_features(d, joints, kind, sets, n)
                y = d["train_coeffs"][:n, :k]
                scale = float(np.sqrt(np.mean(y[:, 0] ** 2))) or 1.0
                t0 = time.perf_counter()
                model = make(FEATURE_WIDTH[kind]).fit(x, y / scale)
                fit_s = time.perf_counter() - t0
                row = [rms_error_mm(d, s, model.predict(x_sets[s]) * scale, k) for s in sets]
                print(f"| {name} | {n} | {k} | " + " | ".join(f"{r:.2f}" for r in row) + f" | {floor_txt} | "
                      f"{fit_s:.1f} |", flush=True)


if __name__ == "__main__":
    ints = lambda i, default: [int(t) for t in (sys.argv[i] if len(sys.argv) > i else default).split(",")]  # noqa: E731
    main(sys.argv[1], ints(2, "250,500,1000,2000,0"), ints(3, "64,128,256"))
