"""Does a coarse-level correction shorten the hold (issue 39, item 4: multilevel settling)? The hold after the
transition is bound by its VBD iterations (hold_steps_probe.py: 1240-1400 a pose at any step that balances): vertex
Gauss-Seidel removes the low-frequency sag slowly. A two-level step in the spirit of the full approximation scheme:
the fine mesh's net force per vertex (sim.equilibrium: membrane, bending, body contact, gravity, less what static
friction holds) is restricted to a coarse remesh (the transpose of the embedding's barycentric interpolation), the
coarse garment, placed on the fine one's shape, relaxes for a few frames with that force added and once without it,
and the difference of the two, interpolated back, moves the fine garment. The difference takes out the coarse
mesh's own imbalance at the restricted shape, so a balanced fine garment gets no correction (the fixed point is
the fine one's, not the coarse one's).

Each run is the reference settle (the defaults) with corrections at some frames after the transition; until the
first correction it is the reference to the bit (CPU). Per row: frames a pose, solver work (the coarse work
counted), balance, and the distance from the reference next to the path noise (the same poses in other slots).

    python3 scripts/probes/coarse_correction_probe.py --edge-cm 0 --coarse-edge-cm 2.6 --poses 4,0,0 \
        [--plans 31:3:4,31:5:3] [--coarse-steps 10x3] [--coarse-frames 10] [--device cuda]

A plan `first:every:count` corrects at frame `first` and every `every` frames after, `count` times.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from pipeline.bench.equilibrium import mean_mm
from pipeline.bench.probe import apart_cells, balanced_count, load_probe, probe_parser


def net_forces(settler) -> np.ndarray:
    """(worlds, V, 3) dyn: each vertex's net force at the frame's end (the residual meter's vector, friction
    forgiven as in sim.equilibrium.vertex_residual)."""
    m = settler.meter
    w, v = settler.num_worlds, settler.scene.particles_per_world
    mass = settler.model.particle_mass.numpy().reshape(w, v, 1)
    g = settler.model.gravity.numpy()[settler.model.particle_world.numpy()].reshape(w, v, 3)
    push = m.push.numpy().reshape(w, v, 3)
    f = mass * g + push + m.internal.numpy().reshape(w, v, 3)
    pl = np.linalg.norm(push, axis=-1, keepdims=True)
    nrm = np.divide(push, pl, out=np.zeros_like(push), where=pl > 0)
    fn = (f * nrm).sum(-1, keepdims=True)
    ft = f - nrm * fn
    tl = np.linalg.norm(ft, axis=-1, keepdims=True)
    hold = settler.meter.mu * m.push_norm.numpy().reshape(w, v, 1)
    scale = np.where(tl > hold, (tl - hold) / np.maximum(tl, 1e-30), 0.0)
    return np.where(pl > 0, nrm * fn + ft * scale, f)


class CoarseCorrection:
    """The two-level step for a fine settler's worlds: restrict shape and force, relax the coarse garment with and
    without the force, interpolate the difference back."""

    def __init__(self, cfg, fine_g, coarse_g, character, n: int, device: str, sub: int, it: int, frames: int):
        from sim.embedding import SurfaceEmbedding
        from sim.settle import BatchSettler

        self.n = n
        self.down = SurfaceEmbedding.fit(coarse_g.vertices, fine_g.vertices, fine_g.faces)  # coarse on the fine
        self.up = SurfaceEmbedding.fit(fine_g.vertices, coarse_g.vertices, coarse_g.faces)  # fine on the coarse
        self.corners = coarse_g.faces[self.up.faces]  # (Vf, 3) coarse vertices of each fine vertex's triangle
        self.vc = len(coarse_g.vertices)
        s = dataclasses.replace(cfg.settle, substeps=sub, iterations=it, max_frames=frames, tolerance_cm=1e-9,
                                stall_tolerance_cm=0.0, polish=False, energy_growth_frames=10 ** 6, start="skinned",
                                frames_ahead="off")
        self.settings = s
        self.frames = frames
        self.coarse = BatchSettler(coarse_g.vertices, coarse_g.faces, character, 2 * n, cfg.material, cfg.contact, s,
                                   device)
        self.work = 0.0  # coarse vertex-iterations so far

    def restrict_force(self, f: np.ndarray) -> np.ndarray:
        """(n, Vc, 3): the transpose of the barycentric interpolation applied to fine forces (n, Vf, 3)."""
        out = np.zeros((len(f), self.vc, 3))
        for k in range(3):
            w = self.up.weights[:, k][None, :, None] * f
            for i in range(len(f)):
                np.add.at(out[i], self.corners[:, k], w[i])
        return out

    def prolong(self, dx: np.ndarray) -> np.ndarray:
        """(n, Vf, 3): coarse displacements (n, Vc, 3) interpolated to the fine vertices."""
        return np.einsum("nvkc,vk->nvc", dx[:, self.corners], self.up.weights)

    def correction(self, q_f: np.ndarray, f_f: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """The fine displacement (n, Vf, 3) cm for fine positions q_f (world cm) and net forces f_f (dyn)."""
        import warp as wp

        x0 = self.down.apply(q_f).astype(np.float32)
        rhs = np.concatenate([self.restrict_force(f_f), np.zeros((self.n, self.vc, 3))]).astype(np.float32)
        c = self.coarse
        for st in (c.state_in, c.state_out):
            st.particle_f.assign(wp.array(rhs.reshape(-1, 3), dtype=wp.vec3, device=c.device))
        both = np.concatenate([poses, poses])
        res = c.run_stream(np.concatenate([x0, x0]), both, start_rotations=both)
        x = np.stack([r.positions for r in res])
        self.work += 2 * self.n * self.vc * self.frames * self.settings.substeps * self.settings.iterations
        return self.prolong(x[: self.n] - x[self.n:])


def diagnose(first_fix: dict, ref_q: np.ndarray, fix: CoarseCorrection) -> None:
    """How the first correction compares with the rest of the reference's path from the same state: its size,
    its direction, and how much of that path the coarse mesh can represent at all (least squares)."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import lsqr

    if not first_fix:
        return
    q, dx = first_fix["q"], first_fix["dx"]
    target = ref_q - q  # where the reference went from the state the correction saw
    vf = q.shape[1]
    rows = np.repeat(np.arange(vf), 3)
    prolong = sp.csr_matrix((fix.up.weights.ravel(), (rows, fix.corners.ravel())), shape=(vf, fix.vc))
    for i in range(len(q)):
        t, d = target[i].ravel(), dx[i].ravel()
        cos = float(t @ d / max(np.linalg.norm(t) * np.linalg.norm(d), 1e-30))
        alpha = float(t @ d / max(d @ d, 1e-30))
        smooth = np.stack([prolong @ lsqr(prolong, target[i][:, c])[0] for c in range(3)], 1)
        print(f"  pose {i}: the rest of the path {10 * np.linalg.norm(target[i], axis=1).mean():.2f} mm a vertex "
              f"(coarse-representable {1 - np.linalg.norm(target[i] - smooth) / np.linalg.norm(target[i]):.0%} of "
              f"its norm), the correction {10 * np.linalg.norm(dx[i], axis=1).mean():.2f} mm, cosine {cos:+.2f}, "
              f"best scale {alpha:+.2f}", flush=True)


