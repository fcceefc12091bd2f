"""HDF5 geometry cache: garment, skeleton, proxies, and per pose set the settled meshes, deltas and status.

Written resumably: the file grows at `<path>.partial` with every array allocated up front and a `done` flag per pose,
flushed after each batch; a rerun with the same configuration continues where it stopped. Only a complete file is
renamed to its final name. Schema: docs/CACHE.md.
"""

from __future__ import annotations

import errno
import json
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import h5py
import numpy as np

from pipeline.errors import UserError

SCHEMA = "clothgen.cache"
SCHEMA_VERSION = 6
READABLE_VERSIONS = (3, 4, 5, 6)  # an older readable cache reads as one whose newer status columns are zero
SPACE_MARGIN = 1 << 20  # bytes a batch's write may need beyond its poses' data (HDF5 metadata, status columns)
REASON_LEN = 64
LADDER_LEN = 48
STATUS_FIELDS = {
    "done": np.bool_, "ok": np.bool_, "converged": np.bool_, "non_finite": np.bool_,
    "frames": np.int32, "solver_steps": np.int64, "residual_cm": np.float32, "max_step_cm": np.float32,
    "max_penetration_cm": np.float32, "max_strain": np.float32, "mean_strain": np.float32,
    "max_compression": np.float32, "wall_s": np.float32, "inverse_lbs_cond": np.float32, "attempts": np.int32,
    "force_residual": np.float32, "force_residual_p99": np.float32, "force_residual_max": np.float32,
    "slide_cm": np.float32,
    "coarse_frames": np.int32,  # coarse-to-fine: the pose's coarse-stage frames (0: none); `frames`: the fine stage's
    # solver work spent on the pose, in vertex-iterations (vertices x solver steps x VBD iterations), by stage: the
    # first attempt at full resolution, its coarse-to-fine coarse stage, and every retry on the fallback ladder
    "vertex_iterations": np.float64, "coarse_vertex_iterations": np.float64, "retry_vertex_iterations": np.float64,
    # garment.sim_edge_cm: authored vertices the embedding put inside a capsule and the projection moved out, and
    # how deep the deepest was before (cm); 0 when the authored mesh is the one simulated
    "projected_vertices": np.int32, "projected_depth_cm": np.float32,
}
# status columns newer than version 3: the version that added them
STATUS_SINCE = {"coarse_frames": 4, "vertex_iterations": 5, "coarse_vertex_iterations": 5,
                "retry_vertex_iterations": 5, "projected_vertices": 6, "projected_depth_cm": 6}


def status_fields(version: int) -> list[str]:
    """The status columns a cache of schema `version` holds."""
    return [k for k in STATUS_FIELDS if STATUS_SINCE.get(k, 0) <= version]


class CacheError(UserError, ValueError):
    """Missing, damaged or incompatible cache; the message names the file (the CLI prints it as one line)."""


class CacheWriteError(CacheError):
    """A write to the cache failed (disk full, I/O error): the run stops; the .partial keeps what was written."""


@contextmanager
def _writing(path: str, what: str) -> Iterator[None]:
    try:
        yield
    except OSError as exc:
        raise CacheWriteError(f"{path}: writing {what} failed ({_os_reason(exc)}); the poses written before are kept: free "
                              f"space (or fix the disk) and run the same command again to resume") from exc


def _os_reason(exc: OSError) -> str:
    """One line for an OSError: HDF5's file-driver errors spread the system's message over several lines."""
    found = re.search(r"error message = '([^']*)'", str(exc))
    return found.group(1) if found else (exc.strerror or " ".join(str(exc).split()))


@contextmanager
def _reading(path: str, what: str) -> Iterator[None]:
    try:
        yield
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise CacheError(f"{path}: cannot read {what} ({exc}): the cache is damaged or incomplete") from exc


