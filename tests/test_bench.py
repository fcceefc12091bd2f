"""The benchmark's bookkeeping (Pareto front, presets, report) and a quick CPU run of its stages."""

import dataclasses
import json

import numpy as np
import pytest

from pipeline.bench import report, sweep
from pipeline.bench.common import benchmark_poses, make_setup, settle_all
from pipeline.config import load_config
from pipeline.dataset.inputs import load_authored_garment
from pipeline.errors import UserError
from pipeline.presets import preset_edits
from sim.character import Character


def _row(name, t, d, failed=0, **kw):
    base = dict(name=name, time_per_pose_s=t, dev_mean_mm=d, dev_p95_mm=2 * d, dev_max_mm=5 * d,
                steps_per_pose=1000.0, frames_per_pose=50.0, penetration_p95_cm=0.1, strain_max=0.2, failed=failed,
                capsules=23, resolution="full", substeps=20, iterations=3, tolerance_cm=0.01, collide_every=1,
                start="transition", fps=60.0, self_contact=False, use_cuda_graph=True)
    base.update(kw)
    return base


def test_pareto_front_and_presets():
    rows = [_row("slow accurate", 1.0, 0.2), _row("fast rough", 0.1, 4.0), _row("dominated", 0.5, 3.0),
            _row("middle", 0.3, 0.8), _row("broken", 0.05, 0.1, failed=20), _row("fast ok", 0.15, 2.5),
            _row("fails more", 0.4, 0.9, failed=1)]
    front = report.pareto_front(rows)
    # failures are the third objective: "broken" is fastest and most accurate, so it stays on the front
    assert [rows[i]["name"] for i in front] == ["broken", "fast rough", "fast ok", "middle", "slow accurate"]
    presets = report.choose_presets(rows, front, poses=32)
    assert rows[presets["accurate"]]["name"] == "slow accurate"
    assert rows[presets["fast"]]["name"] == "fast rough"  # "broken" fails 20 of 32 poses: never a preset
    assert rows[presets["balanced"]]["name"] == "middle"  # the knee of the front
    assert report.choose_presets([_row("alone", 1.0, 5.0)], [0]) == {"fast": 0, "balanced": 0, "accurate": 0}


def test_report_writes_tables_plot_and_presets(tmp_path):
    sweep = {"device": "test", "date": "2026-12-13", "poses": 3, "labels": ["random", "keyframe", "limits"],
             "vertices": {"full": 100}, "reference": {"settings": {}, "converged": 3, "check": {
                 "settings": {}, "dev_mean_mm": 0.01, "dev_p95_mm": 0.02, "dev_max_mm": 0.1}},
             "rows": [_row("default (20 substeps x 3 it)", 0.3, 0.8),
                      _row("Chaos policy: reset, 200 frames at 1/30 s", 0.9, 0.7, steps_per_pose=4000.0),
                      _row("10 substeps x 3 it", 0.15, 2.0, substeps=10), {"name": "x", "error": "boom"}],
             "skipped": [], "notes": ["row x fixed since"]}
    scaling = {"device": "test", "date": "2026-12-13", "vertices": 100, "rows": [
        {"worlds": 1, "ms_per_frame_graph": 1.0, "ms_per_frame_nograph": 2.0, "vertex_substeps_per_s": 1e6,
         "memory_per_world_mb": 1.5, "build_s": 0.2}], "continuous": {
        "worlds": 2, "poses": 6, "fixed_s": 2.0, "continuous_s": 1.0, "speedup": 2.0}, "skipped": [],
        "profile": {"worlds": 1, "frames": 2, "wall_ms_per_frame": 5.0, "gpu_ms_per_frame": 3.0,
                    "launches_per_frame": 400, "kernels": [{"kernel": "forward kernel solve_color",
                                                            "ms_per_frame": 2.4, "launches_per_frame": 300,
                                                            "share": 0.8}]}}
    presets = tmp_path / "presets.toml"
    cpu = {"device": "cpu test", "date": "2026-12-13", "vertices": 100, "rows": [
        {"worlds": 1, "ms_per_frame_nograph": 50.0, "vertex_substeps_per_s": 2e4, "build_s": 0.1}]}
    path = report.write_report(sweep, scaling, str(tmp_path), str(presets), cpu)
    text = open(path).read()
    # the Chaos comparison is computed from the rows (4000 vs 1000 steps, 0.7 vs 0.8 mm): fails if the ratio, either
    # step count or either deviation is read from the wrong row
    assert ("takes 4000 solver steps per pose; our settle takes 1000 (4.0x fewer) at 0.80 mm mean deviation "
            "against its 0.70 mm") in text
    assert "failed to run: boom" in text and "Continuous batching" in text
    assert "| forward kernel solve_color | 2.40 | 300 | 80 % |" in text
    assert "| 1 | 50 | 1.00 | 50x |" in text and "(50x)" in text and "Note: row x fixed since" in text
    assert (tmp_path / "pareto.png").stat().st_size > 1000 and (tmp_path / "sweep.csv").exists()
    ov = preset_edits("fast", str(presets))
    assert ov == [("settle.substeps", 10)]  # exactly the row's overrides
    cfg = load_config(None, ov)
    assert cfg.settle.substeps == 10
    with pytest.raises(UserError, match="unknown preset 'nope'"):
        preset_edits("nope", str(presets))
    with pytest.raises(UserError, match="no presets yet"):
        preset_edits("fast", str(tmp_path / "none.toml"))


