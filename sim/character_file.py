"""Skinned characters from files: glTF 2.0 (.gltf/.glb, through pygltflib) and USD (UsdSkel, through usd-core).

A file gives a skeleton (joint names, parents, bind-pose joint transforms) and meshes, each with per-vertex joint
influences when it is skinned. Everything is converted to the project's frame here: centimetres, Y-up. Vertex
order is kept exactly as in the file (output vertex i is input vertex i), so caches line up with the user's mesh.
"""

from __future__ import annotations

import base64
import os
from dataclasses import dataclass, field

import numpy as np

from .garment import UNIT_TO_CM, USD_SUFFIXES

GLTF_SUFFIXES = (".gltf", ".glb")
WEIGHT_SUM_TOLERANCE = 0.01  # rows further from 1 than this are renormalised and reported; closer ones silently
SCALE_TOLERANCE = 1e-3  # relative spread of a bind matrix's axis scales that counts as non-uniform


class CharacterFileError(ValueError):
    """Bad character input; the message names the file and the problem."""


@dataclass
class SkinnedMesh:
    name: str
    vertices: np.ndarray  # (V, 3) bind pose, cm, Y-up, in the file's vertex order
    faces: np.ndarray  # (F, 3) int64
    joints: np.ndarray | None = None  # (V, K) indices into SkinnedAsset.joint_names; None: not skinned
    weights: np.ndarray | None = None  # (V, K), rows sum to 1


@dataclass
class SkinnedAsset:
    path: str
    joint_names: list[str]
    parents: np.ndarray  # (J,) parent index, -1 for a root; parents come before children
    bind_world: np.ndarray  # (J, 4, 4) bind-pose joint-to-world maps (column vectors), cm, Y-up
    meshes: dict[str, SkinnedMesh] = field(default_factory=dict)
    file_frame: np.ndarray = field(default_factory=lambda: np.eye(4))  # file coordinates -> project (cm, Y-up)
    # colliders stored in the file (hand-made physics capsules): (joint name, a (3,), b (3,), radius), bind pose
    colliders: list = field(default_factory=list)
    up_axis: str = "Y"  # the file's axis taken as up (read_character's up_axis, or the file's own)
    notes: list = field(default_factory=list)  # what the reader repaired, for the run's header

    @property
    def joint_positions(self) -> np.ndarray:
        return self.bind_world[:, :3, 3]

    def mesh(self, name: str, what: str, besides: str = "") -> SkinnedMesh:
        """The mesh called `name` (node or prim name, or a prim path); empty: the only skinned mesh other than
        `besides` (the garment)."""
        if name:
            for key, m in self.meshes.items():
                if name in (key, key.rsplit("/", 1)[-1]):
                    return m
            raise CharacterFileError(f"{self.path}: no mesh named {name!r} for the {what} (meshes: "
                                     f"{', '.join(self.meshes) or 'none'})")
        skinned = [m for k, m in self.meshes.items() if m.joints is not None
                   and not (besides and besides in (k, k.rsplit("/", 1)[-1]))]
        if len(skinned) != 1:
            raise CharacterFileError(f"{self.path}: {len(skinned)} skinned meshes; set character.body to one of "
                                     f"{', '.join(self.meshes) or 'none'}")
        return skinned[0]


def read_character(path: str, units: str = "auto", up_axis: str = "auto") -> SkinnedAsset:
    """Read a skinned character; units and up axis `auto` take the file's (glTF: metres, Y-up)."""
    if not os.path.isfile(path):
        raise CharacterFileError(f"{path}: character file not found")
    suffix = os.path.splitext(path)[1].lower()
    if suffix in GLTF_SUFFIXES:
        asset, file_cm, file_up = _read_gltf(path)
    elif suffix in USD_SUFFIXES:
        asset, file_cm, file_up = _read_usdskel(path)
    else:
        raise CharacterFileError(f"{path}: unsupported character format {suffix!r} (use "
                                 f"{', '.join(GLTF_SUFFIXES + USD_SUFFIXES)})")
    if units != "auto" and units not in UNIT_TO_CM:
        raise CharacterFileError(f"{path}: unknown units {units!r} (use auto, {', '.join(UNIT_TO_CM)})")
    up = file_up if up_axis == "auto" else up_axis.upper()
    if up not in ("Y", "Z"):
        raise CharacterFileError(f"{path}: unknown up axis {up_axis!r} (use auto, Y or Z)")
    to_cm = file_cm if units == "auto" else UNIT_TO_CM[units]
    _to_project_frame(asset, to_cm, up)
    asset.up_axis = up
    _check(asset)
    _check_size(asset, to_cm, units)
    return asset


