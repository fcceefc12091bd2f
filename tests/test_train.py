"""Training on a synthetic cache with known low-rank deltas plus keyframe-only detail."""

import io

import numpy as np
import pytest

from pipeline.caches.hdf5 import STATUS_FIELDS, CacheWriter, StaticData
from pipeline.config import load_config
from pipeline.errors import UserError
from pipeline.training.model import load_model
from pipeline.training.train import run_train
from poses.sampler import sample_poses
from sim.character import Character
from sim.skinning import SkinWeights, compute_skin_weights, lbs

from meshes import grid_mesh

JOINTS = ["spine2", "left_shoulder", "right_shoulder", "left_elbow"]


def _feature(q):
    from poses import rotations as rot
    from poses.skeleton import JOINT_INDEX

    return np.concatenate([rot.to_6d(q[:, JOINT_INDEX[j]]) for j in JOINTS], axis=1)


def make_cache(path, n_random=800, n_keys=12, mode="production", ok=True, seed=0, n_eval=0, file_order=None,
               half_width=12.0, local=False, n_repeat=0):
    """A synthetic cache; `file_order` = (source_index, source_faces) records a garment file's numbering;
    `n_repeat` random poses again as the set "repeat", each settled 3 mm off (x) and the first one failed."""
    rng = np.random.default_rng(seed)
    ch = Character()
    rest, faces = grid_mesh(8, x=(-half_width, half_width), y=(105.0, 135.0), z=6.5)
    v = len(rest)
    skin = compute_skin_weights(rest, faces, ch)
    basis = np.linalg.qr(rng.normal(size=(3 * v, 3)))[0].T * 40.0  # three orthogonal shapes, cm scale
    mix = rng.normal(size=(6 * len(JOINTS), 3)) * 0.4

    def deltas_for(q):
        c = _feature(q) @ mix
        return (0.3 + c @ basis).reshape(len(q), v, 3)

    if local:  # each region's vertices moved only by the region's own joints (what the per-region model assumes)
        from pipeline.training.regions import region_joints, region_shares

        shares = region_shares(skin.indices, skin.weights, JOINTS)
        parts = [(np.repeat(sh, 3), region_joints(g, JOINTS) if g != "torso" else ["spine2"],
                  np.linalg.qr(rng.normal(size=(3 * v, 2)))[0].T * 40.0) for g, sh in shares.items()]
        mixes = [rng.normal(size=(6 * len(js), 2)) * 0.4 for _w, js, _b in parts]

        def deltas_for(q):  # noqa: F811
            from poses import rotations as rot
            from poses.skeleton import JOINT_INDEX

            out = 0.3
            for (w, js, b), m in zip(parts, mixes):
                f = np.concatenate([rot.to_6d(q[:, JOINT_INDEX[j]]) for j in js], axis=1)
                out = out + w * ((f @ m) @ b)
            return out.reshape(len(q), v, 3)

    rand, _ = sample_poses(n_random, seed, JOINTS, ch.bind_rotations)
    keys, _ = sample_poses(n_keys, seed + 1, JOINTS, ch.bind_rotations)
    kd = deltas_for(keys.rotations) + rng.normal(0, 0.5, (n_keys, v, 3))  # keyframe-only detail
    st = StaticData("grid", "synthetic", rest, rest, faces, skin.indices, skin.weights, ch.joint_names, ch.parents,
                    ch.tpose_joints, ch.bind_rotations, ch.fk(ch.bind_rotations).matrix,
                    tuple(c.name for c in ch.proxies), *ch.proxy_arrays()[:1], *ch.proxy_arrays()[1:],
                    np.ones(len(ch.proxies), bool), {"converged": True}, *(file_order or (None, None)))
    w = CacheWriter(str(path), "synthetic", {"mode": mode, "config": {"poses": {"joints": JOINTS}}}, st)
    sets = [("random", rand, deltas_for(rand.rotations)), ("keyframes", keys, kd)]
    if n_eval:  # poses of another distribution: a stand-in for frames of an unseen animation
        ev, _ = sample_poses(n_eval, seed + 2, JOINTS, ch.bind_rotations, distribution="gaussian", sigma=0.3)
        sets.append(("eval", ev, deltas_for(ev.rotations)))
    for name, ps, d in sets:
        w.create_set(name, ps.rotations, {})
        verts = lbs(rest[None] + d, SkinWeights(skin.indices, skin.weights), ch.skinning_matrices(ps.rotations))
        n = len(ps)
        status = {k: np.zeros(n, dtype=t) for k, t in STATUS_FIELDS.items() if k != "done"}
        status["ok"][:] = ok
        status["converged"][:] = ok
        w.write_poses(name, np.arange(n), verts, d, status, [""] * n)
    if n_repeat:
        from pipeline.dataset.inputs import repeat_pose_set

        rep = repeat_pose_set(rand, n_repeat)
        idx = rep.per_pose["random_index"]
        w.create_set("repeat", rep.rotations, {}, rep.per_pose)
        d = deltas_for(rand.rotations)[idx]
        verts = lbs(rest[None] + d, SkinWeights(skin.indices, skin.weights), ch.skinning_matrices(rep.rotations))
        status = {k: np.zeros(len(idx), dtype=t) for k, t in STATUS_FIELDS.items() if k != "done"}
        status["ok"][:] = ok
        status["ok"][0] = False
        w.write_poses("repeat", np.arange(len(idx)), verts + np.array([0.3, 0.0, 0.0]), d, status,
                      ["explode"] + [""] * (len(idx) - 1))
    w.finish()


