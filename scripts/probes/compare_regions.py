"""One model for the whole garment against one per bone group (Unreal's Neural Morph Model "local mode"), on a PCA
export (scripts/export_pca.py), on a CPU box.

    python3 scripts/probes/compare_regions.py EXPORT_DIR [K_GLOBAL] [K_REGION] [LEARNER]   # LEARNER: kr (default) or mlp

The target is each pose's reconstruction in the exported basis (what any learner on that basis can reach); the
RMS vertex error in mm adds the export's floor in quadrature. Regions and their joints as train.regions =
bone_groups has them (pipeline.training.regions); this script is the quick ranking, `clothgen train --set
train.regions='bone_groups'` the confirmation on the full cache.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))  # the repository
from pipeline.training.learners import FEATURE_WIDTH, pose_features  # noqa: E402
from pipeline.training.regions import region_joints, region_shares  # noqa: E402
from scripts.compare_learners import JointRelevanceKernelRidge, mlp  # noqa: E402

FEATURES = "body_matrix"  # the default of `clothgen train`


def fit_predict(x_tr: np.ndarray, y_tr: np.ndarray, x_te: list[np.ndarray], k: int, learner: str,
                seed: int = 0) -> list:
    """PCA(k) of y_tr, a learner x -> coefficients (kernel ridge with joint relevance, as `clothgen train` fits
    it, or the default MLP); the predictions (in y space) for each x in x_te."""
    from sklearn.decomposition import PCA

    pca = PCA(n_components=min(k, len(y_tr) - 1), svd_solver="randomized", random_state=seed).fit(y_tr)
    c = pca.transform(y_tr)
    scale = float(np.sqrt(np.mean(c[:, 0] ** 2))) or 1.0
    mu, sd = x_tr.mean(axis=0), np.where(x_tr.std(axis=0) > 1e-8, x_tr.std(axis=0), 1.0)
    model = JointRelevanceKernelRidge(FEATURE_WIDTH[FEATURES], seed) if learner == "kr" else mlp(seed)
    model.fit((x_tr - mu) / sd, c / scale)
    return [pca.inverse_transform(model.predict((x - mu) / sd) * scale) for x in x_te]


def main(folder: str, k_global: int = 64, k_region: int = 32, learner: str = "kr") -> None:
    d = np.load(os.path.join(folder, "pca_data.npz"))
    basis = np.load(os.path.join(folder, "pca_basis.npy")).astype(np.float64)
    mean = d["mean"].astype(np.float64)
    joints = [str(j) for j in d["joints"]]
    v = len(d["rest"])
    sets = [n for n in ("test", "keyframes", "eval") if f"{n}_coeffs" in d]
    y = {n: mean + d[f"{n}_coeffs"].astype(np.float64) @ basis for n in ["train", *sets]}
    x = {n: pose_features(d[f"{n}_rot"], joints, FEATURES) for n in ["train", *sets]}
    shares = region_shares(d["skin_indices"], d["skin_weights"], joints)

    def rms_mm(name: str, pred: np.ndarray) -> float:
        err = ((pred - y[name]) ** 2).sum(axis=1) + d[f"{name}_floor_mse"]
        return float(10.0 * np.sqrt(err.mean() / v))

    rows = []
    t0 = time.perf_counter()
    preds = fit_predict(x["train"], y["train"], [x[n] for n in sets], k_global, learner)
    rows.append((f"one model, K = {k_global}", time.perf_counter() - t0, [rms_mm(n, p) for n, p in zip(sets, preds)]))
    t0 = time.perf_counter()
    blend = {n: np.zeros_like(y[n]) for n in sets}
    for g, s in shares.items():
        support = np.flatnonzero(s > 1e-3)
        cols = (3 * support[:, None] + np.arange(3)).ravel()
        rj = region_joints(g, joints)
        xs = {n: pose_features(d[f"{n}_rot"], rj, FEATURES) for n in ["train", *sets]}
        preds = fit_predict(xs["train"], y["train"][:, cols], [xs[n] for n in sets], k_region, learner)
        w = np.repeat(s[support], 3)
        for n, p in zip(sets, preds):
            blend[n][:, cols] += w * p
        print(f"  region {g}: {len(support)} vertices, joints {', '.join(rj)}")
    rows.append((f"per region, K = {k_region} each", time.perf_counter() - t0,
                 [rms_mm(n, blend[n]) for n in sets]))
    print(f"\n{len(y['train'])} training poses, {v} vertices, learner {learner}, features {FEATURES}; RMS vertex "
          "error mm (floor included)")
    print(f"{'model':<30} {'fit s':>7} " + " ".join(f"{n:>10}" for n in sets))
    print(f"{'PCA floor (export)':<30} {'':>7} " + " ".join(
        f"{10 * np.sqrt(d[f'{n}_floor_mse'].mean() / v):10.2f}" for n in sets))
    for name, fit_s, errs in rows:
        print(f"{name:<30} {fit_s:7.1f} " + " ".join(f"{e:10.2f}" for e in errs))


if __name__ == "__main__":
    main(sys.argv[1], *(int(a) for a in sys.argv[2:4]), *sys.argv[4:5])
