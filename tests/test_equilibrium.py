"""The equilibrium residual (sim.equilibrium) and the unbiased polish (sim.quasistatic): a draped square on the
mannequin's head, small enough for the CPU."""

import dataclasses

import numpy as np
import pytest

from meshes import grid_mesh

pytestmark = pytest.mark.integration


def _square_over_head(n: int = 9, size: float = 24.0):
    """A horizontal square centred 1 cm above the top of the head capsule."""
    from sim.character import Character

    ch = Character()
    head = next(c for c in ch.proxies if c.name == "head")
    top = max(head.a[1], head.b[1]) + head.radius + 1.0
    cx, cz = head.a[0], head.a[2]
    v, f = grid_mesh(n, (cx - size / 2, cx + size / 2), (cz - size / 2, cz + size / 2))
    v = np.stack([v[:, 0], np.full(len(v), top), v[:, 1]], 1)
    return ch, v, f


def _settle(ch, v, f, start=None, watch=None, **settings):
    """Settle the square on the bind pose; `start` (V, 3): settle again from there, the body already in place;
    `watch(settler, frame)` is called after every frame."""
    from sim.scene import ClothMaterial, ContactSettings
    from sim.settle import BatchSettler, SettleSettings

    over = {"transition_s": 0.0, "max_frames": 400, **settings, **({"start": "skinned"} if start is not None else {})}
    s = dataclasses.replace(SettleSettings(), **over)
    head = [i for i, c in enumerate(ch.proxies) if c.name in ("head", "neck")]
    settler = BatchSettler(v, f, ch, 1, ClothMaterial(), ContactSettings(), s, "cpu", np.array(head))
    bind = ch.bind_rotations[None]
    on_frame = (lambda frame, _done: watch(settler, frame)) if watch else None
    if start is None:
        return settler.run(v, bind, on_frame=on_frame), settler
    return settler.run(np.asarray(start, np.float32), bind, start_rotations=bind, on_frame=on_frame), settler


def test_residual_of_a_cloth_at_rest_shape_in_the_air_is_its_weight():
    """Unstretched, unbent and touching nothing, each vertex feels only gravity: residual 1 everywhere."""
    from sim.character import Character
    from sim.scene import ClothMaterial, ContactSettings
    from sim.settle import BatchSettler, SettleSettings

    ch = Character()
    v, f = grid_mesh(6, (-10.0, 10.0), (250.0, 270.0))  # far above the head: no contact
    settler = BatchSettler(v, f, ch, 1, ClothMaterial(), ContactSettings(), SettleSettings(), "cpu")
    import warp as wp

    settler.world_active.assign(np.ones(1, dtype=np.int32))
    settler.collider.collide(settler.state_in, settler.contacts)  # the settle's own contact generation
    settler.meter.evaluate(settler.state_in.particle_q, settler.state_in.body_q, settler.world_active, 0.5)
    wp.synchronize()
    r = settler.meter.residual.numpy()
    np.testing.assert_allclose(r, 1.0, rtol=1e-3)  # float32 round-off of the elastic forces at the rest shape
    assert settler.meter.above_tol.numpy()[0] == len(v)


def test_residual_sees_stretch():
    """Stretching the square by 10 % puts elastic forces on its border far above its weight."""
    from sim.character import Character
    from sim.scene import ClothMaterial, ContactSettings
    from sim.settle import BatchSettler, SettleSettings
    import warp as wp

    ch = Character()
    v, f = grid_mesh(6, (-10.0, 10.0), (250.0, 270.0))
    settler = BatchSettler(v, f, ch, 1, ClothMaterial(), ContactSettings(), SettleSettings(), "cpu")
    centre = v.mean(0)
    settler.state_in.particle_q.assign((centre + 1.1 * (v - centre) - settler.origin).astype(np.float32))  # sim frame
    settler.world_active.assign(np.ones(1, dtype=np.int32))
    settler.collider.collide(settler.state_in, settler.contacts)  # the settle's own contact generation
    settler.meter.evaluate(settler.state_in.particle_q, settler.state_in.body_q, settler.world_active, 0.5)
    wp.synchronize()
    r = settler.meter.residual.numpy()
    border = (np.abs(v[:, 0]) > 9.9) | (np.abs(v[:, 1] - 260.0) > 9.9)
    assert r[border].min() > 100.0  # 10 % of 1e5 dyn/cm on 4 cm edges against a 0.2 g vertex's weight


