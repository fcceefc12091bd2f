import numpy as np
import pytest
import trimesh

from sim.garment import GarmentError, load_garment, mesh_quality, remesh_isotropic, validate_and_repair

from meshes import grid_mesh


def _write_obj(path, v, f):
    trimesh.Trimesh(v, f, process=False).export(str(path))


def test_default_shirt_loads_in_cm_y_up(shirt):
    assert shirt.vertices.shape == (6436, 3) and shirt.faces.shape == (12736, 3)
    lo, hi = shirt.vertices.min(0), shirt.vertices.max(0)
    assert 85 < lo[1] < 90 and 150 < hi[1] < 155  # cm, Y-up
    assert shirt.notes == []


def test_obj_in_metres(tmp_path):
    v, f = grid_mesh()
    _write_obj(tmp_path / "m.obj", v / 100.0, f)
    g = load_garment(str(tmp_path / "m.obj"), units="m")
    assert np.allclose(g.vertices.max(0)[:2], [40.0, 140.0])
    with pytest.raises(GarmentError, match="m.obj: .*looks like it is in metres"):
        load_garment(str(tmp_path / "m.obj"), units="cm")


def test_z_up_conversion(tmp_path):
    v, f = grid_mesh()
    vz = np.stack([v[:, 0], -v[:, 2], v[:, 1]], 1)  # the same mesh authored Z-up
    _write_obj(tmp_path / "z.obj", vz, f)
    g = load_garment(str(tmp_path / "z.obj"), up_axis="Z")
    assert np.allclose(np.sort(g.vertices[:, 1]), np.sort(v[:, 1]))


def test_nan_mesh_is_rejected(tmp_path):
    v, f = grid_mesh()
    v[3, 1] = np.nan
    with pytest.raises(GarmentError, match="bad.obj: 1 vertices have NaN"):
        validate_and_repair(v, f, str(tmp_path / "bad.obj"))


def test_degenerate_input_is_repaired_with_notes():
    v, f = grid_mesh(8)
    v = np.vstack([v, v[:1], [[500.0, 500.0, 500.0]]])  # a duplicate and an unreferenced vertex
    f = np.vstack([f, [[0, 0, 1]], [[1, 2, 3]], f[:1, ::-1]])  # zero-area, collinear-ish, duplicate (flipped)
    f = np.vstack([f, [[len(v) - 2, 1, 8]]])  # uses the duplicate of vertex 0
    v2, f2, notes = validate_and_repair(v, f, "x.obj")
    text = " ".join(notes)
    assert "duplicate vertices" in text and "zero-area" in text and "unreferenced" in text
    q = mesh_quality(v2, f2)
    assert q["area_min"] > 1e-6


def test_non_manifold_is_rejected():
    v, f = grid_mesh(4)
    extra = np.array([[0.0, 100.0, 10.0]])
    v = np.vstack([v, extra])
    f = np.vstack([f, [[f[0, 0], f[0, 2], len(v) - 1]]])  # a third triangle on the interior diagonal
    with pytest.raises(GarmentError, match="non-manifold"):
        validate_and_repair(v, f, "nm.obj")


def test_flipped_triangles_are_reoriented():
    v, f = grid_mesh(6)
    f = f.copy()
    f[::3] = f[::3, ::-1]
    _, f2, notes = validate_and_repair(v, f, "flip.obj")
    m = trimesh.Trimesh(v, f2, process=False)
    assert m.is_winding_consistent
    assert any("re-oriented" in n for n in notes)


def test_missing_and_unsupported_files(tmp_path):
    with pytest.raises(GarmentError, match="nope.obj: garment file not found"):
        load_garment(str(tmp_path / "nope.obj"))
    (tmp_path / "a.txt").write_text("hello")
    with pytest.raises(GarmentError, match="unsupported garment format"):
        load_garment(str(tmp_path / "a.txt"))
    (tmp_path / "broken.obj").write_text("v 1 2\nf 1 2 9\n")
    with pytest.raises(GarmentError, match="broken.obj"):
        load_garment(str(tmp_path / "broken.obj"))


