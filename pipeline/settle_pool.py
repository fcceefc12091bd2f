"""Runs settle batches in this process (GPU, or one CPU core) or in a pool of worker processes (CPU: Warp's CPU
backend is single-threaded, so one process per core is how a CPU run uses the machine).

A batch is a fixed slice of pose indices; its result does not depend on which worker ran it or on what was resumed,
so CPU runs stay deterministic.
"""

from __future__ import annotations

import multiprocessing as mp
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim.character import Character
from sim.quality import QualityThresholds, edge_strain, judge, penetration, unique_edges
from sim.scene import ClothMaterial, ContactSettings
from sim.settle import BatchSettler, SettleSettings
from sim.skinning import SkinWeights, inverse_lbs, lbs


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

    def _starts(self, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Start shapes and start body poses for the configured start strategy."""
        if self.job.settings.start == "skinned":
            m = self.character.skinning_matrices(rotations)
            return lbs(self.job.start_positions, self.skin, m).astype(np.float32), rotations
        return self.job.start_positions, None

    def postprocess(self, batch_id: int, indices: np.ndarray, rotations: np.ndarray, results: list) -> BatchOutput:
        """Quality checks and rest-space deltas of settled poses."""
        positions = np.stack([r.positions for r in results])
        non_finite = np.array([r.non_finite for r in results])
        converged = np.array([r.converged for r in results])
        frames = np.array([r.frames for r in results])
        pos = np.where(np.isfinite(positions), positions, 0.0)
        strain = edge_strain(pos, self.job.rest_shape, self.edges)
        strain = np.where(non_finite[:, None], np.inf, strain)
        pen = penetration(positions, rotations, self.character, self.job.proxy_indices)
        rest_pos, cond = inverse_lbs(pos, self.skin, self.character.skinning_matrices(rotations))
        deltas = rest_pos - self.job.start_positions[None]
        deltas[non_finite] = 0.0
        ok, reasons = judge(converged, frames, non_finite, pen, strain.max(axis=1), self.job.thresholds,
                            [r.failure for r in results])
        status = {
            "ok": ok, "converged": converged, "non_finite": non_finite, "frames": frames,
            "solver_steps": np.array([r.solver_steps for r in results]),
            "residual_cm": np.array([r.residual_cm for r in results]),
            "max_step_cm": np.array([r.max_step_cm for r in results]),
            "max_penetration_cm": pen, "max_strain": strain.max(axis=1),
            "mean_strain": np.abs(np.where(np.isfinite(strain), strain, 0.0)).mean(axis=1),
            "max_compression": -strain.min(axis=1), "wall_s": np.array([r.wall_s for r in results]),
            "inverse_lbs_cond": cond.max(axis=1),
        }
        return BatchOutput(batch_id, indices, pos, deltas, status, reasons)

    def run(self, batch_id: int, indices: np.ndarray, rotations: np.ndarray,
            report: Callable[[int, int], None] | None) -> BatchOutput:
        """A fixed batch (CPU: the result does not depend on what else was run or resumed)."""
        last = [0]

        def on_frame(frame: int, done: int) -> None:
            if report is not None and done != last[0]:
                report(batch_id, done - last[0])
                last[0] = done

        starts, start_rot = self._starts(rotations)
        res = self.settler.run_stream(starts, rotations, start_rot, on_frame=on_frame)
        out = self.postprocess(batch_id, indices, rotations, res)
        # the batch occupied the process for as long as its slowest pose: share that time out
        out.status["wall_s"] = np.full(len(indices), max(r.wall_s for r in res) / len(indices))
        return out

    def stream(self, indices: np.ndarray, rotations: np.ndarray, report: Callable[[int], None],
               sink: Callable[[BatchOutput], None], chunk: int = 64) -> None:
        """Continuous batching over all of `indices`; finished poses are post-processed in chunks on a helper
        thread (numpy releases the GIL) while the GPU keeps settling, and handed to `sink` between frames."""
        from concurrent.futures import ThreadPoolExecutor

        starts, start_rot = self._starts(rotations)
        pending: list = []
        futures: list = []

        def submit() -> None:
            rs = sorted(pending, key=lambda r: r.index)
            pending.clear()
            local = np.array([r.index for r in rs])
            futures.append(pool.submit(self.postprocess, len(futures), indices[local], rotations[local], rs))

        def on_done(r) -> None:
            pending.append(r)
            report(1)
            if len(pending) >= chunk:
                submit()

        def hand_over(block: bool = False) -> None:
            while futures and (block or futures[0].done()):
                sink(futures.pop(0).result())

        with ThreadPoolExecutor(max_workers=1) as pool:
            self.settler.run_stream(starts, rotations, start_rot, on_done=on_done,
                                    on_frame=lambda _f, _d: hand_over())
            if pending:
                submit()
            hand_over(block=True)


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


def settle_poses(job: SettleJob, batches: list[tuple[int, np.ndarray, np.ndarray]], workers: int,
                 continuous: bool, on_poses_done: Callable[[int], None], sink: Callable[[BatchOutput], None]) -> None:
    """Settle the poses of `batches` and hand each finished group to `sink` (in the calling thread).

    continuous: one stream through `job.num_worlds` worlds, refilled as poses finish (GPU); otherwise fixed batches,
    in this process or in `workers` processes (CPU).
    """
    if continuous:
        idx = np.concatenate([b[1] for b in batches])
        rots = np.concatenate([b[2] for b in batches])
        _Worker(job).stream(idx, rots, on_poses_done, sink)
        return
    if workers <= 1 or len(batches) <= 1:
        worker = _Worker(job)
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
