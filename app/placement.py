"""Where the frame loop finds the floor and puts the virtual scene: the floor tracked over frames
in the reconstruction's raycast points (core.reconstruction.floor.FloorTracker: confident once
seen in several frames, the camera above it), and a scene spec placed on it where the camera
sees the first piece whole, placed again when a better floor is confirmed before the user has
moved a piece.

Inputs are one frame's core.reconstruction RaycastMaps (`points` (H, W, 3) float32 world, metres;
`valid` (H, W) bool; `depth` (H, W) float32 metres) and its world_from_camera (4, 4); floors are
core.reconstruction.floor.FloorPlane (normal up, the plane normal . x = offset).
"""

from __future__ import annotations

import numpy as np

from core.frames import Intrinsics
from core.reconstruction.floor import FloorPlane, FloorTracker, detect_floor, same_plane
from core.scene.mesh import VirtualScene
from core.scene.placement import default_spot, floor_frame, footprint_radius, free_floor_spots
from core.scene.spec import SceneSpec, build_scene

#: model points handed to the floor RANSAC at most, by an even stride (which keeps their spread).
FLOOR_POINTS = 20000
#: the floor is looked for on every frame up to this one, then on every FLOOR_RETRY-th frame only
#: (RANSAC is not free).
FLOOR_EVERY_FRAME = 30
FLOOR_RETRY = 10
#: fewer valid model points than this: too little of the room to look for a floor in.
FLOOR_MIN_POINTS = 1000
#: the placed piece's vertices must project this fraction of the image size inside its border.
VIEW_MARGIN = 0.03
#: candidate spots: floor points under an image grid of this many columns x rows over the lower
#: part of the image (rows from VIEW_ROWS_FROM of the height down).
VIEW_COLUMNS, VIEW_ROWS, VIEW_ROWS_FROM = 7, 6, 0.45
#: a spot is free when fewer real points than this rise CLEARANCE to 2 m above the floor within the
#: piece's footprint radius (a few noisy points are not furniture).
FREE_MAX_POINTS = 20
CLEARANCE = 0.03
#: free floor spots tried at most per placement (each costs a projection of the piece).
MAX_FREE_SPOTS = 200
#: a piece's vertex is hidden when the model is nearer than it by more than this, metres.
HIDDEN_DEPTH = 0.05
#: the share of the first piece's vertices not behind real surfaces that ends the search early
#: (all must be inside the image; a few may sit behind noisy model surface), fraction.
SEEN_FRACTION = 0.97

#: the states placement reports (HUD and summary.json).
LOOKING = "looking for the floor"
PLACED = "placed"
NO_SPOT = "floor found, no spot in view"


