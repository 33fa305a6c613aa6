"""Reconstruction of the real room (paper section 3, the input of everything else): camera
tracking (frame-to-model odometry, relocalisation, depth anchors against drift), TSDF fusion into
an Open3D VoxelBlockGrid, and the raycast of the model that gives each frame its surface points
and normals; plus the floor found in it.

Public pieces: `Reconstruction` (one `.process(frame)` per frame -> `TrackResult` with
`RaycastMaps`), `TSDFView` (a numpy view of the voxel blocks), `detect_floor` / `FloorPlane`.
"""

from core.reconstruction.floor import FloorPlane, detect_floor
from core.reconstruction.reconstruction import (
    RaycastMaps,
    Reconstruction,
    ReconstructionError,
    TrackResult,
    default_device,
)
from core.reconstruction.tsdf import TSDFView

__all__ = [
    "FloorPlane",
    "RaycastMaps",
    "Reconstruction",
    "ReconstructionError",
    "TSDFView",
    "TrackResult",
    "default_device",
    "detect_floor",
]
