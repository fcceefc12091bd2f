"""Batched quasi-static settle: many poses, one Newton world each, solved together with SolverVBD.

Per world the body moves from the start pose to its target pose in `stages` equal steps (joint-space slerp, eased,
`transition_s` in all); after each step it holds while the garment comes to rest. A world is still once, for
`consecutive_frames` frames in a row, at most (100 - percentile)% of its vertices moved more than `tolerance_cm` in
one frame. With `polish` on, a still world is then switched to the unbiased guess (sim.quasistatic) and holds until
the equilibrium residual (sim.equilibrium: net force over weight) is below `equilibrium_tol` at the same
percentile, for `consecutive_frames` frames (or has polished `polish_max_frames` while still: the measure has a
floor on fine meshes): that state is the static equilibrium on the pose, not the dt-dependent fixed point of the
time stepping. Only then does the next stage start; after the last one the world has converged.
Converged or broken worlds are frozen (their particles made inactive) so they stop costing solver work.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from . import kernels
from .character import Character
from .equilibrium import ResidualMeter
from .quasistatic import QuasiStaticVBD
from .scene import BatchedScene, ClothMaterial, ContactSettings, build_batched_scene


@dataclass(frozen=True)
class SettleSettings:
    fps: float = 60.0  # frames per simulated second; convergence is tested once per frame
    substeps: int = 20  # solver steps per frame (small steps: VBD's few iterations leave less sag bias)
    iterations: int = 3  # VBD iterations per step
    transition_s: float = 0.5  # rest pose -> target pose (all stages together)
    stages: int = 1  # the pose is reached in this many steps, each brought to rest before the next
    stage_max_frames: int = 90  # an intermediate stage moves on after this many frames even if not at rest
    max_frames: int = 240  # cap, transition included
    tolerance_cm: float = 0.01  # per-frame vertex displacement counted as still moving
    percentile: float = 99.0  # share of vertices that must be under the tolerance
    consecutive_frames: int = 5
    polish: bool = True  # end each stage with the unbiased guess until the force residual is below equilibrium_tol
    equilibrium_tol: float = 0.1  # net force / weight at the equilibrium_percentile vertex that counts as balanced
    equilibrium_percentile: float = 90.0  # (contact pinches and jitter leave a floor near 1 at p99: docs/benchmarks)
    # a still world that polishes this long without getting under equilibrium_tol is done anyway (its residual is
    # recorded): on the full shirt the measure's own float32 floor is about 0.4 at p90 (docs/benchmarks)
    polish_max_frames: int = 60
    # velocity decay rate (1/s): each step multiplies velocities by exp(-rate dt), the same damping per second at
    # any substep count (a per-step factor damped 10 substeps half as much as 20). 12.06/s = 0.99 a step at 1/1200 s
    damping_rate: float = 12.06
    collide_every: int = 1  # body-contact detection every N substeps (the gap must cover the motion between)
    # "transition": start from the rest drape on the bind pose and move the body to the pose;
    # "skinned": start from the rest drape skinned (LBS) into the pose, the body already there
    start: str = "transition"
    # explosion detection, per world and frame: any of these stops the pose as failed (the ladder may retry it)
    explode_strain: float = 1.0  # an edge stretched to twice its length
    explode_step_cm: float = 10.0  # a vertex moving 10 cm in one frame (6 m/s at 60 fps)
    energy_growth_frames: int = 15  # kinetic energy rising this many frames in a row on the held pose
    self_contact: bool = False
    self_contact_radius: float = 0.2  # cm: distance at which cloth layers push apart
    self_contact_margin: float = 0.3  # cm: detection reach (>= the radius)
    use_cuda_graph: bool = True
    tile_solve: bool = True  # Newton's tiled elasticity kernel (CUDA only); fixed when the solver is built

    @property
    def dt(self) -> float:
        return 1.0 / (self.fps * self.substeps)


@dataclass
class BatchResult:
    positions: np.ndarray  # (n, V, 3) float64 settled world positions (cm)
    converged: np.ndarray  # (n,) bool
    frames: np.ndarray  # (n,) int frames simulated
    residual_cm: np.ndarray  # (n,) percentile per-frame displacement at the end
    max_step_cm: np.ndarray  # (n,) largest per-frame displacement at the end
    non_finite: np.ndarray  # (n,) bool
    wall_s: float = 0.0
    solver_steps: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    force_residual: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (n,) percentile net force / weight
    force_residual_p99: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (n,)
    force_residual_max: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (n,)


@dataclass
class PoseResult:
    """One settled pose."""

    index: int  # position in the input
    positions: np.ndarray  # (V, 3) float64 world positions, cm
    converged: bool
    frames: int
    residual_cm: float  # the percentile of the last frame's per-vertex displacement
    max_step_cm: float  # the largest per-vertex displacement of the last frame
    non_finite: bool
    solver_steps: int
    wall_s: float  # time the pose occupied its world
    failure: str = ""  # why the settle stopped early or did not converge ('' when it converged)
    # net force / weight at the end (sim.equilibrium): the equilibrium_percentile vertex's, the 99th's, the largest
    force_residual: float = float("nan")
    force_residual_p99: float = float("nan")
    force_residual_max: float = float("nan")


class BatchSettler:
    """Owns one batched model of `num_worlds` worlds and settles any number of poses through it.

    Continuous batching: when a world converges (or fails), it is refilled with the next pose at once, so the GPU
    never waits for the slowest pose of a batch. With no pose left, finished worlds are frozen.
    """

    def __init__(self, rest_shape: np.ndarray, faces: np.ndarray, character: Character, num_worlds: int,
                 material: ClothMaterial, contact: ContactSettings, settings: SettleSettings, device: str,
                 proxy_indices: np.ndarray | None = None):
        import newton

        self.character = character
        self.settings = settings
        self.device = device
        self.num_worlds = num_worlds
        self.scene: BatchedScene = build_batched_scene(rest_shape, faces, character, num_worlds, material, contact,
                                                       device, proxy_indices)
        model = self.scene.model
        self.model = model
        self.pipeline = newton.CollisionPipeline(model, soft_contact_gap=contact.gap,
                                                 include_static_kinematic_pairs=False, verify_buffers=False)
        self.contacts = self.pipeline.contacts()
        kw = {}
        if settings.self_contact:
            # Newton's margin + gap convention: margin = interaction distance (our radius), gap = the extra
            # detection reach (our margin is the whole query radius)
            kw = dict(particle_enable_self_contact=True, particle_self_contact_margin=settings.self_contact_radius,
                      particle_self_contact_gap=max(0.0,
                                                    settings.self_contact_margin - settings.self_contact_radius),
                      particle_rest_shape_contact_exclusion_radius=0.0)
        # every length-like parameter is given explicitly: Newton's defaults assume metres
        self.solver = QuasiStaticVBD(model, iterations=settings.iterations, friction_epsilon=contact.friction_epsilon,
                                     integrate_with_external_rigid_solver=True,
                                     particle_enable_tile_solve=settings.tile_solve, **kw)
        self.meter = ResidualMeter(model, self.solver, self.contacts, contact.stiffness, contact.friction, device)
        self.state_in = model.state()
        self.state_out = model.state()
        self.control = model.control()
        j = len(character.joint_names)
        w, v = num_worlds, self.scene.particles_per_world
        with wp.ScopedDevice(device):
            self.world_time = wp.zeros(w, dtype=float)
            self.stage_end = wp.zeros(w, dtype=float)
            self.start_rot = wp.zeros((w, j), dtype=wp.quat)
            self.target_rot = wp.zeros((w, j), dtype=wp.quat)
            self.offsets = wp.array(character.offsets.astype(np.float32), dtype=wp.vec3)
            self.parents = wp.array(np.asarray(character.parents, dtype=np.int32), dtype=int)
            self.body_of_joint = wp.array(self.scene.body_of_joint.astype(np.int32), dtype=int)
            self.scratch_rot = wp.zeros((w, j), dtype=wp.quat)
            self.scratch_pos = wp.zeros((w, j), dtype=wp.vec3)
            self.q_ref = wp.zeros(model.particle_count, dtype=wp.vec3)
            self.disp = wp.zeros(model.particle_count, dtype=float)
            self.above_tol = wp.zeros(w, dtype=int)
            self.max_disp = wp.zeros(w, dtype=float)
            self.non_finite = wp.zeros(w, dtype=int)
            self.world_active = wp.zeros(w, dtype=wp.int32)
            self.kinetic = wp.zeros(w, dtype=float)
            self.max_strain = wp.zeros(w, dtype=float)
            self.reset_mask = wp.zeros(w, dtype=wp.int32)
            self.gather_ids = wp.zeros(w, dtype=wp.int32)
            self.gather_q = wp.zeros(model.particle_count, dtype=wp.vec3)
            self.gather_d = wp.zeros(model.particle_count, dtype=float)
            self.gather_r = wp.zeros(model.particle_count, dtype=float)
        self._graph = None
        self._active_flag = int(newton.ParticleFlags.ACTIVE)

    def configure(self, settings: SettleSettings) -> None:
        """Change step, iteration and convergence settings without rebuilding the model (not self-contact)."""
        if (settings.self_contact, settings.tile_solve) != (self.settings.self_contact, self.settings.tile_solve):
            raise ValueError("self-contact and tile solve are fixed when the solver is built; make a new BatchSettler")
        self.settings = settings
        self.solver.iterations = settings.iterations
        self._graph = None  # the captured frame depends on substeps and dt

    # -- one frame -------------------------------------------------------------------------------------------
    def _drive(self, state) -> None:
        wp.launch(kernels.drive_bodies, dim=self.num_worlds, device=self.device,
                  inputs=[self.world_time, float(self.settings.transition_s), int(self.settings.stages),
                          self.start_rot, self.target_rot,
                          self.offsets, self.parents, self.body_of_joint, self.scene.bodies_per_world,
                          self.scratch_rot, self.scratch_pos, state.body_q])

    def _simulate_frame(self) -> None:
        s = self.settings
        dt = s.dt
        for step in range(s.substeps):
            wp.launch(kernels.advance_time, dim=self.num_worlds, inputs=[self.world_time, self.stage_end, dt],
                      device=self.device)
            self._drive(self.state_out)
            if step % s.collide_every == 0:
                self.pipeline.collide(self.state_in, self.contacts)
            self.solver.step(self.state_in, self.state_out, self.control, self.contacts, dt)
            if s.damping_rate > 0.0:
                wp.launch(kernels.damp_velocity, dim=self.model.particle_count, device=self.device,
                          inputs=[self.state_out.particle_qd, float(np.exp(-s.damping_rate * dt))])
            self.state_in, self.state_out = self.state_out, self.state_in
        if s.substeps % 2 == 1:
            # keep buffers where a replayed graph expects them
            wp.copy(self.state_out.particle_q, self.state_in.particle_q)
            wp.copy(self.state_out.particle_qd, self.state_in.particle_qd)
            wp.copy(self.state_out.body_q, self.state_in.body_q)
            self.state_in, self.state_out = self.state_out, self.state_in
        self.above_tol.zero_()
        self.max_disp.zero_()
        wp.launch(kernels.frame_residual, dim=self.model.particle_count, device=self.device,
                  inputs=[self.state_in.particle_q, self.q_ref, self.model.particle_world, self.world_active,
                          float(s.tolerance_cm), self.disp, self.above_tol, self.max_disp, self.non_finite])
        self.kinetic.zero_()
        self.max_strain.zero_()
        wp.launch(kernels.world_kinetic_energy, dim=self.model.particle_count, device=self.device,
                  inputs=[self.state_in.particle_qd, self.model.particle_mass, self.model.particle_world,
                          self.world_active, self.kinetic])
        if self.model.edge_count:
            wp.launch(kernels.world_max_strain, dim=self.model.edge_count, device=self.device,
                      inputs=[self.state_in.particle_q, self.model.edge_indices, self.model.edge_rest_length,
                              self.model.particle_world, self.world_active, self.max_strain])
        # the equilibrium residual needs the contacts of the frame's final state
        self.pipeline.collide(self.state_in, self.contacts)
        self.meter.evaluate(self.state_in.particle_q, self.state_in.body_q, self.world_active,
                            float(s.equilibrium_tol))

    def _frame(self) -> None:
        cuda = wp.get_device(self.device).is_cuda
        if cuda and self.settings.use_cuda_graph and not self.settings.self_contact:
            if self._graph is None:
                with wp.ScopedCapture(device=self.device) as cap:
                    self._simulate_frame()
                self._graph = cap.graph
            wp.capture_launch(self._graph)
        else:
            self._simulate_frame()

    def _set_flags(self, active: np.ndarray) -> None:
        self.world_active.assign(active.astype(np.int32))
        wp.launch(kernels.set_particle_flags, dim=self.model.particle_count, device=self.device,
                  inputs=[self.model.particle_world, self.world_active, self._active_flag, self.model.particle_flags])

    def _gather(self, worlds: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions (n, V, 3), last-frame displacements (n, V) and force residuals (n, V) of the given worlds."""
        v = self.scene.particles_per_world
        n = len(worlds)
        self.gather_ids.assign(np.pad(worlds.astype(np.int32), (0, self.num_worlds - n)))
        wp.launch(kernels.gather_worlds_vec3, dim=n * v, device=self.device,
                  inputs=[self.state_in.particle_q, self.gather_ids, v, self.gather_q])
        wp.launch(kernels.gather_worlds_float, dim=n * v, device=self.device,
                  inputs=[self.disp, self.gather_ids, v, self.gather_d])
        wp.launch(kernels.gather_worlds_float, dim=n * v, device=self.device,
                  inputs=[self.meter.residual, self.gather_ids, v, self.gather_r])
        q = self.gather_q[: n * v].numpy().reshape(n, v, 3).astype(np.float64)
        d = self.gather_d[: n * v].numpy().reshape(n, v).astype(np.float64)
        r = self.gather_r[: n * v].numpy().reshape(n, v).astype(np.float64)
        return q, d, r

    # -- many poses ------------------------------------------------------------------------------------------
    def run_stream(self, start_positions: np.ndarray, target_rotations: np.ndarray,
                   start_rotations: np.ndarray | None = None,
                   on_done: Callable[[PoseResult], None] | None = None,
                   on_frame: Callable[[int, int], None] | None = None) -> list[PoseResult]:
        """Settle every pose of `target_rotations` (N, J, 4), refilling worlds as they finish.

        start_positions: (V, 3) shared, or (N, V, 3) per pose; start_rotations: None (the bind pose), (J, 4) or
        (N, J, 4). `on_done` gets each result as it finishes, `on_frame(frame, poses_done)` after every frame.
        Returns the results in input order.
        """
        s = self.settings
        n = len(target_rotations)
        w, v = self.num_worlds, self.scene.particles_per_world
        j = len(self.character.joint_names)
        if n == 0:
            return []
        starts = np.asarray(start_positions, dtype=np.float32)
        per_pose_start = starts.ndim == 3
        if per_pose_start and len(starts) != n:
            raise ValueError(f"{len(starts)} start shapes for {n} poses")
        srot_all = self.character.bind_rotations if start_rotations is None else np.asarray(start_rotations)
        per_pose_rot = srot_all.ndim == 3
        targets = np.asarray(target_rotations, dtype=np.float32)
        with wp.ScopedDevice(self.device):
            start_dev = wp.array((np.zeros((w, v, 3), np.float32) if per_pose_start else starts).reshape(-1, 3),
                                 dtype=wp.vec3)
        start_host = np.zeros((w, v, 3), dtype=np.float32) if per_pose_start else None
        srot_host = np.broadcast_to(np.asarray(srot_all[0] if per_pose_rot else srot_all, np.float32), (w, j, 4)).copy()
        trot_host = srot_host.copy()

        slot_pose = -np.ones(w, dtype=np.int64)  # which pose each world holds
        slot_frames = np.zeros(w, dtype=np.int64)
        slot_streak = np.zeros(w, dtype=np.int64)  # frames in a row at rest (displacement)
        slot_eq_streak = np.zeros(w, dtype=np.int64)  # frames in a row in equilibrium (force residual), polishing
        slot_stage = np.zeros(w, dtype=np.int64)  # 1..stages
        slot_stage_frames = np.zeros(w, dtype=np.int64)
        slot_polish = np.zeros(w, dtype=np.int32)
        slot_polish_frames = np.zeros(w, dtype=np.int64)
        stage_end_host = np.zeros(w, dtype=np.float32)
        slot_t0 = np.zeros(w)
        last_max = np.zeros(w)
        slot_rise = np.zeros(w, dtype=np.int64)  # frames in a row with growing kinetic energy
        slot_ke = np.zeros(w)
        history = np.zeros((w, 60))  # per-frame max displacement, for the oscillation verdict
        results: list[PoseResult | None] = [None] * n
        next_pose = 0
        allowed = int(np.floor((1.0 - s.percentile / 100.0) * v))
        allowed_res = int(np.floor((1.0 - s.equilibrium_percentile / 100.0) * v))
        stages = max(1, int(s.stages))
        stage_s = s.transition_s / stages
        # convergence is only tested once the body has reached the stage's pose
        move_frames = 0 if s.start == "skinned" else int(np.ceil(stage_s * s.fps))
        done_count = 0
        frame = 0

        def start_stage(slots: np.ndarray, stage: np.ndarray) -> None:
            slot_stage[slots] = stage
            slot_stage_frames[slots] = 0
            slot_streak[slots] = 0
            slot_eq_streak[slots] = 0
            slot_polish[slots] = 0
            slot_polish_frames[slots] = 0
            stage_end_host[slots] = np.float32(stage_s) * stage

        def fill(slots: np.ndarray) -> None:
            """Load the next poses into `slots` (some may get none and go idle)."""
            nonlocal next_pose
            reset = np.zeros(w, dtype=np.int32)
            for slot in slots:
                if next_pose >= n:
                    slot_pose[slot] = -1
                    continue
                p = next_pose
                next_pose += 1
                slot_pose[slot] = p
                slot_frames[slot] = 0
                slot_rise[slot] = 0
                slot_ke[slot] = 0.0
                history[slot] = 0.0
                slot_t0[slot] = time.perf_counter()
                trot_host[slot] = targets[p]
                srot_host[slot] = srot_all[p] if per_pose_rot else srot_host[slot]
                if per_pose_start:
                    start_host[slot] = starts[p]
                reset[slot] = 1
            if not reset.any():
                return
            start_stage(np.flatnonzero(reset), 1)
            if per_pose_start:
                start_dev.assign(start_host.reshape(-1, 3))
            self.start_rot.assign(srot_host)
            self.target_rot.assign(trot_host)
            self.stage_end.assign(stage_end_host)
            self.solver.polish.assign(slot_polish)
            self.reset_mask.assign(reset)
            wp.launch(kernels.reset_worlds, dim=self.model.particle_count, device=self.device,
                      inputs=[self.reset_mask, start_dev, int(per_pose_start), v, self.state_in.particle_q,
                              self.state_in.particle_qd, self.q_ref, self.disp])
            wp.launch(kernels.reset_world_time, dim=w, inputs=[self.reset_mask, self.world_time],
                      device=self.device)
            self._drive(self.state_in)  # the body starts at the start pose, with no jump from the last pose
            self.non_finite.zero_()  # counts are per frame of a pose; stale ones of the previous pose are cleared

        fill(np.arange(w))
        self._set_flags(slot_pose >= 0)  # worlds without a pose stay frozen
        while done_count < n:
            frame += 1
            self._frame()
            above = self.above_tol.numpy()
            above_res = self.meter.above_tol.numpy()
            nonfin = self.non_finite.numpy() > 0
            busy = slot_pose >= 0
            last_max[busy] = self.max_disp.numpy()[busy]
            slot_frames[busy] += 1
            slot_stage_frames[busy] += 1
            held = slot_stage_frames > move_frames  # the body has reached this stage's pose
            quiet = (above <= allowed) & held
            slot_streak = np.where(quiet, slot_streak + 1, 0)
            still = slot_streak >= s.consecutive_frames
            if s.polish:
                start_polish = busy & still & (slot_polish == 0)
                polishing = busy & (slot_polish == 1)
                balanced = polishing & quiet & (above_res <= allowed_res)
                slot_eq_streak = np.where(balanced, slot_eq_streak + 1, 0)
                slot_polish_frames[polishing] += 1
                stage_done = (slot_eq_streak >= s.consecutive_frames) | (
                    polishing & still & (slot_polish_frames >= s.polish_max_frames))
            else:
                start_polish = np.zeros(w, dtype=bool)
                stage_done = still.copy()
            last_stage = slot_stage >= stages
            # an intermediate stage that does not come to rest in time moves on; the last one decides
            stage_done |= busy & ~last_stage & (slot_stage_frames >= s.stage_max_frames)
            advance = busy & stage_done & ~last_stage
            if start_polish.any() or advance.any():
                slot_polish[start_polish] = 1
                if advance.any():
                    start_stage(np.flatnonzero(advance), slot_stage[advance] + 1)
                    self.stage_end.assign(stage_end_host)
                self.solver.polish.assign(slot_polish)
            ke = self.kinetic.numpy()
            strain = self.max_strain.numpy()
            slot_rise = np.where(held & (ke > slot_ke * 1.0001) & (ke > 1e-3 * v), slot_rise + 1, 0)
            slot_ke = ke
            history[busy] = np.roll(history[busy], -1, axis=1)
            history[busy, -1] = last_max[busy]
            converged_now = busy & stage_done & last_stage
            failure = self._failure_verdicts(busy, nonfin, strain, last_max, slot_rise, converged_now, slot_frames,
                                             history)
            finished = busy & (converged_now | (failure != ""))
            if finished.any():
                slots = np.flatnonzero(finished)
                pos, disp, res = self._gather(slots)
                now = time.perf_counter()
                for row, slot in enumerate(slots):
                    p = int(slot_pose[slot])
                    bad = bool(nonfin[slot]) or not np.isfinite(pos[row]).all()
                    why = failure[slot] or ("non-finite: NaN/inf positions" if bad else "")
                    r = PoseResult(p, pos[row], why == "", int(slot_frames[slot]),
                                   float(np.percentile(disp[row], s.percentile)), float(last_max[slot]), bad,
                                   int(slot_frames[slot] * s.substeps), now - slot_t0[slot], why,
                                   float(np.percentile(res[row], s.equilibrium_percentile)),
                                   float(np.percentile(res[row], 99.0)), float(res[row].max()))
                    results[p] = r
                    done_count += 1
                    if on_done is not None:
                        on_done(r)
                fill(slots)
                self._set_flags(slot_pose >= 0)
            if on_frame is not None:
                on_frame(frame, done_count)
        wp.synchronize_device(self.device)
        return results  # type: ignore[return-value]

    def _failure_verdicts(self, busy: np.ndarray, nonfin: np.ndarray, strain: np.ndarray, last_max: np.ndarray,
                          rise: np.ndarray, converged: np.ndarray, frames: np.ndarray,
                          history: np.ndarray) -> np.ndarray:
        """Per world: why its pose stops as failed this frame ('' for none): NaN, explosion, or the frame cap."""
        s = self.settings
        failure = np.full(len(busy), "", dtype=object)
        failure[nonfin] = "non-finite: NaN/inf positions"
        blown = busy & ~nonfin & ((strain > s.explode_strain) | (last_max > s.explode_step_cm)
                                  | (rise >= s.energy_growth_frames))
        for slot in np.flatnonzero(blown):
            if strain[slot] > s.explode_strain:
                failure[slot] = f"explosion: edge strain {strain[slot]:.3g} in flight"
            elif last_max[slot] > s.explode_step_cm:
                failure[slot] = f"explosion: a vertex moved {last_max[slot]:.3g} cm in one frame"
            else:
                failure[slot] = f"explosion: kinetic energy rose {rise[slot]} frames in a row"
        capped = busy & (frames >= s.max_frames) & ~converged
        for slot in np.flatnonzero(capped & (failure == "")):
            h = history[slot][-min(60, int(frames[slot])):]
            half = len(h) // 2
            stalled = half > 0 and h[half:].mean() >= 0.7 * h[:half].mean()
            failure[slot] = ("not converged: oscillating or stalled at the frame cap" if stalled else
                             "not converged: still settling at the frame cap")
        return failure

    def run(self, start_positions: np.ndarray, target_rotations: np.ndarray,
            start_rotations: np.ndarray | None = None,
            on_frame: Callable[[int, np.ndarray], None] | None = None) -> BatchResult:
        """Settle up to num_worlds poses at once (no refill needed) and return them as arrays."""
        n = len(target_rotations)
        if n > self.num_worlds or n == 0:
            raise ValueError(f"batch of {n} poses for {self.num_worlds} worlds")
        t0 = time.perf_counter()
        done = np.zeros(n, dtype=bool)

        def mark(r: PoseResult) -> None:
            done[r.index] = True

        res = self.run_stream(start_positions, target_rotations, start_rotations, on_done=mark,
                              on_frame=(lambda f, _c: on_frame(f, done.copy())) if on_frame else None)
        return BatchResult(
            positions=np.stack([r.positions for r in res]),
            converged=np.array([r.converged for r in res]),
            frames=np.array([r.frames for r in res]),
            residual_cm=np.array([r.residual_cm for r in res]),
            max_step_cm=np.array([r.max_step_cm for r in res]),
            non_finite=np.array([r.non_finite for r in res]),
            wall_s=time.perf_counter() - t0,
            solver_steps=np.array([r.solver_steps for r in res]),
            force_residual=np.array([r.force_residual for r in res]),
            force_residual_p99=np.array([r.force_residual_p99 for r in res]),
            force_residual_max=np.array([r.force_residual_max for r in res]),
        )
