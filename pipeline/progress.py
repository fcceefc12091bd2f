"""Progress bars (tqdm): poses done, poses/s and ETA; silent when disabled or not wanted."""

from __future__ import annotations

import sys
from contextlib import contextmanager

from tqdm import tqdm


@contextmanager
def progress_bar(total: int, desc: str, enabled: bool = True, initial: int = 0, file=None):
    bar = tqdm(total=total, initial=initial, desc=desc, unit="pose", disable=not enabled, file=file or sys.stderr,
               dynamic_ncols=True, mininterval=0.5, smoothing=0.1)
    try:
        yield bar
    finally:
        bar.close()
