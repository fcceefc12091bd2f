"""The neural morph's L2 and width at a production-size set, on a PCA export (scripts/export_pca.py), this box:
issue 41 asks which regularisation the larger curves want.

    python3 scripts/probes/neural_morph_sweep.py EXPORT_DIR [POSES] [VARIANT,...]

Each variant trains compare_learners.NeuralMorph with K morph targets (the export's full span) on the first POSES
training poses (all by default), with its hidden layers and morph_alpha, and prints the RMS vertex error (mm) per
held-out set. Numbers in docs/benchmarks/neural_morph.md (session 58)."""

from __future__ import annotations

import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
VARIANTS = {  # name: (hidden layers, morph_alpha); "256x256 alpha 1" is `clothgen train`'s default
    "256x256 alpha 1": ((256, 256), 1.0), "256x256 alpha 0.3": ((256, 256), 0.3),
    "256x256 alpha 3": ((256, 256), 3.0), "512x512 alpha 1": ((512, 512), 1.0),
    "512x512 alpha 3": ((512, 512), 3.0), "512x512 alpha 10": ((512, 512), 10.0),
}


def fit_net(x: np.ndarray, u: np.ndarray, hidden: tuple[int, ...], alpha: float, n_coords: int, seed: int = 0):
    """NeuralMorph.fit with other hidden layers: one target a component, started from the components' scale."""
    from pipeline.training import morph_net as mn

    k = u.shape[1]
    start = np.diag(u.std(axis=0))
    weights, biases = mn.glorot(np.random.default_rng(seed), [x.shape[1], *hidden, k])
    problem = mn.SpanProblem(u, np.zeros(len(u)), None, n_coords)
    return mn.fit(mn.MorphNet(weights, biases, start, np.zeros(k)), x, problem, mn.FitSettings(l2=alpha, seed=seed)).net


def main(folder: str, poses: int | None = None, names: list[str] | None = None) -> None:
    sys.path[:0] = [ROOT, os.path.join(ROOT, "scripts")]
    from compare_learners import rms_error_mm, standardized_features

    from pipeline.training import morph_net as mn

    d = np.load(os.path.join(folder, "pca_data.npz"))
    joints, v, k = [str(j) for j in d["joints"]], len(d["mean"]) // 3, d["train_coeffs"].shape[1]
    sets = [s for s in ("test", "eval") if f"{s}_coeffs" in d]
    x, xs = standardized_features(d, joints, "body_matrix", sets, poses)
    u = d["train_coeffs"][:poses].astype(np.float64)
    print(f"{len(x)} training poses, K = {k} targets; RMS vertex error mm")
    for name in names or list(VARIANTS):
        hidden, alpha = VARIANTS[name]
        t0 = time.perf_counter()
        net = fit_net(x, u, hidden, alpha, 3 * v)
        errs = {}
        for s in sets:
            w, _ = mn.forward(mn.NumpyBackend(np.float64), [*net.weights, *net.biases], len(net.weights),
                              net.activation, xs[s])
            errs[s] = rms_error_mm(d, s, net.offset + w @ net.targets, k)
        print(f"{name:20s} " + " ".join(f"{s} {e:.2f}" for s, e in errs.items()) + f"  {time.perf_counter() - t0:.0f} s",
              flush=True)


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0], int(a[1]) if len(a) > 1 and a[1] != "0" else None, a[2].split(",") if len(a) > 2 else None)
