"""Named settle presets (`--preset fast|balanced|accurate`), chosen from the benchmark's Pareto front and written to
configs/presets.toml by `clothgen bench --stage report`."""

from __future__ import annotations

import os
import tomllib

from .errors import UserError

PRESETS_FILE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs", "presets.toml")


def preset_overrides(name: str, path: str = PRESETS_FILE) -> list[str]:
    """`settle.key=value` overrides of a preset."""
    if not os.path.isfile(path):
        raise UserError(f"{path}: no presets yet (make bench on a CUDA machine writes them)")
    with open(path, "rb") as fh:
        presets = tomllib.load(fh)
    if name not in presets:
        raise UserError(f"{path}: unknown preset {name!r} (available: {', '.join(presets)})")
    out = []
    for k, v in presets[name].items():
        out.append(f'settle.{k}="{v}"' if isinstance(v, str) else f"settle.{k}={str(v).lower() if isinstance(v, bool) else v}")
    return out
