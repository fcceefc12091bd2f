"""End-to-end training of a Neural Morph Model (train.learner = neural_morph): pose features -> MLP -> morph weights
-> learned morph targets -> rest-space deltas, fitted by gradient descent on the vertex error itself (not on PCA
coefficients), as Unreal's Neural Morph Model is.

Why the training never touches the V vertices: the morph targets are kept in the span of the training deltas'
principal directions (`span`, R rows of 3V). The squared error of deltas `mean + (a + w @ A) @ span` on a pose is
then exactly `(z - u) G (z - u)^T + r2`, with z = a + w @ A, u the pose's coordinates in the span, G = span span^T
and r2 what lies outside the span (a constant). Gradient descent keeps the targets in that span anyway (their
gradient is a sum of residuals, and the residuals lie in the span of the data), so nothing is lost while R covers
the data, and an epoch costs R / 3V of the full-size one: the 6436-vertex shirt trains in seconds on a CPU.

The gradients are written out by hand (a two-layer MLP and a linear map: a few matrix products, checked against
finite differences in tests/test_morph_net.py) and run on an array backend: numpy on the CPU, PyTorch's CUDA
tensors when train.device asks for it or finds it (`auto`). One implementation, so CI tests the code the GPU runs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

PATIENCE = 50  # epochs without a better validation loss before the fit stops (as the MLP's n_iter_no_change)
LR_PATIENCE = 20  # epochs without a better validation loss before the learning rate halves
LR_FLOOR = 1e-2  # ... down to this fraction of train.learning_rate_init


# -- the problem, in the span of the training deltas -------------------------------------------------------------
@dataclass
class SpanProblem:
    """The training deltas in the span of `span` (less a fixed mean): targets u (N, R), what the span misses r2 (N,)
    and the Gram matrix (None when the rows are orthonormal). Loss of morph coordinates z on pose i, per vertex
    coordinate: ((z - u_i) G (z - u_i) + r2_i) / n_coords."""

    u: np.ndarray  # (N, R)
    r2: np.ndarray  # (N,) squared norm of each pose's deltas outside the span, cm^2
    gram: np.ndarray | None  # (R, R)
    n_coords: int  # 3V: the loss is per vertex coordinate
    span: np.ndarray | None = None  # (R, 3V); None where only coordinates are known (a PCA export)


def principal_span(centered: np.ndarray, rank: int) -> np.ndarray:
    """The top `rank` principal directions (rows, orthonormal) of centered data (N, D); directions whose singular
    value is below 1e-6 of the largest are left out (they are rounding, not data). Exact SVD through the N x N Gram
    matrix while N is small, randomized SVD beyond."""
    n = len(centered)
    rank = max(1, min(rank, n - 1 if n > 1 else 1))
    x = np.asarray(centered, dtype=np.float64)
    if n <= 6000:
        evals, evecs = np.linalg.eigh(x @ x.T)
        order = np.argsort(evals)[::-1][:rank]
        s = np.sqrt(np.maximum(evals[order], 0.0))
        keep = s > 1e-6 * max(float(s[0]), 1e-300)
        return (evecs[:, order[keep]].T @ x) / s[keep, None]
    from sklearn.utils.extmath import randomized_svd

    _u, s, vt = randomized_svd(x, rank, n_iter=4, random_state=0)
    return vt[s > 1e-6 * s[0]]


def span_problem(flat: np.ndarray, mean: np.ndarray, span: np.ndarray, orthonormal: bool) -> SpanProblem:
    """Project the training deltas (N, 3V) on `span`: the targets and the constant the span misses."""
    d = np.asarray(flat, dtype=np.float64) - mean
    gram = None if orthonormal else span @ span.T
    u = _least_squares(d @ span.T, gram)
    inside = (u * u).sum(1) if gram is None else ((u @ gram) * u).sum(1)
    r2 = np.maximum((d * d).sum(1) - inside, 0.0)
    return SpanProblem(u, r2, gram, span.shape[1], span)


def _least_squares(proj: np.ndarray, gram: np.ndarray | None) -> np.ndarray:
    """Coordinates in the span from inner products with its rows (M, R); a 1e-9 ridge keeps nearly dependent
    rows (overlapping regions) solvable."""
    if gram is None:
        return proj
    return np.linalg.solve(gram + 1e-9 * np.trace(gram) / len(gram) * np.eye(len(gram)), proj.T).T


def coordinates_of(rows: np.ndarray, problem: SpanProblem) -> np.ndarray:
    """Least-squares coordinates (M, R) of vectors (M, 3V) in the span: how PCA targets become a starting A."""
    return _least_squares(rows @ problem.span.T, problem.gram)


# -- array backends ----------------------------------------------------------------------------------------------
class _Reductions:
    """Sums that numpy arrays and torch tensors spell alike (a positional axis)."""

    @staticmethod
    def sum_rows(x):
        return x.sum(0)

    @staticmethod
    def sum_cols(x):
        return x.sum(1)


class NumpyBackend(_Reductions):
    name = "cpu (numpy)"

    def __init__(self, dtype=np.float32):
        self.dtype = dtype

    def asarray(self, a):
        return np.asarray(a, dtype=self.dtype)

    def index(self, idx: np.ndarray):
        return idx

    def numpy(self, a) -> np.ndarray:
        return np.asarray(a, dtype=np.float64)

    def scalar(self, a) -> float:
        return float(a)

    tanh = staticmethod(np.tanh)
    exp = staticmethod(np.exp)
    sqrt = staticmethod(np.sqrt)

    @staticmethod
    def relu(x):
        return np.maximum(x, 0.0)


class TorchBackend(_Reductions):
    """The same operations on PyTorch tensors (CUDA), no autograd: the gradients are the hand-written ones."""

    def __init__(self, device: str = "cuda"):
        import torch

        self.torch = torch
        self.device = torch.device(device)
        self.name = f"{device} (PyTorch {torch.__version__}, {torch.cuda.get_device_name(self.device)})" \
            if device.startswith("cuda") else f"{device} (PyTorch {torch.__version__})"

    def asarray(self, a):
        return self.torch.as_tensor(np.asarray(a, dtype=np.float32), device=self.device)

    def index(self, idx: np.ndarray):
        return self.torch.as_tensor(idx, device=self.device, dtype=self.torch.long)

    def numpy(self, a) -> np.ndarray:
        return a.detach().cpu().numpy().astype(np.float64)

    def scalar(self, a) -> float:
        return float(a.item()) if hasattr(a, "item") else float(a)

    def tanh(self, x):
        return self.torch.tanh(x)

    def exp(self, x):
        return self.torch.exp(x)

    def sqrt(self, x):
        return self.torch.sqrt(x)

    def relu(self, x):
        return self.torch.clamp(x, min=0.0)


def choose_backend(device: str):
    """train.device: "auto" (CUDA through PyTorch when both are there, else numpy on the CPU), "cpu" or "cuda"."""
    if device == "cpu":
        return NumpyBackend()
    try:
        import torch

        cuda = torch.cuda.is_available()
    except ImportError:
        torch, cuda = None, False
    if device == "cuda" and not cuda:
        why = "PyTorch is not installed" if torch is None else "PyTorch finds no CUDA device"
        raise ValueError(f"train.device = cuda: {why} (use train.device = 'auto' or 'cpu')")
    return TorchBackend("cuda") if cuda else NumpyBackend()


# -- the network -------------------------------------------------------------------------------------------------
@dataclass
class MorphNet:
    """MLP weights (F -> ... -> K) with optional masks (local mode: block-diagonal, one network per bone group), the
    morph targets' coordinates A (K, R) in the span with an optional mask, and the learned mean offset a (R,)."""

    weights: list
    biases: list
    targets: np.ndarray
    offset: np.ndarray
    activation: str = "tanh"
    weight_masks: list | None = None
    target_mask: np.ndarray | None = None

    def params(self) -> list:
        return [*self.weights, *self.biases, self.targets, self.offset]

    def masks(self) -> list:
        wm = self.weight_masks or [None] * len(self.weights)
        return [*wm, *([None] * len(self.biases)), self.target_mask, None]


