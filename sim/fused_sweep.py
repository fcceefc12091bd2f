"""One launch a colour: the body contacts and the truncation inside the elasticity sweep (`settle.fused_sweep`).

Newton's VBD iteration launches, for every colour: the body-contact scatter over every contact record (the
records of other colours' particles are read and skipped: 12 % of a frame on an H200), the elasticity sweep, a
fill of the truncation factors and the truncation `pos = start + displacement` over every particle (5 %); the
world-minor mirror then copies every particle again (5 %). With capsule contacts, each particle's records are
written by one thread (sim.capsule_contacts), which can also list them per particle. This sweep then evaluates a
particle's own contacts with Newton's `_eval_body_particle_contact`, in record order, adds them where Newton's
kernel adds the scattered sums, solves, and writes the truncated position itself:
- the iteration's first colour still runs Newton's truncation over every particle: the Chebyshev blend (or the
  step's guess) left positions in another form (`x`, not `start + (x - start)`), and that pass carries them over;
- after it only the colour's particles can move (no self-contact, no rigid DAT: the truncation factor is 1 and
  nothing bounds the step), so the launch's own write is Newton's truncation; the mirror copies only the last
  colour's particles.

Newton's CPU sums a particle's records in record order from zero, which is this order: a settle ends on the same
bits as the default's (tests/test_fused_sweep.py). On a GPU Newton's atomics sum a particle's contacts in a
different order from run to run; here the order is the capsules', so the body contacts no longer add run-to-run
noise. The sweep cannot write the positions it reads: VBD colours the mesh without its bending edges, so two
vertices of a colour can share a bending stencil (on the shirt, 6683 of its 19 034 bending edges have both opposite
vertices in one colour; Newton's own sweep only reads positions)."""

from __future__ import annotations

import warp as wp

from .lean_bending import accumulate_membrane_and_bending
from .newton_compat import ParticleFlags, eval_body_particle_contact, soft_contact_filter_unused
from .newton_compat import vbd_kernels as vbd
from .settings import SweepLaunch


def make_fused_kernel(nv: int, slots: int, lean_bending: bool = False, launch: SweepLaunch | None = None):
    """The world-minor plain sweep (sim.shared_topology.make_world_minor_kernel) with each particle's body contacts
    (`slots` record ids a particle, `contact_n` of them used) and the truncation's position write; with
    `lean_bending` its bending terms take the angle's derivative for the vertex alone (sim.lean_bending);
    `launch`: its CUDA register budget (SweepLaunch)."""
    launch = launch or SweepLaunch()

    @wp.kernel(module="unique", enable_backward=False, **launch.kernel_options())
    def fused_world_minor(dt: float, particle_ids_in_color: wp.array[wp.int32], pos_prev: wp.array2d[wp.vec3],
                          pos: wp.array2d[wp.vec3], mass: wp.array[float], inertia: wp.array[wp.vec3],
                          particle_flags: wp.array[wp.int32], tri_indices: wp.array2d[wp.int32],
                          tri_poses: wp.array[wp.mat22], tri_materials: wp.array2d[float], tri_areas: wp.array[float],
                          edge_indices: wp.array2d[wp.int32], edge_rest_angles: wp.array[float],
                          edge_rest_length: wp.array[float], edge_bending_properties: wp.array2d[float],
                          tet_indices: wp.array2d[wp.int32], tet_poses: wp.array[wp.mat33],
                          tet_materials: wp.array2d[float], particle_adjacency: vbd.MeshAdjacencyData,
                          contact_n: wp.array[wp.int32], contact_ids: wp.array[wp.int32], friction_epsilon: float,
                          use_log_barrier: bool, particle_radius: wp.array[float], contact_ke: wp.array[float],
                          contact_kd: wp.array[float], contact_mu: wp.array[float], shape_body: wp.array[wp.int32],
                          body_q: wp.array[wp.transform], body_q_prev: wp.array[wp.transform],
                          body_qd: wp.array[wp.spatial_vector], body_com: wp.array[wp.vec3],
                          contact_shape: wp.array[int], contact_body_pos: wp.array[wp.vec3],
                          contact_body_vel: wp.array[wp.vec3], contact_normal: wp.array[wp.vec3],
                          shape_margin: wp.array[float], reference: wp.array[wp.vec3],
                          particle_displacements: wp.array[wp.vec3], particle_q: wp.array[wp.vec3]):
        i = particle_ids_in_color[wp.tid()]
        w = i // nv
        v = i - w * nv
        prev_w = pos_prev[w]
        pos_w = pos[w]
        d = wp.vec3(0.0)
        if (particle_flags[i] & ParticleFlags.ACTIVE) != 0 and mass[i] != 0.0:
            dt2 = 1.0 / (dt * dt)
            f = mass[i] * (inertia[i] - pos_w[v]) * dt2
            h = mass[i] * dt2 * wp.identity(n=3, dtype=float)
            if wp.static(lean_bending):
                f, h = accumulate_membrane_and_bending(
                    v, dt, prev_w, pos_w, tri_indices, tri_poses, tri_materials, tri_areas, edge_indices,
                    edge_rest_angles, edge_rest_length, edge_bending_properties, particle_adjacency, f, h)
            else:
                f, h = vbd.accumulate_elasticity_force_and_hessian(
                    v, dt, prev_w, pos_w, tri_indices, tri_poses, tri_materials, tri_areas, edge_indices,
                    edge_rest_angles, edge_rest_length, edge_bending_properties, tet_indices, tet_poses,
                    tet_materials, particle_adjacency, f, h)
            # Newton's scatter adds a particle's records into zeroed sums; the sweep then adds the sums
            fc = wp.vec3(0.0)
            hc = wp.mat33(0.0)
            for k in range(contact_n[i]):
                c = contact_ids[i * slots + k]
                cf, ch = eval_body_particle_contact(
                    i, pos_w[v], prev_w[v], c, contact_ke[c], contact_kd[c], contact_mu[c], friction_epsilon,
                    particle_radius, shape_body, body_q, body_q_prev, body_qd, body_com, contact_shape,
                    contact_body_pos, contact_body_vel, contact_normal, shape_margin, dt, use_log_barrier)
                fc = fc + cf
                hc = hc + ch
            h = h + hc
            f = f + fc
            d = particle_displacements[i]
            if wp.abs(wp.determinant(h)) > 1e-8:
                d = d + wp.inverse(h) * f
        particle_displacements[i] = d
        particle_q[i] = reference[i] + d  # Newton's apply_truncation_ts at t = 1 and no bound

    return fused_world_minor


