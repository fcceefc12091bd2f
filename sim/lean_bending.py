"""VBD's per-vertex membrane and bending terms with the bending angle's derivative taken for that vertex only
(`settle.lean_bending`, used by the fused sweep: sim.fused_sweep).

Newton's `evaluate_dihedral_angle_based_bending_force_hessian` (Newton 1.8) computes the angle's derivative with
respect to all four vertices of a bending edge (six normalised-normal derivatives, four angle derivatives: about 800
flops) and then keeps one, selected by multiplying the four with 0 / 1 masks. This copy computes only the one the
vertex needs (one or two normal derivatives, one angle derivative), with Newton's functions in Newton's order. The
three dropped terms entered Newton's sum as exact zeros, so the result is the same to the bit (a zero's sign
aside). In the interleaved order (settle.interleave_worlds) a warp's lanes hold one vertex in many worlds, so they
take the same branch. Every other line is Newton's."""

from __future__ import annotations

import warp as wp

from .newton_compat import vbd_kernels as vbd


@wp.func
def bending_force_hessian(bending_index: int, v_order: int, pos: wp.array[wp.vec3], pos_anchor: wp.array[wp.vec3],
                          edge_indices: wp.array2d[wp.int32], edge_rest_angle: wp.array[float],
                          edge_rest_length: wp.array[float], stiffness: float, damping: float, dt: float):
    """Newton's dihedral-angle bending force and Hessian on vertex `v_order` (0, 1: the opposite vertices; 2, 3: the
    edge's ends) of bending edge `bending_index`."""
    if edge_indices[bending_index, 0] == -1 or edge_indices[bending_index, 1] == -1:
        return wp.vec3(0.0), wp.mat33(0.0)
    eps = 1.0e-6
    vi0 = edge_indices[bending_index, 0]
    vi1 = edge_indices[bending_index, 1]
    vi2 = edge_indices[bending_index, 2]
    vi3 = edge_indices[bending_index, 3]
    x0 = pos[vi0]
    x1 = pos[vi1]
    x2 = pos[vi2]
    x3 = pos[vi3]
    x02 = x2 - x0
    x03 = x3 - x0
    x13 = x3 - x1
    x12 = x2 - x1
    e = x3 - x2
    n1 = wp.cross(x02, x03)
    n2 = wp.cross(x13, x12)
    n1_norm = wp.length(n1)
    n2_norm = wp.length(n2)
    e_norm = wp.length(e)
    if n1_norm < eps or n2_norm < eps or e_norm < eps:
        return wp.vec3(0.0), wp.mat33(0.0)
    n1_hat = n1 / n1_norm
    n2_hat = n2 / n2_norm
    e_hat = e / e_norm
    sin_theta = wp.dot(wp.cross(n1_hat, n2_hat), e_hat)
    cos_theta = wp.dot(n1_hat, n2_hat)
    theta = wp.atan2(sin_theta, cos_theta)
    k = stiffness * edge_rest_length[bending_index]
    dE_dtheta = k * (theta - edge_rest_angle[bending_index])
    skew_n1 = wp.skew(n1_hat)
    skew_n2 = wp.skew(n2_hat)
    # the one vertex's normal derivatives, as Newton's (the other normal does not depend on an opposite vertex)
    dn1hat_dx = wp.mat33(0.0)
    dn2hat_dx = wp.mat33(0.0)
    if v_order == 0:
        dn1hat_dx = vbd.compute_normalized_vector_derivative(n1_norm, n1_hat, wp.skew(e))
    elif v_order == 1:
        dn2hat_dx = vbd.compute_normalized_vector_derivative(n2_norm, n2_hat, -wp.skew(e))
    elif v_order == 2:
        dn1hat_dx = vbd.compute_normalized_vector_derivative(n1_norm, n1_hat, -wp.skew(x03))
        dn2hat_dx = vbd.compute_normalized_vector_derivative(n2_norm, n2_hat, wp.skew(x13))
    else:
        dn1hat_dx = vbd.compute_normalized_vector_derivative(n1_norm, n1_hat, wp.skew(x02))
        dn2hat_dx = vbd.compute_normalized_vector_derivative(n2_norm, n2_hat, -wp.skew(x12))
    dtheta_dx = vbd.compute_angle_derivative(n1_hat, n2_hat, e_hat, dn1hat_dx, dn2hat_dx, sin_theta, cos_theta,
                                             skew_n1, skew_n2)
    bending_force = -dE_dtheta * dtheta_dx
    bending_hessian = k * wp.outer(dtheta_dx, dtheta_dx)
    if damping > 0.0:
        inv_dt = 1.0 / dt
        x_prev0 = pos_anchor[vi0]
        x_prev1 = pos_anchor[vi1]
        x_prev2 = pos_anchor[vi2]
        x_prev3 = pos_anchor[vi3]
        x02_prev = x_prev2 - x_prev0
        x03_prev = x_prev3 - x_prev0
        x13_prev = x_prev3 - x_prev1
        x12_prev = x_prev2 - x_prev1
        e_prev = x_prev3 - x_prev2
        n1_prev_raw = wp.cross(x02_prev, x03_prev)
        n2_prev_raw = wp.cross(x13_prev, x12_prev)
        n1_prev_norm = wp.length(n1_prev_raw)
        n2_prev_norm = wp.length(n2_prev_raw)
        e_prev_norm = wp.length(e_prev)
        if n1_prev_norm < eps or n2_prev_norm < eps or e_prev_norm < eps:
            return bending_force, bending_hessian
        n1_prev = n1_prev_raw / n1_prev_norm
        n2_prev = n2_prev_raw / n2_prev_norm
        e_hat_prev = e_prev / e_prev_norm
        sin_theta_prev = wp.dot(wp.cross(n1_prev, n2_prev), e_hat_prev)
        cos_theta_prev = wp.dot(n1_prev, n2_prev)
        theta_prev = wp.atan2(sin_theta_prev, cos_theta_prev)
        dtheta = theta - theta_prev
        if dtheta > 3.141592653589793:
            dtheta = dtheta - 6.283185307179586
        elif dtheta < -3.141592653589793:
            dtheta = dtheta + 6.283185307179586
        dtheta_dt = dtheta * inv_dt
        rest_len = edge_rest_length[bending_index]
        damping_force = -damping * rest_len * dtheta_dt * dtheta_dx
        damping_hessian = damping * rest_len * inv_dt * wp.outer(dtheta_dx, dtheta_dx)
        bending_force = bending_force + damping_force
        bending_hessian = bending_hessian + damping_hessian
    return bending_force, bending_hessian


