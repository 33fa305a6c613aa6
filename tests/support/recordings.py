"""Helpers shared by the recording tests: a TUM folder built from the shared data without copying
its images."""

from __future__ import annotations

import os
import shutil
from pathlib import Path


def _tum_copy(shared: Path, dst: Path, intrinsics: bool = True, associations: bool = True) -> Path:
    """A TUM folder in tmp whose images are symlinks to the shared data (nothing is copied)."""
    src = shared / "real_room_tum"
    dst.mkdir()
    for d in ("rgb", "depth"):
        os.symlink(src / d, dst / d)
    for f in ("rgb.txt", "depth.txt") + (("associations.txt",) if associations else ()):
        shutil.copy(src / f, dst / f)
    if intrinsics:
        shutil.copy(src / "intrinsics.json", dst / "intrinsics.json")
    return dst
