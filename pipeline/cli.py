"""Command line: `clothgen <command>` (also `python -m pipeline <command>`)."""

from __future__ import annotations

import argparse
import logging
import os
import sys

import numpy as np

from pipeline.errors import UserError
from pipeline.outputs import check_output_file
from sim.errors import EngineVersionError
from sim.interrupts import stop_on_sigint

DEFAULT_CONFIG = "configs/tshirt.toml"


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help=f"TOML config (default: {DEFAULT_CONFIG} if present, else built-in "
                                                  "defaults)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override any config value, e.g. --set settle.iterations=10 (repeatable)")
    p.add_argument("--preset", help="settle preset from configs/presets.toml: fast, balanced or accurate (applied "
                                    "before --set)")


def _dataset_parser(sub) -> None:
    p = sub.add_parser("dataset", help="settle the garment on every pose and write the HDF5/USD caches",
                       description="Sample poses (or read a pose set), settle the garment on each with Newton, and "
                                   "write <out>/<name>.h5 and .usdc. On CPU the default is a preview (coarse mesh, "
                                   "few poses); on CUDA the production run.")
    _add_config_args(p)
    p.add_argument("--poses", type=int, help="number of random poses (overrides poses.count / poses.preview_count)")
    p.add_argument("--device", help="auto, cpu, cuda or cuda:N (overrides run.device)")
    p.add_argument("--mode", choices=["auto", "preview", "production"], help="overrides run.mode")
    p.add_argument("--seed", type=int, help="overrides poses.seed")
    p.add_argument("--batch", type=int, help="worlds per batch (overrides run.batch_size)")
    p.add_argument("--workers", type=int, help="CPU worker processes (overrides run.workers)")
    p.add_argument("--out", help="output directory (overrides output.dir)")
    p.add_argument("--name", help="output base name (overrides output.name)")
    p.add_argument("--pose-file", help="pose-set .npz to settle instead of random poses (overrides poses.file)")
    p.add_argument("--knn", help="keyframe pose set (.npz) for the nearest-neighbour part, simulated as set "
                                 "'keyframes'")
    p.add_argument("--no-usd", action="store_true", help="skip the USD cache")
    p.add_argument("--restart", action="store_true", help="start over: delete an unfinished cache (.partial) of "
                                                          "another run, replace a finished cache (once the new one "
                                                          "is complete), instead of stopping with an error")
    p.add_argument("--eval", dest="eval_file", help="an animation whose frames are simulated as set 'eval' (poses "
                                                    "the model never sees in training; overrides poses.eval_file)")
    p.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="local: this machine (default); ray: shards as Ray tasks, then merged (pip install '.[ray]')")
    p.add_argument("--shards", type=int, default=0, help="ray: number of shards (default: one per GPU of the "
                                                         "cluster, or per CPU)")
    p.add_argument("--address", help="ray: the cluster to join (default: start a local one)")
    p.add_argument("--shard", help="i/N: settle only this run's share of the batches (0 <= i < N; overrides "
                                   "run.shard); each shard writes <name>.shard-i-of-N.h5, `clothgen merge` joins them")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def _poses_parser(sub) -> None:
    p = sub.add_parser("poses", help="sample random poses within joint limits and save them as a pose-set .npz",
                       description="Sample poses with the config's [poses] settings (joints, limits, distribution, "
                                   "seed), reject body self-intersections, and save a pose set.")
    _add_config_args(p)
    p.add_argument("--count", type=int, help="number of poses (default: poses.count)")
    p.add_argument("--seed", type=int, help="overrides poses.seed")
    p.add_argument("--out", default="out/poses.npz", help="output .npz (default: out/poses.npz)")


