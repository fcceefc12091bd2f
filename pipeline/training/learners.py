"""The learners' parts of the model, apart from the estimator that combines them: the pose features (what a
learner sees of a pose), the MLP's activations, kernel ridge's cross-validated fit and its per-joint relevance
search, and the block-diagonal store of per-region MLPs. Plain numpy and scikit-learn; no cache, no file."""

from __future__ import annotations

import numpy as np

from poses import rotations as rot
from poses.skeleton import PARENTS, joint_indices

KR_ALPHAS = (1e-3, 1e-2, 1e-1, 1.0)  # kernel ridge: the ridge values cross-validation picks from
KR_GAMMA_TIMES_FEATURES = (0.03, 0.1, 0.3, 0.6, 1.2, 3.0)  # and the RBF widths, gamma x number of features
FEATURE_WIDTH = {"local_6d": 6, "body_matrix": 9}  # train.features: numbers per joint
RELEVANCE_FACTORS = (0.0, 0.5, 0.7, 1.4, 2.0)  # train.joint_relevance = cv: the steps tried on each joint's weight
RELEVANCE_POSES = 1000  # the weight search cross-validates on at most this many training poses (its cost is cubic)
RELEVANCE_ROUNDS = 3  # passes over the joints, fewer when a pass improves nothing


def pose_features(rotations: np.ndarray, joints, kind: str = "local_6d") -> np.ndarray:
    """(N, width * joints) features of local rotations (N, J, 4), one block per joint (train.features).
    body_matrix: the joint's rotation in the pelvis frame (its chain of local rotations from the pelvis down),
    row-major 3x3; the pelvis's own turn is left out unless the pelvis is one of `joints`."""
    idx = joint_indices(list(joints), "train.joints")
    q = rot.canonical(np.asarray(rotations, dtype=np.float64))
    if kind == "local_6d":
        return np.concatenate([rot.to_6d(q[:, j]) for j in idx], axis=1)
    if kind != "body_matrix":
        raise ValueError(f"train.features must be one of {sorted(FEATURE_WIDTH)}, got {kind!r}")
    chain = q.copy()
    if 0 not in idx:
        chain[:, 0] = rot.identity((len(q),))
    for j in range(1, q.shape[1]):  # parents come first
        chain[:, j] = rot.normalize(rot.multiply(chain[:, PARENTS[j]], q[:, j]))
    return np.concatenate([rot.to_matrix(chain[:, j]).reshape(len(q), 9) for j in idx], axis=1)


ACTIVATIONS = {
    "relu": lambda x: np.maximum(x, 0.0),
    "tanh": np.tanh,
    "logistic": lambda x: 1.0 / (1.0 + np.exp(-x)),
    "identity": lambda x: x,
}


