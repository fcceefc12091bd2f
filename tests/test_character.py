import numpy as np

from poses import rotations as rot
from poses.skeleton import JOINT_INDEX, JOINT_NAMES, PARENTS
from sim.skinning import compute_skin_weights, inverse_lbs, lbs


def test_smpl_hierarchy():
    assert len(JOINT_NAMES) == 24 and JOINT_NAMES[0] == "pelvis" and JOINT_NAMES[23] == "right_hand"
    assert all(p < j for j, p in enumerate(PARENTS) if p >= 0)


def test_fk_identity_is_tpose(character):
    pose = character.fk(rot.identity((24,)))
    assert np.allclose(pose.position, character.tpose_joints)
    assert np.allclose(pose.matrix[..., :3], np.eye(3))
    assert np.allclose(pose.matrix[..., 3], 0.0)


def test_fk_elbow_moves_only_the_forearm_chain(character):
    q = rot.identity((24,))
    q[JOINT_INDEX["left_elbow"]] = rot.from_rotvec([0.0, -np.pi / 2, 0.0])  # flex 90 degrees
    pose = character.fk(q)
    e, w = JOINT_INDEX["left_elbow"], JOINT_INDEX["left_wrist"]
    forearm = character.tpose_joints[w] - character.tpose_joints[e]
    assert np.allclose(pose.position[w] - pose.position[e], [0.0, 0.0, np.linalg.norm(forearm)], atol=1e-9)
    assert np.allclose(pose.position[:e], character.tpose_joints[:e])
    # the affine map carries T-pose points of the bone to posed points
    p = character.tpose_joints[w]
    assert np.allclose(pose.matrix[e, :, :3] @ p + pose.matrix[e, :, 3], pose.position[w])


def test_bind_pose_is_an_a_pose(character):
    pose = character.fk(character.bind_rotations)
    s, e = JOINT_INDEX["left_shoulder"], JOINT_INDEX["left_elbow"]
    d = pose.position[e] - pose.position[s]
    angle = np.degrees(np.arctan2(-d[1], d[0]))
    assert 40.0 <= angle <= 55.0
    rs, re = JOINT_INDEX["right_shoulder"], JOINT_INDEX["right_elbow"]
    dr = pose.position[re] - pose.position[rs]
    assert np.allclose(dr, d * np.array([-1.0, 1.0, 1.0]))
    height = character.body_mesh()[0][:, 1].max()
    assert 165.0 < height < 185.0  # adult proportions


def test_default_shirt_fits_the_body(character, shirt):
    """At rest the shirt lies outside every proxy, and close to the body."""
    gap = character.proxy_sdf(shirt.vertices)
    assert gap.min() > 0.0, f"shirt vertex {gap.argmin()} is {-gap.min():.2f} cm inside a proxy"
    assert 0.5 < np.median(gap) < 3.0
    assert gap.max() < 8.0


def test_skin_weights_are_normalised_and_local(character, shirt):
    sw = compute_skin_weights(shirt.vertices, shirt.faces, character)
    assert sw.indices.shape == (len(shirt.vertices), 4)
    assert np.allclose(sw.weights.sum(axis=1), 1.0)
    assert np.all(sw.weights >= 0)
    sleeve = shirt.vertices[:, 0] > 24.0
    main = sw.indices[np.arange(len(sw.indices)), sw.weights.argmax(axis=1)]
    assert np.mean(main[sleeve] == JOINT_INDEX["left_shoulder"]) > 0.9


