"""VBD's elasticity sweep reading one copy of the garment for every world (`settle.shared_topology`).

Every world of a batch holds the same garment, but Newton replicates its triangles, edges, rest shapes and adjacency
once per world: at 256 worlds its tiled elasticity kernel (68 % of a frame, docs/benchmarks/README.md) streams 256
copies of the same ~0.6 MB. These kernels do the same per-vertex math with Newton's own functions, in Newton's
order (its colouring, its 16-lane reduction), but read world 0's topology for every world and each world's
positions through a view at the world's offset. The results are the same to the bit (tests/test_shared_topology.py
on the CPU for the plain kernel; scripts/probes/shared_topology_kernel.py on a GPU for the tiled one), so the path
does not change; only the memory traffic does.

`install(solver, particles_per_world)` swaps the sweep inside a SolverVBD: the tiled kernel where it tiles (CUDA), the
plain one otherwise (sim.newton_compat holds the private names and the hook that launches it)."""

from __future__ import annotations

import numpy as np
import warp as wp

from .newton_compat import ParticleFlags, VBDWithGuessHook
from .newton_compat import vbd_kernels as vbd

LANES = vbd.TILE_SIZE_TRI_MESH_ELASTICITY_SOLVE
VEC3_BYTES = 12


@wp.func
def _vertex_update(i: int, v: int, dt: float, prev_w: wp.array[wp.vec3], pos_w: wp.array[wp.vec3],
                   mass: wp.array[float], inertia: wp.array[wp.vec3], particle_flags: wp.array[wp.int32],
                   tri_indices: wp.array2d[wp.int32], tri_poses: wp.array[wp.mat22], tri_materials: wp.array2d[float],
                   tri_areas: wp.array[float], edge_indices: wp.array2d[wp.int32], edge_rest_angles: wp.array[float],
                   edge_rest_length: wp.array[float], edge_bending_properties: wp.array2d[float],
                   tet_indices: wp.array2d[wp.int32], tet_poses: wp.array[wp.mat33], tet_materials: wp.array2d[float],
                   particle_adjacency: vbd.MeshAdjacencyData, particle_forces: wp.array[wp.vec3],
                   particle_hessians: wp.array[wp.mat33], particle_displacements: wp.array[wp.vec3]):
    """Newton's `solve_elasticity` for particle i, vertex v of its world, whose positions are prev_w / pos_w (views
    of that world, indexed by vertex): the plain kernels' one body, whatever the positions' layout."""
    if (particle_flags[i] & ParticleFlags.ACTIVE) == 0 or mass[i] == 0.0:
        particle_displacements[i] = wp.vec3(0.0)
        return
    dt2 = 1.0 / (dt * dt)
    f = mass[i] * (inertia[i] - pos_w[v]) * dt2
    h = mass[i] * dt2 * wp.identity(n=3, dtype=float)
    f, h = vbd.accumulate_elasticity_force_and_hessian(
        v, dt, prev_w, pos_w, tri_indices, tri_poses, tri_materials, tri_areas, edge_indices, edge_rest_angles,
        edge_rest_length, edge_bending_properties, tet_indices, tet_poses, tet_materials, particle_adjacency, f, h)
    h = h + particle_hessians[i]
    f = f + particle_forces[i]
    if wp.abs(wp.determinant(h)) > 1e-8:
        particle_displacements[i] = particle_displacements[i] + wp.inverse(h) * f


def make_plain_kernel(nv: int):
    """One thread per vertex: Newton's `solve_elasticity`, same arguments, on shared topology."""

    @wp.kernel(module="unique", enable_backward=False)
    def shared_plain(dt: float, particle_ids_in_color: wp.array[wp.int32], pos_prev: wp.array[wp.vec3],
                     pos: wp.array[wp.vec3], mass: wp.array[float], inertia: wp.array[wp.vec3],
                     particle_flags: wp.array[wp.int32], tri_indices: wp.array2d[wp.int32],
                     tri_poses: wp.array[wp.mat22], tri_materials: wp.array2d[float], tri_areas: wp.array[float],
                     edge_indices: wp.array2d[wp.int32], edge_rest_angles: wp.array[float],
                     edge_rest_length: wp.array[float], edge_bending_properties: wp.array2d[float],
                     tet_indices: wp.array2d[wp.int32], tet_poses: wp.array[wp.mat33],
                     tet_materials: wp.array2d[float], particle_adjacency: vbd.MeshAdjacencyData,
                     particle_forces: wp.array[wp.vec3], particle_hessians: wp.array[wp.mat33],
                     particle_displacements: wp.array[wp.vec3]):
        i = particle_ids_in_color[wp.tid()]
        w = i // nv
        off = wp.uint64(w) * wp.uint64(nv * VEC3_BYTES)
        _vertex_update(i, i - w * nv, dt, wp.array(ptr=pos_prev.ptr + off, shape=(nv,), dtype=wp.vec3),
                       wp.array(ptr=pos.ptr + off, shape=(nv,), dtype=wp.vec3), mass, inertia, particle_flags,
                       tri_indices, tri_poses, tri_materials, tri_areas, edge_indices, edge_rest_angles,
                       edge_rest_length, edge_bending_properties, tet_indices, tet_poses, tet_materials,
                       particle_adjacency, particle_forces, particle_hessians, particle_displacements)

    return shared_plain


