"""`clothgen bench`: the speed / accuracy sweep against the equilibrium reference (sweep), GPU scaling (scaling),
the stability map (stability), the equilibrium study (equilibrium), and the report that merges them into
docs/benchmarks and configs/presets.toml (report). Times are wall-clock on the machine that ran the stage: compare
rows of one stage on one machine only."""

from __future__ import annotations

import json
import os

from poses.atomic import write_json_atomic

from pipeline.config import Config
from pipeline.errors import UserError
from pipeline.outputs import check_output_dir


def run_bench(cfg: Config, stage: str, device: str, results: str, quick: bool = False, full: bool = False,
              budget_s: float = 480.0, worlds: tuple[int, ...] | None = None,
              substeps: tuple[int, ...] | None = None, iterations: tuple[int, ...] | None = None,
              edge_cm: float | None = None, log=print) -> None:
    """Run one stage (or `all`: sweep, scaling, report); each writes its JSON after every row."""
    # sweep and scaling need a GPU to be meaningful: on CPU they run small; the stability map runs fully anywhere
    quick = quick or (stage not in ("report", "stability", "equilibrium") and not device.startswith("cuda")
                      and not full)
    if quick and results == "docs/benchmarks":
        results = "out/bench_quick"  # a quick CPU run never overwrites the published GPU results
    check_output_dir(results, "results folder (--results)")
    os.makedirs(results, exist_ok=True)
    paths = {k: os.path.join(results, f"{k}.json") for k in ("sweep", "scaling", "scaling_cpu")}
    for name in ("sweep", "scaling"):
        if stage not in (name, "all"):
            continue
        from pipeline.bench.scaling import run_scaling
        from pipeline.bench.sweep import run_sweep

        # a full-size CPU scaling run is the CPU side of the GPU/CPU ratio: kept beside the GPU one
        out_path = paths["scaling_cpu"] if name == "scaling" and full and not device.startswith("cuda") \
            else paths[name]

        def save(result, path=out_path):  # after every row: a cut-short run keeps its rows
            result["quick"] = quick
            write_json_atomic(path, result)

        if name == "sweep":
            result = run_sweep(cfg, device, quick=quick, budget_s=budget_s, save=save,
                               worlds=worlds[0] if worlds else None, resume_dir=results, log=log)
        else:
            result = run_scaling(cfg, device, quick=quick, budget_s=budget_s, save=save,
                                 worlds=list(worlds) if worlds else None, log=log)
        save(result)
        log(f"wrote {out_path}")
    if stage == "equilibrium":
        from pipeline.bench.equilibrium import run_equilibrium_study, write_equilibrium_report

        data = run_equilibrium_study(cfg, device, quick, substeps=substeps, edge_cm=edge_cm, log=log)
        log(f"wrote {write_equilibrium_report(data, results)}")
    if stage == "stability":
        from pipeline.bench.stability import run_stability_map, write_stability_report

        data = run_stability_map(cfg, device, quick, workers=cfg.run.workers or (os.cpu_count() or 1),
                                 edge_cm=edge_cm, substeps=substeps, iterations=iterations, log=log)
        log(f"wrote {write_stability_report(data, results)}")
    if stage in ("report", "all"):
        from pipeline.bench.report import write_report

        loaded = {}
        for k, p in paths.items():
            if os.path.isfile(p):
                with open(p) as fh:
                    loaded[k] = json.load(fh)
        if not loaded:
            raise UserError(f"{results}: no sweep.json or scaling.json to report")
        quick_only = all(d.get("quick") for d in loaded.values())
        report = write_report(loaded.get("sweep"), loaded.get("scaling"), results,
                              None if quick_only else "configs/presets.toml", loaded.get("scaling_cpu"))
        log(f"wrote {report}")
        with open(report) as fh:
            log(fh.read())
