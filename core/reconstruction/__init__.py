"""Reconstruction of the real room (paper section 3, the input of everything else): camera
tracking (frame-to-model odometry, relocalisation, depth anchors against drift), TSDF fusion into
an Open3D VoxelBlockGrid, and the raycast of the model that gives each frame its surface points
and normals; plus the floor found in it.

Public pieces: `Reconstruction` (one `.process(frame)` per frame -> `TrackResult` with
`RaycastMaps`) and its stages `Tracker` (tracking), `TSDFVolume` (fusion) and `Raycaster`
(raycast); `TSDFView` (a numpy view of the voxel blocks), `detect_floor` / `FloorPlane`;
`ReconstructionError`, `default_device`.
"""

from core.reconstruction.device import ReconstructionError, default_device
from core.reconstruction.floor import FloorPlane, detect_floor
from core.reconstruction.fusion import TSDFVolume
from core.reconstruction.raycast import Raycaster, RaycastMaps
from core.reconstruction.reconstruction import Reconstruction, TrackResult
from core.reconstruction.tracking import Tracker
from core.reconstruction.tsdf import TSDFView

__all__ = [
    "FloorPlane",
    "RaycastMaps",
    "Raycaster",
    "Reconstruction",
    "ReconstructionError",
    "TSDFView",
    "TSDFVolume",
    "TrackResult",
    "Tracker",
    "default_device",
    "detect_floor",
]
