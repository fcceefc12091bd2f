"""TOML configuration: defaults, validation (unknown keys and wrong types are errors), dotted overrides.

Sections map onto dataclasses; the simulation sections are `sim`'s own settings classes, so a config value and the
parameter it sets are the same field.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tomllib
from dataclasses import dataclass, field
from typing import Any

from poses.skeleton import JOINT_INDEX
from sim.settings import (FAILURE_KINDS, LADDER_STEPS, UNIT_TO_CM, ClothMaterial, ContactSettings, DrapeSettings,
                          QualityThresholds, RetryPolicy, SettleSettings)

from pipeline.errors import UserError

TSHIRT_JOINTS = ["spine1", "spine2", "spine3", "neck", "left_collar", "right_collar", "left_shoulder",
                 "right_shoulder", "left_elbow", "right_elbow"]


@dataclass(frozen=True)
class RunConfig:
    mode: str = "auto"  # auto: preview on CPU, production on CUDA; or "preview" / "production"
    device: str = "auto"  # auto, cpu, cuda, cuda:N
    workers: int = 0  # CPU worker processes; 0: one per core
    solver: str = "vbd"  # the settle solver (sim.settle): Newton's VBD
    batch_size: int = 0  # worlds per model; 0: automatic (CPU 4, CUDA 512)
    continuous: str = "auto"  # refill worlds as poses finish: auto (on for CUDA), on, off (fixed batches)
    shard: str = ""  # "i/N": settle only batches k with k % N == i (0 <= i < N); `clothgen merge` joins the shards


@dataclass(frozen=True)
class OutputConfig:
    dir: str = "out"
    name: str = "dataset"  # -> <dir>/<name>.h5 and <dir>/<name>.usdc
    usd: bool = True


@dataclass(frozen=True)
class GarmentConfig:
    path: str = "newton:unisex_shirt.usd"  # newton:NAME is an asset of the installed newton package
    prim: str = ""  # USD mesh prim; empty: the only mesh in the file (the default shirt: /root/shirt)
    units: str = "auto"  # auto (USD: stage metersPerUnit; others: cm), m, cm, mm, in
    up_axis: str = "auto"  # auto (USD: stage upAxis; others: Y), Y, Z
    offset: list = field(default_factory=lambda: [0.0, 0.0, 0.0])  # cm, after conversion; or "auto" (see README)
    scale: float = 1.0  # uniform, about the mesh's bounding-box centre, before the offset
    # the placement check in the bind pose: at most this share of vertices inside the body, none deeper than this
    # (cm); the rest drape pushes such a garment out. Past either, the run stops and says what would place it
    max_inside_fraction: float = 0.10
    max_inside_depth_cm: float = 3.0
    preview_edge_cm: float = 2.6  # the preview's simulation mesh: an isotropic remesh with edges this long (cm)
    # production's simulation mesh (the particle distance, cm): the cloth is settled on an isotropic remesh of the
    # garment with edges this long and every output is carried onto the authored mesh (its vertex count and order);
    # 0: the authored mesh itself is simulated
    sim_edge_cm: float = 0.0


@dataclass(frozen=True)
class CharacterConfig:
    """A user's skinned character instead of the built-in mannequin (sim/character_file.py, README)."""

    path: str = ""  # .glb / .gltf / .usd(a/c/z) with a skinned body; empty: the built-in mannequin
    body: str = ""  # the body mesh (node or prim name); empty: the only skinned mesh
    garment: str = ""  # a mesh of the same file to use as the garment, with its own skin weights; empty: [garment]
    units: str = "auto"  # auto (glTF: m; USD: stage metersPerUnit), m, cm, mm, in
    up_axis: str = "auto"  # auto (glTF: Y; USD: stage upAxis), Y, Z
    joint_names: str = "auto"  # default name map: auto (best match), smpl, mixamo, cmu, unreal, none
    joint_map: dict = field(default_factory=dict)  # user joint -> pose-space joint, "" holds it; over joint_names
    colliders: str = "auto"  # auto: capsules stored in the file when it has them, else fitted; fit; file
    capsules_per_bone: int = 2  # a flat or tapering bone gets two capsules
    collider_percentile: float = 30.0  # capsule radius: this percentile of the surface's distance from the axis
    body_mesh: str = "none"  # the body's own surface as collider too: none, poor (bones whose capsules fit poorly), all


