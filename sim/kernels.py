"""Warp kernels of the settle loop: body poses by forward kinematics, velocity damping, per-world residuals.

Everything runs on the device so the substep loop can be captured in a CUDA graph; per-world state (time since
start, active flag) lives in device arrays.
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})  # nothing differentiates the settle: no adjoints to compile


@wp.func
def smoothstep(x: float):
    x = wp.clamp(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


@wp.func
def staged_alpha(x: float, stages: int):
    """Pose blend at transition fraction x: `stages` eased steps, each starting and ending at rest."""
    x = wp.clamp(x, 0.0, 1.0)
    if stages <= 1:
        return smoothstep(x)
    s = x * float(stages)
    k = wp.min(wp.floor(s), float(stages - 1))
    return (k + smoothstep(s - k)) / float(stages)


@wp.kernel
def drive_bodies(
    world_time: wp.array[float],
    transition: float,
    stages: int,
    start_rot: wp.array2d[wp.quat],  # (W, J) local rotations at t = 0
    target_rot: wp.array2d[wp.quat],  # (W, J) local rotations to reach at t = transition
    offsets: wp.array[wp.vec3],  # (J,) T-pose offset from parent
    parents: wp.array[int],  # (J,)
    body_of_joint: wp.array[int],  # (J,) body index inside a world, -1 if the joint has no body
    bodies_per_world: int,
    scratch_rot: wp.array2d[wp.quat],  # (W, J) world rotations
    scratch_pos: wp.array2d[wp.vec3],  # (W, J) world joint positions
    body_q: wp.array[wp.transform],
):
    """One thread per world: slerp every joint from start to target, then walk the chain (parents come first)."""
    w = wp.tid()
    alpha = float(1.0)
    if transition > 0.0:
        alpha = staged_alpha(world_time[w] / transition, stages)
    num_joints = offsets.shape[0]
    for j in range(num_joints):
        q = wp.quat_slerp(start_rot[w, j], target_rot[w, j], alpha)
        p = parents[j]
        if p < 0:
            scratch_rot[w, j] = q
            scratch_pos[w, j] = offsets[j]
        else:
            qp = scratch_rot[w, p]
            scratch_rot[w, j] = wp.normalize(qp * q)
            scratch_pos[w, j] = scratch_pos[w, p] + wp.quat_rotate(qp, offsets[j])
        b = body_of_joint[j]
        if b >= 0:
            body_q[w * bodies_per_world + b] = wp.transform(scratch_pos[w, j], scratch_rot[w, j])


@wp.kernel
def carry_with_skin(
    particle_world: wp.array[wp.int32],
    particles_per_world: int,
    world_active: wp.array[wp.int32],
    skin_joint: wp.array2d[wp.int32],  # (V, K) a vertex's joints
    skin_weight: wp.array2d[float],  # (V, K)
    prev_rot: wp.array2d[wp.quat],  # (W, J) world joint rotations before this step's drive
    prev_pos: wp.array2d[wp.vec3],
    rot: wp.array2d[wp.quat],  # (W, J) after it
    pos: wp.array2d[wp.vec3],
    q: wp.array[wp.vec3],
):
    """Move every cloth vertex with its bones' motion over one step (LBS of the increment), so the body carries
    the cloth instead of dragging it by contact and friction. A vertex none of whose joints moved stays bit for bit
    (a held pose gets no round-off drift)."""
    i = wp.tid()
    w = int(particle_world[i])
    if world_active[w] == 0:
        return
    v = i - w * particles_per_world
    moved = bool(False)  # noqa: UP018 (Warp: a typed constructor makes the variable mutable in the loop)
    for k in range(skin_joint.shape[1]):
        j = int(skin_joint[v, k])
        dp = pos[w, j] - prev_pos[w, j]
        dq = rot[w, j] - prev_rot[w, j]
        if skin_weight[v, k] != 0.0 and (wp.dot(dp, dp) > 0.0 or wp.dot(dq, dq) > 0.0):  # exactly 0: not moved
            moved = True
    if not moved:  # the held pose: every step of the hold ends here, before any transform
        return
    x = q[i]
    out = wp.vec3(0.0)
    for k in range(skin_joint.shape[1]):
        a = skin_weight[v, k]
        if a == 0.0:
            continue
        j = int(skin_joint[v, k])
        local = wp.quat_rotate_inv(prev_rot[w, j], x - prev_pos[w, j])
        out += a * (wp.quat_rotate(rot[w, j], local) + pos[w, j])
    q[i] = out


@wp.kernel
def advance_time(world_time: wp.array[float], stage_end: wp.array[float], dt: float):
    """A world's clock stops at the end of its current stage until the host lets it go on."""
    w = wp.tid()
    world_time[w] = wp.min(world_time[w] + dt, stage_end[w])


