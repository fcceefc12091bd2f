"""A dataset run's inputs, each checked with one clear error: the device, the garment as authored, and the pose
sets (random, repeat, eval). No physics engine is started here, so `clothgen poses` and the plan's checks stay
light; pipeline.dataset.run settles what these return."""

from __future__ import annotations

import dataclasses
import logging
import os

import numpy as np

from poses.poseset import PoseSet
from poses.sampler import sample_poses
from sim.character import Character
from sim.garment import Garment, GarmentError, load_garment, remesh_isotropic
from sim.placement import clearing_scale, garment_fit, on_body, search_offset

from pipeline.config import Config
from pipeline.dataset.character import character_garment, load_character
from pipeline.errors import UserError

log = logging.getLogger(__name__)


def resolve_device(requested: str) -> str:
    import warp as wp

    from sim import quiet_warp

    quiet_warp()
    if requested == "auto":
        return "cuda" if wp.is_cuda_available() else "cpu"
    if requested.startswith("cuda"):
        if not wp.is_cuda_available():
            raise UserError(f"--device {requested}: no CUDA device is available on this machine")
        return requested
    if requested == "cpu":
        return "cpu"
    raise UserError(f"run.device: unknown device {requested!r} (use auto, cpu, cuda or cuda:N)")


AUTO_ROUNDS = 3  # garment.offset = auto: searches, each from the last one's best place


def load_authored_garment(cfg: Config, preview_edge_cm: float = 0.0) -> Garment:
    """The config's garment as loaded (units, up axis, scale and offset applied; `garment.offset = "auto"`: the
    smallest translation that clears the body, noted in the garment's notes), or its isotropic remesh with edges
    of `preview_edge_cm`; the one loader every command and bench stage uses. With `character.garment` it is that
    mesh of the character file, as it is there."""
    if cfg.character.garment:
        authored, _ = character_garment(cfg, load_character(cfg))
        try:
            return remesh_isotropic(authored, preview_edge_cm) if preview_edge_cm > 0 else authored
        except GarmentError as exc:
            raise UserError(str(exc)) from exc
    g = cfg.garment
    auto = g.offset == "auto"
    try:
        authored = load_garment(g.path, prim=g.prim or None, units=g.units, up_axis=g.up_axis,
                                offset=(0.0, 0.0, 0.0) if auto else tuple(g.offset), scale=g.scale)
        if auto:
            character = load_character(cfg).character
            found = search_offset(character, authored.vertices)
            t, tried = found.offset, found.tried
            for _ in range(AUTO_ROUNDS - 1):  # a clear place past the grid's reach: search again from the best
                if found.clear:
                    break
                found = search_offset(character, authored.vertices + t)
                t, tried = t + found.offset, tried + found.tried
            fit = found.fit
            found = dataclasses.replace(found, offset=t, tried=tried)
            note = (f"garment.offset = auto: moved by [{t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f}] cm, the best of "
                    f"{found.searched()} ({100 * fit.inside_fraction:.1f} % of vertices inside the body now, deepest "
                    f"{fit.max_depth_cm:.2f} cm; median gap {fit.median_gap_cm:.1f} cm)")
            authored = dataclasses.replace(authored, vertices=authored.vertices + t, notes=authored.notes + [note],
                                           auto_offset_cm=np.asarray(t, dtype=np.float64))
        return remesh_isotropic(authored, preview_edge_cm) if preview_edge_cm > 0 else authored
    except GarmentError as exc:
        raise UserError(str(exc)) from exc


def material_warnings(cfg: Config) -> list[str]:
    """Settings outside the stable region of docs/benchmarks/stability.md, which still run."""
    out = []
    if cfg.material.stretch_stiffness > cfg.contact.stiffness:
        out.append(f"material.stretch_stiffness ({cfg.material.stretch_stiffness:g}) is above contact.stiffness "
                   f"({cfg.contact.stiffness:g}): the cloth will push into the body (penetration failures); raise "
                   f"contact.stiffness to at least the stretch stiffness")
    return out