@dataclass(frozen=True)
class PosesConfig:
    count: int = 5000  # production
    preview_count: int = 32
    seed: int = 0
    distribution: str = "uniform"  # uniform or gaussian (around each joint's neutral), or remix (of remix_files)
    sigma: float = 0.4  # gaussian width in normalised limit units
    joints: list = field(default_factory=lambda: list(TSHIRT_JOINTS))
    self_intersection_tol_cm: float = 1.0
    file: str = ""  # a pose-set .npz to use instead of sampling
    keyframes_file: str = ""  # a keyframe pose set (clothgen knn-poses) simulated as the set "keyframes"
    eval_file: str = ""  # an animation (AMASS / BVH / pose set) whose frames are simulated as the set "eval": poses
    eval_count: int = 64  # the model never saw in any form; this many evenly spaced frames of it
    remix_files: list = field(default_factory=list)  # animations whose frames distribution = "remix" recombines
    # the first this many random poses settled a second time, in reverse order (other world slots), as
    # the set "repeat": the same pose settles into a slightly different equilibrium (docs/benchmarks/
    # equilibria_cpu.md), and `train` reports that scatter as the floor under any model's error; 0: none
    repeat_count: int = 32
    preview_repeat_count: int = 0  # the CPU preview: off (it would double a small set's time)
    selection: str = "random"  # random, or most_different: greedy farthest-point pick from candidates x count poses
    candidates: int = 8


@dataclass(frozen=True)
class SceneConfig:
    """What the simulated scene contains (see sim/planner.py)."""

    plan: bool = True  # simulate only the body capsules that come near the garment; false: all of them
    reach_cm: float = 4.0  # a capsule is kept if it comes this close to the (skinned) garment in some pose


@dataclass(frozen=True)
class KeyframeConfig:
    """`clothgen knn-poses`: the keyframe set for the nearest-neighbour part."""

    k: int = 64
    joints: list = field(default_factory=list)  # feature joints; empty: poses.joints
    joint_weights: dict = field(default_factory=dict)  # e.g. {left_shoulder = 2.0}
    n_init: int = 10
    seed: int = 0
    must_include: list = field(default_factory=list)  # frame indices into the concatenated animations
    min_spacing: int = 0  # frames between picked frames of the same file
    features: str = "rotations"  # or "coeffs": the trained model's predicted coefficients (needs knn.model)
    model: str = ""  # trained model file for features = "coeffs"
    up_axis: str = "auto"  # animation up axis: auto (AMASS: Z, BVH: Y), Y, Z
    keep_heading: bool = False  # keep the character's yaw (it does not change the cloth)
    bvh_joint_map: dict = field(default_factory=dict)  # BVH joint name -> SMPL joint name, extends the default
    out: str = "poses/knn.npz"


REGIONS_NEED_MLP = ("train.regions = bone_groups trains one network per region: set train.learner = 'mlp' or "
                    "'neural_morph' with it (kernel ridge, which 'auto' picks on small sets, has no local mode)")


@dataclass(frozen=True)
class TrainRun:
    """`clothgen train`'s own keys: the data, the outputs and the held-out fractions."""

    data: str = "out/dataset.h5"
    out: str = "out/model.npz"
    report: str = ""  # empty: train_report.md beside the model (train.out)
    test_fraction: float = 0.1  # random poses held out for evaluation
    keyframe_test_fraction: float = 0.2  # keyframes held out of the nearest-neighbour set for evaluation
    memory_mb: int = 2048  # PCA in memory below this, IncrementalPCA above
    onnx: bool = True  # also write <out>.onnx (the low-frequency path)