@wp.kernel
def damp_velocity(qd: wp.array[wp.vec3], factor: float):
    i = wp.tid()
    qd[i] = qd[i] * factor


@wp.kernel
def damp_velocity_held(qd: wp.array[wp.vec3], particle_world: wp.array[wp.int32], world_time: wp.array[float],
                       stage_end: wp.array[float], moving: float, held: float, held_from_start: int):
    """The velocity damping of settle.hold_damping_rate: a world whose body is at its stage's pose (its clock
    stopped at the stage's end, or a start already on the pose) damps by `held`, one whose body moves by `moving`."""
    i = wp.tid()
    w = particle_world[i]
    factor = moving
    if held_from_start != 0 or world_time[w] >= stage_end[w]:
        factor = held
    qd[i] = qd[i] * factor


@wp.kernel
def frame_residual(
    q: wp.array[wp.vec3],
    q_ref: wp.array[wp.vec3],
    particle_world: wp.array[wp.int32],
    world_active: wp.array[wp.int32],
    tol: float,
    strict_tol: float,
    disp: wp.array[float],
    above_tol: wp.array[int],
    above_strict: wp.array[int],
    max_disp: wp.array[float],
    non_finite: wp.array[int],
):
    """Per active world: how many particles moved more than tol since the last frame (and more than strict_tol,
    counted only where it is the smaller), the largest move, NaN/inf.

    Frozen worlds are skipped, so `disp` keeps each world's last active frame.
    """
    i = wp.tid()
    w = particle_world[i]
    if world_active[w] == 0:
        return
    x = q[i]
    if not (wp.isfinite(x[0]) and wp.isfinite(x[1]) and wp.isfinite(x[2])):
        wp.atomic_add(non_finite, w, 1)
        disp[i] = 1.0e30
        return
    d = wp.length(x - q_ref[i])
    disp[i] = d
    if d > tol:
        wp.atomic_add(above_tol, w, 1)
    if strict_tol < tol and d > strict_tol:
        wp.atomic_add(above_strict, w, 1)
    wp.atomic_max(max_disp, w, d)
    q_ref[i] = x


@wp.kernel
def set_particle_flags(
    particle_world: wp.array[wp.int32],
    world_active: wp.array[wp.int32],
    active_flag: int,
    flags: wp.array[wp.int32],
):
    i = wp.tid()
    if world_active[particle_world[i]] != 0:
        flags[i] = active_flag
    else:
        flags[i] = 0


@wp.kernel
def reset_worlds(
    reset: wp.array[wp.int32],  # (W,) 1: this world starts a new pose
    start: wp.array[wp.vec3],  # (S * V,) start positions; S = 1 (shared) or W (per world)
    per_world_start: int,
    particles_per_world: int,
    q: wp.array[wp.vec3],
    qd: wp.array[wp.vec3],
    q_ref: wp.array[wp.vec3],
    disp: wp.array[float],
):
    """Put the garment of every world flagged in `reset` back at its start shape, at rest."""
    i = wp.tid()
    w = i // particles_per_world
    if reset[w] == 0:
        return
    k = i - w * particles_per_world
    if per_world_start != 0:
        k = i
    q[i] = start[k]
    qd[i] = wp.vec3(0.0, 0.0, 0.0)
    q_ref[i] = start[k]
    disp[i] = 0.0