def check_fit(character: Character, garment: Garment, offset=(0.0, 0.0, 0.0), max_inside: float = 0.10,
              max_depth_cm: float = 3.0) -> None:
    """The garment must sit on the character in the bind pose: not metres away, not deep inside (at most
    `max_inside` of its vertices, none deeper than `max_depth_cm`: garment.max_inside_fraction / _depth_cm). When
    it does not, say which body parts it cuts and what offset (or scale) would place it (`offset`: the one it was
    loaded with)."""
    fit = garment_fit(character, garment.vertices)
    far = not on_body(fit)
    if not far and _accepted(fit, max_inside, max_depth_cm):
        if fit.inside_fraction > 0:
            log.warning("%s: %.1f %% of the garment starts inside the body (%s); the rest drape pushes it out",
                        garment.source, 100 * fit.inside_fraction, fit.describe())
        return
    if far:
        problem = (f"the garment does not sit on the character (median distance {fit.median_gap_cm:.1f} cm from "
                   f"the body in the bind pose" + ("" if fit.centred else ", its centre outside the body's bounds")
                   + ")")
    else:
        problem = (f"the garment starts inside the body ({100 * fit.inside_fraction:.0f} % of its vertices, "
                   f"deepest {fit.max_depth_cm:.1f} cm; garment.max_inside_fraction = {max_inside:g}, "
                   f"garment.max_inside_depth_cm = {max_depth_cm:g}): it cuts {fit.describe()}")
    hint = _placement_hint(character, garment, offset, max_inside, max_depth_cm)
    raise UserError(f"{garment.source}: {problem}; {hint}")


def _accepted(fit, max_inside: float, max_depth_cm: float) -> bool:
    return fit.inside_fraction <= max_inside and fit.max_depth_cm <= max_depth_cm


def _offset_text(base: np.ndarray, t: np.ndarray) -> str:
    return "[" + ", ".join(f"{c:.1f}".replace("-0.0", "0.0") for c in base + t) + "]"


def _placement_hint(character: Character, garment: Garment, offset, max_inside: float, max_depth_cm: float) -> str:
    """What would place the garment: a translation that clears the body; else a scale that does; else the best
    translation found when the placement check accepts it; else what was searched."""
    if offset == "auto":  # the garment is where the search left it: name the offset from where the file put it
        base = np.zeros(3) if garment.auto_offset_cm is None else garment.auto_offset_cm
    else:
        base = np.asarray(offset, dtype=np.float64)
    found = search_offset(character, garment.vertices)
    if found.clear:
        return (f"garment.offset = {_offset_text(base, found.offset)} would clear it (or garment.offset = \"auto\"); "
                f"also check garment.units and garment.up_axis")
    scaled = clearing_scale(character, garment.vertices)
    if scaled is not None:
        return (f"no translation clears it, the garment is small for the character: garment.scale = {scaled[0]:g} "
                f"with garment.offset = {_offset_text(base, scaled[1].offset)} would (the built-in mannequin's "
                f"measures: README, Conventions); also check garment.units")
    fit = found.fit
    if on_body(fit) and _accepted(fit, max_inside, max_depth_cm):
        return (f"no translation or scale up to 1.3 clears it, but garment.offset = {_offset_text(base, found.offset)} "
                f"leaves {100 * fit.inside_fraction:.1f} % of it inside, at most {fit.max_depth_cm:.1f} cm deep, "
                f"which the check accepts (the rest drape pushes it out)")
    return (f"nothing found places it: {found.searched()} and scales up to 1.3 (the best leaves "
            f"{100 * fit.inside_fraction:.0f} % inside, {fit.max_depth_cm:.1f} cm deep): check garment.units, "
            f"garment.up_axis, garment.scale (a garment made for a body of another size) and the mesh")


def repeat_pose_set(random: PoseSet, count: int, first: int = 0) -> PoseSet | None:
    """The first `count` poses of the random set from row `first` on, in reverse order, settled again as the set
    `repeat` (None for 0). `first` > 0 with a predicted start (settle.start): the first poses it can predict, so
    the repeat measures the path the run's other poses take, not the seed poses' transition.
    Reversed, each lands in another world slot than the first time (on the CPU always, when the batch size and
    the count are even),
    so the two results differ by the path noise alone (docs/benchmarks/equilibria_cpu.md: on the CPU the slot is
    what changes the path). The first ones, not a spread: the random poses are independent draws, and a run cut
    short has settled the first ones (an H100 run stopped at 504 of 5000 paired 3 of 32 spread repeats).
    `random_index` pairs each with its original."""
    count = min(count, len(random) - first)
    if count <= 0:
        return None
    idx = np.arange(first, first + count, dtype=np.int64)[::-1].copy()
    return PoseSet(rotations=random.rotations[idx], joint_names=random.joint_names, seed=random.seed,
                   source="repeat:random", meta={"of": "random"}, per_pose={"random_index": idx})