@dataclass(frozen=True)
class ModelParams:
    """The [train] keys that configure the model: NearestNeighborDeformer's __init__ parameters, same names and
    defaults (tuples are lists in TOML; incremental_pca_batch is chosen by memory_mb), except three that the
    training stage resolves by the set's size: learner = auto, n_components = 0 (auto) and hidden_layers = [] (the
    learner's own widths). Kept here, not read off the estimator, so that a config loads without scikit-learn;
    tests/test_config.py checks that the two agree."""

    n_components: int = 0  # 0: auto, 128 or 256 by the training poses (pipeline.training.train)
    hidden_layers: list = field(default_factory=list)  # empty: the learner's own (pipeline.training.train)
    activation: str = "tanh"
    alpha: float = 1e-4
    learning_rate_init: float = 1e-3
    max_iter: int = 2000
    batch_size: int = 256
    validation_fraction: float = 0.1
    knn_k: int = 1
    nn_residual: str = "prediction"
    nn_falloff: float = 1.0
    detail: str = "nearest"
    regions: str = "none"
    learner: str = "auto"  # kernel ridge on small sets, the neural morph on large ones (pipeline.training.train)
    joints: list = field(default_factory=list)
    features: str = "body_matrix"
    joint_relevance: str = "cv"
    random_state: int = 0
    device: str = "auto"  # neural_morph: where it trains (auto: CUDA through PyTorch when there, else the CPU)
    morph_span: int = 1024  # neural_morph: the principal directions of the training deltas its targets live in
    morph_alpha: float = 3.0  # neural_morph: L2 on the MLP's weights, divided by the training poses

    def estimator_params(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(ModelParams)}


@dataclass(frozen=True)
class TrainConfig(ModelParams, TrainRun):
    """`clothgen train` (the [train] section): the model's parameters and the run's data, outputs, fractions."""


