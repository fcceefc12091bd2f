"""Capsule colliders fitted to a skinned body, bone by bone, with a report of how well each fits the surface.

For each pose-space bone, the body vertices it drives most fix a frame: the axis runs to the bone's child joint (or
its spine child, or along the points' principal direction), the section is measured across it. A first guess: a
round section gets one capsule whose radius is a low percentile of the distances from the axis, a wide, flat one (a
torso) two side by side, as the built-in mannequin has, a section that changes along the bone (a forearm) is split
in two. Then least squares fits the capsules' ends and radii to the bone's surface, a capsule poking through the
skin (its own bone's or any other's) weighted more than a gap, and a last shrink keeps it inside its bone's skin.
Each fit is checked against the bone's own vertices: the gap (surface outside the capsules) and the overshoot
(capsule outside the surface), in cm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from poses.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS

from .character import Character
from .proxies import Capsule, MeshCollider, capsule_from_bind, capsule_sdf

MIN_VERTICES = 12  # a bone driving fewer vertices most gets its capsule from the vertices it shares, or its length
SHARED_WEIGHT = 0.25  # ... the vertices it moves by this weight or more (merged with its neighbours' share)
MOVES_WEIGHT = 0.1  # a bone moves the skin (and a garment whose weights come from it) where it weighs this much
FLAT_ASPECT = 1.3  # section width / depth above which two side-by-side capsules replace one
TAPER = 1.35  # radius ratio along the bone above which it is split in two
POOR_FIT_CM = 1.5
OVERSHOOT_CM = 0.3  # a capsule may lie this far outside the body surface ...
OUTSIDE_SHARE = 0.01  # ... at this share of the surface points near it  # a fit whose 90th-percentile |gap| passes this is reported as poor


@dataclass(frozen=True)
class ColliderFit:
    bone: str
    vertices: int  # body vertices the bone drives most
    capsules: tuple[Capsule, ...]  # T-pose coordinates (as Character.proxies)
    max_gap_cm: float  # largest distance of the bone's surface outside its capsules
    max_overshoot_cm: float  # deepest a bone's surface point lies inside its capsules
    p90_error_cm: float
    source: str = "own"  # own: its own vertices; shared: those it shares with neighbours; bone: its length

    @property
    def poor(self) -> bool:
        return self.p90_error_cm > POOR_FIT_CM

    def describe(self) -> str:
        verdict = "poor fit: character.body_mesh = poor adds the body surface here" if self.poor else "ok"
        how = {"own": "", "shared": " shared with its neighbours", "bone": " along the bone"}[self.source]
        return (f"{self.bone}: {len(self.capsules)} capsule(s) on {self.vertices} vertices{how}, max gap "
                f"{self.max_gap_cm:.2f} cm, max overshoot {self.max_overshoot_cm:.2f} cm ({verdict})")


def _frame(points: np.ndarray, axis_hint: np.ndarray | None) -> np.ndarray:
    """Rows (a1, a2, a3): the bone axis, then the section's wide and narrow directions."""
    centred = points - points.mean(axis=0)
    if axis_hint is None:
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        a1 = vt[0]
    else:
        a1 = axis_hint / np.linalg.norm(axis_hint)
    flat = centred - np.outer(centred @ a1, a1)
    _, _, vt = np.linalg.svd(flat, full_matrices=False)
    a2 = vt[0] - a1 * (vt[0] @ a1)
    a2 /= np.linalg.norm(a2)
    return np.stack([a1, a2, np.cross(a1, a2)])


