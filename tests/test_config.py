import dataclasses

import numpy as np
import pytest

from pipeline.config import Config, load_config
from pipeline.errors import UserError


def test_shipped_config_loads_and_matches_defaults():
    cfg = load_config("configs/tshirt.toml")
    assert cfg.poses.count == 5000 and cfg.poses.preview_count >= 32
    assert cfg.run.solver == "vbd"


def test_overrides_apply_and_are_typed():
    cfg = load_config(None, ["settle.iterations=9", "poses.joints=['left_elbow']", "output.dir=/tmp/x"])
    assert cfg.settle.iterations == 9 and cfg.poses.joints == ["left_elbow"] and cfg.output.dir == "/tmp/x"


@pytest.mark.parametrize("override, message", [
    (["settle.iteratons=3"], "unknown key settle.iteratons"),
    (["nosuch.x=1"], "unknown section"),
    (["poses.count=-5"], "poses.count must be positive"),
    (["poses.repeat_count=-1"], "poses.repeat_count and poses.preview_repeat_count must be >= 0"),
    (["run.solver='magic'"], "unknown solver 'magic'"),
    (["settle.batch_size=8"], "settle.batch_size is now run.batch_size"),
    (["contact.gather_forces=true"], "contact.gather_forces was removed in session 60"),  # a retired key says why
    (["settle.colour_truncation=false"], "settle.colour_truncation was removed in session 62"),
    (["settle.iterations=1.5"], "expected an integer"),
    (["settle.fps"], "expected section.key=value"),
    (["settle.fine_substeps=5"], "they need settle.coarse_edge_cm > 0"),  # it would be ignored
    (["settle.frames_ahead=true"], "expected a string"),  # session 56's bool: now auto, on or off
    (["settle.frames_ahead=yes"], "settle.frames_ahead must be auto, on or off"),
    (["settle.sweep_block_dim=100"], "settle.sweep_block_dim must be a multiple of 32"),
    (["settle.sweep_max_registers=80", "settle.sweep_min_blocks=3"], "do not combine"),
])
def test_bad_values_name_the_key(override, message):
    with pytest.raises(UserError, match=message):
        load_config(None, override)


