"""Batched quasi-static settle: many poses, one Newton world each, solved together with SolverVBD.

Per world the body moves from the start pose to its target pose in `stages` equal steps (joint-space slerp, eased,
`transition_s` in all); after each step it holds while the garment comes to rest. A world is still once, for
`consecutive_frames` frames in a row, at most (100 - percentile)% of its vertices moved more than `tolerance_cm` in
one frame. With `polish` on, a still world then holds, on the unbiased guess (sim.quasistatic: from its first step
with `unbiased_from = "start"`, the default, or switched on now with "still"), until the equilibrium residual
(sim.equilibrium: net force over weight) is below `equilibrium_tol` at the same percentile, for
`balanced_frames` frames in a row while quiet (or has polished `polish_max_frames` while still, or its residual has
stalled for `polish_stall_frames`, and been strictly still for `consecutive_frames`: the measure has a floor on fine
meshes): that state is the static equilibrium on the pose,
not the dt-dependent fixed point of the time stepping. Only then does the next stage start; after the last one the
world has converged.
Converged or broken worlds are frozen (their particles made inactive) so they stop costing solver work.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from . import capsule_contacts, determinism, kernels, newton_compat
from .character import Character
from .equilibrium import ResidualMeter
from .interrupts import raise_if_requested
from .quasistatic import QuasiStaticVBD
from .scene import BatchedScene, ColourOrder, build_batched_scene
from .settings import ClothMaterial, ContactSettings, SettleSettings  # noqa: F401  (re-exported)
from .skinning import SkinWeights
from .stream_stats import FrameTimer, PhaseClock, StreamStats

log = logging.getLogger(__name__)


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
    failure: list = field(default_factory=list)  # (n,) why a world stopped early ('' when it did not)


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
    coarse_frames: int = 0  # coarse-to-fine: the frames of the pose's coarse stage (sim.pose_settler.CoarseStage)


class ContactCapacityError(RuntimeError):
    """More body contacts than `contact.max_per_particle` leaves slots for: Newton would drop the rest."""


def soft_contact_capacity(contact: ContactSettings, particle_count: int) -> int | None:
    """Newton's soft_contact_max for these settings (None: its default, a slot per particle-proxy pair)."""
    if contact.max_per_particle <= 0:
        return None
    return max(1, int(np.ceil(contact.max_per_particle * particle_count)))


def _pipeline_without_pairs(*_args, **_kwargs) -> None:
    raise RuntimeError("this settler's CollisionPipeline lists no particle-shape pairs (contact.capsule_kernel "
                       "generates its contacts): collide with settler.collider, or build it with "
                       "contact.capsule_kernel = false for Newton's collide")


def _check_carry(settings: SettleSettings, has_skin: bool) -> None:
    if settings.skin_carry and not has_skin:
        raise ValueError("settle.skin_carry moves the cloth with its bones: this settler was given no skin weights")


def simulation_origin(authored: np.ndarray, settings: SettleSettings) -> np.ndarray:
    """(3,) cm: where the simulation's coordinates start (settle.origin). "garment": the centre of the authored
    garment's bounding box, to the whole cm, so every coordinate the solver holds is within half the garment's
    size of 0 and float32 resolves it finer; "world": the character's origin."""
    if settings.origin == "world":
        return np.zeros(3)
    v = np.asarray(authored, dtype=np.float64)
    return np.round(0.5 * (v.min(axis=0) + v.max(axis=0)))


