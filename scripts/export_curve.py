"""Learning curves on a PCA export (scripts/export_pca.py), on a CPU box: issue 41's "how many poses for a target"
when the cache itself stayed on the GPU machine (a lease is often taken back before its fits end).

    python3 scripts/export_curve.py EXPORT_DIR [--sizes 500,1000,2000,4000] [--k 64,128] [--learners kr,nm]
        [--features body_matrix] [--nm-targets 0]

Per learner, K and training-set size (the first n training poses), the RMS vertex error in mm on each held-out
set, exact from the coefficient error and the floor (compare_learners.py), then pipeline.training.learning_curve's
poses_for_target on those points: the floor and the learner's part in quadrature, which for the RMS is exact.
Learners: kr, kernel ridge with CV width and ridge and the joint-relevance weights (`clothgen train`'s below 2500
poses); nm, the neural morph learner in the export's span with `clothgen train`'s network and L2 (its default from
2500 poses), with K morph targets (--nm-targets sets another count). The
basis was fitted on the whole training split, so the smaller sizes see a floor a little lower than a basis of their
own would give (the curve leans optimistic there).

It ends with the floor by K (exact up to the export's K, then a power law in K for the components each target
needs: a guess past the export) and the path noise when the export has it (a model judged against one settle of a
pose cannot beat about noise / sqrt(2), whatever K and pose count).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from compare_learners import JointRelevanceKernelRidge, NeuralMorph, rms_error_mm, standardized_features  # noqa: E402

from pipeline.training.learners import FEATURE_WIDTH  # noqa: E402
from pipeline.training.learning_curve import TARGETS_MM, poses_for_target  # noqa: E402

LEARNERS = {"kr": "kernel ridge, CV + joint relevance", "nm": "neural morph"}


def _model(name: str, width: int, scale: float, n_coords: int, targets: int, nm_hidden: tuple[int, ...] | None):
    return (JointRelevanceKernelRidge(width) if name == "kr"
            else NeuralMorph(scale, n_coords, targets=targets, hidden=nm_hidden))


def held_out_sets(d) -> list[str]:
    """The export's held-out sets that the tables score: the random test split and the eval animation."""
    return [s for s in ("test", "eval") if f"{s}_coeffs" in d]


def curve(d, folder: str, sizes: list[int], ks: list[int], names: list[str], kind: str, nm_targets: int = 0,
          out=print, nm_hidden: tuple[int, ...] | None = None) -> list[dict]:
    """The rows (learner, K, poses, set, rms_mm, floor_mm, fit_s) on the loaded export `d` (from `folder`),
    printed as a table as they come. `nm_targets`: the neural morph's morph targets (0: K, as `clothgen train`
    with train.n_components = K); `nm_hidden`: its widths (None: `clothgen train`'s)."""
    joints = [str(j) for j in d["joints"]]
    v = len(d["mean"]) // 3
    n_train = len(d["train_coeffs"])
    sets = held_out_sets(d)
    sizes = sorted({min(n, n_train) for n in sizes})
    ks = [k for k in ks if k <= d["train_coeffs"].shape[1]]
    if not ks:
        raise SystemExit(f"{folder}: the export has {d['train_coeffs'].shape[1]} components, fewer than --k asks")
    out(f"{n_train} training poses, {v} vertices, features {kind}; RMS vertex error mm")
    out("| learner | K | poses | " + " | ".join(sets) + " | fit s |\n| --- | --- | --- | "
        + " | ".join("---" for _ in sets) + " | --- |")
    scale = float(np.sqrt(np.mean(d["train_coeffs"][:, 0] ** 2))) or 1.0
    features = {n: standardized_features(d, joints, kind, sets, n) for n in sizes}  # each size's own scaling
    floors = {k: {s: rms_error_mm(d, s, d[f"{s}_coeffs"][:, :k], k) for s in sets} for k in ks}
    rows = []
    for name in names:
        for k in ks:
            for n in sizes:
                x_tr, x_sets = features[n]
                model = _model(name, FEATURE_WIDTH[kind], scale, 3 * v, nm_targets or k, nm_hidden)
                t0 = time.perf_counter()
                model.fit(x_tr, d["train_coeffs"][:n, :k] / scale)
                fit_s = time.perf_counter() - t0
                errs = {s: rms_error_mm(d, s, model.predict(x_sets[s]) * scale, k) for s in sets}
                rows += [{"learner": name, "k": k, "poses": n, "set": s, "rms_mm": errs[s],
                          "floor_mm": floors[k][s], "fit_s": fit_s} for s in sets]
                out(f"| {LEARNERS[name]} | {k} | {n} | " + " | ".join(f"{errs[s]:.2f}" for s in sets)
                    + f" | {fit_s:.1f} |")
    out("\n| learner | K | set | floor mm | target | poses | how |\n| --- | --- | --- | --- | --- | --- | --- |")
    for name in names:
        for k in ks:
            for s in sets:
                pts = [(r["poses"], r["rms_mm"], r["floor_mm"]) for r in rows
                       if r["learner"] == name and r["k"] == k and r["set"] == s]
                for t in TARGETS_MM:
                    p = poses_for_target(pts, t)
                    how = p["how"] + (f" (n^-{p['exponent']:.2f})" if "exponent" in p else "")
                    out(f"| {LEARNERS[name]} | {k} | {s} | {p['floor_mm']:.2f} | {t:g} mm | "
                        f"{p['poses'] if p['poses'] is not None else '-'} | {how} |")
    return rows