def test_preview_remesh_is_isotropic(shirt):
    p = remesh_isotropic(shirt, 2.6)
    q = mesh_quality(p.vertices, p.faces)
    assert 800 < q["vertices"] < 2000
    assert q["angle_min"] > 15.0  # no slivers
    assert q["edge_max"] < 2.5 * 2.6 and q["edge_min"] > 0.25 * 2.6
    # same topology: four borders (neck, hem, two cuffs), one piece
    m = trimesh.Trimesh(p.vertices, p.faces, process=False)
    assert m.euler_number == -2 and len(m.split(only_watertight=False)) == 1


def test_usd_garment_units_and_up_axis_from_the_stage(tmp_path):
    from pxr import Usd, UsdGeom

    v, f = grid_mesh()
    path = str(tmp_path / "g.usda")
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    mesh = UsdGeom.Mesh.Define(stage, "/g")
    vz = np.stack([v[:, 0], -v[:, 2], v[:, 1]], 1) / 100.0  # metres, Z-up
    mesh.CreatePointsAttr(vz.tolist())
    mesh.CreateFaceVertexCountsAttr([3] * len(f))
    mesh.CreateFaceVertexIndicesAttr(f.ravel().tolist())
    stage.Save()
    g = load_garment(path)
    assert np.allclose(np.sort(g.vertices[:, 1]), np.sort(v[:, 1]), atol=1e-4)
    with pytest.raises(GarmentError, match="no mesh prim at /nope"):
        load_garment(path, prim="/nope")


def test_placement_errors_name_the_body_parts_and_the_fix(character, shirt, tmp_path):
    """A misplaced garment: the error says what it cuts and which offset (or scale) would place it."""
    import re

    from pipeline.config import load_config
    from pipeline.dataset.run import plan_run
    from pipeline.errors import UserError

    base = ["run.device='cpu'", "run.mode='production'", "poses.count=2"]
    with pytest.raises(UserError, match=r"does not sit on the character.*garment.offset = \[") as far:
        plan_run(load_config(None, ["garment.offset=[1000.0, 0.0, 0.0]", *base]))
    x, y, z = map(float, re.search(r"garment.offset = \[([-\d.]+), ([-\d.]+), ([-\d.]+)\]", str(far.value)).groups())
    assert abs(x) < 3.0 and abs(y) < 3.0 and abs(z) < 3.0  # back where the shirt was authored
    sunk = load_config(None, ["garment.offset=[0.0, -6.0, 0.0]", *base])
    with pytest.raises(UserError, match=r"starts inside the body .* it cuts collar_[lr] \(\d+ vertices, up to "
                                        r"[\d.]+ cm deep\).*garment.offset = \[-?0.\d, -0.\d, -?0.\d\]"):
        plan_run(sunk)
    c = shirt.vertices.mean(axis=0)
    small = tmp_path / "small.obj"
    _write_obj(small, (shirt.vertices - c) * 0.85 + c, shirt.faces)
    with pytest.raises(UserError, match=r"no translation clears it.*garment.scale = 1\.\d+"):
        plan_run(load_config(None, [f"garment.path='{small}'", "garment.units='cm'", *base]))