class BatchSettler:
    """Owns one batched model of `num_worlds` worlds and settles any number of poses through it.

    Continuous batching: when a world converges (or fails), it is refilled with the next pose at once, so the GPU
    never waits for the slowest pose of a batch. With no pose left, finished worlds are frozen.
    """

    def __init__(self, authored: np.ndarray, faces: np.ndarray, character: Character, num_worlds: int,
                 material: ClothMaterial, contact: ContactSettings, settings: SettleSettings, device: str,
                 proxy_indices: np.ndarray | None = None, skin: SkinWeights | None = None):
        import newton

        t_build = time.perf_counter()
        self.character = character
        self.settings = settings
        self.device = device
        self.num_worlds = num_worlds
        # the solver works in its own frame; positions go in and come out in the character's (world) frame
        self.origin = simulation_origin(authored, settings)
        sim_character = character.translated(-self.origin)
        self.scene: BatchedScene = build_batched_scene(np.asarray(authored, np.float64) - self.origin, faces,
                                                       sim_character, num_worlds, material, contact, device,
                                                       proxy_indices)
        model = self.scene.model
        self.model = model
        # settle.interleave_worlds: each colour by vertex, then world, while every world holds a pose (_set_flags)
        self.colour_order = ColourOrder(model, self.scene.particles_per_world) if settings.interleave_worlds else None
        capacity = soft_contact_capacity(contact, model.particle_count)
        why = capsule_contacts.unsupported(model) if contact.capsule_kernel else ""
        if why:
            log.warning("contact.capsule_kernel is on but %s: Newton's contact generation runs instead", why)
        capsules = contact.capsule_kernel and not why
        # with the capsule kernel the pipeline only makes the Contacts buffers (its own collide never runs), so it
        # is built without its list of every particle-shape pair, at Newton's capacity for that list if none is set
        only_buffers = newton_compat.pipeline_without_particle_pairs() if capsules else contextlib.nullcontext()
        buffers = newton_compat.particle_shape_pair_count(model) if capsules and capacity is None else capacity
        with only_buffers:
            self.pipeline = newton.CollisionPipeline(model, soft_contact_gap=contact.gap, soft_contact_max=buffers,
                                                     include_static_kinematic_pairs=False, verify_buffers=False)
        self.contacts = self.pipeline.contacts()
        self.collider = self.pipeline  # what generates the body contacts (Newton's pipeline, or capsules only)
        if capsules:
            self.collider = capsule_contacts.CapsuleContacts(model, self.pipeline,
                                                             particle_lists=settings.fused_sweep_active)
            self.pipeline.collide = _pipeline_without_pairs  # finds nothing: an error, not an empty contact set
        self.contact_peak = wp.zeros(1, dtype=wp.int32, device=device)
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
                                     particle_enable_tile_solve=settings.tile_solve,
                                     chebyshev_rho=settings.chebyshev_rho,
                                     deterministic=determinism.mode(settings.deterministic), **kw)
        if settings.shared_topology:
            from .shared_topology import install

            install(self.solver, self.scene.particles_per_world, world_minor=settings.world_minor_active)
        if settings.fused_sweep_active:
            from .fused_sweep import FusedSweep, unsupported

            why = unsupported(self.solver, self.collider, self.contacts)
            if why:
                log.warning("settle.fused_sweep is on but %s: Newton's colour loop runs instead", why)
            else:
                self.solver.fused_sweep = FusedSweep(self.solver, self.collider, self.contacts,
                                                     self.scene.particles_per_world, settings.lean_bending,
                                                     settings.sweep_launch)
        if capacity is not None and self.solver.body_particle_contact_penalty_k.shape[0] > capacity:
            newton_compat.size_body_contact_state(self.solver, capacity)  # its launches follow the capacity
        self.meter = ResidualMeter(model, self.solver, self.contacts, contact.stiffness, contact.friction, device)
        self._contact_stiffness = float(contact.stiffness)
        self._shape_ke = model.shape_material_ke.numpy().copy()
        self._apply_contact_scale()
        self.state_in = model.state()
        self.state_out = model.state()
        self.control = model.control()
        j = len(character.joint_names)
        w = num_worlds
        with wp.ScopedDevice(device):
            self.world_time = wp.zeros(w, dtype=float)
            self.stage_end = wp.zeros(w, dtype=float)
            self.start_rot = wp.zeros((w, j), dtype=wp.quat)
            self.target_rot = wp.zeros((w, j), dtype=wp.quat)
            self.offsets = wp.array(sim_character.offsets.astype(np.float32), dtype=wp.vec3)
            self.parents = wp.array(np.asarray(character.parents, dtype=np.int32), dtype=int)
            self.body_of_joint = wp.array(self.scene.body_of_joint.astype(np.int32), dtype=int)
            self.scratch_rot = wp.zeros((w, j), dtype=wp.quat)
            self.scratch_pos = wp.zeros((w, j), dtype=wp.vec3)
            self.q_ref = wp.zeros(model.particle_count, dtype=wp.vec3)
            self.disp = wp.zeros(model.particle_count, dtype=float)
            self.above_tol = wp.zeros(w, dtype=int)
            self.above_strict = wp.zeros(w, dtype=int)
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
            self.prev_rot = wp.zeros((w, j), dtype=wp.quat)
            self.prev_pos = wp.zeros((w, j), dtype=wp.vec3)
            self.skin_joint = self.skin_weight = None
            if skin is not None:
                self.skin_joint = wp.array(np.asarray(skin.indices, np.int32), dtype=wp.int32)
                self.skin_weight = wp.array(np.asarray(skin.weights, np.float32), dtype=float)
        _check_carry(settings, skin is not None)
        self._graph = None
        self._shapes_per_world = int(np.max(np.diff(model.shape_world_start.numpy()[:model.world_count + 1]),
                                            initial=0))
        determinism.apply(settings.deterministic, self._shapes_per_world)
        self._active_flag = int(newton.ParticleFlags.ACTIVE)
        self._timer = FrameTimer(device)
        self._ahead: _AheadBuffers | None = None  # settle.frames_ahead's buffers, made on its first stream
        # summed over this settler's streams, its build first; take_stats() hands it on
        self.stats = StreamStats(build_s=time.perf_counter() - t_build)

    def configure(self, settings: SettleSettings) -> None:
        """Change step, iteration and convergence settings without rebuilding the model (not self-contact)."""
        fixed = ("self_contact", "tile_solve", "shared_topology", "deterministic", "origin", "interleave_worlds",
                 "world_minor_sweep", "fused_sweep", "lean_bending", "sweep_block_dim", "sweep_max_registers",
                 "sweep_min_blocks", "sweep_shared_spill")
        if any(getattr(settings, k) != getattr(self.settings, k) for k in fixed):
            raise ValueError("self-contact, tile solve, shared topology, deterministic mode, the colour order, the "
                             "sweep's mirror, its fusion and launch and the origin are fixed when the solver is "
                             "built; make a new BatchSettler")
        _check_carry(settings, self.skin_joint is not None)
        self.settings = settings
        self.solver.iterations = settings.iterations
        self.solver.chebyshev_rho = float(settings.chebyshev_rho)
        self._apply_contact_scale()
        self._graph = None  # the captured frame depends on substeps, dt and the contact stiffness

    def _apply_contact_scale(self) -> None:
        scale = float(self.settings.contact_scale)
        ke = self._contact_stiffness * scale
        # VBD averages the particle side (soft_contact_ke, a launch argument: baked into a captured graph) with the
        # shape's material: both are scaled, so the contact is `scale` x stiffer and the residual weighs it so
        self.model.soft_contact_ke = ke
        self.model.shape_material_ke.assign((self._shape_ke * scale).astype(self._shape_ke.dtype))
        self.meter.ke = ke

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
            if s.skin_carry:
                wp.copy(self.prev_rot, self.scratch_rot)
                wp.copy(self.prev_pos, self.scratch_pos)
            self._drive(self.state_out)
            if s.skin_carry:
                self._carry()
            if step % s.collide_every == 0:
                self._collide()
            self.solver.step(self.state_in, self.state_out, self.control, self.contacts, dt)
            self._damp(dt)
            self.state_in, self.state_out = self.state_out, self.state_in
        if s.substeps % 2 == 1:
            # keep buffers where a replayed graph expects them
            wp.copy(self.state_out.particle_q, self.state_in.particle_q)
            wp.copy(self.state_out.particle_qd, self.state_in.particle_qd)
            if self.model.body_count:
                wp.copy(self.state_out.body_q, self.state_in.body_q)
            self.state_in, self.state_out = self.state_out, self.state_in
        self.above_tol.zero_()
        self.above_strict.zero_()
        self.max_disp.zero_()
        wp.launch(kernels.frame_residual, dim=self.model.particle_count, device=self.device,
                  inputs=[self.state_in.particle_q, self.q_ref, self.model.particle_world, self.world_active,
                          float(s.tolerance_cm), float(s.strict_tolerance_cm), self.disp, self.above_tol,
                          self.above_strict, self.max_disp, self.non_finite])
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
        self._collide()
        self.meter.evaluate(self.state_in.particle_q, self.state_in.body_q, self.world_active,
                            float(s.equilibrium_tol))

    def _damp(self, dt: float) -> None:
        """Velocity damping over one step: settle.damping_rate while the body moves, settle.hold_damping_rate once
        it is at the pose (the hold's equilibrium does not depend on it, only how soon the cloth comes to rest)."""
        s = self.settings
        moving, held = float(np.exp(-s.damping_rate * dt)), float(np.exp(-s.hold_damping_rate * dt))
        if moving == held:
            if s.damping_rate > 0.0:
                wp.launch(kernels.damp_velocity, dim=self.model.particle_count, device=self.device,
                          inputs=[self.state_out.particle_qd, moving])
            return
        wp.launch(kernels.damp_velocity_held, dim=self.model.particle_count, device=self.device,
                  inputs=[self.state_out.particle_qd, self.model.particle_world, self.world_time, self.stage_end,
                          moving, held, int(s.starts_on_pose)])

    def _carry(self) -> None:
        """The skin carries the cloth over this step (settle.skin_carry): every vertex moves with its bones from
        the last drive to this one, and the step's start pose of the body becomes its end pose, so the friction
        sees the cloth's slip on the body and not the body's motion again (VBD takes the body's motion over a step
        from the two states' body_q)."""
        wp.launch(kernels.carry_with_skin, dim=self.model.particle_count, device=self.device,
                  inputs=[self.model.particle_world, self.scene.particles_per_world, self.world_active,
                          self.skin_joint, self.skin_weight, self.prev_rot, self.prev_pos, self.scratch_rot,
                          self.scratch_pos, self.state_in.particle_q])
        if self.model.body_count:
            wp.copy(self.state_in.body_q, self.state_out.body_q)

    def _collide(self) -> None:
        self.collider.collide(self.state_in, self.contacts)
        wp.launch(kernels.track_peak_count, dim=1, device=self.device,
                  inputs=[self.contacts.soft_contact_count, self.contact_peak])

    def check_contact_capacity(self, peak: int | None = None) -> int:
        """The peak body-contact count so far (read now, or `peak` as a snapshot read it); raises
        ContactCapacityError if contacts were dropped."""
        peak = int(self.contact_peak.numpy()[0]) if peak is None else int(peak)
        capacity = int(self.pipeline.soft_contact_max)
        if peak > capacity:
            raise ContactCapacityError(
                f"{peak} body contacts in one step, {capacity} slots ({capacity / self.model.particle_count:g} per "
                f"particle): contacts past the capacity are dropped and the cloth would sink into the body; raise "
                f"contact.max_per_particle to at least {np.ceil(10 * peak / self.model.particle_count) / 10:g} "
                f"(0: a slot per particle-proxy pair)")
        return peak

    def _frame(self) -> None:
        if determinism.apply(self.settings.deterministic, self._shapes_per_world):
            self._graph = None  # another settler of this process changed the modules' mode: they recompile
        cuda = wp.get_device(self.device).is_cuda
        if cuda and self.settings.use_cuda_graph and not self.settings.self_contact:
            if self._graph is None:
                with wp.ScopedCapture(device=self.device) as cap:
                    self._simulate_frame()
                self._graph = cap.graph
            wp.capture_launch(self._graph)
        else:
            self._simulate_frame()

    def take_stats(self) -> StreamStats:
        """The stream counters since the last call (frames, occupancy, GPU time), and start new ones."""
        out, self.stats = self.stats, StreamStats()
        return out

    def _set_flags(self, active: np.ndarray) -> None:
        if self.colour_order is not None:
            self.colour_order.use(bool(active.all()))
        self.world_active.assign(active.astype(np.int32))
        wp.launch(kernels.set_particle_flags, dim=self.model.particle_count, device=self.device,
                  inputs=[self.model.particle_world, self.world_active, self._active_flag, self.model.particle_flags])

    def _gather(self, worlds: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions (n, V, 3), last-frame displacements (n, V) and force residuals (n, V) of the given worlds."""
        count = self._gather_launch(worlds)
        return self._gathered(len(worlds), *(a[:count].numpy() for a in (self.gather_q, self.gather_d,
                                                                          self.gather_r)))

    def _gather_launch(self, worlds: np.ndarray) -> int:
        """Queue the gather of the given worlds into gather_q / _d / _r; returns the entries it fills."""
        v = self.scene.particles_per_world
        n = len(worlds)
        self.gather_ids.assign(np.pad(worlds.astype(np.int32), (0, self.num_worlds - n)))
        wp.launch(kernels.gather_worlds_vec3, dim=n * v, device=self.device,
                  inputs=[self.state_in.particle_q, self.gather_ids, v, self.gather_q])
        wp.launch(kernels.gather_worlds_float, dim=n * v, device=self.device,
                  inputs=[self.disp, self.gather_ids, v, self.gather_d])
        wp.launch(kernels.gather_worlds_float, dim=n * v, device=self.device,
                  inputs=[self.meter.residual, self.gather_ids, v, self.gather_r])
        return n * v

    def _gathered(self, n: int, q: np.ndarray, d: np.ndarray, r: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The gather's host copies as (n, V, 3) positions in the character's frame, (n, V) displacements and
        residuals, in float64."""
        v = self.scene.particles_per_world
        return (q[: n * v].reshape(n, v, 3).astype(np.float64) + self.origin,
                d[: n * v].reshape(n, v).astype(np.float64), r[: n * v].reshape(n, v).astype(np.float64))

    # -- many poses ------------------------------------------------------------------------------------------
    def run_stream(self, start_positions: np.ndarray, target_rotations: np.ndarray,
                   start_rotations: np.ndarray | None = None,
                   on_done: Callable[[PoseResult], None] | None = None,
                   on_frame: Callable[[int, int], None] | None = None,
                   overlap_on_frame: bool = False) -> list[PoseResult]:
        """Settle every pose of `target_rotations` (N, J, 4), refilling worlds as they finish.

        start_positions: (V, 3) shared, or (N, V, 3) per pose; start_rotations: None (the bind pose), (J, 4) or
        (N, J, 4). `on_done` gets each result as it finishes, `on_frame(frame, poses_done)` after every frame.
        `overlap_on_frame`: call it once the next frame is launched, so that host work which does not touch the
        settler (writing finished poses) runs while the GPU computes, not between frames.
        Returns the results in input order.
        """
        n = len(target_rotations)
        if n == 0:
            return []
        feed = _PoseFeed(self, start_positions, target_rotations, start_rotations)
        slots = _WorldSlots(self.num_worlds, self.scene.particles_per_world, self.settings)
        results: list[PoseResult | None] = [None] * n
        done_count = 0
        frame = busy_world_frames = 0
        gpu_s = between_s = wake_s = 0.0
        t0 = time.perf_counter()
        self._load(feed, slots, np.arange(self.num_worlds))
        late = None  # overlap_on_frame: the last frame's (frame, poses done), for on_frame once the next is launched
        if self.settings.frames_ahead_on(wp.get_device(self.device).is_cuda):
            return self._run_ahead(feed, slots, results, on_done, on_frame, t0)
        phases = PhaseClock()  # the loop's wall time by phase (StreamStats)
        lap, clock = phases.lap, time.perf_counter
        try:
            while done_count < n:
                raise_if_requested()  # a Ctrl-C whose KeyboardInterrupt a finalizer swallowed stops here
                frame += 1
                t = clock()
                self._timer.begin()
                self._frame()
                self._timer.finish()
                t = lap("launch", t)
                if late is not None:
                    on_frame(*late)
                    late = None
                    t = lap("handover", t)
                self.check_contact_capacity()  # the frame's first read-back: the host waits for the frame here
                self._timer.woke()
                t = lap("wait", t)
                gpu_s += self._timer.seconds()
                gap, wake = self._timer.between()
                between_s, wake_s = between_s + gap, wake_s + wake
                busy = slots.pose >= 0
                busy_world_frames += int(busy.sum())
                finished, failure, nonfin = self._judge(slots, busy, [a.numpy() for a in self._readbacks()[1:]])
                t = lap("verdicts", t)
                if len(finished):
                    for r in self._harvest(slots, finished, nonfin, failure):
                        results[r.index] = r
                        done_count += 1
                        if on_done is not None:
                            on_done(r)
                    t = lap("harvest", t)
                    self._load(feed, slots, finished)
                    t = lap("refill", t)
                if on_frame is not None:
                    if overlap_on_frame:
                        late = (frame, done_count)
                    else:
                        on_frame(frame, done_count)
                        t = lap("handover", t)
            if late is not None:
                on_frame(*late)
            wp.synchronize_device(self.device)
        finally:  # a stream stopped early (Ctrl-C, a capacity error) still counts the frames it ran
            self.stats += StreamStats(frame, frame * self.num_worlds, busy_world_frames, time.perf_counter() - t0,
                                      gpu_s, between_s=between_s, wake_s=wake_s,
                                      **phases.fields())
        return results  # type: ignore[return-value]

    def _harvest(self, slots: _WorldSlots, finished: np.ndarray, nonfin: np.ndarray,
                 failure: np.ndarray) -> list[PoseResult]:
        """The results of the worlds in `finished` (positions, residuals, verdicts), read back from the device."""
        return self._results(_Finished.of(slots, finished, nonfin, failure), *self._gather(finished))

    def _results(self, done: _Finished, pos: np.ndarray, disp: np.ndarray, res: np.ndarray) -> list[PoseResult]:
        s = self.settings
        now = time.perf_counter()
        out = []
        for row in range(len(done.pose)):
            bad = bool(done.nonfin[row]) or not np.isfinite(pos[row]).all()
            why = done.failure[row] or ("non-finite: NaN/inf positions" if bad else "")
            out.append(PoseResult(int(done.pose[row]), pos[row], why == "", int(done.frames[row]),
                                  float(np.percentile(disp[row], s.percentile)), float(done.last_max[row]), bad,
                                  int(done.frames[row] * s.substeps), now - done.t0[row], why,
                                  float(np.percentile(res[row], s.equilibrium_percentile)),
                                  float(np.percentile(res[row], 99.0)), float(res[row].max())))
        return out

    def _readbacks(self) -> list[wp.array]:
        """What the host reads of every frame, in _judge's order after the contact peak: the contact peak, each
        world's largest displacement, vertices over the tolerance, over the stricter one, summed log residual,
        vertices over the residual tolerance, non-finite count, kinetic energy, largest edge strain."""
        return [self.contact_peak, self.max_disp, self.above_tol, self.above_strict, self.meter.log_sum,
                self.meter.above_tol, self.non_finite, self.kinetic, self.max_strain]

    def _judge(self, slots: _WorldSlots, busy: np.ndarray, reads: list[np.ndarray]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One frame of the state machine from its read-backs (`_readbacks` but the contact peak), the solver's
        per-world modes updated: (worlds finished, each world's failure reason, each world's non-finite flag)."""
        max_disp, above, above_strict, log_sum, above_res, non_finite, kinetic, max_strain = reads
        s = self.settings
        slots.last_max[busy] = max_disp[busy]
        strict = above_strict if s.strict_tolerance_cm < s.tolerance_cm else None
        start_polish, advance, converged_now = slots.step(busy, above, above_res,
                                                          log_sum / self.scene.particles_per_world, strict)
        if start_polish.any() or advance.any():
            if advance.any():
                self.stage_end.assign(slots.stage_end)
            self.solver.polish.assign(slots.unbiased())
        nonfin = non_finite > 0
        slots.watch_energy(busy, kinetic)
        failure = self._failure_verdicts(busy, nonfin, max_strain, slots.last_max, slots.rise, converged_now,
                                         slots.frames, slots.history)
        return np.flatnonzero(busy & (converged_now | (failure != ""))), failure, nonfin

    def _run_ahead(self, feed: _PoseFeed, slots: _WorldSlots, results: list, on_done, on_frame,
                   t0: float) -> list[PoseResult]:
        """run_stream with each frame launched before the last one's verdicts are read (`settle.frames_ahead`).

        The host waits for frame k while frame k + 1 is queued behind it, so the GPU runs on while the host judges
        frame k, hands out its results and refills its worlds. Every read-back of frame k comes from pinned copies
        taken in stream order right after it (_PinnedCopy); what the host changes (a refill, a polish, a next
        stage) is queued behind frame k + 1 and acts from frame k + 2. A world that finished on frame k runs
        frame k + 1 as well, and its result is gathered after that frame (the frames it records count it); the
        reads of frame k + 1 for a world refilled in between are the old pose's and are skipped."""
        if self._ahead is None:
            self._ahead = _AheadBuffers(self)
        snaps, timers, gathered = self._ahead.snaps, self._ahead.timers, self._ahead.gathered
        n, w = len(results), self.num_worlds
        phases = PhaseClock()
        lap, clock = phases.lap, time.perf_counter
        frame = done_count = busy_world_frames = 0
        gpu_s = between_s = 0.0
        stale = np.zeros(w, dtype=bool)  # refilled behind the frame in flight: its reads are the old pose's
        pending: _Finished | None = None  # finished on the last frame judged, gathered after the frame that followed
        late = None

        def launch(k: int) -> None:
            timers[k % 3].begin()
            self._frame()
            timers[k % 3].finish()
            snaps[k % 2].take()

        try:
            t = clock()
            launch(1)
            frame = 1
            t = lap("launch", t)
            while done_count < n:
                raise_if_requested()  # a Ctrl-C whose KeyboardInterrupt a finalizer swallowed stops here
                k = frame
                ahead = bool((slots.pose >= 0).any())  # some world holds a pose on frame k + 1
                if ahead:
                    launch(k + 1)
                    frame = k + 1
                t = lap("launch", t)
                if late is not None:
                    on_frame(*late)
                    late = None
                    t = lap("handover", t)
                reads = snaps[k % 2].read()  # waits for frame k
                self.check_contact_capacity(reads[0][0])
                t = lap("wait", t)
                gpu_s += timers[k % 3].seconds()
                if k > 1:  # (the third timer holds frame k + 1, in flight)
                    between_s += timers[k % 3].gap_after(timers[(k - 1) % 3])
                extra = 0  # worlds that ran frame k as their finished pose's extra frame
                if pending is not None:  # gathered right after frame k, before frame k + 1
                    extra = len(pending.pose)
                    for r in self._results(pending, *self._gathered(len(pending.pose), *gathered.views())):
                        results[r.index] = r
                        done_count += 1
                        if on_done is not None:
                            on_done(r)
                    pending = None
                    t = lap("harvest", t)
                busy = (slots.pose >= 0) & ~stale
                busy_world_frames += int(busy.sum()) + extra  # as the poses' own frames count them
                finished, failure, nonfin = self._judge(slots, busy, reads[1:])
                slots.ke[stale] = 0.0  # a refilled world's energy watch starts from its own first frame
                slots.rise[stale] = 0
                stale[:] = False
                t = lap("verdicts", t)
                if len(finished):
                    pending = _Finished.of(slots, finished, nonfin, failure, extra_frames=1)
                    gathered.take(self._gather_launch(finished))  # behind frame k + 1: the state after it
                    t = lap("harvest", t)
                    self._load(feed, slots, finished)
                    stale[finished[slots.pose[finished] >= 0]] = True
                    t = lap("refill", t)
                if on_frame is not None:
                    late = (k, done_count)
                if not ahead and pending is None and done_count < n:
                    raise RuntimeError(f"the stream stalled: {n - done_count} poses neither loaded nor finished")
            if late is not None:
                on_frame(*late)
            wp.synchronize_device(self.device)
        finally:  # a stream stopped early (Ctrl-C, a capacity error) still counts the frames it ran
            self.stats += StreamStats(frame, frame * w, busy_world_frames, time.perf_counter() - t0, gpu_s,
                                      between_s=between_s, **phases.fields())
        return results

    def _load(self, feed: _PoseFeed, slots: _WorldSlots, which: np.ndarray) -> None:
        """Load the next poses of `feed` into the worlds `which` (some may get none and go idle), reset them on
        the device, and freeze the idle ones."""
        v = self.scene.particles_per_world
        reset = np.zeros(self.num_worlds, dtype=np.int32)
        for slot in which:
            p = feed.next_pose()
            slots.pose[slot] = -1 if p is None else p
            if p is None:
                continue
            slots.new_pose(slot)
            feed.put(slot, p)
            reset[slot] = 1
        if reset.any():
            slots.start_stage(np.flatnonzero(reset), 1)
            feed.upload()
            self.stage_end.assign(slots.stage_end)
            self.solver.polish.assign(slots.unbiased())
            self.reset_mask.assign(reset)
            wp.launch(kernels.reset_worlds, dim=self.model.particle_count, device=self.device,
                      inputs=[self.reset_mask, feed.start_dev, int(feed.per_pose_start), v, self.state_in.particle_q,
                              self.state_in.particle_qd, self.q_ref, self.disp])
            wp.launch(kernels.reset_world_time, dim=self.num_worlds, inputs=[self.reset_mask, self.world_time],
                      device=self.device)
            self._drive(self.state_in)  # the body starts at the start pose, with no jump from the last pose
            self.non_finite.zero_()  # counts are per frame of a pose; stale ones of the previous pose are cleared
        self._set_flags(slots.pose >= 0)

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
            failure=[r.failure for r in res],
        )


@dataclass
class _Finished:
    """What the host knew of finished worlds when it judged them (their slots may be refilled before their
    positions are read back)."""

    pose: np.ndarray
    frames: np.ndarray
    last_max: np.ndarray
    t0: np.ndarray
    nonfin: np.ndarray
    failure: np.ndarray

    @staticmethod
    def of(slots: _WorldSlots, worlds: np.ndarray, nonfin: np.ndarray, failure: np.ndarray,
           extra_frames: int = 0) -> _Finished:
        return _Finished(slots.pose[worlds].copy(), slots.frames[worlds] + extra_frames,
                         slots.last_max[worlds].copy(), slots.t0[worlds].copy(), nonfin[worlds].copy(),
                         failure[worlds].copy())


class _PinnedCopy:
    """Host copies of device arrays, taken in stream order behind whatever is queued and waited for by an event:
    the host reads frame k's copies while frame k + 1 runs. Pinned on a GPU, so that the copies are
    asynchronous; plain copies on the CPU."""

    def __init__(self, device, sources: list[wp.array]):
        cuda = wp.get_device(device).is_cuda
        self.src = sources
        self.dst = [wp.empty(a.shape, dtype=a.dtype, device="cpu", pinned=cuda) for a in sources]
        self.event = wp.Event(device) if cuda else None
        self.stream = wp.get_stream(device) if cuda else None

    def take(self, count: int = 0) -> None:
        """Queue the copies (the first `count` entries of each; 0: all)."""
        for dst, src in zip(self.dst, self.src, strict=True):
            wp.copy(dst, src, count=count)
        if self.event is not None:
            self.stream.record_event(self.event)

    def read(self) -> list[np.ndarray]:
        """The copies once they have landed, copied out (the state machine keeps some, e.g. the kinetic energy,
        and the next take() writes the same host memory)."""
        return [v.copy() for v in self.views()]

    def views(self) -> list[np.ndarray]:
        """The copies once they have landed, as views valid until the next take()."""
        if self.event is not None:
            wp.synchronize_event(self.event)
        return [d.numpy() for d in self.dst]


class _AheadBuffers:
    """A settler's buffers for frames ahead: two copies of the frame's read-backs (BatchSettler._readbacks; frames k
    and k + 1 in flight), three frame timers (the gap from frame k - 1 to k is read while k + 1 runs) and the
    host copies of the finished worlds' gather (gather_q / _d / _r)."""

    def __init__(self, settler: BatchSettler):
        self.snaps = tuple(_PinnedCopy(settler.device, settler._readbacks()) for _ in range(2))
        self.timers = tuple(FrameTimer(settler.device) for _ in range(3))
        self.gathered = _PinnedCopy(settler.device, [settler.gather_q, settler.gather_d, settler.gather_r])


class _PoseFeed:
    """The poses of one run_stream call and their start shapes / start poses, handed to worlds in input order."""

    def __init__(self, settler: BatchSettler, start_positions: np.ndarray, target_rotations: np.ndarray,
                 start_rotations: np.ndarray | None):
        w, v = settler.num_worlds, settler.scene.particles_per_world
        j = len(settler.character.joint_names)
        self.settler = settler
        self.n = len(target_rotations)
        self.starts = (np.asarray(start_positions, dtype=np.float64) - settler.origin).astype(np.float32)
        self.per_pose_start = self.starts.ndim == 3
        if self.per_pose_start and len(self.starts) != self.n:
            raise ValueError(f"{len(self.starts)} start shapes for {self.n} poses")
        self.srot_all = settler.character.bind_rotations if start_rotations is None else np.asarray(start_rotations)
        self.per_pose_rot = self.srot_all.ndim == 3
        self.targets = np.asarray(target_rotations, dtype=np.float32)
        with wp.ScopedDevice(settler.device):
            self.start_dev = wp.array((np.zeros((w, v, 3), np.float32) if self.per_pose_start
                                       else self.starts).reshape(-1, 3), dtype=wp.vec3)
        self.start_host = np.zeros((w, v, 3), dtype=np.float32) if self.per_pose_start else None
        first = self.srot_all[0] if self.per_pose_rot else self.srot_all
        self.srot_host = np.broadcast_to(np.asarray(first, np.float32), (w, j, 4)).copy()
        self.trot_host = self.srot_host.copy()
        self._next = 0

    def next_pose(self) -> int | None:
        if self._next >= self.n:
            return None
        self._next += 1
        return self._next - 1

    def put(self, slot: int, p: int) -> None:
        self.trot_host[slot] = self.targets[p]
        if self.per_pose_rot:
            self.srot_host[slot] = self.srot_all[p]
        if self.per_pose_start:
            self.start_host[slot] = self.starts[p]

    def upload(self) -> None:
        if self.per_pose_start:
            self.start_dev.assign(self.start_host.reshape(-1, 3))
        self.settler.start_rot.assign(self.srot_host)
        self.settler.target_rot.assign(self.trot_host)


class _WorldSlots:
    """Per-world bookkeeping of run_stream on the host: which pose a world holds, its stage, and the convergence
    state machine (still by displacement -> polish -> balanced by force residual -> next stage or converged)."""

    def __init__(self, w: int, v: int, s: SettleSettings):
        self.s = s
        self.pose = -np.ones(w, dtype=np.int64)  # which pose each world holds (-1: idle)
        self.frames = np.zeros(w, dtype=np.int64)
        self.streak = np.zeros(w, dtype=np.int64)  # frames in a row at rest (displacement)
        self.strict_streak = np.zeros(w, dtype=np.int64)  # ... at the stall exits' stillness (stall_tolerance_cm)
        self.eq_streak = np.zeros(w, dtype=np.int64)  # frames in a row in equilibrium (force residual), polishing
        self.stage = np.zeros(w, dtype=np.int64)  # 1..stages
        self.stage_frames = np.zeros(w, dtype=np.int64)
        self.polish = np.zeros(w, dtype=np.int32)
        self.polish_frames = np.zeros(w, dtype=np.int64)
        self.best_res = np.full(w, np.inf)  # lowest mean log residual while polishing
        self.since_best = np.zeros(w, dtype=np.int64)  # polish frames since it last fell by 2 %
        self.stage_end = np.zeros(w, dtype=np.float32)
        self.t0 = np.zeros(w)
        self.last_max = np.zeros(w)
        self.rise = np.zeros(w, dtype=np.int64)  # frames in a row with growing kinetic energy
        self.ke = np.zeros(w)
        self.history = np.zeros((w, 60))  # per-frame max displacement, for the oscillation verdict
        self.held = np.zeros(w, dtype=bool)
        self.v = v
        self.allowed = int(np.floor((1.0 - s.percentile / 100.0) * v))
        self.allowed_res = int(np.floor((1.0 - s.equilibrium_percentile / 100.0) * v))
        self.stages = max(1, int(s.stages))
        self.stage_s = s.transition_s / self.stages
        # convergence is only tested once the body has reached the stage's pose
        self.move_frames = 0 if s.starts_on_pose else int(np.ceil(self.stage_s * s.fps))

    def new_pose(self, slot: int) -> None:
        self.frames[slot] = 0
        self.rise[slot] = 0
        self.ke[slot] = 0.0
        self.history[slot] = 0.0
        self.t0[slot] = time.perf_counter()

    def start_stage(self, slots: np.ndarray, stage) -> None:
        self.stage[slots] = stage
        self.stage_frames[slots] = 0
        self.streak[slots] = 0
        self.strict_streak[slots] = 0
        self.eq_streak[slots] = 0
        self.polish[slots] = 0
        self.polish_frames[slots] = 0
        self.best_res[slots] = np.inf
        self.since_best[slots] = 0
        self.stage_end[slots] = np.float32(self.stage_s) * stage

    def step(self, busy: np.ndarray, above: np.ndarray, above_res: np.ndarray,
             log_res: np.ndarray | None = None, above_strict: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        """One frame of the state machine from the counts of vertices over the displacement and residual
        tolerances, each world's mean log residual (None: no stall test) and the count over the stall exits'
        stricter stillness (None: `above`): (worlds that start polishing, worlds that go on to their next stage,
        worlds converged)."""
        s = self.s
        self.frames[busy] += 1
        self.stage_frames[busy] += 1
        self.held = self.stage_frames > self.move_frames  # the body has reached this stage's pose
        quiet = (above <= self.allowed) & self.held
        self.streak = np.where(quiet, self.streak + 1, 0)
        still = self.streak >= s.consecutive_frames
        if above_strict is None:
            still_strict = still
        else:
            self.strict_streak = np.where((above_strict <= self.allowed) & self.held, self.strict_streak + 1, 0)
            still_strict = self.strict_streak >= s.consecutive_frames
        if s.polish:
            start_polish = busy & still & (self.polish == 0)
            polishing = busy & (self.polish == 1)
            # with the unbiased guess from a pose's first step the polish changes nothing in the solver, so a held
            # world counts its balanced frames at once: consecutive frames quiet and balanced are also frames still
            counting = (busy & self.held) if s.unbiased_from == "start" else polishing
            balanced = counting & quiet & (above_res <= self.allowed_res)
            self.eq_streak = np.where(balanced, self.eq_streak + 1, 0)
            self.polish_frames[polishing] += 1
            stalled = np.zeros(len(busy), dtype=bool)
            if log_res is not None and s.polish_stall_frames > 0:
                improved = polishing & (log_res < self.best_res + np.log(0.98))
                self.best_res = np.where(improved, log_res, self.best_res)
                self.since_best = np.where(improved, 0, self.since_best + polishing)
                stalled = self.since_best >= s.polish_stall_frames
            stage_done = (self.eq_streak >= s.balanced_frames) | (
                polishing & still_strict & ((self.polish_frames >= s.polish_max_frames) | stalled))
        else:
            start_polish = np.zeros(len(busy), dtype=bool)
            stage_done = still.copy()
        last_stage = self.stage >= self.stages
        # an intermediate stage that does not come to rest in time moves on; the last one decides
        stage_done |= busy & ~last_stage & (self.stage_frames >= s.stage_max_frames)
        advance = busy & stage_done & ~last_stage
        self.polish[start_polish] = 1
        if advance.any():
            self.start_stage(np.flatnonzero(advance), self.stage[advance] + 1)
        return start_polish, advance, busy & stage_done & last_stage

    def unbiased(self) -> np.ndarray:
        """(w,) int32 per-world flags of the solver's unbiased guess: the polishing worlds, or every world with
        `unbiased_from = "start"`."""
        if self.s.unbiased_from == "start":
            return np.ones_like(self.polish)
        return self.polish

    def watch_energy(self, busy: np.ndarray, ke: np.ndarray) -> None:
        """Kinetic energy rising on the held pose (an explosion in the making) and the displacement history."""
        self.rise = np.where(self.held & (ke > self.ke * 1.0001) & (ke > 1e-3 * self.v), self.rise + 1, 0)
        self.ke = ke
        self.history[busy] = np.roll(self.history[busy], -1, axis=1)
        self.history[busy, -1] = self.last_max[busy]