BODY_SIZE_CM = (40.0, 400.0)  # the largest extent of a person's mesh (height or arm span), child to giant


def _check_size(asset: SkinnedAsset, to_cm: float, units: str) -> None:
    """A body far outside a person's size was read in the wrong units; without this the run went on to blame the
    garment (the shirt '100 % inside the body', a 24 m tall CMU-scaled rig)."""
    skinned = [m.vertices for m in asset.meshes.values() if m.weights is not None] or \
        [m.vertices for m in asset.meshes.values()]
    if not skinned:
        return
    v = np.vstack(skinned)
    size = float((v.max(axis=0) - v.min(axis=0)).max())
    if BODY_SIZE_CM[0] <= size <= BODY_SIZE_CM[1]:
        return
    fits = sorted((u for u, cm in UNIT_TO_CM.items() if BODY_SIZE_CM[0] <= size / to_cm * cm <= BODY_SIZE_CM[1]),
                  key=lambda u: abs(np.log(size / to_cm * UNIT_TO_CM[u] / 170.0)))  # nearest an adult's first
    read_as = f"character.units = {units}" if units != "auto" else "the file's own units"
    raise CharacterFileError(
        f"{asset.path}: the body is {size:.4g} cm across read with {read_as} (a person: "
        f"{BODY_SIZE_CM[0]:g}-{BODY_SIZE_CM[1]:g} cm); " + (f"set character.units = {fits[0]}" if fits else
                                                             "no unit makes it a person's size: rescale it in the "
                                                             "exporter"))


def _to_project_frame(asset: SkinnedAsset, to_cm: float, up: str) -> None:
    """File coordinates -> cm, Y-up. Joint frames are carried along (their axes turn with the body)."""
    turn = np.eye(3) if up == "Y" else np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # Z-up: (x,y,z)->(x,z,-y)
    frame = np.eye(4)
    frame[:3, :3] = turn * to_cm
    asset.file_frame = frame
    bw = asset.bind_world.copy()
    bw[:, :3, :3] = turn @ bw[:, :3, :3]
    bw[:, :3, 3] = bw[:, :3, 3] @ frame[:3, :3].T
    asset.bind_world = bw
    for mesh in asset.meshes.values():
        mesh.vertices = mesh.vertices @ frame[:3, :3].T
    asset.colliders = [(n, np.asarray(a) @ frame[:3, :3].T, np.asarray(b) @ frame[:3, :3].T, r * to_cm)
                       for n, a, b, r in asset.colliders]


def _check(asset: SkinnedAsset) -> None:
    p = asset.path
    if len(asset.joint_names) == 0:
        raise CharacterFileError(f"{p}: the file has no skin (no skeleton joints); a character needs a skinned body")
    if len(set(asset.joint_names)) != len(asset.joint_names):
        raise CharacterFileError(f"{p}: joint names are not unique")
    par = asset.parents
    if np.any(par >= np.arange(len(par))):
        raise CharacterFileError(f"{p}: joints are not ordered parents first")
    for j, name in enumerate(asset.joint_names):
        s = np.linalg.svd(asset.bind_world[j, :3, :3], compute_uv=False)
        if s.min() <= 0 or (s.max() - s.min()) > SCALE_TOLERANCE * s.max():
            raise CharacterFileError(f"{p}: joint {name!r} has a non-uniform scale in the bind pose (axis scales "
                                     f"{', '.join(f'{x:.4g}' for x in s)}); apply the scale in the exporter")
    for mesh in asset.meshes.values():
        if not np.all(np.isfinite(mesh.vertices)):
            raise CharacterFileError(f"{p}: mesh {mesh.name!r} has NaN or infinite vertices")
        if mesh.weights is None:
            continue
        if mesh.joints.min() < 0 or mesh.joints.max() >= len(asset.joint_names):
            raise CharacterFileError(f"{p}: mesh {mesh.name!r} names joint indices outside the skeleton's "
                                     f"{len(asset.joint_names)}")
        if (mesh.weights < 0).any():
            i = int(np.flatnonzero((mesh.weights < 0).any(axis=1))[0])
            raise CharacterFileError(f"{p}: mesh {mesh.name!r}: negative skin weights (vertex {i}); fix the skin in "
                                     f"the exporter")
        total = mesh.weights.sum(axis=1)
        if (total <= 1e-6).any():
            unbound = np.flatnonzero(total <= 1e-6)
            raise CharacterFileError(f"{p}: mesh {mesh.name!r}: {len(unbound)} vertices have no skin weight (vertex "
                                     f"{int(unbound[0])}); bind every vertex to a joint in the exporter")
        # Files truncated to 4 influences without renormalising (several Khronos samples: CesiumMan, RiggedFigure)
        # are common; glTF viewers (three.js) and Blender's armature renormalise, so the reader does too, and says so.
        bad = np.abs(total - 1.0) > WEIGHT_SUM_TOLERANCE
        if bad.any():
            asset.notes.append(f"mesh {mesh.name!r}: skin weights of {int(bad.sum())} of {len(total)} vertices did "
                               f"not sum to one ({total[bad].min():.3f}-{total[bad].max():.3f}); renormalised")
        mesh.weights = mesh.weights / total[:, None]


