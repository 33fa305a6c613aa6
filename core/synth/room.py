"""Procedural indoor scene and camera paths of the synthetic sequences (core.synth.sequences).

The scene is built in a "room" frame (metres, right-handed, x right, y forward = away from the
first camera, z up, floor at z = 0) and then expressed in the world frame of docs/DESIGN.md section 2:
the first camera's frame (OpenCV axes, x right, y down, z forward). Every sequence starts at the
same camera pose, so `WORLD_FROM_ROOM` is one constant and the floor plane in world coordinates is
the same for all of them.

Geometry is a finely tessellated triangle soup (each planar face its own grid, so normals are
exact per face); the renderer precomputes visibility-aware transfer per vertex and interpolates it.

Arrays: vertices (V, 3) float32 m, normals (V, 3) float32 unit, triangles (F, 3) int32
(counter-clockwise seen from the side the normal points to), tri_part (F,) int16 part ids into
`PARTS`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.geometry import look_at

#: frames per second of every synthetic sequence (timestamps are index / FPS).
FPS = 30.0

#: surface parts; per-triangle ids index this tuple. Albedo tables are keyed by these names.
PARTS = (
    "floor_a",
    "floor_b",
    "wall_back",
    "wall_left",
    "wall_right",
    "table_top",
    "table_leg",
    "box_red",
    "box_blue",
    "cylinder",
    "sphere",
    "floor_box",
    "dropped_box",
    "lamp",
)
PART_ID = {p: i for i, p in enumerate(PARTS)}

#: linear-RGB albedo of each part for `--albedo varied` (as in real rooms: floor, walls, furniture,
#: objects differ). Highest channel 0.8, so the light scale keeps the brightest surface ~0.8.
ALBEDO_VARIED = {
    "floor_a": (0.46, 0.32, 0.20),
    "floor_b": (0.36, 0.25, 0.15),
    "wall_back": (0.72, 0.70, 0.64),
    "wall_left": (0.52, 0.60, 0.70),
    "wall_right": (0.70, 0.64, 0.52),
    "table_top": (0.55, 0.38, 0.24),
    "table_leg": (0.15, 0.15, 0.16),
    "box_red": (0.66, 0.12, 0.10),
    "box_blue": (0.10, 0.20, 0.62),
    "cylinder": (0.15, 0.52, 0.20),
    "sphere": (0.80, 0.68, 0.12),
    "floor_box": (0.34, 0.30, 0.26),
    "dropped_box": (0.80, 0.38, 0.08),
    "lamp": (0.80, 0.80, 0.80),  # emissive (core.synth.sequences.LAMP_RGB): never shaded
}
#: the paper's protocol: one albedo everywhere (linear grey).
ALBEDO_UNIFORM = 0.6

#: tessellation spacing, metres (the transfer is interpolated between vertices).
SPACING_FLOOR = 0.02
SPACING_WALL = 0.03
SPACING_FINE = 0.01

# room layout, metres (room frame)
ROOM_X = (-2.0, 2.0)
ROOM_Y = (-1.8, 1.45)
WALL_HEIGHT = 1.7
TABLE_CENTRE = (0.0, 0.4)
TABLE_SIZE = (1.2, 0.7)
TABLE_TOP_Z = (0.72, 0.76)
LEG = 0.05

#: up in the room frame (the cameras' look_at keeps their x axis level).
ROOM_UP = (0.0, 0.0, 1.0)
#: first camera pose (room frame): eye 1.4 m above the floor, looking down at the table.
EYE0 = np.array([0.0, -1.0, 1.4])
TARGET0 = np.array([0.0, 0.4, 0.70])

#: dropped box of the `dynamic` sequence: edge length, rest position on the table, start height,
#: and the fraction of the sequence over which it falls (outside the view before, at rest after).
DROP_SIZE = 0.16
DROP_REST = np.array([0.02, 0.60, TABLE_TOP_Z[1] + DROP_SIZE / 2])
DROP_START_Z = 2.4
DROP_WINDOW = (0.40, 0.50)


@dataclass
class Mesh:
    """Triangle soup. vertices/normals (V, 3) float32, triangles (F, 3) int32, tri_part (F,) int16."""

    vertices: np.ndarray
    normals: np.ndarray
    triangles: np.ndarray
    tri_part: np.ndarray

    @staticmethod
    def concat(meshes: list[Mesh]) -> Mesh:
        offs = np.cumsum([0] + [len(m.vertices) for m in meshes])
        return Mesh(
            np.concatenate([m.vertices for m in meshes]).astype(np.float32),
            np.concatenate([m.normals for m in meshes]).astype(np.float32),
            np.concatenate([m.triangles + o for m, o in zip(meshes, offs)]).astype(np.int32),
            np.concatenate([m.tri_part for m in meshes]).astype(np.int16),
        )

    def transformed(self, a_from_b: np.ndarray) -> Mesh:
        """The mesh with vertices and normals mapped by the rigid (4, 4) transform."""
        R = a_from_b[:3, :3]
        t = a_from_b[:3, 3]
        return Mesh(
            (self.vertices.astype(np.float64) @ R.T + t).astype(np.float32),
            (self.normals.astype(np.float64) @ R.T).astype(np.float32),
            self.triangles,
            self.tri_part,
        )


def _grid(origin, u, v, nu: int, nv: int, part: str, normal=None) -> Mesh:
    """Planar grid from `origin` spanned by vectors u, v with nu x nv cells; normal = u x v."""
    origin, u, v = (np.asarray(a, dtype=np.float64) for a in (origin, u, v))
    n = np.cross(u, v)
    n /= np.linalg.norm(n)
    if normal is not None and np.dot(n, normal) < 0:
        raise ValueError("grid orientation does not match the requested normal")
    a = np.linspace(0.0, 1.0, nu + 1)
    b = np.linspace(0.0, 1.0, nv + 1)
    A, B = np.meshgrid(a, b, indexing="ij")  # (nu+1, nv+1)
    P = origin + A[..., None] * u + B[..., None] * v
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    i00, i10 = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    i01, i11 = idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    tris = np.concatenate([np.stack([i00, i10, i11], 1), np.stack([i00, i11, i01], 1)])
    return Mesh(
        P.reshape(-1, 3).astype(np.float32),
        np.broadcast_to(n, (len(idx.ravel()), 3)).astype(np.float32),
        tris.astype(np.int32),
        np.full(len(tris), PART_ID[part], np.int16),
    )


def _cells(length: float, spacing: float) -> int:
    return max(1, int(np.ceil(length / spacing - 1e-9)))


def quad(origin, u, v, spacing: float, part: str) -> Mesh:
    """Planar rectangle origin + [0,1]u + [0,1]v, normal u x v, cells about `spacing` wide."""
    return _grid(
        origin, u, v, _cells(np.linalg.norm(u), spacing), _cells(np.linalg.norm(v), spacing), part
    )


def box(centre, size, yaw: float, spacing: float, part: str, bottom: bool = True) -> Mesh:
    """Axis-aligned (in z) box rotated by `yaw` radians about z; outward normals."""
    c = np.asarray(centre, dtype=np.float64)
    sx, sy, sz = (np.asarray(size, dtype=np.float64) / 2).tolist()
    cy_, sy_ = np.cos(yaw), np.sin(yaw)
    R = np.array([[cy_, -sy_, 0], [sy_, cy_, 0], [0, 0, 1.0]])
    faces = [  # (origin corner, u, v) in the box frame, u x v outward
        ((-sx, -sy, sz), (2 * sx, 0, 0), (0, 2 * sy, 0)),  # top +z
        ((-sx, -sy, -sz), (0, 2 * sy, 0), (2 * sx, 0, 0)),  # bottom -z
        ((sx, -sy, -sz), (0, 2 * sy, 0), (0, 0, 2 * sz)),  # +x
        ((-sx, -sy, -sz), (0, 0, 2 * sz), (0, 2 * sy, 0)),  # -x
        ((-sx, sy, -sz), (0, 0, 2 * sz), (2 * sx, 0, 0)),  # +y
        ((-sx, -sy, -sz), (2 * sx, 0, 0), (0, 0, 2 * sz)),  # -y
    ]
    if not bottom:
        faces.pop(1)
    ms = [
        quad(c + R @ np.array(o), R @ np.array(u), R @ np.array(v), spacing, part)
        for o, u, v in faces
    ]
    return Mesh.concat(ms)


def cylinder(base_centre, radius: float, height: float, spacing: float, part: str) -> Mesh:
    """Upright cylinder standing on `base_centre` (no bottom cap: it rests on a surface)."""
    c = np.asarray(base_centre, dtype=np.float64)
    n_phi = max(12, _cells(2 * np.pi * radius, spacing))
    n_z = _cells(height, spacing)
    phi = np.linspace(0, 2 * np.pi, n_phi + 1)[:-1]
    z = np.linspace(0, height, n_z + 1)
    P, Z = np.meshgrid(phi, z, indexing="ij")  # (n_phi, n_z+1)
    radial = np.stack([np.cos(P), np.sin(P), np.zeros_like(P)], -1)
    side_v = c + radius * radial + Z[..., None] * np.array([0, 0, 1.0])
    idx = np.arange(n_phi * (n_z + 1)).reshape(n_phi, n_z + 1)
    nxt = np.roll(idx, -1, axis=0)
    a, b = idx[:, :-1].ravel(), nxt[:, :-1].ravel()
    cc, d = nxt[:, 1:].ravel(), idx[:, 1:].ravel()
    side_t = np.concatenate([np.stack([a, b, cc], 1), np.stack([a, cc, d], 1)])
    side = Mesh(
        side_v.reshape(-1, 3).astype(np.float32),
        radial.reshape(-1, 3).astype(np.float32),
        side_t.astype(np.int32),
        np.full(len(side_t), PART_ID[part], np.int16),
    )
    # top cap: polar grid with rings, centre vertex first
    n_r = _cells(radius, spacing)
    r = np.linspace(0, radius, n_r + 1)[1:]
    Rg, Pg = np.meshgrid(r, phi, indexing="ij")  # (n_r, n_phi)
    ring_v = c + np.stack([Rg * np.cos(Pg), Rg * np.sin(Pg), np.full_like(Rg, height)], -1)
    verts = np.concatenate([[c + [0, 0, height]], ring_v.reshape(-1, 3)])
    ridx = 1 + np.arange(n_r * n_phi).reshape(n_r, n_phi)
    rn = np.roll(ridx, -1, axis=1)
    fan = np.stack([np.zeros(n_phi, int), ridx[0], rn[0]], 1)
    a, b = ridx[:-1].ravel(), rn[:-1].ravel()
    cc, d = rn[1:].ravel(), ridx[1:].ravel()
    cap_t = np.concatenate([fan, np.stack([a, d, cc], 1), np.stack([a, cc, b], 1)])
    cap = Mesh(
        verts.astype(np.float32),
        np.broadcast_to([0, 0, 1.0], verts.shape).astype(np.float32),
        cap_t.astype(np.int32),
        np.full(len(cap_t), PART_ID[part], np.int16),
    )
    return Mesh.concat([side, cap])


def sphere(centre, radius: float, spacing: float, part: str) -> Mesh:
    """UV sphere with radial normals."""
    c = np.asarray(centre, dtype=np.float64)
    n_lat = max(8, _cells(np.pi * radius, spacing))
    n_lon = 2 * n_lat
    th = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, n_lon + 1)[:-1]
    T, P = np.meshgrid(th, ph, indexing="ij")  # (n_lat-1, n_lon)
    d = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    d = np.concatenate([[[0, 0, 1.0]], d, [[0, 0, -1.0]]])
    idx = 1 + np.arange((n_lat - 1) * n_lon).reshape(n_lat - 1, n_lon)
    nx = np.roll(idx, -1, axis=1)
    south = len(d) - 1
    top = np.stack([np.zeros(n_lon, int), idx[0], nx[0]], 1)
    bot = np.stack([np.full(n_lon, south), nx[-1], idx[-1]], 1)
    a, b = idx[:-1].ravel(), nx[:-1].ravel()
    cc, e = nx[1:].ravel(), idx[1:].ravel()
    mid = np.concatenate([np.stack([a, e, cc], 1), np.stack([a, cc, b], 1)])
    tris = np.concatenate([top, mid, bot])
    return Mesh(
        (c + radius * d).astype(np.float32),
        d.astype(np.float32),
        tris.astype(np.int32),
        np.full(len(tris), PART_ID[part], np.int16),
    )


def _floor(spacing: float, tile: float = 0.4) -> Mesh:
    """Floor grid; triangles alternate floor_a / floor_b in `tile` squares (wood-like planks)."""
    (x0, x1), (y0, y1) = ROOM_X, ROOM_Y
    m = quad((x0, y0, 0.0), (x1 - x0, 0, 0), (0, y1 - y0, 0), spacing, "floor_a")
    cen = m.vertices[m.triangles].mean(axis=1)
    parity = (np.floor((cen[:, 0] - x0) / tile) + np.floor((cen[:, 1] - y0) / tile)) % 2
    m.tri_part = np.where(parity == 1, PART_ID["floor_b"], PART_ID["floor_a"]).astype(np.int16)
    return m


def static_room_mesh() -> Mesh:
    """The static scene in the room frame (floor, three walls, table, objects)."""
    (x0, x1), (y0, y1) = ROOM_X, ROOM_Y
    h = WALL_HEIGHT
    sw, sf = SPACING_WALL, SPACING_FINE
    parts = [
        _floor(SPACING_FLOOR),
        quad((x0, y1, 0), (x1 - x0, 0, 0), (0, 0, h), sw, "wall_back"),  # normal -y
        quad((x0, y0, 0), (0, y1 - y0, 0), (0, 0, h), sw, "wall_left"),  # normal +x
        quad((x1, y0, 0), (0, 0, h), (0, y1 - y0, 0), sw, "wall_right"),  # normal -x
    ]
    tx, ty = TABLE_CENTRE
    w, d = TABLE_SIZE
    z0, z1 = TABLE_TOP_Z
    parts.append(box((tx, ty, (z0 + z1) / 2), (w, d, z1 - z0), 0.0, sf, "table_top"))
    for sx in (-1, 1):
        for sy in (-1, 1):
            c = (tx + sx * (w / 2 - LEG), ty + sy * (d / 2 - LEG), z0 / 2)
            parts.append(box(c, (LEG, LEG, z0), 0.0, sf, "table_leg", bottom=False))
    parts += [
        box((-0.30, 0.30, z1 + 0.09), (0.22, 0.16, 0.18), np.radians(20), sf, "box_red", False),
        box((0.36, 0.55, z1 + 0.15), (0.12, 0.12, 0.30), np.radians(-10), sf, "box_blue", False),
        cylinder((0.06, 0.18, z1), 0.07, 0.20, sf, "cylinder"),
        sphere((0.32, 0.20, z1 + 0.09), 0.09, sf, "sphere"),
        box(
            (-1.20, 1.05, 0.15),
            (0.40, 0.30, 0.30),
            np.radians(15),
            SPACING_FLOOR,
            "floor_box",
            False,
        ),
    ]
    return Mesh.concat(parts)


#: the `emitter` sequence's lamp: a glowing ball hanging above the back of the table (room frame,
#: metres), in view of the arc's camera.
LAMP_CENTRE = (0.10, 0.70, 1.20)
LAMP_RADIUS = 0.06


def lamp_mesh() -> Mesh:
    """The `emitter` sequence's lamp ball, room frame."""
    return sphere(LAMP_CENTRE, LAMP_RADIUS, SPACING_FINE, "lamp")


