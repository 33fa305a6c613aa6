"""A small analytic test room for the reconstruction's tests and benchmark (independent of
core.synth.sequences): an inside-out box room with a few boxes, rendered exactly (Open3D RaycastingScene)
into depth and a procedurally textured colour image, for any camera path.

Functions on (4, 4) float64 world_from_camera poses; images follow core.frames conventions.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from core.frames import Intrinsics, RGBDFrame
from core.geometry import look_at
from core.scene.mesh import box


def _box_mesh(centre, size, inside_out: bool = False) -> o3d.t.geometry.TriangleMesh:
    """core.scene.mesh.box as an Open3D mesh; `inside_out` faces it inwards (a room's walls)."""
    v, t = box(size, centre)
    m = o3d.t.geometry.TriangleMesh()
    m.vertex.positions = o3d.core.Tensor(v)
    m.triangle.indices = o3d.core.Tensor(np.ascontiguousarray(t[:, ::-1] if inside_out else t))
    return m


class BoxRoom:
    """A 3.2 x 2.4 x 3.4 m room (y down, as the camera: floor at y = +1.2), camera near the origin
    looking along +z; optional extra boxes (centre, size) e.g. to make the scene change."""

    def __init__(self, boxes=((0.3, 0.9, 1.3, 0.5, 0.6, 0.4), (-0.7, 0.7, 1.8, 0.4, 1.0, 0.6))):
        self.boxes = [tuple(b) for b in boxes]
        self._build()

    def _build(self):
        room = _box_mesh((0.0, 0.0, 0.9), (3.2, 2.4, 3.4), inside_out=True)
        meshes = [room] + [_box_mesh(b[:3], b[3:]) for b in self.boxes]
        self.scene = o3d.t.geometry.RaycastingScene()
        for m in meshes:
            self.scene.add_triangles(m)

    def floor_y(self) -> float:
        """The floor plane is y = floor_y (world), its up normal (0, -1, 0)."""
        return 1.2

    def render(self, room_from_camera: np.ndarray, intr: Intrinsics, noise: float = 0.0, rng=None):
        """Room-frame camera -> (depth (H,W) float32 m, colour (H,W,3) uint8 sRGB) seen by the camera."""
        u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
        d = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, float)], -1)
        R = room_from_camera[:3, :3]
        C = room_from_camera[:3, 3]
        dw = d @ R.T
        rays = np.concatenate([np.broadcast_to(C, dw.shape), dw], -1).astype(np.float32)
        ans = self.scene.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy()
        hit = np.isfinite(t)
        depth = np.where(hit, t, 0).astype(np.float32)  # t along a z=1 ray is camera depth
        if noise > 0:
            rng = rng or np.random.default_rng(0)
            depth = np.where(hit, depth + rng.normal(0, noise, depth.shape) * depth**2, 0).astype(np.float32)
        p = C + dw * np.where(hit, t, 0)[..., None]
        tex = 0.5 + 0.2 * np.sin(p[..., 0] * 9.0) * np.cos(p[..., 2] * 7.0) + 0.15 * np.sin(p[..., 1] * 11.0 + p[..., 2] * 5)
        geom = ans["geometry_ids"].numpy().astype(np.float64)
        base = np.stack([0.6 + 0.1 * np.sin(geom), 0.55 + 0.1 * np.cos(geom * 1.7), 0.5 + 0.1 * np.sin(geom * 2.3)], -1)
        col = np.clip(base * tex[..., None] * 1.3, 0, 1)
        col[~hit] = 0
        return depth, (col * 255 + 0.5).astype(np.uint8)


def look_pose(eye, target=(0.0, 0.5, 1.5), down=(0.0, 1.0, 0.0)) -> np.ndarray:
    """room_from_camera (4, 4) of a camera at `eye` looking at `target` (OpenCV axes, y towards
    `down`)."""
    return look_at(np.asarray(eye, float), target, -np.asarray(down, float))


def arc_path(
    n: int, radius: float = 0.25, jitter: float = 0.0, seed: int = 0, step: float = 0.015
) -> list[np.ndarray]:
    """n room_from_camera poses on a smooth arc, `step` radians of arc a frame (0.015 rad at
    radius 0.25 m: ~4 mm and ~1 degree a frame, hand-held at 30 Hz); jitter: std of a random
    offset per frame, metres."""
    rng = np.random.default_rng(seed)
    poses = []
    for i in range(n):
        a = (i - (n - 1) / 2) * step
        eye = np.array([radius * np.sin(a), 0.05 * np.sin(2 * a), -0.3 + radius * (1 - np.cos(a))])
        if jitter:
            eye = eye + rng.normal(0, jitter, 3)
        poses.append(look_pose(eye))
    return poses


def sequence(room: BoxRoom, room_poses: list[np.ndarray], intr: Intrinsics, noise: float = 0.0, seed: int = 0):
    """Frames with ground truth in the world = first camera frame (as docs/DESIGN.md asks of synthetic
    sequences). Returns (frames, room_from_world)."""
    rng = np.random.default_rng(seed)
    room_from_world = room_poses[0]
    world_from_room = np.linalg.inv(room_from_world)
    frames = []
    for i, P in enumerate(room_poses):
        depth, col = room.render(P, intr, noise, rng)
        frames.append(RGBDFrame(col, depth, i / 30.0, intr, i, world_from_camera=world_from_room @ P))
    return frames, room_from_world
