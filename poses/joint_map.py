"""Joint-name maps from a user's skeleton to the project's pose space (SMPL's 24 joints, poses/skeleton.py).

Default maps for SMPL (as written by SMPL / SMPL-X exporters and by this project), Mixamo, CMU (BVH) and Unreal's
mannequin, for characters (sim/imported_character.py) and BVH animations (poses/animation.py) alike;
`character.joint_map` adds or overrides entries. Matching ignores case and a namespace prefix (`mixamorig:`).
A user joint with no entry is held at its bind pose and moves with its nearest mapped ancestor; a pose-space joint
no user joint maps to is held too (and may not be sampled).
"""

from __future__ import annotations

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


def resolve_joint_map(names: list[str], preset: str = "auto", extra: dict[str, str] | None = None,
                      where: str = "character") -> tuple[dict[str, str], str]:
    """Map each user joint name that has an entry to a pose-space joint: ({user name: SMPL name}, preset used).

    `preset` auto picks the default map that matches the most names; `extra` (user name -> SMPL name, or "" to
    hold a joint) is applied on top."""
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
            preset = "none"
    elif preset != "none" and preset not in DEFAULT_MAPS:
        raise JointMapError(f"{where}: unknown character.joint_names {preset!r} (use auto, none, "
                            f"{', '.join(DEFAULT_MAPS)})")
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
