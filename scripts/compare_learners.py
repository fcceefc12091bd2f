"""Compare learners for the pose -> PCA coefficient map on a PCA export (scripts/export_pca.py), on a CPU box.

    python3 scripts/compare_learners.py EXPORT_DIR [K] [FEATURES] [HIDDEN]
    # FEATURES: local_6d (default) or body_matrix; HIDDEN: the neural morph's widths, e.g. 256,256 (clothgen train's)

Prints, per learner and evaluation set, the RMS vertex error in mm that follows from the coefficient error and
the reconstruction floor: sqrt((|c_pred - c|^2 + floor_mse) / V) (the basis is orthonormal, so this is exact for
the RMS; the mean per-vertex error `clothgen train` reports is a little lower). A ranking tool for issue 15:
the winner is then confirmed by `clothgen train` on the full cache.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from pipeline.training.learners import (FEATURE_WIDTH, KR_ALPHAS, KR_GAMMA_TIMES_FEATURES,  # noqa: E402
                                        cv_kernel_ridge, pose_features, search_joint_weights)


def standardized_features(d, joints: list[str], kind: str, sets, n: int | None = None) -> tuple[np.ndarray, dict]:
    """The first n training poses' features, standardised, and each evaluation set's features on the same scale."""
    x = pose_features(d["train_rot"][:n], joints, kind)
    mu, sd = x.mean(0), np.where(x.std(0) > 1e-8, x.std(0), 1.0)
    return (x - mu) / sd, {s: (pose_features(d[f"{s}_rot"], joints, kind) - mu) / sd for s in sets}


def rms_error_mm(d, s: str, pred: np.ndarray, k: int) -> float:
    """Set s's RMS vertex error in mm for predicted coefficients (n, k): coefficient error plus the floor (the
    components beyond k and the export's own reconstruction error)."""
    v = len(d["mean"]) // 3
    floor = (d[f"{s}_coeffs"][:, k:] ** 2).sum(1) + d[f"{s}_floor_mse"]
    return 10.0 * float(np.sqrt(np.mean(((pred - d[f"{s}_coeffs"][:, :k]) ** 2).sum(1) + floor) / v))


def mlp(seed: int = 0, **kw):
    """The default MLP of `clothgen train` (with early stopping), with overrides."""
    from sklearn.neural_network import MLPRegressor

    return MLPRegressor(**{"hidden_layer_sizes": (256, 256), "activation": "tanh", "alpha": 1e-4, "max_iter": 2000,
                           "early_stopping": True, "n_iter_no_change": 50, "random_state": seed, **kw})


class JointRelevanceKernelRidge:
    """train.joint_relevance = cv as `clothgen train` fits it: joint weights searched, then the CV grid."""

    def __init__(self, width: int, seed: int = 0):
        self.width, self.seed = width, seed

    def fit(self, x: np.ndarray, y: np.ndarray) -> "JointRelevanceKernelRidge":
        weights = search_joint_weights(x, y, self.width, self.seed)[0]
        self.per_feature = np.repeat(weights, self.width)
        self.model = cv_kernel_ridge(x * self.per_feature, y, self.seed)
        return self

    def predict(self, x: np.ndarray) -> np.ndarray:
        return self.model.predict(x * self.per_feature)


class NeuralMorph:
    """train.learner = neural_morph in the export's span: morph targets in the K exported components, trained with
    the network on the vertex error (the exported coefficients are coordinates in an orthonormal basis, so the
    loss is exact up to the export's own floor). `scale`: the coefficients' scale the caller divides by; the loss is
    in cm, so the L2 (morph_alpha) weighs as in `clothgen train`. `alpha` and `hidden` default to `clothgen
    train`'s (None); until 2026-12-24 they were 1 and 256 x 256 (the session 56-58 tables)."""

    def __init__(self, scale: float, n_coords: int, targets: int = 64, alpha: float | None = None, seed: int = 0,
                 hidden: tuple[int, ...] | None = None):
        from pipeline.config import ModelParams
        from pipeline.training.train import LEARNER_HIDDEN_LAYERS

        alpha = ModelParams().morph_alpha if alpha is None else alpha
        self.scale, self.n_coords, self.targets, self.alpha, self.seed = scale, n_coords, targets, alpha, seed
        self.hidden = tuple(LEARNER_HIDDEN_LAYERS["neural_morph"] if hidden is None else hidden)

    def fit(self, x: np.ndarray, y: np.ndarray) -> "NeuralMorph":
        from pipeline.training import morph_net as mn

        u = y * self.scale
        k = min(self.targets, u.shape[1])
        start = np.zeros((k, u.shape[1]))
        start[np.arange(k), np.arange(k)] = u[:, :k].std(axis=0)
        weights, biases = mn.glorot(np.random.default_rng(self.seed), [x.shape[1], *self.hidden, k])
        problem = mn.SpanProblem(u, np.zeros(len(u)), None, self.n_coords)
        self.net = mn.fit(mn.MorphNet(weights, biases, start, np.zeros(u.shape[1])), x, problem,
                          mn.FitSettings(l2=self.alpha, seed=self.seed)).net
        return self

    def predict(self, x: np.ndarray) -> np.ndarray:
        from pipeline.training import morph_net as mn

        n = self.net
        w, _ = mn.forward(mn.NumpyBackend(np.float64), [*n.weights, *n.biases], len(n.weights), n.activation, x)
        return (n.offset + w @ n.targets) / self.scale


