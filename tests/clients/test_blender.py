"""Blender opens the USD geometry cache as the HDF5 holds it (issue 16): run by `make test-clients` in its own
virtual environment (.venv-clients: Blender's `bpy` module, which pins its own Python and numpy), on a cache the
main environment made (CLOTHGEN_CLIENT_CACHE, a dataset.h5 with dataset.usdc beside it)."""

import os

import h5py
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

CACHE = os.environ.get("CLOTHGEN_CLIENT_CACHE", "")
pytestmark = pytest.mark.skipif(not os.path.isfile(CACHE), reason="CLOTHGEN_CLIENT_CACHE names no cache")


def _world_vertices(obj) -> np.ndarray:
    deps = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(deps)
    mesh = ev.to_mesh()
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    ev.to_mesh_clear()
    m = np.array(obj.matrix_world)
    co = co.reshape(-1, 3)
    return co @ m[:3, :3].T + m[:3, 3]


def test_blender_plays_the_garment_cache_as_the_hdf5_holds_it():
    usd = CACHE[:-3] + ".usdc"
    with h5py.File(CACHE) as f:
        verts = f["sets/random/vertices"][...]  # (N, V, 3) cm, Y-up
        n_caps = int(f["proxies/used"][...].sum()) if "proxies/used" in f else None
    bpy.ops.wm.read_factory_settings(use_empty=True)
    # Blender 4.3 does not read metersPerUnit: Scale 0.01 takes the cache's centimetres to metres (README)
    assert bpy.ops.wm.usd_import(filepath=usd, scale=0.01) == {"FINISHED"}
    garment = next(o for o in bpy.data.objects if o.type == "MESH" and o.name.lower().startswith("garment"))
    scene = bpy.context.scene
    n = len(verts)
    assert scene.frame_end - scene.frame_start + 1 == n  # one frame per pose
    # Blender is Z-up in metres: USD (x, y, z) cm, Y-up -> (x, -z, y) / 100
    to_blender = lambda v: np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1) / 100.0
    for frame in sorted({0, n // 2, n - 1}):
        scene.frame_set(scene.frame_start + frame)
        got = _world_vertices(garment)
        assert got.shape == verts[frame].shape  # vertex count and order: vertex i is vertex i
        assert np.abs(got - to_blender(verts[frame])).max() < 1e-5, frame
    if n_caps is not None:
        body = [o for o in bpy.data.objects if o.type == "MESH" and o is not garment]
        assert len(body) == n_caps  # the simulated capsules, in place
