"""The built-in mannequin as a skinned character file (glTF 2.0 or UsdSkel), with its joints renamed (e.g. to
Unreal's mannequin names) and a garment skinned to it: the test character of `sim/character_file.py`, and a
sample for users to check their exporter against (`clothgen export-character`)."""

from __future__ import annotations

import os

import numpy as np

from poses.atomic import atomic_path
from poses.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS
from sim.character import Character
from sim.character_file import COLLIDERS_KEY, SkinnedAsset, SkinnedMesh
from poses.joint_map import DEFAULT_MAPS


def mannequin_asset(character: Character, garment_vertices: np.ndarray | None = None,
                    garment_faces: np.ndarray | None = None, garment_skin=None, names: str = "smpl",
                    sections: int = 12, max_edge_cm: float = 3.0) -> SkinnedAsset:
    """The mannequin in its bind pose: joints named by a default map (pose-space joints it lacks keep their own
    names), the capsule body skinned rigidly bone by bone, and the garment with `garment_skin` (SkinWeights)."""
    import trimesh

    table = {v: k for k, v in DEFAULT_MAPS[names].items()} if names != "smpl" else {n: n for n in JOINT_NAMES}
    joint_names = [table.get(n, n) for n in JOINT_NAMES]
    bind = character.fk(character.bind_rotations)
    from poses import rotations as rot

    world_rot = np.empty((NUM_JOINTS, 3, 3))
    local = rot.to_matrix(character.bind_rotations)
    for j, p in enumerate(PARENTS):
        world_rot[j] = local[j] if p < 0 else world_rot[p] @ local[j]
    bind_world = np.tile(np.eye(4), (NUM_JOINTS, 1, 1))
    bind_world[:, :3, :3] = world_rot
    bind_world[:, :3, 3] = bind.position
    asset = SkinnedAsset("<mannequin>", joint_names, np.asarray(PARENTS), bind_world)
    pa, pb, r = character.posed_proxies(character.bind_rotations)
    bone, *_ = character.proxy_arrays()
    verts, faces, joints, base = [], [], [], 0
    for k, (cv, cf) in enumerate(character.capsule_meshes(sections=sections)):
        v, f = trimesh.remesh.subdivide_to_size(cv, cf, max_edge=max_edge_cm)  # rings along it
        verts.append(v)
        faces.append(f + base)
        joints.append(np.full(len(v), bone[k]))
        base += len(v)
    owner = np.concatenate([np.full(len(x), k) for k, x in enumerate(verts)])
    verts, faces, j = _outer_surface(np.concatenate(verts), np.concatenate(faces), np.concatenate(joints), owner,
                                     character)
    j = j[:, None]
    asset.meshes["body"] = SkinnedMesh("body", verts, faces,
                                       np.concatenate([j, np.zeros((len(j), 3), dtype=np.int64)], axis=1),
                                       np.concatenate([np.ones((len(j), 1)), np.zeros((len(j), 3))], axis=1))
    asset.colliders = [(joint_names[int(bone[k])], pa[0, k].copy(), pb[0, k].copy(), float(r[k]))
                       for k in range(len(r))]
    if garment_vertices is not None:
        asset.meshes["garment"] = SkinnedMesh(
            "garment", np.asarray(garment_vertices, dtype=np.float64), np.asarray(garment_faces, dtype=np.int64),
            None if garment_skin is None else garment_skin.indices.astype(np.int64),
            None if garment_skin is None else garment_skin.weights.astype(np.float64))
    return asset


def _outer_surface(v: np.ndarray, f: np.ndarray, bone: np.ndarray, owner: np.ndarray, character: Character):
    """The capsules' union as a skin: vertices inside another capsule (and their faces) dropped, as a body mesh
    has no inner surfaces."""
    from sim.proxies import capsule_sdf

    pa, pb, r = character.posed_proxies(character.bind_rotations)
    d = capsule_sdf(v, pa[0], pb[0], r)
    d[np.arange(len(v)), owner] = np.inf
    keep = d.min(axis=1) > -0.05
    f = f[keep[f].all(axis=1)]
    new = np.cumsum(keep) - 1
    return v[keep], new[f], bone[keep]


def write_character(asset: SkinnedAsset, path: str) -> str:
    """Write `asset` (project frame: cm, Y-up) as .glb/.gltf (metres) or .usda/.usdc/.usd (cm), atomically."""
    suffix = os.path.splitext(path)[1].lower()
    if suffix in (".glb", ".gltf"):
        return _write_gltf(asset, path)
    if suffix in (".usd", ".usda", ".usdc"):
        return _write_usdskel(asset, path)
    raise ValueError(f"{path}: character files are .glb, .gltf, .usd, .usda or .usdc")