def _capsules_for(points: np.ndarray, frame: np.ndarray, percentile: float, allowed: int) -> list[tuple]:
    """[(a, b, radius)] in the points' space. The section is measured on the bone's middle (20-80 % of its length):
    near the joints the surface turns into the neighbouring bone's."""
    local = points @ frame.T
    t = local[:, 0]
    t_lo, t_hi = t.min(), t.max()
    u = (t - t_lo) / max(t_hi - t_lo, 1e-9)
    mid = (u > 0.2) & (u < 0.8)
    if mid.sum() < MIN_VERTICES:
        mid = np.ones(len(t), dtype=bool)
    lo, hi = np.percentile(local[mid, 1:], [2.0, 98.0], axis=0)
    centre = 0.5 * (lo + hi)  # the middle of the section's extent (a median drifts where a neighbour cuts it)
    sec = local[:, 1:] - centre
    width, depth = 0.5 * (hi - lo)
    if allowed >= 2 and width > FLAT_ASPECT * depth:  # two side by side: each as deep as the section
        r = float(np.percentile(np.abs(sec[mid, 1]), 80.0))  # the front and back faces, a little inside
        shift = max(width - r, 0.0)
        return [_segment(np.array([0.0, centre[0] + s * shift, centre[1]]), t_lo, t_hi, r, frame)
                for s in (-1.0, 1.0)]
    radial = np.linalg.norm(sec, axis=1)
    c = np.array([0.0, centre[0], centre[1]])
    pulls = lambda r: (_end_pull(t, radial, t_lo, r), _end_pull(t, radial, t_hi, r))
    if allowed >= 2:  # taper: split where the section changes
        first, second = mid & (u < 0.5), mid & (u >= 0.5)
        if first.sum() >= MIN_VERTICES and second.sum() >= MIN_VERTICES:
            r_lo, r_hi = np.percentile(radial[first], percentile), np.percentile(radial[second], percentile)
            if max(r_lo, r_hi) > TAPER * max(min(r_lo, r_hi), 1e-6):
                t_mid = 0.5 * (t_lo + t_hi)
                return [_segment(c, t_lo, t_mid, float(r_lo), frame, keep_end=True, pulls=pulls(float(r_lo))),
                        _segment(c, t_mid, t_hi, float(r_hi), frame, keep_start=True, pulls=pulls(float(r_hi)))]
    r = float(np.percentile(radial[mid], percentile))
    return [_segment(c, t_lo, t_hi, r, frame, pulls=pulls(r))]


CAP_RADIAL = 0.66  # median distance from the axis, as a share of r, of a hemispherical cap's outer r/2


def _end_pull(t: np.ndarray, radial: np.ndarray, end: float, r: float) -> float:
    """How far to pull a segment end in from the points' extreme `end`: r where the surface closes in a round cap,
    0 where it is cut off still at full radius (the neighbouring bone takes over)."""
    zone = np.abs(t - end) < 0.5 * r
    if zone.sum() < 3 or r <= 0:
        return r
    closing = (1.0 - np.median(radial[zone]) / r) / (1.0 - CAP_RADIAL)
    return float(np.clip(closing, 0.0, 1.0) * r)


def _segment(c: np.ndarray, t0: float, t1: float, r: float, frame: np.ndarray, keep_start: bool = False,
             keep_end: bool = False, pulls: tuple[float, float] | None = None) -> tuple:
    """A capsule whose caps reach t0 and t1 (an inner end of a split keeps its place, so the halves meet)."""
    p0, p1 = pulls if pulls is not None else (r, r)
    s0 = t0 if keep_start else t0 + p0
    s1 = t1 if keep_end else t1 - p1
    if s1 < s0:
        s0 = s1 = 0.5 * (t0 + t1)
    a = (c + np.array([s0, 0.0, 0.0])) @ frame
    b = (c + np.array([s1, 0.0, 0.0])) @ frame
    return a, b, r


OVERSHOOT_WEIGHT = 3.0  # the refit weighs a capsule poking through the skin this much more than a gap
REFINE_POINTS = 1500  # the refit samples at most this many of the bone's vertices
OTHER_POINTS = 6000  # ... and this many of the rest of the body's