def test_bad_file(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[settle]\niterations = 'x'\n")
    with pytest.raises(UserError, match=r"c.toml: settle.iterations: expected an integer"):
        load_config(str(p))
    p.write_text("[settle\n")
    with pytest.raises(UserError, match="not valid TOML"):
        load_config(str(p))
    with pytest.raises(UserError, match="config file not found"):
        load_config(str(tmp_path / "none.toml"))


def test_config_round_trips_to_json():
    """What a cache records (to_json) reads back (recorded_config) as the same typed config, every section and key
    included: fails when a key is dropped or mistyped on the way out or back (a list read as a tuple, an int as a
    float, a section left at its defaults)."""
    from pipeline.config import recorded_config

    edits = ["settle.substeps=7", "settle.coarse_edge_cm=6.5", "settle.fine_substeps=4", "poses.joints=['neck']",
             "train.hidden_layers=[32, 16]", "stability.ladders={penetration = ['substeps']}",
             "garment.offset=[1.0, 2.0, 3.0]", "material.stretch_stiffness=2e5", "drape.max_frames=99",
             "quality.max_strain=0.4", "run.batch_size=3"]
    cfg = load_config("configs/tshirt.toml", edits)
    back = recorded_config(cfg.to_json(), "c.h5")
    assert isinstance(back, Config)
    assert dataclasses.replace(back, source=cfg.source) == cfg
    assert back.settle.substeps == 7 and back.train.hidden_layers == [32, 16] and back.stability.ladders == {
        "penetration": ["substeps"]}


def test_the_train_section_is_the_estimators_parameter_list():
    """[train]'s model keys (pipeline.config.ModelParams, kept apart so a config loads without scikit-learn) are
    NearestNeighborDeformer's __init__ parameters with the same defaults: fails when a parameter is added to the
    estimator but not to the config (unreachable from a config), or a default drifts between the two. The three keys
    the training stage resolves by the set's size (learner = auto, n_components = 0, hidden_layers = []) differ on
    purpose."""
    import inspect

    from pipeline.config import ModelParams
    from pipeline.training.model import NearestNeighborDeformer

    sig = {n: p.default for n, p in inspect.signature(NearestNeighborDeformer.__init__).parameters.items()
           if n not in ("self", "incremental_pca_batch")}
    ours = {f.name: getattr(ModelParams(), f.name) for f in dataclasses.fields(ModelParams)}
    resolved = {"learner": ("auto", "kernel_ridge"), "hidden_layers": ([], (256, 256)), "n_components": (0, 128)}
    assert {n: (ours.pop(n), sig.pop(n)) for n in resolved} == resolved
    assert ours == {n: list(d) if isinstance(d, tuple) else d for n, d in sig.items()}


def test_cloth_stiffer_than_contact_is_warned():
    from pipeline.dataset.inputs import material_warnings

    assert material_warnings(load_config(None, [])) == []
    (w,) = material_warnings(load_config(None, ["material.stretch_stiffness=1e6"]))
    assert "contact.stiffness" in w and "1e+06" in w
    assert material_warnings(load_config(None, ["material.stretch_stiffness=1e6", "contact.stiffness=1e7"])) == []


def test_rest_drape_checks_name_the_garment():
    """A drape that moved the garment off its placement, or that nothing holds up (net force = its weight), stops
    the run; one that is held up but still moving goes on with a warning."""
    from pipeline.config import load_config
    from pipeline.dataset.run import check_drape
    from pipeline.errors import UserError
    from sim.garment import Garment

    cfg = load_config("configs/tshirt.toml")
    g = Garment(name="tube", source="tube.obj", vertices=np.zeros((3, 3)), faces=np.array([[0, 1, 2]]))
    with pytest.raises(UserError, match=r"tube\.obj: the rest drape moved the garment 40\.0 cm"):
        check_drape(cfg, g, {"converged": True, "frames": 80, "residual_cm": 0.001, "shift_cm": 40.0})
    with pytest.raises(UserError, match=r"tube\.obj: the rest drape did not come to rest in 300 frames"):
        check_drape(cfg, g, {"converged": False, "frames": 300, "residual_cm": 0.3, "force_residual": 0.97,
                             "shift_cm": 3.0})
    check_drape(cfg, g, {"converged": False, "frames": 300, "residual_cm": 0.02, "force_residual": 0.4,
                         "shift_cm": 3.0})
    # stopped in flight by a verdict: the error names the verdict, not a frame cap it never reached
    with pytest.raises(UserError, match=r"tube\.obj: the rest drape stopped after 16 frames: explosion: kinetic"):
        check_drape(cfg, g, {"converged": False, "frames": 16, "residual_cm": 0.03, "force_residual": 3.3,
                             "shift_cm": 0.2, "failure": "explosion: kinetic energy rose 15 frames in a row"})
    check_drape(cfg, g, {"converged": True, "frames": 90, "residual_cm": 0.001, "force_residual": 0.05,
                         "shift_cm": 3.3})
    # a skirt that slid down a little in the median but with half of it far from where it was put
    with pytest.raises(UserError, match=r"50 % of it more than 5 cm"):
        check_drape(cfg, g, {"converged": True, "frames": 90, "residual_cm": 0.001, "shift_cm": 4.0,
                             "moved_share": 0.5})


def test_placement_shift_counts_vertices_that_moved():
    from sim.drape import placement_shift

    authored = np.zeros((10, 3))
    rest = authored.copy()
    rest[:3, 1] = -8.0  # three vertices dropped 8 cm
    s = placement_shift(rest, authored)
    assert s["moved_share"] == pytest.approx(0.3) and s["shift_cm"] == 0.0


def test_a_pose_far_from_its_skinned_drape_fails_as_slid_off():
    from sim.quality import QualityThresholds, judge

    n = 3
    ok, reasons = judge(np.ones(n, bool), np.full(n, 90), np.zeros(n, bool), np.zeros(n), np.zeros(n),
                        QualityThresholds(), slide_cm=np.array([2.0, 29.0, 80.0]))
    assert ok.tolist() == [True, True, False]
    assert reasons[2].startswith("slid off: median 80 cm")


def test_a_pose_at_rest_but_out_of_balance_fails_as_unbalanced():
    from sim.quality import QualityThresholds, failure_kind, judge

    n = 4
    force = np.array([0.05, 1.9, 5.1, np.nan])  # balanced, at the floor, stopped polishing on the cap, unmeasured
    ok, reasons = judge(np.ones(n, bool), np.full(n, 90), np.zeros(n, bool), np.zeros(n), np.zeros(n),
                        QualityThresholds(), force_residual=force)
    assert ok.tolist() == [True, True, False, False]
    assert failure_kind(reasons[2]) == "unbalanced" and "5.1 x weight" in reasons[2]
    # not checked without the polish (its residual is the dt bias), or when switched off
    assert judge(np.ones(n, bool), np.full(n, 90), np.zeros(n, bool), np.zeros(n), np.zeros(n),
                 QualityThresholds())[0].all()
    assert judge(np.ones(n, bool), np.full(n, 90), np.zeros(n, bool), np.zeros(n), np.zeros(n),
                 QualityThresholds(max_force_residual=0.0), force_residual=force)[0].all()


def test_typed_edits_keep_paths_with_quotes_and_backslashes(tmp_path):
    # a flag value goes in as it is: no TOML string is written and parsed again
    odd = str(tmp_path / 'my "out" dir\\with back\\slashes')
    cfg = load_config(None, [("output.dir", odd), ("poses.seed", 3)])
    assert cfg.output.dir == odd and cfg.poses.seed == 3
    with pytest.raises(UserError, match="poses.seed: expected an integer"):
        load_config(None, [("poses.seed", "3")])
    # --set text still reads TOML, and a later edit wins
    cfg = load_config(None, ["settle.substeps=10", ("settle.substeps", 12)])
    assert cfg.settle.substeps == 12


@pytest.mark.parametrize("edit,match", [
    (("poses.sigma", 0.0), "poses.sigma must be positive"),
    (("stability.retry_on", ["explosion", "gremlins"]), "stability.retry_on: failure kinds are"),
    (("stability.ladders", {"gremlins": ["contact"]}), "stability.ladders: keys are failure kinds"),
    (("stability.ladders", {"penetration": ["prayer"]}), "stability.ladders: each is a list of steps"),
    (("drape.max_frames", 0), "drape.max_frames must be >= 1"),
    (("settle.balanced_frames", 0), "settle.balanced_frames must be >= 1"),  # 0 would end every pose at once
    (("settle.hold_damping_rate", -1.0), "settle.hold_damping_rate must be >= 0"),  # a growing velocity
    (("drape.tolerance_cm", -1.0), "drape.tolerance_cm must be positive"),
    (("quality.max_strain", 0.0), "quality.max_strain must be positive"),
    (("quality.max_slide_cm", -5.0), "quality.max_slide_cm must be positive"),
    (("quality.max_force_residual", 0.05), "quality.max_force_residual must be 0 .off. or at least"),
    (("garment.units", "furlong"), "garment.units must be auto or one of"),
    (("garment.up_axis", "W"), "garment.up_axis must be auto, Y or Z"),
    (("poses.joints", ["left_shoulder", "tail"]), r"poses.joints: unknown joint\(s\) \['tail'\]"),
    (("train.joints", ["wing"]), "train.joints: unknown joint"),
])
def test_every_section_is_validated_at_load(edit, match):
    with pytest.raises(UserError, match=match):
        load_config(None, [edit])


def test_recorded_config_of_an_older_cache_is_migrated():
    from pipeline.config import recorded_config

    old = Config().to_dict()
    old["run"].pop("batch_size")
    old["settle"]["batch_size"] = 64  # where an older cache recorded it
    old["contact"]["gather_forces"] = False  # keys since removed: the cache still reads (and resumes)
    old["settle"]["colour_truncation"] = False
    cfg = recorded_config(__import__("json").dumps(old), "old.h5")
    assert cfg.run.batch_size == 64 and cfg.poses.joints == Config().poses.joints
    with pytest.raises(UserError, match="old.h5: the recorded config is not JSON"):
        recorded_config("{nope", "old.h5")


def test_config_pickles_for_worker_processes():
    import pickle

    cfg = load_config("configs/tshirt.toml", ["train.n_components=8"])
    assert pickle.loads(pickle.dumps(cfg)) == cfg


def test_contact_capacity_is_not_part_of_the_cache_fingerprint():
    """A run stopped for too few contact slots resumes its .partial with a larger contact.max_per_particle (it sizes
    buffers, not results); any setting that changes results still makes another cache."""
    from types import SimpleNamespace

    from pipeline.dataset.run import fingerprint

    plan = SimpleNamespace(mode="preview", device="cpu", batch_size=4, sets={})
    base = fingerprint(load_config(None), plan)
    assert fingerprint(load_config(None, ["contact.max_per_particle=3.0"]), plan) == base
    assert fingerprint(load_config(None, ["settle.sweep_block_dim=256", "settle.sweep_min_blocks=3"]), plan) == base
    assert fingerprint(load_config(None, ["settle.substeps=10"]), plan) != base
    assert fingerprint(load_config(None, ["contact.friction=0.2"]), plan) != base
    with pytest.raises(UserError, match="contact.max_per_particle"):
        load_config(None, ["contact.max_per_particle=-1.0"])