# ---------------------------------------------------------------------------------------------------- glTF 2.0

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def _read_gltf(path: str) -> tuple[SkinnedAsset, float, str]:
    from pygltflib import GLTF2

    try:
        gltf = GLTF2().load(path)
    except Exception as exc:  # pygltflib raises JSON, struct and key errors on corrupt files
        raise CharacterFileError(f"{path}: not a readable glTF file ({type(exc).__name__}: {exc})") from exc
    if gltf is None:
        raise CharacterFileError(f"{path}: not a readable glTF file")
    buffers = [_buffer_bytes(gltf, i, path) for i in range(len(gltf.buffers))]
    read = lambda i: _accessor(gltf, buffers, i, path)
    parent_node = {c: n for n, node in enumerate(gltf.nodes) for c in (node.children or [])}
    world = _node_world_matrices(gltf, parent_node)
    if not gltf.skins:
        raise CharacterFileError(f"{path}: the file has no skin (no skeleton joints); a character needs a skinned "
                                 f"body")
    skin_ids = {node.skin for node in gltf.nodes if node.mesh is not None and node.skin is not None}
    if len(skin_ids) > 1:
        raise CharacterFileError(f"{path}: meshes use {len(skin_ids)} different skins; export one skeleton")
    skin = gltf.skins[skin_ids.pop() if skin_ids else 0]
    joint_nodes = list(skin.joints or [])
    if not joint_nodes:  # glTF 1.0 named a skin's joints in `jointNames`; 2.0 lists their nodes in `joints`
        version = getattr(getattr(gltf, "asset", None), "version", None) or "?"
        raise CharacterFileError(f"{path}: its skin lists no joints (glTF 2.0's `skins[].joints`; the file says "
                                 f"version {version}, and a pre-2.0 `jointNames` skin is not read): re-export it as "
                                 f"glTF 2.0")
    if skin.inverseBindMatrices is None:  # the spec's default: identity, i.e. the joints' world matrices
        ibm = np.tile(np.eye(4), (len(joint_nodes), 1, 1))
    else:
        ibm = read(skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1).astype(np.float64)  # column-major
        if len(ibm) < len(joint_nodes):
            raise CharacterFileError(f"{path}: its skin has {len(joint_nodes)} joints but {len(ibm)} inverse bind "
                                     f"matrices")
        ibm = ibm[:len(joint_nodes)]  # the spec allows more
    above = _bind_space_to_scene(np.stack([world[n] for n in joint_nodes]), ibm, world, parent_node, joint_nodes)
    bind = above @ np.linalg.inv(ibm)
    names = [gltf.nodes[n].name or f"joint_{i}" for i, n in enumerate(joint_nodes)]
    index = {n: i for i, n in enumerate(joint_nodes)}
    parents = np.array([index.get(parent_node.get(n, -1), -1) for n in joint_nodes])
    order = _parents_first(parents)
    remap = np.empty(len(order), dtype=np.int64)
    remap[order] = np.arange(len(order))
    asset = SkinnedAsset(path, [names[i] for i in order],
                         np.array([remap[parents[i]] if parents[i] >= 0 else -1 for i in order]), bind[order])
    scale = float(np.cbrt(abs(np.linalg.det(above[:3, :3]))))
    asset.colliders = [(n, above[:3, :3] @ a + above[:3, 3], above[:3, :3] @ b + above[:3, 3], r * scale)
                       for n, a, b, r in _colliders_from(getattr(skin, "extras", None) or {}, path)]
    for n, node in enumerate(gltf.nodes):
        if node.mesh is None:
            continue
        mesh = gltf.meshes[node.mesh]
        name = node.name or mesh.name or f"mesh_{n}"
        verts, faces, js, ws, base = [], [], [], [], 0
        for prim in mesh.primitives:
            if prim.mode not in (None, 4):
                raise CharacterFileError(f"{path}: mesh {name!r} has a primitive that is not triangles (mode "
                                         f"{prim.mode})")
            v = read(prim.attributes.POSITION).astype(np.float64)
            f = (read(prim.indices).reshape(-1, 3) if prim.indices is not None
                 else np.arange(len(v)).reshape(-1, 3)).astype(np.int64)
            if node.skin is not None and prim.attributes.JOINTS_0 is not None and prim.attributes.WEIGHTS_0 is not None:
                j = [read(prim.attributes.JOINTS_0)]
                w = [read(prim.attributes.WEIGHTS_0)]
                j1, w1 = getattr(prim.attributes, "JOINTS_1", None), getattr(prim.attributes, "WEIGHTS_1", None)
                if j1 is not None and w1 is not None:  # pygltflib keeps extra attributes as plain ones
                    j.append(read(j1))
                    w.append(read(w1))
                joints = np.concatenate(j, axis=1).astype(np.int64)
                if joints.size and (joints.min() < 0 or joints.max() >= len(remap)):
                    raise CharacterFileError(f"{path}: mesh {name!r}: its skin weights name joint {int(joints.max())}"
                                             f", but the skin has {len(remap)} joints")
                js.append(remap[joints])
                ws.append(np.concatenate(w, axis=1).astype(np.float64))
                v = v @ above[:3, :3].T + above[:3, 3]  # bind space -> the scene, as a viewer shows it at rest
            else:  # an unskinned mesh sits where its node puts it
                v = v @ world[n][:3, :3].T + world[n][:3, 3]
            verts.append(v)
            faces.append(f + base)
            base += len(v)
        skinned = len(js) == len(mesh.primitives) and len(js) > 0
        if js and not skinned:
            raise CharacterFileError(f"{path}: mesh {name!r} has skin weights on some primitives only")
        asset.meshes[name] = SkinnedMesh(name, np.concatenate(verts), np.concatenate(faces),
                                         np.concatenate(js) if skinned else None,
                                         np.concatenate(ws) if skinned else None)
    return asset, 100.0, "Y"