def glorot(rng: np.random.Generator, sizes: list[int], masks: list | None = None) -> tuple[list, list]:
    """Glorot-uniform weights and zero biases, as scikit-learn's MLP starts; masked weights start at zero."""
    weights, biases = [], []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        bound = np.sqrt(6.0 / (a + b))
        w = rng.uniform(-bound, bound, size=(a, b))
        if masks is not None and masks[i] is not None:
            w = w * masks[i]
        weights.append(w)
        biases.append(np.zeros(b))
    return weights, biases


def _act(be, name: str, pre):
    if name == "tanh":
        return be.tanh(pre)
    if name == "relu":
        return be.relu(pre)
    if name == "logistic":
        return 1.0 / (1.0 + be.exp(-pre))
    return pre


def _act_grad(name: str, pre, out):
    if name == "tanh":
        return 1.0 - out * out
    if name == "relu":
        return (pre > 0) * 1.0
    if name == "logistic":
        return out * (1.0 - out)
    return pre * 0.0 + 1.0


def forward(be, params: list, layers: int, activation: str, x):
    """Morph weights (B, K) and what the backward pass needs."""
    ws, bs = params[:layers], params[layers:2 * layers]
    h, cache = x, []
    for i, (w, b) in enumerate(zip(ws, bs)):
        pre = h @ w + b
        out = _act(be, activation, pre) if i < layers - 1 else pre
        cache.append((h, pre, out))
        h = out
    return h, cache