@wp.kernel
def reset_world_time(reset: wp.array[wp.int32], world_time: wp.array[float]):
    w = wp.tid()
    if reset[w] != 0:
        world_time[w] = 0.0


@wp.kernel
def gather_worlds_vec3(src: wp.array[wp.vec3], worlds: wp.array[wp.int32], particles_per_world: int,
                       out: wp.array[wp.vec3]):
    """out[j * V + k] = src[worlds[j] * V + k]: read back only the worlds that finished."""
    i = wp.tid()
    j = i // particles_per_world
    k = i - j * particles_per_world
    out[i] = src[worlds[j] * particles_per_world + k]


@wp.kernel
def gather_worlds_float(src: wp.array[float], worlds: wp.array[wp.int32], particles_per_world: int,
                        out: wp.array[float]):
    i = wp.tid()
    j = i // particles_per_world
    k = i - j * particles_per_world
    out[i] = src[worlds[j] * particles_per_world + k]


@wp.kernel
def world_kinetic_energy(
    qd: wp.array[wp.vec3],
    mass: wp.array[float],
    particle_world: wp.array[wp.int32],
    world_active: wp.array[wp.int32],
    energy: wp.array[float],
):
    """Per world: kinetic energy of the cloth (g cm^2 / s^2); growing energy on a held pose means an explosion."""
    i = wp.tid()
    w = particle_world[i]
    if world_active[w] == 0:
        return
    v = qd[i]
    wp.atomic_add(energy, w, 0.5 * mass[i] * wp.dot(v, v))


@wp.kernel
def world_max_strain(
    q: wp.array[wp.vec3],
    edges: wp.array2d[int],
    rest_length: wp.array[float],
    particle_world: wp.array[wp.int32],
    world_active: wp.array[wp.int32],
    max_strain: wp.array[float],
):
    """Per world: the largest edge stretch l / l0 - 1 (NaN-safe: a non-finite length counts as huge)."""
    e = wp.tid()
    a = edges[e, 2]
    b = edges[e, 3]
    w = particle_world[a]
    if world_active[w] == 0:
        return
    l0 = rest_length[e]
    if l0 <= 0.0:
        return
    s = wp.length(q[b] - q[a]) / l0 - 1.0
    if not wp.isfinite(s):
        s = 1.0e30
    wp.atomic_max(max_strain, w, s)


@wp.kernel
def closest_distance(mesh: wp.uint64, points: wp.array[wp.vec3], max_dist: float, out: wp.array[float]):
    """Distance from each point to the nearest point of a mesh (unsigned; max_dist when none is that close)."""
    i = wp.tid()
    q = wp.mesh_query_point_no_sign(mesh, points[i], max_dist)
    if q.result:
        out[i] = wp.length(points[i] - wp.mesh_eval_position(mesh, q.face, q.u, q.v))
    else:
        out[i] = max_dist


@wp.kernel
def closest_face_uv(mesh: wp.uint64, points: wp.array[wp.vec3], max_dist: float, face: wp.array[wp.int32],
                    uv: wp.array[wp.vec2]):
    """The nearest triangle of a mesh to each point and the barycentric (u, v) of the nearest point on it
    (position = u p0 + v p1 + (1 - u - v) p2); face -1 when none is within max_dist."""
    i = wp.tid()
    q = wp.mesh_query_point_no_sign(mesh, points[i], max_dist)
    if q.result:
        face[i] = q.face
        uv[i] = wp.vec2(q.u, q.v)
    else:
        face[i] = -1


@wp.kernel
def track_peak_count(count: wp.array[wp.int32], peak: wp.array[wp.int32]):
    """Keep the largest contact count seen (Newton counts every contact found, also those past the capacity)."""
    wp.atomic_max(peak, 0, count[0])