def dropped_box_object_mesh() -> Mesh:
    """The `dynamic` sequence's box in its object frame (centre at the origin)."""
    return box((0, 0, 0), (DROP_SIZE,) * 3, 0.0, SPACING_FINE, "dropped_box")


def drop_room_from_object(frame: int, frames: int) -> np.ndarray:
    """(4, 4) pose of the dropped box in the room frame at `frame` of a `frames`-long sequence:
    above the view until DROP_WINDOW[0] of the sequence, falling (constant acceleration) until
    DROP_WINDOW[1], at rest on the table after."""
    s = frame / max(frames - 1, 1)
    s0, s1 = DROP_WINDOW
    a = np.clip((s - s0) / (s1 - s0), 0.0, 1.0)
    z = DROP_START_Z - (DROP_START_Z - DROP_REST[2]) * a * a
    yaw = np.radians(30.0) + np.radians(40.0) * (1.0 - a)
    T = np.eye(4)
    c, s_ = np.cos(yaw), np.sin(yaw)
    T[:3, :3] = [[c, -s_, 0], [s_, c, 0], [0, 0, 1]]
    T[:3, 3] = [DROP_REST[0], DROP_REST[1], z]
    return T


ROOM_FROM_CAMERA0 = look_at(EYE0, TARGET0, ROOM_UP)
#: the world frame is the first camera's frame.
WORLD_FROM_ROOM = np.linalg.inv(ROOM_FROM_CAMERA0)


