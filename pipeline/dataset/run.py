"""`clothgen dataset`: garment + character + poses -> rest drape -> batched settle -> HDF5 (+ USD) cache.

Validates every input before writing anything; writes the HDF5 cache resumably (see cache_hdf5); ends with a summary.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from poses.poseset import PoseSet, PoseSetError, load_pose_set
from sim.character import Character
from sim.drape import DrapeError, drape_problem, settle_rest_drape
from sim.garment import Garment, GarmentError, mesh_quality, remesh_isotropic, resolve_path
from sim.planner import plan_scene
from sim.embedding import SurfaceEmbedding
from sim.pose_settler import CoarseStage, SettleJob
from sim.sim_mesh import DeliveredMesh, carried_rest_drape
from sim.scene import contact_result_keys
from sim.settings import settle_result_keys
from sim.settle import ContactCapacityError
from sim.skinning import SkinWeights, compute_skin_weights
from sim.stream_stats import InterruptedStream, StreamStats
from sim.warm_start import StartPredictor

from pipeline.caches.hdf5 import (SCHEMA_VERSION, CacheError, CacheReader, CacheWriter, SimulationMesh,
                                   StaticData, character_of, file_order, finished_fingerprint, read_static,
                                   shard_mask)
from pipeline.caches.usd import proxy_segment_reader, write_usd_cache
from pipeline.caches.validate import usd_paths
from pipeline.config import Config, shard_of
from pipeline.errors import UserError
from pipeline.outputs import check_output_dir, check_output_file
from pipeline.progress import progress_bar
from pipeline.dataset.character import RunCharacter, character_garment, load_character, transfer_weights
from pipeline.dataset.inputs import (check_fit, describe_pose_set, eval_pose_set, load_authored_garment,
                                     material_warnings, repeat_pose_set, resolve_device, sample_pose_set)
from pipeline.dataset.settle_pool import settle_poses
from pipeline.dataset.summary import format_summary, summarize_status
from pipeline.versions import package_versions

log = logging.getLogger(__name__)

PREVIEW_COARSER = 1.25  # the preview remeshes a garment only when its edges would grow by this factor at least


@dataclass
class Plan:
    """What a run will do, resolved from the config and the machine."""

    device: str
    mode: str  # preview or production
    garment: Garment  # the mesh simulated: the authored one, or its remesh (garment.sim_edge_cm, the preview)
    authored: Garment  # the garment as loaded: every output is on it
    sets: dict[str, PoseSet]
    batch_size: int
    workers: int
    continuous: bool  # refill finished worlds (GPU) rather than fixed batches (CPU: exact resume)
    h5_path: str
    usd_path: str
    shard: tuple[int, int] = (0, 1)  # (i, N): this run settles the batches k with k % N == i
    character: RunCharacter = field(default_factory=lambda: RunCharacter(Character(), None))
    garment_skin: SkinWeights | None = None  # the garment's own weights (character.garment), on `authored`
    sim_edge_cm: float = 0.0  # the remesh's edge length; 0: the authored mesh is simulated

    @property
    def remeshed(self) -> bool:
        return self.garment is not self.authored


def check_dataset_outputs(cfg: Config, set_names: tuple[str, ...] = ("random", "keyframes", "eval", "repeat")
                          ) -> None:
    """Every file the run will write can be written: checked before any input is loaded or pose settled."""
    out = cfg.output
    check_output_dir(out.dir, "output folder (output.dir)")
    base = os.path.join(out.dir, out.name)
    h5 = base + shard_suffix(shard_of(cfg)) + ".h5"
    check_output_file(h5, "HDF5 cache")
    check_output_file(h5 + ".partial", "partial HDF5 cache")
    if not cfg.poses.file:
        check_output_file(base + "_poses.npz", "pose set")
    if out.usd and not cfg.run.shard:
        for name in set_names:
            check_output_file(base + (".usdc" if name == "random" else f"_{name}.usdc"), "USD cache")


def plan_run(cfg: Config, knn_file: str | None = None) -> Plan:
    """Load and check every input; nothing is written."""
    check_dataset_outputs(cfg)
    device = resolve_device(cfg.run.device)
    mode = cfg.run.mode if cfg.run.mode != "auto" else ("preview" if device == "cpu" else "production")
    run_character = load_character(cfg)
    character = run_character.character
    authored = load_authored_garment(cfg)
    sim_edge = cfg.garment.preview_edge_cm if mode == "preview" else cfg.garment.sim_edge_cm
    median_edge = mesh_quality(authored.vertices, authored.faces)["edge_median"]
    if mode == "preview" and sim_edge < PREVIEW_COARSER * median_edge:
        sim_edge = 0.0  # a garment as coarse as the preview's mesh is previewed as it is
    try:
        garment = remesh_isotropic(authored, sim_edge) if sim_edge > 0 else authored
    except GarmentError as exc:
        raise UserError(str(exc)) from exc
    garment_skin = None
    if cfg.character.garment:
        _, garment_skin = character_garment(cfg, run_character)
    check_fit(character, garment, cfg.garment.offset, cfg.garment.max_inside_fraction,
              cfg.garment.max_inside_depth_cm)
    for w in material_warnings(cfg):
        log.warning("%s: %s", cfg.source, w)
    sets: dict[str, PoseSet] = {}
    if cfg.poses.file:
        try:
            sets["random"] = load_pose_set(cfg.poses.file)
        except PoseSetError as exc:
            raise UserError(str(exc)) from exc
    else:
        count = cfg.poses.preview_count if mode == "preview" else cfg.poses.count
        sets["random"] = sample_pose_set(cfg, count, character)
    seeds = cfg.settle.predict_from if cfg.settle.start == "predicted" else 0
    repeat = repeat_pose_set(sets["random"], cfg.poses.preview_repeat_count if mode == "preview"
                             else cfg.poses.repeat_count, seeds if len(sets["random"]) > seeds else 0)
    if repeat is not None:
        sets["repeat"] = repeat
    if knn_file:
        try:
            sets["keyframes"] = load_pose_set(knn_file)
        except PoseSetError as exc:
            raise UserError(str(exc)) from exc
    if cfg.poses.eval_file:
        sets["eval"] = eval_pose_set(cfg, character)
    n_max = max(len(s) for s in sets.values())
    cuda = device.startswith("cuda")
    batch = cfg.run.batch_size or (512 if cuda else 4)
    batch = max(1, min(batch, n_max))
    n_batches = sum(-(-len(s) // batch) for s in sets.values())
    workers = 1 if cuda else max(1, min(cfg.run.workers or (os.cpu_count() or 1), n_batches))
    out = cfg.output
    continuous = cuda if cfg.run.continuous == "auto" else cfg.run.continuous == "on"
    shard = shard_of(cfg)
    return Plan(device, mode, garment, authored, sets, batch, workers, continuous,
                os.path.join(out.dir, out.name + shard_suffix(shard) + ".h5"),
                os.path.join(out.dir, out.name + ".usdc"), shard, run_character, garment_skin, sim_edge)


def shard_suffix(shard: tuple[int, int]) -> str:
    return "" if shard[1] == 1 else f".shard-{shard[0]}-of-{shard[1]}"


def fingerprint(cfg: Config, plan: Plan) -> str:
    """What a cache depends on: the config, mode, device kind, batching, the garment file, the poses and the
    version. The shard is not in it (`clothgen merge` joins caches of the same fingerprint); the writer adds it.
    Nor is the contact capacity: it sizes buffers, not results, and raising it is how a stopped run resumes; nor
    the sweep's launch shape (settle.sweep_*), which gives the same bits."""
    h = hashlib.sha256()
    d = cfg.to_dict()
    d["run"] = {**d["run"], "shard": ""}
    d["contact"] = contact_result_keys(d["contact"])
    d["settle"] = settle_result_keys(d["settle"])
    h.update(json.dumps(d, sort_keys=True).encode())
    h.update(json.dumps([plan.mode, plan.device.split(":")[0], plan.batch_size]).encode())
    path = resolve_path(cfg.garment.path)
    with open(path, "rb") as fh:
        h.update(hashlib.sha256(fh.read()).digest())
    for name, ps in sorted(plan.sets.items()):
        h.update(name.encode())
        h.update(np.ascontiguousarray(ps.rotations).tobytes())
    h.update(package_versions()["clothgen"].encode())
    h.update(str(SCHEMA_VERSION).encode())  # a .partial of another cache layout is not resumed into
    return h.hexdigest()


