"""Body contacts for a body of capsules, one thread a particle (`contact.capsule_kernel`).

Newton's CollisionPipeline generates the cloth's body contacts with one thread per particle-shape pair of every
world (`create_soft_contacts`: 256 worlds x 6436 particles x 27 capsules = 44 M threads, 21 times a frame), and
runs a rigid broad and narrow phase the settle never uses (its capsules are kinematic and do not collide with
each other). With capsules only, one thread a particle can loop over its own world's capsules: the same tests
with Newton's own functions (its transforms, `sdf_capsule` and its gradient, its contact test and records), 27x
fewer threads, the capsules' data the same for a whole warp.

The contacts are Newton's: the same records. Only their order in the buffer can differ (on the CPU, particle by
particle instead of capsule by capsule), and a particle's own contacts keep their order (its capsules in index
order, both ways), which is the order VBD sums them in on the CPU: a settle there ends where Newton's does, to the
bit (tests/test_capsule_contacts.py). On a GPU the order of the atomics varies from run to run either way."""

from __future__ import annotations

import numpy as np
import warp as wp
from newton import GeoType

from .newton_compat import ParticleFlags, ShapeFlags, sdf_capsule, sdf_capsule_grad

Z_AXIS = 2  # newton.Axis.Z: Newton's capsules lie along their local Z


@wp.kernel(enable_backward=False)
def _clear_counters(counters: wp.array[wp.int32], generation: wp.array[wp.int32]):
    """What Newton's collide does first (fused into its AABB kernel): every contact counter to 0, a new generation."""
    for i in range(counters.shape[0]):
        counters[i] = 0
    g = generation[0]
    if g == 2147483647:  # Newton's wrap, past its sentinel -1
        g = 0
    else:
        g = g + 1
    generation[0] = g


@wp.kernel(enable_backward=False)
def capsule_soft_contacts(particle_q: wp.array[wp.vec3], particle_radius: wp.array[float],
                          particle_flags: wp.array[wp.int32], particle_world: wp.array[int],
                          body_q: wp.array[wp.transform], shape_transform: wp.array[wp.transform],
                          shape_body: wp.array[int], shape_scale: wp.array[wp.vec3],
                          shape_margin: wp.array[float], shape_flags: wp.array[wp.int32],
                          shape_world_start: wp.array[wp.int32], margin: float, soft_contact_max: int,
                          soft_contact_count: wp.array[int], soft_contact_particle: wp.array[int],
                          soft_contact_indices: wp.array[wp.vec3i], soft_contact_barycentric: wp.array[wp.vec3],
                          soft_contact_shape: wp.array[int], soft_contact_body_pos: wp.array[wp.vec3],
                          soft_contact_body_vel: wp.array[wp.vec3], soft_contact_normal: wp.array[wp.vec3],
                          slots: int, particle_contact_n: wp.array[wp.int32],
                          particle_contact_ids: wp.array[wp.int32]):
    p = wp.tid()
    listed = int(0)  # the particle's records so far (listed at p * slots + k when slots > 0: the fused sweep's)
    if slots > 0:
        particle_contact_n[p] = 0  # what a particle that returns early keeps
    if (particle_flags[p] & ParticleFlags.ACTIVE) == 0:
        return
    w = particle_world[p]
    if w < 0:  # a particle of every world: unsupported() refuses such a model
        return
    px = particle_q[p]
    radius = particle_radius[p]
    for s in range(shape_world_start[w], shape_world_start[w + 1]):
        if (shape_flags[s] & ShapeFlags.COLLIDE_PARTICLES) == 0:
            continue
        # from here on Newton's create_soft_contacts, capsule branch, line for line
        rigid_index = shape_body[s]
        X_wb = wp.transform_identity()
        if rigid_index >= 0:
            X_wb = body_q[rigid_index]
        X_bs = shape_transform[s]
        X_ws = wp.transform_multiply(X_wb, X_bs)
        X_sw = wp.transform_inverse(X_ws)
        x_local = wp.transform_point(X_sw, px)
        geo_scale = shape_scale[s]
        s_margin = float(0.0)
        if shape_margin.shape[0] > 0:
            s_margin = shape_margin[s]
        d = sdf_capsule(x_local, geo_scale[0], geo_scale[1], Z_AXIS)
        n = sdf_capsule_grad(x_local, geo_scale[0], geo_scale[1], Z_AXIS)
        v = wp.vec3()
        if d < margin + s_margin + radius:
            index = wp.atomic_add(soft_contact_count, 0, 1)  # unbounded, as Newton's: the peak check reads it
            if index < soft_contact_max:
                body_pos = wp.transform_point(X_bs, x_local - n * d)
                body_vel = wp.transform_vector(X_bs, v)
                world_normal = wp.transform_vector(X_ws, n)
                soft_contact_shape[index] = s
                soft_contact_body_pos[index] = body_pos
                soft_contact_body_vel[index] = body_vel
                soft_contact_particle[index] = p
                soft_contact_indices[index] = wp.vec3i(p, -1, -1)
                soft_contact_barycentric[index] = wp.vec3(1.0, 0.0, 0.0)
                soft_contact_normal[index] = world_normal
                if slots > 0:
                    particle_contact_ids[p * slots + listed] = index
                    listed += 1
    if slots > 0:
        particle_contact_n[p] = listed