def learners(n_features: int, seed: int = 0, width: int = 6, scale: float = 1.0, n_coords: int = 3,
             nm_hidden: tuple[int, ...] | None = None) -> dict:
    from functools import partial

    from sklearn.kernel_ridge import KernelRidge
    from sklearn.linear_model import Ridge, RidgeCV
    from sklearn.model_selection import GridSearchCV

    mlp_ = partial(mlp, seed)
    return {
        "ridge (linear)": Ridge(alpha=1.0),
        "MLP 256x256 tanh (train.learner = mlp)": mlp_(),
        "MLP 256x256 tanh alpha 1e-2": mlp_(alpha=1e-2),
        "MLP 512x512 tanh alpha 1e-2": mlp_(hidden_layer_sizes=(512, 512), alpha=1e-2),
        "MLP 256x256x256 relu alpha 1e-2": mlp_(hidden_layer_sizes=(256, 256, 256), activation="relu", alpha=1e-2),
        "kernel ridge RBF": KernelRidge(kernel="rbf", alpha=1e-2, gamma=None),
        # the width and the regularisation picked by 5-fold cross-validation on the training poses alone
        "kernel ridge RBF, CV-tuned": GridSearchCV(KernelRidge(kernel="rbf"), {
            "alpha": list(KR_ALPHAS), "gamma": [c / n_features for c in KR_GAMMA_TIMES_FEATURES]}, cv=5,
            scoring="neg_mean_squared_error"),
        "ridge, CV-tuned": RidgeCV(alphas=np.logspace(-3, 3, 13)),
        "kernel ridge, CV + joint relevance": JointRelevanceKernelRidge(width, seed),
        "neural morph (train.learner)": NeuralMorph(scale, n_coords, seed=seed, hidden=nm_hidden),
    }


def main(folder: str, k: int | None = None, kind: str = "local_6d", nm_hidden: tuple[int, ...] | None = None) -> None:
    d = np.load(os.path.join(folder, "pca_data.npz"))
    joints = [str(j) for j in d["joints"]]
    v = len(d["mean"]) // 3
    k = k or d["train_coeffs"].shape[1]
    scale = float(np.sqrt(np.mean(d["train_coeffs"][:, 0] ** 2))) or 1.0
    sets = [s for s in ("test", "eval", "keyframes") if f"{s}_coeffs" in d]
    x_tr, x_sets = standardized_features(d, joints, kind, sets)
    print(f"{len(x_tr)} training poses, K = {k}, {v} vertices, features {kind}; RMS vertex error mm")
    print(f"{'learner':36s} " + " ".join(f"{s:>10s}" for s in sets) + "    fit s")
    rms = lambda s, pred: rms_error_mm(d, s, pred, k)  # noqa: E731
    print(f"{'PCA floor':36s} " + " ".join(f"{rms(s, d[f'{s}_coeffs'][:, :k]):10.2f}" for s in sets))
    print(f"{'mean delta':36s} " + " ".join(f"{rms(s, np.zeros((len(d[f'{s}_coeffs']), k))):10.2f}" for s in sets))
    for name, model in learners(x_tr.shape[1], width=FEATURE_WIDTH[kind], scale=scale, n_coords=3 * v,
                                nm_hidden=nm_hidden).items():
        t0 = time.perf_counter()
        model.fit(x_tr, d["train_coeffs"][:, :k] / scale)
        fit_s = time.perf_counter() - t0
        row = [rms(s, model.predict(x_sets[s]) * scale) for s in sets]
        print(f"{name:36s} " + " ".join(f"{r:10.2f}" for r in row) + f"  {fit_s:7.1f}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 and sys.argv[2] != "0" else None,
         sys.argv[3] if len(sys.argv) > 3 else "local_6d",
         tuple(int(h) for h in sys.argv[4].split(",")) if len(sys.argv) > 4 else None)