def make_tiled_kernel(nv: int):
    """Newton's tiled kernel (16 lanes a vertex, two vertices a warp; triangles and edges, no tets), same
    arguments and launch, on shared topology. CUDA only: its reduction is warp shuffles."""
    half_sum = vbd._warp_half_reduce_sum

    @wp.kernel(module="unique", enable_backward=False)
    def shared_tiled(dt: float, particle_ids_in_color: wp.array[wp.int32], pos_prev: wp.array[wp.vec3],
                     pos: wp.array[wp.vec3], mass: wp.array[float], inertia: wp.array[wp.vec3],
                     particle_flags: wp.array[wp.int32], tri_indices: wp.array2d[wp.int32],
                     tri_poses: wp.array[wp.mat22], tri_materials: wp.array2d[float], tri_areas: wp.array[float],
                     edge_indices: wp.array2d[wp.int32], edge_rest_angles: wp.array[float],
                     edge_rest_length: wp.array[float], edge_bending_properties: wp.array2d[float],
                     tet_indices: wp.array2d[wp.int32], tet_poses: wp.array[wp.mat33],
                     tet_materials: wp.array2d[float], particle_adjacency: vbd.MeshAdjacencyData,
                     particle_forces: wp.array[wp.vec3], particle_hessians: wp.array[wp.mat33],
                     particle_displacements: wp.array[wp.vec3]):
        tid = wp.tid()
        slot = tid // LANES
        lane = tid % LANES
        valid = slot < particle_ids_in_color.shape[0]
        i = int(0)
        dynamic = False
        if valid:
            i = particle_ids_in_color[slot]
            dynamic = (particle_flags[i] & ParticleFlags.ACTIVE) != 0 and mass[i] != 0.0
        w = i // nv
        v = i - w * nv
        off = wp.uint64(w) * wp.uint64(nv * VEC3_BYTES)
        pos_w = wp.array(ptr=pos.ptr + off, shape=(nv,), dtype=wp.vec3)
        prev_w = wp.array(ptr=pos_prev.ptr + off, shape=(nv,), dtype=wp.vec3)
        f = wp.vec3(0.0)
        h = wp.mat33(0.0)
        if dynamic:
            done = int(0)
            n_faces = vbd.get_vertex_num_adjacent_faces(particle_adjacency, v)
            while done + lane < n_faces:
                tri, order = vbd.get_vertex_adjacent_face_id_order(particle_adjacency, v, done + lane)
                done += LANES
                if tri_materials[tri, 0] > 0.0 or tri_materials[tri, 1] > 0.0:
                    ft, ht = vbd.evaluate_neo_hookean_membrane_force_hessian(
                        tri, order, pos_w, prev_w, tri_indices, tri_poses[tri], tri_areas[tri],
                        tri_materials[tri, 0], tri_materials[tri, 1], tri_materials[tri, 2], dt)
                    f += ft
                    h += ht
            done = int(0)
            n_edges = vbd.get_vertex_num_adjacent_edges(particle_adjacency, v)
            while done + lane < n_edges:
                e, order = vbd.get_vertex_adjacent_edge_id_order(particle_adjacency, v, done + lane)
                done += LANES
                if edge_bending_properties[e, 0] > 0.0:
                    fe, he = vbd.evaluate_dihedral_angle_based_bending_force_hessian(
                        e, order, pos_w, prev_w, edge_indices, edge_rest_angles, edge_rest_length,
                        edge_bending_properties[e, 0], edge_bending_properties[e, 1], dt)
                    f += fe
                    h += he
        f_total = wp.vec3(half_sum(f[0]), half_sum(f[1]), half_sum(f[2]))
        h_total = wp.mat33(half_sum(h[0, 0]), half_sum(h[0, 1]), half_sum(h[0, 2]), half_sum(h[1, 0]),
                           half_sum(h[1, 1]), half_sum(h[1, 2]), half_sum(h[2, 0]), half_sum(h[2, 1]),
                           half_sum(h[2, 2]))
        if lane == 0 and valid:
            if not dynamic:
                particle_displacements[i] = wp.vec3(0.0)
                return
            dt2 = 1.0 / (dt * dt)
            h_total = h_total + mass[i] * dt2 * wp.identity(n=3, dtype=float) + particle_hessians[i]
            if wp.abs(wp.determinant(h_total)) > 1e-8:
                f_total = f_total + mass[i] * (inertia[i] - pos[i]) * dt2 + particle_forces[i]
                particle_displacements[i] = particle_displacements[i] + wp.inverse(h_total) * f_total

    return shared_tiled