COLLIDERS_KEY = "clothgen_colliders"  # glTF skin extras / USD Skeleton customData: [{joint, a, b, radius}]


def _colliders_from(extras: dict, path: str) -> list:
    out = []
    for c in extras.get(COLLIDERS_KEY, []) if isinstance(extras, dict) else []:
        try:
            out.append((str(c["joint"]), np.asarray(c["a"], dtype=np.float64).reshape(3),
                        np.asarray(c["b"], dtype=np.float64).reshape(3), float(c["radius"])))
        except (KeyError, TypeError, ValueError) as exc:
            raise CharacterFileError(f"{path}: a stored collider is malformed ({exc}): needs joint, a, b, "
                                     f"radius") from exc
    return out


def _buffer_bytes(gltf, i: int, path: str) -> bytes:
    uri = gltf.buffers[i].uri
    if uri is None:  # the GLB's binary chunk
        blob = gltf.binary_blob()
        if blob is None:
            raise CharacterFileError(f"{path}: buffer {i} has no data")
        return blob
    if uri.startswith("data:"):
        return base64.b64decode(uri.split(",", 1)[1])
    file = os.path.join(os.path.dirname(path), uri)
    if not os.path.isfile(file):
        raise CharacterFileError(f"{path}: buffer file {uri!r} not found beside it")
    with open(file, "rb") as fh:
        return fh.read()


def _accessor(gltf, buffers: list[bytes], i: int, path: str) -> np.ndarray:
    acc = gltf.accessors[i]
    width = _WIDTH.get(acc.type)
    dtype = _COMPONENT.get(acc.componentType)
    if width is None or dtype is None:
        raise CharacterFileError(f"{path}: accessor {i} has an unsupported type {acc.type}/{acc.componentType}")
    if acc.bufferView is None:
        return np.zeros((acc.count, width), dtype=np.float64)
    view = gltf.bufferViews[acc.bufferView]
    data = buffers[view.buffer]
    item = np.dtype(dtype).itemsize * width
    stride = view.byteStride or item
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    end = start + stride * (acc.count - 1) + item
    if end > len(data):
        raise CharacterFileError(f"{path}: accessor {i} reads past the end of buffer {view.buffer}")
    raw = np.frombuffer(data, dtype=np.uint8, count=end - start, offset=start)
    if stride != item:
        raw = np.lib.stride_tricks.as_strided(raw, shape=(acc.count, item), strides=(stride, 1))
    out = np.ascontiguousarray(raw[: acc.count * item] if stride == item else raw).view(dtype).reshape(acc.count, width)
    if acc.normalized and np.issubdtype(dtype, np.integer):
        return out.astype(np.float64) / np.iinfo(dtype).max
    return out.squeeze(1) if width == 1 else out


