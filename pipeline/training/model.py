"""The ML-Deformer "Nearest Neighbor Model": PCA basis + a learner (pose -> coefficients: RBF kernel ridge by
default, or an MLP) + nearest-neighbour residuals.

    low  = mean_delta + coeffs(pose) @ basis        (PCA on rest-space deltas; the learner predicts coeffs)
    high = blend of the residuals of the keyframes whose coefficients are nearest to coeffs(pose)
    vertices = LBS(rest + low + high)

`NearestNeighborDeformer` is a scikit-learn estimator (get_params / set_params / clone work): `fit(rotations,
deltas)`, `predict(rotations) -> deltas` (rest space). `GarmentModel` holds it with the skinning data and poses the
garment. scikit-learn trains the PCA and the learner; inference is a small numpy forward pass, so a saved model (one
.npz: arrays + versioned JSON metadata, no pickle) predicts exactly what the trained one did.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from sklearn.base import BaseEstimator

from poses.atomic import save_npz_atomic
from sim.character import Character
from sim.skinning import SkinWeights, lbs

from pipeline.config import REGIONS_NEED_MLP
from pipeline.errors import UserError
from pipeline.training.learners import (ACTIVATIONS, FEATURE_WIDTH, _block_diagonal, _block_masks, cv_kernel_ridge,
                                        pose_features, search_joint_weights)

MODEL_FORMAT = "clothgen.nearest_neighbor_model"
MODEL_VERSION = 1
LEARNERS = ("kernel_ridge", "mlp", "neural_morph")  # train.learner


class ModelError(UserError, ValueError):
    """Missing, unreadable or incompatible model file (the CLI prints it as one line)."""


def _read_flat(read: Callable[[int, int], np.ndarray], n: int, v: int) -> np.ndarray:
    """Every pose's deltas as one float32 array (n, 3v), read in blocks."""
    flat = np.empty((n, 3 * v), dtype=np.float32)
    for i0 in range(0, n, 512):
        flat[i0:i0 + 512] = np.asarray(read(i0, min(n, i0 + 512))).reshape(-1, 3 * v)
    return flat


