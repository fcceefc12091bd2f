"""Runs settle batches in this process (GPU, or one CPU core) or in a pool of worker processes (CPU: Warp's CPU
backend is single-threaded, so one process per core is how a CPU run uses the machine).

A batch is a fixed slice of pose indices; its result does not depend on which worker ran it or on what was resumed,
so CPU runs stay deterministic.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait

import numpy as np

from sim.pose_settler import PoseSettler, SettledPoses, SettleJob
from sim.stream_stats import StreamStats


_worker: PoseSettler | None = None
_queue = None


def die_with_parent(parent: int) -> None:
    """End this process when `parent` (the pid of the process that started it) dies, even by kill -9 (no clean-up
    runs then): Linux's parent-death signal, and a watchdog thread for the rest (the parent id changes when the
    parent goes). A worker whose parent died while it was still importing ends at once."""
    import ctypes
    import os
    import signal
    import threading
    import time

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="die-with-parent").start()


def _init(parent: int, job: SettleJob, queue) -> None:
    global _worker, _queue
    from sim import quiet_warp

    die_with_parent(parent)
    quiet_warp()
    _queue = queue
    _worker = PoseSettler(job)


def _run_remote(batch_id: int, indices: np.ndarray, rotations: np.ndarray) -> SettledPoses:
    # progress and every pose whose verdict is final go back at once through the queue (the parent writes them);
    # the batch's final output comes back as the result
    return _worker.run(batch_id, indices, rotations, lambda b, n: _queue.put(("progress", n)),
                       early=lambda out: _queue.put(("poses", out)))


def settle_poses(job: SettleJob, batches: list[tuple[int, np.ndarray, np.ndarray]], workers: int,
                 continuous: bool, on_poses_done: Callable[[int], None],
                 sink: Callable[[SettledPoses], None]) -> StreamStats:
    """Settle the poses of `batches` and hand each finished group to `sink` (in the calling thread). Returns the
    main settle's frame counters, summed over its streams (the batches; several processes' frames add up).

    continuous: one stream through `job.num_worlds` worlds, refilled as poses finish (GPU); otherwise fixed batches,
    in this process or in `workers` processes (CPU).
    """
    if continuous:
        idx = np.concatenate([b[1] for b in batches])
        rots = np.concatenate([b[2] for b in batches])
        return PoseSettler(job).stream(idx, rots, on_poses_done, sink)
    stats = StreamStats()
    if workers <= 1 or len(batches) <= 1:
        worker = PoseSettler(job)
        for b, idx, rots in batches:
            out = worker.run(b, idx, rots, lambda _b, n: on_poses_done(n), early=sink)
            stats += out.stream
            sink(out)
        return stats
    from multiprocessing.managers import SyncManager

    ctx = mp.get_context("spawn")
    manager = SyncManager(ctx=ctx)
    manager.start(die_with_parent, (os.getpid(),))
    queue = manager.Queue()
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init,
                               initargs=(os.getpid(), job, queue))
    try:
        pending: set[Future] = {pool.submit(_run_remote, b, idx, rots) for b, idx, rots in batches}
        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            _drain(queue, on_poses_done, sink)  # a batch's early poses are queued before its result returns
            for fut in done:
                out = fut.result()
                stats += out.stream
                sink(out)
        _drain(queue, on_poses_done, sink)
        pool.shutdown(wait=True)
        return stats
    except BaseException:
        # Ctrl-C or a failed write: stop now, not after the batches in flight (what was written is kept)
        for proc in list(getattr(pool, "_processes", {}).values()):
            proc.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        manager.shutdown()


def _drain(queue, on_poses_done: Callable[[int], None], sink: Callable[[SettledPoses], None]) -> None:
    while True:
        try:
            kind, item = queue.get_nowait()
        except Exception:
            return
        if kind == "poses":
            sink(item)
        else:
            on_poses_done(item)
