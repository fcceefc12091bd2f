"""A dt-free measure of static equilibrium: the net force on each cloth vertex, as a fraction of its weight.

A settled garment is at rest on the pose when, at every vertex, the elastic (membrane and bending) forces, the
body's contact push and gravity cancel, up to what static friction can hold. Nothing in that depends on the time
step or the iteration count, so it judges a settle, and a reference, without comparing against a smaller dt.

The forces are Newton's own: the membrane and bending terms come from SolverVBD's
`accumulate_elasticity_force_and_hessian` evaluated with no motion (its damping terms vanish), the contact push uses
the solver's contact list (`Contacts` from the last `collide`) and its penalty law (ke * depth inside particle radius
+ shape margin). Friction: Coulomb's cone, the tangential residual at a contact vertex is reduced by up to
mu * (its normal contact force). Units: dyn; the result is |residual| / (m |g|), dimensionless.

float32 positions cannot sit exactly at an equilibrium: each coordinate is off by up to half its ulp, and the
vertex's stiffness turns that into a force. `ResidualMeter.floor` estimates it per vertex. It grows as 1 / edge^2
and with the coordinates' size, so the settler works in the garment's own frame (settle.origin), where the full
shirt's p90 floor is several times lower than at the shirt's 88-153 cm height (docs/benchmarks/residual_floor.md).
"""

from __future__ import annotations

import warp as wp

# Newton 1.8's VBD force functions (private: sim.newton_compat; tests/test_equilibrium.py checks them)
from .newton_compat import MeshAdjacencyData, accumulate_elasticity_force_and_hessian

# nothing differentiates the residual: without the adjoint code the module compiles 8x faster (sm_90 20.9 against
# 2.6 s, CPU 8.9 against 1.9 s), once a machine, on every run's first frame
wp.set_module_options({"enable_backward": False})


@wp.kernel
def contact_push(
    q: wp.array[wp.vec3],
    particle_world: wp.array[wp.int32],
    world_active: wp.array[wp.int32],
    particle_radius: wp.array[float],
    contact_count: wp.array[wp.int32],
    contact_particle: wp.array[int],
    contact_shape: wp.array[int],
    contact_body_pos: wp.array[wp.vec3],
    contact_normal: wp.array[wp.vec3],
    shape_body: wp.array[int],
    shape_margin: wp.array[float],
    body_q: wp.array[wp.transform],
    ke: float,
    push: wp.array[wp.vec3],
    push_norm: wp.array[float],
    push_stiffness: wp.array[float],
):
    """Per contact record: the penalty force ke * depth along the contact normal, summed per particle (and its
    stiffness, for the round-off floor)."""
    c = wp.tid()
    if c >= contact_count[0]:
        return
    p = contact_particle[c]
    if p < 0:
        return
    if world_active[particle_world[p]] == 0:
        return
    s = contact_shape[c]
    b = shape_body[s]
    x_wb = wp.transform_identity()
    if b >= 0:
        x_wb = body_q[b]
    bx = wp.transform_point(x_wb, contact_body_pos[c])
    n = contact_normal[c]
    margin = float(0.0)
    if shape_margin.shape[0] > 0:
        margin = shape_margin[s]
    depth = particle_radius[p] + margin - wp.dot(n, q[p] - bx)
    if depth > 0.0:
        wp.atomic_add(push, p, n * (ke * depth))
        wp.atomic_add(push_norm, p, ke * depth)
        wp.atomic_add(push_stiffness, p, ke)


@wp.func
def float32_ulp(x: float) -> float:
    """The spacing of float32 numbers at x (its last bit's worth)."""
    a = wp.abs(x)
    if a < 1.0e-30:
        return 1.4e-45
    return wp.pow(2.0, wp.floor(wp.log2(a)) - 23.0)


@wp.func
def rounding_rms(q: wp.vec3) -> float:
    """The rms length of the rounding error of a float32 position: each coordinate is uniform in +-ulp/2."""
    ux = float32_ulp(q[0])
    uy = float32_ulp(q[1])
    uz = float32_ulp(q[2])
    return wp.sqrt((ux * ux + uy * uy + uz * uz) / 12.0)