def _cfg(tmp_path, *extra):
    return load_config(None, [f"train.data='{tmp_path}/c.h5'", f"train.out='{tmp_path}/model.npz'",
                              f"train.report='{tmp_path}/report.md'", "train.n_components=3",
                              "train.hidden_layers=[64, 64]", "train.max_iter=3000", *extra])


def train_keeping_the_model(cfg):
    """run_train, and the GarmentModel it held in memory when it saved it: what a round trip is compared with."""
    from pipeline.training.model import GarmentModel

    saved = []
    real = GarmentModel.save
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(GarmentModel, "save", lambda self, path: (saved.append(self), real(self, path))[1])
        summary = run_train(cfg)
    assert len(saved) == 1
    return summary, saved[0]


IN_MEMORY = {}  # fixture name -> the model run_train held in memory


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("train")
    make_cache(tmp / "c.h5", n_random=400, n_eval=20, n_repeat=6)
    summary, IN_MEMORY["trained"] = train_keeping_the_model(_cfg(tmp))
    return tmp, summary


@pytest.fixture(scope="module")
def trained_mlp(tmp_path_factory):
    """The MLP learner (train.learner = mlp), whose ONNX graph skl2onnx writes."""
    tmp = tmp_path_factory.mktemp("train_mlp")
    make_cache(tmp / "c.h5", n_random=400)
    summary, IN_MEMORY["trained_mlp"] = train_keeping_the_model(
        _cfg(tmp, "train.learner='mlp'", "train.features='local_6d'", "train.joint_relevance='none'"))
    return tmp, summary


def test_recovers_the_low_rank_part(trained):
    _, s = trained
    r = s["sets"]["held-out random poses"]["errors_mm"]
    assert r["PCA reconstruction"]["mean"] < 0.05  # exactly rank 3
    assert s["explained_variance"] > 0.9999
    # the smooth map learned from 360 training poses: 6.9 % of the mean delta's error (a learner that learned
    # nothing stays near 100 %)
    assert r["PCA + learner"]["mean"] < 0.1 * r["mean delta"]["mean"]
    assert r["PCA + learner"]["mean"] < 0.05 * r["LBS only"]["mean"]


def test_nearest_neighbours_cut_the_keyframe_error(trained):
    _, s = trained
    k = s["sets"]["keyframes in the NN set"]["errors_mm"]
    assert k["PCA + learner + NN"]["mean"] < 0.05 * k["PCA + learner"]["mean"]
    assert s["keyframes_nn"] >= 8


def test_report_and_exports(trained):
    tmp, s = trained
    text = (tmp / "report.md").read_text()
    for word in ("LBS only", "PCA + kernel ridge + NN", "Inference cost", "heat_worst.png", "explained_variance.png"):
        assert word in text
    assert (tmp / "report_files" / "heat_median.png").stat().st_size > 5000
    assert s["inference_us"]["deltas (kernel ridge + PCA + NN), numpy, 1 frame"] > 0
    assert "low-frequency deltas, ONNX Runtime, 64 frames" in s["inference_us"]
    assert "vertices > 5 mm" in text


def test_path_noise_of_the_repeat_set_is_reported(trained):
    """The repeat set against the random poses it repeats: the pairs both ok, their distance in mm."""
    from pipeline.training.train import repeat_scatter_line

    tmp, s = trained
    r = s["repeat_scatter"]
    assert r["pairs"] == 5  # the failed repeat is left out
    assert r["mean_mm"] == pytest.approx(3.0, abs=1e-3) and r["max_mm"] == pytest.approx(3.0, abs=1e-3)
    assert r["floor_mm"] == pytest.approx(3.0 / np.sqrt(2.0), abs=1e-3)
    assert "5 poses settled twice end 3.00 mm apart" in (tmp / "report.md").read_text()
    assert "not measured" in repeat_scatter_line(None)


def test_repeat_set_is_the_first_random_poses_in_reverse():
    from pipeline.dataset.inputs import repeat_pose_set
    from poses.poseset import PoseSet

    ps = PoseSet(rotations=np.random.default_rng(0).normal(size=(10, 3, 4)))
    rep = repeat_pose_set(ps, 4)
    assert rep.per_pose["random_index"].tolist() == [3, 2, 1, 0]
    assert np.array_equal(rep.rotations, ps.rotations[[3, 2, 1, 0]])
    assert len(repeat_pose_set(ps, 50)) == 10 and repeat_pose_set(ps, 0) is None