def unsupported(model) -> str:
    """'' where the kernel gives Newton's contacts for `model`, else why not (a mesh collider, a shape or a
    particle shared by every world)."""
    flags = model.shape_flags.numpy()
    collides = (flags & int(ShapeFlags.COLLIDE_PARTICLES)) != 0
    types = model.shape_type.numpy()[collides]
    if (types != int(GeoType.CAPSULE)).any():
        return "a body shape other than a capsule (a mesh collider) touches the cloth"
    world = model.shape_world.numpy()
    if (world[collides] < 0).any():
        return "a shape shared by every world"
    if model.particle_count and (model.particle_world.numpy() < 0).any():
        return "a particle shared by every world"
    return ""


class CapsuleContacts:
    """Drop-in for the settle's `pipeline.collide(state, contacts)`: fills `contacts` (made by `pipeline`, whose
    soft_contact_max and gap it uses) as Newton's collide would for a body of capsules.

    With `particle_lists` it also lists each particle's records (`particle_contact_n`, and their indices at
    `particle_contact_ids[p * slots + k]`, in the order written), for the fused sweep (sim.fused_sweep). A particle
    meets each capsule of its world once, so `slots` (the most capsules a world has) always suffices."""

    def __init__(self, model, pipeline, particle_lists: bool = False):
        why = unsupported(model)
        if why:
            raise ValueError(f"contact.capsule_kernel: {why}; use Newton's contact generation")
        if getattr(pipeline, "enable_rigid_soft_full_surface_contact", False):
            raise ValueError("contact.capsule_kernel: Newton's full-surface contact is on")
        self.model = model
        self.pipeline = pipeline
        self.soft_contact_max = int(pipeline.soft_contact_max)
        self.gap = float(pipeline.soft_contact_gap)
        starts = model.shape_world_start.numpy().astype(np.int32)
        self.shape_world_start = wp.array(starts[:model.world_count + 1], dtype=wp.int32, device=model.device)
        self.slots = 0
        self.particle_contact_n = self.particle_contact_ids = None
        if particle_lists:
            self.slots = max(1, int(np.diff(starts[:model.world_count + 1]).max(initial=0)))
            self.particle_contact_n = wp.zeros(model.particle_count, dtype=wp.int32, device=model.device)
            self.particle_contact_ids = wp.zeros(model.particle_count * self.slots, dtype=wp.int32,
                                                 device=model.device)

    def collide(self, state, contacts) -> None:
        m = self.model
        wp.launch(_clear_counters, dim=1, device=m.device,
                  inputs=[contacts.contact_counters, contacts.contact_generation])
        wp.launch(capsule_soft_contacts, dim=m.particle_count, device=m.device,
                  inputs=[state.particle_q, m.particle_radius, m.particle_flags, m.particle_world, state.body_q,
                          m.shape_transform, m.shape_body, m.shape_scale, m.shape_margin, m.shape_flags,
                          self.shape_world_start, self.gap, self.soft_contact_max],
                  outputs=[contacts.soft_contact_count, contacts.soft_contact_particle, contacts.soft_contact_indices,
                           contacts.soft_contact_barycentric, contacts.soft_contact_shape,
                           contacts.soft_contact_body_pos, contacts.soft_contact_body_vel,
                           contacts.soft_contact_normal, self.slots, self.particle_contact_n,
                           self.particle_contact_ids])