def rest_drape(cfg: Config, garment: Garment, character: Character, device: str) -> tuple[np.ndarray, dict]:
    """The rest drape of `garment` with the config's material, contact, settle and drape sections (sim.drape)."""
    try:
        return settle_rest_drape(garment, character, cfg.material, cfg.contact, cfg.settle, cfg.drape, device,
                                 package_versions())
    except DrapeError as exc:
        raise UserError(str(exc)) from exc


def check_drape(cfg: Config, garment: Garment, status: dict) -> None:
    """Stop the run when the rest drape, the base of every delta, is not at rest on the body where it was put."""
    error, warning = drape_problem(garment, status, cfg.quality)
    if error:
        raise UserError(error)
    if warning:
        log.warning("%s", warning)


def run_dataset(cfg: Config, knn_file: str | None = None, show_progress: bool = True, out=None,
                on_poses: Callable[[int], None] | None = None, restart: bool = False) -> dict:
    """Generate the dataset; returns the summary dict (also printed). A failed write (disk full) stops the run
    with one clear line; the .partial cache keeps every pose written and the same command resumes it.
    `on_poses(n)`: n more poses written (a distributed driver aggregates progress with it). `restart`: a .partial
    of another run is deleted (otherwise: an error that names it)."""
    out = out or sys.stdout  # looked up per call: the caller may have replaced sys.stdout since import
    try:
        return _run_dataset(cfg, knn_file, show_progress, out, on_poses, restart)
    except CacheError as exc:
        raise UserError(str(exc)) from exc
    except ContactCapacityError as exc:
        raise UserError(f"{cfg.source}: {exc}. The finished poses are kept in the .partial cache: the same command "
                        f"with the larger value resumes it") from exc