@pytest.mark.parametrize("fixture", ["trained", "trained_mlp"])
def test_save_load_round_trip_and_onnx(fixture, request):
    import onnxruntime as ort

    tmp, s = request.getfixturevalue(fixture)
    assert s["learner"].startswith("kernel ridge" if fixture == "trained" else "MLP")
    model = load_model(str(tmp / "model.npz"))
    in_memory = IN_MEMORY[fixture]
    ps, _ = sample_poses(7, 99, JOINTS, Character().bind_rotations)
    # the saved model predicts what the trained one did (vertices and the deltas with and without the keyframes):
    # fails when save or load drops or rounds an array, or rebuilds a derived one differently
    np.testing.assert_array_equal(model.predict(ps.rotations), in_memory.predict(ps.rotations))
    for nn in (True, False):
        np.testing.assert_array_equal(model.estimator.predict(ps.rotations, use_nn=nn),
                                      in_memory.estimator.predict(ps.rotations, use_nn=nn))
    from pipeline.training.onnx_export import export_onnx

    export_onnx(model.estimator, str(tmp_path_onnx := tmp / "from_saved.onnx"))  # a saved model exports too
    e = model.estimator
    feats = e.pose_features(ps.rotations).astype(np.float32)
    want = e.predict(ps.rotations, use_nn=False).reshape(len(feats), -1)
    for path in (tmp / "model.onnx", tmp_path_onnx):
        coeffs, low = ort.InferenceSession(str(path)).run(None, {"features": feats})
        c = e.predict_coeffs(ps.rotations)
        assert np.abs(coeffs - c).max() < 1e-4 * np.abs(c).max()  # float32 against float64
        assert np.abs(low - want).max() < 1e-3 * np.abs(want).max()


def test_the_deformer_is_a_scikit_learn_estimator(trained):
    from sklearn.base import clone
    from sklearn.exceptions import NotFittedError
    from sklearn.utils import estimator_checks as ec

    from pipeline.training.model import NearestNeighborDeformer

    tmp, _ = trained
    fitted = load_model(str(tmp / "model.npz")).estimator
    copy = clone(fitted)  # parameters only: unfitted
    assert copy.get_params() == fitted.get_params() and not copy.__sklearn_is_fitted__()
    with pytest.raises(NotFittedError):
        copy.predict(np.zeros((1, 24, 4)))
    copy.set_params(n_components=7, activation="bogus")  # set_params stores, fit validates
    assert copy.n_components == 7
    with pytest.raises(ValueError, match="train.activation must be one of"):
        copy.fit(np.zeros((10, 24, 4)), np.zeros((10, 5, 3)))
    # the generic checks that apply to an estimator whose X is joint rotations, not arbitrary 2-D features
    for check in (ec.check_no_attributes_set_in_init, ec.check_parameters_default_constructible,
                  ec.check_get_params_invariance, ec.check_set_params, ec.check_estimator_repr):
        check("NearestNeighborDeformer", NearestNeighborDeformer())
    # predict returns what fit learned: rest-space deltas, one (V, 3) block per pose
    ps, _ = sample_poses(4, 5, JOINTS, Character().bind_rotations)
    assert fitted.predict(ps.rotations).shape == (4, len(load_model(str(tmp / "model.npz")).skinning.rest_vertices), 3)


def test_training_is_deterministic(tmp_path):
    """The same cache and config train the same model, to the bit (PCA, the CV searches, the keyframe split)."""
    make_cache(tmp_path / "c.h5", n_random=150, n_keys=6)
    for name in ("a", "b"):
        run_train(_cfg(tmp_path, f"train.out='{tmp_path}/{name}.npz'", f"train.report='{tmp_path}/{name}.md'"))
    a, b = load_model(str(tmp_path / "a.npz")), load_model(str(tmp_path / "b.npz"))
    ps, _ = sample_poses(5, 3, JOINTS, Character().bind_rotations)
    assert np.array_equal(a.predict(ps.rotations), b.predict(ps.rotations))


def test_clear_errors(tmp_path):
    with pytest.raises(UserError, match="cache file not found"):
        run_train(_cfg(tmp_path))
    make_cache(tmp_path / "c.h5", n_random=20, n_keys=2, ok=False)
    with pytest.raises(UserError, match="no converged poses"):
        run_train(_cfg(tmp_path))
    make_cache(tmp_path / "c.h5", n_random=20, n_keys=2)
    with pytest.raises(UserError, match="n_components = 40 needs more than the 18 training poses"):
        run_train(_cfg(tmp_path, "train.n_components=40"))
    (tmp_path / "c.h5").write_bytes(b"not hdf5")
    with pytest.raises(UserError, match="not a readable HDF5"):
        run_train(_cfg(tmp_path))


def test_knn_on_model_coefficients(trained, tmp_path):
    from pipeline.keyframe_poses import run_keyframe_poses
    from poses.poseset import load_pose_set
    from poses.walk import write_walk

    tmp, _ = trained
    write_walk(str(tmp_path / "walk.npz"), seconds=5.0)
    cfg = load_config(None, ["knn.features='coeffs'", f"knn.model='{tmp}/model.npz'", "knn.k=6",
                             f"knn.out='{tmp_path}/k.npz'"])
    run_keyframe_poses(cfg, [str(tmp_path / "walk.npz")])
    ps = load_pose_set(str(tmp_path / "k.npz"))
    assert len(ps) == 6 and ps.meta["features"] == "coeffs"
    bad = load_config(None, ["knn.features='coeffs'", f"knn.model='{tmp_path}/none.npz'"])
    with pytest.raises(UserError, match="none.npz: model file not found"):
        run_keyframe_poses(bad, [str(tmp_path / "walk.npz")])


def test_a_failed_onnx_export_keeps_the_model_and_the_report(tmp_path, monkeypatch):
    import pipeline.training.onnx_export as ox

    def broken(*a, **k):
        raise ImportError("No module named 'skl2onnx'")

    monkeypatch.setattr(ox, "export_onnx", broken)
    make_cache(tmp_path / "c.h5", n_random=60, n_keys=4)
    s = run_train(_cfg(tmp_path, "train.max_iter=50"))
    assert "skl2onnx" in s["onnx_error"]
    assert (tmp_path / "model.npz").exists() and (tmp_path / "report.md").exists()
    assert not (tmp_path / "model.onnx").exists()
    assert "The ONNX export failed" in (tmp_path / "report.md").read_text()


