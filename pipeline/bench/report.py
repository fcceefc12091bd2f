"""docs/benchmarks/README.md from the sweep and scaling results: the tables, the Pareto front (and its plot), the
presets chosen from it (configs/presets.toml), the memory-bound comparison and the CPU/GPU speed-up."""

from __future__ import annotations

import json
import os

import numpy as np

from poses.atomic import atomic_path, write_text_atomic

from pipeline.bench.sweep import sweep_rows


def pareto_front(rows: list[dict]) -> list[int]:
    """Rows no other row beats on time per pose, mean deviation and failures at once (no worse on all three and
    better on one): a row that fails more poses is not hidden behind a faster one, nor dropped for one failure."""
    pts = [(i, r["time_per_pose_s"], r["dev_mean_mm"], r["failed"]) for i, r in enumerate(rows) if "error" not in r]
    front = []
    for i, t, d, f in pts:
        if not any(t2 <= t and d2 <= d and f2 <= f and (t2 < t or d2 < d or f2 < f) for _, t2, d2, f2 in pts):
            front.append(i)
    return sorted(front, key=lambda i: rows[i]["time_per_pose_s"])


def choose_presets(rows: list[dict], front: list[int], poses: int = 32) -> dict[str, int]:
    """From the full-resolution rows of the front that fail at most 10 % of the poses (the ladder retries those;
    beyond that the retries cost more than the row saves): accurate, the lowest mean deviation; fast, the fastest;
    balanced, the knee (nearest the ideal corner once log time and deviation are scaled to [0, 1] over them).
    Fixed millimetre limits would pick nothing when the solver's own floor lies above them."""
    fr = [i for i in front if rows[i].get("resolution") == "full" and rows[i]["failed"] <= 0.1 * poses]
    if not fr:
        return {}
    t = np.log([rows[i]["time_per_pose_s"] for i in fr])
    d = np.array([rows[i]["dev_mean_mm"] for i in fr])
    scale = lambda x: (x - x.min()) / (x.max() - x.min()) if x.max() > x.min() else np.zeros_like(x)
    knee = fr[int(np.argmin(np.hypot(scale(t), scale(d))))]
    return {"fast": min(fr, key=lambda i: rows[i]["time_per_pose_s"]), "balanced": knee,
            "accurate": min(fr, key=lambda i: rows[i]["dev_mean_mm"])}


def write_report(sweep: dict | None, scaling: dict | None, out_dir: str, presets_path: str | None,
                 scaling_cpu: dict | None = None) -> str:
    """docs/benchmarks/README.md (and pareto.png, sweep.csv, the presets) from the stage results."""
    os.makedirs(out_dir, exist_ok=True)
    lines = ["# Benchmarks", ""]
    if sweep:
        rows = [r for r in sweep["rows"] if "error" not in r]
        front = pareto_front(rows)
        lines += _sweep_section(sweep, rows, front, presets_path)
        _pareto_plot(sweep, rows, front, out_dir)
        lines += ["![Pareto front](pareto.png)", ""]
        _sweep_csv(rows, out_dir)
    if scaling:
        lines += _scaling_section(scaling, scaling_cpu)
    return write_text_atomic(os.path.join(out_dir, "README.md"), "\n".join(lines))


