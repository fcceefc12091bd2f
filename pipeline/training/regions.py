"""Garment regions for the per-region model (train.regions = bone_groups; Unreal's Neural Morph Model "local mode"):
one PCA and one MLP per bone group, each fed only the joints that move it, blended by skin weight.

A vertex's share of a region is the sum of its skin weights on the region's bones (the shares of a vertex sum to
one), so the blend of perfect regional predictions is the truth. A region whose bones have no posed joint of their
own (the legs, for a T-shirt) is folded into the torso.
"""

from __future__ import annotations

import numpy as np

from poses.selection import BONE_GROUPS
from poses.skeleton import JOINT_NAMES, PARENTS

MIN_SHARE = 0.05  # a region no vertex belongs to by more than this is left out (its weight goes to the others)


def region_joints(group: str, feature_joints: list[str] | tuple[str, ...]) -> list[str]:
    """The posed joints that move `group`: its own and their ancestors; the torso gets every posed joint (raised
    arms lift the hem)."""
    if group == "torso":
        return list(feature_joints)
    keep = set()
    for j in BONE_GROUPS[group]:
        i = JOINT_NAMES.index(j)
        while i >= 0:
            keep.add(JOINT_NAMES[i])
            i = PARENTS[i]
    return [j for j in feature_joints if j in keep]


def region_shares(skin_indices: np.ndarray, skin_weights: np.ndarray,
                  feature_joints: list[str] | tuple[str, ...]) -> dict[str, np.ndarray]:
    """Per region, each vertex's share (V,) in [0, 1]; the shares of a vertex sum to one."""
    group_of = {j: g for g, js in BONE_GROUPS.items() for j in js}
    shares: dict[str, np.ndarray] = {}
    for g in BONE_GROUPS:
        bones = [i for i, j in enumerate(JOINT_NAMES) if group_of.get(j, "torso") == g]
        shares[g] = np.where(np.isin(skin_indices, bones), skin_weights, 0.0).sum(axis=1)
    for g in [g for g in shares if g != "torso" and (shares[g].max() <= MIN_SHARE
                                                      or not region_joints(g, feature_joints))]:
        shares["torso"] = shares["torso"] + shares.pop(g)
    total = np.maximum(sum(shares.values()), 1e-12)
    return {g: s / total for g, s in shares.items()}