@dataclass
class SimulationMesh:
    """garment.sim_edge_cm: the mesh the cloth was simulated on (`/garment/simulation`), and how the authored
    garment (the cache's `/garment`, every pose's vertices) hangs on it (sim.embedding)."""

    edge_cm: float  # the remesh's target edge length (the particle distance)
    authored_vertices: np.ndarray  # (Vs, 3) the remesh as made from the authored garment (its rest shape), cm
    faces: np.ndarray  # (Fs, 3)
    rest_vertices: np.ndarray  # (Vs, 3) its rest drape, cm: where every pose's settle starts
    skin_indices: np.ndarray  # (Vs, 4)
    skin_weights: np.ndarray  # (Vs, 4)
    embedding_faces: np.ndarray  # (V,) the simulated triangle each authored vertex hangs on
    embedding_weights: np.ndarray  # (V, 3) its barycentric weights
    embedding_offsets: np.ndarray  # (V, 3) cm in that triangle's frame (sim.embedding.face_frames)
    rest_projected: int = 0  # authored rest-drape vertices projected out of the body
    rest_projected_depth_cm: float = 0.0  # ... the deepest of them before, cm


@dataclass
class StaticData:
    """Everything the poses share."""

    garment_name: str
    garment_source: str
    rest_vertices: np.ndarray  # (V, 3) rest drape on the bind pose, cm
    authored_vertices: np.ndarray  # (V, 3) the garment as loaded (the cloth's rest shape)
    faces: np.ndarray  # (F, 3)
    skin_indices: np.ndarray  # (V, 4)
    skin_weights: np.ndarray  # (V, 4)
    joint_names: tuple[str, ...]
    parents: np.ndarray  # (J,)
    tpose_joints: np.ndarray  # (J, 3)
    bind_rotations: np.ndarray  # (J, 4)
    bind_matrices: np.ndarray  # (J, 3, 4) T-pose -> bind pose
    proxy_names: tuple[str, ...]
    proxy_bone: np.ndarray  # (C,)
    proxy_a: np.ndarray  # (C, 3) T-pose
    proxy_b: np.ndarray  # (C, 3)
    proxy_radius: np.ndarray  # (C,)
    proxy_used: np.ndarray  # (C,) bool: simulated
    drape_status: dict
    source_index: np.ndarray | None = None  # (V_file,) file vertex -> garment vertex (file order kept)
    source_faces: np.ndarray | None = None  # (F_file, 3) the file's triangles
    simulation: SimulationMesh | None = None  # garment.sim_edge_cm > 0 or the preview: the mesh simulated


def character_of(st: StaticData):
    """The character a cache was made on (the built-in mannequin or an imported one): its skeleton and the
    capsules it simulated with, as stored."""
    from sim.character import Character
    from sim.proxies import Capsule

    caps = tuple(Capsule(n, int(b), tuple(map(float, a)), tuple(map(float, e)), float(r))
                 for n, b, a, e, r in zip(st.proxy_names, st.proxy_bone, st.proxy_a, st.proxy_b, st.proxy_radius))
    return Character(tpose_joints=np.asarray(st.tpose_joints, dtype=np.float64),
                     bind_rotations=np.asarray(st.bind_rotations, dtype=np.float64), proxies=caps)


@dataclass(frozen=True)
class FileOrder:
    """The garment as its source file numbers it, for outputs others line up with (USD caches for Unreal and
    Blender): the file's vertex order and triangles where the cache keeps them, else the simulated mesh's."""

    kind: str  # "file": vertex i is the garment file's vertex i; "simulated": the cache's own numbering
    faces: np.ndarray
    rest: np.ndarray
    index: np.ndarray | None

    def vertices(self, v: np.ndarray) -> np.ndarray:
        return v if self.index is None else v[..., self.index, :]


def file_order(st: StaticData) -> FileOrder:
    if st.source_index is None:
        return FileOrder("simulated", st.faces, st.rest_vertices, None)
    return FileOrder("file", st.source_faces, st.rest_vertices[st.source_index], st.source_index)


def _decode(values) -> tuple[str, ...]:
    return tuple(v.decode() if isinstance(v, bytes) else str(v) for v in values)