def loss_and_grads(be, params: list, layers: int, activation: str, x, u, r2, gram, n_coords: int,
                   l2: float) -> tuple[object, list]:
    """Mean squared vertex-coordinate error (cm^2) over the batch plus l2/2 |W|^2, and its gradient per parameter."""
    targets, offset = params[2 * layers], params[2 * layers + 1]
    w_out, cache = forward(be, params, layers, activation, x)
    e = offset + w_out @ targets - u  # (B, R)
    eg = e if gram is None else e @ gram
    batch = x.shape[0]
    data = (be.sum_cols(eg * e) + r2).sum() / (batch * n_coords)
    g_z = eg * (2.0 / (batch * n_coords))
    grads = [None] * len(params)
    grads[2 * layers + 1] = be.sum_rows(g_z)
    grads[2 * layers] = w_out.T @ g_z
    g = g_z @ targets.T
    reg = 0.0
    for i in range(layers - 1, -1, -1):
        h, pre, out = cache[i]
        if i < layers - 1:
            g = g * _act_grad(activation, pre, out)
        w = params[i]
        grads[i] = h.T @ g + l2 * w
        grads[layers + i] = be.sum_rows(g)
        reg = reg + 0.5 * l2 * (w * w).sum()
        if i > 0:
            g = g @ w.T
    return data + reg, grads


@dataclass
class FitSettings:
    epochs: int = 2000
    batch_size: int = 256
    learning_rate: float = 1e-3
    l2: float = 1.0  # train.morph_alpha: L2 on the MLP's weights, divided by the training poses
    validation_fraction: float = 0.1
    seed: int = 0


@dataclass
class FitResult:
    net: MorphNet
    epochs: int
    best_epoch: int
    train_rms_cm: list = field(default_factory=list)  # per epoch: the training loss as an RMS vertex distance
    val_rms_cm: list = field(default_factory=list)  # per epoch, on the validation poses (empty without)
    seconds: float = 0.0
    backend: str = ""
    stopped: str = ""


def _rms_cm(mse_per_coord: float) -> float:
    """A mean squared coordinate error (cm^2) as the RMS vertex distance (cm)."""
    return float(np.sqrt(3.0 * max(mse_per_coord, 0.0)))


