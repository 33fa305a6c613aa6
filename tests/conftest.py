"""Shared test fixtures. Topic fixtures live in tests/fixtures_*.py (one owner each)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = ROOT.parent / "shared" / "data"

pytest_plugins = [
    p
    for p in ("tests.fixtures_synth", "tests.fixtures_gl")
    if importlib.util.find_spec(p) is not None
]


def load_benchmark(name: str):
    """benchmarks/<name>.py imported as a module (the folder is not a package)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def rng() -> np.random.Generator:
    """Seeded RNG: tests are deterministic."""
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data (real RGB-D data sets); skip when a clone has no ../shared."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data not found at {SHARED_DATA} (a fresh clone has no ../shared)")
    return SHARED_DATA


@pytest.fixture(autouse=True)
def _method_registry_restored():
    """Each test leaves `core.config.METHODS` (the global preset registry) as it found it: the
    evaluation's sweep and some benchmarks register presets of their own (`sw-...`), which would
    otherwise leak into later tests and make their outcome depend on the order they run in."""
    from core.config import METHODS

    saved = dict(METHODS)
    yield
    METHODS.clear()
    METHODS.update(saved)
