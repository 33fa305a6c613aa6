"""The synthetic sequences (the seven of docs/DESIGN.md section 4, and `emitter`; `probeless
synth`): what each one's camera, light and geometry do over time, and where generated sequences
are cached.

`SEQUENCES` names them (name -> one-line description), `ALBEDOS` the two albedo variants;
`camera_pose(name, frame)` is a sequence's (4, 4) float64 world_from_camera (identity at frame 0),
`area_on` and `light_spec` its light's animation. The true light, geometry and surface are in
core.synth.truth, the generator in core.synth.generator.
"""

from __future__ import annotations

import functools
import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from core.config import ROOT
from core.frames import Intrinsics
from core.synth import light as SL
from core.synth import room as SS

#: bump when the generator's output changes (invalidates cached sequences).
VERSION = 3

#: the sequences: name -> one-line description (camera / light / geometry).
SEQUENCES: dict[str, str] = {
    "static": "still camera, still light, static geometry (for flicker)",
    "light-move": "still camera, area light circling, static geometry",
    "cam-move": "smooth camera arc, still light, static geometry",
    "both-move": "smooth camera arc, area light circling, static geometry",
    "dynamic": "smooth camera arc, still light, a box drops onto the table mid-sequence",
    "handheld": "jittery hand-held camera, still light, static geometry",
    "light-switch": "still camera, area light switched off and on again (dim sky stays)",
    "emitter": "smooth camera arc, a glowing lamp in view above the table is the light (its "
               "pixels and the lit tops clip), static geometry",
}
#: camera path, light animation and moving object of each sequence.
_SPEC = {
    "static": ("still", "still", False),
    "light-move": ("still", "circle", False),
    "cam-move": ("arc", "still", False),
    "both-move": ("arc", "circle", False),
    "dynamic": ("arc", "still", True),
    "handheld": ("handheld", "still", False),
    "light-switch": ("still", "switch", False),
    "emitter": ("arc", "lamp", False),
}
ALBEDOS = ("uniform", "varied")

#: brightest diffuse surface (highest albedo channel, facing the light, unoccluded), linear.
BRIGHTEST = 0.8
#: period of the circling area light, seconds (light-move, both-move).
LIGHT_PERIOD = 10.0
#: light-switch: the area light is off for frames [0.35 N, 0.65 N).
SWITCH_WINDOW = (0.35, 0.65)
#: `emitter`: the brightest diffuse surface there, linear: above 1, so the lit tops clip.
BRIGHTEST_LAMP = 1.25
#: `emitter`: the lamp ball's radiance as the camera sees it, linear RGB (clips to white).
LAMP_RGB = (4.0, 3.7, 3.2)
#: `emitter`: angular radius of the distant light that stands for the lamp (its glow).
LAMP_LIGHT_RADIUS = np.radians(12.0)
#: depth_scale of the written recordings (uint16 millimetres).
DEPTH_SCALE = 1000.0

def cache_root() -> Path:
    """Folder of cached sequences: $PROBELESS_SYNTH_CACHE or <repo>/.cache/synth."""
    env = os.environ.get("PROBELESS_SYNTH_CACHE")
    return Path(env) if env else ROOT / ".cache" / "synth"


def _check(name: str, albedo: str = "uniform", frames: int = 1, size=(640, 480)) -> None:
    if name not in SEQUENCES:
        raise ValueError(f"unknown synthetic sequence {name!r}; known: {', '.join(SEQUENCES)}")
    if albedo not in ALBEDOS:
        raise ValueError(f"albedo must be one of {ALBEDOS}, got {albedo!r}")
    if not (isinstance(frames, (int, np.integer)) and frames >= 1):
        raise ValueError(f"frames must be an integer >= 1, got {frames!r}")
    if len(size) != 2 or not all(isinstance(s, (int, np.integer)) and s >= 8 for s in size):
        raise ValueError(f"size must be (width, height) integers >= 8, got {size!r}")


def intrinsics_for(size: tuple[int, int]) -> Intrinsics:
    """Kinect-like pinhole: fx = fy = 525 px at 640x480, scaled with the image; centred."""
    w, h = int(size[0]), int(size[1])
    return Intrinsics(525.0 * w / 640.0, 525.0 * h / 480.0, (w - 1) / 2.0, (h - 1) / 2.0, w, h)


def camera_pose(name: str, frame: int, seed: int = 0) -> np.ndarray:
    """(4, 4) float64 ground-truth world_from_camera of `frame` (identity at frame 0)."""
    _check(name)
    T = SS.WORLD_FROM_ROOM @ SS.room_from_camera(_SPEC[name][0], frame / SS.FPS, seed)
    if frame == 0:
        T = np.eye(4)  # exact (the product is identity to rounding)
    return T


def area_on(name: str, frame: int, frames: int) -> bool:
    """Whether the area light is on at `frame` (False only inside light-switch's off window)."""
    if _SPEC[name][1] != "switch":
        return True
    a = max(1, int(SWITCH_WINDOW[0] * frames))
    b = max(int(round(SWITCH_WINDOW[1] * frames)), a + 1)
    return not (a <= frame < b)


def has_lamp(name: str) -> bool:
    """Whether the sequence shows a lamp (core.synth.room.lamp_mesh) that is its light."""
    return _SPEC[name][1] == "lamp"


def lamp_direction_room() -> np.ndarray:
    """(3,) unit room-frame direction from the table top's centre to the lamp."""
    top = np.array([SS.TABLE_CENTRE[0], SS.TABLE_CENTRE[1], SS.TABLE_TOP_Z[1]])
    v = np.asarray(SS.LAMP_CENTRE) - top
    return v / np.linalg.norm(v)


def light_spec(name: str, frame: int, frames: int) -> SL.AreaSky:
    spec = SL.AreaSky()
    kind = _SPEC[name][1]
    if kind == "lamp":
        d = lamp_direction_room()
        return replace(spec, elevation=float(np.arcsin(d[2])),
                       azimuth=float(np.arctan2(d[1], d[0])), radius=float(LAMP_LIGHT_RADIUS))
    if kind == "circle":
        spec = replace(spec, azimuth=spec.azimuth + 2 * np.pi * (frame / SS.FPS) / LIGHT_PERIOD)
    if not area_on(name, frame, frames):
        spec = replace(spec, area_on=0.0)
    return spec


@functools.lru_cache(maxsize=16)
def light_scale(albedo: str, name: str = "static") -> float:
    """Scale of sequence `name`'s light: its brightest diffuse surface (unoccluded, facing the
    light at the highest albedo) is BRIGHTEST linear, BRIGHTEST_LAMP with a lamp."""
    if has_lamp(name):
        l0 = SL.project_world(light_spec(name, 0, 1), SS.WORLD_FROM_ROOM)
        top = BRIGHTEST_LAMP
    else:
        l0 = SL.project_world(SL.AreaSky(), SS.WORLD_FROM_ROOM)
        top = BRIGHTEST
    return top / (float(SS.albedo_table(albedo).max()) * SL.peak_unoccluded(l0))
