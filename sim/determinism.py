"""`settle.deterministic`: Warp's run-to-run deterministic atomics in every kernel of a settle's frame.

A GPU settle is not repeatable by default: contact records get their buffer slots from an atomic counter, and
float sums (a particle's contact forces, the residual's contact push, the per-world energy and log residual)
come out in the order the threads happen to run. With the mode on:
- Newton's VBD gathers each particle's contact forces in buffer order instead of adding them by atomics
  (SolverVBD's `deterministic` argument, set by the settle);
- the modules below are compiled with Warp's deterministic mode (`warp.DeterministicMode.RUN_TO_RUN`): slot
  counters hand out slots in thread order and float atomics are reduced in a fixed order.

Module options are per module and so per process: a settler applies its mode when it is built and again before a
frame whenever another settler of the process changed it (as Newton's solvers do for their own modules)."""

from __future__ import annotations

import warp as wp

from . import capsule_contacts, equilibrium, kernels
from .newton_compat import soft_contact_module


def mode(deterministic: bool) -> wp.DeterministicMode:
    return wp.DeterministicMode.RUN_TO_RUN if deterministic else wp.DeterministicMode.NOT_GUARANTEED


def apply(deterministic: bool, shapes_per_world: int) -> bool:
    """Set the mode on the settle's own modules and Newton's body-contact module; True where an option changed
    (the modules recompile, and a captured frame must be captured again)."""
    m = mode(deterministic)
    # the capsule kernel's slot counter is hit once per touching capsule of a particle: more than static
    # analysis can bound, so its per-thread record bound is the capsules of a world
    wanted = {kernels: {}, equilibrium: {}, soft_contact_module: {},
              capsule_contacts: {"deterministic_max_records": max(1, int(shapes_per_world))}}
    changed = False
    for module, extra in wanted.items():
        options = {"deterministic": m, **extra}
        current = wp.get_module_options(module)
        if any(current.get(k) != v for k, v in options.items()):
            wp.set_module_options(options, module=module)
            changed = True
    return changed