def test_lbs_inverse_round_trip(character, shirt, rng):
    sw = compute_skin_weights(shirt.vertices, shirt.faces, character)
    q = np.tile(character.bind_rotations, (4, 1, 1))
    for i in range(1, 4):
        for j in ("spine2", "left_shoulder", "right_elbow", "neck"):
            q[i, JOINT_INDEX[j]] = rot.multiply(q[i, JOINT_INDEX[j]], rot.from_rotvec(rng.normal(0, 0.5, 3)))
    m = character.skinning_matrices(q)
    assert np.allclose(lbs(shirt.vertices, sw, m)[0], shirt.vertices, atol=1e-9)
    rest = shirt.vertices + rng.normal(0, 0.5, shirt.vertices.shape)
    posed = lbs(rest, sw, m)
    back, cond = inverse_lbs(posed, sw, m)
    assert np.abs(back - rest).max() < 1e-5
    assert cond.shape == (4,) and np.all(cond < 1e3)


def test_the_worst_condition_number_is_the_one_of_every_matrix():
    """inverse_lbs keeps only the worst vertex's condition number per pose, in closed form (an SVD only where it
    is large): it must equal the largest of all of them, where one matrix is nearly singular, one exactly
    singular, many close to the worst, the worst not the one of the largest Frobenius norm, and all orthogonal."""
    from sim.skinning import worst_condition

    rng = np.random.default_rng(5)
    m = np.eye(3) + 0.4 * rng.normal(size=(6, 500, 3, 3))
    m[1, 7] = [[1, 0, 0], [0, 1, 0], [0, 0, 1e-6]]  # nearly singular
    m[2, 3] = [[1, 2, 3], [2, 4, 6], [0, 0, 1]]  # singular: cond inf (or ~1e16)
    u, _, vt = np.linalg.svd(rng.normal(size=(500, 3, 3)))
    sv = np.stack([np.full(500, 4.0), np.full(500, 2.0), 1.0 + rng.uniform(0, 0.2, 500)], -1)
    m[3] = np.einsum("nij,nj,njk->nik", u, sv, vt)  # 500 matrices of similar condition (3.3-4)
    # singular values (4, 4, 1): k_2 = 4, k_F = 6.09; one of (4.8, 2.19, 1): k_2 = 4.8 but k_F = 6.01, so the
    # worst matrix is not the one of the largest k_F
    m[4] = np.einsum("nij,nj,njk->nik", u, np.tile([4.0, 4.0, 1.0], (500, 1)), vt)
    m[4, 250] = u[250] @ np.diag([4.8, np.sqrt(4.8), 1.0]) @ vt[250]
    m[5] = np.einsum("nij,nj,njk->nik", u, np.tile([2.0, 2.0, 2.0], (500, 1)), vt)  # 2 x a rotation: cond 1
    want = np.linalg.cond(m).max(axis=1)
    got = worst_condition(m)
    fin = np.isfinite(want)
    assert np.allclose(got[fin], want[fin], rtol=1e-9, atol=0) and got[2] >= 1e15 and want[5] < 1 + 1e-9
    # and without the SVD fallback, the closed form alone on the moderate rows (cond < 100)
    moderate = np.flatnonzero(want < 100)
    assert np.allclose(worst_condition(m[moderate], exact_above=np.inf), want[moderate], rtol=1e-9, atol=0)


def test_capsule_frame_puts_the_axis_ends_on_the_segment():
    from sim.proxies import capsule_frame

    rng = np.random.default_rng(3)
    for _ in range(5):
        a, b = rng.normal(size=3) * 20, rng.normal(size=3) * 20
        m = capsule_frame(a, b)
        half = np.linalg.norm(b - a) / 2
        ends = np.array([[0, 0, -half, 1.0], [0, 0, half, 1.0]]) @ m  # row vectors, as USD
        assert np.allclose(ends[0, :3], a) and np.allclose(ends[1, :3], b)
        assert np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3))  # a rotation


