"""`clothgen train --learning-curve 250,500,1000 [--components 32,64,128]`: how many poses a garment needs. The
model is fitted on the first n poses of the training split (the same split and order for every n and K) and judged
on the same held-out sets as `train` (held-out random poses, held-out keyframes, the eval animation). Writes
learning_curve.md, .json and .png beside the training report."""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from poses.atomic import atomic_path, write_json_atomic, write_text_atomic

from pipeline.caches.hdf5 import CacheError, CacheReader
from pipeline.config import Config
from pipeline.errors import UserError
from pipeline.training.model import GarmentModel
from pipeline.training.labels import LEARNER_NAMES, method_label, repeat_scatter_line
from pipeline.training.train import (make_estimator, prepare, repeat_scatter_mm, report_path, resolve_components,
                                     summarize_errors, vertex_errors_mm, vertex_shares)

SHOWN = ("PCA reconstruction", "PCA + learner", "PCA + learner + NN", "PCA + learner + RBF detail")
TARGETS_MM = (5.0, 3.0)  # the pose counts the report estimates: issue 41's 5 mm milestone and its 3 mm goal


def poses_for_target(points: list[tuple[int, float, float]], target_mm: float) -> dict:
    """How many poses a learner needs for a mean error of `target_mm`, from (poses, mean error, PCA floor) points.

    The error is split in quadrature into the PCA floor (what K components can hold) and the learner's part,
    error^2 = floor^2 + learned^2, and the learned part is fitted as a power law of the pose count in log-log
    space (the issue 41 curves fall as n^-0.16 to n^-0.30). A target under the floor is out of reach at that K
    whatever the pose count. A measured point at or under the target is reported as measured; otherwise the
    count is the power law's, extrapolated past the largest set (`extrapolated`: how many times)."""
    pts = sorted(points)
    n = np.array([p[0] for p in pts], dtype=float)
    err = np.array([p[1] for p in pts], dtype=float)
    floor = float(pts[-1][2])  # the floor at the largest set (it still falls a little: the estimate leans long)
    out = {"target_mm": float(target_mm), "floor_mm": floor, "sizes": [int(x) for x in n], "poses": None}
    reached = [int(x) for x, e in zip(n, err, strict=True) if e <= target_mm]
    if reached:
        return {**out, "poses": reached[0], "how": "measured"}
    if len(pts) < 3:
        return {**out, "how": "too few sizes to fit (3 or more)"}
    learned = np.sqrt(np.maximum(err ** 2 - np.array([p[2] for p in pts]) ** 2, 1e-4))
    slope, intercept = np.polyfit(np.log(n), np.log(learned), 1)
    out["exponent"] = float(-slope)
    if slope >= 0:
        return {**out, "how": "the learned error does not fall with more poses"}
    if target_mm <= floor:
        return {**out, "how": f"under the PCA floor ({floor:.2f} mm): more components first"}
    need = float(np.exp((np.log(np.sqrt(target_mm ** 2 - floor ** 2)) - intercept) / slope))
    return {**out, "poses": int(np.ceil(need)), "how": "extrapolated", "extrapolated": need / n.max()}


def _targets(rows: list[dict]) -> list[dict]:
    """poses_for_target for each held-out set, K and target, on the learner's rows."""
    out = []
    for name in dict.fromkeys(s for r in rows for s in r["sets"]):
        for k in sorted({r["n_components"] for r in rows}):
            pts = [(r["poses"], r["sets"][name]["PCA + learner"]["mean"], r["sets"][name]["PCA reconstruction"]["mean"])
                   for r in rows if r["n_components"] == k and name in r["sets"]
                   and "PCA + learner" in r["sets"][name]]
            if pts:
                out += [{"set": name, "n_components": k, **poses_for_target(pts, t)} for t in TARGETS_MM]
    return out


def _target_line(t: dict) -> str:
    head = f"- {t['set']}, K = {t['n_components']}, {t['target_mm']:g} mm: "
    if t["how"] == "measured":
        return head + f"reached at {t['poses']} poses (measured)"
    fit = (f" (the learned part falls as n^-{t['exponent']:.2f} over {t['sizes'][0]}-{t['sizes'][-1]} poses)"
           if "exponent" in t else "")
    if t["how"] == "extrapolated":
        return head + (f"about {t['poses']:,} poses{fit}, extrapolated {t['extrapolated']:.1f}x past the largest "
                       f"set: a power law's guess, not a promise")
    return head + t["how"] + fit


def run_learning_curve(cfg: Config, sizes: tuple[int, ...], components: tuple[int, ...] | None = None,
                       out=None) -> dict:
    out = out or sys.stdout
    say = lambda m: print(m, file=out)
    folder = os.path.dirname(report_path(cfg)) or "."
    try:
        cache = CacheReader(cfg.train.data)
    except CacheError as exc:
        raise UserError(f"{exc} (run `make dataset` first)") from exc
    with cache:
        try:
            rows, n_train, skipped = _curve(cfg, cache, sizes, components, say)
            scatter = repeat_scatter_mm(cache)
        except CacheError as exc:  # damaged data found while reading it
            raise UserError(str(exc)) from exc
    result = {"data": cfg.train.data, "learner": cfg.train.learner, "train_poses": n_train, "rows": rows,
              "skipped_sizes": skipped, "repeat_scatter": scatter, "targets": _targets(rows)}
    paths = _write(result, folder)
    for p in paths:
        say(f"wrote {p}")
    return result


