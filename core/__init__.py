"""probeless-ar core: numpy + Open3D, no GL. See docs/DESIGN.md for the conventions."""

__version__ = "0.1.0"

from core import determinism as _determinism  # noqa: E402

if _determinism.requested():
    _determinism.pin_one_cpu()  # before anything loads Open3D (core.determinism says why)