def model_points(maps, cap: int = FLOOR_POINTS) -> np.ndarray:
    """The model's valid raycast points, (P, 3) float32 world, at most about `cap` by an even
    stride."""
    pts = maps.points[maps.valid]
    return pts[:: len(pts) // cap] if len(pts) > cap else pts


def model_normals(maps, cap: int = FLOOR_POINTS) -> np.ndarray | None:
    """The normals of `model_points(maps, cap)`, (P, 3) float32 world, or None when the maps have
    none."""
    normals = getattr(maps, "normals", None)
    if normals is None:
        return None
    n = normals[maps.valid]
    return n[:: len(n) // cap] if len(n) > cap else n


def floor_due(frame_index: int) -> bool:
    """Whether the floor is looked for at frame `frame_index` (every frame up to
    FLOOR_EVERY_FRAME, then every FLOOR_RETRY-th)."""
    return frame_index < FLOOR_EVERY_FRAME or frame_index % FLOOR_RETRY == 0


def project(points: np.ndarray, intr: Intrinsics, world_from_camera: np.ndarray):
    """(N, 3) world points -> (uv (N, 2) float64 pixels, z (N,) float64 metres) in the camera."""
    T = np.linalg.inv(world_from_camera)
    pc = np.asarray(points, np.float64) @ T[:3, :3].T + T[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([pc[:, 0] / z * intr.fx + intr.cx, pc[:, 1] / z * intr.fy + intr.cy], 1)
    return uv, z


def seen_fraction(vertices: np.ndarray, intr: Intrinsics, world_from_camera: np.ndarray,
                  maps=None, margin: float = VIEW_MARGIN) -> float:
    """The fraction of a piece's (V, 3) world vertices the camera sees: in front of it, inside the
    image by `margin` of its size and, with `maps` (the model's raycast from this camera), not
    behind the real surface by more than HIDDEN_DEPTH (1.0: the camera sees it whole)."""
    uv, z = project(vertices, intr, world_from_camera)
    inside = _inside(uv, z, intr, margin)
    return float((inside if maps is None else _unhidden(inside, uv, z, intr, maps)).mean())


def _inside(uv: np.ndarray, z: np.ndarray, intr: Intrinsics, margin: float) -> np.ndarray:
    mx, my = margin * intr.width, margin * intr.height
    return ((z > 0.1) & (uv[:, 0] >= mx - 0.5) & (uv[:, 0] <= intr.width - 0.5 - mx)
            & (uv[:, 1] >= my - 0.5) & (uv[:, 1] <= intr.height - 0.5 - my))


def _unhidden(inside: np.ndarray, uv: np.ndarray, z: np.ndarray, intr: Intrinsics, maps) -> np.ndarray:
    """`inside` less the vertices more than HIDDEN_DEPTH behind the model's surface in `maps`."""
    out = inside.copy()
    if inside.any():
        u = np.clip(np.rint(uv[inside, 0]).astype(np.int64), 0, intr.width - 1)
        v = np.clip(np.rint(uv[inside, 1]).astype(np.int64), 0, intr.height - 1)
        d = np.where(maps.valid[v, u], maps.depth[v, u], 0.0)
        out[np.flatnonzero(inside)] = (d <= 0) | (z[inside] <= d + HIDDEN_DEPTH)
    return out


def obstacles(points: np.ndarray, floor: FloorPlane) -> np.ndarray:
    """The real points (N, 3) that stand CLEARANCE to 2 m above `floor`, dropped onto it: (K, 3)
    float64 world, what `spot_free` counts."""
    p = np.asarray(points, np.float64)
    h = p @ floor.normal - floor.offset
    tall = (h > CLEARANCE) & (h < 2.0)
    return p[tall] - np.outer(h[tall], floor.normal)


def spot_free(obstacle_points: np.ndarray, floor: FloorPlane, spot: np.ndarray, radius: float) -> bool:
    """Whether fewer than FREE_MAX_POINTS of `obstacles` (K, 3) lie within `radius` metres of `spot`
    (3,) along the floor: no real geometry stands there."""
    s = np.asarray(spot, np.float64)
    s = s - (s @ floor.normal - floor.offset) * floor.normal
    near = np.einsum("ij,ij->i", obstacle_points - s, obstacle_points - s) < radius * radius
    return int(np.count_nonzero(near)) < FREE_MAX_POINTS


def _seen(vertices: np.ndarray, intr: Intrinsics, world_from_camera: np.ndarray, maps) -> tuple[float, float]:
    """(`seen_fraction` without maps, with them) from one projection."""
    uv, z = project(vertices, intr, world_from_camera)
    inside = _inside(uv, z, intr, VIEW_MARGIN)
    whole = float(inside.mean())
    return whole, float(_unhidden(inside, uv, z, intr, maps).mean())


def view_spots(floor: FloorPlane, intr: Intrinsics, world_from_camera: np.ndarray) -> list[np.ndarray]:
    """Floor points under a VIEW_COLUMNS x VIEW_ROWS grid of the lower image, nearest the image's
    lower middle first; (3,) world points 0.5 to 4 m from the camera's foot point."""
    c = world_from_camera[:3, 3]
    R = world_from_camera[:3, :3]
    height = float(c @ floor.normal - floor.offset)
    foot = c - floor.normal * height
    us = np.linspace(0.15, 0.85, VIEW_COLUMNS) * intr.width
    vs = np.linspace(VIEW_ROWS_FROM, 0.95, VIEW_ROWS) * intr.height
    out = []
    for v in vs:
        for u in us:
            d = R @ np.array([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0])
            den = float(floor.normal @ d)
            if den >= -1e-6:
                continue
            p = c + d * (-height / den)
            if 0.5 <= np.linalg.norm(p - foot) <= 4.0:
                out.append((abs(u / intr.width - 0.5) + abs(v / intr.height - 0.7), p))
    return [p for _, p in sorted(out, key=lambda t: t[0])]


def place_on(spec: SceneSpec, floor: FloorPlane, maps, world_from_camera: np.ndarray,
             intr: Intrinsics) -> VirtualScene | None:
    """The scene `spec` built on `floor` where the camera sees its first piece whole: inside the
    image (`seen_fraction`) on a spot free of real geometry (`spot_free` of the `obstacles`), the first such spot with
    SEEN_FRACTION of it not behind real surfaces, else the least hidden one. Spots tried: the free
    floor spots nearest a spot straight ahead (core.scene.placement.free_floor_spots), the default
    spot, then floor points across the lower image (`view_spots`). None when no spot qualifies.
    """
    pts = model_points(maps)
    radius = footprint_radius(spec)
    free = free_floor_spots(pts, floor.normal, floor.offset, world_from_camera, radius)
    if len(free) > MAX_FREE_SPOTS:  # nearest the spot ahead first, then an even spread
        free = np.concatenate([free[:MAX_FREE_SPOTS // 2], free[MAX_FREE_SPOTS // 2 :: max(
            1, (len(free) - MAX_FREE_SPOTS // 2) // (MAX_FREE_SPOTS // 2))]])
    spots = list(free) + [default_spot(floor.normal, floor.offset, world_from_camera)] + view_spots(
        floor, intr, world_from_camera)
    # the floor frame's axes depend on the floor and the camera only: a spot moves the piece
    objs = build_scene(spec, floor_frame(floor.normal, spots[0], world_from_camera)).visible_objects()
    if not objs:
        return None
    v0 = objs[0].world_vertices().astype(np.float64) - spots[0]
    obst = obstacles(pts, floor)
    best, best_seen = None, -1.0
    for spot in spots:
        if not spot_free(obst, floor, spot, radius):
            continue
        whole, seen = _seen(v0 + spot, intr, world_from_camera, maps)
        if whole < 1.0:
            continue
        if seen > best_seen:
            best, best_seen = spot, seen
        if seen >= SEEN_FRACTION:
            break
    return None if best is None else build_scene(spec, floor_frame(floor.normal, best, world_from_camera))


class Placement:
    """The floor and the scene on it for one camera stream (see the module docstring).

    State: `tracker` (FloorTracker), `floor` (the floor the scene stands on, None before),
    `scene` (VirtualScene or None), `moved` (the user has moved a piece: no automatic re-placing
    from then on) and `state` (LOOKING, PLACED or NO_SPOT)."""

    def __init__(self, spec: SceneSpec | None, intr: Intrinsics):
        self.spec = spec
        self.intr = intr
        self.up_hint: np.ndarray | None = None  # world up from the sensor's gravity (the pipeline sets it)
        self.tracker = FloorTracker()
        self.floor: FloorPlane | None = None
        self.scene: VirtualScene | None = None
        self.moved = False
        self.state = LOOKING

    def reset(self) -> None:
        """A new world (the reconstruction was reset, its next frame is the new first camera): the
        floors seen are forgotten; a scene the user has not moved is placed again on the new
        world's floor, a moved one stays as the user left it."""
        self.tracker = FloorTracker()
        self.floor = None  # the new world's floor is looked for; a moved scene stays on no floor
        if not self.moved:
            self.scene, self.state = None, LOOKING

    @property
    def settled(self) -> bool:
        """Nothing more to do: placed, moved by the user and standing on a known floor."""
        return self.scene is not None and self.moved and self.floor is not None

    def step(self, maps, world_from_camera: np.ndarray, frame_index: int) -> None:
        """Look for the floor on this frame when due (`floor_due`; once placed, every
        FLOOR_RETRY-th frame); place the scene once a floor is confident (again when a lower one
        is confirmed before the user moved a piece)."""
        if self.settled or not floor_due(frame_index):
            return
        if self.scene is not None and frame_index % FLOOR_RETRY:
            return  # placed: a better floor is looked for on every FLOOR_RETRY-th frame only
        pts = model_points(maps)
        if len(pts) >= FLOOR_MIN_POINTS:
            self.tracker.observe(detect_floor(pts, up_hint=self.up_hint,
                                              camera_centre=world_from_camera[:3, 3],
                                              normals=model_normals(maps)), frame_index)
        best = self.tracker.floor
        if best is None or self.spec is None:
            return
        if self.scene is not None and (self.moved or same_plane(best, self.floor)):
            # the same floor better known, or a moved scene's floor after a reset: the pieces stay
            self.floor = best
            return
        scene = place_on(self.spec, best, maps, world_from_camera, self.intr)
        if scene is not None:
            self.floor, self.scene, self.state = best, scene, PLACED
        elif self.scene is None:
            self.state = NO_SPOT

    @property
    def confident_floor(self) -> FloorPlane | None:
        """The floor the pieces stand on, else the tracker's confident floor, else None."""
        return self.floor if self.floor is not None else self.tracker.floor


def placement_summary(pipe_floor_state: str, placement: Placement, scene: VirtualScene | None,
                      first_from_world: np.ndarray | None = None) -> dict:
    """summary.json's floor and pieces (docs/DESIGN.md, section 5), in the first camera's frame
    (`first_from_world` (4, 4) turns the pipeline's world into it; None: they are the same):
    "floor_state"; "floor": {"normal", "offset", "frame", "seen_in_frames", "first_camera_height"} once
    one is confident; "pieces": [{"name", "world_from_object" (4, 4)}] once placed."""
    F = np.eye(4) if first_from_world is None else np.asarray(first_from_world, np.float64)
    out: dict = {"floor_state": pipe_floor_state}
    fl = placement.confident_floor
    if fl is not None:
        n = F[:3, :3] @ fl.normal
        off = float(fl.offset + n @ F[:3, 3])
        out["floor"] = {"normal": n.round(6).tolist(), "offset": round(off, 6),
                        "frame": "first camera", "seen_in_frames": [int(i) for i in fl.frames],
                        "first_camera_height": round(-off, 6)}
    if scene is not None:
        out["pieces"] = [{"name": o.name, "world_from_object": (F @ o.world_from_object).round(6).tolist()}
                         for o in scene.visible_objects()]
    return out
