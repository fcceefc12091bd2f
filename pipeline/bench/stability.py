"""`clothgen bench --stage stability`: converged / retried / failed over stretch stiffness x time step (x iterations),
on benchmark poses, with the fallback ladder on. Writes docs/benchmarks/stability.md and stability.png."""

from __future__ import annotations

import dataclasses
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from poses.atomic import write_json_atomic, write_text_atomic

from pipeline.config import Config

STIFFNESS = (1e3, 1e4, 1e5, 1e6, 1e7)
SUBSTEPS = (2, 5, 10, 20, 40)
ITERATIONS = (1, 3)


def _cell(args) -> dict:
    """One cell of the map, in a worker process."""
    cfg, garment, rest, skin, proxies, poses, stretch, substeps, iterations, device = args
    from sim import quiet_warp
    from sim.pose_settler import PoseSettler, SettleJob
    from sim.quality import failure_kind

    quiet_warp()
    mat = dataclasses.replace(cfg.material, stretch_stiffness=stretch, area_stiffness=stretch)
    settings = dataclasses.replace(cfg.settle, substeps=substeps, iterations=iterations)
    job = SettleJob(garment.vertices, garment.faces, rest, skin.indices, skin.weights,
                    proxies, mat, cfg.contact, settings,
                    cfg.quality, device, len(poses), cfg.stability)
    t0 = time.perf_counter()
    out = PoseSettler(job).run(0, np.arange(len(poses)), poses, None)
    ok = out.status["ok"].astype(bool)
    retried = out.status["attempts"] > 1
    return {"stretch": stretch, "substeps": substeps, "iterations": iterations,
            "ok_first": int((ok & ~retried).sum()), "recovered": int((ok & retried).sum()),
            "failed": int((~ok).sum()), "reasons": sorted({failure_kind(r) for r in out.reasons if r}),
            "finite": bool(np.isfinite(out.vertices).all()), "max_strain": float(out.status["max_strain"].max()),
            "wall_s": time.perf_counter() - t0}


def run_stability_map(cfg: Config, device: str, quick: bool, workers: int = 2, log=print,
                      edge_cm: float | None = None, substeps: tuple[int, ...] | None = None,
                      iterations: tuple[int, ...] | None = None) -> dict:
    """edge_cm: the remesh edge of the garment (default: the full shirt on CUDA, 5 cm on CPU); substeps and
    iterations: the grid's columns and layers (defaults SUBSTEPS, ITERATIONS)."""
    from sim.character import Character
    from sim.skinning import compute_skin_weights

    from pipeline.bench.common import benchmark_poses
    from pipeline.dataset.inputs import load_authored_garment
    from pipeline.dataset.run import rest_drape

    ch = Character()
    if edge_cm is None:
        edge_cm = 0.0 if device.startswith("cuda") and not quick else 5.0
    g = load_authored_garment(cfg, edge_cm)
    poses, labels = benchmark_poses(cfg, ch, *((1, 1, 1) if quick else (3, 3, 2)))
    cfg = dataclasses.replace(cfg, settle=dataclasses.replace(cfg.settle, max_frames=120 if quick else 240),
                              stability=dataclasses.replace(cfg.stability, retries=1))
    rest, _ = rest_drape(cfg, g, ch, device)
    skin = compute_skin_weights(rest, g.faces, ch)
    stiff = (1e3, 1e5, 1e7) if quick else STIFFNESS
    subs = tuple(substeps) if substeps else ((2, 20) if quick else SUBSTEPS)
    its = tuple(iterations) if iterations else ((3,) if quick else ITERATIONS)
    proxies = np.arange(len(ch.proxies))  # every capsule: the map is about the solver, not the scene planner
    cells = [(cfg, g, rest, skin, proxies, poses, k, n, i, device) for i in its for k in stiff for n in subs]
    t0 = time.perf_counter()
    results = []

    def report(r: dict) -> None:  # a line per cell as it lands, with the ETA: the full map takes a while on CPU
        results.append(r)
        el = time.perf_counter() - t0
        eta = el / len(results) * (len(cells) - len(results))
        log(f"[{len(results)}/{len(cells)}, ETA {eta / 60:.0f} min] stretch {r['stretch']:.0e} substeps "
            f"{r['substeps']:2d} it {r['iterations']}: ok {r['ok_first']} recovered {r['recovered']} failed "
            f"{r['failed']} {r['reasons']} ({r['wall_s']:.0f} s)", flush=True)

    if device.startswith("cuda") or workers <= 1:
        for c in cells:
            report(_cell(c))
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            for r in pool.map(_cell, cells):
                report(r)
    from pipeline.bench.common import device_name

    return {"device": device_name(device), "date": time.strftime("%Y-%m-%d"), "vertices": int(len(g.vertices)),
            "edge_cm": edge_cm, "poses": len(poses), "labels": labels, "fps": cfg.settle.fps, "max_frames": cfg.settle.max_frames,
            "default": {"stretch": 1e5, "substeps": 20, "iterations": 3}, "cells": results, "quick": quick,
            "wall_s": time.perf_counter() - t0}


