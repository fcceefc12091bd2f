"""Garment meshes: loading (USD, OBJ/PLY/GLB), unit and up-axis conversion, validation/repair, preview remeshing.

Everything downstream works in centimetres, Y-up, in the character's bind (A-) pose.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field

import numpy as np
import trimesh

from .content_cache import cache_path, content_key, store
from .settings import UNIT_TO_CM

log = logging.getLogger(__name__)

DEFAULT_GARMENT = "newton:unisex_shirt.usd"
DEFAULT_PRIM = "/root/shirt"
MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")
USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")


class GarmentError(ValueError):
    """Bad garment input; the message names the file and the problem."""


@dataclass
class Garment:
    name: str
    vertices: np.ndarray  # (V, 3) float64, cm, Y-up, bind pose
    faces: np.ndarray  # (F, 3) int64
    source: str
    notes: list[str] = field(default_factory=list)  # repairs made on load
    # a garment whose file vertex order is kept (character.garment): file vertex i is simulated as vertex
    # source_index[i] (duplicates at UV seams welded), and the file's own triangles
    source_index: np.ndarray | None = None
    source_faces: np.ndarray | None = None
    # garment.offset = "auto": the translation (cm) the search applied, so that a placement hint names the offset
    # from where the file put the garment, not from where the search left it
    auto_offset_cm: np.ndarray | None = None


def resolve_path(path: str | None) -> str:
    """`newton:NAME` or empty -> the asset shipped in the installed newton package."""
    if not path or path == "default":
        path = DEFAULT_GARMENT
    if path.startswith("newton:"):
        import newton.examples

        return newton.examples.get_asset(path.split(":", 1)[1])
    return path


def load_garment(path: str | None = None, prim: str | None = None, units: str = "auto", up_axis: str = "auto",
                 offset: tuple[float, float, float] = (0.0, 0.0, 0.0), name: str | None = None,
                 scale: float = 1.0) -> Garment:
    """Load, convert to cm / Y-up, validate and repair a garment mesh; `scale` (about the mesh's bounding-box centre)
    and then `offset` (cm) place it on the character."""
    resolved = resolve_path(path)
    if path in (None, "", "default", DEFAULT_GARMENT) and prim is None:
        prim = DEFAULT_PRIM
    if not os.path.isfile(resolved):
        raise GarmentError(f"{resolved}: garment file not found")
    suffix = os.path.splitext(resolved)[1].lower()
    if suffix in USD_SUFFIXES:
        v, f, stage_cm, stage_up = _read_usd(resolved, prim)
    elif suffix in MESH_SUFFIXES:
        v, f = _read_trimesh(resolved)
        stage_cm, stage_up = 1.0, "Y"
    else:
        raise GarmentError(f"{resolved}: unsupported garment format {suffix!r} "
                           f"(use {', '.join(USD_SUFFIXES + MESH_SUFFIXES)})")
    if units == "auto":
        to_cm = stage_cm
    elif units in UNIT_TO_CM:
        to_cm = UNIT_TO_CM[units]
    else:
        raise GarmentError(f"{resolved}: unknown units {units!r} (use auto, {', '.join(UNIT_TO_CM)})")
    up = stage_up if up_axis == "auto" else up_axis.upper()
    if up not in ("Y", "Z"):
        raise GarmentError(f"{resolved}: unknown up axis {up_axis!r} (use auto, Y or Z)")
    v = np.asarray(v, dtype=np.float64) * to_cm
    if up == "Z":
        v = np.stack([v[:, 0], v[:, 2], -v[:, 1]], axis=1)
    if scale <= 0:
        raise GarmentError(f"{resolved}: garment.scale must be positive, got {scale}")
    if scale != 1.0:
        centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
        v = centre + (v - centre) * scale
    v = v + np.asarray(offset, dtype=np.float64)
    v, f, notes = validate_and_repair(v, f, resolved)
    _check_size(v, resolved, units)
    return Garment(name or os.path.splitext(os.path.basename(resolved))[0], v, f, resolved, notes)


def _read_usd(path: str, prim_path: str | None) -> tuple[np.ndarray, np.ndarray, float, str]:
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(path)
    if stage is None:
        raise GarmentError(f"{path}: not a readable USD stage")
    if prim_path:
        prim = stage.GetPrimAtPath(prim_path)
        if not prim or not prim.IsA(UsdGeom.Mesh):
            raise GarmentError(f"{path}: no mesh prim at {prim_path}")
    else:
        meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
        if not meshes:
            raise GarmentError(f"{path}: the stage holds no UsdGeom.Mesh")
        if len(meshes) > 1:
            raise GarmentError(f"{path}: {len(meshes)} meshes; set garment.prim to one of "
                               f"{', '.join(str(m.GetPath()) for m in meshes[:5])}")
        prim = meshes[0]
    mesh = UsdGeom.Mesh(prim)
    pts = mesh.GetPointsAttr().Get()
    counts = mesh.GetFaceVertexCountsAttr().Get()
    idx = mesh.GetFaceVertexIndicesAttr().Get()
    if pts is None or counts is None or idx is None:
        raise GarmentError(f"{path}: mesh {prim.GetPath()} lacks points or faces")
    xf = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default()), dtype=np.float64)
    v = np.asarray(pts, dtype=np.float64)
    v = v @ xf[:3, :3] + xf[3, :3]  # USD matrices are row-vector convention
    faces = _triangulate(np.asarray(counts, dtype=np.int64), np.asarray(idx, dtype=np.int64), path)
    cm = UsdGeom.GetStageMetersPerUnit(stage) * 100.0
    up = str(UsdGeom.GetStageUpAxis(stage))
    return v, faces, cm, up


def _triangulate(counts: np.ndarray, idx: np.ndarray, path: str) -> np.ndarray:
    if counts.sum() != len(idx) or np.any(counts < 3):
        raise GarmentError(f"{path}: face vertex counts do not match the index list")
    tris = []
    start = 0
    for c in counts:
        poly = idx[start:start + c]
        for k in range(1, c - 1):
            tris.append((poly[0], poly[k], poly[k + 1]))
        start += c
    return np.asarray(tris, dtype=np.int64)


def _read_trimesh(path: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise GarmentError(f"{path}: cannot read mesh ({exc})") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise GarmentError(f"{path}: no triangle mesh found")
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _check_size(v: np.ndarray, path: str, units: str) -> None:
    extent = float(np.linalg.norm(v.max(0) - v.min(0)))
    if extent < 5.0:
        raise GarmentError(f"{path}: the garment is {extent:.3g} cm across, too small for clothing; "
                           f"it looks like it is in metres (set garment.units = 'm'; now {units!r})")
    if extent > 500.0:
        raise GarmentError(f"{path}: the garment is {extent:.4g} cm across, too large for clothing; "
                           f"check garment.units (now {units!r})")


def validate_and_repair(v: np.ndarray, f: np.ndarray, path: str) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Reject what cannot be simulated, repair what can (with a note for each repair)."""
    notes: list[str] = []
    v = np.asarray(v, dtype=np.float64)
    f = np.asarray(f, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3:
        raise GarmentError(f"{path}: needs at least 3 vertices of 3 coordinates, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise GarmentError(f"{path}: needs triangle faces, got shape {f.shape}")
    if not np.all(np.isfinite(v)):
        raise GarmentError(f"{path}: {int((~np.isfinite(v)).any(1).sum())} vertices have NaN or infinite coordinates")
    if f.min() < 0 or f.max() >= len(v):
        raise GarmentError(f"{path}: face indices out of range [0, {len(v)})")
    scale = float(np.linalg.norm(v.max(0) - v.min(0)))
    mesh = trimesh.Trimesh(v, f, process=False, validate=False)
    n_v = len(mesh.vertices)
    mesh.remove_unreferenced_vertices()
    n_unref = n_v - len(mesh.vertices)
    n_v = len(mesh.vertices)
    mesh.merge_vertices(digits_vertex=max(0, int(np.ceil(-np.log10(scale * 1e-7)))))
    if len(mesh.vertices) < n_v:
        notes.append(f"merged {n_v - len(mesh.vertices)} duplicate vertices")
    keep = mesh.nondegenerate_faces(height=scale * 1e-7)
    area_ok = mesh.area_faces > (scale * 1e-6) ** 2
    keep &= area_ok
    n_bad = int((~keep).sum())
    if n_bad > 0.05 * len(mesh.faces):
        raise GarmentError(f"{path}: {n_bad} of {len(mesh.faces)} triangles have zero area; repair the mesh")
    if n_bad:
        mesh.update_faces(keep)
        notes.append(f"removed {n_bad} zero-area triangles")
    n_f = len(mesh.faces)
    mesh.update_faces(mesh.unique_faces())
    if len(mesh.faces) < n_f:
        notes.append(f"removed {n_f - len(mesh.faces)} duplicate triangles")
    n_v = len(mesh.vertices)
    mesh.remove_unreferenced_vertices()
    n_unref += n_v - len(mesh.vertices)
    if n_unref:
        notes.append(f"removed {n_unref} unreferenced vertices")
    edges = np.sort(mesh.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    if np.any(counts > 2):
        raise GarmentError(f"{path}: {int((counts > 2).sum())} non-manifold edges (shared by more than two "
                           f"triangles); the cloth solver needs a manifold mesh")
    before = mesh.faces.copy()
    trimesh.repair.fix_winding(mesh)
    flipped = int(np.any(mesh.faces != before, axis=1).sum())
    if flipped:
        notes.append(f"re-oriented {flipped} triangles with inconsistent winding")
    if len(mesh.faces) == 0:
        raise GarmentError(f"{path}: no valid triangles left after repair")
    for n in notes:
        log.warning("%s: %s", path, n)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64), notes


def mesh_quality(v: np.ndarray, f: np.ndarray) -> dict[str, float]:
    """Edge length and triangle shape statistics (cm, degrees)."""
    m = trimesh.Trimesh(v, f, process=False)
    e = m.edges_unique_length
    ang = np.degrees(m.face_angles.min(axis=1))
    return {
        "vertices": float(len(v)), "triangles": float(len(f)),
        "edge_min": float(e.min()), "edge_median": float(np.median(e)), "edge_max": float(e.max()),
        "area_min": float(m.area_faces.min()), "angle_min": float(ang.min()),
        "angle_p1": float(np.percentile(ang, 1)),
    }


def _remesh_cache_path(g: Garment, target_edge_cm: float, iterations: int) -> str:
    key = content_key([np.asarray(g.vertices, np.float64), np.asarray(g.faces, np.int64)],
                      f"{target_edge_cm:.6g}/{iterations}/v1")
    return cache_path("remesh", key)


def remesh_isotropic(g: Garment, target_edge_cm: float, iterations: int = 10) -> Garment:
    """Isotropic explicit remeshing (MeshLab): even triangles of the target edge length, topology and borders kept.

    Unlike quadric decimation, which left zero-area slivers that made the solver explode, this gives well-shaped
    triangles at any resolution. Results are cached by content (CLOTHGEN_CACHE_DIR, default ~/.cache/clothgen).
    """
    if target_edge_cm <= 0:
        raise GarmentError(f"{g.source}: preview edge length must be positive, got {target_edge_cm}")
    name = f"{g.name}_preview{target_edge_cm:g}cm"
    cached = _remesh_cache_path(g, target_edge_cm, iterations)
    if os.path.isfile(cached):
        with np.load(cached) as data:
            return Garment(name, data["vertices"], data["faces"], g.source, g.notes + ["remesh read from cache"],
                           auto_offset_cm=g.auto_offset_cm)
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(g.vertices, g.faces))
    ms.meshing_isotropic_explicit_remeshing(
        iterations=iterations, targetlen=pymeshlab.PureValue(target_edge_cm), featuredeg=180.0,
        checksurfdist=True, maxsurfdist=pymeshlab.PureValue(0.15 * target_edge_cm), adaptive=False,
        splitflag=True, collapseflag=True, swapflag=True, smoothflag=True, reprojectflag=True,
    )
    m = ms.current_mesh()
    v, f, notes = validate_and_repair(m.vertex_matrix(), m.face_matrix(), g.source)
    q = mesh_quality(v, f)
    if q["angle_min"] < 5.0:
        raise GarmentError(f"{g.source}: remeshing at {target_edge_cm} cm left a {q['angle_min']:.1f} degree sliver; "
                           f"choose another garment.preview_edge_cm")
    store(cached, {"vertices": v, "faces": f})
    return Garment(name, v, f, g.source, g.notes + notes, auto_offset_cm=g.auto_offset_cm)
