"""Synthetic observations for the light estimator's tests and benchmark (no rendering, no
reconstruction): points on the planes of a small room (floor, three walls, a table box) seen from a
camera, with known albedos and a known SH light, colour = albedo ⊙ (T · l).

World axes as everywhere (docs/DESIGN.md): y down, so the floor's normal is (0, -1, 0); the camera at
`camera_centre` looks roughly along +z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.directions import fibonacci_sphere
from core.light import sh as shm

#: albedo sets: "uniform" (one grey albedo everywhere) and "varied" (the issue's set-up: a brown
#: table, a beige floor, grey walls, plus a blue sofa).
ALBEDOS = {
    "uniform": {"floor": (0.5,) * 3, "wall": (0.5,) * 3, "table": (0.5,) * 3, "sofa": (0.5,) * 3},
    "varied": {
        "floor": (0.70, 0.58, 0.42),
        "wall": (0.40, 0.40, 0.40),
        "table": (0.35, 0.20, 0.10),
        "sofa": (0.15, 0.22, 0.40),
    },
}


def _rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _box(name, surface, centre, half, yaw_deg, faces=("top", "front", "left", "right")):
    """Planes of an axis-aligned box (half extents hx, hy, hz) turned by yaw about the vertical;
    'top' faces up (-y), 'front' faces the camera (-z before the yaw)."""
    R = _rot_y(yaw_deg)
    hx, hy, hz = half
    c = np.asarray(centre, float)
    spec = {
        "top": ((0, -1, 0), (0, -hy, 0), (hx, 0, 0), (0, 0, hz)),
        "front": ((0, 0, -1), (0, 0, -hz), (hx, 0, 0), (0, hy, 0)),
        "back": ((0, 0, 1), (0, 0, hz), (hx, 0, 0), (0, hy, 0)),
        "left": ((-1, 0, 0), (-hx, 0, 0), (0, 0, hz), (0, hy, 0)),
        "right": ((1, 0, 0), (hx, 0, 0), (0, 0, hz), (0, hy, 0)),
    }
    out = []
    for f in faces:
        n, off, u, v = (np.asarray(x, float) for x in spec[f])
        out.append((f"{name}_{f}", surface, R @ n, c + R @ off, R @ u, R @ v))
    return out


def _tilted(name, surface, centre, normal, half_u, half_v):
    n = np.asarray(normal, float)
    n /= np.linalg.norm(n)
    u = np.cross(n, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return [(name, surface, n, np.asarray(centre, float), u * half_u, v * half_v)]


# (name, surface, normal, centre, half-extent vectors u, v); the room spans x in [-2, 2],
# y in [-2.5, 0] (floor at y = 0, y down), z in [1, 5]; the camera at y = -1.5 m looks along +z.
_PLANES = [
    ("floor", "floor", (0, -1, 0), (0, 0, 3.0), (2, 0, 0), (0, 0, 2.0)),
    ("back", "wall", (0, 0, -1), (0, -1.25, 5.0), (2, 0, 0), (0, 1.25, 0)),
    ("left", "wall", (1, 0, 0), (-2, -1.25, 3.0), (0, 0, 2.0), (0, 1.25, 0)),
    ("right", "wall", (-1, 0, 0), (2, -1.25, 3.0), (0, 0, 2.0), (0, 1.25, 0)),
    *_box("table", "table", (0.3, -0.375, 2.8), (0.6, 0.375, 0.4), 25.0),
    *_box("sofa", "sofa", (-1.2, -0.2, 4.2), (0.6, 0.2, 0.35), -20.0, ("top", "front", "right")),
    *_tilted("sofa_back", "sofa", (-1.2, -0.6, 4.6), (0.2, -0.6, -0.8), 0.6, 0.3),
]

@dataclass
class Observations:
    colour: np.ndarray  # (M, 3) float32 linear
    T: np.ndarray  # (M, 16) float32
    points: np.ndarray  # (M, 3) float32 world
    normals: np.ndarray  # (M, 3) float32 world unit
    albedo: np.ndarray  # (M, 3) float32 truth
    surface: np.ndarray  # (M,) int index into _PLANES
    camera_centre: np.ndarray  # (3,) float64


def room_light(direction=(-0.45, -0.8, -0.35), radiance=(2.6, 2.5, 2.3), ambient=0.2) -> np.ndarray:
    """(16, 3) ground-truth light: a directional light from `direction` (towards the light; up is
    -y) plus a uniform ambient of radiance `ambient`."""
    l = shm.directional_light(np.asarray(direction, float), np.asarray(radiance, float))
    l[0] += ambient / 0.282095
    return l


def occluded_transfer(normals: np.ndarray, points: np.ndarray, n_dirs: int = 81) -> np.ndarray:
    """Transfer by quadrature (docs/DESIGN.md) with the directions towards the nearest wall corner
    partly blocked: a cone of half-angle 35° around the direction to the room's upper-left corner
    is occluded for points within 1 m of the left wall (a cupboard). (M, 16) float32."""
    d = fibonacci_sphere(n_dirs).astype(np.float64)
    Y = shm.basis(d)
    cos = np.maximum(0.0, normals @ d.T)
    axis = np.array([-0.6, -0.6, 0.5])
    axis /= np.linalg.norm(axis)
    blocked = (d @ axis) > np.cos(np.radians(35.0))
    near = points[:, 0] < -1.0
    V = np.ones_like(cos)
    V[np.ix_(near, blocked)] = 0.0
    return ((V * cos) @ Y * (4.0 / n_dirs)).astype(np.float32)


def room_observations(
    n: int,
    light: np.ndarray,
    albedo: str | dict = "uniform",
    rng: np.random.Generator | None = None,
    camera_centre=(0.0, -1.5, 0.0),
    surfaces: tuple[str, ...] | None = None,
    noise: float = 0.01,
    occlusion: bool = False,
    quantise: bool = True,
) -> Observations:
    """About n samples on the room's planes seen from camera_centre; colour = albedo ⊙ (T · l)
    with multiplicative noise and optional 8-bit sRGB quantisation. `surfaces` restricts the
    planes by name."""
    rng = rng or np.random.default_rng(0)
    alb = ALBEDOS[albedo] if isinstance(albedo, str) else albedo
    planes = [p for p in _PLANES if surfaces is None or p[0] in surfaces]
    areas = np.array([np.linalg.norm(np.cross(p[4], p[5])) for p in planes])
    counts = np.maximum(1, np.round(n * areas / areas.sum()).astype(int))
    pts, nrm, al, sid = [], [], [], []
    for (name, surf, nr, ce, u, v), cnt in zip(planes, counts):
        s = rng.uniform(-1, 1, (cnt, 2))
        pts.append(np.asarray(ce) + s[:, :1] * np.asarray(u) + s[:, 1:] * np.asarray(v))
        nrm.append(np.tile(np.asarray(nr, float), (cnt, 1)))
        al.append(np.tile(np.asarray(alb[surf], float), (cnt, 1)))
        sid.append(np.full(cnt, [p[0] for p in _PLANES].index(name)))
    P, N, A, S = (np.concatenate(x) for x in (pts, nrm, al, sid))
    T = occluded_transfer(N, P) if occlusion else shm.unoccluded_transfer(N).astype(np.float32)
    col = A * (T.astype(np.float64) @ light)
    col *= 1.0 + noise * rng.standard_normal(col.shape)
    col = np.clip(col, 0.0, None)
    if quantise:
        from core.frames import linear_to_srgb8, srgb_to_linear

        col = srgb_to_linear(linear_to_srgb8(col))
    cc = np.asarray(camera_centre, dtype=np.float64)
    return Observations(
        colour=col.astype(np.float32),
        T=T.astype(np.float32),
        points=P.astype(np.float32),
        normals=N.astype(np.float32),
        albedo=A.astype(np.float32),
        surface=S,
        camera_centre=cc,
    )