def test_the_eval_animation_is_judged_apart(trained):
    _, s = trained
    ev = s["sets"]["eval animation (never seen)"]
    assert ev["poses"] == 20
    e = ev["errors_mm"]
    assert e["PCA + learner"]["mean"] < 0.2 * e["LBS only"]["mean"]  # the low-rank part carries over to other poses
    assert set(e["PCA + learner"]) == {"mean", "p95", "max", "over_5mm"}


def test_learning_curve_falls_with_more_poses(tmp_path):
    from pipeline.training.learning_curve import run_learning_curve

    make_cache(tmp_path / "c.h5", n_random=400, n_keys=8, n_eval=20)
    cfg = _cfg(tmp_path, "train.joint_relevance='none'")  # the curve's bookkeeping, not the weight search (below)
    res = run_learning_curve(cfg, (20, 80, 320, 5000), (3, 6))
    n = res["train_poses"]  # 5000 is more than the cache has: the curve ends at all its training poses instead
    assert 320 < n < 400 and res["skipped_sizes"] == [5000]
    assert {(r["n_components"], r["poses"]) for r in res["rows"]} == {
        (3, 20), (3, 80), (3, 320), (3, n), (6, 20), (6, 80), (6, 320), (6, n)}
    err = {(r["n_components"], r["poses"]): r["sets"]["held-out random poses"]["PCA + learner"]["mean"]
           for r in res["rows"]}
    assert err[(3, 320)] < err[(3, 20)]  # more poses, a better model
    assert "eval animation (never seen)" in res["rows"][0]["sets"]
    text = (tmp_path / "learning_curve.md").read_text()
    assert "## held-out random poses" in text and (tmp_path / "learning_curve.png").stat().st_size > 5000
    # the pose counts for 5 and 3 mm, per held-out set and K, in the report
    sets = {name for r in res["rows"] for name in r["sets"]}
    assert {(t["set"], t["n_components"], t["target_mm"]) for t in res["targets"]} == {
        (name, k, mm) for name in sets for k in (3, 6) for mm in (5.0, 3.0)}
    assert "## Poses for a target" in text and "held-out random poses, K = 3, 5 mm: " in text


def test_auto_components_take_more_morph_targets_on_large_sets(tmp_path, monkeypatch):
    """train.n_components = 0 (auto, the default) gives the small K below AUTO_COMPONENTS_LARGE_FROM training poses
    and the large K from it, at each size of a learning curve and in `clothgen train`, which says so. Fails if auto
    is resolved once for the whole curve, if the threshold is inverted, if a fixed K is overridden, or if 0 reaches
    the estimator (its own check rejects K < 1)."""
    import pipeline.training.train as train_mod
    from pipeline.training.learning_curve import run_learning_curve

    assert load_config(None, []).train.n_components == 0
    assert [train_mod.resolve_components(0, n) for n in (5999, 6000)] == [128, 256]
    assert train_mod.resolve_components(64, 10**5) == 64
    monkeypatch.setattr(train_mod, "AUTO_COMPONENTS", (3, 6))
    monkeypatch.setattr(train_mod, "AUTO_COMPONENTS_LARGE_FROM", 50)
    make_cache(tmp_path / "c.h5", n_random=80, n_keys=8)
    fast = ("train.learner='kernel_ridge'", "train.joint_relevance='none'", "train.onnx=false")
    res = run_learning_curve(_cfg(tmp_path, "train.n_components=0", *fast), (30, 60))
    assert [(r["poses"], r["n_components"]) for r in res["rows"]] == [(30, 3), (60, 6)]
    out = io.StringIO()
    assert run_train(_cfg(tmp_path, "train.n_components=0", *fast), out=out)["n_components"] == 6
    assert "train.n_components = auto: K = 6, at least 50 training poses" in out.getvalue()
    assert run_train(_cfg(tmp_path, *fast))["n_components"] == 3


def test_auto_learner_is_kernel_ridge_on_small_sets_and_the_wide_neural_morph_on_large(tmp_path, monkeypatch):
    """train.learner = auto (the default) decides by the training poses, at each size of a learning curve, and an
    empty train.hidden_layers gives each learner its own widths. Fails if auto is resolved once for the whole
    curve, if the threshold is inverted, or if an explicit learner or width is overridden."""
    from types import SimpleNamespace

    import pipeline.training.train as train_mod
    from pipeline.training.learning_curve import run_learning_curve

    data = SimpleNamespace(vertices=50, joints=JOINTS)
    cfg = load_config(None, [])
    assert cfg.train.learner == "auto" and cfg.train.hidden_layers == []
    small = train_mod.make_estimator(cfg, 8, train_mod.AUTO_NEURAL_MORPH_FROM - 1, data)
    large = train_mod.make_estimator(cfg, 8, train_mod.AUTO_NEURAL_MORPH_FROM, data)
    assert (small.learner, large.learner, large.hidden_layers) == ("kernel_ridge", "neural_morph", (512, 512))
    mlp = train_mod.make_estimator(load_config(None, ["train.learner='mlp'"]), 8, 10**5, data)
    assert (mlp.learner, mlp.hidden_layers) == ("mlp", (256, 256))
    mine = load_config(None, ["train.learner='kernel_ridge'", "train.hidden_layers=[32]"])
    assert (train_mod.make_estimator(mine, 8, 10**5, data).learner,
            train_mod.make_estimator(load_config(None, ["train.hidden_layers=[32]"]), 8, 10**5, data).hidden_layers
            ) == ("kernel_ridge", (32,))
    monkeypatch.setattr(train_mod, "AUTO_NEURAL_MORPH_FROM", 100)
    make_cache(tmp_path / "c.h5", n_random=200, n_keys=8)
    res = run_learning_curve(_cfg(tmp_path, "train.joint_relevance='none'", "train.max_iter=50"), (50, 150))
    assert [(r["poses"], r["learner"]) for r in res["rows"]] == [(50, "kernel_ridge"), (150, "neural_morph")]
    text = (tmp_path / "learning_curve.md").read_text()
    assert "| 3 | 50 | kernel ridge |" in text and "| 3 | 150 | neural morph |" in text