def region_columns(share: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A region's vertices (those it has a share of above 1e-3) and their x, y, z columns in (N, 3V) deltas."""
    support = np.flatnonzero(share > 1e-3)
    return support, (3 * support[:, None] + np.arange(3)).ravel()


@dataclass
class SkinningData:
    """What `predict` needs to pose the garment: rest drape, skin weights, skeleton."""

    rest_vertices: np.ndarray  # (V, 3)
    skin_indices: np.ndarray  # (V, 4)
    skin_weights: np.ndarray  # (V, 4)
    tpose_joints: np.ndarray  # (J, 3)
    bind_rotations: np.ndarray  # (J, 4)
    faces: np.ndarray  # (F, 3), for viewers and reports


class NearestNeighborDeformer(BaseEstimator):
    """Pose -> rest-space deltas, a scikit-learn estimator. X: local joint rotations (N, J, 4), quaternions x, y, z, w;
    y: rest-space deltas (N, V, 3) cm, or a reader y(i0, i1) for sets too big for memory. `predict` returns deltas
    (N, V, 3).

    Its __init__ parameters are the [train] config keys of the same names (the one parameter list):
    n_components: PCA basis size; hidden_layers, activation, alpha (L2), learning_rate_init, max_iter, batch_size,
    validation_fraction (early stopping): the MLP; knn_k: nearest keyframes blended (inverse distance);
    nn_residual: a keyframe's value is its delta minus the prediction or minus the PCA reconstruction; nn_falloff:
    the residual fades as exp(-(d / (falloff * key spacing))^2), 0: never; detail: how keyframe residuals are
    blended: "nearest" (the knn_k nearest, inverse distance, faded by nn_falloff) or "rbf" (Unreal's Detail Pose
    Model idea: Gaussian radial basis functions of width nn_falloff * key spacing (1 x when 0) on every keyframe,
    weights solved so each keyframe gets exactly its own residual back); regions: "none" (one PCA and one MLP for
    the garment) or "bone_groups" (one PCA of n_components and one MLP per bone group, each fed only its own joints,
    blended by skin weight: pipeline.training.regions; fit then needs `vertex_shares`); learner: "mlp",
    "kernel_ridge" (the estimator's default: pose -> coefficients by RBF kernel ridge regression, width and
    regularisation chosen by 5-fold cross-validation on the training poses: docs/benchmarks/fidelity.md; regions =
    none only) or "neural_morph" (below; the config's "auto" is decided by pipeline.training.train.make_estimator);
    joints: the joints whose rotations are the pose features (`clothgen train` fills in the dataset's poses.joints
    when empty);
    features: "local_6d" (each joint's rotation relative to its parent, 6D) or "body_matrix" (each joint's rotation
    in the pelvis frame, its parents' turns included, as a 3x3 matrix: how an arm hangs, whatever the joints that
    made it; the pelvis's own turn counts only when it is one of the joints); joint_relevance: "none" (every joint
    weighs the same) or "cv" (a weight per joint, searched by 5-fold CV of a kernel ridge, for either learner: a joint
    that does not move the garment, an elbow under a T-shirt, drops out; the weights fold into x_scale_, so
    inference and the ONNX graph are unchanged); random_state: PCA, MLP;
    learner = "neural_morph" (Unreal's Neural Morph Model: pipeline.training.morph_net): the MLP's outputs weight
    morph targets that are learned with it, started from the PCA basis, by gradient descent on the vertex error
    (the MLP keys: hidden_layers, activation, learning_rate_init, max_iter epochs, batch_size,
    validation_fraction; its own L2, morph_alpha, on the weights divided by the training poses: 3 was the best of
    0.3 / 1 / 3 / 10 at 5000-9000 poses of the full shirt, 100 and above collapse it to the mean,
    docs/benchmarks/neural_morph.md);
    regions = bone_groups is its local mode (one network and one set of targets per bone
    group); device: where it trains ("auto": CUDA through PyTorch when there, else numpy on the CPU); morph_span:
    the targets live in this many principal directions of the training deltas (all of them while the set has fewer
    poses); the PCA floor stays the PCA's. incremental_pca_batch > 0: IncrementalPCA over batches of this size."""

    def __init__(self, n_components: int = 128, hidden_layers: tuple = (256, 256), activation: str = "tanh",
                 alpha: float = 1e-4, learning_rate_init: float = 1e-3, max_iter: int = 2000, batch_size: int = 256,
                 validation_fraction: float = 0.1, knn_k: int = 1, nn_residual: str = "prediction",
                 nn_falloff: float = 1.0, detail: str = "nearest", regions: str = "none", learner: str = "kernel_ridge",
                 joints: tuple = (), features: str = "body_matrix", joint_relevance: str = "cv", random_state: int = 0,
                 device: str = "auto", morph_span: int = 1024, morph_alpha: float = 3.0,
                 incremental_pca_batch: int = 0):
        self.n_components = n_components
        self.hidden_layers = hidden_layers
        self.activation = activation
        self.alpha = alpha
        self.learning_rate_init = learning_rate_init
        self.max_iter = max_iter
        self.batch_size = batch_size
        self.validation_fraction = validation_fraction
        self.knn_k = knn_k
        self.nn_residual = nn_residual
        self.nn_falloff = nn_falloff
        self.detail = detail
        self.regions = regions
        self.learner = learner
        self.joints = joints
        self.features = features
        self.joint_relevance = joint_relevance
        self.random_state = random_state
        self.device = device
        self.morph_span = morph_span
        self.morph_alpha = morph_alpha
        self.incremental_pca_batch = incremental_pca_batch

    def _check_params(self) -> None:
        """Raised at fit, not in __init__ (scikit-learn's contract: set_params and clone must not validate)."""
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"train.activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        if self.nn_residual not in ("prediction", "reconstruction"):
            raise ValueError(f"train.nn_residual must be prediction or reconstruction, got {self.nn_residual!r}")
        if self.regions not in ("none", "bone_groups"):
            raise ValueError(f"train.regions must be none or bone_groups, got {self.regions!r}")
        if self.learner not in LEARNERS:
            raise ValueError(f"train.learner must be one of {', '.join(LEARNERS)}, got {self.learner!r}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"train.device must be auto, cpu or cuda, got {self.device!r}")
        if self.morph_span < 1:
            raise ValueError(f"train.morph_span must be >= 1, got {self.morph_span}")
        if self.morph_alpha < 0:
            raise ValueError(f"train.morph_alpha must be >= 0, got {self.morph_alpha}")
        if self.learner == "kernel_ridge" and self.regions != "none":
            raise ValueError(REGIONS_NEED_MLP)
        if self.features not in FEATURE_WIDTH:
            raise ValueError(f"train.features must be one of {sorted(FEATURE_WIDTH)}, got {self.features!r}")
        if self.joint_relevance not in ("none", "cv"):
            raise ValueError(f"train.joint_relevance must be none or cv, got {self.joint_relevance!r}")
        if self.detail not in ("nearest", "rbf"):
            raise ValueError(f"train.detail must be nearest or rbf, got {self.detail!r}")
        if self.knn_k < 1:
            raise ValueError(f"train.knn_k must be >= 1, got {self.knn_k}")
        if self.nn_falloff < 0:
            raise ValueError(f"train.nn_falloff must be >= 0, got {self.nn_falloff}")
        if self.n_components < 1:
            raise ValueError(f"train.n_components must be >= 1, got {self.n_components}")
        if not self.joints:
            raise ValueError("train.joints: the pose features need at least one joint")

    def __sklearn_is_fitted__(self) -> bool:
        return hasattr(self, "basis_")

    # -- features ---------------------------------------------------------------------------------------------
    def pose_features(self, rotations: np.ndarray) -> np.ndarray:
        """Pose features (N, width * joints) of local rotations (N, J, 4), as `features` says: the 6D local
        rotations or the pelvis-frame rotation matrices of the model's joints, one block per joint."""
        return pose_features(rotations, self.joints, self.features)

    # -- training ---------------------------------------------------------------------------------------------
    def fit(self, X: np.ndarray, y: np.ndarray | Callable[[int, int], np.ndarray],
            key_rotations: np.ndarray | None = None, key_deltas: np.ndarray | None = None,
            log: Callable[[str], None] | None = None,
            vertex_shares: dict[str, np.ndarray] | None = None) -> "NearestNeighborDeformer":
        """X: rotations (N, J, 4); y: deltas (N, V, 3), or a reader y(i0, i1) for sets too big for memory;
        key_rotations / key_deltas: the keyframes of the nearest-neighbour part (optional); vertex_shares: per
        region, each vertex's share (V,) (regions = bone_groups)."""
        self._check_params()
        rotations, deltas = np.asarray(X, dtype=np.float64), y
        if rotations.ndim != 3 or rotations.shape[2] != 4:
            raise ValueError(f"X must be joint rotations (N, J, 4), got shape {rotations.shape}")
        p = self
        say = log or (lambda _m: None)
        n = len(rotations)
        read = deltas if callable(deltas) else (lambda i0, i1: deltas[i0:i1])
        v = int(np.asarray(read(0, 1)).shape[1])
        # regions and the neural morph need every pose's deltas in memory (float32: half the size): read once
        flat = _read_flat(read, n, v) if p.learner == "neural_morph" or p.regions != "none" else None
        if flat is not None:
            read = lambda i0, i1: flat[i0:i1].reshape(i1 - i0, v, 3).astype(np.float64)  # noqa: E731
        if p.n_components >= n:
            raise ValueError(f"train.n_components = {p.n_components} needs more than {n} training poses")
        x = self.pose_features(rotations)
        self.x_mean_ = x.mean(axis=0)
        self.x_scale_ = np.where(x.std(axis=0) > 1e-8, x.std(axis=0), 1.0)
        xs = (x - self.x_mean_) / self.x_scale_
        self.x_min_, self.x_max_ = xs.min(axis=0), xs.max(axis=0)
        if p.regions == "none":
            coeffs = self._fit_pca(read, n, v)
            parts = [("garment", np.arange(xs.shape[1]), coeffs)]
            self.region_info_ = []
        else:
            if not vertex_shares:
                raise ValueError("train.regions = bone_groups needs the garment's region shares (vertex_shares)")
            parts = self._fit_region_pcas(flat, vertex_shares)
        say(f"PCA: {self.basis_.shape[0]} components explain {100 * self.explained_variance_ratio_.sum():.2f} % of "
            f"the delta variance" + (f" ({len(parts)} regions: " + ", ".join(
                f"{r['name']} {r['vertices']} vertices, joints {'/'.join(r['joints'])}" for r in self.region_info_)
                + ")" if self.region_info_ else ""))
        # one global output scale keeps the MSE proportional to the vertex error (the bases are orthonormal)
        self.y_scale_ = float(np.sqrt(np.mean(parts[0][2][:, 0] ** 2))) or 1.0
        self.kr_support_ = self.kr_dual_ = None
        self.kr_gamma_ = self.kr_alpha_ = float("nan")
        self.joint_weights_ = np.ones(len(self.joints))
        if p.joint_relevance == "cv":  # every region's coefficients are the search's targets
            self.joint_weights_, start, best, used = search_joint_weights(
                xs, np.concatenate([c for _n, _c, c in parts], axis=1) / self.y_scale_, FEATURE_WIDTH[p.features],
                self.random_state)
            say(f"joint relevance (5-fold CV on {used} poses, MSE {start:.4g} -> {best:.4g}): " + ", ".join(
                f"{j} {w:.2f}" for j, w in zip(self.joints, self.joint_weights_)))
            per_feature = np.repeat(np.maximum(self.joint_weights_, 1e-6), FEATURE_WIDTH[p.features])
            self.x_scale_ = self.x_scale_ / per_feature  # a weight of 0 leaves that joint's features ~0
            xs = xs * per_feature
            self.x_min_, self.x_max_ = xs.min(axis=0), xs.max(axis=0)
        self.morph_info_ = {}
        if p.learner == "kernel_ridge":
            self._fit_kernel_ridge(xs, parts[0][2] / self.y_scale_, say)
            self.weights_, self.biases_ = [], []
            self.mlp_iterations_, self.mlp_validation_ = 0, float("nan")
        elif p.learner == "neural_morph":
            self._fit_neural_morph(xs, flat, parts, vertex_shares, say)
        else:
            self._fit_mlps(xs, parts, say)
        self.keys_ = np.zeros((0, self.basis_.shape[0]))
        self.values_ = np.zeros((0, 3 * v))
        self.key_spacing_ = 1.0
        if key_rotations is not None and len(key_rotations):
            self.set_keyframes(key_rotations, key_deltas)
            say(f"nearest neighbours: {len(self.keys_)} keyframes, k = {p.knn_k}, residual = {p.nn_residual}, "
                f"detail = {p.detail}")
        return self

    def _fit_mlps(self, xs: np.ndarray, parts: list, say) -> None:
        """One MLP per part (the garment, or each region on its own joints), stored as one block-diagonal MLP."""
        nets = [self._fit_mlp(xs[:, cols], c / self.y_scale_) for _name, cols, c in parts]
        self.weights_, self.biases_ = _block_diagonal([(cols, net) for (_n, cols, _c), net in zip(parts, nets)],
                                                      xs.shape[1])
        self.mlp_iterations_ = int(max(net.n_iter_ for net in nets))
        scores = [max(net.validation_scores_) for net in nets if getattr(net, "validation_scores_", None)]
        self.mlp_validation_ = float(np.mean(scores)) if scores else float("nan")
        say(f"MLP: {self.mlp_iterations_} epochs" + (f", validation R^2 {self.mlp_validation_:.4f}" if scores else
                                                     f", no early stopping ({len(xs)} poses)")
            + (f" ({len(nets)} networks, one per region)" if len(nets) > 1 else ""))

    def _fit_neural_morph(self, xs: np.ndarray, flat: np.ndarray, parts: list,
                          shares: dict[str, np.ndarray] | None, say) -> None:
        """The MLP and the morph targets trained together on the vertex error (morph_net), started from the PCA
        basis (one per region in local mode) scaled by each component's spread, so the network's outputs start
        near unit size. Afterwards `mean + MLP(x) @ basis` is the model, as for the MLP learner."""
        from pipeline.training import morph_net as mn

        p = self
        backend = mn.choose_backend(p.device)
        k_all = self.basis_.shape[0]
        spread = np.concatenate([c.std(axis=0) for _n, _c, c in parts])
        spread = np.where(spread > 1e-12, spread, 1.0)
        if not self.region_info_:
            span = mn.principal_span(flat - self.mean_, p.morph_span)
            problem = mn.span_problem(flat, self.mean_, span, orthonormal=True)
            groups_of_rows, groups_of_targets = None, None
        else:  # local mode: each region's targets in its own principal directions, scaled by the vertices' shares
            rows, groups_of_rows = [], []
            per_region = max(1, p.morph_span // len(shares))
            for g, (name, share) in enumerate(shares.items()):
                support, cols = region_columns(share)
                sub = flat[:, cols].astype(np.float64)
                q = mn.principal_span(sub - sub.mean(axis=0), per_region)
                full = np.zeros((len(q), flat.shape[1]))
                full[:, cols] = q * np.repeat(share[support], 3)
                rows.append(full)
                groups_of_rows += [g] * len(q)
            span = np.vstack(rows)
            problem = mn.span_problem(flat, self.mean_, span, orthonormal=False)
            groups_of_rows = np.asarray(groups_of_rows)
            groups_of_targets = np.repeat(np.arange(len(parts)), p.n_components)
        targets = mn.coordinates_of(self.basis_ * spread[:, None], problem)
        target_mask = weight_masks = None
        sizes = [xs.shape[1], *p.hidden_layers, k_all]
        if groups_of_rows is not None:
            target_mask = (groups_of_targets[:, None] == groups_of_rows[None]).astype(np.float64)
            targets = targets * target_mask
            weight_masks = _block_masks([cols for _n, cols, _c in parts], xs.shape[1], list(p.hidden_layers),
                                        p.n_components)
            sizes = [xs.shape[1], *(h * len(parts) for h in p.hidden_layers), k_all]
        weights, biases = mn.glorot(np.random.default_rng(p.random_state), sizes, weight_masks)
        net = mn.MorphNet(weights, biases, targets, np.zeros(len(span)), p.activation, weight_masks, target_mask)
        floor = float(np.sqrt(problem.r2.mean() / flat.shape[1] * 3.0)) * 10.0
        say(f"neural morph: {k_all} morph targets in {len(span)} principal directions of the training deltas "
            f"(what they miss: {floor:.3f} mm RMS), training on {backend.name}")
        settings = mn.FitSettings(p.max_iter, p.batch_size, p.learning_rate_init, p.morph_alpha,
                                  p.validation_fraction, p.random_state)
        result = mn.fit(net, xs, problem, settings, backend, say)
        self.weights_, self.biases_ = result.net.weights, result.net.biases
        self.basis_ = result.net.targets @ span
        self.mean_ = self.mean_ + result.net.offset @ span
        self.y_scale_ = 1.0
        self.mlp_iterations_ = result.epochs
        best_val = result.val_rms_cm[result.best_epoch - 1] if result.val_rms_cm else float("nan")
        self.mlp_validation_ = float("nan")
        self.morph_info_ = {"epochs": result.epochs, "best_epoch": result.best_epoch, "stopped": result.stopped,
                            "device": result.backend, "seconds": result.seconds, "span_rank": int(len(span)),
                            "span_miss_mm": floor, "validation_rms_mm": 10.0 * best_val,
                            "train_rms_mm": 10.0 * result.train_rms_cm[result.best_epoch - 1]}
        say(f"neural morph: {result.epochs} epochs in {result.seconds:.1f} s on {result.backend}, kept epoch "
            f"{result.best_epoch} (validation RMS {10 * best_val:.2f} mm); stopped: {result.stopped}")

    def _fit_pca(self, read: Callable[[int, int], np.ndarray], n: int, v: int) -> np.ndarray:
        """One PCA for the whole garment (IncrementalPCA over batches when asked); the training coefficients."""
        from sklearn.decomposition import PCA, IncrementalPCA

        p = self
        if p.incremental_pca_batch > 0:
            bs = max(p.incremental_pca_batch, p.n_components)
            pca = IncrementalPCA(n_components=p.n_components, batch_size=bs)
            for i0 in range(0, n, bs):
                chunk = np.asarray(read(i0, min(n, i0 + bs)), dtype=np.float64).reshape(-1, 3 * v)
                if len(chunk) < p.n_components:  # IncrementalPCA needs batches of at least n_components
                    break
                pca.partial_fit(chunk)
            coeffs = np.concatenate([pca.transform(np.asarray(read(i0, min(n, i0 + bs)),
                                                              dtype=np.float64).reshape(-1, 3 * v))
                                     for i0 in range(0, n, bs)])
        else:
            flat = np.asarray(read(0, n), dtype=np.float64).reshape(n, 3 * v)
            pca = PCA(n_components=p.n_components, svd_solver="randomized", random_state=p.random_state)
            coeffs = pca.fit_transform(flat)
        self.mean_ = pca.mean_.astype(np.float64)
        self.basis_ = pca.components_.astype(np.float64)  # (K, 3V), orthonormal rows
        self.explained_variance_ratio_ = pca.explained_variance_ratio_.astype(np.float64)
        self.proj_, self.proj_offset_ = self.basis_, self.mean_ @ self.basis_.T
        self.floor_mean_, self.floor_basis_ = self.mean_, self.basis_  # the PCA floor's (a learner may move basis_)
        return coeffs

    def _fit_region_pcas(self, flat: np.ndarray,
                         shares: dict[str, np.ndarray]) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """A PCA per region on the vertices it covers; the blended low-frequency part is still `mean + c @ basis`
        (basis rows: each region's components scaled by its vertices' shares), so inference and the ONNX graph
        are unchanged. proj_ / proj_offset_ project true deltas on the regional bases (the floor)."""
        from sklearn.decomposition import PCA

        from pipeline.training.regions import region_joints

        p = self
        n, v = len(flat), flat.shape[1] // 3
        width = FEATURE_WIDTH[self.features]
        joint_cols = {j: width * i + np.arange(width) for i, j in enumerate(self.joints)}
        self.mean_ = np.zeros(3 * v)
        basis, proj, offset, ratios, parts, self.region_info_ = [], [], [], [], [], []
        total_var = float(flat.astype(np.float64).var(axis=0).sum()) or 1.0
        for name, share in shares.items():
            support, cols = region_columns(share)
            sub = flat[:, cols].astype(np.float64)
            pca = PCA(n_components=p.n_components, svd_solver="randomized", random_state=p.random_state)
            c = pca.fit_transform(sub)
            w = np.repeat(share[support], 3)
            comp = np.zeros((p.n_components, 3 * v))
            comp[:, cols] = pca.components_
            proj.append(comp)
            offset.append(pca.mean_ @ pca.components_.T)
            scaled = np.zeros_like(comp)
            scaled[:, cols] = pca.components_ * w
            basis.append(scaled)
            self.mean_[cols] += w * pca.mean_
            ratios.append(pca.explained_variance_ratio_ * float(sub.var(axis=0).sum()) / total_var)
            joints = region_joints(name, self.joints)
            parts.append((name, np.concatenate([joint_cols[j] for j in joints]), c))
            self.region_info_.append({"name": name, "vertices": int(len(support)), "joints": joints})
        self.basis_, self.proj_, self.proj_offset_ = np.vstack(basis), np.vstack(proj), np.concatenate(offset)
        self.floor_mean_, self.floor_basis_ = self.mean_, self.basis_
        # explained share of the blended reconstruction, spread over the components by the regions' own ratios
        resid = sum(float(((flat[i0:i0 + 512] - self.reconstruct_flat(flat[i0:i0 + 512].astype(np.float64))) ** 2)
                          .sum()) for i0 in range(0, n, 512))
        explained = 1.0 - resid / (total_var * n)
        r = np.concatenate(ratios)
        self.explained_variance_ratio_ = r * explained / max(float(r.sum()), 1e-12)
        return parts

    def _fit_kernel_ridge(self, xs: np.ndarray, y: np.ndarray, say) -> None:
        """RBF kernel ridge regression of the scaled coefficients on the standardised features; the kernel width
        (as a multiple of 1 / features, so the grid fits any joint count) and the ridge by 5-fold CV."""
        f = xs.shape[1]
        best = cv_kernel_ridge(xs, y, self.random_state)
        self.kr_support_ = xs.copy()
        self.kr_dual_ = np.asarray(best.dual_coef_, dtype=np.float64).reshape(len(xs), -1)
        self.kr_gamma_, self.kr_alpha_ = float(best.gamma), float(best.alpha)
        say(f"kernel ridge: RBF gamma {self.kr_gamma_:.4g} (= {self.kr_gamma_ * f:.2g} / features), alpha "
            f"{self.kr_alpha_:g}, by 5-fold cross-validation over {len(xs)} poses")

    def _fit_mlp(self, x: np.ndarray, y: np.ndarray):
        from sklearn.neural_network import MLPRegressor

        p = self
        n = len(x)
        # early stopping needs a validation split of a useful size; tiny (preview) sets train to max_iter / tol
        early = n * p.validation_fraction >= 20
        fit_n = int(n * (1.0 - p.validation_fraction)) if early else n
        mlp = MLPRegressor(hidden_layer_sizes=p.hidden_layers, activation=p.activation, alpha=p.alpha,
                           learning_rate_init=p.learning_rate_init, max_iter=p.max_iter,
                           batch_size=max(1, min(p.batch_size, fit_n)), early_stopping=early,
                           validation_fraction=p.validation_fraction, n_iter_no_change=50,
                           random_state=p.random_state)
        return mlp.fit(x, y)

    def set_keyframes(self, key_rotations: np.ndarray, key_deltas: np.ndarray) -> None:
        """key = the keyframe's predicted coefficients; value = its residual over the low-frequency part."""
        kd = np.asarray(key_deltas, dtype=np.float64).reshape(len(key_rotations), -1)
        c = self.predict_coeffs(key_rotations)
        low = self.mean_ + c @ self.basis_ if self.nn_residual == "prediction" else self.reconstruct_flat(kd)
        self.keys_ = c
        self.values_ = kd - low
        # typical spacing of the keyframes in coefficient space: median distance to the nearest other keyframe
        if len(c) >= 2:
            d = np.linalg.norm(c[:, None] - c[None], axis=2)
            np.fill_diagonal(d, np.inf)
            self.key_spacing_ = float(np.median(d.min(axis=1)))
        else:
            self.key_spacing_ = float(np.sqrt(np.mean(c * c))) if len(c) else 1.0

    def _rbf_width(self) -> float:
        return (self.nn_falloff or 1.0) * max(self.key_spacing_, 1e-12)

    def _rbf_weights(self) -> np.ndarray:
        """(M, 3V): the Gaussian RBF weights that give every keyframe its own residual back; a 1e-6 ridge keeps
        the solve defined when two keyframes coincide. Derived from keys and values, so a loaded model has them."""
        cached = getattr(self, "_rbf_cache", None)
        if cached is not None and cached[0] is self.values_:
            return cached[1]
        d = np.linalg.norm(self.keys_[:, None] - self.keys_[None], axis=2)
        phi = np.exp(-((d / self._rbf_width()) ** 2))
        weights = np.linalg.solve(phi + 1e-6 * np.eye(len(phi)), self.values_)
        self._rbf_cache = (self.values_, weights)
        return weights

    # -- inference --------------------------------------------------------------------------------------------
    def _check(self) -> None:
        if not self.__sklearn_is_fitted__():
            from sklearn.exceptions import NotFittedError

            raise NotFittedError("the model is not fitted: call fit first")

    def predict_coeffs(self, rotations: np.ndarray) -> np.ndarray:
        self._check()
        x = (self.pose_features(rotations) - self.x_mean_) / self.x_scale_
        h = np.clip(x, self.x_min_, self.x_max_)  # no extrapolation beyond the training range
        if self.learner == "kernel_ridge":
            s = self.kr_support_
            d2 = (h * h).sum(1)[:, None] + (s * s).sum(1)[None] - 2.0 * h @ s.T
            return (np.exp(-self.kr_gamma_ * np.maximum(d2, 0.0)) @ self.kr_dual_) * self.y_scale_
        act = ACTIVATIONS[self.activation]
        for i, (w, b) in enumerate(zip(self.weights_, self.biases_)):
            h = h @ w + b
            if i < len(self.weights_) - 1:
                h = act(h)
        return h * self.y_scale_

    def reconstruct_flat(self, flat_deltas: np.ndarray) -> np.ndarray:
        """PCA projection of true deltas (N, 3V): the best the basis (or the regional bases) can do. A neural morph
        model's targets are learned, so its floor is still the PCA's (floor_mean_, floor_basis_)."""
        c = flat_deltas @ self.proj_.T - self.proj_offset_
        return self.floor_mean_ + c @ self.floor_basis_

    def high_frequency(self, coeffs: np.ndarray) -> np.ndarray:
        if len(self.keys_) == 0:
            return np.zeros((len(coeffs), self.values_.shape[1]))
        d = np.linalg.norm(coeffs[:, None, :] - self.keys_[None], axis=2)
        if self.detail == "rbf":
            return np.exp(-((d / self._rbf_width()) ** 2)) @ self._rbf_weights()
        k = min(self.knn_k, len(self.keys_))
        idx = np.argsort(d, axis=1, kind="stable")[:, :k]
        dk = np.take_along_axis(d, idx, axis=1)
        w = 1.0 / (dk + 1e-6)
        w /= w.sum(axis=1, keepdims=True)
        if self.nn_falloff > 0:
            scale = self.nn_falloff * max(self.key_spacing_, 1e-12)
            w *= np.exp(-((dk[:, :1] / scale) ** 2))
        return np.einsum("nk,nkd->nd", w, self.values_[idx])

    def predict(self, X: np.ndarray, use_nn: bool = True) -> np.ndarray:
        """Rest-space deltas (N, V, 3) for rotations X (N, J, 4): what `fit` learned."""
        c = self.predict_coeffs(X)
        out = self.mean_ + c @ self.basis_
        if use_nn:
            out = out + self.high_frequency(c)
        return out.reshape(len(c), -1, 3)

    def mlp_estimator(self):
        """The trained MLP as a fitted scikit-learn MLPRegressor, rebuilt from the weights (for skl2onnx): a saved
        model exports as well as a freshly trained one."""
        from sklearn.neural_network import MLPRegressor

        self._check()
        mlp = MLPRegressor(hidden_layer_sizes=tuple(int(w.shape[1]) for w in self.weights_[:-1]),
                           activation=self.activation)
        mlp.coefs_ = [np.asarray(w) for w in self.weights_]
        mlp.intercepts_ = [np.asarray(b) for b in self.biases_]
        mlp.n_layers_ = len(self.weights_) + 1
        mlp.n_outputs_ = self.weights_[-1].shape[1]
        mlp.out_activation_ = "identity"
        mlp.n_features_in_ = self.weights_[0].shape[0]
        mlp.n_iter_ = self.mlp_iterations_
        return mlp


@dataclass
class GarmentModel:
    """A trained deformer with the garment's skinning data: poses the garment (world vertices), saves, loads."""

    estimator: NearestNeighborDeformer
    skinning: SkinningData

    def pose(self, rotations: np.ndarray, deltas: np.ndarray) -> np.ndarray:
        """LBS of rest drape + deltas into each pose: world vertices (N, V, 3)."""
        s = self.skinning
        character = Character(tpose_joints=np.asarray(s.tpose_joints), bind_rotations=np.asarray(s.bind_rotations))
        m = character.skinning_matrices(np.asarray(rotations, dtype=np.float64).reshape(-1, len(s.tpose_joints), 4))
        return lbs(s.rest_vertices[None] + deltas, SkinWeights(s.skin_indices, s.skin_weights), m)

    def predict(self, rotations: np.ndarray, use_nn: bool = True) -> np.ndarray:
        """Garment vertices (N, V, 3) in world space for local joint rotations (N, J, 4)."""
        return self.pose(rotations, self.estimator.predict(rotations, use_nn))

    # -- persistence ------------------------------------------------------------------------------------------
    def save(self, path: str) -> None:
        """One .npz: arrays and a JSON header (format, version, parameters). Written atomically."""
        e = self.estimator
        e._check()
        params = {k: list(v) if isinstance(v, tuple) else v for k, v in e.get_params().items()}
        meta = {"format": MODEL_FORMAT, "version": MODEL_VERSION, "params": params,
                "y_scale": e.y_scale_, "key_spacing": e.key_spacing_, "layers": len(e.weights_),
                "mlp_iterations": e.mlp_iterations_, "mlp_validation_r2": e.mlp_validation_,
                "regions": e.region_info_, "kr_gamma": e.kr_gamma_, "kr_alpha": e.kr_alpha_,
                "joint_weights": [float(w) for w in e.joint_weights_], "morph": e.morph_info_}
        s = self.skinning
        arrays = {"meta_json": np.asarray(json.dumps(meta)), "mean": e.mean_, "basis": e.basis_,
                  "explained_variance_ratio": e.explained_variance_ratio_, "x_mean": e.x_mean_,
                  "x_scale": e.x_scale_, "x_min": e.x_min_, "x_max": e.x_max_, "keys": e.keys_,
                  "values": e.values_, "rest_vertices": s.rest_vertices, "skin_indices": s.skin_indices,
                  "skin_weights": s.skin_weights, "tpose_joints": s.tpose_joints,
                  "bind_rotations": s.bind_rotations, "faces": s.faces}
        if e.region_info_:  # one global PCA basis projects on itself (derived at load); regional bases are stored
            arrays["proj"], arrays["proj_offset"] = e.proj_, e.proj_offset_
        if e.learner == "neural_morph":  # learned targets: the PCA floor's own mean and basis
            arrays["floor_mean"], arrays["floor_basis"] = e.floor_mean_, e.floor_basis_
        for i, (w, b) in enumerate(zip(e.weights_, e.biases_)):
            arrays[f"w{i}"], arrays[f"b{i}"] = w, b
        if e.learner == "kernel_ridge":
            arrays["kr_support"], arrays["kr_dual"] = e.kr_support_, e.kr_dual_
        save_npz_atomic(path, arrays)


def load_model(path: str) -> GarmentModel:
    if not os.path.isfile(path):
        raise ModelError(f"{path}: model file not found")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise ModelError(f"{path}: not a readable model file ({exc})") from exc
    with data:
        if "meta_json" not in data.files:
            raise ModelError(f"{path}: not a clothgen model (no metadata)")
        meta = json.loads(str(data["meta_json"]))
        if meta.get("format") != MODEL_FORMAT:
            raise ModelError(f"{path}: not a clothgen model (format {meta.get('format')!r})")
        if meta.get("version") != MODEL_VERSION:
            raise ModelError(f"{path}: model version {meta.get('version')}, this clothgen reads {MODEL_VERSION}")
        p = meta["params"]
        m = NearestNeighborDeformer(**{**p, "hidden_layers": tuple(p["hidden_layers"]), "joints": tuple(p["joints"])})
        for k in ("mean", "basis", "explained_variance_ratio", "x_mean", "x_scale", "x_min", "x_max", "keys",
                  "values"):
            setattr(m, k + "_", np.asarray(data[k]))
        m.weights_ = [np.asarray(data[f"w{i}"]) for i in range(meta["layers"])]
        m.biases_ = [np.asarray(data[f"b{i}"]) for i in range(meta["layers"])]
        m.y_scale_ = float(meta["y_scale"])
        m.key_spacing_ = float(meta["key_spacing"])
        m.mlp_iterations_ = int(meta["mlp_iterations"])
        m.mlp_validation_ = float(meta["mlp_validation_r2"])
        m.region_info_ = list(meta.get("regions", []))
        m.kr_gamma_, m.kr_alpha_ = float(meta.get("kr_gamma", "nan")), float(meta.get("kr_alpha", "nan"))
        m.joint_weights_ = np.asarray(meta.get("joint_weights", [1.0] * len(m.joints)), dtype=np.float64)
        m.kr_support_ = np.asarray(data["kr_support"]) if "kr_support" in data.files else None
        m.kr_dual_ = np.asarray(data["kr_dual"]) if "kr_dual" in data.files else None
        m.floor_mean_ = np.asarray(data["floor_mean"]) if "floor_mean" in data.files else m.mean_
        m.floor_basis_ = np.asarray(data["floor_basis"]) if "floor_basis" in data.files else m.basis_
        if "proj" in data.files:
            m.proj_, m.proj_offset_ = np.asarray(data["proj"]), np.asarray(data["proj_offset"])
        else:  # one orthonormal PCA basis
            m.proj_, m.proj_offset_ = m.floor_basis_, m.floor_mean_ @ m.floor_basis_.T
        m.morph_info_ = dict(meta.get("morph", {}))
        skinning = SkinningData(*(np.asarray(data[k]) for k in ("rest_vertices", "skin_indices", "skin_weights",
                                                                 "tpose_joints", "bind_rotations", "faces")))
    return GarmentModel(m, skinning)