def make_world_minor_kernel(nv: int):
    """The shared plain kernel reading positions stored vertex by vertex, the worlds of a vertex side by side
    (vertex v of world w at v * worlds + w: a WorldMinorMirror), through (worlds, nv) strided views. With the
    interleaved colours a warp's 32 lanes then read one neighbour's 32 worlds from 384 contiguous bytes instead of 32
    cache lines (H200: 1.32x the shared plain sweep at 256 worlds, 1.39x at 1024). The same math on the same
    values: the same displacements to the bit. Launched with `solve_elasticity`'s arguments but the two position
    arrays (WorldMinorMirror.launch swaps them)."""

    @wp.kernel(module="unique", enable_backward=False)
    def world_minor_plain(dt: float, particle_ids_in_color: wp.array[wp.int32], pos_prev: wp.array2d[wp.vec3],
                          pos: wp.array2d[wp.vec3], mass: wp.array[float], inertia: wp.array[wp.vec3],
                          particle_flags: wp.array[wp.int32], tri_indices: wp.array2d[wp.int32],
                          tri_poses: wp.array[wp.mat22], tri_materials: wp.array2d[float], tri_areas: wp.array[float],
                          edge_indices: wp.array2d[wp.int32], edge_rest_angles: wp.array[float],
                          edge_rest_length: wp.array[float], edge_bending_properties: wp.array2d[float],
                          tet_indices: wp.array2d[wp.int32], tet_poses: wp.array[wp.mat33],
                          tet_materials: wp.array2d[float], particle_adjacency: vbd.MeshAdjacencyData,
                          particle_forces: wp.array[wp.vec3], particle_hessians: wp.array[wp.mat33],
                          particle_displacements: wp.array[wp.vec3]):
        i = particle_ids_in_color[wp.tid()]
        w = i // nv
        _vertex_update(i, i - w * nv, dt, pos_prev[w], pos[w], mass, inertia, particle_flags, tri_indices, tri_poses,
                       tri_materials, tri_areas, edge_indices, edge_rest_angles, edge_rest_length,
                       edge_bending_properties, tet_indices, tet_poses, tet_materials, particle_adjacency,
                       particle_forces, particle_hessians, particle_displacements)

    return world_minor_plain


@wp.kernel(enable_backward=False)
def _to_world_minor(src: wp.array[wp.vec3], nv: int, worlds: int, dst: wp.array[wp.vec3]):
    i = wp.tid()  # the mirror's index, v * worlds + w: consecutive threads write consecutive addresses
    v = i // worlds
    w = i - v * worlds
    dst[i] = src[w * nv + v]


@wp.kernel(enable_backward=False)
def _to_world_minor_ids(src: wp.array[wp.vec3], ids: wp.array[wp.int32], nv: int, worlds: int,
                        dst: wp.array[wp.vec3]):
    i = ids[wp.tid()]  # a particle of the colour (world-major index)
    w = i // nv
    dst[(i - w * nv) * worlds + w] = src[i]


class WorldMinorMirror:
    """A vertex-major copy of the positions the elasticity sweep reads (`settle.world_minor_sweep`).

    Newton keeps each world's particles together (world-major), so the lanes of an interleaved warp (one vertex, many
    worlds) read one line each. The mirror stores the worlds of a vertex side by side and is refreshed from
    Newton's arrays right before every colour's launch (the iterate; the step's start positions once a step), or,
    by the fused sweep (sim.fused_sweep), for the particles that moved since. The solver's own arrays stay as they
    are."""

    def __init__(self, particle_count: int, nv: int, device):
        self.nv, self.worlds = int(nv), int(particle_count) // int(nv)
        self.prev = wp.zeros(particle_count, dtype=wp.vec3, device=device)
        self.pos = wp.zeros(particle_count, dtype=wp.vec3, device=device)
        self.prev_view, self.pos_view = (wp.array(ptr=a.ptr, dtype=wp.vec3, shape=(self.worlds, self.nv),
                                                  strides=(VEC3_BYTES, self.worlds * VEC3_BYTES), device=device)
                                         for a in (self.prev, self.pos))

    prev_stale = True  # the step's start positions changed (a new step): the next launch copies them too

    def refresh(self, prev: wp.array | None, pos: wp.array, ids: wp.array | None = None) -> None:
        """Copy `prev` (if given) and `pos` into the mirror: every particle, or only those of `ids`."""
        for src, dst in ((prev, self.prev), (pos, self.pos)):
            if src is None:
                continue
            if ids is None:
                wp.launch(_to_world_minor, dim=dst.shape[0], inputs=[src, self.nv, self.worlds, dst],
                          device=dst.device)
            else:
                wp.launch(_to_world_minor_ids, dim=ids.shape[0], inputs=[src, ids, self.nv, self.worlds, dst],
                          device=dst.device)

    def sync(self, prev: wp.array, pos: wp.array, ids: wp.array | None = None) -> None:
        """Before a sweep's launch: the iterate `pos` (every particle, or those of `ids`), and the step's start
        positions `prev` once a step (the solver marks a new step)."""
        self.refresh(prev if self.prev_stale else None, pos, ids)
        self.prev_stale = False

    def launch(self, launch, kernel, inputs: list, **kw) -> None:
        """Launch `kernel` (make_world_minor_kernel's) with SolverVBD's elasticity inputs, the positions mirrored
        (sync: the iterate before every colour, the step's start positions once a step)."""
        self.sync(inputs[2], inputs[3])
        launch(kernel=kernel, inputs=[*inputs[:2], self.prev_view, self.pos_view, *inputs[4:]], **kw)


