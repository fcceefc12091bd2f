"""sim.newton_compat: the pins it checks are pyproject's, a mismatch is one line naming both versions, and the CLI
stops on it with exit 2 before anything else can fail. (That each touch point still works on the pinned versions
is tested where it is used: tests/test_equilibrium.py for the force functions and the guess and iteration hooks,
tests/test_settle_integration.py for the contact capacity.)"""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest
import tomllib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_pins_are_pyprojects():
    """Fails when pyproject.toml moves a pin and newton_compat still names the old version (or the reverse)."""
    from sim.newton_compat import PINNED

    deps = tomllib.load(open(os.path.join(ROOT, "pyproject.toml"), "rb"))["project"]["dependencies"]
    pins = dict(re.match(r"([A-Za-z0-9_.-]+)==([^ ;]+)", d).groups() for d in deps if "==" in d)
    assert {name: pins[name] for name in PINNED} == PINNED


def test_a_mismatch_is_one_line_naming_both_versions():
    from sim.newton_compat import PINNED, version_problem

    assert version_problem(dict(PINNED)) == ""
    line = version_problem({"newton": "1.9.0", "warp-lang": None})
    assert "\n" not in line
    assert f"newton 1.9.0 (pinned {PINNED['newton']})" in line
    assert f"warp-lang not installed (pinned {PINNED['warp-lang']})" in line
    assert "CLOTHGEN_UNPINNED_ENGINES=1" in line


def test_the_cli_stops_on_another_newton_with_one_error_line(tmp_path):
    """Another installed Newton (faked in the child process): `clothgen dataset` exits 2 with one `error:` line and no
    traceback, and writes nothing; with CLOTHGEN_UNPINNED_ENGINES=1 the check lets it through."""
    fake = ("import importlib.metadata as m, sys; real = m.version; "
            "m.version = lambda n: '1.9.0' if n == 'newton' else real(n); "
            "from pipeline.cli import main; sys.exit(main(sys.argv[1:]))")
    args = [sys.executable, "-c", fake, "dataset", "--device", "cpu", "--no-progress", "--out", str(tmp_path / "o"),
            "--set", "poses.count=0"]
    env = dict(os.environ, PYTHONPATH=ROOT)
    env.pop("CLOTHGEN_UNPINNED_ENGINES", None)
    r = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert r.returncode == 2 and len(errors) == 1 and "newton 1.9.0 (pinned 1.8.0)" in errors[0], r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "o").exists()
    # let through: the run goes on to the config check (poses.count = 0), which is the error now
    r = subprocess.run(args, cwd=ROOT, env=dict(env, CLOTHGEN_UNPINNED_ENGINES="1"), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 2 and "poses.count must be positive" in r.stderr, r.stderr


def test_the_body_contact_kernel_copies_settle_to_newtons_bits(character, tiny, monkeypatch):
    """SolverVBD launches copies of its two per-step body-contact kernels (sim.body_contact_kernels), so Newton's
    rigid_vbd_kernels module, 15-29 s of a machine's first compile, never compiles: six worlds eight frames in, the
    cloth pressed on the body, a settle launches no kernel of that module and ends on the bits of a settle that
    launches Newton's own two. Fails when a copy's material averaging or penalty seed drifts from Newton's (checked
    by hand: a 0.9 x seed, a halved friction), or when a settle launches Newton's module again. The per-iteration
    ramp is a no-op at Newton's default fixed penalty (no seed below the material's), so a change to it passes."""
    import newton._src.solvers.vbd.rigid_vbd_kernels as rigid
    import newton._src.solvers.vbd.solver_vbd as solver_vbd
    import numpy as np
    import warp as wp
    from test_fused_sweep import _settler
    from test_shared_topology import _three_poses

    import sim.body_contact_kernels as copies_module
    from pipeline.bench.scaling import run_frames

    poses = np.tile(_three_poses(character), (2, 1, 1))
    s = _settler(character, tiny, True)
    real_launch, modules = wp.launch, []

    def spy(*args, **kwargs):
        modules.append((kwargs.get("kernel") or args[0]).module.name)
        return real_launch(*args, **kwargs)

    with monkeypatch.context() as m:
        m.setattr(wp, "launch", spy)
        run_frames(s, tiny.rest, poses, 8)
    copies = s.state_in.particle_q.numpy()
    assert modules.count("sim.body_contact_kernels") > 8 and rigid.__name__ not in modules
    assert s.collider.particle_contact_n.numpy().max() >= 1  # the penalties were in use
    monkeypatch.setattr(copies_module, "install", lambda: None)
    monkeypatch.setattr(solver_vbd, "init_body_particle_contacts", rigid.init_body_particle_contacts)
    monkeypatch.setattr(solver_vbd, "update_duals_body_particle_contacts", rigid.update_duals_body_particle_contacts)
    newton = _settler(character, tiny, True)
    run_frames(newton, tiny.rest, poses, 8)
    assert np.array_equal(copies, newton.state_in.particle_q.numpy())


def test_the_capsule_kernels_pipeline_lists_no_particle_pairs_and_settles_to_the_same_bits(character, tiny,
                                                                                          monkeypatch):
    """With the capsule kernel generating the body contacts, the CollisionPipeline only makes the Contacts buffers:
    it is built without its list of every particle-shape pair (89 M pairs at 512 worlds: half of the settler's
    build on the CPU box), at the same contact capacity, set or Newton's own (a record per pair), and a settle ends
    on the same bits as with the list. Fails when the list is built again, when the capacity without
    `contact.max_per_particle` shrinks to the empty list's (contacts dropped), or when Newton's contact generation
    runs on the emptied pipeline (no contact at all: other bits, so its collide raises); with Newton's generation
    the list is kept."""
    import contextlib

    import numpy as np
    from test_fused_sweep import _settler
    from test_shared_topology import _three_poses

    import sim.newton_compat as compat
    from pipeline.bench.scaling import run_frames
    from sim.settings import ContactSettings

    poses = np.tile(_three_poses(character), (2, 1, 1))
    ends, pairs = {}, {}
    for with_list in (False, True):
        with monkeypatch.context() as m:
            if with_list:
                m.setattr(compat, "pipeline_without_particle_pairs", contextlib.nullcontext)
            for per_particle in (3.0, 0.0):
                s = _settler(character, tiny, True, ContactSettings(max_per_particle=per_particle))
                pairs[with_list, per_particle] = (s.pipeline.soft_contact_pair_count, s.pipeline.soft_contact_max)
            run_frames(s, tiny.rest, poses, 8)  # at Newton's capacity, a record per pair
            ends[with_list] = s.state_in.particle_q.numpy()
            assert s.collider.particle_contact_n.numpy().max() >= 1  # the cloth touches the body
    every_pair = s.model.particle_count * int(np.diff(s.model.shape_world_start.numpy()[:7]).max())
    assert pairs[True, 0.0] == (every_pair, every_pair) and pairs[False, 0.0] == (0, every_pair)
    assert pairs[False, 3.0] == (0, pairs[True, 3.0][1]) == (0, int(np.ceil(3.0 * s.model.particle_count)))
    assert np.array_equal(ends[False], ends[True])
    with pytest.raises(RuntimeError, match="lists no particle-shape pairs"):  # not an empty contact set
        _settler(character, tiny, True).pipeline.collide(s.state_in, s.contacts)
    newton = _settler(character, tiny, False, ContactSettings(capsule_kernel=False))
    assert newton.pipeline.soft_contact_pair_count == every_pair  # Newton's own collide needs its list