@wp.func
def accumulate_membrane_and_bending(particle_index: int, dt: float, pos_prev: wp.array[wp.vec3],
                                    pos: wp.array[wp.vec3], tri_indices: wp.array2d[wp.int32],
                                    tri_poses: wp.array[wp.mat22], tri_materials: wp.array2d[float],
                                    tri_areas: wp.array[float], edge_indices: wp.array2d[wp.int32],
                                    edge_rest_angles: wp.array[float], edge_rest_length: wp.array[float],
                                    edge_bending_properties: wp.array2d[float],
                                    particle_adjacency: vbd.MeshAdjacencyData, f: wp.vec3, h: wp.mat33):
    """Newton's `accumulate_elasticity_force_and_hessian` for a cloth (no tetrahedra: the shared-topology check
    refuses them), its bending through `bending_force_hessian`."""
    if tri_indices.shape[0] > 0:
        for i_adj_tri in range(vbd.get_vertex_num_adjacent_faces(particle_adjacency, particle_index)):
            tri_index, vertex_order = vbd.get_vertex_adjacent_face_id_order(particle_adjacency, particle_index,
                                                                           i_adj_tri)
            if tri_materials[tri_index, 0] > 0.0 or tri_materials[tri_index, 1] > 0.0:
                f_tri, h_tri = vbd.evaluate_neo_hookean_membrane_force_hessian(
                    tri_index, vertex_order, pos, pos_prev, tri_indices, tri_poses[tri_index], tri_areas[tri_index],
                    tri_materials[tri_index, 0], tri_materials[tri_index, 1], tri_materials[tri_index, 2], dt)
                f = f + f_tri
                h = h + h_tri
    if edge_indices.shape[0] > 0:
        for i_adj_edge in range(vbd.get_vertex_num_adjacent_edges(particle_adjacency, particle_index)):
            nei_edge_index, vertex_order_on_edge = vbd.get_vertex_adjacent_edge_id_order(
                particle_adjacency, particle_index, i_adj_edge)
            if edge_bending_properties[nei_edge_index, 0] > 0.0:
                f_edge, h_edge = bending_force_hessian(
                    nei_edge_index, vertex_order_on_edge, pos, pos_prev, edge_indices, edge_rest_angles,
                    edge_rest_length, edge_bending_properties[nei_edge_index, 0],
                    edge_bending_properties[nei_edge_index, 1], dt)
                f = f + f_edge
                h = h + h_edge
    return f, h
