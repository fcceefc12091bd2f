"""Are two settles of the same poses at different time steps two equilibria, or one equilibrium reached twice
and left unfinished (issue 39, item 6)? The ok poses of two caches (e.g. the dt probe's 5- and 20-substep runs)
are settled on again from where each ended, with the body on the pose and one setting for both; if they meet,
the gap was incomplete convergence (the stopping test), if they stay apart, the time step chose another
equilibrium.

    python3 scripts/probes/dt_continue_probe.py A/dataset.h5 B/dataset.h5 [--frames 300] [--device cuda]
        [--set KEY=VALUE ...]

Prints, per pose: the mean per-vertex distance apart before and after, and how far each moved (mm).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)


def _read(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The random set's rotations, settled vertices and ok flags."""
    import h5py

    with h5py.File(path, "r") as f:
        g = f["sets/random"]
        return g["rotations"][...], g["vertices"][...], g["status/ok"][...].astype(bool)


def main(argv: list[str] | None = None) -> int:
    import h5py

    from pipeline.config import load_config
    from sim.character import Character
    from sim.settle import BatchSettler

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--frames", type=int, default=300, help="the frame cap of the continued settle")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--set", action="append", default=[], help="settings of the continued settle (both)")
    a = ap.parse_args(argv)
    rot, va, ok_a = _read(a.a)
    rot_b, vb, ok_b = _read(a.b)
    if not np.allclose(rot, rot_b):
        raise SystemExit("the two caches hold different poses")
    both = np.flatnonzero(ok_a & ok_b)
    cfg = load_config(None, [f"run.device='{a.device}'", *a.set])
    s = dataclasses.replace(cfg.settle, start="skinned", max_frames=a.frames)
    with h5py.File(a.a, "r") as f:
        authored = f["garment/authored_vertices"][...].astype(np.float64)
        faces = f["garment/faces"][...]
        used = f["proxies/used"][...].astype(bool) if "used" in f["proxies"] else None
    proxies = None if used is None else np.flatnonzero(used)
    ch = Character()
    n = len(both)
    settler = BatchSettler(authored, faces, ch, 2 * n, cfg.material, cfg.contact, s, a.device, proxies)
    starts = np.concatenate([va[both], vb[both]])
    poses = np.concatenate([rot[both], rot[both]])
    res = settler.run_stream(starts, poses, start_rotations=poses)
    end = np.stack([r.positions for r in res])
    print(f"continued {n} poses at {s.substeps} x {s.iterations}, cap {a.frames} frames, equilibrium_tol "
          f"{s.equilibrium_tol}")
    print("| pose | apart before (mm) | apart after (mm) | A moved (mm) | B moved (mm) | frames A, B | residual A, B |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    def mm(x: np.ndarray, y: np.ndarray) -> float:
        return 10.0 * float(np.linalg.norm(x - y, axis=-1).mean())

    rows = []
    for k, p in enumerate(both):
        ra, rb = res[k], res[n + k]
        rows.append((mm(va[p], vb[p]), mm(end[k], end[n + k]), mm(end[k], va[p]), mm(end[n + k], vb[p])))
        print(f"| {p} | {' | '.join(f'{x:.2f}' for x in rows[-1])} | {ra.frames}, {rb.frames} | "
              f"{ra.force_residual:.3f}, {rb.force_residual:.3f} |", flush=True)
    if rows:
        print(f"| mean of {n} | {' | '.join(f'{x:.2f}' for x in np.mean(rows, axis=0))} | | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