BIND_TOLERANCE = 1e-4  # relative: joints whose node world x inverse bind matrix agree this well share one


def _bind_space_to_scene(joint_world: np.ndarray, ibm: np.ndarray, world: list[np.ndarray],
                         parent_node: dict[int, int], joint_nodes: list[int]) -> np.ndarray:
    """(4, 4): where the skinned mesh's bind space sits in the scene. A viewer draws a vertex at joint world x
    inverse bind matrix x position; with the nodes at the bind pose that product is one matrix for every joint:
    identity for most exporters, the node transform above the skeleton for others (CesiumMan's Z_UP node turns a
    Z-up skeleton and mesh upright). Taking the inverse bind matrices alone laid such a file down. When the nodes
    hold another pose, the products differ: the transform above the skeleton's root is taken."""
    skin = joint_world @ ibm
    tol = BIND_TOLERANCE * max(1.0, float(np.abs(skin[0]).max()))
    if np.abs(skin - skin[0]).max() <= tol:
        # identity for most files: kept exact, so the bind pose is the inverse bind matrices' to the last bit
        return np.eye(4) if np.abs(skin[0] - np.eye(4)).max() <= tol else skin[0]
    roots = [n for n in joint_nodes if parent_node.get(n) not in set(joint_nodes)]
    above = {parent_node.get(n) for n in roots}
    if len(above) == 1 and None not in above:
        return world[above.pop()]
    return np.eye(4)


def _node_local(node) -> np.ndarray:
    if node.matrix is not None and len(node.matrix) == 16:
        return np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T
    m = np.eye(4)
    x, y, z, w = node.rotation if node.rotation is not None else (0.0, 0.0, 0.0, 1.0)
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    s = np.asarray(node.scale if node.scale is not None else (1.0, 1.0, 1.0), dtype=np.float64)
    m[:3, :3] = r * s[None, :]
    m[:3, 3] = node.translation if node.translation is not None else (0.0, 0.0, 0.0)
    return m


def _node_world_matrices(gltf, parent_node: dict[int, int]) -> list[np.ndarray]:
    world: dict[int, np.ndarray] = {}

    def get(n: int) -> np.ndarray:
        if n not in world:
            p = parent_node.get(n)
            world[n] = _node_local(gltf.nodes[n]) if p is None else get(p) @ _node_local(gltf.nodes[n])
        return world[n]

    return [get(n) for n in range(len(gltf.nodes))]


def _parents_first(parents: np.ndarray) -> list[int]:
    """A joint order with every parent before its children (depth first from the roots, file order kept)."""
    children: dict[int, list[int]] = {}
    for j, p in enumerate(parents):
        children.setdefault(int(p), []).append(j)
    order, stack = [], list(reversed(children.get(-1, [])))
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children.get(j, [])))
    return order


# --------------------------------------------------------------------------------------------------- UsdSkel

