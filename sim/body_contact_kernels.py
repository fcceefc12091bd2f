"""SolverVBD's two per-step body-contact kernels, Newton 1.8's code line for line, compiled in a module of their own.

Each VBD step launches `init_body_particle_contacts` (the contacts' averaged material and starting penalty) and each
iteration `update_duals_body_particle_contacts` (the penalty's ramp with the penetration). They are the only kernels
of Newton's `rigid_vbd_kernels` module a cloth settle launches, and Warp compiles a module whole at its first
launch: 29.0 s on the GPU machine and 14.7 s on this CPU box, for two kernels of a few lines, on every machine's
first run. `install` points SolverVBD's module at these copies when a solver is built (sim.quasistatic's
QuasiStaticVBD), so that module never compiles. They call Newton's own functions, so the results are the
same bits (tests/test_newton_compat.py)."""

from __future__ import annotations

import warp as wp

# Newton's functions, through the module that checks the pinned versions first
from .newton_compat import SoftContactFilterData as _SoftContactFilterData
from .newton_compat import _solver_vbd_module
from .newton_compat import average_contact_material as _average_contact_material
from .newton_compat import contact_penalty_floor as _contact_penalty_floor
from .newton_compat import soft_contact_force_enabled as _soft_contact_force_enabled

wp.set_module_options({"enable_backward": False})


@wp.kernel
def init_body_particle_contacts(
    body_particle_contact_count: wp.array[int],
    body_particle_contact_shape: wp.array[int],
    soft_contact_ke: float,
    soft_contact_kd: float,
    soft_contact_mu: float,
    shape_material_ke: wp.array[float],
    shape_material_kd: wp.array[float],
    shape_material_mu: wp.array[float],
    k_start: float,
    body_particle_contact_penalty_k: wp.array[float],
    body_particle_contact_material_kd: wp.array[float],
    body_particle_contact_material_mu: wp.array[float],
    body_particle_contact_material_ke: wp.array[float],
):
    i = wp.tid()
    if i >= body_particle_contact_count[0]:
        return
    shape_idx = body_particle_contact_shape[i]
    avg_ke, avg_kd, avg_mu = _average_contact_material(
        soft_contact_ke, soft_contact_kd, soft_contact_mu,
        shape_material_ke[shape_idx], shape_material_kd[shape_idx], shape_material_mu[shape_idx])
    body_particle_contact_material_ke[i] = avg_ke
    body_particle_contact_material_kd[i] = avg_kd
    body_particle_contact_material_mu[i] = avg_mu
    body_particle_contact_penalty_k[i] = _contact_penalty_floor(avg_ke, k_start)


@wp.kernel
def update_duals_body_particle_contacts(
    body_particle_contact_count: wp.array[int],
    contact_filter: _SoftContactFilterData,
    soft_contact_indices: wp.array[wp.vec3i],
    body_particle_contact_shape: wp.array[int],
    body_particle_contact_body_pos: wp.array[wp.vec3],
    body_particle_contact_normal: wp.array[wp.vec3],
    soft_contact_barycentric: wp.array[wp.vec3],
    particle_q: wp.array[wp.vec3],
    particle_radius: wp.array[float],
    shape_body: wp.array[int],
    shape_margin: wp.array[float],
    body_q: wp.array[wp.transform],
    body_particle_contact_material_ke: wp.array[float],
    beta: float,
    body_particle_contact_penalty_k: wp.array[float],
):
    idx = wp.tid()
    if idx >= body_particle_contact_count[0] or not _soft_contact_force_enabled(idx, contact_filter):
        return
    corners = soft_contact_indices[idx]
    shape_idx = body_particle_contact_shape[idx]
    body_idx = shape_body[shape_idx] if shape_idx >= 0 else -1
    stiffness = body_particle_contact_material_ke[idx]
    X_wb = wp.transform_identity()
    if body_idx >= 0:
        X_wb = body_q[body_idx]
    cp_world = wp.transform_point(X_wb, body_particle_contact_body_pos[idx])
    margin = shape_margin[shape_idx] if shape_idx >= 0 and shape_margin.shape[0] > 0 else 0.0
    n = body_particle_contact_normal[idx]
    if corners[1] < 0:  # a particle record (p, -1, -1)
        p = corners[0]
        contact_pos = particle_q[p]
        radius = particle_radius[p]
    else:  # an edge or face record: the barycentric point, the largest radius of its corners
        bary = soft_contact_barycentric[idx]
        v0 = corners[0]
        c1 = corners[1]
        c2 = corners[2]
        contact_pos = bary[0] * particle_q[v0]
        radius = particle_radius[v0]
        if c1 >= 0:
            contact_pos += bary[1] * particle_q[c1]
            radius = wp.max(radius, particle_radius[c1])
        if c2 >= 0:
            contact_pos += bary[2] * particle_q[c2]
            radius = wp.max(radius, particle_radius[c2])
    penetration = -(wp.dot(n, contact_pos - cp_world) - radius - margin)
    penetration = wp.max(0.0, penetration)
    k = body_particle_contact_penalty_k[idx]
    body_particle_contact_penalty_k[idx] = wp.min(k + beta * penetration, stiffness)


def install() -> None:
    """Point SolverVBD's module at these copies: it launches the two kernels by the names it imported them under,
    so Newton's rigid_vbd_kernels module never compiles. The same bits."""
    _solver_vbd_module.init_body_particle_contacts = init_body_particle_contacts
    _solver_vbd_module.update_duals_body_particle_contacts = update_duals_body_particle_contacts
