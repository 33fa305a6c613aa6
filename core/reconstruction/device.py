"""The Open3D device the reconstruction runs on, and the tensors it hands to Open3D (camera
matrices (3, 3) float64, RGB-D images of (H, W) float32 metres depth and (H, W, 3) float32
linear colour)."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import open3d.core as o3c

from core.config import ConfigError
from core.frames import Intrinsics


class ReconstructionError(ConfigError):
    """A configuration the reconstruction cannot run with (e.g. CUDA asked for, not there): a
    ConfigError, so the command line says it on one line like any other bad setting."""


def resolve_device(name: str) -> o3c.Device:
    """Open3D device for "CPU:0" / "CUDA:N"; CUDA that Open3D does not report is an error."""
    kind = name.split(":")[0].upper()
    if kind == "CUDA":
        if not o3c.cuda.is_available():
            raise ReconstructionError(
                f"reconstruction.device = {name!r} but this Open3D build reports no CUDA device "
                "(open3d.core.cuda.is_available() is False); use device = \"CPU:0\""
            )
        idx = int(name.split(":")[1]) if ":" in name else 0
        if idx >= o3c.cuda.device_count():
            raise ReconstructionError(
                f"reconstruction.device = {name!r}: only {o3c.cuda.device_count()} CUDA device(s)"
            )
    elif kind != "CPU":
        raise ReconstructionError(f"reconstruction.device must be CPU:0 or CUDA:N, got {name!r}")
    return o3c.Device(name)


def default_device() -> str:
    """"CUDA:0" when Open3D reports CUDA, else "CPU:0"."""
    return "CUDA:0" if o3c.cuda.is_available() else "CPU:0"


def k_tensor(intr: Intrinsics, shift: float = 0.0) -> o3c.Tensor:
    """The (3, 3) float64 camera matrix of `intr` with the principal point moved by `shift`
    pixels in x and y."""
    K = intr.K.copy()
    K[0, 2] += shift
    K[1, 2] += shift
    return o3c.Tensor(K, o3c.float64)


def rgbd_image(depth: np.ndarray, color: np.ndarray, device: o3c.Device) -> o3d.t.geometry.RGBDImage:
    """depth (H, W) float32 metres and color (H, W, 3) float32 linear as an Open3D RGB-D image
    on `device`."""
    return o3d.t.geometry.RGBDImage(
        o3d.t.geometry.Image(o3c.Tensor(color).to(device)),
        o3d.t.geometry.Image(o3c.Tensor(depth).to(device)),
    )
