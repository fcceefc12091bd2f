"""Does the post-processing thread keep the settle loop's host from waking when a GPU frame ends?

The H200 stream line of 2026-12-24 (session 55) put 32 ms a frame on the GPU's clock between frames, where the host
phases between frames (verdicts, harvest, refill, launch) took 8 ms: the host learnt that a frame had ended about
24 ms after it did. While the GPU computes, the main thread waits in a read-back with the GIL released, and the
post-processing of finished poses (quality checks, rest-space deltas: numpy) runs on a helper thread. A thread that
holds the GIL delays the main thread's return from that wait.

This probe measures that delay on the CPU, without a GPU: the main thread sleeps a frame's length (the GIL released,
as in the read-back), then measures how late it woke, while a helper thread post-processes poses of the full shirt
the way the dataset does (PoseSettler.postprocess, chunks of 4). Rows: no helper, the helper on a thread, the
helper in another process.

    .venv/bin/python scripts/probes/postprocess_gil.py [--frames 40] [--frame-ms 150] [--chunk 4]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import threading
import time

import numpy as np

from sim.character import Character
from sim.garment import load_garment
from sim.pose_settler import PoseSettler, SettleJob
from sim.quality import QualityThresholds, unique_edges
from sim.scene import ClothMaterial, ContactSettings
from sim.settle import PoseResult, SettleSettings
from sim.skinning import SkinWeights, compute_skin_weights


def _post_processor(garment, character) -> tuple[PoseSettler, np.ndarray]:
    """A PoseSettler with what postprocess reads (no settler built: nothing here simulates) and sample rotations."""
    skin = compute_skin_weights(garment.vertices, garment.faces, character)
    job = SettleJob(garment.vertices, garment.faces, garment.vertices, skin.indices, skin.weights,
                    np.arange(len(character.proxies)), ClothMaterial(), ContactSettings(), SettleSettings(),
                    QualityThresholds(), "cpu", 4, character=character)
    ps = PoseSettler.__new__(PoseSettler)
    ps.job, ps.character = job, character
    ps.skin = SkinWeights(job.skin_indices, job.skin_weights)
    ps.edges, ps.delivered_edges, ps.coarse_settler = unique_edges(job.faces), None, None
    ps.settler = type("S", (), {"settings": job.settings})()
    rotations = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (1, len(character.joint_names), 1))
    return ps, rotations


def _chunk(ps: PoseSettler, rotations: np.ndarray, n: int, rng: np.random.Generator) -> list[PoseResult]:
    v = ps.job.authored
    return [PoseResult(i, v + rng.normal(0, 0.05, v.shape), True, 60, 0.01, 0.02, False, 1200, 10.0, "", 0.07,
                       0.2, 0.4) for i in range(n)]


def _work_loop(stop, chunk: int, done) -> None:
    """Post-process chunks of poses until `stop` is set; count them in `done`."""
    ps, rot = _post_processor(load_garment(), Character())
    rng = np.random.default_rng(0)
    results = _chunk(ps, rot, chunk, rng)
    rots = np.repeat(rot, chunk, axis=0)
    while not stop.is_set():
        ps.postprocess(0, np.arange(chunk), rots, results)
        with done.get_lock():
            done.value += chunk


def _lateness(frames: int, frame_s: float) -> np.ndarray:
    late = []
    for _ in range(frames):
        t = time.perf_counter()
        time.sleep(frame_s)  # the GIL released, as in the frame's read-back
        late.append(time.perf_counter() - t - frame_s)
    return 1e3 * np.array(late)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--frame-ms", type=float, default=150.0)
    ap.add_argument("--chunk", type=int, default=4)
    a = ap.parse_args()
    frame_s = 1e-3 * a.frame_ms
    ctx = mp.get_context("spawn")
    print("| helper | late wake-up, ms: mean | p90 | max | poses post-processed a second |")
    print("| --- | --- | --- | --- | --- |")
    for mode in ("none", "thread", "process"):
        done = ctx.Value("l", 0)
        if mode == "thread":
            stop = threading.Event()
            worker = threading.Thread(target=_work_loop, args=(stop, a.chunk, done))
        elif mode == "process":
            stop = ctx.Event()
            worker = ctx.Process(target=_work_loop, args=(stop, a.chunk, done))
        if mode != "none":
            worker.start()
            while done.value == 0:  # the helper has loaded its inputs and post-processes
                time.sleep(0.05)
        n0, t0 = done.value, time.perf_counter()
        late = _lateness(a.frames, frame_s)
        rate = (done.value - n0) / (time.perf_counter() - t0)
        if mode != "none":
            stop.set()
            worker.join()
        print(f"| {mode} | {late.mean():.2f} | {np.percentile(late, 90):.2f} | {late.max():.2f} | {rate:.1f} |",
              flush=True)


if __name__ == "__main__":
    main()
