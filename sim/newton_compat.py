"""Every touch of Newton's and Warp's private code, in one place, for exactly the versions pyproject.toml pins.

The settle needs nine things the engines do not offer publicly (Newton 1.8.0, Warp 1.19.0):
- VBD's per-vertex membrane + bending force (`accumulate_elasticity_force_and_hessian`) and its adjacency type,
  for the equilibrium residual (sim.equilibrium);
- a hook after SolverVBD's initial guess (its private `_initialize_particles`) and the private buffers that guess
  lives in, for the unbiased guess (sim.quasistatic); and one after each particle iteration (its private
  `_solve_particle_iteration`), for the Chebyshev acceleration of the iterations (sim.quasistatic);
- SolverVBD's private `_init_body_particle_contact_state`, to size its per-contact state to the contact capacity
  (sim.settle);
- VBD's kernel module, SolverVBD's private tiled elasticity kernel (`_tiled_elasticity_kernel`) and the module
  global its untiled sweep launches (`solver_vbd.solve_elasticity`), to run that sweep on one shared copy of the
  garment's topology (sim.shared_topology); with `settle.world_minor_sweep` also the module's `wp`, so that the
  sweep's launch goes through a mirror of the positions (`_SweepLaunch`);
- VBD's per-record body-contact force (`_eval_body_particle_contact`) and the Contacts' private mesh-feature
  fields its filter reads, for the fused sweep (sim.fused_sweep), which replaces the particle iteration's colour
  loop (`_solve_particle_iteration`, calling SolverVBD's private `_penetration_free_truncation`);
- the capsule SDF functions and the shape flag of Newton's body-contact kernel (`create_soft_contacts`), to
  generate the same contacts one thread a particle (sim.capsule_contacts), and that kernel's module, compiled in
  Warp's deterministic mode with `settle.deterministic` (sim.determinism);
- whether Warp's runtime has started (`warp._src.context.runtime`), to start it quietly (sim.quiet_warp);
- the two body-contact kernels SolverVBD launches each step from Newton's `rigid_vbd_kernels` module
  (`init_body_particle_contacts`, `update_duals_body_particle_contacts`, module globals of `solver_vbd`) and the
  functions they call: copies of them (sim.body_contact_kernels.install, from SolverVBD's module `_solver_vbd_module`)
  spare a machine's first run that module's compile.
- the CollisionPipeline's list of every particle-shape pair (`collide._build_soft_particle_rigid_contact_pairs`,
  and `_count_soft_particle_rigid_contact_pairs` for Newton's capacity): a pipeline whose collide never runs (the
  capsule kernel generates the contacts) is built without it (`pipeline_without_particle_pairs`, sim.settle).

Importing this module first compares the installed versions with the pins and stops with one line
(`sim.errors.EngineVersionError`) on a mismatch, before any private import can fail somewhere less clear. To try other
versions anyway (e.g. porting to Newton 1.9: shared/NEWTON-NOTES.md), set CLOTHGEN_UNPINNED_ENGINES=1; then
tests/test_equilibrium.py and tests/test_newton_compat.py say whether each touch point still holds.
"""

from __future__ import annotations

import contextlib
import os
from importlib import metadata

from .errors import EngineVersionError

# the versions every touch point below was written and tested against (the same pins as pyproject.toml)
PINNED = {"newton": "1.8.0", "warp-lang": "1.19.0"}
UNPINNED_ENV = "CLOTHGEN_UNPINNED_ENGINES"


def version_problem(installed: dict[str, str | None] | None = None) -> str:
    """'' when the installed engines are the pinned ones, else one line saying which differ and what to do."""
    if installed is None:
        installed = {}
        for name in PINNED:
            try:
                installed[name] = metadata.version(name)
            except metadata.PackageNotFoundError:
                installed[name] = None
    wrong = [f"{name} {installed.get(name) or 'not installed'} (pinned {pin})"
             for name, pin in PINNED.items() if installed.get(name) != pin]
    if not wrong:
        return ""
    return (f"the installed physics engines are not the pinned ones: {', '.join(wrong)}. clothgen uses private parts "
            f"of exactly those versions (sim/newton_compat.py); reinstall with `make setup` (after `make clean`), or "
            f"set {UNPINNED_ENV}=1 to try anyway")


