"""The training report: out/train_report.md with error tables and PNG plots beside it."""

from __future__ import annotations

import os

import numpy as np

from poses.atomic import write_text_atomic

from pipeline.render import draw_mesh, frame_axes


def write_report(path: str, model, summary: dict, eval_sets, errors_by_set: dict) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.training.labels import method_label, repeat_scatter_line

    label = lambda m: method_label(m, model.estimator.learner)  # noqa: E731

    base = os.path.splitext(path)[0]
    img_dir = base + "_files"
    os.makedirs(img_dir, exist_ok=True)
    rel = os.path.basename(img_dir)
    images = {}

    # error by method
    fig, axes = plt.subplots(1, len(summary["sets"]), figsize=(5.5 * len(summary["sets"]), 4), squeeze=False)
    for ax, (name, r) in zip(axes[0], summary["sets"].items()):
        methods = list(r["errors_mm"])
        x = np.arange(len(methods))
        ax.bar(x - 0.2, [r["errors_mm"][m]["mean"] for m in methods], 0.4, label="mean")
        ax.bar(x + 0.2, [r["errors_mm"][m]["p95"] for m in methods], 0.4, label="p95")
        ax.set_xticks(x, [label(m) for m in methods], rotation=30, ha="right", fontsize=8)
        ax.set_ylabel("vertex error (mm)")
        ax.set_title(f"{name} ({r['poses']} poses)", fontsize=9)
        ax.legend(fontsize=8)
    fig.tight_layout()
    images["error_by_method"] = _save(fig, img_dir, "error_by_method.png")

    # explained variance
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ev = np.cumsum(model.estimator.explained_variance_ratio_)
    ax.plot(np.arange(1, len(ev) + 1), 100 * ev, marker=".")
    ax.set_xlabel("components")
    ax.set_ylabel("cumulative explained variance (%)")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    images["explained_variance"] = _save(fig, img_dir, "explained_variance.png")

    # heat maps on the garment: median and worst held-out pose of the best method
    held = eval_sets[0]
    errs = errors_by_set[held.name]
    best = "PCA + learner + NN" if "PCA + learner + NN" in errs else "PCA + learner"
    per_pose = errs[best].mean(axis=1)
    picks = {"median": int(np.argsort(per_pose)[len(per_pose) // 2]), "worst": int(per_pose.argmax())}
    vmax = float(np.percentile(errs[best], 99.5))
    for pick, i in picks.items():
        fig, axes = plt.subplots(1, 2, figsize=(8, 5))
        for ax, view in zip(axes, ("front", "back")):
            pc = draw_mesh(ax, held.vertices[i], model.skinning.faces, view, values=errs[best][i], cmap="inferno",
                           vmin=0.0, vmax=vmax)
            frame_axes(ax, held.vertices[i], view)
            ax.set_title(view, fontsize=9)
        fig.colorbar(pc, ax=axes, shrink=0.7, label="vertex error (mm)")
        fig.suptitle(f"{pick} held-out pose ({label(best)}): mean {per_pose[i]:.2f} mm, max "
                     f"{errs[best][i].max():.2f} mm", fontsize=10)
        images[f"heat_{pick}"] = _save(fig, img_dir, f"heat_{pick}.png")

    lines = ["# Training report", "",
             f"Cache `{summary['data']}`: {summary['usable']} usable random poses ({summary['failed']} failed, "
             f"excluded{'; ' + str(summary['unsettled']) + ' not settled yet' if summary.get('unsettled') else ''}); "
             f"{summary['train']} for training, {summary['test']} held out. Garment: {summary['vertices']} "
             f"vertices.", "",
             f"PCA: K = {summary['n_components']} components explain {100 * summary['explained_variance']:.2f} % of "
             f"the rest-space delta variance. Learner: {summary['learner']}. Nearest-neighbour set: "
             f"{summary['keyframes_nn']} keyframes. Fit time {summary['fit_s']:.1f} s.", "",
             "Vertex error against the simulation, world space, mm (PCA reconstruction is the floor the basis allows).",
             "", repeat_scatter_line(summary.get("repeat_scatter")) + ".", ""]
    for name, r in summary["sets"].items():
        lines += [f"## {name} ({r['poses']} poses)", "", "| method | mean | p95 | max | vertices > 5 mm |",
                  "| --- | --- | --- | --- | --- |"]
        for m, e in r["errors_mm"].items():
            lines.append(f"| {label(m)} | {e['mean']:.2f} | {e['p95']:.2f} | {e['max']:.2f} | "
                         f"{100 * e.get('over_5mm', float('nan')):.1f} % |")
        lines.append("")
    lines += ["## Inference cost (this CPU, median of 200 calls, per call)", "", "| step | microseconds |",
              "| --- | --- |"]
    lines += [f"| {k} | {v:.0f} |" for k, v in summary["inference_us"].items()]
    if summary.get("onnx_error"):
        lines += ["", f"The ONNX export failed: {summary['onnx_error']}."]
    lines += ["", "## Plots", "", f"![error by method]({rel}/{os.path.basename(images['error_by_method'])})", "",
              f"![explained variance]({rel}/{os.path.basename(images['explained_variance'])})", "",
              f"![median pose]({rel}/{os.path.basename(images['heat_median'])})", "",
              f"![worst pose]({rel}/{os.path.basename(images['heat_worst'])})", ""]
    return write_text_atomic(path, "\n".join(lines))


def _save(fig, directory: str, name: str) -> str:
    import matplotlib.pyplot as plt

    path = os.path.join(directory, name)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