def test_poses_for_a_target_splits_off_the_pca_floor_and_fits_the_rest_as_a_power_law():
    """A curve made of a 4 mm floor and a learned part of 20 n^-0.25 mm, in quadrature: 5 mm needs the learned part
    at 3 mm, so (20 / 3)^4 = 1975.3 poses; 3 mm is under the floor. Fails when the floor is subtracted linearly
    (2155 poses), when the fit's sign or log base is off, when a measured crossing is extrapolated
    instead, or when a flat curve or two sizes get a count."""
    from pipeline.training.learning_curve import poses_for_target

    curve = lambda n: float(np.sqrt(4.0 ** 2 + (20.0 * n ** -0.25) ** 2))  # noqa: E731
    pts = [(n, curve(n), 4.0) for n in (100, 200, 400, 800)]
    five = poses_for_target(pts, 5.0)
    assert five["how"] == "extrapolated" and five["poses"] == 1976 and abs(five["exponent"] - 0.25) < 1e-9
    assert abs(five["extrapolated"] - 1975.3 / 800) < 0.01
    three = poses_for_target(pts, 3.0)
    assert three["poses"] is None and "PCA floor" in three["how"]
    measured = poses_for_target(pts + [(3200, curve(3200), 4.0)], 5.0)
    assert measured["how"] == "measured" and measured["poses"] == 3200
    assert poses_for_target([(n, 9.0, 4.0) for n in (100, 200, 400)], 5.0)["poses"] is None
    assert poses_for_target(pts[:2], 5.0)["how"].startswith("too few")



def test_unfinished_cache_counts_unsettled_poses_apart_from_failed(tmp_path):
    """A .partial cache trained as it stands: poses not settled yet are neither used nor called failed."""
    import h5py

    from pipeline.caches.hdf5 import CacheReader
    from pipeline.training.train import prepare

    make_cache(tmp_path / "c.h5", n_random=60, n_keys=4)
    with h5py.File(tmp_path / "c.h5", "r+") as f:
        st = f["sets/random/status"]
        done, ok = st["done"][...], st["ok"][...]
        done[50:] = False  # 10 poses not settled yet
        ok[:3] = False  # 3 settled but failed
        st["done"][...], st["ok"][...] = done, ok
        kst = f["sets/keyframes/status"]
        kdone, kok = kst["done"][...], kst["ok"][...]
        kdone[3], kok[3], kok[2] = False, False, False  # one keyframe in flight when the run stopped, one failed
        kst["done"][...], kst["ok"][...] = kdone, kok
    said = []
    with CacheReader(str(tmp_path / "c.h5")) as cache:
        data = prepare(_cfg(tmp_path), cache, said.append)
    assert data.failed == 3 and data.unsettled == 10
    assert len(data.train_idx) + len(data.test_idx) == 47
    assert "keyframes: 2 usable (1 failed, excluded; 1 not settled yet)" in "\n".join(said)


def test_rbf_detail_gives_each_keyframe_its_residual_and_fades_between(trained, tmp_path):
    """train.detail = rbf (Unreal's Detail Pose Model idea): at a keyframe the detail is exactly its residual, far
    from every keyframe it fades to nothing; a saved model predicts the same."""
    from pipeline.caches.hdf5 import CacheReader
    from pipeline.training.model import GarmentModel

    tmp, _ = trained
    model = load_model(str(tmp / "model.npz"))
    with CacheReader(str(tmp / "c.h5")) as cache:
        key_rot, key_del = cache.rotations("keyframes"), cache.deltas("keyframes", slice(None))
    est = model.estimator
    est.set_params(detail="rbf")
    est.set_keyframes(key_rot, key_del)
    c = est.predict_coeffs(key_rot)
    assert np.allclose(est.high_frequency(c), est.values_, atol=1e-4 * np.abs(est.values_).max())
    far = c[:1] + 50.0 * est.key_spacing_
    assert np.abs(est.high_frequency(far)).max() < 1e-6 * np.abs(est.values_).max()
    GarmentModel(est, model.skinning).save(str(tmp_path / "rbf.npz"))
    again = load_model(str(tmp_path / "rbf.npz")).estimator
    assert again.detail == "rbf" and np.allclose(again.high_frequency(c), est.high_frequency(c))
    # between two keyframes the blend is neither residual: a real interpolation, not a nearest pick
    mid = 0.5 * (c[0] + c[1])[None]
    nearest = est.set_params(detail="nearest").high_frequency(mid)
    est.set_params(detail="rbf")
    assert not np.allclose(est.high_frequency(mid), nearest)


