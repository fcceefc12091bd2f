"""The predicted start (settle.start = "predicted", sim.warm_start): the regression on its own, and a CPU run whose
seed poses settle by the transition and whose other poses start from the regression fitted on them."""

import numpy as np
import pytest

from sim.warm_start import StartPredictor, start_features


def _poses(n, joints, rng):
    from poses import rotations as rot

    return rot.from_rotvec(rng.normal(scale=0.4, size=(n, joints, 3)))


def test_the_regression_predicts_unseen_poses_of_a_smooth_pose_to_shape_map():
    """Deltas that are a smooth function of the pose (a few shape modes driven by the joints' rotations): the
    regression fitted on 200 poses predicts 50 others far better than their mean shape does. Fails if the features
    and the support are standardised differently, the PCA coefficients are unscaled wrongly, or the basis is put
    back in another vertex order."""
    rng = np.random.default_rng(0)
    joints, verts = 5, 40
    q_fit, q_new = _poses(200, joints, rng), _poses(50, joints, rng)
    modes = rng.normal(size=(3, verts, 3))
    drive = rng.normal(size=(6 * joints, 3))

    def shape(q):
        c = np.tanh(start_features(q) @ drive / 3.0)  # (n, 3) smooth in the pose
        return 2.0 + np.einsum("nk,kvd->nvd", c, modes)

    pred = StartPredictor.fit(q_fit, shape(q_fit))
    assert pred.poses == 200
    out = pred.predict(q_new)
    assert out.shape == (50, verts, 3)
    err = np.linalg.norm(out - shape(q_new), axis=2).mean()
    base = np.linalg.norm(shape(q_fit).mean(axis=0) - shape(q_new), axis=2).mean()
    assert err < 0.25 * base, (err, base)


def test_the_regression_needs_two_seed_poses():
    q = _poses(1, 3, np.random.default_rng(1))
    with pytest.raises(ValueError, match="at least 2"):
        StartPredictor.fit(q, np.zeros((1, 4, 3)))


@pytest.mark.integration
def test_a_predicted_run_settles_its_seeds_by_the_transition_and_the_rest_from_the_regression(tmp_path, preview_run,
                                                                                           capsys, monkeypatch):
    """The tests' fast CPU run (4 poses in batches of 2) with settle.start = "predicted" and 3 seed poses (two of
    them pass there: rows 1 and 2): the first seed batch is the transition run's, bit for bit (the same path, the
    same batch); the regression is fitted on the seeds that passed, and only the last pose (and its repeat, which
    is drawn from the predicted poses) starts from it. Fails if the seeds took the predicted start, if a failed seed
    fed the fit, if the rest took the transition, or if the repeat measured the seeds' path. (Two seeds predict
    badly: that pose may explode from its strained start; what a good seed set buys is measured on the GPU,
    docs/benchmarks/levers_2026-12-24.md.)"""
    import h5py

    from conftest import fast_dataset_config
    from pipeline.dataset.run import run_dataset
    from sim.pose_settler import PoseSettler

    predicted = []
    plain = PoseSettler._predicted_starts
    monkeypatch.setattr(PoseSettler, "_predicted_starts",
                        lambda self, q: predicted.append(np.array(q)) or plain(self, q))
    base_folder, _ = preview_run
    cfg = fast_dataset_config(tmp_path, extra=["settle.start='predicted'", "settle.predict_from=3",
                                               "poses.preview_repeat_count=1", "output.usd=false"])
    run_dataset(cfg, None, show_progress=False)
    assert "predicted start: fitted on 2 seed poses" in capsys.readouterr().out
    with h5py.File(tmp_path / "dataset.h5") as f, h5py.File(f"{base_folder}/dataset.h5") as b:
        q = f["sets/random/rotations"][...]
        assert np.array_equal(f["sets/random/vertices"][:2], b["sets/random/vertices"][:2])
        assert np.array_equal(f["sets/random/status/ok"][:3], b["sets/random/status/ok"][:3])
        assert list(f["sets/repeat/random_index"][...]) == [3]
        assert f["sets/random/status/done"][...].all() and f["sets/repeat/status/done"][...].all()
    starts = np.concatenate(predicted)
    assert len(starts) == 2 and np.allclose(starts, q[[3, 3]])  # row 3 and its repeat, nothing else


def test_the_seed_split_keeps_each_batch_in_order_and_splits_only_at_the_seed_ranges():
    """Fixed batches (CPU: results depend on a batch's make-up) split at the seed boundary and nowhere else: the
    seed poses of the random set (global 10-12 here) and, for a run no larger than its seed, the repeat set
    (global 0-1). Fails if a pose is lost, lands in both phases, or a batch is reordered."""
    from pipeline.dataset.run import _seed_split

    batches = [(0, np.array([0, 1]), np.zeros((2, 1))), (1, np.array([10, 11]), np.ones((2, 1))),
               (2, np.array([12, 13]), 2 * np.ones((2, 1)))]
    seed, rest = _seed_split(batches, [(10, 13), (0, 2)])
    assert [(b, list(i)) for b, i, _ in seed] == [(0, [0, 1]), (1, [10, 11]), (2, [12])]
    assert [(b, list(i)) for b, i, _ in rest] == [(2, [13])]
    assert all(len(r) == len(i) for _, i, r in seed + rest)
    seed, rest = _seed_split(batches, [(10, 12)])
    assert [list(i) for _, i, _ in seed] == [[10, 11]] and [list(i) for _, i, _ in rest] == [[0, 1], [12, 13]]
