"""SolverVBD with an unbiased initial guess, switched on per world: the equilibrium polish.

Newton's VBD starts each step's iterations at the inertial target y = x + v dt + g dt². At rest that guess is off
by g dt², and a few Gauss-Seidel sweeps never fully remove it: the steady state of the time stepping sags below
the static equilibrium by an amount that depends on dt (docs/benchmarks/equilibrium.md). Starting from x + v dt
instead (the target y unchanged) makes a state at rest a fixed point only where the net force is zero, whatever
dt and the iteration count. From the start of a fall that guess is slow (gravity enters only through y), so the
rest drape, which starts in the air, is switched to it once nearly still; a pose, which starts on the body, uses it
from its first step by default (`settle.unbiased_from`). `polish` is a per-world device flag, read by a kernel
inside the step, so a captured CUDA graph stays valid when worlds switch.

Optionally the iterations of a step are Chebyshev-accelerated (`settle.chebyshev_rho` > 0; the VBD paper, Chen et
al. 2024, section 3.8): after iteration n >= 2 the iterate becomes omega_n (x_n - x_{n-2}) + x_{n-2}, with
omega_2 = 2 / (2 - rho^2), omega_n = 4 / (4 - rho^2 omega_{n-1}); the fixed points are the same, only reached in
fewer sweeps when rho matches the sweep's contraction. The schedule is the same every step, so a captured graph holds
it.

The guess is changed in sim.newton_compat's hook after SolverVBD's own (a private method of Newton 1.8.0, pinned
there; tests/test_equilibrium.py checks that the hook still runs and removes the bias).
"""

from __future__ import annotations

import warp as wp
from newton import ParticleFlags

from . import body_contact_kernels
from .newton_compat import VBDWithGuessHook

wp.set_module_options({"enable_backward": False})  # nothing differentiates the settle: no adjoints to compile


@wp.kernel
def unbiased_guess(
    dt: float,
    polish: wp.array[wp.int32],
    particle_world: wp.array[wp.int32],
    particle_flags: wp.array[wp.int32],
    inv_mass: wp.array[float],
    q_prev: wp.array[wp.vec3],
    qd: wp.array[wp.vec3],
    reference: wp.array[wp.vec3],
    displacement: wp.array[wp.vec3],
    q: wp.array[wp.vec3],
):
    """For polished worlds: start the iterations at x + v dt (the inertial target keeps its g dt²)."""
    i = wp.tid()
    if polish[particle_world[i]] == 0:
        return
    if not particle_flags[i] & ParticleFlags.ACTIVE or inv_mass[i] == 0.0:
        return
    x = q_prev[i] + qd[i] * dt
    displacement[i] = x - reference[i]
    q[i] = x


@wp.kernel
def chebyshev_blend(
    omega: float,
    particle_flags: wp.array[wp.int32],
    inv_mass: wp.array[float],
    reference: wp.array[wp.vec3],
    displacement: wp.array[wp.vec3],
    q: wp.array[wp.vec3],
    q_last: wp.array[wp.vec3],
    q_before_last: wp.array[wp.vec3],
):
    """x = omega (x - x_{n-2}) + x_{n-2} for a moving particle; then the two previous iterates move on by one."""
    i = wp.tid()
    if not particle_flags[i] & ParticleFlags.ACTIVE or inv_mass[i] == 0.0:
        return
    x = q[i]
    if omega != 1.0:
        x = omega * (x - q_before_last[i]) + q_before_last[i]
    q_before_last[i] = q_last[i]
    q_last[i] = x
    q[i] = x
    displacement[i] = x - reference[i]


def chebyshev_omegas(rho: float, iterations: int) -> list[float]:
    """omega per iteration (1-based; the first is 1: nothing to extrapolate from yet)."""
    out = [1.0]
    for n in range(2, iterations + 1):
        out.append(2.0 / (2.0 - rho * rho) if n == 2 else 4.0 / (4.0 - rho * rho * out[-1]))
    return out


class QuasiStaticVBD(VBDWithGuessHook):
    """SolverVBD whose worlds flagged in `polish` (device int32 array, one entry per world) use the unbiased guess;
    with `chebyshev_rho` > 0 every step's iterations are Chebyshev-accelerated."""

    def __init__(self, model, *args, chebyshev_rho: float = 0.0, **kwargs):
        body_contact_kernels.install()  # Newton's body-contact kernels as copies: its body solver's module unbuilt
        super().__init__(model, *args, **kwargs)
        self.polish = wp.zeros(max(1, model.world_count), dtype=wp.int32, device=model.device)
        self.chebyshev_rho = float(chebyshev_rho)
        n = max(1, model.particle_count)
        self._q_last = wp.zeros(n, dtype=wp.vec3, device=model.device)
        self._q_before_last = wp.zeros(n, dtype=wp.vec3, device=model.device)
        self._iteration = 0

    def after_initial_guess(self, state_in, contacts, dt):
        if self.model.particle_count == 0:
            return
        q_prev, reference, displacement = self.guess_buffers()
        wp.launch(unbiased_guess, dim=self.model.particle_count, device=self.device,
                  inputs=[dt, self.polish, self.model.particle_world, self.model.particle_flags,
                          self.model.particle_inv_mass, q_prev, state_in.particle_qd, reference, displacement,
                          state_in.particle_q])
        self.truncate_for_self_contact(state_in, contacts)  # the new guess made penetration-free like the old one
        if self.chebyshev_rho > 0.0:
            self._iteration = 0
            wp.copy(self._q_last, state_in.particle_q)  # x_0, the iterations' start

    def after_particle_iteration(self, state_in):
        if self.chebyshev_rho <= 0.0 or self.model.particle_count == 0:
            return
        self._iteration += 1
        omega = chebyshev_omegas(self.chebyshev_rho, self._iteration)[-1]
        _, reference, displacement = self.guess_buffers()
        wp.launch(chebyshev_blend, dim=self.model.particle_count, device=self.device,
                  inputs=[omega, self.model.particle_flags, self.model.particle_inv_mass, reference, displacement,
                          state_in.particle_q, self._q_last, self._q_before_last])