def _read_usdskel(path: str) -> tuple[SkinnedAsset, float, str]:
    from pxr import Usd, UsdGeom, UsdSkel

    stage = Usd.Stage.Open(path)
    if stage is None:
        raise CharacterFileError(f"{path}: not a readable USD stage")
    cache = UsdSkel.Cache()
    roots = [p for p in stage.Traverse() if p.IsA(UsdSkel.Root)]
    if not roots:
        raise CharacterFileError(f"{path}: the file has no skin (no UsdSkel SkelRoot); a character needs a skinned "
                                 f"body")
    bindings = []
    for root in roots:
        cache.Populate(UsdSkel.Root(root), Usd.PrimDefaultPredicate)
        bindings += list(cache.ComputeSkelBindings(UsdSkel.Root(root), Usd.PrimDefaultPredicate))
    if not bindings:
        raise CharacterFileError(f"{path}: no mesh is bound to a Skeleton (SkelBindingAPI)")
    skeletons = {str(b.GetSkeleton().GetPrim().GetPath()) for b in bindings}
    if len(skeletons) > 1:
        raise CharacterFileError(f"{path}: meshes are bound to {len(skeletons)} skeletons; export one")
    skel = bindings[0].GetSkeleton()
    query = cache.GetSkelQuery(skel)
    joints = [str(j) for j in query.GetJointOrder()]
    parents = np.asarray(query.GetTopology().GetParentIndices(), dtype=np.int64)
    bind_attr = skel.GetBindTransformsAttr().Get()
    if bind_attr is None or len(bind_attr) != len(joints):
        raise CharacterFileError(f"{path}: Skeleton {skel.GetPath()} lacks bindTransforms for its {len(joints)} "
                                 f"joints")
    skel_world = np.array(UsdGeom.Xformable(skel.GetPrim()).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    bind = np.array([np.array(m) for m in bind_attr]) @ skel_world  # row vectors: joint -> skeleton -> world
    order = _parents_first(parents)
    remap = np.empty(len(order), dtype=np.int64)
    remap[order] = np.arange(len(order))
    asset = SkinnedAsset(path, [joints[i].rsplit("/", 1)[-1] for i in order],
                         np.array([remap[parents[i]] if parents[i] >= 0 else -1 for i in order]),
                         bind[order].transpose(0, 2, 1))
    from .garment import _triangulate

    import json

    stored = skel.GetPrim().GetCustomDataByKey(COLLIDERS_KEY)
    to_world = lambda p: p @ skel_world[:3, :3] + skel_world[3, :3]  # skeleton space -> world, row vectors
    asset.colliders = [(n, to_world(a), to_world(b), r) for n, a, b, r in
                       _colliders_from({COLLIDERS_KEY: json.loads(stored)} if stored else {}, path)]
    bound = set()
    for target in bindings[0].GetSkinningTargets():
        prim = target.GetPrim()
        mesh = UsdGeom.Mesh(prim)
        if not mesh:
            continue
        v, f = _usd_points_faces(mesh, path, _triangulate)
        geom_bind = np.array(target.GetGeomBindTransform(), dtype=np.float64) @ skel_world
        v = v @ geom_bind[:3, :3] + geom_bind[3, :3]
        ok, idx, wts = True, None, None
        res = target.ComputeJointInfluences()
        if res:
            idx, wts = res
            k = target.GetNumInfluencesPerComponent()
            idx = np.asarray(idx, dtype=np.int64).reshape(-1, k)
            wts = np.asarray(wts, dtype=np.float64).reshape(-1, k)
            mapper = target.GetJointMapper()
            if mapper and not mapper.IsIdentity():
                local = [str(j) for j in target.GetJointOrder()]
                where = {j: i for i, j in enumerate(joints)}
                idx = np.array([where[j] for j in local])[idx]
            if target.IsRigidlyDeformed():
                idx, wts = np.repeat(idx, len(v), axis=0), np.repeat(wts, len(v), axis=0)
            ok = len(idx) == len(v)
        if not ok:
            raise CharacterFileError(f"{path}: mesh {prim.GetPath()} has {len(idx)} influences for {len(v)} points")
        asset.meshes[str(prim.GetPath())] = SkinnedMesh(prim.GetName(), v, f, None if idx is None else remap[idx],
                                                        wts)
        bound.add(str(prim.GetPath()))
    for prim in stage.Traverse():  # meshes not bound to the skeleton (e.g. an unskinned garment)
        if prim.IsA(UsdGeom.Mesh) and str(prim.GetPath()) not in bound:
            v, f = _usd_points_faces(UsdGeom.Mesh(prim), path, _triangulate)
            xf = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
            asset.meshes[str(prim.GetPath())] = SkinnedMesh(prim.GetName(), v @ xf[:3, :3] + xf[3, :3], f)
    return asset, UsdGeom.GetStageMetersPerUnit(stage) * 100.0, str(UsdGeom.GetStageUpAxis(stage))


def _usd_points_faces(mesh, path: str, triangulate) -> tuple[np.ndarray, np.ndarray]:
    pts = mesh.GetPointsAttr().Get()
    counts = mesh.GetFaceVertexCountsAttr().Get()
    idx = mesh.GetFaceVertexIndicesAttr().Get()
    if pts is None or counts is None or idx is None:
        raise CharacterFileError(f"{path}: mesh {mesh.GetPath()} lacks points or faces")
    try:
        faces = triangulate(np.asarray(counts, dtype=np.int64), np.asarray(idx, dtype=np.int64), path)
    except ValueError as exc:
        raise CharacterFileError(str(exc)) from exc
    return np.asarray(pts, dtype=np.float64), faces
