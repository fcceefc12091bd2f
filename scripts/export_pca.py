"""Export a large cache in PCA form, small enough to leave the GPU machine (issue 15): the basis fitted on the
training split, every pose's coefficients, the rotations, and each pose's reconstruction floor, so learners for
the pose -> coefficient map can be compared on a CPU box without the 400 MB of deltas.

    python3 scripts/export_pca.py CACHE.h5 OUT_DIR [K]

Writes OUT_DIR/pca_basis.npy (K, 3V float32; float16 above 15 MiB), OUT_DIR/pca_data.npz (mean, coefficients
per set, rotations, split, floor_mse and floor_mm per pose, the garment's rest shape, faces and skin weights, and
the repeat set's path noise when the cache has one).
Errors of a learner then follow without the basis in mean squares:
|delta error|^2 = |coefficient error|^2 + floor_mse (the basis is orthonormal)."""

from __future__ import annotations

import os
import sys

import numpy as np
from sklearn.decomposition import PCA

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from pipeline.caches.hdf5 import CacheReader  # noqa: E402
from pipeline.config import load_config  # noqa: E402
from pipeline.training.train import prepare, repeat_scatter_mm  # noqa: E402


def main(path: str, out: str, k: int = 128) -> None:
    cfg = load_config(None, [("train.data", path)])
    os.makedirs(out, exist_ok=True)
    with CacheReader(path) as cache:
        data = prepare(cfg, cache, print)
        rot = cache.rotations("random")
        deltas = cache.deltas("random", data.train_idx).reshape(len(data.train_idx), -1)
        pca = PCA(n_components=k, svd_solver="randomized", random_state=0).fit(deltas)
        del deltas
        st = cache.static()
        arrays = {"mean": pca.mean_.astype(np.float32), "explained": pca.explained_variance_ratio_,
                  "joints": np.array(data.joints), "train_idx": data.train_idx, "test_idx": data.test_idx,
                  # the garment, for region (per bone group) experiments on the reconstructed deltas
                  "rest": st.rest_vertices, "faces": st.faces, "skin_indices": st.skin_indices,
                  "skin_weights": st.skin_weights, "joint_names": np.array(st.joint_names)}
        sets = {"train": ("random", data.train_idx), "test": ("random", data.test_idx)}
        for name in ("keyframes", "eval"):
            if name in cache.set_names:
                st = cache.status(name)
                sets[name] = (name, np.flatnonzero(st["ok"].astype(bool) & st["done"].astype(bool)))
        for name, (group, idx) in sets.items():
            coeffs, mse, mm = [], [], []
            for i0 in range(0, len(idx), 256):
                d = cache.deltas(group, idx[i0:i0 + 256]).reshape(len(idx[i0:i0 + 256]), -1).astype(np.float64)
                c = pca.transform(d)
                r = d - pca.inverse_transform(c)
                coeffs.append(c.astype(np.float32))
                mse.append((r ** 2).sum(axis=1))
                mm.append(10.0 * np.linalg.norm(r.reshape(len(r), -1, 3), axis=2).mean(axis=1))
            arrays[f"{name}_coeffs"] = np.concatenate(coeffs)
            arrays[f"{name}_floor_mse"] = np.concatenate(mse)
            arrays[f"{name}_floor_mm"] = np.concatenate(mm)
            arrays[f"{name}_rot"] = (rot if group == "random" else cache.rotations(group))[idx]
            arrays[f"{name}_index"] = idx
        # the path noise (the repeat set against the poses it repeats, mean mm per vertex): the learner's own floor
        scatter = repeat_scatter_mm(cache)
        if scatter and scatter.get("pairs"):
            arrays["repeat_scatter_mean_mm"], arrays["repeat_scatter_pairs"] = scatter["mean_mm"], scatter["pairs"]
    # a poll brings back files of at most 16 MiB: a larger basis travels in float16 (1e-3 relative, far below the
    # floor; the coefficients and floors above are computed in float64 before this)
    basis = pca.components_.astype(np.float32)
    np.save(os.path.join(out, "pca_basis.npy"), basis if basis.nbytes < 15 * 2 ** 20 else basis.astype(np.float16))
    np.savez_compressed(os.path.join(out, "pca_data.npz"), **arrays)
    print(f"exported K = {k} ({pca.explained_variance_ratio_.sum():.4f} of the variance), sets "
          + ", ".join(f"{n} {len(i)}" for n, (_, i) in sets.items()))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]) if len(sys.argv) > 3 else 128)
