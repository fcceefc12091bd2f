"""The neural morph learner's training (pipeline.training.morph_net): hand-written gradients against finite
differences, the span trick against the full vertex loss, and what end-to-end training buys over a PCA basis."""

import numpy as np
import pytest

from pipeline.training import morph_net as mn


def _problem(rng, orthonormal: bool, n=40, d=30):
    y = rng.normal(size=(n, d))
    mean = y.mean(axis=0)
    span = mn.principal_span(y - mean, 10) if orthonormal else rng.normal(size=(12, d))
    return y, mean, mn.span_problem(y, mean, span, orthonormal)


@pytest.mark.parametrize("orthonormal", [True, False])
@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_loss_is_the_full_vertex_loss_and_gradients_match_finite_differences(orthonormal, activation):
    """The loss computed in the span equals the mean squared error of the full deltas (with the part outside the
    span and the L2 term), and every parameter's hand-written gradient matches central differences. Fails if a
    backward step is wrong (a transposed product, a missing activation derivative, the Gram matrix left out)."""
    rng = np.random.default_rng(1)
    y, mean, pr = _problem(rng, orthonormal)
    x = rng.normal(size=(len(y), 5))
    ws, bs = mn.glorot(rng, [5, 7, 4])
    params = [*ws, *bs, rng.normal(size=(4, len(pr.span))) * 0.1, rng.normal(size=len(pr.span)) * 0.1]
    be = mn.NumpyBackend(np.float64)
    loss, grads = mn.loss_and_grads(be, params, 2, activation, x, pr.u, pr.r2, pr.gram, pr.n_coords, 0.3)
    pre = x @ ws[0] + bs[0]
    h = np.tanh(pre) if activation == "tanh" else np.maximum(pre, 0.0)
    pred = mean + (params[5] + (h @ ws[1] + bs[1]) @ params[4]) @ pr.span
    full = ((pred - y) ** 2).mean() + 0.15 * sum((w * w).sum() for w in ws)
    assert abs(loss - full) < 1e-9 * full
    for j, p in enumerate(params):
        for _ in range(3):
            idx = tuple(int(rng.integers(0, s)) for s in p.shape)
            old = p[idx]
            p[idx] = old + 1e-6
            up = mn.loss_and_grads(be, params, 2, activation, x, pr.u, pr.r2, pr.gram, pr.n_coords, 0.3)[0]
            p[idx] = old - 1e-6
            down = mn.loss_and_grads(be, params, 2, activation, x, pr.u, pr.r2, pr.gram, pr.n_coords, 0.3)[0]
            p[idx] = old
            assert abs((up - down) / 2e-6 - grads[j][idx]) < 1e-6 * max(1.0, abs(grads[j][idx])), (j, idx)


def test_principal_span_is_orthonormal_and_holds_the_data():
    """The exact (Gram) path: orthonormal rows, the training deltas inside the span (nothing missed at full rank),
    and rank-deficient data gives only its real directions. Fails if a direction is mis-scaled or kept from
    rounding (r2 would then be negative or the rows not orthonormal)."""
    rng = np.random.default_rng(2)
    y = rng.normal(size=(30, 5)) @ rng.normal(size=(5, 40))  # rank 5
    mean = y.mean(axis=0)
    span = mn.principal_span(y - mean, 100)
    assert span.shape == (5, 40)  # centred rank-5 data: 5 directions (the 6th would be rounding)
    np.testing.assert_allclose(span @ span.T, np.eye(5), atol=1e-9)
    pr = mn.span_problem(y, mean, span, orthonormal=True)
    assert pr.r2.max() < 1e-9 * ((y - mean) ** 2).sum(1).max()


def _pose_and_noise(rng, n):
    """Deltas (n, 60): a small shape the pose decides (on the first 30 coordinates), plus a large one no pose
    feature predicts (say, path noise; mostly on the other 30). PCA's first component is mostly the noise."""
    x = rng.uniform(-1, 1, size=(n, 3))
    shape_pose, shape_noise = np.zeros(60), np.full(60, 0.5)
    shape_pose[:30], shape_noise[30:] = 1.0, 1.0
    y = np.sin(2 * x[:, :1]) * shape_pose + rng.normal(0, 2.0, size=(n, 1)) * shape_noise
    return x, y