def test_block_diagonal_mlp_is_the_regional_mlps_side_by_side():
    from sklearn.neural_network import MLPRegressor

    from pipeline.training.learners import ACTIVATIONS, _block_diagonal

    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 12))
    cols_a, cols_b = np.array([0, 1, 2, 3, 4, 5]), np.array([0, 1, 6, 7, 8, 9, 10, 11])
    a = MLPRegressor(hidden_layer_sizes=(16, 8), activation="tanh", max_iter=50, random_state=0).fit(x[:, cols_a], rng.normal(size=(200, 3)))
    b = MLPRegressor(hidden_layer_sizes=(16, 8), activation="tanh", max_iter=50, random_state=1).fit(x[:, cols_b], rng.normal(size=(200, 2)))
    weights, biases = _block_diagonal([(cols_a, a), (cols_b, b)], 12)
    h = x
    for i, (w, bias) in enumerate(zip(weights, biases)):
        h = h @ w + bias
        if i < len(weights) - 1:
            h = ACTIVATIONS["tanh"](h)
    want = np.concatenate([a.predict(x[:, cols_a]), b.predict(x[:, cols_b])], axis=1)
    assert np.allclose(h, want, atol=1e-10)


def test_per_region_model_trains_saves_and_exports(tmp_path):
    """train.regions = bone_groups (Unreal's local mode): one PCA + learner per region of a garment that spans both
    arms; it recovers the low-rank deltas, a saved model predicts the same, and the ONNX graph matches numpy."""
    import onnxruntime as ort

    make_cache(tmp_path / "c.h5", n_random=300, half_width=40.0, local=True)
    s = run_train(_cfg(tmp_path, "train.regions='bone_groups'", "train.learner='mlp'", "train.n_components=6"))
    model = load_model(str(tmp_path / "model.npz"))
    e = model.estimator
    assert [r["name"] for r in e.region_info_] == ["torso", "left arm", "right arm"]
    assert "left_shoulder" in e.region_info_[1]["joints"] and "right_shoulder" not in e.region_info_[1]["joints"]
    assert e.basis_.shape[0] == 3 * 6  # n_components per region
    from pipeline.training.train import learner_summary
    hidden = "x".join(map(str, e.hidden_layers))  # each network's own width, not the block-diagonal store's
    assert learner_summary(e).startswith(f"3 MLPs (one per region), each {hidden} ")
    r = s["sets"]["held-out random poses"]["errors_mm"]
    # the torso covers every vertex a little, so its basis holds all six shapes; the blend reconstructs the deltas
    assert r["PCA reconstruction"]["mean"] < 0.05 * r["mean delta"]["mean"]
    assert r["PCA + learner"]["mean"] < 0.3 * r["mean delta"]["mean"]  # each network learned its own region's map
    ps, _ = sample_poses(5, 7, JOINTS, Character().bind_rotations)
    feats = e.pose_features(ps.rotations).astype(np.float32)
    coeffs, low = ort.InferenceSession(str(tmp_path / "model.onnx")).run(None, {"features": feats})
    want = e.predict(ps.rotations, use_nn=False).reshape(len(feats), -1)
    assert np.abs(low - want).max() < 1e-3 * np.abs(want).max()


def test_kernel_ridge_learner_trains_saves_and_exports(tmp_path):
    """train.learner = kernel_ridge: the width and ridge picked by cross-validation from the grid, the smooth
    low-rank map recovered, a saved model predicting the same, and the hand-made ONNX kernel graph matching numpy
    (also for poses outside the training range, where the features are clamped)."""
    import onnxruntime as ort

    from pipeline.training.learners import KR_ALPHAS, KR_GAMMA_TIMES_FEATURES

    make_cache(tmp_path / "c.h5", n_random=300)
    s, in_memory = train_keeping_the_model(_cfg(tmp_path, "train.learner='kernel_ridge'"))
    assert s["learner"].startswith("kernel ridge")
    r = s["sets"]["held-out random poses"]["errors_mm"]
    assert r["PCA + learner"]["mean"] < 0.1 * r["mean delta"]["mean"]
    report = (tmp_path / "report.md").read_text()
    assert "| PCA + kernel ridge + NN |" in report and "MLP" not in report  # its rows name the learner that made them
    model = load_model(str(tmp_path / "model.npz"))
    e = model.estimator
    assert e.learner == "kernel_ridge" and e.kr_alpha_ in KR_ALPHAS
    assert any(np.isclose(e.kr_gamma_ * len(e.x_mean_), c) for c in KR_GAMMA_TIMES_FEATURES)
    assert not e.weights_ and e.kr_support_.shape == (len(e.kr_dual_), len(e.x_mean_))
    ps, _ = sample_poses(6, 5, JOINTS, Character().bind_rotations)
    q = np.concatenate([ps.rotations, np.roll(ps.rotations, 1, axis=2)])  # the second half: far outside the range
    np.testing.assert_array_equal(model.predict(q), in_memory.predict(q))  # saved = trained, also out of range
    feats = e.pose_features(q).astype(np.float32)
    coeffs, low = ort.InferenceSession(str(tmp_path / "model.onnx")).run(None, {"features": feats})
    assert np.abs(coeffs - e.predict_coeffs(q)).max() < 1e-3 * np.abs(e.predict_coeffs(q)).max()
    want = e.predict(q, use_nn=False).reshape(len(feats), -1)
    assert np.abs(low - want).max() < 1e-3 * np.abs(want).max()
    with pytest.raises(UserError, match="trains one network per region"):
        run_train(_cfg(tmp_path, "train.learner='kernel_ridge'", "train.regions='bone_groups'"))