def _run_dataset(cfg: Config, knn_file: str | None, show_progress: bool, out,
                 on_poses: Callable[[int], None] | None, restart: bool) -> dict:
    t_start = time.perf_counter()
    plan = plan_run(cfg, knn_file)
    character = plan.character.character
    g = plan.garment
    print(f"clothgen dataset: {plan.mode} on {plan.device}; garment {plan.authored.name}: "
          f"{_describe_mesh(plan.authored)}", file=out)
    if plan.remeshed:
        print(f"  simulated on its isotropic remesh at {plan.sim_edge_cm:g} cm: {_describe_mesh(g)}; every output "
              f"is on the garment as authored", file=out)
    for note in plan.authored.notes:
        print(f"  garment: {note}", file=out)
    for line in plan.character.describe():
        print(f"  {line}", file=out)
    if plan.garment_skin is not None:
        print(f"  garment: skin weights from {cfg.character.path}", file=out)
    for name, ps in plan.sets.items():
        print(f"  pose set {name!r}: {describe_pose_set(ps)}", file=out)
    how = "continuous batching" if plan.continuous else f"fixed batches, {plan.workers} worker process(es)"
    print(f"  {plan.batch_size} worlds per model, {how}", file=out)

    fp = fingerprint(cfg, plan)
    if plan.shard[1] > 1:
        print(f"  shard {plan.shard[0]}/{plan.shard[1]}: batches k with k % {plan.shard[1]} == {plan.shard[0]} "
              f"(join the shards with clothgen merge)", file=out)
    attrs = {"config": cfg.to_dict(), "config_source": cfg.source, "seed": cfg.poses.seed, "mode": plan.mode,
             "device": plan.device, "versions": package_versions(), "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
             "units": "cm", "up_axis": "Y", "merge_key": fp, "shard": list(plan.shard),
             "batch_size": plan.batch_size}
    cache_fp = hashlib.sha256(f"{fp}{plan.shard}".encode()).hexdigest()
    if not restart and finished_fingerprint(plan.h5_path) == cache_fp:  # this very run finished before
        print(f"  {plan.h5_path} is finished with these settings: nothing to settle (--restart settles it again)",
              file=out)
        return _outputs_and_summary(cfg, plan, plan.h5_path, show_progress, t_start, out, finished_before=True)
    # before the cache is opened: a bad coarse_edge_cm stops the run with nothing written
    if cfg.settle.start == "predicted" and (cfg.settle.coarse_edge_cm > 0 or plan.shard[1] > 1):
        raise UserError(f"{cfg.source}: settle.start = 'predicted' fits its start on the run's own seed poses: it "
                        f"does not combine with settle.coarse_edge_cm or shards (one run settles every pose)")
    coarse = coarse_stage(cfg, g, character, plan, out) if cfg.settle.coarse_edge_cm > 0 else None
    writer = CacheWriter(plan.h5_path, cache_fp, attrs, restart=restart)
    if writer.extended:
        print(f"  note: {writer.partial} was cut short by a refused write (a full disk?): extended to the end HDF5 "
              f"had allocated", file=out)
    if writer.set_aside:
        print(f"  note: {writer.partial} was unreadable (a crash mid-write?): moved to {writer.set_aside}, "
              f"starting over", file=out)
    try:
        if writer.resumed:
            with_static = read_static(writer.file)
            drape_status = with_static.drape_status
            scene = json.loads(writer.file["garment"].attrs["scene_plan"])
            print(f"  resuming {writer.partial}", file=out)
            if writer.redone:
                print(f"  note: {writer.redone} pose{'s' if writer.redone != 1 else ''} marked done did not read "
                      f"back (lost to a full disk?): settled again", file=out)
        else:
            rest, drape_status = rest_drape(cfg, g, character, plan.device)
            check_drape(cfg, g, drape_status)
            skin = _simulation_skin(plan, rest, character)
            scene = _plan_scene(cfg, character, rest, g, skin, plan)
            writer.write_static(_static_data(plan, rest, drape_status, character, skin, scene["proxies"]))
            writer.file["garment"].attrs["scene_plan"] = json.dumps(scene)
            writer.file.flush()
            # settle from what the file holds (float32), exactly as a resumed run will: deltas bit-identical
            with_static = read_static(writer.file)
        for r in scene["reasons"]:
            print(f"  scene: {r}", file=out)
        sim = with_static.simulation
        rest = with_static.rest_vertices if sim is None else sim.rest_vertices
        gap = character.proxy_sdf(rest)
        print(f"  rest drape: {'converged' if drape_status['converged'] else 'NOT converged'} in "
              f"{drape_status['frames']} frames; body gap median {np.median(gap):.2f} cm, min {gap.min():.2f} cm",
              file=out)
        if sim is not None:
            off = np.linalg.norm(np.atleast_2d(sim.embedding_offsets.T).T, axis=1)
            print(f"  delivered on the authored mesh: offsets from the simulated surface median {np.median(off):.2f} "
                  f"cm, max {off.max():.2f} cm; {sim.rest_projected} rest-drape vertices projected out of the body "
                  f"(deepest {sim.rest_projected_depth_cm:.2f} cm)", file=out)
        settle = dataclasses.replace(cfg.settle, self_contact=bool(scene["self_contact"]))
        proxies = np.asarray(scene["proxies"], dtype=np.int64)
        if sim is None:
            job = SettleJob(g.vertices, g.faces, rest, with_static.skin_indices, with_static.skin_weights, proxies,
                            cfg.material, cfg.contact, settle, cfg.quality, plan.device, plan.batch_size,
                            cfg.stability, character, coarse)
        else:
            delivered = DeliveredMesh(
                SurfaceEmbedding(sim.embedding_faces, sim.embedding_weights, sim.embedding_offsets, sim.faces),
                with_static.authored_vertices, with_static.faces, with_static.rest_vertices,
                SkinWeights(with_static.skin_indices, with_static.skin_weights))
            job = SettleJob(g.vertices, g.faces, rest, sim.skin_indices, sim.skin_weights, proxies, cfg.material,
                            cfg.contact, settle, cfg.quality, plan.device, plan.batch_size, cfg.stability,
                            character, coarse, delivered)
        writer.set_attrs({"startup_s": time.perf_counter() - t_start})
        for name, ps in plan.sets.items():
            writer.create_set(name, ps.rotations, {"source": ps.source, "seed": -1 if ps.seed is None else ps.seed,
                                                   "meta": ps.meta, "source_files": list(ps.source_files)},
                              ps.per_pose)
        _settle_sets(writer, plan.sets, job, plan, show_progress, on_poses, out)
        writer.set_attrs({"wall_s": time.perf_counter() - t_start})
        h5 = writer.finish()
    finally:
        writer.close()
    return _outputs_and_summary(cfg, plan, h5, show_progress, t_start, out)


