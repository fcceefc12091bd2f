"""Named settle presets (`--preset fast|balanced|accurate`), chosen from the benchmark's Pareto front and written to
configs/presets.toml by `clothgen bench --stage report`."""

from __future__ import annotations

import os
import tomllib

from pipeline.errors import UserError

PRESETS_FILE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs", "presets.toml")


def preset_edits(name: str, path: str = PRESETS_FILE) -> list[tuple[str, object]]:
    """The preset's settings as typed config edits ("settle.key", value)."""
    if not os.path.isfile(path):
        raise UserError(f"{path}: no presets yet (make bench on a CUDA machine writes them)")
    with open(path, "rb") as fh:
        presets = tomllib.load(fh)
    if name not in presets:
        raise UserError(f"{path}: unknown preset {name!r} (available: {', '.join(presets)})")
    return [(f"settle.{k}", v) for k, v in presets[name].items()]
