"""Issue 39: body contacts one thread a particle (sim.capsule_contacts) against Newton's collide, by world count.

    python3 scripts/probes/capsule_contacts_kernel.py [--device cuda] [--worlds 64,256,1024] [--edge-cm 0] [--reps 20]

Newton's contact generation was 16 % of a frame (2026-12-13, H200, 256 worlds): one thread per particle-capsule
pair of every world, and a rigid broad and narrow phase the settle does not use. Over one settler's state (a few
frames into the benchmark poses) this prints, per world count: ms per collide for each (a frame collides
substeps + 1 times), the ratio, and whether they found the same contacts (count, and the records sorted by
particle and capsule: on a GPU the atomics order them differently from run to run). A probe: nothing is changed."""

from __future__ import annotations

import os
import sys
import time

import numpy as np
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
from scripts.probes.shared_topology_kernel import busy_settlers, probe_arguments  # noqa: E402
from sim.capsule_contacts import CapsuleContacts  # noqa: E402

FIELDS = ("soft_contact_particle", "soft_contact_shape", "soft_contact_body_pos", "soft_contact_normal")


def sorted_records(contacts) -> tuple[int, list[np.ndarray]]:
    n = int(contacts.soft_contact_count.numpy()[0])
    rec = [getattr(contacts, k).numpy()[:n] for k in FIELDS]
    order = np.lexsort((rec[1], rec[0]))
    return n, [r[order] for r in rec]


def ms_per_collide(collider, state, contacts, reps: int, device) -> float:
    collider.collide(state, contacts)  # compile, warm up
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    for _ in range(reps):
        collider.collide(state, contacts)
    wp.synchronize_device(device)
    return 1000.0 * (time.perf_counter() - t0) / reps


def main() -> None:
    a = probe_arguments(__doc__)
    print(f"device {wp.get_device(a.device).name}, the benchmark poses, the default settle a few frames in")
    print("| worlds | contacts | Newton collide (ms) | capsule kernel (ms) | ratio | same contacts | max diff (cm) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for setup, settler in busy_settlers(a.device, a.edge_cm, [int(x) for x in a.worlds.split(",")], a.frames,
                                        newton_collide=True):  # its pipeline keeps the pairs Newton collides
        w = settler.num_worlds
        ours = CapsuleContacts(settler.model, settler.pipeline)
        theirs_buf, ours_buf = settler.pipeline.contacts(), settler.pipeline.contacts()
        t_newton = ms_per_collide(settler.pipeline, settler.state_in, theirs_buf, a.reps, a.device)
        t_ours = ms_per_collide(ours, settler.state_in, ours_buf, a.reps, a.device)
        (na, ra), (nb, rb) = sorted_records(theirs_buf), sorted_records(ours_buf)
        same = na == nb and np.array_equal(ra[0], rb[0]) and np.array_equal(ra[1], rb[1])  # particles, capsules
        diff = max(float(np.abs(x - y).max()) for x, y in zip(ra[2:], rb[2:])) if na == nb and na else float("nan")
        print(f"| {w} | {na} / {nb} | {t_newton:.3f} | {t_ours:.3f} | {t_newton / t_ours:.2f}x | {same} | "
              f"{diff:.3g} |", flush=True)
        del ours


if __name__ == "__main__":
    main()
