"""The neural morph's L2 and width at a production-size set, on a PCA export (scripts/export_pca.py), this box:
issue 41 asks which regularisation the larger curves want.

    python3 scripts/probes/neural_morph_sweep.py EXPORT_DIR [POSES] [VARIANT,...]

Each variant trains compare_learners.NeuralMorph with K morph targets (the export's full span) on the first POSES
training poses (all by default), with its hidden layers and morph_alpha, and prints the RMS vertex error (mm) per
held-out set. Numbers in docs/benchmarks/neural_morph.md (sessions 58 and 60)."""

from __future__ import annotations

import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
VARIANTS = {  # name: (hidden layers, morph_alpha); "512x512 alpha 3" is `clothgen train`'s default (session 59)
    "256x256 alpha 1": ((256, 256), 1.0), "256x256 alpha 0.3": ((256, 256), 0.3),
    "256x256 alpha 3": ((256, 256), 3.0), "512x512 alpha 1": ((512, 512), 1.0),
    "512x512 alpha 1.5": ((512, 512), 1.5), "512x512 alpha 3": ((512, 512), 3.0), "512x512 alpha 6": ((512, 512), 6.0),
    "512x512 alpha 10": ((512, 512), 10.0),
}


def main(folder: str, poses: int | None = None, names: list[str] | None = None) -> None:
    sys.path[:0] = [ROOT, os.path.join(ROOT, "scripts")]
    from compare_learners import NeuralMorph, rms_error_mm, standardized_features

    d = np.load(os.path.join(folder, "pca_data.npz"))
    joints, v, k = [str(j) for j in d["joints"]], len(d["mean"]) // 3, d["train_coeffs"].shape[1]
    sets = [s for s in ("test", "eval") if f"{s}_coeffs" in d]
    scale = float(np.sqrt(np.mean(d["train_coeffs"][:, 0] ** 2)))
    x, xs = standardized_features(d, joints, "body_matrix", sets, poses)
    print(f"{len(x)} training poses, K = {k} targets; RMS vertex error mm")
    for name in names or list(VARIANTS):
        hidden, alpha = VARIANTS[name]
        t0 = time.perf_counter()
        model = NeuralMorph(scale, 3 * v, targets=k, alpha=alpha, hidden=hidden)
        model.fit(x, d["train_coeffs"][:poses] / scale)
        errs = {s: rms_error_mm(d, s, model.predict(xs[s]) * scale, k) for s in sets}
        print(f"{name:20s} " + " ".join(f"{s} {e:.2f}" for s, e in errs.items()) + f"  {time.perf_counter() - t0:.0f} s",
              flush=True)


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0], int(a[1]) if len(a) > 1 and a[1] != "0" else None, a[2].split(",") if len(a) > 2 else None)
