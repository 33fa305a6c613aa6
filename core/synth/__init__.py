"""Synthetic RGB-D sequences with exact ground truth (`probeless synth`).

- `room`: the procedural room (the synthetic *real* scene) and the camera paths.
- `light`: the rooms' true light (an area light and a dim sky) projected into SH.
- `render`: a renderer independent of the project's sampler (visibility-aware diffuse SH
  shading, Kinect-like depth noise).
- `sequences`: the eight sequences (what camera, light and geometry do over time).
- `truth`: what other stages are tested against (light, probe light, geometry, floor, surface).
- `generator`: writes a sequence as a native recording; `ensure_sequence` caches it on disk.
"""

from core.synth.generator import ensure_sequence, generate, sequence_dir
from core.synth.sequences import (
    ALBEDOS,
    SEQUENCES,
    VERSION,
    area_on,
    cache_root,
    camera_pose,
    has_lamp,
    intrinsics_for,
)
from core.synth.truth import (
    PROBE_ROOM,
    floor_plane,
    lamp_centre_world,
    light_sh,
    probe_light_sh,
    scene_geometry,
    scene_meshes,
    surface_truth,
)

__all__ = [
    "ALBEDOS",
    "PROBE_ROOM",
    "SEQUENCES",
    "VERSION",
    "area_on",
    "cache_root",
    "camera_pose",
    "ensure_sequence",
    "floor_plane",
    "generate",
    "has_lamp",
    "intrinsics_for",
    "lamp_centre_world",
    "light_sh",
    "probe_light_sh",
    "scene_geometry",
    "scene_meshes",
    "sequence_dir",
    "surface_truth",
]