def recorded_config(f: h5py.File) -> dict:
    """The config the run that made the cache recorded (its `config` attribute, JSON); {} when it records none or
    one that does not parse (a cache of an old or foreign writer)."""
    try:
        cfg = json.loads(f.attrs.get("config", "{}"))
    except (TypeError, ValueError):
        return {}
    return cfg if isinstance(cfg, dict) else {}


def read_static(f: h5py.File) -> StaticData:
    """The shared (pose-independent) part of an open cache."""
    g, k, p = f["garment"], f["skeleton"], f["proxies"]
    return StaticData(
        garment_name=str(g.attrs["name"]), garment_source=str(g.attrs["source"]),
        rest_vertices=g["rest_vertices"][...].astype(np.float64),
        authored_vertices=g["authored_vertices"][...].astype(np.float64),
        faces=g["faces"][...].astype(np.int64), skin_indices=g["skin_indices"][...].astype(np.int64),
        skin_weights=g["skin_weights"][...].astype(np.float64), joint_names=_decode(k["joint_names"][...]),
        parents=k["parents"][...], tpose_joints=k["tpose_joints"][...], bind_rotations=k["bind_rotations"][...],
        bind_matrices=k["bind_matrices"][...], proxy_names=_decode(p["names"][...]), proxy_bone=p["bone"][...],
        proxy_a=p["a"][...], proxy_b=p["b"][...], proxy_radius=p["radius"][...], proxy_used=p["used"][...],
        drape_status=json.loads(g.attrs["drape_status"]),
        source_index=g["source_index"][...].astype(np.int64) if "source_index" in g else None,
        source_faces=g["source_faces"][...].astype(np.int64) if "source_faces" in g else None,
        simulation=_read_simulation(g["simulation"]) if "simulation" in g else None,
    )


SIM_ARRAYS = {"authored_vertices": np.float32, "faces": np.int32, "rest_vertices": np.float32,
              "skin_indices": np.int32, "skin_weights": np.float32, "embedding_faces": np.int32,
              "embedding_weights": np.float32, "embedding_offsets": np.float32}


def _read_simulation(g: h5py.Group) -> SimulationMesh:
    arrays = {k: g[k][...].astype(np.int64 if np.dtype(dt).kind == "i" else np.float64)
              for k, dt in SIM_ARRAYS.items()}
    return SimulationMesh(edge_cm=float(g.attrs["edge_cm"]), rest_projected=int(g.attrs.get("rest_projected", 0)),
                          rest_projected_depth_cm=float(g.attrs.get("rest_projected_depth_cm", 0.0)), **arrays)


def _str_array(values) -> np.ndarray:
    return np.asarray([str(v) for v in values], dtype=h5py.string_dtype())


def _checked_dataset(group: h5py.Group, name: str, data=None, **kw) -> h5py.Dataset:
    """create_dataset with HDF5's Fletcher32 checksum on every chunk, so a flipped or zeroed byte anywhere fails on
    read instead of passing as plausible numbers (variable-length strings and empty arrays have no chunk to check)."""
    shape = kw.get("shape", None if data is None else np.shape(data))
    dtype = np.dtype(kw["dtype"]) if kw.get("dtype") is not None else np.asarray(data).dtype
    if shape and int(np.prod(shape)) > 0 and dtype.kind != "O":
        kw["fletcher32"] = True
    return group.create_dataset(name, data=data, **kw)


def _extend_truncated(path: str) -> bool:
    """A write refused by a full disk can leave the file shorter than the end HDF5 had allocated (it wrote its
    bookkeeping, not the data): HDF5 then refuses to open it ("truncated file"). Zeros up to that end make it open
    again; a chunk that lay there fails its checksum and its pose, never marked done, is settled again."""
    try:
        h5py.File(path, "r").close()
        return False
    except OSError as exc:
        found = re.search(r"truncated file: eof = (\d+),.*stored_eof = (\d+)", str(exc))
        if not found or int(found.group(2)) <= int(found.group(1)):
            return False
    os.truncate(path, int(found.group(2)))  # extends with zeros
    return True