def sweep_inputs(solver, particle_q) -> list:
    """The elasticity kernels' inputs after (dt, particle ids of a colour), in SolverVBD's order, from its state:
    one sweep of every colour with these and the positions particle_q is what the solver launches."""
    m = solver.model
    return [solver.particle_q_prev, particle_q, m.particle_mass, solver.inertia, m.particle_flags,
            m.tri_indices, m.tri_poses, m.tri_materials, m.tri_areas, m.edge_indices, m.edge_rest_angle,
            m.edge_rest_length, m.edge_bending_properties, m.tet_indices, m.tet_poses, m.tet_materials,
            solver.particle_adjacency, solver.particle_forces, solver.particle_hessians]


def check_shared_layout(model, adjacency, nv: int) -> None:
    """The kernels' premise: world 0's vertices meet only world 0's triangles and edges, which hold world 0's vertex
    indices (Newton's replicate lays worlds out one after another). Raises RuntimeError otherwise."""
    if model.tet_count:
        raise RuntimeError("shared topology: tetrahedra are not supported")
    if model.particle_count % nv:
        raise RuntimeError(f"shared topology: {model.particle_count} particles are not whole worlds of {nv}")
    faces = adjacency.v_adj_tris.numpy()[:adjacency.v_adj_tris_offsets.numpy()[nv]:2]
    edges = adjacency.v_adj_edges.numpy()[:adjacency.v_adj_edges_offsets.numpy()[nv]:2]
    tri, edge = model.tri_indices.numpy(), model.edge_indices.numpy()
    if (len(faces) and tri[faces].max() >= nv) or (len(edges) and edge[edges].max() >= nv):
        raise RuntimeError("shared topology: world 0's triangles or edges reach other worlds' vertices")
    per_world = model.particle_count // nv
    if per_world > 1 and not np.array_equal(tri[: model.tri_count // per_world] + nv,
                                            tri[model.tri_count // per_world: 2 * (model.tri_count // per_world)]):
        raise RuntimeError("shared topology: world 1's triangles are not world 0's, shifted")


def install(solver, nv: int, world_minor: bool = False) -> str:
    """Swap SolverVBD's elasticity sweep for the shared-topology one of the same kind (same arguments, same launch):
    the tiled kernel where the solver tiles (CUDA), else the plain one (a VBDWithGuessHook launches it); or, with
    `world_minor`, the plain one reading a WorldMinorMirror. Returns which ("tiled", "plain" or "world-minor")."""
    check_shared_layout(solver.model, solver.particle_adjacency, nv)
    # compiled as SolverVBD compiled Newton's kernels (it sets VBD's module options when it is built)
    options = {"fast_math": wp.get_module_options(vbd)["fast_math"]}
    if getattr(solver, "_tiled_elasticity_kernel", None) is not None:
        if world_minor:
            raise RuntimeError("settle.world_minor_sweep needs the plain elasticity kernel (settle.tile_solve = false)")
        if solver._tiled_elasticity_particles_per_block != 2:
            raise RuntimeError("shared topology needs Newton's tiled solve with two particles per warp (no tets)")
        kernel = make_tiled_kernel(nv)
        wp.set_module_options(options, module=kernel.module)
        solver._tiled_elasticity_kernel = kernel
        return "tiled"
    if not isinstance(solver, VBDWithGuessHook):
        raise RuntimeError("shared topology's plain kernel needs a solver that can launch it (VBDWithGuessHook)")
    kernel = make_world_minor_kernel(nv) if world_minor else make_plain_kernel(nv)
    wp.set_module_options(options, module=kernel.module)
    solver.plain_elasticity_kernel = kernel
    if world_minor:
        solver.elasticity_mirror = WorldMinorMirror(solver.model.particle_count, nv, solver.model.device)
        return "world-minor"
    return "plain"
