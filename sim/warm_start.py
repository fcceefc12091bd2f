"""The predicted start (settle.start = "predicted"): a pose-to-shape regression fitted on the first settled poses
of a run (the seed poses, settled the usual way: transition, hold, polish) gives every later pose a start near its
own equilibrium, with the body already on the pose, so the settle skips the transition and most of the creep
after it (issue 39, item 4). The regression is the ML Deformer's in miniature: PCA of the rest-space deltas, RBF
kernel ridge from the joints' 6D rotations to the coefficients, the result skinned into the pose. It only has to
be near: the settle, not the regression, decides where each pose ends (the force residual test).

Plain numpy and scikit-learn, picklable (it travels to the CPU worker processes with the job)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from poses import rotations as rot

MAX_COMPONENTS = 32  # PCA components of the deltas; the seed's first few hundred poses carry no more than that
RIDGE_ALPHA = 1e-2  # on standardised features and coefficients scaled to unit variance
GAMMA_TIMES_FEATURES = 0.3  # the RBF width (the training stage's cross-validation picks 0.1-0.6 x 1 / features)


def start_features(rotations: np.ndarray) -> np.ndarray:
    """(N, 6 J) the 6D rotation of every joint relative to its parent, from local rotations (N, J, 4)."""
    q = rot.canonical(np.asarray(rotations, dtype=np.float64))
    return np.concatenate([rot.to_6d(q[:, j]) for j in range(q.shape[1])], axis=1)


@dataclass
class StartPredictor:
    """Rest-space deltas (from the rest drape) predicted for any pose, fitted on settled (pose, delta) pairs."""

    feature_mean: np.ndarray  # (6J,)
    feature_scale: np.ndarray  # (6J,)
    pca: object  # sklearn PCA of the flattened deltas (V * 3)
    kernel_ridge: object  # sklearn KernelRidge: standardised features -> unit-variance PCA coefficients
    coeff_scale: np.ndarray  # (K,)
    poses: int  # how many seed poses it was fitted on

    @classmethod
    def fit(cls, rotations: np.ndarray, deltas: np.ndarray) -> "StartPredictor":
        """From seed poses' local rotations (n, J, 4) and their settled rest-space deltas (n, V, 3) cm (ok poses
        only: a failed pose's deltas are zero in the cache). Deterministic: no random state."""
        from sklearn.decomposition import PCA
        from sklearn.kernel_ridge import KernelRidge

        n = len(rotations)
        if n < 2 or len(deltas) != n:
            raise ValueError(f"a predicted start needs at least 2 settled seed poses with their deltas, got {n}")
        x = start_features(rotations)
        mean, scale = x.mean(axis=0), x.std(axis=0)
        scale = np.where(scale > 1e-9, scale, 1.0)  # a joint the sampler never moves
        xs = (x - mean) / scale
        flat = np.asarray(deltas, dtype=np.float64).reshape(n, -1)
        pca = PCA(n_components=min(MAX_COMPONENTS, n - 1), svd_solver="full").fit(flat)
        coeffs = pca.transform(flat)
        cscale = np.where(coeffs.std(axis=0) > 1e-12, coeffs.std(axis=0), 1.0)
        kr = KernelRidge(alpha=RIDGE_ALPHA, kernel="rbf", gamma=GAMMA_TIMES_FEATURES / xs.shape[1])
        return cls(mean, scale, pca, kr.fit(xs, coeffs / cscale), cscale, n)

    def predict(self, rotations: np.ndarray) -> np.ndarray:
        """(N, V, 3) cm rest-space deltas for local rotations (N, J, 4)."""
        xs = (start_features(rotations) - self.feature_mean) / self.feature_scale
        coeffs = np.asarray(self.kernel_ridge.predict(xs)).reshape(len(xs), -1) * self.coeff_scale
        return self.pca.inverse_transform(coeffs).reshape(len(xs), -1, 3)
