"""The simulation mesh and the delivered mesh (garment.sim_edge_cm, issue 39): the embedding that carries the authored
garment on its remesh, the projection out of the body, and a run that simulates one mesh and delivers the other."""

import numpy as np
import pytest

from sim.character import Character
from sim.embedding import SurfaceEmbedding, face_normals
from sim.sim_mesh import PROJECTION_CLEARANCE_CM, project_out_of_capsules

# two triangles sharing the edge (0, 0, 0)-(0, 1, 0): a unit square in the z = 0 plane, x from -1 to 1
SQUARE = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
SQUARE_FACES = np.array([[0, 2, 1], [0, 1, 3]])


def _rotation(axis, angle):
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def test_the_rest_shape_comes_back_exactly_even_past_the_coarse_border():
    """Offsets in the triangle's frame reproduce every fine vertex on the undeformed coarse mesh, also those beyond
    its border (a remesh's border runs inside the authored one's). An offset along the normal only (the form the
    coarse-to-fine start once used) loses the in-plane part: 0.3 cm here."""
    rng = np.random.default_rng(0)
    fine = np.concatenate([rng.uniform([-0.9, 0.05, -0.2], [0.9, 0.5, 0.2], (40, 3)),
                           [[0.2, -0.3, 0.1], [1.3, 0.1, 0.0]]])  # two beyond the border
    emb = SurfaceEmbedding.fit(fine, SQUARE, SQUARE_FACES)
    assert emb.offsets.shape == (len(fine), 3)
    assert np.abs(emb.apply(SQUARE) - fine).max() < 1e-9


def test_a_rigid_motion_of_the_coarse_mesh_moves_the_fine_mesh_with_it():
    """A wrong-handed or transposed frame would mirror or shear the offsets."""
    rng = np.random.default_rng(1)
    fine = rng.uniform([-0.9, 0.05, -0.3], [0.9, 0.6, 0.3], (30, 3))
    emb = SurfaceEmbedding.fit(fine, SQUARE, SQUARE_FACES)
    r, t = _rotation([1.0, 2.0, -0.5], 1.1), np.array([3.0, -1.0, 2.0])
    assert np.abs(emb.apply(SQUARE @ r.T + t) - (fine @ r.T + t)).max() < 1e-9
    batched = emb.apply(np.stack([SQUARE, SQUARE @ r.T + t]))  # (2, Vc, 3) in one call
    assert np.abs(batched[1] - (fine @ r.T + t)).max() < 1e-9


def test_normal_offsets_stay_continuous_across_a_crease():
    """Two fine vertices 0.02 cm apart on either side of the shared edge, 0.5 cm above the surface: folding the
    coarse pair by 90 degrees must not tear them apart. Along each face's own normal they would end 0.7 cm apart
    (the seam an authored mesh shows along every crease of its simulation mesh)."""
    fine = np.array([[0.01, 0.5, 0.5], [-0.01, 0.5, 0.5]])
    emb = SurfaceEmbedding.fit(fine, SQUARE, SQUARE_FACES)
    folded = SQUARE.copy()
    folded[3] = [0.0, 0.0, 1.0]  # the x < 0 triangle turned up by 90 degrees about the shared edge
    moved = emb.apply(folded)
    assert np.linalg.norm(moved[0] - moved[1]) < 0.1, moved
    seam = np.linalg.norm((fine[0] - fine[1]) + 0.5 * (face_normals(folded, SQUARE_FACES)[0]
                                                       - face_normals(folded, SQUARE_FACES)[1]))
    assert seam > 0.5  # the face-normal form this replaces


def test_vertices_inside_a_capsule_are_projected_onto_its_surface_and_counted():
    """A vertex 0.3 cm inside the torso ends on the surface (just outside), one outside stays where it is; the
    count and the depth before are what the cache records. A projection the wrong way or not at all fails."""
    ch = Character()
    pa, pb, r = ch.posed_proxies(ch.bind_rotations[None])
    k = int(np.argmax(r))  # the widest capsule
    mid = 0.5 * (pa[0, k] + pb[0, k])
    axis = pb[0, k] - pa[0, k]
    out_dir = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 * np.linalg.norm(axis) else [0.0, 1.0, 0.0])
    out_dir /= np.linalg.norm(out_dir)
    inside = mid + out_dir * (r[k] - 0.3)
    outside = mid + out_dir * (r[k] + 5.0)
    pos = np.stack([inside, outside])[None]
    moved_pos, moved, depth = project_out_of_capsules(pos, ch.bind_rotations[None], ch)
    assert moved.tolist() == [1]
    assert depth[0] >= 0.3 - 1e-6  # as deep in this capsule at least (another may hold it deeper)
    assert np.array_equal(moved_pos[0, 1], outside)
    sdf = ch.proxy_sdf(moved_pos[0])
    assert sdf[0] >= 0.0 and sdf[0] <= PROJECTION_CLEARANCE_CM + 1e-6, sdf
    nan = np.full((1, 2, 3), np.nan)
    _, moved, depth = project_out_of_capsules(nan, ch.bind_rotations[None], ch)
    assert moved.tolist() == [0] and depth.tolist() == [0.0]