def check_versions() -> None:
    problem = version_problem()
    if problem and os.environ.get(UNPINNED_ENV, "") not in ("1", "true", "yes"):
        raise EngineVersionError(problem)


check_versions()

import warp as wp  # noqa: E402  (after the version check: on other versions the imports below may fail unclearly)
from newton import ParticleFlags  # noqa: E402,F401
from newton._src.geometry import kernels as soft_contact_module  # noqa: E402,F401  (create_soft_contacts)

# the functions and the filter type SolverVBD's two per-step body-contact kernels use, for their copies
# (sim.body_contact_kernels; with _average_contact_material and _contact_penalty_floor: see below)
from newton._src.geometry import soft_contacts_mesh as _soft_contacts_mesh  # noqa: E402
from newton._src.geometry.flags import ShapeFlags  # noqa: E402,F401

# the capsule SDF and its gradient of Newton's soft-contact kernel, and the flag it tests (sim.capsule_contacts)
from newton._src.geometry.kernels import sdf_capsule, sdf_capsule_grad  # noqa: E402,F401

# the CollisionPipeline's particle-shape candidate pairs (pipeline_without_particle_pairs)
from newton._src.sim import collide as _collide_module  # noqa: E402

# VBD's kernels module: its per-element membrane and bending terms, adjacency readers and tiled reduction, for the
# elasticity sweep on shared topology (sim.shared_topology)
from newton._src.solvers.vbd import particle_vbd_kernels as vbd_kernels  # noqa: E402,F401
from newton._src.solvers.vbd import rigid_vbd_kernels as _rigid_vbd_kernels  # noqa: E402

# SolverVBD's module: its untiled sweep launches the module global `solve_elasticity` (VBDWithGuessHook swaps it)
from newton._src.solvers.vbd import solver_vbd as _solver_vbd_module  # noqa: E402
from newton._src.solvers.vbd.particle_vbd_kernels import accumulate_elasticity_force_and_hessian  # noqa: E402,F401

# VBD's per-record body-contact force (what its scatter evaluates), for the fused sweep (sim.fused_sweep)
from newton._src.solvers.vbd.rigid_vbd_kernels import (  # noqa: E402,F401
    _eval_body_particle_contact as eval_body_particle_contact,
)
from newton._src.utils.mesh import MeshAdjacencyData  # noqa: E402,F401
from newton.solvers import SolverVBD  # noqa: E402

soft_contact_force_enabled = _soft_contacts_mesh._soft_contact_force_enabled
SoftContactFilterData = _soft_contacts_mesh._SoftContactFilterData
average_contact_material = _rigid_vbd_kernels._average_contact_material
contact_penalty_floor = _rigid_vbd_kernels._contact_penalty_floor



def particle_shape_pair_count(model) -> int:
    """The particle-shape candidate pairs Newton's CollisionPipeline lists for `model`: its soft-contact capacity
    when none is given (a record per pair)."""
    return int(_collide_module._count_soft_particle_rigid_contact_pairs(model))


@contextlib.contextmanager
def pipeline_without_particle_pairs():
    """A CollisionPipeline built inside lists no particle-shape candidate pair, so its own `collide` finds no body
    contact: for a pipeline that only makes the Contacts buffers (its collide replaced by sim.capsule_contacts).
    At 512 worlds of the shirt and the mannequin's 27 capsules the list is 89 M pairs: the settler's build took
    26.9 s with it and 12.7 s without on this project's CPU box (scripts/probes/settler_build_probe.py), and the
    list and the candidate buffer sized to it take 1.1 GB of device memory."""
    build = _collide_module._build_soft_particle_rigid_contact_pairs

    def no_pairs(model, *, shape_ok=None):
        return wp.empty(0, dtype=wp.vec2i, device=model.device)

    _collide_module._build_soft_particle_rigid_contact_pairs = no_pairs
    try:
        yield
    finally:
        _collide_module._build_soft_particle_rigid_contact_pairs = build


def warp_runtime_started() -> bool:
    """Whether wp.init() has already run in this process (Warp has no public query for it)."""
    return getattr(wp._src.context, "runtime", None) is not None


def soft_contact_filter_unused(contacts) -> bool:
    """Whether VBD's soft-contact filter passes every record of `contacts` (no mesh features: analytic shapes)."""
    return contacts._soft_contact_mesh_data is None and contacts._soft_contact_mesh_features is None