def _outputs_and_summary(cfg: Config, plan: Plan, h5: str, show_progress: bool, t_start: float, out,
                         finished_before: bool = False) -> dict:
    """The pose set and USD caches beside a finished cache, then the summary (printed and returned).
    `finished_before`: the cache was there already; its USD caches are written again only if one is missing."""
    paths = [h5]
    if not cfg.poses.file:
        pose_path = os.path.join(cfg.output.dir, cfg.output.name + "_poses.npz")
        plan.sets["random"].save(pose_path)
        paths.append(pose_path)
    if cfg.output.usd and plan.shard[1] == 1:
        usd = list(usd_paths(h5, list(plan.sets)).values())
        if finished_before and all(os.path.isfile(u) for u in usd):
            paths += usd  # a 5000-pose USD cache takes a while to write: not again for nothing
        else:
            paths += write_usd_caches(h5, plan.usd_path, show_progress)
    summary = summarize_status(h5)
    summary["outputs"] = paths
    summary["wall_s"] = time.perf_counter() - t_start
    print(format_summary(summary), file=out)
    return summary


def coarse_stage(cfg: Config, g: Garment, character: Character, plan: Plan, out=sys.stdout) -> CoarseStage:
    """settle.coarse_edge_cm: the coarse remesh every pose settles on first, its rest drape, and the garment
    embedded in it; on a GPU the coarse model gets 4x the worlds (its worlds are smaller)."""
    edge = cfg.settle.coarse_edge_cm
    median = mesh_quality(g.vertices, g.faces)["edge_median"]
    if edge <= 1.5 * median:  # checked before remeshing: a fine remesh of a full garment takes minutes
        raise UserError(f"settle.coarse_edge_cm = {edge:g} is not coarser than the garment (median edge "
                        f"{median:.2f} cm): choose at least {1.5 * median:.2g} cm, or 0 to settle at full "
                        f"resolution")
    coarse = load_authored_garment(cfg, edge)
    if len(coarse.vertices) >= len(g.vertices):
        raise UserError(f"settle.coarse_edge_cm = {edge:g} gives {len(coarse.vertices)} vertices, not fewer than the "
                        f"garment's {len(g.vertices)}: choose a longer edge, or 0 to settle at full resolution")
    rest, status = rest_drape(cfg, coarse, character, plan.device)
    check_drape(cfg, coarse, status)
    worlds = plan.batch_size * (4 if plan.device.startswith("cuda") else 1)
    print(f"  coarse-to-fine: every pose first on a {len(coarse.vertices)}-vertex remesh ({edge:g} cm edges, "
          f"{worlds} worlds; its rest drape {'converged' if status['converged'] else 'NOT converged'} in "
          f"{status['frames']} frames), then finished at full resolution", file=out)
    return CoarseStage(coarse.vertices, coarse.faces, rest,
                       SurfaceEmbedding.fit(g.vertices, coarse.vertices, coarse.faces), worlds)