def fit(net: MorphNet, x: np.ndarray, problem: SpanProblem, settings: FitSettings, backend=None,
        log: Callable[[str], None] | None = None) -> FitResult:
    """Adam on minibatches of the training poses; the validation poses (validation_fraction of them, when that is
    at least 20) pick the epoch kept (early stopping, PATIENCE) and halve the learning rate on a plateau."""
    be = backend or NumpyBackend()
    say = log or (lambda _m: None)
    rng = np.random.default_rng(settings.seed)
    n = len(x)
    perm = rng.permutation(n)
    n_val = int(n * settings.validation_fraction) if n * settings.validation_fraction >= 20 else 0
    val, tr = np.sort(perm[:n_val]), np.sort(perm[n_val:])
    layers = len(net.weights)
    params = [be.asarray(p) for p in net.params()]
    masks = [None if m is None else be.asarray(m) for m in net.masks()]
    gram = None if problem.gram is None else be.asarray(problem.gram)
    xs, us, r2 = be.asarray(x), be.asarray(problem.u), be.asarray(problem.r2)
    m1 = [p * 0.0 for p in params]
    m2 = [p * 0.0 for p in params]
    b1, b2, eps = 0.9, 0.999, 1e-8
    lr = settings.learning_rate
    l2 = settings.l2 / max(len(tr), 1)
    batch = max(1, min(settings.batch_size, len(tr)))
    best, best_params, best_epoch, since, since_lr = np.inf, [p * 1.0 for p in params], 0, 0, 0
    result = FitResult(net, 0, 0, backend=be.name)
    t0, step = time.perf_counter(), 0
    vi = be.index(val)
    for epoch in range(1, settings.epochs + 1):
        order = tr[rng.permutation(len(tr))]
        order_on_device = be.index(order)  # one transfer an epoch, sliced per batch
        total = 0.0
        for i0 in range(0, len(order), batch):
            idx = order_on_device[i0:i0 + batch]
            loss, grads = loss_and_grads(be, params, layers, net.activation, xs[idx], us[idx], r2[idx], gram,
                                         problem.n_coords, l2)
            step += 1
            for j, (p, g) in enumerate(zip(params, grads)):
                m1[j] = b1 * m1[j] + (1 - b1) * g
                m2[j] = b2 * m2[j] + (1 - b2) * g * g
                upd = (lr * np.sqrt(1 - b2 ** step) / (1 - b1 ** step)) * m1[j] / (be.sqrt(m2[j]) + eps)
                if masks[j] is not None:
                    upd = upd * masks[j]
                params[j] = p - upd
            total += be.scalar(loss) * len(order[i0:i0 + batch])
        result.train_rms_cm.append(_rms_cm(total / len(order)))
        if n_val:
            vloss, _g = loss_and_grads(be, params, layers, net.activation, xs[vi], us[vi], r2[vi], gram,
                                       problem.n_coords, 0.0)
            score = be.scalar(vloss)
            result.val_rms_cm.append(_rms_cm(score))
        else:
            score = total / len(order)
        if score < best * (1 - 1e-5):
            best, best_params, best_epoch, since, since_lr = score, [p * 1.0 for p in params], epoch, 0, 0
        else:
            since += 1
            since_lr += 1
        if since_lr >= LR_PATIENCE and lr > settings.learning_rate * LR_FLOOR:
            lr, since_lr = lr * 0.5, 0
        if epoch % 100 == 0:
            say(f"neural morph: epoch {epoch}, train RMS {result.train_rms_cm[-1] * 10:.2f} mm"
                + (f", validation {result.val_rms_cm[-1] * 10:.2f} mm" if n_val else "")
                + f", learning rate {lr:.2g}")
        result.epochs = epoch
        if since >= PATIENCE:
            result.stopped = f"no better validation loss in {PATIENCE} epochs" if n_val else \
                f"no better training loss in {PATIENCE} epochs"
            break
    else:
        result.stopped = f"the epoch cap (train.max_iter = {settings.epochs})"
    out = [be.numpy(p) for p in best_params]
    result.net = MorphNet(out[:layers], out[layers:2 * layers], out[2 * layers], out[2 * layers + 1],
                          net.activation, net.weight_masks, net.target_mask)
    result.best_epoch, result.seconds = best_epoch, time.perf_counter() - t0
    return result
