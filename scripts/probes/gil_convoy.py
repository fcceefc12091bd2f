"""Does the post-processing thread slow the settle's frame loop through the GIL? (issue 39: about 30 ms a frame of
the H200 production run, 14 %, lay outside the GPU's frame)

    python3 scripts/probes/gil_convoy.py [FRAMES]

A GPU stream runs its frames on the main thread and hands finished poses to one helper thread for their checks
(sim.pose_settler.assess, about 11 ms a pose on the full shirt, most of it short numpy calls that hold the GIL).
Between frames the main thread makes a dozen short calls that release the GIL (read-backs, launches, copies: Warp
goes through ctypes) and takes it back after each. With the helper busy, each take-back can wait up to Python's
switch interval (5 ms by default). This emulates one frame's host side: a wait that releases the GIL (the GPU's
frame), then 12 read-backs (a GIL-releasing call each, with the small numpy work between them), beside the helper
running `assess` on chunks of 4 poses (the production run's 4.2 finished poses a frame) either without a break or
at the run's duty. It prints the host side's ms a frame for each switch interval."""

from __future__ import annotations

import os
import sys
import threading
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
from poses.sampler import sample_poses  # noqa: E402
from sim.character import Character  # noqa: E402
from sim.garment import load_garment  # noqa: E402
from sim.pose_settler import assess  # noqa: E402
from sim.quality import unique_edges  # noqa: E402
from sim.settings import QualityThresholds  # noqa: E402
from sim.settle import PoseResult  # noqa: E402
from sim.skinning import compute_skin_weights, lbs  # noqa: E402

GPU_FRAME_S = 0.19  # the H200's frame at 256 worlds (levers_2026-12-24.md)
READ_BACKS = 12


def host_side_ms(frames: int) -> float:
    """The frame loop's host side, ms a frame: everything but the GPU's wait."""
    rng = np.random.default_rng(0)
    flags = rng.integers(0, 100, 256)
    total = 0.0
    for _ in range(frames):
        time.sleep(GPU_FRAME_S)  # the first read-back waits for the frame, the GIL released
        t = time.perf_counter()
        for _ in range(READ_BACKS):
            time.sleep(2e-5)  # a read-back or launch: a foreign call that releases the GIL
            busy = np.where(flags > 3, flags + 1, 0)  # the state machine's small array work
            flags = busy % 97
        total += time.perf_counter() - t
    return 1e3 * total / frames


def main(frames: int) -> None:
    ch, g = Character(), load_garment()
    skin = compute_skin_weights(g.vertices, g.faces, ch)
    rot = sample_poses(4, 0, ch.joint_names, ch.bind_rotations)[0].rotations
    pos = lbs(g.vertices, skin, ch.skinning_matrices(rot))
    results = [PoseResult(i, pos[i], True, 70, 0.01, 0.02, False, 1400, 1.0, "", 0.05, 0.1, 0.2) for i in range(4)]
    edges, proxies = unique_edges(g.faces), np.arange(len(ch.proxies))

    def chunk() -> None:
        assess(results, rot, ch, g.vertices, edges, skin, g.vertices, proxies, QualityThresholds())

    t = time.perf_counter()
    chunk()
    chunk_s = time.perf_counter() - t
    duty = 4 * 11e-3 / (GPU_FRAME_S + 0.03)  # the helper's share of a frame at the production run's rate
    print(f"full shirt, assess of 4 poses: {1e3 * chunk_s:.1f} ms; frames of {1e3 * GPU_FRAME_S:.0f} ms + "
          f"{READ_BACKS} read-backs; {frames} frames a row")
    print("| helper thread | switch interval (ms) | host side (ms / frame) |\n| --- | --- | --- |")
    base = sys.getswitchinterval()
    for helper in ("none", f"at the run's duty ({100 * duty:.0f} %)", "always busy"):
        for interval in (base, 5e-4):
            if helper == "none" and interval != base:
                continue
            sys.setswitchinterval(interval)
            stop = threading.Event()

            def work(always: bool) -> None:
                while not stop.is_set():
                    t0 = time.perf_counter()
                    chunk()
                    if not always:
                        time.sleep((time.perf_counter() - t0) * (1 / duty - 1))

            th = None
            if helper != "none":
                th = threading.Thread(target=work, args=(helper == "always busy",), daemon=True)
                th.start()
            ms = host_side_ms(frames)
            stop.set()
            if th is not None:
                th.join()
            print(f"| {helper} | {1e3 * interval:.1f} | {ms:.2f} |")
    sys.setswitchinterval(base)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 40)