def eval_pose_set(cfg: Config, character: Character) -> PoseSet:
    """`poses.eval_count` evenly spaced frames of `poses.eval_file` (frames whose body intersects itself are left
    out and counted): the `eval` set, an animation no keyframe came from."""
    from poses.animation import AnimationError, load_animation

    path = cfg.poses.eval_file
    try:
        anim = load_animation(path, cfg.knn.up_axis, cfg.knn.keep_heading, cfg.knn.bvh_joint_map,
                              "knn.up_axis")
    except AnimationError as exc:
        raise UserError(str(exc)) from exc
    pen = character.self_penetration(anim.rotations, character.proxy_pairs_to_check())
    usable = np.flatnonzero(pen <= cfg.poses.self_intersection_tol_cm)
    if len(usable) == 0:
        raise UserError(f"{path}: every frame has the body intersecting itself; no eval set")
    pick = usable[np.unique(np.linspace(0, len(usable) - 1, min(cfg.poses.eval_count, len(usable))).round()
                            .astype(np.int64))]
    return PoseSet(rotations=anim.rotations[pick], source="eval:animation",
                   meta={"frames_total": len(anim.rotations), "rejected": int(len(anim.rotations) - len(usable)),
                         "drawn": len(anim.rotations)},
                   per_pose={"frame_index": pick}, source_files=(path,))


def describe_pose_set(ps: PoseSet) -> str:
    """The run header's line for a pose set: how many, where from (for random poses: which distribution and
    selection, so a remix or a greedy pick is not mistaken for uniform draws), how many were rejected."""
    how = []
    if ps.meta.get("distribution") == "remix":
        how.append("remix of " + ", ".join(os.path.basename(f) for f in ps.source_files))
    elif ps.meta.get("distribution"):
        how.append(str(ps.meta["distribution"]))
    if ps.meta.get("selection") == "most_different":
        how.append(f"the {len(ps)} most different of {ps.meta['pool']}")
    text = f"{len(ps)} poses from {ps.source}" + (f" ({'; '.join(how)})" if how else "")
    if "rejected" in ps.meta:
        text += f" ({ps.meta['rejected']} of {ps.meta['drawn']} drawn rejected for body self-intersection)"
    return text


def sample_pose_set(cfg: Config, count: int, character: Character) -> PoseSet:
    """The random set from the config's [poses] section, without body self-intersections: drawn within the limits
    (uniform / gaussian) or remixed from animations per bone group, then optionally thinned from a pool of
    `candidates` x count to the `count` most different (poses.selection)."""
    from poses.animation import AnimationError, load_animation
    from poses.keyframes import rotation_features, standardise
    from poses.selection import most_different, remix

    p = cfg.poses
    pairs = character.proxy_pairs_to_check()
    reject = lambda q: character.self_penetration(q, pairs) > p.self_intersection_tol_cm
    pool = count * p.candidates if p.selection == "most_different" else count
    try:
        if p.distribution == "remix":
            frames = []
            for path in p.remix_files:
                try:
                    frames.append(load_animation(path, cfg.knn.up_axis, cfg.knn.keep_heading,
                                                 cfg.knn.bvh_joint_map, "knn.up_axis").rotations)
                except AnimationError as exc:
                    raise UserError(str(exc)) from exc
            q, rejected = remix(np.concatenate(frames), pool, p.seed, reject=reject)
            ps = PoseSet(q, seed=p.seed, source="random", source_files=tuple(p.remix_files),
                         meta={"distribution": "remix", "joints": list(p.joints), "drawn": pool + rejected,
                               "rejected": rejected})
        else:
            ps, _ = sample_poses(pool, p.seed, p.joints, character.bind_rotations, p.distribution, p.sigma,
                                 reject=reject)
    except ValueError as exc:
        raise UserError(f"{cfg.source}: {exc}") from exc
    if p.selection == "most_different":
        pick = np.sort(most_different(standardise(rotation_features(ps.rotations, list(p.joints))), count, p.seed))
        ps = PoseSet(ps.rotations[pick], seed=p.seed, source=ps.source, source_files=ps.source_files,
                     meta={**ps.meta, "selection": "most_different", "pool": pool})
    return ps
