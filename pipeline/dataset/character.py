"""The run's character: the built-in mannequin, or the user's skinned character from `[character] path` (its
skeleton mapped onto the pose space, capsules fitted to its body), and a garment taken from the same file with
its own skin weights. Imports are cached per process: every command and worker that asks gets the same one."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from pipeline.config import Config
from pipeline.errors import UserError
from sim.character import Character
from sim.character_file import CharacterFileError, read_character
from sim.garment import Garment, GarmentError, validate_and_repair
from poses.animation import UPRIGHT_DEG
from sim.imported_character import ImportedCharacter, bind_tilt_deg, import_character
from poses.joint_map import JointMapError, resolve_joint_map
from sim.skinning import SkinWeights


@dataclass(frozen=True)
class RunCharacter:
    character: Character
    imported: ImportedCharacter | None  # None: the built-in mannequin
    joint_preset: str = ""
    garment: Garment | None = None  # character.garment, as the file has it (read with the body, turned with it)
    garment_skin: SkinWeights | None = None  # its own weights on the pose space; None: not skinned

    def describe(self) -> list[str]:
        """Lines for the run's header: the map used, held joints, collider fits."""
        if self.imported is None:
            return []
        imp = self.imported
        lines = [f"character: {len(imp.retarget.joint_names)} joints, names mapped by {self.joint_preset!r}; "
                 + (f"{len(imp.character.proxies)} capsules fitted on {len(imp.fits)} bones" if imp.fits else
                  f"{len(imp.character.proxies)} capsules from the file")]
        if imp.held:
            lines.append(f"character: held at the bind pose (no map): {', '.join(imp.held)}")
        if imp.missing:
            lines.append(f"character: pose-space joints the skeleton lacks (held): {', '.join(imp.missing)}")
        lines += [f"character: {n}" for n in imp.notes]
        lines += [f"character collider {f.describe()}" for f in imp.fits if f.poor or f.source != "own"]
        if imp.uncovered:
            lines.append(f"character: NO collider on bones that move the skin (the cloth can pass through them "
                         f"there): {', '.join(f'{b} ({n} vertices)' for b, n in imp.uncovered)}")
        return lines


def load_character(cfg: Config) -> RunCharacter:
    c = cfg.character
    if not c.path:
        return RunCharacter(Character(), None)
    return _load(c.path, c.body, c.garment, c.units, c.up_axis, c.joint_names, tuple(sorted(c.joint_map.items())),
                 c.capsules_per_bone, c.collider_percentile, c.colliders, c.body_mesh, tuple(cfg.poses.joints))


@lru_cache(maxsize=4)
def _load(path: str, body: str, garment: str, units: str, up_axis: str, preset: str, joint_map: tuple, capsules: int,
          percentile: float, colliders: str, body_mesh: str, pose_joints: tuple) -> RunCharacter:
    try:
        asset = read_character(path, units, up_axis)
        mapping, used = resolve_joint_map(asset.joint_names, preset, dict(joint_map), path, asset.parents,
                                          asset.joint_positions)
        asset, note = _upright(asset, mapping, path, units, up_axis)
        imported = import_character(asset, asset.mesh(body, "body", garment), mapping, capsules, percentile,
                                    colliders, body_mesh)
    except (CharacterFileError, JointMapError) as exc:
        raise UserError(str(exc)) from exc
    imported.notes.extend(asset.notes)
    if used == "structure":
        imported.notes.append("joints mapped by the skeleton's shape (no name matched a known map; check it, and "
                              "override with character.joint_map): " + ", ".join(f"{u} = {s}" for u, s in
                                                                                  mapping.items()))
    if note:
        imported.notes.append(note)
    needed = [j for j in pose_joints if j in imported.missing]
    if needed:
        raise UserError(f"{path}: poses.joints needs {', '.join(needed)}, which no joint of the skeleton maps to "
                        f"(map {used!r}); add them to character.joint_map or drop them from poses.joints")
    if not garment:
        return RunCharacter(imported.character, imported, used)
    try:
        mesh = asset.mesh(garment, "garment")  # import_character turned it with the body
    except CharacterFileError as exc:
        raise UserError(str(exc)) from exc
    return RunCharacter(imported.character, imported, used, *_welded_garment(path, mesh, imported))