def test_polish_removes_the_time_step_sag_bias():
    """Draped on the head, the plain time stepping settles in a state out of balance by a good part of the weight;
    the polished settle ends in equilibrium (residual under the tolerance) at 5 and at 20 substeps."""
    ch, v, f = _square_over_head()
    out = {}
    for polish in (False, True):
        for substeps in (5, 20):
            r, _ = _settle(ch, v, f, substeps=substeps, polish=polish, unbiased_from="still")
            assert not r.non_finite[0]
            out[polish, substeps] = r
    for substeps in (5, 20):
        biased, polished = out[False, substeps], out[True, substeps]
        assert polished.converged[0], f"polished settle at {substeps} substeps did not converge"
        assert polished.force_residual[0] <= 0.1
        # the bias is measurable: the unpolished state is out of balance by a good part of the weight
        assert biased.force_residual[0] > 2.0 * polished.force_residual[0]
    # (the two polished drapes need not agree: the square folds over the head differently on different paths, see
    # docs/benchmarks/equilibrium.md; the next test checks the fixed point itself)


def test_polished_equilibrium_stays_put_at_another_time_step():
    """The fixed point no longer depends on dt: a polished 5-substep result settled again at 20 substeps barely
    moves, while the plain 5-substep result moves by its sag bias (the bias differs between the two steps)."""
    ch, v, f = _square_over_head()
    moved = {}
    for polish in (True, False):
        first, _ = _settle(ch, v, f, substeps=5, polish=polish, unbiased_from="still")
        again, _ = _settle(ch, v, f, start=first.positions[0], substeps=20, polish=polish, unbiased_from="still")
        moved[polish] = 10.0 * np.linalg.norm(again.positions[0] - first.positions[0], axis=1).mean()
    # measured: 2.2 mm against 11.3 mm; what is left is the slack of equilibrium_tol (0.1 x weight at p90)
    assert moved[True] < 3.0, moved
    assert moved[False] > 3.0 * moved[True], moved


def test_staged_transition_reaches_each_stage_at_rest():
    """The staged blend passes k/S at every stage boundary, never goes back, and starts and ends each stage at rest
    (zero slope): the body holds at each intermediate pose while the garment comes to equilibrium."""
    import warp as wp

    from sim.kernels import staged_alpha

    @wp.kernel
    def blend(xs: wp.array[float], stages: int, out: wp.array[float]):
        i = wp.tid()
        out[i] = staged_alpha(xs[i], stages)

    x = np.linspace(0.0, 1.0, 601)
    out = wp.zeros(len(x), dtype=float, device="cpu")
    for stages in (1, 3):
        wp.launch(blend, dim=len(x), inputs=[wp.array(x, dtype=float, device="cpu"), stages, out], device="cpu")
        a = out.numpy()
        assert a[0] == 0.0 and a[-1] == pytest.approx(1.0)
        assert (np.diff(a) >= -1e-7).all()
        for k in range(1, stages):
            j = int(round(k / stages * 600))
            assert a[j] == pytest.approx(k / stages, abs=1e-5)
            assert a[j + 1] - a[j] < 0.2 / 600  # flat at the boundary (mean slope 1/600): the body rests
    assert out.numpy()[300] == pytest.approx(0.5)  # three stages: the middle of the second is half way


def test_two_stage_settle_holds_between_stages():
    """With two stages the world is brought to equilibrium at the half-way pose before the clock goes on, so it
    takes at least the balance frames longer than one stage (here the pose is the bind pose itself: the square lies
    on the head) and still ends converged and in equilibrium."""
    ch, v, f = _square_over_head()
    frames = {}
    for stages in (1, 2):
        r, settler = _settle(ch, v, f, transition_s=0.1, stages=stages)
        assert r.converged[0] and r.force_residual[0] <= settler.settings.equilibrium_tol
        frames[stages] = int(r.frames[0])
    assert frames[2] >= frames[1] + settler.settings.consecutive_frames, frames