def _rotvec(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (3,) radians -> (3, 3)."""
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def _arc(t: float, amp_deg: float = 25.0) -> np.ndarray:
    """room_from_camera of the smooth arc around the table at time t seconds (t = 0: first pose).
    Azimuth amp_deg * sin(2 pi t / 12 s), radius +-0.2 m (10 s), height +-0.1 m (8 s), target sway."""
    phi = np.radians(amp_deg) * np.sin(2 * np.pi * t / 12.0)
    rel = EYE0 - TARGET0
    rad0 = np.hypot(rel[0], rel[1])
    rad = rad0 - 0.2 * np.sin(2 * np.pi * t / 10.0)
    ang = np.arctan2(rel[1], rel[0]) + phi
    eye = TARGET0 + np.array([rad * np.cos(ang), rad * np.sin(ang), rel[2]])
    eye[2] += 0.1 * np.sin(2 * np.pi * t / 8.0)
    target = TARGET0 + np.array([0.10 * np.sin(2 * np.pi * t / 9.0), 0.0, 0.0])
    return look_at(eye, target, ROOM_UP)


def room_from_camera(kind: str, t: float, seed: int) -> np.ndarray:
    """(4, 4) room_from_camera at time t (s) for camera path `kind` in {still, arc, handheld}.
    Every path starts at ROOM_FROM_CAMERA0 (t = 0)."""
    if kind == "still":
        return ROOM_FROM_CAMERA0.copy()
    if kind == "arc":
        return _arc(t)
    if kind == "handheld":
        base = _arc(t, amp_deg=10.0)
        rng = np.random.default_rng([seed, 7])
        freqs = np.array([1.1, 2.7, 6.3])  # Hz
        amp_t = np.array([0.006, 0.003, 0.0015])  # m
        amp_r = np.radians([0.6, 0.3, 0.15])  # rad
        ph = rng.uniform(0, 2 * np.pi, size=(2, 3, 3))  # (trans/rot, axis, freq)
        s = np.sin(2 * np.pi * freqs[None, None, :] * t + ph) - np.sin(ph)  # zero at t = 0
        dt = (s[0] * amp_t).sum(-1)
        dr = (s[1] * amp_r).sum(-1)
        J = np.eye(4)
        J[:3, :3] = _rotvec(dr)
        J[:3, 3] = dt
        return base @ J  # jitter in the camera frame
    raise ValueError(f"unknown camera path {kind!r}")


def floor_plane_world() -> tuple[np.ndarray, float]:
    """Floor plane in world coordinates: (normal (3,) unit pointing up into the room, offset d)
    with normal . x + d = 0 on the floor."""
    n = WORLD_FROM_ROOM[:3, :3] @ np.array([0.0, 0.0, 1.0])
    p = WORLD_FROM_ROOM[:3, 3]  # room origin lies on the floor
    return n, float(-n @ p)


def albedo_table(albedo: str) -> np.ndarray:
    """(len(PARTS), 3) float32 linear albedo per part for `uniform` or `varied`."""
    if albedo == "uniform":
        return np.full((len(PARTS), 3), ALBEDO_UNIFORM, np.float32)
    if albedo == "varied":
        return np.array([ALBEDO_VARIED[p] for p in PARTS], np.float32)
    raise ValueError(f"albedo must be 'uniform' or 'varied', got {albedo!r}")