def floor_by_k(d, sets: list[str], out=print) -> list[dict]:
    """Each held-out set's PCA floor (RMS mm) at K = 8, 16, ... up to the export's K (exact: the coefficients past
    K and the export's residual), then the components a power law through the last three points puts at each
    target. The floor, not the pose count, bounds every learner of K morph targets."""
    k_max = d["train_coeffs"].shape[1]
    ks = sorted({*(2 ** i for i in range(3, 12) if 2 ** i < k_max), k_max // 4 * 3, k_max} - {0})
    rows = [{"k": k, **{s: rms_error_mm(d, s, d[f"{s}_coeffs"][:, :k], k) for s in sets}} for k in ks]
    out("\nPCA floor by K, RMS mm (the issue's targets are means: at K = "
        + f"{k_max} the mean per vertex is " + ", ".join(
            f"{s} {d[f'{s}_floor_mm'].mean():.2f}" for s in sets) + ")")
    out("| K | " + " | ".join(sets) + " |\n| --- | " + " | ".join("---" for _ in sets) + " |")
    for r in rows:
        out(f"| {r['k']} | " + " | ".join(f"{r[s]:.2f}" for s in sets) + " |")
    for s in sets if len(rows) > 1 else []:
        last = rows[-3:]
        slope, icpt = np.polyfit(np.log([r["k"] for r in last]), np.log([r[s] for r in last]), 1)
        need = {t: (int(np.ceil(np.exp((np.log(t) - icpt) / slope))) if slope < 0 else None) for t in TARGETS_MM}
        out(f"- {s}: the floor falls as K^{slope:.2f} over K = {last[0]['k']}-{k_max}; by that law "
            + ", ".join(f"{t:g} mm at K = {'never' if n is None else n}" for t, n in need.items()))
    if "repeat_scatter_mean_mm" in d:
        noise = float(d["repeat_scatter_mean_mm"])
        out(f"- path noise: the same pose settled twice lands {noise:.2f} mm apart (mean per vertex, "
            f"{int(d['repeat_scatter_pairs'])} pairs): no learner can beat about {noise / np.sqrt(2):.2f} mm "
            "against one settle")
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folder")
    ap.add_argument("--sizes", default="500,1000,2000,4000")
    ap.add_argument("--k", default="64,128")
    ap.add_argument("--learners", default="kr,nm")
    ap.add_argument("--features", default="body_matrix", choices=sorted(FEATURE_WIDTH))
    ap.add_argument("--nm-targets", type=int, default=0,
                    help="the neural morph's morph targets (0: K; session 58's first curve used 64 at K = 128)")
    ap.add_argument("--nm-hidden", default="",
                    help="the neural morph's widths, e.g. 256,256 (empty: clothgen train's; 256,256 until 2026-12-24)")
    a = ap.parse_args(argv)
    if not os.path.isfile(os.path.join(a.folder, "pca_data.npz")):
        print(f"{a.folder}: no pca_data.npz (scripts/export_pca.py writes it)", file=sys.stderr)
        return 2
    names = a.learners.split(",")
    unknown = [x for x in names if x not in LEARNERS]
    if unknown:
        print(f"--learners: unknown {', '.join(unknown)} (available: {', '.join(LEARNERS)})", file=sys.stderr)
        return 2
    d = np.load(os.path.join(a.folder, "pca_data.npz"))
    hidden = tuple(int(h) for h in a.nm_hidden.split(",")) if a.nm_hidden else None
    curve(d, a.folder, [int(x) for x in a.sizes.split(",")], [int(x) for x in a.k.split(",")], names, a.features,
          a.nm_targets, nm_hidden=hidden)
    floor_by_k(d, held_out_sets(d))
    return 0


if __name__ == "__main__":
    sys.exit(main())