def test_unbiased_guess_from_the_start_settles_in_balance():
    """`unbiased_from = "start"` flags every world from its first step (the path has no g dt² sag either); the
    square still falls onto the head and ends balanced at 5 and at 20 substeps. With "still" only a still world
    is flagged, so its first frames run on Newton's own guess."""
    ch, v, f = _square_over_head()
    for unbiased_from, substeps, first_flag in (("start", 5, 1), ("start", 20, 1), ("still", 20, 0)):
        seen = []

        def first_frame_flag(settler, frame):
            if frame == 1:
                seen.append(int(settler.solver.polish.numpy()[0]))

        r, _ = _settle(ch, v, f, substeps=substeps, unbiased_from=unbiased_from, watch=first_frame_flag)
        assert seen == [first_flag], (unbiased_from, seen)
        assert r.converged[0] and not r.non_finite[0]
        assert r.force_residual[0] <= 0.1, (unbiased_from, substeps, r.force_residual)
        if unbiased_from == "start":  # it fell onto the head rather than hanging in the air where it started
            assert r.positions[0][:, 1].min() < v[:, 1].min() - 3.0


def _frames_to_converge(log_res_of_frame, **settings) -> list[int]:
    """Drive the settle's state machine (sim.settle._WorldSlots) for two worlds that are still from the first frame
    and never under equilibrium_tol; `log_res_of_frame(frame)` gives their mean log residual. Returns the frame
    each world converged on."""
    from sim.settle import SettleSettings, _WorldSlots

    s = dataclasses.replace(SettleSettings(), start="skinned", consecutive_frames=2, polish_max_frames=50,
                            **settings)
    slots = _WorldSlots(2, 100, s)
    slots.start_stage(np.arange(2), 1)
    slots.pose[:] = [0, 1]
    done = [0, 0]
    for frame in range(1, 80):
        busy = slots.pose >= 0
        _, _, converged = slots.step(busy, np.zeros(2, dtype=np.int32), np.full(2, 50, dtype=np.int32),
                                     log_res_of_frame(frame))
        for w in np.flatnonzero(converged):
            done[w] = frame
            slots.pose[w] = -1
    return done


def test_polish_ends_when_the_residual_stalls():
    """A still world whose residual has stopped falling (the full shirt's float32 floor) ends its polish after
    polish_stall_frames; one whose residual keeps falling polishes on to polish_max_frames; with the stall test
    off both run to the cap. Fails if the stall test is not wired in, stops an improving world, or counts frames
    before the polish."""
    falling = lambda f: np.array([0.0, -0.05 * f])  # noqa: E731  world 0 flat, world 1 falling 5 % a frame
    stall_at, falls_at = _frames_to_converge(falling, polish_stall_frames=4)
    assert stall_at == 2 + 1 + 4, stall_at  # still at frame 2, polishing from 3: best there, 4 frames without
    assert falls_at >= 50, falls_at
    assert _frames_to_converge(falling, polish_stall_frames=0) == [52, 52]


def test_a_real_settle_stops_polishing_once_its_residual_stalls():
    """End to end (the meter's per-world log sum on the device, read each frame): with a tolerance no state can
    meet, the polish stops about polish_stall_frames after it starts, where without the stall test it runs to its
    cap, and the extra frames barely move the cloth. Fails if the log sum is not reset each frame or not read."""
    ch, v, f = _square_over_head()
    over = dict(equilibrium_tol=1e-5, polish_max_frames=120)
    stalled, _ = _settle(ch, v, f, polish_stall_frames=10, **over)
    capped, _ = _settle(ch, v, f, polish_stall_frames=0, **over)
    assert stalled.converged[0] and capped.converged[0]
    assert capped.frames[0] - stalled.frames[0] > 80, (stalled.frames, capped.frames)
    moved_mm = 10.0 * np.linalg.norm(capped.positions[0] - stalled.positions[0], axis=1).mean()
    assert moved_mm < 1.0, moved_mm


