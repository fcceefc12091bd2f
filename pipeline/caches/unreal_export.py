"""`clothgen export-unreal`: the files Unreal's ML Deformer documentation names (issue 42), an FBX animation of the
pose set on the cache's skeleton and an Alembic geometry cache of the garment, with the same frames (frame i = pose
i, from frame 0), in centimetres. Blender's own exporters write them (unreal_bpy.py, run by the Python that has
`bpy`: .venv-clients, `make clients-env`); this module prepares what they need from the cache.

The skeleton is the one the cache was made on: the mannequin's (SMPL joint names, its bind pose) or an imported
character's own (its joint names and bind pose; held joints keep their bind offset from the joint they follow).
"""

from __future__ import annotations

import os
import subprocess
import tempfile

import numpy as np

from pipeline.errors import UserError

BPY_SCRIPT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "unreal_bpy.py")
CLIENTS_PYTHON = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(BPY_SCRIPT))), ".venv-clients", "bin",
                              "python")


def unreal_paths(out_dir: str, name: str) -> tuple[str, str]:
    """(fbx, abc): distinct names (a community guide warns the two must not share one: Unreal's assets would)."""
    return os.path.join(out_dir, f"{name}_anim.fbx"), os.path.join(out_dir, f"{name}_garment_cache.abc")


def joint_frames(rotations: np.ndarray, character, retarget=None) -> tuple[list[str], np.ndarray, np.ndarray,
                                                                          np.ndarray]:
    """(joint names, parents (J,), bind (J, 4, 4), per pose (N, J, 4, 4)): joint-to-world matrices in the project
    frame (cm, Y-up), column vectors. The mannequin's joint frames are the T-pose's axes carried by each bone; an
    imported character's are its own bind matrices carried by the joint each follows."""
    from poses.skeleton import JOINT_NAMES, PARENTS

    def mannequin(q: np.ndarray) -> np.ndarray:
        pose = character.fk(q)
        m = np.tile(np.eye(4), (*pose.matrix.shape[:2], 1, 1))
        m[..., :3, :3] = pose.matrix[..., :3, :3]
        m[..., :3, 3] = pose.position
        return m

    def imported(q: np.ndarray) -> np.ndarray:
        from pipeline.caches.usd_skel import project_joint_matrices

        return project_joint_matrices(q, character, retarget)

    q = np.asarray(rotations, dtype=np.float64).reshape(-1, 24, 4)
    if retarget is None:
        bind = mannequin(np.asarray(character.bind_rotations)[None])[0]
        return list(JOINT_NAMES), np.asarray(PARENTS), bind, mannequin(q)
    bind = imported(np.asarray(character.bind_rotations)[None])[0]
    return list(retarget.joint_names), np.asarray(retarget.parents), bind, imported(q)


def bpy_python() -> str:
    """The Python that has Blender's `bpy`: CLOTHGEN_BPY_PYTHON, else the clients' environment."""
    path = os.environ.get("CLOTHGEN_BPY_PYTHON") or CLIENTS_PYTHON
    if not os.path.isfile(path):
        raise UserError(f"export-unreal writes with Blender's exporters and needs a Python with `bpy`: {path} is "
                        f"missing; run `make clients-env` (or set CLOTHGEN_BPY_PYTHON)")
    return path


def export_unreal(frames: dict, out_dir: str, name: str) -> tuple[str, str]:
    """Write the FBX and the Alembic of `frames` (joint_names, parents, bind_world, world, garment_name, faces,
    vertices, fps) into `out_dir`; both appear together or not at all."""
    fbx, abc = unreal_paths(out_dir, name)
    os.makedirs(out_dir, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir, prefix=".export-unreal-") as tmp:
        src = os.path.join(tmp, "frames.npz")
        np.savez(src, **frames)
        tf, ta = os.path.join(tmp, os.path.basename(fbx)), os.path.join(tmp, os.path.basename(abc))
        run = subprocess.run([bpy_python(), BPY_SCRIPT, src, tf, ta], capture_output=True, text=True, check=False)
        if run.returncode != 0 or not (os.path.isfile(tf) and os.path.isfile(ta)):
            tail = " ".join((run.stderr or run.stdout).strip().splitlines()[-3:])
            raise UserError(f"{out_dir}: Blender's exporters failed (exit {run.returncode}): {tail}")
        os.replace(tf, fbx)
        os.replace(ta, abc)
    return fbx, abc


def cache_frames(cache_path: str, set_name: str, fps: float, imported_of=None) -> dict:
    """What export_unreal needs from a cache's pose set: the skeleton's frames and the garment in file order.
    `imported_of(cfg)`: the imported character of the cache's recorded config (None: the mannequin), from the
    caller (loading a character is the dataset stage's, above this one)."""
    from pipeline.caches.hdf5 import CacheError, CacheReader, character_of, file_order
    from pipeline.config import recorded_config

    try:
        with CacheReader(cache_path) as c:
            if set_name not in c.set_names:
                raise UserError(f"{cache_path}: no pose set {set_name!r} (sets: {', '.join(c.set_names)})")
            rotations = c.rotations(set_name)
            st = c.static()
            order = file_order(st)
            vertices = order.vertices(c.vertices(set_name, slice(None)))
            cfg = recorded_config(c.attrs().get("config", "{}"), cache_path)
    except CacheError as exc:
        raise UserError(str(exc)) from exc
    character, retarget = character_of(st), None
    imported = imported_of(cfg) if imported_of is not None and cfg.character.path else None
    if imported is not None:
        character, retarget = imported.character, imported.retarget
    names, parents, bind, world = joint_frames(rotations, character, retarget)
    return {"joint_names": np.asarray(names), "parents": parents, "bind_world": bind, "world": world,
            "garment_name": np.asarray(st.garment_name), "faces": np.asarray(order.faces, dtype=np.int64),
            "vertices": np.asarray(vertices, dtype=np.float32), "fps": np.asarray(float(fps))}