def finished_fingerprint(path: str) -> str | None:
    """The fingerprint of the finished cache at `path`; None when there is none, or no readable cache there."""
    if not os.path.isfile(path):
        return None
    try:
        with h5py.File(path, "r") as f:
            value = f.attrs.get("fingerprint")
    except OSError:
        return None
    return None if value is None else str(value)


class CacheWriter:
    """Create or resume `<path>.partial`; `finish()` renames it to `path`.

    A .partial of another run (other config, poses or clothgen version) holding settled poses is never thrown away
    unasked: it is an error naming it, unless `restart`; one a crash left unreadable is moved aside to
    `<path>.partial.unreadable`. Nor is a finished cache at `path` that another run made (or that is no readable
    cache): without `restart` that is an error before anything is written; with it, the file is replaced only when
    the new cache is complete."""

    def __init__(self, path: str, fingerprint: str, attrs: dict, static: StaticData | None = None,
                 restart: bool = False):
        self.path = path
        self.partial = path + ".partial"
        self.fingerprint = fingerprint
        self.set_aside = ""
        self.extended = False
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        self.resumed = False
        if not restart and os.path.exists(path) and finished_fingerprint(path) != fingerprint:
            raise CacheError(
                f"{path}: a finished cache of another run is there (its config, poses or clothgen version differ "
                f"from this run's, or it is no readable cache); it is kept. Write this run elsewhere (--out, --name), "
                f"or replace it with --restart (once the new cache is complete)")
        if os.path.exists(self.partial):
            with _writing(self.partial, "the end the file's allocation records"):
                self.extended = _extend_truncated(self.partial)
            try:
                with h5py.File(self.partial, "r") as f:
                    same = f.attrs.get("fingerprint") == fingerprint and "garment" in f
                    done = sum(int(np.sum(f[f"sets/{n}/status/done"][...])) for n in f.get("sets", {}))
                readable = True
            except (OSError, KeyError):
                same, readable, done = False, False, 0
            if same:
                self.resumed = True
            elif not readable:  # a crash mid-write: keep it for inspection, start over
                self.set_aside = self.partial + ".unreadable"
                os.replace(self.partial, self.set_aside)
            elif restart or done == 0:  # asked for, or nothing settled to lose
                os.remove(self.partial)
            else:
                raise CacheError(
                    f"{self.partial}: an unfinished cache of another run ({done} poses settled; its config, poses or "
                    f"clothgen version differ from this run's). Resume it with the settings that started it, or "
                    f"start over with --restart (it is deleted), or move it away")
        try:
            # no chunk cache: a pose's chunk goes to the file in the write itself, so a full disk fails that
            # write (h5py reported a failed eviction only as an ignored exception, and the pose was marked done)
            self.file = h5py.File(self.partial, "a", rdcc_nbytes=0)
        except OSError as exc:
            raise CacheWriteError(f"{self.partial}: cannot create the cache ({exc.strerror or exc})") from exc
        self.redone = self._undo_lost_poses() if self.resumed else 0
        if not self.resumed:
            self.file.attrs["schema"] = SCHEMA
            self.file.attrs["schema_version"] = SCHEMA_VERSION
            self.file.attrs["fingerprint"] = fingerprint
            for k, v in attrs.items():
                self.file.attrs[k] = v if isinstance(v, (str, int, float, np.integer, np.floating)) else json.dumps(v)
            if static is not None:
                self.write_static(static)
            self.file.flush()

    def write_static(self, s: StaticData) -> None:
        with _writing(self.partial, "the garment and skeleton"):
            self._write_static(s)
            self.file.flush()

    def _write_static(self, s: StaticData) -> None:
        f = self.file
        g = f.create_group("garment")
        g.attrs["name"] = s.garment_name
        g.attrs["source"] = s.garment_source
        g.attrs["drape_status"] = json.dumps(s.drape_status)
        _checked_dataset(g, "rest_vertices", data=s.rest_vertices.astype(np.float32))
        _checked_dataset(g, "authored_vertices", data=s.authored_vertices.astype(np.float32))
        _checked_dataset(g, "faces", data=s.faces.astype(np.int32))
        _checked_dataset(g, "skin_indices", data=s.skin_indices.astype(np.int32))
        _checked_dataset(g, "skin_weights", data=s.skin_weights.astype(np.float32))
        if s.source_index is not None:
            _checked_dataset(g, "source_index", data=np.asarray(s.source_index, dtype=np.int32))
            _checked_dataset(g, "source_faces", data=np.asarray(s.source_faces, dtype=np.int32))
        if s.simulation is not None:
            sim = g.create_group("simulation")
            sim.attrs["edge_cm"] = float(s.simulation.edge_cm)
            sim.attrs["rest_projected"] = int(s.simulation.rest_projected)
            sim.attrs["rest_projected_depth_cm"] = float(s.simulation.rest_projected_depth_cm)
            for key, dt in SIM_ARRAYS.items():
                _checked_dataset(sim, key, data=np.asarray(getattr(s.simulation, key)).astype(dt))
        k = f.create_group("skeleton")
        _checked_dataset(k, "joint_names", data=_str_array(s.joint_names))
        _checked_dataset(k, "parents", data=np.asarray(s.parents, dtype=np.int32))
        _checked_dataset(k, "tpose_joints", data=s.tpose_joints.astype(np.float64))
        _checked_dataset(k, "bind_rotations", data=s.bind_rotations.astype(np.float64))
        _checked_dataset(k, "bind_matrices", data=s.bind_matrices.astype(np.float64))
        p = f.create_group("proxies")
        _checked_dataset(p, "names", data=_str_array(s.proxy_names))
        _checked_dataset(p, "bone", data=np.asarray(s.proxy_bone, dtype=np.int32))
        _checked_dataset(p, "a", data=s.proxy_a.astype(np.float64))
        _checked_dataset(p, "b", data=s.proxy_b.astype(np.float64))
        _checked_dataset(p, "radius", data=s.proxy_radius.astype(np.float64))
        _checked_dataset(p, "used", data=np.asarray(s.proxy_used, dtype=bool))

    def create_set(self, name: str, rotations: np.ndarray, attrs: dict, per_pose: dict | None = None) -> None:
        """Allocate a pose set's arrays (or check the resumed ones match)."""
        with _writing(self.partial, f"pose set {name!r}"):
            self._create_set(name, rotations, attrs, per_pose)

    def _create_set(self, name: str, rotations: np.ndarray, attrs: dict, per_pose: dict | None) -> None:
        f = self.file
        n, j = rotations.shape[:2]
        v = f["garment/rest_vertices"].shape[0]
        if f"sets/{name}" in f:
            g = f[f"sets/{name}"]
            if g["rotations"].shape != rotations.shape or not np.allclose(g["rotations"][...], rotations):
                raise CacheError(f"{self.partial}: set {name!r} differs from the resumed run")
            return
        g = f.require_group("sets").create_group(name)
        for k, val in attrs.items():
            g.attrs[k] = val if isinstance(val, (str, int, float, np.integer, np.floating)) else json.dumps(val)
        _checked_dataset(g, "rotations", data=rotations.astype(np.float64))
        chunk = (1, v, 3)
        for key in ("vertices", "deltas"):
            _checked_dataset(g, key, shape=(n, v, 3), dtype=np.float32, chunks=chunk, compression="gzip",
                             compression_opts=4, shuffle=True, fillvalue=0.0)
        st = g.create_group("status")
        for key, dt in STATUS_FIELDS.items():
            _checked_dataset(st, key, shape=(n,), dtype=dt, fillvalue=0)
        _checked_dataset(st, "reason", shape=(n,), dtype=f"S{REASON_LEN}", fillvalue=b"")
        _checked_dataset(st, "ladder", shape=(n,), dtype=f"S{LADDER_LEN}", fillvalue=b"")
        for key, arr in (per_pose or {}).items():
            _checked_dataset(g, key, data=np.asarray(arr))
        f.flush()

    def done_mask(self, name: str) -> np.ndarray:
        return self.file[f"sets/{name}/status/done"][...].astype(bool)

    def _undo_lost_poses(self) -> int:
        """Resumed: clear `done` on every pose whose data does not read back (a checksum error, or vertices all
        zero: a write an older clothgen lost to a full disk), so this run settles it again. Returns how many."""
        lost = 0
        for name in self.file.get("sets", {}):
            g = self.file[f"sets/{name}"]
            done = g["status/done"][...].astype(bool)
            bad = np.zeros(len(done), dtype=bool)
            dv, dd = g["vertices"], g["deltas"]
            for i in np.flatnonzero(done):
                try:
                    bad[i] = not np.any(dv[i] != 0)
                    dd[i]
                except OSError:
                    bad[i] = True
            if bad.any():
                with _writing(self.partial, f"the done flags of set {name!r}"):
                    g["status/done"][...] = done & ~bad
                    self._sync()
                lost += int(bad.sum())
        return lost

    def _check_space(self, poses: int) -> None:
        """Stop before a batch whose data may not fit on the disk: a write cut short by a full disk can leave
        HDF5's own bookkeeping half written."""
        v = self.file["garment/rest_vertices"].shape[0]
        need = 2 * poses * v * 3 * 4 + SPACE_MARGIN  # vertices + deltas uncompressed, and the file's metadata
        st = os.statvfs(os.path.dirname(os.path.abspath(self.partial)))
        free = st.f_bavail * st.f_frsize
        if free < need:
            raise CacheWriteError(
                f"{self.partial}: the disk is full ({free / 1e6:.2f} MB free; the next {poses} pose"
                f"{'s' if poses != 1 else ''} need up to {need / 1e6:.2f} MB); the poses written before are kept: "
                f"free space and run the same command again to resume")

    def write_poses(self, name: str, indices: np.ndarray, vertices: np.ndarray, deltas: np.ndarray,
                    status: dict[str, np.ndarray], reasons: list[str], ladder: list[str] | None = None) -> None:
        """Write settled poses (sorted indices) and flush, so a crash keeps them. The `done` flags are written
        last: a pose whose data did not reach the disk is never marked done."""
        self._check_space(len(indices))
        with _writing(self.partial, f"{len(indices)} pose{'s' if len(indices) != 1 else ''} of set {name!r}"):
            self._write_poses(name, indices, vertices, deltas, status, reasons, ladder)

    def _write_poses(self, name: str, indices: np.ndarray, vertices: np.ndarray, deltas: np.ndarray,
                     status: dict[str, np.ndarray], reasons: list[str], ladder: list[str] | None) -> None:
        g = self.file[f"sets/{name}"]
        dv, dd = g["vertices"], g["deltas"]
        v32, d32 = vertices.astype(np.float32), deltas.astype(np.float32)
        for row, i in enumerate(indices):
            dv[i] = v32[row]
            dd[i] = d32[row]
        st = g["status"]
        for key, values in status.items():
            col = st[key][...]
            col[indices] = values
            st[key][...] = col
        reason = st["reason"][...]
        reason[indices] = [r.encode()[:REASON_LEN] for r in reasons]
        st["reason"][...] = reason
        lad = st["ladder"][...]
        lad[indices] = [x.encode()[:LADDER_LEN] for x in (ladder or ["base"] * len(indices))]
        st["ladder"][...] = lad
        self._sync()  # the data first, on the disk and read back ...
        for row, i in enumerate(indices):
            if not (np.array_equal(dv[i], v32[row], equal_nan=True) and np.array_equal(dd[i], d32[row], equal_nan=True)):
                raise OSError(errno.EIO, f"pose {i} does not read back as written")
        done = st["done"][...]
        done[indices] = True
        st["done"][...] = done
        self._sync()

    def _sync(self) -> None:
        """HDF5's buffers to the file, and the file to the disk (a flush alone leaves it in the OS's cache)."""
        self.file.flush()
        os.fsync(self.file.id.get_vfd_handle())

    def attrs(self) -> dict:
        """The file's attributes as written so far (a resumed run adds its counters to its predecessors')."""
        return dict(self.file.attrs)

    def set_attrs(self, attrs: dict, group: str | None = None) -> None:
        with _writing(self.partial, "attributes"):
            target = self.file if group is None else self.file[group]
            for k, v in attrs.items():
                target.attrs[k] = v if isinstance(v, (str, int, float, np.integer, np.floating)) else json.dumps(v)
            self.file.flush()

    def close(self) -> None:
        """Close the file; after a failed write HDF5 may fail to close it (it extends the file to its allocated end
        first): the error that stopped the run is the one to report, and a resume re-checks what reached the disk."""
        if self.file.id.valid:
            try:
                self.file.close()
            except (OSError, RuntimeError):
                pass

    def finish(self) -> str:
        """Close, verify, and move the complete cache to its final name (replacing an older one atomically). A
        file that does not read back complete stays `.partial` (resumable) and the run stops."""
        with _writing(self.partial, "the last poses"):
            self.file.flush()
        self.close()
        problems = verify_complete(self.partial)
        if problems:
            raise CacheWriteError(f"{self.partial}: the finished cache does not read back ({problems[0]}); it is "
                                  f"kept as .partial: check the disk and run the same command again")
        os.replace(self.partial, self.path)
        return self.path