def _knn_parser(sub) -> None:
    p = sub.add_parser("knn-poses", help="pick K diverse keyframes from animations (KMeans) for the nearest-neighbour "
                                         "part",
                       description="Load animations (AMASS/SMPL .npz, pose-set .npz, BVH), cluster their frames on the "
                                   "garment joints' rotations, keep the real frame nearest each centroid, print "
                                   "coverage against evenly spaced and random frames, and save a pose set.")
    _add_config_args(p)
    p.add_argument("anims", nargs="+", metavar="ANIM", help="animation files")
    p.add_argument("--k", type=int, help="number of keyframes (overrides knn.k)")
    p.add_argument("--out", help="output pose set (overrides knn.out, default poses/knn.npz)")
    p.add_argument("--seed", type=int, help="overrides knn.seed")
    p.add_argument("--must-include", help="comma-separated frame indices that must be keyframes")
    p.add_argument("--min-spacing", type=int, help="frames between picked frames of one file")
    p.add_argument("--features", choices=["rotations", "coeffs"], help="cluster on joint rotations (default) or "
                                                                        "a trained model's coefficients")
    p.add_argument("--model", help="trained model for --features coeffs")


def _walk_parser(sub) -> None:
    p = sub.add_parser("walk", help="write a procedural animation (AMASS layout): the walk, or the reach-and-twist "
                                    "motion for an evaluation set")
    p.add_argument("--motion", choices=["walk", "reach"], default="walk",
                   help="walk (the keyframe example) or reach (arms reaching, torso twisting: the eval set)")
    p.add_argument("--out", default="walk.npz")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--fps", type=float, default=30.0)


def _train_parser(sub) -> None:
    p = sub.add_parser("train", help="fit the PCA + kernel ridge (or MLP, or neural morph) + nearest-neighbour model on a cache and "
                                     "report its error",
                       description="Train the ML-Deformer nearest-neighbour model on the cache's random set (PCA basis "
                                   "+ a learner for the pose -> coefficient map: kernel ridge by default, "
                                   "train.learner = mlp for an MLP, neural_morph for an MLP trained with its own "
                                   "morph targets on the vertex error) and keyframe set (nearest-neighbour "
                                   "residuals), "
                                   "evaluate it on held-out poses, save the model (.npz, and .onnx) and write a "
                                   "Markdown report with plots.")
    _add_config_args(p)
    p.add_argument("--data", help="cache to train on (overrides train.data, default out/dataset.h5)")
    p.add_argument("--out", help="model file (overrides train.out, default out/model.npz)")
    p.add_argument("--report", help="report file (overrides train.report)")
    p.add_argument("--components", type=int, help="PCA components (overrides train.n_components; 0: auto)")
    p.add_argument("--learning-curve", metavar="N,N,...", help="instead of one model: fit on the first N training "
                   "poses for each N and report the held-out errors (learning_curve.md beside the report); an N "
                   "above the training poses is left out and the curve ends at all of them")
    p.add_argument("--curve-components", metavar="K,K,...", help="learning curve: PCA sizes (default "
                   "train.n_components)")