@pytest.mark.integration
def test_quick_sweep_on_cpu(tmp_path):
    cfg = load_config("configs/tshirt.toml")
    path = tmp_path / "sweep.json"
    save = lambda result: path.write_text(json.dumps(result))
    out = sweep.run_sweep(cfg, "cpu", quick=True, budget_s=600, save=save, resume_dir=str(tmp_path))
    assert out["poses"] == 3 and out["labels"] == ["random", "keyframe", "limits"]
    names = [r["name"] for r in out["rows"]]
    assert any(n.startswith("Chaos") for n in names) and any(n.startswith("preview") for n in names)
    for r in out["rows"]:
        assert "error" not in r, r
        assert np.isfinite(r["dev_mean_mm"]) and r["steps_per_pose"] > 0
    full = [r for r in out["rows"] if r["name"].startswith("ablation: all")][0]
    planned = [r for r in out["rows"] if r["name"].startswith("default")][0]
    assert full["capsules"] > planned["capsules"]
    # the reference is checked by a tighter settle: a real second settle (not a copy: > 0) that lands near it. The
    # quick reference is 50 frames on an 8 cm mesh, so "near" is a few mm (2.7 mm mean measured); a check against
    # itself is 0, against another pose's result centimetres
    check = out["reference"]["check"]
    assert 0.0 < check["dev_mean_mm"] < 10.0 and check["dev_mean_mm"] <= check["dev_p95_mm"], check
    json.dumps(out)  # the stage's result is plain JSON
    # a second run resumes: the reference is read back and no row is measured again, even with no budget left
    logs = []
    again = sweep.run_sweep(cfg, "cpu", quick=True, budget_s=0, log=logs.append, resume_dir=str(tmp_path))
    assert any("reference read from" in m for m in logs)
    assert [r["name"] for r in again["rows"]] == names and not again["skipped"]
    assert again["reference"]["check"] == out["reference"]["check"]
    assert again["vertices"] == out["vertices"]


def _stability_map(edge_cm, vertices, failed_at):
    cells = [{"stretch": k, "substeps": n, "iterations": 3, "ok_first": 0 if (k, n) == failed_at else 2,
              "recovered": 0, "failed": 2 if (k, n) == failed_at else 0,
              "reasons": ["explosion"] if (k, n) == failed_at else [], "finite": True, "max_strain": 0.1,
              "wall_s": 1.0} for k in (1e4, 1e5) for n in (10, 20)]
    return {"device": "test", "date": "2026-12-13", "vertices": vertices, "edge_cm": edge_cm, "poses": 2,
            "labels": ["random", "limits"], "fps": 60.0, "max_frames": 100,
            "default": {"stretch": 1e5, "substeps": 20, "iterations": 3}, "cells": cells, "quick": True,
            "wall_s": 60.0}


def test_stability_report_keeps_one_map_per_mesh(tmp_path):
    from pipeline.bench.stability import write_stability_report

    write_stability_report(_stability_map(5.0, 300, (1e4, 10)), str(tmp_path))
    path = write_stability_report(_stability_map(2.6, 1200, (1e4, 20)), str(tmp_path))
    text = open(path).read()
    assert text.index("1200-vertex shirt (2.6 cm edges)") < text.index("300-vertex shirt (5 cm edges)")
    assert "**2/0/0**" in text  # the default cell, bold
    assert text.count("0/0/2 (explosion)") == 2  # each map's failed cell
    assert (tmp_path / "stability_2.6cm.png").stat().st_size > 0 and (tmp_path / "stability_5cm.png").exists()


@pytest.mark.integration
def test_settle_all_coarse_to_fine_counts_both_stages():
    """The sweep's coarse-to-fine rows: the fine mesh settled from its coarse result, both stages' steps counted."""
    cfg = load_config("configs/tshirt.toml", ["settle.substeps=10"])
    ch = Character()
    poses, _ = benchmark_poses(cfg, ch, 1, 0, 0)
    setup = make_setup(cfg, ch, "7 cm", load_authored_garment(cfg, 7.0), poses, "cpu")
    c2f = dataclasses.replace(cfg.settle, coarse_edge_cm=11.0, fine_substeps=5, fine_iterations=2, max_frames=60)
    out, _ = settle_all(cfg, ch, setup, c2f, poses, "cpu")
    direct, _ = settle_all(cfg, ch, setup, dataclasses.replace(c2f, coarse_edge_cm=0.0), poses, "cpu")
    assert out["positions"].shape == direct["positions"].shape == (1, len(setup.vertices), 3)
    assert out["coarse_frames"][0] > 0 and "coarse_frames" not in direct
    # the fine stage at 5 substeps, the coarse one at the settle's 10: each stage's steps at its own rate
    assert out["steps"][0] == 5 * out["frames"][0] + cfg.settle.substeps * out["coarse_frames"][0]
    assert direct["steps"][0] == cfg.settle.substeps * direct["frames"][0]
    # on the body, not at its feet: the lowest point within 3 cm of the direct settle's
    low = lambda r: r["positions"][0, :, 1].min()
    assert abs(low(out) - low(direct)) < 3.0