def shard_mask(n: int, batch_size: int, shard: tuple[int, int]) -> np.ndarray:
    """(n,) bool: the poses of shard (i, N), the batches k of `batch_size` poses with k % N == i."""
    i, n_shards = shard
    return (np.arange(n) // max(1, batch_size)) % n_shards == i


def cache_shard(f: h5py.File) -> tuple[tuple[int, int], int]:
    """((i, N), batch size) of an open cache; ((0, 1), 0) for a cache that is not a shard."""
    shard = f.attrs.get("shard")
    if shard is None:
        return (0, 1), 0
    i, n = json.loads(shard) if isinstance(shard, str) else shard
    return (int(i), int(n)), int(f.attrs.get("batch_size", 1))


def verify_complete(path: str, chunk: int = 64) -> list[str]:
    """Problems that make `path` not a complete cache ([] when it is): a dataset that does not read back (every
    chunk is read; written with checksums, a damaged byte shows here, named by its dataset), poses not done (a
    shard: its own poses), ok poses whose vertices are zero (a write that never reached the disk) or not finite."""
    problems: list[str] = []
    try:
        with h5py.File(path, "r") as f:
            problems += _unreadable_datasets(f, skip=("vertices", "deltas"))  # those two: pose by pose below
            if problems:
                return problems
            read_static(f)
            shard, batch = cache_shard(f)
            for name in (f["sets"].keys() if "sets" in f else []):
                g = f[f"sets/{name}"]
                done = g["status/done"][...].astype(bool)
                ok = g["status/ok"][...].astype(bool)
                mine = shard_mask(len(done), batch, shard) if shard[1] > 1 else np.ones(len(done), dtype=bool)
                if not done[mine].all():
                    problems.append(f"set {name!r}: {int((~done[mine]).sum())} of {int(mine.sum())} poses not "
                                    f"simulated")
                n = g["vertices"].shape[0]
                for i0 in range(0, n, chunk):
                    i1 = min(n, i0 + chunk)
                    try:
                        v = g["vertices"][i0:i1]
                        g["deltas"][i0:i1]  # readable
                    except OSError as exc:
                        problems.append(f"unreadable: /sets/{name} poses {i0}-{i1 - 1} ({exc})")
                        continue
                    flat = v.reshape(i1 - i0, -1)
                    empty = ok[i0:i1] & ~np.any(flat != 0, axis=1)
                    bad = ~np.isfinite(flat).all(axis=1)
                    for k in np.flatnonzero(empty | bad):
                        what = "all zero" if empty[k] else "not finite"
                        problems.append(f"set {name!r} pose {i0 + k}: vertices {what}")
    except (OSError, KeyError, ValueError) as exc:
        problems.append(f"unreadable: {exc}")
    return problems


def _unreadable_datasets(f: h5py.File, skip: tuple[str, ...] = ()) -> list[str]:
    """Every dataset read in full (but those named in `skip`); one problem per dataset that does not read back."""
    bad: list[str] = []

    def visit(name: str, obj) -> None:
        if isinstance(obj, h5py.Dataset) and name.rsplit("/", 1)[-1] not in skip:
            try:
                obj[...]
            except OSError as exc:
                bad.append(f"unreadable: /{name} ({exc})")

    f.visititems(visit)
    return bad


class CacheReader:
    """Read access with schema checks; pose data is read lazily, one pose or slice at a time."""

    def __init__(self, path: str):
        if not os.path.isfile(path):
            raise CacheError(f"{path}: cache file not found")
        try:
            self.file = h5py.File(path, "r")
        except OSError as exc:
            raise CacheError(f"{path}: not a readable HDF5 file ({exc})") from exc
        self.path = path
        try:
            schema = self.file.attrs.get("schema")
            version = self.file.attrs.get("schema_version")
        except (OSError, KeyError) as exc:
            self.file.close()
            raise CacheError(f"{path}: cannot read the file attributes ({exc}): the cache is damaged") from exc
        if schema != SCHEMA:
            self.file.close()
            raise CacheError(f"{path}: not a clothgen cache (schema {schema!r})")
        if version is None or int(version) not in READABLE_VERSIONS:
            self.file.close()
            raise CacheError(f"{path}: cache schema version {version}, this clothgen reads "
                             f"{', '.join(map(str, READABLE_VERSIONS))}")
        self.version = int(version)

    def __enter__(self) -> "CacheReader":
        return self

    def __exit__(self, *exc) -> None:
        self.file.close()

    @property
    def set_names(self) -> list[str]:
        with _reading(self.path, "the pose sets"):
            return list(self.file["sets"].keys()) if "sets" in self.file else []

    def static(self) -> StaticData:
        with _reading(self.path, "the garment, skeleton and proxies"):
            return read_static(self.file)

    def status(self, name: str) -> dict[str, np.ndarray]:
        with _reading(self.path, f"the status of set {name!r}"):
            st = self.file[f"sets/{name}/status"]
            out = {k: st[k][...] for k in st.keys()}
            n = len(out["done"])
            for k in set(STATUS_FIELDS) - set(status_fields(self.version)):  # an older cache: zero
                out[k] = np.zeros(n, dtype=STATUS_FIELDS[k])
            out["reason"] = np.asarray([r.decode() for r in out["reason"]])
            out["ladder"] = np.asarray([r.decode() for r in out["ladder"]])
            return out

    def rotations(self, name: str) -> np.ndarray:
        with _reading(self.path, f"the rotations of set {name!r}"):
            return self.file[f"sets/{name}/rotations"][...]

    def vertices(self, name: str, index) -> np.ndarray:
        with _reading(self.path, f"the vertices of set {name!r}"):
            return self.file[f"sets/{name}/vertices"][index]

    def deltas(self, name: str, index) -> np.ndarray:
        with _reading(self.path, f"the deltas of set {name!r}"):
            return self.file[f"sets/{name}/deltas"][index]

    def per_pose(self, name: str, key: str) -> np.ndarray:
        """A per-pose array a pose set was written with (e.g. the repeat set's `random_index`)."""
        with _reading(self.path, f"{key!r} of set {name!r}"):
            return self.file[f"sets/{name}/{key}"][...]

    def set_attrs(self, name: str) -> dict:
        with _reading(self.path, f"the attributes of set {name!r}"):
            return dict(self.file[f"sets/{name}"].attrs)

    def attrs(self) -> dict:
        with _reading(self.path, "the file attributes"):
            return dict(self.file.attrs)

    def num_poses(self, name: str) -> int:
        with _reading(self.path, f"set {name!r}"):
            return int(self.file[f"sets/{name}/rotations"].shape[0])