def _write_gltf(asset: SkinnedAsset, path: str) -> str:
    from pygltflib import (GLTF2, Accessor, Attributes, Buffer, BufferView, Mesh, Node, Primitive, Scene, Skin)

    blob = bytearray()

    def add(array: np.ndarray, kind: str, component: int, target: int | None = None) -> int:
        data = np.ascontiguousarray(array).tobytes()
        while len(blob) % 4:
            blob.append(0)
        gltf.bufferViews.append(BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data), target=target))
        blob.extend(data)
        flat = np.asarray(array).reshape(len(array), -1)
        acc = Accessor(bufferView=len(gltf.bufferViews) - 1, componentType=component, count=len(array), type=kind)
        if kind == "VEC3" and component == 5126:
            acc.min, acc.max = flat.min(axis=0).tolist(), flat.max(axis=0).tolist()
        gltf.accessors.append(acc)
        return len(gltf.accessors) - 1

    gltf = GLTF2()
    m = 0.01  # cm -> m
    parents = asset.parents
    joint_nodes = []
    for j, name in enumerate(asset.joint_names):  # node transforms: local to the parent joint
        w = asset.bind_world[j].copy()
        w[:3, 3] *= m
        if parents[j] >= 0:
            pw = asset.bind_world[parents[j]].copy()
            pw[:3, 3] *= m
            w = np.linalg.inv(pw) @ w
        gltf.nodes.append(Node(name=name, matrix=w.T.ravel().tolist()))
        joint_nodes.append(len(gltf.nodes) - 1)
    for j, p in enumerate(parents):
        if p >= 0:
            gltf.nodes[joint_nodes[p]].children = (gltf.nodes[joint_nodes[p]].children or []) + [joint_nodes[j]]
    world = asset.bind_world.copy()
    world[:, :3, 3] *= m
    ibm = np.linalg.inv(world).transpose(0, 2, 1).astype(np.float32)  # column-major
    gltf.skins.append(Skin(joints=joint_nodes, inverseBindMatrices=add(ibm.reshape(-1, 16), "MAT4", 5126),
                           skeleton=joint_nodes[int(np.flatnonzero(parents < 0)[0])],
                           extras=_collider_records(asset, m)))
    mesh_nodes = []
    for mesh in asset.meshes.values():
        attrs = Attributes(POSITION=add((mesh.vertices * m).astype(np.float32), "VEC3", 5126, 34962))
        if mesh.joints is not None:
            k = mesh.joints.shape[1]
            pad = (-k) % 4
            js = np.concatenate([mesh.joints, np.zeros((len(mesh.joints), pad), dtype=np.int64)], axis=1)
            ws = np.concatenate([mesh.weights, np.zeros((len(mesh.weights), pad))], axis=1)
            attrs.JOINTS_0 = add(js[:, :4].astype(np.uint16), "VEC4", 5123, 34962)
            attrs.WEIGHTS_0 = add(ws[:, :4].astype(np.float32), "VEC4", 5126, 34962)
            if js.shape[1] > 4:
                setattr(attrs, "JOINTS_1", add(js[:, 4:8].astype(np.uint16), "VEC4", 5123, 34962))
                setattr(attrs, "WEIGHTS_1", add(ws[:, 4:8].astype(np.float32), "VEC4", 5126, 34962))
        idx = add(mesh.faces.reshape(-1, 1).astype(np.uint32), "SCALAR", 5125, 34963)
        gltf.meshes.append(Mesh(name=mesh.name, primitives=[Primitive(attributes=attrs, indices=idx, mode=4)]))
        gltf.nodes.append(Node(name=mesh.name, mesh=len(gltf.meshes) - 1,
                               skin=0 if mesh.joints is not None else None))
        mesh_nodes.append(len(gltf.nodes) - 1)
    roots = [joint_nodes[j] for j in np.flatnonzero(parents < 0)]
    gltf.scenes.append(Scene(nodes=roots + mesh_nodes))
    gltf.scene = 0
    gltf.buffers.append(Buffer(byteLength=len(blob)))
    gltf.set_binary_blob(bytes(blob))
    with atomic_path(path) as tmp:
        if path.lower().endswith(".glb"):
            gltf.save_binary(tmp)
        else:
            import base64

            gltf.buffers[0].uri = "data:application/octet-stream;base64," + base64.b64encode(bytes(blob)).decode()
            gltf.set_binary_blob(None)
            gltf.save_json(tmp)
    return path