@pytest.mark.integration
def test_a_run_on_its_own_simulation_mesh_delivers_the_authored_mesh(tmp_path):
    """garment.sim_edge_cm: the test shirt (366 vertices) simulated on its 4 cm remesh (finer: a coarser one of this
    coarse shirt goes through the body between its particles); the cache's garment, every
    pose's vertices and deltas are the authored mesh's (its vertex count, order and triangles), the simulated
    mesh and the embedding are recorded beside it, and the delivered shapes are not torn by the embedding (edge
    strain of the delivered mesh) nor left inside the body. A run that wrote the simulated mesh, or carried it
    with a broken embedding, fails here."""
    import h5py

    from conftest import TEST_GARMENT, fast_dataset_config
    from pipeline.dataset.run import run_dataset
    from sim.garment import load_garment

    authored = load_garment(TEST_GARMENT)
    cfg = fast_dataset_config(tmp_path, extra=["run.mode='production'", "garment.sim_edge_cm=4.0", "poses.count=2",
                                               "poses.repeat_count=0", "output.usd=false"])
    summary = run_dataset(cfg, None, show_progress=False)
    with h5py.File(tmp_path / "dataset.h5") as f:
        g = f["garment"]
        assert np.array_equal(g["faces"][...], authored.faces)
        assert np.abs(g["authored_vertices"][...] - authored.vertices).max() < 1e-4
        sim = g["simulation"]
        n_sim = len(sim["authored_vertices"])
        assert n_sim > len(authored.vertices) and float(sim.attrs["edge_cm"]) == 4.0
        assert sim["embedding_offsets"].shape == (len(authored.vertices), 3)
        st = f["sets/random/status"]
        assert f["sets/random/vertices"].shape == (2, len(authored.vertices), 3)
        assert f["sets/random/deltas"].shape == (2, len(authored.vertices), 3)
        assert st["converged"][...].all(), summary
        # the delivered mesh's own checks: torn along the simulated creases it would stretch by tens of percent
        assert (st["mean_strain"][...] < 0.05).all() and (st["max_penetration_cm"][...] < 1.0).all(), summary
        assert (st["projected_vertices"][...] >= 0).all() and "projected_depth_cm" in st
        # the rest drape every delta refers to is the authored mesh's, near where it was authored
        shift = np.linalg.norm(g["rest_vertices"][...] - authored.vertices, axis=1)
        assert np.median(shift) < 3.0
    # clothgen validate checks the embedding too: one that points past the simulated triangles is named
    from pipeline.caches.validate import validate_cache

    path = str(tmp_path / "dataset.h5")
    assert validate_cache(path, usd=False) == []
    with h5py.File(path, "r+") as f:
        faces = f["garment/simulation/embedding_faces"]
        faces[0] = len(f["garment/simulation/faces"]) + 5
    assert any("embedding_faces index out of range" in p for p in validate_cache(path, usd=False))


def test_a_skinned_start_is_pushed_out_of_the_body(character):
    """settle.start = "skinned" (the warm start without a transition): LBS folds the rest drape into the body at
    the armpits and elbows; the start handed to the settle lies outside every simulated capsule. Without the
    projection the skinned drape of these poses starts centimetres inside (what made 22 of 32 benchmark poses fail
    on a GPU)."""
    import dataclasses

    from conftest import TEST_GARMENT
    from poses.sampler import sample_poses
    from sim.garment import load_garment
    from sim.pose_settler import PoseSettler
    from sim.skinning import SkinWeights, lbs
    from test_stability import FAST, _job

    g = load_garment(TEST_GARMENT)
    job = _job(character, g, dataclasses.replace(FAST, start="skinned"), worlds=1)
    ps, _ = sample_poses(6, 3, ["spine1", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow"],
                         character.bind_rotations)
    raw = lbs(job.drape, SkinWeights(job.skin_indices, job.skin_weights), character.skinning_matrices(ps.rotations))
    depth_raw = [-character.proxy_sdf(x, q).min() for x, q in zip(raw, ps.rotations)]
    assert max(depth_raw) > 0.5, depth_raw  # the poses do fold it into the body
    starts, start_rot = PoseSettler(job)._direct_starts(ps.rotations, "skinned")
    assert start_rot is ps.rotations
    for x, q in zip(starts, ps.rotations):  # outside by the cloth's contact thickness: no contact fires it out
        sdf = character.proxy_sdf(x.astype(np.float64), q)
        assert sdf.min() > 0.0  # inside none (a vertex pinched between arm and chest may find no room for more)
        assert np.mean(sdf > job.material.particle_radius - 1e-3) > 0.99
