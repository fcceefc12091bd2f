"""Output paths are checked before any work: a run that would only fail at its last write (a directory where the
cache goes, a folder under a file, a read-only place) says so at once, in one line, and writes nothing."""

from __future__ import annotations

import os
import tempfile

from pipeline.errors import UserError


def _existing_ancestor(path: str) -> str:
    p = os.path.abspath(path)
    while not os.path.exists(p):
        parent = os.path.dirname(p)
        if parent == p:
            break
        p = parent
    return p


def _probe_folder(path: str, target: str, what: str) -> None:
    """The deepest existing folder on the way to `target` must be a folder we can create files in."""
    base = _existing_ancestor(path)
    if not os.path.isdir(base):
        raise UserError(f"{target}: cannot write the {what}: {base} is a file, not a folder")
    try:
        fd, probe = tempfile.mkstemp(dir=base, prefix=".clothgen-write-test-")
        os.close(fd)
        os.remove(probe)
    except OSError as exc:
        raise UserError(f"{target}: cannot write the {what}: {base} is not writable ({exc.strerror})") from exc


def check_output_file(path: str, what: str) -> None:
    """`path` can be written as a file (replaced if it exists)."""
    if os.path.isdir(path):
        raise UserError(f"{path}: the {what} would replace a directory of that name")
    _probe_folder(os.path.dirname(os.path.abspath(path)), path, what)


def check_output_dir(path: str, what: str) -> None:
    """`path` is or can become a folder we can write in."""
    if os.path.exists(path) and not os.path.isdir(path):
        raise UserError(f"{path}: the {what} is a file, not a folder")
    _probe_folder(path, path, what)