def _plan_scene(cfg: Config, character: Character, rest: np.ndarray, g: Garment, skin, plan: Plan) -> dict:
    """The minimal scene (sim.planner), as a JSON-able record kept in the cache."""
    if not cfg.scene.plan:
        return {"proxies": list(range(len(character.proxies))), "self_contact": cfg.settle.self_contact,
                "reasons": ["scene planner off (scene.plan = false): all body capsules simulated"]}
    rots = np.concatenate([ps.rotations for ps in plan.sets.values()])
    sp = plan_scene(character, rest, g.faces, skin, rots, cfg.scene.reach_cm, cfg.settle.self_contact,
                    cfg.material.particle_radius)
    return {"proxies": sp.proxy_indices.tolist(), "self_contact": sp.self_contact, "reasons": sp.reasons}


def _describe_mesh(g: Garment) -> str:
    q = mesh_quality(g.vertices, g.faces)
    return (f"{int(q['vertices'])} vertices, {int(q['triangles'])} triangles (edges {q['edge_min']:.2f}-"
            f"{q['edge_max']:.2f} cm, min angle {q['angle_min']:.1f} deg)")


def _simulation_skin(plan: Plan, rest: np.ndarray, character: Character) -> SkinWeights:
    """Skin weights of the simulated mesh (rest drape `rest`): the garment's own (character.garment; a remesh
    takes its nearest authored vertex's), or computed from the body."""
    g = plan.garment
    if plan.garment_skin is None:
        return compute_skin_weights(rest, g.faces, character)
    if plan.remeshed:
        return transfer_weights(plan.garment_skin, plan.authored.vertices, g.vertices)
    return plan.garment_skin