def _curve(cfg: Config, cache: CacheReader, sizes: tuple[int, ...], components: tuple[int, ...] | None,
           say) -> tuple[list[dict], int, list[int]]:
    data = prepare(cfg, cache, say)
    n_train = len(data.train_idx)
    order = np.random.default_rng(cfg.train.random_state + 7).permutation(n_train)  # one order for every n
    ks = tuple(components or (cfg.train.n_components,))
    usable = sorted({n for n in sizes if n <= n_train})
    skipped = sorted(set(sizes) - set(usable))
    if skipped:  # a cache cut short still gets the curve's end point: all the poses it has
        usable = sorted(set(usable) | {n_train})
        say(f"  note: sizes {', '.join(map(str, skipped))} exceed the {n_train} training poses: left out, the "
            f"curve ends at all {n_train}")
    rows = []
    shares = vertex_shares(cfg, data)
    for k_named in ks:
        for n in usable:
            k = resolve_components(k_named, n)  # 0 (auto): each size's own K, as `clothgen train` would pick
            if k >= n:
                say(f"  K = {k}, n = {n}: skipped (K must be below n)")
                continue
            idx = np.sort(data.train_idx[order[:n]])
            est = make_estimator(cfg, k, n, data)
            t0 = time.perf_counter()
            est.fit(cache.rotations("random")[idx],
                    lambda i0, i1, idx=idx: cache.deltas("random", idx[i0:i1]).astype(np.float64),
                    data.key_rot, data.key_del, vertex_shares=shares)
            model = GarmentModel(est, data.skinning)
            row = {"poses": n, "n_components": k, "learner": est.learner, "fit_s": time.perf_counter() - t0,
                   "explained_variance": float(est.explained_variance_ratio_.sum()), "sets": {}}
            for ev in data.eval_sets:
                if ev.name == "keyframes in the NN set":
                    continue
                row["sets"][ev.name] = summarize_errors(vertex_errors_mm(model, ev))
            rows.append(row)
            first = next(iter(row["sets"].values()))
            say(f"  K = {k:4d}, {n:5d} poses: {method_label('PCA + learner', est.learner)} "
                f"{first['PCA + learner']['mean']:.2f} mm, PCA floor "
                f"{first['PCA reconstruction']['mean']:.2f} mm (held-out random), fit {row['fit_s']:.1f} s")
    return rows, n_train, skipped


def _write(result: dict, folder: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(folder, exist_ok=True)
    rows = result["rows"]
    label = lambda m: method_label(m, result.get("learner", "mlp"))  # noqa: E731
    sets = list(dict.fromkeys(s for r in rows for s in r["sets"]))
    lines = ["# Learning curve", "", f"Cache `{result['data']}`, {result['train_poses']} training poses; each row is "
             f"fitted on the first n of them (one fixed order) and judged on the held-out sets. Mean vertex error, "
             f"mm (in brackets: share of vertices over 5 mm).", "",
             repeat_scatter_line(result.get("repeat_scatter")) + ".", ""]
    for name in sets:
        lines += [f"## {name}", "", "| K | poses | learner | " + " | ".join(label(m) for m in SHOWN) + " | fit s |",
                  "| --- | --- | --- |" + " --- |" * (len(SHOWN) + 1)]
        for r in rows:
            e = r["sets"].get(name)
            if e is None:
                continue
            cells = [f"{e[m]['mean']:.2f} ({100 * e[m]['over_5mm']:.0f} %)" if m in e else "-" for m in SHOWN]
            lines.append(f"| {r['n_components']} | {r['poses']} | {LEARNER_NAMES[r['learner']]} | " + " | ".join(cells)
                         + f" | {r['fit_s']:.1f} |")
        lines.append("")
    if result.get("targets"):
        intro = (f"The mean error of {label('PCA + learner')} split into the PCA floor and the learner's part (in "
                 "quadrature), the learner's part fitted as a power law of the poses:")
        lines += ["## Poses for a target", "", intro, "",
                  *(_target_line(t) for t in result["targets"]), ""]
    fig, axes = plt.subplots(1, max(1, len(sets)), figsize=(5 * max(1, len(sets)), 4), squeeze=False)
    for ax, name in zip(axes[0], sets):
        for k in sorted({r["n_components"] for r in rows}):
            rk = [r for r in rows if r["n_components"] == k and name in r["sets"]]
            n = [r["poses"] for r in rk]
            for m, style in (("PCA + learner", "-o"), ("PCA reconstruction", ":")):
                ax.plot(n, [r["sets"][name][m]["mean"] for r in rk], style, label=f"{label(m)}, K = {k}")
        ax.set_xscale("log")
        ax.set_xlabel("training poses")
        ax.set_ylabel("mean vertex error (mm)")
        ax.set_title(name, fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=6)
    fig.tight_layout()
    png = os.path.join(folder, "learning_curve.png")
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    lines += ["![learning curve](learning_curve.png)", ""]
    md = write_text_atomic(os.path.join(folder, "learning_curve.md"), "\n".join(lines))
    js = write_json_atomic(os.path.join(folder, "learning_curve.json"), result)
    return [md, js, png]