def test_a_tube_top_too_tight_for_its_height_gets_a_placement_that_is_accepted(tmp_path):
    """A tube top authored at chest height, tighter than the chest: no small move clears it, a larger one down to
    the waist almost does (a local search stalled near no move, and the hint said nothing clears it while a move
    and a scale that the check accepts existed). The hint's numbers, applied, must pass the placement check; the
    check's limits are settings (garment.max_inside_fraction / _depth_cm). Fails when the hint proposes a
    placement the check refuses, or when the limits are not read."""
    import re

    from pipeline.config import load_config
    from pipeline.dataset.run import plan_run
    from pipeline.errors import UserError

    ang = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    ring = np.stack([13.6 * np.cos(ang), np.zeros_like(ang), -5 + 11.6 * np.sin(ang)], axis=1)
    v = np.concatenate([ring + [0.0, y, 0.0] for y in np.linspace(122.0, 134.0, 7)])
    n = len(ang)
    f = [[r * n + a, r * n + (a + 1) % n, (r + 1) * n + a] for r in range(6) for a in range(n)]
    f += [[r * n + (a + 1) % n, (r + 1) * n + (a + 1) % n, (r + 1) * n + a] for r in range(6) for a in range(n)]
    path = tmp_path / "tube_top.obj"
    _write_obj(path, v, np.array(f))
    base = [f"garment.path='{path}'", "garment.units='cm'", "run.device='cpu'", "run.mode='production'",
            "poses.count=2"]
    with pytest.raises(UserError, match=r"tube_top.obj: the garment starts inside the body \(\d+ % of its vertices, "
                                        r"deepest [\d.]+ cm; garment.max_inside_fraction = 0.1") as err:
        plan_run(load_config(None, base))
    found = re.search(r"garment.scale = ([\d.]+) with garment.offset = \[([-\d.]+), ([-\d.]+), ([-\d.]+)\]",
                      str(err.value))
    assert found, str(err.value)
    scale, *offset = map(float, found.groups())
    assert 1.0 < scale <= 1.3 and offset[1] < -3.0  # bigger, and down towards the narrower waist
    plan_run(load_config(None, base + [f"garment.scale={scale}", f"garment.offset={offset}"]))  # accepted
    plan_run(load_config(None, base + ["garment.max_inside_fraction=0.8", "garment.max_inside_depth_cm=4.0"]))


def test_a_hint_under_auto_offset_names_the_offset_from_the_file(shirt, tmp_path):
    """garment.offset = auto on a shirt too small for the body: the search moves it and cannot clear it, and the
    hint proposes a scale and an offset. Applied as they are (offset no longer auto), they must place it: the
    offset counts from where the file put the garment (it once counted from where the search had left it)."""
    import re

    from pipeline.config import load_config
    from pipeline.dataset.run import plan_run
    from pipeline.errors import UserError

    c = shirt.vertices.mean(axis=0)
    small = tmp_path / "small.obj"
    _write_obj(small, (shirt.vertices - c) * 0.85 + c + np.array([0.0, -8.0, 0.0]), shirt.faces)  # sunk 8 cm
    base = [f"garment.path='{small}'", "garment.units='cm'", "run.device='cpu'", "run.mode='production'",
            "poses.count=2"]
    with pytest.raises(UserError, match=r"garment.scale = ([\d.]+) with garment.offset = \[") as err:
        plan_run(load_config(None, base + ["garment.offset='auto'"]))
    found = re.search(r"garment.scale = ([\d.]+) with garment.offset = \[([-\d.]+), ([-\d.]+), ([-\d.]+)\]",
                      str(err.value))
    scale, *offset = map(float, found.groups())
    assert offset[1] > 6.0, str(err.value)  # back up, about where it was authored (from the search's place: -2.6)
    plan_run(load_config(None, base + [f"garment.scale={scale}", f"garment.offset={offset}"]))  # accepted


def test_auto_offset_places_a_shifted_garment(character, shirt, tmp_path):
    from pipeline.config import load_config
    from pipeline.dataset.inputs import load_authored_garment
    from sim.placement import garment_fit

    shifted = tmp_path / "shifted.obj"
    _write_obj(shifted, shirt.vertices + np.array([0.0, -5.0, 2.0]), shirt.faces)
    g = load_authored_garment(load_config(None, [f"garment.path='{shifted}'", "garment.units='cm'",
                                                 "garment.offset='auto'"]))
    fit = garment_fit(character, g.vertices)
    assert fit.max_depth_cm == 0.0 and fit.median_gap_cm < 3.0
    assert any(n.startswith("garment.offset = auto: moved by") and "translations within" in n for n in g.notes)
    # the move is small: about the shift, not a jump to somewhere else that also clears
    assert np.linalg.norm(g.vertices.mean(axis=0) - shirt.vertices.mean(axis=0)) < 3.0


