"""Runs settle batches in this process (GPU, or one CPU core) or in a pool of worker processes (CPU: Warp's CPU
backend is single-threaded, so one process per core is how a CPU run uses the machine).

A batch is a fixed slice of pose indices; its result does not depend on which worker ran it or on what was resumed,
so CPU runs stay deterministic.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait

import numpy as np

from sim.pose_settler import PoseSettler, SettledPoses, SettleJob


_worker: PoseSettler | None = None
_queue = None


def _init(job: SettleJob, queue) -> None:
    global _worker, _queue
    from sim import quiet_warp

    quiet_warp()
    _queue = queue
    _worker = PoseSettler(job)


def _run_remote(batch_id: int, indices: np.ndarray, rotations: np.ndarray) -> SettledPoses:
    return _worker.run(batch_id, indices, rotations, lambda b, n: _queue.put((b, n)))


def settle_poses(job: SettleJob, batches: list[tuple[int, np.ndarray, np.ndarray]], workers: int,
                 continuous: bool, on_poses_done: Callable[[int], None], sink: Callable[[SettledPoses], None]) -> None:
    """Settle the poses of `batches` and hand each finished group to `sink` (in the calling thread).

    continuous: one stream through `job.num_worlds` worlds, refilled as poses finish (GPU); otherwise fixed batches,
    in this process or in `workers` processes (CPU).
    """
    if continuous:
        idx = np.concatenate([b[1] for b in batches])
        rots = np.concatenate([b[2] for b in batches])
        PoseSettler(job).stream(idx, rots, on_poses_done, sink)
        return
    if workers <= 1 or len(batches) <= 1:
        worker = PoseSettler(job)
        for b, idx, rots in batches:
            sink(worker.run(b, idx, rots, lambda _b, n: on_poses_done(n)))
        return
    ctx = mp.get_context("spawn")
    queue = ctx.Manager().Queue()
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init, initargs=(job, queue)) as pool:
        pending: set[Future] = {pool.submit(_run_remote, b, idx, rots) for b, idx, rots in batches}
        try:
            while pending:
                done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                _drain(queue, on_poses_done)
                for fut in done:
                    sink(fut.result())
            _drain(queue, on_poses_done)
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise


def _drain(queue, on_poses_done: Callable[[int], None]) -> None:
    while True:
        try:
            _, n = queue.get_nowait()
        except Exception:
            return
        on_poses_done(n)