def test_chebyshev_acceleration_keeps_the_equilibrium_and_extrapolates_only_from_the_second_iteration():
    """settle.chebyshev_rho (sim.quasistatic): one iteration a step is never extrapolated (omega_1 = 1: bit-identical
    to the plain settle); three are (the hook runs: the shape differs). The accelerated settle ends balanced, and
    a balanced plain result settled on with the acceleration stays where it is (the same fixed points; from the air
    the two paths drape the square differently, 4.6 cm apart, both balanced). Fails when the hook stops running
    inside Newton's step, when the first iteration is extrapolated, or when the blend moves the fixed points."""
    from sim.quasistatic import chebyshev_omegas

    assert chebyshev_omegas(0.9, 3)[0] == 1.0 and chebyshev_omegas(0.9, 3)[1] > 1.0
    ch, v, f = _square_over_head()
    one = dict(iterations=1, max_frames=3)
    plain1, _ = _settle(ch, v, f, chebyshev_rho=0.0, **one)
    cheb1, _ = _settle(ch, v, f, chebyshev_rho=0.9, **one)
    assert np.array_equal(plain1.positions, cheb1.positions)
    plain3, _ = _settle(ch, v, f, max_frames=3, chebyshev_rho=0.0)
    cheb3, _ = _settle(ch, v, f, max_frames=3, chebyshev_rho=0.9)
    assert np.abs(plain3.positions - cheb3.positions).max() > 1e-4
    plain, _ = _settle(ch, v, f, chebyshev_rho=0.0)
    cheb, _ = _settle(ch, v, f, chebyshev_rho=0.9)
    assert plain.converged and cheb.converged, (plain.failure, cheb.failure)
    assert cheb.force_residual[0] < 0.1, cheb.force_residual
    again, _ = _settle(ch, v, f, start=plain.positions[0], chebyshev_rho=0.9, max_frames=60)
    assert again.converged, again.failure
    assert np.linalg.norm(again.positions[0] - plain.positions[0], axis=1).mean() < 0.05  # cm


def test_a_balanced_world_ends_as_soon_as_it_is_still_under_the_unbiased_guess_from_the_start():
    """Balanced from frame 3, quiet from frame 6 (consecutive_frames 5): under the unbiased guess from the start the
    polish changes nothing in the solver, so the world ends on frame 10, its fifth frame both quiet and balanced
    (also its first frame still); with the guess only once still it first polishes, and ends 5 frames later.
    Fails if the balanced frames are counted only after the still test again, or before the world is quiet."""
    from sim.settle import SettleSettings, _WorldSlots

    def frames(unbiased_from):
        s = dataclasses.replace(SettleSettings(), start="skinned", unbiased_from=unbiased_from, balanced_frames=5)
        slots = _WorldSlots(1, 100, s)
        slots.start_stage(np.arange(1), 1)
        slots.pose[:] = 0
        for frame in range(1, 60):
            above = np.array([0 if frame >= 6 else 50], dtype=np.int32)  # vertices moving over the tolerance
            above_res = np.array([0 if frame >= 3 else 50], dtype=np.int32)  # vertices over equilibrium_tol
            _, _, converged = slots.step(np.ones(1, bool), above, above_res, np.zeros(1))
            if converged[0]:
                return frame
        return None

    assert frames("start") == 10
    assert frames("still") == 15


def _end_frames(strict_from: int | None = None, **settings) -> list:
    """Drive the state machine (sim.settle._WorldSlots) for two worlds quiet at tolerance_cm from frame 6 (at the
    stall exits' stricter stillness from `strict_from`; None: no strict count), world 0 balanced from frame 3,
    world 1 never, its residual flat (it stalls). Returns the frame each world ended on."""
    from sim.settle import SettleSettings, _WorldSlots

    s = dataclasses.replace(SettleSettings(), start="skinned", polish_stall_frames=4, **settings)
    slots = _WorldSlots(2, 100, s)
    slots.start_stage(np.arange(2), 1)
    slots.pose[:] = [0, 1]
    done = [None, None]
    for frame in range(1, 60):
        busy = slots.pose >= 0
        above = np.full(2, 0 if frame >= 6 else 50, dtype=np.int32)
        strict = None if strict_from is None else np.full(2, 0 if frame >= strict_from else 50, dtype=np.int32)
        above_res = np.array([0 if frame >= 3 else 50, 50], dtype=np.int32)
        _, _, converged = slots.step(busy, above, above_res, np.zeros(2), strict)
        for w in np.flatnonzero(converged):
            done[w] = frame
            slots.pose[w] = -1
    return done