def _view_parsers(sub) -> None:
    p = sub.add_parser("view", help="inspect a cache in the browser (local viser server)",
                       description="Serve a local 3D viewer of a cache: settled garment, LBS and model prediction, "
                                   "body, pose slider and player, colour metrics, per-pose status.")
    p.add_argument("--cache", default="out/dataset.h5")
    p.add_argument("--model", help="a trained model (adds its prediction and prediction error)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8080, help="0 picks a free port")
    r = sub.add_parser("render", help="write a PNG contact sheet of poses (no browser or GPU needed)")
    r.add_argument("--cache", default="out/dataset.h5")
    r.add_argument("--model", help="a trained model (for --color error)")
    r.add_argument("--set", dest="set_name", default="random", help="pose set (random, keyframes)")
    r.add_argument("--poses", help="comma-separated pose indices (default: 12 evenly spaced)")
    r.add_argument("--color", default="none", help="none, delta, error, penetration, strain")
    r.add_argument("--vmax", type=float, help="top of the colour range (default per metric)")
    r.add_argument("--cols", type=int, default=4)
    r.add_argument("--out", default="out/contact_sheet.png")
    m = sub.add_parser("merge", help="join the shard caches of `dataset --shard i/N` into one cache (+ USD)",
                       description="Refuses shards of different runs, a missing shard or one given twice.")
    m.add_argument("shards", nargs="+", help="the N shard caches (.h5)")
    m.add_argument("--out", required=True, help="the merged cache (.h5); the USD caches are written beside it")
    m.add_argument("--no-usd", action="store_true", help="skip the USD caches")
    m.add_argument("--no-progress", action="store_true")
    b = sub.add_parser("export-anim", help="write a pose set (or a cache's set) as a skeletal animation, frame i = "
                                           "pose i: USD SkelAnimation (.usda/.usdc, for Unreal) or BVH (.bvh)",
                       description="The mannequin's skeleton (SMPL joint names, T-pose rest, cm, Y-up), one pose per "
                                   "frame: the training animation for Unreal's ML Deformer beside the geometry cache "
                                   "(same numbering), or BVH for tools that read only BVH. The format follows --out.")
    b.add_argument("source", help="a pose set (.npz) or a cache (.h5)")
    b.add_argument("--set", dest="set_name", default="random", help="the cache's pose set (random, keyframes, eval)")
    b.add_argument("--out", required=True)
    b.add_argument("--fps", type=float, default=24.0, help="frames per second (default 24: the geometry cache's)")
    b.add_argument("--character", help="a skinned character file: write the animation on its skeleton (a cache "
                                       "made on one uses it unasked)")
    u = sub.add_parser("export-unreal", help="write a cache's pose set as the two files Unreal's ML Deformer "
                                             "imports: an FBX animation and an Alembic geometry cache",
                       description="<name>_anim.fbx: the pose set on the cache's skeleton (the mannequin's, or an "
                                   "imported character's own joint names and bind pose); <name>_garment_cache.abc: "
                                   "the garment, vertex count and order of the cache's file order, mesh named as the "
                                   "garment. Same frames in both: frame i = pose i from frame 0, centimetres. Written "
                                   "by Blender's own exporters (needs .venv-clients: make clients-env).")
    u.add_argument("cache", help="a finished cache (.h5)")
    u.add_argument("--out", required=True, help="output folder")
    u.add_argument("--set", dest="set_name", default="random", help="the cache's pose set (random, keyframes, eval)")
    u.add_argument("--name", default="", help="file name stem (default: the cache's name and the set)")
    u.add_argument("--fps", type=float, default=24.0, help="frames per second (default 24: the USD cache's)")
    u.add_argument("--keep-frames", action="store_true", help="also write frames.npz: the joint matrices and the "
                                                              "garment the exporters were given (for tests)")
    e = sub.add_parser("export-character", help="write the built-in mannequin and its garment as a skinned "
                                                "character file (.glb/.gltf/.usda/.usdc): a sample for [character]",
                       description="The mannequin in its bind pose, joints named by a default map, its capsule body "
                                   "(outer surface) skinned rigidly per bone, the config's garment skinned with the "
                                   "computed weights; read back by [character] path = ...")
    e.add_argument("--out", required=True)
    e.add_argument("--names", choices=["smpl", "mixamo", "unreal"], default="unreal")
    e.add_argument("--no-garment", action="store_true")
    e.add_argument("--config")
    c = sub.add_parser("validate", help="check a cache: schema, shapes, counts, NaN, status, USD against HDF5",
                       description="Exit 0 only when the cache is valid; otherwise each problem on a line, exit 1.")
    c.add_argument("cache")
    c.add_argument("--no-usd", action="store_true", help="do not compare the USD caches beside it")


def _bench_parser(sub) -> None:
    p = sub.add_parser("bench", help="measure the speed/accuracy trade, the scene ablation and GPU scaling",
                       description="Stages: sweep (settings against a tight reference on 32 benchmark poses), scaling "
                                   "(frame time against worlds, CUDA graph, memory, continuous batching), report "
                                   "(merge the JSON results into docs/benchmarks and configs/presets.toml).")
    _add_config_args(p)
    p.add_argument("--stage", choices=["sweep", "scaling", "stability", "equilibrium", "report", "all"],
                   default="all")
    p.add_argument("--device", default="auto")
    p.add_argument("--quick", action="store_true", help="a few poses on a coarse mesh (CPU, CI); default on CPU")
    p.add_argument("--full", action="store_true", help="sweep/scaling at full size even on CPU (slow: for the "
                   "CPU/GPU ratio)")
    p.add_argument("--results", default="docs/benchmarks", help="folder of the JSON results")
    p.add_argument("--budget", type=float, default=480.0,
                   help="seconds of measurement per stage (after the set-up) before rows are skipped")
    p.add_argument("--edge-cm", type=float, help="stability: remesh edge of the garment (0: full resolution; "
                   "default 5 on CPU, full on CUDA)")
    p.add_argument("--substeps", help="stability: comma-separated substeps per frame (default 2,5,10,20,40)")
    p.add_argument("--iterations", help="stability: comma-separated VBD iterations (default 1,3)")
    p.add_argument("--worlds", help="scaling: comma-separated world counts, in the order to run them "
                   "(default 1,8,64,256,512,1024); sweep: worlds per model (default one per benchmark pose)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clothgen", description="Dataset generator for machine-learned cloth.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log more")
    sub = parser.add_subparsers(dest="command", required=True)
    _dataset_parser(sub)
    _poses_parser(sub)
    _knn_parser(sub)
    _walk_parser(sub)
    _train_parser(sub)
    _view_parsers(sub)
    _bench_parser(sub)
    return parser


def cmd_merge(args) -> int:

    from pipeline.dataset.merge import merge_shards
    from pipeline.dataset.run import write_usd_caches
    from pipeline.dataset.summary import format_summary, summarize_status

    if not args.out.endswith(".h5"):
        raise UserError(f"--out {args.out}: the merged cache must be an .h5 file")
    check_output_file(args.out, "merged cache")
    h5 = merge_shards(args.shards, args.out)
    paths = [h5]
    if not args.no_usd:
        paths += write_usd_caches(h5, h5[:-3] + ".usdc", not args.no_progress)
    summary = summarize_status(h5)
    summary["outputs"] = paths
    print(f"merged {len(args.shards)} shards")
    print(format_summary(summary))
    return 0


def cmd_export_character(args) -> int:
    from sim.character import Character
    from sim.skinning import compute_skin_weights

    from pipeline.caches.character_export import mannequin_asset, write_character
    from pipeline.config import load_config
    from pipeline.dataset.inputs import load_authored_garment

    if not args.out.endswith((".glb", ".gltf", ".usda", ".usdc", ".usd")):
        raise UserError(f"--out {args.out}: use .glb, .gltf, .usda, .usdc or .usd")
    check_output_file(args.out, "character file")
    ch = Character()
    if args.no_garment:
        asset = mannequin_asset(ch, names=args.names)
    else:
        g = load_authored_garment(load_config(args.config))
        asset = mannequin_asset(ch, g.vertices, g.faces, compute_skin_weights(g.vertices, g.faces, ch),
                                names=args.names)
    write_character(asset, args.out)
    print(f"wrote {args.out}: {len(asset.joint_names)} joints ({args.names} names), meshes "
          + ", ".join(f"{m.name} ({len(m.vertices)} vertices)" for m in asset.meshes.values()))
    return 0


def cmd_export_anim(args) -> int:
    from poses.bvh_export import write_bvh
    from poses.poseset import PoseSetError, load_pose_set
    from sim.character import Character

    from pipeline.config import load_config, recorded_config
    from pipeline.dataset.character import load_character

    if not args.out.endswith((".bvh", ".usda", ".usdc", ".usd")):
        raise UserError(f"--out {args.out}: use .bvh, or .usda / .usdc / .usd for a USD SkelAnimation")
    check_output_file(args.out, "animation")
    if args.fps <= 0:
        raise UserError("--fps must be positive")
    cfg = load_config(None)
    if args.source.endswith(".h5"):
        from pipeline.caches.hdf5 import CacheError, CacheReader, character_of

        try:
            with CacheReader(args.source) as c:
                if args.set_name not in c.set_names:
                    raise UserError(f"{args.source}: no pose set {args.set_name!r} (sets: {', '.join(c.set_names)})")
                rotations = c.rotations(args.set_name)
                ch = character_of(c.static())
                cfg = recorded_config(c.attrs().get("config", "{}"), args.source)
        except CacheError as exc:
            raise UserError(str(exc)) from exc
    else:
        try:
            rotations = load_pose_set(args.source).rotations
        except PoseSetError as exc:
            raise UserError(str(exc)) from exc
        ch = Character()
    if args.character:
        cfg = load_config(None, [("character.path", args.character)])
    imported = load_character(cfg).imported if cfg.character.path else None
    if imported is not None:
        ch = imported.character
    if args.out.endswith(".bvh"):
        write_bvh(args.out, rotations, ch.offsets, args.fps)
        where = "the pose-space skeleton (SMPL names)"
    elif imported is not None:
        from pipeline.caches.usd_skel import write_user_skel_animation

        write_user_skel_animation(args.out, rotations, ch, imported.retarget, args.fps)
        where = f"the skeleton of {cfg.character.path} ({len(imported.retarget.joint_names)} joints)"
    else:
        from pipeline.caches.usd_skel import write_skel_animation

        write_skel_animation(args.out, rotations, ch.tpose_joints, ch.offsets, args.fps)
        where = "the mannequin's skeleton"
    print(f"wrote {args.out}: {len(rotations)} frames (frame i = pose i) at {args.fps:g} fps on {where}")
    return 0


def cmd_export_unreal(args) -> int:
    from pipeline.caches.unreal_export import cache_frames, export_unreal

    if args.fps <= 0:
        raise UserError("--fps must be positive")
    if os.path.isfile(args.out):
        raise UserError(f"--out {args.out}: a file is there; export-unreal writes into a folder")
    from pipeline.dataset.character import load_character

    frames = cache_frames(args.cache, args.set_name, args.fps, lambda cfg: load_character(cfg).imported)
    stem = args.name or f"{os.path.splitext(os.path.basename(args.cache))[0]}_{args.set_name}"
    fbx, abc = export_unreal(frames, args.out, stem)
    if args.keep_frames:  # what the exporters were given, for the read-back tests (tests/clients)
        np.savez(os.path.join(args.out, "frames.npz"), **frames)
    n, v = frames["vertices"].shape[:2]
    print(f"wrote {fbx}: {len(frames['joint_names'])} joints, {n} frames (frame i = pose i, frames 0-{n - 1}) at "
          f"{args.fps:g} fps, cm")
    print(f"wrote {abc}: mesh {str(frames['garment_name'])!r}, {v} vertices, the same {n} frames, cm")
    return 0


def cmd_validate(args) -> int:
    from pipeline.caches.validate import validate_cache

    problems = validate_cache(args.cache, usd=not args.no_usd)
    for p in problems:
        print(f"invalid: {p}", file=sys.stderr)
    if not problems:
        print(f"{args.cache}: valid")
    return 1 if problems else 0


def _overrides(args) -> list:
    """Config edits in the order they apply: the preset's, then --set."""
    from pipeline.presets import preset_edits

    return (preset_edits(args.preset) if getattr(args, "preset", None) else []) + list(args.overrides)


def _flag_edits(args, flags: tuple[tuple[str, str], ...]) -> list[tuple[str, object]]:
    """(config key, value) of each flag given on the command line, typed as argparse parsed it."""
    return [(key, getattr(args, flag)) for flag, key in flags if getattr(args, flag) is not None]


def _dataset_overrides(args) -> list:
    ov = _overrides(args)
    if args.poses is not None:
        if args.poses <= 0:
            raise UserError(f"--poses must be positive, got {args.poses}")
        ov += [("poses.count", args.poses), ("poses.preview_count", args.poses)]
    ov += _flag_edits(args, (("device", "run.device"), ("mode", "run.mode"), ("out", "output.dir"),
                             ("name", "output.name"), ("pose_file", "poses.file"), ("seed", "poses.seed"),
                             ("batch", "run.batch_size"), ("workers", "run.workers"), ("shard", "run.shard"),
                             ("eval_file", "poses.eval_file")))
    if args.no_usd:
        ov.append(("output.usd", False))
    return ov


def _config_path(args) -> str | None:
    import os

    if args.config:
        return args.config
    return DEFAULT_CONFIG if os.path.isfile(DEFAULT_CONFIG) else None


def cmd_dataset(args) -> int:
    from pipeline.config import load_config
    from pipeline.dataset.run import run_dataset

    cfg = load_config(_config_path(args), _dataset_overrides(args))
    knn = args.knn or cfg.poses.keyframes_file or None
    if args.executor == "ray":
        from pipeline.dataset.ray_executor import run_on_ray

        if cfg.run.shard:
            raise UserError("--executor ray makes its own shards: drop --shard / run.shard")
        summary = run_on_ray(cfg, args.shards, knn, args.address, show_progress=not args.no_progress)
    else:
        summary = run_dataset(cfg, knn_file=knn, show_progress=not args.no_progress, restart=args.restart)
    failed_all = all(d["ok"] == 0 for d in summary["sets"].values())
    return 1 if failed_all else 0


def cmd_knn(args) -> int:
    from pipeline.config import load_config
    from pipeline.keyframe_poses import run_keyframe_poses

    ov = _overrides(args) + _flag_edits(args, (("k", "knn.k"), ("seed", "knn.seed"), ("min_spacing", "knn.min_spacing"),
                                               ("out", "knn.out"), ("features", "knn.features"),
                                               ("model", "knn.model")))
    if args.must_include:
        try:
            frames = [int(x) for x in args.must_include.split(",") if x.strip()]
        except ValueError as exc:
            raise UserError(f"--must-include: expected comma-separated frame indices, got {args.must_include!r}") from exc
        ov.append(("knn.must_include", frames))
    cfg = load_config(_config_path(args), ov)
    run_keyframe_poses(cfg, args.anims)
    return 0


def cmd_train(args) -> int:
    from pipeline.config import load_config
    from pipeline.training.train import run_train

    ov = _overrides(args) + _flag_edits(args, (("data", "train.data"), ("out", "train.out"),
                                               ("report", "train.report"), ("components", "train.n_components")))
    cfg = load_config(_config_path(args), ov)
    if args.learning_curve:
        from pipeline.training.learning_curve import run_learning_curve

        ks = _int_list(args.curve_components, "--curve-components") if args.curve_components else None
        run_learning_curve(cfg, _int_list(args.learning_curve, "--learning-curve"), ks)
        return 0
    run_train(cfg)
    return 0


def _open_view(cache: str, model: str | None):
    from pipeline.caches.hdf5 import CacheError
    from pipeline.training.model import ModelError
    from pipeline.inspection.view_data import CacheView

    try:
        return CacheView(cache, model)
    except (CacheError, ModelError) as exc:
        raise UserError(str(exc)) from exc


def cmd_view(args) -> int:
    from pipeline.inspection.viewer import Viewer

    view = _open_view(args.cache, args.model)
    viewer = Viewer(view, args.host, args.port)
    print(f"clothgen viewer: http://{args.host}:{viewer.server.get_port()}  ({args.cache}; Ctrl-C to stop)",
          flush=True)
    import time

    try:
        while True:
            time.sleep(1.0)
    finally:
        view.close()


def cmd_render(args) -> int:
    from pipeline.caches.hdf5 import CacheError
    from pipeline.inspection.contact_sheet import render_contact_sheet

    check_output_file(args.out, "contact sheet")
    view = _open_view(args.cache, args.model)
    try:
        n = view.count(args.set_name) if args.set_name in view.sets else 0
        if args.poses:
            try:
                poses = [int(x) for x in args.poses.split(",") if x.strip()]
            except ValueError as exc:
                raise UserError(f"--poses: expected comma-separated indices, got {args.poses!r}") from exc
        else:
            poses = sorted(set(np.linspace(0, max(n - 1, 0), min(12, max(n, 1))).round().astype(int).tolist()))
        try:
            out = render_contact_sheet(view, args.set_name, poses, args.out, args.color, args.vmax, args.cols)
        except CacheError as exc:  # a damaged read names the cache itself
            raise UserError(str(exc)) from exc
        except ValueError as exc:
            raise UserError(f"{args.cache}: {exc}") from exc
    finally:
        view.close()
    print(f"wrote {out}: {len(poses)} poses of set {args.set_name!r}")
    return 0


def cmd_bench(args) -> int:
    from pipeline.bench import run_bench
    from pipeline.config import load_config
    from pipeline.dataset.inputs import resolve_device

    ints = lambda v, flag: _int_list(v, flag) if v else None
    cfg = load_config(_config_path(args), _overrides(args))
    device = resolve_device(args.device) if args.stage != "report" else "cpu"
    run_bench(cfg, args.stage, device, args.results, quick=args.quick, full=args.full, budget_s=args.budget,
              worlds=ints(args.worlds, "--worlds"), substeps=ints(args.substeps, "--substeps"),
              iterations=ints(args.iterations, "--iterations"), edge_cm=args.edge_cm)
    return 0


def _int_list(text: str, flag: str) -> tuple[int, ...]:
    try:
        out = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError as exc:
        raise UserError(f"{flag}: expected comma-separated integers, got {text!r}") from exc
    if not out or min(out) <= 0:
        raise UserError(f"{flag}: expected positive integers, got {text!r}")
    return out


def cmd_walk(args) -> int:
    from poses.reach import write_reach
    from poses.walk import write_walk

    if args.seconds <= 0 or args.fps <= 0:
        raise UserError("walk: --seconds and --fps must be positive")
    check_output_file(args.out, "animation")
    n = (write_reach if args.motion == "reach" else write_walk)(args.out, args.seconds, args.fps)
    print(f"wrote {args.out}: {n} frames at {args.fps:g} fps (AMASS layout)")
    return 0


def cmd_poses(args) -> int:
    from pipeline.config import load_config
    from pipeline.dataset.character import load_character
    from pipeline.dataset.inputs import sample_pose_set

    ov = _overrides(args) + _flag_edits(args, (("seed", "poses.seed"),))
    cfg = load_config(_config_path(args), ov)
    check_output_file(args.out, "pose set")
    count = cfg.poses.count if args.count is None else args.count
    if count <= 0:
        raise UserError(f"--count must be positive, got {count}")
    ps = sample_pose_set(cfg, count, load_character(cfg).character)
    ps.save(args.out)
    print(f"wrote {args.out}: {len(ps)} poses ({ps.meta['rejected']} of {ps.meta['drawn']} drawn rejected for body "
          f"self-intersection), seed {ps.seed}")
    return 0


COMMANDS = {"dataset": cmd_dataset, "poses": cmd_poses, "knn-poses": cmd_knn, "walk": cmd_walk,
            "train": cmd_train, "view": cmd_view, "render": cmd_render, "bench": cmd_bench,
            "validate": cmd_validate, "merge": cmd_merge, "export-anim": cmd_export_anim,
            "export-unreal": cmd_export_unreal,
            "export-character": cmd_export_character}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s: %(message)s")
    try:
        with stop_on_sigint():  # a Ctrl-C lost in a finalizer still stops the settle (sim.interrupts)
            return COMMANDS[args.command](args)
    except (UserError, EngineVersionError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ninterrupted: finished poses are kept in the .partial cache; run the same command again to resume",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