def _upright(asset, mapping: dict, path: str, units: str, up_axis: str) -> tuple:
    """(asset, note): a body that does not stand upright in its bind pose is read again with the other up axis
    when `character.up_axis` is auto and that stands it up (said in the note); otherwise one line naming the key
    (a lying body once passed to the garment checks, which blamed garment.units)."""
    tilt = bind_tilt_deg(asset, mapping)
    if tilt is None or tilt <= UPRIGHT_DEG:
        return asset, ""
    other = "Z" if asset.up_axis == "Y" else "Y"
    if up_axis == "auto":
        alt = read_character(path, units, other)
        alt_tilt = bind_tilt_deg(alt, mapping)
        if alt_tilt is not None and alt_tilt <= UPRIGHT_DEG:
            return alt, (f"up axis {other} detected from the bind pose: with {asset.up_axis} up the body would "
                         f"lie {tilt:.0f} deg off upright")
    raise UserError(f"{path}: the body is not upright in its bind pose: pelvis-to-head {tilt:.0f} deg off +Y with "
                    f"{asset.up_axis} up (a standing body: at most {UPRIGHT_DEG:g} deg); set character.up_axis = "
                    f"{other}")


def _welded_garment(path: str, mesh, imported: ImportedCharacter) -> tuple[Garment, SkinWeights | None]:
    """The garment mesh as a Garment (seams welded for the simulation, the file's order kept in source_index) and
    its skin weights collapsed onto the pose space (None when the mesh is not skinned: computed as for any)."""
    from scipy.spatial import cKDTree

    try:
        v, f, notes = validate_and_repair(mesh.vertices, mesh.faces, path)
    except GarmentError as exc:
        raise UserError(str(exc)) from exc
    # every file vertex is the simulated vertex at its place: seams welded, order kept for the outputs
    dist, source_index = cKDTree(v).query(mesh.vertices)
    used = np.zeros(len(mesh.vertices), dtype=bool)
    used[mesh.faces.ravel()] = True
    extent = float(np.linalg.norm(v.max(0) - v.min(0)))
    if np.any(dist[used] > 1e-6 * extent):
        raise UserError(f"{path}: garment mesh {mesh.name!r}: the repair moved vertices ({'; '.join(notes)}); "
                        f"repair it in the DCC tool")
    if len(v) != len(mesh.vertices):
        notes = notes + [f"simulated as {len(v)} vertices; the outputs keep the file's {len(mesh.vertices)} in "
                         f"its order"]
    garment = Garment(mesh.name, v, f, path, notes, source_index.astype(np.int64), mesh.faces.copy())
    if mesh.joints is None:
        return garment, None
    idx, w = imported.collapse_weights(mesh)
    first = np.full(len(v), -1)
    first[source_index[::-1]] = np.arange(len(source_index))[::-1]  # one file vertex per welded vertex
    return garment, SkinWeights(idx[first], w[first])


def character_garment(cfg: Config, run: RunCharacter) -> tuple[Garment, SkinWeights | None]:
    """The garment of `character.garment` and its own skin weights (read once, with the character)."""
    if run.garment is None:
        raise UserError(f"{cfg.source}: character.garment names no mesh of a character file")
    return run.garment, run.garment_skin


def transfer_weights(skin: SkinWeights, source: np.ndarray, target: np.ndarray) -> SkinWeights:
    """Weights for `target` vertices from the nearest `source` vertex (a preview remesh of a skinned garment)."""
    from scipy.spatial import cKDTree

    _, near = cKDTree(source).query(target)
    return SkinWeights(skin.indices[near], skin.weights[near])