def test_a_looser_stillness_ends_balanced_worlds_sooner_and_stalled_ones_only_once_strictly_still():
    """settle.stall_tolerance_cm: two worlds quiet at tolerance_cm from frame 6 and at the stricter stillness only
    from frame 20; world 0 balanced from frame 3, world 1 never, its residual flat (stalled). World 0 ends on frame
    10 either way (its fifth frame quiet and balanced); world 1's stall exit waits for the strict stillness: it
    ends 5 frames after frame 20 instead of as soon as its stall test fires. Fails if the stall exit reads the
    loose count, or if the balanced exit waits for the strict one."""
    balanced, stalled = _end_frames(strict_from=20, balanced_frames=5)
    assert balanced == 10 and stalled == 24  # strictly quiet from 20: its fifth such frame
    loose_balanced, loose_stalled = _end_frames(balanced_frames=5)
    assert loose_balanced == 10 and loose_stalled < 20, loose_stalled


def test_a_balanced_world_ends_after_balanced_frames_and_one_that_gives_up_waits_consecutive_frames():
    """settle.balanced_frames (3) confirms a balance, settle.consecutive_frames (5) sets the stillness that starts
    the polish and that its stall exit waits for. Two worlds quiet from frame 6; world 0 balanced from frame 3
    ends on frame 8 (its third frame quiet and balanced: 10 with balanced_frames 5), world 1 never balanced,
    its residual flat, ends on its stall exit at the same frame either way. Fails if the balanced exit counts
    consecutive_frames, or if the stall exit or the polish start reads balanced_frames (the H200 production run
    with both at 3 balanced 22 fewer poses: docs/benchmarks/levers_2026-12-24.md)."""
    quick, slow = (_end_frames(balanced_frames=b, consecutive_frames=5) for b in (3, 5))
    assert quick[0] == 8 and slow[0] == 10
    assert quick[1] == slow[1] and quick[1] > 10, (quick, slow)  # polish from frame 10, stalled 4 frames later


def test_the_frame_counts_the_vertices_over_both_stillness_tolerances():
    """The device's per-frame counts that the state machine reads: over tolerance_cm and over the stall exits'
    stricter stall_tolerance_cm, each the number of vertices whose last-frame move exceeds it (the square falling
    onto the head, every frame). Fails if the strict count is not made, or made against the loose tolerance."""
    ch, v, f = _square_over_head()
    seen = []

    def watch(settler, frame):
        d = settler.disp.numpy()
        seen.append((int(settler.above_tol.numpy()[0]), int(settler.above_strict.numpy()[0]),
                     int((d > 0.05).sum()), int((d > 0.002).sum())))

    _settle(ch, v, f, watch=watch, max_frames=12, tolerance_cm=0.05, stall_tolerance_cm=0.002)
    assert all(a == loose and b == strict for a, b, loose, strict in seen), seen
    assert any(strict > loose for _a, _b, loose, strict in seen)  # the two tolerances count differently


def test_the_garment_origin_lowers_the_float32_floor_and_delivers_in_the_world_frame():
    """The square on the head (1 cm above it, at 170 cm) settled as far as float32 lets it (an unreachable
    tolerance): in the garment's own frame its coordinates are near 0, where float32 is 10x finer than at 170 cm, so
    its residual ends several times lower, and the meter's floor estimate follows it. The shape comes back in the
    character's frame either way. Fails if the origin is not applied to the body or the cloth (the square falls
    through the head or lands elsewhere), is not taken back out of the results, or if the floor estimate is off."""
    ch, v, f = _square_over_head()
    out = {}
    for origin in ("world", "garment"):
        # plain iterations: with Chebyshev the two paths may fold the square differently (6 mm apart, measured)
        r, settler = _settle(ch, v, f, origin=origin, equilibrium_tol=1e-4, polish_max_frames=80, chebyshev_rho=0.0)
        assert not r.non_finite[0]
        floor = np.percentile(settler.meter.floor.numpy(), 90)
        out[origin] = (r.positions[0], r.force_residual[0], floor)
    (world, r_world, floor_world), (garment, r_garment, floor_garment) = out["world"], out["garment"]
    assert r_garment < 0.4 * r_world, (r_world, r_garment)
    for r, floor in ((r_world, floor_world), (r_garment, floor_garment)):
        assert 0.3 * r < floor < 3.0 * r, (r, floor)  # at the floor, the estimate is of the residual's size
    assert 10.0 * np.linalg.norm(world - garment, axis=1).mean() < 5.0  # mm: the same drape, in the same frame
    assert garment[:, 1].max() == pytest.approx(v[0, 1], abs=1.0)  # it rests on the head where it was put