def _collider_records(asset: SkinnedAsset, scale: float) -> dict:
    """The stored colliders, bind pose, in the file's units (sim.character_file.COLLIDERS_KEY)."""
    if not asset.colliders:
        return {}
    return {COLLIDERS_KEY: [{"joint": n, "a": (np.asarray(a) * scale).tolist(), "b": (np.asarray(b) * scale).tolist(),
                             "radius": r * scale} for n, a, b, r in asset.colliders]}


def _write_usdskel(asset: SkinnedAsset, path: str) -> str:
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

    paths: list[str] = []
    for j, name in enumerate(asset.joint_names):
        p = asset.parents[j]
        paths.append(name if p < 0 else f"{paths[p]}/{name}")
    to_gf = lambda mat: Gf.Matrix4d(*np.asarray(mat, dtype=np.float64).T.ravel().tolist())  # USD: row vectors
    with atomic_path(path) as tmp:
        layer = Sdf.Layer.CreateNew(tmp, args={"format": "usda"} if path.endswith(".usd") else {})
        stage = Usd.Stage.Open(layer)
        UsdGeom.SetStageMetersPerUnit(stage, 0.01)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        root = UsdSkel.Root.Define(stage, "/Character")
        stage.SetDefaultPrim(root.GetPrim())
        skel = UsdSkel.Skeleton.Define(stage, "/Character/Skeleton")
        skel.CreateJointsAttr(Vt.TokenArray(paths))
        skel.CreateBindTransformsAttr(Vt.Matrix4dArray([to_gf(w) for w in asset.bind_world]))
        rest = [asset.bind_world[j] if p < 0 else np.linalg.inv(asset.bind_world[p]) @ asset.bind_world[j]
                for j, p in enumerate(asset.parents)]
        skel.CreateRestTransformsAttr(Vt.Matrix4dArray([to_gf(w) for w in rest]))
        records = _collider_records(asset, 1.0)
        if records:
            import json

            skel.GetPrim().SetCustomDataByKey(COLLIDERS_KEY, json.dumps(records[COLLIDERS_KEY]))
        for mesh in asset.meshes.values():
            geom = UsdGeom.Mesh.Define(stage, f"/Character/{mesh.name}")
            geom.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(mesh.vertices.astype(np.float32)))
            geom.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(mesh.faces)))
            geom.CreateFaceVertexIndicesAttr(Vt.IntArray(mesh.faces.ravel().astype(int).tolist()))
            if mesh.joints is not None:
                binding = UsdSkel.BindingAPI.Apply(geom.GetPrim())
                binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
                k = mesh.joints.shape[1]
                binding.CreateJointIndicesPrimvar(False, k).Set(Vt.IntArray(mesh.joints.ravel().astype(int).tolist()))
                binding.CreateJointWeightsPrimvar(False, k).Set(Vt.FloatArray(mesh.weights.ravel().tolist()))
                binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
        layer.Save()
        del stage
    return path


def mannequin_spec(character: Character, names: str = "mixamo") -> dict:
    """The mannequin's bind-pose bones (head at the joint, tail at its main child) and capsules as plain numbers
    (cm, Y-up, facing +Z): what tests/clients/blender_character.py builds a character from inside Blender."""
    from sim.collider_fit import CHAIN_CHILD

    table = {v: k for k, v in DEFAULT_MAPS[names].items()}
    pos = character.fk(character.bind_rotations).position
    bones = []
    for j, name in enumerate(JOINT_NAMES):
        if name not in table:
            continue
        kids = [c for c in range(NUM_JOINTS) if PARENTS[c] == j and JOINT_NAMES[c] in table]
        if name in CHAIN_CHILD:
            kids = [JOINT_NAMES.index(CHAIN_CHILD[name])]
        tail = pos[kids[0]] if len(kids) == 1 else pos[j] + np.array([0.0, 8.0, 0.0])
        if not kids:  # a leaf: on along its parent's bone
            d = pos[j] - pos[PARENTS[j]]
            tail = pos[j] + 8.0 * d / max(np.linalg.norm(d), 1e-9)
        p = PARENTS[j]
        while p >= 0 and JOINT_NAMES[p] not in table:
            p = PARENTS[p]
        bones.append({"name": table[name], "parent": table[JOINT_NAMES[p]] if p >= 0 else None,
                      "head": pos[j].tolist(), "tail": np.asarray(tail).tolist()})
    pa, pb, r = character.posed_proxies(character.bind_rotations)
    capsules = [{"a": pa[0, k].tolist(), "b": pb[0, k].tolist(), "radius": float(r[k])} for k in range(len(r))]
    return {"units": "cm", "up": "Y", "front": "+Z", "bones": bones, "capsules": capsules}