@wp.kernel
def vertex_residual(
    q: wp.array[wp.vec3],
    particle_world: wp.array[wp.int32],
    world_active: wp.array[wp.int32],
    mass: wp.array[float],
    gravity: wp.array[wp.vec3],
    tri_indices: wp.array2d[wp.int32],
    tri_poses: wp.array[wp.mat22],
    tri_materials: wp.array2d[float],
    tri_areas: wp.array[float],
    edge_indices: wp.array2d[wp.int32],
    edge_rest_angles: wp.array[float],
    edge_rest_length: wp.array[float],
    edge_bending_properties: wp.array2d[float],
    tet_indices: wp.array2d[wp.int32],
    tet_poses: wp.array[wp.mat33],
    tet_materials: wp.array2d[float],
    adjacency: MeshAdjacencyData,
    push: wp.array[wp.vec3],
    push_norm: wp.array[float],
    push_stiffness: wp.array[float],
    mu: float,
    tol: float,
    residual: wp.array[float],
    above_tol: wp.array[int],
    max_residual: wp.array[float],
    log_sum: wp.array[float],
    internal: wp.array[wp.vec3],
    floor: wp.array[float],
):
    """|elastic + bending + contact + gravity| per vertex (the tangential part inside mu * N forgiven), over m |g|."""
    i = wp.tid()
    w = particle_world[i]
    if world_active[w] == 0:
        return
    m = mass[i]
    g = gravity[w]
    weight = m * wp.length(g)
    if m <= 0.0 or weight <= 0.0:
        residual[i] = 0.0
        floor[i] = 0.0
        return
    fe = wp.vec3(0.0)
    h = wp.mat33(0.0)
    # pos_prev = pos: no motion, so the damping terms are zero and only the elastic forces remain
    fe, h = accumulate_elasticity_force_and_hessian(i, 1.0, q, q, tri_indices, tri_poses, tri_materials, tri_areas,
                                                    edge_indices, edge_rest_angles, edge_rest_length,
                                                    edge_bending_properties, tet_indices, tet_poses, tet_materials,
                                                    adjacency, fe, h)
    internal[i] = fe
    # what float32 alone leaves: the vertex's stiffness (elastic Hessian block and contact springs) times the
    # rounding of its position. Settled as far as float32 allows, the residual at p90 came to 0.75-1.0x this
    # estimate's p90 (CPU: a square on the head, the 2.6 cm shirt, the full shirt; residual_floor.md)
    stiffness = wp.sqrt(wp.ddot(h, h)) + push_stiffness[i]
    floor[i] = stiffness * rounding_rms(q[i]) / weight
    f = m * g + push[i] + fe
    pn = push[i]
    pl = wp.length(pn)
    if pl > 0.0 and mu > 0.0:
        nrm = pn / pl
        fn = wp.dot(f, nrm)
        ft = f - nrm * fn
        tl = wp.length(ft)
        hold = mu * push_norm[i]
        if tl <= hold:
            ft = wp.vec3(0.0)
        else:
            ft = ft * ((tl - hold) / tl)
        f = nrm * fn + ft
    r = wp.length(f) / weight
    if not wp.isfinite(r):
        r = 1.0e30
    residual[i] = r
    if r > tol:
        wp.atomic_add(above_tol, w, 1)
    wp.atomic_max(max_residual, w, r)
    wp.atomic_add(log_sum, w, wp.log(wp.min(r, 1.0e6) + 1.0e-3))


class ResidualMeter:
    """Evaluates the equilibrium residual of every active world of a batched model (device-side, graph-safe)."""

    def __init__(self, model, solver, contacts, contact_stiffness: float, friction: float, device: str):
        self.model = model
        self.solver = solver
        self.contacts = contacts
        self.ke = float(contact_stiffness)
        self.mu = float(friction)
        self.device = device
        n = model.particle_count
        w = model.world_count
        with wp.ScopedDevice(device):
            self.push = wp.zeros(n, dtype=wp.vec3)
            self.push_norm = wp.zeros(n, dtype=float)
            self.residual = wp.zeros(n, dtype=float)
            self.above_tol = wp.zeros(w, dtype=int)
            self.max_residual = wp.zeros(w, dtype=float)
            # sum over a world's vertices of log(residual): its geometric mean, the stall test's measure (a count
            # over the tolerance saturates while far from balance; a mean is ruled by a few contact pinches)
            self.log_sum = wp.zeros(w, dtype=float)
            self.internal = wp.zeros(n, dtype=wp.vec3)  # membrane + bending force per vertex (dyn)
            self.push_stiffness = wp.zeros(n, dtype=float)
            # per vertex: the residual that float32 positions leave at an exact equilibrium (their rounding times
            # the vertex's stiffness, over its weight): a residual near it is as balanced as the positions can be
            self.floor = wp.zeros(n, dtype=float)

    def evaluate(self, q: wp.array, body_q: wp.array, world_active: wp.array, tol: float) -> None:
        """Fill `residual` (per vertex), `above_tol` (vertices over tol per world), `max_residual` and `log_sum`
        (per world).

        The contact list must have been built (`collide`) for the state `q`, `body_q`."""
        m, c = self.model, self.contacts
        self.push.zero_()
        self.push_norm.zero_()
        self.push_stiffness.zero_()
        self.above_tol.zero_()
        self.max_residual.zero_()
        self.log_sum.zero_()
        if c.soft_contact_max > 0:
            wp.launch(contact_push, dim=c.soft_contact_max, device=self.device,
                      inputs=[q, m.particle_world, world_active, m.particle_radius, c.soft_contact_count,
                              c.soft_contact_particle, c.soft_contact_shape, c.soft_contact_body_pos,
                              c.soft_contact_normal, m.shape_body, m.shape_margin, body_q, self.ke,
                              self.push, self.push_norm, self.push_stiffness])
        wp.launch(vertex_residual, dim=m.particle_count, device=self.device,
                  inputs=[q, m.particle_world, world_active, m.particle_mass, m.gravity, m.tri_indices, m.tri_poses,
                          m.tri_materials, m.tri_areas, m.edge_indices, m.edge_rest_angle, m.edge_rest_length,
                          m.edge_bending_properties, m.tet_indices, m.tet_poses, m.tet_materials,
                          self.solver.particle_adjacency, self.push, self.push_norm, self.push_stiffness, self.mu,
                          float(tol), self.residual, self.above_tol, self.max_residual, self.log_sum, self.internal,
                          self.floor])