def main() -> None:
    import warp as wp

    from pipeline.dataset.inputs import load_authored_garment
    from pipeline.dataset.run import rest_drape
    from sim.character import Character
    from sim.settle import BatchSettler
    from sim.skinning import compute_skin_weights

    ap = probe_parser(__doc__, edge_cm=0.0, poses="4,0,0")
    ap.add_argument("--coarse-edge-cm", type=float, default=2.6)
    ap.add_argument("--plans", default="31:3:4", help="first:every:count, a comma list")
    ap.add_argument("--coarse-steps", default="10x3", help="the coarse relaxation's substeps x iterations")
    ap.add_argument("--coarse-frames", type=int, default=10)
    ap.add_argument("--no-repeat", action="store_true", help="skip the path-noise settle")
    args = ap.parse_args()
    cfg, g, poses, _ = load_probe(args)
    ch = Character()
    rest, _ = rest_drape(cfg, g, ch, args.device)
    skin = compute_skin_weights(rest, g.faces, ch)
    coarse_g = load_authored_garment(cfg, args.coarse_edge_cm)
    s = cfg.settle
    n, v = len(poses), len(g.vertices)
    csub, cit = map(int, args.coarse_steps.split("x"))
    print(f"coarse mesh {len(coarse_g.vertices)} vertices ({args.coarse_edge_cm:g} cm), relaxed {args.coarse_frames} "
          f"frames at {csub} x {cit}", flush=True)

    def settle(order: np.ndarray, at: set[int], fix: CoarseCorrection | None):
        settler = BatchSettler(g.vertices, g.faces, ch, n, cfg.material, cfg.contact, s, args.device, skin=skin)
        moved = []
        first_fix = {}

        def on_frame(frame: int, _done: int) -> None:
            if frame not in at:
                return
            w = settler.scene.particles_per_world
            q = settler.state_in.particle_q.numpy().reshape(n, w, 3).astype(np.float64) + settler.origin
            active = settler.world_active.numpy().astype(bool)
            dx = fix.correction(q, net_forces(settler), poses[order])
            dx[~active] = 0.0
            if not first_fix:
                first_fix.update(q=q, dx=dx)
            moved.append(10.0 * np.linalg.norm(dx, axis=-1).max(axis=1)[active].mean())
            for arr in (settler.state_in.particle_q, settler.q_ref):
                arr.assign(wp.array((arr.numpy().reshape(n, w, 3) + dx).reshape(-1, 3).astype(np.float32),
                                    dtype=wp.vec3, device=settler.device))

        t = time.perf_counter()
        res = settler.run_stream(rest, poses[order], on_frame=on_frame if at else None)
        wall = time.perf_counter() - t
        q = np.stack([r.positions for r in res])[np.argsort(order)]
        res = [res[i] for i in np.argsort(order)]
        return res, q, moved, wall, first_fix

    ident = np.arange(n)
    ref, ref_q, _, ref_wall, _ = settle(ident, set(), None)
    ref_frames = np.array([r.frames for r in ref], dtype=float)
    noise = None
    if not args.no_repeat:
        _, rep_q, _, _, _ = settle(ident[::-1], set(), None)
        noise = mean_mm(ref_q, rep_q)
    print(f"{n} poses, {v} vertices; the reference {s.substeps} x {s.iterations}: {ref_frames.tolist()} frames, "
          f"{ref_wall:.0f} s" + ("" if noise is None else f", path noise {noise.mean():.2f} mm "
                                 f"({', '.join(f'{x:.2f}' for x in noise)})"))
    print("| plan (first:every:count) | frames / pose | vertex-it. / pose (coarse) | vs reference | balanced | "
          "residual p90 (median) | from the reference (mm, mean / max) | lowest vs reference (mm) | largest "
          "correction (mm, per step) | wall s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    per_it = s.substeps * s.iterations * v
    ref_work = ref_frames.mean() * per_it

    print(f"| reference | {ref_frames.mean():.1f} | {ref_work:.3g} | 1.00x | "
          f"{balanced_count(ref, s.equilibrium_tol)}/{n} | "
          f"{np.median([r.force_residual for r in ref]):.3f} | 0 | 0 | - | {ref_wall:.0f} |", flush=True)
    for plan in args.plans.split(","):
        first, every, count = map(int, plan.split(":"))
        fix = CoarseCorrection(cfg, g, coarse_g, ch, n, args.device, csub, cit, args.coarse_frames)
        res, q, moved, wall, ff = settle(ident, {first + k * every for k in range(count)}, fix)
        frames = np.array([r.frames for r in res], dtype=float)
        work = frames.mean() * per_it + fix.work / n
        print(f"| {plan} | {frames.mean():.1f} | {work:.3g} ({fix.work / n:.2g}) | {ref_work / work:.2f}x | "
              f"{balanced_count(res, s.equilibrium_tol)}/{n} | {np.median([r.force_residual for r in res]):.3f} | "
              f"{apart_cells(q, ref_q)} | {', '.join(f'{x:.1f}' for x in moved)} | {wall:.0f} |", flush=True)
        diagnose(ff, ref_q, fix)


if __name__ == "__main__":
    main()
