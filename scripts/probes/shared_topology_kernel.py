"""Issue 39: is Newton's VBD elasticity kernel slow because every world reads its own copy of the garment?

    python3 scripts/probes/shared_topology_kernel.py [--device cuda] [--worlds 64,256,1024] [--edge-cm 0] [--reps 20]

68 % of a frame is Newton's elasticity kernel (docs/benchmarks/README.md), and the settle runs the same garment in
every world: Newton replicates its triangles, edges, rest shapes and adjacency once per world, so at 256 worlds the
kernel streams ~150 MB of topology that is 256 copies of ~0.6 MB. This probe runs the same per-vertex math, Newton's
own functions (`accumulate_elasticity_force_and_hessian`, the membrane and bending terms of its tiled kernel, same
reduction order), reading world 0's topology for every world and each world's positions through a view at its
offset. It launches both over the same solver state (a settler a few frames into the benchmark poses) and prints:
- how far apart their displacements are (they must agree to float round-off: the same path);
- ms per VBD iteration (every colour once) for each, and the ratio.
Plain = one thread per vertex (Newton's `solve_elasticity`, also on the CPU); tiled = 16 lanes per vertex, two
vertices per warp (Newton's default on CUDA); ", interleaved" = the plain kernels over each colour ordered by vertex,
then world (`settle.interleave_worlds`: a warp runs ~1.6 vertices instead of 32). A probe: the solver is not changed."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
from pipeline.bench.common import benchmark_poses, make_setup  # noqa: E402
from pipeline.bench.scaling import run_frames  # noqa: E402
from pipeline.config import load_config  # noqa: E402
from pipeline.dataset.inputs import load_authored_garment  # noqa: E402
from sim.character import Character  # noqa: E402
from sim.garment import remesh_isotropic  # noqa: E402
from sim.newton_compat import vbd_kernels as vbd  # noqa: E402
from sim.scene import interleaved_groups  # noqa: E402
from sim.settle import BatchSettler  # noqa: E402
from sim.shared_topology import (LANES, WorldMinorMirror, check_shared_layout, make_plain_kernel,  # noqa: E402
                                 make_tiled_kernel, make_world_minor_kernel, sweep_inputs)


def world_minor_view(a: wp.array, worlds: int, nv: int) -> wp.array:
    """A copy of a world-major (worlds x nv) vec3 array stored vertex by vertex, seen as (worlds, nv) with strides."""
    mirror = WorldMinorMirror(worlds * nv, nv, a.device)
    mirror.refresh(a, a)
    view = mirror.pos_view
    view._keep = mirror  # the view does not own its memory
    return view


class Launches:
    """One VBD iteration's elasticity launches (every colour once) for each kernel, over one settler's state."""

    def __init__(self, settler: BatchSettler, dt: float, tiled: bool):
        self.settler, self.dt = settler, dt
        m, s = self.settler.model, self.settler.solver
        self.nv = self.settler.scene.particles_per_world
        self.worlds = self.settler.num_worlds
        self.out = wp.zeros(m.particle_count, dtype=wp.vec3, device=m.device)
        self.groups = list(m.particle_color_groups)  # Newton's own colouring and order: the same iteration
        # settle.interleave_worlds: the same particles a colour, by vertex then world (a warp: ~1.6 vertices)
        self.mixed = interleaved_groups(self.groups, self.nv)
        check_shared_layout(m, s.particle_adjacency, self.nv)
        self.kernels = {"newton plain": vbd.solve_elasticity, "shared plain": make_plain_kernel(self.nv)}
        if tiled:  # the solver was built with settle.tile_solve: Newton's tiled kernel is its own
            self.kernels["newton tiled"] = s._tiled_elasticity_kernel
            self.kernels["shared tiled"] = make_tiled_kernel(self.nv)
        self.kernels["world-minor plain"] = make_world_minor_kernel(self.nv)
        for k in ("shared plain", "shared tiled", "world-minor plain"):
            if k in self.kernels:
                wp.set_module_options({"fast_math": True}, module=self.kernels[k].module)  # as SolverVBD's
        self.inputs = sweep_inputs(s, self.settler.state_in.particle_q)
        self.minor_inputs = [world_minor_view(a, self.worlds, self.nv) for a in self.inputs[:2]] + self.inputs[2:]

    def run(self, kind: str) -> None:
        """kind: a kernel name, then options: ", interleaved" (settle.interleave_worlds' order), ", block N"."""
        self.out.zero_()
        name, *options = kind.split(", ")
        mixed = "interleaved" in options
        block = next((int(o.split()[1]) for o in options if o.startswith("block ")), 256)
        for g in self.mixed if mixed else self.groups:
            n = int(g.shape[0])
            if name.endswith("plain"):
                inputs = self.minor_inputs if name.startswith("world-minor") else self.inputs
                wp.launch(self.kernels[name], dim=n, inputs=[self.dt, g, *inputs], outputs=[self.out],
                          block_dim=block, device=self.settler.model.device)
            else:  # as SolverVBD launches its tiled kernel: two particles a block of 2 x 16 lanes
                wp.launch(self.kernels[name], dim=(n + 1) // 2 * 2 * LANES, block_dim=2 * LANES,
                          inputs=[self.dt, g, *self.inputs], outputs=[self.out], device=self.settler.model.device)

    def result(self, kind: str) -> np.ndarray:
        self.run(kind)
        return self.out.numpy().copy()

    def ms(self, kind: str, reps: int) -> float:
        self.run(kind)  # compile, warm up
        wp.synchronize_device(self.settler.model.device)
        t0 = time.perf_counter()
        for _ in range(reps):
            self.run(kind)
        wp.synchronize_device(self.settler.model.device)
        return 1000.0 * (time.perf_counter() - t0) / reps


def busy_settlers(device: str, edge_cm: float, worlds: list[int], frames: int, tiled: bool = False,
                  newton_collide: bool = False):
    """(setup, settler) for each world count: the default settle of the benchmark poses (the shirt, or its remesh
    at `edge_cm`), `frames` frames in and never finishing, graph off: the state the kernel probes time.
    `newton_collide`: Newton's contact generation (its pipeline then lists every particle-shape pair)."""
    cfg = load_config(None, [("run.device", device)])
    ch = Character()
    g = load_authored_garment(cfg)
    if edge_cm > 0:
        g = remesh_isotropic(g, edge_cm)
    poses, _ = benchmark_poses(cfg, ch)
    setup = make_setup(cfg, ch, "probe", g, poses, device)
    for w in worlds:
        settings = dataclasses.replace(cfg.settle, max_frames=10**6, tolerance_cm=1e-9, use_cuda_graph=False,
                                       tile_solve=tiled, shared_topology=False)  # Newton's own tiled kernel
        contact = dataclasses.replace(cfg.contact, capsule_kernel=False) if newton_collide else cfg.contact
        settler = BatchSettler(setup.vertices, setup.faces, ch, w, cfg.material, contact, settings, device,
                               setup.proxies, setup.skin)
        run_frames(settler, setup.drape, poses[np.arange(w) % len(poses)], frames)
        yield setup, settler
        del settler


def probe_arguments(doc: str) -> argparse.Namespace:
    """The kernel probes' command line: device, world counts, remesh, repetitions, frames in."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--worlds", default="64,256,1024")
    ap.add_argument("--edge-cm", type=float, default=0.0, help="remesh the shirt (0: the authored mesh)")
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--frames", type=int, default=3, help="frames into the poses before the state is taken")
    return ap.parse_args()


def main() -> None:
    a = probe_arguments(__doc__)
    cuda = a.device.startswith("cuda")
    kinds = ["newton plain", "shared plain"] + (["newton tiled", "shared tiled"] if cuda else [])
    kinds += ["newton plain, interleaved", "shared plain, interleaved", "world-minor plain, interleaved"]
    kinds += [f"shared plain, interleaved, block {b}" for b in (64, 128)] + ["shared plain, block 128"]
    # each kernel's results against the one whose math it repeats (0: the same displacements to the bit)
    reference = {"shared plain": "newton plain", "shared tiled": "newton tiled", "newton tiled": "newton plain"}
    for setup, settler in busy_settlers(a.device, a.edge_cm, [int(x) for x in a.worlds.split(",")], a.frames,
                                        tiled=cuda):
        w, settings = settler.num_worlds, settler.settings
        if w == int(a.worlds.split(",")[0]):
            print(f"{len(setup.vertices)} vertices, {len(setup.faces)} triangles, device "
                  f"{wp.get_device(a.device).name}")
            print("| worlds | kernel | ms / VBD iteration | speed vs shared plain | max diff | from |")
            print("| --- | --- | --- | --- | --- | --- |")
        launches = Launches(settler, 1.0 / (settings.fps * settings.substeps), cuda)
        res = {k: launches.result(k) for k in kinds}
        ms = {k: launches.ms(k, a.reps) for k in kinds}
        scale = float(np.abs(res["newton plain"]).max())
        for k in kinds:
            ref = reference.get(k, "shared plain")
            apart = "-" if k == "newton plain" else f"{float(np.abs(res[k] - res[ref]).max()):.3g}"
            print(f"| {w} | {k} | {ms[k]:.3f} | {ms['shared plain'] / ms[k]:.2f}x | {apart} | "
                  f"{'-' if k == 'newton plain' else ref} |", flush=True)
        print(f"(worlds {w}: displacement scale {scale:.3g} cm)", flush=True)
        del launches


if __name__ == "__main__":
    main()
