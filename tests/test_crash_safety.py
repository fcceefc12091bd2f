"""A killed parent: no CPU worker process outlives `clothgen dataset` (disk-full and lost-write cases are in
test_dataset_e2e, beside the run they compare with)."""

import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import FAST_DATASET

pytestmark = pytest.mark.integration


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as fh:
        return fh.read().split()[2] != "Z"


def test_workers_die_with_a_killed_parent(tmp_path, preview_run):
    """kill -9 on `clothgen dataset` with CPU worker processes: the workers end too (parent-death signal). With the
    shared preview run's settings, so its rest drape comes from the session's content cache and the pool starts
    within seconds."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root)
    fast = [a for kv in FAST_DATASET for a in ("--set", kv)]  # the flags after them win
    args = [sys.executable, "-m", "pipeline", "dataset", "--out", str(tmp_path), "--no-usd", "--no-progress",
            *fast, "--workers", "2", "--poses", "4", "--batch", "1"]
    proc = subprocess.Popen(args, cwd=root, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        workers: list[int] = []
        deadline = time.time() + 240
        while time.time() < deadline and len(workers) < 2:
            time.sleep(1.0)
            # the pool's processes (the resource tracker and the manager are children too)
            workers = [p for p in _children(proc.pid) if "spawn_main" in open(f"/proc/{p}/cmdline").read()]
        assert len(workers) >= 2, "the worker pool did not start"
        everyone = _children(proc.pid)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.time() + 20
        while time.time() < deadline and any(_alive(p) for p in everyone):
            time.sleep(0.5)
        assert not [p for p in everyone if _alive(p)], "processes outlived their parent"
    finally:
        if proc.poll() is None:
            proc.kill()
