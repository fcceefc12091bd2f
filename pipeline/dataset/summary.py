"""The end-of-run summary: converged / failed with reasons, penetration and strain percentiles, time per pose."""

from __future__ import annotations

from collections import Counter

import numpy as np

from sim.quality import failure_kind
from sim.stream_stats import StreamStats

from pipeline.caches.hdf5 import CacheReader, recorded_config

# the status columns of the solver work, by stage (vertex-iterations: vertices x solver steps x VBD iterations)
WORK_STAGES = {"full resolution": "vertex_iterations", "coarse stage": "coarse_vertex_iterations",
               "retries": "retry_vertex_iterations"}


def summarize_status(h5_path: str) -> dict:
    out: dict = {"sets": {}}
    with CacheReader(h5_path) as cache:
        tol = _equilibrium_tol(cache)
        for name in cache.set_names:
            st = cache.status(name)
            done = st["done"].astype(bool)  # a shard's cache holds its own poses only
            st = {k: v[done] for k, v in st.items()}
            ok = st["ok"].astype(bool)
            n = len(ok)
            fin = ~st["non_finite"].astype(bool)
            pen = st["max_penetration_cm"][fin]
            strain = st["max_strain"][fin]
            pct = lambda a: {p: float(np.percentile(a, p)) if len(a) else float("nan") for p in (50, 95, 100)}
            out["sets"][name] = {
                "poses": n, "ok": int(ok.sum()), "converged": int(st["converged"].sum()),
                "failed": int((~ok).sum()),
                "reasons": dict(Counter(failure_kind(r) for r in st["reason"][~ok])),
                "retried": int((st["attempts"] > 1).sum()), "recovered": int(((st["attempts"] > 1) & ok).sum()),
                "frames_mean": float(st["frames"].mean()) if n else 0.0,
                "solver_steps_mean": float(st["solver_steps"].mean()) if n else 0.0,
                "coarse_frames_mean": float(st["coarse_frames"].mean()) if n else 0.0,
                # solver work per pose (vertex-iterations), by stage: what a setting costs on any device
                "work_per_pose": {stage: float(st[key].mean()) if n else 0.0
                                  for stage, key in WORK_STAGES.items()},
                "penetration_cm": pct(pen), "max_strain": pct(strain),
                "force_residual": pct(st["force_residual"][ok]), "force_residual_p99": pct(st["force_residual_p99"][ok]),
                # ok poses that ended balanced by the force residual test (under settle.equilibrium_tol), not on
                # the polish's frame cap or stall test
                "balanced": int((st["force_residual"][ok] <= tol).sum()), "equilibrium_tol": tol,
                "mean_strain": float(st["mean_strain"][fin].mean()) if fin.any() else float("nan"),
                "seconds_per_pose": float(st["wall_s"].mean()) if n else 0.0,
                # a simulation mesh: authored vertices the embedding put inside the body (projected out), per pose
                "projected_vertices": pct(st["projected_vertices"][fin]),
                "projected_depth_cm": pct(st["projected_depth_cm"][fin]),
                "settle_wall_s": float(cache.set_attrs(name).get("settle_wall_s", 0.0)),
                "retry_wall_s": float(cache.set_attrs(name).get("retry_wall_s", 0.0)),
                # poses settled by the runs whose time settle_wall_s holds (a run cut short records neither)
                "settle_poses": int(cache.set_attrs(name).get("settle_poses", n)),
            }
        out["startup_s"] = float(cache.file.attrs.get("startup_s", float("nan")))
        stream = StreamStats.from_attrs(cache.attrs())
        out["stream"] = None if stream is None else vars(stream)  # plain numbers: the summary stays JSON-able
    return out


def _equilibrium_tol(cache: CacheReader) -> float:
    """The run's settle.equilibrium_tol (its config is in the cache); nan for a cache that does not say."""
    try:
        return float(recorded_config(cache.file)["settle"]["equilibrium_tol"])
    except (KeyError, TypeError, ValueError):
        return float("nan")