def test_body_matrix_features_carry_the_parents_turns():
    """train.features = body_matrix: a joint's block is its rotation in the pelvis frame, so a turn of spine1
    shows in every joint above it (local 6D features of those joints do not change), and a turn of the pelvis
    itself shows nowhere unless the pelvis is one of the joints."""
    from poses import rotations as rot
    from poses.skeleton import JOINT_INDEX

    from pipeline.training.learners import pose_features

    ch = Character()
    q = np.tile(rot.identity((len(ch.bind_rotations),)), (2, 1, 1))
    turn = rot.from_rotvec([0.0, 0.0, 0.6])
    q[1, JOINT_INDEX["spine1"]] = turn
    q[1, JOINT_INDEX["left_elbow"]] = rot.from_rotvec([0.0, 0.9, 0.0])
    joints = ["spine1", "left_shoulder", "left_elbow"]
    body = pose_features(q, joints, "body_matrix").reshape(2, 3, 3, 3)
    local = pose_features(q, joints, "local_6d").reshape(2, 3, 6)
    assert np.allclose(body[1, 1], rot.to_matrix(turn))  # the shoulder did not turn, its parents did
    assert np.allclose(body[1, 2], rot.to_matrix(rot.multiply(turn, rot.from_rotvec([0.0, 0.9, 0.0]))))
    assert np.allclose(local[1, 1], local[0, 1])
    tilted = q.copy()
    tilted[:, JOINT_INDEX["pelvis"]] = rot.from_rotvec([0.4, 0.0, 0.0])
    assert np.allclose(pose_features(tilted, joints, "body_matrix"), pose_features(q, joints, "body_matrix"))
    assert not np.allclose(pose_features(tilted, ["pelvis"] + joints, "body_matrix")[:, 9:],
                           pose_features(q, ["pelvis"] + joints, "body_matrix")[:, 9:])
    with pytest.raises(ValueError, match="train.features"):  # an unknown kind is not read as body_matrix
        pose_features(q, joints, "global")


def test_body_matrix_model_trains_saves_and_exports(tmp_path):
    """A model on body_matrix features learns the map, keeps its feature kind through save / load (inference
    must build the same features) and its ONNX graph takes the 9-wide blocks."""
    import onnxruntime as ort

    make_cache(tmp_path / "c.h5", n_random=300)
    s = run_train(_cfg(tmp_path, "train.features='body_matrix'", "train.learner='kernel_ridge'"))
    r = s["sets"]["held-out random poses"]["errors_mm"]
    assert r["PCA + learner"]["mean"] < 0.1 * r["mean delta"]["mean"]
    e = load_model(str(tmp_path / "model.npz")).estimator
    assert e.features == "body_matrix" and len(e.x_mean_) == 9 * len(JOINTS)
    ps, _ = sample_poses(5, 3, JOINTS, Character().bind_rotations)
    feats = e.pose_features(ps.rotations).astype(np.float32)
    coeffs, low = ort.InferenceSession(str(tmp_path / "model.onnx")).run(None, {"features": feats})
    assert np.abs(coeffs - e.predict_coeffs(ps.rotations)).max() < 1e-3 * np.abs(e.predict_coeffs(ps.rotations)).max()
    with pytest.raises(UserError, match="train.features"):
        run_train(_cfg(tmp_path, "train.features='global'"))