def test_learned_targets_turn_to_what_the_pose_predicts_where_pca_ranks_wrongly():
    """One morph target: PCA keeps the large noise shape. A network trained on it with the target frozen (what
    PCA + MLP is) predicts the pose part badly; trained end to end, the target turns toward the shape the pose
    decides and the held-out error of the pose part falls. Fails if the targets are not trained, or if the epoch
    kept is not the best on the validation poses."""
    rng = np.random.default_rng(3)
    x, y = _pose_and_noise(rng, 600)
    xt, _ = _pose_and_noise(rng, 200)
    mean = y.mean(axis=0)
    span = mn.principal_span(y - mean, 8)
    pr = mn.span_problem(y, mean, span, orthonormal=True)
    noise_share = lambda t: np.abs(t[0, 30:]).sum() / np.abs(t[0]).sum()  # noqa: E731
    assert noise_share(span[:1]) > 0.6  # PCA's first direction is mostly the noise shape
    start = mn.coordinates_of(span[:1] * ((y - mean) @ span[:1].T).std(), pr)
    ws, bs = mn.glorot(np.random.default_rng(0), [3, 16, 1])
    settings = mn.FitSettings(epochs=400, batch_size=64, learning_rate=1e-2, l2=0.0)
    learned = mn.fit(mn.MorphNet(ws, bs, start, np.zeros(len(span))), x, pr, settings).net
    frozen = mn.fit(mn.MorphNet(ws, bs, start, np.zeros(len(span)), "tanh", None, np.zeros_like(start)), x, pr,
                    settings).net
    be = mn.NumpyBackend(np.float64)

    def pose_error(n):
        w, _ = mn.forward(be, [*n.weights, *n.biases], len(n.weights), n.activation, xt)
        pred = mean + (n.offset + w @ n.targets) @ span
        return np.sqrt(((pred[:, :30] - np.sin(2 * xt[:, :1])) ** 2).mean())

    np.testing.assert_allclose(frozen.targets, start, rtol=1e-6, atol=1e-6)  # (float32 in training)
    assert pose_error(learned) < 0.7 * pose_error(frozen), (pose_error(learned), pose_error(frozen))
    assert noise_share(learned.targets @ span) < 0.5
    res = mn.fit(mn.MorphNet(ws, bs, start, np.zeros(len(span))), x, pr, settings)
    assert res.val_rms_cm and min(res.val_rms_cm) == res.val_rms_cm[res.best_epoch - 1]


def test_masked_weights_and_targets_stay_in_their_blocks():
    """Local mode: a masked weight or target coordinate starts at zero and stays there through training. Fails if
    Adam's update skips the mask (the off-block entries would move)."""
    rng = np.random.default_rng(4)
    _y, _mean, pr = _problem(rng, orthonormal=False, n=60)
    x = rng.normal(size=(60, 4))
    wmask = [np.kron(np.eye(2), np.ones((2, 3))), np.kron(np.eye(2), np.ones((3, 2)))]
    tmask = np.kron(np.eye(2), np.ones((2, 6)))
    ws, bs = mn.glorot(rng, [4, 6, 4], wmask)
    net = mn.MorphNet(ws, bs, rng.normal(size=(4, 12)) * tmask, np.zeros(12), "tanh", wmask, tmask)
    res = mn.fit(net, x, pr, mn.FitSettings(epochs=30, batch_size=16), log=None)
    for w, m in zip(res.net.weights, wmask):
        assert not w[m == 0].any() and w[m == 1].std() > 0
    assert not res.net.targets[tmask == 0].any()
    assert np.abs(res.net.targets - net.targets).max() > 1e-3  # trained, not merely copied


def test_cuda_without_pytorch_is_a_clear_error(monkeypatch):
    import builtins

    real = builtins.__import__
    monkeypatch.setattr(builtins, "__import__",
                        lambda name, *a, **k: (_ for _ in ()).throw(ImportError(name)) if name == "torch"
                        else real(name, *a, **k))
    with pytest.raises(ValueError, match="train.device = cuda: PyTorch is not installed"):
        mn.choose_backend("cuda")
    assert isinstance(mn.choose_backend("auto"), mn.NumpyBackend)


def test_the_torch_backend_computes_what_numpy_does():
    """The PyTorch backend (CUDA when there; this machine's CI has no PyTorch, so it is skipped here and run on the
    GPU machine): the same loss and gradients as numpy, and a short fit that lands near numpy's."""
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(5)
    _y, _mean, pr = _problem(rng, orthonormal=False, n=60)
    x = rng.normal(size=(60, 5))
    ws, bs = mn.glorot(rng, [5, 7, 4])
    params = [*ws, *bs, rng.normal(size=(4, len(pr.span))) * 0.1, np.zeros(len(pr.span))]
    tb = mn.TorchBackend("cuda" if torch.cuda.is_available() else "cpu")
    nb = mn.NumpyBackend(np.float32)
    args = lambda be: (be, [be.asarray(p) for p in params], 2, "tanh", be.asarray(x), be.asarray(pr.u),  # noqa: E731
                       be.asarray(pr.r2), be.asarray(pr.gram), pr.n_coords, 0.1)
    (ln, gn), (lt, gt) = mn.loss_and_grads(*args(nb)), mn.loss_and_grads(*args(tb))
    assert abs(float(ln) - tb.scalar(lt)) < 1e-4 * abs(float(ln))
    for a, b in zip(gn, gt):
        np.testing.assert_allclose(tb.numpy(b), a, rtol=1e-3, atol=1e-5)
    net = mn.MorphNet(ws, bs, params[4], params[5])
    settings = mn.FitSettings(epochs=50, batch_size=16)
    a, b = mn.fit(net, x, pr, settings, nb), mn.fit(net, x, pr, settings, tb)
    assert abs(a.train_rms_cm[-1] - b.train_rms_cm[-1]) < 0.02 * a.train_rms_cm[-1]