def search_joint_weights(xs: np.ndarray, y: np.ndarray, width: int,
                         random_state: int = 0) -> tuple[np.ndarray, float, float, int]:
    """A weight per joint for the RBF kernel (automatic relevance, cheaply): coordinate descent over
    RELEVANCE_FACTORS on each joint's weight, with the ridge and width, scored by 5-fold CV on at most
    RELEVANCE_POSES of the standardised features xs (N, width * joints) and targets y (N, K). Returns the weights
    (root-mean-square 1, so the width grid of the final fit still applies), the CV MSE before and after, and the
    poses used."""
    from sklearn.kernel_ridge import KernelRidge
    from sklearn.model_selection import KFold

    rng = np.random.default_rng(random_state)
    pick = np.sort(rng.permutation(len(xs))[:RELEVANCE_POSES])
    x, t = xs[pick], y[pick]
    folds = list(KFold(n_splits=min(5, len(x)), shuffle=True, random_state=random_state).split(x))

    def cv_mse(weights: np.ndarray, alpha: float, gamma: float) -> float:
        xw = x * np.repeat(weights, width)
        err = 0.0
        for tr, te in folds:
            m = KernelRidge(kernel="rbf", alpha=alpha, gamma=gamma).fit(xw[tr], t[tr])
            err += float(((m.predict(xw[te]) - t[te]) ** 2).sum())
        return err / len(x)

    alpha, gamma = 1e-2, 0.1 / x.shape[1]
    weights = np.ones(x.shape[1] // width)
    start = best = cv_mse(weights, alpha, gamma)
    for _ in range(RELEVANCE_ROUNDS):
        before = best
        for j in range(len(weights)):
            for factor in RELEVANCE_FACTORS:
                trial = weights.copy()
                trial[j] *= factor
                if trial.max() <= 0:
                    continue
                e = cv_mse(trial, alpha, gamma)
                if e < best:
                    best, weights = e, trial
        for a, g in ((alpha / 3, gamma), (alpha * 3, gamma), (alpha, gamma / 1.5), (alpha, gamma * 1.5)):
            e = cv_mse(weights, a, g)
            if e < best:
                best, alpha, gamma = e, a, g
        if best >= before * (1 - 1e-4):
            break
    return weights / np.sqrt(np.mean(weights ** 2)), start, best, len(x)


def cv_kernel_ridge(xs: np.ndarray, y: np.ndarray, random_state: int = 0):
    """An RBF KernelRidge fitted on xs -> y with the ridge (KR_ALPHAS) and the width (KR_GAMMA_TIMES_FEATURES /
    features) picked by 5-fold CV."""
    from sklearn.kernel_ridge import KernelRidge
    from sklearn.model_selection import GridSearchCV, KFold

    grid = {"alpha": list(KR_ALPHAS), "gamma": [c / xs.shape[1] for c in KR_GAMMA_TIMES_FEATURES]}
    folds = KFold(n_splits=min(5, len(xs)), shuffle=True, random_state=random_state)
    search = GridSearchCV(KernelRidge(kernel="rbf"), grid, cv=folds, scoring="neg_mean_squared_error")
    return search.fit(xs, y).best_estimator_


def _block_diagonal(nets: list, n_features: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Several MLPs (each on its own feature columns, all of one depth and activation) as one: layer weights
    block-diagonal, the first layer reading each net's columns; the outputs are the nets' outputs in order. The
    same forward pass (numpy, ONNX) then runs one network or one per region."""
    layers = len(nets[0][1].coefs_)
    weights, biases = [], []
    for layer in range(layers):
        rows = n_features if layer == 0 else sum(net.coefs_[layer - 1].shape[1] for _c, net in nets)
        cols = sum(net.coefs_[layer].shape[1] for _c, net in nets)
        w = np.zeros((rows, cols))
        r0 = c0 = 0
        for feature_cols, net in nets:
            wl = net.coefs_[layer]
            if layer == 0:
                w[feature_cols, c0:c0 + wl.shape[1]] = wl
            else:
                w[r0:r0 + wl.shape[0], c0:c0 + wl.shape[1]] = wl
                r0 += wl.shape[0]
            c0 += wl.shape[1]
        weights.append(w)
        biases.append(np.concatenate([net.intercepts_[layer] for _c, net in nets]).astype(np.float64))
    return weights, biases


def _block_masks(feature_cols: list[np.ndarray], n_features: int, hidden: list[int], outputs: int) -> list[np.ndarray]:
    """The 0/1 masks of a block-diagonal MLP (the layout `_block_diagonal` stores): network g reads its feature
    columns, keeps to its own hidden units and writes its `outputs` outputs. Local mode trains inside them."""
    parts = len(feature_cols)
    sizes = [*hidden, outputs]
    masks = []
    for layer, width in enumerate(sizes):
        rows = n_features if layer == 0 else sizes[layer - 1] * parts
        m = np.zeros((rows, width * parts))
        for g, cols in enumerate(feature_cols):
            out = slice(g * width, (g + 1) * width)
            if layer == 0:
                m[np.asarray(cols), out] = 1.0
            else:
                m[g * sizes[layer - 1]:(g + 1) * sizes[layer - 1], out] = 1.0
        masks.append(m)
    return masks
