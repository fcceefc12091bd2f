"""Issue 41 item 4: do distances from the garment to the body capsules, under LBS, help the learner?

    python3 scripts/probes/capsule_features.py EXPORT_DIR [K] [ANCHORS] [CLAMP_CM] [POSES]

On a PCA export (scripts/export_pca.py). The cloth answers to contact: where a capsule comes near, a garment region
is pushed and folds. The rotations carry that only through a long chain of products. Here, per pose:
- ANCHORS garment vertices (KMeans over the rest shape) are skinned into the pose (LBS, the export's weights);
- each anchor's signed distance to the union of the posed capsules, and to its own three nearest capsules (at
  rest), clamped at CLAMP_CM (a far capsule does not push);
- kernel ridge (CV width and ridge) on the joint-relevance-weighted body matrices, as `clothgen train` fits it,
  with these distances appended at a few scales; on the first POSES training poses (all by default: kernel
  ridge's n x n solve makes 9000 poses a half-hour a row on a 2-core box).
Prints the RMS vertex error (mm) per set, as scripts/compare_learners.py does. The default character's capsules
(the export does not carry an imported character's)."""

from __future__ import annotations

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
from pipeline.training.learners import cv_kernel_ridge, search_joint_weights  # noqa: E402
from scripts.compare_learners import rms_error_mm, standardized_features  # noqa: E402
from sim.character import Character  # noqa: E402
from sim.proxies import capsule_sdf  # noqa: E402
from sim.skinning import SkinWeights, lbs  # noqa: E402

NEAREST = 3  # capsules per anchor, beside the union


def anchor_vertices(rest: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """Indices of `count` rest vertices spread over the garment (the vertex nearest each KMeans centre)."""
    from sklearn.cluster import KMeans

    centres = KMeans(n_clusters=count, n_init=3, random_state=seed).fit(rest).cluster_centers_
    return np.unique(np.argmin(((rest[None] - centres[:, None]) ** 2).sum(-1), axis=1))


def capsule_distances(ch: Character, rot: np.ndarray, rest_anchors: np.ndarray, skin: SkinWeights,
                      nearest: np.ndarray, clamp_cm: float) -> np.ndarray:
    """(N, A * (1 + NEAREST)) clamped signed distances (cm) of the skinned anchors to the posed capsules: the
    union's, then each anchor's own nearest capsules'."""
    out = []
    for i0 in range(0, len(rot), 256):
        q = rot[i0:i0 + 256]
        pts = lbs(rest_anchors, skin, ch.skinning_matrices(q))  # (n, A, 3)
        pa, pb, r = ch.posed_proxies(q)
        for n in range(len(q)):
            sdf = capsule_sdf(pts[n], pa[n], pb[n], r)  # (A, C)
            own = np.take_along_axis(sdf, nearest, axis=1)
            out.append(np.concatenate([sdf.min(axis=1), own.reshape(-1)]))
    return np.minimum(np.asarray(out), clamp_cm)


def main(folder: str, k: int | None = None, anchors: int = 128, clamp_cm: float = 5.0,
         poses: int | None = None) -> None:
    d = np.load(os.path.join(folder, "pca_data.npz"))
    joints = [str(j) for j in d["joints"]]
    k = k or d["train_coeffs"].shape[1]
    sets = [s for s in ("test", "eval", "keyframes") if f"{s}_coeffs" in d]
    scale = float(np.sqrt(np.mean(d["train_coeffs"][:, 0] ** 2))) or 1.0
    y = d["train_coeffs"][:poses, :k] / scale
    x_tr, x_sets = standardized_features(d, joints, "body_matrix", sets, poses)
    t0 = time.perf_counter()
    weights = np.repeat(search_joint_weights(x_tr, y, 9)[0], 9)
    print(f"{len(x_tr)} training poses, K = {k}, {anchors} anchors, clamp {clamp_cm} cm; joint weights in "
          f"{time.perf_counter() - t0:.0f} s; RMS vertex error mm")

    ch = Character()
    rest = d["rest"].astype(np.float64)
    idx = anchor_vertices(rest, anchors)
    skin = SkinWeights(d["skin_indices"][idx], d["skin_weights"][idx].astype(np.float64))
    rest_sdf = capsule_sdf(rest[idx], *[p[0] if p.ndim == 3 else p for p in ch.posed_proxies(ch.bind_rotations)])
    nearest = np.argsort(rest_sdf, axis=1)[:, :NEAREST]
    feats = {s: capsule_distances(ch, d[f"{s}_rot"][:poses] if s == "train" else d[f"{s}_rot"], rest[idx], skin,
                                  nearest, clamp_cm) for s in ["train"] + sets}
    mu, sd = feats["train"].mean(0), np.where(feats["train"].std(0) > 1e-6, feats["train"].std(0), 1.0)
    feats = {s: (f - mu) / sd for s, f in feats.items()}
    width = feats["train"].shape[1]
    print(f"  {width} distance features ({len(idx)} anchors x (union + {NEAREST} nearest capsules)); in the "
          f"training poses {np.mean(feats['train'] * sd + mu < clamp_cm):.0%} of them are below the clamp")

    print(f"{'features':48s} " + " ".join(f"{s:>10s}" for s in sets) + "    fit s")
    rows = [("weighted body matrices (the default)", 0.0, True), ("distances alone", 1.0, False)]
    rows += [(f"weighted body matrices + distances x {s}", s, True) for s in (0.3, 0.6, 1.0)]
    def parts(x: np.ndarray, f: np.ndarray, s: float, with_rot: bool) -> np.ndarray:
        # the distances' block scaled so that its share of the RBF distance is s^2 times the rotations'
        return np.hstack(([x * weights] if with_rot else []) + ([f * s * np.sqrt(len(weights) / width)] if s else []))

    for name, s, with_rot in rows:
        t0 = time.perf_counter()
        model = cv_kernel_ridge(parts(x_tr, feats["train"], s, with_rot), y)
        fit_s = time.perf_counter() - t0
        row = [rms_error_mm(d, st, model.predict(parts(x_sets[st], feats[st], s, with_rot)) * scale, k)
               for st in sets]
        print(f"{name:48s} " + " ".join(f"{r:10.2f}" for r in row) + f"  {fit_s:7.1f}", flush=True)


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0], int(a[1]) if len(a) > 1 and a[1] != "0" else None, int(a[2]) if len(a) > 2 else 128,
         float(a[3]) if len(a) > 3 else 5.0, int(a[4]) if len(a) > 4 else None)
