"""Every setting the simulation reads, as plain frozen dataclasses: no Warp, no Newton, no trimesh.

These are the config's simulation sections ([material], [contact], [settle], [drape], [quality], [stability]),
field for field, so a config value and the parameter it sets are the same name. They live apart from the solver
code so that `pipeline.config`, and the commands that only read a config (train, knn-poses, poses, export-anim),
never start the physics engines (importing Newton costs seconds). The modules that use them re-export them
(`sim.settle.SettleSettings` is this one).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

# the units a garment or character file may be given in, to the project's centimetres
UNIT_TO_CM = {"m": 100.0, "cm": 1.0, "mm": 0.1, "in": 2.54}


@dataclass(frozen=True)
class ClothMaterial:
    """Cloth constants in cm-g-s units: stiffness in dyn/cm (= g/s^2), bending in dyn*cm."""

    density: float = 0.02  # g/cm^2 (200 g/m^2 jersey)
    stretch_stiffness: float = 1.0e5  # tri_ke (100 N/m: cotton jersey)
    area_stiffness: float = 1.0e5  # tri_ka
    stretch_damping: float = 1.5e-2  # tri_kd
    bending_stiffness: float = 5.0  # edge_ke
    bending_damping: float = 1.0e-2  # edge_kd
    particle_radius: float = 0.3  # cm: the cloth's contact thickness
    # False: bending keeps the authored shape (collar, hems) as its rest state; True: pulls every fold flat
    flat_rest_angle: bool = False


@dataclass(frozen=True)
class ContactSettings:
    stiffness: float = 1.0e5  # dyn/cm
    damping: float = 10.0
    friction: float = 0.3
    gap: float = 0.5  # cm of detection slack beyond the particle radius
    friction_epsilon: float = 0.01  # cm/s: below this sliding speed friction acts as static (VBD's smoothing)
    # body-contact slots per cloth particle (Newton's soft_contact_max = this x all particles, shared by every world
    # of a model); 0 = Newton's default, one slot per particle-proxy pair (about 40 M at 256 worlds of the shirt).
    # Newton's contact-dual update (60 launches a frame) and contact init (20) span every slot, used or not: 11.8
    # ms of a 192 ms frame at Newton's sizing (H200 profile, 2026-12-24). Peak use measured: 0.59 a particle.
    # The settle tracks the peak count and stops with ContactCapacityError (resumable) rather than drop contacts
    max_per_particle: float = 3.0
    # body contacts one thread a particle over its world's capsules (sim.capsule_contacts) instead of Newton's
    # thread a particle-shape pair and unused rigid phases: the same contacts (CPU: the settle to the bit; H200:
    # the same 969677 contacts at 256 worlds, 5.4x faster a collide, 1.25x a frame: docs/benchmarks/
    # levers_2026-12-24.md). A body with a mesh collider keeps Newton's (with a warning)
    capsule_kernel: bool = True


# contact settings that size buffers or choose a kernel, not results: left out of every content key (rest drape,
# cache fingerprint), so raising the capacity after a ContactCapacityError resumes the run
CONTACT_CAPACITY_KEYS = ("max_per_particle", "capsule_kernel")


def contact_result_keys(contact: dict) -> dict:
    """The contact settings (as a dict) that change results: what content keys hash."""
    return {k: v for k, v in contact.items() if k not in CONTACT_CAPACITY_KEYS}


# settle settings that shape the fused sweep's CUDA launch, not its arithmetic (the same bits): left out of every
# content key, so a run resumes and a drape is reused under another launch shape
SETTLE_LAUNCH_KEYS = ("sweep_block_dim", "sweep_max_registers", "sweep_min_blocks", "sweep_shared_spill")


def settle_result_keys(settle: dict) -> dict:
    """The settle settings (as a dict) that can change results: what content keys hash."""
    return {k: v for k, v in settle.items() if k not in SETTLE_LAUNCH_KEYS}


# [settle], one concern a class; SettleSettings joins them (one flat section in the config, as before)


@dataclass(frozen=True)
class SweepLaunch:
    """How the fused sweep's CUDA threads are launched and how many registers each may take (settle.sweep_*).

    A sweep thread gathers its neighbours' positions and walks the adjacency lists, so an SM hides those loads
    only with many warps resident, and a thread's registers set how many fit: an SM has 65 536, given 256 a warp
    at a time, and holds whole blocks (scripts/probes/kernel_registers.py prints the counts). `min_blocks` asks
    the compiler to fit that many blocks of `block_dim` threads on an SM (CUDA's launch bounds), spilling what
    does not fit; `shared_spill` spills to shared memory instead of local memory; `max_registers` caps a thread's
    registers directly (not with `min_blocks`). None of them changes the arithmetic: the same bits."""

    block_dim: int = 256  # Warp's default
    max_registers: int = 0  # 0: the compiler's choice
    min_blocks: int = 0  # 0: no launch bounds
    shared_spill: bool = False

    def kernel_options(self) -> dict:
        """wp.kernel's arguments for this launch."""
        if self.max_registers and self.min_blocks:
            raise ValueError("a register cap and launch bounds do not combine (CUDA's __maxnreg__ and "
                             "__launch_bounds__): set one of settle.sweep_max_registers and settle.sweep_min_blocks")
        if self.min_blocks:
            return {"launch_bounds": (self.block_dim, self.min_blocks), "enable_cuda_smem_spilling": self.shared_spill}
        return {"cuda_max_registers": self.max_registers or None, "enable_cuda_smem_spilling": self.shared_spill}


@dataclass(frozen=True)
class TimeStepping:
    """How the solver steps: its cost per simulated second."""

    fps: float = 60.0  # frames per simulated second; convergence is tested once per frame
    substeps: int = 20  # solver steps per frame (small steps: VBD's few iterations leave less sag bias)
    iterations: int = 3  # VBD iterations per step
    # Chebyshev acceleration of each step's iterations (sim.quasistatic; the VBD paper's section 3.8): the estimated
    # contraction per sweep, 0 < rho < 1; 0: off. 0.9 with tolerance_cm 0.02: H100, full shirt, 128 poses, 1.31x
    # the poses/s, every pose balanced, model error +1.0 % (docs/benchmarks/residual_floor.md)
    chebyshev_rho: float = 0.9
    # velocity decay rate (1/s): each step multiplies velocities by exp(-rate dt), the same damping per second at
    # any substep count (a per-step factor damped 10 substeps half as much as 20). 12.06/s = 0.99 a step at 1/1200 s
    damping_rate: float = 12.06
    # the damping rate (1/s) once the body is at its pose (each stage's hold; from the first step for a start on the
    # pose): the cloth's balance does not depend on it, only how soon it gets there. After the transition the
    # motion falls by about e^(-damping_rate / 2) a second, the decay of an underdamped oscillation, so the hold
    # was bound by the damping, not by the solver. Equal to damping_rate: one rate throughout, as before.
    # (scripts/probes/hold_damping_probe.py, docs/benchmarks/levers_2026-12-24.md, session 65)
    hold_damping_rate: float = 24.0
    collide_every: int = 1  # body-contact detection every N substeps (the gap must cover the motion between)
    # where the simulation's coordinates start: "garment" = the authored garment's bounding-box centre, "world" =
    # the character's origin. float32 positions are finer near 0: the shirt's height (88-153 cm) has 8-16x the
    # ulp of its width, and that round-off is the force residual's floor (docs/benchmarks/residual_floor.md).
    # Fixed when the settler is built; outputs are always in the world frame
    origin: str = "garment"
    use_cuda_graph: bool = True
    # Newton's tiled elasticity kernel (16 threads a vertex, CUDA only) or its plain one (a thread a vertex). Fixed
    # when the solver is built. Plain: at 256 and 1024 worlds one thread a vertex fills the card and the tiles'
    # idle lanes and reductions only cost (H200: 2.05 against 3.88 ms a VBD iteration at 256 worlds, shared;
    # docs/benchmarks/levers_2026-12-24.md); the tiles won at 32 worlds (README.md's ablation row)
    tile_solve: bool = False
    # that kernel reading one copy of the garment for every world (sim.shared_topology): the same results to the
    # bit as Newton's kernel of the same kind, with less memory traffic (1.26x at 256 worlds on an H200)
    shared_topology: bool = True
    # Newton's deterministic mode (warp.DeterministicMode.RUN_TO_RUN): body-contact forces gathered per particle
    # instead of added by atomics per contact record, so the per-colour launch visits its own particles' contacts
    # rather than every record. Fixed when the solver is built. The CPU is deterministic either way; on a GPU its
    # run-to-run effect and its speed are measured by scripts/gpu_job.sh (kernel stage, run `det`). With the fused
    # sweep (the default) Newton's gather does not run: that sweep sums a particle's contacts in one order itself
    # (two GPU runs of 256 poses 0.00 mm apart, session 62), and this mode changes only the other kernels' atomics
    deterministic: bool = False
    # each colour's elasticity threads ordered by vertex, then world, while every world holds a pose
    # (sim.scene.ColourOrder): a warp runs ~1.6 vertices of 32 worlds instead of 32 vertices of one world, the same
    # results to the bit. H200 probe: 1.10x the elasticity sweep at 256 worlds; with world_minor_sweep see below
    interleave_worlds: bool = True
    # the elasticity sweep reads a vertex-major mirror of the positions (sim.shared_topology.WorldMinorMirror,
    # refreshed before each colour): with interleave_worlds a warp's lanes read one neighbour's worlds side by side.
    # The same results to the bit on the CPU. Takes effect with shared_topology and the plain kernel only (any
    # other kernel keeps its own layout: `world_minor_active`). H200, the 5000 + 64 production set at 256 worlds,
    # the two together against neither (session 55): 152.8 against 172.6 ms of GPU time a frame, 294.9 against
    # 309.0 s of wall time, 4990 against 4989 poses ok, 2.1 mm apart (under the repeat noise)
    world_minor_sweep: bool = True

    # one launch a colour (sim.fused_sweep): each particle's body contacts evaluated inside the world-minor sweep,
    # which also writes the truncated position, in place of Newton's scatter over every contact record and its
    # truncation over every particle (the iteration's first colour keeps that one). The same results to the bit on
    # the CPU; on a GPU a particle's contacts are summed in one fixed order, and two runs end 0.00 mm apart. Takes
    # effect with the world-minor sweep (`fused_sweep_active`) and the capsule contact kernel (else a warning).
    # H100, session 62: 173.8 against 197.3 ms a frame at 256 worlds; the 5000 + 96 production set in 220.2
    # against 243.3 s
    fused_sweep: bool = True
    # the fused sweep's bending terms take the dihedral angle's derivative for the one vertex they move
    # (sim.lean_bending), not for all four vertices of the edge as Newton's function does before keeping one: the same
    # results to the bit, about 60 % fewer flops a bending term. Takes effect with the fused sweep. This CPU box, the
    # full shirt over 2 worlds (scripts/probes/fused_sweep_probe.py): 2741 against 3855 ms a frame (1.41x); H200, 512
    # worlds, side by side: 244.4 against 261.7 ms a frame (1.07x; session 63)
    lean_bending: bool = True
    # the fused sweep's CUDA launch (SweepLaunch above): threads a block, and the registers a thread may
    # take, as a cap or as launch bounds (blocks an SM must hold), spilling to local or, with sweep_shared_spill,
    # to shared memory. The same bits whatever they are; CUDA only. An SM has 65 536 registers: the lean sweep
    # compiles to 95 a thread for sm_90, so 256 threads a block fit 16 warps on an SM and 128 threads 20
    # (scripts/probes/kernel_registers.py). H200, 512 worlds, side by side (scripts/probes/fused_sweep_probe.py,
    # session 63): 233.2 ms a frame at 128 threads against 244.4 at 256; a cap of 80 registers (24 warps, 48 bytes
    # spilled a thread) 237.2, of 64 (32 warps, 120 bytes) 292.0; launch bounds of 3 blocks of 256 spilling to shared
    # memory (80 registers, 24 warps) 242.5
    sweep_block_dim: int = 128
    sweep_max_registers: int = 0  # 0: the compiler's choice
    sweep_min_blocks: int = 0  # launch bounds: the compiler fits this many blocks an SM; 0: none
    sweep_shared_spill: bool = False
    # launch each frame before the last one's verdicts are read (run_stream's `_run_ahead`): the GPU goes on with
    # the next frame while the host judges, harvests and refills. Decisions then act one frame later: a finished
    # world runs one more frame (its result is the state after it), a refilled one starts a frame later. auto: on
    # for CUDA (H200, session 57, the production set: 11.5 ms of a 165.7 ms frame were GPU idle between frames,
    # 0.2-0.9 ms with it; poses 0.2 mm from the plain loop's, against 0.3 mm between two plain runs), off on the
    # CPU, whose launches are synchronous (nothing to overlap, one frame more a pose); on; off
    frames_ahead: str = "auto"

    @property
    def sweep_launch(self) -> SweepLaunch:
        """The fused sweep's launch settings."""
        return SweepLaunch(self.sweep_block_dim, self.sweep_max_registers, self.sweep_min_blocks,
                           self.sweep_shared_spill)

    def frames_ahead_on(self, cuda: bool) -> bool:
        """Whether run_stream queues each frame before it reads the last (`frames_ahead`; auto: on a CUDA device)."""
        return cuda if self.frames_ahead == "auto" else self.frames_ahead == "on"

    @property
    def world_minor_active(self) -> bool:
        """Whether the settle sweeps on the world-minor mirror (world_minor_sweep where its kernel applies)."""
        return self.world_minor_sweep and self.shared_topology and not self.tile_solve

    @property
    def fused_sweep_active(self) -> bool:
        """Whether the settle can run the fused sweep (fused_sweep with the world-minor sweep and no self-contact;
        it also needs the capsule contact kernel's per-particle lists: sim.fused_sweep.unsupported)."""
        return self.fused_sweep and self.world_minor_active and not self.self_contact

    @property
    def dt(self) -> float:
        return 1.0 / (self.fps * self.substeps)


@dataclass(frozen=True)
class PosePath:
    """How the body gets from the rest drape to the pose."""

    transition_s: float = 0.5  # rest pose -> target pose (all stages together)
    stages: int = 1  # the pose is reached in this many steps, each brought to rest before the next
    stage_max_frames: int = 90  # an intermediate stage moves on after this many frames even if not at rest
    # "transition": start from the rest drape on the bind pose and move the body to the pose;
    # "skinned": start from the rest drape skinned (LBS) into the pose and pushed out of the simulated capsules,
    # the body already there (no transition); "predicted": the first `predict_from` poses of the random set settle
    # by the transition, and every later pose starts from a regression fitted on them (sim.warm_start), skinned
    # into the pose and pushed out of the capsules, the body already there
    start: str = "transition"
    predict_from: int = 256  # settle.start = "predicted": the seed poses the start regression is fitted on
    # True: every step first moves the cloth with its bones' motion (LBS of the step's increment) and the body's
    # motion is hidden from the friction, so the solver resolves only the cloth's motion relative to the skin (Chaos
    # Cloth's inertia scale 0, per vertex). False: the body drags the cloth by contact and friction, and the
    # cloth's lag behind it depends on dt (issue 39, item 6: docs/benchmarks/dt_agreement_cpu.md)
    skin_carry: bool = False
    # when VBD's guess drops g dt² (sim.quasistatic): "start" = from a pose's first step, so the path to the pose
    # has no dt-dependent sag either (friction kept part of it: H100, full shirt, the garment hung 1.2 cm lower with
    # "still"; CPU full shirt, 5 vs 20 substeps: lowest points 0.1 cm apart, 2-12 cm with "still"; README);
    # "still" = only once a world is still (the polish). The rest drape, which starts in the air, always uses "still"
    unbiased_from: str = "start"


    @property
    def starts_on_pose(self) -> bool:
        """Whether a pose's body is already on the pose at its first step (no transition to wait for)."""
        return self.start in ("skinned", "predicted")

@dataclass(frozen=True)
class Stillness:
    """When a world counts as still (the motion test), and the frame cap."""

    max_frames: int = 240  # cap, transition included
    # per-frame vertex displacement counted as still moving: the force residual test judges the balance. 0.05
    # (session 53): 0.02 took 1.14x the solver work on an H100 for the same model error, and 1.26x the frames on the
    # CPU preview, 0.09 mm apart; the polish's stall and cap exits still wait for stall_tolerance_cm
    # (docs/benchmarks/levers_2026-12-24.md). 0.01 ended the same path 0.3 mm later at 1.2x the work of 0.02
    tolerance_cm: float = 0.05
    percentile: float = 99.0  # share of vertices that must be under the tolerance
    # ... for this many frames in a row: a still world starts to polish, and the polish's stall and cap exits (which
    # give up on the balance) wait for this many frames of their stricter stillness. A balanced world ends sooner:
    # Balance.balanced_frames
    consecutive_frames: int = 5


@dataclass(frozen=True)
class Balance:
    """The equilibrium polish: when a still world counts as balanced (the force residual test)."""

    polish: bool = True  # end each stage with the unbiased guess until the force residual is below equilibrium_tol
    equilibrium_tol: float = 0.1  # net force / weight at the equilibrium_percentile vertex that counts as balanced
    equilibrium_percentile: float = 90.0  # (contact pinches and jitter leave a floor near 1 at p99: docs/benchmarks)
    # frames in a row both quiet (the stillness test) and balanced that end a pose: the balance test's
    # confirmation. 3 (session 64): the same path as 5 ended 2 frames sooner, 0.03 mm away (CPU, full shirt, 4
    # poses; the path noise 2.6 mm). With 3 for the stillness and the stall exits as well, an H200 run of the
    # production set took 3.3 % fewer frames but balanced 4950 of 4989 ok poses against 4972: the stall exit gave up
    # on poses 2 frames sooner. So the exits that give up keep consecutive_frames (docs/benchmarks/levers_2026-12-24.md)
    balanced_frames: int = 3
    # a still world that polishes this long without getting under equilibrium_tol is done anyway (its residual is
    # recorded). In the character's frame the full shirt's float32 floor was about 0.45 at p90; in the garment's
    # (settle.origin) it balances (docs/benchmarks/residual_floor.md)
    polish_max_frames: int = 60
    # ... or whose residual has stalled: its geometric mean over the vertices not 2 % lower for this many polish
    # frames (0: off). On the full shirt the residual reaches its floor before the world is still, and the 60 capped
    # frames moved the garment 0.1-0.25 mm (CPU trace, scripts/probes/polish_trace_probe.py) at a third of its frames
    polish_stall_frames: int = 10
    # the stillness those two exits wait for (cm a frame; 0, or tolerance_cm or more: tolerance_cm, the balanced
    # exit's test): a world that is not balanced ends on the stall test or the polish cap only once it is this
    # still, so a looser tolerance_cm ends the balanced worlds sooner without stopping an unbalanced one that still
    # creeps toward its balance. 0.02: at 0.05 for both exits 2 of 128 H100 poses ended unbalanced that way
    stall_tolerance_cm: float = 0.02


@dataclass(frozen=True)
class Verdicts:
    """Explosion detection, per world and frame: any of these stops the pose as failed (the ladder may retry it)."""

    explode_strain: float = 1.0  # an edge stretched to twice its length
    explode_step_cm: float = 10.0  # a vertex moving 10 cm in one frame (6 m/s at 60 fps)
    energy_growth_frames: int = 15  # kinetic energy rising this many frames in a row on the held pose


@dataclass(frozen=True)
class ClothContacts:
    """Cloth-cloth contact, and the body contact's scale (the fallback ladder's knobs)."""

    self_contact: bool = False
    self_contact_radius: float = 0.2  # cm: distance at which cloth layers push apart
    self_contact_margin: float = 0.3  # cm: detection reach (>= the radius)
    # body contact stiffness = contact.stiffness x this (the fallback ladder's "contact" step for a pose that
    # ends inside the body: at equilibrium the depth is the pressing force over the stiffness, whatever dt)
    contact_scale: float = 1.0


@dataclass(frozen=True)
class CoarseToFine:
    """Coarse-to-fine (sim.pose_settler.CoarseStage), off by default."""

    # > 0 settles each pose first on a remesh with edges this long (cm), then finishes the garment at full
    # resolution from there; 0: full resolution all the way
    coarse_edge_cm: float = 0.0
    # the fine stage's substeps and iterations (0: substeps / iterations). It starts on the pose next to its
    # equilibrium, where fewer, longer steps are stable (the full shirt's first frame explodes at 5 substeps from
    # the rest drape, not from the embedded coarse result): docs/benchmarks/settle_cost_cpu.md
    fine_substeps: int = 0
    fine_iterations: int = 0


@dataclass(frozen=True)
class SettleSettings(CoarseToFine, ClothContacts, Verdicts, Balance, Stillness, PosePath, TimeStepping):
    """The config's [settle] section: every group above, as one flat set of keys."""

    @property
    def strict_tolerance_cm(self) -> float:
        """The stillness (cm a frame) that the polish's stall and cap exits wait for."""
        t = self.stall_tolerance_cm
        return t if 0.0 < t < self.tolerance_cm else self.tolerance_cm

    def fine_stage(self) -> "SettleSettings":
        """The settings coarse-to-fine's full-resolution stage runs with: from the embedded coarse result, the
        body already on the pose, at the fine stage's own substeps and iterations."""
        return dataclasses.replace(self, start="skinned", coarse_edge_cm=0.0,
                                   substeps=self.fine_substeps or self.substeps,
                                   iterations=self.fine_iterations or self.iterations,
                                   fine_substeps=0, fine_iterations=0)



@dataclass(frozen=True)
class DrapeSettings:
    """The config's [drape] section: the drape replaces the pose settle's transition, frame cap and tolerance,
    and has a time step of its own. Every delta refers to the rest drape, so a drape that moved with
    settle.substeps moved every pose's data with it (CPU, 5 cm test shirt: the drapes at 5 and 20 substeps 2.8 mm
    apart, 2.4 cm at the hem; docs/benchmarks/dt_agreement_cpu.md). One drape for every pose time step also keeps
    the deltas of datasets made at other settle settings (the presets) on one reference."""

    max_frames: int = 300
    tolerance_cm: float = 0.005
    consecutive_frames: int = 10
    substeps: int = 20  # the drape's solver steps per frame, whatever settle.substeps is; 0: settle.substeps
    iterations: int = 3  # its VBD iterations per step; 0: settle.iterations


@dataclass(frozen=True)
class QualityThresholds:
    """The config's [quality] section."""

    max_penetration_cm: float = 0.5  # deeper than this inside a proxy: failed
    max_strain: float = 0.5  # an edge stretched by more than 50 %: failed (explosion or snag)
    # a pose whose garment ends this far (median over vertices, rest space) from the skinned rest drape has slid off
    max_slide_cm: float = 30.0  # (at the joint limits a shirt that stays on ends up to ~16 cm from its LBS)
    max_drape_shift_cm: float = 10.0  # the rest drape may move the authored garment this far (median) and no more
    max_drape_moved_share: float = 0.25  # ... and move at most this share of its vertices more than 5 cm
    # net force on the settle's equilibrium-percentile vertex over its weight (sim.equilibrium) above which a pose
    # that came to rest is not in equilibrium; checked only for a polished settle (without the polish the residual
    # is the known dt bias). Polished full shirt, 20 substeps: at most 0.55 over 32 poses (H100); CPU preview <= 0.1;
    # a pose that stopped polishing on the frame cap at 10 substeps: 5.1 (docs/benchmarks/equilibrium.json). 0: off
    max_force_residual: float = 2.0
    # a pose whose body's pelvis-to-head axis is further than this off vertical is lying down (an animation read
    # with the wrong up axis): never ok, whatever the cloth did (loading an animation already stops at 30 deg median)
    max_body_tilt_deg: float = 60.0


# what `judge` and the settle loop name a failure: the reason's text before the colon
FAILURE_KINDS = ("non-finite", "explosion", "not converged", "unbalanced", "edge strain", "slid off", "penetration",
                 "not upright")


def failure_kind(reason: str) -> str:
    """The kind of a failure reason (`kind: detail`), '' for a pose that passed."""
    return reason.split(":", 1)[0].strip()


@dataclass(frozen=True)
class RetryPolicy:
    """The config's [stability] section: what happens to a pose that fails. Each retry adds the next step of the
    ladder: substeps (half dt), transition (twice as slow), iterations (twice), self_contact (on), contact (body
    contact 4x stiffer). `ladders` gives a failure kind a ladder of its own (chosen by the pose's first failure)."""

    retries: int = 2  # extra attempts per failed pose; 0: none
    ladder: list = field(default_factory=lambda: ["substeps", "transition", "iterations", "self_contact"])
    retry_on: list = field(default_factory=lambda: ["non-finite", "explosion", "not converged", "unbalanced",
                                                    "edge strain", "penetration"])
    # a converged pose that ends inside the body is a force balance, not an instability: a smaller dt or a slower
    # path only picks another fold (the CPU preview: 13 of 17 retries still ended inside); a stiffer contact holds
    # the cloth out (11 of those 11 random poses, README)
    ladders: dict = field(default_factory=lambda: {"penetration": ["contact", "substeps"]})


LADDER_STEPS = {
    "substeps": lambda s: dataclasses.replace(s, substeps=2 * s.substeps),
    "transition": lambda s: dataclasses.replace(s, transition_s=max(2.0 * s.transition_s, 0.5),
                                                max_frames=s.max_frames + int(s.transition_s * s.fps)),
    "iterations": lambda s: dataclasses.replace(s, iterations=2 * s.iterations),
    "self_contact": lambda s: dataclasses.replace(s, self_contact=True),
    "contact": lambda s: dataclasses.replace(s, contact_scale=4.0 * s.contact_scale),
}


def ladder_settings(base: SettleSettings, ladder: list[str], attempt: int) -> tuple[SettleSettings, str]:
    """Settings of retry `attempt` (1, 2, ...): the first `attempt` steps of the ladder applied together, and
    half as many frames again for each attempt (a safer setting is also a slower one)."""
    s = base
    steps = ladder[:attempt]
    for step in steps:
        s = LADDER_STEPS[step](s)
    s = dataclasses.replace(s, max_frames=int(s.max_frames * 1.5 ** attempt))
    return s, "+".join(steps) or "base"
