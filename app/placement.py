"""Where the frame loop finds the floor and puts the virtual scene: the floor plane detected in
the reconstruction's raycast points (for the light estimator's floor cluster), and a scene spec
placed once on free floor.

Inputs are one frame's core.reconstruction RaycastMaps (`points` (H, W, 3) float32 world, metres;
`valid` (H, W) bool) and its world_from_camera (4, 4); floors are
core.reconstruction.floor.FloorPlane (normal up, the plane normal . x = offset).
"""

from __future__ import annotations

import numpy as np

from core.reconstruction.floor import FloorPlane, detect_floor
from core.scene.mesh import VirtualScene
from core.scene.placement import default_spot, floor_frame, footprint_radius, free_floor_spot
from core.scene.spec import SceneSpec, build_scene

#: model points handed to the floor RANSAC at most, by an even stride (which keeps their spread).
FLOOR_POINTS = 20000
#: without a placed scene the floor is looked for on every frame up to this one, then on every
#: FLOOR_RETRY-th frame only (RANSAC is not free).
FLOOR_EVERY_FRAME = 30
FLOOR_RETRY = 10
#: fewer valid model points than this: too little of the room to look for a floor in.
FLOOR_MIN_POINTS = 1000
#: on the first PLACE_EARLY_FRAMES frames a scene is placed only when this fraction of the raycast
#: is valid: the model is still thin, wait a frame or two for free-space evidence.
PLACE_EARLY_FRAMES = 2
PLACE_MIN_VALID = 0.85


def model_points(maps, cap: int = FLOOR_POINTS) -> np.ndarray:
    """The model's valid raycast points, (P, 3) float32 world, at most about `cap` by an even
    stride."""
    pts = maps.points[maps.valid]
    return pts[:: len(pts) // cap] if len(pts) > cap else pts


def floor_for_light(maps, world_from_camera: np.ndarray, frame_index: int,
                    placed: FloorPlane | None) -> FloorPlane | None:
    """The floor to give the light estimator at frame `frame_index`: the placed scene's floor when
    there is one, else core.reconstruction.floor.detect_floor on the model's points on the frames
    it is tried on (every frame up to FLOOR_EVERY_FRAME, then every FLOOR_RETRY-th). None: none
    this frame."""
    if placed is None and frame_index >= FLOOR_EVERY_FRAME and frame_index % FLOOR_RETRY:
        return None
    if placed is not None:
        return placed
    pts = model_points(maps)
    if len(pts) < FLOOR_MIN_POINTS:
        return None
    return detect_floor(pts, camera_centre=world_from_camera[:3, 3])


def place_scene(spec: SceneSpec, maps, world_from_camera: np.ndarray,
                frame_index: int) -> tuple[FloorPlane, VirtualScene] | None:
    """The floor and the scene `spec` built on it, at the free floor spot nearest a spot straight
    ahead (core.scene.spec.free_floor_spot; the default spot when none is free). None while no
    floor is seen."""
    if frame_index < PLACE_EARLY_FRAMES and maps.valid.mean() < PLACE_MIN_VALID:
        return None
    pts = model_points(maps)
    floor = detect_floor(pts, camera_centre=world_from_camera[:3, 3])
    if floor is None:
        return None
    spot = free_floor_spot(pts, floor.normal, floor.offset, world_from_camera,
                           footprint_radius(spec))
    if spot is None:
        spot = default_spot(floor.normal, floor.offset, world_from_camera)
    return floor, build_scene(spec, floor_frame(floor.normal, spot, world_from_camera))
