"""`clothgen bench --stage equilibrium`: does the settled shape depend on the time step, and why?

On a few benchmark poses, for each substep count and with the equilibrium polish on and off (and the unbiased
guess from the first step, `settle.unbiased_from = "start"`):
- the settled shapes' mean distance from each other (per vertex, mm) and their equilibrium residual;
- a continuation test: the polished results at the smallest and the largest substep count are each settled again at
  the other one, starting where they ended. A state that barely moves there while staying far from the other
  result is an equilibrium of its own: the pose has several, and the path picks one;
- friction 0 against the configured friction at the default substeps.
Writes equilibrium.json and equilibrium.md into the results folder. Runs on CPU (the preview mesh) or CUDA.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import time

import numpy as np

from poses.atomic import atomic_path, write_text_atomic

from pipeline.config import Config

SEVERAL_MM = 2.0  # two balanced states further apart than this (mean per vertex) are different equilibria


def settle_variant(cfg: Config, garment, poses: np.ndarray, device: str, settle_over: dict,
                   contact_over: dict | None = None, starts: np.ndarray | None = None) -> dict:
    """Rest drape and settle of every pose with the given overrides (in one batch); `starts` continues settled
    shapes with the body already at the pose, as coarse-to-fine's fine stage does (`SettleSettings.fine_stage`; no
    rest drape then: "rest" is None)."""
    from sim.character import Character
    from sim.settle import BatchSettler
    from sim.skinning import compute_skin_weights

    from pipeline.dataset.run import rest_drape

    ch = Character()
    c = dataclasses.replace(cfg, settle=dataclasses.replace(cfg.settle, **settle_over),
                            contact=dataclasses.replace(cfg.contact, **(contact_over or {})))
    rest, drape = rest_drape(c, garment, ch, device) if starts is None else (None, {})
    s = c.settle if starts is None else c.settle.fine_stage()
    # the skin carry needs the garment's skin weights (skinned from the drape, as the dataset does)
    skin = (compute_skin_weights(garment.vertices if rest is None else rest, garment.faces, ch) if s.skin_carry
            else None)
    settler = BatchSettler(garment.vertices, garment.faces, ch, len(poses), c.material, c.contact, s, device,
                           skin=skin)
    t0 = time.perf_counter()
    if starts is None:
        r = settler.run(rest, poses)
    else:
        r = settler.run(starts.astype(np.float32), poses, start_rotations=poses)
    return {"positions": r.positions, "rest": rest, "converged": r.converged, "frames": r.frames,
            "force_residual": r.force_residual, "force_residual_p99": r.force_residual_p99,
            "drape_residual": drape.get("force_residual", float("nan")), "wall_s": time.perf_counter() - t0}


def mean_mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) mean per-vertex distance of two (n, V, 3) shape sets, mm."""
    return 10.0 * np.linalg.norm(a - b, axis=-1).mean(axis=-1)


