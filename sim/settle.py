"""Batched quasi-static settle: many poses, one Newton world each, solved together with SolverVBD.

Per world the body moves from the start pose to its target pose over `transition_s` (joint-space slerp, eased),
then holds while the garment settles. A world has converged when, for `consecutive_frames` frames in a row after the
transition, at most (100 - percentile)% of its vertices moved more than `tolerance_cm` in one frame. Converged or
broken worlds are frozen (their particles made inactive) so they stop costing solver work and stop drifting.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from . import kernels
from .character import Character
from .scene import BatchedScene, ClothMaterial, ContactSettings, build_batched_scene


@dataclass(frozen=True)
class SettleSettings:
    solver: str = "vbd"
    batch_size: int = 0  # worlds per model; 0: automatic (device dependent)
    fps: float = 60.0  # frames per simulated second; convergence is tested once per frame
    substeps: int = 20  # solver steps per frame (small steps: VBD's few iterations leave less sag bias)
    iterations: int = 3  # VBD iterations per step
    transition_s: float = 0.5  # rest pose -> target pose
    max_frames: int = 240  # cap, transition included
    tolerance_cm: float = 0.01  # per-frame vertex displacement counted as still moving
    percentile: float = 99.0  # share of vertices that must be under the tolerance
    consecutive_frames: int = 5
    velocity_damping: float = 0.99  # per-step velocity multiplier (quasi-static: no swinging wanted)
    self_contact: bool = False
    self_contact_radius: float = 0.2  # cm
    self_contact_margin: float = 0.3  # cm
    use_cuda_graph: bool = True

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


class BatchSettler:
    """Owns one batched model; `run` settles up to `num_worlds` poses per call and can be called repeatedly."""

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
            kw = dict(particle_enable_self_contact=True, particle_self_contact_radius=settings.self_contact_radius,
                      particle_self_contact_margin=settings.self_contact_margin, particle_self_contact_gap=0.0,
                      particle_rest_shape_contact_exclusion_radius=0.0)
        # every length-like parameter is given explicitly: Newton's defaults assume metres
        self.solver = newton.solvers.SolverVBD(model, iterations=settings.iterations,
                                               friction_epsilon=contact.friction_epsilon,
                                               integrate_with_external_rigid_solver=True, **kw)
        self.state_in = model.state()
        self.state_out = model.state()
        self.control = model.control()
        j = len(character.joint_names)
        w = num_worlds
        with wp.ScopedDevice(device):
            self.world_time = wp.zeros(w, dtype=float)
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
        self._graph = None
        self._active_flag = int(newton.ParticleFlags.ACTIVE)

    # -- one frame -------------------------------------------------------------------------------------------
    def _drive(self, state) -> None:
        wp.launch(kernels.drive_bodies, dim=self.num_worlds, device=self.device,
                  inputs=[self.world_time, float(self.settings.transition_s), self.start_rot, self.target_rot,
                          self.offsets, self.parents, self.body_of_joint, self.scene.bodies_per_world,
                          self.scratch_rot, self.scratch_pos, state.body_q])

    def _simulate_frame(self) -> None:
        s = self.settings
        dt = s.dt
        for _ in range(s.substeps):
            wp.launch(kernels.advance_time, dim=self.num_worlds, inputs=[self.world_time, dt], device=self.device)
            self._drive(self.state_out)
            self.pipeline.collide(self.state_in, self.contacts)
            self.solver.step(self.state_in, self.state_out, self.control, self.contacts, dt)
            if s.velocity_damping < 1.0:
                wp.launch(kernels.damp_velocity, dim=self.model.particle_count, device=self.device,
                          inputs=[self.state_out.particle_qd, float(s.velocity_damping)])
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

    # -- a batch ---------------------------------------------------------------------------------------------
    def run(self, start_positions: np.ndarray, target_rotations: np.ndarray,
            start_rotations: np.ndarray | None = None,
            on_frame: Callable[[int, np.ndarray], None] | None = None) -> BatchResult:
        """Settle len(target_rotations) <= num_worlds poses, each starting from `start_positions` (V,3) or (n,V,3)."""
        s = self.settings
        n = len(target_rotations)
        w, v = self.num_worlds, self.scene.particles_per_world
        if n > w or n == 0:
            raise ValueError(f"batch of {n} poses for {w} worlds")
        t0 = time.perf_counter()
        start = np.broadcast_to(np.asarray(start_positions, dtype=np.float32), (n, v, 3))
        q = np.zeros((w, v, 3), dtype=np.float32)
        q[:n] = start
        q[n:] = start[0]
        q = q.reshape(-1, 3)
        for st in (self.state_in, self.state_out):
            st.particle_q.assign(q)
            st.particle_qd.zero_()
        self.q_ref.assign(q)
        j = len(self.character.joint_names)
        srot = self.character.bind_rotations if start_rotations is None else start_rotations
        srot = np.broadcast_to(np.asarray(srot, dtype=np.float32), (w, j, 4))
        trot = np.array(srot, dtype=np.float32)
        trot[:n] = np.asarray(target_rotations, dtype=np.float32)
        self.start_rot.assign(np.ascontiguousarray(srot))
        self.target_rot.assign(trot)
        self.world_time.zero_()
        self.non_finite.zero_()
        self.disp.zero_()
        self._drive(self.state_in)
        self._drive(self.state_out)

        active = np.zeros(w, dtype=bool)
        active[:n] = True
        self._set_flags(active)
        converged = np.zeros(w, dtype=bool)
        bad = np.zeros(w, dtype=bool)
        streak = np.zeros(w, dtype=np.int64)
        frames = np.zeros(w, dtype=np.int64)
        allowed = int(np.floor((1.0 - s.percentile / 100.0) * v))
        transition_frames = int(np.ceil(s.transition_s * s.fps))
        last_max = np.zeros(w)
        for frame in range(1, s.max_frames + 1):
            self._frame()
            above = self.above_tol.numpy()
            nonfin = self.non_finite.numpy() > 0
            last_max[active] = self.max_disp.numpy()[active]
            frames[active] = frame
            quiet = (above <= allowed) & (frame > transition_frames)
            streak = np.where(quiet, streak + 1, 0)
            newly_done = active & (streak >= s.consecutive_frames)
            newly_bad = active & nonfin
            converged |= newly_done & ~nonfin
            bad |= newly_bad
            if np.any(newly_done | newly_bad):
                active &= ~(newly_done | newly_bad)
                self._set_flags(active)
            if on_frame is not None:
                on_frame(frame, ~active[:n])
            if not active.any():
                break
        wp.synchronize_device(self.device)
        pos = self.state_in.particle_q.numpy().reshape(w, v, 3)[:n].astype(np.float64)
        disp = self.disp.numpy().reshape(w, v)[:n].astype(np.float64)
        return BatchResult(
            positions=pos,
            converged=converged[:n],
            frames=frames[:n],
            residual_cm=np.percentile(disp, s.percentile, axis=1),
            max_step_cm=last_max[:n],
            non_finite=bad[:n] | ~np.isfinite(pos).all(axis=(1, 2)),
            wall_s=time.perf_counter() - t0,
            solver_steps=frames[:n] * s.substeps,
        )
