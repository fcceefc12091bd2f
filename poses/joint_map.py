"""Joint-name maps from a user's skeleton to the project's pose space (SMPL's 24 joints, poses/skeleton.py).

Default maps for SMPL (as written by SMPL / SMPL-X exporters and by this project), Mixamo, CMU (BVH) and Unreal's
mannequin, for characters (sim/imported_character.py) and BVH animations (poses/animation.py) alike; a skeleton
whose names match none of them (`joint_0` ... in COLLADA-converted files such as Khronos' CesiumMan) is mapped by
its shape (`structural_joint_map`); `character.joint_map` adds or overrides entries. Matching ignores case and a
namespace prefix (`mixamorig:`).
A user joint with no entry is held at its bind pose and moves with its nearest mapped ancestor; a pose-space joint
no user joint maps to is held too (and may not be sampled).
"""

from __future__ import annotations

import numpy as np

from .skeleton import JOINT_NAMES

_SIDES = (("left", "L", "Left", "l"), ("right", "R", "Right", "r"))


def _sided(template: dict[str, str]) -> dict[str, str]:
    """Expand '{S}'-style templates for both sides: {'{Side}Arm': '{side}_shoulder'} -> LeftArm, RightArm."""
    out = {}
    for key, value in template.items():
        if "{" not in key:
            out[key] = value
            continue
        for side, s, side_cap, lower in _SIDES:
            out[key.format(S=s, Side=side_cap, s=lower)] = value.format(side=side)
    return out


SMPL = {**{n: n for n in JOINT_NAMES}, **_sided({
    "Pelvis": "pelvis", "{S}_Hip": "{side}_hip", "Spine1": "spine1", "{S}_Knee": "{side}_knee", "Spine2": "spine2",
    "{S}_Ankle": "{side}_ankle", "Spine3": "spine3", "{S}_Foot": "{side}_foot", "Neck": "neck",
    "{S}_Collar": "{side}_collar", "Head": "head", "{S}_Shoulder": "{side}_shoulder", "{S}_Elbow": "{side}_elbow",
    "{S}_Wrist": "{side}_wrist", "{S}_Hand": "{side}_hand"})}

MIXAMO = _sided({
    "Hips": "pelvis", "{Side}UpLeg": "{side}_hip", "{Side}Leg": "{side}_knee", "{Side}Foot": "{side}_ankle",
    "{Side}ToeBase": "{side}_foot", "Spine": "spine1", "Spine1": "spine2", "Spine2": "spine3", "Neck": "neck",
    "Head": "head", "{Side}Shoulder": "{side}_collar", "{Side}Arm": "{side}_shoulder",
    "{Side}ForeArm": "{side}_elbow", "{Side}Hand": "{side}_wrist"})

# CMU's BVH differs from Mixamo only in the spine: LowerBack, Spine, Spine1
CMU = {k: v for k, v in MIXAMO.items() if not k.startswith("Spine")} | {
    "LowerBack": "spine1", "Spine": "spine2", "Spine1": "spine3"}

# UE4's mannequin has spine_01..03; UE5's has spine_01..05 (04 and 05 are then held and follow spine_03)
UNREAL = _sided({
    "pelvis": "pelvis", "thigh_{s}": "{side}_hip", "calf_{s}": "{side}_knee", "foot_{s}": "{side}_ankle",
    "ball_{s}": "{side}_foot", "spine_01": "spine1", "spine_02": "spine2", "spine_03": "spine3", "neck_01": "neck",
    "head": "head", "clavicle_{s}": "{side}_collar", "upperarm_{s}": "{side}_shoulder",
    "lowerarm_{s}": "{side}_elbow", "hand_{s}": "{side}_wrist"})

DEFAULT_MAPS = {"smpl": SMPL, "mixamo": MIXAMO, "cmu": CMU, "unreal": UNREAL}


class JointMapError(ValueError):
    """A joint map that cannot drive the skeleton; the message names the file and the problem."""


def _key(name: str) -> str:
    return name.rsplit(":", 1)[-1].lower()


def _chain(children: list[list[int]], size: np.ndarray, start: int) -> list[int]:
    """The main chain from `start`: at each joint on to the child with the largest subtree (a limb past its twist
    bones and fingers), to a leaf."""
    out = [start]
    while children[out[-1]]:
        out.append(max(children[out[-1]], key=lambda c: size[c]))
    return out


