"""`clothgen train`: fit the nearest-neighbour model on a cache, evaluate it on held-out poses, write the report."""

from __future__ import annotations

import copy
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from pipeline.caches.hdf5 import CacheError, CacheReader
from pipeline.config import Config, recorded_config
from pipeline.errors import UserError
from pipeline.outputs import check_output_file
from pipeline.training.labels import LEARNER_NAMES, method_label, repeat_scatter_line  # noqa: F401  (re-exported)
from pipeline.training.model import GarmentModel, NearestNeighborDeformer, SkinningData



@dataclass
class EvalSet:
    name: str
    rotations: np.ndarray  # (n, J, 4)
    vertices: np.ndarray  # (n, V, 3) simulated, world, cm
    deltas: np.ndarray  # (n, V, 3) simulated, rest space


def _split(n: int, fraction: float, seed: int, minimum: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic (train, test) index split, both sorted."""
    perm = np.random.default_rng(seed).permutation(n)
    n_test = min(n - 1, max(minimum, int(round(fraction * n)))) if fraction > 0 else 0
    return np.sort(perm[n_test:]), np.sort(perm[:n_test])


def vertex_errors_mm(model: GarmentModel, ev: EvalSet) -> dict[str, np.ndarray]:
    """Per method, per pose and vertex: |predicted - simulated| in mm (world space)."""
    out: dict[str, np.ndarray] = {}
    n, v = ev.vertices.shape[:2]
    flat = ev.deltas.reshape(n, -1)
    e = model.estimator
    cases = {
        "LBS only": np.zeros_like(ev.deltas),
        "mean delta": np.broadcast_to(e.mean_.reshape(1, v, 3), ev.deltas.shape),
        "PCA reconstruction": e.reconstruct_flat(flat).reshape(n, v, 3),
        "PCA + learner": e.predict(ev.rotations, use_nn=False),
    }
    if len(e.keys_):  # both ways of blending keyframe residuals, whichever train.detail the model uses
        for label, detail in (("PCA + learner + NN", "nearest"), ("PCA + learner + RBF detail", "rbf")):
            cases[label] = _with_detail(e, detail).predict(ev.rotations, use_nn=True)
    for name, d in cases.items():
        out[name] = 10.0 * np.linalg.norm(model.pose(ev.rotations, d) - ev.vertices, axis=2)
    return out


def _with_detail(e, detail: str):
    """The fitted estimator, or a shallow copy of it that blends keyframe residuals the other way."""
    if e.detail == detail:
        return e
    other = copy.copy(e)
    other.detail = detail
    return other


def summarize_errors(errors: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Per method: mean / p95 / max vertex error (mm) and the share of vertices over 5 mm."""
    return {k: {"mean": float(e.mean()), "p95": float(np.percentile(e, 95)), "max": float(e.max()),
                "over_5mm": float(np.mean(e > 5.0))} for k, e in errors.items()}


def inference_cost_us(model: GarmentModel, rotations: np.ndarray, onnx_path: str | None = None,
                      calls: int = 200) -> dict[str, float]:
    """Median wall time on this CPU, in microseconds, of one frame and of a batch of 64 (per call): numpy deltas
    (MLP + PCA + NN), numpy deltas + LBS, and the ONNX low-frequency graph (onnxruntime) when it is there."""
    e = model.estimator
    fns = {}
    for n in (1, 64):
        q = rotations[np.arange(n) % len(rotations)]
        frames = f"{n} frame{'s' if n > 1 else ''}"
        fns[f"deltas ({LEARNER_NAMES[e.learner]} + PCA + NN), numpy, {frames}"] = lambda q=q: e.predict(q)
        fns[f"deltas + LBS, numpy, {frames}"] = lambda q=q: model.predict(q)
    if onnx_path is not None:
        try:
            import onnxruntime as ort

            sess = ort.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
            for n in (1, 64):
                x = e.pose_features(rotations[np.arange(n) % len(rotations)]).astype(np.float32)
                fns[f"low-frequency deltas, ONNX Runtime, {n} frame{'s' if n > 1 else ''}"] = \
                    lambda x=x: sess.run(None, {"features": x})
        except ImportError:
            pass
    out = {}
    for name, fn in fns.items():
        fn()
        t = []
        for _ in range(calls):
            t0 = time.perf_counter()
            fn()
            t.append(time.perf_counter() - t0)
        out[name] = 1e6 * float(np.median(t))
    return out


def _read_set(cache: CacheReader, name: str, idx: np.ndarray) -> EvalSet:
    return EvalSet(name, cache.rotations(name)[idx], cache.vertices(name, idx).astype(np.float64),
                   cache.deltas(name, idx).astype(np.float64))


def report_path(cfg: Config) -> str:
    """train.report, or train_report.md beside the model."""
    t = cfg.train
    return t.report or os.path.join(os.path.dirname(t.out) or ".", "train_report.md")


def run_train(cfg: Config, out=None) -> dict:
    out = out or sys.stdout  # looked up per call: the caller may have replaced sys.stdout since import
    t = cfg.train
    report = report_path(cfg)
    check_output_file(t.out, "model file (train.out)")
    check_output_file(report, "training report (train.report)")
    if t.onnx:
        check_output_file(os.path.splitext(t.out)[0] + ".onnx", "ONNX model")
    try:
        cache = CacheReader(t.data)
    except CacheError as exc:
        raise UserError(f"{exc} (run `make dataset` first)") from exc
    with cache:
        try:
            return _train(cfg, cache, out)
        except CacheError as exc:  # damaged data found while reading it
            raise UserError(str(exc)) from exc


@dataclass
class TrainingData:
    """What a fit needs and what it is judged on, read from a cache: the split of the usable random poses, the
    keyframes of the nearest-neighbour set, and the evaluation sets (held-out random poses, held-out keyframes,
    the keyframes in the NN set, and the eval animation)."""

    train_idx: np.ndarray  # rows of the random set used for fitting
    test_idx: np.ndarray  # rows held out
    failed: int  # random poses excluded: settled but not ok
    unsettled: int  # random poses of an unfinished (.partial) cache not settled yet: neither used nor failed
    key_rot: np.ndarray | None  # (M, J, 4) keyframes of the NN set
    key_del: np.ndarray | None  # (M, V, 3)
    eval_sets: list[EvalSet]
    skinning: SkinningData
    joints: list[str]
    vertices: int


def _excluded(status: dict, usable: np.ndarray) -> str:
    """'N failed, excluded' (+ the poses an unfinished cache has not settled yet, which did not fail)."""
    unsettled = int((~status["done"].astype(bool)).sum())
    failed = len(status["ok"]) - len(usable) - unsettled
    return f"{failed} failed, excluded" + (f"; {unsettled} not settled yet" if unsettled else "")


def prepare(cfg: Config, cache: CacheReader, say=lambda m: None) -> TrainingData:
    t = cfg.train
    if "random" not in cache.set_names:
        raise UserError(f"{t.data}: the cache has no random pose set")
    st = cache.static()
    status = cache.status("random")
    done = status["done"].astype(bool)
    ok = np.flatnonzero(status["ok"].astype(bool) & done)
    failed = int(done.sum()) - len(ok)
    unsettled = int((~done).sum())
    if len(ok) == 0:
        raise UserError(f"{t.data}: no converged poses in the random set (all {failed} failed)")
    if len(ok) < 5:
        raise UserError(f"{t.data}: only {len(ok)} usable poses; training needs at least 5")
    say(f"clothgen train: {t.data}: {len(ok)} usable random poses ({failed} failed, excluded"
        + (f"; {unsettled} not settled yet" if unsettled else "") + f"), {len(st.rest_vertices)} vertices")
    tr, te = _split(len(ok), t.test_fraction, t.random_state)
    train_idx, test_idx = ok[tr], ok[te]
    made_with = recorded_config(cache.attrs().get("config", "{}"), t.data)
    key_rot = key_del = None
    eval_sets = [_read_set(cache, "random", test_idx)]
    eval_sets[0].name = "held-out random poses"
    if "keyframes" in cache.set_names:
        kst = cache.status("keyframes")
        kok = np.flatnonzero(kst["ok"].astype(bool) & kst["done"].astype(bool))
        say(f"  keyframes: {len(kok)} usable ({_excluded(kst, kok)})")
        if len(kok):
            nn_i, out_i = _split(len(kok), t.keyframe_test_fraction, t.random_state + 1, minimum=0)
            if len(kok) < 2:
                nn_i, out_i = np.arange(len(kok)), np.zeros(0, dtype=np.int64)
            key_rot = cache.rotations("keyframes")[kok[nn_i]]
            key_del = cache.deltas("keyframes", kok[nn_i]).astype(np.float64)
            if len(out_i):
                held = _read_set(cache, "keyframes", kok[out_i])
                held.name = "held-out keyframes"
                eval_sets.append(held)
            seen = _read_set(cache, "keyframes", kok[nn_i])
            seen.name = "keyframes in the NN set"
            eval_sets.append(seen)
    if "eval" in cache.set_names:  # frames of an animation the keyframes did not come from: never seen in any form
        est = cache.status("eval")
        eok = np.flatnonzero(est["ok"].astype(bool) & est["done"].astype(bool))
        say(f"  eval animation: {len(eok)} usable frames ({_excluded(est, eok)})")
        if len(eok):
            ev = _read_set(cache, "eval", eok)
            ev.name = "eval animation (never seen)"
            eval_sets.append(ev)
    skinning = SkinningData(st.rest_vertices, st.skin_indices, st.skin_weights, st.tpose_joints, st.bind_rotations,
                            st.faces)
    return TrainingData(train_idx, test_idx, failed, unsettled, key_rot, key_del, eval_sets, skinning,
                        list(t.joints or made_with.poses.joints), len(st.rest_vertices))


def repeat_scatter_mm(cache: CacheReader) -> dict | None:
    """How far the same pose settles apart when simulated twice (the cache's `repeat` set against the random poses
    it repeats; world space, mm, mean per vertex): the path noise of the data. A model judged against one of the two
    settles cannot be expected to do better than about scatter / sqrt(2). None without a repeat set."""
    if "repeat" not in cache.set_names:
        return None
    rst, st = cache.status("repeat"), cache.status("random")
    idx = cache.per_pose("repeat", "random_index").astype(np.int64)
    both = np.flatnonzero(rst["ok"].astype(bool) & rst["done"].astype(bool)
                          & st["ok"].astype(bool)[idx] & st["done"].astype(bool)[idx])
    if len(both) == 0:
        return {"pairs": 0}
    orig = idx[both]  # h5py reads rows only in increasing order: read sorted, then line the two up
    order = np.argsort(orig)
    first = cache.vertices("random", orig[order])[np.argsort(order)].astype(np.float64)
    d = 10.0 * np.linalg.norm(cache.vertices("repeat", both).astype(np.float64) - first, axis=-1).mean(axis=1)
    return {"pairs": int(len(both)), "mean_mm": float(d.mean()), "p95_mm": float(np.percentile(d, 95)),
            "max_mm": float(d.max()), "floor_mm": float(d.mean() / np.sqrt(2.0))}


# train.learner = auto: kernel ridge below this many training poses, the neural morph from it. clothgen train's own
# learning curve on an H100-settled 5000-pose set of the full shirt (K = 128, 2026-12-24; held-out random, mean):
# kernel ridge 10.41 / 9.31 / 8.77 / 8.33 mm at 1000 / 2000 / 3000 / 4491 poses, the neural morph (512 x 512,
# morph_alpha 3) 10.83 / 9.53 / 8.47 / 7.81; they cross near 2400 (docs/benchmarks/neural_morph.md)
AUTO_NEURAL_MORPH_FROM = 2500
# train.hidden_layers = [] : each learner's own widths (the neural morph's measured with it; the MLP's since 2026-12)
LEARNER_HIDDEN_LAYERS = {"mlp": (256, 256), "neural_morph": (512, 512), "kernel_ridge": ()}


# train.n_components = 0 (auto): 128 below this many training poses, 256 from it. The default's neural morph in the
# span of a K = 256 PCA export (held-out random / unseen animation, RMS mm; docs/benchmarks/neural_morph.md,
# sessions 60-61): K = 128 against 256, 9.68 / 8.47 and 9.79 / 8.60 at 4000 poses, 8.36 / 7.77 and 8.12 / 7.54 at
# 8980, 7.70 / 7.39 and 7.52 / 7.20 at 17 958; they cross near 5200
AUTO_COMPONENTS_LARGE_FROM = 6000
AUTO_COMPONENTS = (128, 256)  # below AUTO_COMPONENTS_LARGE_FROM training poses, from it


def resolve_components(n_components: int, n_train: int) -> int:
    """The PCA size train.n_components names, with 0 (auto) decided by the training poses."""
    if n_components:
        return n_components
    return AUTO_COMPONENTS[n_train >= AUTO_COMPONENTS_LARGE_FROM]


def resolve_learner(learner: str, n_train: int) -> str:
    """The learner train.learner names, with `auto` decided by the training poses (AUTO_NEURAL_MORPH_FROM)."""
    if learner != "auto":
        return learner
    return "neural_morph" if n_train >= AUTO_NEURAL_MORPH_FROM else "kernel_ridge"


def make_estimator(cfg: Config, n_components: int, n_train: int, data: TrainingData) -> NearestNeighborDeformer:
    """The [train] estimator for `n_train` poses: the learner `auto` picks at that size, with its own widths where
    train.hidden_layers is empty; IncrementalPCA when their deltas would pass train.memory_mb."""
    t = cfg.train
    learner = resolve_learner(t.learner, n_train)
    hidden = tuple(t.hidden_layers) or LEARNER_HIDDEN_LAYERS[learner]
    incremental = n_train * 3 * data.vertices * 8 > t.memory_mb * 2**20
    return NearestNeighborDeformer(**{**t.estimator_params(), "n_components": n_components, "learner": learner,
                                      "hidden_layers": hidden, "joints": tuple(data.joints)},
                                   incremental_pca_batch=max(4 * n_components, 256) if incremental else 0)


def vertex_shares(cfg: Config, data: TrainingData) -> dict[str, np.ndarray] | None:
    """The garment's region shares for train.regions = bone_groups (None otherwise)."""
    if cfg.train.regions == "none":
        return None
    from pipeline.training.regions import region_shares

    return region_shares(data.skinning.skin_indices, data.skinning.skin_weights, data.joints)


def _train(cfg: Config, cache: CacheReader, out) -> dict:
    t = cfg.train
    report = report_path(cfg)
    say = lambda m: print(m, file=out)
    data = prepare(cfg, cache, say)
    train_idx, test_idx, eval_sets = data.train_idx, data.test_idx, data.eval_sets
    key_rot, key_del, skinning, v, failed = data.key_rot, data.key_del, data.skinning, data.vertices, data.failed
    ok = np.concatenate([train_idx, test_idx])
    k = resolve_components(t.n_components, len(train_idx))
    named = f"{k}" if t.n_components else f"auto ({k})"
    if k >= len(train_idx):
        mode = str(cache.attrs().get("mode", ""))
        if mode != "preview":
            raise UserError(f"{t.data}: train.n_components = {named} needs more than the {len(train_idx)} training "
                            f"poses; lower train.n_components or simulate more poses")
        k = max(1, len(train_idx) - 1)
        say(f"  note: preview cache: n_components lowered from {named} to {k} (training poses: {len(train_idx)})")
    estimator = make_estimator(cfg, k, len(train_idx), data)
    incremental = estimator.incremental_pca_batch > 0
    rot_train = cache.rotations("random")[train_idx]
    reader = lambda i0, i1: cache.deltas("random", train_idx[i0:i1]).astype(np.float64)
    net = f"{'x'.join(map(str, estimator.hidden_layers))} {t.activation}"
    learner = {"kernel_ridge": "kernel ridge (RBF)", "mlp": f"MLP {net}",
               "neural_morph": f"neural morph: MLP {net} -> learned morph targets"}[estimator.learner]
    if t.learner == "auto":
        learner += (f"; train.learner = auto: {'at least' if estimator.learner == 'neural_morph' else 'fewer than'} "
                    f"{AUTO_NEURAL_MORPH_FROM} training poses")
    if not t.n_components:
        large = len(train_idx) >= AUTO_COMPONENTS_LARGE_FROM
        learner += (f"; train.n_components = auto: K = {k}, {'at least' if large else 'fewer than'} "
                    f"{AUTO_COMPONENTS_LARGE_FROM} training poses")
    say(f"  training on {len(train_idx)} poses ({'IncrementalPCA' if incremental else 'PCA'}, K = {k}, {learner}); "
        f"evaluating on {len(test_idx)} held-out poses")
    t0 = time.perf_counter()
    try:
        estimator.fit(rot_train, reader, key_rot, key_del, log=lambda m: say("  " + m),
                      vertex_shares=vertex_shares(cfg, data))
    except ValueError as exc:
        raise UserError(f"{cfg.source}: {exc}") from exc
    fit_s = time.perf_counter() - t0
    model = GarmentModel(estimator, skinning)
    model.save(t.out)  # first: nothing after the fit may lose it
    outputs = [t.out]
    onnx_path, onnx_error = os.path.splitext(t.out)[0] + ".onnx", ""
    if t.onnx:
        try:
            from pipeline.training.onnx_export import export_onnx

            export_onnx(estimator, onnx_path)
            outputs.append(onnx_path)
        except Exception as exc:  # a missing skl2onnx / onnx, or a converter error: the model is already saved
            onnx_error = f"{type(exc).__name__}: {exc}"
            say(f"  note: the ONNX export failed ({onnx_error}); {t.out} and the report are written")
    results = {}
    errors_by_set = {}
    for ev in eval_sets:
        errs = vertex_errors_mm(model, ev)
        errors_by_set[ev.name] = errs
        results[ev.name] = {"poses": len(ev.rotations), "errors_mm": summarize_errors(errs)}
    cost = inference_cost_us(model, rot_train, onnx_path if onnx_path in outputs else None)
    summary = {"data": t.data, "usable": int(len(ok)), "failed": int(failed), "unsettled": data.unsettled, "train": int(len(train_idx)),
               "test": int(len(test_idx)), "n_components": k, "vertices": v,
               "explained_variance": float(estimator.explained_variance_ratio_.sum()), "fit_s": fit_s,
               "mlp_epochs": estimator.mlp_iterations_, "keyframes_nn": int(len(estimator.keys_)), "sets": results,
               "inference_us": cost, "outputs": outputs, "onnx_error": onnx_error,
               "repeat_scatter": repeat_scatter_mm(cache), "learner": learner_summary(estimator),
               "learner_kind": estimator.learner}
    from pipeline.training.report import write_report

    summary["outputs"].append(write_report(report, model, summary, eval_sets, errors_by_set))
    say(format_train_summary(summary))
    return summary


def learner_summary(e) -> str:
    """What maps the pose to the coefficients (the results keyed "PCA + learner" are this learner's)."""
    weights = ("" if e.joint_relevance == "none" else "; joint weights " + ", ".join(
        f"{j} {w:.2f}" for j, w in zip(e.joints, e.joint_weights_)))
    if e.learner == "kernel_ridge":
        return f"kernel ridge, RBF gamma {e.kr_gamma_:.4g}, alpha {e.kr_alpha_:g} (5-fold CV){weights}"
    nets = max(1, len(e.region_info_))  # regions: one MLP each, stored as one block-diagonal MLP
    widths = "x".join(str(w.shape[1] // nets) for w in e.weights_[:-1])
    text = (f"{f'{nets} MLPs (one per region), each' if nets > 1 else 'MLP'} {widths} {e.activation}, "
            f"{e.mlp_iterations_} epochs{weights}")
    if e.learner == "neural_morph":
        m = e.morph_info_
        text = (f"neural morph ({'local mode: ' if nets > 1 else 'global mode: '}{text}; morph targets learned "
                f"with it in {m.get('span_rank', '?')} principal directions, epoch {m.get('best_epoch', '?')} kept "
                f"by validation, trained on {m.get('device', '?')})")
    return text


def format_train_summary(s: dict) -> str:
    lines = ["", "== training summary ==",
             f"{s['train']} training poses, {s['test']} held out, {s['failed']} failed poses excluded"
             + (f" ({s['unsettled']} not settled yet: an unfinished cache)" if s.get("unsettled") else "") + "; "
             f"K = {s['n_components']} components explain {100 * s['explained_variance']:.2f} %; "
             f"fit {s['fit_s']:.1f} s ({s['learner']}); {s['keyframes_nn']} keyframes in the NN set"]
    for name, r in s["sets"].items():
        lines.append(f"{name} ({r['poses']} poses), vertex error mm:   mean     p95     max   > 5 mm")
        for method, e in r["errors_mm"].items():
            lines.append(f"  {method_label(method, s['learner_kind']):<31}        {e['mean']:7.2f} {e['p95']:7.2f} "
                         f"{e['max']:7.2f} {100 * e['over_5mm']:6.1f} %")
    lines.append(repeat_scatter_line(s.get("repeat_scatter")))
    lines.append(f"inference on this CPU ({s['vertices']} vertices): "
                 + ", ".join(f"{k} {v:.0f} us" for k, v in s["inference_us"].items()))
    if s.get("onnx_error"):
        lines.append(f"ONNX export failed: {s['onnx_error']}")
    lines += [f"wrote {p}" for p in s["outputs"]]
    return "\n".join(lines)
