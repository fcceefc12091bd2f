"""Results kept between runs by the content that made them (remeshes, rest drapes), under CLOTHGEN_CACHE_DIR
(default ~/.cache/clothgen). A key covers every input, so a stale entry is never read; a read-only cache only costs
the recomputation."""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Iterable

import numpy as np

from poses.atomic import save_npz_atomic

log = logging.getLogger(__name__)


def cache_root() -> str:
    return os.environ.get("CLOTHGEN_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "clothgen"))


def content_key(arrays: Iterable[np.ndarray], meta: str) -> str:
    """sha256 (hex) of the arrays' bytes, in order, then of `meta` (settings, versions, a format tag)."""
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(meta.encode())
    return h.hexdigest()


def cache_path(kind: str, key: str) -> str:
    return os.path.join(cache_root(), kind, key[:32] + ".npz")


def store(path: str, arrays: dict[str, np.ndarray]) -> None:
    """Write atomically; a cache that cannot be written is logged and skipped."""
    try:
        save_npz_atomic(path, arrays)
    except OSError as exc:
        log.info("not cached (%s): %s", path, exc)
