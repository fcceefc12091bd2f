"""sim.newton_compat: the pins it checks are pyproject's, a mismatch is one line naming both versions, and the CLI
stops on it with exit 2 before anything else can fail. (That each touch point still works on the pinned versions
is tested where it is used: tests/test_equilibrium.py for the force functions and the guess and iteration hooks,
tests/test_settle_integration.py for the contact capacity.)"""

from __future__ import annotations

import os
import re
import subprocess
import sys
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
