"""The rest drape: the authored garment settled once on the character's bind pose. Every pose starts from it and
every delta refers to it, so it must be at rest on the body where the garment was put (`drape_problem` says when
it is not). Kept by content (CLOTHGEN_CACHE_DIR/rest_drape): the full shirt's drape costs minutes on CPU, and every
bench stage, resumed dataset and stability map would otherwise settle the same drape again."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np

from .character import Character
from .content_cache import cache_path, content_key, store
from .garment import Garment
from .settings import (ClothMaterial, ContactSettings, DrapeSettings, QualityThresholds, SettleSettings,
                       contact_result_keys, settle_result_keys)
from .settle import BatchSettler


class DrapeError(ValueError):
    """The rest drape blew up, fell, or moved away from the authored placement (the message says which)."""


# settle settings a drape does not read (it has no transition, stages or start of its own): left out of its key
DRAPE_IGNORES = ("transition_s", "stages", "stage_max_frames", "max_frames", "tolerance_cm", "consecutive_frames",
                 "balanced_frames", "start", "unbiased_from", "frames_ahead", "hold_damping_rate")
# a garment in free fall feels only gravity: its net force is its weight at every vertex
FALLING_RESIDUAL = 0.9


def drape_settle_settings(settle: SettleSettings, drape: DrapeSettings) -> SettleSettings:
    """The settle settings the rest drape runs with: no transition, the drape's frame cap, stillness test and time
    step (the body does not move: nothing to carry). The drape starts in the air, where the unbiased guess is slow
    to fall: its kinetic energy rises frame after frame and trips the explosion verdict (H100, full shirt, 10
    substeps: after 15 frames), so it switches to that guess only once still. One world has no host work worth
    hiding, and the plain frame loop keeps one drape for either loop (settle.frames_ahead ends a frame later)."""
    return dataclasses.replace(settle, transition_s=0.0, stages=1, max_frames=drape.max_frames,
                               tolerance_cm=drape.tolerance_cm, consecutive_frames=drape.consecutive_frames,
                               balanced_frames=drape.consecutive_frames, hold_damping_rate=settle.damping_rate,
                               unbiased_from="still", skin_carry=False, substeps=drape.substeps or settle.substeps,
                               iterations=drape.iterations or settle.iterations, frames_ahead="off")


def drape_cache_path(garment: Garment, character: Character, material: ClothMaterial, contact: ContactSettings,
                     settle: SettleSettings, drape: DrapeSettings, device_name: str, versions: dict) -> str:
    """Content key of a rest drape: the mesh, the body, every setting the drape reads, the device and the versions."""
    effective = drape_settle_settings(settle, drape)
    settings = {k: v for k, v in settle_result_keys(dataclasses.asdict(effective)).items() if k not in DRAPE_IGNORES}
    contact_keys = contact_result_keys(dataclasses.asdict(contact))  # the capacity only sizes buffers
    meta = (json.dumps({"material": dataclasses.asdict(material), "contact": contact_keys,
                        "settle": settings, "drape": dataclasses.asdict(drape)}, sort_keys=True)
            + json.dumps([device_name, versions, "rest-v2"], sort_keys=True))
    key = content_key([np.asarray(garment.vertices, np.float64), np.asarray(garment.faces, np.int64),
                       np.asarray(character.offsets, np.float64),
                       np.array([(*c.a, *c.b, c.radius, c.bone) for c in character.proxies], np.float64)], meta)
    return cache_path("rest_drape", key)


MOVED_CM = 5.0  # a vertex the drape moved farther than this from where it was authored counts as moved


def placement_shift(rest: np.ndarray, authored: np.ndarray) -> dict[str, float]:
    """How far the drape moved the garment from its authored placement: the median vertex (cm) and the share of
    vertices that moved more than MOVED_CM (a garment sliding down moves most; one settling onto the body few)."""
    d = np.linalg.norm(rest - authored, axis=1)
    return {"shift_cm": float(np.median(d)), "moved_share": float(np.mean(d > MOVED_CM))}


def settle_rest_drape(garment: Garment, character: Character, material: ClothMaterial, contact: ContactSettings,
                      settle: SettleSettings, drape: DrapeSettings, device: str,
                      versions: dict | None = None) -> tuple[np.ndarray, dict]:
    """(rest drape (V, 3) cm, status): converged, frames, residual_cm, force_residual(_p99), wall_s, shift_cm (the
    median distance from the authored placement) and `cached` when it was read back. Raises DrapeError on NaN."""
    import warp as wp

    cached = drape_cache_path(garment, character, material, contact, settle, drape, wp.get_device(device).name,
                              versions or {})
    if os.path.isfile(cached):
        with np.load(cached) as data:
            rest = data["rest"].astype(np.float64)
            return rest, {**json.loads(str(data["status"])), **placement_shift(rest, garment.vertices),
                          "cached": True}
    s = drape_settle_settings(settle, drape)
    settler = BatchSettler(garment.vertices, garment.faces, character, 1, material, contact, s, device)
    r = settler.run(garment.vertices, character.bind_rotations[None])
    if r.non_finite[0]:
        raise DrapeError(f"{garment.source}: the rest drape blew up (NaN); check the material and settle settings")
    rest = r.positions[0]
    status = {"converged": bool(r.converged[0]), "frames": int(r.frames[0]),
              "residual_cm": float(r.residual_cm[0]), "force_residual": float(r.force_residual[0]),
              "force_residual_p99": float(r.force_residual_p99[0]), "wall_s": r.wall_s,
              "failure": r.failure[0] if r.failure else "", **placement_shift(rest, garment.vertices)}
    store(cached, {"rest": rest, "status": np.array(json.dumps(status))})
    return rest, status


def drape_problem(garment: Garment, status: dict, thresholds: QualityThresholds) -> tuple[str, str]:
    """(error, warning) about a rest drape, '' when none: an error when it moved away from the authored placement
    or fell (not at rest, and its net force near its weight: nothing holds it up); a warning when it is only
    still moving a little."""
    shift = status.get("shift_cm", 0.0)
    moved = status.get("moved_share", 0.0)
    if shift > thresholds.max_drape_shift_cm or moved > thresholds.max_drape_moved_share:
        return (f"{garment.source}: the rest drape moved the garment {shift:.1f} cm (median) from where it was "
                f"authored, {100 * moved:.0f} % of it more than {MOVED_CM:g} cm (quality.max_drape_shift_cm = "
                f"{thresholds.max_drape_shift_cm:g}, max_drape_moved_share = {thresholds.max_drape_moved_share:g}): "
                f"it does not stay on the body; check garment.offset, garment.units and its size"), ""
    if status["converged"]:
        return "", ""
    if status.get("failure"):  # stopped in flight (an explosion verdict), not at the frame cap
        return (f"{garment.source}: the rest drape stopped after {status['frames']} frames: {status['failure']}; "
                f"check the material and settle settings (settle.substeps, settle.energy_growth_frames)"), ""
    residual = status.get("force_residual", np.inf)
    if residual >= FALLING_RESIDUAL:
        return (f"{garment.source}: the rest drape did not come to rest in {status['frames']} frames: nothing holds "
                f"it up (net force {residual:.3g} x weight, moving {status['residual_cm']:.4f} cm/frame); check "
                f"garment.offset, garment.units and its size, or raise drape.max_frames"), ""
    return "", (f"rest drape: not still after {status['frames']} frames (moving {status['residual_cm']:.4f} cm/frame, "
                f"net force {residual:.3f} x weight); continuing")