def _sweep_section(sweep: dict, rows: list[dict], front: list[int], presets_path: str | None) -> list[str]:
    """The speed / accuracy table, the Chaos comparison and the presets (written to `presets_path`)."""
    lines: list[str] = []
    presets = choose_presets(rows, front, sweep["poses"])
    ref = sweep["reference"]
    kinds = ", ".join(f"{sweep['labels'].count(k)} {k}" for k in dict.fromkeys(sweep["labels"]))
    lines += [f"## Speed / accuracy ({sweep['device']}, {sweep['date']})", "",
              f"{sweep['poses']} benchmark poses ({kinds}), "
              f"full shirt {sweep['vertices']['full']} vertices; a row's poses through one model of "
              f"{sweep.get('worlds_per_model', sweep['poses'])} worlds, so times are per pose at that batch size (the GPU is far from full: see "
              f"scaling for throughput). Reference: {ref['settings']}, {ref['converged']}/{sweep['poses']} "
              f"converged; tightening it further ({ref['check']['settings']}) moves it by "
              f"{ref['check']['dev_mean_mm']:.3f} mm on average (p95 {ref['check']['dev_p95_mm']:.3f}, max "
              f"{ref['check']['dev_max_mm']:.2f} mm). The reference's equilibrium residual (net force / "
              f"weight at the 90th-percentile vertex, sim.equilibrium): median "
              f"{ref.get('force_residual_median', float('nan')):.3f} over the poses, worst "
              f"{ref.get('force_residual_max', float('nan')):.3f}. Deviation is per vertex against the reference "
              f"(the preview mesh: distance to the reference surface); residual = the row's median over poses "
              f"of that p90 net force / weight (0 = static equilibrium).", "",
              "| configuration | ms / pose | solver steps / pose | frames | dev mean mm | dev p95 mm | dev max mm "
              "| residual | penetration p95 cm | max strain | failed | capsules |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for i, r in enumerate(rows):
        star = " *" if i in front else ""
        lines.append(f"| {r['name']}{star} | {1000 * r['time_per_pose_s']:.1f} | {r['steps_per_pose']:.0f} | "
                     f"{r['frames_per_pose']:.0f} | {r['dev_mean_mm']:.2f} | {r['dev_p95_mm']:.2f} | "
                     f"{r['dev_max_mm']:.1f} | {r.get('force_residual_median', float('nan')):.3f} | "
                     f"{r['penetration_p95_cm']:.3f} | {r['strain_max']:.3f} | {r['failed']} | {r['capsules']} |")
    for r in sweep["rows"]:
        if "error" in r:
            lines.append(f"| {r['name']} | failed to run: {r['error']} | | | | | | | | | | |")
    lines += ["", "`*` = on the Pareto front (no other row is at least as fast, as accurate and as reliable, and "
                  "better on one of the three).", ""]
    if sweep.get("skipped"):
        lines += [f"Not run (time budget): {', '.join(sweep['skipped'])}.", ""]
    for note in sweep.get("notes", []):  # added by hand after a run, e.g. a row fixed since
        lines += [f"Note: {note}", ""]
    chaos = next((r for r in rows if r["name"].startswith("Chaos")), None)
    default = next((r for r in rows if r["name"].startswith("default")), None)
    if chaos and default:
        lines += [f"Unreal's Chaos Cloth Generator policy (every pose from a reset, a fixed 200 frames of 1/30 s "
                  f"with our 20 substeps, no convergence test) takes {chaos['steps_per_pose']:.0f} solver steps "
                  f"per pose; our settle takes {default['steps_per_pose']:.0f} "
                  f"({chaos['steps_per_pose'] / default['steps_per_pose']:.1f}x fewer) at "
                  f"{default['dev_mean_mm']:.2f} mm mean deviation against its {chaos['dev_mean_mm']:.2f} mm.", ""]
    if presets:
        lines += ["Presets chosen from the front (`--preset NAME`, written to `configs/presets.toml`):", ""]
        for name, i in presets.items():
            lines.append(f"- `{name}`: {rows[i]['name']} ({1000 * rows[i]['time_per_pose_s']:.1f} ms/pose here, "
                         f"{rows[i]['dev_mean_mm']:.2f} mm mean deviation)")
        lines.append("")
        if presets_path:
            write_presets(presets_path, {k: rows[i] for k, i in presets.items()}, sweep)
    return lines


def _pareto_plot(sweep: dict, rows: list[dict], front: list[int], out_dir: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5.5))
    for i, r in enumerate(rows):
        full_res = r.get("resolution", "full") == "full"
        ax.scatter(1000 * r["time_per_pose_s"], r["dev_mean_mm"], c="tab:red" if i in front else "tab:blue",
                   marker="o" if full_res else "s", s=25)
        ax.annotate(f"{r['name']} ({r['failed']} failed)" if r["failed"] else r["name"],
                    (1000 * r["time_per_pose_s"], r["dev_mean_mm"]), fontsize=5.5, xytext=(3, 2 - 6 * (i % 2)),
                    textcoords="offset points")
    # the line joins the rows presets are chosen from: full resolution, at most 10 % of poses failed
    usable = sorted((i for i in front if rows[i].get("resolution", "full") == "full"
                     and rows[i]["failed"] <= 0.1 * sweep["poses"]), key=lambda i: rows[i]["time_per_pose_s"])
    ax.plot([1000 * rows[i]["time_per_pose_s"] for i in usable], [rows[i]["dev_mean_mm"] for i in usable],
            "r--", lw=0.8, label="front (full mesh, <= 10 % failed)")
    ax.scatter([], [], c="tab:red", s=25, label="on the front (time, deviation, failures)")
    ax.scatter([], [], c="gray", marker="s", s=25, label="preview mesh (distance to the reference surface)")
    ax.legend(fontsize=7, loc="center right")
    ax.set_xlabel(f"time per pose (ms, {sweep.get('worlds_per_model', sweep['poses'])} worlds, {sweep['device']})")
    ax.set_ylabel("mean deviation from the reference (mm)")
    ax.set_xscale("log")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    with atomic_path(os.path.join(out_dir, "pareto.png")) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def _sweep_csv(rows: list[dict], out_dir: str) -> None:
    with atomic_path(os.path.join(out_dir, "sweep.csv")) as tmp, open(tmp, "w") as fh:
        keys = ["name", "time_per_pose_s", "steps_per_pose", "frames_per_pose", "dev_mean_mm", "dev_p95_mm",
                "dev_max_mm", "penetration_p95_cm", "strain_max", "failed", "capsules", "resolution", "substeps",
                "iterations", "tolerance_cm", "collide_every", "start", "self_contact", "use_cuda_graph"]
        fh.write(",".join(keys) + "\n")
        for r in rows:
            fh.write(",".join(str(r.get(k, "")) for k in keys) + "\n")