def _static_data(plan: Plan, rest: np.ndarray, drape_status: dict, character: Character, skin: SkinWeights,
                 proxies: list[int]) -> StaticData:
    """What the cache holds of the garment and the character. A remeshed run's `/garment` is the authored mesh
    (its rest drape carried from the simulated one's `rest`, its own skin weights) and `/garment/simulation` the
    mesh simulated, with the embedding that carries every pose."""
    bone, a, b, r = character.proxy_arrays()
    used = np.zeros(len(bone), dtype=bool)
    used[np.asarray(proxies, dtype=np.int64)] = True
    g, simulation = plan.garment, None
    if plan.remeshed:
        a_mesh = plan.authored
        emb = SurfaceEmbedding.fit(a_mesh.vertices, g.vertices, g.faces)
        drape, moved, depth = carried_rest_drape(emb, rest, character, np.asarray(proxies, dtype=np.int64))
        simulation = SimulationMesh(plan.sim_edge_cm, g.vertices, g.faces, rest, skin.indices, skin.weights,
                                    emb.faces, emb.weights, emb.offsets, moved, depth)
        skin = plan.garment_skin or compute_skin_weights(drape, a_mesh.faces, character)
        g, rest = a_mesh, drape
    return StaticData(
        garment_name=g.name, garment_source=g.source, rest_vertices=rest, authored_vertices=g.vertices,
        faces=g.faces, skin_indices=skin.indices, skin_weights=skin.weights, joint_names=character.joint_names,
        parents=character.parents, tpose_joints=character.tpose_joints, bind_rotations=character.bind_rotations,
        bind_matrices=character.fk(character.bind_rotations).matrix,
        proxy_names=tuple(c.name for c in character.proxies), proxy_bone=bone, proxy_a=a, proxy_b=b,
        proxy_radius=r, proxy_used=used, drape_status=drape_status, source_index=g.source_index,
        source_faces=g.source_faces, simulation=simulation,
    )