def _rate(d: dict) -> str:
    """The settle rate, from the runs that recorded their time (a resumed run's poses over its own time only:
    the poses a run cut short settled are not divided by a time it never wrote). Retries' seconds are summed over
    the worker processes, so with several they can exceed the wall time: the solver-work share is the one to read."""
    poses, wall = d.get("settle_poses", d["poses"]), d["settle_wall_s"]
    if wall <= 0 or poses <= 0:
        return "settle time not recorded (the runs that settled these poses were cut short)"
    extra = f" ({poses} of {d['poses']} poses: the runs that recorded their time)" if poses != d["poses"] else ""
    return (f"settle {wall:.1f} s = {poses / wall:.2f} poses/s{extra}, retries {d['retry_wall_s']:.1f} s of worker "
            f"time")


def format_summary(s: dict) -> str:
    lines = ["", "== summary =="]
    for name, d in s["sets"].items():
        lines.append(f"set {name}: {d['poses']} poses, {d['ok']} ok, {d['converged']} converged, "
                     f"{d['failed']} failed")
        if d["retried"]:
            lines.append(f"  retried on the fallback ladder: {d['retried']}, recovered {d['recovered']}")
        for reason, count in sorted(d["reasons"].items(), key=lambda kv: -kv[1]):
            lines.append(f"  failed: {count} x {reason}")
        p, m = d["penetration_cm"], d["max_strain"]
        if np.isfinite(p[50]):
            lines.append(f"  penetration (cm, per-pose max): p50 {p[50]:.3f}  p95 {p[95]:.3f}  max {p[100]:.3f}")
            lines.append(f"  edge strain (per-pose max):     p50 {m[50]:.3f}  p95 {m[95]:.3f}  max {m[100]:.3f}; "
                         f"mean |strain| {d['mean_strain']:.4f}")
        else:
            lines.append("  penetration, edge strain: no pose ended with finite vertices")
        proj, depth = d.get("projected_vertices"), d.get("projected_depth_cm")
        if proj and proj[100] > 0:
            lines.append(f"  delivered mesh: vertices projected out of the body per pose p50 {proj[50]:.0f}  max "
                         f"{proj[100]:.0f}; deepest before the projection p50 {depth[50]:.3f}  max {depth[100]:.3f} cm")
        r, r99 = d["force_residual"], d["force_residual_p99"]
        lines.append(f"  equilibrium residual (net force / weight, ok poses): p90 vertex: median {r[50]:.3f}  "
                     f"worst {r[100]:.3f}; p99 vertex: median {r99[50]:.3f}")
        if np.isfinite(d.get("equilibrium_tol", float("nan"))):  # a cache without its config cannot say
            lines.append(f"  balanced by the residual test (under {d['equilibrium_tol']:g}): {d['balanced']} of "
                         f"{d['ok']} ok poses; the rest ended on the polish's frame cap or stall test")
        coarse = f", after {d['coarse_frames_mean']:.1f} on the coarse mesh" if d["coarse_frames_mean"] else ""
        lines.append(f"  frames per pose {d['frames_mean']:.1f} ({d['solver_steps_mean']:.0f} solver steps{coarse}); "
                     + _rate(d))
        work = d.get("work_per_pose", {})
        if work:
            total = sum(work.values())
            lines.append(f"  solver work per pose: {total:.3g} vertex-iterations ("
                         + ", ".join(f"{stage} {w:.3g}" for stage, w in work.items()) + ")"
                         + (f"; retries {100 * work['retries'] / total:.0f} % of it" if work.get("retries") else ""))
    if s.get("stream") is not None:
        # a short run's rate is lowered by its first wave and tail (idle worlds), not by the frame: this says which
        lines.append("main settle: " + StreamStats(**s["stream"]).describe())
    if "wall_s" in s:
        startup = s.get("startup_s", float("nan"))
        lines.append(f"total wall time {s['wall_s']:.1f} s" + (f" (start-up: inputs, rest drape, scene {startup:.1f} s)"
                                                                if np.isfinite(startup) else ""))
    for p in s.get("outputs", []):
        lines.append(f"wrote {p}")
    return "\n".join(lines)