def run_equilibrium_study(cfg: Config, device: str, quick: bool = False, substeps: tuple[int, ...] | None = None,
                          edge_cm: float | None = None, log=print) -> dict:
    from sim.character import Character

    from pipeline.bench.common import benchmark_poses, device_name
    from pipeline.dataset.inputs import load_authored_garment

    ch = Character()
    if edge_cm is None:
        edge_cm = 0.0 if device.startswith("cuda") and not quick else (5.0 if quick else cfg.garment.preview_edge_cm)
    g = load_authored_garment(cfg, edge_cm)
    cuda = device.startswith("cuda")
    poses, labels = benchmark_poses(cfg, ch, *((1, 1, 0) if quick else ((12, 10, 10) if cuda else (2, 1, 1))))
    subs = tuple(substeps) if substeps else ((10, 20) if quick else (10, 20, 40))
    if quick:
        cfg = dataclasses.replace(cfg, settle=dataclasses.replace(cfg.settle, max_frames=150))
    out = {"device": device_name(device), "date": time.strftime("%Y-%m-%d"), "vertices": int(len(g.vertices)),
           "edge_cm": edge_cm, "poses": len(poses), "labels": labels, "substeps": list(subs),
           "friction": cfg.contact.friction, "variants": {}, "quick": quick}
    t0 = time.perf_counter()
    runs: dict = {}
    variants = (("polished", {"polish": True, "unbiased_from": "still"}),
                ("unbiased from the start", {"polish": True, "unbiased_from": "start"}),
                ("no polish", {"polish": False, "unbiased_from": "still"}))
    for name, over in variants:
        for n in subs:
            r = settle_variant(cfg, g, poses, device, {"substeps": n, **over})
            runs[name, n] = r
            log(f"{name}, {n} substeps: frames {r['frames'].tolist()}, residual {np.round(r['force_residual'], 3)}"
                f" ({time.perf_counter() - t0:.0f} s)")
        pairs = {f"{a}-{b}": mean_mm(runs[name, a]["positions"], runs[name, b]["positions"]).tolist()
                 for a, b in itertools.combinations(subs, 2)}
        out["variants"][name] = {
            "pairs_mm": pairs,
            "rest_pairs_mm": {f"{a}-{b}": float(mean_mm(runs[name, a]["rest"], runs[name, b]["rest"]))
                              for a, b in itertools.combinations(subs, 2)},
            "residual": {str(n): runs[name, n]["force_residual"].tolist() for n in subs},
            "residual_p99": {str(n): runs[name, n]["force_residual_p99"].tolist() for n in subs},
            "frames": {str(n): runs[name, n]["frames"].tolist() for n in subs},
            "converged": {str(n): int(runs[name, n]["converged"].sum()) for n in subs},
            "lowest_cm": {str(n): runs[name, n]["positions"][:, :, 1].min(axis=1).tolist() for n in subs},
        }
    lo, hi = subs[0], subs[-1]
    default = "unbiased from the start" if cfg.settle.unbiased_from == "start" else "polished"
    a, b = runs[default, lo], runs[default, hi]
    a2 = settle_variant(cfg, g, poses, device, {"substeps": hi}, starts=a["positions"])
    b2 = settle_variant(cfg, g, poses, device, {"substeps": lo}, starts=b["positions"])
    gap = mean_mm(a["positions"], b["positions"])
    moved_a, moved_b = mean_mm(a2["positions"], a["positions"]), mean_mm(b2["positions"], b["positions"])
    gap_after = mean_mm(a2["positions"], b2["positions"])
    several = (gap_after > SEVERAL_MM) & (np.maximum(moved_a, moved_b) < gap_after / 3.0)
    out["continuation"] = {"variant": default, "from_to": [lo, hi], "gap_mm": gap.tolist(),
                           "moved_lo_at_hi_mm": moved_a.tolist(), "moved_hi_at_lo_mm": moved_b.tolist(),
                           "gap_after_mm": gap_after.tolist(),
                           "residual_after": [a2["force_residual"].tolist(), b2["force_residual"].tolist()],
                           "several_equilibria": int(several.sum())}
    log(f"continuation: gap {np.round(gap, 1)} mm; {lo} continued at {hi} moved {np.round(moved_a, 1)}, {hi} at "
        f"{lo} moved {np.round(moved_b, 1)}; still apart {np.round(gap_after, 1)}: {int(several.sum())} of "
        f"{len(poses)} poses have several equilibria")
    mid = 20 if 20 in subs else subs[len(subs) // 2]
    f0 = settle_variant(cfg, g, poses, device, {"substeps": mid}, {"friction": 0.0})
    lo0 = settle_variant(cfg, g, poses, device, {"substeps": lo}, {"friction": 0.0}) if lo != mid else f0
    out["friction0"] = {"substeps": mid, "vs_friction_mm": mean_mm(f0["positions"],
                                                                   runs[default, mid]["positions"]).tolist(),
                        f"pair_{lo}_{mid}_mm": mean_mm(lo0["positions"], f0["positions"]).tolist(),
                        "rest_pair_mm": float(mean_mm(lo0["rest"], f0["rest"])),
                        "residual": f0["force_residual"].tolist(), "residual_p99": f0["force_residual_p99"].tolist(),
                        "frames": f0["frames"].tolist()}
    out["wall_s"] = time.perf_counter() - t0
    return out


def write_equilibrium_report(data: dict, out_dir: str) -> str:
    os.makedirs(out_dir, exist_ok=True)
    with atomic_path(os.path.join(out_dir, "equilibrium.json")) as tmp, open(tmp, "w") as fh:
        json.dump(data, fh, indent=1)
    subs = data["substeps"]
    f = lambda xs: f"{np.mean(xs):.1f}"
    kinds = ", ".join(f"{data['labels'].count(k)} {k}" for k in dict.fromkeys(data["labels"]))
    lines = ["# Equilibrium: does the settled shape depend on the time step?", "",
             f"{data['device']}, {data['date']}: {data['poses']} benchmark poses ({kinds}), "
             f"the shirt at {data['vertices']} vertices, friction {data['friction']}. Written by `clothgen bench "
             f"--stage equilibrium`. Distances are mean per-vertex distances between settled shapes (mm); the "
             f"residual is the net force on the 90th-percentile vertex over its weight (sim.equilibrium; 0 = static "
             f"equilibrium), the median over the poses.", "",
             "| settle | substeps | frames (mean) | residual p90 | residual p99 | lowest point cm | converged |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, v in data["variants"].items():
        for n in subs:
            k = str(n)
            lines.append(f"| {name} | {n} | {np.mean(v['frames'][k]):.0f} | {np.median(v['residual'][k]):.3f} | "
                         f"{np.median(v['residual_p99'][k]):.3f} | {np.mean(v['lowest_cm'][k]):.2f} | "
                         f"{v['converged'][k]}/{data['poses']} |")
    lines += ["", "Apart (mean mm over the poses; per pose in equilibrium.json):", "",
              "| settle | " + " | ".join(data["variants"]["polished"]["pairs_mm"]) + " | rest drapes |",
              "| --- | " + " | ".join("---" for _ in data["variants"]["polished"]["pairs_mm"]) + " | --- |"]
    for name, v in data["variants"].items():
        lines.append(f"| {name} | " + " | ".join(f(x) for x in v["pairs_mm"].values()) + " | "
                     + ", ".join(f"{x:.1f}" for x in v["rest_pairs_mm"].values()) + " |")
    c = data["continuation"]
    lo, hi = c["from_to"]
    lines += ["", f"Continuation: the {c.get('variant', 'polished')} {lo}- and {hi}-substep results "
              f"({f(c['gap_mm'])} mm apart) settled "
              f"again at the other substep count move {f(c['moved_lo_at_hi_mm'])} and {f(c['moved_hi_at_lo_mm'])} mm "
              f"and stay {f(c['gap_after_mm'])} mm apart: **{c['several_equilibria']} of {data['poses']} poses have "
              f"several equilibria** (balanced states more than {SEVERAL_MM:g} mm apart that each stay put at either "
              f"time step); which one a settle reaches is decided by the path, and the path by the time step.", ""]
    z = data["friction0"]
    pk = next(k for k in z if k.startswith("pair_"))
    lines += [f"Friction 0 at {z['substeps']} substeps: {f(z['vs_friction_mm'])} mm from the friction "
              f"{data['friction']} result, residual p90 {np.median(z['residual']):.3f} (p99 "
              f"{np.median(z['residual_p99']):.3f}); {pk.split('_')[1]} vs {pk.split('_')[2]} substeps without "
              f"friction: {f(z[pk])} mm apart (rest drapes {z['rest_pair_mm']:.1f} mm).", ""]
    return write_text_atomic(os.path.join(out_dir, "equilibrium.md"), "\n".join(lines))