def _refine(caps: list[tuple], pts: np.ndarray, others: np.ndarray) -> list[tuple]:
    """Least-squares fit of the capsules' ends and radii to the bone's surface points: residual = signed distance
    to the union (positive outside), overshoot weighted more, so the capsules hug the skin from inside; and no
    capsule may swallow the rest of the body's surface (`others`, points of other bones) by more than
    OVERSHOOT_CM: it would poke through the skin there."""
    from scipy.optimize import least_squares

    rng = np.random.default_rng(0)
    sample = pts if len(pts) <= REFINE_POINTS else pts[rng.choice(len(pts), REFINE_POINTS, replace=False)]
    # all of the body: a capsule that grows may reach any part of it
    near = others if len(others) <= OTHER_POINTS else others[rng.choice(len(others), OTHER_POINTS, replace=False)]
    x0 = np.concatenate([np.concatenate([a, b, [r]]) for a, b, r in caps])
    n = len(caps)

    def residual(x: np.ndarray) -> np.ndarray:
        c = x.reshape(n, 7)
        d = capsule_sdf(sample, c[:, 0:3], c[:, 3:6], np.abs(c[:, 6])).min(axis=1)
        own = np.where(d < 0.0, OVERSHOOT_WEIGHT * d, d)
        if not len(near):
            return own
        e = capsule_sdf(near, c[:, 0:3], c[:, 3:6], np.abs(c[:, 6])).min(axis=1)
        return np.concatenate([own, OVERSHOOT_WEIGHT * np.minimum(e + OVERSHOOT_CM, 0.0)])

    scale = max(float(np.ptp(sample, axis=0).max()), 1.0)
    fit = least_squares(residual, x0, x_scale=scale * 0.1, max_nfev=200 * len(x0), loss="soft_l1",
                        f_scale=0.5)
    if not fit.success or np.mean(residual(fit.x) ** 2) >= np.mean(residual(x0) ** 2):
        return caps
    c = fit.x.reshape(n, 7)
    return [(c[k, 0:3], c[k, 3:6], float(abs(c[k, 6]))) for k in range(n)]


def _p90(caps: list[tuple], pts: np.ndarray) -> float:
    d = capsule_sdf(pts, np.array([c[0] for c in caps]), np.array([c[1] for c in caps]),
                    np.array([c[2] for c in caps])).min(axis=1)
    return float(np.percentile(np.abs(d), 90.0))


def _side_by_side(cap: tuple, frame: np.ndarray) -> list[tuple]:
    """Two capsules in place of one, half a radius either side along the section's wide direction."""
    a, b, r = cap
    shift = 0.5 * r * frame[1]
    return [(a - shift, b - shift, 0.8 * r), (a + shift, b + shift, 0.8 * r)]


def _inside_surface(capsule: tuple, surface: np.ndarray) -> tuple:
    """Shrink a capsule until no more than OUTSIDE_SHARE of its bone's surface points lie deeper than
    OVERSHOOT_CM inside it: a collider that pokes through the skin would push a garment authored on that skin."""
    a, b, r = capsule
    d = capsule_sdf(surface, a[None], b[None], np.array([r]))[:, 0]
    near = d < r  # points the capsule could reach when shrunk
    if near.sum() == 0:
        return capsule
    depth = -np.percentile(d[near], 100.0 * OUTSIDE_SHARE)
    return a, b, float(max(r - max(depth - OVERSHOOT_CM, 0.0), 0.25 * r))


# bones with several children whose axis is the spine's: their sections are the torso's horizontal ones
CHAIN_CHILD = {"pelvis": "spine1", "spine3": "neck"}


def _axis_hint(j: int, bind_pos: np.ndarray) -> np.ndarray | None:
    """The direction to the bone's only child joint (or its spine child), when that bone has nonzero length."""
    kids = [c for c in range(NUM_JOINTS) if PARENTS[c] == j]
    if JOINT_NAMES[j] in CHAIN_CHILD:
        kids = [JOINT_NAMES.index(CHAIN_CHILD[JOINT_NAMES[j]])]
    if len(kids) != 1:
        return None
    d = bind_pos[kids[0]] - bind_pos[j]
    return d if np.linalg.norm(d) > 1.0 else None