def _scaling_section(scaling: dict, scaling_cpu: dict | None) -> list[str]:
    """The scaling table, the memory bound, continuous batching, the CPU/GPU ratio and the kernel profile."""
    lines: list[str] = []
    lines += [f"## Scaling ({scaling['device']}, {scaling['date']}, {scaling['vertices']} vertices, default "
              f"settings, every world busy)", "",
              "| worlds | ms / frame (graph) | ms / frame (no graph) | vertex-substeps / s | memory / world MB "
              "| model build s | traffic GB/s (lower bound) |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in sorted(scaling["rows"], key=lambda r: r["worlds"]):
        g = r.get("ms_per_frame_graph")
        ng = r.get("ms_per_frame_nograph")
        mem = r.get("memory_per_world_mb")
        lines.append(f"| {r['worlds']} | {g:.2f} |" if g is not None else f"| {r['worlds']} | - |")
        lines[-1] += (f" {ng:.2f} |" if ng is not None else " - |") + f" {r['vertex_substeps_per_s']:.3g} | " \
                     + (f"{mem:.1f}" if mem is not None else "-") + f" | {r['build_s']:.1f} |"
        b = r.get("bytes_per_vertex_iteration")
        lines[-1] += f" {b * r['vertex_iterations_per_s'] / 1e9:.0f} |" if b else " - |"
    best = max(scaling["rows"], key=lambda r: r["vertex_substeps_per_s"], default=None)
    if best and best.get("bytes_per_vertex_iteration"):
        b = best["bytes_per_vertex_iteration"]
        peak = peak_bandwidth_gbs(scaling["device"])
        lines += ["", f"Memory bound: a VBD iteration touches at least {b:.0f} bytes per vertex (state, solver "
                      f"scratch, triangle and bending data, adjacency, each moved once; neighbours re-read across "
                      f"colours come on top). At {best['worlds']} worlds that is "
                      f"{b * best['vertex_iterations_per_s'] / 1e9:.0f} GB/s"
                  + (f", {100 * b * best['vertex_iterations_per_s'] / 1e9 / peak:.0f} % of the card's "
                     f"{peak:.0f} GB/s" if peak else "") + "."]
    if scaling.get("continuous"):
        c = scaling["continuous"]
        lines += ["", f"Continuous batching: {c['poses']} poses through {c['worlds']} worlds took "
                      f"{c['continuous_s']:.1f} s against {c['fixed_s']:.1f} s in fixed batches "
                      f"({c['speedup']:.2f}x)."]
    cpu_rows = {r["worlds"]: r for r in (scaling_cpu or {}).get("rows", [])}
    pairs = [(w, r, cpu_rows[w]) for w, r in ((r["worlds"], r) for r in scaling["rows"]) if w in cpu_rows]
    if pairs:
        lines += ["", f"The same frames on the CPU ({scaling_cpu['device']}, {scaling_cpu['date']}, "
                      f"{scaling_cpu['vertices']} vertices, Warp's CPU backend runs a kernel on one thread):", "",
                  "| worlds | CPU ms / frame | GPU ms / frame | GPU / CPU speed-up |", "| --- | --- | --- | --- |"]
        for w, g, c in sorted(pairs, key=lambda x: x[0]):
            gms = g.get("ms_per_frame_graph", g.get("ms_per_frame_nograph"))
            cms = c.get("ms_per_frame_nograph", c.get("ms_per_frame_graph"))
            lines.append(f"| {w} | {cms:.0f} | {gms:.2f} | {cms / gms:.0f}x |")
        best_cpu = max(cpu_rows.values(), key=lambda r: r["vertex_substeps_per_s"])
        lines += ["", f"Throughput: GPU at its best {best['vertex_substeps_per_s']:.3g} vertex-substeps/s, CPU "
                      f"{best_cpu['vertex_substeps_per_s']:.3g} "
                      f"({best['vertex_substeps_per_s'] / best_cpu['vertex_substeps_per_s']:.0f}x)."]
    prof = scaling.get("profile")
    if prof:
        when = (f", {prof['after_frames']} frames into the poses with {prof['body_contacts_per_particle']:.2f} body "
                f"contacts a particle" if "after_frames" in prof else "")
        lines += ["", f"Where a frame goes at {prof['worlds']} worlds{when} (graph off, CUDA events per launch): "
                      f"{prof['launches_per_frame']:.0f} launches, {prof['gpu_ms_per_frame']:.1f} ms of GPU time "
                      f"in a {prof['wall_ms_per_frame']:.1f} ms frame.", "",
                  "| kernel | ms / frame | launches / frame | share of GPU time |", "| --- | --- | --- | --- |"]
        for k in prof["kernels"][:10]:
            lines.append(f"| {k['kernel']} | {k['ms_per_frame']:.2f} | {k['launches_per_frame']:.0f} | "
                         f"{100 * k['share']:.0f} % |")
    if scaling.get("skipped"):
        lines += ["", f"Not run (time budget): {', '.join(scaling['skipped'])}."]
    lines.append("")
    return lines


def peak_bandwidth_gbs(device: str) -> float | None:
    """Datasheet HBM bandwidth of the lent cards (SXM parts), for the memory-bound comparison."""
    for name, gbs in (("H200", 4800.0), ("H100", 3350.0)):
        if name in device:
            return gbs
    return None


def write_presets(path: str, chosen: dict[str, dict], sweep: dict) -> None:
    """Each preset is exactly the [settle] overrides its sweep row ran with (rows of older results, which did not
    store them, are looked up by name)."""
    by_name = {n: o for n, o, _, _ in sweep_rows()}
    lines = [f"# Written by `clothgen bench --stage report` from the sweep on {sweep['device']}, {sweep['date']}.",
             "# Each preset is the set of [settle] overrides of its sweep row; use it with --preset NAME.", ""]
    for name, r in chosen.items():
        lines.append(f"[{name}]  # {r['name']}: {r['dev_mean_mm']:.2f} mm mean deviation, "
                     f"{r['steps_per_pose']:.0f} solver steps per pose")
        over = r.get("overrides", by_name.get(r["name"]))
        if over is None:
            raise ValueError(f"sweep row {r['name']!r} records no overrides and is not a known row")
        if not over:
            lines.append("# the default settings")
        for k, v in over.items():
            lines.append(f"{k} = {json.dumps(v)}")
        lines.append("")
    write_text_atomic(path, "\n".join(lines))
