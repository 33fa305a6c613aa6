"""Synthetic-sequence fixtures (pytest plugin listed in tests/conftest.py).

`synth_seq(name, albedo="uniform", frames=30, size=(160, 120), seed=0)` returns the folder of a
native recording with ground truth, generated once into the on-disk cache (core.synth.sequences.cache_root,
<repo>/.cache/synth) so reruns are instant.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def synth_seq() -> Callable[..., Path]:
    """Factory: synth_seq(name, albedo="uniform", frames=30, size=(160, 120), seed=0) -> Path."""
    from core.synth import ensure_sequence

    def make(
        name: str,
        albedo: str = "uniform",
        frames: int = 30,
        size: tuple[int, int] = (160, 120),
        seed: int = 0,
    ) -> Path:
        return ensure_sequence(name, albedo, frames, tuple(size), seed, progress=False)

    return make
