"""`clothgen merge`: join the caches of `clothgen dataset --shard i/N` runs into one cache, equal to what a single
run writes (on CPU bit for bit: a shard settles whole batches, exactly as the single run does). Shards of
different configs, poses or versions, a missing shard, or one counted twice are refused; the merged file is
written through the same resumable writer and verified before it gets its name."""

from __future__ import annotations

import json
import os

import h5py
import numpy as np

from pipeline.caches.hdf5 import (STATUS_FIELDS, CacheError, CacheWriter, cache_shard, read_static,
                                  shard_mask)
from pipeline.errors import UserError
from sim.stream_stats import StreamStats

# attributes of a shard that differ from shard to shard (the rest must agree)
PER_SHARD_ATTRS = ("fingerprint", "shard", "created", "startup_s", "wall_s", "device")


def merge_shards(paths: list[str], out_path: str) -> str:
    """Merge shard caches (all N of them, any order) into `out_path` (.h5)."""
    if not paths:
        raise UserError("merge: give the shard caches")
    shards = [_open(p) for p in paths]
    try:
        first_path, first = paths[0], shards[0]
        (_, n_shards), batch = cache_shard(first)
        key = first.attrs.get("merge_key")
        seen: dict[int, str] = {}
        for p, f in zip(paths, shards):
            (i, n), b = cache_shard(f)
            if f.attrs.get("merge_key") != key or (n, b) != (n_shards, batch):
                raise UserError(f"{p}: not a shard of the same run as {first_path} (another config, pose set, "
                                f"version or shard count)")
            if i in seen:
                raise UserError(f"{p}: shard {i}/{n} given twice (also {seen[i]})")
            seen[i] = p
        missing = sorted(set(range(n_shards)) - set(seen))
        if missing:
            raise UserError(f"merge: shard(s) {', '.join(f'{i}/{n_shards}' for i in missing)} missing")
        attrs = {k: _attr(v) for k, v in first.attrs.items()
                 if k not in PER_SHARD_ATTRS + ("schema", "schema_version") and not k.startswith("stream_")}
        attrs.update(shard=[0, 1], merged_from=[os.path.basename(p) for p in paths],
                     wall_s=float(sum(float(f.attrs.get("wall_s", 0.0)) for f in shards)))
        stream = [StreamStats.from_attrs(dict(f.attrs)) for f in shards]
        if all(s is not None for s in stream):  # the shards' frames add up, as their wall times do
            attrs.update(sum(stream, StreamStats()).as_attrs())
        writer = CacheWriter(out_path, str(key), attrs, read_static(first), restart=True)  # cheap to redo
        try:
            writer.file["garment"].attrs["scene_plan"] = first["garment"].attrs["scene_plan"]
            for name in first["sets"]:
                _merge_set(writer, name, shards, paths, batch)
            return writer.finish()
        finally:
            writer.close()
    except CacheError as exc:
        raise UserError(str(exc)) from exc
    finally:
        for f in shards:
            f.close()


def _open(path: str) -> h5py.File:
    if not os.path.isfile(path):
        raise UserError(f"{path}: shard cache not found")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise UserError(f"{path}: not a readable HDF5 file ({exc})") from exc
    if "merge_key" not in f.attrs or "shard" not in f.attrs:
        f.close()
        raise UserError(f"{path}: not a shard cache of `clothgen dataset --shard i/N`")
    return f


def _attr(v):
    return v.decode() if isinstance(v, bytes) else (v.item() if isinstance(v, np.generic) else v)


def _merge_set(writer: CacheWriter, name: str, shards: list[h5py.File], paths: list[str], batch: int) -> None:
    g0 = shards[0][f"sets/{name}"]
    rotations = g0["rotations"][...]
    attrs = {k: json.loads(v) if isinstance(v, str) and v[:1] in "[{" else _attr(v) for k, v in g0.attrs.items()
             if k not in ("settle_wall_s", "retry_wall_s")}
    per_pose = {k: g0[k][...] for k in g0 if k not in ("rotations", "vertices", "deltas", "status")}
    writer.create_set(name, rotations, attrs, per_pose)
    n = len(rotations)
    covered = np.zeros(n, dtype=bool)
    for p, f in zip(paths, shards):
        g = f[f"sets/{name}"]
        if not np.array_equal(g["rotations"][...], rotations):
            raise UserError(f"{p}: set {name!r} holds other poses than {paths[0]}")
        (i, n_shards), _ = cache_shard(f)
        mine = np.flatnonzero(shard_mask(n, batch, (i, n_shards)))
        done = g["status/done"][...].astype(bool)
        if not done[mine].all():
            raise UserError(f"{p}: shard {i}/{n_shards} is not finished ({int((~done[mine]).sum())} of its poses "
                            f"not simulated): run it again to resume")
        st = {k: g[f"status/{k}"][...][mine] if k in g["status"] else np.zeros(len(mine), dtype=dt)
              for k, dt in STATUS_FIELDS.items() if k != "done"}  # a column an older shard lacks: zero
        reasons = [r.decode() for r in g["status/reason"][...][mine]]
        ladder = [r.decode() for r in g["status/ladder"][...][mine]]
        for j0 in range(0, len(mine), 256):
            rows = mine[j0:j0 + 256]
            sl = slice(j0, j0 + len(rows))
            writer.write_poses(name, rows, g["vertices"][rows], g["deltas"][rows], {k: v[sl] for k, v in st.items()},
                               reasons[sl], ladder[sl])
        covered[mine] = True
        for k in ("settle_wall_s", "retry_wall_s"):
            old = float(writer.file[f"sets/{name}"].attrs.get(k, 0.0))
            writer.set_attrs({k: old + float(g.attrs.get(k, 0.0))}, group=f"sets/{name}")
    if not covered.all():
        raise UserError(f"merge: set {name!r}: {int((~covered).sum())} poses in no shard")
