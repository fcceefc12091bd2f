"""`clothgen validate CACHE`: is a cache what training and the viewers expect? Every chunk read back (checksummed
since schema 5: a damaged byte is named by its dataset), schema, shapes, counts, finite data, status consistency (an
ok pose converged, a failed one says why and holds no training deltas) and the USD caches beside it: there if the
run wrote them, readable, holding the same poses. A list of problems; empty means valid."""

from __future__ import annotations

import os

import h5py
import numpy as np

from pipeline.caches.hdf5 import (CacheError, CacheReader, file_order, recorded_config, status_fields,
                                  verify_complete)


def validate_cache(path: str, usd: bool = True, chunk: int = 64) -> list[str]:
    try:
        reader = CacheReader(path)
    except CacheError as exc:
        return [str(exc)]
    problems = [f"{path}: {p}" for p in verify_complete(path, chunk)]
    if problems and problems[-1].startswith(f"{path}: unreadable"):
        reader.file.close()
        return problems
    with reader as c:
        st = c.static()
        v, j = len(st.rest_vertices), len(st.joint_names)
        def need(ok: bool, text: str) -> None:
            if not ok:
                problems.append(f"{path}: {text}")

        need(st.faces.min() >= 0 and st.faces.max() < v, f"faces index {v} vertices out of range")
        need(st.skin_indices.shape == (v, 4) and st.skin_weights.shape == (v, 4), "skin arrays are not (V, 4)")
        need(np.allclose(st.skin_weights.sum(axis=1), 1.0, atol=1e-3), "skin weights do not sum to 1")
        need(st.skin_indices.min() >= 0 and st.skin_indices.max() < j, "skin joint index out of range")
        need(np.isfinite(st.rest_vertices).all() and np.isfinite(st.authored_vertices).all(),
             "rest drape or authored vertices not finite")
        sim = st.simulation
        if sim is not None:  # the mesh simulated and the embedding that carried every pose onto the garment
            vs, fs = len(sim.authored_vertices), len(sim.faces)
            need(sim.faces.min() >= 0 and sim.faces.max() < vs, "/garment/simulation/faces index out of range")
            need(sim.embedding_faces.shape == (v,) and sim.embedding_weights.shape == (v, 3)
                 and sim.embedding_offsets.shape in ((v,), (v, 3)),
                 f"/garment/simulation: the embedding does not cover the garment's {v} vertices")
            need(sim.embedding_faces.min() >= 0 and sim.embedding_faces.max() < fs,
                 "/garment/simulation/embedding_faces index out of range")
            need(np.allclose(sim.embedding_weights.sum(axis=1), 1.0, atol=1e-3),
                 "/garment/simulation/embedding_weights do not sum to 1")
            need(sim.rest_vertices.shape == (vs, 3) and np.isfinite(sim.rest_vertices).all(),
                 "/garment/simulation/rest_vertices not (Vs, 3) finite")
        need(len(c.set_names) > 0, "no pose sets")
        for name in c.set_names:
            problems += [f"{path}: set {name!r}: {p}" for p in _check_set(c, name, v, j, chunk)]
    if usd:
        problems += _check_usd(path)
    return problems


