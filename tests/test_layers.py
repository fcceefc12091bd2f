"""The house rules of the import graph: data flows one way (poses -> sim -> caches -> dataset -> training ->
inspection / bench -> cli), no module cycle, the engines' private code touched in one module, and the config
importable without the engines. Read from the source (every import, at the top or inside a function)."""

from __future__ import annotations

import ast
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = ("poses", "sim", "pipeline")

# lower layers first; a module may import its own layer and the ones before it, never a later one
LAYERS = [
    ("poses",),
    ("sim",),
    ("pipeline", "pipeline.errors", "pipeline.progress", "pipeline.versions", "pipeline.outputs", "pipeline.config",
     "pipeline.presets", "pipeline.render"),
    ("pipeline.caches",),
    ("pipeline.dataset",),
    ("pipeline.training",),
    ("pipeline.keyframe_poses", "pipeline.inspection"),
    ("pipeline.bench",),
    ("pipeline.cli", "pipeline.__main__"),
]


def _modules() -> dict[str, str]:
    found = {}
    for pkg in PACKAGES:
        for folder, _, files in os.walk(os.path.join(ROOT, pkg)):
            for f in files:
                if f.endswith(".py"):
                    path = os.path.join(folder, f)
                    name = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".")
                    found[name.removesuffix(".__init__")] = path
    return found


MODULES = _modules()


def _imported(module: str, node: ast.Import | ast.ImportFrom) -> set[str]:
    """Our modules that one import statement names (relative imports resolved)."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:
            parts = module.split(".")
            if not MODULES[module].endswith("__init__.py"):
                parts = parts[:-1]
            parts = parts[:len(parts) - (node.level - 1)]
            base = ".".join(parts + ([base] if base else []))
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
    out = set()
    for name in names:
        while name and name not in MODULES:
            name = name.rpartition(".")[0]
        if name and name != module:
            out.add(name)
    return out


def _graph() -> dict[str, set[str]]:
    graph = {}
    for module, path in MODULES.items():
        tree = ast.parse(open(path).read())
        graph[module] = set().union(*[_imported(module, n) for n in ast.walk(tree)
                                      if isinstance(n, (ast.Import, ast.ImportFrom))])
    return graph


def _layer(module: str) -> int:
    best, rank = -1, None
    for i, names in enumerate(LAYERS):
        for n in names:
            if (module == n or module.startswith(n + ".")) and len(n) > best:
                best, rank = len(n), i
    assert rank is not None, f"{module} is in no layer: add it to LAYERS"
    return rank


def test_no_module_imports_a_later_layer():
    """Fails on a back-arrow, e.g. pipeline.config importing pipeline.training.model, or training's report drawing
    with pipeline.inspection (both were there)."""
    wrong = [f"{m} -> {d}" for m, deps in _graph().items() for d in deps if _layer(d) > _layer(m)]
    assert not wrong, "imports against the data flow:\n" + "\n".join(sorted(wrong))


def test_no_module_cycle():
    """Fails on any cycle, lazy imports included (training.report <-> training.train was one)."""
    graph = _graph()
    state: dict[str, int] = {}
    cycles = []

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycles.append(" -> ".join(path[path.index(d):] + [d]) if d in path else f"{m} -> {d}")
            elif d not in state:
                visit(d, path + [d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, "\n".join(cycles)


def test_the_engines_private_code_is_touched_in_one_module():
    """`_src` (Newton's and Warp's private packages) appears only in sim/newton_compat.py: fails when a module
    imports newton._src / warp._src or reaches into wp._src directly."""
    offenders = []
    for module, path in MODULES.items():
        if module == "sim.newton_compat":
            continue
        for node in ast.walk(ast.parse(open(path).read())):
            if isinstance(node, ast.ImportFrom) and node.module and "._src" in f".{node.module}":
                offenders.append(f"{module}: from {node.module}")
            elif isinstance(node, ast.Import) and any("._src" in f".{a.name}" for a in node.names):
                offenders.append(f"{module}: import {node.names[0].name}")
            elif isinstance(node, ast.Attribute) and node.attr == "_src":
                offenders.append(f"{module}: line {node.lineno} .{node.attr}")
    assert not offenders, offenders


@pytest.mark.parametrize("code", ["import pipeline.config; pipeline.config.load_config('configs/tshirt.toml')",
                                  "from pipeline.cli import build_parser; build_parser()"])
def test_settings_load_without_the_engines(code):
    """A config, and the CLI's parser (`clothgen train --help`), load without Warp, Newton, trimesh or
    scikit-learn (they cost seconds): fails when a settings class moves back into a module that imports them."""
    heavy = ("warp", "newton", "trimesh", "sklearn", "torch")
    probe = f"{code}; import sys; print(' '.join(m for m in {heavy!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=ROOT), timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"loaded: {out.stdout.strip()}"
