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
from pipeline.training.labels import method_label, repeat_scatter_line
from pipeline.training.train import (make_estimator, prepare, repeat_scatter_mm, report_path, summarize_errors,
                                     vertex_errors_mm, vertex_shares)

SHOWN = ("PCA reconstruction", "PCA + learner", "PCA + learner + NN", "PCA + learner + RBF detail")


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
              "skipped_sizes": skipped, "repeat_scatter": scatter}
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
    for k in ks:
        for n in usable:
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
            row = {"poses": n, "n_components": k, "fit_s": time.perf_counter() - t0,
                   "explained_variance": float(est.explained_variance_ratio_.sum()), "sets": {}}
            for ev in data.eval_sets:
                if ev.name == "keyframes in the NN set":
                    continue
                row["sets"][ev.name] = summarize_errors(vertex_errors_mm(model, ev))
            rows.append(row)
            first = next(iter(row["sets"].values()))
            say(f"  K = {k:4d}, {n:5d} poses: {method_label('PCA + learner', cfg.train.learner)} "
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
        lines += [f"## {name}", "", "| K | poses | " + " | ".join(label(m) for m in SHOWN) + " | fit s |",
                  "| --- | --- |" + " --- |" * (len(SHOWN) + 1)]
        for r in rows:
            e = r["sets"].get(name)
            if e is None:
                continue
            cells = [f"{e[m]['mean']:.2f} ({100 * e[m]['over_5mm']:.0f} %)" if m in e else "-" for m in SHOWN]
            lines.append(f"| {r['n_components']} | {r['poses']} | " + " | ".join(cells) + f" | {r['fit_s']:.1f} |")
        lines.append("")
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