def test_a_garment_beside_the_body_is_not_on_it(character):
    """A patch a few cm in front of the chest is near the body (median gap under 15 cm) but not around it: placed
    there, the rest drape dropped the shirt off a small figure (CesiumMan, 26 cm in front) after the check had
    accepted it. Fails when being near is taken for being on the body."""
    from sim.placement import garment_fit, on_body

    pa, pb, r = character.posed_proxies(character.bind_rotations)
    front = float(np.max(np.concatenate([pa[0][:, 2] + r, pb[0][:, 2] + r])))  # the body's frontmost cm
    chest = character.fk(character.bind_rotations).position.reshape(-1, len(character.joint_names), 3)[0][9]
    patch, _ = grid_mesh(8, (chest[0] - 5.0, chest[0] + 5.0), (chest[1] - 5.0, chest[1] + 5.0), front + 6.0)
    fit = garment_fit(character, patch)
    assert fit.median_gap_cm < 15.0 and not fit.centred and not on_body(fit)
    shirt_like = patch.copy()
    shirt_like[:, 2] = chest[2]  # the same patch through the chest: around the body
    assert garment_fit(character, shirt_like).centred


def test_scale_is_about_the_bounding_box_centre(tmp_path):
    v, f = grid_mesh(5)
    _write_obj(tmp_path / "g.obj", v, f)
    a = load_garment(str(tmp_path / "g.obj"), units="cm")
    b = load_garment(str(tmp_path / "g.obj"), units="cm", scale=2.0)
    ca, cb = (a.vertices.min(0) + a.vertices.max(0)) / 2, (b.vertices.min(0) + b.vertices.max(0)) / 2
    assert np.allclose(ca, cb) and np.allclose(np.ptp(b.vertices, axis=0), 2 * np.ptp(a.vertices, axis=0))
    with pytest.raises(GarmentError, match="garment.scale must be positive"):
        load_garment(str(tmp_path / "g.obj"), units="cm", scale=0.0)


def _tube(n_around: int, radius: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    """Three quarters of a tube (an open sleeve) of n_around + 1 x n_up vertices, cm."""
    from meshes import grid_mesh

    v, f = grid_mesh(n_around + 1, x=(0.0, 1.0), y=(0.0, 20.0))
    a = v[:, 0] * 1.5 * np.pi
    return np.stack([radius * np.cos(a), v[:, 1], radius * np.sin(a)], 1), f


def test_fine_mesh_embedded_in_a_coarse_one_follows_its_motion():
    """Coarse-to-fine start shapes (sim.embedding): a fine tube tied to a coarse one comes back where it was on the
    rest shape (the offsets carry the chord sag, millimetres here) and follows a rigid motion of the coarse tube.
    Fails if the barycentric corners are mismatched, the normal offset has the wrong sign, or the deformed
    triangles' normals are not the ones used."""
    from sim.embedding import SurfaceEmbedding

    fine_v, _ = _tube(24)
    coarse_v, coarse_f = _tube(6)
    emb = SurfaceEmbedding.fit(fine_v, coarse_v, coarse_f)
    assert np.abs(emb.offsets).max() > 0.2  # the chord sag of 6 facets over 270 degrees, r = 8 cm: 0.6 cm: it matters
    err = np.linalg.norm(emb.apply(coarse_v) - fine_v, axis=1)
    assert np.median(err) < 1e-3 and err.max() < 0.05
    c, s = np.cos(0.7), np.sin(0.7)
    r = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]) @ np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])
    t = np.array([3.0, -40.0, 12.0])
    moved = emb.apply(np.stack([coarse_v @ r.T + t, coarse_v]))  # a batch: the first moved, the second not
    assert np.median(np.linalg.norm(moved[0] - (fine_v @ r.T + t), axis=1)) < 1e-3
    assert np.linalg.norm(moved[0] - (fine_v @ r.T + t), axis=1).max() < 0.05
    assert np.allclose(moved[1], emb.apply(coarse_v))
