"""The tree's architecture holds: every module imports, imports run one way (no cycle between
modules, `core` never imports `app` or the tests, each stage of `core` imports only the stages
below it), and imports sit at module top except the few deferred on purpose."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

from tests.conftest import ROOT

PACKAGES = ("core", "app")

#: what each part of `core` may import (besides itself and the shared basics at core's root).
CORE_LAYERS = {
    "core": set(),
    "core.io": set(),
    "core.light": set(),
    "core.reconstruction": set(),
    "core.scene": {"core.reconstruction"},
    "core.transfer": {"core.light", "core.reconstruction", "core.scene"},
    "core.metrics": {"core.light"},
    "core.synth": {"core.io", "core.light"},
}

#: imports inside functions that are deferred on purpose: (module, imported module) -> why.
DEFERRED = {
    ("core.io.sensors.oak", "depthai"): "sensor SDK, loaded when an OAK is opened",
    ("core.io.sensors.openni", "openni"): "sensor SDK, loaded when an OpenNI device is opened",
    ("core.io.sensors.realsense", "pyrealsense2"): "optional sensor SDK (the motion module), loaded when a RealSense is opened",
    ("core.frames", "open3d"): "Intrinsics.to_open3d only; every tool loads core.frames",
}


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            parts = p.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = p
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> list[tuple[str, bool]]:
    """(imported module, at module level?) for every import in the file, resolved to the modules
    of this tree where a name is a submodule (`from core.light import sh` -> core.light.sh)."""
    tree = ast.parse(path.read_text())
    nested = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
              for n in ast.walk(f) if isinstance(n, (ast.Import, ast.ImportFrom))}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
                for _ in range(node.level - 1):
                    pkg = pkg.rpartition(".")[0]
                base = f"{pkg}.{base}" if base else pkg
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base
                       for a in node.names]
        else:
            continue
        out += [(t, id(node) not in nested) for t in targets]
    return out


def _graph() -> dict[str, set[str]]:
    g = {}
    for name, path in MODULES.items():
        g[name] = {t for t, _ in _imports(name, path) if t in MODULES and t != name}
    return g


def _stage(module: str) -> str:
    parts = module.split(".")
    sub = ".".join(parts[:2])
    return sub if sub in CORE_LAYERS else "core"


@pytest.mark.parametrize("name", sorted(MODULES))
def test_every_module_imports(name):
    importlib.import_module(name)


def test_no_import_cycle():
    g = _graph()
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_core_never_imports_app_or_tests():
    bad = [(m, t) for m, p in MODULES.items() if m.startswith("core")
           for t, _ in _imports(m, p) if t.split(".")[0] in ("app", "tests", "benchmarks")]
    assert not bad, bad


def test_core_stages_import_only_the_stages_below():
    bad = []
    for m, deps in _graph().items():
        if not m.startswith("core"):
            continue
        s = _stage(m)
        for t in deps:
            ts = _stage(t)
            if t.startswith("core") and ts not in (s, "core") and ts not in CORE_LAYERS[s]:
                bad.append(f"{m} -> {t}")
    assert not bad, "a core stage imports a stage it must not: " + ", ".join(sorted(bad))


def test_imports_at_module_top():
    found = {}
    for m, p in MODULES.items():
        for t, top in _imports(m, p):
            if not top:
                found.setdefault((m, t.split(".")[0]), []).append(t)
    extra = sorted(k for k in found if k not in DEFERRED)
    assert not extra, f"function-level imports not listed in DEFERRED: {extra}"
    stale = sorted(k for k in DEFERRED if k not in found)
    assert not stale, f"DEFERRED lists imports that are no longer deferred: {stale}"