def test_joint_relevance_drops_a_joint_that_does_not_move_the_garment(tmp_path):
    """train.joint_relevance = cv: deltas moved by the shoulder alone, with the elbow turning at random too. The
    search weighs the elbow down, the held-out error falls below the equal-weight kernel's (and MLP's), and the weights
    (folded into x_scale_) survive save / load and the ONNX graph."""
    import onnxruntime as ort

    from pipeline.training.model import NearestNeighborDeformer
    from pipeline.training.onnx_export import export_onnx
    from poses import rotations as rot
    from poses.skeleton import JOINT_INDEX

    rng = np.random.default_rng(3)
    n, v = 260, 30
    q = np.tile(rot.identity((24,)), (n, 1, 1))
    q[:, JOINT_INDEX["left_shoulder"]] = rot.from_rotvec(rng.uniform(-0.8, 0.8, size=(n, 3)))
    q[:, JOINT_INDEX["left_elbow"]] = rot.from_rotvec(rng.uniform(-1.5, 1.5, size=(n, 3)))
    basis = np.linalg.qr(rng.normal(size=(3 * v, 3)))[0].T * 20.0
    r = rot.to_6d(q[:, JOINT_INDEX["left_shoulder"]])
    y = (np.stack([np.sin(2 * r[:, 0]), r[:, 1] * r[:, 4], np.cos(3 * r[:, 2])], 1) @ basis).reshape(n, v, 3)
    tr, te = np.arange(220), np.arange(220, n)
    kw = dict(n_components=3, learner="kernel_ridge", joints=("left_shoulder", "left_elbow"))
    plain = NearestNeighborDeformer(**kw, joint_relevance="none").fit(q[tr], y[tr])
    weighed = NearestNeighborDeformer(**kw, joint_relevance="cv").fit(q[tr], y[tr])
    w_shoulder, w_elbow = weighed.joint_weights_
    assert w_elbow < 0.5 * w_shoulder
    err = lambda e: np.abs(e.predict(q[te], use_nn=False) - y[te]).mean()  # noqa: E731
    assert err(weighed) < 0.5 * err(plain)
    assert np.array_equal(plain.joint_weights_, [1.0, 1.0])
    mlp = dict(kw, learner="mlp", hidden_layers=(64, 64), max_iter=1500)  # the MLP gains from the weights too
    mlp_plain = NearestNeighborDeformer(**mlp, joint_relevance="none").fit(q[tr], y[tr])
    mlp_weighed = NearestNeighborDeformer(**mlp, joint_relevance="cv").fit(q[tr], y[tr])
    assert err(mlp_weighed) < 0.8 * err(mlp_plain)

    from pipeline.training.model import GarmentModel, SkinningData

    skin = SkinningData(np.zeros((v, 3)), np.zeros((v, 4), dtype=np.int32), np.tile([1.0, 0, 0, 0], (v, 1)),
                        Character().tpose_joints, Character().bind_rotations, np.zeros((1, 3), dtype=np.int32))
    GarmentModel(weighed, skin).save(str(tmp_path / "m.npz"))
    back = load_model(str(tmp_path / "m.npz")).estimator
    assert np.allclose(back.joint_weights_, weighed.joint_weights_)
    assert np.array_equal(back.predict_coeffs(q[te]), weighed.predict_coeffs(q[te]))
    export_onnx(back, str(tmp_path / "m.onnx"))
    coeffs, _low = ort.InferenceSession(str(tmp_path / "m.onnx")).run(
        None, {"features": back.pose_features(q[te]).astype(np.float32)})
    assert np.abs(coeffs - back.predict_coeffs(q[te])).max() < 1e-3 * np.abs(back.predict_coeffs(q[te])).max()
    with pytest.raises(UserError, match="train.joint_relevance: none or cv"):
        run_train(_cfg(tmp_path, "train.joint_relevance='auto'"))


@pytest.mark.parametrize("regions", ["none", "bone_groups"])
def test_neural_morph_learner_trains_saves_and_exports(tmp_path, regions):
    """train.learner = neural_morph (global mode, and local mode with regions = bone_groups): it learns the map, its
    PCA floor stays the PCA's (its own targets are learned), a saved model predicts what the trained one did, the
    ONNX graph matches numpy, and in local mode each region's targets stay on the region's vertices. Fails if the
    floor is reconstructed with the learned targets, if save or load drops the floor arrays, or if a region's
    targets leak onto vertices it does not cover."""
    import onnxruntime as ort

    local = regions == "bone_groups"
    make_cache(tmp_path / "c.h5", n_random=300, half_width=40.0 if local else 12.0, local=local)
    s, in_memory = train_keeping_the_model(_cfg(
        tmp_path, "train.learner='neural_morph'", "train.features='local_6d'", "train.joint_relevance='none'",
        f"train.regions='{regions}'", "train.max_iter=400", "train.learning_rate_init=0.003", "train.morph_span=48",
        *(["train.n_components=6"] if local else [])))
    assert s["learner"].startswith(f"neural morph ({'local' if local else 'global'} mode")
    r = s["sets"]["held-out random poses"]["errors_mm"]
    assert r["PCA reconstruction"]["mean"] < 0.05 * r["mean delta"]["mean"]  # the PCA's floor, not the targets'
    assert r["PCA + learner"]["mean"] < 0.3 * r["mean delta"]["mean"]
    assert "| neural morph + NN |" in (tmp_path / "report.md").read_text()
    model = load_model(str(tmp_path / "model.npz"))
    e = model.estimator
    assert not np.allclose(e.basis_, e.floor_basis_)  # the targets moved off the PCA basis
    ps, _ = sample_poses(5, 7, JOINTS, Character().bind_rotations)
    np.testing.assert_array_equal(model.predict(ps.rotations), in_memory.predict(ps.rotations))
    flat = model.estimator.predict(ps.rotations).reshape(5, -1)
    np.testing.assert_array_equal(e.reconstruct_flat(flat), in_memory.estimator.reconstruct_flat(flat))
    feats = e.pose_features(ps.rotations).astype(np.float32)
    coeffs, low = ort.InferenceSession(str(tmp_path / "model.onnx")).run(None, {"features": feats})
    want = e.predict(ps.rotations, use_nn=False).reshape(len(feats), -1)
    assert np.abs(low - want).max() < 1e-3 * np.abs(want).max()
    if local:
        from pipeline.training.regions import region_shares

        shares = region_shares(model.skinning.skin_indices, model.skinning.skin_weights, JOINTS)
        for g, (name, share) in enumerate(shares.items()):
            rows = e.basis_[g * 6:(g + 1) * 6].reshape(6, -1, 3)
            outside = share <= 1e-3
            assert not rows[:, outside].any(), name
            assert outside.any() or name == "torso"  # the torso has a little of every vertex; an arm has not
