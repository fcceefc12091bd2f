"""`clothgen knn-poses`: pick keyframes from animations with KMeans, save them as a pose set, report coverage."""

from __future__ import annotations

import os
import sys

import numpy as np

from poses.animation import AnimationError, load_animation
from poses.keyframes import Frames, baselines, coverage, pick_keyframes, rotation_features, standardise
from poses.poseset import PoseSet

from pipeline.config import Config
from pipeline.errors import UserError
from pipeline.outputs import check_output_file


def load_frames(paths: list[str], cfg: Config, out=None) -> Frames:
    out = out or sys.stdout  # looked up per call: the caller may have replaced sys.stdout since import
    rots, fidx, frames = [], [], []
    for i, p in enumerate(paths):
        try:
            anim = load_animation(p, cfg.knn.up_axis, cfg.knn.keep_heading, cfg.knn.bvh_joint_map, "knn.up_axis")
        except AnimationError as exc:
            raise UserError(str(exc)) from exc
        print(f"  {p}: {len(anim)} frames at {anim.fps:g} fps", file=out)
        for n in anim.notes:
            print(f"    note: {n}", file=out)
        rots.append(anim.rotations)
        fidx.append(np.full(len(anim), i, dtype=np.int64))
        frames.append(np.arange(len(anim), dtype=np.int64))
    return Frames(np.concatenate(rots), np.concatenate(fidx), np.concatenate(frames), tuple(paths))


def frame_features(frames: Frames, cfg: Config) -> np.ndarray:
    if cfg.knn.features == "coeffs":
        from pipeline.training.model import ModelError, load_model

        if not cfg.knn.model:
            raise UserError(f"{cfg.source}: knn.features = 'coeffs' needs knn.model (a trained model file)")
        try:
            model = load_model(cfg.knn.model)
        except ModelError as exc:
            raise UserError(str(exc)) from exc
        # Unreal's key pose extraction: cluster where the model's coefficients differ, i.e. where the cloth does
        return standardise(model.estimator.predict_coeffs(frames.rotations))
    joints = list(cfg.knn.joints or cfg.poses.joints)
    try:
        return standardise(rotation_features(frames.rotations, joints, cfg.knn.joint_weights))
    except ValueError as exc:
        raise UserError(f"{cfg.source}: {exc}") from exc


def run_keyframe_poses(cfg: Config, paths: list[str], out=None) -> PoseSet:
    out = out or sys.stdout  # looked up per call: the caller may have replaced sys.stdout since import
    if not paths:
        raise UserError("knn-poses: give at least one animation file")
    check_output_file(cfg.knn.out, "keyframe pose set (knn.out)")
    print(f"clothgen knn-poses: K = {cfg.knn.k} keyframes from {len(paths)} animation(s)", file=out)
    frames = load_frames(paths, cfg, out)
    feats = frame_features(frames, cfg)
    distinct = len(np.unique(np.round(feats, 6), axis=0))
    if distinct < cfg.knn.k <= len(feats):  # KMeans would return copies of a frame, and the run would end "ok"
        what = "every frame is the same pose" if distinct == 1 else f"only {distinct} distinct poses"
        raise UserError(f"{', '.join(paths)}: {what} among the {len(feats)} frames, fewer than knn.k = {cfg.knn.k}: "
                        f"check that the file moves (its joint angles and up axis, knn.up_axis), or lower --k")
    try:
        pick = pick_keyframes(feats, cfg.knn.k, cfg.knn.seed, cfg.knn.n_init, cfg.knn.must_include,
                              cfg.knn.min_spacing, frames.file_index, frames.frame_index)
    except ValueError as exc:
        raise UserError(f"{cfg.source}: {exc}") from exc
    joints = list(cfg.knn.joints or cfg.poses.joints)
    k = len(pick.frames)
    rows = {"kmeans": coverage(feats, frames.rotations, pick.frames, joints)}
    for name, idx in baselines(len(feats), k, cfg.knn.seed).items():
        rows[name] = coverage(feats, frames.rotations, idx, joints)
    print(format_coverage(rows, len(feats), k), file=out)
    if k < cfg.knn.k:
        print(f"  note: only {k} keyframes satisfy min_spacing = {cfg.knn.min_spacing}", file=out)
    ps = PoseSet(
        rotations=frames.rotations[pick.frames], seed=cfg.knn.seed, source="keyframes:kmeans",
        meta={"k": k, "features": cfg.knn.features, "joints": joints, "joint_weights": cfg.knn.joint_weights,
              "min_spacing": cfg.knn.min_spacing, "must_include": cfg.knn.must_include, "coverage": rows,
              "frames_total": len(feats)},
        per_pose={"frame_index": frames.frame_index[pick.frames], "source_file_index": frames.file_index[pick.frames],
                  "cluster_size": pick.cluster_size},
        source_files=frames.files,
    )
    ps.save(cfg.knn.out)
    picked = ", ".join(f"{os.path.basename(frames.files[frames.file_index[f]])}:{frames.frame_index[f]}"
                       for f in np.sort(pick.frames))
    print(f"keyframes (file:frame): {picked}", file=out)
    print(f"wrote {cfg.knn.out}: {k} keyframes (cluster sizes {pick.cluster_size.min()}..{pick.cluster_size.max()})",
          file=out)
    return ps


def format_coverage(rows: dict[str, dict[str, float]], n_frames: int, k: int) -> str:
    head = (f"\ncoverage of {n_frames} frames by {k} keyframes (distance to the nearest keyframe)\n"
            f"{'method':<15}{'mean dist':>11}{'max dist':>10}{'mean max-angle':>16}{'max max-angle':>15}")
    lines = [head]
    for name, r in rows.items():
        lines.append(f"{name:<15}{r['mean_dist']:>11.3f}{r['max_dist']:>10.3f}{r['mean_angle_deg']:>14.1f} deg"
                     f"{r['max_angle_deg']:>11.1f} deg")
    return "\n".join(lines)
