"""The batched Newton model: one world per pose, each with the garment and the kinematic body proxies (capsules,
and pieces of the body mesh where a character has them: Character.mesh_colliders).

All worlds sit at the origin (offsetting worlds costs float32 precision), and the caller may move that origin to
the garment (sim.settle.simulation_origin) for the same reason. Units: cm, g, s; gravity -981 cm/s^2 on Y.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .character import Character
from .settings import CONTACT_CAPACITY_KEYS, ClothMaterial, ContactSettings, contact_result_keys  # noqa: F401


@dataclass
class BatchedScene:
    model: "object"
    num_worlds: int
    particles_per_world: int
    bodies_per_world: int
    body_of_joint: np.ndarray  # (J,) body index inside a world, -1 for joints without proxies
    proxy_indices: np.ndarray  # (C,) character proxies included
    device: str


def _capsule_xform(a: np.ndarray, b: np.ndarray, origin: np.ndarray) -> tuple[wp.transform, float]:
    """Shape transform (relative to the bone's T-pose frame at `origin`) and half height of capsule a-b."""
    d = b - a
    length = float(np.linalg.norm(d))
    center = 0.5 * (a + b) - origin
    if length < 1e-9:
        return wp.transform(wp.vec3(*center), wp.quat_identity()), 0.0
    z = d / length
    q = wp.quat_between_vectors(wp.vec3(0.0, 0.0, 1.0), wp.vec3(*z))
    return wp.transform(wp.vec3(*center), q), 0.5 * length


def build_batched_scene(vertices: np.ndarray, faces: np.ndarray, character: Character, num_worlds: int,
                        material: ClothMaterial, contact: ContactSettings, device: str,
                        proxy_indices: np.ndarray | None = None) -> BatchedScene:
    import newton

    bone, a, b, r = character.proxy_arrays()
    if proxy_indices is None:
        proxy_indices = np.arange(len(bone))
    proxy_indices = np.asarray(proxy_indices, dtype=np.int64)

    template = newton.ModelBuilder(up_axis=newton.Axis.Y, gravity=(0.0, -981.0, 0.0))
    cfg = newton.ModelBuilder.ShapeConfig(
        ke=contact.stiffness, kd=contact.damping, mu=contact.friction, margin=0.0, gap=0.0,
        has_shape_collision=False, has_particle_collision=True, density=0.0,
    )
    body_of_joint = -np.ones(len(character.joint_names), dtype=np.int64)
    kept_bones = set(bone[proxy_indices].tolist())
    for j in sorted(kept_bones):
        origin = character.tpose_joints[j]
        body_of_joint[j] = template.add_body(
            xform=wp.transform(wp.vec3(*origin), wp.quat_identity()), is_kinematic=True,
            label=character.joint_names[j],
        )
        for k in proxy_indices[bone[proxy_indices] == j]:
            xf, hh = _capsule_xform(a[k], b[k], origin)
            name = character.proxies[k].name
            if hh == 0.0:
                template.add_shape_sphere(int(body_of_joint[j]), xform=xf, radius=float(r[k]), cfg=cfg, label=name)
            else:
                template.add_shape_capsule(int(body_of_joint[j]), xform=xf, radius=float(r[k]), half_height=hh,
                                           cfg=cfg, label=name)
        for piece in character.mesh_colliders:  # the body's own surface where capsules fit it poorly
            if piece.bone == j:
                mesh = newton.Mesh((piece.vertices - origin).astype(np.float32), piece.faces.ravel(),
                                   compute_inertia=False, is_solid=False)
                template.add_shape_mesh(int(body_of_joint[j]), mesh=mesh, cfg=cfg, label=piece.name)
    template.add_cloth_mesh(
        pos=wp.vec3(0.0, 0.0, 0.0), rot=wp.quat_identity(), scale=1.0, vel=wp.vec3(0.0, 0.0, 0.0),
        vertices=[wp.vec3(*p) for p in np.asarray(vertices, dtype=np.float32)],
        indices=np.asarray(faces, dtype=np.int32).ravel().tolist(),
        density=material.density, tri_ke=material.stretch_stiffness, tri_ka=material.area_stiffness,
        tri_kd=material.stretch_damping, edge_ke=material.bending_stiffness, edge_kd=material.bending_damping,
        particle_radius=material.particle_radius,
    )
    template.color()
    scene = newton.ModelBuilder(up_axis=newton.Axis.Y, gravity=(0.0, -981.0, 0.0))
    scene.replicate(template, copy_count=num_worlds)
    model = scene.finalize(device=device, requires_grad=False)
    model.soft_contact_ke = contact.stiffness
    model.soft_contact_kd = contact.damping
    model.soft_contact_mu = contact.friction
    if material.flat_rest_angle and model.edge_count:
        model.edge_rest_angle.zero_()
    pstart = model.particle_world_start.numpy()
    bstart = model.body_world_start.numpy()
    nv = len(vertices)
    nb = int(template.body_count)
    if not (np.array_equal(pstart[:num_worlds], np.arange(num_worlds) * nv)
            and np.array_equal(bstart[:num_worlds], np.arange(num_worlds) * nb)):
        raise RuntimeError("newton laid out replicated worlds in an unexpected order")
    return BatchedScene(model, num_worlds, nv, nb, body_of_joint, proxy_indices, device)


class ColourOrder:
    """The order each colour's particles are launched in (`settle.interleave_worlds`), switched in place.

    Newton's replicate lists a colour world after world, so a warp of the elasticity sweep holds 32 different
    vertices of one world: different loop counts (4-8 triangles, 6-12 bending edges) and 32 topology reads. Every
    world has the template's colour classes, but replicate hands them to the launches in a load-balancing order that
    varies by world, so a vertex sits in a given launch in about 1 world of 5 (51 of 256). Ordered by (vertex,
    world), a warp then holds 1.6 vertices on average instead of 32: nearly the same loops, and with
    `settle.shared_topology` one or two topology reads for the warp (H200: 1.10x the elasticity sweep at 256
    worlds). But a frozen world's threads then idle inside warps of busy worlds, where in Newton's order its warps
    exit at once: at 45 % occupancy the interleaved order made a frame 1.14x slower. So the settle interleaves only
    while every world holds a pose, and goes back to Newton's order once worlds idle (the stream's tail).

    A colour is the same set in either order and its particles are independent within the launch (each writes only
    its own displacement), so the results are the same to the bit (tests/test_interleave.py). The switch rewrites
    the colour arrays in place: a captured CUDA graph keeps reading them."""

    def __init__(self, model, particles_per_world: int):
        self.groups = list(model.particle_color_groups)  # the arrays the solver launches over (and a graph holds)
        nv = int(particles_per_world)
        self.newton = [g.numpy().copy() for g in self.groups]
        self.interleaved = [interleaved_ids(ids, nv) for ids in self.newton]
        self.current = "newton"

    def use(self, interleaved: bool) -> None:
        want = "interleaved" if interleaved else "newton"
        if want != self.current:
            for g, ids in zip(self.groups, self.interleaved if interleaved else self.newton, strict=True):
                g.assign(ids)
            self.current = want


def interleaved_ids(ids: np.ndarray, particles_per_world: int) -> np.ndarray:
    """Particle ids sorted by vertex, then world: ColourOrder's interleaved order of one colour."""
    nv = int(particles_per_world)
    return ids[np.lexsort((ids // nv, ids % nv))]


def interleaved_groups(groups: list, particles_per_world: int) -> list:
    """Each colour's particle ids (wp.array, int32) in the interleaved order, as new arrays (the kernel probe)."""
    return [wp.array(interleaved_ids(g.numpy(), particles_per_world), dtype=wp.int32, device=g.device)
            for g in groups]