@dataclass(frozen=True)
class Config:
    run: RunConfig = field(default_factory=RunConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    garment: GarmentConfig = field(default_factory=GarmentConfig)
    character: CharacterConfig = field(default_factory=CharacterConfig)
    poses: PosesConfig = field(default_factory=PosesConfig)
    material: ClothMaterial = field(default_factory=ClothMaterial)
    contact: ContactSettings = field(default_factory=ContactSettings)
    scene: SceneConfig = field(default_factory=SceneConfig)
    settle: SettleSettings = field(default_factory=SettleSettings)
    drape: DrapeSettings = field(default_factory=DrapeSettings)
    knn: KeyframeConfig = field(default_factory=KeyframeConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    quality: QualityThresholds = field(default_factory=QualityThresholds)
    stability: RetryPolicy = field(default_factory=RetryPolicy)
    source: str = "<defaults>"

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("source")
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)


# keys that moved to another section (an old config gets told where)
MOVED = {"train.seed": "train.random_state", "settle.solver": "run.solver", "settle.batch_size": "run.batch_size", "settle.continuous": "run.continuous"}
# keys that were removed, and why: an error in a user's config, dropped from a config recorded in an older cache
RETIRED = {"contact.gather_forces": "removed in session 60: gathering the body-contact forces per particle made the "
                                    "frame 1.14x slower on an H100 (docs/benchmarks/levers_2026-12-24.md)",
           "settle.colour_truncation": "removed in session 62: the fused sweep (settle.fused_sweep) truncates each "
                                       "colour's particles in its own launch (docs/benchmarks/levers_2026-12-24.md)"}

SECTIONS = {f.name: f.type for f in dataclasses.fields(Config) if f.name != "source"}


def _section_class(name: str):
    return {f.name: f.default_factory for f in dataclasses.fields(Config) if f.name != "source"}[name]().__class__


def _coerce(value: Any, default: Any, where: str) -> Any:
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise UserError(f"{where}: expected true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise UserError(f"{where}: expected an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UserError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise UserError(f"{where}: expected a string, got {value!r}")
        return value
    if isinstance(default, list):
        if where.endswith("garment.offset") and value == "auto":
            return value
        if not isinstance(value, list):
            raise UserError(f"{where}: expected a list, got {value!r}")
        return value
    if isinstance(default, dict):
        if not isinstance(value, dict):
            raise UserError(f"{where}: expected a table, got {value!r}")
        return dict(value)
    return value


def build_config(data: dict[str, Any], source: str, migrate: bool = False) -> Config:
    """Validate a nested dict against the schema and fill defaults. `migrate`: keys that moved (MOVED) are moved
    rather than refused and keys that were removed (RETIRED) dropped (a config recorded in an older cache)."""
    if migrate:
        data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
        for old, new in MOVED.items():
            (s0, k0), (s1, k1) = old.split("."), new.split(".")
            if k0 in data.get(s0, {}):
                data.setdefault(s1, {}).setdefault(k1, data[s0].pop(k0))
        for old in RETIRED:
            s0, k0 = old.split(".")
            if isinstance(data.get(s0), dict):
                data[s0].pop(k0, None)
    sections = {}
    for name, values in data.items():
        if name not in SECTIONS:
            raise UserError(f"{source}: unknown section [{name}] (known: {', '.join(SECTIONS)})")
        if not isinstance(values, dict):
            raise UserError(f"{source}: [{name}] must be a table")
        cls = _section_class(name)
        defaults = cls()
        known = {f.name for f in dataclasses.fields(cls)}
        kwargs = {}
        for key, value in values.items():
            if key not in known and f"{name}.{key}" in MOVED:
                raise UserError(f"{source}: {name}.{key} is now {MOVED[f'{name}.{key}']}")
            if key not in known and f"{name}.{key}" in RETIRED:
                raise UserError(f"{source}: {name}.{key} was {RETIRED[f'{name}.{key}']}")
            if key not in known:
                raise UserError(f"{source}: unknown key {name}.{key} (known: {', '.join(sorted(known))})")
            kwargs[key] = _coerce(value, getattr(defaults, key), f"{source}: {name}.{key}")
        sections[name] = cls(**kwargs)
    cfg = Config(**sections, source=source)
    validate(cfg)
    return cfg


Edit = tuple[str, Any]  # ("section.key", value): a typed config edit (a CLI flag, a preset entry)


def parse_override(text: str) -> Edit:
    """`section.key=value` as the user typed it for --set (the value in TOML syntax; a bare word is a string)."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise UserError(f"override {text!r}: expected section.key=value")
    key, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.strip(), value


def load_config(path: str | None, edits: list[str | Edit] | None = None) -> Config:
    """Read a TOML file (or the defaults), then apply the edits in order: `section.key=value` strings (--set, TOML
    syntax) or typed (key, value) pairs (flags, presets: a path with quotes or backslashes stays as it is). Every
    edit is type-checked and validated like the file itself."""
    data: dict[str, Any] = {}
    source = "<defaults>"
    if path:
        source = path
        if not os.path.isfile(path):
            raise UserError(f"{path}: config file not found")
        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise UserError(f"{path}: not valid TOML ({exc})") from exc
    for edit in edits or []:
        key, value = parse_override(edit) if isinstance(edit, str) else edit
        if "." not in key:
            raise UserError(f"config edit {key!r}: expected section.key")
        section, name = key.split(".", 1)
        data.setdefault(section, {})
        if not isinstance(data[section], dict):
            raise UserError(f"config edit {key!r}: [{section}] is not a table")
        data[section][name] = value
    return build_config(data, source)


def _shard_ok(text: str) -> bool:
    if not text:
        return True
    parts = text.split("/")
    return len(parts) == 2 and all(p.isdigit() for p in parts) and 0 <= int(parts[0]) < int(parts[1])


def shard_of(cfg: Config) -> tuple[int, int]:
    """(i, N) of run.shard; (0, 1) when the run is not sharded."""
    if not cfg.run.shard:
        return 0, 1
    i, n = cfg.run.shard.split("/")
    return int(i), int(n)


def recorded_config(text: str, source: str) -> Config:
    """The typed config a cache was made with (its `config` attribute, JSON)."""
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise UserError(f"{source}: the recorded config is not JSON ({exc})") from exc
    return build_config(data, f"{source} (recorded config)", migrate=True)


def validate(cfg: Config) -> None:
    """Value checks that the type check cannot make; each error names the key."""
    src = cfg.source
    checks = [
        (cfg.run.mode in ("auto", "preview", "production"), "run.mode must be auto, preview or production"),
        (cfg.run.workers >= 0, "run.workers must be >= 0 (0 = one per core)"),
        (cfg.poses.count > 0, f"poses.count must be positive, got {cfg.poses.count}"),
        (cfg.poses.seed >= 0, f"poses.seed (--seed) must be >= 0, got {cfg.poses.seed}"),
        (cfg.knn.seed >= 0, f"knn.seed must be >= 0, got {cfg.knn.seed}"),
        (cfg.train.random_state >= 0, f"train.random_state must be >= 0, got {cfg.train.random_state}"),
        (cfg.poses.preview_count > 0, f"poses.preview_count must be positive, got {cfg.poses.preview_count}"),
        (cfg.poses.distribution in ("uniform", "gaussian", "remix"),
         "poses.distribution must be uniform, gaussian or remix"),
        (cfg.poses.distribution != "remix" or bool(cfg.poses.remix_files),
         "poses.distribution = remix needs poses.remix_files (animations to recombine)"),
        (cfg.poses.selection in ("random", "most_different"), "poses.selection must be random or most_different"),
        (cfg.poses.candidates >= 1, "poses.candidates must be >= 1"),
        (cfg.run.solver in ("vbd",), f"run.solver: unknown solver {cfg.run.solver!r} (available: vbd)"),
        (cfg.settle.substeps >= 1, "settle.substeps must be >= 1"),
        (cfg.settle.iterations >= 1, "settle.iterations must be >= 1"),
        (cfg.settle.fps > 0, "settle.fps must be positive"),
        (cfg.settle.max_frames >= 1, "settle.max_frames must be >= 1"),
        (cfg.run.batch_size >= 0, "run.batch_size must be >= 0 (0 = automatic)"),
        (0.0 < cfg.settle.percentile <= 100.0, "settle.percentile must be in (0, 100]"),
        (cfg.settle.damping_rate >= 0.0, "settle.damping_rate must be >= 0 (1/s)"),
        (cfg.settle.hold_damping_rate >= 0.0, "settle.hold_damping_rate must be >= 0 (1/s)"),
        (cfg.settle.tolerance_cm > 0, "settle.tolerance_cm must be positive"),
        (cfg.settle.transition_s >= 0, "settle.transition_s must be >= 0"),
        (cfg.settle.collide_every >= 1, "settle.collide_every must be >= 1"),
        (cfg.settle.start in ("transition", "skinned", "predicted"),
         "settle.start must be transition, skinned or predicted"),
        (cfg.settle.predict_from >= 2, "settle.predict_from must be >= 2 (the seed poses the start is fitted on)"),
        (cfg.settle.unbiased_from in ("still", "start"), "settle.unbiased_from must be still or start"),
        (cfg.settle.origin in ("garment", "world"), "settle.origin must be garment or world"),
        (_shard_ok(cfg.run.shard), f"run.shard must be \"i/N\" with 0 <= i < N, got {cfg.run.shard!r}"),
        (cfg.run.continuous in ("auto", "on", "off"), "run.continuous must be auto, on or off"),
        (cfg.settle.frames_ahead in ("auto", "on", "off"), "settle.frames_ahead must be auto, on or off"),
        (cfg.settle.stages >= 1, "settle.stages must be >= 1"),
        (cfg.settle.stage_max_frames >= 1, "settle.stage_max_frames must be >= 1"),
        (cfg.settle.equilibrium_tol > 0, "settle.equilibrium_tol must be positive"),
        (cfg.settle.polish_max_frames >= 1, "settle.polish_max_frames must be >= 1"),
        (cfg.settle.polish_stall_frames >= 0, "settle.polish_stall_frames must be >= 0 (0: off)"),
        (cfg.settle.stall_tolerance_cm >= 0, "settle.stall_tolerance_cm must be >= 0 (0: settle.tolerance_cm)"),
        (cfg.settle.coarse_edge_cm >= 0, "settle.coarse_edge_cm must be >= 0 (0: off)"),
        (cfg.settle.fine_substeps >= 0, "settle.fine_substeps must be >= 0 (0: settle.substeps)"),
        (cfg.settle.fine_iterations >= 0, "settle.fine_iterations must be >= 0 (0: settle.iterations)"),
        (cfg.settle.coarse_edge_cm > 0 or not (cfg.settle.fine_substeps or cfg.settle.fine_iterations),
         "settle.fine_substeps / fine_iterations set coarse-to-fine's fine stage: they need settle.coarse_edge_cm > 0"),
        (0.0 < cfg.settle.equilibrium_percentile <= 100.0, "settle.equilibrium_percentile must be in (0, 100]"),
        (0.0 <= cfg.settle.chebyshev_rho < 1.0, "settle.chebyshev_rho must be in [0, 1) (0: off)"),
        (32 <= cfg.settle.sweep_block_dim <= 1024 and cfg.settle.sweep_block_dim % 32 == 0,
         "settle.sweep_block_dim must be a multiple of 32 from 32 to 1024"),
        (cfg.settle.sweep_max_registers == 0 or 24 <= cfg.settle.sweep_max_registers <= 255,
         "settle.sweep_max_registers must be 0 (the compiler's choice) or from 24 to 255"),
        (0 <= cfg.settle.sweep_min_blocks <= 32, "settle.sweep_min_blocks must be from 0 (no launch bounds) to 32"),
        (not (cfg.settle.sweep_max_registers and cfg.settle.sweep_min_blocks),
         "settle.sweep_max_registers and settle.sweep_min_blocks do not combine (CUDA's register cap and launch "
         "bounds): set one of them"),
        (not (cfg.settle.skin_carry and cfg.settle.coarse_edge_cm > 0),
         ("settle.skin_carry needs the garment's skin weights, which coarse-to-fine's coarse mesh does not have: "
          "set settle.coarse_edge_cm = 0 or skin_carry = false")),
        (cfg.material.density > 0, "material.density must be positive"),
        (cfg.material.stretch_stiffness > 0, "material.stretch_stiffness must be positive"),
        (cfg.material.bending_stiffness >= 0, "material.bending_stiffness must be >= 0"),
        (cfg.material.particle_radius > 0, "material.particle_radius must be positive"),
        (cfg.contact.stiffness > 0, "contact.stiffness must be positive"),
        (cfg.contact.friction >= 0, "contact.friction must be >= 0"),
        (cfg.contact.gap >= 0, "contact.gap must be >= 0"),
        (cfg.contact.max_per_particle >= 0, "contact.max_per_particle must be >= 0 (0: Newton's default)"),
        (cfg.garment.preview_edge_cm > 0, "garment.preview_edge_cm must be positive"),
        (cfg.garment.sim_edge_cm >= 0, "garment.sim_edge_cm must be 0 (simulate the authored mesh) or positive"),
        (cfg.scene.reach_cm > 0, "scene.reach_cm must be positive"),
        (cfg.garment.offset == "auto" or len(cfg.garment.offset) == 3,
         'garment.offset must be a list of 3 numbers or "auto"'),
        (cfg.garment.scale > 0, "garment.scale must be positive"),
        (0 <= cfg.garment.max_inside_fraction <= 1, "garment.max_inside_fraction must be between 0 and 1"),
        (cfg.garment.max_inside_depth_cm >= 0, "garment.max_inside_depth_cm must be >= 0"),
        (bool(cfg.output.name) and "/" not in cfg.output.name, "output.name must be a plain file name"),
        (cfg.knn.k > 0, f"knn.k must be positive, got {cfg.knn.k}"),
        (cfg.knn.n_init > 0, "knn.n_init must be positive"),
        (cfg.knn.min_spacing >= 0, "knn.min_spacing must be >= 0"),
        (cfg.knn.features in ("rotations", "coeffs"), "knn.features must be rotations or coeffs"),
        (all(isinstance(m, int) for m in cfg.knn.must_include), "knn.must_include must list frame indices"),
        (cfg.stability.retries >= 0, "stability.retries must be >= 0"),
        (all(x in LADDER_STEPS for x in cfg.stability.ladder),
         f"stability.ladder: steps are {', '.join(LADDER_STEPS)}"),
        (all(isinstance(v, list) and all(x in LADDER_STEPS for x in v) for v in cfg.stability.ladders.values()),
         f"stability.ladders: each is a list of steps ({', '.join(LADDER_STEPS)})"),
        (cfg.settle.explode_strain > 0, "settle.explode_strain must be positive"),
        (cfg.settle.explode_step_cm > 0, "settle.explode_step_cm must be positive"),
        (cfg.train.n_components >= 0, "train.n_components must be >= 0 (0 = auto)"),
        (0.0 < cfg.train.test_fraction < 1.0, "train.test_fraction must be in (0, 1)"),
        (0.0 <= cfg.train.keyframe_test_fraction < 1.0, "train.keyframe_test_fraction must be in [0, 1)"),
        (cfg.train.knn_k >= 1, "train.knn_k must be >= 1"),
        (cfg.train.nn_falloff >= 0, "train.nn_falloff must be >= 0"),
        (cfg.train.nn_residual in ("prediction", "reconstruction"), "train.nn_residual: prediction or reconstruction"),
        (cfg.train.activation in ("relu", "tanh", "logistic", "identity"), "train.activation: relu, tanh, logistic "
                                                                           "or identity"),
        (all(isinstance(h, int) and h > 0 for h in cfg.train.hidden_layers), "train.hidden_layers: positive ints"),
        (cfg.train.learner in ("auto", "mlp", "kernel_ridge", "neural_morph"),
         f"train.learner: auto, kernel_ridge, mlp or neural_morph, got {cfg.train.learner!r}"),
        (cfg.train.device in ("auto", "cpu", "cuda"), f"train.device: auto, cpu or cuda, got {cfg.train.device!r}"),
        (cfg.train.morph_span >= 1, f"train.morph_span: at least 1, got {cfg.train.morph_span}"),
        (cfg.train.morph_alpha >= 0, f"train.morph_alpha: at least 0, got {cfg.train.morph_alpha}"),
        (cfg.train.learner not in ("kernel_ridge", "auto") or cfg.train.regions == "none", REGIONS_NEED_MLP),
        (cfg.train.features in ("local_6d", "body_matrix"),
         f"train.features: local_6d or body_matrix, got {cfg.train.features!r}"),
        (cfg.train.joint_relevance in ("none", "cv"),
         f"train.joint_relevance: none or cv, got {cfg.train.joint_relevance!r}"),
    ]
    checks += _other_checks(cfg)
    for ok, msg in checks:
        if not ok:
            raise UserError(f"{src}: {msg}")


def _other_checks(cfg: Config) -> list[tuple[bool, str]]:
    """The sections the first list does not cover: garment, poses, drape, quality, stability, knn, train."""
    retry_kinds = FAILURE_KINDS
    q, d = cfg.quality, cfg.drape
    return [
        (cfg.garment.units in ("auto", *UNIT_TO_CM), f"garment.units must be auto or one of {', '.join(UNIT_TO_CM)}, "
                                                     f"got {cfg.garment.units!r}"),
        (cfg.garment.up_axis.upper() in ("AUTO", "Y", "Z"), f"garment.up_axis must be auto, Y or Z, got "
                                                            f"{cfg.garment.up_axis!r}"),
        (cfg.garment.offset == "auto" or all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                             for x in cfg.garment.offset),
         'garment.offset must be a list of 3 numbers or "auto"'),
        (cfg.character.units in ("auto", *UNIT_TO_CM), f"character.units must be auto or one of "
                                                       f"{', '.join(UNIT_TO_CM)}, got {cfg.character.units!r}"),
        (cfg.character.up_axis.upper() in ("AUTO", "Y", "Z"), f"character.up_axis must be auto, Y or Z, got "
                                                              f"{cfg.character.up_axis!r}"),
        (cfg.character.joint_names in ("auto", "none", "smpl", "mixamo", "cmu", "unreal"),
         f"character.joint_names must be auto, none, smpl, mixamo, cmu or unreal, got {cfg.character.joint_names!r}"),
        (cfg.character.capsules_per_bone in (1, 2), "character.capsules_per_bone must be 1 or 2"),
        (cfg.character.colliders in ("auto", "fit", "file"), "character.colliders must be auto, fit or file"),
        (cfg.character.body_mesh in ("none", "poor", "all"), "character.body_mesh must be none, poor or all"),
        (0.0 < cfg.character.collider_percentile <= 100.0, "character.collider_percentile must be in (0, 100]"),
        (not cfg.character.garment or bool(cfg.character.path), "character.garment names a mesh of character.path, "
                                                                "which is empty"),
        (cfg.poses.sigma > 0, f"poses.sigma must be positive, got {cfg.poses.sigma}"),
        (cfg.poses.eval_count > 0, f"poses.eval_count must be positive, got {cfg.poses.eval_count}"),
        (cfg.poses.repeat_count >= 0 and cfg.poses.preview_repeat_count >= 0,
         "poses.repeat_count and poses.preview_repeat_count must be >= 0"),
        (cfg.poses.self_intersection_tol_cm >= 0, "poses.self_intersection_tol_cm must be >= 0"),
        (bool(cfg.poses.joints) and all(j in JOINT_INDEX for j in cfg.poses.joints),
         f"poses.joints: unknown joint(s) {[j for j in cfg.poses.joints if j not in JOINT_INDEX]} (known: "
         f"{', '.join(JOINT_INDEX)})" if cfg.poses.joints else "poses.joints must name at least one joint"),
        (d.max_frames >= 1, "drape.max_frames must be >= 1"),
        (d.tolerance_cm > 0, "drape.tolerance_cm must be positive"),
        (d.consecutive_frames >= 1, "drape.consecutive_frames must be >= 1"),
        (d.substeps >= 0 and d.iterations >= 0, "drape.substeps and drape.iterations must be >= 0 (0: the settle's)"),
        (q.max_penetration_cm >= 0, "quality.max_penetration_cm must be >= 0"),
        (q.max_strain > 0, "quality.max_strain must be positive"),
        (q.max_slide_cm > 0, "quality.max_slide_cm must be positive"),
        (q.max_drape_shift_cm > 0, "quality.max_drape_shift_cm must be positive"),
        (0 < q.max_drape_moved_share <= 1, "quality.max_drape_moved_share must be in (0, 1]"),
        (q.max_force_residual == 0 or q.max_force_residual >= cfg.settle.equilibrium_tol,
         f"quality.max_force_residual must be 0 (off) or at least settle.equilibrium_tol "
         f"({cfg.settle.equilibrium_tol:g}): a pose the settle calls balanced would fail it"),
        (all(isinstance(k, str) and k in retry_kinds for k in cfg.stability.retry_on),
         f"stability.retry_on: failure kinds are {', '.join(retry_kinds)}"),
        (all(k in retry_kinds for k in cfg.stability.ladders),
         f"stability.ladders: keys are failure kinds ({', '.join(retry_kinds)})"),
        (cfg.settle.consecutive_frames >= 1, "settle.consecutive_frames must be >= 1"),
        (cfg.settle.balanced_frames >= 1, "settle.balanced_frames must be >= 1"),
        (cfg.settle.energy_growth_frames >= 1, "settle.energy_growth_frames must be >= 1"),
        (cfg.knn.up_axis.upper() in ("AUTO", "Y", "Z"), "knn.up_axis must be auto, Y or Z"),
        (all(j in JOINT_INDEX for j in cfg.knn.joints), "knn.joints: unknown joint(s) "
                                                         f"{[j for j in cfg.knn.joints if j not in JOINT_INDEX]}"),
        (all(isinstance(w, (int, float)) and w >= 0 for w in cfg.knn.joint_weights.values()),
         "knn.joint_weights must be numbers >= 0"),
        (all(j in JOINT_INDEX for j in cfg.train.joints), "train.joints: unknown joint(s) "
                                                          f"{[j for j in cfg.train.joints if j not in JOINT_INDEX]}"),
        (cfg.train.alpha >= 0, "train.alpha must be >= 0"),
        (cfg.train.learning_rate_init > 0, "train.learning_rate_init must be positive"),
        (cfg.train.max_iter >= 1, "train.max_iter must be >= 1"),
        (cfg.train.batch_size >= 1, "train.batch_size must be >= 1"),
        (0.0 <= cfg.train.validation_fraction < 1.0, "train.validation_fraction must be in [0, 1)"),
        (cfg.train.memory_mb > 0, "train.memory_mb must be positive"),
    ]