def _seed_split(batches: list, ranges: list[tuple[int, int]]) -> tuple[list, list]:
    """(the seed poses' parts of `batches`, the rest): seeds are the global indices in any [first, end) of
    `ranges`."""
    seed, rest = [], []
    for b, idx, rots in batches:
        m = np.zeros(len(idx), dtype=bool)
        for first, end in ranges:
            m |= (idx >= first) & (idx < end)
        if m.any():
            seed.append((b, idx[m], rots[m]))
        if (~m).any():
            rest.append((b, idx[~m], rots[~m]))
    return seed, rest


def fit_start_predictor(writer: CacheWriter, random: PoseSet, seeds: int) -> StartPredictor:
    """The predicted start's regression (sim.warm_start) on the random set's first `seeds` poses that passed, read
    back from the cache (a resumed run fits the same one)."""
    n = min(seeds, len(random))
    g = writer.file["sets/random"]
    ok = np.flatnonzero(writer.done_mask("random")[:n] & g["status/ok"][:n].astype(bool))
    if len(ok) < 2:
        raise UserError(f"{writer.partial}: settle.start = 'predicted' needs at least 2 of its {n} seed poses "
                        f"(settle.predict_from) to pass, {len(ok)} did")
    return StartPredictor.fit(random.rotations[ok], g["deltas"][ok].astype(np.float64))


def _settle_sets(writer: CacheWriter, sets: dict[str, PoseSet], job: SettleJob, plan: Plan, show_progress: bool,
                 on_poses: Callable[[int], None] | None, out=sys.stdout) -> None:
    """Every set's undone batches (this shard's) in one `settle_poses` call, the smallest set first. Continuous
    batching then streams all sets through the same worlds: settled one set after another, the 64 keyframes and
    the 64 eval frames each cost a whole pose-time with most worlds idle (about 190 s each for the full shirt on an
    H100). Fixed batches never span two sets, so the CPU path's results are those of one set at a time. Poses
    travel with global indices (set offset + row) and are written back to their own set; each set's wall time is
    the run's, shared by pose count. Resumed, the stream settles only the poses not yet written (it once re-settled
    every unfinished batch whole: a resumed GPU run spent its time on poses it had); a fixed batch reruns whole, so
    the CPU's results stay bit-identical to an uninterrupted run's."""
    names = sorted(sets, key=lambda n: (len(sets[n]), n))
    b = plan.batch_size
    starts, batches, todo = [], [], {}
    total = initial = n_batches = base = 0
    for name in names:
        ps = sets[name]
        done = writer.done_mask(name)
        mine = shard_mask(len(ps), b, plan.shard)
        starts.append(base)
        total, initial, todo[name] = total + int(mine.sum()), initial + int(done[mine].sum()), 0
        for i0 in range(0, len(ps), b):
            idx = np.arange(i0, min(len(ps), i0 + b))
            if mine[i0] and not done[idx].all():
                if plan.continuous:  # a stream keeps no batch whole: settle only the poses not yet written
                    idx = idx[~done[idx]]
                initial -= int(done[idx].sum())  # a fixed batch reruns whole: its done poses count again
                batches.append((n_batches, idx + base, ps.rotations[idx]))
                todo[name] += len(idx)
            n_batches += 1
        base += len(ps)
    if not batches:
        return
    if plan.continuous:
        batches = [(0, np.concatenate([x[1] for x in batches]), np.concatenate([x[2] for x in batches]))]
    offsets = np.array(starts)
    t0 = time.perf_counter()
    verdicts: dict[int, bool] = {}  # latest ok per pose: a retry overwrites the first try
    retry_s = dict.fromkeys(names, 0.0)
    with progress_bar(total=total, initial=initial, desc="settle " + "+".join(names), enabled=show_progress) as bar:
        def write(res) -> None:
            which = np.searchsorted(offsets, res.indices, side="right") - 1
            for w in np.unique(which):
                rows = np.flatnonzero(which == w)
                part, name = res.select(rows), names[int(w)]
                retry_s[name] += res.retry_s * len(rows) / len(res.indices)
                writer.write_poses(name, part.indices - offsets[w], part.vertices, part.deltas, part.status,
                                   part.reasons, part.ladder)
            before = len(verdicts)
            verdicts.update(zip(res.indices.tolist(), res.status["ok"].tolist()))
            if on_poses is not None and len(verdicts) > before:  # a retry rewrites poses already counted
                on_poses(len(verdicts) - before)
            n_ok = sum(verdicts.values())
            bar.set_postfix(ok=n_ok, failed=len(verdicts) - n_ok)

        stats = StreamStats()
        if job.settings.start != "predicted":
            try:
                stats += settle_poses(job, batches, plan.workers, plan.continuous, bar.update, write)
            except InterruptedStream as stop:  # the cache records no rate for a run cut short; the line says
                bar.write(f"main settle until interrupted: {stop.stats.describe()}", file=out)
                raise
        else:
            # the seed poses by the transition first; every other pose from the regression fitted on them
            seeds = job.settings.predict_from
            first = int(offsets[names.index("random")])
            ranges = [(first, first + seeds)]
            if "repeat" in sets and sets["repeat"].per_pose["random_index"].max() < seeds:
                # a random set no larger than the seed: the repeat is of seed poses, and takes their path
                r0 = int(offsets[names.index("repeat")])
                ranges.append((r0, r0 + len(sets["repeat"])))
            seed, rest = _seed_split(batches, ranges)
            transition = dataclasses.replace(job.settings, start="transition")
            if seed:
                stats += settle_poses(dataclasses.replace(job, settings=transition), seed, plan.workers,
                                      plan.continuous, bar.update, write)
            if rest:
                predictor = fit_start_predictor(writer, sets["random"], seeds)
                bar.write(f"  predicted start: fitted on {predictor.poses} seed poses", file=out)
                stats += settle_poses(dataclasses.replace(job, start_predictor=predictor), rest, plan.workers,
                                      plan.continuous, bar.update, write)
    wall = time.perf_counter() - t0
    # the frames' counters of every run that finished (a resume adds its own): the summary's stream line
    writer.set_attrs((stats + StreamStats.from_attrs(writer.attrs())).as_attrs())
    for name in names:
        attrs = writer.file[f"sets/{name}"].attrs
        share = todo[name] / sum(todo.values())
        # a run cut short records no time: the poses it settled stay out of the rate (settle_poses) as well
        writer.set_attrs({"settle_wall_s": float(attrs.get("settle_wall_s", 0.0)) + wall * share,
                          "settle_poses": int(attrs.get("settle_poses", 0)) + todo[name],
                          "retry_wall_s": float(attrs.get("retry_wall_s", 0.0)) + retry_s[name]},
                         group=f"sets/{name}")