def _limb(origin: np.ndarray, chain: list[int], pos: np.ndarray) -> tuple[int, int, int, int | None, int | None]:
    """(base, upper, lower, end-1, end+1) of a limb: its two longest consecutive bones are the upper and lower limb
    (upper arm and forearm, thigh and shin), whatever twist, roll or zero-length joints a rig puts around them."""
    pts = np.vstack([origin, pos[chain]])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)  # seg[i]: from pts[i] to pts[i + 1] = chain[i]
    if len(chain) < 3:
        raise ValueError("a limb of fewer than three joints")
    k = int(np.argmax(seg[1:-1] + seg[2:])) + 1  # bones chain[k-1] -> chain[k] -> chain[k+1]
    before = chain[k - 2] if k >= 2 else None
    after = chain[k + 2] if k + 2 < len(chain) else None
    return chain[k - 1], chain[k], chain[k + 1], before, after


def structural_joint_map(names: list[str], parents: np.ndarray, positions: np.ndarray,
                         where: str = "character") -> dict[str, str]:
    """{user name: SMPL name} from the skeleton's shape alone, for rigs whose names match no default map.

    The pelvis is the first joint below the root with three or more children; of those, the spine is the child
    whose subtree branches again (chest: neck and two arms) and the legs the two reaching farthest the other way.
    Along each limb the two longest consecutive bones are the upper and lower limb; the spine's joints share
    spine1-3 (the branching one is spine3, where the collars hang). Left and right come from the feet: forward is
    ankle-to-toe, the character's left is up x forward (up: pelvis to chest), as in SMPL (left = +X facing +Z).
    Every judgement is the file's geometry, not its frame, so a Z-up or sideways-facing file maps too."""
    n = len(names)
    parents = np.asarray(parents)
    pos = np.asarray(positions, dtype=float)
    children: list[list[int]] = [[] for _ in range(n)]
    for j, p in enumerate(parents):
        if p >= 0:
            children[int(p)].append(j)
    size = np.ones(n, dtype=int)
    for j in range(n - 1, -1, -1):  # parents come before children
        if parents[j] >= 0:
            size[parents[j]] += size[j]

    def fail(why: str) -> JointMapError:
        return JointMapError(f"{where}: no joint name matches a known map (smpl, mixamo, cmu, unreal) and the "
                             f"skeleton's shape does not say which joint is which ({why}); set character.joint_map "
                             f"(your joint -> pose-space joint, e.g. {{{names[0]!r} = \"pelvis\"}})")

    roots = [j for j in range(n) if parents[j] < 0]
    if not roots:
        raise fail("no root joint")
    pelvis = max(roots, key=lambda r: size[r])
    while len(children[pelvis]) == 1:
        pelvis = children[pelvis][0]
    if len(children[pelvis]) < 3:
        raise fail("no joint with a spine and two legs below it")

    def branch_on(start: int) -> int | None:
        for j in _chain(children, size, start):
            if len(children[j]) >= 3:
                return j
        return None

    spine_child = max((c for c in children[pelvis] if branch_on(c) is not None), key=lambda c: size[c],
                      default=None)
    if spine_child is None:
        raise fail("no spine that branches into a neck and two arms")
    chest = branch_on(spine_child)
    spine_path = _chain(children, size, spine_child)
    spine = spine_path[:spine_path.index(chest) + 1]
    up = pos[chest] - pos[pelvis]
    if np.linalg.norm(up) < 1e-9:
        raise fail("the chest sits on the pelvis")
    up /= np.linalg.norm(up)
    reach = lambda c: min(float(pos[j] @ up) for j in _chain(children, size, c))
    legs = sorted((c for c in children[pelvis] if c != spine_child), key=reach)[:2]
    head_child = max(children[chest], key=lambda c: max(float(pos[j] @ up) for j in _chain(children, size, c)))
    arm_ends = lambda c: max(float(np.linalg.norm(pos[j] - pos[chest])) for j in _chain(children, size, c))
    arms = sorted((c for c in children[chest] if c != head_child), key=arm_ends)[-2:]
    try:
        leg_parts = [_limb(pos[pelvis], _chain(children, size, c), pos) for c in legs]
        arm_parts = [_limb(pos[chest], _chain(children, size, c), pos) for c in arms]
    except ValueError as exc:
        raise fail(str(exc)) from None
    if any(part[4] is None for part in leg_parts):
        raise fail("the legs end at the ankles: no toe joint tells forward from back")
    forward = sum(pos[part[4]] - pos[part[2]] for part in leg_parts)
    forward = forward - (forward @ up) * up
    if np.linalg.norm(forward) < 1e-3 * np.linalg.norm(pos[chest] - pos[pelvis]):
        raise fail("the feet point nowhere")
    left = np.cross(up, forward / np.linalg.norm(forward))
    side = lambda j: "left" if (pos[j] - pos[pelvis]) @ left > 0 else "right"  # j: a knee or an elbow
    if {side(p[1]) for p in leg_parts} != {"left", "right"} or {side(p[1]) for p in arm_parts} != {"left", "right"}:
        raise fail("the limbs are not one on each side")
    out = {names[pelvis]: "pelvis", names[chest]: "spine3"}
    if len(spine) >= 2:
        out[names[spine[0]]] = "spine1"
    if len(spine) >= 3:
        out[names[spine[(len(spine) - 1) // 2]]] = "spine2"
    neck = _chain(children, size, head_child)
    out[names[neck[0]]] = "neck"
    if len(neck) >= 2:
        out[names[neck[1]]] = "head"
    for hip, knee, ankle, _, foot in leg_parts:
        s = side(knee)
        out.update({names[hip]: f"{s}_hip", names[knee]: f"{s}_knee", names[ankle]: f"{s}_ankle",
                    names[foot]: f"{s}_foot"})
    for shoulder, elbow, wrist, collar, hand in arm_parts:
        s = side(elbow)
        out.update({names[shoulder]: f"{s}_shoulder", names[elbow]: f"{s}_elbow", names[wrist]: f"{s}_wrist"})
        if collar is not None:
            out[names[collar]] = f"{s}_collar"
        if hand is not None:
            out[names[hand]] = f"{s}_hand"
    return out


def resolve_joint_map(names: list[str], preset: str = "auto", extra: dict[str, str] | None = None,
                      where: str = "character", parents: np.ndarray | None = None,
                      positions: np.ndarray | None = None) -> tuple[dict[str, str], str]:
    """Map each user joint name that has an entry to a pose-space joint: ({user name: SMPL name}, preset used).

    `preset` auto picks the default map that matches the most names, or, when none matches a name and the
    skeleton is given (`parents`, bind `positions`), the skeleton's shape ("structure"); `extra` (user name ->
    SMPL name, or "" to hold a joint) is applied on top."""
    extra = dict(extra or {})
    for user, smpl in extra.items():
        if smpl and smpl not in JOINT_NAMES:
            raise JointMapError(f"{where}: character.joint_map maps {user!r} to {smpl!r}, not a pose-space joint "
                                f"(known: {', '.join(JOINT_NAMES)})")
        if user not in names:
            raise JointMapError(f"{where}: character.joint_map names {user!r}, not a joint of the skeleton "
                                f"(joints: {', '.join(names[:12])}{', ...' if len(names) > 12 else ''})")
    if preset == "auto":
        scores = {k: sum(_key(n) in {_key(m) for m in table} for n in names) for k, table in DEFAULT_MAPS.items()}
        preset = max(scores, key=scores.get)
        if scores[preset] == 0:
            preset = "structure" if parents is not None and positions is not None else "none"
    elif preset not in ("none", "structure") and preset not in DEFAULT_MAPS:
        raise JointMapError(f"{where}: unknown character.joint_names {preset!r} (use auto, none, structure, "
                            f"{', '.join(DEFAULT_MAPS)})")
    if preset == "structure":
        if parents is None or positions is None:
            raise JointMapError(f"{where}: character.joint_names = 'structure' needs the skeleton")
        out = structural_joint_map(names, parents, positions, where)
    else:
        table = {_key(k): v for k, v in DEFAULT_MAPS.get(preset, {}).items()}
        out = {n: table[_key(n)] for n in names if _key(n) in table}
    for user, smpl in extra.items():
        if smpl:
            out[user] = smpl
        else:
            out.pop(user, None)
    taken: dict[str, str] = {}
    for user, smpl in out.items():
        if smpl in taken:
            raise JointMapError(f"{where}: joints {taken[smpl]!r} and {user!r} both map to {smpl!r}; map one of "
                                f"them to \"\" in character.joint_map")
        taken[smpl] = user
    if "pelvis" not in taken:
        raise JointMapError(f"{where}: no joint maps to the pose-space root 'pelvis' (map {preset!r}); set "
                            f"character.joint_map, e.g. {{{names[0]!r} = \"pelvis\"}}")
    return out, preset