def fit_colliders(vertices: np.ndarray, faces: np.ndarray, indices: np.ndarray, weights: np.ndarray,
                  character: Character, capsules_per_bone: int = 2, percentile: float = 30.0,
                  refine: bool = True) -> list[ColliderFit]:
    """Capsules per pose-space bone for a body in the bind pose (`indices`/`weights`: pose-space skin weights,
    strongest first). `character` supplies the T-pose <-> bind maps. `refine`: the first guess is then fitted to
    the bone's surface by least squares (capsule ends and radii)."""
    del faces  # the surface is judged at its vertices
    bind = character.fk(character.bind_rotations)
    bind_pos = bind.position
    dominant = indices[np.arange(len(indices)), np.argmax(weights, axis=1)]
    fits = []
    for j in range(NUM_JOINTS):
        sel, source = dominant == j, "own"
        share = np.where(indices == j, weights, 0.0).sum(axis=1)
        if sel.sum() < MIN_VERTICES:  # a small bone (a wrist, a collar on a coarse skin): what it shares
            sel, source = share >= SHARED_WEIGHT, "shared"
        if sel.sum() < MIN_VERTICES:  # still too few to fit a section: a capsule along the bone
            caps = _along_bone(j, bind_pos, vertices[share >= MOVES_WEIGHT], percentile)
            if caps is None:
                continue
            sel, source = share >= MOVES_WEIGHT, "bone"
            pts = vertices[sel]
        else:
            pts = vertices[sel]
            frame = _frame(pts, _axis_hint(j, bind_pos))
            caps = _capsules_for(pts, frame, percentile, capsules_per_bone)
        if refine and source != "bone":
            others = vertices[~sel]
            caps = _refine(caps, pts, others)
            if len(caps) == 1 and capsules_per_bone >= 2 and _p90(caps, pts) > POOR_FIT_CM:
                pair = _refine(_side_by_side(caps[0], frame), pts, others)  # a flatter section than guessed
                if _p90(pair, pts) < _p90(caps, pts):
                    caps = pair
        caps = [_inside_surface(c, pts) for c in caps]
        pa = np.array([c[0] for c in caps])
        pb = np.array([c[1] for c in caps])
        r = np.array([c[2] for c in caps])
        sdf = capsule_sdf(pts, pa, pb, r).min(axis=1)
        capsules = tuple(capsule_from_bind(f"{JOINT_NAMES[j]}_{k}", j, a, b, rad, bind.matrix[j])
                         for k, (a, b, rad) in enumerate(caps))
        fits.append(ColliderFit(JOINT_NAMES[j], int(sel.sum()), capsules, float(max(sdf.max(), 0.0)),
                                float(max(-sdf.min(), 0.0)), float(np.percentile(np.abs(sdf), 90.0)), source))
    return fits


def _along_bone(j: int, bind_pos: np.ndarray, moved: np.ndarray, percentile: float) -> list[tuple] | None:
    """One capsule from the joint to its child, as thick as the skin the bone moves (a low percentile of those
    vertices' distances from the bone); None for a bone without a child or with almost no skin."""
    axis = _axis_hint(j, bind_pos)
    if axis is None or len(moved) < 3:
        return None
    a, b = bind_pos[j], bind_pos[j] + axis
    r = float(np.percentile(capsule_sdf(moved, a[None], b[None], np.zeros(1))[:, 0], percentile))
    return [(a, b, r)] if r > 0.1 else None


def uncovered_bones(indices: np.ndarray, weights: np.ndarray, capsule_bones: set[int]) -> list[tuple[str, int]]:
    """[(bone, vertices it moves)] for every bone that moves the skin (MOVES_WEIGHT) but has no capsule: a
    garment whose weights come from the skin moves with it, and the cloth can pass through it there."""
    out = []
    for j in range(NUM_JOINTS):
        moved = int((np.where(indices == j, weights, 0.0).sum(axis=1) >= MOVES_WEIGHT).sum())
        if moved and j not in capsule_bones:
            out.append((JOINT_NAMES[j], moved))
    return out


def mesh_colliders(vertices: np.ndarray, faces: np.ndarray, indices: np.ndarray, weights: np.ndarray,
                   character: Character, bones: list[str]) -> tuple[MeshCollider, ...]:
    """The body surface of each of `bones` as a rigid piece on that bone, in T-pose coordinates: every face with a
    vertex the bone drives most (so neighbouring pieces overlap by one ring of faces and leave no crack at the
    joint while the bones bend). The body is in the bind pose; `indices`/`weights` are pose-space skin weights."""
    bind = character.fk(character.bind_rotations).matrix
    dominant = indices[np.arange(len(indices)), np.argmax(weights, axis=1)]
    out = []
    for name in bones:
        j = JOINT_NAMES.index(name)
        keep = np.flatnonzero((dominant[faces] == j).any(axis=1))
        if len(keep) == 0:
            continue
        used, local = np.unique(faces[keep], return_inverse=True)
        m = bind[j]  # T-pose -> bind of this bone: rotation | translation
        tpose = (vertices[used] - m[:, 3]) @ m[:, :3]
        out.append(MeshCollider(f"{name}_mesh", j, tpose.astype(np.float32),
                                local.reshape(-1, 3).astype(np.int32)))
    return tuple(out)
