"""Settling poses as a job: the start shapes, the batched settle (sim.settle), the quality verdicts (sim.quality),
rest-space deltas by inverse skinning, and the fallback ladder that re-settles failed poses with safer settings.
`pipeline.dataset.settle_pool` only dispatches jobs to processes or a GPU stream."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .character import Character
from .embedding import SurfaceEmbedding
from .quality import body_tilt_deg, edge_strain, judge, penetration, unique_edges
from .settings import (LADDER_STEPS, ClothMaterial, ContactSettings, QualityThresholds, RetryPolicy,  # noqa: F401
                       SettleSettings, failure_kind, ladder_settings)
from .settle import BatchSettler, PoseResult
from .sim_mesh import DeliveredMesh, project_out_of_capsules
from .stream_stats import InterruptedStream, StreamStats
from .skinning import SkinWeights, inverse_lbs, lbs
from .warm_start import StartPredictor


@dataclass
class CoarseStage:
    """Coarse-to-fine settling (settle.coarse_edge_cm): every pose first settles on a coarse remesh of the garment
    (the whole path: transition, hold, polish), the fine garment starts from that shape through the embedding, with
    the body already on the pose, and only finishes at full resolution (CPU, full shirt, 2 poses: 1.4x fewer
    vertex-frames, and another equilibrium 8.6 mm from the direct settle: docs/benchmarks/settle_cost_cpu.md)."""

    authored: np.ndarray  # (Vc, 3) cm, the coarse remesh as loaded
    faces: np.ndarray  # (Fc, 3)
    drape: np.ndarray  # (Vc, 3) its own rest drape: where its poses start
    embedding: SurfaceEmbedding  # the fine garment in the coarse one (rest space)
    num_worlds: int  # worlds of the coarse model (a GPU needs more of the smaller worlds to fill)
    block: int = 0  # continuous batching: poses per coarse-then-fine block (0: 8 x the fine worlds)


@dataclass
class SettleJob:
    """Everything a pose settler needs: the garment, the body scene, settings and verdict thresholds; picklable."""

    authored: np.ndarray  # (V, 3) cm, the garment as loaded: the cloth's rest shape (unstretched edge lengths)
    faces: np.ndarray  # (F, 3)
    drape: np.ndarray  # (V, 3) cm, the rest drape: where every pose starts, what every delta refers to
    skin_indices: np.ndarray
    skin_weights: np.ndarray
    proxy_indices: np.ndarray
    material: ClothMaterial
    contact: ContactSettings
    settings: SettleSettings
    thresholds: QualityThresholds
    device: str
    num_worlds: int
    retry: RetryPolicy = field(default_factory=lambda: RetryPolicy(retries=0))
    character: Character = field(default_factory=Character)  # the built-in mannequin or an imported one
    coarse: CoarseStage | None = None  # coarse-to-fine settling; None: every pose settles at full resolution
    # garment.sim_edge_cm: the garment above (`authored`, `faces`, `drape`, skin) is the simulation mesh and the
    # outputs, verdicts and deltas are on this authored mesh it carries; None: the simulated mesh is the output
    delivered: DeliveredMesh | None = None
    # settle.start = "predicted": the pose-to-shape regression fitted on the run's seed poses (sim.warm_start);
    # it predicts the delivered mesh's deltas when there is one
    start_predictor: StartPredictor | None = None


@dataclass
class SettledPoses:
    batch_id: int
    indices: np.ndarray
    vertices: np.ndarray  # (n, V, 3)
    deltas: np.ndarray  # (n, V, 3)
    status: dict[str, np.ndarray]
    reasons: list[str]
    ladder: list[str] | None = None  # settings each pose finally settled with
    retry_s: float = 0.0  # wall time the fallback ladder took for these poses
    stream: StreamStats | None = None  # the main settle's frames and occupancy (a fixed batch's final output)

    def take(self, rows: np.ndarray, other: "SettledPoses", other_rows: np.ndarray, step: str) -> None:
        """Replace `rows` with `other_rows` of another output (a retry)."""
        self.vertices[rows] = other.vertices[other_rows]
        self.deltas[rows] = other.deltas[other_rows]
        for k in self.status:
            self.status[k][rows] = other.status[k][other_rows]
        for r, o in zip(rows, other_rows):
            self.reasons[r] = other.reasons[o]
            self.ladder[r] = step

    @staticmethod
    def concat(batch_id: int, parts: list["SettledPoses"]) -> "SettledPoses":
        """One output of several, in the order given."""
        return SettledPoses(batch_id, np.concatenate([p.indices for p in parts]),
                            np.concatenate([p.vertices for p in parts]), np.concatenate([p.deltas for p in parts]),
                            {k: np.concatenate([p.status[k] for p in parts]) for k in parts[0].status},
                            [r for p in parts for r in p.reasons], [x for p in parts for x in (p.ladder or [])],
                            sum(p.retry_s for p in parts))

    def select(self, rows: np.ndarray) -> "SettledPoses":
        """The poses at `rows` (positions in this output) as an output of their own."""
        rows = np.asarray(rows, dtype=np.int64)
        return SettledPoses(self.batch_id, self.indices[rows], self.vertices[rows], self.deltas[rows],
                            {k: v[rows] for k, v in self.status.items()}, [self.reasons[r] for r in rows],
                            None if self.ladder is None else [self.ladder[r] for r in rows], 0.0)


def assess(results: list[PoseResult], rotations: np.ndarray, character: Character, authored: np.ndarray,
           edges: np.ndarray, skin: SkinWeights, drape: np.ndarray, proxy_indices: np.ndarray,
           thresholds: QualityThresholds, polished: bool = True, sim_penetration: np.ndarray | None = None
           ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray], list[str]]:
    """The verdict on settled poses: (positions (n, V, 3) with non-finite ones zeroed, rest-space deltas from the
    rest drape `drape` (n, V, 3; zero for a failed pose), the status columns of the cache, and a reason per pose
    ('' when ok)).
    `rotations` are the poses of `results`, row for row; `authored` is the garment as loaded (its edge lengths are
    the unstretched ones). `polished`: the settle ended on the equilibrium polish, so its force residual is held to
    the threshold. `sim_penetration` (n,) cm: the simulation mesh's own, when `results` were carried onto a
    delivered mesh and projected out of the body (a simulation that went through the body fails, projection or
    not)."""
    positions = np.stack([r.positions for r in results])
    non_finite = np.array([r.non_finite for r in results])
    converged = np.array([r.converged for r in results])
    frames = np.array([r.frames for r in results])
    pos = np.where(np.isfinite(positions), positions, 0.0)
    strain = edge_strain(pos, authored, edges)
    strain = np.where(non_finite[:, None], np.inf, strain)
    pen = penetration(positions, rotations, character, proxy_indices)
    if sim_penetration is not None:
        pen = np.maximum(pen, sim_penetration)
    rest_pos, cond = inverse_lbs(pos, skin, character.skinning_matrices(rotations))
    deltas = rest_pos - drape[None]
    deltas[non_finite] = 0.0
    slide = np.median(np.linalg.norm(deltas, axis=2), axis=1)
    force = np.array([r.force_residual for r in results])
    ok, reasons = judge(converged, frames, non_finite, pen, strain.max(axis=1), thresholds,
                        [r.failure for r in results], slide, force if polished else None, body_tilt_deg(rotations))
    deltas[~ok] = 0.0  # a failed pose keeps its settled vertices (to look at) but holds no training data
    status = {
        "ok": ok, "converged": converged, "non_finite": non_finite, "frames": frames,
        "solver_steps": np.array([r.solver_steps for r in results]),
        "residual_cm": np.array([r.residual_cm for r in results]),
        "force_residual": force,
        "force_residual_p99": np.array([r.force_residual_p99 for r in results]),
        "force_residual_max": np.array([r.force_residual_max for r in results]),
        "max_step_cm": np.array([r.max_step_cm for r in results]),
        "max_penetration_cm": pen, "max_strain": strain.max(axis=1),
        "mean_strain": np.abs(np.where(np.isfinite(strain), strain, 0.0)).mean(axis=1),
        "max_compression": -strain.min(axis=1), "wall_s": np.array([r.wall_s for r in results]),
        "inverse_lbs_cond": cond, "attempts": np.ones(len(results), dtype=np.int32),
        "slide_cm": slide, "coarse_frames": np.array([r.coarse_frames for r in results], dtype=np.int32),
    }
    return pos, deltas, status, reasons


class PoseSettler:
    """Settles poses for one job: start shapes, the batched settle, quality verdicts, rest-space deltas and the
    fallback ladder for what failed. Used by every caller that settles poses (dataset, bench, stability map)."""

    def __init__(self, job: SettleJob):
        self.job = job
        self.character = job.character
        settings = job.settings
        self.coarse_settler: BatchSettler | None = None
        self.coarse_frames = 0  # frames the coarse stage simulated, all poses together (probes and tests read it)
        if job.coarse is not None:
            # the fine stage starts on the pose from the coarse result: no transition of its own
            settings = settings.fine_stage()
            self.coarse_settler = BatchSettler(job.coarse.authored, job.coarse.faces, self.character,
                                               job.coarse.num_worlds, job.material, job.contact, job.settings,
                                               job.device, job.proxy_indices)
        self.skin = SkinWeights(job.skin_indices, job.skin_weights)
        self.settler = BatchSettler(job.authored, job.faces, self.character, job.num_worlds, job.material,
                                    job.contact, settings, job.device, job.proxy_indices, self.skin)
        self.edges = unique_edges(job.faces)
        self.delivered_edges = None if job.delivered is None else unique_edges(job.delivered.faces)
        self._retry_settlers: dict[tuple[bool, int], BatchSettler] = {}
        self._sim_from_delivered: SurfaceEmbedding | None = None  # the predicted start's way back to the sim mesh

    def _starts(self, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """Start shapes, start body poses and coarse-stage frames per pose (zero without one) for the configured
        start strategy (coarse-to-fine: the coarse stage's results, embedded, on the pose)."""
        if self.coarse_settler is not None:
            starts, frames = self._coarse_starts(rotations)
            return starts, rotations, frames
        return (*self._direct_starts(rotations, self.job.settings.start), np.zeros(len(rotations), dtype=np.int64))

    def _direct_starts(self, rotations: np.ndarray, start: str) -> tuple[np.ndarray, np.ndarray | None]:
        """Start shapes and start body poses of a settle at full resolution all the way (as without a coarse
        stage) for the start strategy `start`: what every retry starts from, with its own settings' start."""
        if start == "predicted":
            return self._predicted_starts(rotations), rotations
        if start == "skinned":
            # the skinned drape cuts into the body wherever LBS folds it (armpits, elbows): pushed out of the
            # simulated capsules to the cloth's contact thickness first, or the contact springs fire it out (H200
            # bench, unprojected: 22 of 32 poses failed, penetration p95 5.3 cm; CPU, projected onto the surface
            # only: 3 of 4 exploded)
            skinned = lbs(self.job.drape, self.skin, self.character.skinning_matrices(rotations))
            return self._out_of_body(skinned, rotations), rotations
        return self.job.drape, None

    def _out_of_body(self, posed: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        """(n, V, 3) float32 start shapes pushed out of the simulated capsules to the cloth's contact thickness."""
        return project_out_of_capsules(posed, rotations, self.character, self.job.proxy_indices,
                                       self.job.material.particle_radius)[0].astype(np.float32)

    def _predicted_starts(self, rotations: np.ndarray) -> np.ndarray:
        """(n, V, 3) the rest drape plus the predicted rest-space deltas, skinned into each pose and pushed out of
        the simulated capsules to the cloth's contact thickness (as the skinned start is); with a delivered mesh
        the prediction is the delivered mesh's and the simulation mesh starts embedded in it."""
        j = self.job
        if j.start_predictor is None:
            raise ValueError("settle.start = 'predicted' needs a start predictor fitted on the run's seed poses")
        m = self.character.skinning_matrices(rotations)
        d = j.delivered
        skin, drape = (self.skin, j.drape) if d is None else (d.skin, d.drape)
        posed = lbs(drape[None] + j.start_predictor.predict(rotations), skin, m)
        if d is not None:
            if self._sim_from_delivered is None:
                self._sim_from_delivered = SurfaceEmbedding.fit(j.drape, d.drape, d.faces)
            posed = self._sim_from_delivered.apply(posed)
        return self._out_of_body(posed, rotations)

    def _coarse_starts(self, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, V, 3) fine start shapes and (n,) coarse frames: each pose settled on the coarse remesh, the fine
        garment embedded in it. A coarse result that is not finite gives way to the skinned rest drape (the fine
        stage then judges)."""
        c = self.job.coarse
        res = self.coarse_settler.run_stream(c.drape, rotations)
        self.coarse_frames += int(sum(r.frames for r in res))
        starts = c.embedding.apply(np.stack([r.positions for r in res])).astype(np.float32)
        bad = ~np.isfinite(starts).all(axis=(1, 2))
        if bad.any():
            starts[bad] = lbs(self.job.drape, self.skin, self.character.skinning_matrices(rotations[bad]))
        return starts, np.array([r.frames for r in res], dtype=np.int64)

    def postprocess(self, batch_id: int, indices: np.ndarray, rotations: np.ndarray, results: list,
                    iterations: int = 0) -> SettledPoses:
        """Quality checks, rest-space deltas and the solver work of settled poses (`iterations`: the VBD iterations
        they were settled with; 0: the main settler's). With a delivered mesh the simulation mesh's positions are
        carried onto it (and out of the body) first: the verdicts, deltas and outputs are the delivered mesh's,
        the balance and the solver work the simulation's."""
        j = self.job
        authored, edges, skin, drape = j.authored, self.edges, self.skin, j.drape
        moved = np.zeros(len(results), dtype=np.int32)
        depth = np.zeros(len(results))
        sim_pen = None
        if j.delivered is not None:
            d = j.delivered
            sim = np.stack([r.positions for r in results])
            sim_pen = penetration(sim, rotations, self.character, j.proxy_indices)
            carried, moved, depth = d.carry(sim, rotations, self.character, j.proxy_indices)
            results = [dataclasses.replace(r, positions=x) for r, x in zip(results, carried)]
            authored, edges, skin, drape = d.authored, self.delivered_edges, d.skin, d.drape
        pos, deltas, status, reasons = assess(results, rotations, self.character, authored, edges, skin, drape,
                                              j.proxy_indices, j.thresholds, j.settings.polish, sim_pen)
        status.update(self._work(status, iterations or self.settler.settings.iterations))
        status["projected_vertices"] = np.asarray(moved, dtype=np.int32)
        status["projected_depth_cm"] = np.asarray(depth, dtype=np.float64)
        return SettledPoses(batch_id, indices, pos, deltas, status, reasons, ["base"] * len(results))

    def _work(self, status: dict[str, np.ndarray], iterations: int) -> dict[str, np.ndarray]:
        """Vertex-iterations (vertices x solver steps x VBD iterations) per pose: the settle's cost on any device,
        so a CPU run tells what a setting costs on the GPU (whose time is mostly VBD's per-vertex sweeps)."""
        full = status["solver_steps"] * float(iterations * len(self.job.authored))
        coarse = np.zeros(len(full))
        if self.coarse_settler is not None:
            cs = self.coarse_settler.settings
            coarse = status["coarse_frames"] * float(cs.substeps * cs.iterations * len(self.job.coarse.authored))
        return {"vertex_iterations": full, "coarse_vertex_iterations": coarse,
                "retry_vertex_iterations": np.zeros(len(full))}

    def _retryable(self, out: SettledPoses) -> np.ndarray:
        kinds = set(self.job.retry.retry_on)
        return np.array([not ok and failure_kind(r) in kinds
                         for ok, r in zip(out.status["ok"], out.reasons)], dtype=bool)

    def _ladder_of(self, reason: str) -> tuple[str, ...]:
        policy = self.job.retry
        return tuple(policy.ladders.get(failure_kind(reason), policy.ladder))

    def retry(self, out: SettledPoses, rotations: np.ndarray) -> SettledPoses:
        """Re-settle the failed poses of `out` on the fallback ladder (the one of each pose's first failure kind);
        a pose keeps the first attempt that passes (or its last attempt). `rotations` are the poses of `out`, row
        for row. Coarse-to-fine retries settle at full resolution all the way (the ladder on the base settings,
        recorded as 'direct+...'): a coarse start that went through the body stays through it whatever the fine
        stage does (5 / 9 cm shirt, CPU: 0 of 3 penetrating poses recovered from their coarse start, 3 of 3
        directly)."""
        main = self.settler.settings
        direct = self.coarse_settler is not None
        base = self.job.settings if direct else main
        # a predicted start that failed is retried from the rest drape, the body moving to the pose (the seed
        # poses' path): a start the regression put through the body or into a fold stays there
        predicted = base.start == "predicted"
        if predicted:
            base = dataclasses.replace(base, start="transition")
        todo = np.flatnonzero(self._retryable(out))
        if len(todo) == 0:
            return out
        ladders = {int(r): self._ladder_of(out.reasons[r]) for r in todo}
        t0 = time.perf_counter()
        try:
            for attempt in range(1, self.job.retry.retries + 1):
                still = []
                for ladder in sorted(set(ladders[int(r)] for r in todo)):
                    group = np.array([r for r in todo if ladders[int(r)] == ladder], dtype=np.int64)
                    settings, step = ladder_settings(base, list(ladder), attempt)
                    again = self._settle_again(out, rotations, group, settings)
                    step = "direct+" + step if direct else ("transition+" + step if predicted else step)
                    again.status["attempts"][:] = attempt + 1
                    # the work columns count every attempt: the first one's stays, this one adds to the retries'
                    st, first = again.status, out.status
                    st["retry_vertex_iterations"] = first["retry_vertex_iterations"][group] + st["vertex_iterations"]
                    for k in ("vertex_iterations", "coarse_vertex_iterations"):
                        st[k] = first[k][group].copy()
                    out.take(group, again, np.arange(len(group)), step)
                    still += list(group[self._retryable(again)])
                todo = np.array(sorted(still), dtype=np.int64)
                if len(todo) == 0:
                    break
        finally:
            self.settler.configure(main)
        out.retry_s += time.perf_counter() - t0
        return out

    def _settle_again(self, out: SettledPoses, rotations: np.ndarray, rows: np.ndarray,
                      settings: SettleSettings) -> SettledPoses:
        """The poses at `rows` of `out` settled again with `settings` at full resolution all the way (no coarse
        stage: its results record no coarse frames), post-processed."""
        settler = self._settler_for(settings, len(rows))
        starts, start_rot = self._direct_starts(rotations[rows], settings.start)
        res = []
        for i0 in range(0, len(rows), settler.num_worlds):
            sl = slice(i0, i0 + settler.num_worlds)
            part = settler.run_stream(starts[sl] if starts.ndim == 3 else starts, rotations[rows][sl],
                                      None if start_rot is None else start_rot[sl])
            res += [dataclasses.replace(r, index=r.index + i0) for r in part]
        settler.take_stats()  # the ladder's frames are not the main settle's (the main settler may run them)
        return self.postprocess(out.batch_id, out.indices[rows], rotations[rows], res, settings.iterations)

    def _settler_for(self, settings: SettleSettings, count: int) -> BatchSettler:
        """A settler for `count` retried poses. On a GPU a frame costs about the same for 10 poses as for all the
        worlds of the main model (launches are sized for every world), so a short list of retries gets a model of
        its own, sized to it (power of two, kept for later retries); on CPU frozen worlds cost nothing."""
        j = self.job
        worlds = j.num_worlds
        if j.device.startswith("cuda") and count * 4 <= j.num_worlds:
            worlds = max(1, 1 << (count - 1).bit_length())
        key = (settings.self_contact, worlds)
        if key == (self.settler.settings.self_contact, self.settler.num_worlds):
            self.settler.configure(settings)
            return self.settler
        settler = self._retry_settlers.get(key)
        if settler is None:
            settler = BatchSettler(j.authored, j.faces, self.character, worlds, j.material, j.contact, settings,
                                   j.device, j.proxy_indices, self.skin)
            self._retry_settlers[key] = settler
        else:
            settler.configure(settings)
        return settler

    def run(self, batch_id: int, indices: np.ndarray, rotations: np.ndarray,
            report: Callable[[int, int], None] | None,
            early: Callable[[SettledPoses], None] | None = None) -> SettledPoses:
        """A fixed batch (CPU: the result does not depend on what else was run or resumed). `early` gets each pose
        whose verdict is final as soon as it finishes (to be written at once: a crash loses only the poses in
        flight); the returned output has every pose, final (retries done, batch wall time shared out)."""
        last = [0]

        def on_frame(frame: int, done: int) -> None:
            if report is not None and done != last[0]:
                report(batch_id, done - last[0])
                last[0] = done

        done: dict[int, SettledPoses] = {}  # each pose post-processed once, as it finishes

        starts, start_rot, coarse = self._starts(rotations)

        def on_done(r) -> None:
            r = dataclasses.replace(r, coarse_frames=int(coarse[r.index]))
            one = done[r.index] = self.postprocess(batch_id, indices[[r.index]], rotations[[r.index]], [r])
            if early is not None and not (self.job.retry.retries and self._retryable(one)[0]):
                early(one)

        res = self.settler.run_stream(starts, rotations, start_rot, on_frame=on_frame, on_done=on_done)
        out = SettledPoses.concat(batch_id, [done[i] for i in range(len(res))])
        out.stream = self.settler.take_stats()  # before a retry on this settler adds its frames
        # the batch occupied the process for as long as its slowest pose: share that time out
        out.status["wall_s"] = np.full(len(indices), max(r.wall_s for r in res) / len(indices))
        if not self.job.retry.retries:
            return out
        return self.retry(out, rotations)

    def stream(self, indices: np.ndarray, rotations: np.ndarray, report: Callable[[int], None],
               sink: Callable[[SettledPoses], None], chunk: int = 64, max_wait_s: float = 2.0) -> StreamStats:
        """Continuous batching over all of `indices`; finished poses are post-processed in chunks (of `chunk`
        poses, or whatever finished in `max_wait_s`: a crash loses little) on a helper thread (numpy releases the
        GIL) while the GPU keeps settling, and handed to `sink` between frames. Returns the main stream's
        counters (the fallback ladder's settles are not in them)."""
        from concurrent.futures import ThreadPoolExecutor

        pending: list = []
        futures: list = []
        first_pending = [0.0]

        def submit() -> None:
            rs = sorted(pending, key=lambda r: r.index)
            pending.clear()
            local = np.array([r.index for r in rs])
            futures.append(pool.submit(self.postprocess, len(futures), indices[local], rotations[local], rs))

        def on_done(r) -> None:
            if not pending:
                first_pending[0] = time.perf_counter()
            pending.append(r)
            report(1)
            if len(pending) >= chunk:
                submit()

        def on_frame(_frame: int, _done: int) -> None:
            if pending and time.perf_counter() - first_pending[0] > max_wait_s:
                submit()
            hand_over()

        failed: list[SettledPoses] = []

        def keep(out: SettledPoses) -> None:
            # a pose the ladder will retry is written after its retry: written now, a resumed run would skip it
            again = self._retryable(out) if self.job.retry.retries else np.zeros(len(out.indices), dtype=bool)
            if (~again).any():
                sink(out.select(np.flatnonzero(~again)))
            if again.any():
                failed.append(out)

        def hand_over(block: bool = False) -> None:
            while futures and (block or futures[0].done()):
                keep(futures.pop(0).result())

        # coarse-to-fine goes in blocks (coarse stage, then fine stage, of a block of poses): results keep coming
        # and a stop loses at most a block's coarse work; a fine stream drains at each block's end
        c = self.job.coarse
        block = len(indices) if c is None else (c.block or 8 * self.settler.num_worlds)
        try:
            with ThreadPoolExecutor(max_workers=1) as pool:
                for b0 in range(0, len(indices), block):
                    starts, start_rot, coarse = self._starts(rotations[b0:b0 + block])
                    shift = (lambda r, b0=b0, coarse=coarse: on_done(dataclasses.replace(
                        r, index=r.index + b0, coarse_frames=int(coarse[r.index]))))
                    # the finished poses are written (sink) while the GPU runs the next frame
                    self.settler.run_stream(starts, rotations[b0:b0 + block], start_rot, on_frame=on_frame,
                                            on_done=shift, overlap_on_frame=True)
                if pending:
                    submit()
                hand_over(block=True)
        except KeyboardInterrupt as exc:
            raise InterruptedStream(self.settler.take_stats()) from exc
        stats = self.settler.take_stats()
        # the fallback ladder for what failed, once the stream is through, all of it in one settle per ladder
        # step: the failures come one or two a chunk, and a world's frame costs several times more in a model of
        # one or two worlds than in one sized to all of them
        if failed:
            again = SettledPoses.concat(failed[0].batch_id,
                                        [out.select(np.flatnonzero(self._retryable(out))) for out in failed])
            position = {int(i): k for k, i in enumerate(indices)}
            local = np.array([position[int(i)] for i in again.indices])
            sink(self.retry(again, rotations[local]))
        return stats
