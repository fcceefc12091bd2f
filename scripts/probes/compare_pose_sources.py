"""Which poses to simulate: one model per pose source (same config, same pose count, same K), each scored on the same
held-out caches: frames of an animation no source saw, and uniform draws of other seeds (issue 15, item 5).

    python3 scripts/probes/compare_pose_sources.py --k 16 --test REF.h5 uniform=A.h5 most_different=B.h5 remix=C.h5

Each NAME=cache is a `clothgen dataset` output whose random set came from that source (poses.distribution /
poses.selection); the model is `clothgen train` on it (PCA + learner, no keyframe residuals: the sources differ only
in their random set). REF.h5 holds the held-out sets: its `eval` set and its `random` set, whose poses must not be
in any source (checked). Vertex error in mm, in world space, over ok poses; the LBS-only row is the floor to beat.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

import h5py
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))  # the repository
from pipeline.training.model import load_model  # noqa: E402
from pipeline.training.train import EvalSet, summarize_errors, vertex_errors_mm  # noqa: E402


def held_out(path: str, name: str, label: str) -> EvalSet:
    """The ok poses of set `name` as an evaluation set."""
    with h5py.File(path, "r") as f:
        g = f[f"sets/{name}"]
        ok = np.flatnonzero(g["status/ok"][...].astype(bool))
        return EvalSet(label, g["rotations"][...][ok], g["vertices"][...][ok], g["deltas"][...][ok])


def random_rotations(path: str) -> np.ndarray:
    with h5py.File(path, "r") as f:
        g = f["sets/random"]
        return g["rotations"][...][g["status/ok"][...].astype(bool)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--k", type=int, default=16, help="PCA components of every model")
    ap.add_argument("--test", required=True, help="cache with the held-out sets (eval, random)")
    ap.add_argument("sources", nargs="+", help="NAME=cache.h5, one per pose source")
    args = ap.parse_args()
    tests = [held_out(args.test, "eval", "eval animation"), held_out(args.test, "random", "uniform, other draws")]
    rows = []
    lbs = {}
    for spec in args.sources:
        name, path = spec.split("=", 1)
        rot = random_rotations(path)
        if np.abs(rot[:, None] - tests[1].rotations[None]).max(axis=(2, 3)).min() < 1e-4:
            sys.exit(f"{path}: shares a pose with {args.test}'s random set; the held-out set must be unseen")
        out = os.path.splitext(path)[0] + f"_model_k{args.k}.npz"
        subprocess.run([sys.executable, "-m", "pipeline", "train", "--data", path, "--out", out,
                        "--set", f"train.n_components={args.k}", "--set", "train.onnx=false",
                        "--set", "train.test_fraction=0.05"], check=True, capture_output=True,
                       cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        model = load_model(out)
        scores = {t.name: summarize_errors(vertex_errors_mm(model, t)) for t in tests}
        rows.append((name, len(rot), {t: s["PCA + learner"] for t, s in scores.items()}))
        lbs = {t: s["LBS only"] for t, s in scores.items()}  # the same for every model: skinning alone
    rows.append(("LBS only (no model)", "", lbs))
    names = [t.name for t in tests]
    print("| source | ok poses | " + " | ".join(f"{t}: mean / p95 mm" for t in names) + " |")
    print("| --- | --- | " + " | ".join("---" for _ in names) + " |")
    for name, n, errs in rows:
        print(f"| {name} | {n} | " + " | ".join(f"{errs[t]['mean']:.1f} / {errs[t]['p95']:.1f}" for t in names) + " |")


if __name__ == "__main__":
    main()