def test_penetration_sees_the_body_mesh_pieces_posed_with_their_bone():
    """A cloth vertex behind a body-mesh piece (imported characters: character.body_mesh) counts as penetration,
    wherever the piece's bone has moved it; one in front of it, or far from it, does not."""
    import dataclasses

    import pytest
    import trimesh

    from sim.character import Character
    from sim.proxies import MeshCollider
    from sim.quality import penetration

    ball = trimesh.creation.icosphere(subdivisions=3, radius=5.0)
    centre = np.array([80.0, 95.0, 40.0])  # beside the hips, clear of every capsule
    piece = MeshCollider("ball_mesh", JOINT_INDEX["pelvis"], (ball.vertices + centre).astype(np.float32),
                         ball.faces.astype(np.int32))
    ch = dataclasses.replace(Character(), mesh_colliders=(piece,))
    q = np.stack([ch.bind_rotations, ch.bind_rotations])
    q[1, JOINT_INDEX["pelvis"]] = rot.from_rotvec([0.0, np.pi / 2, 0.0])
    m = ch.fk(q).matrix[:, JOINT_INDEX["pelvis"]]
    posed = lambda i, p: p @ m[i, :, :3].T + m[i, :, 3]
    for i in range(2):
        inside = posed(i, centre + np.array([[4.0, 0.0, 0.0], [0.0, 3.0, 0.0]]))  # 1 and 2 cm deep
        outside = posed(i, centre + np.array([[6.0, 0.0, 0.0], [0.0, 0.0, -7.0]]))
        depth = penetration(np.stack([inside, outside]), q[[i, i]], ch)
        assert depth[0] == pytest.approx(2.0, abs=0.1) and depth[1] == 0.0, (i, depth)
    # the unposed spot of the ball is empty once the pelvis has turned it away
    assert penetration(centre[None, None] + np.array([[[4.0, 0.0, 0.0]]]), q[1:], ch)[0] == 0.0


def test_closest_point_on_triangles_matches_a_dense_sample():
    """The vectorised point-triangle closest point (face, edge and vertex regions) against the best of a dense
    barycentric sample of each triangle."""
    from sim.quality import closest_point_on_triangles

    rng = np.random.default_rng(3)
    tri = rng.normal(size=(6, 3, 3))
    pts = 2.0 * rng.normal(size=(40, 3))
    got = np.linalg.norm(pts[:, None] - closest_point_on_triangles(pts, tri), axis=2)
    u, v = np.meshgrid(np.linspace(0, 1, 201), np.linspace(0, 1, 201))
    keep = u + v <= 1.0
    bary = np.stack([1 - u[keep] - v[keep], u[keep], v[keep]], axis=1)  # (S, 3)
    samples = np.einsum("sk,fkd->fsd", bary, tri)  # (F, S, 3)
    want = np.linalg.norm(pts[:, None, None] - samples[None], axis=3).min(axis=2)
    assert (got <= want + 1e-9).all()  # never farther than a sampled point
    assert np.abs(got - want).max() < 0.02  # and as close as the sample resolves


def test_capsule_sdf_is_the_distance_to_the_segment_less_the_radius():
    """capsule_sdf works in dot products (fast) and must agree with the plain closest-point distance
    (point_segment_distance) everywhere: on the axis, past either end, far out, and for a capsule of zero length.
    A sign slip in the expanded square or a clip on the wrong side fails it by centimetres."""
    from sim.proxies import capsule_sdf, point_segment_distance

    rng = np.random.default_rng(2)
    a = rng.normal(size=(7, 3)) * 30 + [0, 120, 0]
    b = a + rng.normal(size=(7, 3)) * 15
    b[3] = a[3]  # a sphere
    r = rng.uniform(2, 12, 7)
    pts = np.concatenate([rng.normal(size=(400, 3)) * 40 + [0, 120, 0],
                          a + 0.3 * (b - a), a - 2.0 * (b - a), b + 0.5 * (b - a)])  # on the axes, past the ends
    want = point_segment_distance(pts[:, None], a[None], b[None]) - r
    got = capsule_sdf(pts, a, b, r)
    assert got.shape == (len(pts), 7) and np.abs(got - want).max() < 1e-5  # 1e-6 cm on an axis: the square root