def write_usd_caches(h5_path: str, usd_path: str, show_progress: bool) -> list[str]:
    """One USD per pose set: <name>.usdc for the random set, <name>_<set>.usdc for others; the body is the
    cache's own character."""
    paths = []
    with CacheReader(h5_path) as cache:
        st = cache.static()
        character = character_of(st)
        used = np.asarray(st.proxy_used, dtype=bool)
        names = [n for n, u in zip(st.proxy_names, used) if u]
        for set_name in cache.set_names:
            path = usd_path if set_name == "random" else usd_path.replace(".usdc", f"_{set_name}.usdc")
            n = cache.num_poses(set_name)
            status = cache.status(set_name)
            seg = proxy_segment_reader(character, lambda i0, i1, s=set_name: cache.rotations(s)[i0:i1])

            def proxies(i0, i1, seg=seg):
                pa, pb = seg(i0, i1)
                return pa[:, used], pb[:, used]

            order = file_order(st)
            with progress_bar(total=n, desc=f"usd {set_name}", enabled=show_progress) as bar:
                write_usd_cache(path, order.faces, order.rest, n,
                                lambda i0, i1, s=set_name: order.vertices(cache.vertices(s, slice(i0, i1))),
                                proxies, names, st.proxy_radius[used], status["ok"], progress=bar.update,
                                attributes={"clothgen:mode": str(cache.attrs().get("mode", "")),
                                            "clothgen:vertex_order": order.kind})
            paths.append(path)
    return paths