def map_name(data: dict) -> str:
    e = data.get("edge_cm", 5.0)
    return "full" if not e else f"{e:g}cm"


def write_stability_report(data: dict, out_dir: str) -> str:
    """Save this map as stability_<mesh>.json and rewrite stability.md from every map in the folder."""
    import glob

    os.makedirs(out_dir, exist_ok=True)
    write_json_atomic(os.path.join(out_dir, f"stability_{map_name(data)}.json"), data)
    maps = []
    for p in sorted(glob.glob(os.path.join(out_dir, "stability_*.json"))):
        with open(p) as fh:
            maps.append(json.load(fh))
    maps.sort(key=lambda d: -d["vertices"])
    lines = ["# Stability map", "",
             "Converged / retried / failed over stretch stiffness x time step x VBD iterations, on benchmark poses "
             "(random, walk keyframes, poses at the joint limits), with the fallback ladder on (one retry). Each "
             "cell: poses ok at the first try / recovered by the retry / failed (and why). The default is marked "
             "**bold**. Written by `clothgen bench --stage stability`.", ""]
    for d in maps:
        lines += _map_section(d, out_dir)
    path = os.path.join(out_dir, "stability.md")
    write_text_atomic(path, "\n".join(lines))
    return path


def _map_section(data: dict, out_dir: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = data["cells"]
    its = sorted({c["iterations"] for c in cells})
    stiff = sorted({c["stretch"] for c in cells})
    subs = sorted({c["substeps"] for c in cells})
    n = data["poses"]
    name = map_name(data)
    mesh = "full resolution" if name == "full" else f"{data['edge_cm']:g} cm edges"
    lines = [f"## {data['vertices']}-vertex shirt ({mesh})", "",
             f"{data['device']}, {data['date']}: {n} benchmark poses ({', '.join(dict.fromkeys(data['labels']))}), "
             f"{data['fps']:g} frames per second, at most {data['max_frames']} frames a pose; "
             f"{data['wall_s'] / 60:.0f} min.", ""]
    fig, axes = plt.subplots(1, len(its), figsize=(5.5 * len(its), 4.2), squeeze=False)
    for ax, it in zip(axes[0], its):
        lines += [f"### {it} VBD iteration{'s' if it > 1 else ''} per step", "",
                  "| stretch stiffness (dyn/cm) | " + " | ".join(f"dt 1/{int(data['fps'] * s)} s ({s} substeps)"
                                                             for s in subs) + " |",
                  "| --- |" + " --- |" * len(subs)]
        img = np.zeros((len(stiff), len(subs), 3))
        for a, k in enumerate(stiff):
            row = []
            for b, s in enumerate(subs):
                c = next(c for c in cells if c["stretch"] == k and c["substeps"] == s and c["iterations"] == it)
                txt = f"{c['ok_first']}/{c['recovered']}/{c['failed']}"
                if c["failed"]:
                    txt += " (" + ", ".join(c["reasons"]) + ")"
                d = data["default"]
                if (k, s, it) == (d["stretch"], d["substeps"], d["iterations"]):
                    txt = f"**{txt}**"
                row.append(txt)
                img[a, b] = [c["failed"] / n, c["ok_first"] / n, c["recovered"] / n]  # red, green, blue
            lines.append(f"| {k:.0e} | " + " | ".join(row) + " |")
        lines.append("")
        rgb = np.stack([img[..., 0] + img[..., 2] * 0.9, img[..., 1] * 0.8 + img[..., 2] * 0.7,
                        img[..., 2] * 0.2], axis=-1).clip(0, 1)
        ax.imshow(rgb, origin="lower", aspect="auto")
        ax.set_xticks(range(len(subs)), [f"1/{int(data['fps'] * s)}" for s in subs])
        ax.set_yticks(range(len(stiff)), [f"{k:.0e}" for k in stiff])
        ax.set_xlabel("time step (s)")
        ax.set_ylabel("stretch stiffness (dyn/cm)")
        ax.set_title(f"{it} iteration(s): green ok, yellow recovered, red failed", fontsize=8)
        d = data["default"]
        if it == d["iterations"] and d["stretch"] in stiff and d["substeps"] in subs:
            ax.scatter([subs.index(d["substeps"])], [stiff.index(d["stretch"])], marker="*", s=200, c="white",
                       edgecolors="black")
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, f"stability_{name}.png"), dpi=100)
    plt.close(fig)
    return lines + [f"![stability map, {name}](stability_{name}.png)", ""]
