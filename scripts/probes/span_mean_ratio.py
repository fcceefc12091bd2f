"""The mean per vertex against the RMS of a learner's error inside the PCA basis, on an export (scripts/export_pca.py)
with its basis: export_curve.py's errors are RMS (exact without the basis), issue 41's goal is a mean.

    python3 scripts/probes/span_mean_ratio.py EXPORT_DIR [POSES]

Fits the neural morph (compare_learners.NeuralMorph, the export's full K) on the first POSES training poses (all by
default), reconstructs each held-out pose's coefficient error per vertex with the basis, and prints per set the
whole RMS, the in-basis mean and RMS and their ratio, and the floor's own mean and RMS (the export's floor_mm and
floor_mse). Numbers in docs/benchmarks/neural_morph.md (session 58)."""

from __future__ import annotations

import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(folder: str, poses: int | None = None) -> None:
    sys.path[:0] = [ROOT, os.path.join(ROOT, "scripts")]
    from compare_learners import NeuralMorph, rms_error_mm, standardized_features

    d = np.load(os.path.join(folder, "pca_data.npz"))
    basis = np.load(os.path.join(folder, "pca_basis.npy")).astype(np.float64)
    joints, v, k = [str(j) for j in d["joints"]], len(d["mean"]) // 3, d["train_coeffs"].shape[1]
    sets = [s for s in ("test", "eval") if f"{s}_coeffs" in d]
    scale = float(np.sqrt(np.mean(d["train_coeffs"][:, 0] ** 2)))
    x, xs = standardized_features(d, joints, "body_matrix", sets, poses)
    t0 = time.perf_counter()
    model = NeuralMorph(scale, 3 * v).fit(x, d["train_coeffs"][:poses] / scale)
    print(f"neural morph on {len(x)} poses, K = {k}: fit {time.perf_counter() - t0:.1f} s; mm")
    for s in sets:
        pred = model.predict(xs[s]) * scale
        per_vertex = 10.0 * np.linalg.norm(((pred - d[f"{s}_coeffs"]) @ basis).reshape(len(pred), v, 3), axis=2)
        span_rms = float(np.sqrt((per_vertex ** 2).mean()))
        print(f"{s}: whole RMS {rms_error_mm(d, s, pred, k):.2f}; in the basis mean {per_vertex.mean():.2f}, "
              f"RMS {span_rms:.2f}, ratio {per_vertex.mean() / span_rms:.3f}; floor mean {d[f'{s}_floor_mm'].mean():.2f}, "
              f"RMS {10.0 * np.sqrt(d[f'{s}_floor_mse'].mean() / v):.2f}")


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else None)
