"""Runs settle batches in this process (GPU, or one CPU core) or in a pool of worker processes (CPU: Warp's CPU
backend is single-threaded, so one process per core is how a CPU run uses the machine).

A batch is a fixed slice of pose indices; its result does not depend on which worker ran it or on what was resumed,
so CPU runs stay deterministic.
"""

from __future__ import annotations

import multiprocessing as mp
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from sim.character import Character
from sim.quality import QualityThresholds, edge_strain, judge, penetration, unique_edges
from sim.scene import ClothMaterial, ContactSettings
from sim.settle import BatchSettler, SettleSettings
from sim.skinning import SkinWeights, inverse_lbs


@dataclass
class SettleJob:
    """Everything a worker needs; picklable."""

    rest_shape: np.ndarray  # (V, 3) the cloth's rest shape (authored garment)
    faces: np.ndarray
    start_positions: np.ndarray  # (V, 3) rest drape
    skin_indices: np.ndarray
    skin_weights: np.ndarray
    proxy_indices: np.ndarray
    material: ClothMaterial
    contact: ContactSettings
    settings: SettleSettings
    thresholds: QualityThresholds
    device: str
    num_worlds: int


@dataclass
class BatchOutput:
    batch_id: int
    indices: np.ndarray
    vertices: np.ndarray  # (n, V, 3)
    deltas: np.ndarray  # (n, V, 3)
    status: dict[str, np.ndarray]
    reasons: list[str]


class _Worker:
    def __init__(self, job: SettleJob):
        self.job = job
        self.character = Character()
        self.settler = BatchSettler(job.rest_shape, job.faces, self.character, job.num_worlds, job.material,
                                    job.contact, job.settings, job.device, job.proxy_indices)
        self.edges = unique_edges(job.faces)
        self.skin = SkinWeights(job.skin_indices, job.skin_weights)

    def run(self, batch_id: int, indices: np.ndarray, rotations: np.ndarray,
            report: Callable[[int, int], None] | None) -> BatchOutput:
        last = [0]

        def on_frame(frame: int, done: np.ndarray) -> None:
            n = int(done.sum())
            if report is not None and n != last[0]:
                report(batch_id, n - last[0])
                last[0] = n

        r = self.settler.run(self.job.start_positions, rotations, on_frame=on_frame)
        if report is not None and len(indices) != last[0]:
            report(batch_id, len(indices) - last[0])
        pos = np.where(np.isfinite(r.positions), r.positions, 0.0)
        strain = edge_strain(pos, self.job.rest_shape, self.edges)
        strain = np.where(r.non_finite[:, None], np.inf, strain)
        pen = penetration(r.positions, rotations, self.character, self.job.proxy_indices)
        skin_m = self.character.skinning_matrices(rotations)
        rest_pos, cond = inverse_lbs(pos, self.skin, skin_m)
        deltas = rest_pos - self.job.start_positions[None]
        deltas[r.non_finite] = 0.0
        ok, reasons = judge(r.converged, r.frames, r.non_finite, pen, strain.max(axis=1), self.job.thresholds)
        status = {
            "ok": ok, "converged": r.converged, "non_finite": r.non_finite, "frames": r.frames,
            "solver_steps": r.solver_steps, "residual_cm": r.residual_cm, "max_step_cm": r.max_step_cm,
            "max_penetration_cm": pen, "max_strain": strain.max(axis=1),
            "mean_strain": np.abs(np.where(np.isfinite(strain), strain, 0.0)).mean(axis=1),
            "max_compression": -strain.min(axis=1), "wall_s": np.full(len(indices), r.wall_s / len(indices)),
            "inverse_lbs_cond": cond.max(axis=1),
        }
        return BatchOutput(batch_id, indices, pos, deltas, status, reasons)


_worker: _Worker | None = None
_queue = None


def _init(job: SettleJob, queue) -> None:
    global _worker, _queue
    import warp as wp

    wp.config.quiet = True
    _queue = queue
    _worker = _Worker(job)


def _run_remote(batch_id: int, indices: np.ndarray, rotations: np.ndarray) -> BatchOutput:
    return _worker.run(batch_id, indices, rotations, lambda b, n: _queue.put((b, n)))


def run_batches(job: SettleJob, batches: list[tuple[int, np.ndarray, np.ndarray]], workers: int,
                on_poses_done: Callable[[int], None]) -> Iterator[BatchOutput]:
    """Yield finished batches as they complete (any order); `on_poses_done(n)` reports poses as they settle."""
    if workers <= 1 or len(batches) <= 1:
        worker = _Worker(job)
        for b, idx, rots in batches:
            yield worker.run(b, idx, rots, lambda _b, n: on_poses_done(n))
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
                    yield fut.result()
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
