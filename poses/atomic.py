"""Atomic file writes for every layer (poses is the bottom one): a file is written under a temporary name beside
its target and renamed into place only when complete, so a crash, a full disk or Ctrl-C never leaves half a file
under the real name."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np


@contextmanager
def atomic_path(path: str) -> Iterator[str]:
    """Yields a temporary path beside `path` with the same extension (writers that pick the format by name, such
    as USD and matplotlib, still work); renamed over `path` when the block ends, removed if it raises."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    root, ext = os.path.splitext(os.path.basename(path))
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{root}.", suffix=f".partial{ext}")
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def write_text_atomic(path: str, text: str) -> str:
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        fh.write(text)
    return path


def write_json_atomic(path: str, data, indent: int = 1) -> str:
    return write_text_atomic(path, json.dumps(data, indent=indent))


def save_npz_atomic(path: str, arrays: dict[str, np.ndarray]) -> None:
    """np.savez, atomically."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
