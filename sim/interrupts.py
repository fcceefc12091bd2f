"""A Ctrl-C (or SIGINT from `timeout`) that cannot be lost in a long settle.

Python raises KeyboardInterrupt wherever the main thread happens to be. If that is a weakref callback or a
finalizer (Warp arrays are freed every frame), the interpreter prints the exception and drops it: an H200
production run of 2026-12-24 logged "KeyboardInterrupt" from weakref.py and then settled on to the end, past its
`timeout -s INT`. So the handler also records the request, and the settle loop checks it once a frame
(`raise_if_requested`): a swallowed Ctrl-C stops the run one frame later, through the same path as any other.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

_requested = False


def _on_sigint(signum, frame) -> None:
    global _requested
    _requested = True
    raise KeyboardInterrupt


def raise_if_requested() -> None:
    """Raise KeyboardInterrupt if a SIGINT came since `stop_on_sigint` began, even one whose exception was lost."""
    if _requested:
        raise KeyboardInterrupt


@contextlib.contextmanager
def stop_on_sigint() -> Iterator[None]:
    """SIGINT raises KeyboardInterrupt as usual and is remembered for `raise_if_requested` (main thread only:
    elsewhere Python cannot install a handler, and nothing changes)."""
    global _requested
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, _on_sigint)
    _requested = False
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        _requested = False