def size_body_contact_state(solver: SolverVBD, capacity: int) -> None:
    """Newton 1.8 sizes SolverVBD's per-contact state for every particle-proxy pair; size it to `capacity` body
    contacts instead (the solver's launches over that state follow its size)."""
    solver._init_body_particle_contact_state(capacity)


class _SweepLaunch:
    """Warp, as solver_vbd sees it during one particle iteration with the shared plain kernel: the same module,
    except that the launch of the installed elasticity kernel goes through the mirror. Everything else is Warp's
    own."""

    def __init__(self, warp_module, kernel, mirror):
        self._wp, self._kernel, self._mirror = warp_module, kernel, mirror

    def __getattr__(self, name):
        return getattr(self._wp, name)

    def launch(self, kernel, *args, **kw):
        if kernel is self._kernel:
            return self._mirror.launch(self._wp.launch, kernel, kw.pop("inputs"), **kw)
        return self._wp.launch(kernel, *args, **kw)


class VBDWithGuessHook(SolverVBD):
    """SolverVBD that calls `after_initial_guess` once its own initial guess for a step is made (inside `step`, so
    a captured CUDA graph includes it). A subclass changes the guess through `guess_buffers`."""

    def _initialize_particles(self, state_in, state_out, contacts, dt):
        super()._initialize_particles(state_in, state_out, contacts, dt)
        self.after_initial_guess(state_in, contacts, dt)
        if self.elasticity_mirror is not None:
            self.elasticity_mirror.prev_stale = True  # a new step: new start positions

    def after_initial_guess(self, state_in, contacts, dt: float) -> None:
        """Override: runs after the guess is in state_in.particle_q."""

    # a kernel with `solve_elasticity`'s signature that the untiled sweep launches instead of Newton's (None: Newton's)
    plain_elasticity_kernel = None
    # an object whose launch(launch, kernel, inputs, **kw) runs that kernel in place of the sweep's launch
    # (the world-minor mirror of sim.shared_topology: it swaps the position arrays); None: launched as Newton calls it
    elasticity_mirror = None

    # an object whose iterate(solver, state_in, state_out, contacts, dt) runs a whole particle iteration in place of
    # Newton's colour loop (sim.fused_sweep.FusedSweep: the body contacts and the truncation in the sweep); None:
    # Newton's
    fused_sweep = None

    def _solve_particle_iteration(self, state_in, state_out, contacts, dt):
        if self.fused_sweep is not None:
            self.fused_sweep.iterate(self, state_in, state_out, contacts, dt)
            wp.copy(state_out.particle_q, state_in.particle_q)  # as Newton's iteration ends
        elif self.plain_elasticity_kernel is None:
            super()._solve_particle_iteration(state_in, state_out, contacts, dt)
        else:  # the launch reads the module globals when it runs (a captured graph keeps what it launched)
            newton_kernel, newton_wp = _solver_vbd_module.solve_elasticity, _solver_vbd_module.wp
            _solver_vbd_module.solve_elasticity = self.plain_elasticity_kernel
            if self.elasticity_mirror is not None:
                _solver_vbd_module.wp = _SweepLaunch(newton_wp, self.plain_elasticity_kernel, self.elasticity_mirror)
            try:
                super()._solve_particle_iteration(state_in, state_out, contacts, dt)
            finally:
                _solver_vbd_module.solve_elasticity, _solver_vbd_module.wp = newton_kernel, newton_wp
        self.after_particle_iteration(state_in)

    def after_particle_iteration(self, state_in) -> None:
        """Override: runs after each VBD iteration has updated state_in.particle_q (the step's iterate)."""

    def guess_buffers(self) -> tuple[wp.array, wp.array, wp.array]:
        """(positions at the step's start, the collision detection's reference positions, the displacement since
        that reference): what a new guess must write besides state_in.particle_q."""
        return self.particle_q_prev, self.pos_prev_collision_detection, self.particle_displacements

    def truncate_for_self_contact(self, state_in, contacts) -> None:
        """With self-contact on, make a changed guess penetration-free as Newton does its own."""
        if self.particle_enable_self_contact:
            self._penetration_free_truncation(state_in, contacts)