def unsupported(solver, collider, contacts) -> str:
    """'' where the fused sweep gives the default's results for this solver and contact generator, else why not."""
    m = solver.model
    if getattr(collider, "particle_contact_n", None) is None:
        return "the body contacts are not the capsule kernel's with per-particle lists (contact.capsule_kernel)"
    if solver.elasticity_mirror is None:
        return "the elasticity sweep is not the world-minor one (settle.world_minor_sweep, shared_topology)"
    if solver.particle_enable_self_contact or solver.rigid_soft_enable_dat:
        return "self-contact or rigid DAT bounds the truncation"
    if m.attachment_particle_body_count > 0 or m.spring_count:
        return "the model has springs or particle-body attachments"
    if not soft_contact_filter_unused(contacts):
        return "the contacts carry mesh features Newton filters"
    return ""


class FusedSweep:
    """Runs one VBD particle iteration for SolverVBD (VBDWithGuessHook.fused_sweep): per colour the mirror refresh,
    the fused sweep, and after the first colour Newton's truncation over every particle."""

    def __init__(self, solver, collider, contacts, nv: int, lean_bending: bool = False,
                 launch: SweepLaunch | None = None):
        why = unsupported(solver, collider, contacts)
        if why:
            raise ValueError(f"settle.fused_sweep: {why}")
        self.collider = collider
        self.block_dim = (launch or SweepLaunch()).block_dim
        self.kernel = make_fused_kernel(nv, collider.slots, lean_bending, launch)
        wp.set_module_options({"fast_math": wp.get_module_options(vbd)["fast_math"]}, module=self.kernel.module)

    def iterate(self, solver, state_in, state_out, contacts, dt: float) -> None:
        m, mirror, c = solver.model, solver.elasticity_mirror, contacts
        # the bodies as Newton's iteration selects them for the particles (an external rigid solver: the settle's)
        if solver.integrate_with_external_rigid_solver:
            body_q, body_q_prev, body_qd = state_out.body_q, state_in.body_q, state_out.body_qd
        else:
            body_q, body_qd = state_in.body_q, state_in.body_qd
            body_q_prev = solver.body_q_prev if m.body_count > 0 else None
        # every input but the colour's ids, the same for each colour of the iteration
        rest = [mirror.prev_view, mirror.pos_view, m.particle_mass, solver.inertia, m.particle_flags, m.tri_indices,
                m.tri_poses, m.tri_materials, m.tri_areas, m.edge_indices, m.edge_rest_angle, m.edge_rest_length,
                m.edge_bending_properties, m.tet_indices, m.tet_poses, m.tet_materials, solver.particle_adjacency,
                self.collider.particle_contact_n, self.collider.particle_contact_ids, solver.friction_epsilon,
                solver.rigid_soft_contact_use_log_barrier, m.particle_radius, solver.body_particle_contact_penalty_k,
                solver.body_particle_contact_material_kd, solver.body_particle_contact_material_mu, m.shape_body,
                body_q, body_q_prev, body_qd, m.body_com, c.soft_contact_shape, c.soft_contact_body_pos,
                c.soft_contact_body_vel, c.soft_contact_normal, m.shape_margin, solver.pos_prev_collision_detection]
        outputs = [solver.particle_displacements, state_in.particle_q]
        groups = m.particle_color_groups
        for colour, ids in enumerate(groups):
            # the iterate: every particle for the first two colours (the blend, then the first truncation, moved
            # them all), else the last colour's
            mirror.sync(solver.particle_q_prev, state_in.particle_q, groups[colour - 1] if colour >= 2 else None)
            wp.launch(self.kernel, dim=int(ids.shape[0]), device=m.device, inputs=[dt, ids, *rest], outputs=outputs,
                      block_dim=self.block_dim)
            if colour == 0:
                solver._penetration_free_truncation(state_in, contacts)
