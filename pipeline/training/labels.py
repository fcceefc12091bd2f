"""How training results are named and printed: the methods' labels and the path-noise line.

The result keys are learner-neutral ("PCA + learner", ...): the same keys whichever learner made them, so a table,
a learning curve or a script reads any model's results; `method_label` prints the learner's own name.
"""

from __future__ import annotations

# train.learner; "auto" names no learner of its own (a learning curve's rows say which one it picked at each size)
LEARNER_NAMES = {"mlp": "MLP", "kernel_ridge": "kernel ridge", "neural_morph": "neural morph", "auto": "learner"}


def method_label(method: str, learner: str) -> str:
    """A method's name as tables and plots print it: "PCA + learner + NN" -> "PCA + kernel ridge + NN"; a neural
    morph model's targets are learned, not PCA's: "neural morph + NN"."""
    if learner == "neural_morph":
        method = method.replace("PCA + learner", "learner")
    return method.replace("learner", LEARNER_NAMES.get(learner, learner))


def repeat_scatter_line(r: dict | None) -> str:
    """One line on the data's path noise for the summary and the report."""
    if r is None:
        return "path noise: not measured (no repeat set; poses.repeat_count)"
    if not r["pairs"]:
        return "path noise: no repeated pose settled ok twice"
    return (f"path noise: {r['pairs']} poses settled twice end {r['mean_mm']:.2f} mm apart (mean per vertex; p95 "
            f"{r['p95_mm']:.2f}, max {r['max_mm']:.2f}): no model can be judged below about {r['floor_mm']:.2f} mm")