def _check_set(c: CacheReader, name: str, v: int, j: int, chunk: int) -> list[str]:
    out: list[str] = []
    g = c.file[f"sets/{name}"]
    n = g["rotations"].shape[0]
    if g["rotations"].shape != (n, j, 4):
        out.append(f"rotations shape {g['rotations'].shape}, expected ({n}, {j}, 4)")
    for key in ("vertices", "deltas"):
        if g[key].shape != (n, v, 3):
            out.append(f"{key} shape {g[key].shape}, expected ({n}, {v}, 3)")
    missing = [k for k in (*status_fields(c.version), "reason", "ladder") if k not in g["status"]]
    if missing:
        return out + [f"status lacks {', '.join(missing)}"]
    st = c.status(name)
    for k, col in st.items():
        if len(col) != n:
            out.append(f"status {k} has {len(col)} entries for {n} poses")
    if out:
        return out
    done, ok = st["done"].astype(bool), st["ok"].astype(bool)
    q = c.rotations(name)
    if not np.isfinite(q).all() or not np.allclose(np.linalg.norm(q, axis=2), 1.0, atol=1e-4):
        out.append("rotations are not unit quaternions")
    for i in np.flatnonzero(ok & ~done):
        out.append(f"pose {i}: ok but not simulated")
    for i in np.flatnonzero(ok & ~st["converged"].astype(bool)):
        out.append(f"pose {i}: ok but not converged")
    for i in np.flatnonzero(ok & (st["reason"] != "")):
        out.append(f"pose {i}: ok with a failure reason ({st['reason'][i]})")
    for i in np.flatnonzero(done & ~ok & (st["reason"] == "")):
        out.append(f"pose {i}: failed without a reason")
    for i in np.flatnonzero(ok & st["non_finite"].astype(bool)):
        out.append(f"pose {i}: ok but non-finite")
    for i0 in range(0, n, chunk):
        d = c.deltas(name, slice(i0, min(n, i0 + chunk))).reshape(-1, 3 * v)
        if not np.isfinite(d).all():
            out.append(f"poses {i0}-{i0 + len(d) - 1}: deltas not finite")
        held = np.flatnonzero(~ok[i0:i0 + len(d)] & np.any(d != 0, axis=1))
        out += [f"pose {i0 + k}: failed ({st['reason'][i0 + k] or 'not simulated'}) but holds training deltas"
                for k in held]
    return out


def usd_paths(h5_path: str, set_names: list[str]) -> dict[str, str]:
    """The USD cache of each set beside an HDF5 cache (the naming of `clothgen dataset`)."""
    base = os.path.splitext(h5_path)[0]
    return {s: base + (".usdc" if s == "random" else f"_{s}.usdc") for s in set_names}


def _usd_written(f: h5py.File) -> bool:
    """Whether the run that made this cache wrote USD caches beside it: its recorded config says output.usd and it
    was not a shard (shards write none; `merge` writes them for the joined cache, which records a shard's config)."""
    cfg = recorded_config(f)
    return bool(cfg.get("output", {}).get("usd", False)) and not cfg.get("run", {}).get("shard", "")


def _check_usd(path: str) -> list[str]:
    """Each USD cache beside the HDF5 has one time sample per pose, the same vertex count, and the same positions
    at a few poses (first, middle, last); one the run wrote and that is gone, or that USD cannot open, is named."""
    with h5py.File(path, "r") as f:
        names = list(f["sets"].keys())
        written = _usd_written(f)
    out: list[str] = []
    paths = usd_paths(path, names)
    present = {s: p for s, p in paths.items() if os.path.isfile(p)}
    if written:
        out += [f"{p}: missing (the run that made {os.path.basename(path)} wrote it: output.usd = true)"
                for s, p in paths.items() if s not in present]
    if not present:
        return out
    from pxr import Tf, Usd, UsdGeom

    with CacheReader(path) as c:
        order = file_order(c.static())  # the USD numbers the garment as its file does, where the cache knows it
        for name, usd in present.items():
            try:
                stage = Usd.Stage.Open(usd)
            except Tf.ErrorException as exc:  # a truncated or damaged file
                out.append(f"{usd}: not a readable USD file ({str(exc).strip().splitlines()[-1].strip()})")
                continue
            prim = stage.GetPrimAtPath("/Root/Garment") if stage else None
            if not prim or not prim.IsValid():
                out.append(f"{usd}: no /Root/Garment mesh")
                continue
            points = UsdGeom.Mesh(prim).GetPointsAttr()
            times = points.GetTimeSamples()
            n = c.num_poses(name)
            if len(times) != n:
                out.append(f"{usd}: {len(times)} time samples for {n} poses in {os.path.basename(path)}")
                continue
            for i in sorted({0, n // 2, n - 1}):
                usd_v = np.asarray(points.Get(float(i)), dtype=np.float64)
                h5_v = order.vertices(c.vertices(name, i).astype(np.float64))
                if usd_v.shape != h5_v.shape:
                    out.append(f"{usd}: pose {i} has {len(usd_v)} vertices, the HDF5 {len(h5_v)}")
                elif np.abs(usd_v - h5_v).max() > 1e-4:
                    out.append(f"{usd}: pose {i} differs from the HDF5 by {np.abs(usd_v - h5_v).max():.3g} cm")
    return out
